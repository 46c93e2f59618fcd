"""The ``tearpath`` integrator: ``path`` where there is no water, far less noise under it."""

import numpy as np
import pytest

from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, film, read_pair, render_frame, stimulus, write_mesh
from cli.jobs import render_stimulus
from fxgen.constants import LUMA_REC709
from render.masks import primary_aovs, tear_shapes_of

LUMA = np.array(LUMA_REC709)


@pytest.fixture(scope="module")
def face():
    return egg(5)


def _film_stim(face, tmp_path, integrator, spp, resolution=32):
    path = write_mesh(film(face, [0.0, 0.0, 90.0], 15.0, top=0.2, bottom=0.05), tmp_path / "film.ply")
    return stimulus(face, tears=({"kind": "mesh", "name": "film", "path": path},),
                    camera=dict(CLOSE_CAMERA, fov_deg=5.0),
                    render={"resolution": [resolution] * 2, "spp": spp, "integrator": integrator})


def test01_without_water_it_renders_what_path_renders(face, variant):
    """No tear, no cornea: block means of the two integrators agree within 5 sigma."""
    out = {}
    for integrator in ("path", "tearpath"):
        stim = stimulus(face, camera=CLOSE_CAMERA, render={"resolution": [48, 48], "spp": 64,
                                                            "integrator": integrator})
        out[integrator] = render_frame(stim, face)[0][..., :3] @ LUMA
    d = (out["path"] - out["tearpath"]).reshape(6, 8, 6, 8).transpose(0, 2, 1, 3).reshape(36, 64)
    sigma = d.std(axis=1) / np.sqrt(64) + 1e-6
    assert np.all(np.abs(d.mean(axis=1)) < 5 * sigma)
    assert abs(out["path"].mean() / out["tearpath"].mean() - 1.0) < 0.01


@pytest.mark.slow
def test02_skin_under_a_film_far_less_noisy_and_as_bright(face, tmp_path, variant):
    """A 0.25 mm film on lit skin, 32x32: the noise under it (half the difference of two
    seeds) at 36 spp is under a third of ``path``'s, and its mean brightness is within 5 % of
    ``path`` at 1600 spp (the converged answer for this flat slab)."""
    noise, mean = {}, {}
    for integrator in ("path", "tearpath"):
        stim = _film_stim(face, tmp_path, integrator, 36)
        a, sc = render_frame(stim, face, seed=1)
        b, _ = render_frame(stim, face, seed=2)
        cover = primary_aovs(sc, tear_shapes_of(sc)).tear_mask >= 1.0
        ya, yb = a[..., :3] @ LUMA, b[..., :3] @ LUMA
        noise[integrator] = float(np.std((ya - yb)[cover]) / np.sqrt(2))
        mean[integrator] = float(ya[cover].mean())
        assert cover.sum() > 600 and np.all(np.isfinite(a))
    ref, sc = render_frame(_film_stim(face, tmp_path, "path", 1600), face)
    cover = primary_aovs(sc, tear_shapes_of(sc)).tear_mask >= 1.0
    ref_mean = float((ref[..., :3] @ LUMA)[cover].mean())
    assert noise["tearpath"] < noise["path"] / 3, noise
    assert abs(mean["tearpath"] / ref_mean - 1.0) < 0.05, (mean, ref_mean)


def test03_pairs_stay_bit_identical_outside_the_difference_mask(face, tmp_path, variant):
    drop = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "drop.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop},), camera=CLOSE_CAMERA,
                    render={"resolution": [64, 64], "spp": 16, "integrator": "tearpath"})
    result = render_stimulus(stim, tmp_path / "pair", pair=True, face=face)
    img_w, img_o, w, _, _, _ = read_pair(result)
    diff = w["diff_mask"] > 0
    assert np.array_equal(img_w[~diff], img_o[~diff])
    assert 0 < diff.mean() < 0.15 and np.all(diff[w["tear_mask"] > 0.5])


def test04_scalar_variants_fall_back_to_path(monkeypatch):
    import render.integrator as ti

    monkeypatch.setattr(ti.mi, "variant", lambda: "scalar_rgb")
    assert ti.resolve_integrator("tearpath") == "path"
    assert ti.resolve_integrator("volpath") == "volpath"


def test05_each_render_traces_every_loop_body_once(face, tmp_path, variant, capfd):
    """drjit traces a loop's body a second time when the state holds variables the body never
    changes (to drop them): the integrator keeps its loops free of them, so no loop of a
    stimulus render (the path, its shadow rays, the mask cells, the centre ray) is re-recorded;
    drjit says so in its debug log."""
    import drjit as dr

    from fxgen.frames import FrameSource
    from render.live import LiveScene
    from render.pair import Renderer

    drop = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "drop.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop},), camera=CLOSE_CAMERA,
                    render={"resolution": [16, 16], "spp": 4, "integrator": "tearpath"})
    live = LiveScene(Renderer(stim), FrameSource.for_stimulus(stim, face).at(0.0), True)
    live.render()
    capfd.readouterr()
    level = dr.log_level()
    dr.set_log_level(dr.LogLevel.Debug)
    try:
        live.render()
    finally:
        dr.set_log_level(level)
    log = capfd.readouterr().out  # drjit writes its log to stdout
    loops = [line for line in log.splitlines() if "jit_var_loop" in line or "ad_loop" in line]
    assert any('"tearpath"' in line for line in loops), log[-2000:]  # the log was seen
    assert not [line for line in loops if "re-recording" in line], loops


