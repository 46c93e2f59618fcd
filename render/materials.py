"""Material dicts (the ``mi.load_dict`` convention) for skin, eyes and water.

The skin tone scale is fxgen's own: 0 is very light, 1 very dark. It interpolates, in log space,
between linear-sRGB diffuse albedos of measured skin reflectance at the light, medium and dark
ends (rounded from the ranges reported for human skin in the visible: about 0.6/0.45/0.38 for
very light skin down to about 0.10/0.06/0.045 for very dark skin, red/green/blue).
"""

from __future__ import annotations

import numpy as np

from fxgen.constants import CORNEA_IOR, LUMA_REC709, SKIN_IOR, WATER_IOR
from fxgen.errors import InputError

#: Skin tone anchors: tone -> linear sRGB albedo.
SKIN_TONE_ANCHORS: tuple[tuple[float, tuple[float, float, float]], ...] = (
    (0.0, (0.62, 0.46, 0.38)),
    (0.3, (0.48, 0.31, 0.23)),
    (0.6, (0.28, 0.16, 0.10)),
    (1.0, (0.10, 0.058, 0.042)),
)


def _principled_specular(ior: float) -> float:
    """Principled ``specular`` that gives normal-incidence reflectance of a dielectric ``ior``."""
    return ((ior - 1.0) / (ior + 1.0)) ** 2 / 0.08


def skin_albedo(tone: float) -> np.ndarray:
    """Linear sRGB diffuse albedo (3,) for a skin tone in [0, 1]."""
    tone = float(tone)
    if not 0.0 <= tone <= 1.0 or not np.isfinite(tone):
        raise InputError(f"skin_tone must be in [0, 1], got {tone!r}")
    xs = np.array([a for a, _ in SKIN_TONE_ANCHORS])
    ys = np.log(np.array([c for _, c in SKIN_TONE_ANCHORS]))
    return np.exp([np.interp(tone, xs, ys[:, k]) for k in range(3)])


def rgb(value) -> dict:
    """An ``rgb`` texture dict."""
    return {"type": "rgb", "value": [float(v) for v in value]}


#: Name of the per-vertex RGB albedo attribute (eyebrows, lips) that skin BSDFs may read.
ALBEDO_ATTRIBUTE = "vertex_albedo"
#: Eyebrow hair: a dark brown diffuse albedo (linear sRGB) and how much of the skin it hides.
BROW_HAIR_ALBEDO = (0.035, 0.022, 0.016)
BROW_COVERAGE = 0.8
#: The lips' vermilion: skin albedo times this (redder, a little darker: more blood, thinner
#: stratum corneum).
LIP_TINT = (1.0, 0.74, 0.75)


#: Complexion tints (skin albedo times these at density 1; see
#: :func:`fxgen.face.appearance.complexion_densities`): redder cheeks, nose and ears (more
#: blood: haemoglobin absorbs green and blue), darker, purple-brown skin around the eyes, and
#: redder lips (on top of :data:`LIP_TINT`).
COMPLEXION_TINTS: dict[str, tuple[float, float, float]] = {
    "cheek": (1.0, 0.87, 0.89),
    "nose": (1.0, 0.88, 0.90),
    "ear": (1.0, 0.85, 0.87),
    "periorbital": (0.86, 0.81, 0.87),
    "lips": (0.95, 0.82, 0.85),
    # under short scalp hair: the skin seen between the strands darkened toward the hair's
    # brown (the cropped hair's roots and shade), so the scalp does not show through pale
    "scalp": (0.30, 0.24, 0.20),
}
#: Mucosa of the mouth and eye sockets (linear sRGB): a dark red; darker skin tones darken it
#: a little (pigmented mucosa) through :data:`MUCOSA_TONE_EXPONENT`.
MUCOSA_ALBEDO = (0.30, 0.075, 0.065)
MUCOSA_TONE_EXPONENT = 0.25


def mucosa_albedo(tone: float) -> np.ndarray:
    """(3,) linear albedo of the sockets' mucosa for a skin tone."""
    scale = (skin_albedo(tone).mean() / skin_albedo(0.3).mean()) ** MUCOSA_TONE_EXPONENT
    return np.asarray(MUCOSA_ALBEDO) * scale


