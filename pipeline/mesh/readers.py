"""Fast readers for the bulk formats of scans: binary PLY (either byte order) and binary STL,
read with numpy over the file's bytes, the plain ASCII OFF of triangles that mesh datasets
ship, and the OBJ of triangles or quads that sculpting and scanning tools write (geometry only,
or with UVs, normals and materials, texture pages among the faces too, whose indices split
vertices as trimesh splits them). Anything else (glTF, ASCII PLY/STL, a PLY with lists outside
its faces, an OFF with comments, colours or polygons, an OBJ with colours, negative indices,
several vertex blocks or ``usemtl`` in a comment) returns None and is read by trimesh, as before.

Contract: for every file a fast reader accepts it returns exactly what
``trimesh.load(path, force="mesh", process=False)`` gives — float64 vertices, int64 faces,
polygons fan-triangulated in trimesh's order (triangles, then the quads' (0, 1, 2) halves, then
their (2, 3, 0) halves, then the fans (0, i, i + 1) of larger polygons) — tests/test_readers.py
compares them. The one exception is read_obj_geometry, for loads without appearance: an OBJ's
own vertices, not split at UV or normal seams as trimesh splits them (the mesh welding trimesh's
arrays gives). ``read_fast_colored`` also hands over a binary PLY's vertex colours
(``red green blue [alpha]``), for loading with appearance. A header whose counts need more bytes than the file holds raises InputError
before anything of that size is allocated.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..compute.arrays import used_rows
from ..compute.kernels import kernel
from ..errors import InputError

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_INDEX_NAMES = ("vertex_index", "vertex_indices")  # what trimesh accepts
_MAX_HEADER = 1 << 16


def _truncated(path: Path, what: str, need: int, size: int) -> InputError:
    return InputError(f"cannot read {path.name}: truncated: its header declares {what} "
                      f"(at least {need} bytes), the file has {size}")


def read_binary_ply(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, faces) of a binary PLY whose faces are one index list (plus scalar properties)
    and whose other elements have scalar properties only; None for any other PLY."""
    read = read_binary_ply_colored(path)
    return None if read is None else read[:2]


def _ply_colors(rec: np.ndarray) -> np.ndarray | None:
    """The vertex records' ``red green blue [alpha]`` as (n, 3|4) in the file's type (8-bit, or
    floats in [0, 1]: trimesh reads both), or None when the vertices have no colour."""
    names = rec.dtype.names
    channels = [c for c in ("red", "green", "blue", "alpha") if c in names]
    if channels[:3] != ["red", "green", "blue"]:
        return None
    return np.stack([rec[c] for c in channels], axis=1)


def _ply_normals(rec: np.ndarray) -> np.ndarray | None:
    """The vertex records' ``nx ny nz`` as (n, 3) float64, or None when the vertices have none."""
    if not {"nx", "ny", "nz"} <= set(rec.dtype.names):
        return None
    return np.stack([rec["nx"], rec["ny"], rec["nz"]], axis=1).astype(np.float64)


def read_binary_ply_colored(path: Path, normals: bool = False):
    """read_binary_ply's (vertices, faces) and the vertices' colours (``_ply_colors``, or None);
    with ``normals``, a fourth item: their normals (``_ply_normals``, or None)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(_MAX_HEADER)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    nl = head.find(b"\n", end)
    if nl < 0:
        return None
    body_start = nl + 1
    order = None
    elements: list[list] = []  # [name, count, [(name, dtype) | (name, count dtype, item dtype)]]
    for line in head[:end].decode("ascii", "replace").splitlines()[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(parts[1] if len(parts) > 1 else "")
            if order is None:
                return None  # ASCII: trimesh
        elif parts[0] == "element" and len(parts) == 3 and parts[2].isdigit():
            elements.append([parts[1], int(parts[2]), []])
        elif parts[0] == "property" and elements:
            if len(parts) == 3 and parts[1] in _PLY_TYPES:
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
            elif len(parts) == 5 and parts[1] == "list" and parts[2] in _PLY_TYPES and parts[3] in _PLY_TYPES:
                elements[-1][2].append((parts[4], _PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]]))
            else:
                return None
        else:
            return None
    if order is None:
        return None
    names = [e[0] for e in elements]
    if names.count("vertex") != 1 or names.count("face") != 1:
        return None
    # the smallest size every element can have, checked against the file before reading
    need = body_start
    for name, count, props in elements:
        fixed = sum(np.dtype(p[1]).itemsize for p in props)
        lists = [p for p in props if len(p) == 3]
        if lists and (name != "face" or len(lists) != 1 or lists[0][0] not in _INDEX_NAMES):
            return None
        if not lists and not {"x", "y", "z"} <= {p[0] for p in props} and name == "vertex":
            return None
        need += count * (fixed + (3 * np.dtype(lists[0][2]).itemsize if lists else 0))
    if need > size:
        plural = {"vertex": "vertices", "face": "faces"}
        counts = ", ".join(f"{c} {plural.get(n, n + ' elements')}" for n, c, _ in elements)
        raise _truncated(path, counts, need, size)
    if elements[names.index("face")][1] == 0 or elements[names.index("vertex")][1] == 0:
        return None
    if any(np.dtype(p[2]).kind == "f" or np.dtype(p[1]).kind == "f" for p in elements[names.index("face")][2] if len(p) == 3):
        return None
    data = np.memmap(path, dtype=np.uint8, mode="r")
    pos = body_start
    vertices = faces = colors = file_normals = None
    for name, count, props in elements:
        if name == "face":
            faces, pos = _ply_faces(path, data, pos, count, props, order)
            if faces is None:
                return None
            continue
        dtype = np.dtype([(p[0], order + p[1]) for p in props])
        if pos + count * dtype.itemsize > size:
            raise _truncated(path, f"{count} {name}s after byte {pos}", pos + count * dtype.itemsize, size)
        if name == "vertex":
            rec = np.frombuffer(data, dtype=dtype, count=count, offset=pos)
            vertices = np.empty((count, 3), np.float64)
            for c, axis in enumerate("xyz"):
                vertices[:, c] = rec[axis]
            colors = _ply_colors(rec)
            file_normals = _ply_normals(rec) if normals else None
        pos += count * dtype.itemsize
    return (vertices, faces, colors, file_normals) if normals else (vertices, faces, colors)


@kernel()
def _read_int(data, pos, size, big, signed):
    v = 0
    for k in range(size):
        byte = data[pos + (size - 1 - k if not big else k)]
        v = (v << 8) | byte
    if signed and v >= (1 << (8 * size - 1)):
        v -= 1 << (8 * size)
    return v


@kernel()
def _scan_faces(data, pos, count, before, after, csize, csigned, isize, isigned, big, lengths):
    """Walk count face records from byte pos (``before`` / ``after`` bytes of scalars around the
    list): each list's length into lengths; returns the end byte, or -1 past the data."""
    n = data.shape[0]
    for f in range(count):
        p = pos + before
        if p + csize > n:
            return -1
        k = _read_int(data, p, csize, big, csigned)
        if k < 0:
            return -1
        lengths[f] = k
        pos = p + csize + k * isize + after
        if pos > n:
            return -1
    return pos


