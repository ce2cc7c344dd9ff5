"""The stages of one asset's build, in order: ``STAGES``.

A stage is a name (the manifest's timing key, and the stage an error names), a condition (when
it runs, over the job's settings) and a step: one call of its package's entry function, with the
options that entry function takes made from the asset's settings. A step reads the asset's state
(``AssetState``: the job, where it builds, what the stages before it made) and returns what it
adds to it, as fields of ``AssetState``; a stage's ``record`` returns the keys it adds to the
asset's manifest entry. pipeline/run/build.py runs the stages: it times, names and error-wraps
each one once.

Each step imports the modules only it needs when it runs (numba for the bake, pxr for usd), so
they are timed as part of that stage and an asset's first stage starts without them.
"""
from __future__ import annotations

import os
from contextlib import ExitStack
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from .. import constants as C
from ..errors import ConfigError

if TYPE_CHECKING:
    import numpy as np

    from ..bake.maps import BakedMaps, BakeHiPoly, LoPolySurface
    from ..config import AssetJob, AssetSettings
    from ..mesh import Mesh
    from ..mesh.hygiene import HygieneReport
    from ..simplify.decimate import DecimateOptions, DecimationReport, Reference, Simplified
    from ..simplify.lods import Lod, RenderVertices
    from ..surface.normals import CornerNormals
    from ..surface.uv import UVLayout


@dataclass(frozen=True)
class AssetState:
    """One asset's build so far: the job, where it builds, and what each stage made (None until then).

    staging: the asset's staging folder (``folder()`` creates it for the first stage that writes);
    stack: closes what stages share (the hi-poly's bake scene) when the asset is done.
    """

    job: AssetJob
    out_root: Path
    staging: Path
    cores: int | None
    stack: ExitStack
    hi: Mesh | None = None  # load: the input, cleaned, Y up
    hygiene: HygieneReport | None = None
    hi_bake: BakeHiPoly | None = None  # hi_scene: the hi-poly's bake scene, shared with the stages after it
    reference: Reference | None = None  # hi_scene: that scene as the decimation's measure
    simplified: Simplified | None = None  # decimate or load_low_poly
    own_uvs: np.ndarray | None = None  # load_low_poly: the hand-made lo-poly's own corner uvs (m,3,2), or None
    own_normals: np.ndarray | None = None  # load_low_poly: its file's corner normals (m,3,3), Y up, or None
    uv_report: dict | None = None  # uv: the manifest's "uv" entry when the lo-poly's own uvs are kept
    decimation: DecimationReport | None = None  # decimate_metrics
    normals: CornerNormals | None = None
    layout: UVLayout | None = None
    tangents: np.ndarray | None = None
    render_vertices: RenderVertices | None = None  # lods: LOD0's render vertices, shared by every LOD
    lods: tuple[Lod, ...] = ()  # lods: LOD1.. (LOD0 is the lo-poly itself)
    # lods: LOD index -> the state of a LOD with its own UV layout (own_layout_lod): its lo-poly,
    # normals, layout and tangents; bake and images add its surface, maps and textures
    own_lods: dict = field(default_factory=dict)
    surface: LoPolySurface | None = None  # bake: what the lo-poly's texels sample
    baked: BakedMaps | None = None
    textures: dict = field(default_factory=dict)  # images: MaterialSpec texture fields
    bake_metrics: dict | None = None
    environment_map: str | None = None  # cubemap: the latlong file for MaterialSpec, or None
    environment: dict | None = None  # cubemap: the manifest's "environment" entry
    scene: dict | None = None  # cubemap: the manifest's "scene" entry
    gltf: dict | None = None  # gltf: the manifest's "gltf" entry (LOD0's file)
    gltf_lods: list = field(default_factory=list)  # gltf: the same record of each LOD1.. file

    @property
    def settings(self) -> AssetSettings:
        return self.job.settings

    @property
    def lo(self) -> Mesh:
        """The lo-poly (decimated or hand-made)."""
        return self.simplified.mesh

    def folder(self) -> Path:
        """The staging folder, created on first use."""
        self.staging.mkdir(parents=True, exist_ok=True)
        return self.staging


