"""Baked-map image files (OpenImageIO) and bounded dilation of chart borders.

PNG holds 8- or 16-bit unsigned data quantised as round(x * (2^bits - 1)) from
[0, 1]; EXR holds half (bits=16) or float (bits=32) values unchanged.  Files are
written to a temporary name beside the target and moved into place with
``os.replace``, so a reader never sees a half-written map.

Colour space (``oiio:ColorSpace``, OpenImageIO 3 names of its built-in OCIO
config): ``"raw"`` -> ``"Raw"`` (non-colour data: normal and height maps),
``"linear"`` -> ``"lin_rec709_scene"``, ``"srgb"`` -> ``"srgb_rec709_scene"``.
What lands in the file (as OIIO 3.2 writes it; tests/test_images.py checks it):
- PNG + Raw: no sRGB, gAMA, cHRM or iCCP chunk (PNG cannot say "data"; with no
  colour chunk nothing tells a reader to linearise).  OIIO reads such a PNG back
  as ``srgb_rec709_scene`` — PNG's default assumption, not what was written — so
  the material must declare the texture raw (USD ``sourceColorSpace = "raw"``).
- PNG + linear: gAMA 1.0.  PNG + sRGB: sRGB + gAMA + cHRM chunks.
- EXR + Raw: ``colorInteropID = "data"`` (read back as ``oiio:ColorSpace = "data"``).

Dilation: the map is extended from the covered texels outward by a bounded
number of texel rings (8-neighbour rings, i.e. chessboard distance), each new
texel taking the value of its nearest covered texel (Euclidean), searched in a
window around chart borders only by a compiled kernel (pipeline/compute/kernels.py), so the cost
follows the chart borders, not the image area as a whole-image distance transform's would.  OpenImageIO's ``ImageBufAlgo.fillholes_pushpull``
fills every hole of the image with no radius bound, so it is not used.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import ExportError
from .fileutil import current_umask

COLORSPACES = {
    "raw": "Raw",
    "linear": "lin_rec709_scene",
    "srgb": "srgb_rec709_scene",
}
PNG_BITS = (8, 16)
# Values converted at a time by png_codes (a band of rows of at most this many, in float64: 1 MB).
PNG_CODE_BAND_VALUES = 1 << 17
REPRODUCIBLE_DATETIME = "1970:01:01 00:00:00"
EXR_BITS = {16: "half", 32: "float"}
# How PNGs are compressed (png_write_attributes; lossless whatever the choice). zlib level 1
# (OpenImageIO's default is 6): the baked maps are smooth, so it writes them markedly faster for
# files a few per cent larger.
PNG_COMPRESSION_LEVEL = 1
# One row filter for every row, libpng's PNG_FILTER_UP (OpenImageIO's png:filter takes libpng's
# filter bit mask), instead of libpng's adaptive choice among all five.
PNG_FILTER_UP = 0x20
# zlib's strategy, as OpenImageIO's PNG writer names it in the "compression" attribute: Z_RLE
# (matches at distance one only), fast on filtered rows that are mostly runs of small values.
PNG_ZLIB_STRATEGY = "rle"
_OIIO_CONFIGURED_PID: int | None = None


def _oiio():
    """OpenImageIO, with OpenEXR's worker-thread pool switched off in this process (exr_threads = -1).

    That pool, started by a process's first EXR, does not survive fork(): a batch worker forked
    (pipeline/run/batch.py) from a process that had written an EXR hung forever in its first
    write_image (futex wait inside libOpenImageIO) — e.g. tests/test_bad_input.py run after
    tests/test_stability.py in one pytest process, or any script calling run_asset and then
    run_batch. Setting it in the child before its first image I/O is enough, hence the pid check.
    """
    global _OIIO_CONFIGURED_PID
    import OpenImageIO as oiio

    if _OIIO_CONFIGURED_PID != os.getpid():
        oiio.attribute("exr_threads", -1)
        _OIIO_CONFIGURED_PID = os.getpid()
    return oiio


def quiesce_exr_threads() -> None:
    """Empty OpenEXR's worker-thread pool in this process before it forks (_oiio's exr_threads =
    -1 for everyone here), when OpenImageIO was imported by someone else first: a script that wrote
    an EXR through OpenImageIO itself has a pool with running threads, which a forked child
    inherits as a pool that believes it has them (its first EXR then waits forever). The new
    thread count is applied at the next EXR open, so a 1-pixel EXR is written (and removed) in the
    temp folder to apply it now, whoever configured OpenImageIO first (an EXR may have been written
    since). Does nothing when OpenImageIO is not imported (the CLI's parent process)."""
    import sys

    if "OpenImageIO" not in sys.modules:
        return
    oiio = _oiio()
    fd, name = tempfile.mkstemp(suffix=".exr", prefix="lopoly-exr-threads-")
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(name)
        if out is not None and out.open(name, oiio.ImageSpec(1, 1, 1, oiio.HALF)):
            out.write_image(np.zeros((1, 1, 1), np.float32))
            out.close()
    finally:
        os.unlink(name)


def _as_hwc(pixels: np.ndarray) -> np.ndarray:
    a = np.asarray(pixels)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ExportError(f"image must be (h,w) or (h,w,c) with c in 1..4, got {np.shape(pixels)}")
    return a


def png_write_attributes(spec) -> None:
    """Set the compression of a PNG about to be written on an OpenImageIO ImageSpec (the baked
    maps' and the validator's report images'): PNG_COMPRESSION_LEVEL, PNG_FILTER_UP, PNG_ZLIB_STRATEGY."""
    spec.attribute("png:compressionLevel", PNG_COMPRESSION_LEVEL)
    spec.attribute("png:filter", PNG_FILTER_UP)
    spec.attribute("compression", PNG_ZLIB_STRATEGY)


def png_codes(pixels: np.ndarray, bits: int) -> np.ndarray:
    """The integer codes a ``bits``-bit PNG stores for (h, w, c) float pixels: each value clipped
    to [0, 1] in float64, times 2^bits - 1, rounded to the nearest code (half to even), as uint8 /
    uint16. Computed a band of rows at a time in one small float64 buffer: image-sized float64
    temporaries would be fresh memory (page faults) for the first maps a worker writes and for
    every map written from a new thread, as write_maps' encoding threads are."""
    a = np.asarray(pixels)
    out = np.empty(a.shape, np.uint8 if bits == 8 else np.uint16)
    rows = max(1, PNG_CODE_BAND_VALUES // max(1, int(np.prod(a.shape[1:]))))
    scale = float((1 << bits) - 1)
    for r in range(0, a.shape[0], rows):
        work = np.array(a[r:r + rows], dtype=np.float64)  # a copy, so the caller's pixels are left alone
        np.clip(work, 0.0, 1.0, out=work)
        work *= scale
        np.rint(work, out=work)
        out[r:r + rows] = work  # exact: whole numbers within the code range
    return out


def write_image(path, pixels: np.ndarray, bits: int = 16, colorspace: str = "raw") -> np.ndarray | None:
    """Write (h,w[,c]) float pixels, row 0 = top, to ``path`` (.png or .exr) atomically.

    PNG: bits 8 or 16; values are clipped to [0, 1] and rounded to the nearest code. Returns the
    (h, w, c) codes written (png_codes; png_code_values decodes them to what read_image reads
    back), so a caller needs not read the file to know its values.
    EXR: bits 16 (half) or 32 (float); values are written as they are. Returns None.
    colorspace: "raw" (default: normal/height data), "linear" or "srgb" — stored as
    ``oiio:ColorSpace`` (see the module comment for what each format keeps).
    Raises ExportError on NaN/Inf, a bad shape, extension, bit depth or colour
    space, or when OpenImageIO fails; the target is then left untouched.
    """
    oiio = _oiio()

    path = Path(path)
    ext = path.suffix.lower()
    a = _as_hwc(pixels)
    if colorspace not in COLORSPACES:
        raise ExportError(f"unknown colour space '{colorspace}' (expected one of {', '.join(COLORSPACES)})")
    if not np.isfinite(a).all():
        raise ExportError(f"{path.name}: image has NaN/Inf pixels")
    h, w, c = a.shape
    if ext == ".png":
        if bits not in PNG_BITS:
            raise ExportError(f"{path.name}: PNG bits must be 8 or 16, got {bits}")
        data = png_codes(a, bits)
        fmt = "uint8" if bits == 8 else "uint16"
    elif ext == ".exr":
        if bits not in EXR_BITS:
            raise ExportError(f"{path.name}: EXR bits must be 16 (half) or 32 (float), got {bits}")
        fmt = EXR_BITS[bits]
        data = a.astype(np.float16 if bits == 16 else np.float32)
    else:
        raise ExportError(f"{path.name}: unsupported image extension '{path.suffix}' (expected .png or .exr)")
    data = np.ascontiguousarray(data)

    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.attribute("oiio:ColorSpace", COLORSPACES[colorspace])
    if ext == ".png":
        png_write_attributes(spec)
    if ext == ".exr":
        spec.attribute("compression", "zip")
        # OpenEXR's writer stamps the wall-clock time otherwise; a fixed stamp keeps builds byte-reproducible.
        spec.attribute("DateTime", REPRODUCIBLE_DATETIME)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=ext, dir=path.parent)
    os.close(fd)
    try:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise ExportError(f"{path.name}: OpenImageIO has no writer: {oiio.geterror()}")
        if not out.open(tmp, spec):
            raise ExportError(f"{path.name}: cannot open for writing: {out.geterror()}")
        ok = out.write_image(data)
        err = out.geterror()
        if not out.close() or not ok:
            raise ExportError(f"{path.name}: write failed: {err or out.geterror()}")
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes 0600; published files are world-readable
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return data if ext == ".png" else None


def read_image(path) -> np.ndarray:
    """Read an image as float32 (h,w,c), row 0 = top: PNG/8-16-bit in [0,1], EXR as stored."""
    oiio = _oiio()

    path = Path(path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ExportError(f"cannot read {path}: {oiio.geterror()}")
    try:
        spec = inp.spec()
        # 8/16-bit files are read as stored and scaled here: the same float32 values as OpenImageIO's
        # own conversion (v * float32(1 / max), bit for bit), without its slower float path.
        native = {"uint8": (np.uint8, 255), "uint16": (np.uint16, 65535)}.get(str(spec.format))
        data = inp.read_image(0, 0, 0, spec.nchannels, str(spec.format) if native else "float")
        if data is None:
            raise ExportError(f"cannot read {path}: {inp.geterror()}")
    finally:
        inp.close()
    shape = (spec.height, spec.width, spec.nchannels)
    if native:
        return png_code_values(np.asarray(data, dtype=native[0]).reshape(shape))
    return np.asarray(data, dtype=np.float32).reshape(shape)


def png_code_values(codes: np.ndarray) -> np.ndarray:
    """The float32 values read_image gives for a PNG's integer codes (uint8 or uint16, any shape):
    code * png_code_scale, in float32, so values decoded from the codes png_codes made for a file
    are those read_image reads back from it, bit for bit."""
    c = np.asarray(codes)
    return c.astype(np.float32) * png_code_scale(c.dtype)


def png_code_scale(dtype) -> np.float32:
    """float32(1 / (2^bits - 1)) for a PNG's codes of ``dtype`` (uint8 or uint16): the step
    png_code_values (and so read_image) multiplies them by."""
    top = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}.get(np.dtype(dtype))
    if top is None:
        raise ExportError(f"PNG codes must be uint8 or uint16, got {np.dtype(dtype)}")
    return np.float32(1.0 / top)


def image_colorspace(path) -> str | None:
    """The ``oiio:ColorSpace`` OpenImageIO reports for a file (a PNG without colour chunks reads as sRGB)."""
    oiio = _oiio()

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ExportError(f"cannot read {path}: {oiio.geterror()}")
    try:
        return inp.spec().get_string_attribute("oiio:ColorSpace") or None
    finally:
        inp.close()


def dilate(pixels: np.ndarray, mask: np.ndarray, texels: int) -> tuple[np.ndarray, np.ndarray]:
    """Push covered values outward by up to ``texels`` rings of texels.

    pixels: (h,w) or (h,w,c); mask: (h,w) bool, True = covered.  Every uncovered
    texel within chessboard distance ``texels`` of a covered one (the union of
    ``texels`` 8-neighbour rings) takes the value of its nearest covered texel
    (Euclidean; ties by (dy, dx), pipeline.compute.kernels.nearest_covered).  Returns new
    (pixels, mask); the inputs are not modified.  Nothing changes when the mask is
    empty or full or ``texels`` <= 0.
    """
    from ..compute.kernels import nearest_covered

    px = np.asarray(pixels)
    m = np.asarray(mask, dtype=bool)
    if m.shape != px.shape[:2]:
        raise ExportError(f"dilate: mask {m.shape} does not match pixels {px.shape}")
    out = px.copy()
    grow, source = nearest_covered(m, int(texels))
    flat = out.reshape((-1,) + px.shape[2:])
    flat[grow] = px.reshape((-1,) + px.shape[2:])[source]
    grown = m.copy()
    grown.reshape(-1)[grow] = True
    return out, grown
