"""Image comparison (render/compare.py): idiff's numbers and verdict, FLIP, SSIM, CIEDE2000, masks,
and the statistical tests of noisy renders.

Tiny images, no renders. Where OpenImageIO's ``idiff`` is installed (pip ``openimageio``, in the
test extra) the numbers are checked against it on crafted EXR and PNG pairs.
"""

import json
import math
import re
import shutil
import subprocess

import numpy as np
import pytest

from fxgen.errors import InputError
from outputs.images import read_png, write_encoded_png, write_exr
from render import compare as cmp
from render.compare import (
    ImageFileError,
    ImageMismatch,
    Thresholds,
    Viewing,
    compare,
    flip_weighted_median,
    judge,
    welch_test,
    z_test,
)


def _exr(path, rgb, names="RGB", header=None):
    rgb = np.asarray(rgb, np.float32)
    write_exr(path, {n: rgb[..., i] for i, n in enumerate(names)}, header)
    return path


def _png(path, codes):
    codes = np.asarray(codes)
    if codes.ndim == 3 and codes.shape[2] == 3:
        write_encoded_png(path, codes)
    else:  # grey or with alpha: pypng directly
        import png

        h, w = codes.shape[:2]
        planes = 1 if codes.ndim == 2 else codes.shape[2]
        writer = png.Writer(w, h, greyscale=planes in (1, 2), alpha=planes in (2, 4),
                            bitdepth=16 if codes.dtype == np.uint16 else 8)
        with open(path, "wb") as fh:
            writer.write(fh, codes.reshape(h, -1))
    return path


def _rand(seed=0, shape=(8, 10, 3), scale=1.0):
    return (np.random.default_rng(seed).random(shape) * scale).astype(np.float32)


# -- idiff's numbers ------------------------------------------------------------------------------


def test01_identical_images_pass_with_zero_error(tmp_path):
    a = _rand(1)
    p = _exr(tmp_path / "a.exr", a)
    c = compare(p, p)
    assert c.status == "pass" and c.reasons == ()
    assert (c.mean_error, c.rms_error, c.max_error) == (0.0, 0.0, 0.0)
    assert c.psnr == math.inf and c.max_pixel is None and c.max_channel is None
    assert c.warn_count == c.fail_count == c.nonfinite == 0
    assert c.flip_mean == c.flip_max == c.flip_weighted_median == 0.0 and c.flip_mode == "hdr"
    assert c.ssim == pytest.approx(1.0) and c.de2000_max == 0.0
    assert c.pixels == 80 and c.channels == ("R", "G", "B")
    assert not c.abs_diff.any()


def test02_a_single_pixel_change_gives_its_max_pixel_and_channel(tmp_path):
    a = _rand(2)
    b = a.copy()
    b[3, 7, 2] += 0.25  # row 3, column 7, channel B
    c = compare(a, b, perceptual=False)
    assert c.max_error == pytest.approx(0.25, abs=1e-6)
    assert c.max_pixel == (7, 3) and c.max_channel == "B"
    assert c.fail_count == c.warn_count == 1 and c.fail_percent == pytest.approx(100 / 80)
    assert c.max_values[0] == pytest.approx(tuple(a[3, 7])) and c.max_values[1][2] == b[3, 7, 2]
    assert c.mean_error == pytest.approx(0.25 / 240, rel=1e-5)
    assert c.rms_error == pytest.approx(math.sqrt(0.25**2 / 240), rel=1e-5)
    assert c.psnr == pytest.approx(20 * math.log10(1.0 / c.rms_error))
    # The first of equal maxima in scanline order, as idiff.
    a[5, 1, 0] = a[5, 0, 1] = 0.5
    b[:] = a
    b[5, 1, 0] = b[5, 0, 1] = 0.75
    c = compare(a, b, perceptual=False)
    assert c.max_pixel == (0, 5) and c.max_channel == "G"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test03_counts_and_means_match_numpy(seed):
    """Pixels over each threshold (absolute and relative, any channel), mean, RMS and PSNR
    against a direct numpy computation (values up to 4, so PSNR's peak is not 1)."""
    rng = np.random.default_rng(seed)
    a = (rng.random((16, 12, 4)) * 4).astype(np.float32)
    b = (a + rng.normal(0, 0.02, a.shape)).astype(np.float32)
    t = Thresholds(fail=0.03, failrelative=0.01, warn=0.01, warnrelative=0.002, failpercent=5,
                   warnpercent=50)
    c = compare(a, b, thresholds=t, perceptual=False)
    e = np.abs(a - b).astype(np.float64)
    rel = e / (0.5 * np.abs(a) + 0.5 * np.abs(b))
    assert c.channels == ("R", "G", "B", "A")
    assert c.fail_count == int(((e > 0.03) & (rel > 0.01)).any(-1).sum())
    assert c.warn_count == int(((e > 0.01) & (rel > 0.002)).any(-1).sum())
    assert c.mean_error == pytest.approx(e.mean(), rel=1e-9)
    assert c.rms_error == pytest.approx(np.sqrt((e**2).mean()), rel=1e-9)
    peak = max(1.0, np.abs(a).max(), np.abs(b).max())
    assert c.psnr == pytest.approx(20 * np.log10(peak / np.sqrt((e**2).mean())))
    y, x, ch = np.unravel_index(np.argmax(e), e.shape)
    assert c.max_pixel == (x, y) and c.max_channel == "RGBA"[ch]