def always(state: AssetState) -> bool:
    return True


def bakes_maps(state: AssetState) -> bool:
    """The settings ask for maps: the hi-poly's bake scene, the bake and its files."""
    return bool(state.settings.maps)


def decimates(state: AssetState) -> bool:
    """No hand-made lo-poly: the hi-poly is decimated."""
    return state.job.low_poly_path() is None


def no_record(state: AssetState) -> dict:
    return {}


@dataclass(frozen=True)
class Stage:
    """One step of an asset's build (see the module comment)."""

    name: str
    step: Callable[[AssetState], dict]
    when: Callable[[AssetState], bool] = always
    record: Callable[[AssetState], dict] = no_record


def refused(state: AssetState) -> dict:
    """A job discover_jobs refused (pipeline/config.py): nothing is read or written."""
    raise ConfigError(state.job.error)


def load(state: AssetState) -> dict:
    from ..mesh.load import load_mesh

    s = state.settings
    hi, hygiene = load_mesh(state.job.input_path, s.up_axis, s.max_input_triangles, appearance="base_color" in s.maps)
    return {"hi": hi, "hygiene": hygiene}


def hi_scene(state: AssetState) -> dict:
    """The bake's hi-poly scene, built once: the decimation measures on it, the bake bakes from
    it, the cube map shadows with it. Its triangles are in the scene's order: the same surface,
    the scene's triangle ids."""
    from ..bake.maps import prepare_hi_poly  # numba: imported by the stage that needs it
    from ..mesh import Mesh
    from ..simplify.decimate import Reference

    hi = state.hi
    hi_bake = state.stack.enter_context(
        prepare_hi_poly(hi.positions, hi.faces, state.settings.crease_angle, state.cores, state.cores, hi.appearance))
    return {"hi_bake": hi_bake, "reference": Reference(Mesh(hi_bake.positions, hi_bake.faces), hi_bake.scene)}


def decimate_options(state: AssetState) -> DecimateOptions:
    """The settings' target; a hand-made lo-poly's topology is the artist's choice (not kept watertight)."""
    from ..simplify.decimate import DecimateOptions

    s = state.settings
    return DecimateOptions(s.target_triangles, s.target_ratio, s.max_error, keep_watertight=decimates(state),
                           workers=state.cores or os.cpu_count() or 1)


def decimate(state: AssetState) -> dict:
    from ..simplify.decimate import simplify

    return {"simplified": simplify(state.hi, decimate_options(state), state.hygiene.watertight, state.reference)}


def load_low_poly(state: AssetState) -> dict:
    """A hand-made lo-poly: read and cleaned like the input, measured like a decimation."""
    from ..mesh.load import load_mesh
    from ..simplify.decimate import Simplified

    s = state.settings
    mesh = load_mesh(state.job.low_poly_path(), s.up_axis, s.max_input_triangles, appearance=True,
                     normals=s.keep_low_poly_normals)[0]
    look = mesh.appearance
    own = None if look is None or look.uvs is None else look.uvs[look.corners]
    own_n = None if look is None or look.normals is None else look.normals[look.corners]
    return {"simplified": Simplified(mesh, 0, None, method="hand_made"), "own_uvs": own, "own_normals": own_n}


def decimate_metrics(state: AssetState) -> dict:
    from ..simplify.decimate import measure

    ref, watertight = state.reference, state.hygiene.watertight
    if ref is None:
        return {"decimation": measure(state.hi, state.simplified, watertight, decimate_options(state))}
    return {"decimation": measure(ref.mesh, state.simplified, watertight, decimate_options(state), ref.scene)}


def normals(state: AssetState) -> dict:
    """Split at the crease angle; a hand-made lo-poly whose file gives normals keeps them
    (keep_low_poly_normals), split where the artist split them."""
    from ..surface.normals import NormalsOptions, authored_corner_normals, corner_normals

    options = NormalsOptions(state.settings.crease_angle)
    if state.own_normals is not None:
        return {"normals": authored_corner_normals(state.lo, state.own_normals, options)}
    return {"normals": corner_normals(state.lo, options)}


