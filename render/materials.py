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


#: Redness (:func:`fxgen.face.appearance.redness_densities`): more blood in the superficial
#: dermis. Haemoglobin absorbs green and blue far more than red; the relative absorbance per
#: linear-sRGB channel (oxy-haemoglobin over the channels' bands, roughly) and, per region,
#: the absorbance at full redness and density: ``albedo *= exp(-k * density * redness * A)``,
#: so full redness leaves about 70 % of the green around the eyes and on the nose tip, 80 % on
#: the cheeks, and the red channel nearly untouched. Redness 0 multiplies by nothing.
REDNESS_ABSORBANCE = (0.05, 1.0, 0.8)
REDNESS_STRENGTH = {"eyes": 0.36, "nose": 0.36, "cheeks": 0.22}
#: The caruncle: pink, moist conjunctiva-like tissue (linear sRGB), and the gloss of its film.
CARUNCLE_ALBEDO = (0.50, 0.20, 0.19)
CARUNCLE_ROUGHNESS = 0.12
#: The skin's fine relief (:mod:`fxgen.face.relief`): the texture-coordinate set and the
#: per-vertex attribute that says how much of it shows; the caruncle's moist-film weight.
RELIEF_ATTRIBUTE = "vertex_relief"
CARUNCLE_ATTRIBUTE = "vertex_caruncle"


def redness_factor(densities, amounts) -> np.ndarray | None:
    """(n, 3) albedo factors of redness (see :data:`REDNESS_ABSORBANCE`): ``densities`` by
    region ((n,) each), ``amounts`` by region (0..1); None when every amount is 0."""
    terms = [(densities[k], REDNESS_STRENGTH[k] * float(a))
             for k, a in (amounts or {}).items() if k in REDNESS_STRENGTH and a > 0.0]
    if not terms or densities is None:
        return None
    k = sum(np.asarray(d, float) * a for d, a in terms)
    return np.exp(-k[:, None] * np.asarray(REDNESS_ABSORBANCE))


def caruncle_albedo(tone: float) -> np.ndarray:
    """(3,) the caruncle's albedo for a skin tone (darkened like the mucosa)."""
    return np.asarray(CARUNCLE_ALBEDO) * (mucosa_albedo(tone) / np.asarray(MUCOSA_ALBEDO))


def skin_albedo_map(tone: float, brow=None, lip=None, *, complexion=None,
                    mucosa=None, redness=None, caruncle=None) -> np.ndarray:
    """(n, 3) linear albedo per skin vertex: skin of ``tone`` with lips and brows where the
    densities ``lip`` and ``brow`` (each (n,) in [0, 1], see :mod:`fxgen.face.appearance`) say,
    the regional ``complexion`` (a dict of such densities by :data:`COMPLEXION_TINTS` names),
    ``redness`` (an (n, 3) factor, :func:`redness_factor`), the sockets' ``mucosa`` and the
    ``caruncle`` (densities (n,)). Without ``redness`` and ``caruncle`` exactly as before
    they existed."""
    given = [a for a in (brow, lip, mucosa, caruncle, *(complexion or {}).values())
             if a is not None]
    n = len(given[0]) if given else len(redness)
    albedo = np.tile(skin_albedo(tone), (n, 1))
    for region, density in (complexion or {}).items():
        albedo *= 1.0 + np.asarray(density, float)[:, None] * (np.asarray(COMPLEXION_TINTS[region]) - 1.0)
    if redness is not None:
        albedo *= np.asarray(redness, float)
    if lip is not None:
        albedo *= 1.0 + np.asarray(lip, float)[:, None] * (np.asarray(LIP_TINT) - 1.0)
    if brow is not None:
        a = BROW_COVERAGE * np.asarray(brow, float)[:, None]
        albedo = albedo * (1.0 - a) + a * np.asarray(BROW_HAIR_ALBEDO)
    if mucosa is not None:
        m = np.asarray(mucosa, float)[:, None]
        albedo = albedo * (1.0 - m) + m * mucosa_albedo(tone)
    if caruncle is not None:
        c = np.asarray(caruncle, float)[:, None]
        albedo = albedo * (1.0 - c) + c * caruncle_albedo(tone)
    return albedo.astype(np.float32)


