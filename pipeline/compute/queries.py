"""Embree queries against the hi-poly mesh: nearest ray hits and closest points.

Rays go through embreex (Embree 4, ``rtcIntersect1`` per ray inside a loop that
releases the GIL), so chunks of rays run on threads.  Closest points are Embree 4
``rtcPointQuery`` with an exact point-triangle callback (Ericson, *Real-Time
Collision Detection* 2005, §5.1.5): on a scene with its ray BVH (the default) on
that same BVH, compiled both sides and on threads (pipeline/compute/point_query.py); on a
scene without one (``persistent_rays=False``) through pyembree2, which exposes no
persistent scene: ``unsigned_distance(meshes, points)`` creates a device, builds
the BVH, answers serially and holding the GIL, and releases everything.  There
the scene keeps the pyembree2 ``triangle_mesh`` (float32 buffers), small batches
run in-process, and large ones are split across worker processes that read the
points from and write the answers into shared memory (memory-mapped files in
/dev/shm); each worker builds the BVH once per call for its whole share.

Both libraries store geometry in float32.  The triangle pyembree2 picks is
therefore re-evaluated here in float64 (same closest-point formula, robust to
degenerate triangles), which gives the barycentrics pyembree2 does not return
and distances exact to float64 for the chosen triangle.

Barycentric convention everywhere: ``bary[:, i]`` is the weight of the
triangle's corner ``i`` (Embree's ``u, v`` are the weights of corners 1 and 2,
so ``bary = (1 - u - v, u, v)``).
"""
from __future__ import annotations

import os
import weakref
from dataclasses import dataclass

import numpy as np

from .. import constants as C
from ..errors import BakeError
from . import kernels
from .arrays import bounds
from .parallel import even_bounds, guided_chunks, run_queue, run_ranges


# ------------------------------------------------------------------ results
@dataclass(frozen=True)
class RayHits:
    """Nearest hit of each ray.

    hit: (k,) bool — the ray met a triangle at 0 <= t <= tmax.
    triangle: (k,) int32 hi-poly triangle id, -1 where ``hit`` is False.
    bary: (k,3) float64 weights of the triangle's corners 0,1,2; zeros where no hit.
    t: (k,) float64 distance from the origin along the *normalised* direction,
       in object units; ``inf`` where no hit (never NaN).
    """

    hit: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    t: np.ndarray

    def take(self, rows) -> "RayHits":
        """The hits of some rays (a slice, an index array or a bool mask)."""
        return RayHits(self.hit[rows], self.triangle[rows], self.bary[rows], self.t[rows])


@dataclass(frozen=True)
class ClosestHits:
    """Closest point of the hi-poly surface to each query point.

    valid: (k,) bool — False only for non-finite query points.
    triangle: (k,) int32 triangle holding the closest point (-1 where not valid).
    bary: (k,3) float64 weights of that triangle's corners (zeros where not valid).
    point: (k,3) float64 closest point, object space (zeros where not valid).
    distance: (k,) float64 Euclidean distance, object units (``inf`` where not valid).
    """

    valid: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    point: np.ndarray
    distance: np.ndarray


