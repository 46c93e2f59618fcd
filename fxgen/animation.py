"""Animated export of a face deformed by pattern layers: PLY frames, an animated GLB, a manifest.

:func:`write_animation` writes, into one folder:

* ``frame_0000.ply``, ``frame_0001.ply``, ... : the skin at each time (binary little-endian
  PLY, float64 vertices, the input skin's vertex order and faces, no parts);
* ``animation.glb``: one glTF 2.0 binary that Blender, three.js and glTF viewers open and play:
  the same animation as the PLY frames.  Structure: a root node ``face`` (scale 0.001: the data
  are millimetres, glTF's unit is the metre) whose children are the skin node and one node per
  face part (eyes, teeth, lashes, ...).  Each mesh has POSITION / NORMAL (the rest pose,
  float32) and uint32 indices.  Morph targets, as *sparse* accessors over the vertices they
  move: **one per blendshape** that moves at any of the times (its full-weight displacement and
  normal change, named after it, on the skin and on every part it moves) and, with pattern
  layers, **one per frame** on the skin holding that frame's wrinkles (the layers' displacement
  along the rest normals) and the rest of its normals' change there.  One animation, ``play``,
  with a LINEAR ``weights`` channel per mesh with targets: at key ``k`` (``times[k]``, shifted
  so the first key is at 0 when ``times[0] < 0``; glTF needs non-negative key times) the
  blendshapes' weights at that time and weight 1 on frame ``k``'s wrinkle target, 0 on the
  others; so at each key the skin is the PLY frame (to float32 precision), and between keys
  the movement blends linearly.  Target names are in ``mesh.extras.targetNames`` (Blender names
  its shape keys after them).  The scene's ``extras`` give ``time_start_s``, ``time_end_s``
  and, where the keys are evenly spaced at a whole number of frames a second, ``fps``;
* ``blender_open_animation.py``: ``blender --python blender_open_animation.py`` opens the GLB
  with the scene's frame rate and range set from those (Blender's importer leaves 24 fps and
  frames 1-250);
* ``manifest.json``: the times, each layer's paper ``t`` and envelope per frame, and the files.

The files are written into a staging folder and moved into place together at the end: a
frame that fails leaves nothing behind.
"""

from __future__ import annotations

import json
import logging
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.fileio import staged_dir
from fxgen.layers import Deformer
from fxgen.meshops import vertex_normals
from fxgen.spec.times import parse_times

__all__ = ["AnimationFiles", "read_accessor", "read_glb", "write_animation"]

log = logging.getLogger(__name__)

_GLB_MAGIC = 0x46546C67  # "glTF"
#: The Blender script written beside the GLB: imports it with the timeline set.
BLENDER_SCRIPT = "blender_open_animation.py"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963

#: Base colours (linear RGBA) of the materials in the GLB.
_MATERIAL_COLOURS = {
    "skin": (0.80, 0.60, 0.50, 1.0),
    "sclera": (0.95, 0.95, 0.93, 1.0),
    "iris": (0.30, 0.18, 0.08, 1.0),
    "pupil": (0.02, 0.02, 0.02, 1.0),
    "cornea": (1.0, 1.0, 1.0, 0.08),
}


# --------------------------------------------------------------------------------------------
# GLB
# --------------------------------------------------------------------------------------------


