"""Environment cube maps: GL face addressing, an Embree-traced bake, latlong export, glossy mips.

References:
- N. Greene, "Environment Mapping and Other Applications of World Projections", IEEE CG&A
  1986 (cube-map environment maps); J. F. Blinn, M. E. Newell, "Texture and Reflection in
  Computer Generated Images", CACM 1976 (reflection mapping).
- Cube-map addressing: OpenGL 4.6 core spec §8.13, table 8.19 "Selection of cube map
  images based on major axis direction of texture coordinates".
- Glossy prefiltering with a Phong lobe per mip level: W. Heidrich, H.-P. Seidel,
  "Realistic, Hardware-accelerated Shading and Lighting", SIGGRAPH 1999; J. Kautz,
  P.-P. Vázquez, W. Heidrich, H.-P. Seidel, "A Unified Approach to Prefiltered Environment
  Maps", EGWR 2000.
- Latlong layout: the OpenEXR latitude-longitude map convention, which UsdLux.DomeLight
  adopts for a Y-up stage (and Blender reads as equirectangular).

Conventions (the one definition; the validator's renderer reads the files the same way):

- Faces in OpenGL order +X, -X, +Y, -Y, +Z, -Z (``FACE_NAMES`` px nx py ny pz nz), each an
  array ``[row, col]`` with **row = GL t, col = GL s**, sampled at texel centres
  ``s = (col + 0.5) / N``. This is exactly what ``validator/scene.py``'s ``Material``
  uploads as it is (for the side faces row 0 is the top of the picture, because GL's t
  points down there). The face EXR files hold the same arrays: image row 0 = t = 0.
- Major-axis table (``GL_FACE_TABLE``; sc, tc as functions of the direction r)::

      face  major   sc    tc          s = (sc / |ma| + 1) / 2
      +X    +rx    -rz   -ry          t = (tc / |ma| + 1) / 2
      -X    -rx    +rz   -ry
      +Y    +ry    +rx   +rz
      -Y    -ry    +rx   -rz
      +Z    +rz    +rx   -ry
      -Z    -rz    -rx   -ry

- Tie rule (the spec leaves it to the implementation): when two or three components have
  the largest magnitude, X wins over Y and Y over Z (``|rx| >= |ry| and |rx| >= |rz|`` ->
  X, else ``|ry| >= |rz|`` -> Y, else Z); the face's sign is the sign of that component
  (never zero, see below). So (1, 1, 0) -> +X, (0, -1, -1) -> -Y, (-1, 1, 1) -> -X.
  Coordinates exactly on an edge are s or t = 0 or 1 of that face, and lookups clamp
  them to the edge texel.
- A direction with a non-finite component or all components zero has no texel: every
  lookup returns ``valid = False`` for it (and a zero value), never NaN.

Glossy mip chain (``prefilter_glossy``). Level L has faces of N >> L texels and is the
level-0 radiance convolved with the normalised Phong lobe ``max(0, r . w)^s_L`` around
the lookup direction r, with

    theta_L = (pi / 2) * 2^L / N        (one level-L texel at the face centre, radians)
    s_L     = 2 / theta_L^2 - 2         (Phong exponent of level L)

i.e. level L's lobe has the angular radius sqrt(2 / (s + 2)) = theta_L that
``validator.scene.environment_lod`` assigns to a shininess s (the Walter et al. 2007
Beckmann-slope mapping pipeline/export/usd.py uses for roughness). So ``environment_lod(s, N,
levels)`` returns exactly L for s = s_L and interpolates between levels in between —
the validator's mapping shininess -> level needs no change. Level 0 is the unfiltered
(mirror) trace; every s >= s_0 samples it. The chain stops at the last level with
theta_L <= 1 rad (s_L >= 0; ``glossy_level_count``): 2 x 2 faces for power-of-two N, e.g.
N = 128 -> 7 levels with s_L = 13.3k, 3.3k, 828, 205, 49.8, 11.0, 1.24. Each level is
computed from the box-filtered level-0 chain one level finer than itself (source texel =
half the lobe radius), by a quadrature over the lobe with rings at equal steps of its
cumulative distribution. That the validator names its exponent "Blinn-Phong" is its own
mapping; the lobe here is the Phong lobe around the reflection vector r, which is what the
shader looks up.

Files (written by pipeline/environment/reflections.py): level 0 as ``<asset>_env_<face>.exr``, level L >= 1
as ``<asset>_env_mip<L>_<face>.exr`` (one float EXR per face and level), and the latlong
``<asset>_env_latlong.exr`` (height 2N, width 4N) for the USD DomeLight.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from .. import constants as C
from ..compute.arrays import extent, sum_into_rows, used_rows
from ..errors import BakeError
from ..schema import ENVIRONMENT

FACE_NAMES = ("px", "nx", "py", "ny", "pz", "nz")
# Per face: (major axis, major sign, sc axis, sc sign, tc axis, tc sign) — GL spec table 8.19.
GL_FACE_TABLE = np.array([
    [0, +1, 2, -1, 1, -1],  # +X: sc = -rz, tc = -ry
    [0, -1, 2, +1, 1, -1],  # -X: sc = +rz, tc = -ry
    [1, +1, 0, +1, 2, +1],  # +Y: sc = +rx, tc = +rz
    [1, -1, 0, +1, 2, -1],  # -Y: sc = +rx, tc = -rz
    [2, +1, 0, +1, 1, -1],  # +Z: sc = +rx, tc = -ry
    [2, -1, 0, -1, 1, -1],  # -Z: sc = -rx, tc = -ry
], dtype=np.int64)


# --------------------------------------------------------------- addressing
def direction_to_face(directions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """GL cube-map face and (s, t) of each direction.

    directions: (..., 3) float (any length > 0). Returns ``(face, s, t, valid)`` of the
    leading shape: face int64 in 0..5 (OpenGL order), s, t float64 in [0, 1], valid bool.
    Ties between equal-magnitude components go to X, then Y (module comment). Where
    ``valid`` is False (non-finite or zero direction) face = 0 and s = t = 0.5.
    """
    d = np.asarray(directions, dtype=np.float64)
    if d.shape[-1:] != (3,):
        raise BakeError(f"directions must be (..., 3), got {d.shape}")
    lead = d.shape[:-1]
    d = d.reshape(-1, 3)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    ax, ay, az = np.abs(x), np.abs(y), np.abs(z)
    is_x = (ax >= ay) & (ax >= az)
    is_y = ~is_x & (ay >= az)
    major = np.where(is_x, 0, np.where(is_y, 1, 2))
    ma_signed = np.where(is_x, x, np.where(is_y, y, z))
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(x + y + z) & (ma_signed != 0)
    neg = ma_signed < 0
    face = 2 * major + neg
    # GL_FACE_TABLE written with the sign of the major component (sgn): +X/-X sc = -rz * sgn,
    # +Y/-Y sc = rx, +Z/-Z sc = rx * sgn; tc = rz * sgn on +Y/-Y, -ry elsewhere.
    sgn = np.where(neg, -1.0, 1.0)
    sc = np.where(is_x, -z * sgn, np.where(is_y, x, x * sgn))
    tc = np.where(is_y, z * sgn, -y)
    ma = np.where(valid, np.abs(ma_signed), 1.0)
    with np.errstate(invalid="ignore"):
        s = np.clip((sc / ma + 1.0) * 0.5, 0.0, 1.0)
        t = np.clip((tc / ma + 1.0) * 0.5, 0.0, 1.0)
    if not valid.all():
        bad = ~valid
        face[bad] = 0
        s[bad] = 0.5
        t[bad] = 0.5
    return face.reshape(lead), s.reshape(lead), t.reshape(lead), valid.reshape(lead)


def face_to_direction(face, s, t) -> np.ndarray:
    """Unit direction (..., 3) float64 of face coordinates (the inverse of direction_to_face).

    face: int array in 0..5; s, t: float arrays (broadcast together). s, t outside [0, 1]
    extend the face plane (used for the one-texel border of bilinear lookups).
    """
    face = np.asarray(face, dtype=np.int64)
    s, t = np.asarray(s, np.float64), np.asarray(t, np.float64)
    face, s, t = np.broadcast_arrays(face, s, t)
    tab = GL_FACE_TABLE[face]
    d = np.zeros(face.shape + (3,), np.float64)
    np.put_along_axis(d, tab[..., 0:1], tab[..., 1:2].astype(np.float64), axis=-1)
    np.put_along_axis(d, tab[..., 2:3], (tab[..., 3] * (2.0 * s - 1.0))[..., None], axis=-1)
    np.put_along_axis(d, tab[..., 4:5], (tab[..., 5] * (2.0 * t - 1.0))[..., None], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@lru_cache(maxsize=16)
def _texel_directions_cached(resolution: int) -> np.ndarray:
    c = (np.arange(resolution) + 0.5) / resolution
    t, s = np.meshgrid(c, c, indexing="ij")  # rows = t, cols = s
    faces = np.arange(6)[:, None, None]
    d = face_to_direction(faces, s[None], t[None])
    d.setflags(write=False)
    return d


def texel_directions(resolution: int) -> np.ndarray:
    """(6, N, N, 3) float64 unit directions of every texel centre, [face, row = t, col = s]."""
    n = int(resolution)
    if n < 1:
        raise BakeError(f"cube resolution must be >= 1, got {resolution}")
    return _texel_directions_cached(n)


def texel_solid_angles(resolution: int) -> np.ndarray:
    """(N, N) solid angle in steradians of each texel of a face (the same on all six; sums to 4 pi / 6).

    Exact: the area of a face rectangle [x0, x1] x [y0, y1] (face plane at distance 1) is
    A(x1, y1) - A(x0, y1) - A(x1, y0) + A(x0, y0) with A(x, y) = atan2(x y, sqrt(x^2 + y^2 + 1)).
    """
    n = int(resolution)
    e = np.linspace(-1.0, 1.0, n + 1)
    x, y = np.meshgrid(e, e, indexing="ij")
    a = np.arctan2(x * y, np.sqrt(x * x + y * y + 1.0))
    return a[1:, 1:] - a[:-1, 1:] - a[1:, :-1] + a[:-1, :-1]


def _check_faces(faces) -> np.ndarray:
    f = np.asarray(faces, dtype=np.float64)
    if f.ndim != 4 or f.shape[0] != 6 or f.shape[1] != f.shape[2] or f.shape[1] < 1:
        raise BakeError(f"cube faces must be (6, N, N, c), got {f.shape}")
    return f


@lru_cache(maxsize=16)
def _border_index(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source (face, row, col) of every texel of the (6, n + 2, n + 2) padded faces.

    The padded texel's centre, on the face plane extended by one texel, is looked up with
    nearest filtering: border texels take the adjacent face's edge texel (corners one of
    the three faces meeting there), interior texels themselves.
    """
    c = (np.arange(-1, n + 1) + 0.5) / n
    t, s = np.meshgrid(c, c, indexing="ij")
    d = face_to_direction(np.arange(6)[:, None, None], s[None], t[None])
    f, ss, tt, _ = direction_to_face(d)
    col = np.minimum((ss * n).astype(np.int64), n - 1)
    row = np.minimum((tt * n).astype(np.int64), n - 1)
    return f, row, col


