"""Faces: the built-in procedural head, user meshes, landmarks and regions."""

from fxgen.face.model import LANDMARK_NAMES, PART_MATERIALS, Face, Part
from fxgen.face.procedural import SHAPE_PARAMETERS, procedural_head
from fxgen.face.loading import load_face, read_landmarks
from fxgen.face.regions import Region, region_from_landmarks, region_from_vertices

__all__ = [
    "LANDMARK_NAMES",
    "PART_MATERIALS",
    "Face",
    "Part",
    "SHAPE_PARAMETERS",
    "procedural_head",
    "load_face",
    "read_landmarks",
    "Region",
    "region_from_landmarks",
    "region_from_vertices",
]
