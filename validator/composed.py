"""An asset's USD as Hydra / engines compose it: what is drawn, where, and the stage facts engines rely on.

``read_composed(path, built_meters_per_unit)`` opens the stage (``Usd.Stage.Open``) and takes every
``UsdGeom.Mesh`` under the default prim (the pseudo-root when there is none) that an engine draws:
active (``Usd.PrimRange``'s default predicate), ``ComputeVisibility`` not invisible,
``ComputePurpose`` default or render (proxy and guide are not drawn by a render delegate). Each is

- triangulated as a fan per polygon, faces listed in ``holeIndices`` dropped;
- wound counter-clockwise: ``orientation = leftHanded`` reverses the winding, and so does a
  mirroring transform (negative determinant), each corner's data staying with its vertex;
- placed with ``UsdGeom.Xformable.ComputeLocalToWorldTransform`` (every xformOp, resetXformStack,
  parents), then brought into the hi-poly's frame the way the build converted the hi-poly: the build
  rotates a Z-up input to Y up (``pipeline.mesh.to_y_up``) and authors upAxis Y and metersPerUnit =
  settings.meters_per_unit without scaling points (pipeline/export/usd.py). So a stage whose upAxis is not
  Y is rotated by to_y_up, and lengths are scaled by stage metersPerUnit / the built one;
- given per-corner normals (``primvars:normals`` before ``normals``), uvs (the primvar the bound
  material's UsdPrimvarReader reads, ``st`` by default) and tangents, whatever their interpolation
  (vertex / varying / faceVarying / uniform / constant), indices and elementSize (the first value of
  each element is used). Normals follow the inverse transpose, tangents the transform; a mirroring
  transform negates the bitangent sign.

The drawn meshes are merged into one set of arrays (what validator/inputs.py gives the renderer and
the detectors). ``stage_facts`` records, as plain data, what the stage-contract detector
(validator/detectors/stage.py) judges: default prim, kind, authored metrics, every mesh's authored
extent against its points, hidden faces and why, subdivision scheme, bound material and the primvars
it reads that the mesh lacks, every asset-valued attribute (authored and resolved path) and every
time-sampled attribute.
"""
from __future__ import annotations

import os

import numpy as np

from pipeline import constants as C
from pipeline.compute.arrays import used_rows

BUILT_UP_AXIS = "Y"  # pipeline/export/usd.py always authors upAxis Y (the hi-poly is rotated to Y up)
MODEL_KINDS = ("component", "assembly", "group", "subcomponent")
LOD_VARIANT_SET = C.USD_LOD_VARIANT_SET  # the root prim's variant set of a LOD chain (LOD0, LOD1, ...)


# --------------------------------------------------------------------------- pure array helpers


def fan_triangles(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(corners (t, 3) int64 into the flat face-vertex list, face (t,) int64): each polygon of
    ``counts`` as the fan (0, i, i + 1); polygons of fewer than 3 vertices give no triangle."""
    c = np.asarray(counts, np.int64)
    start = np.cumsum(c) - c
    n_tri = np.maximum(c - 2, 0)
    face = np.repeat(np.arange(c.size), n_tri)
    first_tri = np.cumsum(n_tri) - n_tri
    k = np.arange(face.size) - first_tri[face]
    s = start[face]
    return np.stack([s, s + k + 1, s + k + 2], axis=1), face


def corner_values(values, interpolation: str, k: int, element_size: int, face_vertex_indices: np.ndarray,
                  corner_face: np.ndarray, n_points: int) -> np.ndarray | None:
    """(C, k) float64 value per face-vertex corner (C = len(face_vertex_indices)) of a primvar's
    flattened ``values``, or None when its length does not fit its interpolation (an engine drops
    such a primvar). ``corner_face`` is the face of each corner; element_size > 1 keeps the first
    value of each element."""
    a = np.asarray(values, np.float64).reshape(-1, k)
    e = max(int(element_size), 1)
    if e > 1:
        if a.shape[0] % e:
            return None
        a = a.reshape(-1, e, k)[:, 0]
    n_faces = int(corner_face.max()) + 1 if corner_face.size else 0
    need = {"faceVarying": len(face_vertex_indices), "vertex": n_points, "varying": n_points,
            "uniform": n_faces, "constant": 1}.get(interpolation)
    if need is None or a.shape[0] < need or (interpolation != "constant" and a.shape[0] != need):
        return None
    if interpolation == "faceVarying":
        return a
    if interpolation in ("vertex", "varying"):
        return a[face_vertex_indices]
    if interpolation == "uniform":
        return a[corner_face]
    return np.broadcast_to(a[0], (len(face_vertex_indices), k)).copy()


def frame_matrix(local_to_world: np.ndarray, stage_up: str, stage_mpu: float, built_mpu: float) -> np.ndarray:
    """4x4 row-vector affine matrix (p' = [p, 1] @ M) from a mesh's points into the hi-poly's frame:
    its local-to-world transform, then the stage's up axis rotated to Y as pipeline.mesh.to_y_up
    rotates the hi-poly, then stage metersPerUnit / the built metersPerUnit."""
    from pipeline.mesh.load import to_y_up

    r = np.eye(4)
    r[:3, :3] = to_y_up(np.eye(3), stage_up) if stage_up != BUILT_UP_AXIS else np.eye(3)
    s = np.diag([stage_mpu / built_mpu] * 3 + [1.0])
    return np.asarray(local_to_world, np.float64) @ r @ s


def transform_corners(points: np.ndarray, M: np.ndarray, normals=None, tangents=None):
    """(points (n, 3), normals (t, 3, 3) | None, tangents (t, 3, 4) | None, mirrored) of one mesh
    under the row-vector affine M: points and tangent directions by M, normals by its inverse
    transpose (re-normalised); a mirroring M (det < 0) negates the tangents' bitangent sign."""
    L, t = M[:3, :3], M[3, :3]
    p = np.asarray(points, np.float64) @ L + t
    mirrored = bool(np.linalg.det(L) < 0)
    n = tan = None
    if normals is not None:
        n = np.asarray(normals, np.float64) @ np.linalg.inv(L).T
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)
    if tangents is not None:
        tan = np.array(tangents, np.float64)
        d = tan[..., :3] @ L
        tan[..., :3] = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-30)
        if mirrored:
            tan[..., 3] *= -1.0
    return p, n, tan, mirrored


