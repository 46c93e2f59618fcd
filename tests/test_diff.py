"""``fxgen diff``: idiff's exit codes (1 really is the warning), text / JSON / CSV output, error
maps and the HTML report, and diffs of two stimulus sets paired by id from their manifests.

The stimulus folders here are written by fxgen's own writers (``outputs.results.write_image``,
``outputs.study.StudyFolder``) with the rows ``fxgen render`` and ``fxgen study`` put in their
manifests, so they have the real layout without a render.
"""

import csv
import json
import math
import shutil
import subprocess

import numpy as np
import pytest
from _programs import chromium

from cli.diff import COLUMNS, EPILOG
from cli.main import build_parser, main
from fxgen import __version__
from outputs.images import read_png, write_encoded_png, write_exr
from outputs.results import image_stem, write_image, write_json
from outputs.study import StudyFolder

SETTINGS = {"exposure_ev": 0.0, "background": [0.18, 0.18, 0.18], "png_bits": 8}


def _rgba(seed, shape=(12, 16)):
    rng = np.random.default_rng(seed)
    rgba = np.ones(shape + (4,), np.float32)
    rgba[..., :3] = rng.random(shape + (3,)).astype(np.float32) * 0.8
    return rgba


def _exr(path, rgb, header=None):
    write_exr(path, {n: np.asarray(rgb, np.float32)[..., i] for i, n in enumerate("RGB")}, header)
    return str(path)


def _write(folder, label, image_id, rgba, *, tear="with", tear_mask=None):
    """One image as fxgen writes it: EXR (RGBA, extra channels, header) + PNG, and its row."""
    channels = {"depth.Z": np.ones(rgba.shape[:2], np.float32)}
    if tear_mask is not None:
        channels["tear_mask"] = tear_mask
    header = {"fxgen_spec": json.dumps({"render": SETTINGS}), "spp": "4", "image_id": image_id,
              "tear": tear}
    w = write_image(folder, image_stem(label, image_id), rgba, channels=channels, header=header,
                    exposure_ev=0.0, background=(0.18, 0.18, 0.18), bits=8)
    return {"image_id": image_id, "label": label, "tear": tear, "time": 0.5, "png": w.png,
            "exr": w.exr, "png_sha256": w.png_sha256, "exr_sha256": w.exr_sha256, "spp": 4,
            "seed": 0, "resolution": f"{rgba.shape[1]}x{rgba.shape[0]}", "integrator": "tearpath",
            "variant": "scalar_rgb", "render_seconds": 0.1, "mean_luminance": 0.3,
            "nonfinite_pixels": 0}