class _GltfBuilder:
    """Collects buffer views and accessors into one binary buffer."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.length = 0
        self.buffer_views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: np.ndarray, target: int | None = None) -> int:
        raw = np.ascontiguousarray(data).tobytes()
        pad = (-self.length) % 4
        if pad:
            self.chunks.append(b"\x00" * pad)
            self.length += pad
        bv = {"buffer": 0, "byteOffset": self.length, "byteLength": len(raw)}
        if target is not None:
            bv["target"] = target
        self.chunks.append(raw)
        self.length += len(raw)
        self.buffer_views.append(bv)
        return len(self.buffer_views) - 1

    def accessor(self, data: np.ndarray, kind: str, *, target=None, minmax=False) -> int:
        comp = _FLOAT if data.dtype == np.float32 else _UINT
        acc = {"bufferView": self.view(data, target), "componentType": comp,
               "count": int(len(data)), "type": kind}
        if minmax:
            flat = data.reshape(len(data), -1)
            acc["min"] = [float(v) for v in flat.min(axis=0)]
            acc["max"] = [float(v) for v in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def sparse_vec3(self, count: int, index_view: int, values: np.ndarray) -> int:
        """A VEC3 float accessor of ``count`` zeros with ``values`` at the shared indices."""
        values = np.ascontiguousarray(values, dtype=np.float32)
        lo = values.min(axis=0) if len(values) else np.zeros(3, np.float32)
        hi = values.max(axis=0) if len(values) else np.zeros(3, np.float32)
        if len(values) < count:  # the implicit zeros count too
            lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
        acc = {
            "componentType": _FLOAT, "count": int(count), "type": "VEC3",
            "min": [float(v) for v in lo], "max": [float(v) for v in hi],
            "sparse": {
                "count": int(len(values)),
                "indices": {"bufferView": index_view, "componentType": _UINT},
                "values": {"bufferView": self.view(values)},
            },
        }
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def static_mesh(self, name: str, mesh, material: int) -> dict:
        """A glTF mesh (positions, normals, indices) for a trimesh that does not animate."""
        v = np.asarray(mesh.vertices, dtype=np.float64)
        pos = self.accessor(v.astype(np.float32), "VEC3", target=_ARRAY_BUFFER, minmax=True)
        nrm = self.accessor(vertex_normals(v, mesh.faces).astype(np.float32), "VEC3",
                            target=_ARRAY_BUFFER)
        ind = self.accessor(np.asarray(mesh.faces, dtype=np.uint32).reshape(-1), "SCALAR",
                            target=_ELEMENT_ARRAY_BUFFER)
        return {"name": name, "primitives": [{
            "attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": ind, "mode": 4,
            "material": material}]}

    def binary(self) -> bytes:
        data = b"".join(self.chunks)
        return data + b"\x00" * ((-len(data)) % 4)


def _glb_bytes(doc: dict, binary: bytes) -> bytes:
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    binary += b"\x00" * ((-len(binary)) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return b"".join([
        struct.pack("<III", _GLB_MAGIC, 2, total),
        struct.pack("<II", len(js), _CHUNK_JSON), js,
        struct.pack("<II", len(binary), _CHUNK_BIN), binary,
    ])


def read_glb(path) -> tuple[dict, bytes]:
    """Parse a GLB file into its JSON document and binary chunk (checking the container).

    Raises
    ------
    InputError
        Bad magic, version, lengths or chunk types.
    """
    data = Path(path).read_bytes()
    if len(data) < 20:
        raise InputError(f"{path}: too short for a GLB ({len(data)} bytes)")
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2 or total != len(data):
        raise InputError(f"{path}: not a glTF 2 binary (magic {magic:#x}, version {version}, "
                         f"length {total} vs {len(data)} bytes)")
    jlen, jtype = struct.unpack_from("<II", data, 12)
    if jtype != _CHUNK_JSON or jlen % 4 or 20 + jlen > len(data):
        raise InputError(f"{path}: bad JSON chunk (type {jtype:#x}, length {jlen})")
    doc = json.loads(data[20:20 + jlen].decode("utf-8"))
    binary = b""
    off = 20 + jlen
    if off < len(data):
        blen, btype = struct.unpack_from("<II", data, off)
        if btype != _CHUNK_BIN or blen % 4 or off + 8 + blen != len(data):
            raise InputError(f"{path}: bad BIN chunk (type {btype:#x}, length {blen})")
        binary = data[off + 8: off + 8 + blen]
    return doc, binary


_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_DTYPES = {_FLOAT: np.float32, _UINT: np.uint32, 5123: np.uint16, 5121: np.uint8}


def read_accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """The data of accessor ``index`` (dense, sparse substitution applied), shape (count, ncomp)."""
    acc = doc["accessors"][index]
    nc = _NCOMP[acc["type"]]
    dtype = _DTYPES[acc["componentType"]]

    def view(bv_index, count, dt, ncomp):
        bv = doc["bufferViews"][bv_index]
        start = bv.get("byteOffset", 0) + 0
        arr = np.frombuffer(binary, dtype=dt, count=count * ncomp, offset=start)
        if arr.nbytes > bv["byteLength"]:
            raise InputError(f"accessor {index} reads past its buffer view")
        return arr.reshape(count, ncomp)

    if "bufferView" in acc:
        out = view(acc["bufferView"], acc["count"], dtype, nc).copy()
    else:
        out = np.zeros((acc["count"], nc), dtype=dtype)
    sp = acc.get("sparse")
    if sp:
        idx = view(sp["indices"]["bufferView"], sp["count"],
                   _DTYPES[sp["indices"]["componentType"]], 1).ravel()
        out[idx] = view(sp["values"]["bufferView"], sp["count"], dtype, nc)
    return out


@dataclass(frozen=True, eq=False)
class _Target:
    """One morph target: its name and its sparse POSITION and NORMAL deltas (ids, (m, 3))."""

    name: str
    pos_ids: np.ndarray
    pos: np.ndarray
    nrm_ids: np.ndarray
    nrm: np.ndarray


def _sparse(delta: np.ndarray, tol: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(ids, values) of the rows of ``delta`` (n, 3) that are not all within ``tol`` of 0."""
    ids = np.flatnonzero(np.abs(delta).max(axis=1) > tol)
    return ids, delta[ids].astype(np.float32)


