"""How two images differ: luminance differences inside and around a tear, and FLIP.

Plain arrays in, numbers out (numpy and flip-evaluator; no Mitsuba).
"""

from __future__ import annotations

import numpy as np

from fxgen.constants import LUMA_REC709

__all__ = ["FLIP_PPD", "FLIP_VISIBLE", "luminance", "pair_metrics"]

#: FLIP's viewing condition: pixels per degree of visual angle (FLIP's default, 67, is a 0.7 m
#: viewing distance from a 24-inch 4K display).
FLIP_PPD = 67.0
#: The FLIP error above which a pixel of the tear's footprint counts as visibly changed by
#: the tear (``flip_visible_share``). A stated choice, not a measured detection threshold
#: (FLIP is scaled so that 0 is no perceived difference and 1 the largest): a tenth of the
#: scale, under the 0.3 the crying example's footprint is asked to reach on average.
FLIP_VISIBLE = 0.1


def luminance(rgba: np.ndarray) -> np.ndarray:
    """(h, w) linear luminance (Rec. 709) of linear RGB(A)."""
    return rgba[..., :3] @ np.array(LUMA_REC709)


def pair_metrics(with_rgba, without_rgba, tear_mask, diff_mask, with_display, without_display,
                 *, bits: int = 8, ppd: float | None = None) -> dict:
    """How a pair differs, and where.

    Parameters
    ----------
    with_rgba, without_rgba : (h, w, 4) float
        The linear images (NaN-free).
    tear_mask : (h, w) float
        The tear's coverage.
    diff_mask : (h, w) bool
        Where the two images differ at all.
    with_display, without_display : (h, w, 3) uint8 or uint16
        The display images' code values (the PNGs).
    bits : int
        Bits per channel of the display images.
    ppd : float, optional
        FLIP's pixels per degree of visual angle (a study's ``[viewing]``); default
        :data:`FLIP_PPD`.

    Returns
    -------
    dict
        ``tear_pixels``, ``differing_pixels``; the mean absolute difference of linear luminance
        inside the tear (``mean_abs_diff_in_tear``), in the rest of the difference mask
        (``mean_abs_diff_around_tear``); the largest difference outside the mask
        (``max_abs_diff_outside_diff_mask``, 0 by design); and the perceptual difference of the
        display images by FLIP (Andersson et al. 2020) at ``ppd`` (``flip_ppd``), over the image
        (``flip_mean``) and inside the tear (``flip_mean_in_tear``), and the share of the
        tear's footprint (pixels it covers at all) whose FLIP exceeds :data:`FLIP_VISIBLE`
        (``flip_visible_share``, with ``flip_visible_threshold``).
    """
    import flip_evaluator

    d = np.abs(luminance(with_rgba) - luminance(without_rgba))
    tear = tear_mask > 0
    diff = np.asarray(diff_mask, dtype=bool)
    halo = diff & ~tear
    top = np.float32(2**bits - 1)
    ref = without_display[..., :3].astype(np.float32) / top
    test = with_display[..., :3].astype(np.float32) / top
    ppd = FLIP_PPD if ppd is None else float(ppd)
    fmap, fmean, _ = flip_evaluator.evaluate(ref, test, "LDR", applyMagma=False,
                                             parameters={"ppd": ppd})
    fmap = np.asarray(fmap)[..., 0]
    return {
        "tear_pixels": float(tear_mask.sum()),
        "differing_pixels": int(diff.sum()),
        "mean_abs_diff_in_tear": float(d[tear].mean()) if tear.any() else 0.0,
        "mean_abs_diff_around_tear": float(d[halo].mean()) if halo.any() else 0.0,
        "max_abs_diff_outside_diff_mask": (float(np.abs(with_rgba - without_rgba)[~diff].max())
                                           if (~diff).any() else 0.0),
        "flip_mean": float(fmean),
        "flip_mean_in_tear": float(fmap[tear].mean()) if tear.any() else 0.0,
        "flip_visible_share": float((fmap[tear] > FLIP_VISIBLE).mean()) if tear.any() else 0.0,
        "flip_visible_threshold": FLIP_VISIBLE,
        "flip_ppd": round(ppd, 3),
    }