def _render_folder(folder, images, name="drip", stimulus_id="c0ffee0000000001"):
    """An ``fxgen render --pair`` output folder: images and ``<name>_<stimulus id>.json``."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = [_write(folder, label, image_id, rgba) for label, image_id, rgba in images]
    write_json(folder / f"{name}_{stimulus_id}.json", {
        "stimulus_id": stimulus_id, "name": name, "source": "x.toml", "variant": "scalar_rgb",
        "spec": {}, "images": rows, "pairs": []})
    return folder


def _study_folder(folder, images, study="tiny"):
    """A study folder written by StudyFolder: stimuli/, manifest.json with every image once."""
    sf = StudyFolder(folder, study)
    sf.claim()
    rows = [_write(sf.stimuli, label, image_id, rgba) for label, image_id, rgba in images]
    for r in rows:
        r.update(face="seed 3", face_label="seed3", expressions="sad", tears="drip")
    sf.write_summary(description="", spec={}, images=rows, pairs=[], run={"variant": "scalar_rgb"})
    return folder


# -- the subcommand --------------------------------------------------------------------------------


def test01_diff_is_a_subcommand_with_help_version_and_exit_codes_in_the_epilog(capsys):
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert "diff" in sub.choices
    with pytest.raises(SystemExit) as done:
        main(["diff", "--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"fxgen {__version__}"
    with pytest.raises(SystemExit) as done:
        main(["diff", "--help"])
    out = capsys.readouterr().out
    assert done.value.code == 0 and "usage: fxgen diff" in out
    assert "exit codes (idiff's)" in out and "1 warning; 2 failure" in out
    assert "--failpercent" in out and "-failpercent" in out and "DIST_M,WIDTH_PX,WIDTH_M" in out
    assert "usage error exits 4" in EPILOG.replace("\n  ", " ")


@pytest.mark.parametrize("argv, match", [
    (["diff", "a.exr"], "required: TEST"),
    (["diff", "a.exr", "b.exr", "--bogus"], "unrecognized arguments: --bogus"),
    (["diff", "a.exr", "b.exr", "--fail", "x"], "--fail"),
    (["diff", "a.exr", "b.exr", "--failpercent", "120"], "percentage 0-100"),
    (["diff", "a.exr", "b.exr", "--viewing", "0.7,3840"], "DIST_M,WIDTH_PX,WIDTH_M"),
    (["diff", "a.exr", "b.exr", "--ppd", "60", "--viewing", "1,2,3"], "not allowed with"),
])
def test02_usage_errors_exit_4_not_2_which_is_idiffs_failure(argv, match, capsys):
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 4
    assert match in capsys.readouterr().err


# -- exit codes on two images ------------------------------------------------------------------------


def test03_exit_codes_pass_warn_fail_size_file(tmp_path, capsys):
    a = _rgba(1)[..., :3]
    b = a.copy()
    b[2, 3, 1] += 0.05
    ref, test = _exr(tmp_path / "a.exr", a), _exr(tmp_path / "b.exr", b)
    assert main(["diff", ref, ref]) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith("PASS") and "Mean error = 0" in out
    assert main(["diff", ref, test]) == 2
    out = capsys.readouterr().out
    assert "Max error  = 0.05 @ (3, 2, G)" in out and out.strip().endswith("FAILURE")
    assert "1 pixels (0.521%) over 1e-06 (fail)" in out and "FLIP (HDR, 67 ppd)" in out
    assert "SSIM = " in out and "CIEDE2000: mean" in out
    # Over --warn, under --fail: a warning, exit 1 (idiff 3.2.2 exits 0 here).
    assert main(["diff", ref, test, "--fail", "0.1", "--warn", "0.01"]) == 1
    assert capsys.readouterr().out.strip().endswith("WARNING")
    assert main(["diff", ref, test, "-fail", "0.01", "-failpercent", "1"]) == 1  # idiff spelling
    capsys.readouterr()
    assert main(["diff", ref, test, "--fail", "0.1", "--warn", "0.1"]) == 0
    capsys.readouterr()
    small = _exr(tmp_path / "small.exr", a[:6])
    assert main(["diff", ref, small]) == 3
    assert "the images differ in size" in capsys.readouterr().err
    assert main(["diff", ref, str(tmp_path / "none.exr")]) == 4
    assert "none.exr: no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    assert main(["diff", ref, str(junk)]) == 4
    assert "cannot be read as PNG" in capsys.readouterr().err
    png = tmp_path / "a.png"
    write_encoded_png(png, np.zeros((12, 16, 3), np.uint8))
    assert main(["diff", ref, str(png)]) == 4
    assert "--display" in capsys.readouterr().err
    assert main(["diff", ref, str(tmp_path)]) == 4
    assert "is a folder" in capsys.readouterr().err


def test04_flip_thresholds_and_viewing_condition(tmp_path, capsys):
    a = _rgba(2)[..., :3]
    b = a.copy()
    b[4:8, 4:8] = 1.0
    ref, test = _exr(tmp_path / "a.exr", a), _exr(tmp_path / "b.exr", b)
    loose = ["--fail", "inf", "--warn", "inf"]
    assert main(["diff", ref, test, *loose, "--flip-fail", "0.01", "--flip-stat", "max"]) == 2
    assert "FLIP max" in capsys.readouterr().out
    assert main(["diff", ref, test, *loose, "--flip-warn", "0.01", "--flip-fail", "0.99"]) == 1
    capsys.readouterr()
    assert main(["diff", ref, test, *loose, "--viewing", "0.7,3840,0.7", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["comparison"]["viewing"]["ppd"] == pytest.approx(0.7 * 3840 / 0.7 * math.pi / 180)
    assert main(["diff", ref, test, "--no-perceptual", "--flip-fail", "0.1"]) == 4
    assert "drop --no-perceptual" in capsys.readouterr().err


def test05_json_is_strict_and_csv_has_one_row(tmp_path, capsys):
    a = _rgba(3)[..., :3]
    b = a.copy()
    b[0, 0, 0] = np.inf
    ref, test = _exr(tmp_path / "a.exr", a), tmp_path / "b.exr"
    _write_raw_exr(test, b)
    table = tmp_path / "rows" / "diff.csv"
    assert main(["diff", ref, str(test), "--json", "--csv", str(table)]) == 2
    text = capsys.readouterr().out
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert doc["status"] == "fail" and doc["exit_code"] == 2
    assert doc["comparison"]["max_error"] == "Infinity" and doc["comparison"]["nonfinite"] == 1
    rows = list(csv.DictReader(table.open()))
    assert len(rows) == 1 and tuple(rows[0]) == COLUMNS
    assert rows[0]["max_error"] == "inf" and rows[0]["status"] == "fail"
    assert rows[0]["max_x"] == "0" and rows[0]["max_channel"] == "R"
    assert main(["diff", ref, str(tmp_path / "gone.exr"), "--json"]) == 4
    captured = capsys.readouterr()
    assert json.loads(captured.out)["exit_code"] == 4 and "gone.exr" in captured.err


def _write_raw_exr(path, rgb):
    """An EXR holding an infinity (fxgen's writer refuses them, as it should)."""
    import OpenEXR

    chans = {n: np.ascontiguousarray(rgb[..., i].astype(np.float32)) for i, n in enumerate("RGB")}
    OpenEXR.File({"type": OpenEXR.scanlineimage}, chans).write(str(path))


def test06_mask_channel_of_the_reference_restricts_the_comparison(tmp_path, capsys):
    rgba = _rgba(4)
    mask = np.zeros(rgba.shape[:2], np.float32)
    mask[2:5, 2:6] = 0.7  # the tear: 12 pixels
    test_rgba = rgba.copy()
    test_rgba[3, 3, 0] += 0.02   # inside the tear
    test_rgba[9, 12, 1] += 0.3   # outside
    r = _write(tmp_path, "ref", "a" * 16, rgba, tear_mask=mask)
    t = _write(tmp_path, "test", "b" * 16, test_rgba, tear_mask=mask)
    ref, test = str(tmp_path / r["exr"]), str(tmp_path / t["exr"])
    assert main(["diff", ref, test, "--mask-channel", "tear_mask", "--fail", "0.05",
                 "--warn", "0.01", "--json"]) == 1
    c = json.loads(capsys.readouterr().out)["comparison"]
    assert c["pixels"] == 12 and c["max_pixel"] == [3, 3] and c["warn_count"] == 1
    assert c["mask"].endswith("(tear_mask)") and c["mask_mode"] == "inside"
    assert main(["diff", ref, test, "--mask-channel", "tear_mask", "--mask-mode", "outside",
                 "--fail", "0.05", "--json"]) == 2
    c = json.loads(capsys.readouterr().out)["comparison"]
    assert c["pixels"] == 12 * 16 - 12 and c["max_pixel"] == [12, 9]
    empty = tmp_path / "empty.png"
    write_encoded_png(empty, np.zeros((12, 16, 3), np.uint8))
    assert main(["diff", ref, test, "--mask", str(empty)]) == 4
    assert "no pixels inside it" in capsys.readouterr().err


def test07_out_writes_maps_and_report_whole(tmp_path, capsys):
    a = _rgba(5)[..., :3]
    b = a.copy()
    b[5, 5] += 0.1
    ref, test = _exr(tmp_path / "a.exr", a), _exr(tmp_path / "b.exr", b)
    out = tmp_path / "diffs"
    assert main(["diff", ref, test, "--out", str(out), "-q"]) == 2
    assert capsys.readouterr().out.strip() == "FAILURE"
    names = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert names == ["diff.csv", "diff.json", "images/b.absdiff.png", "images/b.flip.png",
                     "images/b.ref.png", "images/b.test.png", "report.html"]
    absdiff = read_png(out / "images" / "b.absdiff.png")
    assert absdiff.shape == (12, 16, 3) and absdiff[5, 5].max() == 255  # the largest is white
    assert absdiff.sum() == absdiff[5, 5].sum()
    flip = read_png(out / "images" / "b.flip.png")
    assert flip[5, 5].astype(int).sum() > flip[0, 0].astype(int).sum()  # magma: brighter = worse
    html = (out / "report.html").read_text()
    assert "images/b.flip.png" in html and "FAIL" in html
    # A failure before anything is written leaves no folder behind.
    assert main(["diff", ref, str(tmp_path / "nope.exr"), "--out", str(tmp_path / "x")]) == 4
    assert not (tmp_path / "x").exists()
    capsys.readouterr()


def test08_statistical_test_with_variance_images(tmp_path, capsys):
    rng = np.random.default_rng(6)
    mu = np.linspace(0.1, 0.9, 16 * 16 * 3).reshape(16, 16, 3)
    sigma = 0.3 * np.ones_like(mu)
    spp = 16
    test = mu + rng.normal(0, 1, mu.shape) * sigma / math.sqrt(spp)
    ref = _exr(tmp_path / "ref.exr", mu, {"spp": "4096"})
    _exr(tmp_path / "ref.variance.exr", sigma**2, {"spp": "4096"})
    good = _exr(tmp_path / "good.exr", test, {"spp": str(spp)})
    bad = _exr(tmp_path / "bad.exr", test + 5 * sigma / math.sqrt(spp), {"spp": str(spp)})
    assert main(["diff", ref, good, "--stat", "z", "--block", "1"]) == 0  # --fail/--warn: inf
    out = capsys.readouterr().out
    assert "z-test:" in out and "alpha 3.93e-05 after Sidak over 256" in out
    assert main(["diff", ref, good, "--stat", "z"]) == 0
    assert "4x4-pixel blocks" in capsys.readouterr().out
    # a shift of the whole image by 1.5 standard errors: no single pixel shows it (Sidak's
    # threshold is ~4 standard errors), 4 x 4 blocks (the default) do (6 standard errors)
    shifted = _exr(tmp_path / "shifted.exr", mu + 1.5 * sigma / math.sqrt(spp), {"spp": str(spp)})
    assert main(["diff", ref, shifted, "--stat", "z", "--block", "1"]) == 0
    capsys.readouterr()
    assert main(["diff", ref, shifted, "--stat", "z"]) == 2
    capsys.readouterr()
    assert main(["diff", ref, bad, "--stat", "z", "--json"]) == 2
    s = json.loads(capsys.readouterr().out)["stat"]
    assert s["status"] == "fail" and s["failed_fraction"] > 0.5 and s["method"] == "z-test"
    assert main(["diff", ref, good, "--stat", "welch"]) == 4
    assert "good.variance.exr: no such file" in capsys.readouterr().err
    assert main(["diff", ref, good, "--block", "4"]) == 4
    assert "add --stat" in capsys.readouterr().err


# -- two stimulus sets ---------------------------------------------------------------------------------


def test09_set_diff_pairs_by_id_and_reports_missing_and_extra(tmp_path, capsys):
    same, warm, gone, new = (_rgba(s) for s in (7, 8, 9, 10))
    warmer = warm.copy()
    warmer[2:4, 2:4, 0] += 0.004
    ref = _study_folder(tmp_path / "run1", [("seed3_sad_drip_t0.5s_with", "1" * 16, same),
                                            ("seed3_sad_t0.5s_without", "2" * 16, warm),
                                            ("seed3_neutral_without", "3" * 16, gone)])
    test = _study_folder(tmp_path / "run2", [("seed3_sad_drip_t0.5s_with", "1" * 16, same),
                                             ("seed3_sad_t0.5s_without", "2" * 16, warmer),
                                             ("seed3_happy_without", "4" * 16, new)])
    table = tmp_path / "rows.csv"
    args = ["diff", str(ref), str(test), "--fail", "0.01", "--warn", "0.001", "--csv", str(table)]
    assert main(args) == 2  # a missing image is a failure
    out = capsys.readouterr().out
    assert "2 images compared: 1 pass, 1 warn, 0 fail" in out and "1 missing from TEST" in out
    rows = {r["image_id"]: r for r in csv.DictReader(table.open())}
    assert {k: r["status"] for k, r in rows.items()} == {
        "1" * 16: "pass", "2" * 16: "warn", "3" * 16: "missing", "4" * 16: "extra"}
    assert rows["2" * 16]["label"] == "seed3_sad_t0.5s_without"
    assert rows["2" * 16]["reference"].endswith(".exr") and "stimuli" in rows["2" * 16]["reference"]
    assert main(args + ["--missing", "warn"]) == 1
    capsys.readouterr()
    assert main(args + ["--missing", "ignore", "--extra", "ignore", "--json"]) == 1  # the warn row
    doc = json.loads(capsys.readouterr().out)
    assert doc["missing"] == ["3" * 16] and doc["extra"] == ["4" * 16]
    assert doc["summary"] == {"compared": 2, "pass": 1, "warn": 1, "fail": 0, "size": 0,
                              "error": 0, "missing": 1, "extra": 1}
    assert main(["diff", str(ref), str(ref), "--kind", "png"]) == 0
    capsys.readouterr()


def test10_render_folders_pair_by_id_or_label_and_rows_fail_alone(tmp_path, capsys):
    a, b = _rgba(11), _rgba(12)
    ref = _render_folder(tmp_path / "r1", [("drip_t0.1s_with", "a1" * 8, a),
                                           ("drip_without", "b2" * 8, b)])
    # A changed preset: new ids, same labels; one image of another size.
    test = _render_folder(tmp_path / "r2", [("drip_t0.1s_with", "c3" * 8, a),
                                            ("drip_without", "d4" * 8, b[:6])],
                          stimulus_id="c0ffee0000000002")
    assert main(["diff", str(ref), str(test)]) == 2
    assert "2 missing and extra images share labels" in capsys.readouterr().out
    assert main(["diff", str(ref), str(test), "--match", "label", "--json"]) == 3
    doc = json.loads(capsys.readouterr().out)
    status = {i["label"]: i["status"] for i in doc["images"]}
    assert status == {"drip_t0.1s_with": "pass", "drip_without": "size"}
    (test / f"drip_t0.1s_with_{'c3' * 8}.exr").unlink()
    assert main(["diff", str(ref), str(test), "--match", "label", "--json"]) == 4
    doc = json.loads(capsys.readouterr().out)
    assert {i["label"]: i["status"] for i in doc["images"]}["drip_t0.1s_with"] == "error"
    assert main(["diff", str(ref), str(tmp_path)]) == 4
    assert "no fxgen manifest" in capsys.readouterr().err
    assert main(["diff", str(ref), str(ref / f"drip_without_{'b2' * 8}.exr")]) == 4
    assert "give two images or two folders" in capsys.readouterr().err


def test11_html_report_renders_in_headless_chromium(tmp_path, capsys):
    """The set report in a real browser: it loads its images (relative paths) and shows each
    row's status badge in its colour."""
    browser = chromium()
    import imageio.v3 as iio

    ok, warm, hot = _rgba(13), _rgba(14), _rgba(15)
    warmer = warm.copy()
    warmer[3:6, 3:9, 0] += 0.004
    hotter = hot.copy()
    hotter[6:10, 8:14] = [1.0, 0.9, 0.2, 1.0]
    ref = _study_folder(tmp_path / "run1", [("a_with", "1" * 16, ok), ("b_with", "2" * 16, warm),
                                            ("c_with", "3" * 16, hot)])
    test = _study_folder(tmp_path / "run2", [("a_with", "1" * 16, ok), ("b_with", "2" * 16, warmer),
                                             ("c_with", "3" * 16, hotter)])
    out = tmp_path / "report"
    assert main(["diff", str(ref), str(test), "--fail", "0.01", "--warn", "0.001",
                 "--out", str(out)]) == 2
    capsys.readouterr()
    shot = tmp_path / "shot.png"
    done = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                           "--hide-scrollbars", f"--screenshot={shot}", "--window-size=1100,1400",
                           (out / "report.html").as_uri()],
                          capture_output=True, text=True, timeout=120, check=False)
    assert shot.is_file(), done.stderr[-2000:]
    img = iio.imread(shot)[..., :3].reshape(-1, 3)
    colours = {tuple(c) for c in np.unique(img, axis=0)}
    for name, rgb in (("pass", (0x2e, 0x7d, 0x32)), ("warn", (0xf9, 0xa8, 0x25)),
                      ("fail", (0xc6, 0x28, 0x28))):
        assert rgb in colours, f"no {name} badge in the screenshot"
    assert len(colours) > 200  # the pictures loaded: not just text and badges
    shutil.copy(shot, out / "screenshot.png")  # for a person to look at


def test12_a_truncated_exr_gives_valid_json_and_one_line_from_the_command(tmp_path):
    """OpenEXR's binding prints a warning on the process's stdout for a truncated file, and its
    C++ library lines on stderr: none of that reaches the user (a child process, so that file
    descriptors 1 and 2 are what is checked, not Python's streams)."""
    import sys

    a = _exr(tmp_path / "a.exr", np.random.default_rng(0).random((64, 64, 3)))
    data = (tmp_path / "a.exr").read_bytes()
    (tmp_path / "cut.exr").write_bytes(data[: len(data) * 2 // 3])
    done = subprocess.run([sys.executable, "-m", "cli", "diff", a, str(tmp_path / "cut.exr"),
                           "--json"], capture_output=True, text=True)
    assert done.returncode == 4
    doc = json.loads(done.stdout)
    assert doc["status"] == "error" and "cut.exr: cannot be read as OpenEXR" in doc["error"]
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("error: test ")
