"""The Cycles side of ``fxgen bench noise`` (:mod:`render.cycles_scene`): each conversion the
same light transport as Mitsuba's (camera, area lights, hair melanin, principled IOR, the hair
curves), the scene description a faithful copy of what fxgen renders, clear errors, and (with
a Python that has Blender's ``bpy`` 4.5, ``$FXGEN_CYCLES_PYTHON``) Cycles rendering the same
picture as Mitsuba, seeds independent and repeatable."""

import json
import math

import numpy as np
import pytest
from _programs import bpy_python
from _stand_ins import CLOSE_CAMERA, frame, stimulus

from fxgen.errors import InputError
from render import cycles_scene as cs


def _stim(face, drop_file, **render):
    return stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop_file},),
                    camera=CLOSE_CAMERA, lights={"preset": "studio"}, seed=1,
                    render={"preset": "stimulus", "resolution": [40, 32], "spp": 4, **render})


def test01_blender_camera_sees_what_mitsuba_sees(variant):
    """A direction Mitsuba's sensor sends through the image's right half and upper half has
    positive x and y in Blender's camera frame, which looks along its -z."""
    import mitsuba as mi

    from fxgen.spec.scene import CameraPreset, RenderSettings
    from render.scene import sensor_dict

    cam = CameraPreset(origin=(120.0, 40.0, 380.0), target=(0.0, 10.0, 60.0), up=(0.0, 1.0, 0.0),
                       fov_deg=20.0)
    d = sensor_dict(cam, RenderSettings(resolution=(64, 48)))
    sensor = mi.load_dict(d)
    m = cs.camera_matrix(np.array(d["to_world"].matrix, float).reshape(4, 4))
    assert np.allclose(m[:3, 3], cam.origin)
    assert np.isclose(np.linalg.det(m[:3, :3]), 1.0)  # a rotation: right-handed, unit axes
    for x, y in ((0.8, 0.5), (0.5, 0.2), (0.9, 0.1)):
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(x, y), mi.Point2f(0.5, 0.5))
        local = m[:3, :3].T @ np.asarray(ray.d, float).ravel()
        assert local[2] < 0  # forward is -z
        # film x to the right, film y down: Blender's +x right, +y up
        assert np.sign(local[0]) == np.sign(x - 0.5) or x == 0.5
        assert np.sign(local[1]) == -np.sign(y - 0.5) or y == 0.5
    # the horizontal angle of view of a 64 x 48 film is the smaller side's 20 degrees scaled
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(0.5, 0.0), mi.Point2f(0.5, 0.5))
    local = m[:3, :3].T @ np.asarray(ray.d, float).ravel()
    assert math.degrees(math.atan2(local[1], -local[2])) == pytest.approx(10.0, abs=0.2)


def test02_area_light_power_and_facing(variant):
    """Cycles' area light of P watts and area A has radiance P / (pi A): P = pi A L. It faces
    (its -z) where Mitsuba's rectangle emits (its +z normal), with the same size."""
    from fxgen.spec.scene import LightRig
    from render.scene import light_dicts

    rig = LightRig(lights=[{"name": "key", "position": [-450.0, 380.0, 650.0],
                            "target": [0.0, 0.0, 0.0], "size_mm": [500.0, 300.0],
                            "radiance": [6.0, 5.8, 5.5]}])
    d = light_dicts(rig)["light_key"]
    a = cs.area_light(np.array(d["to_world"].matrix, float).reshape(4, 4), [6.0, 5.8, 5.5])
    assert a["size"] == pytest.approx([500.0, 300.0])
    assert a["energy_w"] == pytest.approx(math.pi * 500.0 * 300.0 * 6.0)
    assert np.array(a["color"]) * 6.0 == pytest.approx([6.0, 5.8, 5.5])
    m = np.array(a["matrix"])
    emits = -m[:3, 2]
    toward = -np.array([-450.0, 380.0, 650.0]) / np.linalg.norm([-450.0, 380.0, 650.0])
    assert emits @ toward == pytest.approx(1.0, abs=1e-9)
    assert np.isclose(np.linalg.det(m[:3, :3]), 1.0)


def test03_hair_melanin_and_principled_ior():
    """Cycles splits its melanin q = -ln(1 - melanin) by the redness into eumelanin and
    pheomelanin: the round trip gives Mitsuba's concentrations. The principled IOR's normal
    reflectance is Mitsuba's 0.08 x specular."""
    for e, p in ((1.97, 0.35), (6.0, 0.2), (0.3, 0.0)):
        m, r = cs.melanin(e, p)
        q = -math.log(1.0 - m)
        assert q * (1 - r) == pytest.approx(e) and q * r == pytest.approx(p, abs=1e-12)
    for spec in (0.2546648480246427, 0.5, 0.717):
        ior = cs.principled_ior(spec)
        assert ((ior - 1) / (ior + 1)) ** 2 == pytest.approx(0.08 * spec)


