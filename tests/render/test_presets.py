"""Presets: every shipped one loads and builds a scene dict; bad ones name file and key."""

import pytest

from fxgen.errors import InputError
from fxgen.spec import scene as presets
from fxgen.spec._base import load_model, preset_names
from render import scene


@pytest.mark.parametrize("kind", sorted(presets.PRESET_KINDS))
def test01_every_shipped_preset_validates(kind):
    names = preset_names(kind)
    assert names
    for name in names:
        assert isinstance(presets.load_preset(kind, name), presets.PRESET_KINDS[kind])


def test02_unknown_preset_lists_valid():
    with pytest.raises(InputError, match="unknown camera preset 'side'.*frontal.*three_quarter"):
        presets.load_preset("cameras", "side")


def test03_typo_key_names_file_and_key(tmp_path):
    bad = tmp_path / "cam.toml"
    bad.write_text("origin=[0,0,700]\ntarget=[0,0,0]\nfov_dg=20\n")
    with pytest.raises(InputError) as err:
        load_model(bad, presets.CameraPreset)
    text = str(err.value)
    assert str(bad) in text and "fov_dg" in text and "unknown key" in text and "fov_deg" in text


def test04_non_positive_resolution_and_spp_are_rejected(tmp_path):
    for body, key in (("resolution=[0, 64]", "resolution"), ("spp=0", "spp")):
        f = tmp_path / "r.toml"
        f.write_text(body + "\n")
        with pytest.raises(InputError, match=key):
            load_model(f, presets.RenderSettings)


def test05_broken_toml_names_file(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("resolution = [64,\n")
    with pytest.raises(InputError, match="x.toml: not valid TOML"):
        load_model(f, presets.RenderSettings)


def test06_scene_dicts_for_each_preset(variant):
    settings = presets.load_preset("render", "preview")
    rig = presets.load_preset("lights", "studio")
    for name in preset_names("cameras"):
        cam = presets.load_preset("cameras", name)
        d = scene.scene_dict(cam, rig, settings, {})
        assert d["sensor"]["fov"] == cam.fov_deg
        assert d["sensor"]["film"]["width"] == settings.resolution[0]
        assert d["sensor"]["sampler"]["sample_count"] == settings.spp
        assert {f"light_{l.name}" for l in rig.lights} <= set(d)
        kind = "path" if variant.startswith("scalar") else "tearpath"  # tearpath needs JIT
        assert d["integrator"] == {"type": kind, "max_depth": settings.max_depth, "hide_emitters": True}
        # The camera looks from its origin toward the target.
        m = d["sensor"]["to_world"].matrix
        assert [float(m[i][3]) for i in range(3)] == pytest.approx(list(cam.origin))


def test07_rectangle_lights_face_their_target(variant):
    import numpy as np

    rig = presets.load_preset("lights", "studio")
    lights = scene.light_dicts(rig)
    for light in rig.lights:
        m = np.array(lights[f"light_{light.name}"]["to_world"].matrix)
        normal = m[:3, 2] / np.linalg.norm(m[:3, 2])
        to_target = np.subtract(light.target, light.position)
        assert normal @ to_target / np.linalg.norm(to_target) == pytest.approx(1.0)
        assert np.linalg.norm(m[:3, 0]) == pytest.approx(light.size_mm[0] / 2)


def test08_limits_are_checked_before_anything_is_allocated():
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="more than 4294967295"):
        presets.RenderSettings(resolution=(100000, 100000))
    with pytest.raises(ValidationError, match="less than or equal to 4294967295"):
        presets.RenderSettings(spp=10**12, sampler="independent")
    with pytest.raises(ValidationError, match="square sample count"):
        presets.RenderSettings(spp=8)
    gib = 2**30
    with pytest.raises(InputError, match=r"render.resolution.*8192 x 8192.*25.0 GiB.*80% of.*24.0 GiB"):
        presets.check_film_memory(presets.RenderSettings(resolution=(8192, 8192)), memory=24 * gib)
    presets.check_film_memory(presets.RenderSettings(resolution=(4096, 4096)), memory=24 * gib)


def test09_emitters_load_in_declared_order_every_time(variant, egg_face):
    """Emitter order decides which light a random number picks: it must never vary."""
    settings = presets.RenderSettings(resolution=(8, 8), spp=1)
    rig = presets.load_preset("lights", "studio")
    cam = presets.load_preset("cameras", "frontal")
    expected = [tuple(l.position) for l in rig.lights]
    for _ in range(20):
        shapes = scene.build_shapes(scene.shape_specs(egg_face))
        sc = scene.load_scene(scene.scene_dict(cam, rig, settings, shapes))
        centres = [e.get_shape().bbox().center() for e in sc.emitters() if e.get_shape() is not None]
        assert [tuple(round(float(c[i]), 3) for i in range(3)) for c in centres] == expected
