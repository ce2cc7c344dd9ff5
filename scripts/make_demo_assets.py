#!/usr/bin/env python
"""Write the hi-poly demo inputs of lopoly into ``assets_in/`` (or ``--out DIR``).

Every output is deterministic: fixed seeds, no timestamps, own PLY writer, so two
runs give byte-identical files. Each file is read back and checked (triangle
count, trimesh watertight + winding, manifold3d status, NaN, zero-area faces,
positive volume) and a summary table is printed; the script exits non-zero if
any check fails.

    .venv/bin/python scripts/make_demo_assets.py                 # all assets
    .venv/bin/python scripts/make_demo_assets.py --only rock     # one asset
    .venv/bin/python scripts/make_demo_assets.py --out /tmp/a --only bracket,vase

Conventions: right-handed, Y up, object units (every generated asset is 1-2 units
across), outward (counter-clockwise) winding. PLY files are binary
little-endian with float32 ``x y z`` and ``list uchar int vertex_indices``.
Asset origins and what each exercises are listed in ``assets_in/README.md``.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

SHARED_MESHES = Path("/work/shared/meshes")
DEFAULT_OUT = Path(__file__).resolve().parent.parent / "assets_in"  # independent of the working directory

# A face is "zero-area" when its area is below (ZERO_AREA_REL * bbox diagonal)^2;
# same rule as pipeline.constants.ZERO_AREA_REL (pymeshlab's quadric collapse
# segfaults on such faces). We additionally report the smallest area relative to
# the mean so slivers show up in the summary even when they are above the limit.
ZERO_AREA_REL = 1e-12
# assets_in is committed to the repository: keep all inputs together below this.
SIZE_BUDGET_BYTES = 35_000_000


# ====================================================================== writing
def write_ply(path: Path, positions: np.ndarray, faces: np.ndarray, comment: str) -> None:
    """Write a binary little-endian PLY: float32 x y z, int32 triangle index lists.

    positions: (n, 3) float, faces: (m, 3) int; winding is kept as given.
    The header holds no date or version, so the bytes depend only on the data.
    """
    positions = np.ascontiguousarray(positions, dtype="<f4")
    faces = np.asarray(faces)
    if not np.isfinite(positions).all():
        raise ValueError(f"{path.name}: non-finite positions")
    if faces.min() < 0 or faces.max() >= len(positions):
        raise ValueError(f"{path.name}: face index out of range")
    header = (
        "ply\n"
        "format binary_little_endian 1.0\n"
        f"comment {comment}\n"
        f"element vertex {len(positions)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\n"
        "property list uchar int vertex_indices\n"
        "end_header\n"
    )
    face_rec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["v"] = faces
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(positions.tobytes())
        fh.write(face_rec.tobytes())


# ======================================================================== noise
class Perlin:
    """Improved Perlin gradient noise (Perlin 2002), vectorised over (n, 3) points.

    The permutation comes from a seeded generator, so a seed fixes the field.
    Values lie roughly in [-1, 1]; the field has a period of 256 lattice cells.
    """

    _GRADIENTS = np.array(
        [[1, 1, 0], [-1, 1, 0], [1, -1, 0], [-1, -1, 0],
         [1, 0, 1], [-1, 0, 1], [1, 0, -1], [-1, 0, -1],
         [0, 1, 1], [0, -1, 1], [0, 1, -1], [0, -1, -1],
         [1, 1, 0], [0, -1, 1], [-1, 1, 0], [0, -1, -1]],
        dtype=np.float64,
    )

    def __init__(self, seed: int):
        rng = np.random.default_rng(seed)
        perm = rng.permutation(256).astype(np.int64)
        self.perm = np.concatenate([perm, perm])
        # per-octave offsets so that octaves of an fBm are decorrelated
        self.offsets = rng.uniform(0.0, 256.0, size=(16, 3))

    def noise(self, p: np.ndarray) -> np.ndarray:
        """p: (n, 3) float64 -> (n,) float64."""
        cell = np.floor(p)
        f = p - cell
        ci = cell.astype(np.int64) & 255
        u = f * f * f * (f * (f * 6.0 - 15.0) + 10.0)
        perm, grads = self.perm, self._GRADIENTS
        out = np.zeros(len(p))
        x, y, z = ci[:, 0], ci[:, 1], ci[:, 2]
        for dx in (0, 1):
            wx = u[:, 0] if dx else 1.0 - u[:, 0]
            px = perm[x + dx]
            for dy in (0, 1):
                wy = u[:, 1] if dy else 1.0 - u[:, 1]
                pxy = perm[px + y + dy]
                for dz in (0, 1):
                    wz = u[:, 2] if dz else 1.0 - u[:, 2]
                    h = perm[pxy + z + dz] & 15
                    g = grads[h]
                    d = (f[:, 0] - dx) * g[:, 0] + (f[:, 1] - dy) * g[:, 1] + (f[:, 2] - dz) * g[:, 2]
                    out += wx * wy * wz * d
        return out

    def fbm(self, p: np.ndarray, frequency: float, octaves: int, gain: float = 0.5, lacunarity: float = 2.0) -> np.ndarray:
        """Fractal sum of ``octaves`` noise layers; normalised so the amplitude sum is 1."""
        total = np.zeros(len(p))
        amp, freq, norm = 1.0, frequency, 0.0
        for k in range(octaves):
            total += amp * self.noise(p * freq + self.offsets[k])
            norm += amp
            amp *= gain
            freq *= lacunarity
        return total / norm


def smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# =================================================================== generators
def copy_shared(name: str) -> Callable[[Path], None]:
    def run(path: Path) -> None:
        shutil.copyfile(SHARED_MESHES / name, path)
    run.__name__ = f"copy_{Path(name).stem}"
    return run


def revolve_mesh(profile: np.ndarray, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed solid of revolution about +Z from a profile of (radius, z) points.

    The profile runs from a pole (r = 0) to a pole, all other points r > 0.
    Rings far from the axis get ``segments`` vertices; towards a pole the count
    halves (exact halvings only, never below 8, at most one between neighbouring rings)
    whenever a ring's facets would be much narrower than the profile spacing,
    so the pole fans and the rings next to them are not needles. Rings are
    joined by quad strips or halving strips, the poles by triangle fans, so the
    surface is closed. Returns (positions (n,3), faces (m,3)), oriented outward.
    """
    ring = profile[1:-1]
    step = np.median(np.linalg.norm(np.diff(profile, axis=0), axis=1))
    # halvings per ring: facet width 2 pi r / seg should not fall far below the profile step
    level = np.floor(np.log2(np.maximum(segments * step / (2.0 * np.pi * ring[:, 0]), 1.0))).astype(np.int64)
    max_level = 0  # only exact halvings: segments >> level must stay divisible and >= 8
    while segments % (2 << max_level) == 0 and (segments >> (max_level + 1)) >= 8:
        max_level += 1
    level = np.clip(level, 0, max_level)
    for _ in range(len(level)):  # neighbours differ by at most one halving
        capped = np.minimum(level, np.minimum(np.r_[level[1:], 99], np.r_[99, level[:-1]]) + 1)
        if np.array_equal(capped, level):
            break
        level = capped
    positions, loops, n_vert = [], [], 0
    for (r, z), lv in zip(ring, level):
        seg = segments >> lv
        phi = 2.0 * np.pi * np.arange(seg) / seg
        positions.append(np.stack([r * np.cos(phi), r * np.sin(phi), np.full(seg, z)], 1))
        loops.append(n_vert + np.arange(seg))
        n_vert += seg
    first_pole, last_pole = n_vert, n_vert + 1
    positions.append([[0.0, 0.0, profile[0, 1]], [0.0, 0.0, profile[-1, 1]]])
    faces = []
    for lo, hi in zip(loops[:-1], loops[1:]):
        if len(lo) == len(hi):
            a, b, c, d = lo, np.roll(lo, -1), hi, np.roll(hi, -1)
            faces += [np.stack([a, b, d], 1), np.stack([a, d, c], 1)]
        elif len(lo) == 2 * len(hi):
            faces.append(halving_strip(lo, hi))
        else:  # the upper ring is the finer one: same strip, opposite winding
            faces.append(halving_strip(hi, lo)[:, ::-1])
    first, last = loops[0], loops[-1]
    faces.append(np.stack([np.full(len(first), first_pole), np.roll(first, -1), first], 1))
    faces.append(np.stack([np.full(len(last), last_pole), last, np.roll(last, -1)], 1))
    positions, faces = np.concatenate(positions), np.concatenate(faces)
    return positions, orient_outward(positions, faces)


