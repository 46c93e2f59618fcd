"""Renders in passes: a sample count one wavefront cannot hold is split, the passes combined so
that a pair stays identical outside its mask and a rerun gives the same bits."""

import numpy as np
import pytest

from _stand_ins import CLOSE_CAMERA, frame, stimulus
from fxgen.errors import InputError
from fxgen.spec import scene as spec_scene
from fxgen.spec.scene import RenderSettings, check_film_memory, sample_passes
from render.compare import welch_test


@pytest.mark.parametrize("spp, pixels, sampler", [
    (1024, 512 * 512, "multijitter"), (169, 512 * 512, "stratified"), (262144, 64 * 64, "multijitter"),
    (1000, 300 * 300, "independent"), (4096, 700 * 700, "ldsampler"), (3999930025, 64 * 64, "independent"),
])
def test01_passes_sum_to_the_spp_each_fits_and_each_is_a_count_the_sampler_takes(spp, pixels,
                                                                                   sampler):
    passes = sample_passes(spp, pixels, sampler)
    assert sum(passes) == spp
    assert max(passes) * pixels <= spec_scene.MAX_LANES_PER_PASS
    assert max(passes) <= spec_scene.MAX_SPP_PER_PASS
    if sampler in ("stratified", "multijitter"):
        assert all(round(n ** 0.5) ** 2 == n for n in passes)
    if sampler == "ldsampler":
        assert all(n & (n - 1) == 0 for n in passes)
    assert list(passes) == sorted(passes, reverse=True)  # the big ones first, a short tail
    assert len(set(passes)) <= 12


def test02_what_fits_in_one_pass_renders_as_it_always_did():
    for preset in ("stimulus", "preview", "subsurface", "draft"):
        settings = spec_scene.load_preset("render", preset)
        assert settings.passes == (settings.spp,), preset
    assert sample_passes(1024, 512 * 512, "multijitter") == (256,) * 4  # the reference
    assert sample_passes(16, 64 * 64, "stratified", max_lanes=64 * 64 * 4) == (4, 4, 4, 4)


def test03_a_film_no_pass_can_hold_is_refused_naming_the_limit(monkeypatch):
    monkeypatch.setattr(spec_scene, "MAX_LANES_PER_PASS", 1000)
    with pytest.raises(InputError, match=r"key 'render.resolution': a 40 x 30 film is 1200 pixels, "
                                         r"more than the 1000 samples one render pass may trace"):
        check_film_memory(RenderSettings(resolution=(40, 30), spp=1), "s.toml")
    check_film_memory(RenderSettings(resolution=(40, 25), spp=4096), "s.toml")  # 1000: fits


@pytest.fixture(scope="module")
def passes_pairs(face, drop_file, variant):
    """One stimulus's pair rendered in one pass and in four (the pass bound lowered), twice."""
    from render.pair import Renderer

    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop_file},),
                    camera=CLOSE_CAMERA, seed=3,
                    render={"resolution": [48, 48], "spp": 64, "variance": True})
    fr = frame(stim, face)
    one = Renderer(stim).pair(fr)
    mp = pytest.MonkeyPatch()
    mp.setattr(spec_scene, "MAX_LANES_PER_PASS", 48 * 48 * 16)
    try:
        assert stim.settings.passes == (16, 16, 16, 16)
        split = Renderer(stim).pair(fr)
        again = Renderer(stim).pair(fr)
    finally:
        mp.undo()
    return one, split, again


@pytest.mark.render
def test04_passes_give_the_same_bits_on_a_rerun_and_a_pair_identical_outside_its_mask(
        passes_pairs):
    one, split, again = passes_pairs
    for a, b in ((split.with_tear, again.with_tear), (split.without_tear, again.without_tear)):
        assert np.array_equal(a.pixels, b.pixels) and np.array_equal(a.variance, b.variance)
    outside = split.diff_mask == 0
    assert np.array_equal(split.with_tear.pixels[outside], split.without_tear.pixels[outside])
    assert 0 < (~outside).sum() < outside.sum()
    # the passes draw other samples than one pass does: the image is another estimate
    assert not np.array_equal(one.with_tear.pixels, split.with_tear.pixels)


@pytest.mark.render
def test05_passes_agree_with_one_pass_and_keep_its_masks_depth_and_normals(passes_pairs):
    one, split, _ = passes_pairs
    for a, b in ((one.with_tear, split.with_tear), (one.without_tear, split.without_tear)):
        # the tear mask, depth and normals are whole values, from the first pass: exactly one
        # pass's
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.normal, b.normal)
        if a.tear_mask is not None:
            assert np.array_equal(a.tear_mask, b.tear_mask)
        # the colours agree within the noise (Welch's t-test on 4 x 4 blocks, each image's own
        # per-sample variance), and so do the variances (their mean within 15 %)
        stat = welch_test(a.rgba[..., :3], a.variance, 64, b.rgba[..., :3], b.variance, 64,
                          block=4)
        assert stat.status == "pass", stat.to_dict()
        assert b.variance.mean() == pytest.approx(a.variance.mean(), rel=0.15)
