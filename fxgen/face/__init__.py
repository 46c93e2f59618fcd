"""Faces: the built-in procedural head, user meshes, landmarks and regions.

Names are imported on first use, so ``import fxgen.face.model`` stays light.
"""

from importlib import import_module

_WHERE = {
    "LANDMARK_NAMES": "fxgen.face.model",
    "PART_MATERIALS": "fxgen.face.model",
    "Face": "fxgen.face.model",
    "Part": "fxgen.face.model",
    "SHAPE_PARAMETERS": "fxgen.face.procedural",
    "procedural_head": "fxgen.face.procedural",
    "load_face": "fxgen.face.loading",
    "read_landmarks": "fxgen.face.loading",
    "Region": "fxgen.face.regions",
    "region_from_landmarks": "fxgen.face.regions",
    "region_from_vertices": "fxgen.face.regions",
    "egg": "fxgen.face.synthetic",
    "grid_face": "fxgen.face.synthetic",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'fxgen.face' has no attribute {name!r}")


def __dir__():
    return __all__