def resample_polyline(points: np.ndarray, step: float, closed: bool = False) -> np.ndarray:
    """Split every segment of a 2D polyline into pieces no longer than ``step``; corners are kept."""
    pts = np.concatenate([points, points[:1]]) if closed else points
    out = []
    for p, q in zip(pts[:-1], pts[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(q - p) / step)))
        t = np.arange(n)[:, None] / n
        out.append(p + t * (q - p))
    if not closed:
        out.append(pts[-1:])
    return np.concatenate(out)


def make_bracket(path: Path) -> None:
    """A machined L-bracket built with manifold3d booleans (164,230 triangles).

    Base plate 2.0 x 0.25 x 1.2 (x, y, z) with rounded corners, four counterbored
    holes, a through slot and a 45° chamfer on the front top edge; an upright
    web with a round top, a bored boss (45° chamfer at the bore entry), a
    sharp-walled pocket on its back and two triangular gussets. Sharp 90° edges
    meet smooth cylinders everywhere.

    Every primitive is tessellated finely and evenly *before* the booleans
    (boxes refined to edge length L, cylinders revolved from a profile sampled
    at L with ~L-wide facets, the slot extruded with L-high divisions), so the
    result is hi-poly with well-shaped triangles; only triangles cut along the
    intersection and tangency curves are thin (~0.5 % below 1°). Refining a
    coarse boolean result instead keeps every ear-clipping sliver a sliver (4-7 %
    below 1°). No two primitives meet in coplanar faces: that gives zero-area
    triangles. Not simplified: ``Manifold.simplify`` would also decimate the
    refined flat faces.
    """
    import manifold3d as m3

    M, CS = m3.Manifold, m3.CrossSection
    L = 0.0125  # target edge length, object units
    MIN_SEG = 96  # smallest circle segment count (small holes must still look round)

    def solid(positions: np.ndarray, faces: np.ndarray) -> "m3.Manifold":
        out = M(m3.Mesh64(np.array(positions, dtype=np.float64, order="C"), np.array(faces, dtype=np.uint64, order="C")))
        if out.status() != m3.Error.NoError:
            raise RuntimeError(f"bracket primitive is not manifold: {out.status()}")
        return out

    def box(lo, hi) -> "m3.Manifold":
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        return M.cube(tuple(hi - lo)).translate(tuple(lo)).refine_to_length(L)

    def revolved(profile, centre, axis: str) -> "m3.Manifold":
        """Solid of revolution from (r, t) profile points about an axis through ``centre`` ('y' or 'z')."""
        prof = resample_polyline(np.asarray(profile, float), L)
        r_max = prof[:, 0].max()
        segments = max(MIN_SEG, 32 * int(np.ceil(2.0 * np.pi * r_max / (32.0 * L))))  # 32 | segments: halvings near the axis
        s = solid(*revolve_mesh(prof, segments))
        if axis == "y":
            s = s.rotate((-90.0, 0.0, 0.0))  # +Z -> +Y
        return s.translate(tuple(centre))

    def cylinder(r, t0, t1, centre, axis) -> "m3.Manifold":
        return revolved([[0.0, t0], [r, t0], [r, t1], [0.0, t1]], centre, axis)

    T = 0.25  # base thickness
    # --- base plate with rounded corners (corner cutter = corner block minus a cylinder)
    base = box((-1.0, 0.0, -0.6), (1.0, T, 0.6))
    rc = 0.15
    for sx in (-1.0, 1.0):
        for sz in (-1.0, 1.0):
            cx, cz = sx * (1.0 - rc), sz * (0.6 - rc)
            block = box((min(cx, sx * 1.1), -0.1, min(cz, sz * 0.7)), (max(cx, sx * 1.1), T + 0.1, max(cz, sz * 0.7)))
            base -= block - cylinder(rc, -0.2, T + 0.2, (cx, 0.0, cz), "y")

    # --- upright web with a round top (top cutter = block minus a cylinder)
    # the web's back stands 0.04 in front of the base's back: flush faces would be
    # coplanar and their two different grids would be cut into slivers
    web_z0, web_z1, web_half, bore_y = -0.56, -0.31, 0.6, 0.8
    # The top's radius is a little larger than the web's half width, so the arc meets the
    # flat sides in a shallow 14.6° crease: a tangent join folds triangles at the tangent line.
    web_top_r = 0.62
    web = box((-web_half, 0.01, web_z0), (web_half, bore_y + web_top_r + 0.1, web_z1))
    top_cutter = box((-0.7, bore_y, -0.7), (0.7, 1.6, -0.25)) - cylinder(web_top_r, -0.8, -0.15, (0.0, bore_y, 0.0), "z")
    web -= top_cutter
    body = base + web
    # boss in front of the web
    boss_z1 = -0.16
    body += cylinder(0.42, web_z1 - 0.01, boss_z1, (0.0, bore_y, 0.0), "z")
    # gussets: right triangle in the (z, y) plane extruded along x, inset from the web's sides
    gusset_t, inset = 0.12, 0.03
    tri = np.array([[web_z1 - 0.01, T - 0.01], [0.05, T - 0.01], [web_z1 - 0.01, 0.72]])
    to_x = [[0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]  # (u,v,w) -> (-w, v, u), det +1
    gusset = M.extrude(CS([tri]), gusset_t).transform(to_x).refine_to_length(L)  # x in [-t, 0]
    body += gusset.translate((-web_half + inset + gusset_t, 0.0, 0.0))
    body += gusset.translate((web_half - inset, 0.0, 0.0))

    cuts = []
    # bore through web and boss with a 45° chamfer at the front: one revolved profile
    bore_r, chamfer, e = 0.28, 0.05, 0.01
    zc = boss_z1 - chamfer
    cuts.append(revolved([[0.0, web_z0 - 0.1], [bore_r, web_z0 - 0.1], [bore_r, zc],
                          [bore_r + chamfer + e, zc + chamfer + e], [0.0, zc + chamfer + e]], (0.0, bore_y, 0.0), "z"))
    # four counterbored holes (hole + counterbore in one profile)
    for x, z in ((-0.8, -0.38), (0.8, -0.38), (-0.8, 0.38), (0.8, 0.38)):
        cuts.append(revolved([[0.0, -0.1], [0.07, -0.1], [0.07, T - 0.08], [0.13, T - 0.08],
                              [0.13, T + 0.1], [0.0, T + 0.1]], (x, 0.0, z), "y"))
    # stadium slot through the base: outline sampled at L, walls divided at L
    slot_r, slot_half, slot_z = 0.08, 0.3, 0.25
    a = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 65)
    right = np.stack([slot_half + slot_r * np.cos(a), slot_r * np.sin(a)], 1)
    outline = resample_polyline(np.concatenate([right, -right]), L, closed=True)  # CCW
    h = T + 0.2
    slot = M.extrude(CS([outline]), h, n_divisions=int(np.ceil(h / L)) - 1)
    cuts.append(slot.rotate((-90.0, 0.0, 0.0)).translate((0.0, -0.1, slot_z)))  # (u, v) -> (x, -z)
    # 45° chamfer on the front top edge of the base (edge along x at z = 0.6, y = T)
    c = 0.14
    cuts.append(box((-1.2, -0.5 * c, -0.5 * c), (1.2, 0.5 * c, 0.5 * c)).rotate((45.0, 0.0, 0.0)).translate((0.0, T, 0.6)))
    # shallow rectangular pocket with sharp walls in the web's back face
    cuts.append(box((-0.35, 0.2, web_z0 - 0.05), (0.35, 0.5, web_z0 + 0.05)))

    part = body - M.batch_boolean(cuts, m3.OpType.Add)
    mesh = part.to_mesh64()
    positions = np.array(mesh.vert_properties[:, :3], dtype=np.float64)
    faces = np.array(mesh.tri_verts, dtype=np.int64)
    positions, faces = canonical_order(positions, faces)
    write_ply(path, positions, faces, "lopoly demo asset: bracket (make_demo_assets.make_bracket)")