def skin_albedo_map(tone: float, brow=None, lip=None, *, complexion=None,
                    mucosa=None) -> np.ndarray:
    """(n, 3) linear albedo per skin vertex: skin of ``tone`` with lips and brows where the
    densities ``lip`` and ``brow`` (each (n,) in [0, 1], see :mod:`fxgen.face.appearance`) say,
    the regional ``complexion`` (a dict of such densities by :data:`COMPLEXION_TINTS` names)
    and the sockets' ``mucosa`` (density (n,))."""
    given = [a for a in (brow, lip, mucosa, *(complexion or {}).values()) if a is not None]
    n = len(given[0])
    albedo = np.tile(skin_albedo(tone), (n, 1))
    for region, density in (complexion or {}).items():
        albedo *= 1.0 + np.asarray(density, float)[:, None] * (np.asarray(COMPLEXION_TINTS[region]) - 1.0)
    if lip is not None:
        albedo *= 1.0 + np.asarray(lip, float)[:, None] * (np.asarray(LIP_TINT) - 1.0)
    if brow is not None:
        a = BROW_COVERAGE * np.asarray(brow, float)[:, None]
        albedo = albedo * (1.0 - a) + a * np.asarray(BROW_HAIR_ALBEDO)
    if mucosa is not None:
        m = np.asarray(mucosa, float)[:, None]
        albedo = albedo * (1.0 - m) + m * mucosa_albedo(tone)
    return albedo.astype(np.float32)


def _base_color(tone: float, albedo_attribute: str | None, scale: float = 1.0) -> dict:
    if albedo_attribute is None:
        return rgb(skin_albedo(tone) * scale)
    return {"type": "mesh_attribute", "name": albedo_attribute, "scale": float(scale)}


def skin_bsdf(tone: float, *, roughness: float = 0.45, albedo_attribute: str | None = None) -> dict:
    """The fast default skin: a principled BSDF with skin's IOR and a moderate roughness.

    With ``albedo_attribute`` the base colour is read per vertex from that mesh attribute
    (see :func:`skin_albedo_map`) instead of the uniform tone.
    """
    return {
        "type": "principled",
        "base_color": _base_color(tone, albedo_attribute),
        "roughness": float(roughness),
        "specular": _principled_specular(SKIN_IOR),
    }


#: How wet skin differs from dry: albedo scale (a water film darkens skin by trapping light
#: through internal reflection) and the roughness of the glossy film.
WET_ALBEDO_SCALE = 0.75
WET_ROUGHNESS = 0.12


def wet_skin_bsdf(tone: float, *, wetness_attribute: str = "vertex_wetness",
                  roughness: float = 0.45, albedo_attribute: str | None = None) -> dict:
    """Skin that is darker and glossier where the per-vertex wetness attribute says so.

    A ``blendbsdf`` between dry skin (weight 0) and wet skin (weight 1), weighted by the mesh
    attribute ``wetness_attribute`` (in [0, 1]).
    """
    wet = skin_bsdf(tone, roughness=WET_ROUGHNESS)
    wet["base_color"] = _base_color(tone, albedo_attribute, WET_ALBEDO_SCALE)
    wet["specular"] = _principled_specular(WATER_IOR)
    return {
        "type": "blendbsdf",
        "weight": {"type": "mesh_attribute", "name": wetness_attribute},
        "bsdf_0": skin_bsdf(tone, roughness=roughness, albedo_attribute=albedo_attribute),
        "bsdf_1": wet,
    }


#: The scan-based head's parts. Teeth: off-white enamel, slightly glossy. Gums and tongue:
#: moist pink-red mucosa. Linear sRGB albedos.
TEETH_ALBEDO = (0.62, 0.56, 0.45)
TEETH_ROUGHNESS = 0.3
GUMS_ALBEDO = (0.42, 0.12, 0.11)
GUMS_ROUGHNESS = 0.35
#: The wet sclera's gloss (the tear film over it) and its uniform albedo when no texture is given.
SCLERA_ROUGHNESS = 0.18
#: Per-vertex weight of the clear cornea on an eye's outer shell (the fallback without textures).
CORNEA_ATTRIBUTE = "vertex_cornea"
#: Part materials that are not rendered: the lash cards (hair curves replace them), the
#: eye-occlusion strips (made for a real-time shader) and the lacrimal strips (as a
#: ``thindielectric`` sheet they showed, in an eye close-up, as a grey band with sparkles along
#: the lid margins, not as a tear meniscus). :func:`render.scene.shape_specs` leaves them out
#: of the scene; :func:`part_bsdf` still gives each a BSDF (a ``null`` one for the first two:
#: in ``path`` even a null surface blocks shadow rays, so they are better left out).
UNRENDERED_PART_MATERIALS: tuple[str, ...] = ("eyelash", "eye_occlusion", "lacrimal")


