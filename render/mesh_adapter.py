"""The one place that turns numpy/trimesh geometry into Mitsuba meshes.

The ``mi.Mesh`` constructor changes after Mitsuba 3.9.1; keep every mesh built here.
"""

from __future__ import annotations

import numpy as np


def to_mitsuba(name: str, vertices, faces, bsdf: dict, *, normals=None, attributes=None,
               interior: dict | None = None, uv=None, plugins: PluginCache | None = None):
    """A ``mi.Mesh`` with ``bsdf`` attached.

    Parameters
    ----------
    name : str
        Mesh name (shows in Mitsuba's scene listing).
    vertices : (n, 3) float
        Positions in millimetres.
    faces : (m, 3) int
        Triangles, counter-clockwise seen from outside.
    bsdf : dict
        A BSDF in the ``mi.load_dict`` convention.
    normals : (n, 3) float, optional
        Vertex normals; without them the mesh is shaded flat.
    attributes : dict[str, (n,) float], optional
        Per-vertex scalar attributes, e.g. ``{"vertex_wetness": w}``, that textures of type
        ``mesh_attribute`` read by name (names must start with ``vertex_``).
    interior : dict, optional
        A medium (``mi.load_dict`` convention) filling the closed mesh, for ``volpath``.
    uv : (n, 2) float, optional
        Vertex texture coordinates, for ``bitmap`` textures. A ``bitmap`` in ``bsdf`` may
        carry its pixels as a numpy array (``"data"``: (h, w, c) float, linear); they are
        handed to Mitsuba here.
    plugins : PluginCache, optional
        Where the BSDF is loaded: the meshes of one scene share every BSDF and bitmap that
        two of them spell the same (see :class:`PluginCache`).
    """
    import mitsuba as mi

    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.uint32)
    props = mi.Properties()
    props["bsdf"] = (plugins or PluginCache()).load(bsdf)
    if interior is not None:
        props["interior"] = mi.load_dict(interior)
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float32)
        if uv.shape != (len(vertices), 2):
            raise ValueError(f"uv: expected ({len(vertices)}, 2) values, got {uv.shape}")
    mesh = mi.Mesh(
        name, len(vertices), len(faces), props, has_vertex_normals=normals is not None,
        has_vertex_texcoords=uv is not None,
    )
    for key, values in (attributes or {}).items():
        if not key.startswith("vertex_"):
            raise ValueError(f"attribute {key!r}: per-vertex attribute names start with 'vertex_'")
        values = np.asarray(values, dtype=np.float32)
        channels = 1 if values.ndim == 1 else values.shape[1]
        if values.shape[0] != len(vertices) or channels not in (1, 3):
            raise ValueError(
                f"attribute {key!r}: expected ({len(vertices)},) or ({len(vertices)}, 3) values, "
                f"got {values.shape}"
            )
        # Mesh.add_attribute takes a std::vector: a list converts about 5x faster than an array
        # (which nanobind reads element by element), to the same float32 values.
        mesh.add_attribute(key, channels, np.ascontiguousarray(values).ravel().tolist())
    set_geometry(mesh, vertices, faces, normals, uv)
    return mesh


#: Nested plugins a :class:`PluginCache` loads once and shares: BSDFs (keys ``bsdf``,
#: ``bsdf_0``, ...) and bitmaps. Other nested dicts (``rgb`` values, ``mesh_attribute``) stay
#: dicts: ``mi.load_dict`` reads an ``rgb`` by where it is used.
_SHARED_TYPES = ("bitmap",)