def uv(state: AssetState) -> dict:
    """xatlas's unwrap; a hand-made lo-poly with UVs of its own keeps them (unless
    unwrap_low_poly), checked for overlaps and for corners outside [0, 1] (surface.uv.own_layout)."""
    from ..surface.uv import UVOptions, own_layout, unwrap

    lo, n, s = state.lo, state.normals, state.settings
    options = UVOptions(s.map_resolution, s.uv_padding, threads=state.cores)
    if state.own_uvs is not None and not s.unwrap_low_poly:
        from ..bake.texels import layout_coverage

        res = min(int(s.map_resolution), C.OWN_UV_CHECK_RESOLUTION)
        layout, report = own_layout(lo.faces, state.own_uvs, *layout_coverage(state.own_uvs, res), res)
        return {"layout": layout, "uv_report": report}
    return {"layout": unwrap(lo.positions, lo.faces, n.normals, options, n.face_region)}


def tangents(state: AssetState) -> dict:
    from ..surface.tangents import mikktspace_tangents

    lo = state.lo
    return {"tangents": mikktspace_tangents(lo.positions[lo.faces], state.normals.normals, state.layout.corner_uvs)}


def has_lod_chain(state: AssetState) -> bool:
    """The settings ask for LODs beyond LOD0 (``lods`` longer than [1.0])."""
    return len(state.settings.lods) > 1


def lods(state: AssetState) -> dict:
    """LOD1.. simplified from LOD0's finished render mesh (simplify/lods.py), each measured against
    the hi-poly (the bake's scene when there is one). A LOD that misses its target by more than
    constants.LOD_OWN_LAYOUT_TOLERANCE (simplify.lods.misses_target), or that came out open from a
    watertight LOD0 (Lod.opened), is replaced by one built on its own (own_layout_lod), kept in
    ``own_lods``."""
    from ..simplify.decimate import Reference, _scene, hausdorff
    from ..simplify.lods import Lod, LodOptions, build_lods, misses_target, render_vertices

    lo = state.lo
    rv = render_vertices(lo.positions, lo.faces, state.normals.normals, state.layout.corner_uvs, state.tangents)
    options = LodOptions(tuple(state.settings.lods))
    with ExitStack() as stack:
        reference = state.reference or Reference(state.hi, stack.enter_context(_scene(state.hi)))
        chain = build_lods(rv, lo.positions, options, reference)
        own = {}
        for i, lod in enumerate(chain):
            if misses_target(lod, options.own_layout_tolerance) or lod.opened:
                own[lod.index] = lod_state = own_layout_lod(state, lod.target_triangles, reference)
                h = lod_state.simplified.hausdorff or hausdorff(reference.mesh, lod_state.lo,
                                                                options.hausdorff_samples, reference.scene)
                chain[i] = Lod(lod.index, lod.fraction, lod.target_triangles, lod_state.lo.faces,
                               *(float(x) for x in h), uv_layout="own", opened=lod.opened)
    return {"render_vertices": rv, "lods": tuple(chain), "own_lods": own}


def own_layout_lod(state: AssetState, target_triangles: int, reference: Reference) -> AssetState:
    """A LOD built on its own: LOD0's geometry simplified to ``target_triangles`` by
    simplify.decimate.simplify (decimate_options(state) with that budget, measured against
    ``reference``: the hi-poly), then the stages normals, uv and tangents run on a state whose
    lo-poly it is (crease-angle normals, an xatlas unwrap at the asset's map resolution). Returns
    that state; its stages bake and images are run by those of the asset."""
    from ..simplify.decimate import simplify

    options = replace(decimate_options(state), target_triangles=int(target_triangles), target_ratio=None,
                      max_error=None)
    simplified = simplify(state.lo, options, state.decimation.watertight_out, reference)
    lod_state = replace(state, simplified=simplified, own_uvs=None, own_normals=None, uv_report=None,
                        render_vertices=None, lods=(), own_lods={})
    for step in (normals, uv, tangents):
        lod_state = replace(lod_state, **step(lod_state))
    return lod_state