def extent_error(extent, points: np.ndarray) -> float:
    """Largest distance between the authored extent's corners and the finite points' bounds, over
    the bounds' diagonal (inf without a (2, 3) extent; 0 for no finite point)."""
    p = np.asarray(points, np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    if not len(p):
        return 0.0
    if extent is None or np.asarray(extent).shape != (2, 3):
        return float("inf")
    lo, hi = p.min(axis=0), p.max(axis=0)
    e = np.asarray(extent, np.float64)
    diag = max(float(np.linalg.norm(hi - lo)), 1e-30)
    return float(max(np.abs(e[0] - lo).max(), np.abs(e[1] - hi).max()) / diag)


# --------------------------------------------------------------------------- the stage


def _open(path):
    from pxr import Sdf, Usd

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)
    return Usd.Stage.Open(str(path))


def _primvar(mesh, pv_api, name: str):
    """(flattened values, interpolation, elementSize) of an authored primvar, else None; for
    normals ``primvars:normals`` wins over the ``normals`` attribute, as UsdGeomPointBased says."""
    pv = pv_api.GetPrimvar(name)
    if pv and pv.HasAuthoredValue():
        return pv.ComputeFlattened(), str(pv.GetInterpolation()), pv.GetElementSize()
    if name == "normals":
        a = mesh.GetNormalsAttr()
        if a and a.HasAuthoredValue():
            return a.Get(), str(mesh.GetNormalsInterpolation()), 1
    return None


def material_primvars(material) -> list[str]:
    """The primvar names a material's UsdPrimvarReader shaders read (their ``varname``, followed
    through connections to the material's interface, as a renderer resolves it), sorted; [] for
    no material."""
    from pxr import Usd, UsdShade

    from pipeline.export.usd import resolve_input_value

    names = set()
    if not material:
        return []
    for p in Usd.PrimRange(material.GetPrim()):
        shader = UsdShade.Shader(p) if p.IsA(UsdShade.Shader) else None
        if shader is None or not str(shader.GetIdAttr().Get() or "").startswith("UsdPrimvarReader"):
            continue
        varname = shader.GetInput("varname")
        value = resolve_input_value(varname) if varname else None
        if value:
            names.add(str(value))
    return sorted(names)


def _mesh_record(prim, drawn_reason: str | None) -> dict:
    from pxr import UsdGeom, UsdShade

    mesh = UsdGeom.Mesh(prim)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
    points = np.asarray(mesh.GetPointsAttr().Get() or [], np.float64).reshape(-1, 3)
    holes = np.asarray(mesh.GetHoleIndicesAttr().Get() or [], np.int64)
    holes = np.unique(holes[(holes >= 0) & (holes < counts.size)])
    ext = mesh.GetExtentAttr().Get()
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    pv_api = UsdGeom.PrimvarsAPI(prim)
    missing = [n for n in material_primvars(material)
               if not (pv_api.GetPrimvar(n) and pv_api.GetPrimvar(n).HasAuthoredValue())]
    return {"path": str(prim.GetPath()), "not_drawn": drawn_reason, "faces": int(counts.size),
            "primvars_missing": missing,
            "holes": int(holes.size), "hole_indices": holes, "counts": counts, "points": points,
            "extent": None if ext is None else np.asarray(ext, np.float64).reshape(-1, 3),
            "extent_error": extent_error(None if ext is None else np.asarray(ext, np.float64).reshape(-1, 3), points),
            "subdivision_scheme": str(mesh.GetSubdivisionSchemeAttr().Get()),
            "orientation": str(mesh.GetOrientationAttr().Get()),
            "double_sided": bool(mesh.GetDoubleSidedAttr().Get()),
            "material": str(material.GetPath()) if material else None}