@kernel()
def _fan_faces(data, pos, count, before, after, csize, isize, isigned, big, lengths, n_tri, n_quad, out):
    """Triangulate the face records as trimesh does: triangles in order, then every quad's
    (0, 1, 2), then every quad's (2, 3, 0), then each larger polygon's fan (0, i, i + 1)."""
    t, q, g = 0, n_tri, n_tri + 2 * n_quad
    for f in range(count):
        p = pos + before + csize
        k = lengths[f]
        if k == 3:
            for j in range(3):
                out[t, j] = _read_int(data, p + j * isize, isize, big, isigned)
            t += 1
        elif k == 4:
            v0 = _read_int(data, p, isize, big, isigned)
            v1 = _read_int(data, p + isize, isize, big, isigned)
            v2 = _read_int(data, p + 2 * isize, isize, big, isigned)
            v3 = _read_int(data, p + 3 * isize, isize, big, isigned)
            out[q, 0], out[q, 1], out[q, 2] = v0, v1, v2
            out[q + n_quad, 0], out[q + n_quad, 1], out[q + n_quad, 2] = v2, v3, v0
            q += 1
        else:
            v0 = _read_int(data, p, isize, big, isigned)
            for i in range(1, k - 1):
                out[g, 0] = v0
                out[g, 1] = _read_int(data, p + i * isize, isize, big, isigned)
                out[g, 2] = _read_int(data, p + (i + 1) * isize, isize, big, isigned)
                g += 1
        pos = p + k * isize + after


def _ply_faces(path, data, pos, count, props, order):
    i = next(j for j, p in enumerate(props) if len(p) == 3)
    before = sum(np.dtype(p[1]).itemsize for p in props[:i])
    after = sum(np.dtype(p[1]).itemsize for p in props[i + 1:])
    cdt, idt = np.dtype(props[i][1]), np.dtype(props[i][2])
    record = before + cdt.itemsize + 3 * idt.itemsize + after
    # the common case: every face a triangle, records of one size -> one structured view
    if pos + count * record <= data.shape[0]:
        dtype = np.dtype({"names": ["n", "i"], "formats": [order + cdt.str[1:], (order + idt.str[1:], (3,))],
                          "offsets": [before, before + cdt.itemsize], "itemsize": record})
        rec = np.frombuffer(data, dtype=dtype, count=count, offset=pos)
        if (rec["n"] == 3).all():
            return rec["i"].astype(np.int64), pos + count * record
    lengths = np.empty(count, np.int64)
    end = _scan_faces(data, pos, count, before, after, cdt.itemsize, cdt.kind == "i", idt.itemsize,
                      idt.kind == "i", order == ">", lengths)
    if end < 0:
        raise InputError(f"cannot read {path.name}: truncated: its {count} faces run past the end of the file")
    if (lengths < 3).any():
        return None, end  # faces of 0-2 corners: trimesh's handling
    n_tri, n_quad = int((lengths == 3).sum()), int((lengths == 4).sum())
    big = lengths[lengths > 4]
    out = np.empty((n_tri + 2 * n_quad + int((big - 2).sum()), 3), np.int64)
    _fan_faces(data, pos, count, before, after, cdt.itemsize, idt.itemsize, idt.kind == "i", order == ">",
               lengths, n_tri, n_quad, out)
    return out, end


def read_binary_stl(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, faces) of a binary STL of exactly 84 + 50 n bytes (three vertices per
    triangle, as trimesh gives them without processing); None otherwise."""
    size = path.stat().st_size
    if size < 84:
        return None
    with open(path, "rb") as f:
        head = f.read(84)
    n = int(np.frombuffer(head[80:84], dtype="<u4")[0])
    if size != 84 + 50 * n or n == 0:
        return None
    dtype = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
    rec = np.fromfile(path, dtype=dtype, count=n, offset=84)
    return rec["corners"].reshape(-1, 3).astype(np.float64), np.arange(3 * n, dtype=np.int64).reshape(-1, 3)


def read_fast(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The fast reader for the file's format, or None when trimesh must read it."""
    read = read_fast_colored(path)
    return None if read is None else read[:2]


def read_fast_colored(path: Path, normals: bool = False, geometry_only: bool = False):
    """read_fast's (vertices, faces) and the vertex colours the file has (binary PLY
    ``red green blue [alpha]``, as ``_ply_colors``; None for STL, OFF, OBJ and colourless PLY); with
    ``normals``, a fourth item: the vertex normals (binary PLY ``nx ny nz``; None for STL, whose
    facet normals are not vertex normals, and PLY without them). geometry_only: the caller reads
    no appearance, so an OBJ with UVs, normals and materials is read too, as read_obj_geometry
    reads it (its own vertices, not split at UV or normal seams)."""
    suffix = path.suffix.lower()
    if suffix == ".ply":
        return read_binary_ply_colored(path, normals)
    if suffix in (".stl", ".off", ".obj"):
        read = (read_binary_stl(path) if suffix == ".stl" else read_ascii_off(path) if suffix == ".off"
                else read_obj_geometry(path) if geometry_only else read_plain_obj(path))
        return None if read is None else (*read, None) + ((None,) if normals else ())
    return None


