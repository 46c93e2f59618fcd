"""A mesh split by where its blended BSDF is constant: each part gets the BSDF it needs there.

The skin's BSDF is a tree of ``blendbsdf`` nodes weighted by per-vertex attributes (relief,
caruncle film, wetness, water contact; :mod:`render.materials`), up to seven principled BSDFs
on the wet, relieved skin. Mitsuba evaluates *both* children of a blend wherever it is used,
whatever the weight, so the whole tree runs at every skin vertex of every path, though on most
of the face every weight is 0 or 1 (measured on the scan-based head in the eye close-up at
t = 0.3 s: 311 970 triangles, 70 % with relief 1 at all three corners, 97 % without caruncle,
99.8 % dry). Mitsuba dispatches BSDF calls by shape, running each shape's BSDF on its own lanes
only. So :func:`split_spec` cuts a mesh into parts by the state of each blend weight on each
triangle (0 at all three corners, 1 at all three, or in between) and gives each part its tree
with the constant blends replaced by the child they select (:func:`prune`).

What changes in the image. A blend of weight exactly 0 is its first child to the bit (Mitsuba's
``blendbsdf`` gives ``f0 (1 - w) + f1 w``, samples child 0 when ``u > w`` and passes it
``(u - w) / (1 - w)``). A weight 1 at three corners is 1 - 1e-7 or so inside the triangle
(barycentric interpolation in float), which sampled the plain child once in ten million
samples; now never. Every part keeps all the mesh's vertices (its own faces index them), so a
vertex shared by two parts has the same position, normal, texture coordinates and attributes
in both, and a ray that meets a triangle meets the same triangle.

Pairs. The part a triangle falls in depends on its own weights alone. The two images of a pair
differ in the wetness and water contact of the triangles the tear wets: every other triangle
falls in the same part, with the same BSDF, in both, and a path that never meets the tear nor
its wetness computes the same numbers (:mod:`render.pair`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["Part", "SplitMesh", "blend_attributes", "face_states", "part_key", "parts", "prune",
           "split_spec"]

#: A triangle's state for one blend weight: 0 at all three corners, 1 at all three, or between.
ZERO, ONE, MIXED = 0, 1, 2
_STATE = "01b"


def _attribute_weight(node: dict) -> str | None:
    """The per-vertex attribute a ``blendbsdf`` node is weighted by, or None."""
    if not isinstance(node, dict) or node.get("type") != "blendbsdf":
        return None
    w = node.get("weight")
    if isinstance(w, dict) and w.get("type") == "mesh_attribute" and "scale" not in w:
        return str(w["name"])
    return None


def _children(node: dict):
    """The nested BSDFs of ``node`` (``bsdf``, ``bsdf_0``, ``bsdf_1``, ...) by key."""
    return [(k, v) for k, v in node.items()
            if k.startswith("bsdf") and isinstance(v, dict) and "type" in v]


def blend_attributes(bsdf: dict) -> list[str]:
    """The attributes the blends of ``bsdf`` are weighted by, in depth-first order, once each."""
    out: list[str] = []

    def walk(node):
        name = _attribute_weight(node)
        if name is not None and name not in out:
            out.append(name)
        for _, child in _children(node):
            walk(child)

    walk(bsdf)
    return out


def prune(bsdf: dict, states: dict) -> tuple[dict, str]:
    """``(bsdf with every blend whose attribute's state is 0 or 1 replaced by that child, a
    name of the result)``. ``states``: attribute name to :data:`ZERO`, :data:`ONE` or
    :data:`MIXED` (an attribute not given is MIXED). The name lists the blends the pruned
    tree passed through, depth first, as ``<attribute><0|1|b>``: equal names, equal trees."""
    seen: list[str] = []

    def walk(node):
        name = _attribute_weight(node)
        if name is not None:
            state = states.get(name, MIXED)
            tag = f"{name.removeprefix('vertex_')}{_STATE[state]}"
            if tag not in seen:
                seen.append(tag)
            if state != MIXED:
                return walk(node["bsdf_1" if state == ONE else "bsdf_0"])
        kids = _children(node)
        if not kids:
            return node
        return {**node, **{k: walk(v) for k, v in kids}}

    out = walk(bsdf)
    return out, "_".join(seen)


def face_states(values, faces) -> np.ndarray:
    """(m,) int8 state of each triangle for per-vertex ``values`` ((n,) or (n, c): the largest
    channel), clipped to [0, 1] as Mitsuba's ``blendbsdf`` clips its weight."""
    v = np.clip(np.asarray(values, np.float32), 0.0, 1.0)
    if v.ndim == 2:
        v = v.max(axis=1)
    corner = v[np.asarray(faces)]
    out = np.full(len(corner), MIXED, np.int8)
    out[np.all(corner == 0.0, axis=1)] = ZERO
    out[np.all(corner == 1.0, axis=1)] = ONE
    return out


@dataclass(frozen=True, eq=False)
class Part:
    """One part of a split mesh: its name (:func:`prune`'s), the indices of its triangles in
    the mesh's faces, and its pruned BSDF."""

    name: str
    index: np.ndarray
    bsdf: dict