# -- the verdict ----------------------------------------------------------------------------------

CASES = [
    # (thresholds, pixels, fail_count, warn_count, max_error, expected)
    (Thresholds(), 100, 0, 0, 0.0, "pass"),
    (Thresholds(), 100, 1, 1, 0.5, "fail"),                                  # idiff's default
    (Thresholds(fail=0.1, warn=0.01), 100, 0, 3, 0.05, "warn"),             # warn-only warns
    (Thresholds(failpercent=2), 100, 2, 2, 0.5, "warn"),                    # 2 % is allowed...
    (Thresholds(failpercent=2), 100, 3, 3, 0.5, "fail"),                    # ...3 % is not
    (Thresholds(failpercent=2, warnpercent=5), 100, 2, 5, 0.5, "pass"),
    (Thresholds(allowfailures=3), 100, 3, 3, 0.5, "warn"),                  # forgiven, yet warned
    (Thresholds(allowfailures=3, warnpercent=10), 100, 3, 3, 0.5, "pass"),
    (Thresholds(allowfailures=3), 100, 4, 4, 0.5, "fail"),
    (Thresholds(failpercent=50, hardfail=0.4), 100, 1, 1, 0.5, "fail"),     # hardfail
    (Thresholds(failpercent=50, hardfail=0.5), 100, 1, 1, 0.5, "warn"),     # not over: equal
    (Thresholds(allowfailures=1, hardfail=0.1), 100, 1, 1, 0.5, "warn"),    # "by any amount"
    (Thresholds(failpercent=50, warnpercent=50, hardwarn=0.3), 100, 1, 1, 0.5, "warn"),
    (Thresholds(failpercent=50, warnpercent=50, hardwarn=0.5), 100, 1, 1, 0.5, "pass"),
    (Thresholds(fail=math.inf, warn=math.inf), 100, 0, 0, 9.0, "pass"),
]


@pytest.mark.parametrize("t, pixels, nfail, nwarn, max_error, expected", CASES)
def test04_thresholds_follow_idiff_case_by_case(t, pixels, nfail, nwarn, max_error, expected):
    status, reasons = judge(pixels=pixels, fail_count=nfail, warn_count=nwarn,
                            max_error=max_error, thresholds=t)
    assert status == expected
    assert bool(reasons) == (expected != "pass")


def test05_flip_thresholds_fail_or_warn_on_the_chosen_statistic():
    t = Thresholds(fail=math.inf, warn=math.inf, flip_fail=0.2, flip_warn=0.05, flip_stat="max")
    kw = {"pixels": 10, "fail_count": 0, "warn_count": 0, "max_error": 0.0, "thresholds": t}
    assert judge(flip_value=0.01, **kw)[0] == "pass"
    assert judge(flip_value=0.1, **kw)[0] == "warn"
    status, reasons = judge(flip_value=0.3, **kw)
    assert status == "fail" and "FLIP max 0.3 over flip_fail 0.2" in reasons[0]
    a = np.zeros((16, 16, 3), np.float32)
    b = a.copy()
    b[4:8, 4:8] = 0.8
    c = compare(a, b, thresholds=t)
    assert c.flip_value == c.flip_max > 0.2 and c.status == "fail"
    c = compare(a, b, thresholds=Thresholds(fail=math.inf, warn=math.inf, flip_fail=0.99))
    assert c.status == "pass"


