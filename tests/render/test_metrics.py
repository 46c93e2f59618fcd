"""Pair metrics: the share of the tear's footprint that the tear visibly changes."""

import numpy as np

from render.metrics import FLIP_VISIBLE, pair_metrics


def _display(rgba):
    return (np.clip(rgba[..., :3], 0, 1) ** (1 / 2.2) * 255).round().astype(np.uint8)


def test01_visible_share_counts_the_footprint_pixels_above_the_threshold():
    """A grey image and a copy with a bright stripe over half of a square footprint: about
    half the footprint is above FLIP_VISIBLE, none where the images agree; the mean FLIP in the
    footprint lies between the two halves'."""
    size = 64
    without = np.full((size, size, 4), 0.18, np.float32)
    without[..., 3] = 1.0
    with_ = without.copy()
    tear = np.zeros((size, size), np.float32)
    tear[16:48, 16:48] = 1.0
    with_[16:48, 16:32, :3] = 0.9  # the left half of the footprint changed
    m = pair_metrics(with_, without, tear, np.any(with_ != without, axis=-1),
                     _display(with_), _display(without))
    assert m["flip_visible_threshold"] == FLIP_VISIBLE
    assert 0.4 < m["flip_visible_share"] < 0.6, m
    assert 0 < m["flip_mean_in_tear"] < 1
    same = pair_metrics(without, without, tear, np.zeros((size, size), bool),
                        _display(without), _display(without))
    assert same["flip_visible_share"] == 0.0 and same["flip_mean_in_tear"] == 0.0
