"""Water on skin from optics: the Lekner & Dorf layer result, rendered and analytic.

A flat square under a flat water slab (a closed dielectric box whose base lies inside the
square's plane, as a shed tear's does in the skin), under a uniform environment, seen straight
down by an orthographic camera: the rendered wet/dry ratio against
:func:`render.optics.layer_radiance_uniform`.
"""

import numpy as np
import pytest

from fxgen.constants import LUMA_REC709, SKIN_IOR, WATER_IOR
from render import materials
from render.optics import (
    body_albedo,
    fresnel_dielectric,
    hemispherical_reflectance,
    immersed_albedo,
    internal_diffuse_reflectance,
    layer_radiance_uniform,
    layer_reflectance,
    wet_film_albedo,
)

LUMA = np.array(LUMA_REC709)
#: Relative tolerance of a rendered ratio against the analytic one (the renders' own noise is
#: about 0.3 % at these sample counts; 2 % still tells the traced result from one darkened
#: again by a constant, or from one without the internal reflection).
RATIO_TOLERANCE = 0.02


def test01_fresnel_and_diffuse_reflectances_known_values():
    assert float(fresnel_dielectric(1.0, 1.5)) == pytest.approx(0.04, abs=1e-12)
    assert float(fresnel_dielectric(1.0, WATER_IOR)) == pytest.approx(((WATER_IOR - 1) / (WATER_IOR + 1)) ** 2)
    assert float(fresnel_dielectric(0.3, 1 / WATER_IOR)) == 1.0  # beyond the critical angle
    assert float(fresnel_dielectric(0.0, WATER_IOR)) == pytest.approx(1.0)
    # water: rho_e_avg 0.066 and rho_i 0.475 (Lekner & Dorf 1988; cf. 1 - 0.934 / 1.777)
    assert hemispherical_reflectance(WATER_IOR) == pytest.approx(0.0664, abs=5e-4)
    assert internal_diffuse_reflectance(WATER_IOR) == pytest.approx(0.4746, abs=5e-4)
    assert hemispherical_reflectance(1.0) == pytest.approx(0.0, abs=1e-12)


def test02_layer_formula_limits_and_inverses():
    a = np.array([0.0, 0.1, 0.33, 0.6, 1.0])
    # no index contrast: the substrate as it is; a black substrate: only the top surface
    assert np.allclose(layer_reflectance(a, 1.0), a)
    assert layer_reflectance(0.0, WATER_IOR) == pytest.approx(hemispherical_reflectance(WATER_IOR))
    # a white substrate under a clear layer loses nothing
    assert layer_reflectance(1.0, WATER_IOR) == pytest.approx(1.0)
    # the hemispherical reflectance is the cosine-weighted mean of the view-dependent radiance
    mu, w = np.polynomial.legendre.leggauss(64)
    mu = 0.5 * (mu + 1)
    radiance = layer_radiance_uniform(0.4, WATER_IOR, mu)
    assert float(np.sum(w * radiance * mu)) == pytest.approx(float(layer_reflectance(0.4, WATER_IOR)), rel=1e-6)
    # the body albedo inverts the layer; immersing in the same medium changes nothing
    b = body_albedo(a[1:-1], SKIN_IOR)
    assert np.allclose(layer_reflectance(b, SKIN_IOR, specular=False), a[1:-1])
    assert np.allclose(immersed_albedo(a, SKIN_IOR, 1.0, 1.0), a)
    # skin under water: more light leaves it; under a thin film nearly as in air
    assert np.all(immersed_albedo(a[1:-1], SKIN_IOR, 1.0, WATER_IOR) > 1.2 * a[1:-1])
    assert np.allclose(wet_film_albedo(a[1:-1], SKIN_IOR, WATER_IOR) / a[1:-1], 0.99, atol=0.01)


def _render(substrate: dict, slab: bool, spp: int = 1024, seed: int = 0) -> float:
    import mitsuba as mi

    from render.integrator import register

    register()
    scene = {
        "type": "scene",
        "integrator": {"type": "tearpath", "max_depth": 32, "rr_depth": 32},
        "sensor": {"type": "orthographic",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 100], target=[0, 0, 0],
                                                              up=[0, 1, 0]) @ mi.ScalarTransform4f().scale([5, 5, 1]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                   "sampler": {"type": "stratified", "sample_count": spp}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "ground": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([100, 100, 1]),
                   "bsdf": substrate},
    }
    if slab:  # water from 0.05 mm below the surface to 0.5 mm above it, 180 mm wide
        scene["water"] = {"type": "cube", "bsdf": materials.water_bsdf(),
                          "to_world": mi.ScalarTransform4f().translate([0, 0, 0.225])
                          @ mi.ScalarTransform4f().scale([90, 90, 0.275])}
    img = np.array(mi.render(mi.load_dict(scene), spp=spp, seed=seed))
    assert np.all(np.isfinite(img))
    return float((img[..., :3] @ LUMA).mean())


def test03_rendered_film_on_a_diffuse_square_matches_lekner_dorf(variant):
    """Lambertian albedo 0.5 under 0.55 mm of water: the path tracer's wet/dry ratio is the
    analytic 0.716 (normal view, uniform sky) within :data:`RATIO_TOLERANCE`; with the old
    constant darkening on top it would be 0.54, without the internal reflection 0.56."""
    if not variant.startswith(("llvm", "cuda")):
        pytest.skip("tearpath needs a JIT variant")
    a = 0.5
    diffuse = {"type": "diffuse", "reflectance": {"type": "rgb", "value": a}}
    ratio = _render(diffuse, True) / _render(diffuse, False)
    expected = float(layer_radiance_uniform(a, WATER_IOR, 1.0)) / a
    assert expected == pytest.approx(0.7156, abs=1e-3)
    assert ratio == pytest.approx(expected, rel=RATIO_TOLERANCE), (ratio, expected)


def test04_skin_under_the_shell_from_its_immersed_albedo(variant):
    """The wet-skin model under a traced slab: skin under water
    (:func:`render.materials.submerged_skin_bsdf`) renders as Lekner & Dorf's layer over its
    immersed albedo within 4 % (the principled BSDF's diffuse lobe is Disney's, not exactly
    Lambertian), and within 5 % of dry skin (:func:`render.materials.skin_bsdf`): a thin film
    on an index-matched body hardly changes its diffuse light; water shows by its highlights.
    The analytic damp skin (:func:`render.materials.damp_skin_bsdf`, no slab) is within 8 % of
    the traced one (its low roughness also dims Disney's diffuse retro-reflection a little)."""
    if not variant.startswith(("llvm", "cuda")):
        pytest.skip("tearpath needs a JIT variant")
    tone = 0.35
    under = _render(materials.submerged_skin_bsdf(tone), True, spp=256)
    damp = _render(materials.damp_skin_bsdf(tone), False, spp=256)
    dry = _render(materials.skin_bsdf(tone), False, spp=256)
    a_w = materials.immersed_skin_albedo(materials.skin_albedo(tone))
    assert under == pytest.approx(float(layer_radiance_uniform(a_w, WATER_IOR, 1.0) @ LUMA), rel=0.04)
    assert 0.95 < under / dry < 1.05, (under, dry)
    assert damp / under == pytest.approx(1.0, rel=0.08), (damp, under)