_OFF_SPACE = np.zeros(256, dtype=bool)
_OFF_SPACE[[ord(c) for c in " \t\r\n"]] = True
# bytes str.splitlines() would also break a line at, and that no plain OFF holds
_OFF_REFUSED = np.zeros(256, dtype=bool)
_OFF_REFUSED[[0x0B, 0x0C, 0x1C, 0x1D, 0x1E, ord("#")] + list(range(0x80, 0x100))] = True


def _numbers(text: bytes, dtype) -> np.ndarray | None:
    """The whitespace-separated numbers of ``text`` as numpy parses them (np.fromstring, the call
    trimesh's text readers make: correctly rounded decimals), or None where numpy cannot parse
    them to the end (it raises, or in older releases warns and stops early: a short array)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            return np.fromstring(text, dtype=dtype, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def read_ascii_off(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, faces) of a plain ASCII OFF of triangles; None for any other file.

    Plain: ``OFF`` alone on the first line, a count line ``nv nf [ne]``, then exactly nv lines of
    three numbers and nf lines ``3 a b c`` with indices in [0, nv), blank lines anywhere, nothing
    else (no comment, colour, polygon, extra value or line, no non-ASCII byte, no lone CR). For
    such a file the arrays are trimesh's, value for value (the same correctly rounded decimal
    parse). Whatever else, including a header whose counts the lines do not match, goes to
    trimesh, which reads it or names what is wrong, as before; nothing here is allocated from the
    declared counts, only from the lines the file holds."""
    data = path.read_bytes()
    b = np.frombuffer(data, dtype=np.uint8)
    header = _off_header(data)
    if header is None:
        return None
    body, nv, nf = header
    layout = np.zeros(4, np.int64)
    if not _off_layout(b, body, nv, nf, _OFF_SPACE, _OFF_REFUSED, layout):
        return None
    vertices = _block_numbers(data, b, int(layout[0]), int(layout[1]), 3 * nv)
    rows = _numbers(data[int(layout[2]):int(layout[3])], np.int64)  # numpy's integer parse (chosen over a compiled one: f15ac07)
    if vertices is None or rows is None or vertices.size != 3 * nv or rows.size != 4 * nf:
        return None
    rows = rows.reshape(nf, 4)
    faces = np.ascontiguousarray(rows[:, 1:])
    if (rows[:, 0] != 3).any() or faces.min() < 0 or faces.max() >= nv:
        return None
    return vertices.reshape(nv, 3), faces


def _off_header(data: bytes) -> tuple[int, int, int] | None:
    """(first byte after the count line, nv, nf) of an OFF whose first two lines with a token are
    ``OFF`` alone and ``nv nf [ne]`` (Python's int of each count, both > 0); None otherwise. The
    rest of the file, these two lines' bytes included, is _off_layout's to check."""
    found, at = [], 0
    while len(found) < 2 and at <= len(data):
        end = data.find(b"\n", at)
        end = len(data) if end < 0 else end
        tokens = data[at:end].split()
        if tokens:
            found.append(tokens)
        at = end + 1
    if len(found) < 2 or found[0] != [b"OFF"] or len(found[1]) not in (2, 3):
        return None
    try:
        counts = [int(t) for t in found[1]]
    except ValueError:
        return None
    if counts[0] <= 0 or counts[1] <= 0:
        return None
    return min(at, len(data)), counts[0], counts[1]


@kernel()
def _off_layout(b, body, nv, nf, space, refused, out):
    """Whether the bytes hold no refused byte (_OFF_REFUSED) and no CR outside a CRLF, and from
    byte ``body`` on exactly nv lines of three whitespace-separated tokens then nf lines of four
    (lines of whitespace alone anywhere, ``space`` the whitespace bytes); out: the first byte of
    the first vertex line, the end (its LF, or the file's end) of the last one, the same for the
    face lines."""
    n = b.shape[0]
    for i in range(n):
        c = b[i]
        if refused[c] or (c == 13 and (i + 1 == n or b[i + 1] != 10)):
            return False
    line, i = 0, body
    while i < n:
        j, tokens, inside = i, 0, False
        while j < n and b[j] != 10:
            blank = space[b[j]]
            if not blank and not inside:
                tokens += 1
            inside = not blank
            j += 1
        if tokens:
            if line >= nv + nf or tokens != (3 if line < nv else 4):
                return False
            if line == 0 or line == nv:
                out[0 if line == 0 else 2] = i
            if line == nv - 1 or line == nv + nf - 1:
                out[1 if line == nv - 1 else 3] = j
            line += 1
        i = j + 1
    return line == nv + nf


_POW10 = np.array([10.0 ** k for k in range(23)])  # exact in float64 up to 10**22
_MAX_EXACT = 1 << 53


