"""Write the lo-poly asset as one binary glTF 2.0 file (``<asset>.glb``), and read one back.

Layout of ``<asset>.glb`` (one JSON chunk, one BIN chunk holding every buffer view)::

    scene 0
        node 0 "<asset>"          the asset's root, no transform (free for whoever places it);
                                  extras.source_name: the input file's own name
            node 1 "Mesh"         translation: the re-centring offset (meters), mesh 0
    mesh 0: one triangle primitive, material 0
        POSITION (min/max), NORMAL, TANGENT, TEXCOORD_0: FLOAT; indices UNSIGNED_SHORT when the
        largest index stays below 65535 (the primitive-restart value), else UNSIGNED_INT
    material 0: pbrMetallicRoughness (baseColorFactor = diffuse, metallicFactor 0,
        roughnessFactor as the USD's), normalTexture -> the tangent-space normal map's PNG bytes,
        KHR_materials_specular only when the specular colour is not glTF's dielectric 0.04

Conventions (against the USD beside it, pipeline/export/usd.py):

- Units and axes: glTF is meters, Y up. The build's points are Y up already; positions and the
  node translation are multiplied by ``meters_per_unit`` (the USD's metersPerUnit), so the
  asset-space position of a USD point p is ``(p + translate) * meters_per_unit`` here.
- UVs: glTF's origin is the image's top-left, the pipeline's the bottom-left (surface/uv.py), so
  ``v_gltf = 1 - v_usd``; the images are the same files, row 0 at the top in both.
- Normal map: the baker writes MikkTSpace tangent space, OpenGL convention (+Y = +v_usd, the
  image's up), which is what glTF's normalTexture means: the PNG is embedded byte for byte.
- TANGENT: the pipeline's MikkTSpace tangents, computed on the USD's (v-up) uvs: xyz unit, w the
  bitangent sign with bitangent = cross(normal, tangent.xyz) * w, as glTF defines it. The v flip
  of the texture coordinates does not change them: glTF's "+Y up" is the image's up, +v_usd.
- Vertices: glTF has per-vertex attributes only; the triangle corners are welded into unique
  (position, normal, tangent, uv) vertices on their float32 values (mesh/weld.py), so vertices
  split exactly where the USD's faceVarying data differs.

Textures the build does not bake are not written: ``TEXTURE_SLOTS`` maps each MaterialSpec
texture field to its glTF slot; occlusion and base colour are supported by the writer
(``gltf_document``) and wired there once a stage bakes them.
"""
from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import ExportError
from ..mesh.weld import weld_corners
from ..schema import MATERIAL
from .fileutil import write_bytes_atomically
from .usd import MaterialSpec, recentre, roughness_from_shininess

STAGE = "gltf"

GLB_MAGIC = 0x46546C67  # b"glTF"
GLB_VERSION = 2
CHUNK_JSON = 0x4E4F534A  # b"JSON"
CHUNK_BIN = 0x004E4942  # b"BIN\0"

FLOAT, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TRIANGLES = 4
LINEAR, LINEAR_MIPMAP_LINEAR, CLAMP_TO_EDGE = 9729, 9987, 33071  # sampler: as the USD's clamp wrap
COMPONENT_DTYPES = {FLOAT: np.float32, UNSIGNED_SHORT: np.uint16, UNSIGNED_INT: np.uint32, 5121: np.uint8}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
SHORT_INDEX_LIMIT = 65535  # an index of 65535 is the primitive-restart value: UNSIGNED_SHORT only below it

DIELECTRIC_F0 = 0.04  # glTF's metallic-roughness F0 for dielectrics (ior 1.5)

# MaterialSpec texture field -> glTF material slot: "normalTexture", "occlusionTexture" (linear,
# R channel) and "baseColorTexture" (sRGB). Bent normals and thickness have no glTF slot.
TEXTURE_SLOTS: tuple[tuple[str, str], ...] = (("normal_map", "normalTexture"), ("occlusion_map", "occlusionTexture"),
                                              ("base_color_map", "baseColorTexture"))

IMAGE_MIME = ((b"\x89PNG\r\n\x1a\n", "image/png"), (b"\xff\xd8\xff", "image/jpeg"))


