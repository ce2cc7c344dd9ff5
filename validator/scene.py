"""Plain data the renderer draws: camera, lights, effects (shader variant), mesh, material.

Everything here is numpy arrays and frozen dataclasses; nothing touches OpenGL, so the
scene can be built, inspected and tested without a context (``validator/render.py`` owns
the context).

Conventions (written once, here):

- Space: right-handed, Y up (USD ``upAxis = Y``). World = the asset's space: a mesh vertex is
  at ``positions + translate``.
- UV origin lower-left. Images (normal / height maps) are numpy arrays with the top row first,
  ``row = (1 - v) * height`` — the files' order. ``gl_rows`` is the one place where rows are
  reordered, for GL's bottom-row-first upload.
- Tangent frames: MikkTSpace; ``bitangent = sign * cross(N, T)`` computed per pixel from the
  *unnormalised* interpolated N and T (M. S. Mikkelsen, "Simulation of Wrinkled Surfaces
  Revisited", 2008; ``mikktspace.h``).
- Normal maps hold *encoded* texels ``n * 0.5 + 0.5`` in [0, 1], OpenGL +Y, raw (as read from
  the PNG); the shader decodes ``2 t - 1``.
- Height maps hold normalised texels t in [0, 1]; the displacement along the lo-poly normal,
  outward positive, in object units is ``t * height_scale + height_bias``.
- Colour: everything the renderer gets is *linear* RGB. A base-colour map is decoded from its
  file's encoding exactly once, on the CPU, by ``decode_base_color`` (sRGB -> linear per texel,
  before any filtering) and uploaded as float texels the shader uses as they are; vertex
  colours are linear already (``pipeline.mesh.appearance`` decodes them). Occlusion maps are
  raw (the unoccluded fraction in [0, 1]).
- Cube maps: OpenGL face order (+X, -X, +Y, -Y, +Z, -Z) and orientation (GL spec table
  "Selection of cube map images"); each face array's row 0 is the face's t = 0 edge, which
  for the side faces is the *top* of the picture (GL's cube-map t axis points down), so face
  arrays are uploaded as they are, without the flip 2D textures get. ``cube_face_directions``
  gives the direction of every texel centre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from pipeline.compute.arrays import bounds, used_rows
from pipeline.schema import GROUND, MATERIAL

# --- constants (each with its reason) ---------------------------------------------------------
# Directional lights per draw: uniform arrays are sized by this (a compile-time constant of every
# variant), enough for key + fill + rim + one more.
MAX_LIGHTS = 4
# Shadow-casting lights per draw: one sampler2DShadow per slot (GLSL 330 cannot index sampler
# arrays with a loop variable, so slots are separate samplers selected by an if-chain).
MAX_SHADOW_MAPS = 4
# PCF kernels offered (taps per side; each tap is itself a 2x2 bilinear depth-compare).
PCF_KERNELS = (1, 3, 5)
# The ground receiver plane extends this many bbox diagonals from the asset's centre on each side
# (the pipeline's scene.ground.half_size default).
GROUND_HALF_SIZE_DIAGONALS = GROUND["half_size"].default
# Frame-fit margin: the bounding sphere fills the narrower field of view up to this factor.
FRAME_MARGIN = 1.05
# When |elevation| is within this of 90 degrees the world up is parallel to the view direction;
# the camera's up is then -Z (top view) / +Z (bottom view) so the basis stays well conditioned.
POLE_ELEVATION_DEG = 89.0

SHADING_MODELS = ("constant", "flat", "gouraud", "phong")
NORMAL_MAP_SPACES = ("tangent", "object")
PARALLAX_MODES = ("offset", "steep", "pom")
DEBUG_VIEWS = ("normals", "tangents", "uv", "shadow", "albedo")
# How a base-colour map is sampled outside [0, 1] (UsdUVTexture wrapS / wrapT; glTF samplers).
WRAP_MODES = ("clamp", "repeat", "mirror")


def _vec(value, n: int, name: str) -> tuple[float, ...]:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    if a.shape != (n,) or not np.isfinite(a).all():
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
    return tuple(float(x) for x in a)


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if not n > 0:
        raise ValueError(f"cannot normalise zero vector {v!r}")
    return v / n


def gl_rows(image: np.ndarray) -> np.ndarray:
    """Top-row-first image (h, w, ...) -> GL upload order (bottom row first), contiguous.

    The only row flip of the validator, used for 2D texture upload and framebuffer read-back
    (GL's row 0 is v = 0, the bottom; an image's row 0 is the top, row = (1 - v) * h).
    """
    return np.ascontiguousarray(np.asarray(image)[::-1])


# --------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class Camera:
    """A perspective pinhole camera (world space)."""

    # Eye position.
    eye: tuple[float, float, float]
    # Point looked at.
    target: tuple[float, float, float]
    # Approximate up direction (made orthogonal to the view direction).
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    # Vertical field of view in degrees.
    fov_y_deg: float = 35.0
    # Near / far clip distances along the view axis (0 < near < far).
    near: float = 0.1
    far: float = 100.0

    def __post_init__(self):
        for name in ("eye", "target", "up"):
            object.__setattr__(self, name, _vec(getattr(self, name), 3, name))
        if not (0.0 < self.fov_y_deg < 180.0):
            raise ValueError(f"fov_y_deg must be in (0, 180), got {self.fov_y_deg}")
        if not (0.0 < self.near < self.far and math.isfinite(self.far)):
            raise ValueError(f"need 0 < near < far, got near={self.near} far={self.far}")
        fwd = np.subtract(self.target, self.eye)
        if not np.linalg.norm(fwd) > 0:
            raise ValueError("eye and target coincide")
        if np.linalg.norm(np.cross(fwd, self.up)) <= 1e-9 * np.linalg.norm(fwd) * np.linalg.norm(self.up):
            raise ValueError("up is parallel to the view direction")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) orthonormal float64 world vectors."""
        f = _normalize(np.subtract(self.target, self.eye))
        r = _normalize(np.cross(f, self.up))
        u = np.cross(r, f)
        return r, u, f

    def view_matrix(self, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
        """(4, 4) float64 world-minus-``origin`` -> eye space (OpenGL: looking down -Z), row-major."""
        r, u, f = self.basis()
        e = np.subtract(self.eye, origin)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = r, u, -f
        m[:3, 3] = -m[:3, :3] @ e
        return m

    def projection_matrix(self, aspect: float) -> np.ndarray:
        """(4, 4) float64 standard OpenGL perspective (clip z in [-w, w]), aspect = width / height."""
        t = 1.0 / math.tan(math.radians(self.fov_y_deg) / 2.0)
        n, f = self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0] = t / aspect
        m[1, 1] = t
        m[2, 2] = (f + n) / (n - f)
        m[2, 3] = 2.0 * f * n / (n - f)
        m[3, 2] = -1.0
        return m

    @classmethod
    def frame_bbox(cls, lo, hi, azimuth_deg: float, elevation_deg: float, *, fov_y_deg: float = 35.0,
                   aspect: float = 1.0, margin: float = FRAME_MARGIN, ground: bool = True) -> "Camera":
        """A camera looking at the centre of the world box [lo, hi] so its bounding sphere fits the view.

        azimuth_deg: around +Y, 0 = looking from +Z, 90 = from +X. elevation_deg: above the XZ plane
        (0 = grazing, 90 = top view, negative = from below); any value in [-90, 90] works, the up
        vector switches to -Z / +Z within POLE_ELEVATION_DEG of the poles. aspect = width / height.
        near / far bracket the sphere (and, with ``ground``, the receiver plane up to its edge).
        """
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not (hi >= lo).all():
            raise ValueError(f"bad bbox {lo} {hi}")
        if not -90.0 <= elevation_deg <= 90.0:
            raise ValueError(f"elevation_deg must be in [-90, 90], got {elevation_deg}")
        centre = (lo + hi) / 2.0
        radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-9)
        az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
        direction = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        half_fov = math.radians(fov_y_deg) / 2.0
        half_fov_x = math.atan(math.tan(half_fov) * aspect)
        dist = radius * margin / math.sin(min(half_fov, half_fov_x))
        eye = centre + direction * dist
        if abs(elevation_deg) >= POLE_ELEVATION_DEG:
            up = (math.sin(az) * -math.copysign(1, el), 0.0, -math.cos(az) * math.copysign(1, el))
        else:
            up = (0.0, 1.0, 0.0)
        near = max(dist - radius * 1.5, dist * 0.02)
        far = dist + radius * 1.5
        if ground:
            far = dist + radius + GROUND_HALF_SIZE_DIAGONALS * 2.0 * radius * 1.5
        return cls(eye=tuple(eye), target=tuple(centre), up=up, fov_y_deg=fov_y_deg, near=near, far=far)


