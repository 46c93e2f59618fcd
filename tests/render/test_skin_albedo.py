"""Per-vertex skin albedo: brows and lips reach the skin BSDF as a mesh attribute."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "fxgen"))
from _tear_faces import ellipsoid_head  # noqa: E402

from render import materials, scene  # noqa: E402


def test01_albedo_map_blends_toward_hair_and_tints_lips():
    base = materials.skin_albedo(0.3)
    out = materials.skin_albedo_map(0.3, brow=np.array([0.0, 1.0, 0.0]), lip=np.array([0.0, 0.0, 1.0]))
    assert out[0] == pytest.approx(base, rel=1e-6)
    c = materials.BROW_COVERAGE
    assert out[1] == pytest.approx(base * (1 - c) + c * np.array(materials.BROW_HAIR_ALBEDO), rel=1e-5)
    assert out[2] == pytest.approx(base * np.array(materials.LIP_TINT), rel=1e-5)
    assert out[2][0] / out[2][1] > base[0] / base[1]  # lips are redder than skin


def test02_shape_specs_carry_the_albedo_attribute_for_a_landmarked_face():
    face = ellipsoid_head(4)
    skin = scene.shape_specs(face)[0]
    albedo = skin.attributes[materials.ALBEDO_ATTRIBUTE]
    assert albedo.shape == (len(face.skin.vertices), 3)
    assert skin.bsdf["base_color"] == {"type": "mesh_attribute", "name": materials.ALBEDO_ATTRIBUTE, "scale": 1.0}
    wet = scene.shape_specs(face, wetness=np.zeros(len(face.skin.vertices)))[0]
    damp = wet.bsdf["bsdf_0"]["bsdf_1"]  # dry -> damp by wetness, in air
    assert damp["base_color"]["scale"] == pytest.approx(materials.damp_skin_factor(face.skin_tone).mean())
    under = wet.bsdf["bsdf_1"]  # under a water shell: the immersed albedo, per vertex
    immersed = materials.ALBEDO_ATTRIBUTE + materials.IMMERSED_SUFFIX
    assert under["base_color"] == {"type": "mesh_attribute", "name": immersed}
    assert wet.attributes[immersed] == pytest.approx(materials.immersed_skin_albedo(albedo))
    bare = ellipsoid_head(4, drop=("eye_outer_corner_l", "mouth_corner_l"))
    assert scene.shape_specs(bare)[0].attributes is None


def test03_brows_and_lips_render_where_the_landmarks_put_them(variant, tmp_path):
    """Same face and seed with and without the maps: pixels get darker at the brow band and
    the lips, nowhere else by much."""
    sys.path.insert(0, str(Path(__file__).parent))
    from _stand_ins import preview
    from outputs import images

    def lum(face, out):
        views = preview(face, out, views=("frontal",), resolution=(96, 96), spp=16)
        c, _ = images.read_exr(views[0]["exr"])
        return 0.2126 * c["R"] + 0.7152 * c["G"] + 0.0722 * c["B"]

    face = ellipsoid_head(5)
    bare = ellipsoid_head(5, drop=("eye_outer_corner_l", "eye_outer_corner_r", "mouth_corner_l"))
    with_maps, without = lum(face, tmp_path / "a"), lum(bare, tmp_path / "b")
    darker = with_maps < 0.88 * without  # the lips are about 20 % darker, the brows far more
    rows = np.flatnonzero(darker.any(axis=1))
    # frontal camera: 750 mm away, 23 degree fov, looking at y = -12; brows near y = +42 mm,
    # lips near y = -40 mm -> image rows about 31 and 57 of 96.
    row_of = lambda y: 48 - (y + 12) * 48 / (750 * np.tan(np.radians(11.5)))  # noqa: E731
    assert np.any(np.abs(rows - row_of(42)) < 6) and np.any(np.abs(rows - row_of(-40)) < 6)
    assert np.all((np.abs(rows - row_of(42)) < 8) | (np.abs(rows - row_of(-40)) < 8))