@pytest.mark.parametrize("kwargs, match", [
    ({"fail": -1}, "fail -1"), ({"failpercent": 101}, "failpercent 101"),
    ({"allowfailures": 1.5}, "allowfailures"), ({"warn": float("nan")}, "warn nan"),
    ({"flip_fail": 2.0}, "flip_fail 2.0"), ({"flip_stat": "median"}, "weighted_median"),
])
def test06_bad_thresholds_are_refused_by_name(kwargs, match):
    with pytest.raises(InputError, match=match):
        Thresholds(**kwargs)


# -- NaN, sizes, channels, files ------------------------------------------------------------------


def test07_nonfinite_values_fail_and_no_nan_reaches_the_results():
    a = _rand(3)
    b = a.copy()
    b[0, 0, 0] = np.nan
    b[1, 1, 1] = np.inf
    a[2, 2, 2] = b[2, 2, 2] = np.nan  # NaN against NaN is equal, as in idiff
    b[3, 3] += 0.01
    c = compare(a, b)
    assert c.nonfinite == 2 and c.fail_count == 3 and c.status == "fail"
    assert c.max_error == math.inf and c.max_pixel == (0, 0) and c.max_channel == "R"
    assert math.isfinite(c.mean_error) and math.isfinite(c.rms_error) and c.mean_error > 0
    assert any("NaN or infinite" in n for n in c.notes)
    d = c.to_dict()
    text = json.dumps(d, allow_nan=False)  # strict JSON: no NaN, no Infinity literals
    assert d["max_error"] == "Infinity" and d["max_values"][1][0] is None
    assert float(d["max_error"]) == math.inf and "NaN," not in text
    for key in ("flip_mean", "flip_max", "ssim", "de2000_mean"):
        assert math.isfinite(d[key])


def test08_sizes_channels_and_kinds_are_checked_first(tmp_path):
    a = _exr(tmp_path / "a.exr", _rand(4))
    small = _exr(tmp_path / "small.exr", _rand(4, (7, 10, 3)))
    with pytest.raises(ImageMismatch, match=r"a\.exr is 10x8 pixels and .*small\.exr is 10x7"):
        compare(a, small)
    grey = _exr(tmp_path / "grey.exr", _rand(5, (8, 10, 1)), names=["Z"])
    with pytest.raises(ImageMismatch, match=r"no R, G, B \(or Y\) in both"):
        compare(a, grey)
    with pytest.raises(ImageMismatch, match=r"grey\.exr has no channel 'G'"):
        compare(a, grey, channels=["G"])
    with pytest.raises(InputError, match="channel 'Q' is in neither image"):
        compare(a, a, channels=["Q"])
    png = _png(tmp_path / "a.png", np.zeros((8, 10, 3), np.uint8))
    with pytest.raises(InputError, match=r"a\.exr holds linear values .* --display"):
        compare(a, png)
    with pytest.raises(InputError, match=r"mask .*m\.png is 3x2 pixels, expected 10x8"):
        compare(a, a, mask=_png(tmp_path / "m.png", np.ones((2, 3), np.uint8)))