def _bitmap(data, *, raw: bool = False) -> dict:
    """A ``bitmap`` texture of an (h, w, c) float array (linear values), clamped at the edges.
    The array stays numpy here; :mod:`render.mesh_adapter` hands it to Mitsuba."""
    return {"type": "bitmap", "data": np.asarray(data, np.float32), "raw": bool(raw),
            "wrap_mode": "clamp", "filter_type": "bilinear"}


def _texture(textures, role: str, default, *, raw: bool = False) -> dict:
    if textures is not None and role in textures:
        return _bitmap(textures[role], raw=raw)
    return rgb(default)


def eye_outer_bsdf(textures=None) -> dict:
    """An ICT eye's outer shell: opaque wet sclera, except a clear cornea (a smooth dielectric,
    :data:`fxgen.constants.CORNEA_IOR`) over the iris.

    A ``blendbsdf`` from sclera (weight 0) to cornea (weight 1). ``textures`` (from
    :func:`render.eyes.part_textures`, read through the shell's uv) give the weight
    (``"cornea"``, soft across the limbus) and the sclera's albedo (``"sclera"``); without them
    the weight is the per-vertex attribute :data:`CORNEA_ATTRIBUTE` (coarse: the ICT shell's
    edges are about 2 mm) and the sclera uniform.
    """
    from render.eyes import SCLERA_ALBEDO

    if textures is not None and "cornea" in textures:
        weight = _bitmap(textures["cornea"], raw=True)
    else:
        weight = {"type": "mesh_attribute", "name": CORNEA_ATTRIBUTE}
    sclera = {
        "type": "principled",
        "base_color": _texture(textures, "sclera", SCLERA_ALBEDO),
        "roughness": SCLERA_ROUGHNESS,
        "specular": _principled_specular(CORNEA_IOR),
    }
    cornea = {"type": "dielectric", "int_ior": CORNEA_IOR, "ext_ior": 1.0}
    return {"type": "blendbsdf", "weight": weight, "bsdf_0": sclera, "bsdf_1": cornea}


def eye_inner_bsdf(textures=None, *, iris_color=None) -> dict:
    """An ICT eye's inner shell: the iris and pupil (texture ``"iris"``, see
    :func:`render.eyes.iris_texture`), white sclera elsewhere (hidden under the outer shell).
    Diffuse: under the aqueous humour the iris's surface reflection is negligible. Without a
    texture, uniformly ``iris_color``."""
    from render.eyes import BROWN_IRIS

    return {"type": "diffuse",
            "reflectance": _texture(textures, "iris", BROWN_IRIS if iris_color is None else iris_color)}


def part_bsdf(material: str, *, iris_color=(0.16, 0.085, 0.035), textures=None) -> dict:
    """BSDF dict for a face part's material (see :data:`fxgen.face.PART_MATERIALS`).

    ``textures`` (arrays by role, :func:`render.eyes.part_textures`) are used by the ICT eye's
    shells (``eye_outer``, ``eye_inner``); ``iris_color`` by the procedural ``iris``.
    """
    if material == "sclera":
        return {
            "type": "principled",
            "base_color": rgb((0.72, 0.68, 0.64)),
            "roughness": 0.25,
            "specular": _principled_specular(CORNEA_IOR),
        }
    if material == "iris":
        return {"type": "diffuse", "reflectance": rgb(iris_color)}
    if material == "pupil":
        return {"type": "diffuse", "reflectance": rgb((0.008, 0.008, 0.008))}
    if material == "cornea":
        return {"type": "dielectric", "int_ior": CORNEA_IOR, "ext_ior": 1.0}
    if material == "eye_outer":
        return eye_outer_bsdf(textures)
    if material == "eye_inner":
        return eye_inner_bsdf(textures)
    if material == "teeth":
        return {"type": "principled", "base_color": rgb(TEETH_ALBEDO),
                "roughness": TEETH_ROUGHNESS, "specular": _principled_specular(1.63)}
    if material == "gums":
        return {"type": "principled", "base_color": rgb(GUMS_ALBEDO),
                "roughness": GUMS_ROUGHNESS, "specular": _principled_specular(WATER_IOR)}
    if material == "lacrimal":
        # the tear meniscus: an open strip, so a thin sheet rather than a closed water shell
        return {"type": "thindielectric", "int_ior": WATER_IOR, "ext_ior": 1.0}
    if material in UNRENDERED_PART_MATERIALS:
        return {"type": "null"}
    from fxgen.face.model import PART_MATERIALS

    raise InputError(f"unknown part material {material!r}; valid: {', '.join(PART_MATERIALS)}")


