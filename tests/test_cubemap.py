"""Cube maps: GL addressing, Embree bake, seams, latlong, glossy levels, and the build stage."""
import json
import math

import numpy as np
import pytest

from pipeline.environment import cubemap as cm
from pipeline.scene import Light

# The GL spec's table 8.19 written out independently of pipeline.environment.cubemap: for each face the
# direction (as a function of sc, tc in [-1, 1]) that the face's (s, t) addresses.
GL_SPEC = {
    0: lambda sc, tc: (1.0, -tc, -sc),   # +X: sc = -rz, tc = -ry
    1: lambda sc, tc: (-1.0, -tc, sc),   # -X: sc = +rz, tc = -ry
    2: lambda sc, tc: (sc, 1.0, tc),     # +Y: sc = +rx, tc = +rz
    3: lambda sc, tc: (sc, -1.0, -tc),   # -Y: sc = +rx, tc = -rz
    4: lambda sc, tc: (sc, -tc, 1.0),    # +Z: sc = +rx, tc = -ry
    5: lambda sc, tc: (-sc, -tc, -1.0),  # -Z: sc = -rx, tc = -ry
}
AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def direction_colour(d):
    """The test environment: colour = direction * 0.5 + 0.5 (each axis its own colour)."""
    return np.asarray(d, float) * 0.5 + 0.5


def wavy(d):
    """A smooth but non-linear environment."""
    d = np.asarray(d, float)
    return np.stack([0.5 + 0.4 * np.sin(3 * d[..., 0] + d[..., 1]), 0.5 + 0.4 * d[..., 1] * d[..., 2],
                     0.5 + 0.3 * np.cos(2 * d[..., 2] - d[..., 0])], axis=-1)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_directions(n, seed=0):
    return unit(np.random.default_rng(seed).normal(size=(n, 3)))


# ------------------------------------------------------------------ addressing


def test_texel_directions_follow_the_gl_table_and_match_the_validator():
    from validator.scene import cube_face_directions

    n = 8
    d = cm.texel_directions(n)
    c = (np.arange(n) + 0.5) / n * 2 - 1
    for face, f in GL_SPEC.items():
        for row in range(n):
            for col in range(n):
                want = unit(f(c[col], c[row]))  # col = s (sc), row = t (tc)
                assert np.allclose(d[face, row, col], want, atol=1e-12), (face, row, col)
    assert np.allclose(d, cube_face_directions(n), atol=1e-12)


def test_direction_to_face_inverts_texel_directions():
    for n in (1, 2, 7, 16):
        d = cm.texel_directions(n) * 3.7  # length does not matter
        face, s, t, valid = cm.direction_to_face(d)
        assert valid.all()
        assert (face == np.arange(6)[:, None, None]).all()
        c = (np.arange(n) + 0.5) / n
        assert np.allclose(s, c[None, None, :]) and np.allclose(t, c[None, :, None])


def test_edge_and_corner_directions_map_deterministically():
    # ties: X before Y before Z, sign of the chosen component
    cases = {
        (1, 1, 0): (0, 0.5, 0.0), (1, -1, 0): (0, 0.5, 1.0), (-1, 1, 0): (1, 0.5, 0.0),
        (0, 1, 1): (2, 0.5, 1.0), (0, 1, -1): (2, 0.5, 0.0), (0, -1, -1): (3, 0.5, 1.0),
        (1, 0, 1): (0, 0.0, 0.5), (-1, 0, -1): (1, 0.0, 0.5), (1, 1, 1): (0, 0.0, 0.0),
        (-1, -1, -1): (1, 0.0, 1.0), (2.5, 2.5, -2.5): (0, 1.0, 0.0), (0, -0.0, 1): (4, 0.5, 0.5),
        (0, 0, -1): (5, 0.5, 0.5), (-0.0, 1, 0): (2, 0.5, 0.5),
    }
    dirs = np.array(list(cases), float)
    for _ in range(2):  # the same answer every time
        face, s, t, valid = cm.direction_to_face(dirs)
        assert valid.all()
        for i, (f, ss, tt) in enumerate(cases.values()):
            assert (face[i], s[i], t[i]) == (f, ss, tt), dirs[i]
    # an edge direction lands in the edge texel of its face, whatever the resolution
    faces = np.zeros((6, 4, 4, 1))
    faces[0, 0, :, 0] = 1.0  # +X, row t = 0 (the +Y edge)
    v, ok = cm.sample_cube(faces, np.array([[1.0, 1.0, 0.3]]), filter="nearest")
    assert ok.all() and v[0, 0] == 1.0


