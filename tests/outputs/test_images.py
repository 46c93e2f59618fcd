"""EXR and PNG writing: exact round trips, sRGB encoding, nothing half-written."""

import numpy as np
import pytest

from outputs import images


def test01_srgb_matches_the_standard_on_known_values():
    # IEC 61966-2-1: 12.92 x below 0.0031308, else 1.055 x^(1/2.4) - 0.055.
    lin = np.array([0.0, 0.002, 0.0031308, 0.18, 0.5, 1.0, 2.0])
    ref = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.minimum(lin, 1) ** (1 / 2.4) - 0.055)
    assert np.array_equal(images.encode_srgb(lin), np.round(ref * 255).astype(np.uint8))
    assert images.encode_srgb(np.array([0.18]))[0] == 118  # middle grey
    assert images.encode_srgb(np.array([1.0]), bits=16)[0] == 65535


def test02_exposure_doubles_linear_values():
    a = images.encode_srgb(np.array([0.1]), exposure_ev=1.0)
    b = images.encode_srgb(np.array([0.2]))
    assert a[0] == b[0]


def test03_exr_round_trips_bit_exact_with_header(tmp_path):
    rng = np.random.default_rng(3)
    chans = {c: rng.random((7, 5), dtype=np.float32) * 10 for c in "RGBA"}
    path = images.write_exr(tmp_path / "x.exr", chans, {"fxgen_spec": '{"a": 1}', "seed": "3"})
    back, header = images.read_exr(path)
    for c in "RGBA":
        assert np.array_equal(back[c], chans[c])
    assert header["fxgen_spec"] == '{"a": 1}' and header["seed"] == "3"


def test04_nan_is_refused_and_nothing_is_left(tmp_path):
    bad = np.full((4, 4), np.nan, np.float32)
    with pytest.raises(ValueError, match="'R'"):
        images.write_exr(tmp_path / "x.exr", {"R": bad})
    assert list(tmp_path.iterdir()) == []


def test05_png_round_trip(tmp_path):
    import imageio.v3 as iio

    lin = np.linspace(0, 1, 48, dtype=np.float64).reshape(4, 4, 3)
    path = images.write_png(tmp_path / "x.png", lin)
    assert np.array_equal(iio.imread(path), images.encode_srgb(lin))


def test06_composite_over_background():
    rgba = np.zeros((1, 2, 4))
    rgba[0, 0] = [0.5, 0.5, 0.5, 1.0]
    out = images.composite(rgba, (0.2, 0.2, 0.2))
    assert out[0, 0] == pytest.approx([0.5] * 3) and out[0, 1] == pytest.approx([0.2] * 3)


def test_encoding_equals_colour_science_on_random_values():
    """The threshold lookup gives colour-science's sRGB encoding, rounded, at 8 and 16 bits."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour

    rng = np.random.default_rng(7)
    lin = np.concatenate([rng.uniform(-0.1, 1.2, 200_000), rng.uniform(0.0, 0.004, 20_000)])
    for bits in (8, 16):
        top = 2**bits - 1
        ref = np.round(colour.cctf_encoding(np.clip(lin, 0, 1), function="sRGB") * top)
        assert np.array_equal(images.encode_srgb(lin, bits=bits), ref.astype(np.int64)), bits


@pytest.mark.parametrize("bits", [8, 16])
def test_png_keeps_every_bit_at_8_and_16_bits(tmp_path, bits):
    rng = np.random.default_rng(bits)
    lin = rng.random((9, 7, 3))
    alpha = rng.random((9, 7))
    path = images.write_png(tmp_path / "x.png", lin, alpha=alpha, bits=bits)
    back = images.read_png(path)
    assert back.dtype == (np.uint16 if bits == 16 else np.uint8)
    assert np.array_equal(back[..., :3], images.encode_srgb(lin, bits=bits))
    top = 2**bits - 1
    assert np.array_equal(back[..., 3], np.round(alpha * top).astype(back.dtype))