def water_bsdf() -> dict:
    """Tear water: a smooth dielectric interface (:data:`fxgen.constants.WATER_IOR`), for
    closed shells."""
    return {"type": "dielectric", "int_ior": WATER_IOR, "ext_ior": 1.0}


def water_medium(absorption_per_mm) -> dict:
    """Optional tear absorption: a purely absorbing homogeneous medium inside the water shell.

    ``absorption_per_mm`` is sigma_a (3,) per millimetre (the scene unit). Pure water absorbs
    about 4e-4 /mm in the red and far less in the blue, which a 0.2 mm film never shows; give
    larger values only for tinted (e.g. stage) tears. Needs the ``volpath`` integrator.
    """
    sigma_a = np.asarray(absorption_per_mm, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(sigma_a)) or np.any(sigma_a < 0):
        raise InputError(f"tear absorption must be finite and >= 0 per mm, got {sigma_a.tolist()}")
    return _homogeneous(sigma_a, np.zeros(3))


# --- Subsurface skin --------------------------------------------------------------------------
#
# Jensen, Marschner, Levoy & Hanrahan 2001, "A practical model for subsurface light transport"
# (SIGGRAPH 2001), Figure 5 table of measured parameters, "Skin1": reduced scattering
# sigma_s' = (0.74, 0.88, 1.01) /mm and absorption sigma_a = (0.032, 0.17, 0.48) /mm (R, G, B),
# eta = 1.3 in their measurement (we use SKIN_IOR = 1.4 for the boundary). The scene is in
# millimetres, so these are per scene unit as they stand.
#
# Mitsuba's homogeneous medium takes sigma_t and the single-scattering albedo. We use an
# isotropic phase function with sigma_s = sigma_s' (the similarity relation with g = 0), so
# sigma_t = sigma_s' + sigma_a and albedo = sigma_s' / sigma_t.
JENSEN_SKIN1_SIGMA_S_REDUCED = (0.74, 0.88, 1.01)
JENSEN_SKIN1_SIGMA_A = (0.032, 0.17, 0.48)
#: GGX roughness (alpha) of the skin's dielectric boundary, dry and wet.
SKIN_BOUNDARY_ALPHA = 0.35
WET_BOUNDARY_ALPHA = 0.08
_LUMA = np.array(LUMA_REC709)


def dipole_diffuse_albedo(sigma_s_reduced, sigma_a, ior: float = SKIN_IOR) -> np.ndarray:
    """Total diffuse reflectance R_d of a semi-infinite medium (Jensen et al. 2001, eq. 6-7).

    ``R_d = a'/2 (1 + exp(-4/3 A sqrt(3 (1 - a')))) exp(-sqrt(3 (1 - a')))`` with the reduced
    albedo ``a' = sigma_s' / (sigma_s' + sigma_a)``, ``A = (1 + F_dr) / (1 - F_dr)`` and the
    diffuse Fresnel reflectance ``F_dr = -1.440/eta^2 + 0.710/eta + 0.668 + 0.0636 eta``.
    """
    ss = np.asarray(sigma_s_reduced, dtype=np.float64)
    sa = np.asarray(sigma_a, dtype=np.float64)
    a = ss / (ss + sa)
    fdr = -1.440 / ior**2 + 0.710 / ior + 0.668 + 0.0636 * ior
    big_a = (1.0 + fdr) / (1.0 - fdr)
    root = np.sqrt(3.0 * (1.0 - a))
    return 0.5 * a * (1.0 + np.exp(-4.0 / 3.0 * big_a * root)) * np.exp(-root)