# --------------------------------------------------------------------------- lights


@dataclass(frozen=True)
class Light:
    """A directional light."""

    # World direction *towards* the light (normalised on construction).
    direction: tuple[float, float, float] = (0.0, 1.0, 0.0)
    # Linear RGB radiance scale (n.l = 1 with a white diffuse of 1 gives this colour).
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    # Whether a shadow map is rendered for this light (needs Effects.shadows).
    casts_shadows: bool = False

    def __post_init__(self):
        d = _normalize(np.asarray(_vec(self.direction, 3, "direction")))
        object.__setattr__(self, "direction", tuple(float(x) for x in d))
        object.__setattr__(self, "color", _vec(self.color, 3, "color"))
        object.__setattr__(self, "casts_shadows", bool(self.casts_shadows))

    @classmethod
    def from_angles(cls, azimuth_deg: float, elevation_deg: float, **kw) -> "Light":
        """Light whose direction has the azimuth / elevation convention of Camera.frame_bbox."""
        az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
        d = (math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az))
        return cls(direction=d, **kw)


# --------------------------------------------------------------------------- effects

# Integer codes of the define values; the GLSL side names them in shaders/common.glsl.
_SHADING_CODE = {"constant": 0, "flat": 1, "gouraud": 2, "phong": 3}
_PARALLAX_CODE = {None: 0, "offset": 1, "steep": 2, "pom": 3}
_DEBUG_CODE = {None: 0, "normals": 1, "tangents": 2, "uv": 3, "shadow": 4, "albedo": 5}