def skin_relief_bsdf(bsdf: dict, normal_map, *, weight_attribute: str | None = RELIEF_ATTRIBUTE
                     ) -> dict:
    """``bsdf`` (whatever :func:`skin_material` gives, wet or dry) under the skin's fine relief:
    Mitsuba's ``normalmap`` adapter with ``normal_map`` ((h, w, 3) unit tangent-space normals,
    :func:`fxgen.face.relief.relief_normal_map`; stored as ``(n + 1) / 2``, raw, tiled by
    ``repeat``), read through the skin's texture coordinates. With ``weight_attribute`` a
    ``blendbsdf`` from the plain ``bsdf`` (weight 0) to the relieved one (1) by that per-vertex
    attribute (:func:`fxgen.face.appearance.relief_density`), so the relief fades out where
    the texture coordinates are poor and on mucosa."""
    encoded = (np.asarray(normal_map, np.float32) + 1.0) * 0.5
    relieved = {"type": "normalmap",
                "normalmap": {"type": "bitmap", "data": encoded, "raw": True,
                              "wrap_mode": "repeat", "filter_type": "bilinear"},
                "bsdf": bsdf}
    if weight_attribute is None:
        return relieved
    return {"type": "blendbsdf", "weight": {"type": "mesh_attribute", "name": weight_attribute},
            "bsdf_0": bsdf, "bsdf_1": relieved}


def moist_caruncle_bsdf(bsdf: dict, *, albedo_attribute: str = ALBEDO_ATTRIBUTE,
                        weight_attribute: str = CARUNCLE_ATTRIBUTE) -> dict:
    """``bsdf`` with the caruncle's moist film: a ``blendbsdf`` toward a glossy principled
    surface (:data:`CARUNCLE_ROUGHNESS`, water's specular) of the same per-vertex albedo,
    weighted by the per-vertex caruncle density."""
    moist = {"type": "principled",
             "base_color": {"type": "mesh_attribute", "name": albedo_attribute, "scale": 1.0},
             "roughness": CARUNCLE_ROUGHNESS, "specular": _principled_specular(WATER_IOR)}
    return {"type": "blendbsdf", "weight": {"type": "mesh_attribute", "name": weight_attribute},
            "bsdf_0": bsdf, "bsdf_1": moist}


def _base_color(tone: float, albedo_attribute: str | None, scale: float = 1.0) -> dict:
    if albedo_attribute is None:
        return rgb(skin_albedo(tone) * scale)
    return {"type": "mesh_attribute", "name": albedo_attribute, "scale": float(scale)}


#: How much more often the skin's principled BSDF samples its diffuse lobe than its specular
#: one (Mitsuba's ``diffuse_reflectance_sampling_rate``; its default, 1, samples them half and
#: half). Dry skin reflects about 3 % at its surface against an albedo of 0.1 to 0.6, so half
#: the BSDF samples went to a lobe that carries a few percent of the light. Measured on the eye
#: close-up of ``fxgen bench noise`` at 64 spp (relative RMSE on the skin, two seeds): 0.0358
#: at 1, 0.0332 at 4, 0.0325 at 9, 0.0328 at 16, 0.0330 at 30, the mean unchanged (the rate
#: moves samples, not the light: unbiased at any value). Damp skin, whose glossy film is
#: the wet look, keeps Mitsuba's default.
SKIN_DIFFUSE_SAMPLING_RATE = 9.0


def skin_bsdf(tone: float, *, roughness: float = 0.45, albedo_attribute: str | None = None) -> dict:
    """The fast default skin: a principled BSDF with skin's IOR and a moderate roughness,
    sampling its diffuse lobe :data:`SKIN_DIFFUSE_SAMPLING_RATE` times as often as its
    specular one.

    With ``albedo_attribute`` the base colour is read per vertex from that mesh attribute
    (see :func:`skin_albedo_map`) instead of the uniform tone.
    """
    return {
        "type": "principled",
        "base_color": _base_color(tone, albedo_attribute),
        "roughness": float(roughness),
        "specular": _principled_specular(SKIN_IOR),
        "diffuse_reflectance_sampling_rate": SKIN_DIFFUSE_SAMPLING_RATE,
    }