def pad_faces(faces) -> np.ndarray:
    """(6, N + 2, N + 2, c): each face with a one-texel border taken from its neighbours.

    Bilinear lookups in the padded faces blend across face edges (like GL's
    TEXTURE_CUBE_MAP_SEAMLESS, up to the corner texels).
    """
    f = _check_faces(faces)
    fi, ri, ci = _border_index(f.shape[1])
    return f[fi, ri, ci]


def sample_cube(faces, directions, filter: str = "bilinear", padded: np.ndarray | None = None):
    """Look up cube faces (6, N, N, c) in ``directions`` (..., 3).

    filter: "nearest" (the texel containing the direction) or "bilinear" (between texel
    centres, across face edges through pad_faces). ``padded`` may pass pad_faces(faces)
    precomputed. Returns ``(values (..., c) float64, valid (...) bool)``; values are 0 where
    the direction is invalid (non-finite or zero).
    """
    f = _check_faces(faces)
    n, ch = f.shape[1], f.shape[3]
    face, s, t, valid = direction_to_face(directions)
    lead = face.shape
    face, s, t = face.reshape(-1), s.reshape(-1), t.reshape(-1)
    if filter == "nearest":
        col = np.minimum((s * n).astype(np.int64), n - 1)
        row = np.minimum((t * n).astype(np.int64), n - 1)
        out = f[face, row, col]
    elif filter == "bilinear":
        p = pad_faces(f) if padded is None else padded
        m = n + 2
        flat = p.reshape(-1, ch)
        x = s * n + 0.5  # padded texel coordinates: centre of padded texel j is at j + 0.5
        y = t * n + 0.5
        x0 = np.minimum(x.astype(np.int64), n)  # x >= 0.5: truncation is floor
        y0 = np.minimum(y.astype(np.int64), n)
        fx = (x - x0)[:, None]
        fy = (y - y0)[:, None]
        base = (face * m + y0) * m + x0
        top = np.take(flat, base, axis=0)
        top += (np.take(flat, base + 1, axis=0) - top) * fx
        bot = np.take(flat, base + m, axis=0)
        bot += (np.take(flat, base + m + 1, axis=0) - bot) * fx
        out = top + (bot - top) * fy
    else:
        raise BakeError(f"filter must be 'nearest' or 'bilinear', got {filter!r}")
    if not valid.all():
        out = np.where(valid.reshape(-1)[:, None], out, 0.0)
    return out.reshape(lead + (ch,)), valid


