"""Hard cases stay numerically stable: the corpus of tests/hard_cases.py through every stage.

Each corpus mesh is built twice with ``pipeline.run.build.run_asset`` (64² maps, small budgets) and
also pushed through the stage functions directly; the exported files are read back the way an
engine reads them. Property-based tests feed random soups and random similarity transforms
through normals, tangents and the bake's tangent-space encode; the renderer is driven at grazing
view and light angles, and cube-map lookups on face edges and corners.

Bounds (and why):
- UNIT_TOL_F64 = 1e-12: float64 stage outputs are divided by their own length (~1e-16 left).
- UNIT_TOL_F32 = 1e-6: what USD stores is float32 (unit to ~1.2e-7 after rounding three
  components), and so are the baked map arrays (BakedMaps, written as 16-bit PNG); also the tangent contract of pipeline/surface/tangents.py (C.TANGENT_UNIT_TOL) for
  |T| = 1 and T.N = 0.
- PNG16_UNIT_TOL = 1e-4: a 16-bit texel decodes to 2 q / 65535 - 1; rounding moves each
  component by <= 1 / 65535, the length by <= sqrt(3) / 65535 = 2.6e-5.
- HEIGHT_NOISE_REL = 1e-6 of the bbox diagonal: ray distances come from Embree in float32 on
  the re-centred, unit-scaled scene (~6e-8 of the extent per rounding); a height that should
  be 0 (lo == hi) or equal (same bake moved) may differ by a few of those.
- Hausdorff: per case in tests/hard_cases.py (HardCase.hausdorff_bound), a fraction of the bbox
  diagonal; measured values are 2.5-8x below each bound (thin shell 0.0081 of 0.02 at 240 faces).
- Transform invariance: rounding s * p + o to float64 moves a vertex by <= eps (|o| + s |p|), an
  edge of length s h by that relative to s h, so normals / tangents may turn by
  ~ eps (|o| / s + 1) / h radians (h: shortest edge at unit scale); measured up to 0.74 times
  that over 200 random transforms, the test allows TRANSFORM_K = 8 times.
- Determinism: byte-identical files from two builds of the same input.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pipeline import constants as C
from pipeline.bake.maps import BakedMaps, BakeOptions, LoPolySurface, bake_maps, decode_tangent_space, encode_tangent_space, tangent_basis
from pipeline.bake.texels import rasterize_uv
from pipeline.compute.queries import HiPolyScene
from pipeline.config import KNOWN_MAPS, AssetJob, AssetSettings, merge
from pipeline.environment import cubemap as cm
from pipeline.export.images import read_image
from pipeline.export.usd import read_asset_usd, validate_usd
from pipeline.mesh import Mesh
from pipeline.mesh.hygiene import clean_mesh
from pipeline.mesh.load import load_mesh
from pipeline.run.build import run_asset
from pipeline.schema import ASSET
from pipeline.simplify.decimate import DecimateOptions, simplify
from pipeline.surface.normals import NormalsOptions, corner_normals
from pipeline.surface.tangents import mikktspace_tangents
from pipeline.surface.uv import UVOptions, unwrap
from tests.hard_cases import CASES, UNPROCESSABLE, UV_CASES, bumpy_sphere, case
from tests.conftest import draw, flat_box, staging_leftovers
from tests.shapes import write_obj
from validator.render import world_positions
from validator.scene import Camera, Effects, Light, Material

UNIT_TOL_F64 = 1e-12
UNIT_TOL_F32 = C.TANGENT_UNIT_TOL  # 1e-6
PNG16_UNIT_TOL = 1e-4
HEIGHT_NOISE_REL = 1e-6
TRANSFORM_K = 8.0
RES = 64  # map resolution of every bake here
PAD = 2
# every map a hi-poly without colours or textures can have (base_color needs them: tests/test_surface_maps.py)
EVERY_MAP = tuple(m for m in KNOWN_MAPS if m != "base_color")


# --------------------------------------------------------------------------- helpers


def settings_for(hc, **extra) -> AssetSettings:
    target = {} if any(k in hc.settings for k in ("target_ratio", "max_error")) else {"target_triangles": hc.target}
    over = {**target, "map_resolution": RES, "uv_padding": PAD, "maps": EVERY_MAP, **hc.settings, **extra}
    return merge(AssetSettings(), over, {})


def check_normals(n, tol):
    n = np.asarray(n, np.float64).reshape(-1, 3)
    assert np.isfinite(n).all()
    err = np.abs(np.linalg.norm(n, axis=1) - 1.0).max()
    assert err <= tol, f"normals off unit length by {err:.3g} > {tol:g}"


def check_frames(normals, tangents, tol):
    """Unit normals and tangents, T perpendicular to N, w exactly +1 or -1."""
    check_normals(normals, tol)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    t = np.asarray(tangents, np.float64).reshape(-1, 4)
    assert np.isfinite(t).all()
    unit = np.abs(np.linalg.norm(t[:, :3], axis=1) - 1.0).max()
    assert unit <= tol, f"tangents off unit length by {unit:.3g} > {tol:g}"
    ortho = np.abs(np.einsum("ij,ij->i", n / np.linalg.norm(n, axis=1, keepdims=True), t[:, :3])).max()
    assert ortho <= tol, f"|T.N| = {ortho:.3g} > {tol:g}"
    assert np.isin(t[:, 3], (-1.0, 1.0)).all(), np.unique(t[:, 3])


def check_encoded_normal_map(img, tol, allow_zero=False):
    """An encoded map (n * 0.5 + 0.5) decodes to unit vectors (or, outside the padding of an
    object-space map, to the zero vector its 0.5 background encodes)."""
    img = np.asarray(img, np.float64)
    assert np.isfinite(img).all()
    assert img.min() >= 0.0 and img.max() <= 1.0
    length = np.linalg.norm(img[..., :3] * 2.0 - 1.0, axis=-1)
    ok = np.abs(length - 1.0) <= tol
    if allow_zero:
        ok |= length <= tol
    assert ok.all(), f"{int((~ok).sum())} texels decode to length {length[~ok][:5]}"


def angle(a, b):
    a = np.asarray(a, np.float64).reshape(-1, 3)
    b = np.asarray(b, np.float64).reshape(-1, 3)
    c = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    s = np.linalg.norm(np.cross(a, b), axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.arctan2(s, c)  # accurate for tiny angles, unlike arccos


def asset_files(folder):
    return sorted(p.name for p in folder.iterdir())


# --------------------------------------------------------------------------- full builds


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    """name -> [(entry, asset folder)] * 2: each corpus mesh built twice into separate OUT roots."""
    root = tmp_path_factory.mktemp("stability")
    src = root / "in"
    src.mkdir()
    cache = {}

    def get(name):
        if name not in cache:
            hc = case(name)
            path = src / f"{name}.obj"
            p, f = hc.build()[:2]
            write_obj(path, Mesh(np.asarray(p, np.float64), np.asarray(f)))  # %.17g: exact float64 round trip
            job = AssetJob(name, path, settings_for(hc))
            cache[name] = [(run_asset(job, root / f"out{k}", cores=1), root / f"out{k}" / name) for k in (1, 2)]
        return cache[name]

    return get


WARNED_CASES = {"cancelling_normals", "inconsistent_winding", "thin_shell"}


@pytest.mark.parametrize("hc", CASES, ids=[c.name for c in CASES])
def test_full_build_is_valid_and_finite(hc, builds):
    """run_asset on the case: a valid USD whose frames, UVs and maps are finite and well-formed."""
    (entry, folder), _ = builds(hc.name)
    # Built with a warning where the lo-poly's own metrics show a defect: faces facing away from the
    # hi-poly (inconsistent input winding; collapses across the thin shell's sheets) or, for the
    # zero-thickness envelope, also a Hausdorff max of ~15 % of the diagonal at 40 faces.
    expected = "warning" if hc.name in WARNED_CASES else "ok"
    assert entry["status"] == expected, (entry.get("error"), entry.get("warnings"))
    for key, value in hc.hygiene.items():
        assert entry["hygiene"][key] == value, (key, entry["hygiene"])
    dec = entry["metrics"]["decimation"]
    assert entry["triangles"]["output"] <= max(hc.target, 4) + 4
    assert all(math.isfinite(dec[k]) for k in ("hausdorff_max", "hausdorff_mean"))
    if hc.hausdorff_bound is not None:
        assert dec["hausdorff_max"] <= hc.hausdorff_bound, dec

    usd = folder / f"{hc.name}.usd"
    assert validate_usd(usd) == []
    d = read_asset_usd(usd)
    assert np.isfinite(d["points"]).all() and np.isfinite(d["translate"]).all()
    check_frames(d["corner_normals"], d["corner_tangents"], UNIT_TOL_F32)
    uv = d["corner_uvs"]
    assert np.isfinite(uv).all() and uv.min() >= 0.0 and uv.max() <= 1.0
    assert math.isfinite(d["height_scale"]) and d["height_scale"] >= 0.0 and math.isfinite(d["height_bias"])

    check_encoded_normal_map(read_image(folder / f"{hc.name}_normal.png"), PNG16_UNIT_TOL)
    check_encoded_normal_map(read_image(folder / f"{hc.name}_normal_object.png"), PNG16_UNIT_TOL, allow_zero=True)
    height = read_image(folder / f"{hc.name}_height.png")
    assert np.isfinite(height).all() and height.min() >= 0.0 and height.max() <= 1.0
    raw = read_image(folder / f"{hc.name}_height.exr")
    assert np.isfinite(raw).all()
    b = entry["bake"]
    # the EXR holds the raw heights; the PNG times scale plus bias reproduces them inside the charts
    assert raw.max() <= b["height_max"] + 1e-6 * abs(b["height_max"]) + 1e-30
    assert raw.min() >= min(0.0, b["height_min"]) - 1e-6 * abs(b["height_min"]) - 1e-30
    assert 0.0 < b["coverage"] <= 1.0 and 0.0 <= b["miss_fraction"] <= 1.0
    assert all(math.isfinite(v) for v in b["tangent_vs_object"].values())  # decode of the files as written


@pytest.mark.parametrize("hc", CASES, ids=[c.name for c in CASES])
def test_two_builds_are_byte_identical(hc, builds):
    (e1, f1), (e2, f2) = builds(hc.name)
    assert e1["status"] == e2["status"] == ("warning" if hc.name in WARNED_CASES else "ok")
    assert asset_files(f1) == asset_files(f2)
    for name in asset_files(f1):
        assert (f1 / name).read_bytes() == (f2 / name).read_bytes(), name
    assert e1["hygiene"] == e2["hygiene"] and e1["triangles"] == e2["triangles"]
    assert e1["metrics"] == e2["metrics"]  # the Hausdorff samples come from a fixed seed


@pytest.mark.parametrize("name", sorted(UNPROCESSABLE))
def test_unprocessable_input_is_a_clear_error_naming_the_stage(name, tmp_path):
    build, stage, fragment = UNPROCESSABLE[name]
    p, f = build()
    path = tmp_path / f"{name}.obj"
    write_obj(path, Mesh(p, f))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no overflow / invalid-value noise on the way
        entry = run_asset(AssetJob(name, path, settings_for(case("single_triangle"))), tmp_path / "out", cores=1)
    assert entry["status"] == "failed"
    err = entry["error"]
    assert err["kind"] != "internal" and err["stage"] == stage
    assert err["message"].startswith(f"asset '{name}' [{stage}]: ") and fragment in err["message"]
    assert "\n" not in err["message"]
    assert not (tmp_path / "out" / name).exists()
    assert staging_leftovers(tmp_path / "out") == []


# --------------------------------------------------------------------------- stages directly


def bake_both_modes(lo_corners, normals, uvs, tangents, hi, hi_normals):
    """Bake every map in ray and closest mode; return {mode: BakedMaps}."""
    surface = LoPolySurface(lo_corners, normals, uvs, tangents)
    out = {}
    with HiPolyScene(hi.positions, hi.faces, threads=1, processes=1) as scene:
        for mode in ("ray", "closest"):
            opts = BakeOptions(RES, 1, mode, ASSET["cage_distance"].default * hi.bbox_diagonal(), PAD, EVERY_MAP,
                               ao_rays=16, ao_distance=ASSET["ao_distance"].default * hi.bbox_diagonal())
            out[mode] = bake_maps(surface, scene, hi_normals, opts, hi_positions=hi.positions, hi_faces=hi.faces)
    return out


def check_baked(maps: BakedMaps):
    check_encoded_normal_map(maps.normal_tangent, UNIT_TOL_F32)  # flat (0, 0, 1) beyond the padding
    check_encoded_normal_map(maps.normal_object, UNIT_TOL_F32, allow_zero=True)
    assert np.isfinite(maps.height).all()
    assert maps.coverage.any()
    assert all(math.isfinite(maps.stats[k]) for k in ("height_min", "height_max", "coverage", "miss_fraction"))
    check_encoded_normal_map(maps.bent_normal, UNIT_TOL_F32)
    assert maps.ao.min() >= 0.0 and maps.ao.max() <= 1.0
    assert maps.thickness.min() >= 0.0 and maps.thickness.max() <= 1.0
    assert maps.curvature.min() >= 0.0 and maps.curvature.max() <= 1.0 and math.isfinite(maps.stats["curvature_range"])


@pytest.mark.parametrize("hc", CASES, ids=[c.name for c in CASES])
def test_stage_functions_on_the_case(hc):
    """clean -> normals -> decimate -> normals -> unwrap -> tangents -> bake, float64 bounds."""
    p, f = hc.build()[:2]
    crease = hc.settings.get("crease_angle", ASSET["crease_angle"].default)
    hi, _ = clean_mesh(p, f)
    assert np.isfinite(hi.positions).all()
    hi_cn = corner_normals(hi, NormalsOptions(crease))
    check_normals(hi_cn.normals, UNIT_TOL_F64)
    lo = simplify(hi, DecimateOptions(hc.target, hausdorff_samples=20_000)).mesh
    assert lo.n_triangles > 0 and np.isfinite(lo.positions).all()
    cn = corner_normals(lo, NormalsOptions(crease))
    check_normals(cn.normals, UNIT_TOL_F64)
    layout = unwrap(lo.positions, lo.faces, cn.normals, UVOptions(RES, PAD), cn.face_region)
    assert np.isfinite(layout.corner_uvs).all()
    assert layout.corner_uvs.min() >= 0.0 and layout.corner_uvs.max() <= 1.0
    corners = lo.positions[lo.faces]
    tangents = mikktspace_tangents(corners, cn.normals, layout.corner_uvs)
    check_frames(cn.normals, tangents, UNIT_TOL_F32)
    for maps in bake_both_modes(corners, cn.normals, layout.corner_uvs, tangents, hi, hi_cn.normals).values():
        check_baked(maps)


def test_near_duplicates_weld_like_exact_duplicates():
    """Float noise of 1e-9 on soup vertices must not change the welded mesh (it split seams before)."""
    exact, _ = clean_mesh(*case("duplicates").build())
    noisy, rep = clean_mesh(*case("near_duplicates").build())
    assert rep.watertight and rep.boundary_edges == 0
    assert noisy.n_vertices == exact.n_vertices and np.array_equal(noisy.faces, exact.faces)
    assert np.abs(noisy.positions - exact.positions).max() <= 1e-9


@pytest.mark.parametrize("bound", [0.004, 0.006, 0.01])
def test_max_error_search_decimates_a_mesh_below_the_first_guess(bound):
    """1280 faces (< MAX_ERROR_FIRST_GUESS): the first trial is the mesh itself, whose measured error
    is sampling noise (~1e-16). The search used to interpolate towards log(1e-16), crawl 2 % a
    trial and return the undecimated mesh; now it finds a budget meeting the bound, reproducibly."""
    hi, _ = clean_mesh(*bumpy_sphere(3))
    runs = [simplify(hi, DecimateOptions(max_error=bound, hausdorff_samples=20_000)) for _ in range(2)]
    a, b = runs
    assert a.hausdorff[0] <= bound and a.mesh.n_triangles <= 0.5 * hi.n_triangles, (a.mesh.n_triangles, a.hausdorff)
    assert a.trials <= C.MAX_ERROR_SEARCH_STEPS
    assert a.hausdorff == b.hausdorff and np.array_equal(a.mesh.positions, b.mesh.positions)  # deterministic


def test_thin_shell_halves_within_two_percent():
    # Forstmann's simplifier keeps the two sheets apart at 160 of 320 faces (the quadric collapse's
    # quality penalty steers collapses across them)
    hi, _ = clean_mesh(*case("thin_shell").build())
    lo = simplify(hi, DecimateOptions(hi.n_triangles // 2, hausdorff_samples=20_000)).mesh
    from pipeline.simplify.decimate import hausdorff

    assert hausdorff(hi, lo, 20_000)[0] <= 0.02


@pytest.mark.parametrize("name", sorted(UV_CASES))
def test_given_degenerate_and_mirrored_uvs(name):
    """Tangents and bakes with hand-made UV layouts (degenerate / collinear / far-off / mirrored)."""
    p, f, uv = UV_CASES[name]()
    mesh, _ = clean_mesh(p, f)
    assert mesh.n_triangles == f.shape[0]  # nothing dropped: corner_uvs still line up
    cn = corner_normals(mesh)
    corners = mesh.positions[mesh.faces]
    tangents = mikktspace_tangents(corners, cn.normals, uv)
    check_frames(cn.normals, tangents, UNIT_TOL_F32)
    if name == "mirrored_uvs":
        right = corners[..., 0].mean(axis=1) > 0.5
        assert (tangents[right, :, 3] == -1.0).all() and (tangents[~right, :, 3] == 1.0).all()
    else:
        samples = rasterize_uv(uv, RES, 1, conservative=True)
        assert 40 not in samples.triangle  # uvs 1e7 off the map cover nothing
        e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        assert not np.isin(samples.triangle[~samples.snapped], np.flatnonzero(area == 0)).any()
    for maps in bake_both_modes(corners, cn.normals, uv, tangents, mesh, cn.normals).values():
        check_baked(maps)
        # lo == hi: the height is zero up to Embree's float32 distances
        assert np.abs(maps.height).max() <= HEIGHT_NOISE_REL * mesh.bbox_diagonal()


# --------------------------------------------------------------------------- precision


def dyadic(p, bits: int = 20):
    """Round to multiples of 2^-bits: such coordinates stay exact when moved by 2^17."""
    q = 2.0**-bits
    return np.round(np.asarray(p) / q) * q


def test_offset_1e5_gives_the_same_normals_tangents_and_maps_as_offset_0():
    """Moving a mesh to 1.3e5 (exactly, dyadic coordinates) changes no stage output.

    float32 at 1.3e5 resolves only 0.0078 units (the control below): the maps agree because
    normals work on float64 differences and HiPolyScene re-centres (and rescales) before Embree.
    """
    p, f = bumpy_sphere(3)
    hi0, _ = clean_mesh(dyadic(p), f)
    lo0 = simplify(hi0, DecimateOptions(200, hausdorff_samples=20_000)).mesh
    lo0 = Mesh(dyadic(lo0.positions), lo0.faces)
    offset = 2.0**17 * np.array([1.0, -1.0, 1.0])
    runs = []
    for o in (np.zeros(3), offset):
        hi, lo = Mesh(hi0.positions + o, hi0.faces), Mesh(lo0.positions + o, lo0.faces)
        assert np.array_equal(lo.positions - o, lo0.positions)  # the move is exact
        cn = corner_normals(lo)
        layout = unwrap(lo.positions, lo.faces, cn.normals, UVOptions(RES, PAD), cn.face_region)
        t = mikktspace_tangents(lo.positions[lo.faces], cn.normals, layout.corner_uvs)
        maps = bake_both_modes(lo.positions[lo.faces], cn.normals, layout.corner_uvs, t, hi, corner_normals(hi).normals)
        runs.append((cn.normals, layout.corner_uvs, t, maps))
    (n0, uv0, t0, m0), (n1, uv1, t1, m1) = runs
    assert angle(n0, n1).max() <= 1e-12
    assert np.array_equal(uv0, uv1)
    assert angle(t0[..., :3], t1[..., :3]).max() <= 1e-12 and np.array_equal(t0[..., 3], t1[..., 3])
    for mode in ("ray", "closest"):
        for name in ("normal_tangent", "normal_object"):
            assert np.abs(getattr(m0[mode], name) - getattr(m1[mode], name)).max() <= 1e-6, (mode, name)
        assert np.abs(m0[mode].height - m1[mode].height).max() <= HEIGHT_NOISE_REL * hi0.bbox_diagonal()
    # control: what float32 without re-centring would keep of these positions
    lost = np.abs((lo0.positions + offset).astype(np.float32) - (lo0.positions + offset)).max()
    assert lost > 1e-3 * lo0.bbox_diagonal()


def test_usd_points_keep_float64_precision_at_offset_1e5(builds):
    """The exported float32 points are re-centred: points + translate (double) reproduces the float64
    lo-poly mesh to 1e-7 of its diagonal, where float32 of the raw positions loses 1e-3."""
    (entry, folder), _ = builds("offset_1e5")
    hc = case("offset_1e5")
    d = read_asset_usd(folder / "offset_1e5.usd")
    hi, _ = load_mesh(folder.parent.parent / "in" / "offset_1e5.obj")
    lo = simplify(hi, DecimateOptions(hc.target)).mesh  # deterministic: the mesh run_asset exported
    assert np.array_equal(d["face_indices"], lo.faces)
    diag = lo.bbox_diagonal()
    exported = d["points"].astype(np.float64) + np.asarray(d["translate"])
    assert np.abs(d["points"]).max() <= 0.51 * diag  # small numbers in float32
    assert np.abs(exported - lo.positions).max() <= 1e-7 * diag
    assert np.abs(lo.positions.astype(np.float32) - lo.positions).max() >= 1e-4 * diag  # the control


def test_scaled_cases_build_assets_of_the_same_quality(builds):
    """Scale 1e-4 and 1e4 (not powers of two, so not bit-identical): the same budget and a Hausdorff
    error within a factor 2 of each other (before the fix, 1e-4 failed at [uv] and decimated 50x worse)."""
    (small, _), _ = builds("scale_1e-4")
    (large, _), _ = builds("scale_1e4")
    assert small["triangles"] == large["triangles"]
    hs, hl = (e["metrics"]["decimation"]["hausdorff_max"] for e in (small, large))
    assert 0.5 <= hs / hl <= 2.0, (hs, hl)


@settings(max_examples=12, deadline=None)
@given(st.integers(-96, 96))
def test_power_of_two_scales_give_bit_identical_stage_outputs(e):
    """Every stage that calls a scale-dependent library (pymeshlab, xatlas, Embree) scales to unit size
    first: 2^e times the mesh gives the same decimation, UVs, tangents and maps, bit for bit."""
    p, f = bumpy_sphere(2)
    out = []
    for s in (1.0, 2.0**e):
        hi, _ = clean_mesh(p * s, f)
        lo = simplify(hi, DecimateOptions(100, hausdorff_samples=5_000)).mesh
        cn = corner_normals(lo)
        layout = unwrap(lo.positions, lo.faces, cn.normals, UVOptions(32, PAD), cn.face_region)
        t = mikktspace_tangents(lo.positions[lo.faces], cn.normals, layout.corner_uvs)
        surface = LoPolySurface(lo.positions[lo.faces], cn.normals, layout.corner_uvs, t)
        with HiPolyScene(hi.positions, hi.faces, threads=1, processes=1) as scene:
            maps = bake_maps(surface, scene, corner_normals(hi).normals,
                             BakeOptions(32, 1, "ray", 0.02 * hi.bbox_diagonal(), PAD, EVERY_MAP, ao_rays=16,
                                         ao_distance=0.1 * hi.bbox_diagonal()),
                             hi_positions=hi.positions, hi_faces=hi.faces)
        out.append((lo.positions / s, cn.normals, layout.corner_uvs, t, maps.normal_tangent, maps.normal_object, maps.height / s,
                    maps.ao, maps.bent_normal, maps.thickness, maps.curvature))
    for a, b in zip(*out):
        assert np.array_equal(a, b)


# --------------------------------------------------------------------------- property-based

SOUP_UV_KINDS = ("random", "collapsed", "collinear", "mirrored")


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.floats(0.0, 180.0), st.sampled_from(SOUP_UV_KINDS),
       st.floats(-4.0, 4.0), st.floats(-1e5, 1e5))
def test_random_soups_through_normals_tangents_and_the_bake_encode(seed, n_tri, crease, uv_kind, log_scale, offset):
    """Any triangle list (duplicates, repeated indices, zero area) at any scale and offset:
    unit normals, valid frames, and a tangent-space encode that the shader's decode inverts."""
    rng = np.random.default_rng(seed)
    n_v = max(3, n_tri)
    p = rng.normal(size=(n_v, 3)) * 10.0**log_scale + offset
    p[rng.integers(0, n_v, max(1, n_v // 5))] = p[0]  # exact duplicates
    f = rng.integers(0, n_v, size=(n_tri, 3))
    degenerate = rng.random(n_tri) < 0.1
    f[degenerate, 1] = f[degenerate, 0]  # repeated indices
    cn = corner_normals(Mesh(p, f), NormalsOptions(crease))
    check_normals(cn.normals, UNIT_TOL_F64)
    uv = rng.uniform(-2.0, 3.0, size=(n_tri, 3, 2))
    if uv_kind == "collapsed":
        uv[rng.random(n_tri) < 0.5] = uv[0, 0]
    elif uv_kind == "collinear":
        uv[:, 2] = 2 * uv[:, 1] - uv[:, 0]
    elif uv_kind == "mirrored":
        uv[::2, :, 0] *= -1.0
    corners = p[f]
    tangents = mikktspace_tangents(corners, cn.normals, uv)
    check_frames(cn.normals, tangents, UNIT_TOL_F32)
    # the baker's encode through the per-corner shader basis, and the shader's decode
    T = tangents[..., :3].reshape(-1, 3)
    N = cn.normals.reshape(-1, 3)
    T, B, N = tangent_basis(T, N, tangents[..., 3].reshape(-1))
    target = rng.normal(size=T.shape)
    target /= np.linalg.norm(target, axis=1, keepdims=True)
    enc = encode_tangent_space(target, T, B, N)
    check_normals(enc, UNIT_TOL_F64)
    assert angle(decode_tangent_space(enc, T, B, N), target).max() <= 1e-9


TRANSFORM_BASE = bumpy_sphere(2)


@settings(max_examples=60, deadline=None)
@given(st.floats(-4.0, 4.0), st.tuples(*[st.floats(-1e5, 1e5)] * 3))
def test_scale_and_offset_leave_normals_and_tangents_unchanged(log_scale, offset):
    """p -> s p + o with s in [1e-4, 1e4], |o| <= 1e5: the same normals, hard edges, tangents and
    signs, within the rounding of the transformed coordinates (module docstring)."""
    p, f = TRANSFORM_BASE
    s, o = 10.0**log_scale, np.asarray(offset)
    uv = np.stack([p[..., 0] * 0.4 + 0.5, p[..., 1] * 0.4 + 0.5], axis=-1)[f]  # planar: both signs occur
    q = p * s + o
    n0, n1 = corner_normals(Mesh(p, f)), corner_normals(Mesh(q, f))
    t0 = mikktspace_tangents(p[f], n0.normals, uv)
    t1 = mikktspace_tangents(q[f], n1.normals, uv)
    h = np.linalg.norm(p[f[:, 1]] - p[f[:, 0]], axis=1).min()
    bound = TRANSFORM_K * np.finfo(float).eps * (np.abs(o).max() / s + 1.0) / h
    assert np.array_equal(n0.hard_edges, n1.hard_edges)
    assert angle(n0.normals, n1.normals).max() <= bound
    assert angle(t0[..., :3], t1[..., :3]).max() <= bound
    assert np.array_equal(t0[..., 3], t1[..., 3])
    check_frames(n1.normals, t1, UNIT_TOL_F32)


# --------------------------------------------------------------------------- height ranges


def _flat_baked(height):
    res = height.shape[0]
    coverage = np.ones((res, res), bool)
    return BakedMaps(None, None, height, coverage, np.zeros((res, res), bool),
                     {"height_min": float(height.min()), "height_max": float(height.max())})


def test_flat_height_map_has_scale_zero_and_no_division_by_zero(tmp_path):
    from pipeline.export.textures import write_maps

    s = settings_for(case("single_triangle"), bake_mode="closest", maps=("height",), effects=())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            textures, _ = write_maps(tmp_path, "flat", _flat_baked(np.full((16, 16), 0.25)), None, s)
    assert textures["height_scale"] == 0.0 and textures["height_bias"] == 0.25
    png = read_image(tmp_path / textures["height_map"])
    assert np.isfinite(png).all() and (png == 0.0).all()
    assert (read_image(tmp_path / "flat_height.exr") == 0.25).all()


def test_full_range_height_map_uses_every_code_and_round_trips(tmp_path):
    from pipeline.export.textures import write_maps

    h = np.linspace(-0.3, 0.7, 64 * 64).reshape(64, 64)
    s = settings_for(case("single_triangle"), bake_mode="closest", maps=("height",), effects=())
    textures, _ = write_maps(tmp_path, "ramp", _flat_baked(h), None, s)
    png = read_image(tmp_path / textures["height_map"])[..., 0].astype(np.float64)
    assert png.min() == 0.0 and png.max() == 1.0
    decoded = png * textures["height_scale"] + textures["height_bias"]
    assert np.abs(decoded - h).max() <= 0.5 / 65535 * textures["height_scale"] + 1e-12


def test_flat_input_bakes_a_finite_height_map(builds):
    """A single flat triangle: lo == hi, so heights are float noise around 0 — finite, tiny scale."""
    (entry, folder), _ = builds("single_triangle")
    d = read_asset_usd(folder / "single_triangle.usd")
    assert 0.0 <= d["height_scale"] <= 1e-6 and abs(d["height_bias"]) <= 1e-6


# --------------------------------------------------------------------------- renderer at grazing angles

SLAB = ((-2.0, -0.1, -2.0), (2.0, 0.1, 2.0))
BLOCK = ((-0.3, 0.1, -0.3), (0.3, 0.7, 0.3))


def slab_with_block():
    return flat_box(SLAB, BLOCK)


def test_grazing_view_and_light_directions_give_no_nan_pixels(renderer):
    """Eye in the plane of the slab's top face, lights in that plane and 0.5 deg above it, every
    shader variant: no NaN or Inf anywhere (safeNormalize fallbacks, PARALLAX_MIN_COS, range 0)."""
    mesh = slab_with_block()
    flat_nm = np.tile(np.array([0.5, 0.5, 1.0], np.float32), (8, 8, 1))
    ramp = np.linspace(0.0, 1.0, 64, dtype=np.float32)[None, :].repeat(64, 0)
    materials = {
        "flat_height": Material(normal_map=flat_nm, height_map=np.zeros((8, 8), np.float32), height_scale=0.0,
                                height_bias=0.0),
        "full_range": Material(normal_map=flat_nm, height_map=ramp, height_scale=0.05, height_bias=-0.05),
    }
    lights = [Light(direction=(1.0, 0.0, 0.0), casts_shadows=True),  # exactly in the top face's plane
              Light.from_angles(30.0, 0.5, casts_shadows=True)]
    cameras = [
        Camera(eye=(-6.0, 0.1, 0.3), target=(6.0, 0.1, 0.0), near=0.1, far=30.0),  # view ray in the top plane
        Camera.frame_bbox(np.array(SLAB[0]), np.array(BLOCK[1]), 20.0, 0.5),
    ]
    variants = [
        Effects(shading="constant"), Effects(shading="flat"), Effects(shading="gouraud"),
        Effects(normal_map="tangent", shadows=True, shadow_resolution=512),
        Effects(normal_map="tangent", parallax="offset"),
        Effects(normal_map="tangent", parallax="pom", parallax_self_shadow=True, shadows=True, shadow_resolution=512),
        Effects(parallax="steep", parallax_self_shadow=True, debug_view="shadow", shadows=True, shadow_resolution=512),
        Effects(normal_map="tangent", debug_view="normals"), Effects(debug_view="tangents"),
    ]
    for mat in materials.values():
        for cam in cameras:
            for eff in variants:
                draw(renderer, mesh, mat, cam, lights, eff, size=(96, 96))


def test_no_shadow_acne_on_a_flat_ground_lit_at_89_degrees(renderer):
    """A slab lit 89 degrees from its normal (1 deg above the horizon) casts onto itself without acne:
    every top-face and ground pixel whose path to the light is clear is fully lit, while the
    block standing on it still casts its 34-unit shadow (the bias does not erase it)."""
    mesh = slab_with_block()
    light = Light.from_angles(0.0, 1.0, casts_shadows=True)  # towards +Z, 1 deg up
    cam = Camera.frame_bbox(np.array([-3.0, -0.1, -3.0]), np.array([3.0, 0.7, 3.0]), 35.0, 55.0)
    eff = Effects(shadows=True, shadow_resolution=1024, debug_view="shadow")
    res = draw(renderer, mesh, Material(), cam, [light], eff, size=(256, 256), ground_offset=0.5)
    world = world_positions(res.depth, cam)
    d = np.asarray(light.direction)

    def blocked(points, grow):
        lo, hi = np.asarray(BLOCK[0]) - grow, np.asarray(BLOCK[1]) + grow
        lo[1] = BLOCK[0][1] - max(grow, 0.0)  # the block stands on the slab: keep its base
        with np.errstate(divide="ignore", invalid="ignore"):
            t0, t1 = (lo - points) / d, (hi - points) / d
        tmin = np.nanmax(np.minimum(t0, t1), axis=-1)
        tmax = np.nanmin(np.maximum(t0, t1), axis=-1)
        return tmax >= np.maximum(tmin, 0.0)

    top = res.mask & (np.abs(world[..., 1] - SLAB[1][1]) < 1e-3) & (np.abs(world[..., 0]) < 1.9) & (np.abs(world[..., 2]) < 1.9)
    ground = (res.ground > 0.5) & np.isfinite(world).all(axis=-1)
    vis = res.color[..., 0]
    for region, name in ((top, "slab top"), (ground, "ground")):
        clear = region & ~blocked(world, 0.08)
        assert clear.sum() > 500, name
        assert vis[clear].min() > 0.98, f"acne on the {name}: {int((vis[clear] <= 0.98).sum())} of {int(clear.sum())} texels"
    deep = top & blocked(world, -0.08)
    assert deep.sum() > 200 and vis[deep].max() < 0.02, "the block's shadow on the slab was biased away"


# --------------------------------------------------------------------------- cube maps on edges and corners


def edge_and_corner_directions():
    """All 26 directions of {-1, 0, 1}^3 (6 face centres, 12 edge midpoints, 8 corners), nudged by
    +-1e-12 off each edge/corner, and scaled by 1e-300 and 1e300 (any length > 0 is valid)."""
    g = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)], float)
    rng = np.random.default_rng(7)
    nudged = g + rng.choice([-1e-12, 1e-12], size=g.shape)
    return np.concatenate([g, nudged, g * 1e-300, g * 1e300])


