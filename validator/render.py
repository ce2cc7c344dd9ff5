"""Headless OpenGL renderer of one asset on a ground receiver plane (moderngl, EGL, Mesa llvmpipe).

Public API (data types in ``validator/scene.py``)::

    with Renderer() as r:                                   # one EGL context, programs cached
        res = r.render(mesh, material, camera, lights, effects, size=(512, 512), ground=True)
        res.color      # (h, w, 3) float32 linear RGB, row 0 = top of the image
        res.depth      # (h, w) float32 eye-space distance along the view axis, inf = background
        res.coverage   # (h, w) float32 1 on asset pixels (fractional at edges with MSAA)
        res.ground     # (h, w) float32 1 on ground-plane pixels
        res.timings    # ms per pass: upload, shadow, main, readback, total
        res.defines    # the asset draw's #define set
        r.cache_stats  # {define key: {"compiles": 1, "hits": n}}

Passes of one render():

1. upload — vertex buffers / textures of a mesh or material not seen before (cached per object,
   released when the object is garbage collected or by ``Renderer.forget``).
2. shadow — for each light with ``casts_shadows`` (when ``effects.shadows``): depth-only draw of
   the asset into a ``shadow_resolution``² DEPTH_COMPONENT24 texture, orthographic along the
   light. The projection's x/y fit the casters (the asset's bbox: the only caster, so every texel
   goes to it) and its depth range the whole scene including the ground, so receivers compare
   inside [0, 1]; a receiver outside the map is lit. Culling is off in this pass so open meshes
   cast from both sides; acne is handled by glPolygonOffset(slope, constant) in the depth pass and
   a normal offset at lookup (Holbert 2011), both scaled with the PCF radius.
3. main — back-face culling and depth test on, standard perspective projection (clipping by GL),
   drawn into RGBA32F colour + RG32F coverage attachments and a depth texture; MSAA only when
   ``samples > 0`` (off by default: determinism), resolved by a blit.
4. readback — glReadPixels into numpy, rows flipped once to top-first (``scene.gl_rows``).

Each pass ends with glFinish so its time is its own. The first draw of a new define set also
pays Mesa's JIT of that shader variant (llvmpipe compiles it then), counted in its "main" time;
steady-state numbers are from the second draw on (``bench`` below warms up first).
The ground receiver is a quad GROUND_HALF_SIZE_DIAGONALS bbox diagonals wide at the bbox minimum
(``ground_offset`` lower), grey and matte, drawn with its own variant (``Effects.for_ground``).

References: Williams 1978 (shadow maps), Reeves et al. 1987 (percentage-closer filtering),
Holbert 2011 (normal-offset shadows), Mikkelsen 2008 (MikkTSpace decode), Welsh 2004 (offset
mapping), McGuire & McGuire 2005 (steep parallax), Tatarchuk 2006 (parallax occlusion mapping,
soft self-shadowing) — each used in ``shaders/mesh.frag``.

Colour: the albedo is the material's base-colour map when it has one (linear float texels, decoded
from sRGB on the CPU before upload, see ``scene.decode_base_color``, so the GPU filters linear
values and nothing decodes twice), else the mesh's vertex colours, else ``Material.diffuse``; the
material's occlusion map scales the ambient and environment terms only. These are data-driven
defines (HAS_BASE_COLOR_MAP, HAS_OCCLUSION_MAP, HAS_VERTEX_COLOR, see ``variant_defines``): an
asset without them compiles the colourless code. Deferred coloured draws carry the albedo and
occlusion the surface pass sampled in a fourth G-buffer texture.

Shader programs: ``shaders/mesh.vert|frag`` (+ ``common.glsl`` via a minimal ``#include``) and
``shaders/shadow.vert|frag``; ``#version 330 core`` and the define block are prepended here, and
each (sources, define set) pair is compiled once and cached (Filament / glTF-Sample-Viewer style
permutations). Every define key is always present, so the key names the variant completely.
"""
from __future__ import annotations

import ctypes
import functools
import re
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import LopolyError
from pipeline.schema import GROUND

from .scene import (
    GROUND_HALF_SIZE_DIAGONALS,
    MAX_LIGHTS,
    MAX_SHADOW_MAPS,
    Camera,
    Effects,
    Light,
    Material,
    RenderMesh,
    environment_lod,
    gl_rows,
)

SHADER_DIR = Path(__file__).resolve().parent.parent / "shaders"
GLSL_VERSION = "#version 330 core"
_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$')

# Texture units.
_UNIT_NORMAL, _UNIT_HEIGHT, _UNIT_ENV, _UNIT_SHADOW0 = 0, 1, 2, 3
_UNIT_GBUF_POSITION, _UNIT_GBUF_ID, _UNIT_GBUF_NORMAL = 8, 9, 10
_UNIT_BASE_COLOR, _UNIT_OCCLUSION, _UNIT_GBUF_ALBEDO = 11, 12, 13
# Meshes of at least this many triangles are shaded deferred when the effects allow it
# (deferrable): on such a mesh forward shading runs Phong + PCF for every fragment drawn, hidden
# ones included, where the deferred surface pass + lighting shade each pixel once.
DEFERRED_MIN_TRIANGLES = 100_000

# Depth of the ortho light box beyond the scene on both ends, as a fraction of its depth extent.
_SHADOW_DEPTH_MARGIN = 0.02
# x/y margin of the light box around the casters, as a fraction of their extent.
_SHADOW_XY_MARGIN = 0.02
# Shadow maps kept per resolution for reuse (a reference and a candidate under two lights).
SHADOW_MAPS_KEPT = 4
# Ground receiver material: matte, the pipeline's default ground albedo (scene.ground.albedo).
GROUND_DIFFUSE = GROUND["albedo"].default
DEFAULT_AMBIENT = (0.05, 0.05, 0.05)

# GL enums used through ctypes (moderngl has no API for writing cube-map mip levels).
_GL_TEXTURE_CUBE_MAP_POSITIVE_X = 0x8515
_GL_RGB = 0x1907
_GL_FLOAT = 0x1406
_GL_TEXTURE_CUBE_MAP = 0x8513
_GL_TEXTURE_MAX_LEVEL = 0x813D
_GL_TEXTURE_CUBE_MAP_SEAMLESS = 0x884F
_GL_TEXTURE_2D = 0x0DE1
_GL_TEXTURE_MIN_FILTER = 0x2801
_GL_LINEAR_MIPMAP_LINEAR = 0x2703
# components -> (sized float internal format, pixel format) of a float32 texture level
_GL_FLOAT_FORMATS = {1: (0x822E, 0x1903), 2: (0x8230, 0x8227), 3: (0x8815, _GL_RGB), 4: (0x8814, 0x1908)}