def box_downsample(faces, factor: int = 2) -> np.ndarray:
    """Average factor x factor texel blocks of every face: (6, N, N, c) -> (6, N / factor, N / factor, c)."""
    f = _check_faces(faces)
    n = f.shape[1]
    if factor < 1 or n % factor:
        raise BakeError(f"face size {n} is not divisible by {factor}")
    out = np.zeros((6, n // factor, n // factor, f.shape[3]), np.float64)
    for i in range(factor):  # strided adds: much faster than a mean over non-contiguous axes
        for j in range(factor):
            out += f[:, i::factor, j::factor]
    return out * (1.0 / (factor * factor))


# --------------------------------------------------------------- latlong
def latlong_directions(height: int) -> np.ndarray:
    """(H, 2H, 3) unit directions of the pixel centres of an OpenEXR latlong map (row 0 = top).

    Pixel (x, y) has longitude pi - 2 pi (x + 0.5) / W and latitude pi/2 - pi (y + 0.5) / H;
    the direction is (cos lat sin lon, sin lat, cos lat cos lon): +Y is the top pole,
    (lat 0, lon 0) is +Z, (lat 0, lon pi/2) is +X (the image's centre column looks down +Z,
    x = W/4 down +X).
    """
    h = int(height)
    w = 2 * h
    lon = math.pi - 2.0 * math.pi * (np.arange(w) + 0.5) / w
    lat = 0.5 * math.pi - math.pi * (np.arange(h) + 0.5) / h
    lat, lon = np.meshgrid(lat, lon, indexing="ij")
    return np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)


def direction_to_latlong(directions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, valid) of directions (..., 3): u in [0, 1] left to right, v in [0, 1] top to bottom."""
    d = np.asarray(directions, dtype=np.float64)
    valid = np.isfinite(d).all(axis=-1) & (np.abs(d).max(axis=-1) > 0)
    dd = np.where(valid[..., None], d, (0.0, 0.0, 1.0))
    lon = np.arctan2(dd[..., 0], dd[..., 2])
    lat = np.arctan2(dd[..., 1], np.hypot(dd[..., 0], dd[..., 2]))
    u = (math.pi - lon) / (2.0 * math.pi)
    v = (0.5 * math.pi - lat) / math.pi
    return u, v, valid


def sample_latlong(image, directions):
    """Bilinear lookup of a latlong image (H, W, c) (OpenEXR layout, row 0 = top) in directions (..., 3).

    Wraps around in longitude, clamps at the poles. Returns (values (..., c), valid (...)).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[0] < 1 or img.shape[1] < 2:
        raise BakeError(f"latlong image must be (h, w, c) with w >= 2, got {img.shape}")
    h, w = img.shape[:2]
    u, v, valid = direction_to_latlong(directions)
    x = u * w - 0.5
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(x).astype(np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 1)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    y1 = np.minimum(y0 + 1, h - 1)
    xa, xb = x0 % w, (x0 + 1) % w
    top = img[y0, xa] * (1.0 - fx) + img[y0, xb] * fx
    bot = img[y1, xa] * (1.0 - fx) + img[y1, xb] * fx
    out = top * (1.0 - fy) + bot * fy
    return np.where(valid[..., None], out, 0.0), valid


def cube_to_latlong(faces, height: int | None = None) -> np.ndarray:
    """Latlong image (H, 2H, c) of cube faces (bilinear across edges); H defaults to 2N."""
    f = _check_faces(faces)
    h = int(height or C.LATLONG_HEIGHT_PER_FACE * f.shape[1])
    values, _ = sample_cube(f, latlong_directions(h))
    return values


# --------------------------------------------------------------- environments
@dataclass(frozen=True)
class SkyGradient:
    """Sky radiance linear in sin(elevation): horizon -> zenith above, horizon -> ground below
    (defaults: the scene.environment keys of pipeline/schema.py)."""

    zenith: tuple[float, float, float] = ENVIRONMENT["zenith"].default
    horizon: tuple[float, float, float] = ENVIRONMENT["horizon"].default
    ground: tuple[float, float, float] = ENVIRONMENT["ground"].default
    intensity: float = ENVIRONMENT["intensity"].default

    def __call__(self, directions) -> np.ndarray:
        d = np.asarray(directions, dtype=np.float64)
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        with np.errstate(invalid="ignore", divide="ignore"):
            y = dy / length
        y[~np.isfinite(y)] = 0.0  # zero / non-finite directions: the horizon colour
        np.clip(y, -1.0, 1.0, out=y)
        up, down = np.maximum(y, 0.0), np.maximum(-y, 0.0)
        out = np.empty(y.shape + (3,), np.float64)
        k = float(self.intensity)
        for c in range(3):  # per channel on 1-D arrays: numpy broadcasts (k, 1) x (3,) slowly
            h = self.horizon[c] * k
            out[..., c] = h + (self.zenith[c] * k - h) * up + (self.ground[c] * k - h) * down
        return out


@dataclass(frozen=True, eq=False)
class LatlongEnvironment:
    """A latlong image (H, W, 3) as the environment (OpenEXR layout), times ``intensity``."""

    image: np.ndarray
    intensity: float = 1.0

    def __call__(self, directions) -> np.ndarray:
        values, _ = sample_latlong(self.image[..., :3], directions)
        return values * float(self.intensity)


def hemisphere_ambient(environment, samples: int = C.AMBIENT_SAMPLES) -> np.ndarray:
    """(3,) cosine-weighted mean radiance of ``environment`` over the upper (+Y) hemisphere.

    Equals irradiance / pi at an upward-facing point (Vogel-spiral points on the unit disk
    lifted to the hemisphere are cosine-distributed); deterministic.
    """
    i = np.arange(samples) + 0.5
    r = np.sqrt(i / samples)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    x, z = r * np.cos(phi), r * np.sin(phi)
    d = np.stack([x, np.sqrt(np.maximum(1.0 - r * r, 0.0)), z], axis=1)
    return np.asarray(environment(d), dtype=np.float64).reshape(-1, 3).mean(axis=0)


# --------------------------------------------------------------- scene geometry
@dataclass(frozen=True)
class SceneGeometry:
    """Surrounding geometry of a bake, indexed like the Embree scene built from it.

    positions: (n, 3) float64 object units; faces: (m, 3) int64; corner_normals: (m, 3, 3)
    unit shading normals (area-weighted vertex normals of each source mesh, face normal
    where they cancel); albedo: (m, 3) linear RGB per triangle.
    """

    positions: np.ndarray
    faces: np.ndarray
    corner_normals: np.ndarray
    albedo: np.ndarray

    @classmethod
    def from_meshes(cls, meshes) -> "SceneGeometry":
        """meshes: iterable of (positions (n, 3), faces (m, 3), albedo (3,)); empty meshes are skipped."""
        pos, fac, nrm, alb = [], [], [], []
        base = 0
        for p, f, a in meshes:
            p = np.asarray(p, np.float64)
            f = np.asarray(f, np.int64)
            if f.size == 0:
                continue
            tri = np.take(p, f, axis=0)  # whole rows (an index array on (n, 3) rows is slower)
            fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            # each vertex's sum of its faces' normals, corner 0 of every face first, then 1, then 2
            vn = sum_into_rows(p.shape[0], f.T, np.tile(fn, (3, 1)))
            cn = np.take(vn, f, axis=0)
            length = np.linalg.norm(cn, axis=-1, keepdims=True)
            flen = np.linalg.norm(fn, axis=-1, keepdims=True)
            unit_fn = np.divide(fn, flen, out=np.tile([[0.0, 1.0, 0.0]], (f.shape[0], 1)), where=flen > 0)
            cn = np.where(length > 0, cn / np.where(length > 0, length, 1.0), unit_fn[:, None, :])
            pos.append(p)
            fac.append(f + base)
            nrm.append(cn)
            alb.append(np.broadcast_to(np.asarray(a, np.float64), (f.shape[0], 3)))
            base += p.shape[0]
        if not fac:
            return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3, 3)), np.zeros((0, 3)))
        return cls(np.concatenate(pos), np.concatenate(fac), np.concatenate(nrm), np.concatenate(alb))

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    @cached_property
    def diagonal(self) -> float:
        """Bounding-box diagonal of the referenced vertices (object units; 0 when empty)."""
        if self.faces.size == 0:
            return 0.0
        used = self.positions[used_rows(self.positions.shape[0], self.faces)]
        return float(np.linalg.norm(extent(used)))