@dataclass(frozen=True)
class Effects:
    """Which shader features a draw uses: the variant set (Filament / glTF-Sample-Viewer style).

    Features needing per-pixel work (normal maps, parallax) need shading="phong"; the renderer
    refuses (ValueError) effects whose data is missing instead of silently dropping them.
    """

    # "constant" (unlit diffuse), "flat" (faceted: normal from screen derivatives of the position),
    # "gouraud" (Blinn-Phong per vertex), "phong" (Blinn-Phong per pixel; the validation render).
    shading: str = "phong"
    # None, "tangent" (MikkTSpace tangent-space map) or "object" (object-space map).
    normal_map: str | None = None
    # Shadow maps for lights with casts_shadows.
    shadows: bool = False
    # PCF taps per side (1, 3, 5), each a bilinear depth compare.
    pcf_kernel: int = 3
    # Shadow map width = height in texels.
    shadow_resolution: int = 2048
    # Depth-pass glPolygonOffset(factor * (1 + PCF radius), units): slope-scaled + constant depth bias
    # (a wider kernel compares against texels further away on the same slope).
    shadow_slope_bias: float = 2.0
    shadow_constant_bias: float = 2.0
    # Receiver position pushed along the geometric normal by this many shadow texels, scaled by
    # sin(angle to the light) and by the PCF radius (normal-offset shadows, Holbert 2011).
    shadow_normal_offset: float = 1.0
    # None, "offset" (Welsh 2004 offset mapping), "steep" (McGuire & McGuire 2005),
    # "pom" (parallax occlusion mapping, Tatarchuk 2006).
    parallax: str | None = None
    # Layers of the steep / POM ray march (and of the self-shadow march).
    parallax_layers: int = 32
    # Soft self-shadowing of the height field along each light (Tatarchuk 2006); steep / pom only.
    parallax_self_shadow: bool = False
    # Environment reflection (samplerCube) mixed by the material's reflectivity.
    reflection: bool = False
    # None or "normals" (shading normal * 0.5 + 0.5, world), "tangents" (world T * 0.5 + 0.5),
    # "uv" (u, v, 0 after parallax), "shadow" (visibility of light 0: shadow map x self-shadow),
    # "albedo" (the linear diffuse albedo the lighting uses: base-colour map, vertex colour or the
    # material's constant; unlit, no occlusion).
    debug_view: str | None = None

    def __post_init__(self):
        if self.shading not in SHADING_MODELS:
            raise ValueError(f"shading must be one of {SHADING_MODELS}, got {self.shading!r}")
        if self.normal_map not in (None, *NORMAL_MAP_SPACES):
            raise ValueError(f"normal_map must be None or one of {NORMAL_MAP_SPACES}, got {self.normal_map!r}")
        if self.pcf_kernel not in PCF_KERNELS:
            raise ValueError(f"pcf_kernel must be one of {PCF_KERNELS}, got {self.pcf_kernel!r}")
        if not (16 <= int(self.shadow_resolution) <= 8192):
            raise ValueError(f"shadow_resolution must be in [16, 8192], got {self.shadow_resolution}")
        if self.parallax not in (None, *PARALLAX_MODES):
            raise ValueError(f"parallax must be None or one of {PARALLAX_MODES}, got {self.parallax!r}")
        if not (1 <= int(self.parallax_layers) <= 256):
            raise ValueError(f"parallax_layers must be in [1, 256], got {self.parallax_layers}")
        if self.debug_view not in (None, *DEBUG_VIEWS):
            raise ValueError(f"debug_view must be None or one of {DEBUG_VIEWS}, got {self.debug_view!r}")
        per_pixel = self.shading == "phong"
        if self.normal_map is not None and not per_pixel:
            raise ValueError(f"normal_map needs shading='phong', got {self.shading!r}")
        if self.parallax is not None and not per_pixel:
            raise ValueError(f"parallax needs shading='phong', got {self.shading!r}")
        if self.parallax_self_shadow and self.parallax not in ("steep", "pom"):
            raise ValueError("parallax_self_shadow needs parallax='steep' or 'pom'")
        if self.reflection and self.shading in ("constant", "gouraud"):
            raise ValueError(f"reflection needs shading 'flat' or 'phong', got {self.shading!r}")

    def defines(self) -> dict[str, str]:
        """The effect part of the #define set (all keys always present, values are GLSL ints).

        The renderer adds the data-derived ones (HAS_UV, HAS_TANGENTS, SHADOW_MAP_COUNT,
        MAX_LIGHTS); together they key the program cache. Parameters that do not change the
        code (layer count, bias sizes, shadow resolution) are uniforms, not defines.
        """
        return {
            "SHADING_MODEL": str(_SHADING_CODE[self.shading]),
            "HAS_NORMAL_MAP": str(int(self.normal_map is not None)),
            "NORMAL_MAP_OBJECT_SPACE": str(int(self.normal_map == "object")),
            "HAS_SHADOWS": str(int(self.shadows)),
            "PCF_KERNEL": str(self.pcf_kernel),
            "PARALLAX_MODE": str(_PARALLAX_CODE[self.parallax]),
            "PARALLAX_SELF_SHADOW": str(int(self.parallax_self_shadow)),
            "HAS_REFLECTION": str(int(self.reflection)),
            "DEBUG_VIEW": str(_DEBUG_CODE[self.debug_view]),
        }

    def for_ground(self) -> "Effects":
        """The receiver plane's variant: same shading, shadows and debug view, no material maps."""
        return replace(self, normal_map=None, parallax=None, parallax_self_shadow=False, reflection=False,
                       shading="phong" if self.shading == "gouraud" else self.shading)

    @classmethod
    def full(cls, mesh: "RenderMesh", material: "Material", lights=(), **overrides) -> "Effects":
        """Everything the data supports, per-pixel Phong: the full validation render.

        Normal map in the material's space when there is one (and the mesh has what it needs),
        POM with self-shadowing when there is a height map, shadows when a light casts them,
        reflection when there is an environment and reflectivity > 0. ``overrides`` win.
        """
        has_nm = material.normal_map is not None and mesh.uvs is not None and (
            material.normal_map_space == "object" or mesh.tangents is not None)
        has_par = material.height_map is not None and mesh.uvs is not None and mesh.tangents is not None
        kw = dict(
            shading="phong",
            normal_map=material.normal_map_space if has_nm else None,
            shadows=any(light.casts_shadows for light in lights),
            parallax="pom" if has_par else None,
            parallax_self_shadow=has_par,
            reflection=material.environment is not None and material.reflectivity > 0,
        )
        kw.update(overrides)
        return cls(**kw)