def lod_screen_size(fraction: float) -> float:
    """The screen size (share of the view's height the asset's bounding sphere covers) below which
    a LOD of ``fraction`` of LOD0's triangles is meant to be drawn: sqrt(fraction), which keeps the
    triangles per screen area of LOD0 at screen size 1 (triangles scale with projected area)."""
    return round(float(fraction) ** 0.5, 4)


def lod_record(state: AssetState) -> dict:
    """The manifest's "lods": one entry per LOD (LOD0 first): fraction, target and actual triangle
    counts, Hausdorff max / mean against the hi-poly (fractions of its bbox diagonal), screen size,
    the USD variant and the files; each LOD k > 0 also its ``uv_layout`` ("lod0": LOD0's UVs and
    maps, "own": its own), and an own-layout LOD its ``material`` (the USD Material's name in the
    Materials scope), ``uv_charts``, ``uv_utilization`` and ``files.textures`` (MaterialSpec
    texture field -> file, as the manifest names files)."""
    from ..export.usd import lod_material_name  # pxr: loaded by the usd stage before this one

    name, dec = state.job.name, state.decimation
    files = lambda k: {"usd": f"{name}/{name}.usd",  # noqa: E731
                       **({"usd_geometry": f"{name}/{name}{C.USD_GEOMETRY_SUFFIX}.usd"}
                          if state.settings.usd_payload else {}),
                       **({"gltf": f"{name}/{gltf_name(name, k)}"} if state.settings.gltf else {})}
    out = [{"lod": 0, "fraction": 1.0, "target_triangles": state.lo.n_triangles, "triangles": state.lo.n_triangles,
            "hausdorff_max": dec.hausdorff_max, "hausdorff_mean": dec.hausdorff_mean, "screen_size": 1.0,
            "variant": "LOD0" if state.lods else None, "files": files(0)}]
    for lod in state.lods:
        record = {"lod": lod.index, "fraction": lod.fraction, "target_triangles": lod.target_triangles,
                  "triangles": lod.n_triangles, "hausdorff_max": lod.hausdorff_max,
                  "hausdorff_mean": lod.hausdorff_mean, "screen_size": lod_screen_size(lod.fraction),
                  "variant": f"LOD{lod.index}", "files": files(lod.index), "uv_layout": lod.uv_layout}
        own = state.own_lods.get(lod.index)
        if own is not None:
            record.update(material=lod_material_name(lod.index, True), uv_charts=own.layout.n_charts,
                          uv_utilization=own.layout.utilization, own_reason="opened" if lod.opened else "target")
            record["files"]["textures"] = {key: f"{name}/{file}" for key, file in own.textures.items()
                                           if key.endswith("_map") and isinstance(file, str)}
        out.append(record)
    return {"lods": out}


def lod_stem(name: str, lod: int) -> str:
    """The file stem of LOD ``lod``'s own files: ``<asset>`` for LOD0, ``<asset>_lod<k>``."""
    return name if lod == 0 else f"{name}_lod{lod}"


def gltf_name(name: str, lod: int) -> str:
    """The .glb of LOD ``lod``: ``<asset>.glb`` for LOD0 (as without a chain), ``<asset>_lod<k>.glb``."""
    return f"{lod_stem(name, lod)}.glb"


def lo_poly_arrays(state: AssetState) -> tuple[np.ndarray, ...]:
    """(positions, faces, corner normals, uvs, tangents) of the state's lo-poly, as the exporters take it."""
    lo = state.lo
    return lo.positions, lo.faces, state.normals.normals, state.layout.corner_uvs, state.tangents