def _not_drawn(prim) -> str | None:
    from pxr import Usd, UsdGeom

    img = UsdGeom.Imageable(prim)
    if img.ComputeVisibility(Usd.TimeCode.Default()) == UsdGeom.Tokens.invisible:
        return "invisible"
    purpose = img.ComputePurpose()
    if purpose not in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render):
        return f"purpose {purpose}"
    return None


def stage_facts(stage) -> dict:
    """Plain data on what engines rely on (see the module docstring): default_prim (path | None),
    kind, metrics_authored {metersPerUnit, upAxis: bool}, up_axis, meters_per_unit, meshes [records
    of every Mesh under the default prim], asset_paths [{attribute, authored, resolved}],
    time_sampled [attribute paths]."""
    from pxr import Sdf, Usd, UsdGeom

    default = stage.GetDefaultPrim()
    top = default if default else stage.GetPseudoRoot()
    meshes = [_mesh_record(p, _not_drawn(p)) for p in Usd.PrimRange(top) if p.IsA(UsdGeom.Mesh)]
    assets, sampled = [], []
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            if attr.GetNumTimeSamples() > 0:
                sampled.append(str(attr.GetPath()))
            tn = attr.GetTypeName()
            if tn not in (Sdf.ValueTypeNames.Asset, Sdf.ValueTypeNames.AssetArray):
                continue
            v = attr.Get()
            for a in ([v] if tn == Sdf.ValueTypeNames.Asset else list(v or [])):
                if a is not None and a.path:
                    assets.append({"attribute": str(attr.GetPath()), "authored": a.path,
                                   "resolved": a.resolvedPath or None})
    return {"default_prim": str(default.GetPath()) if default else None,
            "kind": Usd.ModelAPI(default).GetKind() if default else None,
            "metrics_authored": {"metersPerUnit": stage.HasAuthoredMetadata("metersPerUnit"),
                                 "upAxis": stage.HasAuthoredMetadata("upAxis")},
            "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
            "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
            "meshes": meshes, "asset_paths": assets, "time_sampled": sampled}


def _drawn_arrays(stage, rec: dict, built_mpu: float, st_name: str, facts: dict) -> dict:
    """One drawn mesh's triangles in the hi-poly's frame (see the module docstring)."""
    from pxr import Usd, UsdGeom

    prim = stage.GetPrimAtPath(rec["path"])
    mesh = UsdGeom.Mesh(prim)
    pv_api = UsdGeom.PrimvarsAPI(mesh)
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
    counts, points = rec["counts"], rec["points"]
    if counts.sum() != fvi.size or (fvi.size and (fvi.min() < 0 or fvi.max() >= len(points))):
        raise ValueError(f"{rec['path']}: faceVertexCounts / faceVertexIndices do not match its points")
    corner_face = np.repeat(np.arange(counts.size), counts)
    tri, tri_face = fan_triangles(counts)
    keep = ~np.isin(tri_face, rec["hole_indices"])
    tri = tri[keep]
    M = frame_matrix(np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())),
                     facts["up_axis"], facts["meters_per_unit"], built_mpu)
    flip = (rec["orientation"] == UsdGeom.Tokens.leftHanded) != bool(np.linalg.det(M[:3, :3]) < 0)
    if flip:
        tri = tri[:, [0, 2, 1]]
    corners = {}
    for key, name, k in (("corner_normals", "normals", 3), ("corner_uvs", st_name, 2),
                         ("corner_tangents", "tangents", 4)):
        pv = _primvar(mesh, pv_api, name)
        vals = None if pv is None else corner_values(pv[0], pv[1], k, pv[2], fvi, corner_face, len(points))
        corners[key] = None if vals is None else vals[tri]
        if pv is not None and vals is None:
            facts.setdefault("notes", []).append(f"{rec['path']}: primvar {name} ({pv[1]}) does not fit the "
                                                 "mesh: dropped, as an engine drops it")
    p, n, t, _ = transform_corners(points, M, corners["corner_normals"], corners["corner_tangents"])
    return {"points": p, "faces": fvi[tri], "corner_normals": n, "corner_uvs": corners["corner_uvs"],
            "corner_tangents": t}


