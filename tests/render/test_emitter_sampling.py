"""Next-event estimation that picks lights by their estimated contribution
(``render.emitter_sampling = "contribution"``, :func:`render.scene.emitter_weights`):
unbiased against the uniform choice, the same weights for both images of a pair, and the
pair still identical outside its difference mask."""

import numpy as np
import pytest
from scipy import stats

from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, frame, stimulus, write_mesh
from fxgen.spec.scene import LightRig
from render.scene import MIN_EMITTER_SHARE, emitter_weights


@pytest.fixture(scope="module")
def face():
    return egg(4)


@pytest.fixture(scope="module")
def drop_file(face, tmp_path_factory):
    return write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path_factory.mktemp("tears") / "drop.ply")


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


def test02_contribution_sampling_agrees_with_uniform_in_the_mean(face, drop_file, variant):
    """The egg and its drop under the studio rig, 256 independent samples per pixel: the
    block means (8 x 8 pixels) of the two images differ by no more than their noise: a
    chi-square test of the blocks' z-scores (from the variance images: each pixel's variance
    over spp), and no block beyond 5 sigma. The weights do change the sampling: the per-sample
    variance on the skin differs between the two."""
    from render.pair import Renderer, render_estimate
    from render.scene import load_scene

    spp = 256
    out = {}
    for emitters in ("uniform", "contribution"):
        stim = _stim(face, drop_file, emitters, spp=spp)
        d = Renderer(stim, pairs=False).scene_dict(frame(stim, face))
        weights = [v["emitter"].get("sampling_weight") for k, v in d.items()
                   if k.startswith("light_")]
        assert (None in weights) == (emitters == "uniform")
        px, var, _ = render_estimate(load_scene(d), stim.settings)
        out[emitters] = (px[..., :3].astype(np.float64), var.astype(np.float64))
    (a, va), (b, vb) = out["uniform"], out["contribution"]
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


def test03_pair_identical_outside_its_difference_mask(face, drop_file, tmp_path, variant):
    from _stand_ins import read_pair
    from cli.jobs import render_stimulus

    stim = _stim(face, drop_file, "contribution", spp=9, sampler="multijitter")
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
