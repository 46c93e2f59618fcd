"""Test faces for the tear tests: an ellipsoid "head" with landmarks on its front surface."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import trimesh

from fxgen.face.model import Face

#: Semi-axes of the test head, mm (x: half width, y: half height, z: half depth).
SEMI_AXES = (75.0, 110.0, 95.0)

#: (x, y) of each landmark; z is put on the ellipsoid's front (+z) surface.
_LANDMARK_XY = {
    "forehead_center": (0.0, 60.0),
    "glabella": (0.0, 35.0),
    "eye_inner_corner_l": (15.0, 25.0),
    "eye_inner_corner_r": (-15.0, 25.0),
    "eye_outer_corner_l": (45.0, 25.0),
    "eye_outer_corner_r": (-45.0, 25.0),
    "lower_eyelid_l": (30.0, 18.0),
    "lower_eyelid_r": (-30.0, 18.0),
    "eye_pouch_l": (30.0, 12.0),
    "eye_pouch_r": (-30.0, 12.0),
    "cheek_l": (40.0, -5.0),
    "cheek_r": (-40.0, -5.0),
    "nasolabial_l": (22.0, -20.0),
    "nasolabial_r": (-22.0, -20.0),
    "mouth_corner_l": (25.0, -40.0),
    "mouth_corner_r": (-25.0, -40.0),
    "dimple_l": (32.0, -40.0),
    "dimple_r": (-32.0, -40.0),
    "nose_tip": (0.0, 0.0),
    "chin": (0.0, -80.0),
}


def front_point(x: float, y: float) -> np.ndarray:
    a, b, c = SEMI_AXES
    return np.array([x, y, c * np.sqrt(max(0.0, 1.0 - (x / a) ** 2 - (y / b) ** 2))])


@lru_cache(maxsize=4)
def _sphere(subdivisions: int):
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices) * np.array(SEMI_AXES), np.asarray(s.faces)


def ellipsoid_head(subdivisions: int = 6, drop: tuple[str, ...] = ()) -> Face:
    """A closed, outward ellipsoid head (process=False) with the usual landmarks on its front.

    ``drop`` names landmarks to leave out (for the missing-landmark tests).
    """
    v, f = _sphere(subdivisions)
    skin = trimesh.Trimesh(vertices=v.copy(), faces=f.copy(), process=False)
    lm = {k: front_point(*xy) for k, xy in _LANDMARK_XY.items() if k not in drop}
    return Face(skin, lm, source="test-ellipsoid")