def lod_meshes(state: AssetState) -> list[tuple[np.ndarray, ...]]:
    """(positions, faces, corner normals, uvs, tangents) of LOD1..: a shared-layout LOD's from LOD0's
    render vertices (simplify.lods.corner_arrays), an own-layout LOD's its own (lo_poly_arrays)."""
    from ..simplify.lods import corner_arrays

    return [lo_poly_arrays(state.own_lods[lod.index]) if lod.index in state.own_lods
            else corner_arrays(state.render_vertices, lod.faces) for lod in state.lods]


def _bake_one(state: AssetState) -> dict:
    from ..bake.maps import LoPolySurface, bake_asset_maps  # numba: imported by the stage that needs it

    lo = state.lo
    surface = LoPolySurface(lo.positions[lo.faces], state.normals.normals, state.layout.corner_uvs, state.tangents)
    return {"surface": surface, "baked": bake_asset_maps(state.hi, surface, state.settings, state.cores, state.hi_bake)}


def bake(state: AssetState) -> dict:
    """LOD0's maps, and each own-layout LOD's from the same hi-poly scene and settings."""
    own = {k: replace(lod_state, **_bake_one(lod_state)) for k, lod_state in state.own_lods.items()}
    return {**_bake_one(state), **({"own_lods": own} if own else {})}


def _write_maps(state: AssetState, stem: str) -> dict:
    from ..export.textures import write_maps

    textures, metrics = write_maps(state.folder(), stem, state.baked, state.surface, state.settings, state.cores)
    return {"textures": textures, "bake_metrics": metrics}


def images(state: AssetState) -> dict:
    """LOD0's maps as <asset>_<map>, an own-layout LOD k's as <asset>_lod<k>_<map> (lod_stem)."""
    own = {k: replace(lod_state, **_write_maps(lod_state, lod_stem(state.job.name, k)))
           for k, lod_state in state.own_lods.items()}
    return {**_write_maps(state, state.job.name), **({"own_lods": own} if own else {})}


def cubemap(state: AssetState) -> dict:
    """Always runs: the cube map itself is baked only where the material and the scene ask for it
    (environment.reflections.bake_asset_environment decides, and the manifest says why)."""
    from ..environment.reflections import EnvironmentOptions, bake_asset_environment

    shared = None if state.hi_bake is None else state.hi_bake.scene
    env_map, environment, scene = bake_asset_environment(state.folder(), state.job.name, state.hi,
                                                         EnvironmentOptions.from_settings(state.settings), shared)
    return {"environment_map": env_map, "environment": environment, "scene": scene}


def material_fields(state: AssetState) -> dict:
    """MaterialSpec's fields: the settings' Phong material, the baked textures, the environment map."""
    m = state.settings.material
    fields = dict(diffuse=m.diffuse, specular=m.specular, shininess=m.shininess, reflectivity=m.reflectivity)
    fields.update(state.textures)
    if state.environment_map is not None:
        fields["environment_map"] = state.environment_map
    return fields


def lod_material(state: AssetState, lod: int):
    """The export.usd.MaterialSpec of an own-layout LOD (the asset's material with that LOD's own
    textures), None for a LOD that shares LOD0's."""
    from ..export.usd import MaterialSpec

    own = state.own_lods.get(lod)
    return None if own is None else MaterialSpec(**material_fields(own))


def usd(state: AssetState) -> dict:
    from ..export.usd import MaterialSpec, UsdMeshData, recentre, write_asset_usd  # pxr: imported by the stage that needs it

    name, lo = state.job.name, state.lo
    centre, points = recentre(lo.positions)
    # every LOD re-centred on LOD0's centre: their float32 points are a subset of LOD0's, bit for bit
    chain = [UsdMeshData(p - centre, f, n, uv, t, translate=tuple(centre), screen_size=lod_screen_size(lod.fraction),
                         material=lod_material(state, lod.index))
             for lod, (p, f, n, uv, t) in zip(state.lods, lod_meshes(state))]
    write_asset_usd(
        state.folder() / f"{name}.usd",
        name,
        UsdMeshData(points, lo.faces, state.normals.normals, state.layout.corner_uvs, state.tangents,
                    translate=tuple(centre), screen_size=1.0 if chain else None),
        MaterialSpec(**material_fields(state)),
        meters_per_unit=state.settings.meters_per_unit,
        source_name=Path(state.job.input_path).stem,
        lods=chain,
        payload=state.settings.usd_payload,
    )
    return {}


