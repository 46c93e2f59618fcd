"""The pages with clips (``outputs.exports._page`` with video rows): a trial may be a video, its
WebM (VP9) and MP4 (H.264) given as sources, checked by the page's own loader before the first
trial (jsPsych's preload reads videos with XMLHttpRequest, which a page opened from disk may
not) and shown by jsPsych's video plugins, run from disk in headless Chromium (``file://``).

The exports folder here is written by hand: a few flat-colour 24x24 PNGs, two 32x32 clips of
six frames (imageio's ffmpeg), the pages from ``_page`` and the vendored jsPsych beside them,
as ``write_exports`` lays them out.
"""

import html
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import outputs.exports as fx
from outputs.exports import COMMON_SETTINGS, JSPSYCH_DIR, jspsych_version
from outputs.results import write_image
from tests.test_exports import _page_info, _run_page, _shown

FACTORS = {"tear": ("with", "without"), "tear_code": (1, 0)}
CLIP_SIZE, CLIP_FRAMES, CLIP_FPS = 32, 6, 12


def _clip(path: Path, colour, codec: str) -> None:
    import imageio.v2 as iio

    extra = {"pixelformat": "yuv420p"} if codec == "libx264" else {}
    writer = iio.get_writer(path, format="FFMPEG", fps=CLIP_FPS, codec=codec,
                            macro_block_size=2, ffmpeg_log_level="error", **extra)
    for k in range(CLIP_FRAMES):  # one flat colour per frame, darker frame by frame
        frame = np.empty((CLIP_SIZE, CLIP_SIZE, 3), np.uint8)
        frame[...] = np.asarray(colour) * (1 - k / (2 * CLIP_FRAMES))
        writer.append_data(frame)
    writer.close()


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """``<study>/exports/`` with the keyboard and rating pages over 3 images and 2 clips;
    (the folder, the rows)."""
    pytest.importorskip("imageio_ffmpeg")
    study = tmp_path_factory.mktemp("video") / "tears"
    stimuli, clips, ex = study / "stimuli", study / "clips", study / "exports"
    for d in (stimuli, clips, ex):
        d.mkdir(parents=True)
    rows = []
    for k in range(3):
        rgba = np.ones((24, 24, 4), np.float32)
        rgba[..., :3] = np.random.default_rng(k).random(3) * 0.8
        w = write_image(stimuli, f"image{k}", rgba, channels={}, header={}, exposure_ev=0.0,
                        background=(0.18, 0.18, 0.18), bits=8)
        rows.append({"image_file": f"../stimuli/{Path(w.png).name}", "stimulus_kind": "image",
                     "image_id": f"image{k}", "tear": FACTORS["tear"][k % 2],
                     "tear_code": FACTORS["tear_code"][k % 2]})
    for k, colour in enumerate(((220, 40, 40), (40, 60, 220))):
        name = f"clip {k}"  # a space: the URLs are percent-encoded
        _clip(clips / f"{name}.webm", colour, "libvpx-vp9")
        _clip(clips / f"{name}.mp4", colour, "libx264")
        rows.append({"webm_file": f"../clips/{name}.webm", "movie_file": f"../clips/{name}.mp4",
                     "stimulus_kind": "video", "clip_id": f"clip{k}", "fps": CLIP_FPS,
                     "frames": CLIP_FRAMES, "duration_s": CLIP_FRAMES / CLIP_FPS,
                     "tear": FACTORS["tear"][k], "tear_code": FACTORS["tear_code"][k]})
    (ex / "experiment_all.html").write_text(fx._page(
        "tears", "clips and images", "experiment_all", "keyboard",
        [{**r, "list_name": "all"} for r in rows], list_name="all"))
    (ex / "norming_sadness.html").write_text(fx._page(
        "tears", "clips and images", "norming_sadness", "rating", rows))
    (ex / JSPSYCH_DIR).mkdir()
    for entry in fx._vendored().iterdir():
        if entry.is_file():
            (ex / JSPSYCH_DIR / entry.name).write_bytes(entry.read_bytes())
    return ex, rows


def _page_info_of(text):
    return json.loads(re.search(r"id='fxgen-page'>\n(.*?)\n</script>", text, re.DOTALL).group(1))


def _trials(rows):
    return [r for r in rows if r["phase"] == "trial"]


def _check_clip_trials(trials, rows):
    clips = {r["clip_id"]: r for r in rows if r["stimulus_kind"] == "video"}
    shown = [t for t in trials if t["stimulus_kind"] == "video"]
    assert sorted(t["clip_id"] for t in shown) == sorted(clips)
    for t in shown:  # shown with its frames, every column of its row in the data
        assert int(t["video_natural_width"]) == CLIP_SIZE
        assert int(t["video_natural_height"]) == CLIP_SIZE
        row = clips[t["clip_id"]]
        assert t["tear"] == row["tear"] and int(t["tear_code"]) == row["tear_code"]
        assert t["webm_file"] == row["webm_file"] and t["movie_file"] == row["movie_file"]
        assert int(t["fps"]) == CLIP_FPS and int(t["frames"]) == CLIP_FRAMES
        assert t["trial_type"].startswith("video-") and not t["image_natural_width"]
    for t in trials:
        if t["stimulus_kind"] == "image":
            assert int(t["image_natural_width"]) == 24 and t["trial_type"].startswith("image-")