def test_nan_and_zero_directions_are_masked_never_nan():
    bad = np.array([[0, 0, 0], [np.nan, 0, 1], [np.inf, 0, 0], [1, -np.inf, 0], [-0.0, 0.0, -0.0]])
    good = np.array([[0, 0, 1e-300], [1e300, 1e300, 0]])
    d = np.concatenate([bad, good])
    face, s, t, valid = cm.direction_to_face(d)
    assert valid.tolist() == [False] * 5 + [True] * 2
    assert np.isfinite(s).all() and np.isfinite(t).all() and face.min() >= 0
    faces = np.ones((6, 4, 4, 3))
    for filt in ("nearest", "bilinear"):
        v, ok = cm.sample_cube(faces, d, filter=filt)
        assert (ok == valid).all() and np.isfinite(v).all()
        assert (v[~valid] == 0).all() and np.allclose(v[valid], 1)
    v, ok = cm.sample_latlong(np.ones((4, 8, 3)), d)
    assert (ok == [False] * 5 + [True] * 2).all() and (v[~ok] == 0).all() and np.isfinite(v).all()


# ------------------------------------------------------------------ bake


def test_direction_coloured_environment_round_trips_through_bake_and_lookup():
    n = 32
    bake = cm.bake_cubemap(None, (0, 0, 0), n, direction_colour, supersample=1)
    assert bake.faces.shape == (6, n, n, 3) and bake.rays == 6 * n * n and bake.hit_fraction == 0
    for face in range(6):
        # each face's centre shows its own axis colour
        centre, _ = cm.sample_cube(bake.faces, AXES[face][None])
        assert np.abs(centre[0] - direction_colour(AXES[face])).max() < 2e-3, face
        # orientation: texel (row, col) = (0, 0) / (0, n-1) / (n-1, 0) look where the GL table says
        for row, col in ((0, 0), (0, n - 1), (n - 1, 0), (n - 1, n - 1)):
            sc = (col + 0.5) / n * 2 - 1
            tc = (row + 0.5) / n * 2 - 1
            want = direction_colour(unit(GL_SPEC[face](sc, tc)))
            assert np.allclose(bake.faces[face, row, col], want, atol=1e-12), (face, row, col)
    d = random_directions(20000)
    got, ok = cm.sample_cube(bake.faces, d)
    assert ok.all() and np.abs(got - direction_colour(d)).max() < 5e-3  # linear env: bilinear error only


def seam_metric(faces):
    """(max jump across any shared face edge) / (max step between neighbouring texels inside a face).

    Every edge texel is compared with the texel on the other side of its edge: the texel
    containing the centre of the virtual texel one step beyond the edge.
    """
    n = faces.shape[1]
    c = (np.arange(n) + 0.5) / n
    out = -0.5 / n
    jumps = []
    for face in range(6):
        for s, t, rows, cols in (
            (np.full(n, out), c, np.arange(n), np.zeros(n, int)),
            (np.full(n, 1 - out), c, np.arange(n), np.full(n, n - 1)),
            (c, np.full(n, out), np.zeros(n, int), np.arange(n)),
            (c, np.full(n, 1 - out), np.full(n, n - 1), np.arange(n)),
        ):
            across, _ = cm.sample_cube(faces, cm.face_to_direction(np.full(n, face), s, t), filter="nearest")
            jumps.append(np.abs(faces[face, rows, cols] - across).max())
    interior = max(np.abs(np.diff(faces, axis=1)).max(), np.abs(np.diff(faces, axis=2)).max())
    return max(jumps) / interior


# A seam is no worse than the steepest step inside a face: for a smooth environment the two
# texel centres either side of an edge are closer (in angle) than neighbours at a face centre.
SEAM_RATIO_MAX = 1.0


