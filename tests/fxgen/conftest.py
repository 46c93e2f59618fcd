"""Test faces for the layer, expression and animation tests.

A sphere of radius 90 mm and an ellipsoid (radii 75, 110, 95 mm), both finely subdivided
icospheres (mirror-symmetric about x = 0), with the standard landmarks placed by azimuth
(towards the subject's left, +x) and elevation on the front (+z) of the surface.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from fxgen.face.model import Face, Part

#: Landmark directions as (azimuth, elevation) in degrees; azimuth > 0 is the subject's left.
LANDMARK_ANGLES: dict[str, tuple[float, float]] = {
    "forehead_center": (0.0, 35.0),
    "glabella": (0.0, 15.0),
    "eye_inner_corner_l": (10.0, 5.0),
    "eye_inner_corner_r": (-10.0, 5.0),
    "eye_outer_corner_l": (28.0, 5.0),
    "eye_outer_corner_r": (-28.0, 5.0),
    "lower_eyelid_l": (19.0, 0.0),
    "lower_eyelid_r": (-19.0, 0.0),
    "eye_pouch_l": (19.0, -6.0),
    "eye_pouch_r": (-19.0, -6.0),
    "cheek_l": (30.0, -20.0),
    "cheek_r": (-30.0, -20.0),
    "nasolabial_l": (15.0, -25.0),
    "nasolabial_r": (-15.0, -25.0),
    "mouth_corner_l": (14.0, -35.0),
    "mouth_corner_r": (-14.0, -35.0),
    "dimple_l": (24.0, -33.0),
    "dimple_r": (-24.0, -33.0),
    "nose_tip": (0.0, -12.0),
    "chin": (0.0, -55.0),
}

SPHERE_RADIUS = 90.0
ELLIPSOID_RADII = (75.0, 110.0, 95.0)


def direction(az_deg: float, el_deg: float) -> np.ndarray:
    az, el = np.deg2rad(az_deg), np.deg2rad(el_deg)
    return np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])


def make_face(radii=(SPHERE_RADIUS,) * 3, subdivisions: int = 6, with_eyes: bool = False,
              source: str = "test-sphere") -> Face:
    """An icosphere scaled to ``radii`` with the standard landmarks on it."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    radii = np.asarray(radii, dtype=np.float64)
    skin = trimesh.Trimesh(np.asarray(ico.vertices) * radii, np.asarray(ico.faces), process=False)
    landmarks = {}
    for name, (az, el) in LANDMARK_ANGLES.items():
        d = direction(az, el)
        landmarks[name] = d / np.sqrt(np.sum((d / radii) ** 2))  # on the ellipsoid
    parts = {}
    if with_eyes:
        for side, sign in (("l", 1.0), ("r", -1.0)):
            c = (landmarks[f"eye_inner_corner_{side}"] + landmarks[f"eye_outer_corner_{side}"]) / 2
            eye = trimesh.creation.icosphere(subdivisions=2, radius=12.0)
            eye.apply_translation(c - np.array([0.0, 0.0, 10.0]))
            parts[f"eye_{side}.sclera"] = Part(eye, "sclera")
    return Face(skin, landmarks, parts, source=source)


@pytest.fixture(scope="session")
def sphere_face() -> Face:
    """Sphere of radius 90 mm, 40962 vertices (edges about 1.5 mm)."""
    return make_face(subdivisions=6)


@pytest.fixture(scope="session")
def fine_sphere_face() -> Face:
    """Sphere of radius 90 mm, 163842 vertices (edges about 0.75 mm), with eye parts."""
    return make_face(subdivisions=7, with_eyes=True)


@pytest.fixture(scope="session")
def ellipsoid_face() -> Face:
    """Ellipsoid with radii 75, 110, 95 mm, 40962 vertices."""
    return make_face(ELLIPSOID_RADII, subdivisions=6, source="test-ellipsoid")


@pytest.fixture(scope="session")
def ellipsoid_cm_files(tmp_path_factory):
    """The ellipsoid written in centimetres (PLY) with a landmarks JSON in cm."""
    face = make_face(ELLIPSOID_RADII, subdivisions=6)
    folder = tmp_path_factory.mktemp("cm-face")
    mesh_path = folder / "ellipsoid_cm.ply"
    cm = trimesh.Trimesh(np.asarray(face.skin.vertices) / 10.0, face.skin.faces, process=False)
    mesh_path.write_bytes(trimesh.exchange.ply.export_ply(cm, encoding="binary"))
    lm_path = folder / "ellipsoid_cm.landmarks.json"
    lm_path.write_text(json.dumps({
        "units": "cm",
        "points": {k: (np.asarray(v) / 10.0).tolist() for k, v in face.landmarks.items()},
    }))
    return mesh_path, lm_path


@pytest.fixture(scope="session")
def face_factory():
    """:func:`make_face`, for tests that need a face of their own."""
    return make_face