@kernel()
def _keyword_numbers(b, start, end, skip, out):
    """The numbers of the lines of b[start:end] (blank lines allowed; each other line's first
    ``skip`` bytes, its keyword, skipped; spaces between numbers, CR before LF allowed) into out,
    their count returned; -1 when out is too small or a token is anything but
    [+-]digits[.digits][(e|E)[+-]digits] with at most 2**53 in its digits and a power of ten of
    at most 22 either way: for those, m * 10**e and m / 10**-e are one correctly rounded
    operation on exact operands, the value a correctly rounded parse gives (numpy's, as trimesh
    parses)."""
    n = 0
    i = start
    while i < end:
        j = i
        while j < end and b[j] != 10:
            j += 1
        stop = j - 1 if j > i and b[j - 1] == 13 else j
        q = i + skip if stop > i else stop
        if stop > i:  # a keyword line without a number: left to numpy's parse (it reads such text oddly)
            r = q
            while r < stop and b[r] == 32:
                r += 1
            if r == stop:
                return -1
        while q < stop:
            if b[q] == 32:
                q += 1
                continue
            negative = b[q] == 45
            if b[q] == 45 or b[q] == 43:
                q += 1
            m, digits, scale = np.int64(0), 0, 0
            while q < stop and 48 <= b[q] <= 57:
                m = m * 10 + (b[q] - 48)
                digits += 1
                if m > _MAX_EXACT:
                    return -1
                q += 1
            if q < stop and b[q] == 46:
                q += 1
                while q < stop and 48 <= b[q] <= 57:
                    m = m * 10 + (b[q] - 48)
                    digits += 1
                    scale -= 1
                    if m > _MAX_EXACT:
                        return -1
                    q += 1
            if digits == 0:
                return -1
            if q < stop and (b[q] == 101 or b[q] == 69):
                q += 1
                sign = 1
                if q < stop and (b[q] == 45 or b[q] == 43):
                    sign = -1 if b[q] == 45 else 1
                    q += 1
                e, e_digits = 0, 0
                while q < stop and 48 <= b[q] <= 57:
                    e = e * 10 + (b[q] - 48)
                    e_digits += 1
                    if e > 1000:
                        return -1
                    q += 1
                if e_digits == 0:
                    return -1
                scale += sign * e
            if q < stop and b[q] != 32:
                return -1
            if m == 0:
                value = 0.0
            elif 0 <= scale <= 22:
                value = np.float64(m) * _POW10[scale]
            elif -22 <= scale < 0:
                value = np.float64(m) / _POW10[-scale]
            else:
                return -1
            if n >= out.shape[0]:
                return -1
            out[n] = -value if negative else value
            n += 1
        i = j + 1
    return n


def _block_numbers(data: bytes, b: np.ndarray, start: int, end: int, expected: int,
                   keyword: bytes = b"") -> np.ndarray | None:
    """The float64 numbers of a block of lines in data[start:end] (``keyword`` lines: ``v``,
    ``vt``, ``vn``; none: an OFF's vertex lines), as _numbers parses the block with its keywords
    blanked: compiled where every token is a plain decimal that rounds exactly
    (_keyword_numbers), else numpy's parse itself."""
    out = np.empty(expected)
    if _keyword_numbers(b, start, end, len(keyword) + 1 if keyword else 0, out) == expected:
        return out
    text = data[start:end]
    if keyword:
        text = text.replace(b"v", b" ") if keyword == b"v" else text.replace(b"vt", b"  ").replace(b"vn", b"  ")
    return _numbers(text, np.float64)


# out of _obj_layout: per vertex-data kind (v, vt, vn) its block's first byte, end byte, line count
# and the values on its first line; then the faces' first byte, end byte, line count, corners per
# face and corner form; then the usemtl lines
_OBJ_LAYOUT_FIELDS = 18
_OBJ_V, _OBJ_VT, _OBJ_VN = 0, 1, 2

# The index forms of a face corner: "a", "a/b", "a//c", "a/b/c" (vertex / texture / normal).
_OBJ_PLAIN, _OBJ_TEX, _OBJ_NORM, _OBJ_TEX_NORM = 0, 1, 2, 3


@kernel()
def _obj_corner_form(b, q, end):
    """(form, end) of the face corner token starting at b[q] (a digit): its _OBJ_* form by the
    slashes it has, and the byte after it; form -1 for anything else."""
    slashes, empty, last_slash = 0, False, False
    while q < end and b[q] != 32 and b[q] != 13:
        if b[q] == 47:
            if last_slash:
                empty = True
            slashes += 1
            last_slash = True
        elif 48 <= b[q] <= 57:
            last_slash = False
        else:
            return -1, q
        q += 1
    if last_slash or slashes > 2 or (empty and slashes != 2):
        return -1, q
    return (_OBJ_PLAIN if slashes == 0 else _OBJ_TEX if slashes == 1 else _OBJ_NORM if empty else _OBJ_TEX_NORM), q


@kernel()
def _tokens(b, i, end):
    """Whitespace-separated tokens of b[i:end] (spaces; the line has no tabs)."""
    k, inside = 0, False
    for q in range(i, end):
        if b[q] == 32:
            inside = False
        elif not inside:
            inside, k = True, k + 1
    return k


# each byte's class for _obj_layout's scan: 0 plain printable ASCII, LF, CR, or refused (the other
# control bytes, non-ASCII bytes, and the backslash of line continuations)
_OBJ_LF, _OBJ_CR, _OBJ_REFUSED = 1, 2, 3
_OBJ_BYTE_CLASS = np.zeros(256, np.uint8)
_OBJ_BYTE_CLASS[list(range(32)) + list(range(127, 256)) + [92]] = _OBJ_REFUSED
_OBJ_BYTE_CLASS[10], _OBJ_BYTE_CLASS[13] = _OBJ_LF, _OBJ_CR