class RenderError(LopolyError):
    """The renderer could not set up or draw (no EGL context, shader compile failure, bad scene)."""

    kind = "render"


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class RenderResult:
    """One rendered image and its by-products (all arrays top row first)."""

    color: np.ndarray      # (h, w, 3) float32 linear RGB (background where nothing was drawn)
    depth: np.ndarray      # (h, w) float32 eye-space depth (distance along the view axis), inf = background
    coverage: np.ndarray   # (h, w) float32 asset coverage: 1 inside, 0 outside (fractions with MSAA)
    ground: np.ndarray     # (h, w) float32 ground-plane coverage
    timings: dict          # milliseconds: upload, shadow, main, readback, total
    defines: dict          # the asset draw's #define set
    normals: np.ndarray | None = None  # (h, w, 3) float32 world shading normal (render(normals=True))
    shadow0: np.ndarray | None = None  # (h, w) float32 light 0's shadow-map visibility, as the "shadow"
    #                                    debug view shows it (render(normals=True); 1 without shadows)

    @property
    def mask(self) -> np.ndarray:
        """(h, w) bool: pixels at least half covered by the asset."""
        return self.coverage >= 0.5


# --------------------------------------------------------------------------- shader sources


def load_source(name: str, shader_dir: Path = SHADER_DIR, _depth: int = 0) -> str:
    """GLSL text of ``shader_dir/name`` with ``#include "file"`` lines expanded (recursively).

    Each included file is bracketed by ``#line`` directives so compiler messages give the line
    of the file they come from (GLSL's second #line argument is a source-string number: the
    include depth order, 0 = the main file).
    """
    if _depth > 8:
        raise RenderError(f"#include nesting too deep at {name}")
    path = Path(shader_dir) / name
    try:
        text = path.read_text()
    except OSError as exc:
        raise RenderError(f"cannot read shader {path}: {exc}") from exc
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        m = _INCLUDE.match(line)
        if m:
            out.append(f"#line 1 {_depth + 1}")
            out.append(load_source(m.group(1), shader_dir, _depth + 1))
            out.append(f"#line {lineno + 1} {_depth}")
        else:
            out.append(line)
    return "\n".join(out)


def assemble(source: str, defines: dict[str, str]) -> str:
    """``#version`` + one ``#define KEY VALUE`` per item (sorted) + ``#line 1 0`` + source."""
    lines = [GLSL_VERSION]
    for key in sorted(defines):
        if not re.fullmatch(r"[A-Z_][A-Z0-9_]*", key):
            raise RenderError(f"bad define name {key!r}")
        lines.append(f"#define {key} {defines[key]}")
    lines.append("#line 1 0")
    lines.append(source)
    return "\n".join(lines) + "\n"


def variant_defines(effects: Effects, mesh: RenderMesh, material: Material | None,
                    lights: tuple[Light, ...]) -> dict[str, str]:
    """The full #define set of the asset draw: effects + what the data provides.

    Raises RenderError when effects ask for something the data lacks (a normal map without a
    map in the material, tangent-space mapping without tangents, parallax without a height map,
    reflection without an environment, shadows without a casting light, more lights than
    MAX_LIGHTS / MAX_SHADOW_MAPS, a base-colour / occlusion map on a mesh without uvs, colour data
    under Gouraud shading, whose per-vertex lighting cannot take a per-pixel albedo): a validator
    must not silently test less than it says.

    Albedo and occlusion are data-driven: HAS_BASE_COLOR_MAP / HAS_OCCLUSION_MAP are 1 when the
    material has the map, HAS_VERTEX_COLOR when the mesh has colours; without them the define set
    is the uncoloured one (every key 0), whose shader code is the colourless path unchanged.
    """
    d = effects.defines()
    n_shadow = sum(1 for light in lights if light.casts_shadows) if effects.shadows else 0
    if len(lights) > MAX_LIGHTS:
        raise RenderError(f"{len(lights)} lights; at most {MAX_LIGHTS}")
    if n_shadow > MAX_SHADOW_MAPS:
        raise RenderError(f"{n_shadow} shadow-casting lights; at most {MAX_SHADOW_MAPS}")
    if effects.shadows and n_shadow == 0:
        raise RenderError("effects.shadows but no light casts shadows")
    need_uv = effects.normal_map is not None or effects.parallax is not None
    if need_uv and mesh.uvs is None:
        raise RenderError("normal map / parallax need uvs; the mesh has none")
    need_tangents = effects.normal_map == "tangent" or effects.parallax is not None
    if need_tangents and mesh.tangents is None:
        raise RenderError("tangent-space normal map / parallax need tangents; the mesh has none")
    if material is not None:
        if effects.normal_map is not None:
            if material.normal_map is None:
                raise RenderError(f"effects.normal_map={effects.normal_map!r} but the material has no normal map")
            if material.normal_map_space != effects.normal_map:
                raise RenderError(f"effects.normal_map={effects.normal_map!r} but the material's map is "
                                  f"{material.normal_map_space!r} space")
        if effects.parallax is not None and material.height_map is None:
            raise RenderError("effects.parallax but the material has no height map")
        if effects.reflection and material.environment is None:
            raise RenderError("effects.reflection but the material has no environment")
    base = material is not None and (material.base_color_map is not None or bool(material.base_color_parts))
    if material is not None and material.base_color_parts and (
            mesh.parts is None or len(mesh.parts) - 1 != len(material.base_color_parts)):
        raise RenderError(f"the material has {len(material.base_color_parts)} base-colour parts but the mesh "
                          f"{'has no parts' if mesh.parts is None else f'has {len(mesh.parts) - 1}'}")
    occlusion = material is not None and material.occlusion_map is not None
    if (base or occlusion) and mesh.uvs is None:
        raise RenderError("the material has a base-colour / occlusion map but the mesh has no uvs")
    if (base or occlusion or mesh.colors is not None) and effects.shading == "gouraud":
        raise RenderError("gouraud shading cannot take a base-colour / occlusion map or vertex colours")
    d.update({
        "HAS_UV": str(int(mesh.uvs is not None)),
        "HAS_TANGENTS": str(int(mesh.tangents is not None)),
        "SHADOW_MAP_COUNT": str(n_shadow),
        "MAX_LIGHTS": str(MAX_LIGHTS),
        "DEFERRED_PASS": "0",
        "HAS_BASE_COLOR_MAP": str(int(base)),
        "HAS_OCCLUSION_MAP": str(int(occlusion)),
        "HAS_VERTEX_COLOR": str(int(mesh.colors is not None)),
    })
    return d


def coloured(defines: dict[str, str]) -> bool:
    """Whether a define set draws an albedo or occlusion from data (deferred: the G-buffer then
    carries them, sampled by the surface pass)."""
    return any(defines.get(k) == "1" for k in ("HAS_BASE_COLOR_MAP", "HAS_OCCLUSION_MAP", "HAS_VERTEX_COLOR"))


def deferrable(effects: Effects) -> bool:
    """Whether a draw can be shaded per pixel after a surface pass (mesh.frag DEFERRED_PASS): per-pixel
    Phong without maps or debug views, whose lighting needs only position and shading normal."""
    return (effects.shading == "phong" and effects.normal_map is None and effects.parallax is None
            and effects.debug_view is None)