def skin_absorption_scale(tone: float) -> float:
    """The factor k(tone) by which subsurface skin scales Jensen's skin1 sigma_a.

    The stated rule: keep skin1's sigma_s' and the *hue* of its sigma_a (all three channels
    scaled by one factor, as more or less melanin would roughly do), and choose the factor so
    that the luminance of the dipole diffuse albedo equals the luminance of
    :func:`skin_albedo` (``tone``) -- the albedo that the principled skin uses. Skin1 itself
    (k = 1) has R_d about (0.41, 0.22, 0.13), near tone 0.4. Solved by bisection in log k.
    """
    target = float(_LUMA @ skin_albedo(tone))
    ss, sa = np.array(JENSEN_SKIN1_SIGMA_S_REDUCED), np.array(JENSEN_SKIN1_SIGMA_A)
    lo, hi = np.log(1e-3), np.log(1e3)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        y = float(_LUMA @ dipole_diffuse_albedo(ss, sa * np.exp(mid)))
        if y > target:  # too bright: more absorption
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))


def skin_medium(tone: float) -> dict:
    """The homogeneous medium inside subsurface skin (per mm; see the Jensen 2001 note above)."""
    ss = np.array(JENSEN_SKIN1_SIGMA_S_REDUCED)
    sa = np.array(JENSEN_SKIN1_SIGMA_A) * skin_absorption_scale(tone)
    sigma_t = ss + sa
    return _homogeneous(sigma_t, ss / sigma_t)


def _homogeneous(sigma_t, albedo) -> dict:
    """A homogeneous medium dict. Mitsuba reads an ``rgb`` sigma_t as a reflectance (each
    channel in [0, 1]), so the largest channel goes into ``scale``: sigma_t = scale * rgb."""
    sigma_t = np.asarray(sigma_t, dtype=np.float64)
    scale = float(sigma_t.max()) if sigma_t.max() > 0 else 1.0
    return {
        "type": "homogeneous",
        "sigma_t": rgb(sigma_t / scale),
        "albedo": rgb(albedo),
        "scale": scale,
        "phase": {"type": "isotropic"},
    }


def subsurface_skin_bsdf(*, alpha: float = SKIN_BOUNDARY_ALPHA) -> dict:
    """The boundary of subsurface skin: a rough dielectric, skin IOR outside-in."""
    return {
        "type": "roughdielectric",
        "distribution": "ggx",
        "alpha": float(alpha),
        "int_ior": SKIN_IOR,
        "ext_ior": 1.0,
    }


def wet_subsurface_skin_bsdf(*, wetness_attribute: str = "vertex_wetness") -> dict:
    """Subsurface skin's boundary, smoother where the wetness attribute says it is wet.

    Only the gloss changes: the darkening of wet skin comes out of the medium itself (light
    leaves less often through a smoother interface) rather than an albedo scale.
    """
    return {
        "type": "blendbsdf",
        "weight": {"type": "mesh_attribute", "name": wetness_attribute},
        "bsdf_0": subsurface_skin_bsdf(),
        "bsdf_1": subsurface_skin_bsdf(alpha=WET_BOUNDARY_ALPHA),
    }


#: Skin models a stimulus may ask for.
SKIN_MODELS: tuple[str, ...] = ("principled", "subsurface")


def skin_material(tone: float, model: str = "principled", *, wet: bool = False,
                  albedo_attribute: str | None = None) -> tuple[dict, dict | None]:
    """``(bsdf, interior medium or None)`` for a skin ``model`` (see :data:`SKIN_MODELS`).

    ``albedo_attribute`` (per-vertex brows and lips) applies to the principled model; the
    subsurface model keeps a uniform medium.
    """
    if model == "principled":
        if wet:
            return wet_skin_bsdf(tone, albedo_attribute=albedo_attribute), None
        return skin_bsdf(tone, albedo_attribute=albedo_attribute), None
    if model == "subsurface":
        bsdf = wet_subsurface_skin_bsdf() if wet else subsurface_skin_bsdf()
        return bsdf, skin_medium(tone)
    raise InputError(f"unknown skin model {model!r}; valid: {', '.join(SKIN_MODELS)}")