@dataclass(frozen=True)
class GltfMaterial:
    """A glTF metallic-roughness material: factors and embedded image bytes (PNG or JPEG) per slot
    (defaults: the schema's material keys, as usd.MaterialSpec)."""

    base_color: tuple[float, float, float] = MATERIAL["diffuse"].default  # linear RGB
    roughness: float = roughness_from_shininess(MATERIAL["shininess"].default)
    specular: tuple[float, float, float] | None = None  # F0 colour; None: glTF's dielectric 0.04
    textures: dict[str, bytes] = field(default_factory=dict)  # slot -> image bytes (TEXTURE_SLOTS)
    extras: dict = field(default_factory=dict)


def _fail(asset: str, cause: str) -> ExportError:
    return ExportError(cause, asset=asset, stage=STAGE)


def image_mime(data: bytes) -> str | None:
    """"image/png" / "image/jpeg" from the file's magic bytes; None for anything else."""
    for magic, mime in IMAGE_MIME:
        if data[:len(magic)] == magic:
            return mime
    return None


# --------------------------------------------------------------------------- vertices


def vertex_arrays(points: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray, corner_uvs: np.ndarray,
                  corner_tangents: np.ndarray, meters_per_unit: float = 1.0) -> tuple[dict, np.ndarray]:
    """The glTF vertex attributes and index buffer of a triangle mesh with per-corner data.

    points (n, 3) object units (re-centred), faces (m, 3), corner_normals (m, 3, 3), corner_uvs
    (m, 3, 2) origin lower-left, corner_tangents (m, 3, 4). Returns ({"POSITION" (v, 3) meters,
    "NORMAL" (v, 3), "TANGENT" (v, 4), "TEXCOORD_0" (v, 2) origin top-left}, all float32;
    (m, 3) uint32 indices): corners are welded where all four float32 values are bit-identical,
    so ``attribute[indices]`` gives back every corner's value; vertices are numbered in first use.
    """
    corners = (np.asarray(points, np.float64) * float(meters_per_unit))[np.asarray(faces)]
    uv = np.asarray(corner_uvs, np.float64).copy()
    uv[..., 1] = 1.0 - uv[..., 1]
    arrays = [a.astype(np.float32) for a in (corners, np.asarray(corner_normals), np.asarray(corner_tangents), uv)]
    vertices, indices = weld_corners(*arrays)
    order, indices = first_use_order(indices)
    return dict(zip(("POSITION", "NORMAL", "TANGENT", "TEXCOORD_0"), (v[order] for v in vertices))), indices