# ------------------------------------------------- exact closest point (numpy)
def closest_point_on_triangles(points: np.ndarray, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact closest point of triangle ``corners[i]`` to ``points[i]``, in 2-D or 3-D.

    points: (k,d) float64; corners: (k,3,d) float64; d = 2 or 3.
    Returns ``(closest (k,d), bary (k,3), distance (k,))``; bary are clamped
    (non-negative, summing to 1).  Degenerate triangles (collinear or repeated
    corners) are handled through their edges, so the result is never NaN for
    finite input (whose squared extents do not overflow).  The projection onto the plane
    first (barycentrics from the Gram matrix), the three edges only when it falls outside;
    compiled, one point at a time (pipeline/kernels.closest_on_triangles).
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    tri = np.ascontiguousarray(corners, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or tri.shape != (p.shape[0], 3, p.shape[1]):
        raise ValueError(f"closest_point_on_triangles: points (k,2|3) and corners (k,3,d), got {p.shape}, {tri.shape}")
    closest, bary, dist = np.empty_like(p), np.empty((p.shape[0], 3)), np.empty(p.shape[0])
    kernels.closest_on_triangles(p, tri, C.CLOSEST_DEGENERATE_REL, closest, bary, dist)
    return closest, bary, dist


# ---------------------------------------------------------- worker processes
# The closest-point workers are plain subprocesses (``python -c`` importing this
# module), not multiprocessing children: they never re-import the caller's
# ``__main__`` (an unguarded script would run again in every child), they may be
# started from a daemonic batch worker, and they never fork a process that holds
# TBB threads.  Arrays travel through memory-mapped files in /dev/shm (shared
# memory on Linux; the temp dir elsewhere); one text line per job on the
# worker's stdin, one reply line on its stdout.
_REPLY = "LOPOLY-CLOSEST"


def _shm_dir() -> str:
    import tempfile

    d = "/dev/shm"
    return d if os.path.isdir(d) and os.access(d, os.W_OK) else tempfile.gettempdir()


def _new_shared(nbytes: int) -> str:
    import tempfile

    fd, path = tempfile.mkstemp(prefix="lopoly-", suffix=".bin", dir=_shm_dir())
    os.ftruncate(fd, max(int(nbytes), 8))
    os.close(fd)
    return path


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _map(path: str, dtype, shape, offset: int = 0, mode: str = "r+") -> np.ndarray:
    return np.memmap(path, dtype=dtype, mode=mode, shape=shape, offset=offset)


def _round8(n: int) -> int:
    return (n + 7) // 8 * 8


def _mesh_maps(path: str, n_vertices: int, n_faces: int, mode: str = "r+"):
    pos = _map(path, np.float64, (n_vertices, 3), 0, mode)
    faces = _map(path, np.uint32, (n_faces, 3), n_vertices * 24, mode)
    return pos, faces


def _result_maps(path: str, k: int, full: bool = True):
    """Layout of the shared result file: triangle int32, bary (k,3), and with ``full`` also
    point (k,3) and distance (k,)."""
    off = _round8(4 * k)
    maps = (_map(path, np.int32, (k,), 0), _map(path, np.float64, (k, 3), off))
    if full:
        maps += (_map(path, np.float64, (k, 3), off + 24 * k), _map(path, np.float64, (k,), off + 48 * k))
    return maps


def _result_bytes(k: int, full: bool) -> int:
    return _round8(4 * k) + (56 if full else 24) * k


def _make_p2_mesh(pos64: np.ndarray, faces_u32: np.ndarray):
    import pyembree2

    return pyembree2.triangle_mesh(np.ascontiguousarray(pos64, dtype=np.float32), np.ascontiguousarray(faces_u32))


def closest_local(p2_mesh, pos64, faces_u32, points_c, out=None):
    """Closest points in this process: pyembree2 picks the triangle (float32), a compiled exact
    closest point refines it (float64).

    points_c: (k,3) finite, re-centred.  Returns (triangle int32, bary, point_c, distance),
    written into ``out`` (arrays of those shapes, e.g. the shared result file) when given.
    """
    import pyembree2

    pts = np.ascontiguousarray(points_c, dtype=np.float64)
    k = pts.shape[0]
    tri_o, bary, point, dist = out if out is not None else (
        np.empty(k, np.int32), np.empty((k, 3)), np.empty((k, 3)), np.empty(k))
    _, tri_u32, _, _ = pyembree2.unsigned_distance([p2_mesh], pts)
    tri = np.asarray(tri_u32).astype(np.int64)
    bad = tri >= faces_u32.shape[0]  # UINT32_MAX: nothing found (cannot happen on a non-empty scene)
    tri[bad] = 0
    if point is not None:
        kernels.closest_on_mesh(pts, pos64, faces_u32, tri, C.CLOSEST_DEGENERATE_REL, point, bary, dist)
    else:  # only triangle and barycentrics wanted: points and distances go to a small scratch
        block = C.CLOSEST_REFINE_BLOCK
        point_s, dist_s = np.empty((min(block, k), 3)), np.empty(min(block, k))
        for a in range(0, k, block):
            b = min(a + block, k)
            kernels.closest_on_mesh(pts[a:b], pos64, faces_u32, tri[a:b], C.CLOSEST_DEGENERATE_REL,
                                    point_s[: b - a], bary[a:b], dist_s[: b - a])
    tri_o[:] = tri
    if bad.any():
        tri_o[bad] = -1
        bary[bad] = 0.0
        if point is not None:
            point[bad] = 0.0
            dist[bad] = np.inf
    return tri_o, bary, point, dist


def _closest_near(pos64, faces_u32, points_c, threads: int = 1, boxes=None):
    """``closest_local`` for a few points on a big mesh: pyembree2 builds its BVH (per call) over
    only the triangles within ``reach`` of some query point (a grid of the points' cells, compiled
    pass over the triangles' boxes), and a point whose closest triangle there lies within
    ``reach`` has its answer: every triangle nearer than ``reach`` is in that set. The others go
    round again with 4 x the reach, or over the whole mesh once the set would hold more than
    CLOSEST_NEAR_MAX_SHARE of it. Same answers as the whole-mesh query: the set only leaves out
    triangles farther than the one found. boxes: ``kernels.block_boxes`` of the faces in blocks of
    CLOSEST_NEAR_BLOCK (HiPolyScene keeps them), to skip whole blocks; same set either way.
    """
    pts_all = np.ascontiguousarray(points_c, dtype=np.float64)
    k, m = pts_all.shape[0], faces_u32.shape[0]
    tri_o, bary_o, point_o, dist_o = np.empty(k, np.int32), np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
    todo = np.arange(k)
    reach = C.CLOSEST_NEAR_REACH
    while todo.size:
        pts = pts_all[todo]
        lo, hi = bounds(pts)
        lo, extent = lo - reach, hi - lo + 2.0 * reach
        cell = max(0.5 * reach, float(extent.max()) / C.CLOSEST_NEAR_GRID)
        dims = np.ceil(extent / cell).astype(np.int64) + 1
        grid = np.zeros(tuple(dims), np.uint8)
        kernels.mark_point_cells(pts, lo, cell, reach, dims, grid)
        near = np.empty(m, np.bool_)
        if boxes is None:
            run_ranges(lambda a, b: kernels.triangles_near_cells(pos64, faces_u32[a:b], lo, cell, dims, grid, near[a:b]),
                       even_bounds(m, threads))
        else:  # whole blocks of triangles are skipped by their box
            run_ranges(lambda a, b: kernels.triangles_near_cells_blocked(
                pos64, faces_u32, boxes, C.CLOSEST_NEAR_BLOCK, C.CLOSEST_NEAR_BLOCK_CELLS, a, b, lo, cell, dims, grid, near),
                even_bounds(boxes.shape[0], threads))
        subset = np.flatnonzero(near)
        whole = subset.size > C.CLOSEST_NEAR_MAX_SHARE * m
        if whole:
            subset = np.arange(m)
        if subset.size:
            # pyembree2 copies every vertex it is given: only the subset's go, renumbered; same
            # triangles and barycentrics
            pos_sub, faces_sub = ((pos64, faces_u32) if whole else
                                  kernels.compact_vertices(pos64, np.ascontiguousarray(faces_u32[subset])))
            tri, bary, point, dist = closest_local(_make_p2_mesh(pos_sub, faces_sub), pos_sub, faces_sub, pts)
            done = np.ones(todo.size, bool) if whole else dist <= reach
            sel = todo[done]
            tri_o[sel] = np.where(tri[done] >= 0, subset[np.maximum(tri[done], 0)], -1)
            bary_o[sel], point_o[sel], dist_o[sel] = bary[done], point[done], dist[done]
            todo = todo[~done]
        reach *= 4.0
    return tri_o, bary_o, point_o, dist_o


def _worker_main(argv: list[str]) -> None:
    """Entry point of a closest-point worker process: ``MESH_FILE N_VERTICES N_FACES``."""
    import sys

    from .allocator import keep_freed_memory

    keep_freed_memory()
    mesh_path, nv, nf = argv[0], int(argv[1]), int(argv[2])
    pos, faces = _mesh_maps(mesh_path, nv, nf, mode="r")
    pos, faces = np.array(pos), np.array(faces)
    mesh = _make_p2_mesh(pos, faces)
    print(_REPLY, "ready", flush=True)
    for line in sys.stdin:
        cmd = line.split()
        if not cmd or cmd[0] == "quit":
            break
        try:
            points_path, results_path, k, a, b = cmd[1], cmd[2], int(cmd[3]), int(cmd[4]), int(cmd[5])
            full = cmd[0] == "job"  # "job": triangle, bary, point, distance; "job-tb": triangle, bary
            pts = _map(points_path, np.float64, (k, 3), mode="r")
            maps = _result_maps(results_path, k, full)
            closest_local(mesh, pos, faces, pts[a:b], out=tuple(m[a:b] for m in maps) + ((None, None) if not full else ()))
            for m in maps:
                m.flush()
            del pts, maps
            print(_REPLY, "done", flush=True)
        except Exception as exc:  # reported to the parent, which raises
            print(_REPLY, "error", repr(exc).replace("\n", " "), flush=True)


class _ClosestPool:
    """Closest-point worker processes sharing the re-centred mesh through a mapped file."""

    def __init__(self, pos64: np.ndarray, faces_u32: np.ndarray, processes: int):
        import subprocess
        import sys
        from pathlib import Path

        self._files: list[str] = []
        self._procs: list = []
        self._mesh = _new_shared(pos64.nbytes + faces_u32.nbytes)
        pos, faces = _mesh_maps(self._mesh, pos64.shape[0], faces_u32.shape[0])
        pos[:] = pos64
        faces[:] = faces_u32
        pos.flush()
        faces.flush()
        del pos, faces
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        code = "import sys; from pipeline.compute.queries import _worker_main; _worker_main(sys.argv[1:])"
        try:
            for _ in range(processes):
                self._procs.append(
                    subprocess.Popen(
                        [sys.executable, "-c", code, self._mesh, str(pos64.shape[0]), str(faces_u32.shape[0])],
                        stdin=subprocess.PIPE,
                        stdout=subprocess.PIPE,
                        text=True,
                        bufsize=1,
                        env=env,
                    )
                )
            for p in self._procs:
                self._reply(p, "ready")
        except BaseException:
            self.close()
            raise
        # The workers hold private copies now: drop the file, so nothing is left
        # in /dev/shm even if this process is killed.
        _unlink(self._mesh)

    @staticmethod
    def _reply(proc, expected: str) -> None:
        while True:
            line = proc.stdout.readline()
            if not line:
                raise OSError(f"closest-point worker exited (code {proc.poll()})")
            parts = line.split(maxsplit=2)
            if parts[:1] != [_REPLY]:
                continue  # something else printed to stdout
            if parts[1] == expected:
                return
            raise BakeError(f"closest-point worker failed: {parts[2].strip() if len(parts) > 2 else line.strip()}")

    def run(self, k: int, write_points, full: bool = True):
        """Closest points of k scene-frame points that ``write_points(out)`` writes into the shared
        (k,3) float64 input. Returns the result arrays (``_result_maps`` with ``full``) as views of
        the shared result file, no copies: the file is unlinked here, its memory lives as long as
        the arrays do."""
        pin = _new_shared(24 * k)
        pout = _new_shared(_result_bytes(k, full))
        try:
            m = _map(pin, np.float64, (k, 3))
            write_points(np.asarray(m))
            m.flush()
            del m
            # One share per process: every pyembree2 call rebuilds the BVH.
            shares = np.linspace(0, k, len(self._procs) + 1).astype(int)
            busy = []
            for p, a, b in zip(self._procs, shares[:-1], shares[1:]):
                if b > a:
                    p.stdin.write(f"{'job' if full else 'job-tb'} {pin} {pout} {k} {a} {b}\n")
                    p.stdin.flush()
                    busy.append(p)
            for p in busy:
                self._reply(p, "done")
            return tuple(np.asarray(x) for x in _result_maps(pout, k, full))
        finally:
            _unlink(pin)
            _unlink(pout)

    def close(self) -> None:
        for p in self._procs:
            try:
                p.stdin.write("quit\n")
                p.stdin.close()
            except (OSError, ValueError):
                pass
        for p in self._procs:
            try:
                p.wait(timeout=10)
            except Exception:
                p.kill()
                p.wait()
            if p.stdout:
                p.stdout.close()
        self._procs = []
        _unlink(self._mesh)


# ------------------------------------------------- embreex scene, buffers by numpy
# embreex 4.4's TriangleMesh copies the arrays into Embree's buffers through Python indexing
# (one ``indices[i][j]`` per corner). Instead the geometry is made here through Embree's C API
# (the libembree4 embreex ships and has loaded, called through ctypes) with the scene handle
# embreex's EmbreeScene holds, its buffers filled by numpy copies; embreex then commits and
# traces that scene as its own. The handle is read from the EmbreeScene object's memory (a Cython
# object: head, scene pointer, is_committed, device object) only after that layout is confirmed
# on the live object: the public is_committed field at its offset, the device object at its own,
# and Embree naming that device as the scene's. Anything else found, and ``EmbreeC.attach``
# declines (returns None): the caller builds the mesh through TriangleMesh.
_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUFFER_TYPE_INDEX, _RTC_BUFFER_TYPE_VERTEX = 0, 1
_RTC_FORMAT_UINT3, _RTC_FORMAT_FLOAT3 = 0x5003, 0x9003
_RTC_BUILD_QUALITY = {"low": 0, "medium": 1, "high": 2}


class EmbreeC:
    """The Embree 4 C functions the scene build needs, from embreex's own libembree4."""

    _lib = None
    _failed = False

    @classmethod
    def lib(cls):
        if cls._lib is None and not cls._failed:
            try:
                cls._lib = cls._load()
            except (OSError, AttributeError, ImportError):
                cls._failed = True
        return cls._lib

    @staticmethod
    def _load():
        import ctypes

        import embreex.rtcore_scene  # noqa: F401 - loads embreex's libembree4 into the process

        loaded = set()
        with open("/proc/self/maps") as maps:
            for line in maps:
                path = line.split()[-1] if len(line.split()) >= 6 else ""
                if "/embreex" in path and "libembree4" in os.path.basename(path):
                    loaded.add(path)
        if len(loaded) != 1:  # not Linux, or not one library: decline
            raise OSError(f"embreex's libembree4 not found once in the process maps: {sorted(loaded)}")
        lib = ctypes.CDLL(loaded.pop())  # the library already loaded: same handle, same state
        vp, u32, sz = ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t
        for name, res, args in (
            ("rtcGetSceneDevice", vp, [vp]), ("rtcReleaseDevice", None, [vp]), ("rtcGetDeviceError", ctypes.c_int, [vp]),
            ("rtcNewGeometry", vp, [vp, ctypes.c_int]),
            ("rtcSetNewGeometryBuffer", vp, [vp, ctypes.c_int, u32, ctypes.c_int, sz, sz]),
            ("rtcCommitGeometry", None, [vp]), ("rtcAttachGeometry", u32, [vp, vp]), ("rtcReleaseGeometry", None, [vp]),
            ("rtcSetSceneBuildQuality", None, [vp, ctypes.c_int]), ("rtcCommitScene", None, [vp]),
            ("rtcSetGeometryBuildQuality", None, [vp, ctypes.c_int]),
        ):
            f = getattr(lib, name)
            f.restype, f.argtypes = res, args
        return lib

    @staticmethod
    def scene_handles(scene):
        """(RTCScene, RTCDevice) of an embreex EmbreeScene, or None if its layout is not the one
        expected (see the comment above)."""
        import ctypes
        import gc

        import embreex.rtcore as rtc

        lib = EmbreeC.lib()
        ptr = ctypes.sizeof(ctypes.c_void_p)
        if lib is None or ptr != 8 or type(scene).__basicsize__ != 40 or rtc.EmbreeDevice.__basicsize__ != 24:
            return None
        base = id(scene)
        was = scene.is_committed
        if ctypes.c_int.from_address(base + 24).value != was:
            return None
        scene.is_committed = 0x5A5A5A
        same = ctypes.c_int.from_address(base + 24).value == 0x5A5A5A
        scene.is_committed = was
        devices = [r for r in gc.get_referents(scene) if type(r) is rtc.EmbreeDevice]
        if not same or len(devices) != 1 or ctypes.c_void_p.from_address(base + 32).value != id(devices[0]):
            return None
        handle = ctypes.c_void_p.from_address(base + 16).value
        device = ctypes.c_void_p.from_address(id(devices[0]) + 16).value
        if not handle or not device:
            return None
        own = lib.rtcGetSceneDevice(handle)  # retains the device
        if own:
            lib.rtcReleaseDevice(own)
        return (handle, device) if own == device else None

    @staticmethod
    def attach(scene, pos32: np.ndarray, faces_u32: np.ndarray, quality: str | None = None) -> bool | None:
        """Attach the triangles (pos32 (n,3) float32, faces_u32 (m,3) uint32) to an uncommitted
        embreex EmbreeScene through Embree's API, the buffers filled by numpy; optionally set the
        scene's and the geometry's BVH build quality ("low", "medium", "high"; Embree uses the
        geometry's only under a "low" scene). True when attached; None when declined (nothing
        attached)."""
        import ctypes

        handles = EmbreeC.scene_handles(scene)
        if handles is None or scene.is_committed:
            return None
        lib, (handle, device) = EmbreeC.lib(), handles
        n, m = pos32.shape[0], faces_u32.shape[0]
        geom = lib.rtcNewGeometry(device, _RTC_GEOMETRY_TYPE_TRIANGLE)
        if not geom:
            return None
        try:
            # vertices with a 16-byte stride, as embreex lays them out (Embree reads 16 bytes per vertex)
            vb = lib.rtcSetNewGeometryBuffer(geom, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3, 16, n)
            ib = lib.rtcSetNewGeometryBuffer(geom, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3, 12, m)
            if not vb or not ib or lib.rtcGetDeviceError(device) != 0:
                return None
            verts = np.ctypeslib.as_array((ctypes.c_float * (4 * n)).from_address(vb)).reshape(n, 4)
            verts[:, :3] = pos32
            verts[:, 3] = 0.0
            np.ctypeslib.as_array((ctypes.c_uint32 * (3 * m)).from_address(ib)).reshape(m, 3)[:] = faces_u32
            del verts
            if quality is not None:
                lib.rtcSetGeometryBuildQuality(geom, _RTC_BUILD_QUALITY[quality])
            lib.rtcCommitGeometry(geom)
            if lib.rtcGetDeviceError(device) != 0:
                return None
            lib.rtcAttachGeometry(handle, geom)
            if quality is not None:
                lib.rtcSetSceneBuildQuality(handle, _RTC_BUILD_QUALITY[quality])
            return lib.rtcGetDeviceError(device) == 0 or None
        finally:
            lib.rtcReleaseGeometry(geom)  # the scene holds its own reference

    @staticmethod
    def commit(scene) -> bool:
        """Commit (build the BVH of) an embreex EmbreeScene through Embree's API, the GIL
        released meanwhile; False (nothing done) if its handle cannot be read."""
        handles = EmbreeC.scene_handles(scene)
        if handles is None:
            return False
        if not scene.is_committed:
            EmbreeC.lib().rtcCommitScene(handles[0])
            scene.is_committed = 1
        return True


def default_workers() -> int:
    """Cores this process may run on (2 on the build machines)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


# Closest-point batches go to the worker processes only from this many points per hi-poly
# triangle up (see HiPolyScene._pooled): 200k points on the 5.24M bumpy sphere answer in-process
# sooner, the bake's closest mode (0.7 texels per triangle at 832k 1024^2 and more) in the workers.
CLOSEST_PARALLEL_MIN_SHARE = 0.15


# ------------------------------------------------------------------- scene
class HiPolyScene:
    """Ray and closest-point queries against one hi-poly mesh, built once.

    positions: (n,3) float64 object units; faces: (m,3) integer indices.
    threads: worker threads for ``cast`` and ``closest`` (default: available cores).
    processes: worker processes for large ``closest`` batches of a scene without its ray BVH
    (default: available cores; 1 keeps everything in-process): batches of at least CLOSEST_PARALLEL_MIN_POINTS
    points and CLOSEST_PARALLEL_MIN_SHARE points per triangle. They start on the first such
    call and live until ``close()``; when a batch runs several assets in
    parallel, pass threads=1, processes=1 per asset to avoid oversubscription.
    robust: Embree's robust traversal: no ray slips through the shared edge of two triangles,
    at some cost in ray rate (the default).
    persistent_rays: build embreex's scene once for many ``cast`` and ``closest`` calls (the
    bake, the cube map, the decimation error), its geometry handed to Embree as numpy copies
    (``EmbreeC``; embreex's own TriangleMesh copy if that is declined, and then closest points
    go through pyembree2) and its BVH built here. With False every call builds its own BVH
    through pyembree2 instead (a slower ray rate than embreex's, on one thread); ``cast_cage``
    needs the persistent scene.

    Coordinates are re-centred on the bounding-box centre before they are handed to
    Embree, which stores float32: relative to the centre a float32 keeps ~7
    significant digits of the object's own size, not of its distance from the
    origin (a scan placed at x = 1000 m would otherwise lose millimetres).  They are
    also scaled by the power of two (``scale``, exact both ways) that brings the bbox
    diagonal near 1: Embree's float32 arithmetic multiplies up to three coordinates, which
    flushes to zero below ~1e-12 units (wrong barycentrics) and overflows above ~1e16 (every
    ray misses), and pyembree2 picked wrong closest triangles at 1e-12 — a bumpy sphere
    baked at 2^-40 or 2^55 units gave a normal map 8-12 degrees off the same bake at unit
    size (tests/test_stability.py).  All inputs and outputs of the public methods are in the
    caller's object space.

    Call ``close()`` (or use ``with``) to stop the closest-point worker processes
    early; they are also stopped when the scene is garbage-collected.
    """

    def __init__(self, positions, faces, *, threads: int | None = None, processes: int | None = None, robust: bool = True,
                 persistent_rays: bool = True):
        pos = np.asarray(positions, dtype=np.float64)
        fac = np.asarray(faces)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
            raise BakeError(f"hi-poly positions must be (n,3) with n > 0, got {pos.shape}")
        if fac.ndim != 2 or fac.shape[1] != 3 or fac.shape[0] == 0:
            raise BakeError(f"hi-poly faces must be (m,3) with m > 0, got {fac.shape}")
        if not np.isfinite(pos).all():
            raise BakeError("hi-poly positions contain NaN/Inf")
        if not np.issubdtype(fac.dtype, np.integer) or fac.min() < 0 or fac.max() >= pos.shape[0]:
            raise BakeError(f"hi-poly face indices out of range [0, {pos.shape[0]})")
        lo, hi = bounds(pos)
        self.origin = 0.5 * (lo + hi)
        diagonal = float(np.linalg.norm(hi - lo))
        self.scale = 2.0 ** -round(np.log2(diagonal)) if 0.0 < diagonal < np.inf else 1.0
        self._pos = np.ascontiguousarray((pos - self.origin) * self.scale)
        self._faces = np.ascontiguousarray(fac, dtype=np.uint32)
        self.n_triangles = int(fac.shape[0])
        self.threads = int(threads or default_workers())
        self.processes = int(processes or default_workers())

        self._scene = None
        pos32 = self._pos.astype(np.float32)
        if persistent_rays:
            import embreex.rtcore_scene as ers

            # robust: Embree avoids the optimisations that let rays slip through the
            # shared edge of two triangles (pinholes in a height map).
            self._scene = ers.EmbreeScene(robust=robust)
            quality = "low" if self.n_triangles >= C.EMBREE_LOW_QUALITY_MIN_TRIANGLES else None
            if EmbreeC.attach(self._scene, pos32, self._faces, quality) is None:  # embreex's own (slow) copy
                import embreex.mesh_construction as emc

                self._mesh = emc.TriangleMesh(self._scene, pos32, self._faces.astype(np.int32))
            # Commit (build the BVH) now, so concurrent casts never race on it: through Embree's
            # API with the GIL released (other threads run meanwhile), else by embreex's first run.
            if not EmbreeC.commit(self._scene):
                self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), query="INTERSECT", output=1)
        self._pos32 = pos32
        handles = EmbreeC.scene_handles(self._scene) if self._scene is not None else None
        self._handle = None if handles is None else handles[0]  # closest points on this BVH (point_query)
        self._p2 = None
        self._boxes = None
        self._pool: _ClosestPool | None = None
        self._pool_failed = False
        self._finalizer = None

    @property
    def _p2_mesh(self):
        """pyembree2's mesh of the scene-frame geometry (made on first use; it copies nothing)."""
        if self._p2 is None:
            import pyembree2

            self._p2 = pyembree2.triangle_mesh(self._pos32, self._faces)
        return self._p2

    @property
    def _near_boxes(self):
        """kernels.block_boxes for _closest_near (made on first use), None on small meshes."""
        if self._boxes is None and self.n_triangles >= C.CLOSEST_NEAR_MIN_TRIANGLES:
            self._boxes = kernels.block_boxes(self._pos, self._faces, C.CLOSEST_NEAR_BLOCK)
        return self._boxes

    # -------------------------------------------------------------- rays
    def cast(self, origins, directions, tmax=np.inf) -> RayHits:
        """Nearest hit along each ray ``origins[i] + t * normalize(directions[i])``, 0 <= t <= tmax.

        origins, directions: (k,3) float, object space (directions need not be
        unit length).  tmax: scalar or (k,) in object units.  Rays with a
        non-finite origin or direction, a zero direction, or tmax < 0 are misses.
        Rays that graze a triangle (lie in its plane) miss it.
        """
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        k = o.shape[0]
        if d.shape[0] != k:
            raise BakeError(f"cast: {k} origins but {d.shape[0]} directions")
        tm = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (k,))
        if self._scene is None:
            return self._cast_rebuilding(o, d, tm)
        return self._cast_chunks(k, lambda a, b, o32, d32, tfar: kernels.ray_prep(
            o[a:b], d[a:b], tm[a:b], self.origin, self.scale, o32, d32, tfar))

    def _cast_rebuilding(self, o, d, tm) -> RayHits:
        """``cast`` through pyembree2 (one BVH build per call; see persistent_rays)."""
        import pyembree2

        k = o.shape[0]
        o32, d32, tfar = np.empty((k, 3), np.float32), np.empty((k, 3), np.float32), np.empty(k, np.float32)
        ok = kernels.ray_prep(o, d, tm, self.origin, self.scale, o32, d32, tfar)
        hit, tri = np.empty(k, dtype=bool), np.empty(k, dtype=np.int32)
        bary, t = np.empty((k, 3), dtype=np.float64), np.empty(k, dtype=np.float64)
        if k == 0:
            return RayHits(hit, tri, bary, t)
        # pyembree2 has no tfar (its nearest hit is within tfar or there is none) and skips a
        # surface at t = 0, which embreex reports (a lo-poly face lying on the hi-poly's): the rays
        # start REWIND (Embree-space units, the diagonal is ~1) behind their origin instead.
        o64 = o32.astype(np.float64) - C.RAY_REWIND * d32
        _, prim, t_hit, u, v = pyembree2.ray_trace([self._p2_mesh], o64, d32.astype(np.float64))
        prim, t_hit = np.asarray(prim), np.asarray(t_hit) - C.RAY_REWIND
        with np.errstate(invalid="ignore"):
            found = ok & (prim < self.n_triangles) & (t_hit <= tfar)
        prim32 = np.where(found, prim, -1).astype(np.int32)
        t_found = np.where(found, np.maximum(t_hit, 0.0), 0.0).astype(np.float32)
        kernels.ray_post(prim32, np.asarray(u, np.float32), np.asarray(v, np.float32), t_found, found, self.scale,
                         hit, tri, bary, t)
        return RayHits(hit, tri, bary, t)

    def cast_cage(self, corner_table, tri, bary, cage: float, consume=None) -> RayHits | None:
        """Cage rays of lo-poly surface samples, made chunk by chunk (no (k,3) arrays of rays).

        corner_table: (m, 3, 6) per-corner lo-poly position xyz | normal xyz
        (bake.corner_table_of); tri (k,) int64 and bary (k,3) the samples. Ray i starts at
        p_i + cage n_i and runs along -n_i for up to 2 cage, with p_i, n_i the interpolated
        position and unit normal (a zero normal becomes +Z, as in kernels.lo_points): the same
        rays as ``cast(p + cage n, -n, 2 cage)``, in the caller's object space.

        consume: if given, ``consume(a, b, hits)`` receives the RayHits of rays [a, b) chunk by
        chunk on the casting threads (concurrently: it must release the GIL to overlap, e.g. a
        compiled kernel, and write only its own rows), and nothing is returned — the bake
        shades each chunk while it is in cache, without (k,)-sized hit arrays.
        """
        k = int(tri.shape[0])
        if self._scene is None:
            raise BakeError("cast_cage needs a HiPolyScene built with persistent_rays=True")
        return self._cast_chunks(k, lambda a, b, o32, d32, tfar: kernels.cage_rays(
            corner_table, tri, bary, a, b, float(cage), self.origin, self.scale, C.BAKE_MIN_VECTOR_LENGTH,
            o32, d32, tfar), consume)

    def _cast_chunks(self, k: int, fill, consume=None) -> RayHits | None:
        """Cast k rays in chunks on the scene's threads; fill(a, b, o32, d32, tfar) writes the
        Embree-space float32 rays [a, b) and returns their usable mask. Without ``consume`` the
        hits are gathered into one RayHits; with it each chunk's go to consume(a, b, hits)."""
        if consume is None:  # every entry is written by kernels.ray_post
            hit, tri = np.empty(k, dtype=bool), np.empty(k, dtype=np.int32)
            bary, t = np.empty((k, 3), dtype=np.float64), np.empty(k, dtype=np.float64)
            if k == 0:
                return RayHits(hit, tri, bary, t)

        def work(a: int, b: int) -> None:
            n = b - a
            o32 = np.empty((n, 3), dtype=np.float32)
            d32 = np.empty((n, 3), dtype=np.float32)
            tfar = np.empty(n, dtype=np.float32)
            ok = fill(a, b, o32, d32, tfar)
            r = self._scene.run(o32, d32, dists=tfar, query="INTERSECT", output=1)
            if consume is None:
                kernels.ray_post(r["primID"], r["u"], r["v"], r["tfar"], ok, self.scale, hit[a:b], tri[a:b], bary[a:b], t[a:b])
                return
            h = RayHits(np.empty(n, dtype=bool), np.empty(n, dtype=np.int32), np.empty((n, 3)), np.empty(n))
            kernels.ray_post(r["primID"], r["u"], r["v"], r["tfar"], ok, self.scale, h.hit, h.triangle, h.bary, h.t)
            consume(a, b, h)

        run_queue(work, guided_chunks(k, self.threads, C.RAY_CHUNK, C.RAY_CHUNK_MIN), self.threads)
        return None if consume is not None else RayHits(hit, tri, bary, t)

    def open_fractions(self, k: int, rays_per_item: int, fill, bent: np.ndarray | None = None) -> np.ndarray:
        """(k,) float64: for each of k items, the fraction of its ``rays_per_item`` rays that meet
        no triangle (Embree occlusion queries, which stop at the first triangle met); bent, if
        given ((k, 3) float64), receives the sum of each item's free rays' unit directions (of all
        its rays when none is free).

        fill(a, b, o32, d32, tfar) writes the Embree-space float32 rays of items [a, b) (rows
        (i - a) * rays_per_item + j; origins re-centred on ``origin`` and times ``scale``, unit
        directions, tfar times ``scale``), e.g. compute.surface_kernels.ao_rays; items are cast in
        chunks of whole items on the scene's threads."""
        from .surface_kernels import open_fraction

        n, out = max(1, int(rays_per_item)), np.empty(int(k))
        sums = bent if bent is not None else np.zeros((1, 3))

        def answer(a, b, o32, d32, tfar):
            occluded = self._scene.run(o32, d32, dists=tfar, query="OCCLUDED")
            open_fraction(occluded, d32, a, b, n, out, sums, bent is not None)

        self._item_rays(int(k), n, fill, answer)
        return out

    def reach_fractions(self, k: int, rays_per_item: int, fill) -> np.ndarray:
        """(k,) float64: for each of k items, the mean over its ``rays_per_item`` rays of the
        distance to the first triangle met over the ray's reach (1 for a ray meeting none);
        ``fill`` as for open_fractions."""
        from .surface_kernels import reach_fraction

        n, out = max(1, int(rays_per_item)), np.empty(int(k))

        def answer(a, b, o32, d32, tfar):
            r = self._scene.run(o32, d32, dists=tfar.copy(), query="INTERSECT", output=1)
            reach_fraction(r["primID"], r["tfar"], tfar, a, b, n, out)

        self._item_rays(int(k), n, fill, answer)
        return out

    def _item_rays(self, k: int, n: int, fill, answer) -> None:
        """Rays of k items, n each, in chunks of whole items on the scene's threads: fill(a, b, o32,
        d32, tfar) writes items [a, b)'s, answer(a, b, o32, d32, tfar) queries and reduces them."""
        if self._scene is None:
            raise BakeError("per-item ray queries need a HiPolyScene built with persistent_rays=True")

        def work(a: int, b: int) -> None:
            rays = (b - a) * n
            o32, d32 = np.empty((rays, 3), np.float32), np.empty((rays, 3), np.float32)
            tfar = np.empty(rays, np.float32)
            fill(a, b, o32, d32, tfar)
            answer(a, b, o32, d32, tfar)

        per_chunk = max(1, C.RAY_CHUNK // n)
        run_queue(work, guided_chunks(k, self.threads, per_chunk, max(1, C.RAY_CHUNK_MIN // n)), self.threads)

    # ---------------------------------------------------- closest points
    def closest(self, points) -> ClosestHits:
        """Closest point of the hi-poly surface to each of ``points`` (k,3), object space.

        Non-finite points give ``valid = False`` (no NaN anywhere in the result).
        On the scene's ray BVH when it has one (threads share the points); otherwise batches
        of at least ``CLOSEST_PARALLEL_MIN_POINTS`` are split across the worker processes
        (pyembree2 holds the GIL) and each call costs one BVH build per process, so pass all
        points of a bake in one call.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        k = p.shape[0]
        valid = np.isfinite(p).all(axis=1)

        def to_scene(out: np.ndarray) -> None:
            np.subtract(p, self.origin, out=out)
            out *= self.scale
            if not valid.all():
                out[~valid] = 0.0

        res = None
        if self._handle is not None:
            pc = np.empty((k, 3))
            to_scene(pc)
            res = self._closest_on_bvh(pc)
        elif self._pooled(k):
            res = self._closest_parallel(k, to_scene, full=True)
        if res is None:
            pc = np.empty((k, 3))
            to_scene(pc)
            if k and k <= C.CLOSEST_NEAR_MAX_POINTS and self.n_triangles >= C.CLOSEST_NEAR_MIN_TRIANGLES:
                res = _closest_near(self._pos, self._faces, pc, self.threads, self._near_boxes)
            else:
                res = closest_local(self._p2_mesh, self._pos, self._faces, pc) if k else (
                    np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        tri, bary, point, dist = res
        point = point / self.scale + self.origin
        dist = dist / self.scale
        valid = valid & (tri >= 0)
        tri = np.where(valid, tri, -1).astype(np.int32)
        bary[~valid] = 0.0
        point[~valid] = 0.0
        dist = np.where(valid, dist, np.inf)
        return ClosestHits(valid, tri, bary, point, dist)

    def _closest_on_bvh(self, pc: np.ndarray):
        """closest_local's answer (triangle, bary, point, distance; scene frame) from the scene's
        own BVH (point_query.closest_triangles), refined by the same float64 closest point."""
        from .point_query import closest_triangles

        tri = closest_triangles(EmbreeC.lib(), self._handle, self._pos, self._faces, pc, self.threads).astype(np.int64)
        k = pc.shape[0]
        bad = tri < 0
        tri[bad] = 0
        point, bary, dist = np.empty((k, 3)), np.empty((k, 3)), np.empty(k)
        kernels.closest_on_mesh(pc, self._pos, self._faces, tri, C.CLOSEST_DEGENERATE_REL, point, bary, dist)
        tri[bad] = -1
        return tri.astype(np.int32), bary, point, dist

    def closest_samples(self, corner_table, tri, bary) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest hi-poly point of each lo-poly surface sample: the bake's closest mode.

        corner_table (m, 3, 6), tri (k,) and bary (k,3) as for ``cast_cage``; each sample's point
        p and unit normal n are interpolated the same way. Returns (triangle (k,) int32, -1 where
        p is not finite; bary (k,3) of the closest point q; height (k,) = (q - p) . n, 0 where no
        q). Large batches make no (k,3) arrays of points: the samples' points are written
        straight into the worker processes' shared input, triangle and barycentrics come back
        as views of their shared output (no points or distances), and the heights are computed
        from them.
        """
        k = int(tri.shape[0])
        parts = even_bounds(k, self.threads)
        res = None
        if self._pooled(k):
            valid = np.empty(k, dtype=bool)
            res = self._closest_parallel(k, lambda out: run_ranges(lambda a, b: kernels.lo_points_scene(
                corner_table, tri, bary, a, b, self.origin, self.scale, out, valid), parts), full=False)
        if res is None:
            p, n_unit = np.empty((k, 3)), np.empty((k, 3))
            run_ranges(lambda a, b: kernels.lo_points(corner_table, tri, bary, a, b, p, n_unit,
                                                      C.BAKE_MIN_VECTOR_LENGTH), parts)
            close = self.closest(p)
            height = np.where(close.valid, np.einsum("ij,ij->i", close.point - p, n_unit), 0.0)
            return close.triangle, close.bary, height
        hi_tri, hi_bary = res
        if not valid.all():
            hi_tri[~valid] = -1
            hi_bary[~valid] = 0.0
        height = np.empty(k)
        run_ranges(lambda a, b: kernels.sample_heights(corner_table, tri, bary, a, b, self._pos, self._faces, hi_tri,
                                                       hi_bary, self.origin, self.scale, C.BAKE_MIN_VECTOR_LENGTH,
                                                       height), parts)
        return hi_tri, hi_bary, height

    def _pooled(self, k: int) -> bool:
        """Whether k closest points go to the worker processes: never for a scene with its ray
        BVH (point_query answers on it), else large batches (while they work) that are also large
        against the mesh. Every worker builds its own BVH of the whole mesh
        per call (the builds of both compete for the same cores), so a batch of few points per
        triangle (the Hausdorff samples of a big scan) answers sooner in this process, one build."""
        return (self._handle is None and k >= C.CLOSEST_PARALLEL_MIN_POINTS
                and k >= CLOSEST_PARALLEL_MIN_SHARE * self.n_triangles and self.processes > 1 and not self._pool_failed)

    def _closest_parallel(self, k: int, write_points, full: bool):
        try:
            if self._pool is None:
                self._pool = _ClosestPool(self._pos, self._faces, self.processes)
                self._finalizer = weakref.finalize(self, _ClosestPool.close, self._pool)
            return self._pool.run(k, write_points, full)
        except OSError as exc:
            # e.g. no process can be started, or a worker died: answer in-process.
            import warnings

            warnings.warn(f"closest-point worker processes unavailable ({exc!r}); running in-process", RuntimeWarning)
            self._pool_failed = True
            self.close()
            return None

    # ---------------------------------------------------------- lifetime
    def close(self) -> None:
        """Stop the closest-point worker processes (the scene stays usable)."""
        if self._finalizer is not None:
            self._finalizer()
            self._finalizer = None
        self._pool = None

    def __enter__(self) -> "HiPolyScene":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