def _morph_mesh(b: "_GltfBuilder", name: str, vertices, faces, material: int, targets,
                views: dict) -> dict:
    """A glTF mesh at rest (``vertices``, ``faces``) with ``targets`` (:class:`_Target`): each a
    pair of sparse accessors; targets whose ids are the same array share one index view."""
    v = np.asarray(vertices, dtype=np.float64)
    pos = b.accessor(v.astype(np.float32), "VEC3", target=_ARRAY_BUFFER, minmax=True)
    nrm = b.accessor(vertex_normals(v, faces).astype(np.float32), "VEC3", target=_ARRAY_BUFFER)
    ind = b.accessor(np.asarray(faces, dtype=np.uint32).reshape(-1), "SCALAR",
                     target=_ELEMENT_ARRAY_BUFFER)
    prim = {"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": ind, "mode": 4,
            "material": material}
    out = {"name": name, "primitives": [prim]}
    if targets:
        def index_view(ids):
            ids = ids if len(ids) else np.zeros(1, dtype=np.int64)  # a sparse accessor needs one
            key = id(ids)
            if key not in views:
                views[key] = (b.view(ids.astype(np.uint32)), ids)
            return views[key][0], len(ids)

        prim["targets"] = []
        for t in targets:
            pv, pn = index_view(t.pos_ids)
            nv, nn = index_view(t.nrm_ids)
            pos_vals = t.pos if len(t.pos_ids) else np.zeros((1, 3), np.float32)
            nrm_vals = t.nrm if len(t.nrm_ids) else np.zeros((1, 3), np.float32)
            prim["targets"].append({"POSITION": b.sparse_vec3(len(v), pv, pos_vals[:pn]),
                                    "NORMAL": b.sparse_vec3(len(v), nv, nrm_vals[:nn])})
        out["weights"] = [0.0] * len(targets)
        out["extras"] = {"targetNames": [t.name for t in targets]}
    return out