class PluginCache:
    """Loads plugin dicts, once each way they are spelt: equal nested BSDFs and bitmaps become
    one Mitsuba object.

    Why. In a JIT variant every BSDF a scene holds, nested ones included, is traced at every
    BSDF call of the render's kernel (drjit's symbolic calls visit every registered instance),
    so the render's fixed cost grows with their number. The skin's parts (:mod:`render.split`)
    repeat the same leaves: the dry skin's principled BSDF is in every part's tree, the relief
    bitmap in most. One object for each changes no value: a shared BSDF computes what each copy
    did. Arrays (a bitmap's ``data``) are equal by their values.
    """

    def __init__(self, share: bool = True):
        self.share = bool(share)  # False: every load makes new objects
        self._objects: dict = {}
        self._arrays: dict = {}  # id of an array seen: (its key, the array, kept alive)
        self._peers: dict = {}  # (shape, dtype): the distinct arrays seen, by value

    def _spelling(self, value):
        """A hashable value, equal for plugin dicts that spell the same plugin."""
        if isinstance(value, dict):
            return ("dict",) + tuple(sorted((k, self._spelling(v)) for k, v in value.items()))
        if isinstance(value, np.ndarray):
            if id(value) not in self._arrays:
                kind = (value.shape, value.dtype.str)
                peers = self._peers.setdefault(kind, [])
                same = next((i for i, a in enumerate(peers) if np.array_equal(a, value)), None)
                if same is None:
                    peers.append(value)
                    same = len(peers) - 1
                self._arrays[id(value)] = (("array", *kind, same), value)
            return self._arrays[id(value)][0]
        if isinstance(value, (list, tuple)):
            return ("list",) + tuple(self._spelling(v) for v in value)
        if value is None or isinstance(value, (str, bool, int, float)):
            return (type(value).__name__, value)
        return ("object", id(value))  # kept alive by the spec that holds it

    @property
    def loaded(self) -> int:
        """How many objects this cache made (shared ones once)."""
        return len(self._objects)

    def load(self, d: dict):
        """The Mitsuba object of the plugin dict ``d`` (a BSDF), shared with every equal one
        this cache loaded."""
        import mitsuba as mi

        if not self.share:
            return mi.load_dict(mitsuba_dict(d))
        key = self._spelling(d)
        if key not in self._objects:
            self._objects[key] = mi.load_dict({
                k: (self.load(v) if _shared(k, v) else mitsuba_dict(v)) for k, v in d.items()})
        return self._objects[key]


def _shared(key: str, value) -> bool:
    return isinstance(value, dict) and "type" in value and (
        key.startswith("bsdf") or value["type"] in _SHARED_TYPES)


def mitsuba_dict(d):
    """``d`` (a plugin dict) with every numpy array in it (a ``bitmap``'s ``data``) made a
    ``mi.TensorXf``, which ``mi.load_dict`` takes; other values as they are."""
    import mitsuba as mi

    if isinstance(d, dict):
        return {k: mitsuba_dict(v) for k, v in d.items()}
    if isinstance(d, np.ndarray):
        return mi.TensorXf(np.ascontiguousarray(d, dtype=np.float32))
    return d


def _scalar() -> bool:
    import mitsuba as mi

    return mi.variant().startswith("scalar")


def set_geometry(mesh, vertices, faces=None, normals=None, uv=None) -> None:
    """Write new positions (and optionally faces, normals and texture coordinates) into
    ``mesh`` in place."""
    import mitsuba as mi

    params = mi.traverse(mesh)
    arrays = {"vertex_positions": np.asarray(vertices, dtype=np.float32)}
    if faces is not None:
        arrays["faces"] = np.asarray(faces, dtype=np.uint32)
    if normals is not None:
        arrays["vertex_normals"] = np.asarray(normals, dtype=np.float32)
    if uv is not None:
        arrays["vertex_texcoords"] = np.asarray(uv, dtype=np.float32)
    for key, arr in arrays.items():
        kind = type(params[key])
        params[key] = kind(np.ascontiguousarray(arr).ravel())
    params.update()


def set_scene_geometry(params, shape_id: str, vertices, faces=None, normals=None,
                       attributes=None, *, update: bool = True) -> None:
    """Write a mesh's new geometry through the *scene's* parameters (``mi.traverse(scene)``).

    Unlike :func:`set_geometry` on a lone mesh, this makes the scene rebuild its BVH. In
    Mitsuba 3.9.1 the vertex and face counts may change too (measured: a mesh of 162 vertices
    grown to 642 and back renders right), so a growing tear never needs a scene rebuild.
    ``update=False`` lets a caller batch several meshes into one ``params.update()``.
    """

    arrays = {"vertex_positions": np.asarray(vertices, dtype=np.float32)}
    if faces is not None:
        arrays["faces"] = np.asarray(faces, dtype=np.uint32)
    if normals is not None:
        arrays["vertex_normals"] = np.asarray(normals, dtype=np.float32)
    for key, values in (attributes or {}).items():
        arrays[key] = np.asarray(values, dtype=np.float32)
    for key, arr in arrays.items():
        full = f"{shape_id}.{key}"
        kind = type(params[full])
        flat = np.ascontiguousarray(arr).ravel()
        params[full] = kind(flat.tolist()) if _scalar() and key.startswith("vertex_") and key not in (
            "vertex_positions", "vertex_normals") else kind(flat)
    if update:
        params.update()