def gltf(state: AssetState) -> dict:
    """OUT/<asset>/<asset>.glb beside the USD: the same lo-poly and maps (export/gltf.py)."""
    from ..export.gltf import write_asset_glb
    from ..export.usd import MaterialSpec

    name, lo = state.job.name, state.lo
    material = MaterialSpec(**material_fields(state))
    meshes = [lo_poly_arrays(state)] + lod_meshes(state)
    materials = [material] + [lod_material(state, lod.index) or material for lod in state.lods]
    records = []
    for k, (arrays, lod_spec) in enumerate(zip(meshes, materials)):
        stats = write_asset_glb(state.folder() / gltf_name(name, k), name, *arrays, lod_spec,
                                meters_per_unit=state.settings.meters_per_unit,
                                source_name=Path(state.job.input_path).stem)
        records.append({"file": f"{name}/{gltf_name(name, k)}", **stats})
    return {"gltf": records[0], "gltf_lods": records[1:]}


def publish(state: AssetState) -> dict:
    """The complete staging folder replaces OUT/<asset>/ (the previous good build until then)."""
    from ..export.fileutil import replace_dir_atomically

    replace_dir_atomically(state.staging, state.out_root / state.job.name)
    return {}


STAGES: tuple[Stage, ...] = (
    Stage("config", refused, when=lambda state: state.job.error is not None),
    Stage("load", load, record=lambda state: {"hygiene": state.hygiene.as_dict()}),
    Stage("hi_scene", hi_scene, when=bakes_maps),
    Stage("decimate", decimate, when=decimates),
    Stage("load_low_poly", load_low_poly, when=lambda state: not decimates(state)),
    Stage("decimate_metrics", decimate_metrics),
    Stage("normals", normals),
    Stage("uv", uv, record=lambda state: {} if state.uv_report is None else {"uv": state.uv_report}),
    Stage("tangents", tangents),
    Stage("lods", lods, when=has_lod_chain),
    Stage("bake", bake, when=bakes_maps),
    Stage("images", images, when=bakes_maps, record=lambda state: {"bake": state.bake_metrics}),
    Stage("cubemap", cubemap, record=lambda state: {"environment": state.environment, "scene": state.scene}),
    Stage("usd", usd),
    Stage("gltf", gltf, when=lambda state: state.settings.gltf, record=lambda state: {"gltf": state.gltf}),
    Stage("publish", publish, record=lod_record),
)


def built_record(state: AssetState) -> dict:
    """The manifest keys of a built asset: status ("warning" when its own metrics show it broken:
    decimate.DecimationReport.warnings, or a map asked for is not baked: the bake's "warnings"),
    output, triangles and metrics."""
    dec, simplified, lo = state.decimation, state.simplified, state.lo
    warnings = dec.warnings() + list((state.bake_metrics or {}).get("warnings", ()))
    for k, lod_state in sorted(state.own_lods.items()):
        warnings += [f"LOD{k}: {w}" for w in (lod_state.bake_metrics or {}).get("warnings", ())]
    name = state.job.name
    return dict(
        status="warning" if warnings else "ok",
        warnings=warnings,
        output=f"{name}/{name}.usd",
        triangles={"input": state.hi.n_triangles, "output": lo.n_triangles},
        metrics={
            "decimation": {**dec.as_dict(), "cascade_triangles": simplified.cascade, "decimator": simplified.method,
                           "vertex_refit": simplified.refit},
            "hard_edges": int(state.normals.hard_edges.shape[0]),
            "normals_source": "file" if state.own_normals is not None else "crease_angle",
            "uv_charts": state.layout.n_charts,
            "uv_utilization": state.layout.utilization,
        },
    )