@dataclass(frozen=True)
class CubeBake:
    """Result of bake_cubemap: faces (6, N, N, 3) float64 linear radiance and ray counts."""

    faces: np.ndarray
    rays: int  # primary rays cast (N^2 * 6 * supersample^2)
    shadow_rays: int
    hit_fraction: float  # primary rays that met geometry


def shade_hits(points, normals, view, albedo, lights, ambient, occluders=(), offset: float = 0.0) -> np.ndarray:
    """Radiance leaving hit points towards the probe: albedo * (ambient + sum of lights).

    points, normals (unit), view (unit ray directions, probe -> point), albedo: (k, 3).
    Normals are turned to face the probe (two-sided). A directional light adds
    ``color * intensity * max(n.l, 0)``; a point light the same times 1 / d^2. Lights with
    ``casts_shadows`` are tested with one ray per lit point against every ``occluders``
    scene (objects with ``cast``), starting ``offset`` along the normal. Returns (k, 3)
    and the number of shadow rays as ``(radiance, n_shadow_rays)``.
    """
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    v = np.asarray(view, np.float64)
    flip = np.einsum("ij,ij->i", n, v) > 0
    n = np.where(flip[:, None], -n, n)
    light_sum = np.zeros_like(p)
    light_sum += np.asarray(ambient, np.float64)
    n_shadow = 0
    for light in lights:
        if light.type == "directional":
            ld = np.broadcast_to(np.asarray(light.direction, np.float64), p.shape)
            atten = np.ones(p.shape[0])
            tmax = np.full(p.shape[0], np.inf)
        else:
            vec = np.asarray(light.position, np.float64) - p
            dist = np.linalg.norm(vec, axis=1)
            ok = dist > 0
            ld = np.where(ok[:, None], vec / np.where(ok, dist, 1.0)[:, None], 0.0)
            atten = np.where(ok, 1.0 / np.where(ok, dist * dist, 1.0), 0.0)
            tmax = np.maximum(dist - offset, 0.0)
        ndl = np.maximum(np.einsum("ij,ij->i", n, ld), 0.0) * atten
        if light.casts_shadows and occluders:
            lit = np.flatnonzero(ndl > 0)
            if lit.size:
                o = p[lit] + n[lit] * offset
                blocked = np.zeros(lit.size, bool)
                for occ in occluders:
                    blocked |= occ.cast(o, ld[lit], tmax[lit]).hit
                    n_shadow += lit.size
                ndl[lit[blocked]] = 0.0
        light_sum += np.outer(ndl, np.asarray(light.color, np.float64) * float(light.intensity))
    return np.asarray(albedo, np.float64) * light_sum, n_shadow


