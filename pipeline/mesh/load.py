"""Reading an input file: any supported format to float64 positions and int64 triangles, Y up,
refused up front when it is too large to load; then cleaned (pipeline.mesh.hygiene)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .. import constants as C
from ..errors import InputError
from ..schema import ASSET
from . import Mesh
from .appearance import Appearance, appearance_of_parts, gltf_material_wraps, rgba_float
from .hygiene import HygieneReport, clean_mesh


def read_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read positions (n,3) and triangle faces (m,3) from any supported format.

    Polygons are fan-triangulated by the reader; multi-mesh files (glTF scenes)
    are flattened with their node transforms applied.
    """
    return read_mesh_appearance(path, appearance=False)[:2]


def _check_readable(path: Path) -> None:
    """InputError for a path no reader should open (missing, not a file, unsupported, empty, truncated STL)."""
    if path.name.endswith(".*"):
        raise InputError(f"no input file {path.name[:-2]}.{{{','.join(s[1:] for s in C.SUPPORTED_SUFFIXES)}}} in {path.parent}")
    if path.exists() and not path.is_file():
        kind = "a folder" if path.is_dir() else "a pipe, socket or device"
        raise InputError(f"not a regular file: {path} is {kind}")
    if not path.is_file():
        raise InputError(f"file not found: {path}")
    if path.suffix.lower() not in C.SUPPORTED_SUFFIXES:
        raise InputError(f"unsupported format '{path.suffix}' (expected one of {', '.join(C.SUPPORTED_SUFFIXES)})")
    size = path.stat().st_size
    if size == 0:
        raise InputError(f"file is empty: {path.name}")
    declared = peek_triangle_count(path) if path.suffix.lower() == ".stl" else None
    if declared is not None and size < 84 + 50 * declared:
        # trimesh would retry it as ASCII STL and fail with an unrelated error (a missing text-encoding module)
        raise InputError(f"{path.name} is truncated: its binary STL header declares {declared} triangles "
                         f"({84 + 50 * declared} bytes), the file has {size}")


def read_mesh_appearance(path: Path, appearance: bool = True,
                         normals: bool = False) -> tuple[np.ndarray, np.ndarray, Appearance | None]:
    """read_mesh_file's (positions, faces) and, when ``appearance``, the file's vertex colours,
    UVs and base-colour textures (mesh.appearance.Appearance, corners = these faces; None when it
    has none). Positions and faces are trimesh's scene parts concatenated in the order
    ``trimesh.load(force="mesh")`` concatenates them, each part keeping its own material's
    texture; without appearance an OBJ's vertices are its own (readers.read_obj_geometry: not
    split at UV or normal seams), the same faces over them, so that hygiene.clean_mesh makes the
    same mesh of either read (the weld joins the split copies). normals (with appearance): also
    the file's vertex normals (Appearance.normals), when every part of it has them."""
    path = Path(path)
    _check_readable(path)
    from .readers import read_fast_colored

    if appearance and not normals and path.suffix.lower() == ".obj":
        from .readers import read_obj_with_material

        # UVs and materials (a superset of what read_fast_colored takes of an OBJ); None: trimesh
        obj = read_obj_with_material(path)
        if obj is not None:
            read, mtllib = obj
            return read.vertices, read.faces, _obj_appearance(path, read, mtllib)
        fast = None
    else:  # binary PLY / STL, plain OFF / OBJ; None: trimesh
        fast = read_fast_colored(path, normals=appearance and normals, geometry_only=not appearance)
    if fast is not None:
        v, f, colors, *file_normals = fast
        look = None
        if appearance and colors is not None:
            look = Appearance(np.ascontiguousarray(f, dtype=np.int64), rgba_float(colors, srgb=True))
        if file_normals and file_normals[0] is not None:
            look = (look or Appearance(np.ascontiguousarray(f, dtype=np.int64))).with_normals(_unit(file_normals[0]))
        return v, f, look
    import trimesh  # pure-Python readers: a corrupt file raises instead of crashing the process

    look, parts = None, []
    try:
        if appearance:
            scene = trimesh.load_scene(str(path), process=False)
            parts = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh)]
            part_normals = _scene_normals(scene) if normals else []
        else:
            loaded = trimesh.load(str(path), force="mesh", process=False, skip_materials=True)
    except Exception as exc:  # every reader has its own exception types
        raise InputError(f"cannot read {path.name}: {type(exc).__name__}: {exc}".rstrip(": ")) from None
    if appearance:  # concatenated as trimesh.util.concatenate does, without packing the textures into one
        vertices, faces = _concatenated(parts)
    else:
        vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
        faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if faces.ndim != 2 or (faces.size and faces.shape[1] != 3):
        raise InputError(f"{path.name}: expected triangles, got faces of shape {faces.shape}")
    vertices, faces = vertices.reshape(-1, 3), faces.reshape(-1, 3)
    if appearance and parts:
        gltf = path.suffix.lower() in (".gltf", ".glb")
        look = appearance_of_parts(parts, faces, linear_colors=gltf, wraps=gltf_material_wraps(path) if gltf else None)
        if normals and part_normals and all(n is not None and len(n) == len(p.vertices) for n, p in zip(part_normals, parts)):
            look = (look or Appearance(np.ascontiguousarray(faces, dtype=np.int64))).with_normals(
                _unit(np.concatenate(part_normals)))
    return vertices, faces, look


