"""Eyebrow and lip maps follow the landmarks of any face; densities stay in [0, 1]."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _tear_faces import ellipsoid_head  # noqa: E402

from fxgen.face.appearance import brow_density, lip_density  # noqa: E402


def _nearest(face, point):
    return int(np.argmin(np.linalg.norm(face.skin.vertices - point, axis=1)))


def test01_brows_sit_above_the_eyes_and_nowhere_else():
    face = ellipsoid_head(6)
    brow = brow_density(face)
    assert brow.shape == (len(face.skin.vertices),)
    assert brow.min() >= 0.0 and brow.max() <= 1.0
    v = face.skin.vertices
    for side in "lr":
        inner, outer = face.landmarks[f"eye_inner_corner_{side}"], face.landmarks[f"eye_outer_corner_{side}"]
        mid = 0.5 * (inner + outer)
        above = _nearest(face, mid + [0.0, 17.0, 0.0])
        assert brow[above] > 0.5
        assert brow[_nearest(face, mid)] == 0.0  # not on the eye line
    for name in ("nose_tip", "chin", "cheek_l", "mouth_corner_r"):
        assert brow[_nearest(face, face.landmarks[name])] == 0.0
    assert np.all(brow[v[:, 2] < 0] == 0.0)  # never on the back of the head


def test02_lips_between_the_mouth_corners_only():
    face = ellipsoid_head(6)
    lip = lip_density(face)
    centre = 0.5 * (face.landmarks["mouth_corner_l"] + face.landmarks["mouth_corner_r"])
    assert lip[_nearest(face, centre + [0.0, 3.0, 0.0])] == 1.0
    assert lip[_nearest(face, centre - [0.0, 4.0, 0.0])] == 1.0
    for name in ("nose_tip", "chin", "cheek_l", "dimple_r"):
        assert lip[_nearest(face, face.landmarks[name])] == 0.0


def test03_faces_without_the_landmarks_get_no_map():
    face = ellipsoid_head(4, drop=("eye_outer_corner_l", "mouth_corner_r"))
    assert brow_density(face) is None and lip_density(face) is None


def test04_brow_texture_is_seeded():
    face = ellipsoid_head(6)
    a, b, c = brow_density(face, seed=0), brow_density(face, seed=0), brow_density(face, seed=1)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test05_the_maps_stay_on_the_skin_as_it_moves():
    """Brows and lips are painted on the rest face: a moved face (an expression, a frame of an
    animation) carries the same values on the same vertices, so they neither slide nor flicker."""
    face = ellipsoid_head(6)
    v = np.asarray(face.skin.vertices)
    moved = face.with_skin_vertices(v + np.sin(v / 7.0) * 2.0)
    assert lip_density(moved) is lip_density(face)
    assert brow_density(moved) is brow_density(face)
