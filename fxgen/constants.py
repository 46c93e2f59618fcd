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
