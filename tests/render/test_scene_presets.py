"""Scene dicts for every preset (new ones too), the environment rig and HDR envmaps."""

import numpy as np
import pytest

from _stand_ins import egg
from fxgen.errors import InputError
from fxgen.spec import scene as presets
from fxgen.spec._base import preset_names
from render import scene


def test01_every_camera_light_render_preset_builds_a_scene_dict(variant):
    face = egg(2)
    shapes = scene.build_shapes(scene.shape_specs(face))
    for cam_name in preset_names("cameras"):
        for rig_name in preset_names("lights"):
            for set_name in preset_names("render"):
                cam = presets.load_preset("cameras", cam_name)
                rig = presets.load_preset("lights", rig_name)
                cfg = presets.load_preset("render", set_name)
                d = scene.scene_dict(cam, rig, cfg, shapes)
                assert d["integrator"]["type"] == cfg.integrator
                assert d["sensor"]["film"]["width"] == cfg.resolution[0]
                assert d["sensor"]["film"]["rfilter"]["type"] == cfg.rfilter
                assert d["skin"] is shapes["skin"]
    assert {"eye_closeup_l", "frontal", "three_quarter"} <= set(preset_names("cameras"))
    assert {"environment", "studio"} <= set(preset_names("lights"))
    assert {"stimulus", "subsurface", "draft"} <= set(preset_names("render"))


def test02_environment_rig_has_a_dome_and_a_sky_panel(variant):
    lights = scene.light_dicts(presets.load_preset("lights", "environment"))
    assert lights["environment"]["type"] == "constant" and "light_sky" in lights


def test03_a_real_exr_envmap_loads_and_lights_the_scene(tmp_path, variant):
    from outputs import images
    from render.pair import render_image

    from _stand_ins import stimulus

    h, w = 16, 32
    sky = np.zeros((h, w), np.float32)
    sky[: h // 2] = 2.0  # bright upper hemisphere
    images.write_exr(tmp_path / "sky.exr", {"R": sky, "G": sky, "B": sky * 1.1})
    face = egg(2)
    spec = {"camera": {"preset": "frontal"}, "render": {"resolution": [16, 16], "spp": 4},
            "lights": {"lights": [], "environment": {"kind": "envmap", "filename": str(tmp_path / "sky.exr"),
                                                     "scale": 1.5}}}
    stim = stimulus(face, **spec)
    assert stim.lights.environment.filename == str(tmp_path / "sky.exr")
    lights = scene.light_dicts(stim.lights)
    assert lights["environment"]["filename"] == str(tmp_path / "sky.exr")
    d = scene.scene_dict(stim.camera, stim.lights, stim.settings,
                         scene.build_shapes(scene.shape_specs(face)))
    img, _ = render_image(scene.load_scene(d), stim.settings)
    assert np.all(np.isfinite(img)) and img[8, 8, :3].mean() > 0
    # A missing map, and a PNG renamed .exr, are refused before anything renders.
    spec["lights"]["environment"]["filename"] = str(tmp_path / "nope.exr")
    with pytest.raises(InputError, match="lights.environment.filename.*nope.exr does not exist"):
        stimulus(face, **spec)
    images.write_png(tmp_path / "fake.exr", np.full((4, 4, 3), 0.5))
    spec["lights"]["environment"]["filename"] = str(tmp_path / "fake.exr")
    with pytest.raises(InputError, match="fake.exr is not an OpenEXR or Radiance HDR image"):
        stimulus(face, **spec)


def test04_shape_specs_wet_dry_subsurface_and_absorbing_tears(variant):
    face = egg(2)
    dry = scene.shape_specs(face)
    assert dry[0].bsdf["type"] == "principled" and dry[0].attributes is None
    wet0 = scene.shape_specs(face, wet=True)
    assert wet0[0].bsdf["type"] == "blendbsdf" and not wet0[0].attributes["vertex_wetness"].any()
    sub = scene.shape_specs(face, skin_model="subsurface")
    assert sub[0].bsdf["type"] == "roughdielectric" and sub[0].bsdf["int_ior"] == pytest.approx(1.4)
    assert sub[0].interior["type"] == "homogeneous"
    import trimesh

    tear = trimesh.creation.icosphere(1, radius=2.0)
    t = scene.shape_specs(face, tears=[("a.b", tear)], tear_absorption=(0.01, 0.005, 0.002))
    assert t[1].key == "tear_a_b" and t[1].bsdf == {"type": "dielectric", "int_ior": 1.333, "ext_ior": 1.0}
    assert t[1].interior["albedo"]["value"] == [0.0, 0.0, 0.0]
    with pytest.raises(InputError, match="unknown skin model 'wax'.*principled, subsurface"):
        scene.shape_specs(face, skin_model="wax")
