"""Real-size benchmark inputs, made on demand and cached in a folder (never committed).

bumpy_sphere(level): an icosphere of 20 * 4**level triangles (level 9: 5,242,880) displaced
along its normal by a smooth three-frequency relief, written as binary little-endian PLY.
armadillo_library(n): the CGAL armadillo (../shared/meshes) turned 7 degrees about Y per copy,
each a distinct binary PLY, so a library of scans has no two identical files.
loop_armadillo(levels): the armadillo Loop-subdivided ``levels`` times (2: 832k triangles).
shared_mesh_ply(name, scale), scaled_ply(path, scale): uniformly scaled copies (unit invariance).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lopoly.bench import ROOT


def _shared_meshes() -> Path:
    """$LOPOLY_SHARED/meshes, else the nearest shared/meshes beside the checkout or one of its parents
    (a worktree lives one level deeper than the main checkout)."""
    if "LOPOLY_SHARED" in os.environ:
        return Path(os.environ["LOPOLY_SHARED"]) / "meshes"
    found = [p / "shared" / "meshes" for p in ROOT.parents if (p / "shared" / "meshes").is_dir()]
    return found[0] if found else ROOT.parent / "shared" / "meshes"


SHARED = _shared_meshes()
CACHE = Path(os.environ.get("LOPOLY_BENCH_DATA", "/tmp/lopoly_bench_data"))


def write_ply(path: Path, positions: np.ndarray, faces: np.ndarray) -> Path:
    """Binary little-endian PLY (float32 xyz, uchar count + int32 indices), written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(positions)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    body = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    body["n"], body["i"] = 3, faces
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        f.write(header)
        f.write(np.ascontiguousarray(positions, dtype="<f4").tobytes())
        f.write(body.tobytes())
    os.replace(tmp, path)
    return path


def icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere by midpoint subdivision: (positions (n,3) float64, faces (20*4**level, 3) int64)."""
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(level):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        key = edges[:, 0] * len(v) + edges[:, 1]
        uniq, inv = np.unique(key, return_inverse=True)
        a, b = uniq // len(v), uniq % len(v)
        mid = v[a] + v[b]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.reshape(3, -1).T + len(v)  # midpoints of edges 01, 12, 20
        v = np.concatenate([v, mid])
        f = np.concatenate([np.stack([f[:, 0], m[:, 0], m[:, 2]], 1), np.stack([f[:, 1], m[:, 1], m[:, 0]], 1),
                            np.stack([f[:, 2], m[:, 2], m[:, 1]], 1), m])
    return v, f


def bumpy_sphere(level: int = 9, folder: Path = CACHE) -> Path:
    path = Path(folder) / f"bumpy_sphere_{20 * 4 ** level}.ply"
    if not path.exists():
        v, f = icosphere(level)
        r = 1.0 + 0.03 * np.sin(9 * v[:, 0]) * np.sin(11 * v[:, 1]) * np.sin(7 * v[:, 2]) \
            + 0.006 * np.sin(41 * v[:, 0] + 3) * np.sin(37 * v[:, 2] + 1)
        write_ply(path, v * r[:, None], f)
    return path


def read_off(path: Path) -> tuple[np.ndarray, np.ndarray]:
    tokens = Path(path).read_text().split()
    assert tokens[0] == "OFF"
    nv, nf = int(tokens[1]), int(tokens[2])
    v = np.array(tokens[4:4 + 3 * nv], dtype=np.float64).reshape(nv, 3)
    f = np.array(tokens[4 + 3 * nv:4 + 3 * nv + 4 * nf], dtype=np.int64).reshape(nf, 4)[:, 1:]
    return v, f


def armadillo_library(n: int = 12, folder: Path = CACHE) -> Path:
    """Folder of n armadillo copies, copy i turned 7*i degrees about +Y (binary PLY)."""
    out = Path(folder) / f"armadillo_library_{n}"
    if not (out / f"armadillo_{n - 1:02d}.ply").exists():
        v, f = read_off(SHARED / "armadillo.off")
        for i in range(n):
            a = np.radians(7.0 * i)
            rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
            write_ply(out / f"armadillo_{i:02d}.ply", v @ rot.T, f)
    return out


def loop_armadillo(levels: int = 2, folder: Path = CACHE) -> Path:
    path = Path(folder) / f"armadillo_loop{levels}.ply"
    if not path.exists():
        import pymeshlab

        v, f = read_off(SHARED / "armadillo.off")
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(v, f))
        ms.meshing_surface_subdivision_loop(iterations=levels, threshold=pymeshlab.PercentageValue(0.0))
        m = ms.current_mesh()
        write_ply(path, m.vertex_matrix(), m.face_matrix())
    return path


def shared_mesh_ply(name: str, scale: float = 1.0, folder: Path = CACHE) -> Path:
    """A ../shared/meshes OFF file as binary PLY, uniformly scaled (for the unit-invariance checks)."""
    path = Path(folder) / f"{name}_x{scale:g}.ply"
    if not path.exists():
        v, f = read_off(SHARED / f"{name}.off")
        write_ply(path, v * scale, f)
    return path


def scaled_ply(path: Path, scale: float, folder: Path = CACHE) -> Path:
    """A PLY (any pymeshlab reads) uniformly scaled by ``scale``, as binary PLY; ``path`` itself at scale 1."""
    if scale == 1.0:
        return Path(path)
    out = Path(folder) / f"{Path(path).stem}_x{scale:g}.ply"
    if not out.exists():
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(path))
        m = ms.current_mesh()
        write_ply(out, np.asarray(m.vertex_matrix(), dtype=np.float64) * scale, m.face_matrix())
    return out


if __name__ == "__main__":
    import time
    for make in (lambda: armadillo_library(12), lambda: loop_armadillo(2), lambda: bumpy_sphere(9)):
        t = time.perf_counter()
        print(make(), f"{time.perf_counter() - t:.1f} s")