def parts(bsdf: dict, faces, attributes, *, whole: tuple[str, ...] = ()) -> list[Part]:
    """The parts of a mesh of ``faces`` and per-vertex ``attributes`` under ``bsdf``, by name
    (an attribute a blend names but ``attributes`` lacks counts as in between everywhere).

    A triangle where any attribute of ``whole`` is not 0 at every corner keeps the whole tree
    (the part of every blend kept): the few triangles a tear wets make one part, not one per
    combination of their weights' states. The parts are then those the mesh has with the
    ``whole`` attributes 0 everywhere, and the whole tree's, whatever those attributes are,
    some perhaps without triangles: a tear growing, moving or drying changes which triangles
    fall in which part, never the parts."""
    names = [n for n in blend_attributes(bsdf) if n in (attributes or {})]
    if not names:
        return [Part("", np.arange(len(faces)), bsdf)]
    states = np.stack([face_states(attributes[n], faces) for n in names], axis=1)
    touched = [i for i, n in enumerate(names) if n in whole]
    combos = []
    if touched:
        wet = np.any(states[:, touched] != ZERO, axis=1)
        dry = states.copy()
        dry[:, touched] = ZERO
        combos = [tuple(c) for c in np.unique(dry, axis=0)] + [(MIXED,) * len(names)]
        states[wet] = MIXED
    found, inverse = np.unique(states, axis=0, return_inverse=True)
    inverse = np.asarray(inverse).reshape(-1)
    index = {tuple(c): i for i, c in enumerate(found)}
    groups: dict[str, tuple[dict, list[int]]] = {}
    for combo in dict.fromkeys(combos + [tuple(c) for c in found]):
        pruned, name = prune(bsdf, dict(zip(names, (int(s) for s in combo), strict=True)))
        ids = groups.setdefault(name, (pruned, []))[1]
        if combo in index:
            ids.append(index[combo])
    out = []
    for name in sorted(groups):
        pruned, ids = groups[name]
        out.append(Part(name, np.flatnonzero(np.isin(inverse, ids)), pruned))
    return out


def part_key(key: str, name: str) -> str:
    """The scene key of the part ``name`` of the mesh ``key`` (the key itself when unsplit)."""
    return f"{key}_{name}" if name else key


def split_spec(spec, *, whole: tuple[str, ...] = ()) -> list:
    """``spec`` (a :class:`render.scene.ShapeSpec`) as one spec per part (:func:`parts`), each
    with all the vertices, its own faces and BSDF, keyed :func:`part_key`; ``[spec]`` when its
    BSDF blends by no attribute it has."""
    return SplitMesh(spec, whole=whole).specs()


def _part_faces(faces: np.ndarray, index: np.ndarray) -> np.ndarray:
    """The faces of a part; a part without triangles holds one of zero area (vertex 0 three
    times), which no ray meets: Mitsuba makes no mesh without faces."""
    return faces[index] if len(index) else np.zeros((1, 3), faces.dtype)


class SplitMesh:
    """A split mesh as a scene holds it, for writing new weights into it in place: the whole
    spec's key, BSDF tree, faces and the attributes that do not change (``attributes`` given
    to :meth:`faces` override them), and the names of the parts it was loaded with."""

    def __init__(self, spec, *, whole: tuple[str, ...] = (), split: bool = True):
        self.spec, self.whole = spec, tuple(whole)
        self.split = bool(split)  # False: the mesh was loaded whole, as one part
        self.all_faces = np.asarray(spec.faces)
        self.attributes = dict(spec.attributes or {})
        self.loaded = self._parts(self.attributes)  # the parts the scene is loaded with
        self.names = [p.name for p in self.loaded]

    @property
    def key(self) -> str:
        return self.spec.key

    @property
    def bsdf(self) -> dict:
        return self.spec.bsdf

    def specs(self) -> list:
        """The loaded parts as specs (see :func:`split_spec`): ``[spec]`` when unsplit."""
        if len(self.loaded) == 1 and not self.loaded[0].name:
            return [self.spec]
        return [replace(self.spec, key=part_key(self.key, p.name),
                        name=part_key(self.spec.name, p.name),
                        faces=_part_faces(self.all_faces, p.index), bsdf=p.bsdf)
                for p in self.loaded]

    def _parts(self, attributes) -> list[Part]:
        if not self.split:
            return [Part("", np.arange(len(self.all_faces)), self.bsdf)]
        return parts(self.bsdf, self.all_faces, attributes, whole=self.whole)

    def faces(self, attributes=None) -> list[tuple[str, np.ndarray]] | None:
        """``[(part key, its faces)]`` under the new ``attributes``, in the loaded parts'
        order; None when the new weights make other parts (the scene must be loaded anew)."""
        ps = self._parts({**self.attributes, **(attributes or {})})
        if [p.name for p in ps] != self.names:
            return None
        return [(part_key(self.key, p.name), _part_faces(self.all_faces, p.index)) for p in ps]
