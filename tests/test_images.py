import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.errors import ExportError
from pipeline.export import images as images_module
from pipeline.export.images import (dilate, image_colorspace, png_code_scale, png_code_values, png_codes, read_image,
                                    write_image)


def png_chunks(path) -> list[str]:
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i, names = 8, []
    while i < len(data):
        (n,) = struct.unpack(">I", data[i : i + 4])
        names.append(data[i + 4 : i + 8].decode("ascii"))
        i += 12 + n
    return names


def test_png16_round_trip_within_one_code(tmp_path):
    rng = np.random.default_rng(0)
    a = rng.random((13, 7, 3))
    write_image(tmp_path / "n.png", a)
    b = read_image(tmp_path / "n.png")
    assert b.dtype == np.float32 and b.shape == (13, 7, 3)
    assert np.abs(a - b).max() <= 0.5 / 65535 + 1e-7  # rounding to the nearest 16-bit code
    # exact codes survive exactly
    codes = np.arange(0, 65536, 257).reshape(16, 16, 1) / 65535
    write_image(tmp_path / "c.png", codes)
    assert np.array_equal(np.rint(read_image(tmp_path / "c.png") * 65535), np.rint(codes * 65535))


@pytest.mark.parametrize("bits", [8, 16])
def test_integer_files_read_as_openimageio_converts_them(tmp_path, bits):
    # read_image scales 8/16-bit files itself: every code must give OpenImageIO's float, bit for bit.
    import OpenImageIO as oiio

    top = (1 << bits) - 1
    codes = np.arange(top + 1).reshape(-1, 256 if bits == 16 else 16, 1) / top
    write_image(tmp_path / "all.png", codes, bits=bits)
    inp = oiio.ImageInput.open(str(tmp_path / "all.png"))
    theirs = np.asarray(inp.read_image(0, 0, 0, 1, "float"), np.float32).reshape(codes.shape)
    inp.close()
    ours = read_image(tmp_path / "all.png")
    assert ours.dtype == np.float32 and np.array_equal(ours.view(np.uint32), theirs.view(np.uint32))


