"""Material dicts (the ``mi.load_dict`` convention) for skin, eyes and water.

The skin tone scale is fxgen's own: 0 is very light, 1 very dark. It interpolates, in log space,
between linear-sRGB diffuse albedos of measured skin reflectance at the light, medium and dark
ends (rounded from the ranges reported for human skin in the visible: about 0.6/0.45/0.38 for
very light skin down to about 0.10/0.06/0.045 for very dark skin, red/green/blue).
"""

from __future__ import annotations

import numpy as np

from fxgen.errors import InputError

#: Skin tone anchors: tone -> linear sRGB albedo.
SKIN_TONE_ANCHORS: tuple[tuple[float, tuple[float, float, float]], ...] = (
    (0.0, (0.62, 0.46, 0.38)),
    (0.3, (0.48, 0.31, 0.23)),
    (0.6, (0.28, 0.16, 0.10)),
    (1.0, (0.10, 0.058, 0.042)),
)
#: Index of refraction of skin's outer layer (stratum corneum), about 1.4 to 1.55.
SKIN_IOR = 1.4
#: Water, for tears.
WATER_IOR = 1.333
#: Cornea (Gullstrand's schematic eye).
CORNEA_IOR = 1.376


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


def skin_bsdf(tone: float, *, roughness: float = 0.45) -> dict:
    """The fast default skin: a principled BSDF with skin's IOR and a moderate roughness."""
    return {
        "type": "principled",
        "base_color": rgb(skin_albedo(tone)),
        "roughness": float(roughness),
        "specular": _principled_specular(SKIN_IOR),
    }


#: How wet skin differs from dry: albedo scale (a water film darkens skin by trapping light
#: through internal reflection) and the roughness of the glossy film.
WET_ALBEDO_SCALE = 0.75
WET_ROUGHNESS = 0.12


def wet_skin_bsdf(tone: float, *, wetness_attribute: str = "vertex_wetness",
                  roughness: float = 0.45) -> dict:
    """Skin that is darker and glossier where the per-vertex wetness attribute says so.

    A ``blendbsdf`` between dry skin (weight 0) and wet skin (weight 1), weighted by the mesh
    attribute ``wetness_attribute`` (in [0, 1]).
    """
    wet = skin_bsdf(tone, roughness=WET_ROUGHNESS)
    wet["base_color"] = rgb(skin_albedo(tone) * WET_ALBEDO_SCALE)
    wet["specular"] = _principled_specular(WATER_IOR)
    return {
        "type": "blendbsdf",
        "weight": {"type": "mesh_attribute", "name": wetness_attribute},
        "bsdf_0": skin_bsdf(tone, roughness=roughness),
        "bsdf_1": wet,
    }


def part_bsdf(material: str, *, iris_color=(0.16, 0.085, 0.035)) -> dict:
    """BSDF dict for a face part's material (see :data:`fxgen.face.PART_MATERIALS`)."""
    if material == "sclera":
        return {
            "type": "principled",
            "base_color": rgb((0.72, 0.68, 0.64)),
            "roughness": 0.25,
            "specular": _principled_specular(1.376),
        }
    if material == "iris":
        return {"type": "diffuse", "reflectance": rgb(iris_color)}
    if material == "pupil":
        return {"type": "diffuse", "reflectance": rgb((0.008, 0.008, 0.008))}
    if material == "cornea":
        return {"type": "dielectric", "int_ior": CORNEA_IOR, "ext_ior": 1.0}
    raise InputError(f"unknown part material {material!r}; valid: sclera, iris, pupil, cornea")


def water_bsdf() -> dict:
    """Tear water: a smooth dielectric interface, IOR 1.333, for closed shells."""
    return {"type": "dielectric", "int_ior": WATER_IOR, "ext_ior": 1.0}