def canonical_order(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort vertices lexicographically and faces by their rotated index triple.

    Makes the output independent of the order a (possibly multi-threaded)
    library emitted vertices and faces in; winding is preserved.
    """
    order = np.lexsort((positions[:, 2], positions[:, 1], positions[:, 0]))
    remap = np.empty(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    positions, faces = positions[order], remap[faces]
    shift = np.argmin(faces, axis=1)  # rotate each triangle so its smallest index comes first
    idx = (shift[:, None] + np.arange(3)[None, :]) % 3
    faces = np.take_along_axis(faces, idx, axis=1)
    faces = faces[np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))]
    return positions, faces


def brick_height(x: np.ndarray, z: np.ndarray, seed: int) -> np.ndarray:
    """Height (object units, >= 0) of a running-bond brick wall at points (x, z) in [-1, 1]^2.

    Bricks 0.40 x 0.133 with 0.025 mortar joints; brick faces stand 0.04 above
    the mortar with a 0.012 bevel, per-brick offsets/tilts, chipped edges and
    fine surface noise; mortar has its own grain.
    """
    rng = np.random.default_rng(seed)
    noise = Perlin(seed + 1)
    bw, rows = 0.40, 15
    rh = 2.0 / rows
    mortar, bevel, depth, corner = 0.025, 0.012, 0.04, 0.01
    n_cols = int(np.ceil(2.0 / bw)) + 1
    offset_h = rng.uniform(-0.004, 0.004, size=(rows, n_cols))
    tilt = rng.uniform(-0.02, 0.02, size=(rows, n_cols, 2))
    xs, zs = x + 1.0, z + 1.0
    row = np.clip(np.floor(zs / rh).astype(np.int64), 0, rows - 1)
    shift = np.where(row % 2 == 1, 0.5 * bw, 0.0)
    col = np.floor((xs + shift) / bw).astype(np.int64)
    u = (xs + shift) - (col + 0.5) * bw  # local coords from the brick centre
    v = zs - (row + 0.5) * rh
    # rounded-rectangle signed distance, positive inside the brick
    hx, hz = 0.5 * (bw - mortar) - corner, 0.5 * (rh - mortar) - corner
    qx, qz = np.abs(u) - hx, np.abs(v) - hz
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qz, 0.0))
    sdf = outside + np.minimum(np.maximum(qx, qz), 0.0) - corner
    p3 = np.stack([x, np.zeros_like(x), z], axis=1)
    inside = -sdf + 0.005 * noise.fbm(p3, 18.0, 3)  # chipped, irregular edges
    profile = smoothstep(0.0, bevel, inside)
    brick_top = (
        depth
        + offset_h[row, col]
        + tilt[row, col, 0] * u
        + tilt[row, col, 1] * v
        + 0.0025 * noise.fbm(p3 + 17.0, 25.0, 3)
    )
    mortar_top = 0.006 + 0.003 * noise.fbm(p3 + 41.0, 30.0, 3)
    return mortar_top + profile * (brick_top - mortar_top)


def square_loop(m: int) -> np.ndarray:
    """(4m, 2) points (x, z) around the square [-1, 1]², m segments per side.

    Starts at (-1, -1) and walks +x, +z, -x, -z: clockwise seen from +Y. The
    coordinate that is constant along a side is exactly ±1.
    """
    corners = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    t = (np.arange(m) / m)[:, None]
    return np.concatenate([corners[s] + t * (corners[(s + 1) % 4] - corners[s]) for s in range(4)])


def halving_strip(fine: np.ndarray, coarse: np.ndarray) -> np.ndarray:
    """Triangles joining a closed loop of 2k vertex ids to a parallel loop of k ids (same direction)."""
    k = len(coarse)
    j = np.arange(k)
    f0, f1, f2 = fine[2 * j], fine[2 * j + 1], fine[(2 * j + 2) % (2 * k)]
    c0, c1 = coarse[j], coarse[(j + 1) % k]
    return np.concatenate([np.stack([f0, f1, c0], 1), np.stack([f1, c1, c0], 1), np.stack([f1, f2, c1], 1)])


def make_brick_wall(path: Path) -> None:
    """A closed 2 x 2 slab (x, z in [-1, 1], y from 0) whose top face is a 513² height-field grid.

    Top: brick relief on a 0.15 base (y 0.153 .. 0.2), 524,288 triangles, each
    grid quad split along its shorter 3D diagonal. The side walls halve their
    resolution row by row going down (512 -> 256 -> 128 -> 64 -> 32 segments per
    side) and the bottom is a 32 x 32 grid, so no face is a long sliver.
    532,096 triangles in all, watertight by construction.
    """
    n = 513
    base = 0.15
    g = np.linspace(-1.0, 1.0, n)
    X, Z = np.meshgrid(g, g, indexing="xy")  # X[j, i] = g[i], Z[j, i] = g[j]
    H = base + brick_height(X.ravel(), Z.ravel(), seed=1234).reshape(n, n)
    top = np.stack([X, H, Z], axis=-1).reshape(-1, 3)
    vid = np.arange(n * n).reshape(n, n)

    # top grid: quad (j, i) -> a=(j,i) b=(j,i+1) c=(j+1,i) d=(j+1,i+1); winding a, c, b faces +Y
    a, b = vid[:-1, :-1].ravel(), vid[:-1, 1:].ravel()
    c, d = vid[1:, :-1].ravel(), vid[1:, 1:].ravel()
    split_ad = np.linalg.norm(top[a] - top[d], axis=1) < np.linalg.norm(top[b] - top[c], axis=1)
    faces = [
        np.where(split_ad[:, None], np.stack([a, c, d], 1), np.stack([a, c, b], 1)),
        np.where(split_ad[:, None], np.stack([a, d, b], 1), np.stack([b, c, d], 1)),
    ]
    positions = [top]
    n_vert = n * n

    # side walls: the top rim loop (same walk as square_loop), then rows at fixed heights
    loop = np.concatenate([vid[0, :-1], vid[:-1, -1], vid[-1, :0:-1], vid[:0:-1, 0]])
    m = n - 1
    for y in (0.145, 0.13, 0.10, 0.0):
        m //= 2
        xz = square_loop(m)
        positions.append(np.stack([xz[:, 0], np.full(len(xz), y), xz[:, 1]], 1))
        ring = n_vert + np.arange(len(xz))
        n_vert += len(xz)
        faces.append(halving_strip(loop, ring))
        loop = ring

    # bottom: (m+1)² grid whose boundary is the last ring; normal -Y is winding a, b, c
    gb = np.linspace(-1.0, 1.0, m + 1)
    idx = np.full((m + 1, m + 1), -1, dtype=np.int64)
    k = np.arange(m)
    idx[0, k] = loop[k]                      # z = -1, x increasing
    idx[k, m] = loop[m + k]                  # x = +1, z increasing
    idx[m, m - k] = loop[2 * m + k]          # z = +1, x decreasing
    idx[m - k, 0] = loop[3 * m + k]          # x = -1, z decreasing
    inner = idx == -1
    jj, ii = np.nonzero(inner)
    positions.append(np.stack([gb[ii], np.zeros(len(ii)), gb[jj]], 1))
    idx[inner] = n_vert + np.arange(len(ii))
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces += [np.stack([a, b, c], 1), np.stack([b, d, c], 1)]

    positions = np.concatenate(positions)
    faces = np.concatenate(faces)
    # orientation is fixed by construction; the check re-verifies it on the file
    faces = orient_outward(positions, faces)
    write_ply(path, positions, faces, "lopoly demo asset: brick_wall (make_demo_assets.make_brick_wall)")


def brick_wall_top_height() -> float:
    """Highest point of brick_wall's top grid (the same 513² samples make_brick_wall writes)."""
    g = np.linspace(-1.0, 1.0, 513)
    X, Z = np.meshgrid(g, g, indexing="xy")
    return float(0.15 + brick_height(X.ravel(), Z.ravel(), seed=1234).max())


def make_brick_wall_carrier(path: Path) -> None:
    """The hand-made lo-poly of brick_wall: a box over the same 2 x 2 footprint, top at the relief's peak.

    Parallax occlusion mapping assumes a flat carrier with the relief carved into it (heights
    <= 0): a decimated lo-poly follows the bricks with tilted triangles, and a grazing march
    across them reads the height field in the wrong frame (validator: parallax_swimming). Every
    box face is an 8 x 8 (top, bottom) or 8 x 2 (sides) grid, so no triangle is a sliver and
    the cage rays start close to the surface they bake.
    """
    top, k, ks = brick_wall_top_height(), 8, 2
    g, gy = np.linspace(-1.0, 1.0, k + 1), np.linspace(0.0, top, ks + 1)
    quads = []  # (rows, cols, 3) vertex grids, one per box face
    A, B = np.meshgrid(g, g, indexing="ij")
    quads.append(np.stack([A, np.full_like(A, top), B], -1))   # top
    quads.append(np.stack([A, np.zeros_like(A), B], -1))       # bottom
    U, Y = np.meshgrid(g, gy, indexing="ij")
    for fixed in (-1.0, 1.0):
        quads.append(np.stack([np.full_like(U, fixed), Y, U], -1))  # x = ±1
        quads.append(np.stack([U, Y, np.full_like(U, fixed)], -1))  # z = ±1
    positions, faces, base = [], [], 0
    for q in quads:
        r, c = q.shape[:2]
        vid = base + np.arange(r * c).reshape(r, c)
        a, b, cc, d = vid[:-1, :-1].ravel(), vid[:-1, 1:].ravel(), vid[1:, :-1].ravel(), vid[1:, 1:].ravel()
        faces += [np.stack([a, cc, b], 1), np.stack([b, cc, d], 1)]
        positions.append(q.reshape(-1, 3))
        base += r * c
    positions, faces = np.concatenate(positions), np.concatenate(faces)
    # weld the box faces' shared rims: grid values are bit-identical where faces meet
    positions, inverse = np.unique(positions, axis=0, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    # the box is convex: each triangle faces away from its centre (the grids' windings differ)
    tri = positions[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, tri.mean(axis=1) - positions.mean(axis=0)) < 0
    faces[inward] = faces[inward][:, ::-1]
    write_ply(path, positions, faces, "lopoly demo asset: brick_wall carrier (make_demo_assets.make_brick_wall_carrier)")


def orient_outward(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Flip all faces if the signed volume of a closed, consistently wound mesh is negative."""
    tri = positions[faces] - positions.mean(axis=0)
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    return faces if volume > 0 else faces[:, ::-1].copy()


def geodesic_sphere(freq: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere with every icosahedron edge split into ``freq`` parts: 20 freq² triangles.

    Shared edge/corner vertices are identified by their barycentric key over the
    icosahedron's vertex ids and computed from the key, so they weld exactly.
    """
    import trimesh

    ico = trimesh.creation.icosahedron()
    iv, ifc = np.asarray(ico.vertices, dtype=np.float64), np.asarray(ico.faces, dtype=np.int64)
    ij = np.array([(i, j) for i in range(freq + 1) for j in range(freq + 1 - i)], dtype=np.int64)
    local = -np.ones((freq + 1, freq + 1), dtype=np.int64)
    local[ij[:, 0], ij[:, 1]] = np.arange(len(ij))
    weights = np.stack([freq - ij[:, 0] - ij[:, 1], ij[:, 0], ij[:, 1]], axis=1)  # on corners (a, b, c)
    # triangles of one face's grid, oriented like (a, b, c)
    tris = []
    for i in range(freq):
        for j in range(freq - i):
            tris.append((local[i, j], local[i + 1, j], local[i, j + 1]))
            if i + j < freq - 1:
                tris.append((local[i + 1, j], local[i + 1, j + 1], local[i, j + 1]))
    tris = np.array(tris, dtype=np.int64)
    n_local = len(ij)
    ids = np.repeat(ifc[:, None, :], n_local, axis=1).reshape(-1, 3)  # (20 * n_local, 3)
    w = np.tile(weights, (len(ifc), 1))
    ids = np.where(w > 0, ids, -1)  # a zero weight does not belong to the key
    order = np.argsort(ids, axis=1, kind="stable")
    ids_s, w_s = np.take_along_axis(ids, order, 1), np.take_along_axis(w, order, 1)
    keys = np.concatenate([ids_s, w_s], axis=1)
    uniq, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    ids_u, w_u = uniq[:, :3], uniq[:, 3:].astype(np.float64)
    pos = np.zeros((len(uniq), 3))
    for k in range(3):  # sum in key order so every copy of a vertex gets the same bits
        pos += np.where(ids_u[:, k : k + 1] >= 0, w_u[:, k : k + 1] * iv[np.maximum(ids_u[:, k], 0)], 0.0)
    pos /= np.linalg.norm(pos, axis=1, keepdims=True)
    faces = (tris[None, :, :] + (np.arange(len(ifc)) * n_local)[:, None, None]).reshape(-1, 3)
    return pos, inverse[faces]


def make_rock(path: Path) -> None:
    """A boulder: 200k-triangle geodesic sphere displaced radially by fractal Perlin noise.

    Radial displacement of a sphere keeps the surface star-shaped, so it cannot
    self-intersect. Finest noise octave spans ~5 edge lengths (no aliasing).
    """
    sphere, faces = geodesic_sphere(100)
    noise = Perlin(2024)
    warp = 0.25 * np.stack([noise.fbm(sphere + 100.0 * k, 0.9, 3) for k in range(1, 4)], axis=1)
    r = 1.0 + 0.28 * noise.fbm(sphere + warp, 1.2, 5, gain=0.48)
    positions = sphere * r[:, None] * (0.5 * np.array([1.15, 0.8, 1.0]))
    positions[:, 1] -= positions[:, 1].min()  # rest on y = 0
    positions -= np.array([positions[:, 0].mean(), 0.0, positions[:, 2].mean()])
    write_ply(path, positions, orient_outward(positions, faces), "lopoly demo asset: rock (make_demo_assets.make_rock)")


def vase_profile() -> np.ndarray:
    """Dense closed-side profile (k, 2) of (r, y) from the bottom pole to the top pole.

    Flat foot, fillet (radius 0.04), a C1 spline body (vertical at both ends),
    a rounded rim (quarter circle, radius 0.035) and a slightly dished top cap;
    every joint is tangent-continuous.
    """
    from scipy.interpolate import CubicSpline

    foot_r, fillet = 0.30, 0.04
    ys = np.array([fillet, 0.22, 0.50, 0.80, 1.05, 1.22, 1.40])
    rs = np.array([foot_r, 0.41, 0.45, 0.33, 0.17, 0.15, 0.21])
    body = CubicSpline(ys, rs, bc_type=((1, 0.0), (1, 0.0)))
    rim_r, dish = 0.035, 0.03
    top_y, top_r = ys[-1], rs[-1]
    parts = []
    parts.append(np.stack([np.linspace(0.0, foot_r - fillet, 200, endpoint=False), np.zeros(200)], 1))
    a = np.linspace(-0.5 * np.pi, 0.0, 200, endpoint=False)
    parts.append(np.stack([foot_r - fillet + fillet * np.cos(a), fillet + fillet * np.sin(a)], 1))
    y = np.linspace(ys[0], top_y, 4000, endpoint=False)
    parts.append(np.stack([body(y), y], 1))
    a = np.linspace(0.0, 0.5 * np.pi, 200, endpoint=False)
    parts.append(np.stack([top_r - rim_r + rim_r * np.cos(a), top_y + rim_r * np.sin(a)], 1))
    r = np.linspace(top_r - rim_r, 0.0, 400)
    s = r / (top_r - rim_r)
    parts.append(np.stack([r, top_y + rim_r - dish * (1.0 - s * s) ** 2], 1))
    return np.concatenate(parts)


def resample_profile(curve: np.ndarray, count: int, curvature_weight: float) -> np.ndarray:
    """``count`` points along a polyline, evenly spaced in (arc length + weight * turning angle)."""
    seg = np.diff(curve, axis=0)
    length = np.linalg.norm(seg, axis=1)
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    turn = np.abs(np.diff(heading, prepend=heading[0]))
    s = np.concatenate([[0.0], np.cumsum(length + curvature_weight * turn)])
    t = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(t, s, curve[:, 0]), np.interp(t, s, curve[:, 1])], 1)


def make_vase(path: Path) -> None:
    """A closed, smooth surface of revolution about +Y: 256 segments x 240 profile points (98,976 triangles).

    Both ends are single pole vertices on the axis (triangle fans, with fewer
    segments on the rings next to the axis), so the surface is watertight
    without a separate cap polygon.
    """
    prof = resample_profile(vase_profile(), 240, curvature_weight=0.05)
    prof[0, 0] = prof[-1, 0] = 0.0
    positions, faces = revolve_mesh(prof, 256)
    positions = np.stack([positions[:, 0], positions[:, 2], -positions[:, 1]], 1)  # +Z axis -> +Y (rotation)
    write_ply(path, positions, faces, "lopoly demo asset: vase (make_demo_assets.make_vase)")


# ======================================================================== checks
@dataclass
class Check:
    name: str
    vertices: int
    triangles: int
    trimesh_watertight: bool
    winding_consistent: bool
    manifold_status: str
    volume: float
    zero_area: int
    min_area_rel: float
    finite: bool
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    size_bytes: int
    seconds: float

    @property
    def ok(self) -> bool:
        return (
            self.finite and self.trimesh_watertight and self.winding_consistent
            and self.manifold_status == "NoError" and self.zero_area == 0 and self.volume > 0
        )


def check_file(path: Path, seconds: float) -> Check:
    """Load ``path`` back with trimesh (no processing) and run every check on what is on disk."""
    import manifold3d as m3
    import trimesh

    mesh = trimesh.load(str(path), force="mesh", process=False)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    finite = bool(np.isfinite(v).all())
    lo, hi = v.min(0), v.max(0)
    diag = float(np.linalg.norm(hi - lo))
    p = v - v.mean(0)
    tri = p[f]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    solid = m3.Manifold(m3.Mesh(
        vert_properties=np.array(p, dtype=np.float32, order="C"),
        tri_verts=np.array(f, dtype=np.uint32, order="C"),
    ))
    status = str(solid.status()).split(".")[-1]
    if status == "NoError" and solid.num_tri() != len(f):
        status = f"NoError but {len(f) - solid.num_tri()} faces collapsed"
    return Check(
        name=path.name,
        vertices=len(v),
        triangles=len(f),
        trimesh_watertight=bool(mesh.is_watertight),
        winding_consistent=bool(mesh.is_winding_consistent),
        manifold_status=status,
        volume=float(mesh.volume),
        zero_area=int((areas <= (ZERO_AREA_REL * diag) ** 2).sum()),
        min_area_rel=float(areas.min() / areas.mean()),
        finite=finite,
        bbox_min=tuple(float(x) for x in lo),
        bbox_max=tuple(float(x) for x in hi),
        size_bytes=path.stat().st_size,
        seconds=seconds,
    )


def print_table(checks: list[Check]) -> None:
    """Print one row per checked file and a total row, columns sized to their contents."""
    def vec(v) -> str:
        return "(" + ", ".join(f"{x:.3g}" for x in v) + ")"

    head = ["file", "verts", "tris", "watertight", "manifold3d", "zero-area", "NaN", "minA/meanA",
            "bbox min", "bbox max", "MB", "s", "ok"]
    rows = [[
        c.name, f"{c.vertices:,}", f"{c.triangles:,}",
        ("yes" if c.trimesh_watertight else "NO") + ("" if c.winding_consistent else " (winding!)"),
        c.manifold_status, str(c.zero_area), "no" if c.finite else "YES", f"{c.min_area_rel:.1e}",
        vec(c.bbox_min), vec(c.bbox_max), f"{c.size_bytes / 1e6:.2f}", f"{c.seconds:.2f}", "ok" if c.ok else "FAIL",
    ] for c in checks]
    rows.append(["total", f"{sum(c.vertices for c in checks):,}", f"{sum(c.triangles for c in checks):,}",
                 "", "", "", "", "", "", "", f"{sum(c.size_bytes for c in checks) / 1e6:.2f}",
                 f"{sum(c.seconds for c in checks):.2f}", ""])
    width = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    left = {0, 3, 4, 8, 9, 12}

    def line(r: list[str]) -> str:
        return "  ".join(s.ljust(w) if i in left else s.rjust(w) for i, (s, w) in enumerate(zip(r, width))).rstrip()

    rule = "-" * len(line(head))
    print(line(head))
    print(rule)
    for r in rows[:-1]:
        print(line(r))
    print(rule)
    print(line(rows[-1]))


# ========================================================================== main
ASSETS: dict[str, tuple[str, Callable[[Path], None]]] = {
    "armadillo": ("armadillo.off", copy_shared("armadillo.off")),
    "fandisk": ("fandisk.off", copy_shared("fandisk.off")),
    "bracket": ("bracket.ply", make_bracket),
    "brick_wall": ("brick_wall.ply", make_brick_wall),
    "brick_wall_carrier": ("low_poly/brick_wall.ply", make_brick_wall_carrier),
    "rock": ("rock.ply", make_rock),
    "vase": ("vase.ply", make_vase),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output directory (default: assets_in/ of this repository)")
    ap.add_argument("--only", action="append", default=[], metavar="NAME",
                    help=f"build only these assets (repeatable or comma-separated): {', '.join(ASSETS)}")
    args = ap.parse_args(argv)
    names = [n.strip() for item in args.only for n in item.split(",") if n.strip()] or list(ASSETS)
    names = [Path(n).stem if Path(n).stem in ASSETS else n for n in names]  # accept "rock.ply"
    unknown = [n for n in names if n not in ASSETS]
    if unknown:
        ap.error(f"unknown asset(s) {', '.join(unknown)}; choose from {', '.join(ASSETS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    checks = []
    for name in names:
        filename, build = ASSETS[name]
        path = args.out / filename
        path.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        build(path)
        seconds = time.perf_counter() - t0
        checks.append(check_file(path, seconds))
        print(f"wrote {path} in {seconds:.2f} s", flush=True)
    print()
    print_table(checks)
    total = sum(c.size_bytes for c in checks)
    if total > SIZE_BUDGET_BYTES:
        print(f"warning: {total / 1e6:.1f} MB exceeds the {SIZE_BUDGET_BYTES / 1e6:.0f} MB budget for assets_in", file=sys.stderr)
    failed = [c.name for c in checks if not c.ok]
    if failed:
        print(f"FAILED checks: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