@settings(max_examples=40, deadline=None)
@given(st.sampled_from([8, 16]), st.sampled_from([np.float32, np.float64]), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_png_codes_are_the_clipped_rounded_scaled_values(bits, dtype, channels, seed):
    """png_codes (a band of rows at a time, in place) gives exactly the codes of the plain formula
    for values inside and outside [0, 1] and on the halfway points between two codes (half to
    even), over images of several bands with a short last one."""
    rng = np.random.default_rng(seed)
    top = (1 << bits) - 1
    width = 37
    rows = 2 * (images_module.PNG_CODE_BAND_VALUES // (width * channels)) + 3
    a = rng.uniform(-0.5, 1.5, (rows, width, channels))
    flat = a.reshape(-1)
    picks = rng.choice(flat.size, 400, replace=False)
    flat[picks[:300]] = (rng.integers(0, top, 300) + 0.5) / top
    flat[picks[300:]] = rng.choice([0.0, 1.0, -0.0, 1e-300, -1e-300, np.nextafter(1.0, 2.0), 0.5 / top], 100)
    a = a.astype(dtype)
    before = a.copy()
    expected = np.rint(np.clip(a.astype(np.float64), 0.0, 1.0) * top).astype(np.uint8 if bits == 8 else np.uint16)
    got = png_codes(a, bits)
    assert got.dtype == expected.dtype and got.shape == a.shape and np.array_equal(got, expected)
    assert np.array_equal(a, before)  # the caller's pixels are not touched


@pytest.mark.parametrize("bits", [8, 16])
def test_write_returns_the_codes_whose_values_read_image_reads_back(tmp_path, bits):
    """write_image's PNG codes, decoded by png_code_values, are read_image's values of the file to
    the bit (the images stage judges the maps from them instead of reading its files back); an
    EXR returns None."""
    rng = np.random.default_rng(bits)
    a = rng.uniform(-0.2, 1.2, (9, 11, 3))
    codes = write_image(tmp_path / "m.png", a, bits=bits)
    assert codes.dtype == (np.uint8 if bits == 8 else np.uint16) and codes.shape == a.shape
    assert np.array_equal(codes, png_codes(a, bits))
    back = read_image(tmp_path / "m.png")
    assert np.array_equal(png_code_values(codes).view(np.uint32), back.view(np.uint32))
    assert png_code_scale(codes.dtype) == np.float32(1.0 / ((1 << bits) - 1))
    assert write_image(tmp_path / "m.exr", a, bits=32) is None
    with pytest.raises(ExportError, match="uint8 or uint16"):
        png_code_values(np.zeros(3, np.int32))


def test_png8_and_clipping(tmp_path):
    a = np.array([[[-0.5], [0.0], [0.5], [1.0], [7.0]]])
    write_image(tmp_path / "g.png", a, bits=8)
    b = read_image(tmp_path / "g.png")
    assert b.shape == (1, 5, 1)
    assert np.allclose(b[0, :, 0], [0.0, 0.0, 128 / 255, 1.0, 1.0])


def test_exr_half_and_float_keep_values_outside_0_1(tmp_path):
    a = np.array([[[-3.25, 0.0, 1e3]], [[0.1, 2.5, -1e-3]]])
    write_image(tmp_path / "h.exr", a, bits=32)
    assert np.array_equal(read_image(tmp_path / "h.exr"), a.astype(np.float32))
    write_image(tmp_path / "f.exr", a, bits=16)
    assert np.allclose(read_image(tmp_path / "f.exr"), a, rtol=1e-3)


def test_row_zero_is_the_top_row_for_other_readers(tmp_path):
    PIL = pytest.importorskip("PIL.Image", reason="Pillow, the independent second reader, is not installed")
    a = np.zeros((4, 3, 3))
    a[0, :, 0] = 1.0  # top row red
    write_image(tmp_path / "t.png", a, bits=8)
    img = np.asarray(PIL.open(tmp_path / "t.png"))
    assert (img[0, :, 0] == 255).all() and (img[1:, :, 0] == 0).all()


def test_raw_colour_space_metadata(tmp_path):
    a = np.full((2, 2, 3), 0.5)
    # PNG raw: no chunk that would make a reader linearise (sRGB, gAMA, cHRM, iCCP)
    write_image(tmp_path / "raw.png", a)
    assert not {"sRGB", "gAMA", "cHRM", "iCCP"} & set(png_chunks(tmp_path / "raw.png"))
    # EXR raw: OpenImageIO's "data" interop id (the OCIO "Raw" space)
    write_image(tmp_path / "raw.exr", a, bits=16)
    assert image_colorspace(tmp_path / "raw.exr") == "data"
    # the other spaces are written as such
    write_image(tmp_path / "s.png", a, colorspace="srgb")
    assert "sRGB" in png_chunks(tmp_path / "s.png")
    write_image(tmp_path / "l.png", a, colorspace="linear")
    assert "gAMA" in png_chunks(tmp_path / "l.png") and "sRGB" not in png_chunks(tmp_path / "l.png")
    assert image_colorspace(tmp_path / "l.png") == "lin_rec709_scene"


def test_write_is_atomic_and_errors_leave_the_old_file(tmp_path):
    p = tmp_path / "sub" / "m.png"
    write_image(p, np.zeros((2, 2)))
    before = p.read_bytes()
    bad = np.zeros((2, 2))
    bad[0, 0] = np.nan
    with pytest.raises(ExportError):
        write_image(p, bad)
    assert p.read_bytes() == before
    assert sorted(x.name for x in p.parent.iterdir()) == ["m.png"]  # no temp file left
    for kwargs in ({"bits": 12}, {"colorspace": "aces"}):
        with pytest.raises(ExportError):
            write_image(p, np.zeros((2, 2)), **kwargs)
    with pytest.raises(ExportError):
        write_image(tmp_path / "m.exr", np.zeros((2, 2)), bits=8)
    with pytest.raises(ExportError):
        write_image(tmp_path / "m.jpg", np.zeros((2, 2)))
    with pytest.raises(ExportError):
        write_image(tmp_path / "m.png", np.zeros((2, 2, 5)))
    with pytest.raises(ExportError):
        read_image(tmp_path / "missing.png")


def test_dilation_fills_exactly_the_ring_of_n_texels():
    px = np.zeros((11, 11, 2))
    mask = np.zeros((11, 11), bool)
    mask[5, 5] = True
    px[5, 5] = (0.25, 0.75)
    out, m = dilate(px, mask, 2)
    expected = np.zeros((11, 11), bool)
    expected[3:8, 3:8] = True  # two 8-neighbour rings: a 5 x 5 square
    assert (m == expected).all()
    assert np.allclose(out[expected], (0.25, 0.75))
    assert (out[~expected] == 0).all()
    assert mask.sum() == 1 and px[4, 4, 0] == 0  # inputs untouched


@pytest.mark.parametrize("n", [1, 3, 4])
def test_dilation_ring_count_of_a_rectangle(n):
    mask = np.zeros((40, 50), bool)
    mask[10:20, 12:30] = True
    px = np.where(mask, 1.0, 0.0)
    out, m = dilate(px, mask, n)
    assert m.sum() - mask.sum() == (10 + 2 * n) * (18 + 2 * n) - 10 * 18
    assert (out[m] == 1.0).all()


def test_dilation_takes_the_nearest_chart_and_stops_at_the_border():
    px = np.zeros((1, 12))
    mask = np.zeros((1, 12), bool)
    mask[0, 0] = mask[0, 11] = True
    px[0, 0], px[0, 11] = 1.0, 2.0
    out, m = dilate(px, mask, 4)
    assert out[0].tolist() == [1, 1, 1, 1, 1, 0, 0, 2, 2, 2, 2, 2]
    assert m[0].tolist() == [True] * 5 + [False] * 2 + [True] * 5


def test_dilation_trivial_cases():
    px = np.ones((3, 3))
    for mask in (np.zeros((3, 3), bool), np.ones((3, 3), bool)):
        out, m = dilate(px, mask, 2)
        assert (m == mask).all() and (out == px).all()
    out, m = dilate(px, np.eye(3, dtype=bool), 0)
    assert (m == np.eye(3, dtype=bool)).all()
    with pytest.raises(ExportError):
        dilate(px, np.ones((2, 2), bool), 1)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 3), st.integers(0, 2**32 - 1))