# --------------------------------------------------------------------------- matrices


def _translate(t) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _mat4_bytes(m: np.ndarray) -> bytes:
    """Row-major numpy (…, 4, 4) -> column-major float32 bytes (GL's order)."""
    return np.ascontiguousarray(np.swapaxes(np.asarray(m, np.float64), -1, -2), dtype=np.float32).tobytes()


def _mat3_bytes(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(np.asarray(m, np.float64).T, dtype=np.float32).tobytes()


def _box_corners(lo, hi) -> np.ndarray:
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def light_view_projection(direction, casters_lo, casters_hi, scene_lo, scene_hi) -> np.ndarray:
    """(4, 4) orthographic view-projection of a directional light (render space -> clip).

    Looks along -direction; x / y span the casters' box (plus a small margin), depth spans the
    whole scene box (casters and receivers) so every receiver's depth lies in [0, 1].
    """
    L = np.asarray(direction, np.float64)
    L = L / np.linalg.norm(L)
    f = -L
    up = np.array([0.0, 1.0, 0.0]) if abs(L[1]) < 0.99 else np.array([1.0, 0.0, 0.0])
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = r, u, -f
    c = _box_corners(casters_lo, casters_hi) @ view[:3, :3].T
    s = _box_corners(scene_lo, scene_hi) @ view[:3, :3].T
    x0, y0 = c[:, 0].min(), c[:, 1].min()
    x1, y1 = c[:, 0].max(), c[:, 1].max()
    mx = max(x1 - x0, y1 - y0, 1e-9) * _SHADOW_XY_MARGIN
    x0, x1, y0, y1 = x0 - mx, x1 + mx, y0 - mx, y1 + mx
    near, far = -s[:, 2].max(), -s[:, 2].min()
    mz = max(far - near, 1e-9) * _SHADOW_DEPTH_MARGIN
    near, far = near - mz, far + mz
    ortho = np.eye(4)
    ortho[0, 0], ortho[0, 3] = 2.0 / (x1 - x0), -(x1 + x0) / (x1 - x0)
    ortho[1, 1], ortho[1, 3] = 2.0 / (y1 - y0), -(y1 + y0) / (y1 - y0)
    ortho[2, 2], ortho[2, 3] = -2.0 / (far - near), -(far + near) / (far - near)
    return ortho @ view


_CLIP_TO_UNIT = np.array([[0.5, 0, 0, 0.5], [0, 0.5, 0, 0.5], [0, 0, 0.5, 0.5], [0, 0, 0, 1.0]])


# --------------------------------------------------------------------------- GPU resources


def _ground_mesh() -> RenderMesh:
    """Unit quad in XZ ([-1, 1]^2, y = 0) facing +Y; placed and scaled by its model matrix."""
    p = np.array([[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]], np.float32)
    n = np.tile(np.array([0, 1, 0], np.float32), (4, 1))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    # T = dP/du = +X; B = cross(N, T) = -Z = dP/dv: sign +1.
    t = np.tile(np.array([1, 0, 0, 1], np.float32), (4, 1))
    return RenderMesh(positions=p, normals=n, uvs=uv, tangents=t, indices=np.array([[0, 1, 2], [0, 2, 3]]))


class _MeshGPU:
    _serials = iter(range(1, 1 << 62))  # never reused, unlike id() of a released object

    def __init__(self, ctx, mesh: RenderMesh):
        self.serial = next(_MeshGPU._serials)
        # the arrays themselves (contiguous, as RenderMesh makes them), not a bytes copy of them
        self.buffers = {"in_position": (ctx.buffer(np.ascontiguousarray(mesh.positions)), "3f"),
                        "in_normal": (ctx.buffer(np.ascontiguousarray(mesh.normals)), "3f")}
        if mesh.uvs is not None:
            self.buffers["in_uv"] = (ctx.buffer(np.ascontiguousarray(mesh.uvs)), "2f")
        if mesh.tangents is not None:
            self.buffers["in_tangent"] = (ctx.buffer(np.ascontiguousarray(mesh.tangents)), "4f")
        if mesh.colors is not None:
            self.buffers["in_color"] = (ctx.buffer(np.ascontiguousarray(mesh.colors)), "3f")
        self.ibo = ctx.buffer(np.ascontiguousarray(mesh.indices))
        self.vaos: dict[int, object] = {}
        self.ctx = ctx
        self.released = False

    def vao(self, prog):
        key = prog.glo
        if key not in self.vaos:
            content = [(buf, fmt, name) for name, (buf, fmt) in self.buffers.items() if prog.get(name, None) is not None]
            self.vaos[key] = self.ctx.vertex_array(prog, content, index_buffer=self.ibo, index_element_size=4)
        return self.vaos[key]

    def release(self):
        if self.released:
            return
        self.released = True
        for v in self.vaos.values():
            v.release()
        for buf, _ in self.buffers.values():
            buf.release()
        self.ibo.release()
        self.vaos.clear()


def _texture_2d(ctx, image: np.ndarray):
    """Float32 texture from a top-row-first (h, w[, c]) array: trilinear, clamp-to-edge.

    Power-of-two sizes get their mip chain from box_mip_chain (each level the mean of 2 x 2
    texels of the one above, as glGenerateMipmap makes it for such sizes, to float rounding),
    uploaded by _mip_chain_texture; other sizes are left to glGenerateMipmap.
    """
    import moderngl

    a = np.ascontiguousarray(gl_rows(np.asarray(image, np.float32)))
    comps = 1 if a.ndim == 2 else a.shape[2]
    h, w = a.shape[:2]
    if _power_of_two(w) and _power_of_two(h):
        tex = _mip_chain_texture(ctx, box_mip_chain(a))
    else:
        tex = ctx.texture((w, h), comps, a, dtype="f4")  # the array itself, not a bytes copy of it
        tex.build_mipmaps()
    tex.repeat_x = tex.repeat_y = False
    tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
    return tex


def _mip_chain_texture(ctx, levels: list[np.ndarray]):
    """A float32 2D texture whose mip levels are ``levels`` (contiguous GL-row-order arrays, level
    0 first, down to 1 x 1), as a moderngl Texture whose release() also deletes it.

    Made with GL calls instead of ctx.texture, whose first image is level 0 under a non-mipmap
    filter: Mesa then allocates storage for that level alone and reallocates (and copies level
    0 into) a whole chain when level 1 arrives. Here the filter asks for mipmaps before any image
    is given and the levels go in smallest first, so the driver allocates the chain once; the
    texels are the same.
    """
    gl = _GL.lib()
    h, w = levels[0].shape[:2]
    comps = 1 if levels[0].ndim == 2 else levels[0].shape[2]
    name = ctypes.c_uint(0)
    gl.glGenTextures(1, ctypes.byref(name))
    tex = ctx.external_texture(name.value, (w, h), comps, 0, "f4")
    tex.__class__ = _owned_texture_class()
    tex.use(location=_UNIT_NORMAL)  # bound for the uploads below; every draw binds its own textures
    gl.glTexParameteri(_GL_TEXTURE_2D, _GL_TEXTURE_MIN_FILTER, _GL_LINEAR_MIPMAP_LINEAR)
    internal, fmt = _GL_FLOAT_FORMATS[comps]
    for level in range(len(levels) - 1, -1, -1):
        data = levels[level]
        gl.glTexImage2D(_GL_TEXTURE_2D, level, internal, data.shape[1], data.shape[0], 0, fmt, _GL_FLOAT,
                        data.ctypes.data)
    err = gl.glGetError()
    if err:
        tex.release()
        raise RenderError(f"uploading texture mip levels failed: GL error 0x{err:x}")
    return tex


@functools.lru_cache(maxsize=1)
def _owned_texture_class():
    """moderngl.Texture whose release() also deletes its GL texture (which moderngl leaves to
    whoever made the name of an external texture): the class of _mip_chain_texture's textures."""
    import moderngl

    class OwnedTexture(moderngl.Texture):
        def release(self):
            name = None if getattr(self, "_name_deleted", False) else self.glo
            super().release()
            if name is not None:
                self._name_deleted = True
                _GL.lib().glDeleteTextures(1, ctypes.byref(ctypes.c_uint(name)))

    return OwnedTexture


def _power_of_two(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


def box_mip_chain(image: np.ndarray) -> list[np.ndarray]:
    """Every mip level of a float32 (h, w[, c]) image whose sides are powers of two, level 0 first
    down to 1 x 1: each level the mean of the 2 x 2 texels above it (2 x 1 once a side is 1),
    contiguous float32."""
    levels = [np.ascontiguousarray(image, dtype=np.float32)]
    half = np.float32(0.5)
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1:
        x = levels[-1]
        if x.shape[0] > 1:
            x = (x[0::2] + x[1::2]) * half
        if x.shape[1] > 1:
            x = (x[:, 0::2] + x[:, 1::2]) * half
        levels.append(np.ascontiguousarray(x))
    return levels


class _GL:
    """The few GL 1.x entry points moderngl does not wrap, from the process's libGL (GLVND)."""

    _lib = None

    @classmethod
    def lib(cls):
        if cls._lib is None:
            lib = ctypes.CDLL("libGL.so.1")
            lib.glTexSubImage2D.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                            ctypes.c_int, ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p]
            lib.glTexParameteri.argtypes = [ctypes.c_uint, ctypes.c_uint, ctypes.c_int]
            lib.glTexImage2D.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                         ctypes.c_int, ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p]
            lib.glGetError.restype = ctypes.c_uint
            lib.glGenTextures.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_uint)]
            lib.glDeleteTextures.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_uint)]
            cls._lib = lib
        return cls._lib


