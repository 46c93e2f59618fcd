"""Next-event estimation that picks lights by their estimated contribution, where the camera
looks (``render.emitter_sampling = "contribution"``, :func:`render.scene.emitter_weights`) or
at each shading point (``"local"``, :func:`render.integrator._local_probs`): unbiased against
the uniform choice, the pdf that multiple importance sampling uses the one the choice made,
and the pair still identical outside its difference mask. Russian roulette's ``rr_depth``."""

import numpy as np
import pytest
from _stand_ins import CLOSE_CAMERA, frame, stimulus
from scipy import stats

from fxgen.spec.scene import LightRig
from render.scene import MIN_EMITTER_SHARE, emitter_weights


STUDIO = {
    "lights": [
        {"name": "key", "position": [-450.0, 380.0, 650.0], "target": [0.0, 0.0, 0.0],
         "size_mm": [500.0, 500.0], "radiance": [6.0, 5.8, 5.5]},
        {"name": "rim", "position": [250.0, 420.0, -600.0], "target": [0.0, 0.0, 0.0],
         "size_mm": [300.0, 300.0], "radiance": [5.0, 5.0, 5.0]},
    ],
    "environment": {"kind": "constant", "radiance": [0.06, 0.06, 0.065]},
}


def test01_weights_follow_the_irradiance_each_light_gives_where_the_camera_looks():
    rig = LightRig(**STUDIO)
    w = emitter_weights(rig, (0.0, 0.0, 0.0), facing=(0.0, 0.0, 1.0))
    assert set(w) == {"light_key", "light_rim", "environment"}
    # the key: its luminance x area / d^2 x cos (facing the camera, +z); the rim is behind the
    # subject (nothing it lights faces the camera): 0, raised to the floor; the environment:
    # pi x its luminance
    key = STUDIO["lights"][0]
    d = np.linalg.norm(key["position"])
    raw = {"light_key": (0.2126 * 6.0 + 0.7152 * 5.8 + 0.0722 * 5.5) * 500.0**2 / d**2
           * 650.0 / d,
           "light_rim": 0.0,
           "environment": np.pi * (0.2126 * 0.06 + 0.7152 * 0.06 + 0.0722 * 0.065)}
    mean = sum(raw.values()) / 3
    for k, v in raw.items():
        assert w[k] == pytest.approx(max(v, MIN_EMITTER_SHARE * mean) / mean, rel=1e-9)
    assert w["light_rim"] == pytest.approx(MIN_EMITTER_SHARE)
    assert w["light_key"] > w["environment"] > w["light_rim"] > 0.0
    # with no facing given, the rim counts with its own cos only
    assert emitter_weights(rig, (0.0, 0.0, 0.0))["light_rim"] > w["light_rim"]


def _stim(face, drop_file, emitters, *, spp, sampler="independent", seed=3, res=(48, 48)):
    return stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop_file},),
                    camera=CLOSE_CAMERA, lights={"preset": "studio"}, seed=seed,
                    render={"preset": "stimulus", "resolution": list(res), "spp": spp,
                            "sampler": sampler, "emitter_sampling": emitters,
                            "variance": True})


_ESTIMATES: dict = {}


def _estimate(face, drop_file, emitters, spp):
    """(pixels, variance) of the egg and drop at ``spp`` independent samples (cached)."""
    from render.pair import Renderer, render_estimate
    from render.scene import load_scene

    if (emitters, spp) not in _ESTIMATES:
        stim = _stim(face, drop_file, emitters, spp=spp)
        d = Renderer(stim, pairs=False).scene_dict(frame(stim, face))
        weights = [v["emitter"].get("sampling_weight") for k, v in d.items()
                   if k.startswith("light_")]
        assert (None in weights) == (emitters == "uniform")
        integrator = d["integrator"].get("nested", d["integrator"])  # inside rgbmoment
        assert (integrator.get("emitter_selection") == "local") == (emitters == "local")
        px, var, _ = render_estimate(load_scene(d), stim.settings)
        _ESTIMATES[emitters, spp] = (px[..., :3].astype(np.float64), var.astype(np.float64))
    return _ESTIMATES[emitters, spp]