def robust_unit(d):
    """Unit vectors of directions of any magnitude (scaled by their largest component first)."""
    u = d / np.abs(d).max(axis=1, keepdims=True)
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def test_cube_map_addressing_on_edges_and_corners():
    d = edge_and_corner_directions()
    unit = robust_unit(d)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        face, s, t, valid = cm.direction_to_face(d)
        back = cm.face_to_direction(face, s, t)
    assert valid.all()
    assert ((0 <= face) & (face <= 5)).all() and (s >= 0).all() and (s <= 1).all() and (t >= 0).all() and (t <= 1).all()
    assert np.isfinite(back).all()
    assert angle(back, unit).max() <= 1e-11  # the inverse maps each edge / corner direction back onto itself
    # tie rule (module comment): X over Y over Z, sign of that component
    assert tuple(cm.direction_to_face(np.array([[1.0, 1.0, 0.0], [0.0, -1.0, -1.0], [-1.0, 1.0, 1.0]]))[0]) == (0, 3, 1)


def test_cube_map_lookups_are_continuous_across_edges_and_corners():
    """A cube map of the direction field itself: every lookup at and beside an edge or corner returns
    nearly that direction (bilinear across faces) and the two sides of an edge agree."""
    n = 16
    faces = cm.texel_directions(n)
    d = edge_and_corner_directions()
    exact = robust_unit(d)
    for filt, tol in (("bilinear", 2.0), ("nearest", 1.5)):
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            value, valid = cm.sample_cube(faces, d, filter=filt)
        assert valid.all() and np.isfinite(value).all()
        # within tol texels (a texel spans up to (pi / 2) / n rad at a face centre)
        assert angle(value, exact).max() <= tol * (math.pi / 2) / n, filt
    a, _ = cm.sample_cube(faces, d[:26], filter="bilinear")
    b, _ = cm.sample_cube(faces, d[26:52], filter="bilinear")
    corner = (d[:26] != 0).all(axis=1)
    # 1e-12 apart on either side of an edge: seamless; at a corner the padded texel comes from one
    # of the three faces (pipeline/environment/cubemap.py pad_faces), so the sides may differ by up to a texel
    assert np.abs(a - b)[~corner].max() <= 1e-6
    assert angle(a[corner], b[corner]).max() <= (math.pi / 2) / n


def test_cube_map_lookups_of_invalid_directions_are_zero_not_nan():
    bad = np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 0.0], [np.inf, 0.0, 0.0], [1.0, -np.inf, 2.0]])
    faces = cm.texel_directions(8)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        face, s, t, valid = cm.direction_to_face(bad)
        value, valid2 = cm.sample_cube(faces, bad)
        u, v, valid3 = cm.direction_to_latlong(bad)
    assert not valid.any() and not valid2.any() and not valid3.any()
    assert (value == 0.0).all() and np.isfinite(s).all() and np.isfinite(t).all()
    assert np.isfinite(u).all() and np.isfinite(v).all()


def test_latlong_poles_and_seam_are_finite():
    d = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1e-15, 0.0, -1.0], [-1e-15, 0.0, -1.0]])
    img = cm.latlong_directions(8)
    value, valid = cm.sample_latlong(img, d)
    assert valid.all() and np.isfinite(value).all()
    u, v, _ = cm.direction_to_latlong(d)
    assert ((0 <= u) & (u <= 1) & (0 <= v) & (v <= 1)).all()
    assert np.abs(value[3] - value[4]).max() <= 0.05  # either side of the seam: wrap, not a jump