def first_use_order(indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(order, new indices): vertices renumbered in the order the index buffer first uses them
    (``new_vertices = vertices[order]``), so vertex fetches follow the triangle order."""
    flat = np.asarray(indices).reshape(-1)
    used, first = np.unique(flat, return_index=True)
    order = used[np.argsort(first, kind="stable")]
    remap = np.empty(int(flat.max()) + 1 if flat.size else 0, dtype=np.uint32)
    remap[order] = np.arange(order.size, dtype=np.uint32)
    return order, remap[np.asarray(indices)]


# --------------------------------------------------------------------------- document


class _Bin:
    """The BIN chunk under construction: buffer views 4-byte aligned, one per accessor or image."""

    def __init__(self):
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = -self.size % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        v = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            v["target"] = target
        self.views.append(v)
        self.parts.append(data)
        self.size += len(data)
        return len(self.views) - 1

    def payload(self) -> bytes:
        data = b"".join(self.parts)
        return data + b"\0" * (-len(data) % 4)


def _accessor(bin_: _Bin, accessors: list, array: np.ndarray, kind: str, target: int, bounds: bool = False) -> int:
    array = np.ascontiguousarray(array)
    component = {np.dtype(np.float32): FLOAT, np.dtype(np.uint16): UNSIGNED_SHORT,
                 np.dtype(np.uint32): UNSIGNED_INT}[array.dtype]
    acc = {"bufferView": bin_.view(array.tobytes(), target), "componentType": component,
           "count": int(array.shape[0]), "type": kind}
    if bounds:
        flat = array.reshape(array.shape[0], -1)
        acc["min"] = [float(x) for x in flat.min(axis=0)]
        acc["max"] = [float(x) for x in flat.max(axis=0)]
    accessors.append(acc)
    return len(accessors) - 1


def gltf_document(name: str, attributes: dict, indices: np.ndarray, material: GltfMaterial,
                  translation=(0.0, 0.0, 0.0), node_extras: dict | None = None) -> tuple[dict, bytes]:
    """(glTF JSON, BIN chunk bytes) of one mesh: the layout of the module docstring.

    attributes: vertex_arrays()'s float32 arrays; indices (m, 3) into them; translation of the
    "Mesh" node in meters (omitted when zero). material.textures keys must be slots of
    "normalTexture", "occlusionTexture", "baseColorTexture". Raises ValueError for an image that
    is neither PNG nor JPEG, or an unknown slot.
    """
    bin_ = _Bin()
    accessors: list = []
    attr_ids = {key: _accessor(bin_, accessors, attributes[key], kind, ARRAY_BUFFER, bounds=key == "POSITION")
                for key, kind in (("POSITION", "VEC3"), ("NORMAL", "VEC3"), ("TANGENT", "VEC4"), ("TEXCOORD_0", "VEC2"))}
    n_vertices = int(attributes["POSITION"].shape[0])
    index_type = np.uint16 if n_vertices <= SHORT_INDEX_LIMIT else np.uint32
    index_id = _accessor(bin_, accessors, np.asarray(indices).reshape(-1).astype(index_type), "SCALAR",
                         ELEMENT_ARRAY_BUFFER)

    pbr = {"baseColorFactor": [*(float(c) for c in material.base_color), 1.0], "metallicFactor": 0.0,
           "roughnessFactor": float(material.roughness)}
    mat: dict = {"name": "Material", "pbrMetallicRoughness": pbr}
    images, textures = [], []
    for slot, data in material.textures.items():
        mime = image_mime(data)
        if mime is None:
            raise ValueError(f"{slot}: the image is neither PNG nor JPEG")
        images.append({"name": f"{name}_{slot}", "bufferView": bin_.view(data), "mimeType": mime})
        textures.append({"sampler": 0, "source": len(images) - 1})
        ref = {"index": len(textures) - 1}
        if slot == "baseColorTexture":
            pbr[slot] = ref
        elif slot in ("normalTexture", "occlusionTexture"):
            mat[slot] = ref
        else:
            raise ValueError(f"unknown texture slot {slot!r}")
    extensions_used = []
    if material.specular is not None and any(abs(c - DIELECTRIC_F0) > 1e-9 for c in material.specular):
        mat["extensions"] = {"KHR_materials_specular": {
            "specularFactor": 1.0, "specularColorFactor": [float(c) / DIELECTRIC_F0 for c in material.specular]}}
        extensions_used.append("KHR_materials_specular")
    if material.extras:
        mat["extras"] = dict(material.extras)

    mesh_node: dict = {"name": "Mesh", "mesh": 0}
    if any(float(t) != 0.0 for t in translation):
        mesh_node["translation"] = [float(t) for t in translation]
    root: dict = {"name": name, "children": [1]}
    if node_extras:
        root["extras"] = dict(node_extras)
    doc: dict = {
        "asset": {"version": "2.0", "generator": f"lopoly {__version__}"},
        "scene": 0,
        "scenes": [{"name": name, "nodes": [0]}],
        "nodes": [root, mesh_node],
        "meshes": [{"name": name, "primitives": [{"attributes": attr_ids, "indices": index_id, "material": 0,
                                                  "mode": TRIANGLES}]}],
        "materials": [mat],
        "accessors": accessors,
    }
    if images:
        doc["images"], doc["textures"] = images, textures
        doc["samplers"] = [{"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR, "wrapS": CLAMP_TO_EDGE,
                            "wrapT": CLAMP_TO_EDGE}]
    if extensions_used:
        doc["extensionsUsed"] = extensions_used
    payload = bin_.payload()
    doc["bufferViews"] = bin_.views
    doc["buffers"] = [{"byteLength": len(payload)}]
    return doc, payload


def glb_bytes(doc: dict, payload: bytes) -> bytes:
    """The GLB container: 12-byte header, JSON chunk (space-padded), BIN chunk (zero-padded)."""
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    payload += b"\0" * (-len(payload) % 4)
    chunks = struct.pack("<II", len(text), CHUNK_JSON) + text
    if payload:
        chunks += struct.pack("<II", len(payload), CHUNK_BIN) + payload
    return struct.pack("<III", GLB_MAGIC, GLB_VERSION, 12 + len(chunks)) + chunks


def gltf_material(material: MaterialSpec, folder: Path) -> GltfMaterial:
    """The glTF material of a MaterialSpec: its factors, and the image files of TEXTURE_SLOTS
    (relative to ``folder``) read as bytes. Phong's reflectivity and shininess stay in extras."""
    textures = {}
    for spec_field, slot in TEXTURE_SLOTS:
        file = getattr(material, spec_field)
        if file is not None:
            textures[slot] = (Path(folder) / file).read_bytes()
    # glTF multiplies a base-colour texture by the factor; the USD's texture replaces diffuseColor
    base = (1.0, 1.0, 1.0) if "baseColorTexture" in textures else tuple(material.diffuse)
    return GltfMaterial(base_color=base, roughness=roughness_from_shininess(material.shininess),
                        specular=tuple(material.specular), textures=textures,
                        extras={"lopoly:shininess": float(material.shininess),
                                "lopoly:reflectivity": float(material.reflectivity)})


def write_asset_glb(path: Path, asset_name: str, positions: np.ndarray, faces: np.ndarray,
                    corner_normals: np.ndarray, corner_uvs: np.ndarray, corner_tangents: np.ndarray,
                    material: MaterialSpec, meters_per_unit: float = 1.0, source_name: str | None = None) -> dict:
    """Write ``path`` (OUT/.../<asset>.glb) atomically; return {"vertices", "triangles", "bytes"}.

    positions (n, 3) object units, Y up (the lo-poly's, not re-centred: re-centred here as the
    USD is); per-corner arrays as usd.UsdMeshData documents them; texture names in ``material``
    relative to ``path``'s folder, the files already written. Raises ExportError (stage "gltf")
    for a bad unit scale, non-finite data, a tangent sign other than ±1, a missing or non-PNG/JPEG
    texture, or a failed write.
    """
    path = Path(path)
    if not (isinstance(meters_per_unit, (int, float)) and math.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise _fail(asset_name, f"meters_per_unit must be a positive number, got {meters_per_unit!r}")
    for label, a in (("positions", positions), ("corner_normals", corner_normals), ("corner_uvs", corner_uvs),
                     ("corner_tangents", corner_tangents)):
        if not np.isfinite(np.asarray(a, np.float64)).all():
            raise _fail(asset_name, f"{label} has non-finite values")
    if not np.isin(np.asarray(corner_tangents)[..., 3], (-1.0, 1.0)).all():
        raise _fail(asset_name, "corner_tangents w must be exactly +1 or -1 (bitangent sign)")
    centre, points = recentre(np.asarray(positions, np.float64))
    attributes, indices = vertex_arrays(points, faces, corner_normals, corner_uvs, corner_tangents, meters_per_unit)
    try:
        gm = gltf_material(material, path.parent)
        doc, payload = gltf_document(asset_name, attributes, indices, gm, translation=centre * meters_per_unit,
                                     node_extras={"source_name": source_name or asset_name})
        data = glb_bytes(doc, payload)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomically(path, data)
    except (OSError, ValueError) as exc:
        raise _fail(asset_name, f"writing {path.name} failed: {exc}") from exc
    return {"vertices": int(attributes["POSITION"].shape[0]), "triangles": int(indices.shape[0]),
            "bytes": len(data)}


# --------------------------------------------------------------------------- read


def parse_glb(data: bytes) -> tuple[dict, bytes]:
    """(JSON document, BIN chunk) of GLB bytes; ValueError when the container is malformed."""
    if len(data) < 20:
        raise ValueError(f"{len(data)} bytes: too short for a GLB")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC or version != GLB_VERSION:
        raise ValueError(f"not a glTF 2 binary (magic {magic:#x}, version {version})")
    if length != len(data):
        raise ValueError(f"header length {length} != file size {len(data)}")
    doc, payload, offset = None, b"", 12
    while offset < length:
        if offset + 8 > length:
            raise ValueError("truncated chunk header")
        size, kind = struct.unpack_from("<II", data, offset)
        body = data[offset + 8: offset + 8 + size]
        if len(body) != size:
            raise ValueError("truncated chunk")
        if kind == CHUNK_JSON and doc is None:
            doc = json.loads(body.decode("utf-8"))
        elif kind == CHUNK_BIN:
            payload = body
        offset += 8 + size
    if doc is None:
        raise ValueError("no JSON chunk")
    return doc, payload


def view_bytes(doc: dict, payload: bytes, view: int) -> bytes:
    """The bytes of buffer view ``view`` (the GLB's own buffer 0 only)."""
    v = doc["bufferViews"][view]
    if v.get("buffer", 0) != 0 or "uri" in doc["buffers"][0]:
        raise ValueError("only the GLB's embedded buffer is read")
    start = v.get("byteOffset", 0)
    end = start + v["byteLength"]
    if end > len(payload):
        raise ValueError(f"buffer view {view} ends past the BIN chunk")
    return payload[start:end]


def accessor_array(doc: dict, payload: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` as a (count, components) numpy array (tightly packed views only)."""
    acc = doc["accessors"][index]
    dtype = np.dtype(COMPONENT_DTYPES[acc["componentType"]])
    k = TYPE_SIZES[acc["type"]]
    view = doc["bufferViews"][acc["bufferView"]]
    if view.get("byteStride", dtype.itemsize * k) != dtype.itemsize * k:
        raise ValueError(f"accessor {index}: interleaved views are not read")
    data = view_bytes(doc, payload, acc["bufferView"])
    start = acc.get("byteOffset", 0)
    return np.frombuffer(data, dtype=dtype, count=acc["count"] * k, offset=start).reshape(acc["count"], k)


def read_asset_glb(path) -> dict:
    """Read a .glb written by write_asset_glb (any single-mesh GLB whose data is embedded).

    Returns name (node 0's), source_name, translation (3,) meters, positions (v, 3) meters local
    to the mesh node, normals (v, 3), tangents (v, 4), uvs (v, 2) glTF's top-left origin,
    indices (m, 3) int64, position_min / position_max (the accessor's declared bounds), material
    (the JSON), textures {slot: image bytes}, extensions_used, doc (the whole JSON). Raises
    ValueError / KeyError / OSError on a file it cannot read.
    """
    doc, payload = parse_glb(Path(path).read_bytes())
    nodes = doc["nodes"]
    mesh_node = next(n for n in nodes if "mesh" in n)
    prim = doc["meshes"][mesh_node["mesh"]]["primitives"][0]
    attrs = prim["attributes"]

    def attr(key):
        return accessor_array(doc, payload, attrs[key]) if key in attrs else None

    pos_acc = doc["accessors"][attrs["POSITION"]]
    material = doc["materials"][prim["material"]] if "material" in prim else {}
    textures = {}
    for slot, ref in (("normalTexture", material.get("normalTexture")),
                      ("occlusionTexture", material.get("occlusionTexture")),
                      ("baseColorTexture", material.get("pbrMetallicRoughness", {}).get("baseColorTexture"))):
        if ref is not None:
            image = doc["images"][doc["textures"][ref["index"]]["source"]]
            textures[slot] = view_bytes(doc, payload, image["bufferView"])
    return {
        "name": nodes[0].get("name"),
        "source_name": nodes[0].get("extras", {}).get("source_name"),
        "translation": np.asarray(mesh_node.get("translation", (0.0, 0.0, 0.0)), np.float64),
        "positions": attr("POSITION"),
        "normals": attr("NORMAL"),
        "tangents": attr("TANGENT"),
        "uvs": attr("TEXCOORD_0"),
        "indices": accessor_array(doc, payload, prim["indices"]).reshape(-1, 3).astype(np.int64),
        "position_min": np.asarray(pos_acc.get("min"), np.float64),
        "position_max": np.asarray(pos_acc.get("max"), np.float64),
        "material": material,
        "textures": textures,
        "extensions_used": list(doc.get("extensionsUsed", [])),
        "doc": doc,
    }