def _build_glb(face: Face, times: np.ndarray, skin_targets, part_targets: dict, weights,
               tear_frames=(), frame_names=()) -> bytes:
    """The GLB (see the module text): ``skin_targets`` and ``part_targets[name]`` are lists of
    :class:`_Target`; ``weights[mesh]`` (k, n_targets) each mesh's target weights at each key
    (``"skin"`` and each part name with targets)."""
    b = _GltfBuilder()
    k = len(times)
    key_times = (times - min(0.0, float(times[0]))).astype(np.float32)
    t_acc = b.accessor(key_times, "SCALAR", minmax=True)
    views: dict = {}
    materials = [{"name": "skin", "pbrMetallicRoughness": {
        "baseColorFactor": list(_MATERIAL_COLOURS["skin"]), "metallicFactor": 0.0,
        "roughnessFactor": 0.6}}]
    meshes = [_morph_mesh(b, "skin", face.skin.vertices, face.skin.faces, 0, skin_targets, views)]
    nodes = [{"name": "face", "scale": [0.001, 0.001, 0.001], "children": [1]},
             {"name": "skin", "mesh": 0}]
    samplers, channels = [], []

    def animate_weights(node: int, w) -> None:
        samplers.append({"input": t_acc, "interpolation": "LINEAR",
                         "output": b.accessor(np.asarray(w, np.float32).reshape(-1), "SCALAR")})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "weights"}})

    if skin_targets:
        animate_weights(1, weights["skin"])
    mat_index = {}
    for name, part in face.parts.items():
        if part.material not in mat_index:
            rgba = _MATERIAL_COLOURS.get(part.material, (0.8, 0.8, 0.8, 1.0))
            mat = {"name": part.material, "pbrMetallicRoughness": {
                "baseColorFactor": list(rgba), "metallicFactor": 0.0, "roughnessFactor": 0.2}}
            if rgba[3] < 1.0:
                mat["alphaMode"] = "BLEND"
            materials.append(mat)
            mat_index[part.material] = len(materials) - 1
        targets = part_targets.get(name, [])
        meshes.append(_morph_mesh(b, name, part.mesh.vertices, part.mesh.faces,
                                  mat_index[part.material], targets, views))
        nodes.append({"name": name, "mesh": len(meshes) - 1})
        nodes[0]["children"].append(len(nodes) - 1)
        if targets:
            animate_weights(len(nodes) - 1, weights[name])
    # Tears change topology from frame to frame: one node per tear per frame, shown (scale 1)
    # only at its own key time by a STEP scale channel.
    if any(tear_frames):
        materials.append({"name": "tear_water", "alphaMode": "BLEND", "pbrMetallicRoughness": {
            "baseColorFactor": list(_MATERIAL_COLOURS.get("cornea", (0.9, 0.95, 1.0, 0.3))),
            "metallicFactor": 0.0, "roughnessFactor": 0.05}})
        water = len(materials) - 1
    for j, tears in enumerate(tear_frames):
        for name, mesh in tears:
            meshes.append(b.static_mesh(f"{name}_{frame_names[j]}", mesh, water))
            shown = np.zeros((k, 3), dtype=np.float32)
            shown[j] = 1.0
            nodes.append({"name": f"{name}_{frame_names[j]}", "mesh": len(meshes) - 1,
                          "scale": [1.0, 1.0, 1.0] if j == 0 else [0.0, 0.0, 0.0]})
            nodes[0]["children"].append(len(nodes) - 1)
            samplers.append({"input": t_acc, "output": b.accessor(shown, "VEC3"),
                             "interpolation": "STEP"})
            channels.append({"sampler": len(samplers) - 1,
                             "target": {"node": len(nodes) - 1, "path": "scale"}})
    binary = b.binary()
    # The timeline (Blender's importer keeps 24 fps and frames 1-250): the keys' rate, where
    # the keys are evenly spaced a whole number of frames a second apart, and their span.
    extras = {"time_start_s": float(key_times[0]), "time_end_s": float(key_times[-1])}
    if k > 1:
        rate = 1.0 / float(np.diff(times).mean())
        if np.allclose(np.diff(times), 1.0 / rate, rtol=0, atol=1e-6) and abs(rate - round(rate)) < 1e-6:
            extras["fps"] = int(round(rate))
    doc = {
        "asset": {"version": "2.0", "generator": "fxgen.animation"},
        "scene": 0,
        "scenes": [{"name": "fxgen", "nodes": [0], "extras": extras}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "accessors": b.accessors,
        "bufferViews": b.buffer_views,
        "buffers": [{"byteLength": len(binary)}],
    }
    if channels:
        doc["animations"] = [{"name": "play", "samplers": samplers, "channels": channels}]
    return _glb_bytes(doc, binary)


# --------------------------------------------------------------------------------------------
# write_animation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AnimationFiles:
    """What :func:`write_animation` wrote.

    Attributes
    ----------
    frames : tuple of Path
        The PLY frames (empty when ``ply=False``).
    glb : Path or None
    manifest : Path
    times : (k,) float64
    """

    frames: tuple[Path, ...]
    glb: Path | None
    manifest: Path
    times: np.ndarray


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Binary little-endian PLY: float64 vertices (exact), int32 triangle lists, in order."""
    v = np.ascontiguousarray(vertices, dtype="<f8")
    f = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    f["n"] = 3
    f["i"] = faces
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment fxgen.animation frame (mm)\n"
        f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return header.encode("ascii") + v.tobytes() + f.tobytes()


def _one_ring(faces: np.ndarray, ids: np.ndarray, n: int) -> np.ndarray:
    """Sorted ids of ``ids`` and every vertex sharing a face with one of them."""
    member = np.zeros(n, dtype=bool)
    member[ids] = True
    touching = member[faces].any(axis=1)
    member[faces[touching].ravel()] = True
    return np.flatnonzero(member)


class _GlbTargets:
    """The morph targets of the GLB of ``source`` at ``times``, gathered frame by frame.

    The skin at time ``t`` is ``rest + P(t) n_rest + sum_i w_i(t) delta_i``
    (:class:`fxgen.frames.FrameSource`). So the GLB has, on the skin, one target per blendshape
    that moves at any of the times (``delta_i``, named after it; its normals' change at full
    weight) and, where there are pattern layers, one target per frame holding that frame's
    wrinkles (``P(t) n_rest`` over the layers' vertices) and the rest of its normals' change
    near them; on each part a blendshape moves (eyes, teeth, lashes, ...) the same
    blendshapes' targets. The weights at key ``k`` are the blendshapes' weights at
    ``times[k]`` (and 1 on frame ``k``'s wrinkle target), so the GLB's skin at each key is the
    PLY frame's, to float32 precision.
    """

    def __init__(self, source, times):
        face = source.face
        self.face = face
        self.times = times
        self.deformer = source.deformer
        rest = np.asarray(face.skin.vertices, dtype=np.float64)
        self.rest = rest
        self.faces = np.asarray(face.skin.faces, dtype=np.int64)
        self.rest_n = vertex_normals(rest, self.faces)
        w = [source.weights_at(float(t)) for t in times]
        self.shapes = sorted({name for wt in w for name, v in wt.items() if v != 0.0})
        self.W = np.array([[wt.get(name, 0.0) for name in self.shapes] for wt in w],
                          dtype=np.float64).reshape(len(times), len(self.shapes))
        self.skin_targets: list[_Target] = []
        self.part_targets: dict[str, list[_Target]] = {}
        self.part_shapes: dict[str, list[int]] = {}
        self.wrinkles = self.deformer is not None and len(self.deformer.vertex_ids) > 0
        self.ids = np.asarray(self.deformer.vertex_ids if self.wrinkles else (), dtype=np.int64)
        if self.wrinkles:
            self.nrm_ids = _one_ring(self.faces, self.ids, len(rest))
        self.shape_dn = np.zeros((len(self.shapes), len(rest), 3))
        # the blendshapes' displacement of the wrinkled vertices, taken off each frame
        self.shape_d = np.zeros((len(self.shapes), len(self.ids), 3))
        for i, name in enumerate(self.shapes):
            delta = face.morphs.skin_delta({name: 1.0})
            self.shape_d[i] = delta[self.ids]
            self.shape_dn[i] = vertex_normals(rest + delta, self.faces) - self.rest_n
            self.skin_targets.append(_Target(name, *_sparse(delta), *_sparse(self.shape_dn[i], 1e-6)))
            for part, d in face.morphs.part_deltas({name: 1.0}).items():
                if part not in face.parts or not np.any(d):
                    continue
                mesh = face.parts[part].mesh
                pv = np.asarray(mesh.vertices, dtype=np.float64)
                dn = vertex_normals(pv + d, mesh.faces) - vertex_normals(pv, mesh.faces)
                self.part_targets.setdefault(part, []).append(
                    _Target(name, *_sparse(d), *_sparse(dn, 1e-6)))
                self.part_shapes.setdefault(part, []).append(i)
        self.frame_targets: list[_Target] = []

    def add_frame(self, k: int, verts: np.ndarray) -> None:
        """Frame ``k``'s wrinkle target, from its skin ``verts`` (n, 3): what the blendshapes'
        movement does not explain."""
        if not self.wrinkles:
            return
        wrinkle = verts[self.ids] - self.rest[self.ids]
        dn = vertex_normals(verts, self.faces)[self.nrm_ids] - self.rest_n[self.nrm_ids]
        if len(self.shapes):
            wrinkle = wrinkle - np.tensordot(self.W[k], self.shape_d, axes=1)
            dn = dn - np.tensordot(self.W[k], self.shape_dn[:, self.nrm_ids], axes=1)
        wrinkle = wrinkle.astype(np.float32)
        self.frame_targets.append(_Target(f"frame_{k}", self.ids, wrinkle, self.nrm_ids,
                                          dn.astype(np.float32)))

    def glb(self, tear_frames, frame_names) -> bytes:
        k = len(self.times)
        targets = self.skin_targets + [
            _Target(frame_names[j], t.pos_ids, t.pos, t.nrm_ids, t.nrm)
            for j, t in enumerate(self.frame_targets)]
        skin_w = self.W
        if self.frame_targets:
            skin_w = np.concatenate([self.W, np.eye(k)], axis=1)
        weights = {"skin": skin_w}
        for part, cols in self.part_shapes.items():
            weights[part] = self.W[:, cols]
        return _build_glb(self.face, self.times, targets, self.part_targets, weights,
                          tear_frames, frame_names)


def write_animation(source, times, out_dir, *, ply: bool = True, glb: bool = True,
                    info: dict | None = None) -> AnimationFiles:
    """Write the animated face: PLY frames, ``animation.glb`` and ``manifest.json``, all of them
    or (when a frame fails) none.

    Parameters
    ----------
    source : fxgen.frames.FrameSource
        The face, its expression layers and its tears: each tear is built on each frame's
        skin, so it follows it (one PLY per tear per frame, ``<tear>_<frame>.ply``, and in the
        GLB one node per tear per frame shown only at its own time).
    times : str, float or sequence of float
        Animation times (s), see :func:`fxgen.spec.times.parse_times`.
    out_dir : path
        Output folder (created).
    ply, glb : bool
        Whether to write the PLY frames / the GLB.
    info : dict, optional
        Extra JSON-serialisable entries for the manifest (e.g. expression names).

    Returns
    -------
    AnimationFiles
        The paths the files have in ``out_dir``.

    Raises
    ------
    InputError
        A bad times spec, a layer error, or a tear that cannot be built.
    """
    times = np.asarray(parse_times(times), dtype=np.float64)
    face = source.face
    deformer = source.deformer if source.deformer is not None else Deformer(face, [])
    out = Path(out_dir)
    skin_faces = np.asarray(face.skin.faces, dtype=np.int64)
    n = len(face.skin.vertices)
    digits = max(4, len(str(len(times) - 1)))
    names = [f"frame_{k:0{digits}d}" for k in range(len(times))]
    frame_names: list[str] = []
    tear_names: list[str] = []
    tear_frames: list[tuple] = []
    tear_counts: list[dict] = []
    glb_parts = _GlbTargets(source, times) if glb else None
    with staged_dir(out) as stage:
        for k, t in enumerate(times):
            frame = source.at(float(t), wetness=False)
            verts = np.asarray(frame.face.skin.vertices, dtype=np.float64)
            if ply:
                frame_names.append(f"{names[k]}.ply")
                (stage / frame_names[-1]).write_bytes(_ply_bytes(verts, skin_faces))
            if source.tear_specs or source.mesh_tears:
                tear_frames.append(frame.tears)
                tear_counts.append({m: [len(x.vertices), len(x.faces)] for m, x in frame.tears})
                if ply:
                    for name, mesh in frame.tears:
                        tear_names.append(f"{name}_{names[k]}.ply")
                        (stage / tear_names[-1]).write_bytes(_ply_bytes(mesh.vertices, mesh.faces))
            if glb:
                glb_parts.add_frame(k, verts)
        if glb:
            (stage / "animation.glb").write_bytes(glb_parts.glb(tear_frames, names))
            (stage / BLENDER_SCRIPT).write_bytes((Path(__file__).parent / "data" / BLENDER_SCRIPT)
                                                 .read_bytes())
        tear_specs = [t.model_dump(mode="json") for t in source.tear_specs]
        manifest = {
            "generator": "fxgen.animation",
            "face": {"source": face.source, "skin_vertices": n, "skin_faces": len(skin_faces),
                     "parts": sorted(face.parts)},
            "times": [float(t) for t in times],
            "deformed_vertices": int(len(deformer.vertex_ids)),
            "layers": [
                {
                    "name": pl.name,
                    "patterns": [t.pattern for t in pl.layer.terms],
                    "region_vertices": int(len(pl.region.vertex_ids)),
                    "valid_vertices": int(len(pl.vertex_ids)),
                    "amplitude_mm": pl.layer.amplitude_mm,
                    "paper_t": [float(pl.paper_t(t)) for t in times],
                    "envelope": [float(pl.layer.schedule.envelope(t)) for t in times],
                }
                for pl in deformer.layers
            ],
            "tears": {"specs": tear_specs, "vertices_faces_per_frame": tear_counts},
            "files": {
                "frames": frame_names,
                "tear_frames": tear_names,
                "glb": "animation.glb" if glb else None,
                "blender_script": BLENDER_SCRIPT if glb else None,
                "glb_layout": "root node 'face' (scale 0.001, mm to m) > skin node and one node "
                              "per part; morph targets: one per blendshape (named after it, on "
                              "the skin and on each part it moves) and, with pattern layers, one "
                              "per frame holding its wrinkles (on the skin); animation 'play': "
                              "LINEAR weights, at times[k] the blendshapes' weights and 1 on "
                              "frame k's wrinkle target; tears: one node per tear per frame, "
                              "STEP scale 1 at its own time and 0 elsewhere; scene extras: "
                              "time_start_s, time_end_s, fps (evenly spaced keys)",
                "glb_blendshapes": glb_parts.shapes if glb else [],
            },
        }
        if info:
            manifest.update(info)
        (stage / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return AnimationFiles(tuple(out / f for f in frame_names),
                          out / "animation.glb" if glb else None, out / "manifest.json", times)
