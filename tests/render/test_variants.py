"""Variant choice: auto picks a working backend, never crashes on a bad LLVM."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fxgen.errors import InputError
from render import variants
from render.variants import LlvmInfo

BAD_LLVM = Path("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1")


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(variants, "cuda_available", lambda: False)


def fake_llvm(monkeypatch, version, probe_ok=None):
    monkeypatch.setattr(variants, "llvm_info", lambda: LlvmInfo(True, version, "/fake/libLLVM.so"))
    calls = []

    def probe():
        calls.append(1)
        if probe_ok is None:
            raise AssertionError("the probe must not run for this version")
        return probe_ok

    monkeypatch.setattr(variants, "probe_llvm_render", probe)
    return calls


def test01_bad_llvm_falls_back_to_scalar_with_hint(monkeypatch, no_cuda):
    fake_llvm(monkeypatch, (15, 0, 7))
    choice = variants.choose_variant("auto")
    assert choice.variant == "scalar_rgb"
    assert "15.0.7" in choice.reason and "libllvm19" in choice.reason


def test02_good_llvm_is_taken_without_probe(monkeypatch, no_cuda):
    fake_llvm(monkeypatch, (19, 1, 7))
    assert variants.choose_variant("auto").variant == "llvm_ad_rgb"


@pytest.mark.parametrize("probe_ok, expected", [(True, "llvm_ad_rgb"), (False, "scalar_rgb")])
def test03_untested_llvm_is_probed_in_a_child(monkeypatch, no_cuda, probe_ok, expected):
    calls = fake_llvm(monkeypatch, (17, 0, 1), probe_ok=probe_ok)
    assert variants.choose_variant("auto").variant == expected
    assert calls == [1]


def test04_no_llvm_at_all(monkeypatch, no_cuda):
    monkeypatch.setattr(variants, "llvm_info", lambda: LlvmInfo(False, None, None))
    choice = variants.choose_variant("auto")
    assert choice.variant == "scalar_rgb" and "no LLVM" in choice.reason


def test05_forcing_llvm_on_a_bad_llvm_is_an_error_not_a_crash(monkeypatch, no_cuda):
    fake_llvm(monkeypatch, (15, 0, 7))
    with pytest.raises(InputError, match="llvm_ad_rgb.*aborts"):
        variants.choose_variant("llvm_ad_rgb")


def test06_unknown_variant_lists_valid_ones():
    with pytest.raises(InputError, match="unknown variant 'llvm_rgb'.*scalar_rgb"):
        variants.choose_variant("llvm_rgb")


def test07_cuda_forced_without_gpu(monkeypatch, no_cuda):
    with pytest.raises(InputError, match="CUDA"):
        variants.choose_variant("cuda_ad_rgb")


def test08_cuda_preferred_when_it_works(monkeypatch):
    monkeypatch.setattr(variants, "cuda_available", lambda: True)
    assert variants.choose_variant("auto").variant == "cuda_ad_rgb"


@pytest.mark.skipif(not BAD_LLVM.exists(), reason="needs Debian's libLLVM-15 to reproduce the abort")
@pytest.mark.slow
def test09_real_llvm15_aborts_only_the_child_and_info_says_scalar():
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=str(BAD_LLVM))
    child = subprocess.run([sys.executable, "-c", variants._PROBE], env=env, capture_output=True)
    assert child.returncode != 0
    info = subprocess.run(
        [sys.executable, "-m", "cli", "info"], env=env, capture_output=True, text=True
    )
    assert info.returncode == 0, info.stderr
    assert "scalar_rgb" in info.stdout and "15.0" in info.stdout


def test10_each_cpu_variant_renders_a_pair(any_variant, tmp_path):
    """A tiny pair in each CPU variant (scalar falls back from tearpath to path and traces the
    masks ray by ray): written, finite, identical outside the difference mask, the tear seen."""
    sys.path.insert(0, str(Path(__file__).parent))
    from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, read_pair, stimulus, write_mesh

    from cli.jobs import render_stimulus

    face = egg(3)
    drop = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "drop.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop},),
                    camera=CLOSE_CAMERA, render={"resolution": [16, 16], "spp": 1,
                                                 "variant": any_variant})
    result = render_stimulus(stim, tmp_path / "out", face=face)
    assert result.variant == any_variant
    img_w, img_o, w, _, hw, _ = read_pair(result)
    diff = w["diff_mask"] > 0
    assert np.isfinite(img_w).all() and np.array_equal(img_w[~diff], img_o[~diff])
    assert w["tear_mask"].sum() > 0 and hw["variant"] == any_variant