def test01_the_page_lists_its_clips_and_loads_the_video_plugins(exports):
    ex, _ = exports
    page = ex / "experiment_all.html"
    info, text = _page_info(page), page.read_text()
    assert len(info["images"]) == 3 and len(info["videos"]) == 2
    for webm, mp4 in info["videos"]:  # WebM first (a browser without H.264 plays it)
        assert webm.endswith(".webm") and mp4.endswith(".mp4") and "%20" in webm
    kinds = [t["kind"] for t in info["trials"]]
    assert kinds == ["image"] * 3 + ["video"] * 2
    assert [t["stimulus"] for t in info["trials"] if t["kind"] == "video"] == info["videos"]
    local = re.findall(r"(?:src|href)='([^']+)'", text)
    assert len(local) == 8 and all((page.parent / s).is_file() for s in local)
    assert "plugin-video-button-response.js" in text
    assert "http://" not in text and "https://" not in text  # nothing from the network
    settings = json.loads(re.search(r"id='fxgen-settings'>\n(.*?)\n</script>", text,
                                    re.DOTALL).group(1))
    assert settings["video_height_px"] is None and "video_height_px" in COMMON_SETTINGS
    assert "video_height_px" in text.split("<!-- SETTINGS")[1].split("-->")[0]
    new = {"stimulus_kind", "webm_file", "movie_file", "clip_id", "fps", "frames",
           "duration_s", "video_natural_width", "video_natural_height"}
    assert new <= fx._COLUMNS
    record = json.loads((ex / JSPSYCH_DIR / "VERSIONS.json").read_text())
    assert record["packages"]["@jspsych/plugin-video-keyboard-response"]["version"] == "2.2.0"
    assert record["packages"]["@jspsych/plugin-video-button-response"]["version"] == "2.1.1"


def test02_an_image_only_page_loads_no_video_plugin():
    text = fx._page("tears", "images", "norming_sadness", "rating",
                    [{"image_file": "../stimuli/a.png", "image_id": "a"}])
    info = _page_info_of(text)
    assert info["videos"] == [] and info["trials"][0]["kind"] == "image"
    assert "plugin-video" not in text
    with pytest.raises(ValueError, match="webm_file and movie_file"):
        fx._page("tears", "", "p", "rating",
                 [{"stimulus_kind": "video", "webm_file": "a.webm"}])
    with pytest.raises(ValueError, match="stimulus_kind 'audio'"):
        fx._page("tears", "", "p", "rating",
                 [{"stimulus_kind": "audio", "image_file": "a.png"}])


def test03_keyboard_page_runs_every_image_and_clip_trial_from_disk(exports, tmp_path):
    ex, rows = exports
    title, data, _, dom = _run_page(ex / "experiment_all.html", tmp_path)
    assert title == "done 5 trials, 3 images loaded, 2 videos loaded, 0 failed, 0 blank", (
        title, _shown(dom))
    trials = _trials(data)
    assert len(trials) == 5 and all(t["judgement"] in ("sad", "not sad") for t in trials)
    assert all(t["list_name"] == "all" and t["jspsych_version"] == jspsych_version()
               for t in trials)
    _check_clip_trials(trials, rows)
    assert [r["phase"] for r in data][:3] == ["preload", "video_check", "instructions"]
    assert sum(r["phase"] == "fixation" for r in data) == 5


def test04_rating_page_rates_clips_1_to_7(exports, tmp_path):
    ex, rows = exports
    title, data, _, _ = _run_page(ex / "norming_sadness.html", tmp_path, "autorun=1&seed=3")
    assert title == "done 5 trials, 3 images loaded, 2 videos loaded, 0 failed, 0 blank"
    trials = _trials(data)
    assert all(1 <= int(t["sadness"]) <= 7 for t in trials)
    _check_clip_trials(trials, rows)


def test05_a_clip_without_its_files_stops_the_page_with_a_message_naming_them(exports,
                                                                               tmp_path):
    ex, rows = exports
    copy = tmp_path / "tears"
    shutil.copytree(ex.parent, copy)
    clip = next(r for r in rows if r["stimulus_kind"] == "video")
    for key in ("webm_file", "movie_file"):
        (copy / "exports" / clip[key]).unlink()
    title, data, _, dom = _run_page(copy / "exports" / "experiment_all.html", tmp_path)
    assert title == "failed: 1 of 2 videos could not be loaded"
    status = re.search(r'<div id="fxgen-status"[^>]*>(.*?)</div>', dom, re.DOTALL).group(1)
    named = html.unescape(status).replace("%20", " ")
    assert clip["webm_file"] in named and clip["movie_file"] in named and "cannot run" in status
    assert "hidden" not in re.search(r'<div id="fxgen-status"[^>]*>', dom).group(0)
    assert data is None and "saved as" not in _shown(dom)  # no trial ran, nothing saved
    assert "not every video could be loaded" in _shown(dom)


def test06_a_clip_missing_only_its_webm_plays_its_mp4_where_the_browser_can(exports, tmp_path):
    """The sources are the browser's to pick: without the WebM, a browser with H.264 (this
    Chromium, when it has it) plays the MP4; one without stops as above."""
    ex, rows = exports
    copy = tmp_path / "tears"
    shutil.copytree(ex.parent, copy)
    clip = next(r for r in rows if r["stimulus_kind"] == "video")
    (copy / "exports" / clip["webm_file"]).unlink()
    title, data, _, _ = _run_page(copy / "exports" / "experiment_all.html", tmp_path)
    if title.startswith("failed"):  # an open-source Chromium, without H.264
        assert title == "failed: 1 of 2 videos could not be loaded"
        return
    assert title == "done 5 trials, 3 images loaded, 2 videos loaded, 0 failed, 0 blank"
    _check_clip_trials(_trials(data), rows)