@kernel()
def _obj_layout(b, attributes, out, usemtl):
    """Whether the bytes are an OBJ read_plain_obj reads (``attributes``: with ``vt``, ``vn`` and
    ``mtllib`` lines before the faces, ``usemtl`` lines before and among them) and, in out
    (_OBJ_LAYOUT_FIELDS), where its parts are: each of its blocks of ``v``, ``vt`` and ``vn``
    lines (one contiguous block per kind, blank lines allowed inside, all before the faces), the
    byte range from its first to its last ``f`` line, the corners and the corner form of the
    first face line, the number of ``usemtl`` lines; usemtl (k, 2): the first byte of each of the
    first k ``usemtl`` lines and the number of ``f`` lines before it."""
    n = b.shape[0]
    for k in range(_OBJ_LAYOUT_FIELDS):
        out[k] = 0
    for kind in range(3):
        out[4 * kind] = -1
    f_start, f_end, n_f, columns, form, n_mtl = -1, -1, 0, 0, -1, 0
    current = -1  # the kind of the last non-blank line: 0-2 vertex data, 3 faces, -1 anything else
    i = 0
    while i < n:
        j = i
        while j < n:  # to the line's LF: one table lookup per byte (_OBJ_BYTE_CLASS)
            c = _OBJ_BYTE_CLASS[b[j]]
            if c:
                if c == _OBJ_LF:
                    break
                if c != _OBJ_CR or j + 1 >= n or b[j + 1] != 10:  # refused, or a CR not before an LF
                    return False
            j += 1
        end = j - 1 if j > i and b[j - 1] == 13 else j
        if end > i:
            c0 = b[i]
            c1 = b[i + 1] if end - i >= 2 else 0
            c2 = b[i + 2] if end - i >= 3 else 0
            kind = -1
            if c0 == 118 and c1 == 32:  # "v "
                kind = _OBJ_V
            elif c0 == 118 and c1 == 116 and c2 == 32 and attributes:  # "vt "
                kind = _OBJ_VT
            elif c0 == 118 and c1 == 110 and c2 == 32 and attributes:  # "vn "
                kind = _OBJ_VN
            if kind >= 0:
                if n_f > 0:
                    return False
                at = 4 * kind
                if out[at + 2] == 0:
                    out[at] = i
                    out[at + 3] = _tokens(b, i + (2 if kind == _OBJ_V else 3), end)
                elif current != kind:  # a second block of this kind
                    return False
                out[at + 1], out[at + 2] = end, out[at + 2] + 1
                current = kind
            elif c0 == 102 and c1 == 32:  # "f "
                if out[2] == 0:
                    return False
                if n_f == 0:
                    f_start = i
                    q = i + 2
                    while q < end:
                        if b[q] == 32 or b[q] == 13:
                            q += 1
                            continue
                        if not 48 <= b[q] <= 57:
                            return False
                        corner, q = _obj_corner_form(b, q, end)
                        if corner < 0 or (form >= 0 and corner != form):
                            return False
                        form, columns = corner, columns + 1
                f_end, n_f, current = end, n_f + 1, 3
            elif attributes and end - i > 7 and b[i + 6] == 32 and (
                    (c0 == 117 and c1 == 115 and c2 == 101 and b[i + 3] == 109 and b[i + 4] == 116 and b[i + 5] == 108)
                    or (n_f == 0 and c0 == 109 and c1 == 116 and c2 == 108 and b[i + 3] == 108 and b[i + 4] == 105
                        and b[i + 5] == 98)):
                if c0 == 117:  # "usemtl " (also among the faces), "mtllib " (before them)
                    if n_mtl < usemtl.shape[0]:
                        usemtl[n_mtl, 0], usemtl[n_mtl, 1] = i, n_f
                    n_mtl += 1
                current = -1
            elif c0 == 35 or ((c0 == 111 or c0 == 103 or c0 == 115) and c1 == 32):  # "#", "o ", "g ", "s "
                current = -1
            else:
                return False
        i = j + 1
    out[12], out[13], out[14], out[15], out[16], out[17] = f_start, f_end, n_f, columns, form, n_mtl
    return out[2] > 0 and n_f > 0


@kernel()
def _obj_faces(b, start, end, columns, form, faces, tex, norm):
    """The ``f`` lines of b[start:end] (other lines skipped: the layout pass allowed only comments,
    ``o``, ``g``, ``s`` and blank lines among them) as rows of ``columns`` corners: each corner's
    vertex index 0-based into faces, and its texture and normal indices (0-based) into tex and
    norm where they have rows. False unless every face line has exactly ``columns`` corners, each
    of the corner form ``form`` (_obj_corner_form) with positive decimal indices, and there are as
    many face lines as faces has rows (none is written past them)."""
    i, row = start, 0
    with_tex, with_norm = tex.shape[0] > 0, norm.shape[0] > 0
    while i < end:
        j = i
        while j < end and b[j] != 10:
            j += 1
        if j - i >= 2 and b[i] == 102 and b[i + 1] == 32:
            if row == faces.shape[0]:  # more face lines than rows: never written past them
                return False
            k, q = 0, i + 2
            while q < j:
                if b[q] == 32 or b[q] == 13:
                    q += 1
                    continue
                if k == columns or not 48 <= b[q] <= 57:
                    return False
                kind, stop = _obj_corner_form(b, q, j)
                if kind != form:
                    return False
                part = 0
                while q < stop:
                    if b[q] == 47:
                        part += 1
                        q += 1
                        continue
                    value = 0
                    while q < stop and 48 <= b[q] <= 57:
                        value = value * 10 + (b[q] - 48)
                        if value > (1 << 40):
                            return False
                        q += 1
                    if value == 0:
                        return False
                    if part == 0:
                        faces[row, k] = value - 1
                    elif part == 1 and with_tex:
                        tex[row, k] = value - 1
                    elif part == 2 and with_norm:
                        norm[row, k] = value - 1
                k += 1
            if k != columns:
                return False
            row += 1
        i = j + 1
    return row == faces.shape[0]


def read_plain_obj(path: Path, attributes: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, faces) of a geometry OBJ; None for any other file.

    Read: printable ASCII lines (CRLF allowed): one block of ``v x y z`` lines (blank lines among
    them), then ``f`` lines of all triangles or all quads, every corner in one form (``a``, or
    with ``attributes`` also ``a/b``, ``a//c`` or ``a/b/c``) with positive decimal indices (no
    sign, no zero), comments, blank, ``o``, ``g`` and ``s`` lines allowed outside the vertex block.
    Without ``attributes`` nothing else: no ``vt``, ``vn``, ``usemtl`` or ``mtllib`` (anywhere,
    even in a comment). With ``attributes`` (trimesh's arrays with ``skip_materials``; a geometry-only
    load reads such a file through read_obj_geometry): one block each of ``vt`` and ``vn`` lines and
    ``mtllib`` lines before the faces, and ``usemtl`` lines before and among the faces, with no
    other ``usemtl`` in the file (not even in a comment); the UV and normal values are parsed as
    trimesh parses them, and the corners' indices split vertices as trimesh splits them
    (unmerge_faces: its ``unmerge_faces``). Never: colours, line continuations, other statements.
    For such a file the arrays are trimesh's ``load(force="mesh", process=False,
    skip_materials=True)``, value for value: trimesh's meshes, one per ``usemtl`` name (ObjPart,
    in trimesh's order), one after the other; in each, the same decimal parse of the vertices,
    quads split into all their (0, 1, 2) halves then all their (2, 3, 0) halves, the vertices no
    face uses dropped and the rest renumbered in file order. Anything else, including an index past the
    vertices, goes to trimesh, which reads it or names what is wrong, as before; nothing is
    allocated from counts the file declares."""
    read = _read_obj(path.read_bytes(), attributes)
    return None if read is None else (read.vertices, read.faces)


def read_obj_geometry(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, faces) of an OBJ laid out as read_plain_obj reads it with ``attributes`` (its UV
    and normal values are not read), for a caller that takes positions and faces only: the
    file's own vertices (each ``v`` line once, those no face uses dropped and the rest renumbered
    in file order), not split where UVs or normals change; the faces are read_plain_obj's, in its
    order (trimesh's parts one after the other, each part's quads split as there), each corner on
    its ``v`` line's vertex. Welding read_plain_obj's
    split vertices back together (hygiene.clean_mesh) gives this mesh; without the split there is
    nothing to unmerge, no UV or normal value to parse. For an OBJ of positions alone the arrays
    are read_plain_obj's. None: declined (trimesh reads it)."""
    read = _read_obj(path.read_bytes(), True, file_vertices=True)
    return None if read is None else (read.vertices, read.faces)