#: Wet skin. Two kinds of wet, by two per-vertex weights (see :func:`wet_skin_bsdf`):
#:
#: * skin *under a modelled water shell* (``vertex_submerged`` = 1, from
#:   :func:`render.submersion.submerged_weight`): the shell's own surface reflects and refracts,
#:   and the light it sends back down (the internal reflection that darkens wet things, Lekner &
#:   Dorf 1988) is traced by the path tracer. The skin there meets water, not air: its surface
#:   reflection is that of the relative index SKIN_IOR / WATER_IOR (normal-incidence
#:   reflectance 0.06 %, against 2.8 % in air), and, its boundary being nearly index-matched,
#:   more of the light scattered inside it leaves it (:func:`render.optics.immersed_albedo`).
#:   No albedo scale: any darkening comes out of the traced optics.
#: * *damp* skin with no shell over it (``vertex_wetness`` where ``vertex_submerged`` is 0: the
#:   fade around a film, the skin a drip has wet): a film too thin to model, whose optics are
#:   put into the BSDF analytically: the immersed skin under Lekner & Dorf's water layer
#:   (:func:`render.optics.wet_film_albedo`, a factor of about 0.99 on skin's albedo) and the
#:   water's smooth surface reflection (index WATER_IOR, roughness WET_ROUGHNESS).
WET_ROUGHNESS = 0.12
WETNESS_ATTRIBUTE = "vertex_wetness"
SUBMERGED_ATTRIBUTE = "vertex_submerged"
#: Suffix of the per-vertex albedo of the skin immersed in water (``vertex_albedo`` + this).
IMMERSED_SUFFIX = "_immersed"


def immersed_skin_albedo(albedo) -> np.ndarray:
    """Diffuse albedo (same shape, float32) of skin under water, from its albedo in air:
    :func:`render.optics.immersed_albedo` with SKIN_IOR against air and WATER_IOR. At most
    0.98 (a base colour above it would let the principled BSDF reflect more than it gets)."""
    from render.optics import immersed_albedo

    out = immersed_albedo(np.asarray(albedo, np.float64), SKIN_IOR, 1.0, WATER_IOR)
    return np.minimum(out, 0.98).astype(np.float32)


def damp_skin_factor(tone: float) -> np.ndarray:
    """(3,) factor on skin's albedo under a thin, unmodelled water film
    (:func:`render.optics.wet_film_albedo` over the albedo), for the skin of ``tone``; it
    hardly depends on the albedo (0.988-0.993 from albedo 0.6 to 0.1)."""
    from render.optics import wet_film_albedo

    a = skin_albedo(tone)
    return wet_film_albedo(a, SKIN_IOR, WATER_IOR) / a


def _scaled_base_color(tone: float, albedo_attribute: str | None, factor) -> dict:
    factor = np.asarray(factor, np.float64)
    if albedo_attribute is None:
        return rgb(skin_albedo(tone) * factor)
    # per-vertex albedo: one scale (the factor varies by < 0.5 % over skin albedos)
    return {"type": "mesh_attribute", "name": albedo_attribute, "scale": float(factor.mean())}


def submerged_skin_bsdf(tone: float, *, roughness: float = 0.45,
                        albedo_attribute: str | None = None) -> dict:
    """Skin under water: :func:`skin_bsdf` with the immersed albedo
    (:func:`immersed_skin_albedo`; per vertex from ``albedo_attribute`` + :data:`IMMERSED_SUFFIX`)
    and the surface reflection of skin against water (relative index SKIN_IOR / WATER_IOR)."""
    bsdf = skin_bsdf(tone, roughness=roughness)
    if albedo_attribute is None:
        bsdf["base_color"] = rgb(immersed_skin_albedo(skin_albedo(tone)))
    else:
        bsdf["base_color"] = {"type": "mesh_attribute", "name": albedo_attribute + IMMERSED_SUFFIX}
    bsdf["specular"] = _principled_specular(SKIN_IOR / WATER_IOR)
    return bsdf