def bake_cubemap(scene_rays, probe, resolution: int, environment, *, geometry: SceneGeometry | None = None,
                 lights=(), occluders=None, ambient=None, supersample: int = C.CUBEMAP_SUPERSAMPLE) -> CubeBake:
    """Trace the cube map seen from ``probe`` through Embree.

    scene_rays: an object with ``cast(origins, directions, tmax) -> RayHits`` (a
    queries.HiPolyScene built on ``geometry.positions`` / ``geometry.faces``), or None for
    no geometry. probe: (3,) object units. resolution: face size N. environment: callable
    (k, 3) unit directions -> (k, 3) radiance, seen by rays that miss. geometry: the
    shading attributes of scene_rays' triangles (needed when scene_rays is given).
    lights: scene.Light-like objects. occluders: scenes shadow rays are tested against
    (default: scene_rays only). ambient: (3,) ambient radiance of the hits (default:
    hemisphere_ambient(environment)). supersample: n -> n x n rays per texel, box-averaged.

    Every texel gets the mean radiance of its sub-texel rays (one ray at the centre for
    supersample = 1), so the result is deterministic. Returns CubeBake.
    """
    n = int(resolution)
    ss = int(supersample)
    if n < 1 or ss < 1:
        raise BakeError(f"cube resolution and supersample must be >= 1, got {resolution}, {supersample}")
    probe = np.asarray(probe, np.float64).reshape(3)
    if not np.isfinite(probe).all():
        raise BakeError(f"probe must be finite, got {probe}")
    if scene_rays is not None and geometry is None:
        raise BakeError("bake_cubemap: scene_rays given without its geometry")
    dirs = np.ascontiguousarray(texel_directions(n * ss).reshape(-1, 3))
    k = dirs.shape[0]
    radiance = np.empty((k, 3), np.float64)
    n_shadow = 0
    hit_fraction = 0.0
    if scene_rays is None or geometry.n_triangles == 0:
        radiance[:] = environment(dirs)
    else:
        hits = scene_rays.cast(np.broadcast_to(probe, (k, 3)), dirs)
        radiance[:] = environment(dirs)  # every ray (one pass, no gather); hits are overwritten below
        idx = np.flatnonzero(hits.hit)
        hit_fraction = idx.size / k
        if idx.size:
            tri = hits.triangle[idx]
            pts = probe + hits.t[idx, None] * dirs[idx]
            nrm = np.einsum("kc,kcj->kj", hits.bary[idx], geometry.corner_normals[tri])
            length = np.linalg.norm(nrm, axis=1, keepdims=True)
            nrm = nrm / np.where(length > 0, length, 1.0)
            amb = hemisphere_ambient(environment) if ambient is None else np.asarray(ambient, np.float64)
            offset = C.SHADOW_RAY_OFFSET_REL * max(geometry.diagonal, 1e-30)
            occ = (scene_rays,) if occluders is None else tuple(occluders)
            radiance[idx], n_shadow = shade_hits(pts, nrm, dirs[idx], geometry.albedo[tri], lights, amb, occ, offset)
    faces = radiance.reshape(6, n * ss, n * ss, 3)
    if ss > 1:
        faces = box_downsample(faces, ss)
    return CubeBake(faces, k, n_shadow, hit_fraction)