def _obj_appearance(path: Path, read, mtllib: str | None) -> Appearance | None:
    """The Appearance trimesh's load_scene gives an OBJ that readers.read_obj_with_material read
    (``read``: its parts in trimesh's order): the material library parsed by trimesh's parse_mtl
    through the resolver trimesh would use (one that cannot be read gives no materials, as in
    trimesh), each part's TextureVisuals made as trimesh's load_obj makes them, then
    appearance_of_parts as for trimesh's own parts."""
    if mtllib is None and all(p.uv is None for p in read.parts):  # trimesh would give no part a visual
        return None
    import trimesh
    from trimesh.exchange.obj import parse_mtl
    from trimesh.resolvers import FilePathResolver
    from trimesh.visual import TextureVisuals
    from trimesh.visual.material import SimpleMaterial

    materials = {}
    if mtllib is not None:
        resolver = FilePathResolver(os.path.abspath(os.path.expanduser(str(path))))
        try:
            materials = {k: SimpleMaterial(**v) for k, v in parse_mtl(resolver[mtllib], resolver=resolver).items()}
        except Exception:  # trimesh logs it and reads the mesh without materials
            materials = {}
    parts, v0, f0 = [], 0, 0
    for p in read.parts:
        vertices = read.vertices[v0:p.vertex_end]
        visual = None
        if p.material in materials:
            visual = TextureVisuals(uv=p.uv, material=materials[p.material])
        elif p.uv is not None and len(p.uv) == len(vertices):
            visual = TextureVisuals(uv=p.uv)
        parts.append(trimesh.Trimesh(vertices=vertices, faces=read.faces[f0:p.face_end] - v0, visual=visual,
                                     process=False))
        v0, f0 = p.vertex_end, p.face_end
    return appearance_of_parts(parts, np.asarray(read.faces, np.int64), linear_colors=False)


def _scene_normals(scene) -> list:
    """Per geometry instance of a trimesh scene, in the order Scene.dump() gives its meshes: the
    normals the file gave its vertices, in the instance's frame (transformed by the inverse
    transpose of the node's linear part), or None where the file gave none.

    trimesh keeps a file's normals in the geometry's cache and drops them from the copies that
    dump() moves into place; without them, ``vertex_normals`` would be trimesh's own average.
    """
    import trimesh

    out = []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geometry = scene.geometry[name]
        if not isinstance(geometry, trimesh.Trimesh):
            continue
        cache = getattr(geometry, "_cache", None)
        given = cache.cache.get("vertex_normals") if cache is not None and hasattr(cache, "cache") else None
        if given is None:
            out.append(None)
            continue
        linear = np.asarray(transform, dtype=np.float64)[:3, :3]
        out.append(np.asarray(given, dtype=np.float64) @ np.linalg.inv(linear))
    return out