def test09_unreadable_files_are_file_errors_naming_the_file(tmp_path):
    good = _exr(tmp_path / "good.exr", _rand(6))
    junk = tmp_path / "junk.exr"
    junk.write_text("not an image")
    data = good.read_bytes()
    trunc = tmp_path / "trunc.exr"
    trunc.write_bytes(data[: len(data) // 2])
    for path, match in ((tmp_path / "none.exr", "no such file"),
                        (junk, "not an OpenEXR or PNG image"),
                        (trunc, "cannot be read as OpenEXR"),
                        (tmp_path, "is a folder")):
        with pytest.raises(ImageFileError, match=match) as err:
            compare(good, path)
        assert str(path) in str(err.value)


def test10_reads_exr_channels_by_name_and_png_8_and_16_bit(tmp_path):
    rng = np.random.default_rng(7)
    chans = {n: rng.random((5, 6)).astype(np.float32)
             for n in ("R", "G", "B", "A", "depth.Z", "tear_mask")}
    write_exr(tmp_path / "x.exr", chans, {"spp": "16"})
    img = cmp.read_image(tmp_path / "x.exr")
    assert img.channels == ("R", "G", "B", "A", "depth.Z", "tear_mask")
    assert img.header["spp"] == "16" and img.domain == "linear"
    assert np.array_equal(img.take(("tear_mask",))[..., 0], chans["tear_mask"])
    chans2 = dict(chans, tear_mask=chans["tear_mask"] + 0.5)
    write_exr(tmp_path / "y.exr", chans2)
    c = compare(tmp_path / "x.exr", tmp_path / "y.exr", perceptual=False)
    assert c.channels == ("R", "G", "B", "A") and c.status == "pass"  # the default: RGB(A)
    c = compare(tmp_path / "x.exr", tmp_path / "y.exr", channels=["tear_mask"])
    assert c.max_error == pytest.approx(0.5) and c.max_channel == "tear_mask" and c.ssim is None
    codes16 = (rng.random((4, 3, 3)) * 65535).astype(np.uint16)
    _png(tmp_path / "p16.png", codes16)
    img = cmp.read_image(tmp_path / "p16.png")
    assert img.bits == 16 and np.allclose(img.pixels, codes16 / 65535.0, atol=1e-7)
    _png(tmp_path / "grey.png", np.full((4, 3), 10, np.uint8))
    _png(tmp_path / "grey2.png", np.full((4, 3), 12, np.uint8))
    c = compare(tmp_path / "grey.png", tmp_path / "grey2.png")
    assert c.channels == ("Y",) and c.max_error == pytest.approx(2 / 255, abs=1e-7)
    assert c.flip_mode == "ldr" and c.de2000_mean > 0


def test11_display_image_is_fxgen_png_code_for_code(tmp_path):
    """The display transform re-derived here (render may not import outputs) gives exactly the
    PNG that fxgen's writer makes of an EXR: exposure, background by alpha, sRGB, 8 or 16 bits."""
    from outputs.results import write_image

    rng = np.random.default_rng(8)
    rgba = rng.random((12, 9, 4)).astype(np.float32) * np.float32(1.5)
    rgba[..., 3] = np.clip(rgba[..., 3], 0, 1)
    rgba[0, 0, 3] = 0.0
    for bits, ev in ((8, 0.7), (16, -0.3)):
        spec = {"render": {"exposure_ev": ev, "background": [0.18, 0.1, 0.3], "png_bits": bits}}
        w = write_image(tmp_path, f"img{bits}", rgba, channels={}, header={
            "fxgen_spec": json.dumps(spec)}, exposure_ev=ev, background=(0.18, 0.1, 0.3), bits=bits)
        disp = cmp.display_image(cmp.read_image(tmp_path / w.exr))
        codes = np.rint(disp.pixels.astype(np.float64) * (2**bits - 1))
        assert disp.bits == bits and np.array_equal(codes, read_png(tmp_path / w.png))
        c = compare(tmp_path / w.exr, tmp_path / w.png, display=True, perceptual=False)
        assert c.status == "pass" and c.max_error == 0.0 and c.domain == "display"


# -- masks ----------------------------------------------------------------------------------------


def test12_a_mask_restricts_every_statistic(tmp_path):
    a = _rand(9, (10, 12, 3))
    b = a.copy()
    b[2, 3, 0] += 0.5   # inside the mask
    b[7, 9, 1] += 0.9   # outside: larger
    mask = np.zeros((10, 12), np.float32)
    mask[1:4, 2:6] = 1.0  # 12 pixels
    rgb = np.zeros((10, 12, 3), np.float32)
    write_exr(tmp_path / "with.exr", {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2],
                                      "tear_mask": mask})
    inside = compare(a, b, mask=tmp_path / "with.exr", mask_channel="tear_mask")
    assert inside.pixels == 12 and inside.fail_count == 1 and inside.fail_percent == 100 / 12
    assert inside.max_error == pytest.approx(0.5) and inside.max_pixel == (3, 2)
    assert inside.mask.endswith("with.exr (tear_mask)") and inside.mask_mode == "inside"
    assert inside.mean_error == pytest.approx(0.5 / 36, rel=1e-5)
    outside = compare(a, b, mask=mask, mask_mode="outside")
    assert outside.pixels == 120 - 12 and outside.max_pixel == (9, 7) and outside.fail_count == 1
    assert outside.max_error == pytest.approx(0.9)
    assert outside.flip_max_pixel is not None and not mask[outside.flip_max_pixel[::-1]]
    assert np.array_equal(inside.selection, mask > 0)
    with pytest.raises(InputError, match="name the one to use"):
        compare(a, b, mask=tmp_path / "with.exr")
    _png(tmp_path / "m.png", (mask * 255).astype(np.uint8))
    from_png = compare(a, b, mask=tmp_path / "m.png", perceptual=False)
    assert from_png.pixels == 12 and from_png.max_error == inside.max_error


# -- FLIP, SSIM, CIEDE2000 --------------------------------------------------------------------------


def test13_flip_ppd_comes_from_the_viewing_condition():
    import flip_evaluator

    v = Viewing(distance_m=0.7, width_px=3840, width_m=0.7)
    assert v.ppd == pytest.approx(0.7 * 3840 / 0.7 * math.pi / 180)
    rgb = _rand(10, (16, 16, 3))
    _, _, used = flip_evaluator.evaluate(rgb, rgb * 0.9, "LDR", applyMagma=False,
                                         parameters={"vc": [0.7, 3840, 0.7]})
    assert used["ppd"] == pytest.approx(v.ppd, rel=1e-6)  # FLIP's own formula, in API order
    _, _, wrong = flip_evaluator.evaluate(rgb, rgb * 0.9, "LDR", applyMagma=False,
                                          parameters={"vc": [0.7, 0.7, 3840]})
    assert wrong["ppd"] < 1e-4  # the command line's order, silently absurd
    assert Viewing().ppd == 67.0 and "67 ppd" in Viewing().describe()
    far = compare(rgb, rgb * 0.9, viewing=Viewing(ppd=200))
    near = compare(rgb, rgb * 0.9, viewing=Viewing(ppd=10))
    assert far.viewing.ppd == 200 and near.flip_mean != far.flip_mean
    for kwargs, match in (({"ppd": 0}, "viewing ppd 0"), ({"ppd": 5000}, "outside"),
                          ({"distance_m": 0.7, "width_px": 100}, "needs all"),
                          ({"ppd": 60, "distance_m": 1.0}, "not both"),
                          ({"distance_m": -1, "width_px": 3840, "width_m": 0.6}, "distance_m")):
        with pytest.raises(InputError, match=match):
            Viewing(**kwargs)


def test14_flip_never_exits_the_process():
    """Inputs FLIP's Python package would sys.exit on, or choke on, are settled first."""
    black = np.zeros((8, 8, 3), np.float32)
    lit = black + 0.5
    assert not cmp.flip_error_map(black, black, mode="hdr", ppd=67).any()
    m = cmp.flip_error_map(black, lit, mode="hdr", ppd=67)  # no light in the reference
    assert m.shape == (8, 8) and m.min() > 0
    weird = lit.copy()
    weird[0, 0] = [np.nan, np.inf, -3.0]
    assert np.isfinite(cmp.flip_error_map(weird, lit, mode="ldr", ppd=67)).all()
    assert cmp.flip_error_map(black, black, mode="hdr", ppd=67, magma=True).shape == (8, 8, 3)
    with pytest.raises(InputError, match="FLIP mode"):
        cmp.flip_error_map(black, lit, mode="HDRR", ppd=67)
    with pytest.raises(InputError, match="ppd"):
        cmp.flip_error_map(black, lit, mode="ldr", ppd=-1)


def test15_flip_weighted_median_is_flips_definition():
    rng = np.random.default_rng(11)
    v = rng.random(1001) ** 3
    s = np.sort(v)
    cum = np.cumsum(s)
    slow = next(x for x, c in zip(s, cum) if c > 0.5 * s.sum())  # FLIP's pooling loop
    assert flip_weighted_median(v) == slow
    assert flip_weighted_median(np.zeros(5)) == 0.0 and flip_weighted_median([]) == 0.0
    assert flip_weighted_median([0.0, 0.1, 0.1, 0.8]) == 0.8
    assert flip_weighted_median(v) > np.median(v)  # large errors weigh more


def test16_ssim_and_ciede2000_of_known_pairs():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
    white = cmp.image_from_array(np.ones((8, 8, 3)), domain="display")
    black = cmp.image_from_array(np.zeros((8, 8, 3)), domain="display")
    c = compare(white, black, perceptual=True)
    assert c.de2000_mean == pytest.approx(100.0, abs=0.01)  # L* 100 against 0
    rgb = _rand(12, (16, 16, 3))
    tinted = np.clip(rgb * [1.0, 0.95, 1.05], 0, 1).astype(np.float32)
    c = compare(cmp.image_from_array(rgb, domain="display"),
                cmp.image_from_array(tinted, domain="display"))
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    labs = [colour.XYZ_to_Lab(colour.sRGB_to_XYZ(x), d65) for x in (rgb, tinted)]
    de = colour.delta_E(labs[0], labs[1], method="CIE 2000")
    assert c.de2000_mean == pytest.approx(de.mean()) and c.de2000_max == pytest.approx(de.max())
    assert c.de2000_p95 == pytest.approx(np.percentile(de, 95))
    from skimage.metrics import structural_similarity

    assert c.ssim == pytest.approx(structural_similarity(
        rgb.astype(np.float64), tinted.astype(np.float64), data_range=1.0, channel_axis=2))
    assert compare(rgb, rgb).ssim == pytest.approx(1.0)


# -- against OpenImageIO's idiff --------------------------------------------------------------------

IDIFF = shutil.which("idiff")


def _idiff(args):
    done = subprocess.run([IDIFF, "-v", *args], capture_output=True, text=True, timeout=60,
                          check=False)
    out = done.stdout
    number = r"([-+0-9.eE]+|inf|nan)"
    got = {"code": done.returncode}
    for key, label in (("mean", "Mean error"), ("rms", "RMS error"), ("psnr", "Peak SNR")):
        m = re.search(rf"{label} = {number}", out)
        got[key] = float(m.group(1)) if m else None
    m = re.search(rf"Max error  = {number}(?: @ \((\d+), (\d+), (\w+)\))?", out)
    got["max"] = float(m.group(1))
    got["at"] = (int(m.group(2)), int(m.group(3)), m.group(4)) if m.group(2) else None
    counts = re.findall(r"(\d+) pixels \(.*?%\) over", out)
    got["nwarn"], got["nfail"] = (int(counts[0]), int(counts[1])) if counts else (0, 0)
    return got


def _craft(tmp_path, case):
    rng = np.random.default_rng(20)
    if case == "png":
        a = (rng.random((6, 7, 3)) * 255).astype(np.uint8)
        b = a.copy()
        b[1, 2, 0] = min(255, int(a[1, 2, 0]) + 1)
        b[4, 4, 2] = (int(a[4, 4, 2]) + 9) % 256
        b[5, 6, 1] = (int(a[5, 6, 1]) + 3) % 256
        return _png(tmp_path / "a.png", a), _png(tmp_path / "b.png", b)
    names = "RGBA" if case == "rgba" else "RGB"
    a = (rng.random((9, 11, len(names))) * (3.0 if case == "hdr" else 1.0)).astype(np.float32)
    b = a.copy()
    b[2, 5, 1] += 0.05
    b[6, 1, 0] += 0.005
    b[7, 9, 2] -= 0.0004
    if case == "rgba":
        b[0, 3, 3] += 0.2
    if case == "relative":
        a[0, 0] = 0.01
        b[0, 0] = [0.012, 0.01, 0.01]
    return _exr(tmp_path / "a.exr", a, names), _exr(tmp_path / "b.exr", b, names)


IDIFF_CASES = [
    ("rgb", []), ("rgb", ["-fail", "0.01", "-warn", "0.001", "-failpercent", "2"]),
    ("rgb", ["-fail", "0.001", "-allowfailures", "1", "-hardfail", "0.01"]),
    ("rgb", ["-fail", "0.001", "-failpercent", "5", "-hardfail", "0.04"]),
    ("relative", ["-fail", "0", "-failrelative", "0.1", "-warn", "0", "-warnrelative", "0.01",
                  "-failpercent", "1"]),
    ("rgba", ["-fail", "0.1", "-failpercent", "3", "-warn", "0.004", "-warnpercent", "1"]),
    ("hdr", ["-fail", "0.004", "-warn", "0.0001", "-failpercent", "10"]),
    ("png", ["-fail", "0.003", "-warn", "0.001"]),
    ("png", ["-fail", "0.005", "-warn", "0.001", "-failpercent", "5", "-warnpercent", "10"]),
]


def _thresholds_from(args):
    kw = {}
    for flag, value in zip(args[::2], args[1::2]):
        kw[flag.lstrip("-")] = int(value) if flag == "-allowfailures" else float(value)
    return Thresholds(**kw)


@pytest.mark.skipif(IDIFF is None, reason="OpenImageIO's idiff is not installed "
                                          "(pip install openimageio): nothing to check against")
@pytest.mark.parametrize("case, args", IDIFF_CASES)
def test17_numbers_and_verdict_agree_with_idiff(tmp_path, case, args):
    a, b = _craft(tmp_path, case)
    ref = _idiff([*args, str(a), str(b)])
    c = compare(a, b, thresholds=_thresholds_from(args), perceptual=False)
    assert c.mean_error == pytest.approx(ref["mean"], rel=1e-5)
    assert c.rms_error == pytest.approx(ref["rms"], rel=1e-5)
    assert c.psnr == pytest.approx(ref["psnr"], rel=1e-5)
    assert c.max_error == pytest.approx(ref["max"], rel=1e-5)
    assert (c.max_pixel + (c.max_channel,)) == ref["at"]
    assert (c.warn_count, c.fail_count) == (ref["nwarn"], ref["nfail"])
    assert {"pass": 0, "warn": 1, "fail": 2}[c.status] == ref["code"]


@pytest.mark.skipif(IDIFF is None, reason="OpenImageIO's idiff is not installed "
                                          "(pip install openimageio)")
def test18_where_idiff_cannot_warn_a_warning_is_a_warning(tmp_path):
    """Differences over -warn but under -fail: idiff 3.2.2 passes (exit 0) because no failure
    exceeded -allowfailures; here the verdict is warn, the counts the same."""
    a, b = _craft(tmp_path, "rgb")
    args = ["-fail", "0.1", "-warn", "0.001"]
    ref = _idiff([*args, str(a), str(b)])
    c = compare(a, b, thresholds=_thresholds_from(args), perceptual=False)
    assert c.status == "warn" and ref["code"] in (0, 1)
    assert (c.warn_count, c.fail_count) == (ref["nwarn"], ref["nfail"]) == (2, 0)


# -- statistical tests ------------------------------------------------------------------------------


def _noisy(rng, mu, sigma, spp):
    """The mean of spp samples per pixel and their per-sample variance (E[x^2] - E[x]^2)."""
    s = mu[..., None] + rng.normal(0, 1, mu.shape + (spp,)) * sigma[..., None]
    mean = s.mean(-1)
    return mean, (s**2).mean(-1) - mean**2


def _scene(shape=(16, 16, 3)):
    h, w, c = shape
    mu = np.linspace(0.1, 0.9, h * w * c).reshape(shape)
    sigma = 0.2 + 0.3 * mu
    return mu, sigma


def test19_z_test_is_mitsubas_and_catches_a_bias():
    rng = np.random.default_rng(30)
    mu, sigma = _scene()
    spp = 16
    test = mu + rng.normal(0, 1, mu.shape) * sigma / math.sqrt(spp)
    r = z_test(test, mu, sigma**2, spp)
    assert r.status == "pass" and r.method == "z-test" and r.tests == 16 * 16 * 3
    assert r.alpha == pytest.approx(1 - 0.99 ** (1 / 256))  # Sidak over pixels, as Mitsuba
    z = np.abs(test - mu) * np.sqrt(spp / np.maximum(sigma**2, 1e-4))
    from scipy.stats import norm

    assert np.allclose(r.p_values, 2 * (1 - norm.cdf(z)))
    biased = test + 6 * sigma / math.sqrt(spp)
    r = z_test(biased, mu, sigma**2, spp)
    assert r.status == "fail" and r.failed_fraction > 0.5
    local = test.copy()
    local[4:8, 10:14] += 8 * sigma[4:8, 10:14] / math.sqrt(spp)  # 16 of 256 pixels
    r = z_test(local, mu, sigma**2, spp, worst=5)
    assert r.status == "fail" and r.bbox == (10, 4, 13, 7)
    assert r.failing[4:8, 10:14].all() and r.failing.sum() == 16 and len(r.worst) == 5
    assert all(10 <= w.x <= 13 and 4 <= w.y <= 7 for w in r.worst)
    json.dumps(r.to_dict(), allow_nan=False)


@pytest.mark.parametrize("method", ["z", "welch"])
def test20_false_positive_rate_under_the_null_is_alpha_after_correction(method):
    """Same-mean images: each test rejects at the corrected alpha, and the chance that any of
    an image's tests rejects (the family-wise rate, correcting over every test) is the level
    asked for. A level of 0.2 makes the rates measurable in a few hundred images."""
    rng = np.random.default_rng(31 if method == "z" else 32)
    mu, sigma = _scene((8, 8, 3))
    trials, level, spp = 400, 0.2, 6
    any_failed, rejected, alpha = 0, 0, None
    for _ in range(trials):
        if method == "z":
            test = mu + rng.normal(0, 1, mu.shape) * sigma / math.sqrt(spp)
            r = z_test(test, mu, sigma**2, spp, significance=level, correct_over=mu.size)
        else:
            ma, va = _noisy(rng, mu, sigma, spp)
            mb, vb = _noisy(rng, mu, sigma, spp)
            r = welch_test(ma, va, spp, mb, vb, spp, significance=level, min_variance=0.0)
        any_failed += r.failed > 0
        rejected += r.failed
        alpha = r.alpha
        assert (r.status == "pass") == (r.failed <= 0.0025 * 192)  # 99.75 % must pass
    assert alpha == pytest.approx(1 - (1 - level) ** (1 / 192))
    assert 0.13 < any_failed / trials < 0.27  # 0.2 +- 3.5 sd
    expected = alpha * trials * 192
    assert abs(rejected - expected) < 4 * math.sqrt(expected)


def test21_welch_finds_a_bias_between_two_noisy_renders_blocks_find_smaller_ones():
    rng = np.random.default_rng(33)
    mu, sigma = _scene((16, 16, 3))
    spp = 8
    ma, va = _noisy(rng, mu, sigma, spp)
    mb, vb = _noisy(rng, mu, sigma, spp)
    assert welch_test(ma, va, spp, mb, vb, spp).status == "pass"
    mc, vc = _noisy(rng, mu + 5 * sigma / math.sqrt(spp), sigma, spp)
    assert welch_test(ma, va, spp, mc, vc, spp).status == "fail"
    # A bias of one pixel-sigma: invisible to single pixels, plain in 4x4 blocks.
    md, vd = _noisy(rng, mu + 1.0 * sigma / math.sqrt(spp), sigma, spp)
    per_pixel = welch_test(ma, va, spp, md, vd, spp)
    blocks = welch_test(ma, va, spp, md, vd, spp, block=4)
    assert per_pixel.status == "pass" and blocks.status == "fail" and blocks.tests == 16 * 3
    assert blocks.p_values.shape == (4, 4, 3) and blocks.failing.shape == (16, 16)
    half = welch_test(ma, va, spp, md, vd, spp, block=4, mask=np.arange(16)[None, :] < 8
                      * np.ones((16, 1), bool))
    assert half.tests == 8 * 3 and not half.failing[:, 8:].any()
    bad = md.copy()
    bad[0, 0, 0] = np.nan
    r = welch_test(ma, va, spp, bad, vd, spp, block=4)
    assert r.nonfinite == 1 and r.p_values[0, 0, 0] == 0.0
    with pytest.raises(InputError, match="n_a 1"):
        welch_test(ma, va, 1, md, vd, spp)
    with pytest.raises(ImageMismatch, match="var_b"):
        welch_test(ma, va, spp, md, vd[:8], spp)


def test22_variance_files_and_spp_from_headers(tmp_path):
    rng = np.random.default_rng(34)
    mu, sigma = _scene((12, 12, 3))
    ref_spp, test_spp = 1024, 16
    ref = mu + rng.normal(0, 1, mu.shape) * sigma / math.sqrt(ref_spp)
    ma, va = _noisy(rng, mu, sigma, test_spp)
    _exr(tmp_path / "ref.exr", ref, header={"spp": str(ref_spp)})
    _exr(tmp_path / "ref.variance.exr", sigma**2, header={"spp": str(ref_spp)})
    _exr(tmp_path / "test.exr", ma, header={"spp": str(test_spp)})
    _exr(tmp_path / "test.variance.exr", va, header={"spp": str(test_spp)})
    assert cmp.variance_path(tmp_path / "ref.exr") == tmp_path / "ref.variance.exr"
    var, n = cmp.read_variance(tmp_path / "ref.exr")
    assert n == ref_spp and np.allclose(var, (sigma**2).astype(np.float32))
    assert cmp.read_variance(tmp_path / "ref.exr", spp=64)[1] == 64  # explicit wins
    z = cmp.stat_compare(tmp_path / "ref.exr", tmp_path / "test.exr", method="z")
    assert z.status == "pass" and z.method == "z-test"
    direct = z_test(ma.astype(np.float32), ref.astype(np.float32),
                    (sigma**2).astype(np.float32), test_spp)
    assert np.allclose(z.p_values, direct.p_values)
    w = cmp.stat_compare(tmp_path / "ref.exr", tmp_path / "test.exr", method="welch")
    assert w.status == "pass" and w.method == "welch"
    _exr(tmp_path / "biased.exr", ma + 6 * sigma / math.sqrt(test_spp),
         header={"spp": str(test_spp)})
    assert cmp.stat_compare(tmp_path / "ref.exr", tmp_path / "biased.exr").status == "fail"
    with pytest.raises(ImageFileError, match=r"biased\.variance\.exr: no such file"):
        cmp.stat_compare(tmp_path / "ref.exr", tmp_path / "biased.exr", method="welch")
    _exr(tmp_path / "nospp.exr", ma)
    with pytest.raises(InputError, match="no 'spp' header"):
        cmp.stat_compare(tmp_path / "ref.exr", tmp_path / "nospp.exr")
    assert cmp.stat_compare(tmp_path / "ref.exr", tmp_path / "nospp.exr", spp=16).status == "pass"