def damp_skin_bsdf(tone: float, *, albedo_attribute: str | None = None) -> dict:
    """Skin under a water film too thin to model: albedo times :func:`damp_skin_factor`, and
    the film's glossy surface reflection (WATER_IOR against air, roughness WET_ROUGHNESS)."""
    bsdf = skin_bsdf(tone, roughness=WET_ROUGHNESS)
    bsdf["base_color"] = _scaled_base_color(tone, albedo_attribute, damp_skin_factor(tone))
    bsdf["specular"] = _principled_specular(WATER_IOR)
    del bsdf["diffuse_reflectance_sampling_rate"]  # the film's gloss is the wet look
    return bsdf


def wet_skin_bsdf(tone: float, *, wetness_attribute: str = WETNESS_ATTRIBUTE,
                  submerged_attribute: str = SUBMERGED_ATTRIBUTE,
                  roughness: float = 0.45, albedo_attribute: str | None = None) -> dict:
    """Skin that is dry, damp or under water, by two per-vertex weights (both in [0, 1]).

    ``blendbsdf(submerged, blendbsdf(wetness, dry, damp), under water)``: where the mesh
    attribute ``submerged_attribute`` is 1 the skin lies inside a tear's water shell
    (:func:`submerged_skin_bsdf`); elsewhere ``wetness_attribute`` blends dry skin
    (:func:`skin_bsdf`) into damp skin (:func:`damp_skin_bsdf`). See the notes above
    :data:`WET_ROUGHNESS`. With ``albedo_attribute`` the mesh also needs that attribute +
    :data:`IMMERSED_SUFFIX` (:func:`immersed_skin_albedo` of it).
    """
    in_air = {
        "type": "blendbsdf",
        "weight": {"type": "mesh_attribute", "name": wetness_attribute},
        "bsdf_0": skin_bsdf(tone, roughness=roughness, albedo_attribute=albedo_attribute),
        "bsdf_1": damp_skin_bsdf(tone, albedo_attribute=albedo_attribute),
    }
    return {
        "type": "blendbsdf",
        "weight": {"type": "mesh_attribute", "name": submerged_attribute},
        "bsdf_0": in_air,
        "bsdf_1": submerged_skin_bsdf(tone, roughness=roughness, albedo_attribute=albedo_attribute),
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


def subsurface_skin_bsdf(*, alpha: float = SKIN_BOUNDARY_ALPHA, ext_ior: float = 1.0) -> dict:
    """The boundary of subsurface skin: a rough dielectric, skin IOR inside, ``ext_ior``
    (air, or water under a tear) outside."""
    return {
        "type": "roughdielectric",
        "distribution": "ggx",
        "alpha": float(alpha),
        "int_ior": SKIN_IOR,
        "ext_ior": float(ext_ior),
    }


def wet_subsurface_skin_bsdf(*, wetness_attribute: str = WETNESS_ATTRIBUTE,
                             submerged_attribute: str = SUBMERGED_ATTRIBUTE) -> dict:
    """Subsurface skin's boundary: smoother where the wetness attribute says it is damp, and
    against water (ext_ior WATER_IOR) where the submerged attribute says a tear's shell covers
    it. Nothing darkens by a constant: the medium, the boundary and the shell trace it."""
    in_air = {
        "type": "blendbsdf",
        "weight": {"type": "mesh_attribute", "name": wetness_attribute},
        "bsdf_0": subsurface_skin_bsdf(),
        "bsdf_1": subsurface_skin_bsdf(alpha=WET_BOUNDARY_ALPHA),
    }
    return {
        "type": "blendbsdf",
        "weight": {"type": "mesh_attribute", "name": submerged_attribute},
        "bsdf_0": in_air,
        "bsdf_1": subsurface_skin_bsdf(ext_ior=WATER_IOR),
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