def read_obj_with_material(path: Path) -> tuple["ObjRead", str | None] | None:
    """An OBJ that read_plain_obj reads with ``attributes``, with its parts (ObjRead.parts: each
    usemtl name's faces, its UVs) and what trimesh's load_obj takes for its material library:
    the text after the file's first ``mtllib`` up to the end of that line, stripped (None when
    the file has no ``mtllib``). None: declined (trimesh reads it)."""
    data = path.read_bytes()
    read = _read_obj(data, True)
    if read is None:
        return None
    return read, _rest_of_line(data, data.find(b"mtllib"), 6)


def _rest_of_line(data: bytes, at: int, skip: int) -> str | None:
    """data from ``at + skip`` to the end of its line, stripped, as text (None when at < 0)."""
    if at < 0:
        return None
    end = data.find(b"\n", at)
    return data[at + skip:end if end >= 0 else len(data)].strip().decode("ascii")


@dataclass(frozen=True)
class ObjPart:
    """One of the meshes trimesh's load_obj makes of an OBJ: the faces of one ``usemtl`` name
    (None: faces before any), its vertices and faces the rows [previous part's end, vertex_end)
    and [.., face_end) of ObjRead's arrays (faces numbered from the part's first vertex once the
    part's offset is taken off); uv: the ``vt`` row each of its vertices takes (trimesh's
    ``vt[mask_vt]``, the first two columns the file gave), None without UVs."""

    material: str | None
    vertex_end: int
    face_end: int
    uv: np.ndarray | None


@dataclass(frozen=True)
class ObjRead:
    """What _read_obj read: trimesh's vertices and faces (see read_plain_obj: its parts, in
    trimesh's order, one after the other) and the parts."""

    vertices: np.ndarray
    faces: np.ndarray
    parts: tuple[ObjPart, ...]


def _material_groups(data: bytes, usemtl: np.ndarray, n_f: int) -> list[tuple[str | None, np.ndarray]]:
    """The face rows of each material, as trimesh's load_obj groups them: the faces are cut at
    every ``usemtl`` line (usemtl: (line start, faces before it)), each run takes the name of the
    line before it (None before the first), runs of one name are joined in file order, names in
    order of first appearance; trimesh then builds its meshes from the last group to the first,
    the order returned here."""
    cuts = [(None, 0)] + [(_rest_of_line(data, int(at), 6), int(row)) for at, row in usemtl]
    groups: dict = {}
    for (name, a), (_, b) in zip(cuts, cuts[1:] + [(None, n_f)]):
        if b > a:
            groups.setdefault(name, []).append(np.arange(a, b))
    return [(name, np.concatenate(runs)) for name, runs in reversed(list(groups.items()))]


