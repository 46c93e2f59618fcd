"""A tear-filled eye (a pool) renders: no errors, no NaN, and in its with/without pair the half of
the face away from it is bit-identical."""

import numpy as np
import pytest
from _stand_ins import read_pair

from cli.jobs import render_stimulus
from fxgen.spec import StimulusSpec, resolve

pytestmark = pytest.mark.render

TINY = {"preset": "preview", "resolution": [64, 64], "spp": 4}


@pytest.fixture(scope="module")
def pair(variant, tmp_path_factory):
    stim = resolve(StimulusSpec(face={"seed": 3}, tears=("pool_left", "drip_left"), times=(1.4,),
                                render=TINY, seed=5))
    return render_stimulus(stim, tmp_path_factory.mktemp("pool_pair"), pair=True)


@pytest.mark.slow
def test01_renders_finite_and_the_far_half_is_bit_identical(pair):
    img_w, img_o, w, *_ = read_pair(pair)
    assert np.isfinite(img_w).all() and np.isfinite(img_o).all()
    tear = w["tear_mask"] > 0
    assert tear.sum() >= 1
    _, xs = np.nonzero(tear)
    assert xs.min() > 32  # the subject's left eye is on the image's right
    assert np.array_equal(img_w[:, :28], img_o[:, :28])
    assert (img_w[:, :28, 3] > 0).mean() > 0.3
    assert not np.array_equal(img_w[:, 32:], img_o[:, 32:])  # and the pool is seen
