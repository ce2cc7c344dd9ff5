"""A fixed corpus of small hard meshes for the stability tests (tests/test_stability.py).

Every builder is deterministic (fixed seeds, no global state) and returns plain arrays:
``(positions (n,3) float64, faces (m,3) int64)`` or, for the UV cases,
``(positions, faces, corner_uvs (m,3,2) float64)``. ``CASES`` lists the mesh cases with what
the pipeline is expected to do with them; ``UV_CASES`` the cases whose point is their UVs
(the pipeline unwraps its own UVs, so these go through the stage functions only).

Sizes stay tiny (at most ~1.3k triangles) so that the whole corpus goes through the full
pipeline twice in a few seconds.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

# ------------------------------------------------------------------ primitives


def icosphere(subdivisions: int = 2, radius: float = 1.0, centre=(0.0, 0.0, 0.0)):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices, np.float64) + np.asarray(centre, np.float64), np.asarray(s.faces, np.int64)


def bumpy_sphere(subdivisions: int = 3):
    """Unit icosphere with smooth radial bumps: curved everywhere, so decimation and bakes have content."""
    p, f = icosphere(subdivisions)
    bump = 1.0 + 0.08 * np.sin(3 * p[:, 0]) * np.sin(4 * p[:, 1]) * np.sin(5 * p[:, 2] + 0.3)
    return p * bump[:, None], f


def grid(n: int = 8, size: float = 1.0, height=None):
    """Open n x n quad grid in XZ facing +Y (CCW seen from +Y), optional height field y = height(x, z)."""
    xs = np.linspace(0.0, size, n + 1)
    X, Z = np.meshgrid(xs, xs, indexing="ij")
    Y = np.zeros_like(X) if height is None else height(X, Z)
    p = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    return p, faces.astype(np.int64)


def wave(x, z):
    return 0.05 * np.sin(2 * np.pi * x) * np.cos(2 * np.pi * z)


def planar_uvs(positions, faces):
    """Corner uvs u = x, v = 1 - z of an XZ grid: T = +X, B = cross(+Y, +X) = -Z = dP/dv, sign +1."""
    c = positions[faces]
    return np.stack([c[..., 0], 1.0 - c[..., 2]], axis=-1)


def _concat(*parts):
    ps, fs, base = [], [], 0
    for p, f in parts:
        ps.append(p)
        fs.append(f + base)
        base += p.shape[0]
    return np.concatenate(ps), np.concatenate(fs)


# ------------------------------------------------------------------ the corpus


def single_triangle():
    """One right triangle: nothing to decimate, one chart, three boundary edges."""
    return np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), np.array([[0, 1, 2]])


def zero_area_triangles():
    """A closed sphere plus faces of zero area: repeated indices, collinear corners, and three
    distinct vertices that coincide to 1e-15 (hygiene must remove all of them; pymeshlab's
    quadric collapse segfaults if they reach it)."""
    p, f = icosphere(2)
    n = p.shape[0]
    a, b = f[0, 0], f[0, 1]
    mid = 0.5 * (p[a] + p[b])
    extra_p = np.array([mid, p[5] + 1e-15, p[5] - 1e-15])
    bad = np.array([[0, 0, 1], [2, 3, 3], [a, b, n], [5, n + 1, n + 2], [a, n, b]])
    return np.concatenate([p, extra_p]), np.concatenate([f, bad])


def needle_triangles():
    """A wavy grid with a column of needles: two grid lines 1e-6 apart (aspect ratio ~1e5, far above
    the weld and zero-area tolerances, so they survive hygiene)."""
    xs = np.concatenate([np.linspace(0, 0.5, 5), [0.5 + 1e-6], np.linspace(0.5 + 1e-6, 1.0, 5)[1:]])
    zs = np.linspace(0, 1, 9)
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    p = np.stack([X.ravel(), wave(X, Z).ravel(), Z.ravel()], axis=1)
    nx, nz = xs.size, zs.size
    idx = np.arange(nx * nz).reshape(nx, nz)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return p, np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)]).astype(np.int64)


def duplicate_vertices():
    """A sphere as a triangle soup: every corner its own, bit-identical copy of the vertex."""
    p, f = bumpy_sphere(2)
    return p[f].reshape(-1, 3).copy(), np.arange(3 * f.shape[0]).reshape(-1, 3)


def near_duplicate_vertices():
    """The soup with every copy moved by up to 1e-9 (float noise of a CAD/scan export, 300x below the
    weld tolerance of 1e-7 x diagonal): hygiene must weld it back into the closed sphere."""
    p, f = duplicate_vertices()
    rng = np.random.default_rng(1234)
    return p + rng.uniform(-1e-9, 1e-9, size=p.shape), f


def transformed(scale: float = 1.0, offset: float = 0.0):
    """The bumpy sphere scaled by ``scale`` and moved by ``offset`` along (1, -1, 1)."""
    p, f = bumpy_sphere(3)
    return p * scale + offset * np.array([1.0, -1.0, 1.0]), f


def cancelling_normals():
    """A zero-thickness closed "envelope": a flat top sheet facing +Y and a bottom sheet facing -Y
    sharing the boundary, with the bottom's interior vertices shifted in-plane (so no face is a
    duplicate). Every face normal has an exactly opposite twin; with a 180 degree crease angle the
    angle-weighted normals of the boundary vertices cancel to zero."""
    n = 6
    top_p, top_f = grid(n)
    bot_p = top_p.copy()
    interior = (top_p[:, 0] > 0) & (top_p[:, 0] < 1) & (top_p[:, 2] > 0) & (top_p[:, 2] < 1)
    bot_p[interior, 0] += 0.3 / n
    bot_p[interior, 2] += 0.2 / n
    # bottom: quads split along the other diagonal (so no all-boundary corner triangle repeats a
    # top one), wound to face -Y, with its own interior vertices
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    bot_f = np.concatenate([np.stack([a, b, d], 1), np.stack([b, c, d], 1)])
    nv = top_p.shape[0]
    remap = np.where(interior, np.arange(nv) + nv, np.arange(nv))
    bot_f = remap[bot_f]
    p = np.concatenate([top_p, bot_p])
    tri = p[bot_f]
    down = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 1] < 0
    bot_f[~down] = bot_f[~down, ::-1]
    return p, np.concatenate([top_f, bot_f])


def non_manifold():
    """A "book" of three wavy pages sharing one spine edge chain (valence-3 edges), plus two
    tetrahedra touching at a single vertex (a non-manifold vertex)."""
    pages = []
    for k, angle in enumerate((0.0, 2.0, 4.0)):
        p, f = grid(4, 1.0)
        # page in the plane containing the spine (the Z axis at x = 0) at ``angle`` radians
        r = p[:, 0]
        q = np.stack([r * np.cos(angle), r * np.sin(angle) + 0.02 * np.sin(np.pi * r) * k, p[:, 2]], axis=1)
        pages.append((q, f))
    book_p, book_f = _concat(*pages)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float64) * 0.4
    tet_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    t1 = tet + [2.0, 0.0, 0.0]
    t2 = -tet + [2.0, 0.0, 0.0]  # point-reflected: touches t1 at (2, 0, 0) only
    return _concat((book_p, book_f), (t1, tet_f), (t2, tet_f[:, ::-1]))


def open_boundary():
    """The upper half of the bumpy sphere: one open boundary loop."""
    p, f = bumpy_sphere(3)
    keep = p[f][:, :, 1].min(axis=1) >= -1e-9
    return p, f[keep]


def inconsistent_winding():
    """The bumpy sphere with every 7th face wound the other way."""
    p, f = bumpy_sphere(2)
    f = f.copy()
    f[::7] = f[::7, ::-1]
    return p, f


def disconnected_parts():
    """Three spheres of radii 1, 0.3 and 0.05 far apart, plus an unreferenced stray vertex."""
    a = bumpy_sphere(2)
    b = icosphere(2, 0.3, (3.0, 0.0, 0.0))
    c = icosphere(1, 0.05, (0.0, 2.5, 0.0))
    p, f = _concat(a, b, c)
    return np.concatenate([p, [[-2.0, -2.0, -2.0]]]), f


def thin_shell():
    """A closed slab 1 x 1e-3 x 1: two wavy 8 x 8 sheets 1e-3 apart joined by thin side walls."""
    n = 8
    top_p, top_f = grid(n, 1.0, lambda x, z: wave(x, z) + 5e-4)
    bot_p = top_p.copy()
    bot_p[:, 1] -= 1e-3
    nv = top_p.shape[0]
    idx = np.arange(nv).reshape(n + 1, n + 1)
    ring = np.concatenate([idx[:-1, 0], idx[-1, :-1], idx[:0:-1, -1], idx[0, :0:-1]])  # boundary loop
    walls = []
    for i in range(ring.size):
        a, b = ring[i], ring[(i + 1) % ring.size]
        walls += [[a, b + nv, b], [a, a + nv, b + nv]]
    f = np.concatenate([top_f, top_f[:, ::-1] + nv, np.array(walls)])
    p = np.concatenate([top_p, bot_p])
    # orient: the top sheet faces +Y; flip the walls if they came out inward
    from pipeline.mesh.topology import edge_topology

    if (edge_topology(f).same_direction != 0).any():
        f[-len(walls):] = f[-len(walls):, ::-1]
    return p, f


def huge_and_tiny():
    """One triangle 100 units across and a sphere of 320 triangles of radius 0.01 resting on it."""
    big = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 100.0], [100.0, 0.0, 0.0]]), np.array([[0, 1, 2]])
    small = icosphere(2, 0.01, (10.0, 0.0101, 10.0))
    return _concat(big, small)


# ------------------------------------------------------------------ UV cases


def degenerate_uvs():
    """A wavy grid with planar uvs, except: 3 triangles with all corners at one uv, 3 with collinear
    uvs, and one with uvs 1e7 outside the map (beyond UV_MAX_ABS: it must cover nothing)."""
    p, f = grid(6, 1.0, wave)
    uv = planar_uvs(p, f)
    uv[[0, 9, 17]] = 0.5
    for t in (4, 12, 30):
        uv[t, 2] = 2 * uv[t, 1] - uv[t, 0]  # the third corner on the line of the first two
    uv[40] += 1e7
    return p, f, uv


def mirrored_uvs():
    """A wavy grid whose right half maps mirrored onto the left half's uvs (symmetric-model layout):
    tangent signs must be -1 there and +1 on the left, never anything else."""
    p, f = grid(8, 1.0, wave)
    c = p[f]
    u = np.where(c[..., 0] > 0.5, 1.0 - c[..., 0], c[..., 0])
    uv = np.stack([u, 1.0 - c[..., 2]], axis=-1)
    return p, f, uv


# ------------------------------------------------------------------ registry


@dataclass(frozen=True)
class HardCase:
    """One corpus entry and what the pipeline must do with it."""

    name: str
    build: Callable[[], tuple]
    # Max symmetric Hausdorff distance after decimating to ``target`` faces (fraction of the
    # bbox diagonal); None where the case is not decimatable (no faces to spare, or the point of
    # the case is topology that quadric collapse may legitimately mangle).
    hausdorff_bound: float | None = None
    target: int = 100  # target_triangles for the build
    # Settings overrides for the build (besides target and the small maps).
    settings: dict = field(default_factory=dict)
    # Expected hygiene report values after load (a subset of HygieneReport fields).
    hygiene: dict = field(default_factory=dict)


CASES: tuple[HardCase, ...] = (
    HardCase("single_triangle", single_triangle, None, 4,
             hygiene=dict(boundary_edges=3, components=1, watertight=False)),
    HardCase("zero_area", zero_area_triangles, 0.05, 160,
             hygiene=dict(dropped_degenerate_faces=5, watertight=True)),
    HardCase("needles", needle_triangles, 0.05, 60, hygiene=dict(dropped_degenerate_faces=0)),
    HardCase("duplicates", duplicate_vertices, 0.05, 160, hygiene=dict(welded_vertices=960 - 162, watertight=True)),
    HardCase("near_duplicates", near_duplicate_vertices, 0.05, 160,
             hygiene=dict(welded_vertices=960 - 162, watertight=True)),
    HardCase("offset_1e5", lambda: transformed(1.0, 1e5), 0.02, 300, hygiene=dict(watertight=True)),
    HardCase("scale_1e-4", lambda: transformed(1e-4), 0.02, 300, hygiene=dict(watertight=True)),
    HardCase("scale_1e4", lambda: transformed(1e4), 0.02, 300, hygiene=dict(watertight=True)),
    HardCase("cancelling_normals", cancelling_normals, None, 40, settings=dict(crease_angle=180.0),
             hygiene=dict(boundary_edges=0, non_manifold_edges=0, inconsistent_winding_edges=0)),
    HardCase("non_manifold", non_manifold, None, 60, hygiene=dict(components=2, non_manifold_edges=4)),
    HardCase("open_boundary", open_boundary, 0.03, 200, hygiene=dict(components=1, watertight=False)),
    HardCase("inconsistent_winding", inconsistent_winding, None, 160),
    HardCase("disconnected", disconnected_parts, 0.05, 300,
             hygiene=dict(components=3, watertight=True)),
    # 240 of 320 faces: at 160 the error is 5.9 % (test_stability.py, xfail thin_shell_halves...)
    HardCase("thin_shell", thin_shell, 0.02, 240, hygiene=dict(watertight=True)),
    HardCase("huge_and_tiny", huge_and_tiny, None, 100, hygiene=dict(components=2)),
)

UV_CASES: dict[str, Callable[[], tuple]] = {
    "degenerate_uvs": degenerate_uvs,
    "mirrored_uvs": mirrored_uvs,
}


def case(name: str) -> HardCase:
    return next(c for c in CASES if c.name == name)


# ------------------------------------------------------------------ cases no stage can process


def collinear_only():
    """Every vertex on one line: every face has zero area."""
    p, f = icosphere(1)
    return np.stack([p[:, 0], 2 * p[:, 0], -p[:, 0]], axis=1), f


def coincident_vertices():
    """All vertices at one point."""
    p, f = icosphere(1)
    return np.zeros_like(p) + 0.25, f


def beyond_float_range():
    """The bumpy sphere scaled by 1e40: beyond mesh.MAX_EXTENT (1e30), refused at load (Embree's float32
    arithmetic overflows long before float64 does)."""
    p, f = bumpy_sphere(1)
    return p * 1e40, f


# name -> (builder, the stage that must refuse it, a fragment of the message)
UNPROCESSABLE: dict[str, tuple[Callable[[], tuple], str, str]] = {
    "collinear_only": (collinear_only, "load", "no faces left after removing degenerate ones"),
    "coincident": (coincident_vertices, "load", "all vertices coincide"),
    "beyond_float_range": (beyond_float_range, "load", "outside the supported"),
}