def _read_obj(data: bytes, attributes: bool, file_vertices: bool = False) -> ObjRead | None:
    """read_plain_obj's parse of the file's bytes ``data`` (None: declined, for trimesh);
    file_vertices: read_obj_geometry's instead (one part, no UVs)."""
    mtl_lines = data.count(b"usemtl")
    if not attributes and (mtl_lines or b"mtllib" in data):
        return None
    b = np.frombuffer(data, dtype=np.uint8)
    layout = np.zeros(_OBJ_LAYOUT_FIELDS, np.int64)
    usemtl = np.zeros((mtl_lines, 2), np.int64)
    if b.size == 0 or not _obj_layout(b, attributes, layout, usemtl):
        return None
    blocks = [(int(layout[4 * k]), int(layout[4 * k + 1]), int(layout[4 * k + 2]), int(layout[4 * k + 3]))
              for k in (_OBJ_V, _OBJ_VT, _OBJ_VN)]
    f_start, f_end, n_f, columns, form, n_mtl = (int(x) for x in layout[12:])
    (v_start, v_end, n_v, v_cols), n_vn = blocks[_OBJ_V], blocks[_OBJ_VN][2]
    if columns not in (3, 4) or v_cols != 3 or n_mtl != mtl_lines:
        return None
    # each block's only "v" are its lines' keywords (the parse below blanks them all), and no "+e" /
    # "-e", which trimesh's parse edits away (exchange/obj.py) and numpy's would not
    if any(data.count(b"v", a, z) != count or data.find(b"+e", a, z) >= 0 or data.find(b"-e", a, z) >= 0
           for a, z, count, _ in (blocks[:1] if file_vertices else blocks) if count):  # the blocks parsed below
        return None
    import threading

    rows = np.empty((n_f, columns), np.int64)
    # texture and normal indices only where they split vertices (zero rows: the parse skips them)
    tex = np.empty((n_f, columns) if form in (_OBJ_TEX, _OBJ_TEX_NORM) and not file_vertices else (0, columns), np.int64)
    norm = np.empty((n_f, columns) if form in (_OBJ_NORM, _OBJ_TEX_NORM) and not file_vertices else (0, columns), np.int64)
    parsed = []  # the faces' compiled parse (GIL released), in two halves, beside the parse of the number blocks
    face_threads = [threading.Thread(target=lambda a=a, z=z, r=r: parsed.append(
                        _obj_faces(b, a, z, columns, form, rows[r], tex[r] if tex.size else tex, norm[r] if norm.size else norm)))
                    for a, z, r in _face_halves(data, f_start, f_end, n_f)]
    for thread in face_threads:
        thread.start()
    try:
        vt, numbers_ok = None, True
        for k, (a, z, count, cols) in enumerate([] if file_vertices else blocks[1:], start=1):  # parsed as trimesh's parse does
            key = b"vt" if k == _OBJ_VT else b"vn"
            values = _block_numbers(data, b, a, z, cols * count, key) if count else None
            if count and (values is None or cols == 0 or values.size != cols * count):
                numbers_ok = False
                break
            if k == _OBJ_VT and count:
                vt = values.reshape(count, cols)[:, :2]  # trimesh keeps u, v of UVW rows
            del values
        vertices = _block_numbers(data, b, v_start, v_end, 3 * n_v, b"v") if numbers_ok else None
    finally:
        for thread in face_threads:
            thread.join()
    if vertices is None or vertices.size != 3 * n_v or parsed != [True] * len(face_threads) or int(rows.max()) >= n_v:
        return None
    vertices = vertices.reshape(n_v, 3)
    groups = [(None if not usemtl.size else _rest_of_line(data, int(usemtl[0, 0]), 6), None)] \
        if not usemtl.size or (n_mtl == 1 and usemtl[0, 1] == 0) else _material_groups(data, usemtl, n_f)
    if file_vertices:
        return _file_vertex_read(vertices, rows, [which for _, which in groups], columns)
    meshes = []
    for name, which in groups:
        part = _obj_part(vertices, vt, *(a if which is None or not a.size else a[which] for a in (rows, tex, norm)),
                         n_vn, columns)
        if part is None:
            return None
        meshes.append((name, *part))
    if len(meshes) == 1:
        name, v, f, uv = meshes[0]
        return ObjRead(v, f, (ObjPart(name, v.shape[0], f.shape[0], uv),))
    ends = np.cumsum([0] + [v.shape[0] for _, v, _, _ in meshes])
    face_ends = np.cumsum([f.shape[0] for _, _, f, _ in meshes])
    parts = tuple(ObjPart(name, int(ends[k + 1]), int(face_ends[k]), uv) for k, (name, _, _, uv) in enumerate(meshes))
    return ObjRead(np.concatenate([v for _, v, _, _ in meshes]),
                   np.concatenate([f + ends[k] for k, (_, _, f, _) in enumerate(meshes)]), parts)


_FACE_SPLIT_MIN_BYTES = 1 << 20  # face blocks below this are parsed in one piece