def test_no_seams_across_any_shared_edge_and_a_flipped_face_is_caught():
    bake = cm.bake_cubemap(None, (0, 0, 0), 32, wavy)
    assert seam_metric(bake.faces) < SEAM_RATIO_MAX
    for level in cm.prefilter_glossy(bake.faces)[1:4]:
        assert seam_metric(level) < SEAM_RATIO_MAX
    broken = bake.faces.copy()
    broken[2] = broken[2, ::-1]  # +Y upside down
    assert seam_metric(broken) > 5


def test_latlong_and_cube_agree_in_every_direction():
    n = 32
    bake = cm.bake_cubemap(None, (0, 0, 0), n, wavy)
    ll = cm.cube_to_latlong(bake.faces)
    assert ll.shape == (2 * n, 4 * n, 3)
    d = np.concatenate([random_directions(20000, 3), AXES, unit([[1, 1, 1], [-1, 1, 0], [0, -1, 1]])])
    from_cube, ok1 = cm.sample_cube(bake.faces, d)
    from_ll, ok2 = cm.sample_latlong(ll, d)
    assert ok1.all() and ok2.all()
    # both are bilinear reconstructions of the same smooth field at ~(pi/2)/N spacing
    assert np.abs(from_cube - from_ll).max() < 0.01
    assert np.abs(from_ll - wavy(d)).max() < 0.015


