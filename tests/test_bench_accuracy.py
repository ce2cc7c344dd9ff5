"""``lopoly bench accuracy``: the colour section's error function on cases with a known answer,
re-measuring some sections keeps the others' results, and the presets' ao_rays are points of the
measured AO front (benchmarks/results/accuracy.csv)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lopoly.bench import bench_accuracy as A
from pipeline.bake.maps import BakeOptions, bake_maps, prepare_hi_poly

RESULTS_CSV = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "accuracy.csv"


def affine_field(x, z):
    """Linear RGB, affine in x and z, inside (0, 1) over the sheet: vertex colours reproduce it exactly."""
    return np.stack([0.1 + 0.8 * x, 0.9 - 0.7 * z, 0.25 + 0.2 * x - 0.1 * z], -1)


def truth(p):
    return affine_field(p[:, 0], p[:, 2])


@pytest.fixture(scope="module")
def affine_bake():
    hi, look = A.colour_sheet(24, affine_field)
    surface = A.flat_square()
    with prepare_hi_poly(hi.positions, hi.faces, 60.0, 2, 1, look) as h:
        opts = BakeOptions(32, 1, "ray", A.COLOUR_CAGE * h.bbox_diagonal, 2, ("base_color",))
        out = bake_maps(surface, h.scene, h.normals, opts, appearance=h.appearance)
    return surface, out


def test_an_affine_colour_field_is_reproduced_to_float_precision_at_one_sample(affine_bake):
    surface, out = affine_bake
    e = A.colour_errors(surface, out.base_color, out.coverage, truth, points=4000)
    for key in ("colour_mean_abs", "colour_p99_abs", "texel_centre_mean_abs", "texel_average_mean_abs"):
        assert e[key] < 1e-6, (key, e[key])  # float32 texels of values below 1
    # only the outer half-texel ring (bilinear taps outside the 32² map) is left out
    assert 0.9 * 4000 < e["points_judged"] < 4000


def test_colour_errors_are_the_mean_absolute_difference_over_the_channels(affine_bake):
    surface, out = affine_bake
    shifted = out.base_color.copy()
    shifted[..., 0] += 0.03  # red too bright by 0.03 everywhere, green and blue exact
    e = A.colour_errors(surface, shifted, out.coverage, truth, points=4000)
    for key in ("colour_mean_abs", "texel_centre_mean_abs", "texel_average_mean_abs"):
        assert e[key] == pytest.approx(0.01, abs=1e-6), key
    # a field the map cannot hold between its texels: the sampled error grows, the centres stay exact
    wavy = lambda p: truth(p) + 0.05 * np.sin(2 * np.pi * 16 * p[:, :1])  # noqa: E731 (period of two texels)
    e = A.colour_errors(surface, out.base_color + 0.05 * np.sin(2 * np.pi * 16 * _centres_x(32))[..., None],
                        out.coverage, wavy, points=4000)
    assert e["texel_centre_mean_abs"] < 1e-6
    # bilinear between texel centres of alternating sign against the sine: 0.05 * mean |cos(pi s) - (1 - 2 s)|
    assert e["colour_mean_abs"] == pytest.approx(0.05 * 2 * (1 / np.pi - 0.25), rel=0.1)


def _centres_x(res: int) -> np.ndarray:
    """(res, res) x of each texel centre of the flat square (uv = (x, 1 - z))."""
    return np.broadcast_to((np.arange(res) + 0.5) / res, (res, res))


def _row(knob, subject, value, t, err, series="s"):
    return A.Row(knob, subject, series, value, t, 1, "m", err, {})


def test_re_measuring_sections_keeps_every_other_sections_rows_and_notes():
    old = [_row("target_triangles", "armadillo", 500, 1.0, 3.0), _row("ao_rays", "armadillo", 4, 0.1, 0.08),
           _row("map_resolution", "sphere", 64, 0.1, 2.0), _row("map_resolution", "armadillo", 512, 0.1, 0.9),
           _row("ao_rays", "armadillo", 16, 0.2, 0.03), _row("shadow_resolution", "armadillo", 512, 0.03, 0.05)]
    new = [_row("ao_rays", "armadillo", 4, 0.12, 0.081), _row("colour_transfer", "sheet", 256, 0.1, 1e-4)]
    meta = dict(header=dict(command="lopoly bench accuracy", date="d0"), notes=["ao: old ref", "shadows: band"])
    head = dict(command="lopoly bench accuracy --only ao colour", machine="m", elapsed=5.0, date="d1")
    rows, notes, header = A.merge_run(old, meta, new, ["ao: new ref"], head, ["ao", "colour"])
    assert [r for r in rows if A.section_of(r) not in ("ao", "colour")] == [old[0], old[2], old[3], old[5]]
    assert [r for r in rows if A.section_of(r) in ("ao", "colour")] == new
    assert rows.index(new[0]) == 1  # where the section's old rows were
    assert notes == ["shadows: band", "ao: new ref"]
    assert header["command"] == "lopoly bench accuracy" and header["updates"][-1]["sections"] == ["ao", "colour"]
    # the same sections again: one update entry for them, not two
    _, _, again = A.merge_run(rows, dict(header=header, notes=notes), new, [], head, ["ao", "colour"])
    assert len(again["updates"]) == 1


def test_every_row_of_the_results_belongs_to_a_section():
    rows = A.read_csv(RESULTS_CSV)
    assert {A.section_of(r) for r in rows} <= set(A.SECTIONS)


def test_preset_ao_rays_are_points_of_the_measured_ao_front():
    from pipeline.config import check_presets
    from pipeline.presets import PRESET_NAMES, PRESETS

    check_presets()
    rows = [r for r in A.read_csv(RESULTS_CSV) if r.knob == "ao_rays"]
    chosen = [PRESETS[name]["ao_rays"] for name in PRESET_NAMES]
    assert chosen == sorted(set(chosen))  # more rays from draft to final
    for value in chosen:
        hit = [r for r in rows if r.value == value]
        assert hit, f"ao_rays = {value} was not measured (rerun lopoly bench accuracy --only ao)"
        assert A.on_front(rows, hit[0]), f"ao_rays = {value} is not on the measured AO front"


def test_the_sheets_own_colour_is_what_a_one_sample_bake_reads():
    # a field the sheet's 12 x 12 cells cannot hold linearly: the interpolant differs from it,
    # and the bake at texel centres reads exactly the interpolant
    hi, look = A.colour_sheet(12)
    surface = A.flat_square()
    with prepare_hi_poly(hi.positions, hi.faces, 60.0, 2, 1, look) as h:
        opts = BakeOptions(40, 1, "ray", A.COLOUR_CAGE * h.bbox_diagonal, 2, ("base_color",))
        out = bake_maps(surface, h.scene, h.normals, opts, appearance=h.appearance)
    own = A.colour_errors(surface, out.base_color, out.coverage, lambda p: A.sheet_colour(p[:, 0], p[:, 2], 12))
    field = A.colour_errors(surface, out.base_color, out.coverage, lambda p: A.colour_field(p[:, 0], p[:, 2]))
    assert own["texel_centre_mean_abs"] < 1e-6 < 1e-2 < field["texel_centre_mean_abs"]
    v = hi.positions[::7]
    assert np.abs(A.sheet_colour(v[:, 0], v[:, 2], 12) - A.colour_field(v[:, 0], v[:, 2])).max() < 1e-12
