"""One asset under validation: its inputs plus everything derived from them, computed once on demand.

Detectors ask the context for what they need — renders of a view, the hi-poly reference, the
UV raster, the texel probe — and each is computed the first time it is asked for and shared
after that, so a detector that is switched off costs nothing and no two detectors render the
same image twice. ``timings`` records the seconds spent per kind of work.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from pipeline.compute.arrays import used_rows
from pipeline.schema import ASSET

from . import geometry as G
from .inputs import (AssetInputs, Reference, bbox_diagonal, candidate_material, load_reference, reference_material,
                     render_mesh)
from .scene import Camera, Effects, Light, Material, RenderMesh
from .selection import EffectSelection, measure_cost, select_effects
from .spare_core import Inline
from .thresholds import ValidateConfig, ViewSpec

if TYPE_CHECKING:  # pipeline.compute.queries loads the compiled kernels: imported where they are used
    from pipeline.compute.queries import RayHits


class AssetContext:
    """Lazily derived data of one asset (see the module docstring). Not thread-safe."""

    def __init__(self, inputs: AssetInputs, config: ValidateConfig, renderer, reference: Reference | None = None,
                 helper=None):
        """helper: where pure work may run beside this process (validator.spare_core: a SpareCore,
        or Inline, the default)."""
        self.inputs = inputs
        self.config = config
        self.renderer = renderer
        self.helper = helper if helper is not None else Inline()
        self.timings: dict[str, float] = {}
        self.notes: list[str] = []
        self._renders: dict = {}
        self._reference = reference
        self._reference_error: str | None = None
        self.gl_stale: list = []  # GL error flags left set before a render (drained)

    # ---- bookkeeping
    @contextmanager
    def timed(self, key: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[key] = round(self.timings.get(key, 0.0) + time.perf_counter() - t0, 4)

    @property
    def name(self) -> str:
        return self.inputs.name

    @property
    def settings(self) -> dict:
        return self.inputs.settings

    # ---- the lo-poly as exported
    @cached_property
    def mesh(self) -> RenderMesh:
        with self.timed("load"):
            m, notes = render_mesh(self.inputs)
        self.notes += notes
        return m

    @cached_property
    def material(self) -> Material:
        """The candidate's material as the comparison renders draw it: its maps, the base-colour map
        only when the renders compare colour (``why_no_colour`` None), never the occlusion map (the
        reference has no baked occlusion to match; the occlusion map is judged in texel space by
        OcclusionTexels)."""
        with self.timed("load"):
            mat, notes = candidate_material(self.inputs, "tangent", base_color=self.why_no_colour is None,
                                            occlusion=False)
        self.notes += notes
        return mat

    @cached_property
    def why_no_colour(self) -> str | None:
        """None when the renders compare colour — the settings ask for a base-colour map and the
        reference draws the hi-poly's own colours (its vertex colours and / or its base-colour
        textures, each part with its own) — else why not. When they do not, both sides draw
        the material's constant diffuse, as for an asset without colour."""
        if "base_color" not in ((self.settings or {}).get("maps") or ()):
            return "the settings ask for no base-colour map"
        ref = self.reference
        if ref is None:
            return f"no hi-poly: {self.reference_error}"
        if ref.render.colors is None and ref.texture is None and not ref.textures:
            return "the hi-poly has no vertex colours or texture"
        return None

    @cached_property
    def ref_colour_material(self) -> Material:
        """ref_material drawing the hi-poly's texture (Reference.base_color_material) when it has one."""
        base = self.ref_material
        return self.reference.base_color_material(diffuse=base.diffuse, specular=base.specular,
                                                  shininess=base.shininess, reflectivity=base.reflectivity,
                                                  environment=base.environment)

    def _reference_drawn(self) -> tuple[RenderMesh, Material]:
        """The reference's mesh and material as the renders draw it: with its colours when
        ``why_no_colour`` is None, else plain."""
        ref = self.reference
        if self.why_no_colour is None:
            return ref.render, self.ref_colour_material
        return ref.plain_render, self.ref_material

    @cached_property
    def ref_material(self) -> Material:
        return reference_material(self.inputs)

    @cached_property
    def plain_material(self) -> Material:
        """The surface without maps or environment (shadow / geometry debug renders)."""
        return reference_material(self.inputs, with_environment=False)

    @cached_property
    def points(self) -> np.ndarray:
        return np.nan_to_num(self.inputs.points)

    @cached_property
    def faces(self) -> np.ndarray:
        return self.inputs.faces

    @cached_property
    def corner_positions(self) -> np.ndarray:
        return self.points[self.faces]

    def corner(self, key: str) -> np.ndarray | None:
        a = self.inputs.usd.get(key)
        return None if a is None else np.nan_to_num(np.asarray(a, np.float64))

    @cached_property
    def drawn_corner_normals(self) -> np.ndarray:
        """(m, 3, 3) the normals the asset is shaded with: the USD's corner normals, or, when it has
        none an engine can use (none authored, or a primvar that does not fit the mesh), each face's
        own unit normal on its three corners, as the renders draw it (inputs.render_mesh)."""
        n = self.corner("corner_normals")
        return n if n is not None else np.repeat(G.face_normals(self.corner_positions)[0][:, None], 3, 1)

    @cached_property
    def diagonal(self) -> float:
        return bbox_diagonal(self.points)

    @cached_property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.mesh.bounds()

    @cached_property
    def edges(self) -> G.Edges:
        return G.manifold_edges(self.faces)

    @cached_property
    def charts(self) -> np.ndarray | None:
        uv = self.corner("corner_uvs")
        return None if uv is None else G.uv_charts(self.faces, uv, self.edges)

    # ---- scene and effects
    @property
    def lights(self) -> tuple[Light, ...]:
        return self.inputs.scene.lights

    @cached_property
    def selection(self) -> EffectSelection:
        return select_effects(self.settings, self.mesh, self.material, self.lights, self.inputs.scene.source,
                              self.config)

    @cached_property
    def _framing(self) -> tuple[tuple[ViewSpec, ...], dict[str, Camera], dict[str, float]]:
        """(views, camera per view, pixels across the asset's narrowest extent per view).

        Each configured view frames the lo-poly's bounding box. One where the narrowest extent of
        its principal-axis box (G.oriented_box, G.narrowest_width_px) covers fewer than
        config.min_resolved_px pixels is kept (too coarse to judge), and followed by k tiles along
        the box's longest axis (G.box_tiles), each framed on its own part, for the smallest
        k <= config.max_view_tiles whose every tile resolves the asset, when there is one."""
        lo, hi = self.bounds
        box = G.oriented_box(self.points[used_rows(self.points.shape[0], self.faces)])
        size, need, ground = self.config.size, self.config.min_resolved_px, self.inputs.scene.ground

        def framed(part: np.ndarray, v: ViewSpec) -> tuple[Camera, float]:
            cam = Camera.frame_bbox(part.min(axis=0), part.max(axis=0), v.azimuth, v.elevation, ground=ground)
            return cam, G.narrowest_width_px(part, cam.view_matrix(), cam.projection_matrix(1.0), size)

        views, cameras, px = [], {}, {}
        for v in self.config.views:
            cam = Camera.frame_bbox(lo, hi, v.azimuth, v.elevation, ground=ground)
            views.append(v)
            cameras[v.name] = cam
            px[v.name] = G.narrowest_width_px(box, cam.view_matrix(), cam.projection_matrix(1.0), size)
            if px[v.name] >= need:
                continue
            for k in range(2, self.config.max_view_tiles + 1):
                tiles = [framed(part, v) for part in G.box_tiles(box, k)]
                if min(w for _, w in tiles) >= need:
                    for i, (c, w) in enumerate(tiles):
                        tile = ViewSpec(f"{v.name}_tile{i}", v.azimuth, v.elevation)
                        views.append(tile)
                        cameras[tile.name], px[tile.name] = c, w
                    break
        return tuple(views), cameras, px

    @property
    def cameras(self) -> dict[str, Camera]:
        return self._framing[1]

    @property
    def view_extent_px(self) -> dict[str, float]:
        """Per view (tiles included), the pixels across the lo-poly's narrowest projected extent:
        a view where it is below config.min_resolved_px is too coarse to judge silhouettes and FLIP by."""
        return self._framing[2]

    def too_coarse(self, view: str) -> str | None:
        """None when ``view`` resolves the asset, else "too coarse to judge: ..." (view_extent_px)."""
        px = self.view_extent_px[view]
        if px >= self.config.min_resolved_px:
            return None
        return (f"too coarse to judge: the asset's narrowest extent covers {px:.2f} px in view {view} "
                f"(< min_resolved_px {self.config.min_resolved_px:g})")

    @property
    def views(self) -> tuple[ViewSpec, ...]:
        """The configured views, each too coarse one followed by the tiles that resolve it (_framing)."""
        return self._framing[0]

    @cached_property
    def grazing_view(self) -> ViewSpec:
        return min(self.config.views, key=lambda v: abs(v.elevation))

    @cached_property
    def ground_y(self) -> float:
        y = self.inputs.scene.ground_y
        return float(self.bounds[0][1]) if y is None else float(y)

    # ---- the hi-poly reference
    @property
    def reference(self) -> Reference | None:
        """The hi-poly (None when it cannot be loaded: reference_error says why)."""
        if self._reference is None and self._reference_error is None:
            if self.inputs.hi_path is None:
                self._reference_error = self.inputs.hi_path_note or "no hi-poly input"
            else:
                with self.timed("reference"):
                    try:
                        self._reference = load_reference(self.inputs.hi_path,
                                                         self.settings.get("up_axis", ASSET["up_axis"].default),
                                                         float(self.settings.get("crease_angle", ASSET["crease_angle"].default)),
                                                         self.config.cache_dir)
                    except Exception as exc:  # InputError and friends: judged as a missing reference
                        self._reference_error = f"cannot load the hi-poly {self.inputs.hi_path}: {exc}"
                if self.inputs.hi_path_note:
                    self.notes.append(self.inputs.hi_path_note)
        return self._reference

    @property
    def reference_error(self) -> str | None:
        _ = self.reference
        return self._reference_error

    @cached_property
    def hi_appearance(self):
        """The hi-poly's vertex colours / UVs / base-colour textures as the build reads them
        (pipeline.mesh.appearance.Appearance, one row of corners per reference face), or None: no
        reference, no appearance in the file, or a load whose faces are not the reference's (a note
        says so). Read only when a detector asks (the base-colour map's)."""
        ref = self.reference
        if ref is None:
            return None
        from pipeline.mesh.load import load_mesh

        with self.timed("reference"):
            try:
                mesh, _ = load_mesh(self.inputs.hi_path, self.settings.get("up_axis", ASSET["up_axis"].default),
                                    appearance=True)
            except Exception as exc:  # judged as no appearance, and said
                self.notes.append(f"cannot read the hi-poly's colours: {exc}")
                return None
        if mesh.appearance is None:
            return None
        if mesh.faces.shape != ref.faces.shape or not np.array_equal(mesh.faces, ref.faces):
            self.notes.append("the hi-poly read with its colours has other faces than the reference: colours not judged")
            return None
        return mesh.appearance

    @cached_property
    def hi_scene(self):
        from pipeline.compute.queries import HiPolyScene

        ref = self.reference
        with self.timed("embree"):
            # Embree's scene from the numpy buffers, its BVH built once on the process's threads:
            # the bake's own ray path, and cheaper even for the probe's one batched cast than
            # pyembree2's BVH per call (one thread) was
            return HiPolyScene(ref.positions, ref.faces, processes=1)

    @cached_property
    def face_rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
        """(centres, unit mean corner normals, ok, reach) of the lo-poly faces: the face-winding
        check's rays to the hi-poly along +-n (what a face claims is its outside; never its
        winding). None without corner normals."""
        N = self.corner("corner_normals")
        if N is None:
            return None
        d, ok = G.unit(N.mean(axis=1))
        return self.corner_positions.mean(axis=1), d, ok, self.config.face_winding.hi_reach_diagonals * self.diagonal

    @cached_property
    def face_hits(self) -> tuple[RayHits, RayHits]:
        """(along +n, along -n): the nearest hi-poly hits of face_rays within their reach. Cast
        with the probe's rays when it runs first (TexelProbe.truth: one batched cast)."""
        c, d, _, reach = self.face_rays
        with self.timed("embree"):
            both = self.hi_scene.cast(np.concatenate([c, c]), np.concatenate([d, -d]), reach)
        return both.take(slice(0, len(c))), both.take(slice(len(c), None))

    @cached_property
    def lo_scene(self):
        from pipeline.compute.queries import HiPolyScene

        with self.timed("embree"):
            return HiPolyScene(self.points, self.faces, processes=1)

    @cached_property
    def displaced_mesh(self) -> tuple[RenderMesh, int]:
        """(RenderMesh, level): the lo-poly tessellated ``level`` times per edge (about
        parallax_max_triangles) and displaced along each corner's interpolated normal by the height
        map (what parallax mapping assumes); the parallax and displacement checks share it."""
        with self.timed("parallax_mesh"):
            d = self.inputs.usd
            level = max(1, int(np.sqrt(self.config.parallax_max_triangles / max(self.faces.shape[0], 1))))
            (p, n, uv, t), idx = G.tessellate([self.corner_positions - np.asarray(d.get("translate", (0, 0, 0))),
                                               self.drawn_corner_normals, self.corner("corner_uvs"),
                                               self.corner("corner_tangents")], level)
            mat = self.material
            h = G.bilinear(mat.height_map, uv) * mat.height_scale + mat.height_bias
            nu = G.unit(n)[0]
            p = p + nu * h[:, None]
            t[:, 3] = np.where(t[:, 3] >= 0, 1.0, -1.0)
            return RenderMesh(positions=p, normals=nu, uvs=uv, tangents=t, indices=idx,
                              translate=d.get("translate", (0.0, 0.0, 0.0))), level

    def close(self) -> None:
        for key in ("hi_scene", "lo_scene"):
            s = self.__dict__.pop(key, None)
            if s is not None:
                s.close()
        displaced = self.__dict__.pop("displaced_mesh", None)
        for obj in (self.__dict__.get("mesh"), self.__dict__.get("material"), displaced and displaced[0]):
            if obj is not None:
                self.renderer.forget(obj)
        if self._reference is not None:
            self.renderer.forget(self._reference.render)
            if self._reference._plain is not None:
                self.renderer.forget(self._reference._plain)
            if "ref_colour_material" in self.__dict__:
                self.renderer.forget(self.__dict__["ref_colour_material"])
        self._renders.clear()

    # ---- renders
    def _ground_offset(self, mesh: RenderMesh) -> float:
        return float(mesh.bounds()[0][1]) - self.ground_y

    def draw(self, mesh: RenderMesh, material: Material, view: str, effects: Effects, lights=None,
             normals: bool = False):
        """One render of ``view`` with the scene's ground; not memoised."""
        lights = self.lights if lights is None else lights
        size = (self.config.size, self.config.size)
        stale = G.drain_gl_errors()  # render.py's cube-map upload reads glGetError (see geometry.drain_gl_errors)
        if stale:
            self.gl_stale.append((view, [hex(c) for c in stale]))
        with self.timed("render"):
            return self.renderer.render(mesh, material, self.cameras[view], lights, effects, size=size,
                                        ground=self.inputs.scene.ground, ground_offset=self._ground_offset(mesh),
                                        normals=normals)

    def render(self, view: str, kind: str):
        """Memoised renders: "cand", "ref" (both with .normals and .shadow0 of the same pass),
        "cand_albedo", "ref_albedo" (unlit albedo), "cand_shadow<i>", "cand_uv<layers>", "displaced_uv"."""
        key = (view, kind)
        if key in self._renders:
            return self._renders[key]
        sel = self.selection
        no_light = dict(shadows=False, parallax_self_shadow=False, reflection=False)
        if kind == "cand":
            res = self.draw(self.mesh, self.material, view, sel.chosen, normals=True)
        elif kind == "ref":
            res = self.draw(*self._reference_drawn(), view, sel.reference, normals=True)
        elif kind in ("cand_albedo", "ref_albedo"):
            # unlit albedo (debug view): the base-colour map at the candidate's (parallax) uvs, the
            # reference's vertex colours / texture
            if kind == "cand_albedo":
                eff = replace(sel.chosen, debug_view="albedo", **no_light)
                res = self.draw(self.mesh, self.material, view, eff)
            else:
                eff = replace(sel.reference, debug_view="albedo", **no_light)
                res = self.draw(*self._reference_drawn(), view, eff)
        elif kind == "cand_shadow0" and self.lights and self.lights[0].casts_shadows and sel.chosen.shadows:
            # light 0's shadow-map visibility comes with the candidate's own render (RenderResult.shadow0)
            cand = self.render(view, "cand")
            res = replace(cand, color=np.repeat(cand.shadow0[..., None], 3, axis=2))
        elif kind.startswith("cand_shadow"):
            i = int(kind[len("cand_shadow"):])
            lights = list(self.lights)
            lights.insert(0, lights.pop(i))  # debug_view "shadow" shows light 0
            eff = Effects(shading="phong", shadows=True, debug_view="shadow", **self.config.effects_kwargs())
            res = self.draw(self.mesh, self.plain_material, view, eff, lights=lights)
        elif kind == "displaced_uv":
            # the lo-poly really displaced by its height map (displaced_mesh), uv debug view: the
            # parallax check reads its uv and depth, the displacement check its outline
            eff = replace(sel.chosen, debug_view="uv", normal_map=None, parallax=None, **no_light)
            res = self.draw(self.displaced_mesh[0], self.material, view, eff)
        elif kind.startswith("cand_uv"):
            layers = int(kind[len("cand_uv"):])
            eff = replace(sel.chosen, debug_view="uv", parallax_layers=layers, **no_light)
            res = self.draw(self.mesh, self.material, view, eff)
        else:
            raise KeyError(kind)
        self._renders[key] = res
        return res

    def effect_cost(self) -> dict:
        """Measured per-frame cost of the supported effects the selection skips (first view)."""
        if not self.selection.cost:
            view = self.config.views[0].name
            with self.timed("effects_cost"):
                self.selection.cost = measure_cost(
                    self.renderer, self.mesh, self.material, self.cameras[view], self.lights, self.selection,
                    (self.config.size, self.config.size), view, ground=self.inputs.scene.ground,
                    ground_offset=self._ground_offset(self.mesh))
        return self.selection.cost

    # ---- texel space
    @cached_property
    def uv_ids(self) -> np.ndarray | None:
        """(res, res) triangle id per texel centre at the maps' resolution (-1 outside the charts)."""
        res = self.inputs.map_resolution
        uv = self.corner("corner_uvs")
        if res is None or uv is None:
            return None
        with self.timed("uv_raster"):
            return G.uv_triangle_ids(self.renderer.ctx, uv, res)

    @cached_property
    def uv_touched(self) -> np.ndarray | None:
        """(res, res) bool texels whose square a uv triangle touches: the exact conservative coverage
        of the exported uvs (pipeline.bake.texels.uv_coverage: rasterize_uv's, the baker's own rule for the texels it bakes).
        A texel-centre GL raster of grown triangles stood in for it and disagreed with what was baked
        along sliver-thin chart rims (clean texels judged as missing padding)."""
        if self.uv_ids is None:
            return None
        from pipeline.bake.texels import uv_coverage

        with self.timed("uv_raster"):
            return uv_coverage(self.corner("corner_uvs"), self.uv_ids.shape[0], conservative=True)

    @cached_property
    def texel_world(self) -> float:
        """World length of one map texel on the surface: sqrt(surface area / covered texels)."""
        _, area2 = G.face_normals(self.corner_positions)
        n = max(int((self.uv_ids >= 0).sum()), 1) if self.uv_ids is not None else 1
        return float(np.sqrt(area2.sum() / 2.0 / n))

    def uv_to_surface(self, uv: np.ndarray, displaced: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(points (n, 3), ok): the lo-poly surface point each uv maps to (nearest texel's triangle).

        With ``displaced`` the point is moved along the interpolated normal by the height map's
        displacement at that uv. ok is False for uvs outside every chart.
        """
        ids = self.uv_ids
        res = ids.shape[0]
        uv = np.asarray(uv, np.float64)
        col = np.clip(np.floor(uv[:, 0] * res).astype(np.int64), 0, res - 1)
        row = np.clip(np.floor((1.0 - uv[:, 1]) * res).astype(np.int64), 0, res - 1)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= 1)
        tri = np.where(inside, ids[row, col], -1)
        ok = tri >= 0
        p = np.zeros((uv.shape[0], 3))
        if ok.any():
            bary, _ = G.uv_barycentrics(self.corner("corner_uvs"), tri[ok], uv[ok])
            q = G.interpolate(self.corner_positions, tri[ok], bary)
            if displaced and self.material.height_map is not None:
                n, _ = G.unit(G.interpolate(self.drawn_corner_normals, tri[ok], bary))
                h = G.bilinear(self.material.height_map, uv[ok]) * self.material.height_scale + self.material.height_bias
                q = q + n * h[:, None]
            p[ok] = q
        return p, ok

    @cached_property
    def probe(self) -> "TexelProbe | None":
        if self.uv_ids is None:
            return None
        with self.timed("probe"):
            return TexelProbe.build(self)


@dataclass
class TexelProbe:
    """Random texel centres inside the charts (uniform over mapped area) and what lies there.

    tri, bary: the lo-poly triangle and barycentrics of each texel centre; rows, cols: the texel;
    p, n_interp (unnormalised), n (unit), t_interp, sign: the lo-poly surface and frame there;
    chart: chart id. Hi-poly truth (``truth``): the point the baker's ray / closest point finds
    (reference triangle ``tri``, -1 where none, and ``bary``), its interpolated crease-split normal
    and the signed height along n.
    """

    tri: np.ndarray
    bary: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    p: np.ndarray
    n_interp: np.ndarray
    n: np.ndarray
    t_interp: np.ndarray | None
    sign: np.ndarray | None
    chart: np.ndarray
    _truth: dict | None = None

    @classmethod
    def build(cls, ctx: AssetContext) -> "TexelProbe":
        ids = ctx.uv_ids
        res = ids.shape[0]
        inside = np.flatnonzero(ids >= 0)  # row-major, as np.nonzero lists them; only the picks get (row, col)
        rng = np.random.default_rng(12345)
        k = min(ctx.config.probe_texels, inside.size)
        pick = rng.choice(inside.size, size=k, replace=False) if k < inside.size else np.arange(inside.size)
        rows, cols = np.divmod(inside[pick], ids.shape[1])
        tri = ids[rows, cols]
        uv = G.texel_uv(rows, cols, res, res)
        bary, _ = G.uv_barycentrics(ctx.corner("corner_uvs"), tri, uv)
        p = G.interpolate(ctx.corner_positions, tri, bary)
        n_interp = G.interpolate(ctx.drawn_corner_normals, tri, bary)
        n, _ = G.unit(n_interp)
        tan = ctx.corner("corner_tangents")
        t_interp = sign = None
        if tan is not None:
            t_interp = G.interpolate(tan[..., :3], tri, bary)
            sign = np.where(G.interpolate(tan[..., 3:], tri, bary)[:, 0] >= 0, 1.0, -1.0)
        chart = ctx.charts[tri] if ctx.charts is not None else np.zeros_like(tri)
        return cls(tri, bary, rows, cols, p, n_interp, n, t_interp, sign, chart)

    def truth(self, ctx: AssetContext) -> dict | None:
        """Hi-poly point / normal / height at each probe, found as the baker finds it (settings)."""
        if self._truth is not None:
            return self._truth
        ref = ctx.reference
        if ref is None:
            return None
        with ctx.timed("probe_rays"):
            scene = ctx.hi_scene
            hi_diag = bbox_diagonal(ref.positions)
            cage = float(ctx.settings.get("cage_distance", ASSET["cage_distance"].default)) * hi_diag
            mode = ctx.settings.get("bake_mode", ASSET["bake_mode"].default)
            tri = np.full(len(self.p), -1, np.int64)
            bary = np.zeros((len(self.p), 3))
            height = np.zeros(len(self.p))
            missed = np.ones(len(self.p), bool)
            # One cast for every ray set: the baker's cage ray (ray mode) and,
            # for texels it misses (beyond the cage), the nearest surface along +n / -n within 4 cages
            # (and the face-winding check's rays, ctx.face_hits) ...
            sets = [(self.p, self.n, 4.0 * cage), (self.p, -self.n, 4.0 * cage)]
            if mode == "ray":
                sets.insert(0, (self.p + self.n * cage, -self.n, 2.0 * cage))
            faces = ctx.face_rays if "face_hits" not in ctx.__dict__ else None
            if faces is not None:
                sets += [(faces[0], faces[1], faces[3]), (faces[0], -faces[1], faces[3])]
            every = scene.cast(np.concatenate([o for o, _, _ in sets]), np.concatenate([d for _, d, _ in sets]),
                               np.concatenate([np.full(len(o), t) for o, _, t in sets]))
            ends = np.cumsum([0] + [len(o) for o, _, _ in sets])
            parts = [every.take(slice(a, b)) for a, b in zip(ends[:-1], ends[1:])]
            if faces is not None:
                ctx.__dict__["face_hits"] = (parts.pop(-2), parts.pop(-1))
            if mode == "ray":
                hits = parts[0]
                tri = hits.triangle.astype(np.int64)
                bary = hits.bary.copy()
                height = cage - hits.t
                missed = ~hits.hit
            if missed.any():
                idx = np.flatnonzero(missed)
                up, down = parts[-2].take(idx), parts[-1].take(idx)
                use_up = up.hit & (~down.hit | (up.t <= down.t))
                use_down = down.hit & ~use_up
                for sel_, hits, sgn in ((use_up, up, 1.0), (use_down, down, -1.0)):
                    k = idx[sel_]
                    tri[k], bary[k], height[k] = hits.triangle[sel_], hits.bary[sel_], sgn * hits.t[sel_]
                missed[idx[use_up | use_down]] = False
            # ... else the closest point, as the baker falls back — unless there are only a few such
            # texels: they are then left unjudged (a rule from when each closest call built its own
            # BVH; kept, so that the findings stay what they were).
            if missed.sum() > 0.002 * len(missed):
                close = scene.closest(self.p[missed])
                tri[missed] = close.triangle
                bary[missed] = close.bary
                height[missed] = np.einsum("ij,ij->i", close.point - self.p[missed], self.n[missed])
            else:
                tri[missed] = -1
            ok = tri >= 0
            n_hi = np.zeros_like(self.p)
            n_hi[ok] = G.unit(G.interpolate(ref.corner_normals, tri[ok], bary[ok]))[0]
            self._truth = {"tri": tri, "bary": bary, "ok": ok, "normal": n_hi, "height": height, "missed": missed,
                           "cage": cage}
        return self._truth


__all__ = ["AssetContext", "TexelProbe"]
