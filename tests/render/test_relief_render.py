"""The skin's fine relief and redness in the scene: the normal map wraps whatever skin BSDF
there is (dry or the wet blend), other faces keep their look, redness 0 renders the same bits,
and the exported scene carries the normal map."""

import sys
from pathlib import Path

import numpy as np
import pytest
from _stand_ins import stimulus

from fxgen.spec.face import REDNESS_REGIONS
from render import materials

sys.path.insert(0, str(Path(__file__).parents[1] / "fxgen"))
from _tear_faces import ellipsoid_head


@pytest.fixture(scope="module")
def ict():
    from fxgen.face.ict import ict_head

    return ict_head(seed=3, hair=())


def _find(d, kind):
    if isinstance(d, dict):
        if d.get("type") == kind:
            return d
        for v in d.values():
            hit = _find(v, kind)
            if hit is not None:
                return hit
    return None


@pytest.mark.slow
def test01_relief_wraps_the_skin_bsdf_dry_and_wet(ict):
    from render.scene import shape_specs

    skin = shape_specs(ict)[0]
    assert skin.uv is not None and skin.uv.shape == (len(ict.skin.vertices), 2)
    nm = _find(skin.bsdf, "normalmap")
    assert nm is not None and nm["normalmap"]["wrap_mode"] == "repeat" and nm["normalmap"]["raw"]
    data = nm["normalmap"]["data"]
    assert data.min() >= 0.0 and data.max() <= 1.0  # (n + 1) / 2
    assert skin.attributes[materials.RELIEF_ATTRIBUTE].shape == (len(ict.skin.vertices),)
    wet = shape_specs(ict, wetness=np.zeros(len(ict.skin.vertices)))[0]
    inner = _find(wet.bsdf, "normalmap")["bsdf"]
    wet_bsdf, _ = materials.skin_material(ict.skin_tone, wet=True,
                                          albedo_attribute=materials.ALBEDO_ATTRIBUTE)
    assert inner == wet_bsdf  # whatever the wet skin is, wrapped as it is
    off = shape_specs(ict, skin_relief=0.0)[0]
    assert _find(off.bsdf, "normalmap") is None and off.uv is None


def test02_other_faces_keep_their_skin():
    from render.scene import shape_specs

    face = ellipsoid_head(4)
    skin = shape_specs(face)[0]
    bsdf, _ = materials.skin_material(face.skin_tone, albedo_attribute=materials.ALBEDO_ATTRIBUTE)
    assert skin.bsdf == bsdf and skin.uv is None
    assert set(skin.attributes) == {materials.ALBEDO_ATTRIBUTE}


def _eye_image(face, res=48, spp=4, **kw):
    from render.pair import render_image
    from render.scene import build_shapes, load_scene, scene_dict, shape_specs

    stim = stimulus(face, camera={"preset": "eye_closeup_l"},
                    render={"preset": "preview", "resolution": [res, res], "spp": spp})
    specs = shape_specs(face, **kw)
    sc = load_scene(scene_dict(stim.camera, stim.lights, stim.settings, build_shapes(specs)))
    return render_image(sc, stim.settings)[0]


@pytest.mark.render
@pytest.mark.slow
def test03_redness_zero_renders_the_same_bits(ict, variant):
    from fxgen.face.ict import ict_head

    zero = ict_head(seed=3, hair=(), redness=dict.fromkeys(REDNESS_REGIONS, 0.0))
    a, b = _eye_image(ict), _eye_image(zero)
    assert np.isfinite(a).all() and np.array_equal(a, b)


@pytest.mark.render
@pytest.mark.slow
def test04_relief_and_wet_skin_render_finite_and_relief_shows_up_close(ict, variant):
    wet = _eye_image(ict, wetness=np.full(len(ict.skin.vertices), 0.5, np.float32))
    assert np.isfinite(wet).all() and wet[..., 3].min() > 0.99
    flat = _eye_image(ict, skin_relief=0.0)
    rough = _eye_image(ict)
    assert not np.array_equal(flat, rough)
    assert abs(rough[..., :3].mean() / flat[..., :3].mean() - 1.0) < 0.05  # a texture, not a tint


@pytest.mark.render
def test05_export_writes_the_normal_map(ict, variant, tmp_path):
    import mitsuba as mi

    from render.export import scene_files
    from render.scene import scene_dict, shape_specs

    stim = stimulus(ict, render={"preset": "preview", "resolution": [8, 8], "spp": 1})
    skin = shape_specs(ict)[:1]
    files, _ = scene_files(scene_dict(stim.camera, stim.lights, stim.settings, {}), skin)
    tex = [k for k in files if k.startswith("textures/") and "normalmap" in k]
    assert len(tex) == 1 and tex[0] in files["scene.xml"].decode()
    for rel, data in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(data)
    sc = mi.load_file(str(tmp_path / "scene.xml"))
    assert all(s.has_vertex_texcoords() for s in sc.shapes())