def test04_hair_keys_lie_on_the_bspline():
    """The Catmull-Rom keys are points of fxgen's uniform cubic B-spline: its value at every
    segment start, middle and the end, against scipy's B-spline of the same control points."""
    from scipy.interpolate import BSpline

    rng = np.random.default_rng(2)
    counts = np.array([4, 7, 5])
    cp = rng.normal(size=(counts.sum(), 4))
    pts, keys = cs.bspline_keys(cp, counts)
    assert keys.tolist() == [(c - 3) * 2 + 1 for c in counts]
    start = 0
    for c, k, off in zip(counts, keys, np.concatenate([[0], np.cumsum(keys)[:-1]])):
        spline = BSpline(np.arange(c + 4, dtype=float), cp[start:start + c], 3)
        t = 3.0 + np.arange(k) / 2.0  # segment i spans knots [3 + i, 4 + i]
        assert np.allclose(pts[off:off + k], spline(t), atol=1e-12)
        start += c
    with pytest.raises(ValueError, match="3 control points"):
        cs.bspline_keys(cp[:3], np.array([3]))


def test05_the_description_is_what_fxgen_renders(face, drop_file, variant, tmp_path):
    """Every mesh of the image, with its vertices, faces, normals and attributes as fxgen
    hands them to Mitsuba, its BSDF dict with arrays moved aside; the tear see-through for
    tearpath's shadow rays and the skin not; lights, camera and bounces; all finite."""
    from render.pair import Renderer

    stim = _stim(face, drop_file)
    r = Renderer(stim, pairs=False)
    fr = frame(stim, face)
    out = cs.write_cycles_scene(tmp_path / "c", r, fr)
    scene = json.loads((out / "scene.json").read_text())
    arrays = np.load(out / "arrays.npz")
    specs = r.shape_specs(fr, with_tear=True)
    assert [m["name"] for m in scene["meshes"]] == [s.key for s in specs]
    for m, s in zip(scene["meshes"], specs):
        assert np.array_equal(arrays[m["vertices"]], np.asarray(s.vertices, np.float32))
        assert np.array_equal(arrays[m["faces"]], np.asarray(s.faces, np.int32))
        for k, v in (s.attributes or {}).items():
            assert np.array_equal(arrays[m["attributes"][k]], np.asarray(v, np.float32))
        assert m["bsdf"]["type"] == s.bsdf["type"]
    see = {m["name"]: m["see_through"] for m in scene["meshes"]}
    assert see["skin"] is False and see["tear_drop"] is True
    assert scene["integrator"] == {"max_bounces": stim.settings.max_depth - 1,
                                   "see_through_shadows": True,
                                   "shadow_ior": pytest.approx(1.333, abs=1e-3)}
    assert len(scene["lights"]) == len(stim.lights.lights)
    assert scene["film"] == {"width": 40, "height": 32, "transparent": True}
    assert scene["camera"]["sensor_fit"] == "VERTICAL"  # the smaller side: the height
    for key in arrays.files:
        a = arrays[key]
        assert a.dtype.kind != "f" or np.all(np.isfinite(a)), key


def test06_clear_errors(face, drop_file, variant, tmp_path, monkeypatch):
    from render.pair import Renderer

    stim = _stim(face, drop_file, rfilter="gaussian")
    with pytest.raises(InputError, match="render.rfilter.*box"):
        cs.cycles_scene(Renderer(stim, pairs=False), frame(stim, face))
    with pytest.raises(InputError, match=r"skin\.bsdf.*'conductor'"):
        cs._plain({"type": "conductor"}, cs._Arrays(), "skin.bsdf")
    monkeypatch.delenv(cs.PYTHON_ENV, raising=False)
    exe, why = cs.find_python(str(tmp_path / "no-python"))
    assert exe is None and "no-python (not found)" in why and cs.PYTHON_ENV in why
    assert "pip install 'bpy==4.5.*'" in why


def test07_cycles_renders_the_same_picture(face, drop_file, variant, tmp_path):
    """Cycles' image of the egg and its drop against Mitsuba's: the same mean brightness on
    the subject (within 5 %) and the same picture (8 x 8 block means correlated above 0.97: a
    mirrored or upside-down camera, a light on the wrong side would fail); two seeds give
    different noise, the same seed the same pixels."""
    from render.pair import Renderer

    python = bpy_python()
    stim = _stim(face, drop_file, spp=64)
    r = Renderer(stim, pairs=False)
    fr = frame(stim, face)
    out = cs.write_cycles_scene(tmp_path / "c", r, fr)
    jobs = [{"spp": 64, "seed": s, "out": str(tmp_path / f"{k}.exr")}
            for k, s in enumerate((1, 2, 1))]
    done = cs.render_cycles(python, out, jobs)
    assert [j["seed"] for j in done] == [1, 2, 1] and all(j["seconds"] > 0 for j in done)
    from cli.bench_noise import read_render

    a, b, c = (read_render(j["out"]) for j in done)
    assert np.array_equal(a, c) and not np.array_equal(a, b)
    mi_img = r.render(fr, with_tear=True).rgba
    assert a.shape == mi_img.shape
    lum = lambda x: x[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    subject = (mi_img[..., 3] > 0.99) & (a[..., 3] > 0.99)
    assert subject.mean() > 0.3
    la, lm = lum(a), lum(mi_img)
    assert la[subject].mean() == pytest.approx(lm[subject].mean(), rel=0.05)
    blocks = lambda x: x.reshape(4, 8, 5, 8).mean(axis=(1, 3)).ravel()
    assert np.corrcoef(blocks(la), blocks(lm))[0, 1] > 0.97