@pytest.mark.slow
def test06_the_fixed_cost_cuts_leave_every_bit(face, tmp_path, variant, monkeypatch):
    """With and without the cuts of :data:`render.integrator.FIXED_COST_CUTS` (mask cells only
    in the tear's pixel box, loops traced once, one BSDF call a vertex) the image, its tear
    mask, depth and normals are the same to the bit."""
    import render.integrator as ti
    from fxgen.frames import FrameSource
    from render.pair import Renderer

    drop = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "drop.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop},), camera=CLOSE_CAMERA,
                    render={"resolution": [40, 40], "spp": 16, "integrator": "tearpath"})
    fr = FrameSource.for_stimulus(stim, face).at(0.0)
    out = {}
    for cuts in (True, False):
        monkeypatch.setattr(ti, "FIXED_COST_CUTS", cuts)
        out[cuts] = Renderer(stim).render(fr, with_tear=True)
    a, b = out[True], out[False]
    assert 0 < a.tear_mask.mean() < 0.3
    for name in ("pixels", "tear_mask", "depth", "normal"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def _mirror_scene(mirror: bool, spp: int, seed: int, cornea: bool):
    """A slab of water (or of a blend holding the water's dielectric, as the eye's shell holds
    its cornea: the mirror lobe another component's) on a diffuse floor, seen obliquely, with
    a rectangular light where the slab mirrors it into the middle of the view, in a dim
    environment: the plain Mitsuba scene of ``tearpath`` with or without the mirror light,
    wrapped in ``rgbmoment``."""
    import mitsuba as mi

    from render.integrator import MOMENT_NAME, register

    register()
    T = mi.ScalarTransform4f
    water = {"type": "dielectric", "int_ior": 1.336}
    if cornea:
        water = {"type": "blendbsdf", "weight": 1.0, "bsdf_1": water, "bsdf_0": {"type": "diffuse"}}
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": MOMENT_NAME, "nested": {
            "type": "tearpath", "max_depth": 8, "rr_depth": 2, "hide_emitters": True,
            "mirror_light": mirror}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -40, 40], target=[0, 0, 0], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "pixel_format": "rgb",
                            "rfilter": {"type": "box"}}},
        "floor": {"type": "rectangle", "to_world": T().translate([0, 0, -1]).scale(60),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}},
        "slab": {"type": "cube", "to_world": T().translate([0, 0, -0.5]).scale([30, 30, 0.5]),
                 "bsdf": water},
        "light": {"type": "rectangle", "to_world": T().look_at(origin=[-10, 45, 40], target=[0, 0, 0],
                                                                up=[0, 0, 1]).scale(10),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8, 8, 8]}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.1, 0.12]}},
    })


def _mean_var(mirror, spp, seed, cornea):
    import mitsuba as mi

    scene = _mirror_scene(mirror, spp, seed, cornea)
    img = np.asarray(mi.render(scene, seed=seed), dtype=np.float64)
    mean, m2 = img[..., 3:6], img[..., 6:9]
    return mean, np.maximum(m2 - mean**2, 0.0)


@pytest.mark.parametrize("cornea", [False, True], ids=["water", "cornea"])
def test07_the_mirror_light_leaves_the_mean_and_cuts_the_noise(variant, cornea):
    """Tracing the light a smooth dielectric mirrors at every vertex is unbiased: at 1024 spp
    its 2 x 2 block means agree with the sampled reflection's (today's ``path`` behaviour)
    within 5 standard errors, for water and for a blend holding it; and on water it cuts the per-sample variance where the drop mirrors the
    light (the pixels whose variance the old way puts above 10x the floor's: there the median
    ratio of the variances is under a tenth; a pixel the light's mirror image only partly
    covers keeps the noise of that coverage)."""
    spp = 1024
    m_old, v_old = _mean_var(False, spp, 3, cornea)
    m_new, v_new = _mean_var(True, spp, 4, cornea)
    block = lambda a: a.reshape(8, 2, 8, 2, 3).mean(axis=(1, 3))  # noqa: E731
    se = np.sqrt(block(v_old) / (4 * spp) + block(v_new) / (4 * spp)) + 1e-6
    z = (block(m_old) - block(m_new)) / se
    assert np.abs(z).max() < 5.0, np.abs(z).max()
    if cornea:  # Mitsuba's blend of a mesh shows no sharp mirror image to measure noise on
        return
    lum_old, lum_new = v_old @ LUMA, v_new @ LUMA
    floor = np.median(lum_old)
    glint = lum_old > 10 * floor
    assert glint.sum() >= 3, glint.sum()
    ratio = np.median(lum_new[glint] / lum_old[glint])
    assert ratio < 0.1, (ratio, lum_new[glint], lum_old[glint])
