"""Optics of wet surfaces: Fresnel reflectance and the diffuse-layer result of Lekner & Dorf.

Plain numpy (no Mitsuba): what :mod:`render.materials` derives the wet skin from, and what the
flat skin-plus-film render test (``tests/render/test_water_optics.py``) checks the path tracer
against.

The layer result (J. Lekner and M. C. Dorf, "Why some things are darker when wet", Applied
Optics 27(7), 1278-1280, 1988). A Lambertian substrate of albedo ``a`` (the fraction of the flux
reaching it that it sends back, diffusely, into the medium above it) lies under a clear,
non-absorbing, flat layer of relative index ``n`` (layer over outside). Light from outside
enters the layer with probability ``1 - rho_e`` (``rho_e`` the external Fresnel reflectance: at
the angle of incidence for a beam, its cosine-weighted hemispherical mean ``rho_e_avg`` for
diffuse light). The substrate returns a fraction ``a`` of it, diffusely; of that diffuse light a
fraction ``rho_i`` is reflected back down by the top interface, the rest leaves. Summing the
bounces between substrate and top,

    R = rho_e + (1 - rho_e) (1 - rho_i) a / (1 - a rho_i),

where the diffuse internal reflectance follows from reciprocity and the n^2 law of radiance
(the flux of uniform radiance L inside, per unit area, is n^2 times that outside, and what the
outside sends in through the interface equals what leaves from inside by detailed balance):

    rho_i = 1 - (1 - rho_e_avg) / n^2.

For water (n = 1.333) rho_e_avg = 0.066 and rho_i = 0.475: nearly half the diffuse light under a
water film is sent back to the substrate, which absorbs a share ``1 - a`` of it each time:
that, not any change of the substrate, is why a wet surface is darker.

The radiance leaving the layer towards a viewer at angle ``theta_v`` under a uniform outside
radiance ``L`` (the render test's geometry) is, with ``rho_e(theta_v)`` the Fresnel reflectance at
the view angle (the same for the internal angle it refracts from),

    L_v / L = rho_e(theta_v) + (1 - rho_e(theta_v)) (1 - rho_e_avg) a / (n^2 (1 - a rho_i)),

since the substrate's irradiance is ``pi L (1 - rho_e_avg) / (1 - a rho_i)``, its radiance into
the layer ``a`` times that over pi, and leaving divides radiance by n^2.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "body_albedo",
    "fresnel_dielectric",
    "hemispherical_reflectance",
    "immersed_albedo",
    "internal_diffuse_reflectance",
    "layer_radiance_uniform",
    "layer_reflectance",
    "wet_film_albedo",
]

_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(256)


def fresnel_dielectric(cos_i, eta) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a smooth interface.

    Parameters
    ----------
    cos_i : array_like
        Cosine of the angle of incidence, in [0, 1].
    eta : float
        Relative index, transmitted side over incident side (1.333 from air into water; below 1
        from inside; total internal reflection gives 1).

    Examples
    --------
    >>> round(float(fresnel_dielectric(1.0, 1.5)), 4)
    0.04
    """
    c = np.clip(np.asarray(cos_i, np.float64), 0.0, 1.0)
    s2 = (1.0 - c * c) / (eta * eta)
    tir = s2 >= 1.0
    ct = np.sqrt(np.clip(1.0 - s2, 0.0, 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        rs = (c - eta * ct) / (c + eta * ct)
        rp = (eta * c - ct) / (eta * c + ct)
    f = 0.5 * (rs * rs + rp * rp)
    return np.where(tir, 1.0, np.nan_to_num(f, nan=1.0))


def hemispherical_reflectance(eta: float) -> float:
    """Cosine-weighted hemispherical mean of :func:`fresnel_dielectric`: ``2 int_0^1 F(mu) mu
    dmu``, the reflectance of the interface for diffuse (uniform-radiance) light.

    For external incidence (``eta > 1``) it is smooth; for ``eta < 1`` use
    :func:`internal_diffuse_reflectance`. Water from air: 0.0659.
    """
    mu = 0.5 * (_NODES + 1.0)
    return float(np.sum(0.5 * _WEIGHTS * 2.0 * fresnel_dielectric(mu, eta) * mu))


def internal_diffuse_reflectance(eta: float) -> float:
    """Reflectance of the interface for diffuse light from the denser side, ``eta`` > 1 the
    relative index of the denser side: ``1 - (1 - rho_e_avg(eta)) / eta^2`` (module docstring).
    Water under air: 0.475."""
    return 1.0 - (1.0 - hemispherical_reflectance(eta)) / (eta * eta)


def layer_reflectance(albedo, eta: float, cos_incidence=None, *, specular: bool = True) -> np.ndarray:
    """Lekner & Dorf's reflectance of a Lambertian substrate ``albedo`` under a clear layer of
    relative index ``eta``: ``rho_e + (1 - rho_e) (1 - rho_i) a / (1 - a rho_i)``.

    ``cos_incidence`` None: diffuse illumination (``rho_e`` its hemispherical mean); else a beam
    at that cosine. ``specular=False`` leaves out the top surface's own reflection ``rho_e``.
    """
    a = np.asarray(albedo, np.float64)
    rho_avg = hemispherical_reflectance(eta)
    rho_e = rho_avg if cos_incidence is None else fresnel_dielectric(cos_incidence, eta)
    rho_i = internal_diffuse_reflectance(eta)
    body = (1.0 - rho_e) * (1.0 - rho_i) * a / (1.0 - a * rho_i)
    return body + rho_e if specular else body


def layer_radiance_uniform(albedo, eta: float, cos_view) -> np.ndarray:
    """Radiance leaving the layered surface towards a viewer at ``cos_view`` under a uniform
    outside radiance of 1 (module docstring); the bare substrate gives ``albedo``."""
    a = np.asarray(albedo, np.float64)
    rho_v = fresnel_dielectric(cos_view, eta)
    rho_avg = hemispherical_reflectance(eta)
    rho_i = internal_diffuse_reflectance(eta)
    return rho_v + (1.0 - rho_v) * (1.0 - rho_avg) * a / (eta * eta * (1.0 - a * rho_i))


def body_albedo(albedo, eta: float) -> np.ndarray:
    """The albedo ``b`` just inside a scattering body whose diffuse reflectance through its own
    smooth boundary (relative index ``eta``, body over outside) is ``albedo``: the inverse of
    :func:`layer_reflectance` without the specular part, ``b = a / ((1 - rho_e)(1 - rho_i) +
    a rho_i)``."""
    a = np.asarray(albedo, np.float64)
    rho_e, rho_i = hemispherical_reflectance(eta), internal_diffuse_reflectance(eta)
    return a / ((1.0 - rho_e) * (1.0 - rho_i) + a * rho_i)


def immersed_albedo(albedo, body_ior: float, outside_ior: float, medium_ior: float) -> np.ndarray:
    """Diffuse reflectance of a scattering body (index ``body_ior``) into ``medium_ior`` when its
    diffuse reflectance into ``outside_ior`` is ``albedo``.

    The body's own albedo ``b`` is recovered through its boundary to the outside
    (:func:`body_albedo`) and sent back out through the boundary to the medium. Skin (1.4)
    measured in air and immersed in water (relative index 1.05, little internal reflection):
    more light leaves the skin, e.g. 0.33 -> 0.51; the water's own top surface then traps it
    again (:func:`wet_film_albedo`).
    """
    b = body_albedo(albedo, body_ior / outside_ior)
    return layer_reflectance(b, body_ior / medium_ior, specular=False)


def wet_film_albedo(albedo, body_ior: float, water_ior: float) -> np.ndarray:
    """Diffuse reflectance (to diffuse light, without the film's own surface reflection) of a
    scattering body of ``body_ior`` and air-measured diffuse reflectance ``albedo`` under a thin
    flat water film: the immersed body (:func:`immersed_albedo`) under Lekner & Dorf's layer."""
    return layer_reflectance(immersed_albedo(albedo, body_ior, 1.0, water_ior), water_ior,
                             specular=False)