@pytest.mark.parametrize("emitters", ["contribution", "local"])
@pytest.mark.slow
def test02_weighted_sampling_agrees_with_uniform_in_the_mean(face, drop_file, variant, emitters):
    """The egg and its drop under the studio rig, 256 independent samples per pixel: the
    block means (8 x 8 pixels) of the two images differ by no more than their noise: a
    chi-square test of the blocks' z-scores (from the variance images: each pixel's variance
    over spp), and no block beyond 5 sigma. The weights do change the sampling: the per-sample
    variance on the skin differs between the two."""
    spp = 256
    (a, va), (b, vb) = _estimate(face, drop_file, "uniform", spp), \
        _estimate(face, drop_file, emitters, spp)
    k = 8
    h, w = a.shape[:2]

    def blocks(x):
        return x[: h // k * k, : w // k * k].reshape(h // k, k, w // k, k, -1).mean(axis=(1, 3))

    se2 = (blocks(va) + blocks(vb)) / (spp * k * k)
    lit = se2 > 0
    z = (blocks(a) - blocks(b))[lit] / np.sqrt(se2[lit])
    p = stats.chi2.sf(float(np.sum(z**2)), z.size)
    assert z.size > 50 and p > 1e-3 and np.abs(z).max() < 5.0, (p, np.abs(z).max())
    assert abs(a.mean() - b.mean()) < 0.01 * a.mean()
    assert not np.allclose(va.mean(), vb.mean(), rtol=0.01)


@pytest.mark.parametrize("emitters", ["contribution", "local"])
@pytest.mark.slow
def test03_pair_identical_outside_its_difference_mask(face, drop_file, tmp_path, variant,
                                                      emitters):
    from _stand_ins import read_pair

    from cli.jobs import render_stimulus

    stim = _stim(face, drop_file, emitters, spp=9, sampler="multijitter")
    result = render_stimulus(stim, tmp_path / "pair", pair=True, face=face)
    img_w, img_o, w, _, _, _ = read_pair(result)
    diff = w["diff_mask"] > 0
    assert np.array_equal(img_w[~diff], img_o[~diff])
    assert 10 < w["tear_mask"].sum() and diff.mean() < 0.5


def test04_the_setting_is_kept_out_of_ids_while_uniform():
    from fxgen.spec.scene import RenderSettings

    assert "emitter_sampling" not in RenderSettings().model_dump()
    assert RenderSettings(emitter_sampling="contribution").model_dump()["emitter_sampling"] == \
        "contribution"

    assert "rr_depth" not in RenderSettings().model_dump()
    assert RenderSettings(rr_depth=3).model_dump()["rr_depth"] == 3


def test05_roulette_depth_and_local_selection_reach_the_integrator(variant):
    from fxgen.spec.scene import RenderSettings
    from render.scene import integrator_dict

    d = integrator_dict(RenderSettings(integrator="tearpath", rr_depth=3, emitter_sampling="local"))
    assert d["rr_depth"] == 3 and d["emitter_selection"] == "local"
    d = integrator_dict(RenderSettings(integrator="path", emitter_sampling="local"))
    assert "rr_depth" not in d and "emitter_selection" not in d  # path: contribution weights
    with pytest.raises(ValueError, match="rr_depth"):
        RenderSettings(rr_depth=0)


def _rig_scene(lights, points, normals):
    """A scene of the given rectangle lights, the studio environment and a big diffuse plate,
    and surface interactions at ``points`` with geometric normals ``normals`` on it."""
    import drjit as dr
    import mitsuba as mi

    from render.integrator import _light_table
    from render.scene import light_dicts, load_scene

    rig = LightRig(lights=lights, environment=STUDIO["environment"])
    scene = load_scene({"type": "scene", **light_dicts(rig),
                        "plate": {"type": "sphere", "radius": 1.0e-3}})
    si = dr.zeros(mi.SurfaceInteraction3f, len(points))
    si.p = mi.Point3f(*np.asarray(points, float).T)
    n = mi.Normal3f(*np.asarray(normals, float).T)
    si.n = n
    si.sh_frame = mi.Frame3f(n)
    si.wi = mi.Vector3f(0.0, 0.0, 1.0)  # arrived from the side the normal points to
    return scene, _light_table(scene), si


def test06_local_choice_follows_each_points_irradiance(variant):
    """Two small lights, far from the points: the share above the floor of each is its
    irradiance at the point (L A cos_p cos_l / d^2) over the sum, the environment's pi L; a
    point behind a light's plane never picks it; the shares sum to one."""
    import mitsuba as mi

    from render.integrator import LOCAL_FLOOR, _local_probs

    lights = [{"name": "a", "position": [-3000.0, 0.0, 3000.0], "target": [0.0, 0.0, 0.0],
               "size_mm": [2.0, 2.0], "radiance": [4.0e6, 4.0e6, 4.0e6]},
              {"name": "b", "position": [0.0, 2000.0, 2000.0], "target": [0.0, 0.0, 0.0],
               "size_mm": [2.0, 2.0], "radiance": [1.0e6, 2.0e6, 3.0e6]}]
    points = [[0.0, 0.0, 0.0], [10.0, -5.0, 0.0], [0.0, 2500.0, 2500.0]]  # the last behind b
    normals = [[0.0, 0.0, 1.0], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0]]
    _, table, si = _rig_scene(lights, points, normals)
    assert [row["kind"] for row in table] == ["rect", "rect", "env"]
    probs = np.array([np.asarray(p, float) for p in _local_probs(table, si)])
    assert np.allclose(probs.sum(axis=0), 1.0, atol=1e-6)
    assert probs[1, 2] == 0.0 and probs[0, 2] > 0.0 and probs[2, 2] > 0.0

    env = np.pi * (0.2126 * 0.06 + 0.7152 * 0.06 + 0.0722 * 0.065)
    for k in range(2):
        p, n = np.array(points[k]), np.array(normals[k])
        w = []
        for light in lights:
            d = np.array(light["position"]) - p
            dist = np.linalg.norm(d)
            lum = np.dot([0.2126, 0.7152, 0.0722], light["radiance"])
            # each light looks at the origin, near the points
            cos_l = np.dot(-d / dist, -np.array(light["position"]) / np.linalg.norm(light["position"]))
            assert cos_l > 0.99
            w.append(lum * 4.0 * max(np.dot(n, d / dist), 0.0) * cos_l / dist**2)
        w.append(env)
        expect = (1 - LOCAL_FLOOR) * np.array(w) / sum(w) + LOCAL_FLOOR / 3
        assert np.allclose(probs[:, k], expect, rtol=2e-3, atol=1e-6), (probs[:, k], expect)


def test07_the_mis_pdf_is_the_pdf_the_choice_sampled_with(variant):
    """Next-event samples from :func:`_sample_local` at many points: the pdf
    :func:`_pdf_local` gives for the same direction and emitter (what multiple importance
    sampling weighs a BSDF sample that hits the light by) is the sample's own pdf."""
    import mitsuba as mi

    from render.integrator import _pdf_local, _sample_local

    rng = np.random.default_rng(5)
    n = 2000
    points = rng.uniform(-60.0, 60.0, size=(n, 3))
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    lights = [{k: v for k, v in light.items()} for light in STUDIO["lights"]]
    scene, table, si = _rig_scene(lights, points, normals)
    u = rng.uniform(size=(n, 2))
    ds, weight = _sample_local(scene, table, si, mi.Point2f(*u.T), mi.Bool(True))
    pdf = np.asarray(ds.pdf, float)
    again = np.asarray(_pdf_local(scene, table, si, ds, mi.Bool(True)), float)
    ok = pdf > 0
    assert ok.mean() > 0.5
    assert np.allclose(again[ok], pdf[ok], rtol=1e-4)
    assert np.all(np.isfinite(np.asarray(weight)))
