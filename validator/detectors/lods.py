"""LOD-chain detector: every LOD of the USD's ``LOD`` variant set (and its .glb), each against the hi-poly."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import constants as C
from pipeline.compute.arrays import used_rows
from pipeline.schema import ASSET

from .base import Detector


@dataclass(frozen=True)
class LodChainThresholds:
    """lod_chain: each LOD k > 0 as an engine composes it with its variant selected."""

    # A LOD's Hausdorff max against the hi-poly (fraction of the hi-poly's bbox diagonal) may
    # exceed the one the build measured and recorded for it (manifest lods[k].hausdorff_max) by
    # this factor plus error_floor: the validator samples the surfaces afresh (the measure itself
    # scatters by a few per cent between two sample sets), a LOD whose geometry is not the one
    # measured lands far outside.
    error_factor: float = 1.5
    error_floor: float = 1e-4
    # Without a recorded figure: the build's own bound of a broken lo-poly (constants.WARN_HAUSDORFF_MAX).
    error_fallback: float = C.WARN_HAUSDORFF_MAX
    # Largest distance of an extent from its points' bounds, over their diagonal (as stage_contract's).
    extent_tolerance: float = 1e-4
    # The glTF of a LOD against the USD variant's bounds (meters), as gltf_export's.
    gltf_bounds_tolerance: float = 1e-5
    # Hausdorff samples each way, as the build's.
    samples: int = C.HAUSDORFF_SAMPLES


def expected_variants(settings: dict) -> list[str]:
    """LOD0, LOD1, ... for the build's ``lods`` setting."""
    return [f"LOD{k}" for k in range(len(settings.get("lods") or ASSET["lods"].default))]


def lod_records(entry: dict) -> dict[int, dict]:
    """The manifest's "lods" entries by LOD index ({} when the build predates them)."""
    lods = entry.get("lods")
    return {int(r["lod"]): r for r in lods if isinstance(r, dict) and "lod" in r} if isinstance(lods, list) else {}