def _face_halves(data: bytes, start: int, end: int, n_f: int) -> list[tuple[int, int, slice]]:
    """(first byte, end byte, rows) of the parts the face lines in data[start:end] (n_f of them,
    the first at ``start``) are parsed in: two, cut at the start of the first face line past the
    middle, the rows of each the face lines before and after it; one for a small block."""
    cut = data.find(b"\nf ", (start + end) // 2, end) + 1 if end - start >= _FACE_SPLIT_MIN_BYTES else 0
    if cut <= start:
        return [(start, end, slice(0, n_f))]
    # a face line is one that starts with "f ": those before the cut, the first one's included
    before = data.count(b"\nf ", start - 1, cut - 1) if start else 1 + data.count(b"\nf ", 0, cut - 1)
    if not 0 < before < n_f:
        return [(start, end, slice(0, n_f))]
    return [(start, cut, slice(0, before)), (cut, end, slice(before, n_f))]


def _file_vertex_read(vertices, rows, groups, columns) -> ObjRead:
    """read_obj_geometry's ObjRead: the face rows (0-based vertex indices) of each group in turn
    (None: all of them), each group's quads split (_triangles), over the vertices they use,
    renumbered in file order."""
    parts = [_triangles(rows if which is None else rows[which], columns) for which in groups]
    vertices, faces = _used_vertices(vertices, parts[0] if len(parts) == 1 else np.concatenate(parts))
    return ObjRead(vertices, faces, (ObjPart(None, vertices.shape[0], faces.shape[0], None),))


def _triangles(rows, columns):
    """The faces of rows of ``columns`` corners: triangles as they are, quads split into all
    their (0, 1, 2) halves then all their (2, 3, 0) halves (trimesh's order)."""
    return rows if columns == 3 else np.concatenate([rows[:, [0, 1, 2]], rows[:, [2, 3, 0]]])


def _used_vertices(vertices, faces):
    """(vertices, faces) over the vertices the faces use only, renumbered in file order (the
    arrays themselves when every vertex is used)."""
    used = used_rows(vertices.shape[0], faces)
    if used.all():
        return vertices, faces
    return vertices[used], (np.cumsum(used) - 1)[faces]


def _obj_part(vertices, vt, rows, tex, norm, n_vn, columns):
    """(vertices, triangles, uv) of one of trimesh's OBJ meshes from its face rows (0-based
    vertex, texture and normal indices): its vertices split by UVs, then normals where the file
    has them (exchange/obj.py's choice, through unmerge_faces), or without either the vertices
    its faces use, renumbered in file order; quads split into all their (0, 1, 2) halves then all
    their (2, 3, 0) halves. None when a UV index is past the file's UVs."""
    split = (tex, norm) if tex.size and norm.size else (tex,) if tex.size else (norm,) if norm.size and n_vn else ()
    uv = None
    if split:
        rows, keep, *masks = unmerge_faces(rows, *split)
        vertices = vertices[keep]
        if tex.size and vt is not None:  # trimesh's vt[mask_vt]; an index past the UVs: declined
            if masks[0].size and int(masks[0].max()) >= vt.shape[0]:
                return None
            uv = vt[masks[0]]
    else:
        vertices, rows = _used_vertices(vertices, rows)
    return vertices, _triangles(rows, columns), uv

def unmerge_faces(faces: np.ndarray, *indices: np.ndarray) -> list[np.ndarray]:
    """trimesh.visual.texture.unmerge_faces(faces, *indices), array for array: the faces over one
    vertex per distinct (vertex, attribute indices) row, and each new vertex's vertex and
    attribute indices. With one or two attribute arrays (UVs and / or normals) of non-negative
    indices, the distinct rows are found by a compiled bucket sort instead of trimesh's np.unique
    of its hashable rows, in np.unique's order of those rows: packed into one integer (one array:
    attribute, then vertex; two below 2**20 - 1: normal, texture, vertex), or else compared as raw
    bytes (two arrays: each column's little-endian bytes, so the byte-swapped values in column
    order); each row first seen at the same corner. trimesh's own final argsort is then called on
    the same array, so its order of a vertex's several rows is kept too. Anything else goes to
    trimesh's function."""
    from trimesh.visual.texture import unmerge_faces as trimesh_unmerge

    v = np.ascontiguousarray(np.asarray(faces, np.int64).reshape(-1))
    if not 1 <= len(indices) <= 2 or v.size == 0:
        return trimesh_unmerge(faces, *indices)
    columns = [v] + [np.ascontiguousarray(np.asarray(a, np.int64).reshape(-1)) for a in indices]
    if any(c.shape != v.shape for c in columns):
        return trimesh_unmerge(faces, *indices)
    low, high = min(int(c.min()) for c in columns), max(int(c.max()) for c in columns)
    if low < 0 or (len(indices) == 1 and high >= 2 ** 31 - 1):
        return trimesh_unmerge(faces, *indices)
    if len(indices) == 1:  # packed (vertex | attribute << 32): attribute, then vertex
        primary, second, third, raw = columns[1], columns[0], np.zeros_like(v), False
    elif high < 2 ** 20 - 1:  # packed in 21-bit fields: normal, texture, vertex
        primary, second, third, raw = columns[2], columns[1], columns[0], False
    else:  # np.unique of 24-byte rows: byte order, the columns' byte-swapped values in turn
        primary, second, third, raw = columns[0], columns[1], columns[2], True
    n_primary = int(primary.max()) + 1
    if n_primary > 2 * v.size + 1:
        return trimesh_unmerge(faces, *indices)
    buckets = np.arange(n_primary, dtype=np.int64)
    if raw:
        buckets = buckets[np.argsort(buckets.byteswap().view(np.uint64))]
    first, inverse = np.empty(v.size, np.int64), np.empty(v.size, np.int64)
    count = _distinct_rows(primary, second.view(np.uint64), third.view(np.uint64), buckets, raw, first, inverse)
    pairs = np.column_stack([c[first[:count]] for c in columns])
    order = pairs[:, 0].argsort()  # trimesh's call on trimesh's array: the same order, ties too
    pairs = pairs[order]
    remap = np.zeros(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    return [remap[inverse].reshape((-1, np.shape(faces)[1])), *pairs.T]


_SHORT_RUN = 32  # buckets up to this size are sorted by insertion


@kernel()
def _byteswapped(x):
    """The uint64 ``x`` with its bytes in reverse order."""
    x = ((x & np.uint64(0x00FF00FF00FF00FF)) << np.uint64(8)) | ((x >> np.uint64(8)) & np.uint64(0x00FF00FF00FF00FF))
    x = ((x & np.uint64(0x0000FFFF0000FFFF)) << np.uint64(16)) | ((x >> np.uint64(16)) & np.uint64(0x0000FFFF0000FFFF))
    return (x << np.uint64(32)) | (x >> np.uint64(32))


@kernel()
def _distinct_rows(primary, second, third, buckets, raw, first, inverse):
    """The distinct rows (primary[i], second[i], third[i]) in the order of ``buckets`` (the
    primary values, each once, in output order), then ascending (second, third) as unsigned
    keys (their bytes reversed first when ``raw``): their count k returned, first[:k] the lowest
    i of each, inverse[i] the rank of i's row. primary in [0, len(buckets))."""
    n = primary.shape[0]
    n_b = buckets.shape[0]
    start = np.zeros(n_b + 1, np.int64)
    for i in range(n):
        start[primary[i] + 1] += 1
    for j in range(n_b):
        start[j + 1] += start[j]
    order = np.empty(n, np.int64)
    fill = start[:-1].copy()
    for i in range(n):  # stable: each bucket in ascending i
        order[fill[primary[i]]] = i
        fill[primary[i]] += 1
    k = 0
    for b in range(n_b):
        j = buckets[b]
        s, e = start[j], start[j + 1]
        if e - s > _SHORT_RUN:  # a long bucket: stable sorts by the last key, then the first
            run = order[s:e].copy()
            k3, k2 = third[run].copy(), second[run].copy()
            if raw:
                for q in range(e - s):
                    k3[q], k2[q] = _byteswapped(k3[q]), _byteswapped(k2[q])
            by3 = np.argsort(k3, kind="mergesort")
            run, k2 = run[by3], k2[by3]
            run = run[np.argsort(k2, kind="mergesort")]
            for q in range(e - s):
                order[s + q] = run[q]
        else:  # insertion sort by (second, third), stable (equal rows keep ascending i)
            for q in range(s + 1, e):
                x = order[q]
                x2 = _byteswapped(second[x]) if raw else second[x]
                x3 = _byteswapped(third[x]) if raw else third[x]
                r = q - 1
                while r >= s:
                    y = order[r]
                    y2 = _byteswapped(second[y]) if raw else second[y]
                    if y2 < x2 or (y2 == x2 and (_byteswapped(third[y]) if raw else third[y]) <= x3):
                        break
                    order[r + 1] = y
                    r -= 1
                order[r + 1] = x
        for q in range(s, e):
            i = order[q]
            if q == s or second[i] != second[order[q - 1]] or third[i] != third[order[q - 1]]:
                first[k] = i
                k += 1
            inverse[i] = k - 1
    return k