def lod_variant_set(stage) -> dict | None:
    """{"names": variant names in LOD order, "selection": the authored selection} of the default
    prim's ``LOD`` variant set (pipeline/export/usd.py), or None when it has none."""
    default = stage.GetDefaultPrim()
    if not default or not default.GetVariantSets().HasVariantSet(LOD_VARIANT_SET):
        return None
    vset = default.GetVariantSets().GetVariantSet(LOD_VARIANT_SET)
    return {"names": sorted(vset.GetVariantNames(), key=lambda n: (len(n), n)), "selection": vset.GetVariantSelection()}


def read_composed(path, built_meters_per_unit: float = 1.0, st_name: str = "st",
                  lod_variant: str | None = None) -> tuple[dict | None, dict]:
    """(geometry, facts) of the USD at ``path`` as engines compose it (the module docstring).

    lod_variant: compose with this variant of the default prim's ``LOD`` variant set selected (in
    the stage's session layer, as a viewer's LOD switch does; the file is not touched); None: the
    authored selection. facts["lod_variants"]: lod_variant_set() of the file as authored.

    geometry: points (n, 3) float64 relative to their bounds' centre, translate (that centre: the
    hi-poly-frame position of a point is points + translate), face_indices (m, 3) int64 (CCW),
    corner_normals (m, 3, 3) / corner_uvs (m, 3, 2) / corner_tangents (m, 3, 4) float64 or None
    (None when any drawn mesh lacks them), double_sided (any drawn mesh is); None when no mesh is
    drawn (facts["error"] says why). facts: stage_facts() plus drawn / faces_drawn / notes.
    Raises ValueError when a drawn mesh's topology does not match its points.
    """
    stage = _open(path)
    if stage is None:
        raise ValueError(f"cannot open {path}")
    lods = lod_variant_set(stage)
    if lod_variant is not None:
        from pxr import Usd

        if lods is None or lod_variant not in lods["names"]:
            raise ValueError(f"{path} has no variant {lod_variant!r} in a {LOD_VARIANT_SET!r} variant set")
        with Usd.EditContext(stage, stage.GetSessionLayer()):
            stage.GetDefaultPrim().GetVariantSets().GetVariantSet(LOD_VARIANT_SET).SetVariantSelection(lod_variant)
    facts = stage_facts(stage)
    facts["lod_variants"] = lods
    facts.setdefault("notes", [])
    drawn = [r for r in facts["meshes"] if r["not_drawn"] is None]
    facts["drawn"] = [r["path"] for r in drawn]
    if not drawn:
        why = ", ".join(f"{r['path']} {r['not_drawn']}" for r in facts["meshes"]) or "no Mesh"
        facts["error"] = f"no mesh is drawn under the default prim ({why})"
        return None, facts
    parts = [_drawn_arrays(stage, r, float(built_meters_per_unit), st_name, facts) for r in drawn]
    offsets = np.cumsum([0] + [len(p["points"]) for p in parts[:-1]])
    points = np.concatenate([p["points"] for p in parts])
    faces = np.concatenate([p["faces"] + o for p, o in zip(parts, offsets)])
    facts["faces_drawn"] = int(len(faces))
    if not len(faces):
        facts["error"] = "every face of the drawn meshes is a hole"
        return None, facts
    geometry = {"face_indices": faces, "double_sided": any(r["double_sided"] for r in drawn)}
    for key in ("corner_normals", "corner_uvs", "corner_tangents"):
        arrays = [p[key] for p in parts]
        geometry[key] = None if any(a is None for a in arrays) else np.concatenate(arrays)
        if geometry[key] is None and any(a is not None for a in arrays):
            facts["notes"].append(f"{key}: not on every drawn mesh, dropped for all")
    used = points[used_rows(points.shape[0], faces)]
    finite = used[np.isfinite(used).all(axis=1)]
    centre = (finite.min(axis=0) + finite.max(axis=0)) / 2.0 if len(finite) else np.zeros(3)
    geometry["points"] = points - centre
    geometry["translate"] = tuple(float(x) for x in centre)
    return geometry, facts


def relative_asset_path(authored: str) -> bool:
    """True for a path relative to its layer ("./x", "x/y"); False for absolute, drive, URL or "../" paths."""
    text = authored.replace("\\", "/")
    return not (os.path.isabs(text) or (len(text) > 1 and text[1] == ":") or "://" in text
                or ".." in text.split("/"))


__all__ = ["read_composed", "lod_variant_set", "LOD_VARIANT_SET", "stage_facts", "material_primvars",
           "fan_triangles", "corner_values", "frame_matrix", "transform_corners",
           "extent_error", "relative_asset_path", "MODEL_KINDS", "BUILT_UP_AXIS"]
