"""Physical facts and defaults that more than one layer uses: each lives here once, by name.

Pure data (standard library only), so that the spec, the geometry, the renderer and the writer
of results can all read them.
"""

#: Index of refraction of water (tears), Mitsuba's ``water``.
WATER_IOR: float = 1.333
#: Index of refraction of the cornea (Gullstrand's schematic eye).
CORNEA_IOR: float = 1.376
#: Index of refraction of skin's outer layer (stratum corneum), about 1.4 to 1.55.
SKIN_IOR: float = 1.4
#: Rec. 709 / sRGB luminance weights of linear RGB.
LUMA_REC709: tuple[float, float, float] = (0.2126, 0.7152, 0.0722)
#: fxgen's skin tone scale runs from 0 (very light) to 1 (very dark); this is the default.
DEFAULT_SKIN_TONE: float = 0.3
#: A point given for the skin (a landmark, a tear's waypoint) may lie this far off it, mm.
SNAP_TOLERANCE_MM: float = 5.0
#: A render's variance image (per-sample variance of R, G, B, header ``spp``) lies beside
#: ``NAME.exr`` as ``NAME`` + this (written by ``outputs``, read by ``render.compare``).
VARIANCE_SUFFIX: str = ".variance.exr"

# --- Tears on skin: wetting ------------------------------------------------------------------
#
# How steeply a tear meets the skin, from published measurements, through Zisman's rule
# (cos theta falls linearly with the liquid's surface tension above the solid's critical
# surface tension, cos theta = 1 - b (gamma - gamma_c)):
#
# - water on human skin with its natural lipids: about 90 degrees (Ginn, Noyes & Jungermann
#   1968, J. Colloid Interface Sci. 26:146, on the finger: above 100 degrees degreased, down
#   to 70 with a lipid film; 90 degrees is the figure cosmetic science quotes for skin);
# - skin's critical surface tension: 22 to 30 mN/m (Schott 1971, J. Pharm. Sci. 60:1893,
#   before and after extracting its lipids), 26 taken;
# - human tears: 42 to 46 mN/m (Nagyova & Tiffany 1999, Curr. Eye Res. 19:4), 44 taken;
#   water 72.8 mN/m.
#
# With these, b = (1 - cos 90) / (72.8 - 26), and tears meet skin at
# acos(1 - (44 - 26) / (72.8 - 26)) = 52 degrees: tears wet skin better than water does.

#: Surface tension of water at 20 C, mN/m.
WATER_SURFACE_TENSION: float = 72.8
#: Surface tension of human tears, mN/m (Nagyova & Tiffany 1999: 42 to 46).
TEAR_SURFACE_TENSION: float = 44.0
#: Critical surface tension of human skin, mN/m (Schott 1971: 22 to 30).
SKIN_CRITICAL_SURFACE_TENSION: float = 26.0
#: Contact angle of water on skin with its natural lipids, degrees (Ginn et al. 1968).
WATER_ON_SKIN_CONTACT_ANGLE_DEG: float = 90.0


def tear_on_skin_contact_angle_deg() -> float:
    """The contact angle of tears on skin (degrees), by Zisman's rule from the figures above:
    about 52."""
    import math

    b = (1.0 - math.cos(math.radians(WATER_ON_SKIN_CONTACT_ANGLE_DEG))) / (
        WATER_SURFACE_TENSION - SKIN_CRITICAL_SURFACE_TENSION)
    return math.degrees(math.acos(1.0 - b * (TEAR_SURFACE_TENSION - SKIN_CRITICAL_SURFACE_TENSION)))


#: The default contact angle of a shedding tear's rivulet on skin, degrees.
TEAR_CONTACT_ANGLE_DEG: float = round(tear_on_skin_contact_angle_deg(), 1)