def corner_keys(points: np.ndarray, faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """(c, 5) rows (position, uv) of every corner, float32 as exported."""
    return np.concatenate([points[faces].reshape(-1, 3), uvs.reshape(-1, 2)], axis=1).astype(np.float32)


def own_layout(record: dict) -> bool:
    """The manifest says this LOD has its own UV layout and maps (lods[k].uv_layout "own"); a LOD
    without the key (a build before it) shares LOD0's."""
    return record.get("uv_layout") == "own"


def own_material_problems(facts: dict, material: str, record: dict, lod0_files: set[str]) -> list[str]:
    """What is wrong with an own-layout LOD's material ``material`` (its prim path) on the composed
    stage ``facts`` (composed.stage_facts): a texture file that does not resolve, the recorded
    files.textures not the ones it names (by file name), or one of LOD0's texture files among them."""
    authored = [a for a in facts.get("asset_paths", []) if a["attribute"].startswith(material + "/")]
    names = {a["authored"].rsplit("/", 1)[-1] for a in authored}
    recorded = {f.rsplit("/", 1)[-1] for f in ((record.get("files") or {}).get("textures") or {}).values()}
    out = [f"{a['authored']} does not resolve" for a in authored if not a["resolved"]]
    if names != recorded:
        out.append(f"textures {sorted(names)} are not the recorded {sorted(recorded)}")
    out += [f"{n} is LOD0's" for n in sorted(names & lod0_files)]
    return out


def missing_rows(rows: np.ndarray, pool: np.ndarray) -> int:
    """How many of ``rows`` are not rows of ``pool`` (bit for bit)."""
    def view(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a).view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()

    return int((~np.isin(view(rows), view(pool))).sum())


class LodChain(Detector):
    name = "lod_chain"
    thresholds = LodChainThresholds
    description = ("A LOD chain (settings.lods): the root prim's LOD variant set names LOD0.. as the settings ask, "
                   "selected LOD0 (lod_variants); each LOD composed with its variant selected is within its own error "
                   "bound of the hi-poly — its recorded Hausdorff max x 1.5 + 1e-4 of the diagonal, sampled afresh "
                   "(lod_error) —, has the recorded triangle count (lod_triangles), an extent that bounds its points "
                   "(lod_extent), LOD0's material (lod_material), only corners (position and uv) of LOD0's, so it "
                   "samples LOD0's maps where LOD0 does (lod_uvs), and, with settings.gltf, a .glb with its corners "
                   "and bounds (lod_gltf). A LOD the manifest records with its own layout (lods[k].uv_layout "
                   "'own') is instead bound to its own recorded material beside LOD0's, whose textures resolve, "
                   "are its recorded files and none of LOD0's (lod_material), and has every uv in [0, 1] "
                   "(lod_uvs), and its .glb embeds its recorded maps (lod_gltf); its error bound is checked as "
                   "any LOD's. A LOD whose composed mesh arrays do not fit together (indices beyond its points, "
                   "counts that do not add up) is lod_unreadable.")
    artifacts = ("lod_variants", "lod_error", "lod_triangles", "lod_extent", "lod_material", "lod_uvs", "lod_gltf",
                 "lod_unreadable")

    def applies(self, ctx):
        lods = (ctx.inputs.stage or {}).get("lod_variants")
        if len(expected_variants(ctx.settings)) < 2 and lods is None:
            return "no LOD chain (settings.lods has LOD0 only and the USD no LOD variant set)"
        return None

    def check(self, ctx):
        from pipeline.compute.queries import HiPolyScene
        from pipeline.mesh import Mesh
        from pipeline.mesh.hygiene import drop_unreferenced
        from pipeline.simplify.decimate import hausdorff

        from ..composed import read_composed
        from ..inputs import _built_meters_per_unit, _st_primvar

        cfg = ctx.config.lod_chain
        inputs = ctx.inputs
        want = expected_variants(ctx.settings)
        have = (inputs.stage or {}).get("lod_variants") or {"names": [], "selection": ""}
        wrong = len(set(want) ^ set(have["names"])) + (have["selection"] != "LOD0")
        out = [self.finding("lod_variants", None, "LOD variants missing, extra or not selecting LOD0", wrong, 0,
                            message=f"variants {have['names']}, selection {have['selection']!r}; expected {want}, "
                                    "selection 'LOD0'")]
        records = lod_records(inputs.entry)
        mpu = float(ctx.settings.get("meters_per_unit", ASSET["meters_per_unit"].default))
        st_name = _st_primvar(inputs.usd)
        lod0_keys = None
        if inputs.usd.get("corner_uvs") is not None:
            lod0_keys = corner_keys(inputs.points.astype(np.float32).astype(np.float64), inputs.faces,
                                    inputs.usd["corner_uvs"])
        lod0_material = (inputs.usd.get("material") or {}).get("path")
        lod0_files = {str(t.get("file") or "").rsplit("/", 1)[-1] for t in (inputs.usd.get("textures") or {}).values()}
        ref = ctx.reference
        scene = None if ref is None else HiPolyScene(ref.positions, ref.faces, threads=1, processes=1)
        try:
            for variant in [v for v in want[1:] if v in have["names"]]:
                k = int(variant[3:])
                rec = records.get(k, {})
                try:
                    geometry, facts = read_composed(inputs.usd_path, _built_meters_per_unit(ctx.settings), st_name,
                                                    lod_variant=variant)
                except Exception as exc:  # what an engine cannot draw either: its mesh arrays do not fit
                    out.append(self.finding("lod_unreadable", variant, "LOD variant the stage cannot compose into "
                                            "a drawable mesh", 1, 0, message=f"{type(exc).__name__}: {exc}"))
                    continue
                if geometry is None:
                    out.append(self.finding("lod_triangles", variant, "LOD draws no triangle", 1, 0,
                                            message=facts.get("error", "")))
                    continue
                points = geometry["points"] + np.asarray(geometry["translate"])
                faces = geometry["face_indices"]
                n = int(faces.shape[0])
                recorded = rec.get("triangles")
                out.append(self.finding("lod_triangles", variant, "triangles: composed minus recorded",
                                        abs(n - int(recorded)) if recorded is not None else n, 0,
                                        message=f"{n} drawn, {recorded} recorded "
                                                f"(target {rec.get('target_triangles')})"))
                worst = max((m["extent_error"] for m in facts["meshes"]), default=float("inf"))
                out.append(self.finding("lod_extent", variant, "extent off its points (fraction of the diagonal)",
                                        worst, cfg.extent_tolerance))
                materials = {m["material"] for m in facts["meshes"] if m["not_drawn"] is None}
                if own_layout(rec):
                    out.extend(self._own_layout(variant, rec, facts, materials, lod0_material, lod0_files,
                                                geometry.get("corner_uvs")))
                else:
                    out.append(self.finding("lod_material", variant,
                                            "drawn meshes bound to another material than LOD0's",
                                            len(materials - {lod0_material}), 0,
                                            message=f"bound: {sorted(map(str, materials))}"))
                if not own_layout(rec) and lod0_keys is not None and geometry.get("corner_uvs") is not None:
                    keys = corner_keys(points.astype(np.float32).astype(np.float64), faces, geometry["corner_uvs"])
                    missing = missing_rows(keys, lod0_keys)
                    out.append(self.finding("lod_uvs", variant, "corners (position, uv) that are not LOD0's",
                                            missing, 0, message=f"{missing} of {keys.shape[0]} corners"))
                if scene is not None:
                    p, f, _ = drop_unreferenced(points, faces)
                    h_max, h_mean = hausdorff(Mesh(ref.positions, ref.faces), Mesh(p, f), cfg.samples, scene)
                    bound = (cfg.error_factor * float(rec["hausdorff_max"]) + cfg.error_floor
                             if rec.get("hausdorff_max") is not None else cfg.error_fallback)
                    out.append(self.finding("lod_error", variant, "Hausdorff max vs the hi-poly (fraction of its "
                                            "diagonal)", h_max, bound,
                                            message=f"max {100 * h_max:.3g} %, mean {100 * h_mean:.3g} % of the "
                                                    f"diagonal; recorded {rec.get('hausdorff_max')}"))
                if ctx.settings.get("gltf"):
                    out.extend(self._gltf(ctx, variant, rec, points, faces, mpu))
        finally:
            if scene is not None:
                scene.close()
        return out

    def _own_layout(self, variant: str, rec: dict, facts: dict, materials: set, lod0_material: str | None,
                    lod0_files: set[str], uvs):
        """lod_material and lod_uvs of a LOD with its own layout (own_layout)."""
        own = None
        if lod0_material and rec.get("material"):
            own = f"{lod0_material.rsplit('/', 1)[0]}/{rec['material']}"
        problems = own_material_problems(facts, own, rec, lod0_files) if own else ["no material recorded"]
        out = [self.finding("lod_material", variant, "drawn meshes bound to another material than its own recorded one",
                            len(materials - {own}) if own else len(materials), 0,
                            message=f"bound: {sorted(map(str, materials))}, recorded {own}"),
               self.finding("lod_material", variant, "own material's texture problems", len(problems), 0,
                            message="; ".join(problems))]
        if uvs is not None:
            outside = int((~(np.isfinite(uvs) & (uvs >= 0.0) & (uvs <= 1.0)).all(axis=-1)).sum())
            out.append(self.finding("lod_uvs", variant, "corners with a uv outside [0, 1] (own layout)", outside, 0,
                                    message=f"{outside} of {uvs.shape[0] * 3} corners"))
        return out

    def _gltf(self, ctx, variant: str, rec: dict, points: np.ndarray, faces: np.ndarray, mpu: float):
        from pipeline.export.gltf import TEXTURE_SLOTS, read_asset_glb

        from .gltf import bounds_error

        name = (rec.get("files") or {}).get("gltf")
        path = ctx.inputs.usd_path.parent.parent / name if name else None
        try:
            glb = read_asset_glb(path)
        except (OSError, ValueError, KeyError, IndexError, TypeError, StopIteration) as exc:
            why = "no glTF file recorded" if path is None else f"cannot read {path.name}: {exc}"
            return [self.finding("lod_gltf", variant, "LOD glTF unusable", 1, 0, message=why)]
        corners_off = abs(int(glb["indices"].size) - 3 * int(faces.shape[0]))
        used = points[used_rows(points.shape[0], faces)]
        bounds = bounds_error(glb["positions"].astype(np.float64) + glb["translation"], used * mpu)
        out = [self.finding("lod_gltf", variant, "triangle corners: glTF minus USD", corners_off, 0,
                            message=f"{path.name}: {glb['indices'].size} corners"),
               self.finding("lod_gltf", variant, "glTF bounds vs the USD variant's (fraction of the diagonal)",
                            bounds, ctx.config.lod_chain.gltf_bounds_tolerance)]
        if own_layout(rec):
            recorded = (rec.get("files") or {}).get("textures") or {}
            out_dir = ctx.inputs.usd_path.parent.parent
            wrong = [slot for field, slot in TEXTURE_SLOTS if slot in glb["textures"]
                     and (field not in recorded or not (out_dir / recorded[field]).is_file()
                          or (out_dir / recorded[field]).read_bytes() != glb["textures"][slot])]
            out.append(self.finding("lod_gltf", variant, "embedded maps that are not its recorded files (own layout)",
                                    len(wrong), 0, message=f"{path.name}: {wrong}"))
        return out

