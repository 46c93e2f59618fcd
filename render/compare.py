"""Regression diffs of two images: how much and where they differ, and whether that passes.

What people who compare renders expect, on plain arrays (numpy, scipy, scikit-image,
colour-science, flip-evaluator, OpenEXR; never Mitsuba):

* **OpenImageIO idiff's numbers and verdict**: mean error, RMS error, PSNR, the largest error with
  its pixel and channel, the pixels over the warn and fail thresholds, and ``pass`` / ``warn`` /
  ``fail`` from :class:`Thresholds` (``fail``, ``failrelative``, ``failpercent``, ``hardfail``,
  ``allowfailures`` and the ``warn`` counterparts), computed as OIIO's
  ``ImageBufAlgo::compare`` and idiff do (:func:`compare`, :func:`judge`; the few differences are
  listed in :func:`judge` and :func:`compare`).
* **Perceptual differences** of what a viewer sees: FLIP (Andersson et al. 2020, NVIDIA's
  ``flip_evaluator``) at a stated viewing condition (:class:`Viewing`), LDR on display images and
  HDR on linear EXR; SSIM (scikit-image, explicit data range); CIEDE2000 (colour-science).
* **Statistical tests** for noisy Monte Carlo renders, per pixel-channel or per block of pixels,
  Sidak-corrected: :func:`z_test` against a converged reference with a variance image (Mitsuba 3's
  render tests) and :func:`welch_test` between two noisy renders (Jung, Hanika and Dachsbacher,
  JCGT 2020); :func:`stat_compare` reads the images and their ``NAME.variance.exr`` files.

Library code: it raises (:class:`ImageFileError` for a file that cannot be read,
:class:`ImageMismatch` for images of different sizes or channel sets, :class:`InputError` for
anything else a caller got wrong), logs, and never prints or exits. FLIP's Python package prints
and calls ``sys.exit`` on arguments it dislikes (and on an HDR reference with no light), so
everything handed to it is checked and made safe first (:func:`flip_error_map`).

This module reads images itself (OpenEXR and pypng) rather than through :mod:`outputs.images`:
the layers keep ``render`` and ``outputs`` apart. :func:`display_image` re-derives fxgen's display
transform (``outputs.images.display_codes``) from its definition; a test holds the two equal on a
real render's EXR and PNG.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fxgen.constants import VARIANCE_SUFFIX
from fxgen.errors import FxgenError, InputError
from render.metrics import FLIP_PPD

__all__ = [
    "FLIP_MODES",
    "FLIP_STATS",
    "MASK_MODES",
    "MIN_PASS_FRACTION",
    "MIN_VARIANCE",
    "SIGNIFICANCE",
    "STATUSES",
    "VARIANCE_SUFFIX",
    "Comparison",
    "ImageData",
    "ImageFileError",
    "ImageMismatch",
    "StatResult",
    "Thresholds",
    "Viewing",
    "WorstTest",
    "compare",
    "display_image",
    "flip_error_map",
    "flip_weighted_median",
    "image_from_array",
    "judge",
    "load_mask",
    "read_image",
    "read_variance",
    "stat_compare",
    "variance_path",
    "welch_test",
    "z_test",
]

log = logging.getLogger(__name__)

#: A comparison's verdicts, mildest first.
STATUSES = ("pass", "warn", "fail")
#: The FLIP statistics a threshold can be put on.
FLIP_STATS = ("mean", "weighted_median", "max")
#: Compare only inside the mask (nonzero) or only outside it.
MASK_MODES = ("inside", "outside")
#: ``auto``: HDR-FLIP on linear images (EXR), LDR-FLIP on display images (PNG).
FLIP_MODES = ("auto", "ldr", "hdr")
#: The largest viewing condition handed to FLIP, in pixels per degree. FLIP's filters grow with
#: it; a 4K display 2 m away is about 140.
MAX_PPD = 1000.0
#: Floor on per-sample variances in the statistical tests (Mitsuba's render tests use 1e-4): a
#: pixel without noise (the background, a light seen directly) would otherwise fail on float
#: rounding between machines.
MIN_VARIANCE = 1e-4
#: Family-wise significance level of the statistical tests, before the Sidak correction.
SIGNIFICANCE = 0.01
#: A statistical test passes when at least this fraction of its tests pass (Mitsuba's 99.75 %).
MIN_PASS_FRACTION = 0.9975

_EXR_MAGIC = b"\x76\x2f\x31\x01"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_RGB = ("R", "G", "B")


class ImageFileError(InputError):
    """An image (or mask, or variance image) that is missing, unreadable, or not an OpenEXR or
    PNG file (idiff's "file error")."""


class ImageMismatch(InputError):
    """Two images that cannot be compared pixel by pixel: different sizes, or no channels in
    common (idiff's "different size")."""


# -- images ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ImageData:
    """One image as it is compared.

    Attributes
    ----------
    source : str
        Where it came from (a file, or ``<array>``), for messages.
    domain : {"linear", "display"}
        Linear scene values (an EXR) or display values (a PNG's code values divided by
        ``2**bits - 1``, as idiff reads them).
    channels : tuple of str
        Channel names, in the order of :attr:`pixels`: ``R, G, B, A`` first where present, then
        the others by name (an EXR); ``Y``, ``YA``, ``RGB`` or ``RGBA`` (a PNG).
    pixels : (h, w, c) float32
        The values.
    header : dict of str to str
        The EXR's string attributes (fxgen writes ``spp``, ``fxgen_spec``, ...); empty for a PNG.
    bits : int or None
        A PNG's bit depth (8 or 16); for a display image made from an EXR, the bits it was
        quantised to.
    parts : int
        How many parts the file holds; only the first is read (as idiff without ``-a``).
    """

    source: str
    domain: str
    channels: tuple
    pixels: np.ndarray = field(repr=False)
    header: dict = field(default_factory=dict, repr=False)
    bits: int | None = None
    parts: int = 1

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    def take(self, names) -> np.ndarray:
        """(h, w, len(names)) float32: the named channels, in that order."""
        idx = [self.channels.index(n) for n in names]
        return self.pixels[..., idx]

    def colour(self) -> np.ndarray | None:
        """(h, w, 3) float32: R, G, B (a grey image's Y repeated), or None if it has neither."""
        if all(c in self.channels for c in _RGB):
            return self.take(_RGB)
        if "Y" in self.channels:
            return np.repeat(self.take(("Y",)), 3, axis=2)
        return None


def _channel_order(names) -> tuple:
    first = [c for c in ("R", "G", "B", "A") if c in names]
    return tuple(first + sorted(n for n in names if n not in first))


def image_from_array(pixels, *, channels=None, domain: str = "linear", source: str = "<array>",
                     header=None, bits: int | None = None) -> ImageData:
    """An :class:`ImageData` from an array: (h, w) or (h, w, c) values.

    ``channels`` defaults to ``Y``, ``YA``, ``RGB`` or ``RGBA`` by the channel count (else
    ``C0, C1, ...``). ``domain="display"`` means values in [0, 1] that are already display-encoded
    (a PNG's code values divided by ``2**bits - 1``).

    Examples
    --------
    >>> img = image_from_array(np.zeros((4, 6, 3)))
    >>> img.channels, img.width, img.height
    (('R', 'G', 'B'), 6, 4)
    """
    a = np.asarray(pixels, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[0] == 0 or a.shape[1] == 0 or a.shape[2] == 0:
        raise InputError(f"{source}: expected an (h, w) or (h, w, c) image, got shape {a.shape}")
    if domain not in ("linear", "display"):
        raise InputError(f"{source}: domain {domain!r}: expected 'linear' or 'display'")
    if channels is None:
        channels = {1: ("Y",), 2: ("Y", "A"), 3: _RGB, 4: ("R", "G", "B", "A")}.get(
            a.shape[2], tuple(f"C{i}" for i in range(a.shape[2])))
    channels = tuple(str(c) for c in channels)
    if len(channels) != a.shape[2] or len(set(channels)) != len(channels):
        raise InputError(f"{source}: {len(channels)} distinct channel names expected for "
                         f"{a.shape[2]} channels, got {list(channels)}")
    return ImageData(source, domain, channels, a, dict(header or {}), bits)


def read_image(path, *, what: str = "image") -> ImageData:
    """Read an OpenEXR (every channel, by name; the first part) or PNG (8 or 16 bits) image.

    The kind is told by the file's first bytes, not its name. ``what`` names the file in
    messages (``"reference"``, ``"--mask"``).

    Raises
    ------
    ImageFileError
        The file is missing, a folder, unreadable, truncated, or not an OpenEXR or PNG image.
    """
    path = Path(path)
    if not path.exists():
        raise ImageFileError(f"{what} {path}: no such file")
    if path.is_dir():
        raise ImageFileError(f"{what} {path}: is a folder (expected an OpenEXR or PNG image)")
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as err:
        raise ImageFileError(f"{what} {path}: cannot be read ({err.strerror})") from None
    if head.startswith(_EXR_MAGIC):
        return _read_exr(path, what)
    if head == _PNG_MAGIC:
        return _read_png(path, what)
    raise ImageFileError(f"{what} {path}: not an OpenEXR or PNG image")


def _read_exr(path: Path, what: str) -> ImageData:
    import OpenEXR

    from fxgen.fileio import native_output_captured

    try:
        with native_output_captured(), OpenEXR.File(str(path), separate_channels=True) as f:
            parts = f.parts
            if not parts:
                raise ValueError("no image data (truncated or corrupt)")
            part = parts[0]
            header = {k: v for k, v in part.header.items() if isinstance(v, str)}
            chans = {}
            for name, ch in part.channels.items():
                if ch.pixels is None:
                    raise ValueError(f"channel {name!r} holds no pixels (truncated or corrupt)")
                if ch.xSampling != 1 or ch.ySampling != 1:
                    raise ValueError(f"channel {name!r} is subsampled, which is not supported")
                chans[name] = np.asarray(ch.pixels, dtype=np.float32)
            n_parts = len(parts)
    except (RuntimeError, ValueError, IndexError, OSError, TypeError) as err:
        raise ImageFileError(f"{what} {path}: cannot be read as OpenEXR ({err})") from None
    if not chans:
        raise ImageFileError(f"{what} {path}: the EXR holds no channels")
    shapes = {a.shape for a in chans.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ImageFileError(f"{what} {path}: channels of different sizes {sorted(shapes)}")
    names = _channel_order(chans)
    pixels = np.stack([chans[n] for n in names], axis=-1)
    return ImageData(str(path), "linear", names, pixels, header, None, n_parts)


def _read_png(path: Path, what: str) -> ImageData:
    import zlib

    import png

    try:
        w, h, rows, info = png.Reader(filename=str(path)).asDirect()
        bits = 16 if info["bitdepth"] > 8 else 8
        codes = np.vstack([np.asarray(r, dtype=np.uint16 if bits == 16 else np.uint8)
                           for r in rows]).reshape(h, w, info["planes"])
    except (png.Error, ValueError, OSError, EOFError, zlib.error) as err:
        raise ImageFileError(f"{what} {path}: cannot be read as PNG ({err})") from None
    # idiff reads integer images as code / (2**bits - 1) in single precision.
    pixels = codes.astype(np.float32) / np.float32(2**bits - 1)
    channels = {1: ("Y",), 2: ("Y", "A"), 3: _RGB, 4: ("R", "G", "B", "A")}[info["planes"]]
    return ImageData(str(path), "display", channels, pixels, {}, bits)


def _as_image(x, what: str) -> ImageData:
    if isinstance(x, ImageData):
        return x
    if isinstance(x, np.ndarray):
        return image_from_array(x, source=f"<{what} array>")
    return read_image(x, what=what)


def _display_settings(header: dict) -> tuple[float, tuple, int]:
    """(exposure in EV, background, bits) of fxgen's display image, from an EXR header's
    ``fxgen_spec`` (its ``render`` table); (0, black, 8) for an EXR fxgen did not write."""
    try:
        render = json.loads(header["fxgen_spec"])["render"]
        ev = float(render.get("exposure_ev", 0.0))
        bg = tuple(float(v) for v in render.get("background", (0.0, 0.0, 0.0)))
        bits = int(render.get("png_bits", 8))
        if math.isfinite(ev) and len(bg) == 3 and all(map(math.isfinite, bg)) and bits in (8, 16):
            return ev, bg, bits
    except (KeyError, ValueError, TypeError, AttributeError):
        pass
    return 0.0, (0.0, 0.0, 0.0), 8


def _colour():
    import warnings

    with warnings.catch_warnings():  # colour warns that matplotlib is absent; we never plot
        warnings.simplefilter("ignore")
        import colour
    return colour


def display_image(img: ImageData, *, bits: int | None = None) -> ImageData:
    """The display image a viewer is shown: R, G, B in [0, 1], sRGB-encoded code values.

    A display image (PNG) is returned as it is (its colour channels; grey repeated to R, G, B;
    alpha dropped). A linear image (EXR) is put through fxgen's display transform, with the
    settings in its header's ``fxgen_spec`` where fxgen wrote it (exposure, background, PNG bits;
    else 0 EV, black, 8 bits): linear RGB over the background by its alpha, times
    ``2**exposure_ev``, NaN as 0, clipped to [0, 1], sRGB-encoded by colour-science (IEC
    61966-2-1), rounded to ``bits`` (default: the header's) code values, divided by
    ``2**bits - 1``. For an EXR fxgen wrote, that is its PNG, code for code.

    Raises
    ------
    InputError
        The image has neither R, G, B nor Y.
    """
    if img.domain == "display":
        rgb = img.colour()
        if rgb is None:
            raise InputError(f"{img.source}: no R, G, B or Y channel to display")
        return ImageData(img.source, "display", _RGB, rgb, img.header, img.bits, img.parts)
    ev, background, header_bits = _display_settings(img.header)
    bits = bits or header_bits
    rgb = img.colour()
    if rgb is None:
        raise InputError(f"{img.source}: no R, G, B or Y channel to display")
    x = rgb.astype(np.float64)
    if "A" in img.channels:
        alpha = img.take(("A",)).astype(np.float64)
        x = x + (1.0 - np.clip(alpha, 0.0, 1.0)) * np.asarray(background, dtype=np.float64)
    x = np.clip(np.nan_to_num(x) * 2.0**ev, 0.0, 1.0)
    top = 2**bits - 1
    codes = np.rint(_colour().cctf_encoding(x, function="sRGB") * top)
    return ImageData(img.source, "display", _RGB, (codes / top).astype(np.float32), img.header,
                     bits, img.parts)


# -- masks ----------------------------------------------------------------------------------------


def load_mask(mask, *, shape: tuple[int, int], channel: str | None = None,
              what: str = "mask") -> np.ndarray:
    """(h, w) bool: where a mask is nonzero (NaN counts as zero).

    ``mask`` is an array, an :class:`ImageData` or a file: a PNG (grey: its value; colour: any
    colour channel nonzero; alpha is ignored) or an EXR (``channel``, else its only channel,
    else any of R, G, B nonzero when it has nothing else; a pair's with-tear EXR from
    ``fxgen render --pair`` holds ``tear_mask`` and ``diff_mask``).

    Raises
    ------
    InputError
        The mask is not the images' size (``shape``, (h, w)), lacks ``channel``, or has several
        channels and none was named.
    """
    if isinstance(mask, np.ndarray) and mask.ndim == 2:
        values = mask.astype(np.float64)
        source = "mask array"
    else:
        img = mask if isinstance(mask, ImageData) else (
            image_from_array(mask, source="mask array") if isinstance(mask, np.ndarray)
            else read_image(mask, what=what))
        source = f"{what} {img.source}"
        names = img.channels
        if channel is not None:
            if channel not in names:
                raise InputError(f"{source}: no channel {channel!r} (it has {', '.join(names)})")
            values = img.take((channel,))[..., 0]
        elif len(names) == 1:
            values = img.pixels[..., 0]
        elif img.domain == "display" or set(names) <= {"R", "G", "B", "A", "Y"}:
            colour = [c for c in names if c != "A"] or list(names)
            values = np.abs(np.nan_to_num(img.take(colour))).max(axis=-1)
        else:
            raise InputError(f"{source}: has channels {', '.join(names)}: name the one to use "
                             "as the mask")
    if values.shape != tuple(shape):
        raise InputError(f"{source} is {values.shape[1]}x{values.shape[0]} pixels, expected "
                         f"{shape[1]}x{shape[0]} (the images' size)")
    return np.nan_to_num(values, nan=0.0) != 0


# -- thresholds and viewing conditions -------------------------------------------------------------


def _number(name: str, value, *, low: float = 0.0, high: float = math.inf,
            allow_inf: bool = True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} {value!r}: expected a number") from None
    if math.isnan(v) or v < low or v > high or (math.isinf(v) and not allow_inf):
        top = "" if math.isinf(high) else f" and at most {high:g}"
        raise InputError(f"{name} {value!r}: expected a number of at least {low:g}{top}"
                         + (" (inf for none)" if allow_inf and math.isinf(high) else ""))
    return v


@dataclass(frozen=True)
class Thresholds:
    """When a comparison passes, warns or fails: idiff's thresholds, plus one on FLIP.

    A pixel is **over** ``fail`` when, in any of its channels, the absolute difference
    ``e = |a - b|`` exceeds ``fail`` **and** the relative difference ``e / ((|a| + |b|) / 2)``
    (0 where both are 0) exceeds ``failrelative``; the same for ``warn`` and ``warnrelative``.
    With the relative thresholds at their default 0 this is the plain absolute test; with
    ``fail=0`` and ``failrelative=r`` a purely relative one. That is OIIO's
    ``ImageBufAlgo::compare``. Percentages are of the pixels compared (inside a mask: of its
    pixels). :func:`judge` turns the counts into the verdict.

    Attributes
    ----------
    fail, warn : float
        Absolute thresholds (idiff's ``-fail``, ``-warn``; default 1e-6 each).
    failrelative, warnrelative : float
        Relative thresholds (``-failrelative``, ``-warnrelative``; default 0).
    failpercent, warnpercent : float
        The percentage of pixels allowed over ``fail`` / ``warn`` (default 0).
    hardfail, hardwarn : float
        Fail / warn when the largest error exceeds this (default infinity: never).
    allowfailures : int
        This many pixels may be over ``fail`` by any amount, ``hardfail`` included (default 0).
    flip_fail, flip_warn : float or None
        Fail / warn when the FLIP statistic ``flip_stat`` exceeds this (default None: no test).
    flip_stat : {"mean", "weighted_median", "max"}
        Which FLIP statistic the FLIP thresholds apply to.
    """

    fail: float = 1e-6
    failrelative: float = 0.0
    failpercent: float = 0.0
    hardfail: float = math.inf
    allowfailures: int = 0
    warn: float = 1e-6
    warnrelative: float = 0.0
    warnpercent: float = 0.0
    hardwarn: float = math.inf
    flip_fail: float | None = None
    flip_warn: float | None = None
    flip_stat: str = "mean"

    def __post_init__(self):
        for name in ("fail", "failrelative", "hardfail", "warn", "warnrelative", "hardwarn"):
            object.__setattr__(self, name, _number(name, getattr(self, name)))
        for name in ("failpercent", "warnpercent"):
            object.__setattr__(self, name, _number(name, getattr(self, name), high=100.0))
        n = self.allowfailures
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f"allowfailures {n!r}: expected a whole number of pixels, 0 or more")
        object.__setattr__(self, "allowfailures", int(n))
        for name in ("flip_fail", "flip_warn"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _number(name, v, high=1.0, allow_inf=False))
        if self.flip_stat not in FLIP_STATS:
            raise InputError(f"flip_stat {self.flip_stat!r}: expected one of {', '.join(FLIP_STATS)}")


@dataclass(frozen=True)
class Viewing:
    """The viewing condition FLIP assumes: pixels per degree of visual angle, given directly or
    by a display.

    ``Viewing(ppd=67)``, or ``Viewing(distance_m=0.7, width_px=3840, width_m=0.7)``: a display
    ``width_m`` metres and ``width_px`` pixels wide, seen from ``distance_m`` metres, gives
    ``ppd = distance_m * (width_px / width_m) * pi / 180`` (FLIP's own formula, the pixels in one
    degree at the display's centre). Computed here and handed to FLIP as ``ppd``, so the order of
    FLIP's ``vc`` list (distance, width in pixels, width in metres in the Python API; distance,
    width in metres, width in pixels on its command line) cannot be mixed up: mixed up, it
    silently gives about 2e-6 ppd. The default is FLIP's 67 ppd
    (:data:`render.metrics.FLIP_PPD`).

    Examples
    --------
    >>> round(Viewing(distance_m=0.7, width_px=3840, width_m=0.7).ppd, 2)
    67.02
    """

    ppd: float | None = None
    distance_m: float | None = None
    width_px: float | None = None
    width_m: float | None = None

    def __post_init__(self):
        display = (self.distance_m, self.width_px, self.width_m)
        given = [v is not None for v in display]
        if self.ppd is not None and any(given):
            raise InputError("viewing: give ppd or a display (distance_m, width_px, width_m), "
                             "not both")
        if any(given) and not all(given):
            raise InputError("viewing: a display needs all of distance_m, width_px and width_m")
        if all(given):
            for name, v in zip(("distance_m", "width_px", "width_m"), display):
                object.__setattr__(self, name, _number(f"viewing {name}", v, low=1e-300,
                                                       allow_inf=False))
            ppd = self.distance_m * (self.width_px / self.width_m) * math.pi / 180.0
        else:
            ppd = FLIP_PPD if self.ppd is None else _number("viewing ppd", self.ppd, low=1e-300,
                                                            allow_inf=False)
        if not 0.0 < ppd <= MAX_PPD:
            raise InputError(f"viewing: {ppd:.4g} pixels per degree is outside (0, {MAX_PPD:g}] "
                             f"({self.describe(ppd)})")
        object.__setattr__(self, "ppd", float(ppd))

    def describe(self, ppd: float | None = None) -> str:
        """The condition in words: ``67 ppd`` or ``0.7 m from a 0.7 m wide, 3840 px display:
        67.02 ppd``."""
        ppd = self.ppd if ppd is None else ppd
        if self.distance_m is None:
            return f"{ppd:.4g} ppd"
        return (f"{self.distance_m:g} m from a {self.width_m:g} m wide, {self.width_px:g} px "
                f"display: {ppd:.4g} ppd")


def judge(*, pixels: int, fail_count: int, warn_count: int, max_error: float,
          thresholds: Thresholds, flip_value: float | None = None) -> tuple[str, tuple]:
    """The verdict on a comparison's counts: (``"pass"`` | ``"warn"`` | ``"fail"``, reasons).

    idiff's rules (OpenImageIO 3.2's ``idiff.cpp``), with ``t`` the thresholds:

    * **fail** when more than ``t.allowfailures`` pixels are over ``t.fail`` **and** either more
      than ``t.failpercent`` % of the pixels are, or the largest error exceeds ``t.hardfail``;
    * else **warn** when more than ``t.warnpercent`` % of the pixels are over ``t.warn``, or the
      largest error exceeds ``t.hardwarn``;
    * else **pass**.

    One difference, on purpose: idiff 3.2.2 passes outright whenever no more than
    ``allowfailures`` pixels fail (0 by default), before it looks at the warn thresholds, so it
    never warns unless failures are allowed by ``failpercent``. Here the warn rule is applied
    whenever the fail rule did not fire, so a warning is a warning: pixels over ``warn`` but not
    ``fail`` (and failures forgiven by ``allowfailures``) warn.

    FLIP: fail when ``flip_value`` (the statistic ``t.flip_stat``) exceeds ``t.flip_fail``, warn
    when it exceeds ``t.flip_warn``. The reasons are those of the verdict's level.
    """
    t = thresholds
    fails, warns = [], []
    pct = (lambda n: 100.0 * n / pixels if pixels else 0.0)
    if fail_count > t.allowfailures:
        if fail_count > t.failpercent / 100.0 * pixels:
            fails.append(f"{fail_count} pixels ({pct(fail_count):.3g}%) over fail {t.fail:g}"
                         f"{_rel(t.failrelative)}, more than failpercent {t.failpercent:g}%"
                         + (f" and allowfailures {t.allowfailures}" if t.allowfailures else ""))
        if max_error > t.hardfail:
            fails.append(f"max error {max_error:g} over hardfail {t.hardfail:g}")
    if warn_count > t.warnpercent / 100.0 * pixels:
        warns.append(f"{warn_count} pixels ({pct(warn_count):.3g}%) over warn {t.warn:g}"
                     f"{_rel(t.warnrelative)}, more than warnpercent {t.warnpercent:g}%")
    if max_error > t.hardwarn:
        warns.append(f"max error {max_error:g} over hardwarn {t.hardwarn:g}")
    if flip_value is not None:
        stat = t.flip_stat.replace("_", " ")
        if t.flip_fail is not None and flip_value > t.flip_fail:
            fails.append(f"FLIP {stat} {flip_value:.4g} over flip_fail {t.flip_fail:g}")
        if t.flip_warn is not None and flip_value > t.flip_warn:
            warns.append(f"FLIP {stat} {flip_value:.4g} over flip_warn {t.flip_warn:g}")
    if fails:
        return "fail", tuple(fails)
    if warns:
        return "warn", tuple(warns)
    return "pass", ()


def _rel(r: float) -> str:
    return f" (and relative {r:g})" if r > 0 else ""


# -- FLIP -----------------------------------------------------------------------------------------


def flip_error_map(reference_rgb, test_rgb, *, mode: str, ppd: float,
                   magma: bool = False) -> np.ndarray:
    """FLIP's per-pixel error map of two (h, w, 3) images: (h, w) in [0, 1], or with ``magma``
    FLIP's heat map, (h, w, 3) sRGB values in [0, 1].

    ``mode="ldr"``: display images, sRGB-encoded values in [0, 1] (LDR-FLIP). ``mode="hdr"``:
    linear values (HDR-FLIP over FLIP's automatic exposure range, from the reference).
    Everything FLIP would exit the process on is settled first: the mode and ``ppd`` are
    checked; NaN and infinities become 0 (a caller counts them), negative values 0, LDR values
    are clipped to [0, 1]; an HDR reference with no light at all (FLIP cannot choose exposures
    from it) takes its exposure range from the test image, and two black images give a zero map.

    Raises
    ------
    InputError
        A bad mode, ``ppd`` or image shape.
    FxgenError
        FLIP reported a viewing condition other than the one it was given.
    """
    if mode not in ("ldr", "hdr"):
        raise InputError(f"FLIP mode {mode!r}: expected 'ldr' or 'hdr'")
    ppd = _number("ppd", ppd, low=1e-300, allow_inf=False)
    if ppd > MAX_PPD:
        raise InputError(f"ppd {ppd:g}: expected at most {MAX_PPD:g}")
    arrays = []
    for name, a in (("reference", reference_rgb), ("test", test_rgb)):
        a = np.asarray(a, dtype=np.float32)
        if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
            raise InputError(f"FLIP {name}: expected an (h, w, 3) image, got shape {a.shape}")
        a = np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)
        a = np.clip(a, 0.0, 1.0) if mode == "ldr" else np.maximum(a, 0.0)
        arrays.append(np.ascontiguousarray(a, dtype=np.float32))
    ref, test = arrays
    if ref.shape != test.shape:
        raise InputError(f"FLIP: images of shapes {ref.shape} and {test.shape}")
    import flip_evaluator

    params: dict = {"ppd": ppd}
    if mode == "hdr" and not (ref > 0).any():
        if not (test > 0).any():  # two black images: no error anywhere
            if not magma:
                return np.zeros(ref.shape[:2], np.float32)
            mode, ref, test = "ldr", np.zeros_like(ref), np.zeros_like(ref)
        else:
            _, _, probe = flip_evaluator.evaluate(test, test, "HDR", applyMagma=False,
                                                  computeMeanError=False, parameters={"ppd": ppd})
            params.update(startExposure=float(probe["startExposure"]),
                          stopExposure=float(probe["stopExposure"]))
    fmap, _, used = flip_evaluator.evaluate(ref, test, mode.upper(), applyMagma=magma,
                                            computeMeanError=False, parameters=params)
    if not math.isclose(float(used["ppd"]), ppd, rel_tol=1e-5):
        raise FxgenError(f"FLIP evaluated at {used['ppd']} pixels per degree, not the {ppd:g} "
                         "it was given")
    fmap = np.asarray(fmap, dtype=np.float32)
    return fmap if magma else fmap[..., 0]


def flip_weighted_median(values) -> float:
    """FLIP's weighted median of error values: each value weighted by itself.

    What FLIP's tool reports as "Weighted median" (``pooling::getPercentile(0.5, true)``): sort
    the values ascending and take the first whose running sum exceeds half the sum of all. It is
    the median of the weighted histogram FLIP plots (each error's count times the error), so large
    errors count for more than a plain median gives them, without the histogram's bins. 0 when
    every value is 0 (or there are none).

    Examples
    --------
    >>> flip_weighted_median([0.0, 0.1, 0.1, 0.8])  # 0.8 holds 80 % of the weight
    0.8
    """
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    total = float(v.sum())
    if not total > 0.0:
        return 0.0
    i = int(np.searchsorted(np.cumsum(v), 0.5 * total, side="right"))
    return float(v[min(i, v.size - 1)])


# -- comparing two images --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Comparison:
    """How two images differ, and the verdict (:func:`compare`).

    Statistics are over the compared pixels (:attr:`selection`) and channels. Errors are
    absolute differences of the values (display values in [0, 1] for PNGs). ``max_pixel`` is
    (x, y) from the top left, None when nothing differs. The FLIP, SSIM and CIEDE2000 fields are
    None where they were not computed (not asked for, or no R, G, B among the channels).
    Arrays: :attr:`abs_diff` (h, w, c) float32 (infinite at a non-finite mismatch),
    :attr:`selection` (h, w) bool, :attr:`flip_map` (h, w) float32, :attr:`flip_heatmap`
    (h, w, 3) sRGB in [0, 1] (with ``heatmap=True``). :meth:`to_dict` gives the rest as JSON.
    """

    reference: str
    test: str
    domain: str
    width: int
    height: int
    channels: tuple
    pixels: int
    mask: str | None
    mask_mode: str | None
    status: str
    reasons: tuple
    mean_error: float
    rms_error: float
    psnr: float
    max_error: float
    max_pixel: tuple | None
    max_channel: str | None
    max_values: tuple | None
    warn_count: int
    warn_percent: float
    fail_count: int
    fail_percent: float
    nonfinite: int
    thresholds: Thresholds
    viewing: Viewing
    flip_mode: str | None = None
    flip_mean: float | None = None
    flip_weighted_median: float | None = None
    flip_max: float | None = None
    flip_max_pixel: tuple | None = None
    ssim: float | None = None
    de2000_mean: float | None = None
    de2000_p95: float | None = None
    de2000_max: float | None = None
    notes: tuple = ()
    abs_diff: np.ndarray | None = field(default=None, repr=False)
    selection: np.ndarray | None = field(default=None, repr=False)
    flip_map: np.ndarray | None = field(default=None, repr=False)
    flip_heatmap: np.ndarray | None = field(default=None, repr=False)

    _ARRAYS = ("abs_diff", "selection", "flip_map", "flip_heatmap")

    @property
    def flip_value(self) -> float | None:
        """The FLIP statistic the thresholds name (``thresholds.flip_stat``)."""
        return getattr(self, f"flip_{self.thresholds.flip_stat}")

    def to_dict(self) -> dict:
        """Everything but the arrays, JSON-friendly: tuples as lists, infinities as the strings
        ``"Infinity"`` / ``"-Infinity"`` (what Python's ``float()`` and JavaScript's
        ``Number()`` read back), NaN (a pixel value that is NaN, in ``max_values``) as None."""
        out = {}
        for f in fields(self):
            if f.name in self._ARRAYS:
                continue
            value = getattr(self, f.name)
            if f.name == "thresholds":
                value = asdict(value)
            elif f.name == "viewing":
                value = {"ppd": value.ppd, "distance_m": value.distance_m,
                         "width_px": value.width_px, "width_m": value.width_m,
                         "description": value.describe()}
            out[f.name] = json_safe(value)
        return out


def json_safe(value):
    """``value`` with tuples as lists, numpy scalars as Python numbers, infinities as
    ``"Infinity"`` / ``"-Infinity"`` and NaN as None, for strict JSON."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return None
        if math.isinf(v):
            return "Infinity" if v > 0 else "-Infinity"
        return v
    return value


def _select_channels(ref: ImageData, test: ImageData, channels) -> tuple[tuple, list]:
    """The channels to compare, and notes on those left out."""
    notes = []
    if channels:
        channels = tuple(channels)
        for c in channels:
            has = (c in ref.channels, c in test.channels)
            if not any(has):
                raise InputError(f"channel {c!r} is in neither image ({ref.source} has "
                                 f"{', '.join(ref.channels)}; {test.source} has "
                                 f"{', '.join(test.channels)})")
            if not all(has):
                lacking = test if has[0] else ref
                raise ImageMismatch(f"{lacking.source} has no channel {c!r} (it has "
                                    f"{', '.join(lacking.channels)})")
        return channels, notes
    common = [c for c in ref.channels if c in test.channels]
    if all(c in common for c in _RGB):
        chosen = list(_RGB)
    elif "Y" in common:
        chosen = ["Y"]
    elif set(ref.channels) == set(test.channels):
        return ref.channels, notes
    else:
        raise ImageMismatch(
            f"{ref.source} has channels {', '.join(ref.channels)} and {test.source} has "
            f"{', '.join(test.channels)}: no R, G, B (or Y) in both; name the channels to compare")
    if "A" in common:
        chosen.append("A")
    for c in ("A",) + (() if chosen[0] == "Y" else _RGB):
        if c not in chosen and (c in ref.channels) != (c in test.channels):
            where = ref.source if c in ref.channels else test.source
            notes.append(f"channel {c} is only in {where}: not compared")
    return tuple(chosen), notes


def _numeric(a: np.ndarray, b: np.ndarray, sel: np.ndarray, t: Thresholds) -> dict:
    """idiff's numbers over the selected pixels (ImageBufAlgo::compare, vectorised)."""
    fa, fb = np.isfinite(a), np.isfinite(b)
    both = fa & fb
    a0, b0 = np.where(both, a, np.float32(0)), np.where(both, b, np.float32(0))
    with np.errstate(invalid="ignore", over="ignore"):
        same = ~fa & ~fb & ((np.isnan(a) & np.isnan(b)) | (a == b))
        bad = ~both & ~same  # a NaN or infinity where the other image has something else
        d32 = np.abs(a0 - b0)  # in single precision, as OIIO; in double where that overflows
        err = np.where(np.isfinite(d32), d32, np.abs(a0.astype(np.float64) - b0))
        err = err.astype(np.float64)
        err[bad] = np.inf
        mean_abs = np.float32(0.5) * np.abs(a0) + np.float32(0.5) * np.abs(b0)
        rel = np.divide(err, mean_abs, out=np.zeros_like(err), where=mean_abs > 0)
        rel[bad] = np.inf
    selv = np.broadcast_to(sel[..., None], a.shape)
    over_warn = (err > t.warn) & (rel > t.warnrelative) & selv
    over_fail = (err > t.fail) & (rel > t.failrelative) & selv
    pixels = int(sel.sum())
    counted = (both | same) & selv
    n_values = int(counted.sum())
    e = err[counted]
    mean = float(e.sum() / n_values) if n_values else 0.0
    rms = float(math.sqrt(float(np.square(e).sum()) / n_values)) if n_values else 0.0
    peak = 1.0
    for x in (a, b):
        vals = np.abs(x[both & selv])
        if vals.size:
            peak = max(peak, float(vals.max()))
    psnr = math.inf if rms == 0.0 else 20.0 * math.log10(peak / rms)
    scored = np.where(selv, err, -1.0)
    flat = int(np.argmax(scored)) if scored.size else 0
    max_error = max(float(scored.flat[flat]), 0.0) if scored.size else 0.0
    if max_error > 0.0:
        y, x, c = np.unravel_index(flat, a.shape)
        max_at = (int(x), int(y), int(c))
    else:
        max_at = None
    return {"pixels": pixels, "mean_error": mean, "rms_error": rms, "psnr": psnr,
            "max_error": max_error, "max_at": max_at,
            "warn_count": int(over_warn.any(axis=-1).sum()),
            "fail_count": int(over_fail.any(axis=-1).sum()),
            "nonfinite": int((bad & selv).sum()), "err": err.astype(np.float32)}


def _ssim(ref_rgb: np.ndarray, test_rgb: np.ndarray, sel: np.ndarray) -> float | None:
    """SSIM of two display images (data range 1): the mean of the local SSIM over the selected
    pixels at least half a window from the border (scikit-image's mean, which leaves the border
    out; all selected pixels where none is that far in). scikit-image's 7x7 window; a smaller,
    odd one for images under 7 pixels; None under 3."""
    from skimage.metrics import structural_similarity

    side = min(ref_rgb.shape[:2])
    if side < 3:
        return None
    win = 7 if side >= 7 else (side if side % 2 else side - 1)
    _, smap = structural_similarity(ref_rgb.astype(np.float64), test_rgb.astype(np.float64),
                                    data_range=1.0, channel_axis=2, win_size=win, full=True)
    pad = (win - 1) // 2
    interior = np.zeros_like(sel)
    interior[pad:sel.shape[0] - pad, pad:sel.shape[1] - pad] = True
    use = sel & interior if (sel & interior).any() else sel
    return float(smap[use].mean()) if use.any() else 1.0


def _ciede2000(ref_rgb: np.ndarray, test_rgb: np.ndarray, sel: np.ndarray) -> tuple:
    """CIEDE2000 between two display images (sRGB-encoded, D65): (mean, 95th percentile, max)
    over the selected pixels."""
    colour = _colour()
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    if not sel.any():
        return 0.0, 0.0, 0.0
    labs = [colour.XYZ_to_Lab(colour.sRGB_to_XYZ(x[sel].astype(np.float64)), d65)
            for x in (ref_rgb, test_rgb)]
    de = np.nan_to_num(np.asarray(colour.delta_E(labs[0], labs[1], method="CIE 2000")))
    return float(de.mean()), float(np.percentile(de, 95)), float(de.max())


def compare(reference, test, *, thresholds: Thresholds | None = None, mask=None,
            mask_mode: str = "inside", mask_channel: str | None = None,
            viewing: Viewing | None = None, channels=None, display: bool = False,
            flip_mode: str = "auto", perceptual: bool = True, heatmap: bool = False) -> Comparison:
    """Compare a test image with a reference: idiff's numbers and verdict, FLIP, SSIM, CIEDE2000.

    Parameters
    ----------
    reference, test : path, ImageData or ndarray
        The images: OpenEXR or PNG files (:func:`read_image`), or arrays (linear values).
    thresholds : Thresholds
        The verdict's thresholds (default: idiff's, 1e-6 everywhere).
    mask : path, ImageData or (h, w) array, optional
        Compare only inside (``mask_mode="inside"``) or only outside (``"outside"``) where the
        mask is nonzero (:func:`load_mask`; ``mask_channel`` picks an EXR mask's channel, e.g. a
        pair's ``tear_mask`` or ``diff_mask``). Every statistic and percentage is then over
        those pixels; FLIP and SSIM are computed on the whole images (they look at
        neighbourhoods) and averaged over them.
    viewing : Viewing
        FLIP's viewing condition (default 67 pixels per degree).
    channels : sequence of str, optional
        The channels to compare, in order (default: R, G, B, and A where both have it; Y for
        grey images; else every channel when both have the same).
    display : bool
        Compare the display images (:func:`display_image`: an EXR encoded as fxgen's PNG of
        it is, quantised to the other image's bits where that is a PNG) instead of the values as
        stored. Needed to compare an EXR with a PNG, which is refused otherwise: their values
        mean different things.
    flip_mode : {"auto", "ldr", "hdr"}
        ``auto``: HDR-FLIP on linear images, LDR-FLIP on display images (an EXR's display
        image with ``ldr``).
    perceptual : bool
        Compute FLIP, SSIM and CIEDE2000 (on the display images, when R, G, B are among the
        channels compared). False skips them (faster).
    heatmap : bool
        Also keep FLIP's magma heat map (:attr:`Comparison.flip_heatmap`).

    Returns
    -------
    Comparison

    Notes
    -----
    The numbers are OIIO's ``ImageBufAlgo::compare``: per value ``e = |a - b|`` in single
    precision; mean error and RMS over every compared value; PSNR ``20 log10(peak / RMS)``
    with ``peak`` the largest absolute value in either image, at least 1 (infinite when the
    images are equal); the largest error's first pixel in scanline order, then channel order;
    a pixel over a threshold when any of its channels is (:class:`Thresholds`); percentages of
    the pixels compared. Where idiff differs: a NaN or infinity in one image where the other
    has something else (NaN against NaN, or the same infinity, is equal, as in idiff) counts as
    an infinite error, over every threshold, in ``nonfinite``, and is left out of the mean and
    RMS (idiff lets the first such value set the maximum uncounted and the rest turn the mean
    infinite and PSNR NaN); images of different sizes are refused (:class:`ImageMismatch`)
    where idiff 3.2.2 compares the union of their pixels as black; the verdict warns where
    idiff 3.2.2 cannot (:func:`judge`).

    Examples
    --------
    >>> a = np.zeros((4, 4, 3)); b = a.copy(); b[1, 2, 1] = 0.5
    >>> c = compare(a, b, perceptual=False)
    >>> c.status, c.max_error, c.max_pixel, c.max_channel, c.fail_count
    ('fail', 0.5, (2, 1), 'G', 1)
    """
    thresholds = thresholds or Thresholds()
    viewing = viewing or Viewing()
    if mask_mode not in MASK_MODES:
        raise InputError(f"mask mode {mask_mode!r}: expected one of {', '.join(MASK_MODES)}")
    if flip_mode not in FLIP_MODES:
        raise InputError(f"FLIP mode {flip_mode!r}: expected one of {', '.join(FLIP_MODES)}")
    ref, tst = _as_image(reference, "reference"), _as_image(test, "test")
    notes: list = []
    if display:
        png_bits = [im.bits for im in (ref, tst) if im.domain == "display"]
        ref_n = display_image(ref, bits=png_bits[0] if png_bits else None)
        tst_n = display_image(tst, bits=png_bits[0] if png_bits else None)
    else:
        if ref.domain != tst.domain:
            lin, disp = (ref, tst) if ref.domain == "linear" else (tst, ref)
            raise InputError(
                f"{lin.source} holds linear values (OpenEXR) and {disp.source} display values "
                "(PNG): compare them as display images (display=True; on the command line "
                "--display), or compare two of a kind")
        ref_n, tst_n = ref, tst
    if (ref_n.height, ref_n.width) != (tst_n.height, tst_n.width):
        raise ImageMismatch(f"{ref.source} is {ref_n.width}x{ref_n.height} pixels and "
                            f"{tst.source} is {tst_n.width}x{tst_n.height}: the images differ "
                            "in size")
    names, channel_notes = _select_channels(ref_n, tst_n, channels)
    notes += channel_notes
    for im in (ref, tst):
        if im.parts > 1:
            notes.append(f"{im.source} has {im.parts} parts: only the first was compared")
    shape = (ref_n.height, ref_n.width)
    if mask is None:
        sel, mask_name = np.ones(shape, dtype=bool), None
    else:
        inside = load_mask(mask, shape=shape, channel=mask_channel, what="mask")
        sel = inside if mask_mode == "inside" else ~inside
        mask_name = mask.source if isinstance(mask, ImageData) else (
            "<array>" if isinstance(mask, np.ndarray) else str(mask))
        if mask_channel:
            mask_name += f" ({mask_channel})"
        if not sel.any():
            notes.append(f"the mask leaves no pixels {mask_mode} it: nothing was compared")
    a, b = ref_n.take(names), tst_n.take(names)
    num = _numeric(a, b, sel, thresholds)
    if num["nonfinite"]:
        notes.append(f"{num['nonfinite']} values are NaN or infinite in one image and not in the "
                     "other: counted as failing, left out of the mean and RMS")
    max_at = num["max_at"]
    extra: dict = {}
    fmap = fheat = None
    colour_names = set(_RGB) <= set(names) or "Y" in names
    if perceptual and colour_names:
        ref_d = ref_n if ref_n.domain == "display" else display_image(ref_n)
        tst_d = tst_n if tst_n.domain == "display" else display_image(tst_n)
        rd, td = ref_d.colour(), tst_d.colour()
        extra["ssim"] = _ssim(rd, td, sel)
        extra["de2000_mean"], extra["de2000_p95"], extra["de2000_max"] = _ciede2000(rd, td, sel)
        mode = flip_mode if flip_mode != "auto" else (
            "hdr" if ref_n.domain == "linear" else "ldr")
        fin = (ref_n.colour(), tst_n.colour()) if mode == "hdr" and ref_n.domain == "linear" \
            else (rd, td)
        if mode == "hdr" and ref_n.domain != "linear":
            notes.append("HDR-FLIP on display images: their values were taken as linear")
        fmap = flip_error_map(*fin, mode=mode, ppd=viewing.ppd)
        if heatmap:
            fheat = flip_error_map(*fin, mode=mode, ppd=viewing.ppd, magma=True)
        vals = fmap[sel]
        if vals.size:
            scored = np.where(sel, fmap, -1.0)
            i = int(np.argmax(scored))
            fy, fx = np.unravel_index(i, fmap.shape)
            top = float(vals.max())
            extra.update(flip_mean=float(vals.mean()), flip_weighted_median=flip_weighted_median(vals),
                         flip_max=top, flip_max_pixel=(int(fx), int(fy)) if top > 0 else None)
        else:
            extra.update(flip_mean=0.0, flip_weighted_median=0.0, flip_max=0.0)
        extra["flip_mode"] = mode
    elif perceptual:
        notes.append("FLIP, SSIM and CIEDE2000 need R, G, B (or Y) among the channels compared")
    flip_value = extra.get(f"flip_{thresholds.flip_stat}")
    if flip_value is None and (thresholds.flip_fail is not None or thresholds.flip_warn is not None):
        raise InputError("a FLIP threshold needs FLIP: compare R, G, B (or Y) with perceptual "
                         "metrics on")
    status, reasons = judge(pixels=num["pixels"], fail_count=num["fail_count"],
                            warn_count=num["warn_count"], max_error=num["max_error"],
                            thresholds=thresholds, flip_value=flip_value)
    pct = (lambda n: 100.0 * n / num["pixels"] if num["pixels"] else 0.0)
    return Comparison(
        reference=ref.source, test=tst.source, domain=ref_n.domain, width=ref_n.width,
        height=ref_n.height, channels=tuple(names), pixels=num["pixels"], mask=mask_name,
        mask_mode=mask_mode if mask is not None else None, status=status, reasons=reasons,
        mean_error=num["mean_error"], rms_error=num["rms_error"], psnr=num["psnr"],
        max_error=num["max_error"],
        max_pixel=(max_at[0], max_at[1]) if max_at else None,
        max_channel=names[max_at[2]] if max_at else None,
        max_values=((tuple(float(v) for v in a[max_at[1], max_at[0]]),
                     tuple(float(v) for v in b[max_at[1], max_at[0]])) if max_at else None),
        warn_count=num["warn_count"], warn_percent=pct(num["warn_count"]),
        fail_count=num["fail_count"], fail_percent=pct(num["fail_count"]),
        nonfinite=num["nonfinite"], thresholds=thresholds, viewing=viewing, notes=tuple(notes),
        abs_diff=num["err"], selection=sel, flip_map=fmap, flip_heatmap=fheat, **extra)


# -- statistical tests -----------------------------------------------------------------------------


class WorstTest(NamedTuple):
    """One failing test: where (the pixel, or a block's top-left pixel), which channel, its
    p-value and statistic (|z| or |t|)."""

    x: int
    y: int
    channel: str
    p: float
    statistic: float


@dataclass(frozen=True, eq=False)
class StatResult:
    """The outcome of a statistical test over an image (:func:`z_test`, :func:`welch_test`).

    One hypothesis test per pixel-channel (or per block of ``block`` x ``block`` pixels and
    channel): do the two means agree within the noise? ``alpha`` is the Sidak-corrected level
    of each, ``1 - (1 - significance) ** (1 / corrected_over)``; a test fails when its p-value
    is at most ``alpha``; the image passes when at least ``min_pass_fraction`` of the tests pass.

    Attributes
    ----------
    failing : (h, w) bool
        Pixels in a failing test (any channel; a block's every pixel).
    p_values : (hb, wb, c) float
        Each test's p-value (1 where nothing was tested).
    bbox : (x0, y0, x1, y1) or None
        The smallest box (inclusive pixel bounds) holding every failing pixel.
    worst : tuple of WorstTest
        Up to ``worst`` failing tests, smallest p-value first.
    """

    method: str
    status: str
    channels: tuple
    tests: int
    failed: int
    failed_fraction: float
    nonfinite: int
    significance: float
    alpha: float
    corrected_over: int
    min_pass_fraction: float
    block: int
    min_p: float
    bbox: tuple | None
    worst: tuple
    failing: np.ndarray = field(repr=False)
    p_values: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        """Everything but the arrays, JSON-friendly (see :meth:`Comparison.to_dict`)."""
        out = {f.name: json_safe(getattr(self, f.name)) for f in fields(self)
               if f.name not in ("failing", "p_values")}
        out["worst"] = [json_safe(w._asdict()) for w in self.worst]
        return out


def _as_hwc(name: str, x, shape=None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or 0 in a.shape:
        raise InputError(f"{name}: expected an (h, w) or (h, w, c) array, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise ImageMismatch(f"{name}: shape {a.shape}, expected {shape}")
    return a


def _block_sums(a: np.ndarray, k: int) -> np.ndarray:
    """(ceil(h/k), ceil(w/k), c): sums over k x k blocks (the last row and column of blocks
    partial)."""
    h, w, c = a.shape
    hb, wb = -(-h // k), -(-w // k)
    padded = np.zeros((hb * k, wb * k, c), dtype=a.dtype)
    padded[:h, :w] = a
    return padded.reshape(hb, k, wb, k, c).sum(axis=(1, 3))


def _stat_common(method: str, stat: np.ndarray, p: np.ndarray, tested: np.ndarray,
                 bad: np.ndarray, *, shape, sel: np.ndarray, block: int, channels, significance: float,
                 min_pass_fraction: float, correct_over: int | None, per_position: bool,
                 worst: int) -> StatResult:
    """Sidak correction, the verdict, and where the failures are."""
    p = np.where(tested, np.where(bad, 0.0, np.nan_to_num(p, nan=0.0)), 1.0)
    n_tests = int(tested.sum())
    positions = int(tested.any(axis=-1).sum())
    if correct_over is None:
        correct_over = positions if per_position else n_tests
    correct_over = max(int(correct_over), 1)
    alpha = 1.0 - (1.0 - significance) ** (1.0 / correct_over)
    fail = tested & (p <= alpha)
    n_failed = int(fail.sum())
    fraction = n_failed / n_tests if n_tests else 0.0
    status = "pass" if (1.0 - fraction) >= min_pass_fraction else "fail"
    h, w = shape
    fail_blocks = fail.any(axis=-1)
    failing = np.repeat(np.repeat(fail_blocks, block, axis=0), block, axis=1)[:h, :w] & (sel > 0)
    if n_failed:
        ys, xs = np.nonzero(failing)
        bbox = (int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max()))
        idx = np.argwhere(fail)
        order = np.lexsort((-np.abs(stat[fail]), p[fail]))[:worst]
        worst_list = tuple(WorstTest(int(idx[i][1]) * block, int(idx[i][0]) * block,
                                     channels[idx[i][2]], float(p[tuple(idx[i])]),
                                     float(np.nan_to_num(abs(stat[tuple(idx[i])]), posinf=1e300)))
                           for i in order)
    else:
        bbox, worst_list = None, ()
    return StatResult(method=method, status=status, channels=tuple(channels), tests=n_tests,
                      failed=n_failed, failed_fraction=fraction, nonfinite=int((bad & tested).sum()),
                      significance=significance, alpha=alpha, corrected_over=correct_over,
                      min_pass_fraction=min_pass_fraction, block=block,
                      min_p=float(p[tested].min()) if n_tests else 1.0, bbox=bbox,
                      worst=worst_list, failing=failing, p_values=p)


def _check_stat_options(significance, min_pass_fraction, block, min_variance):
    significance = _number("significance", significance, low=1e-300, high=0.5)
    min_pass_fraction = _number("min_pass_fraction", min_pass_fraction, high=1.0)
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
        raise InputError(f"block {block!r}: expected a whole number of pixels, 1 or more")
    min_variance = _number("min_variance", min_variance, allow_inf=False)
    return significance, min_pass_fraction, int(block), min_variance


def _tested(mask, shape, block, c) -> np.ndarray:
    if mask is None:
        sel = np.ones(shape, dtype=np.float64)
    else:
        m = np.asarray(mask, dtype=bool)
        if m.shape != shape:
            raise InputError(f"mask: shape {m.shape}, expected {shape} (the images' size)")
        sel = m.astype(np.float64)
    counts = _block_sums(sel[..., None], block)
    return np.repeat(counts, c, axis=2), sel


def z_test(test_mean, ref_mean, ref_variance, spp, *, significance: float = SIGNIFICANCE,
           min_pass_fraction: float = MIN_PASS_FRACTION, min_variance: float = MIN_VARIANCE,
           block: int = 1, correct_over: int | None = None, mask=None, channels=None,
           worst: int = 10) -> StatResult:
    """Mitsuba 3's render-test z-test: does a render agree with a converged reference?

    Per pixel-channel (or per block of ``block`` x ``block`` pixels: the means and the
    variances averaged over the block, the samples summed),
    ``z = |test - ref| * sqrt(spp / max(var, min_variance))`` and ``p = 2 (1 - Phi(z))``, where
    ``var`` is the reference's per-sample variance (``E[x^2] - E[x]^2``, from the ``moment``
    integrator or ``NAME.variance.exr``) standing for the test's, and ``spp`` the test's samples
    per pixel. The reference's own noise is taken as negligible. The Sidak correction is over
    the number of pixels (or blocks) tested, as in Mitsuba's ``test_renders.py``
    (``alpha = 1 - 0.99 ** (1 / pixels)``), though each channel is a test; ``correct_over``
    sets another count (the number of tests, for the family-wise rate over every
    pixel-channel). Passes when at least 99.75 % of the tests pass.

    Parameters
    ----------
    test_mean, ref_mean, ref_variance : (h, w) or (h, w, c) array
        The test render, the reference, the reference's per-sample variance.
    spp : number
        The test's samples per pixel.
    mask : (h, w) bool, optional
        Test only these pixels (a block: its pixels in the mask).
    channels : sequence of str, optional
        Channel names for the report (default R, G, B / C0, C1, ...).

    A NaN or infinity in any input fails its test (and is counted in ``nonfinite``).
    """
    significance, min_pass_fraction, block, min_variance = _check_stat_options(
        significance, min_pass_fraction, block, min_variance)
    spp = _number("spp", spp, low=1e-300, allow_inf=False)
    t = _as_hwc("test_mean", test_mean)
    r = _as_hwc("ref_mean", ref_mean, t.shape)
    v = _as_hwc("ref_variance", ref_variance, t.shape)
    h, w, c = t.shape
    counts, sel = _tested(mask, (h, w), block, c)
    bad = ~(np.isfinite(t) & np.isfinite(r) & np.isfinite(v))
    t, r, v = (np.where(bad, 0.0, x) * sel[..., None] for x in (t, r, v))
    v = np.where(sel[..., None] > 0, np.maximum(v, min_variance), 0.0)
    m = np.maximum(counts, 1.0)
    diff = (_block_sums(t, block) - _block_sums(r, block)) / m
    var = _block_sums(v, block) / m
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.abs(diff) * np.sqrt(spp * m / var)
        z = np.where(var > 0, z, np.where(diff == 0, 0.0, np.inf))
    from scipy.special import erfc

    p = erfc(z / math.sqrt(2.0))
    bad_b = _block_sums((bad & (sel[..., None] > 0)).astype(np.float64), block) > 0
    return _stat_common("z-test", z, p, counts > 0, bad_b, shape=(h, w), sel=sel, block=block,
                        channels=_names(channels, c), significance=significance,
                        min_pass_fraction=min_pass_fraction, correct_over=correct_over,
                        per_position=True, worst=worst)


def welch_test(mean_a, var_a, n_a, mean_b, var_b, n_b, *, significance: float = SIGNIFICANCE,
               min_pass_fraction: float = MIN_PASS_FRACTION, min_variance: float = MIN_VARIANCE,
               block: int = 1, correct_over: int | None = None, mask=None, channels=None,
               worst: int = 10) -> StatResult:
    """Welch's t-test between two noisy renders, neither a reference (Jung, Hanika and
    Dachsbacher, "Detecting Bias in Monte Carlo Renderers using Welch's t-test", JCGT 9(2),
    2020).

    Per pixel-channel, or per block of ``block`` x ``block`` pixels. Each image gives a mean and
    a per-sample variance ``var`` (``E[x^2] - E[x]^2``, as ``NAME.variance.exr`` holds it) from
    ``n`` samples per pixel. The variance is floored at ``min_variance`` and made unbiased,
    ``s^2 = var * n / (n - 1)``. A block's mean is the mean of its pixels' means and its
    variance the mean of their ``s^2`` (the noise within pixels; the differences between pixels
    are not noise), from ``n * m`` samples for ``m`` pixels with ``m (n - 1)`` degrees of freedom.
    Then ``t = (mean_a - mean_b) / sqrt(s_a^2 / N_a + s_b^2 / N_b)`` with Welch-Satterthwaite's
    degrees of freedom, and a two-sided p-value from Student's t. The Sidak correction is over
    the number of tests (pixel-channels or block-channels; ``correct_over`` sets another), so
    the chance that any test fails when the renders agree is ``significance``. Passes when at
    least ``min_pass_fraction`` of the tests pass.

    ``n_a``, ``n_b`` : samples per pixel, at least 2. A NaN or infinity in any input fails its
    test.
    """
    significance, min_pass_fraction, block, min_variance = _check_stat_options(
        significance, min_pass_fraction, block, min_variance)
    n_a = _number("n_a", n_a, low=2, allow_inf=False)
    n_b = _number("n_b", n_b, low=2, allow_inf=False)
    ma = _as_hwc("mean_a", mean_a)
    shape = ma.shape
    va, mb, vb = (_as_hwc(nm, x, shape) for nm, x in (("var_a", var_a), ("mean_b", mean_b),
                                                       ("var_b", var_b)))
    h, w, c = shape
    counts, sel = _tested(mask, (h, w), block, c)
    bad = ~(np.isfinite(ma) & np.isfinite(va) & np.isfinite(mb) & np.isfinite(vb))
    ma, va, mb, vb = (np.where(bad, 0.0, x) * sel[..., None] for x in (ma, va, mb, vb))
    inside = sel[..., None] > 0
    s2a = np.where(inside, np.maximum(va, min_variance) * n_a / (n_a - 1), 0.0)
    s2b = np.where(inside, np.maximum(vb, min_variance) * n_b / (n_b - 1), 0.0)
    m = np.maximum(counts, 1.0)
    diff = (_block_sums(ma, block) - _block_sums(mb, block)) / m
    se2a = _block_sums(s2a, block) / m / (n_a * m)
    se2b = _block_sums(s2b, block) / m / (n_b * m)
    se2 = se2a + se2b
    df_a, df_b = m * (n_a - 1), m * (n_b - 1)
    from scipy.stats import t as student_t

    with np.errstate(divide="ignore", invalid="ignore"):
        tstat = np.where(se2 > 0, np.abs(diff) / np.sqrt(se2), np.where(diff == 0, 0.0, np.inf))
        df = np.where(se2 > 0, se2**2 / (se2a**2 / df_a + se2b**2 / df_b), 1.0)
    p = 2.0 * student_t.sf(tstat, np.maximum(np.nan_to_num(df, nan=1.0), 1.0))
    bad_b = _block_sums((bad & inside).astype(np.float64), block) > 0
    return _stat_common("welch", tstat, p, counts > 0, bad_b, shape=(h, w), sel=sel, block=block,
                        channels=_names(channels, c), significance=significance,
                        min_pass_fraction=min_pass_fraction, correct_over=correct_over,
                        per_position=False, worst=worst)


def _names(channels, c: int) -> tuple:
    if channels is not None:
        channels = tuple(channels)
        if len(channels) != c:
            raise InputError(f"channels {list(channels)}: expected {c} names")
        return channels
    return _RGB if c == 3 else tuple(f"C{i}" for i in range(c))


def variance_path(image_path) -> Path:
    """Where a render's variance image lies: ``NAME.variance.exr`` beside ``NAME.exr`` (a
    path already ending in ``.variance.exr`` is returned as it is)."""
    p = Path(image_path)
    if p.name.endswith(VARIANCE_SUFFIX):
        return p
    return p.with_name(p.name[: -len(p.suffix)] + VARIANCE_SUFFIX if p.suffix else
                       p.name + VARIANCE_SUFFIX)


def _spp_from(header: dict, source: str) -> float | None:
    text = header.get("spp")
    if text is None:
        return None
    try:
        n = float(text)
    except ValueError:
        raise InputError(f"{source}: header 'spp' is {text!r}, expected a number of samples") \
            from None
    if not (math.isfinite(n) and n >= 1):
        raise InputError(f"{source}: header 'spp' is {text!r}, expected 1 or more samples")
    return n


def read_variance(image_path, *, channels=_RGB, spp: float | None = None,
                  shape: tuple | None = None) -> tuple[np.ndarray, float]:
    """A render's per-sample variance image and its samples per pixel: ((h, w, c), spp).

    Reads ``NAME.variance.exr`` beside ``NAME.exr`` (:func:`variance_path`): per channel the
    per-sample variance, second moment minus squared mean, of ``spp`` samples per pixel. ``spp``
    is the explicit argument where given, else the file's ``spp`` header.

    Raises
    ------
    ImageFileError
        No variance image, or one that cannot be read.
    InputError
        It lacks a channel, is not ``shape`` (h, w), or no ``spp`` is known.
    """
    path = variance_path(image_path)
    if not path.exists():
        raise ImageFileError(f"variance image {path}: no such file (a render writes it beside "
                             f"{Path(image_path).name} as NAME{VARIANCE_SUFFIX})")
    img = read_image(path, what="variance image")
    missing = [c for c in channels if c not in img.channels]
    if missing:
        raise InputError(f"variance image {path}: no channel {', '.join(missing)} (it has "
                         f"{', '.join(img.channels)})")
    if shape is not None and (img.height, img.width) != tuple(shape):
        raise ImageMismatch(f"variance image {path} is {img.width}x{img.height} pixels, expected "
                            f"{shape[1]}x{shape[0]} (its image's size)")
    header_spp = _spp_from(img.header, f"variance image {path}")
    if spp is None:
        if header_spp is None:
            raise InputError(f"variance image {path}: no 'spp' header; give the samples per pixel")
        spp = header_spp
    elif header_spp is not None and header_spp != spp:
        log.warning("%s: header says %g samples per pixel; using the %g given", path,
                    header_spp, spp)
    return img.take(channels).astype(np.float64), float(spp)


def _image_spp(img: ImageData, given: float | None, what: str) -> float:
    if given is not None:
        return float(given)
    path = variance_path(img.source)
    if path.exists():
        n = _spp_from(read_image(path, what="variance image").header, f"variance image {path}")
        if n is not None:
            return n
    n = _spp_from(img.header, f"{what} {img.source}")
    if n is None:
        raise InputError(f"{what} {img.source}: no 'spp' header: give its samples per pixel")
    return n


def stat_compare(reference, test, *, method: str = "z", spp: float | None = None,
                 ref_spp: float | None = None, channels=None, mask=None,
                 mask_mode: str = "inside", mask_channel: str | None = None,
                 significance: float = SIGNIFICANCE, min_pass_fraction: float = MIN_PASS_FRACTION,
                 min_variance: float = MIN_VARIANCE, block: int = 1,
                 correct_over: int | None = None) -> StatResult:
    """The statistical test between two rendered EXRs and their variance images.

    ``method="z"``: :func:`z_test` of ``test`` against the reference, with the reference's
    variance image and the test's samples per pixel (``spp``, else the test's variance image's
    ``spp`` header, else the test EXR's, which fxgen writes). ``method="welch"``:
    :func:`welch_test` with both variance images (``ref_spp`` / ``spp`` override their
    headers). Channels default to R, G, B. The mask as in :func:`compare`.
    """
    if method not in ("z", "welch"):
        raise InputError(f"statistical test {method!r}: expected 'z' or 'welch'")
    if mask_mode not in MASK_MODES:
        raise InputError(f"mask mode {mask_mode!r}: expected one of {', '.join(MASK_MODES)}")
    ref, tst = _as_image(reference, "reference"), _as_image(test, "test")
    for im in (ref, tst):
        if im.domain != "linear":
            raise InputError(f"{im.source}: a statistical test needs the linear OpenEXR render, "
                             "not a display image")
    if (ref.height, ref.width) != (tst.height, tst.width):
        raise ImageMismatch(f"{ref.source} is {ref.width}x{ref.height} pixels and {tst.source} is "
                            f"{tst.width}x{tst.height}: the images differ in size")
    names = tuple(channels) if channels else _RGB
    for im in (ref, tst):
        missing = [c for c in names if c not in im.channels]
        if missing:
            raise ImageMismatch(f"{im.source} has no channel {', '.join(missing)} (it has "
                                f"{', '.join(im.channels)})")
    shape = (ref.height, ref.width)
    sel = None
    if mask is not None:
        inside = load_mask(mask, shape=shape, channel=mask_channel, what="mask")
        sel = inside if mask_mode == "inside" else ~inside
    options = {"significance": significance, "min_pass_fraction": min_pass_fraction,
               "min_variance": min_variance, "block": block, "correct_over": correct_over,
               "mask": sel, "channels": names}
    var_r, n_r = read_variance(ref.source, channels=names, spp=ref_spp, shape=shape)
    if method == "z":
        n_t = _image_spp(tst, spp, "test")
        return z_test(tst.take(names), ref.take(names), var_r, n_t, **options)
    var_t, n_t = read_variance(tst.source, channels=names, spp=spp, shape=shape)
    return welch_test(ref.take(names), var_r, n_r, tst.take(names), var_t, n_t, **options)
