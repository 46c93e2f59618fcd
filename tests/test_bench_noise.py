"""The arithmetic of ``fxgen bench noise`` (cli/bench_noise.py): the noise of one image from
two seeds, the time fit, the spp that reaches a target, and the ratios of its report."""

import numpy as np
import pytest

from cli import bench_noise as bn


def test01_two_seeds_give_the_noise_of_one_image():
    """Two images of independent noise sigma around the same mean: sqrt(mean((a-b)^2)/2) over
    the mean is sigma / mean, within sampling error, on the masked pixels only."""
    rng = np.random.default_rng(7)
    mean = np.full((200, 200), 0.5)
    sigma = 0.02
    a = mean + rng.normal(0.0, sigma, mean.shape)
    b = mean + rng.normal(0.0, sigma, mean.shape)
    mask = np.zeros(mean.shape, bool)
    mask[:, :100] = True
    b[~mask] += 10.0  # outside the mask: ignored
    assert abs(bn.rrmse(a, b, mean, mask) - sigma / 0.5) < 0.002


def test02_the_time_fit_recovers_start_up_and_cost_per_sample():
    a, b = bn.time_fit([16, 64, 256], [0.4 + 0.09 * s for s in (16, 64, 256)])
    assert abs(a - 0.4) < 1e-9 and abs(b - 0.09) < 1e-9
    # a negative start-up is not physical: the fit goes through the origin instead
    a, b = bn.time_fit([16, 64], [1.0, 6.4])
    assert a == 0.0 and b > 0.0


def test03_the_spp_to_a_target_follows_one_over_root_spp():
    """Noise k / sqrt(spp): the spp to a target is (k / target)^2 between, before and beyond the
    measured counts."""
    k = 0.3
    spps = [16, 64, 256]
    noise = [k / np.sqrt(s) for s in spps]
    for target in (0.1, 0.05, 0.02, 0.01):
        assert abs(bn.spp_for(target, spps, noise) / (k / target) ** 2 - 1.0) < 1e-9


def test04_the_report_says_n_a_where_nothing_was_measured():
    s = {"speedup_vs_cycles_0.05": 2.41, "speedup_vs_cycles_0.02": 2.77}
    assert bn._ratio(s, "cycles") == "2.41 / 2.77"
    assert bn._ratio(s, "before") == "n/a"


def test05_every_setting_takes_code_paths_that_exist_and_restores_them():
    from render import integrator, materials, scene

    saved = (scene.SPLIT_SKIN, scene.SHARE_PLUGINS, integrator.FIXED_COST_CUTS,
             integrator.SHADOW_CUTS, materials.SKIN_DIFFUSE_SAMPLING_RATE)
    for _, _, _, code in bn.SETTINGS:
        with bn.code_paths(**code):
            pass
    assert (scene.SPLIT_SKIN, scene.SHARE_PLUGINS, integrator.FIXED_COST_CUTS,
            integrator.SHADOW_CUTS, materials.SKIN_DIFFUSE_SAMPLING_RATE) == saved
    with bn.code_paths(**bn.BEFORE_CODE):
        assert not (scene.SPLIT_SKIN or scene.SHARE_PLUGINS or integrator.FIXED_COST_CUTS
                    or integrator.SHADOW_CUTS)
    with pytest.raises(TypeError, match="no_such_path"), bn.code_paths(no_such_path=True):
        pass
    # the default row takes today's code, and is the one --default-only measures
    assert bn.SETTINGS[bn.DEFAULT][3] == {} and "(default)" in bn.SETTINGS[bn.DEFAULT][0]