def _texture_cube(ctx, levels: tuple[np.ndarray, ...]):
    """Cube map from (6, s, s, 3) levels (OpenGL face order; face rows uploaded as stored)."""
    import moderngl

    s = levels[0].shape[1]
    data = np.ascontiguousarray(levels[0], dtype=np.float32)  # the six faces one after another, as GL takes them
    tex = ctx.texture_cube((s, s), 3, data, dtype="f4")
    tex.repeat_x = tex.repeat_y = False
    if len(levels) > 1:
        # Allocate the chain, overwrite levels 1.. with the given (e.g. glossy pre-filtered) ones and
        # cap GL_TEXTURE_MAX_LEVEL so sampling never reaches the box-filtered rest.
        tex.build_mipmaps()
        gl = _GL.lib()
        tex.use(location=_UNIT_ENV)
        for lvl in range(1, len(levels)):
            sz = levels[lvl].shape[1]
            for f in range(6):
                buf = np.ascontiguousarray(levels[lvl][f], dtype=np.float32)
                gl.glTexSubImage2D(_GL_TEXTURE_CUBE_MAP_POSITIVE_X + f, lvl, 0, 0, sz, sz, _GL_RGB, _GL_FLOAT,
                                   buf.ctypes.data)
        gl.glTexParameteri(_GL_TEXTURE_CUBE_MAP, _GL_TEXTURE_MAX_LEVEL, len(levels) - 1)
        err = gl.glGetError()
        if err:
            raise RenderError(f"uploading cube-map mip levels failed: GL error 0x{err:x}")
        tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
    else:
        tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    return tex


# GL enums of the wrap modes (moderngl has no mirrored repeat).
_GL_TEXTURE_WRAP = (0x2802, 0x2803)  # GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T
_GL_WRAP_CODES = {"clamp": 0x812F, "repeat": 0x2901, "mirror": 0x8370}  # CLAMP_TO_EDGE, REPEAT, MIRRORED_REPEAT


def _set_wrap(tex, wrap: tuple[str, str]) -> None:
    """Set a 2D texture's wrap modes along s and t (scene.WRAP_MODES; moderngl has no mirrored repeat)."""
    gl = _GL.lib()
    tex.use(location=_UNIT_BASE_COLOR)  # bound for the calls below; every draw binds its own textures
    for axis, mode in zip(_GL_TEXTURE_WRAP, wrap):
        gl.glTexParameteri(_GL_TEXTURE_2D, axis, _GL_WRAP_CODES[mode])
    err = gl.glGetError()
    if err:
        raise RenderError(f"setting texture wrap modes failed: GL error 0x{err:x}")


class _MaterialGPU:
    def __init__(self, ctx, material: Material):
        self.normal = _texture_2d(ctx, material.normal_map) if material.normal_map is not None else None
        self.height = _texture_2d(ctx, material.height_map) if material.height_map is not None else None
        self.env = _texture_cube(ctx, material.environment) if material.environment is not None else None
        # linear float texels (decoded on the CPU): sampled as they are, filtered in linear
        self.base = _texture_2d(ctx, material.base_color_map) if material.base_color_map is not None else None
        if self.base is not None and material.base_color_wrap != ("clamp", "clamp"):
            _set_wrap(self.base, material.base_color_wrap)
        self.occlusion = _texture_2d(ctx, material.occlusion_map) if material.occlusion_map is not None else None
        self.base_parts = []  # one texture per part (Material.base_color_parts)
        for texels, wrap in material.base_color_parts:
            tex = _texture_2d(ctx, texels)
            if wrap != ("clamp", "clamp"):
                _set_wrap(tex, wrap)
            self.base_parts.append(tex)
        if self.base_parts:
            self.base = self.base_parts[0]
        self.released = False

    def release(self):
        if self.released:
            return
        self.released = True
        for t in {id(t): t for t in (self.normal, self.height, self.env, self.base, self.occlusion, *self.base_parts)
                  if t is not None}.values():
            t.release()


# --------------------------------------------------------------------------- renderer


@dataclass
class _ProgramEntry:
    program: object
    compiles: int = 1
    hits: int = 0
    compile_ms: float = 0.0