# --------------------------------------------------------------- glossy mips
def lobe_radius(level: int, face_size: int) -> float:
    """theta_L = (pi / 2) 2^L / N: the angular size of one level-L texel at a face centre."""
    return (math.pi / 2.0) * (2.0 ** level) / face_size


def phong_exponent(level: int, face_size: int) -> float:
    """Phong exponent s_L = 2 / theta_L^2 - 2 of glossy level L (level 0: the mirror trace's nominal value)."""
    th = lobe_radius(level, face_size)
    return 2.0 / (th * th) - 2.0


def glossy_level_count(face_size: int) -> int:
    """Levels 0..L_max with theta_L <= GLOSSY_MAX_LOBE_RADIUS and at least one texel per face."""
    n = int(face_size)
    levels = 1
    while (n >> levels) >= 1 and lobe_radius(levels, n) <= C.GLOSSY_MAX_LOBE_RADIUS:
        levels += 1
    return levels


def phong_lobe_samples(exponent: float, rings: int = C.GLOSSY_RINGS, spokes: int = C.GLOSSY_SPOKES) -> np.ndarray:
    """(rings * spokes, 3) unit directions around +Z, each of equal weight under the lobe cos^s.

    The lobe's density over the hemisphere is proportional to cos^s(theta) sin(theta): its
    cumulative distribution in theta is 1 - cos^(s + 1)(theta), so ring i sits at
    cos(theta_i) = (1 - (i + 0.5) / rings)^(1 / (s + 1)); spokes are evenly spaced in phi,
    each ring turned by the golden angle so rings do not line up.
    """
    s = max(float(exponent), 0.0)
    f = (np.arange(rings) + 0.5) / rings
    cos_t = (1.0 - f) ** (1.0 / (s + 1.0))
    sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
    phi = 2.0 * math.pi * (np.arange(spokes)[None, :] + 0.5) / spokes + \
        np.arange(rings)[:, None] * math.pi * (3.0 - math.sqrt(5.0))
    x = sin_t[:, None] * np.cos(phi)
    y = sin_t[:, None] * np.sin(phi)
    z = np.broadcast_to(cos_t[:, None], phi.shape)
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def _frames(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents orthogonal to each unit c (k, 3)."""
    helper = np.where((np.abs(c[:, 1]) < 0.9)[:, None], (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))
    t1 = np.cross(helper, c)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(c, t1)


def convolve_phong(source, out_size: int, exponent: float, chunk: int = 1024, threads: int | None = None) -> np.ndarray:
    """Cube faces (6, out, out, c): ``source`` convolved with the normalised Phong lobe of ``exponent``.

    Each output texel centre c gets the mean of bilinear lookups of ``source`` at
    phong_lobe_samples(exponent) rotated to c (equal weights: the quadrature is normalised,
    so a constant environment stays exactly constant). Chunks of ``chunk`` output texels
    run on ``threads`` threads (default: available cores; numpy releases the GIL).
    """
    from ..compute.queries import default_workers

    threads = default_workers() if threads is None else int(threads)
    src = _check_faces(source)
    padded = pad_faces(src)
    local = phong_lobe_samples(exponent)
    centres = texel_directions(out_size).reshape(-1, 3)
    out = np.empty((centres.shape[0], src.shape[3]), np.float64)

    def work(a: int) -> None:
        c = centres[a:a + chunk]
        t1, t2 = _frames(c)
        d = (local[None, :, 0:1] * t1[:, None, :] + local[None, :, 1:2] * t2[:, None, :]
             + local[None, :, 2:3] * c[:, None, :])
        values, _ = sample_cube(src, d, padded=padded)
        out[a:a + chunk] = values.mean(axis=1)

    starts = range(0, centres.shape[0], chunk)
    if threads > 1 and len(starts) > 1:
        import concurrent.futures as cf

        with cf.ThreadPoolExecutor(max_workers=threads) as ex:
            for fut in [ex.submit(work, a) for a in starts]:
                fut.result()
    else:
        for a in starts:
            work(a)
    return out.reshape(6, out_size, out_size, src.shape[3])


def prefilter_glossy(level0, levels: int | None = None) -> tuple[np.ndarray, ...]:
    """The glossy mip chain (module comment): level 0 unchanged, level L = Phong(s_L) convolution.

    level0: (6, N, N, c) with N a power of two. levels: how many (default
    glossy_level_count(N)). Level L (N >> L texels) is computed from the box-filtered
    level-0 chain at level L - 1. Returns a tuple of (6, N >> L, N >> L, c) float64 arrays,
    the shape validator.scene.Material(environment=...) takes.
    """
    f0 = _check_faces(level0)
    n = f0.shape[1]
    if n & (n - 1):
        raise BakeError(f"glossy prefiltering needs a power-of-two face size, got {n}")
    count = glossy_level_count(n) if levels is None else int(levels)
    if not 1 <= count <= glossy_level_count(n):
        raise BakeError(f"levels must be in 1..{glossy_level_count(n)} for face size {n}, got {levels}")
    box = [f0]
    out = [f0]
    for level in range(1, count):
        if len(box) < level:
            box.append(box_downsample(box[-1]))
        out.append(convolve_phong(box[level - 1], n >> level, phong_exponent(level, n)))
    return tuple(out)


def solid_angle_mean(faces) -> np.ndarray:
    """(c,) solid-angle-weighted mean of cube faces (the integral over the sphere / 4 pi)."""
    f = _check_faces(faces)
    w = texel_solid_angles(f.shape[1])
    return np.einsum("frsc,rs->c", f, w) / (6.0 * w.sum())


def solid_angle_variance(faces) -> np.ndarray:
    """(c,) solid-angle-weighted variance of cube faces over the sphere."""
    f = _check_faces(faces)
    w = texel_solid_angles(f.shape[1])
    m = solid_angle_mean(f)
    return np.einsum("frsc,rs->c", (f - m) ** 2, w) / (6.0 * w.sum())


def level_table(face_size: int, levels: int) -> list[dict]:
    """Per level: {level, size, phong_exponent, lobe_radius_rad} (the manifest's record)."""
    return [{"level": L, "size": face_size >> L, "phong_exponent": phong_exponent(L, face_size),
             "lobe_radius_rad": lobe_radius(L, face_size), "filtered": L > 0} for L in range(levels)]