# --------------------------------------------------------------------------- mesh


def _f32(a, shape_tail: tuple[int, ...], name: str, *, allow_none: bool = False):
    if a is None:
        if allow_none:
            return None
        raise ValueError(f"{name} is required")
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.float32))
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        raise ValueError(f"{name} must be (n, {', '.join(map(str, shape_tail))}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has non-finite values")
    return arr


@dataclass(frozen=True, eq=False)
class RenderMesh:
    """A GPU-ready indexed triangle mesh (identity-hashed: the renderer caches buffers per object).

    positions: (v, 3) float32 local coordinates (small: re-centred), world = positions + translate.
    normals: (v, 3) float32 unit vertex normals.
    uvs: (v, 2) float32, origin lower-left, or None (hi-poly reference).
    tangents: (v, 4) float32 MikkTSpace xyz + bitangent sign w = +-1, or None.
    indices: (m, 3) uint32, counter-clockwise = front.
    translate: (3,) float64 world offset of the local coordinates.
    colors: (v, 3) float32 linear RGB vertex colours in [0, 1], or None; when present they are the
    diffuse albedo (the material's diffuse constant is not used), as the build bakes them.
    parts: (p + 1,) int64 triangle offsets, 0 first and m last, or None: triangles [parts[i],
    parts[i + 1]) are part i, drawn with the material's base_color_parts[i] (a hi-poly whose parts
    have base-colour textures of their own).
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray | None
    tangents: np.ndarray | None
    indices: np.ndarray
    translate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    colors: np.ndarray | None = None
    parts: np.ndarray | None = None

    def __post_init__(self):
        pos = _f32(self.positions, (3,), "positions")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "normals", _f32(self.normals, (3,), "normals"))
        object.__setattr__(self, "uvs", _f32(self.uvs, (2,), "uvs", allow_none=True))
        object.__setattr__(self, "tangents", _f32(self.tangents, (4,), "tangents", allow_none=True))
        object.__setattr__(self, "translate", _vec(self.translate, 3, "translate"))
        object.__setattr__(self, "colors", _f32(self.colors, (3,), "colors", allow_none=True))
        idx = np.asarray(self.indices)
        if idx.ndim != 2 or idx.shape[1] != 3 or idx.shape[0] == 0:
            raise ValueError(f"indices must be (m, 3) with m > 0, got {idx.shape}")
        if idx.min() < 0 or idx.max() >= pos.shape[0]:
            raise ValueError("indices out of range")
        object.__setattr__(self, "indices", np.ascontiguousarray(idx, dtype=np.uint32))
        n = pos.shape[0]
        for name in ("normals", "uvs", "tangents", "colors"):
            a = getattr(self, name)
            if a is not None and a.shape[0] != n:
                raise ValueError(f"{name} has {a.shape[0]} rows, positions {n}")
        if self.tangents is not None and self.uvs is None:
            raise ValueError("tangents without uvs")
        if self.parts is not None:
            parts = np.asarray(self.parts, dtype=np.int64).reshape(-1)
            if parts.size < 2 or parts[0] != 0 or parts[-1] != idx.shape[0] or (np.diff(parts) < 0).any():
                raise ValueError(f"parts must be ascending triangle offsets from 0 to {idx.shape[0]}, got {parts}")
            object.__setattr__(self, "parts", parts)

    @property
    def n_triangles(self) -> int:
        return int(self.indices.shape[0])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World bbox (lo, hi) float64 of the referenced vertices (copies of a cached value)."""
        lo, hi = self._bounds
        return lo.copy(), hi.copy()

    @cached_property
    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        used = used_rows(self.positions.shape[0], self.indices)
        p = (self.positions if used.all() else self.positions[used]).astype(np.float64) + np.asarray(self.translate)
        return bounds(p)

    @classmethod
    def from_corners(cls, points, faces, corner_normals, corner_uvs=None, corner_tangents=None,
                     translate=(0.0, 0.0, 0.0), corner_colors=None) -> "RenderMesh":
        """Weld per-corner attributes ((m, 3, k) arrays, as in USD faceVarying) into a vertex buffer
        (corner_colors: (m, 3, 3) linear RGB vertex colours, or None)."""
        points = np.asarray(points)
        faces = np.asarray(faces, dtype=np.int64)
        arrays = [points[faces].astype(np.float32), np.asarray(corner_normals, np.float32)]
        if corner_uvs is not None:
            arrays.append(np.asarray(corner_uvs, np.float32))
        if corner_tangents is not None:
            if corner_uvs is None:
                raise ValueError("corner_tangents without corner_uvs")
            arrays.append(np.asarray(corner_tangents, np.float32))
        if corner_colors is not None:
            arrays.append(np.asarray(corner_colors, np.float32))
        from pipeline.mesh.weld import weld_corners

        verts, index = weld_corners(*arrays)
        return cls(positions=verts[0], normals=verts[1],
                   uvs=verts[2] if corner_uvs is not None else None,
                   tangents=verts[3] if corner_tangents is not None else None,
                   indices=index, translate=translate, colors=verts[-1] if corner_colors is not None else None)

    @classmethod
    def from_usd_dict(cls, d: dict) -> "RenderMesh":
        """The lo-poly mesh from ``pipeline.export.usd.read_asset_usd`` (points + translate, faceVarying corners)."""
        if d.get("corner_normals") is None:
            raise ValueError("the USD mesh has no normals")
        return cls.from_corners(d["points"], d["face_indices"], d["corner_normals"], d.get("corner_uvs"),
                                d.get("corner_tangents"), translate=d.get("translate", (0.0, 0.0, 0.0)))

    @classmethod
    def from_mesh(cls, positions, faces, corner_normals=None) -> "RenderMesh":
        """The hi-poly reference (no uvs / tangents), re-centred to its bbox centre for float32.

        positions (n, 3) float64, faces (m, 3) int; corner_normals (m, 3, 3) or None for smooth
        area-weighted vertex normals (a face whose normal cancels keeps its face normal).
        """
        p = np.asarray(positions, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        used = p[used_rows(p.shape[0], faces)]
        centre = np.add(*bounds(used)) / 2.0
        local = p - centre
        if corner_normals is not None:
            return cls.from_corners(local, faces, corner_normals, translate=tuple(centre))
        tri = local[faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
        vn = np.zeros_like(local)
        for k in range(3):
            np.add.at(vn, faces[:, k], fn)
        length = np.linalg.norm(vn, axis=1)
        ok = length > 0
        vn[ok] /= length[ok, None]
        vn[~ok] = (0.0, 1.0, 0.0)
        return cls(positions=local, normals=vn, uvs=None, tangents=None, indices=faces, translate=tuple(centre))


# --------------------------------------------------------------------------- material


def cube_face_directions(size: int) -> np.ndarray:
    """(6, size, size, 3) float64 unit directions of the texel centres of a cube map.

    Face order +X, -X, +Y, -Y, +Z, -Z; index [face, row, col] with row = GL's t and col = s
    (GL spec 4.6, table 8.19: sc, tc per major axis; s = (sc / |ma| + 1) / 2).
    """
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    b, a = np.meshgrid(c, c, indexing="ij")  # b = tc (rows), a = sc (columns)
    one = np.ones_like(a)
    faces = [
        (one, -b, -a),   # +X: sc = -z, tc = -y
        (-one, -b, a),   # -X: sc = +z, tc = -y
        (a, one, b),     # +Y: sc = +x, tc = +z
        (a, -one, -b),   # -Y: sc = +x, tc = -z
        (a, -b, one),    # +Z: sc = +x, tc = -y
        (-a, -b, -one),  # -Z: sc = -x, tc = -y
    ]
    d = np.stack([np.stack(f, axis=-1) for f in faces])
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _image(a, channels: int, name: str):
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float32)
    if channels == 1 and arr.ndim == 3 and arr.shape[2] >= 1:
        arr = arr[..., 0]
    if channels == 3 and arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[..., :3]
    want = 2 if channels == 1 else 3
    if arr.ndim != want or (channels == 3 and arr.shape[2] != 3) or min(arr.shape[:2]) < 1:
        raise ValueError(f"{name} must be (h, w{', 3' if channels == 3 else ''}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has non-finite texels")
    return np.ascontiguousarray(arr)


def _environment(env):
    """(6, s, s, 3) or a sequence of mip levels of halving size -> tuple of (6, s_i, s_i, 3) float32."""
    if env is None:
        return None
    levels = [env] if isinstance(env, np.ndarray) and env.ndim == 4 else list(env)
    out = []
    for i, lvl in enumerate(levels):
        a = np.ascontiguousarray(np.asarray(lvl, dtype=np.float32)[..., :3])
        if a.ndim != 4 or a.shape[0] != 6 or a.shape[1] != a.shape[2] or a.shape[3] != 3:
            raise ValueError(f"environment level {i} must be (6, s, s, 3), got {a.shape}")
        if i and a.shape[1] != max(out[0].shape[1] >> i, 1):
            raise ValueError(f"environment level {i} is {a.shape[1]}, expected {max(out[0].shape[1] >> i, 1)}")
        if not np.isfinite(a).all():
            raise ValueError(f"environment level {i} has non-finite texels")
        out.append(a)
    return tuple(out)


def read_image(path) -> np.ndarray:
    """(h, w, c) float32 texels of an image file, top row first, raw (no colour conversion):
    pipeline.export.images.read_image (8/16-bit files scaled as OpenImageIO does, at half its cost);
    OSError when the file cannot be read."""
    from pipeline.errors import ExportError
    from pipeline.export.images import read_image as read

    try:
        return read(path)
    except ExportError as exc:
        raise OSError(str(exc)) from exc


def srgb_declared(color_space) -> bool:
    """Whether a UsdUVTexture's ``sourceColorSpace`` makes its 8-bit texels sRGB codes: "sRGB", and
    "auto" (or unset) on the 8-bit colour files the build writes; only "raw" keeps them linear."""
    return str(color_space or "auto").lower() != "raw"


def decode_base_color(raw: np.ndarray, color_space, scale=(1.0, 1.0, 1.0, 1.0), bias=(0.0, 0.0, 0.0, 0.0)
                      ) -> np.ndarray:
    """(h, w, 3) float32 linear albedo of a base-colour texture as UsdUVTexture's ``outputs:rgb``
    gives it: the raw texels (h, w, c) in [0, 1] (one channel is grey) decoded from sRGB once when
    ``srgb_declared(color_space)``, then ``* scale + bias`` (their rgb parts; None = identity).
    Non-finite texels become 0 before decoding (the renderer refuses them)."""
    from pipeline.mesh.appearance import srgb_to_linear

    a = np.asarray(raw, np.float64)
    a = a[..., None] if a.ndim == 2 else a
    rgb = a[..., :3] if a.shape[2] >= 3 else np.repeat(a[..., :1], 3, axis=2)
    rgb = np.clip(np.nan_to_num(rgb, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    if srgb_declared(color_space):
        rgb = srgb_to_linear(rgb)
    s = np.asarray(scale if scale is not None else (1.0,) * 4, np.float64)[:3]
    b = np.asarray(bias if bias is not None else (0.0,) * 4, np.float64)[:3]
    return np.ascontiguousarray(rgb * s + b, dtype=np.float32)


def decode_occlusion(raw: np.ndarray, scale=(1.0, 1.0, 1.0, 1.0), bias=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """(h, w) float32 occlusion (unoccluded fraction) of a raw texture as UsdUVTexture's ``outputs:r``
    gives it: channel 0 ``* scale[0] + bias[0]``, clipped to [0, 1] (non-finite texels: 1, open)."""
    a = np.asarray(raw, np.float64)
    r = a if a.ndim == 2 else a[..., 0]
    s = float(np.asarray(scale)[0]) if scale is not None else 1.0
    b = float(np.asarray(bias)[0]) if bias is not None else 0.0
    r = np.nan_to_num(r, nan=1.0, posinf=1.0, neginf=0.0) * s + b
    return np.ascontiguousarray(np.clip(r, 0.0, 1.0), dtype=np.float32)


def phong_exponent_and_reflectivity(d: dict) -> tuple[float, float]:
    """(shininess, reflectivity) of a read_asset_usd dict: lopoly:shininess / lopoly:reflectivity,
    else inverted from UsdPreviewSurface roughness (s = 2 / r^2 - 2) and metallic."""
    surface = (d.get("material") or {}).get("surface", {})
    shininess = d.get("shininess")
    if shininess is None:
        r = surface.get("roughness")
        shininess = 2.0 / max(r, 1e-3) ** 2 - 2.0 if r is not None else MATERIAL["shininess"].default
    reflectivity = d.get("reflectivity")
    if reflectivity is None:
        reflectivity = surface.get("metallic") or 0.0
    return float(shininess), float(reflectivity)


@dataclass(frozen=True, eq=False)
class Material:
    """Blinn-Phong surface + optional maps (identity-hashed: the renderer caches textures per object)."""

    # Linear RGB albedo (default: the pipeline's material defaults, pipeline/schema.py MATERIAL).
    diffuse: tuple[float, float, float] = MATERIAL["diffuse"].default
    # Linear RGB specular colour of the Blinn-Phong lobe.
    specular: tuple[float, float, float] = MATERIAL["specular"].default
    # Blinn-Phong exponent (>= 0).
    shininess: float = MATERIAL["shininess"].default
    # 0..1 mix towards the environment reflection.
    reflectivity: float = MATERIAL["reflectivity"].default
    # (h, w, 3) encoded texels n * 0.5 + 0.5 in [0, 1], top row first, or None.
    normal_map: np.ndarray | None = None
    # "tangent" (MikkTSpace, OpenGL +Y) or "object" (object-space normals).
    normal_map_space: str = "tangent"
    # (h, w) normalised height texels t in [0, 1], top row first, or None.
    height_map: np.ndarray | None = None
    # Displacement along the normal = t * height_scale + height_bias (object units).
    height_scale: float = 1.0
    height_bias: float = 0.0
    # Cube map (6, s, s, 3) linear RGB in OpenGL face order, or a sequence of mip levels (each half
    # the previous size, e.g. glossy pre-filtered levels); stored as a tuple of levels.
    environment: tuple | np.ndarray | None = None
    # (h, w, 3) LINEAR albedo texels, top row first (already decoded: decode_base_color), or None.
    # Sampled at the mesh's uvs it replaces ``diffuse`` (UsdPreviewSurface: a connected
    # diffuseColor is the texture's output, not a product with the input's value).
    base_color_map: np.ndarray | None = None
    # (h, w) unoccluded fraction in [0, 1], top row first (decode_occlusion), or None; it scales the
    # ambient and environment terms only, never the direct lights.
    occlusion_map: np.ndarray | None = None
    # (wrap along u, wrap along v) of the base-colour map, each one of WRAP_MODES (the build's maps
    # stay inside their charts: clamp; a hi-poly's own texture usually repeats).
    base_color_wrap: tuple[str, str] = ("clamp", "clamp")
    # One (LINEAR albedo texels (h, w, 3), (wrap along u, wrap along v)) per part of the mesh
    # (RenderMesh.parts), instead of base_color_map: part i is drawn with its own map.
    base_color_parts: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "diffuse", _vec(self.diffuse, 3, "diffuse"))
        object.__setattr__(self, "specular", _vec(self.specular, 3, "specular"))
        for name in ("shininess", "reflectivity", "height_scale", "height_bias"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite")
            object.__setattr__(self, name, v)
        if self.shininess < 0:
            raise ValueError("shininess must be >= 0")
        if self.normal_map_space not in NORMAL_MAP_SPACES:
            raise ValueError(f"normal_map_space must be one of {NORMAL_MAP_SPACES}")
        object.__setattr__(self, "normal_map", _image(self.normal_map, 3, "normal_map"))
        object.__setattr__(self, "height_map", _image(self.height_map, 1, "height_map"))
        object.__setattr__(self, "environment", _environment(self.environment))
        object.__setattr__(self, "base_color_map", _image(self.base_color_map, 3, "base_color_map"))
        object.__setattr__(self, "occlusion_map", _image(self.occlusion_map, 1, "occlusion_map"))
        wrap = tuple(self.base_color_wrap)
        if len(wrap) != 2 or any(w not in WRAP_MODES for w in wrap):
            raise ValueError(f"base_color_wrap must be two of {WRAP_MODES}, got {self.base_color_wrap!r}")
        object.__setattr__(self, "base_color_wrap", wrap)
        parts = []
        for i, (texels, part_wrap) in enumerate(self.base_color_parts):
            part_wrap = tuple(part_wrap)
            if len(part_wrap) != 2 or any(w not in WRAP_MODES for w in part_wrap):
                raise ValueError(f"base_color_parts[{i}] wrap must be two of {WRAP_MODES}, got {part_wrap!r}")
            parts.append((_image(texels, 3, f"base_color_parts[{i}]"), part_wrap))
        if parts and self.base_color_map is not None:
            raise ValueError("base_color_parts replace base_color_map: give one or the other")
        object.__setattr__(self, "base_color_parts", tuple(parts))

    def without_occlusion(self) -> "Material":
        """The same material (same map arrays) without its occlusion map."""
        return replace(self, occlusion_map=None) if self.occlusion_map is not None else self

    @classmethod
    def from_usd_dict(cls, d: dict, *, normal_map_space: str = "tangent", environment=None) -> "Material":
        """The material of ``pipeline.export.usd.read_asset_usd``'s dict, loading resolved textures with OIIO.

        normal_map_space picks the tangent-space map (wired to inputs:normal) or the object-space
        one (the ObjectNormalTexture prim). Shininess is lopoly:shininess, else inverted from
        roughness (s = 2 / r^2 - 2). ``environment`` (cube faces) is passed in: the USD stores a
        latlong DomeLight, converting it is pipeline/environment/cubemap.py's job. The base-colour
        and occlusion textures (wired to diffuseColor / occlusion) are decoded as their
        UsdUVTexture says (decode_base_color, decode_occlusion).
        """
        surface = (d.get("material") or {}).get("surface", {})
        shininess, reflectivity = phong_exponent_and_reflectivity(d)
        textures = d.get("textures") or {}
        key = "normal" if normal_map_space == "tangent" else "object_normal"
        normal = height = None
        if key in textures and textures[key].get("resolved"):
            normal = read_image(textures[key]["resolved"])
        if "height" in textures and textures["height"].get("resolved"):
            height = read_image(textures["height"]["resolved"])[..., 0]
        base = occlusion = None
        info = textures.get("base_color")
        if info and info.get("resolved"):
            base = decode_base_color(read_image(info["resolved"]), info.get("sourceColorSpace"), info.get("scale"),
                                     info.get("bias"))
        info = textures.get("occlusion")
        if info and info.get("resolved"):
            occlusion = decode_occlusion(read_image(info["resolved"]), info.get("scale"), info.get("bias"))
        return cls(
            diffuse=surface.get("diffuseColor") or MATERIAL["diffuse"].default,
            specular=surface.get("specularColor") or MATERIAL["specular"].default,
            shininess=float(shininess),
            reflectivity=float(reflectivity),
            normal_map=normal,
            normal_map_space=normal_map_space,
            height_map=height,
            height_scale=float(d.get("height_scale") if d.get("height_scale") is not None else 1.0),
            height_bias=float(d.get("height_bias") if d.get("height_bias") is not None else 0.0),
            environment=environment,
            base_color_map=base,
            occlusion_map=occlusion,
        )


def environment_lod(shininess: float, face_size: int, levels: int) -> float:
    """Cube-map mip level for a Blinn-Phong lobe: where a texel is as wide as the lobe.

    The lobe's angular radius is taken as sqrt(2 / (s + 2)) radians (the Beckmann slope paired
    with a Phong exponent, Walter et al. 2007 — the same mapping pipeline/export/usd.py uses for
    roughness); a level-0 texel spans (pi / 2) / face_size radians. Clamped to [0, levels - 1];
    0 when there is one level.
    """
    if levels <= 1:
        return 0.0
    lobe = math.sqrt(2.0 / (max(shininess, 0.0) + 2.0))
    texel = (math.pi / 2.0) / face_size
    return float(min(max(math.log2(lobe / texel), 0.0), levels - 1))


__all__ = [
    "Camera", "Light", "Effects", "RenderMesh", "Material", "cube_face_directions", "environment_lod",
    "gl_rows", "read_image", "decode_base_color", "decode_occlusion", "srgb_declared", "MAX_LIGHTS", "MAX_SHADOW_MAPS", "GROUND_HALF_SIZE_DIAGONALS",
]