class Renderer:
    """Owns ONE moderngl standalone EGL context; programs cached by define set; GPU data per asset.

    Not thread-safe (one GL context, current on the creating thread). Use as a context manager or
    call release(). ``shader_dir`` defaults to the repository's ``shaders/``.
    """

    def __init__(self, shader_dir: Path | str = SHADER_DIR, backend: str = "egl"):
        import moderngl

        self._mgl = moderngl
        try:
            self.ctx = moderngl.create_standalone_context(backend=backend, require=330)
        except Exception as exc:  # glcontext raises plain Exception on a missing EGL / driver
            raise RenderError(f"cannot create a headless {backend} OpenGL 3.3 context: {exc}") from exc
        self.ctx.enable_direct(_GL_TEXTURE_CUBE_MAP_SEAMLESS)
        self.shader_dir = Path(shader_dir)
        self._sources: dict[str, str] = {}
        self._programs: dict[tuple, _ProgramEntry] = {}
        self._meshes: "weakref.WeakKeyDictionary[RenderMesh, _MeshGPU]" = weakref.WeakKeyDictionary()
        self._materials: "weakref.WeakKeyDictionary[Material, _MaterialGPU]" = weakref.WeakKeyDictionary()
        self._targets: dict[tuple, tuple] = {}
        # Shadow maps per resolution: [tex, fbo, key of the map it holds, last use]. A few per
        # resolution, so the reference and the candidate (drawn alternately, view by view) each
        # keep theirs: redrawing a large reference's map on llvmpipe is a large part of a view.
        self._shadow_targets: dict[int, list] = {}
        self._shadow_clock = 0
        self._ground = _ground_mesh()
        # the deferred lighting pass's full-screen triangle, in clip space
        self._screen = RenderMesh(positions=np.array([[-1.0, -1.0, 0.0], [3.0, -1.0, 0.0], [-1.0, 3.0, 0.0]]),
                                  normals=np.tile([0.0, 0.0, 1.0], (3, 1)), uvs=None, tangents=None,
                                  indices=np.array([[0, 1, 2]]))
        self._released = False
        # Programs compiled by this renderer (each define set once: equals len(cache_stats)).
        self.compile_count = 0

    # ---- lifecycle
    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def release(self) -> None:
        """Free every GL object and the context (idempotent)."""
        if self._released:
            return
        self._released = True
        for gpu in list(self._meshes.values()) + list(self._materials.values()):
            gpu.release()
        self._meshes.clear()
        self._materials.clear()
        for entry in self._programs.values():
            entry.program.release()
        self._programs.clear()
        for target in self._targets.values():
            for o in target[-1]:
                o.release()
        for maps in self._shadow_targets.values():
            for tex, fbo, *_ in maps:
                fbo.release()
                tex.release()
        self._targets.clear()
        self._shadow_targets.clear()
        self.ctx.release()

    def forget(self, obj) -> None:
        """Release the GPU copy of a RenderMesh or Material now (else when it is collected)."""
        for cache in (self._meshes, self._materials):
            gpu = cache.pop(obj, None)
            if gpu is not None:
                gpu.release()

    @property
    def info(self) -> dict:
        """GL_VENDOR / GL_RENDERER / GL_VERSION … of the context."""
        return dict(self.ctx.info)

    # ---- programs
    def _source(self, name: str) -> str:
        if name not in self._sources:
            self._sources[name] = load_source(name, self.shader_dir)
        return self._sources[name]

    def program(self, vertex: str, fragment: str, defines: dict[str, str]):
        """The compiled program for (vertex, fragment, defines), compiled on first use only."""
        key = (vertex, fragment, tuple(sorted(defines.items())))
        entry = self._programs.get(key)
        if entry is not None:
            entry.hits += 1
            return entry.program
        t0 = time.perf_counter()
        vs = assemble(self._source(vertex), defines)
        fs = assemble(self._source(fragment), defines)
        try:
            prog = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
        except Exception as exc:  # moderngl.Error carries the driver's log
            raise RenderError(f"compiling {vertex}+{fragment} with {dict(sorted(defines.items()))} failed: {exc}") from exc
        self.compile_count += 1
        self._programs[key] = _ProgramEntry(prog, compile_ms=(time.perf_counter() - t0) * 1e3)
        return prog

    @property
    def cache_stats(self) -> dict:
        """{(vertex, fragment, ((define, value), ...)): {"compiles", "hits", "compile_ms"}}."""
        return {k: {"compiles": e.compiles, "hits": e.hits, "compile_ms": e.compile_ms}
                for k, e in self._programs.items()}

    # ---- per-object GPU data
    def _mesh_gpu(self, mesh: RenderMesh) -> _MeshGPU:
        gpu = self._meshes.get(mesh)
        if gpu is None:
            gpu = _MeshGPU(self.ctx, mesh)
            self._meshes[mesh] = gpu
            weakref.finalize(mesh, self._finalize, gpu)
        return gpu

    def _material_gpu(self, material: Material) -> _MaterialGPU:
        gpu = self._materials.get(material)
        if gpu is None:
            gpu = _MaterialGPU(self.ctx, material)
            self._materials[material] = gpu
            weakref.finalize(material, self._finalize, gpu)
        return gpu

    def _finalize(self, gpu) -> None:
        if not self._released:
            gpu.release()

    def _main_target(self, size: tuple[int, int], samples: int):
        key = (size, samples)
        if key not in self._targets:
            ctx = self.ctx
            color = ctx.texture(size, 4, dtype="f4")
            ids = ctx.texture(size, 2, dtype="f4")
            normal = ctx.texture(size, 4, dtype="f4")
            depth = ctx.depth_texture(size)
            resolved = ctx.framebuffer([color, ids, normal], depth)
            objs = [resolved, color, ids, normal, depth]
            draw = resolved
            if samples:
                c = ctx.renderbuffer(size, 4, samples=samples, dtype="f4")
                i = ctx.renderbuffer(size, 2, samples=samples, dtype="f4")
                nb = ctx.renderbuffer(size, 4, samples=samples, dtype="f4")
                d = ctx.depth_renderbuffer(size, samples=samples)
                draw = ctx.framebuffer([c, i, nb], d)
                objs += [draw, c, i, nb, d]
            self._targets[key] = (draw, resolved, color, ids, normal, depth, objs)
        return self._targets[key]

    def _gbuffer_target(self, size: tuple[int, int], albedo: bool = False):
        """(surface fbo, lighting fbo, position, id, normal, albedo textures) of deferred shading:
        the surface pass writes the textures with the main target's depth; the lighting pass writes
        the main target's colour attachments (no depth: the surface pass's depth stays). The albedo
        texture (albedo rgb + occlusion a, mesh.frag COLOUR_DATA) only with ``albedo``, else None."""
        key = ("gbuffer", size, albedo)
        if key not in self._targets:
            ctx = self.ctx
            _, _, color, ids, normal, depth, _ = self._main_target(size, 0)
            gpos, gid, gnrm = ctx.texture(size, 4, dtype="f4"), ctx.texture(size, 2, dtype="f4"), ctx.texture(size, 4, dtype="f4")
            galb = ctx.texture(size, 4, dtype="f4") if albedo else None
            surface = ctx.framebuffer([gpos, gid, gnrm] + ([galb] if albedo else []), depth)
            lighting = ctx.framebuffer([color, ids, normal])
            objs = [surface, lighting, gpos, gid, gnrm] + ([galb] if albedo else [])
            self._targets[key] = (surface, lighting, gpos, gid, gnrm, galb, objs)
        return self._targets[key]

    def _shadow_target(self, resolution: int, key: tuple, busy: set[int]):
        """(tex, fbo, fresh) of a shadow map for ``key``: the map that already holds it (fresh False),
        else the least recently used one not in ``busy`` (this render's other maps), emptied."""
        maps = self._shadow_targets.setdefault(resolution, [])
        self._shadow_clock += 1
        for k, entry in enumerate(maps):
            if entry[2] == key and k not in busy:
                entry[3] = self._shadow_clock
                busy.add(k)
                return entry[0], entry[1], False
        free = [k for k in range(len(maps)) if k not in busy]
        if not free or len(maps) < SHADOW_MAPS_KEPT:  # at most max(KEPT, MAX_SHADOW_MAPS) maps
            tex = self.ctx.depth_texture((resolution, resolution))
            tex.compare_func = "<="
            tex.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            tex.repeat_x = tex.repeat_y = False
            maps.append([tex, self.ctx.framebuffer(depth_attachment=tex), None, 0])
            free = [len(maps) - 1]
        k = min(free, key=lambda k: maps[k][3])
        maps[k][2], maps[k][3] = key, self._shadow_clock
        busy.add(k)
        return maps[k][0], maps[k][1], True

    # ---- drawing
    def render(self, mesh: RenderMesh, material: Material, camera: Camera, lights=(),
               effects: Effects = Effects(), size: tuple[int, int] = (512, 512), ground: bool = True, *,
               ambient=DEFAULT_AMBIENT, background=(0.0, 0.0, 0.0), samples: int = 0,
               ground_offset: float = 0.0, normals: bool = False, deferred: bool | None = None) -> RenderResult:
        """Draw ``mesh`` with ``material`` (and the ground receiver when ``ground``) from ``camera``.

        lights: sequence of Light (<= MAX_LIGHTS, <= MAX_SHADOW_MAPS casting). size: (width, height).
        ambient: RGB ambient radiance (times albedo). background: RGB of uncovered pixels.
        samples: MSAA samples (0 = off, deterministic; 4 / 8 supported by llvmpipe).
        ground_offset: the ground plane's distance below the bbox minimum (0 = the asset stands on it).
        normals: also read back the world shading normal of every pixel (RenderResult.normals), the
        same vector the "normals" debug view shows, and light 0's shadow-map visibility
        (RenderResult.shadow0, the "shadow" debug view's value), from the same pass (a third colour
        target).
        deferred: shade per pixel after a surface pass (same result; see ``deferrable``); None =
        for meshes of at least DEFERRED_MIN_TRIANGLES triangles. Never with MSAA.
        Raises RenderError when effects need data the mesh / material lack (see variant_defines).
        """
        t_start = time.perf_counter()
        ctx, mgl = self.ctx, self._mgl
        if self._released:
            raise RenderError("renderer released")
        lights = tuple(lights)
        width, height = int(size[0]), int(size[1])
        if width < 1 or height < 1:
            raise RenderError(f"bad size {size}")
        defines = variant_defines(effects, mesh, material, lights)
        if deferred is None:
            deferred = mesh.n_triangles >= DEFERRED_MIN_TRIANGLES
        deferred = bool(deferred) and not samples and deferrable(effects)
        ground_effects = effects.for_ground()
        ground_defines = variant_defines(ground_effects, self._ground, None, lights)
        prog = self.program("mesh.vert", "mesh.frag", defines)
        gprog = self.program("mesh.vert", "mesh.frag", ground_defines) if ground else None
        sprog = self.program("shadow.vert", "shadow.frag", {})

        timings = {}
        t0 = time.perf_counter()
        mesh_gpu = self._mesh_gpu(mesh)
        mat_gpu = self._material_gpu(material)
        ground_gpu = self._mesh_gpu(self._ground)
        ctx.finish()
        timings["upload"] = (time.perf_counter() - t0) * 1e3

        # Render space = world - origin (float64 here), so float32 stays small on the GPU.
        lo, hi = mesh.bounds()
        origin = (lo + hi) / 2.0
        diag = max(float(np.linalg.norm(hi - lo)), 1e-9)
        model = _translate(np.asarray(mesh.translate) - origin)
        half = GROUND_HALF_SIZE_DIAGONALS * diag
        ground_y = lo[1] - origin[1] - float(ground_offset)
        ground_model = _translate((0.0, ground_y, 0.0)) @ np.diag([half, 1.0, half, 1.0])
        casters_lo, casters_hi = lo - origin, hi - origin
        scene_lo, scene_hi = casters_lo.copy(), casters_hi.copy()
        if ground:
            scene_lo = np.minimum(scene_lo, (-half, ground_y, -half))
            scene_hi = np.maximum(scene_hi, (half, ground_y, half))

        # ---- shadow pass
        t0 = time.perf_counter()
        shadow_slots = [-1] * MAX_LIGHTS
        shadow_maps, shadow_mats, shadow_params = [], [], []
        if effects.shadows:
            res = int(effects.shadow_resolution)
            radius = effects.pcf_kernel // 2
            ctx.disable(mgl.CULL_FACE)
            ctx.enable(mgl.DEPTH_TEST)
            ctx.polygon_offset = (effects.shadow_slope_bias * (1 + radius), effects.shadow_constant_bias)
            busy: set[int] = set()
            for i, light in enumerate(lights):
                if not light.casts_shadows:
                    continue
                slot = len(shadow_maps)
                vp = light_view_projection(light.direction, casters_lo, casters_hi, scene_lo, scene_hi)
                # A shadow map does not depend on the camera: the views of one mesh under one light
                # reuse it while it is kept (see _shadow_target).
                key = (mesh_gpu.serial, (vp @ model).tobytes(), ctx.polygon_offset)
                tex, fbo, fresh = self._shadow_target(res, key, busy)
                if fresh:
                    fbo.use()
                    fbo.clear(depth=1.0)
                    sprog["u_light_mvp"].write(_mat4_bytes(vp @ model))
                    mesh_gpu.vao(sprog).render(mgl.TRIANGLES)
                # texel size in world units (the ortho box is square-ish: take the larger side)
                texel_world = 2.0 / min(np.linalg.norm(vp[0, :3]), np.linalg.norm(vp[1, :3])) / res
                shadow_slots[i] = slot
                shadow_maps.append(tex)
                shadow_mats.append(_CLIP_TO_UNIT @ vp)
                shadow_params.append((1.0 / res, effects.shadow_normal_offset * texel_world * (1 + radius)))
            ctx.polygon_offset = (0.0, 0.0)
            ctx.finish()
        timings["shadow"] = (time.perf_counter() - t0) * 1e3

        # ---- main pass
        t0 = time.perf_counter()
        draw, resolved, _, _, _, depth_tex, _ = self._main_target((width, height), int(samples))
        draw.use()
        draw.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(mgl.DEPTH_TEST | mgl.CULL_FACE)
        ctx.cull_face = "back"
        ctx.front_face = "ccw"
        view = camera.view_matrix(origin)
        proj = camera.projection_matrix(width / height)
        view_proj = proj @ view
        cam_pos = np.asarray(camera.eye) - origin
        for i, tex in enumerate(shadow_maps):
            tex.use(location=_UNIT_SHADOW0 + i)
        light_dir = np.zeros((MAX_LIGHTS, 3), np.float32)
        light_col = np.zeros((MAX_LIGHTS, 3), np.float32)
        for i, light in enumerate(lights):
            light_dir[i], light_col[i] = light.direction, light.color

        def common(p, mdl, diffuse, specular, shininess):
            _set(p, "u_model", _mat4_bytes(mdl))
            _set(p, "u_normal_matrix", _mat3_bytes(np.linalg.inv(mdl[:3, :3]).T))
            _set(p, "u_view_proj", _mat4_bytes(view_proj))
            _set(p, "u_camera_pos", np.asarray(cam_pos, np.float32).tobytes())
            _set(p, "u_diffuse", np.asarray(diffuse, np.float32).tobytes())
            _set(p, "u_specular", np.asarray(specular, np.float32).tobytes())
            _set(p, "u_shininess", np.float32(shininess).tobytes())
            _set(p, "u_ambient", np.asarray(ambient, np.float32).tobytes())
            _set(p, "u_light_count", np.int32(len(lights)).tobytes())
            _set(p, "u_light_dir", light_dir.tobytes())
            _set(p, "u_light_color", light_col.tobytes())
            if shadow_maps:
                _set(p, "u_light_shadow_slot", np.asarray(shadow_slots, np.int32).tobytes())
                _set(p, "u_shadow_matrix", _mat4_bytes(np.stack(shadow_mats)))
                _set(p, "u_shadow_params", np.asarray(shadow_params, np.float32).tobytes())
                for i in range(len(shadow_maps)):
                    _set(p, f"u_shadow_map{i}", np.int32(_UNIT_SHADOW0 + i).tobytes())

        def set_asset(p):
            common(p, model, material.diffuse, material.specular, material.shininess)
            _set(p, "u_object_id", np.array([1.0, 0.0], np.float32).tobytes())
            _set(p, "u_reflectivity", np.float32(material.reflectivity).tobytes())
            if effects.normal_map is not None:
                mat_gpu.normal.use(location=_UNIT_NORMAL)
                _set(p, "u_normal_map", np.int32(_UNIT_NORMAL).tobytes())
            if effects.parallax is not None:
                mat_gpu.height.use(location=_UNIT_HEIGHT)
                _set(p, "u_height_map", np.int32(_UNIT_HEIGHT).tobytes())
                _set(p, "u_height_scale", np.float32(material.height_scale).tobytes())
                _set(p, "u_height_bias", np.float32(material.height_bias).tobytes())
                _set(p, "u_parallax_layers", np.int32(effects.parallax_layers).tobytes())
            for tex, unit, name in ((mat_gpu.base, _UNIT_BASE_COLOR, "u_base_color_map"),
                                    (mat_gpu.occlusion, _UNIT_OCCLUSION, "u_occlusion_map")):
                if tex is not None:  # the variant samples it (variant_defines: data-driven)
                    tex.use(location=unit)
                    _set(p, name, np.int32(unit).tobytes())
            if effects.reflection:
                mat_gpu.env.use(location=_UNIT_ENV)
                _set(p, "u_environment", np.int32(_UNIT_ENV).tobytes())
                env = material.environment
                lod = environment_lod(material.shininess, env[0].shape[1], len(env))
                _set(p, "u_env_lod", np.float32(lod).tobytes())

        def set_ground(p):
            common(p, ground_model, GROUND_DIFFUSE, (0.0, 0.0, 0.0), 1.0)
            _set(p, "u_object_id", np.array([0.0, 1.0], np.float32).tobytes())
            _set(p, "u_reflectivity", np.float32(0.0).tobytes())

        def draw_asset(p):
            """The asset's triangles: at once, or part by part with each part's base-colour map."""
            if not mat_gpu.base_parts:
                mesh_gpu.vao(p).render(mgl.TRIANGLES)
                return
            vao = mesh_gpu.vao(p)
            for tex, a, b in zip(mat_gpu.base_parts, mesh.parts[:-1], mesh.parts[1:]):
                if b > a:
                    tex.use(location=_UNIT_BASE_COLOR)
                    vao.render(mgl.TRIANGLES, vertices=3 * int(b - a), first=3 * int(a))

        if not deferred:
            set_asset(prog)
            draw_asset(prog)
            if ground:
                set_ground(gprog)
                ground_gpu.vao(gprog).render(mgl.TRIANGLES)
        else:
            # surface pass into the G-buffer (with the main target's depth), then one lighting
            # pass per object over a full-screen triangle, into the main target's colours
            surface, lighting, gpos, gid, gnrm, galb, _ = self._gbuffer_target((width, height), coloured(defines))
            surface.use()
            surface.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            p1 = self.program("mesh.vert", "mesh.frag", dict(defines, DEFERRED_PASS="1"))
            set_asset(p1)
            draw_asset(p1)
            if ground:
                g1 = self.program("mesh.vert", "mesh.frag", dict(ground_defines, DEFERRED_PASS="1"))
                set_ground(g1)
                ground_gpu.vao(g1).render(mgl.TRIANGLES)
            lighting.use()
            lighting.clear(0.0, 0.0, 0.0, 0.0)
            ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE)
            for unit, tex in ((_UNIT_GBUF_POSITION, gpos), (_UNIT_GBUF_ID, gid), (_UNIT_GBUF_NORMAL, gnrm),
                              (_UNIT_GBUF_ALBEDO, galb)):
                if tex is not None:
                    tex.use(location=unit)
            screen = self._mesh_gpu(self._screen)
            passes = [(defines, set_asset, 0)] + ([(ground_defines, set_ground, 1)] if ground else [])
            for defs, set_object, index in passes:
                p2 = self.program("mesh.vert", "mesh.frag", dict(defs, DEFERRED_PASS="2", HAS_UV="0", HAS_TANGENTS="0"))
                set_object(p2)
                _set(p2, "u_model", _mat4_bytes(np.eye(4)))  # the triangle is in clip space
                _set(p2, "u_view_proj", _mat4_bytes(np.eye(4)))
                _set(p2, "u_gbuf_position", np.int32(_UNIT_GBUF_POSITION).tobytes())
                _set(p2, "u_gbuf_id", np.int32(_UNIT_GBUF_ID).tobytes())
                _set(p2, "u_gbuf_normal", np.int32(_UNIT_GBUF_NORMAL).tobytes())
                _set(p2, "u_gbuf_albedo", np.int32(_UNIT_GBUF_ALBEDO).tobytes())
                _set(p2, "u_gbuf_object", np.int32(index).tobytes())
                screen.vao(p2).render(mgl.TRIANGLES)
            ctx.enable(mgl.DEPTH_TEST | mgl.CULL_FACE)
        if samples:
            ctx.copy_framebuffer(resolved, draw)
        ctx.finish()
        timings["main"] = (time.perf_counter() - t0) * 1e3

        # ---- readback
        t0 = time.perf_counter()
        rgba = np.frombuffer(resolved.read(components=4, attachment=0, dtype="f4"), np.float32)
        ids = np.frombuffer(resolved.read(components=2, attachment=1, dtype="f4"), np.float32)
        nrm = shadow0 = None
        if normals:
            aux = np.frombuffer(resolved.read(components=4, attachment=2, dtype="f4"), np.float32)
            aux = gl_rows(aux.reshape(height, width, 4))
            nrm, shadow0 = aux[..., :3].copy(), aux[..., 3].copy()
        zbuf = np.frombuffer(depth_tex.read(), np.float32)
        rgba = gl_rows(rgba.reshape(height, width, 4))
        ids = gl_rows(ids.reshape(height, width, 2))
        zbuf = gl_rows(zbuf.reshape(height, width))
        coverage = ids[..., 0].copy()
        ground_cov = ids[..., 1].copy()
        color = rgba[..., :3].copy()
        bg = np.clip(1.0 - coverage - ground_cov, 0.0, 1.0)
        if np.any(np.asarray(background) != 0):
            color += bg[..., None] * np.asarray(background, np.float32)
        n, f = camera.near, camera.far
        z_ndc = zbuf.astype(np.float64) * 2.0 - 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (2.0 * f * n / (f + n - z_ndc * (f - n))).astype(np.float32)
        depth[zbuf >= 1.0] = np.inf
        timings["readback"] = (time.perf_counter() - t0) * 1e3
        timings["total"] = (time.perf_counter() - t_start) * 1e3
        return RenderResult(color=color, depth=depth, coverage=coverage, ground=ground_cov, timings=timings,
                            defines=dict(defines), normals=nrm, shadow0=shadow0)