def test_dilation_never_reaches_farther_than_n(h, w, n, seed):
    rng = np.random.default_rng(seed)
    mask = rng.random((h, w)) < 0.15
    px = rng.random((h, w))
    out, m = dilate(px, mask, n)
    assert (out[mask] == px[mask]).all()
    from scipy import ndimage

    if mask.any():
        ring = ndimage.distance_transform_cdt(~mask, metric="chessboard")
        assert (m == (ring <= n)).all()
    else:
        assert not m.any()
    # every filled value is some covered value
    assert np.isin(out[m & ~mask], px[mask]).all()


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 40), st.integers(2, 40), st.integers(1, 6), st.floats(0.01, 0.6), st.integers(0, 2**32 - 1))
def test_dilation_copies_a_nearest_covered_texel_as_scipys_distance_transform_finds_it(h, w, n, density, seed):
    """The windowed kernel against scipy's exact Euclidean distance transform (Danielsson) over the whole image."""
    from scipy import ndimage

    from pipeline.compute.kernels import nearest_covered

    mask = np.random.default_rng(seed).random((h, w)) < density
    grow, source = nearest_covered(mask, n)
    if not mask.any() or mask.all():
        assert grow.size == 0
        return
    ring = ndimage.distance_transform_cdt(~mask, metric="chessboard")
    assert np.array_equal(grow, np.flatnonzero((~mask & (ring <= n)).ravel()))
    assert mask.ravel()[source].all()
    dist = ndimage.distance_transform_edt(~mask).ravel()[grow]
    gy, gx = np.divmod(grow, w)
    sy, sx = np.divmod(source, w)
    assert np.allclose(np.hypot(gy - sy, gx - sx), dist, rtol=0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 30), st.integers(1, 30), st.integers(1, 6), st.floats(0.005, 0.5), st.integers(0, 2**32 - 1))
def test_dilation_source_is_the_first_covered_texel_in_distance_dy_dx_order(h, w, n, density, seed):
    """The tie rule, against brute force: among the covered texels nearest to a grown texel the
    one with the smallest dy, then the smallest dx (row and column offsets, signed)."""
    from pipeline.compute.kernels import nearest_covered

    mask = np.random.default_rng(seed).random((h, w)) < density
    grow, source = nearest_covered(mask, n)
    cy, cx = np.nonzero(mask)
    for g, s in zip(grow, source):
        y, x = divmod(int(g), w)
        dy, dx = cy - y, cx - x
        first = np.lexsort((dx, dy, dy * dy + dx * dx))[0]
        assert s == cy[first] * w + cx[first]