def test_latlong_follows_the_openexr_convention():
    ll = cm.latlong_directions(4)
    assert ll.shape == (4, 8, 3)
    assert (ll[0, :, 1] > 0.9).all() and (ll[-1, :, 1] < -0.9).all()  # +Y on top
    row = cm.latlong_directions(64)[32]  # just below the equator
    w = row.shape[0]
    assert row[w // 2][2] > 0.99 and abs(row[w // 2][0]) < 0.1  # centre column: +Z (longitude 0)
    assert row[w // 4][0] > 0.99  # a quarter in: +X (longitude pi/2)
    assert row[0][2] < -0.99  # left edge: -Z (longitude +pi)


def test_glossy_levels_preserve_energy_smooth_out_and_match_the_validator_lod():
    from validator.scene import environment_lod

    n = 32
    d = cm.texel_directions(n)
    rng = np.random.default_rng(1)
    env0 = 0.2 + 0.1 * d[..., 0:1] * np.ones(3)
    for _ in range(6):  # bright blobs on a smooth sky: high variance
        c = unit(rng.normal(size=3))
        env0 = env0 + 3.0 * np.exp(-(1 - d @ c) / 0.002)[..., None] * np.array([1, 0.5, 0.2])
    levels = cm.prefilter_glossy(env0)
    assert [lv.shape[1] for lv in levels] == [32, 16, 8, 4, 2] == [n >> i for i in range(cm.glossy_level_count(n))]
    mean0 = cm.solid_angle_mean(env0)
    var = [cm.solid_angle_variance(lv).sum() for lv in levels]
    for L, lv in enumerate(levels):
        assert np.allclose(cm.solid_angle_mean(lv), mean0, rtol=0.01), L  # energy within 1 %
        assert abs(environment_lod(cm.phong_exponent(L, n), n, len(levels)) - L) < 1e-9
    assert all(b < a for a, b in zip(var, var[1:])), var  # every level smoother than the one before
    # each level is the Phong convolution of level 0 (brute force over all level-0 texels)
    w = np.broadcast_to(cm.texel_solid_angles(n), (6, n, n)).reshape(-1)
    src, sd = env0.reshape(-1, 3), d.reshape(-1, 3)
    for L in range(1, len(levels)):
        k = np.clip(cm.texel_directions(n >> L).reshape(-1, 3) @ sd.T, 0, None) ** cm.phong_exponent(L, n) * w
        ref = (k @ src) / k.sum(axis=1, keepdims=True)
        # box-filtered source + a 288-sample quadrature: within 8 % of the peak (measured <= 5.3 %)
        assert np.abs(levels[L].reshape(-1, 3) - ref).max() < 0.08 * ref.max(), L
    # a constant environment stays exactly constant
    flat = cm.prefilter_glossy(np.full((6, 16, 16, 3), 0.37))
    assert all(np.allclose(lv, 0.37, atol=1e-12) for lv in flat)
    # the chain is what the validator's Material takes
    from validator.scene import Material

    assert len(Material(environment=levels).environment) == len(levels)


def test_texel_solid_angles_cover_the_sphere():
    for n in (1, 3, 16):
        assert abs(6 * cm.texel_solid_angles(n).sum() - 4 * math.pi) < 1e-12


def test_bake_through_embree_shades_ground_with_sun_and_shadow():
    from pipeline.compute.queries import HiPolyScene
    from pipeline.environment.placement import ground_quad
    from pipeline.scene import Ground

    gp, gf = ground_quad((-1, 0, -1), (1, 2, 1), Ground(half_size=10.0))  # ground y = 0, probe at y = 1
    geometry = cm.SceneGeometry.from_meshes([(gp, gf, (0.5, 0.4, 0.3))])
    # an occluder that only casts shadows (like the asset itself): a box above x ~ 2
    bp = np.array([[x, y, z] for x in (1.5, 2.5) for y in (2.0, 3.0) for z in (-0.5, 0.5)])
    bf = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                   [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    sky = cm.SkyGradient(intensity=1.0)
    sun = Light(direction=(0.0, 1.0, 0.0), color=(1.0, 1.0, 1.0), intensity=2.0, casts_shadows=True)
    ambient = cm.hemisphere_ambient(sky)
    n = 32
    with HiPolyScene(geometry.positions, geometry.faces) as around, HiPolyScene(bp, bf) as own:
        bake = cm.bake_cubemap(around, (0.0, 1.0, 0.0), n, sky, geometry=geometry, lights=[sun],
                               occluders=(around, own), supersample=1)
        assert bake.shadow_rays > 0
        assert 0.4 < bake.hit_fraction <= 0.5  # the lower hemisphere, minus the ground beyond its edge
        lit = np.array([0.5, 0.4, 0.3]) * (ambient + 2.0)
        shadowed = np.array([0.5, 0.4, 0.3]) * ambient
        for target, want in (((-2.0, 0.0, 0.0), lit), ((2.0, 0.0, 0.0), shadowed), ((0.0, 0.0, 0.0), lit)):
            got, _ = cm.sample_cube(bake.faces, np.subtract(target, (0.0, 1.0, 0.0))[None], filter="nearest")
            assert np.allclose(got[0], want, atol=1e-9), (target, got, want)
        up, _ = cm.sample_cube(bake.faces, np.array([[0.0, 1.0, 0.0]]))
        assert np.allclose(up[0], sky(np.array([[0.0, 1.0, 0.0]]))[0], atol=0.01)  # misses see the sky
        # the shadow-only occluder is invisible to the probe: looking at it shows the sky
        at_box, _ = cm.sample_cube(bake.faces, np.array([[2.0, 1.5, 0.0]]), filter="nearest")
        assert np.allclose(at_box[0], sky(unit([[2.0, 1.5, 0.0]]))[0], atol=0.02)
        again = cm.bake_cubemap(around, (0.0, 1.0, 0.0), n, sky, geometry=geometry, lights=[sun],
                                occluders=(around, own), supersample=1)
    assert np.array_equal(again.faces, bake.faces)  # deterministic


def test_latlong_environment_is_seen_through_the_cube():
    ll = wavy(cm.latlong_directions(64))
    env = cm.LatlongEnvironment(ll, intensity=2.0)
    bake = cm.bake_cubemap(None, (0, 0, 0), 32, env)
    d = random_directions(2000, 5)
    got, _ = cm.sample_cube(bake.faces, d)
    assert np.abs(got - 2.0 * wavy(d)).max() < 0.03


# ------------------------------------------------------------------ build stage


@pytest.fixture()
def ball():
    from tests.shapes import icosphere

    return icosphere(3)


def settings_for(reflectivity, reflections="auto", resolution=16):
    from dataclasses import replace

    from pipeline.config import AssetSettings, merge

    s = merge(AssetSettings(), {}, {"reflectivity": reflectivity})
    return replace(s, scene=replace(s.scene, reflections=reflections, cubemap_resolution=resolution))


@pytest.mark.parametrize("reflectivity, reflections, baked, words", [
    (0.0, "auto", False, "not reflective"),
    (0.5, "never", False, "'never'"),
    (0.0, "always", True, "'always'"),
    (0.5, "auto", True, "reflectivity 0.5"),
])
def test_cubemap_only_where_the_scene_needs_reflections(tmp_path, ball, reflectivity, reflections, baked, words):
    from pipeline.environment.reflections import EnvironmentOptions, bake_asset_environment

    env_map, entry, scene = bake_asset_environment(tmp_path, "ball", ball,
                                                  EnvironmentOptions.from_settings(settings_for(reflectivity, reflections)))
    assert entry["baked"] is baked and words in entry["reason"]
    assert set(scene) >= {"lights", "ground", "environment"}
    files = sorted(p.name for p in tmp_path.iterdir())
    if not baked:
        assert env_map is None and files == []
        return
    levels = cm.glossy_level_count(16)
    assert env_map == "ball_env_latlong.exr"
    assert len(files) == 6 * levels + 1 and "ball_env_px.exr" in files and f"ball_env_mip{levels - 1}_nz.exr" in files
    assert [lv["size"] for lv in entry["levels"]] == [16 >> L for L in range(levels)]
    json.dumps(entry)  # manifest-ready
    from pipeline.export.images import read_image

    px = read_image(tmp_path / "ball_env_px.exr")
    assert px.shape == (16, 16, 3) and np.isfinite(px).all()
    ll = read_image(tmp_path / env_map)
    assert ll.shape == (32, 64, 3)


def test_run_asset_writes_the_dome_light_and_records_the_scene(tmp_path):
    from dataclasses import replace

    from pipeline.config import AssetJob, AssetSettings, merge
    from pipeline.export.usd import read_asset_usd, validate_usd
    from pipeline.run.build import run_asset
    from tests.shapes import icosphere, write_obj

    write_obj(tmp_path / "ball.obj", icosphere(3))
    s = merge(AssetSettings(), {"target_triangles": 200, "map_resolution": 64}, {"reflectivity": 0.8})
    s = replace(s, scene=replace(s.scene, cubemap_resolution=16))
    entry = run_asset(AssetJob("ball", tmp_path / "ball.obj", s), tmp_path / "out")
    assert entry["status"] == "ok", entry.get("error")
    assert entry["environment"]["baked"] and "cubemap" in entry["timings"]
    light = entry["scene"]["lights"][0]
    assert set(light) == {"type", "direction", "position", "color", "intensity", "casts_shadows"}
    usd = tmp_path / "out" / "ball" / "ball.usd"
    assert validate_usd(usd) == []
    env = read_asset_usd(usd)["environment"]
    assert env["format"] == "latlong" and env["file"] == "./ball_env_latlong.exr" and env["resolved"]


def test_cubemap_with_the_assets_shared_scene_is_the_same(tmp_path, ball):
    # run_asset may hand bake_asset_environment the hi-poly's scene it built once (bake.BakeHiPoly):
    # the same surface in another face order casts the same shadows
    from pipeline.bake.maps import prepare_hi_poly
    from pipeline.environment.reflections import EnvironmentOptions, bake_asset_environment
    from pipeline.export.images import read_image

    s = EnvironmentOptions.from_settings(settings_for(0.5, "auto"))
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    bake_asset_environment(tmp_path / "a", "ball", ball, s)
    with prepare_hi_poly(ball.positions, ball.faces, 40.0, 2, 1) as shared:
        bake_asset_environment(tmp_path / "b", "ball", ball, s, hi_scene=shared.scene)
        shared.scene.cast(np.zeros((1, 3)), np.array([[1.0, 0, 0]]))  # left open, still usable
    for name in sorted(p.name for p in (tmp_path / "a").iterdir()):
        a, b = read_image(tmp_path / "a" / name), read_image(tmp_path / "b" / name)
        assert np.allclose(a, b, rtol=0, atol=1e-6), name