def world_positions(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """(h, w, 3) float64 world position of each pixel centre from RenderResult.depth (background: inf)."""
    h, w = depth.shape
    r, u, f = camera.basis()
    t = np.tan(np.radians(camera.fov_y_deg) / 2.0)
    ndc_x = (np.arange(w) + 0.5) / w * 2.0 - 1.0
    ndc_y = 1.0 - (np.arange(h) + 0.5) / h * 2.0
    x = ndc_x[None, :] * t * (w / h)
    y = ndc_y[:, None] * t
    d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float64)
    p = np.asarray(camera.eye) + d[..., None] * (f + x[..., None] * r + y[..., None] * u)
    p[~np.isfinite(depth)] = np.inf
    return p


def _set(prog, name: str, data: bytes) -> None:
    """Write a uniform if the compiled variant has it (unused uniforms are optimised away)."""
    u = prog.get(name, None)
    if u is not None:
        # An array whose tail the compiler found unused is reported (and written) shorter.
        u.write(data[: u.array_length * u.dimension * 4])


__all__ = ["Renderer", "RenderResult", "RenderError", "variant_defines", "coloured", "world_positions", "light_view_projection",
           "load_source", "assemble", "SHADER_DIR", "Camera", "Light", "Effects", "Material", "RenderMesh"]