def _unit(normals: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero: whoever uses them falls back)."""
    n = np.asarray(normals, dtype=np.float64)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def _concatenated(parts: list) -> tuple[np.ndarray, np.ndarray]:
    """The parts' vertices one after the other and their faces offset accordingly."""
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts])
    vertices = np.concatenate([np.asarray(p.vertices, dtype=np.float64).reshape(-1, 3) for p in parts])
    faces = np.concatenate([np.asarray(p.faces, dtype=np.int64).reshape(-1, 3) + o for p, o in zip(parts, offsets)])
    return vertices, faces


def to_y_up(positions: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotate so that the input's up axis becomes +Y (right-handed, no mirroring)."""
    if up_axis == "Y":
        return positions
    if up_axis == "Z":  # (x, y, z) -> (x, z, -y): a +90° rotation about X
        return np.stack([positions[:, 0], positions[:, 2], -positions[:, 1]], axis=1)
    raise InputError(f"unknown up axis '{up_axis}'")


def peek_triangle_count(path: Path) -> int | None:
    """Face count from the file header (PLY, OFF, binary STL) without reading the body; None if unknown.

    Lets an absurd input be refused before it is loaded into memory.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():  # a FIFO named like a mesh would block open() forever; read_mesh_file reports it
        return None
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    if suffix == ".ply" and head.startswith(b"ply"):
        for line in head.split(b"\n"):
            parts = line.split()
            if len(parts) == 3 and parts[0] == b"element" and parts[1] == b"face" and parts[2].isdigit():
                return int(parts[2])
            if line.strip() == b"end_header":
                break
    elif suffix == ".off":
        lines = [l for l in head.split(b"\n") if l.strip() and not l.lstrip().startswith(b"#")]
        first = lines[0].split() if lines else []
        counts = first[1:] if first and first[0].endswith(b"OFF") and len(first) > 1 else (lines[1].split() if len(lines) > 1 else [])
        if len(counts) >= 2 and counts[1].isdigit():
            return int(counts[1])
    elif suffix == ".stl" and len(head) >= 84 and not head[:5].lower() == b"solid":
        return int(np.frombuffer(head[80:84], dtype="<u4")[0])
    return None


def available_memory() -> int | None:
    """Bytes the kernel says can be allocated without swapping (MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def load_memory_estimate(n_triangles: int) -> int:
    """Peak resident bytes load_mesh is expected to need for an input of n_triangles
    (constants.LOAD_BYTES_PER_TRIANGLE, LOAD_BYTES_FIXED: an upper bound of the peak, see there)."""
    return C.LOAD_BYTES_FIXED + C.LOAD_BYTES_PER_TRIANGLE * int(n_triangles)


def check_memory(name: str, n_triangles: int, available: int | None = None) -> None:
    """Raise InputError (one line) when loading n_triangles is estimated not to fit in memory."""
    available = available_memory() if available is None else available
    need = load_memory_estimate(n_triangles)
    if available is not None and need > available:
        raise InputError(f"{name}: {n_triangles} triangles need an estimated {need / 2**30:.1f} GiB to load, "
                         f"{available / 2**30:.1f} GiB of memory is available")


def load_mesh(path: Path, up_axis: str = ASSET["up_axis"].default,
              max_triangles: int = ASSET["max_input_triangles"].default,
              appearance: bool = False, normals: bool = False) -> tuple[Mesh, HygieneReport]:
    """Read, convert to Y up, validate and clean one input file (refusing more than max_triangles,
    and inputs whose memory estimate exceeds the available memory: from the header's count
    before reading when the format has one, else after reading). appearance: keep the file's
    colours, UVs and textures (Mesh.appearance, carried through the cleaning; None when it has none);
    normals (with appearance): also the file's vertex normals, turned Y up with the positions."""
    path = Path(path)
    declared = peek_triangle_count(path)
    if declared is not None and declared > max_triangles:
        raise InputError(f"{path.name} declares {declared} faces, over the limit of {max_triangles} (max_input_triangles)")
    if declared is not None:
        check_memory(path.name, declared)
    positions, faces, look = read_mesh_appearance(path, appearance, normals)
    if declared is None and faces.shape[0] <= max_triangles:
        check_memory(path.name, faces.shape[0])
    if look is not None and look.normals is not None:
        look = look.with_normals(to_y_up(look.normals, up_axis))
    return clean_mesh(to_y_up(positions, up_axis), faces, max_triangles, look)
