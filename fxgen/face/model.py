"""The face value that every stage passes on: a skin mesh, landmarks, regions' inputs, parts.

Everything is in millimetres, +y up, the face looking along +z; ``_l``/``_r`` are the subject's
own left and right (the subject's left is +x).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np
import trimesh

from fxgen.constants import DEFAULT_SKIN_TONE
from fxgen.errors import MissingLandmarkError

#: The landmarks every face is expected to carry (features name the ones they need).
LANDMARK_NAMES: tuple[str, ...] = (
    "forehead_center",
    "glabella",
    "eye_inner_corner_l",
    "eye_inner_corner_r",
    "eye_outer_corner_l",
    "eye_outer_corner_r",
    "lower_eyelid_l",
    "lower_eyelid_r",
    "eye_pouch_l",
    "eye_pouch_r",
    "cheek_l",
    "cheek_r",
    "nasolabial_l",
    "nasolabial_r",
    "mouth_corner_l",
    "mouth_corner_r",
    "dimple_l",
    "dimple_r",
    "nose_tip",
    "chin",
)

#: Materials a part may name; the renderer maps each to a BSDF.
PART_MATERIALS: tuple[str, ...] = (
    "sclera", "iris", "pupil", "cornea",  # the procedural head's eyes
    "eye_outer", "eye_inner", "teeth", "gums", "lacrimal", "eyelash", "eye_occlusion",  # ICT's
)


@dataclass(frozen=True, eq=False)
class Part:
    """A separate mesh that belongs to the face (an eyeball's sclera, iris, cornea, the teeth...).

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Mesh in millimetres, world frame: closed, except the open strips (lacrimal fluid,
        eyelash cards, eye occlusion) of the scan-based head.
    material : str
        One of :data:`PART_MATERIALS`.
    """

    mesh: trimesh.Trimesh
    material: str


@dataclass(frozen=True, eq=False)
class Face:
    """A face: skin mesh, named landmarks on it, separate parts, and its rendering tone.

    Attributes
    ----------
    skin : trimesh.Trimesh
        Closed, outward-facing skin surface in millimetres, built with ``process=False`` so
        its vertex order never changes afterwards.
    landmarks : Mapping[str, (3,) float]
        Named points on the skin surface (millimetres).
    parts : Mapping[str, Part]
        Separate meshes, e.g. ``"eye_l.sclera"``; empty for a user mesh that has none.
    skin_tone : float
        0 (very light) to 1 (very dark); the renderer turns it into an albedo.
    source : str
        Where the face came from: ``"ict"``, ``"procedural"`` or the path of a user's mesh.
    params : Mapping[str, float]
        The parameters that built it (shape parameters and seed for a procedural head).
    morphs : object or None
        The face's blendshapes (:class:`fxgen.face.ict.Morphs`: ``names``, ``check(name)``,
        ``skin_delta(weights)``, ``part_deltas(weights)``), or None for a face without any.
    """

    skin: trimesh.Trimesh
    landmarks: Mapping[str, np.ndarray]
    parts: Mapping[str, Part] = field(default_factory=dict)
    skin_tone: float = DEFAULT_SKIN_TONE
    source: str = "procedural"
    params: Mapping[str, float] = field(default_factory=dict)
    morphs: object | None = None

    def __post_init__(self) -> None:
        lm = {k: np.asarray(v, dtype=np.float64).reshape(3) for k, v in self.landmarks.items()}
        object.__setattr__(self, "landmarks", MappingProxyType(lm))
        object.__setattr__(self, "parts", MappingProxyType(dict(self.parts)))
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))
        object.__setattr__(self, "_topology", {})
        object.__setattr__(self, "_memo", {})
        object.__setattr__(self, "_rest", None)

    def landmark(self, name: str) -> np.ndarray:
        """The landmark ``name`` as a (3,) array; :class:`MissingLandmarkError` if absent."""
        try:
            return self.landmarks[name]
        except KeyError:
            have = ", ".join(sorted(self.landmarks)) or "none"
            raise MissingLandmarkError(
                f"face from {self.source!r} has no landmark {name!r} (it has: {have})"
            ) from None

    def require_landmarks(self, names, *, feature: str) -> None:
        """Raise :class:`MissingLandmarkError` naming the first of ``names`` the face lacks."""
        for name in names:
            if name not in self.landmarks:
                have = ", ".join(sorted(self.landmarks)) or "none"
                raise MissingLandmarkError(
                    f"{feature} needs landmark {name!r}, which the face from {self.source!r} "
                    f"lacks (it has: {have})"
                )

    def with_skin_vertices(self, vertices: np.ndarray, parts: Mapping | None = None) -> "Face":
        """A copy whose skin has new vertex positions (same faces, same order), and whose parts
        named in ``parts`` (name -> (n, 3) positions) have moved too."""
        skin = trimesh.Trimesh(
            vertices=np.asarray(vertices, dtype=np.float64), faces=self.skin.faces, process=False
        )
        new_parts = dict(self.parts)
        for name, pv in (parts or {}).items():
            old = self.parts[name]
            new_parts[name] = Part(trimesh.Trimesh(vertices=np.asarray(pv, np.float64),
                                                   faces=old.mesh.faces, process=False),
                                   old.material)
        moved = Face(skin, self.landmarks, new_parts, self.skin_tone, self.source, self.params,
                     self.morphs)
        object.__setattr__(moved, "_topology", self._topology)  # same faces: share what depends on them
        object.__setattr__(moved, "_rest", self.rest_face)
        return moved

    @property
    def rest_face(self) -> "Face":
        """The face this one's skin was moved from by :meth:`with_skin_vertices` (itself if
        none): features that stick to the skin, such as a tear's wetted path, are found there
        once and carried along as the skin moves."""
        return self if self._rest is None else self._rest

    def memo(self, key, build):
        """``build()``, computed once for this face (values that depend on its exact vertex
        positions, e.g. a tear's path, shared by every frame that uses this face)."""
        if key not in self._memo:
            self._memo[key] = build()
        return self._memo[key]

    def fingerprint(self) -> dict:
        """What identifies the face's geometry and look, as JSON-able data: a hash of its skin
        and parts, its tone, source and parameters (for a face given in code, not by a spec)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.skin.vertices, np.float64).tobytes())
        h.update(np.ascontiguousarray(self.skin.faces, np.int64).tobytes())
        for name in sorted(self.parts):
            h.update(name.encode())
            h.update(np.ascontiguousarray(self.parts[name].mesh.vertices, np.float64).tobytes())
        params = {k: (float(v) if isinstance(v, (int, float, np.number)) else v)
                  for k, v in self.params.items()}
        return {"skin_sha256": h.hexdigest(), "skin_tone": float(self.skin_tone),
                "source": str(self.source), "params": params}

    def skin_vertex_faces(self) -> tuple[np.ndarray, np.ndarray]:
        """The skin's vertex-to-triangle incidence as CSR arrays ``(indptr, triangles)``: the
        triangles touching vertex ``v`` are ``triangles[indptr[v]:indptr[v + 1]]``. Built once
        and shared by every :meth:`with_skin_vertices` copy (they have the same triangles)."""
        if "vertex_faces" not in self._topology:
            faces = np.asarray(self.skin.faces, dtype=np.int64).ravel()
            order = np.argsort(faces, kind="stable")
            indptr = np.searchsorted(faces[order], np.arange(len(self.skin.vertices) + 1))
            self._topology["vertex_faces"] = (indptr, order // 3)
        return self._topology["vertex_faces"]