# --------------------------------------------------------------------------- benchmark entry point


def bench(usd_path, *, hi_poly=None, size: int = 512, repeat: int = 5, azimuth: float = 30.0,
          elevation: float = 25.0, save_dir=None) -> dict:
    """Time renders of an exported asset (and optionally its hi-poly source); ms per pass, best of ``repeat``.

    Variants: "plain" (Phong + shadows), "full" (Effects.full: every map the asset has + shadows),
    and "hi_poly" (the reference, Phong + shadows, crease-split corner normals from
    pipeline/surface/normals.py) when ``hi_poly`` names the input mesh (its up axis must already be Y). One key
    light casting shadows (PCF 3, 2048²) plus a fill light. With ``save_dir`` the colour images
    are written there as 16-bit PNGs (clamped to [0, 1], linear).
    """
    from pipeline.export.usd import read_asset_usd

    d = read_asset_usd(Path(usd_path))
    mesh = RenderMesh.from_usd_dict(d)
    space = "tangent" if "normal" in d["textures"] else "object"
    material = Material.from_usd_dict(d, normal_map_space=space)
    lights = [Light.from_angles(azimuth + 40.0, 50.0, casts_shadows=True),
              Light.from_angles(azimuth - 90.0, 20.0, color=(0.3, 0.3, 0.35))]
    lo, hi = mesh.bounds()
    camera = Camera.frame_bbox(lo, hi, azimuth, elevation)
    jobs = {"plain": (mesh, Effects(shadows=True)), "full": (mesh, Effects.full(mesh, material, lights))}
    if hi_poly is not None:
        from pipeline.mesh.load import load_mesh
        from pipeline.surface.normals import corner_normals

        ref, _ = load_mesh(Path(hi_poly))
        normals = corner_normals(ref).normals  # crease-split like the lo-poly, so hard edges stay hard
        jobs["hi_poly"] = (RenderMesh.from_mesh(ref.positions, ref.faces, normals), Effects(shadows=True))
    out: dict = {"triangles": {k: m.n_triangles for k, (m, _) in jobs.items()}, "size": size, "ms": {}}
    with Renderer() as r:
        for name, (m, eff) in jobs.items():
            r.render(m, material, camera, lights, eff, size=(size, size))  # compile + JIT + upload
            best = None
            for _ in range(repeat):
                res = r.render(m, material, camera, lights, eff, size=(size, size))
                if best is None or res.timings["total"] < best.timings["total"]:
                    best = res
            out["ms"][name] = {k: round(v, 1) for k, v in best.timings.items()}
            out.setdefault("defines", {})[name] = best.defines
            if save_dir is not None:
                _save_png(Path(save_dir) / f"{Path(usd_path).stem}_{name}.png", best.color)
    return out


def _save_png(path: Path, color: np.ndarray) -> None:
    import OpenImageIO as oiio

    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.clip(color, 0.0, 1.0).astype(np.float32)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT16))
    out.write_image(img)
    out.close()


if __name__ == "__main__":  # python -m validator.render OUT/a/a.usd [--hi assets_in/a.off] ...
    import argparse
    import json

    ap = argparse.ArgumentParser(description="Time headless renders of an exported lopoly asset.")
    ap.add_argument("usd")
    ap.add_argument("--hi", help="hi-poly input mesh to render as the reference too")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--save", help="folder for the rendered PNGs")
    a = ap.parse_args()
    report = bench(a.usd, hi_poly=a.hi, size=a.size, repeat=a.repeat, save_dir=a.save)
    report.pop("defines")
    print(json.dumps(report, indent=1))
