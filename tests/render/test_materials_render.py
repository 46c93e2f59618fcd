"""Renders that check the materials: subsurface skin, thin films without leaks, wet skin."""

import numpy as np
import pytest

from _stand_ins import CLOSE_CAMERA, egg, film, render_frame, stimulus, write_mesh
from fxgen.constants import LUMA_REC709
from render import materials
from render.masks import primary_aovs, tear_shapes_of
from render.pair import render_image
from render.scene import build_shapes, load_scene, scene_dict, shape_specs

LUMA = np.array(LUMA_REC709)


def test01_jensen_skin1_numbers_and_tone_scaling():
    assert materials.JENSEN_SKIN1_SIGMA_S_REDUCED == (0.74, 0.88, 1.01)
    assert materials.JENSEN_SKIN1_SIGMA_A == (0.032, 0.17, 0.48)
    rd = materials.dipole_diffuse_albedo(materials.JENSEN_SKIN1_SIGMA_S_REDUCED,
                                         materials.JENSEN_SKIN1_SIGMA_A)
    assert rd == pytest.approx([0.41, 0.219, 0.129], abs=0.005)
    ks = [materials.skin_absorption_scale(t) for t in (0.0, 0.3, 0.6, 1.0)]
    assert ks == sorted(ks) and ks[0] < 1 < ks[-1]  # darker skin absorbs more
    for tone in (0.1, 0.5, 0.9):  # the luminance of the medium's albedo matches the tone's
        med = materials.skin_medium(tone)
        st = np.array(med["sigma_t"]["value"]) * med["scale"]
        alb = np.array(med["albedo"]["value"])
        y = LUMA @ materials.dipole_diffuse_albedo(st * alb, st * (1 - alb))
        assert y == pytest.approx(LUMA @ materials.skin_albedo(tone), rel=1e-3)


@pytest.mark.slow
def test02_subsurface_skin_renders_finite_and_differs_from_principled(variant):
    face = egg(4)
    render = {"resolution": [48, 48], "spp": 16}
    prin = stimulus(face, camera=CLOSE_CAMERA, render=render)
    sub = stimulus(face, camera=CLOSE_CAMERA, render=render, skin_model="subsurface")
    assert sub.settings.integrator == "volpath" and sub.settings.max_depth >= 64
    a, _ = render_frame(prin, face)
    b, sc = render_frame(sub, face)
    assert np.all(np.isfinite(b))
    skin = next(s for s in sc.shapes() if s.id() == "skin")
    assert skin.interior_medium() is not None
    ya, yb = a[..., :3] @ LUMA, b[..., :3] @ LUMA
    assert abs(ya.mean() - yb.mean()) > 0.01 or np.abs(ya - yb).mean() > 0.02
    assert 0.3 < yb.mean() / ya.mean() < 3.0  # same ballpark brightness
    # Translucent: red scatters farther than blue, so subsurface skin is redder than its albedo.
    assert b[..., 0].mean() / b[..., 2].mean() > 1.0


def _film_stats(face, tmp_path, top, bottom):
    path = write_mesh(film(face, [0.0, 0.0, 90.0], 15.0, top=top, bottom=bottom),
                      tmp_path / f"film_{top}_{bottom}.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "film", "path": path},),
                    camera=dict(CLOSE_CAMERA, fov_deg=5.0),
                    render={"resolution": [32, 32], "spp": 256})
    with_film, sc = render_frame(stim, face, with_tear=True)
    without, _ = render_frame(stim, face, with_tear=False)
    cover = primary_aovs(sc, tear_shapes_of(sc)).tear_mask >= 1.0
    yw, yo = with_film[..., :3] @ LUMA, without[..., :3] @ LUMA
    return {"finite": bool(np.all(np.isfinite(with_film))), "covered": int(cover.sum()),
            "mean": float(yw[cover].mean()), "bare_mean": float(yo[cover].mean()),
            "min": float(yw[cover].min())}


@pytest.mark.slow
def test03_thin_film_on_skin_has_no_leaks_or_black_speckles(variant, tmp_path):
    """A 0.1 mm water film (top 0.05 mm above the skin, base 0.05 mm inside it) on lit skin.

    Criterion, over the pixels the film fully covers (tear mask 1), 32x32 at 256 spp:
    no NaN/inf; the mean luminance is within 10 % of the same film made 1.0 mm thick (ten times
    the shadow-ray offset, so free of epsilon trouble: a leak or light trapped by a spurious
    interface would show in the thin film only); and no pixel is darker than 20 % of the
    bare skin's mean there (black speckles). A smooth film darkens skin (~0.7x here: light
    refracted in is partly trapped by total internal reflection), so it is compared with the
    thick film, not with bare skin. Negative control: the same film with its base exactly on
    the skin (no embed) fails the criterion (about half as bright, dark speckles).
    """
    face = egg(5)
    thin = _film_stats(face, tmp_path, 0.05, 0.05)
    thick = _film_stats(face, tmp_path, 0.95, 0.05)
    assert thin["finite"] and thin["covered"] > 600
    assert abs(thin["mean"] / thick["mean"] - 1.0) < 0.10, (thin, thick)
    assert thin["min"] > 0.2 * thin["bare_mean"], thin
    flush = _film_stats(face, tmp_path, 0.05, 0.0)
    assert flush["mean"] / thick["mean"] < 0.8 or flush["min"] < 0.2 * flush["bare_mean"]


def test04_damp_skin_is_glossier_not_darker_than_dry(variant):
    """Wetness 1 with no water shell: damp skin (a film too thin to model, its optics in the
    BSDF; see :func:`render.materials.damp_skin_bsdf`). Lekner & Dorf's darkening of the
    index-matched skin under a thin film is about 1 %, so its mean stays near dry skin's; its
    water surface concentrates the highlights."""
    face = egg(4)
    stim = stimulus(face, camera=CLOSE_CAMERA, render={"resolution": [48, 48], "spp": 16})

    def img(w):
        # Wetness 0 vs 1 everywhere through the wet-skin blend (a stimulus with tears uses it).
        specs = shape_specs(face, wetness=np.full(len(face.skin.vertices), w, np.float32), wet=True)
        assert specs[0].bsdf["type"] == "blendbsdf"
        sc = load_scene(scene_dict(stim.camera, stim.lights, stim.settings, build_shapes(specs)))
        return render_image(sc, stim.settings)[0]

    dry, wet = img(0.0), img(1.0)
    yd, yw = dry[..., :3] @ LUMA, wet[..., :3] @ LUMA
    assert 0.85 < yw.mean() / yd.mean() < 1.1, (yw.mean(), yd.mean())
    assert np.percentile(yw, 99.5) > 1.03 * np.percentile(yd, 99.5)
