"""Clip levels of a study: every frame an image of the study, each clip's pair two videos
(WebM, MP4) with their frames, made from those images, listed once, reused, exported as video
trials (PsychoPy movie conditions, jsPsych timelines) and counterbalanced with the stills."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from _stand_ins import CLOSE_CAMERA, two_drop_study

from cli.jobs import run_study
from fxgen.errors import InputError
from outputs import images as image_files
from outputs.clips import _ffmpeg_frames


def _clip_study(tmp_path, face, times="[0.5, { clip = [0.0, 0.3], fps = 10 }]", extra=""):
    return two_drop_study(tmp_path, face, name="clippy", times=times, extra=extra,
                          description="two drops on an egg, as stills and clips",
                          filename="clips.toml")


@pytest.fixture(scope="module")
def clip_run(face, tmp_path_factory, variant):
    tmp = tmp_path_factory.mktemp("clips")
    path = _clip_study(tmp, face)
    out = tmp / "out"
    info = run_study(path, out, face=face)
    return path, out, info


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test01_every_frame_is_a_pair_and_each_clip_is_two_videos_listed_once(clip_run):
    _, out, info = clip_run
    m = json.loads((out / "manifest.json").read_text())
    # 2 stimuli x (1 still + 4 frames) pairs; the still egg's without-tear image is shared by all
    assert info["pairs"] == 10 and len(m["pairs"]) == 10
    assert len(m["images"]) == 2 * 5 + 1
    frame_pairs = [p for p in m["pairs"] if p["clip"]]
    assert len(frame_pairs) == 8 and all(p["clip"] == "clip0-0.3s" for p in frame_pairs)
    assert sorted({p["time"] for p in frame_pairs}) == [0.0, 0.1, 0.2, 0.3]
    # 2 with-tear videos and 1 without (both stimuli's without-tear frames are the same images)
    clips = {c["clip_id"]: c for c in m["clips"]}
    assert len(clips) == 3 == info["clips"] and info["clip_pairs"] == 2
    assert sorted(c["tear"] for c in clips.values()) == ["with", "with", "without"]
    pairs = {p["pair_id"]: p for p in m["pairs"]}
    for cp in m["clip_pairs"]:
        w, wo = clips[cp["with_clip"]], clips[cp["without_clip"]]
        fps_ = cp["frame_pairs"].split("+")
        assert len(fps_) == cp["frames"] == 4 and w["fps"] == 10.0
        assert [pairs[p]["with_image"] for p in fps_] == w["frame_images"].split("+")
        assert [pairs[p]["without_image"] for p in fps_] == wo["frame_images"].split("+")
        assert cp["frames_with_tear_seen"] == 4 and cp["max_abs_diff_outside_diff_mask"] == 0
    assert [r["clip_id"] for r in _csv(out / "clips.csv")] == list(clips)
    assert len(_csv(out / "clip_pairs.csv")) == 2


def test02_the_videos_and_frames_are_the_frames_images(clip_run):
    """The frames folder holds the frames' PNGs to the bit (no [matching]: one exposure); the
    WebM decodes to them to the bit, the MP4 close (its 4:2:0 chroma and compression); both
    have as many frames as the clip, at its size."""
    _, out, _ = clip_run
    m = json.loads((out / "manifest.json").read_text())
    images = {r["image_id"]: r for r in m["images"]}
    for c in m["clips"]:
        frames = sorted((out / "clips" / c["frames_dir"]).glob("frame_*.png"))
        ids = c["frame_images"].split("+")
        assert len(frames) == len(ids) == c["frames"]
        for path, image_id in zip(frames, ids):
            ours = image_files.read_png(path)
            theirs = image_files.read_png(out / "stimuli" / images[image_id]["png"])
            assert np.array_equal(ours[..., :3], theirs[..., :3])
        stack = np.stack([image_files.read_png(p)[..., :3] for p in frames]).astype(int)
        webm = np.stack(list(_ffmpeg_frames(out / "clips" / c["webm"]))).astype(int)
        assert np.array_equal(webm, stack)  # lossless RGB
        mp4 = np.stack(list(_ffmpeg_frames(out / "clips" / c["mp4"]))).astype(int)
        assert mp4.shape == stack.shape and np.abs(mp4 - stack).mean() < 12
        assert c["webm_sha256"] and c["mp4_sha256"] and c["resolution"] == "32x32"


def test03_videos_differ_only_near_the_tear(clip_run):
    _, out, _ = clip_run
    for cp in json.loads((out / "manifest.json").read_text())["clip_pairs"]:
        assert cp["webm_max_abs_diff_outside_diff_mask"] == 0
        assert 0 <= cp["mp4_max_abs_diff_outside_diff_mask"] <= 64


def test04_exports_hold_video_trials_that_resolve_from_their_own_folder(clip_run):
    _, out, _ = clip_run
    exports = out / "exports"
    movies = _csv(exports / "psychopy_movies_all.csv")
    stills = _csv(exports / "psychopy_conditions_all.csv")
    assert len(movies) == 3 and {r["stimulus_kind"] for r in movies} == {"video"}
    assert len(stills) == 3 and {r["stimulus_kind"] for r in stills} == {"image"}
    for r in movies:  # a Movie component's path, from the conditions file's folder
        assert r["movie_file"].endswith(".mp4") and (exports / r["movie_file"]).is_file()
        assert r["clip"] == "clip0-0.3s" and r["clip_code"] == "1" and r["time_code"] == "0"
    for r in stills:
        assert r["clip"] == "n/a" and r["clip_code"] == "0" and (exports / r["image_file"]).is_file()
    timeline = json.loads((exports / "jspsych_timeline_all.json").read_text())
    videos = [v for v in timeline["timeline_variables"] if v["stimulus_kind"] == "video"]
    assert len(videos) == 3
    for v in videos:  # WebM first (browsers without H.264 play it), then the MP4
        assert [Path(s).suffix for s in v["stimulus"]] == [".webm", ".mp4"]
        assert all((exports / s).is_file() for s in v["stimulus"])
    assert sorted(timeline["videos"]) == sorted(s for v in videos for s in v["stimulus"])
    book = _csv(exports / "codebook.csv")
    assert {(r["factor"], r["code"], r["label"]) for r in book if r["factor"] == "clip"} == {
        ("clip", "0", "n/a"), ("clip", "1", "clip0-0.3s")}
    gallery = (out / "index.html").read_text()
    assert gallery.count("<video") == 4 and "2 clip pairs" in gallery


@pytest.mark.slow
def test05_latin_lists_never_show_a_stimulus_with_and_without_its_tear(tmp_path, face,
                                                                        variant):
    """Two views (a [[vary]] camera factor) x two drops: the drops of a view share its
    without-tear images, so each view is one group. In lists A and B each clip pair's two
    videos are in different lists, and every trial of a stimulus (still or clip) shows it with
    its tear in one list and without it in the other."""
    other = {**CLOSE_CAMERA, "origin": [20.0, 0.0, 400.0]}
    path = _clip_study(tmp_path, face, "[0.5, { clip = [0.0, 0.1], fps = 10 }]",
                       '[[vary]]\nname = "view"\nkey = "camera"\n'
                       f"levels = [{json.dumps(CLOSE_CAMERA)}, {json.dumps(other)}]\n"
                       'labels = ["front", "side"]\n'.replace('": ', '" = ').replace(
                           '{"', '{ "'))
    out = tmp_path / "out"
    run_study(path, out, face=face)
    m = json.loads((out / "manifest.json").read_text())
    assert len(m["clip_pairs"]) == 4
    stimulus_of = {p["pair_id"]: p["stimulus_id"] for p in m["pairs"]}
    stimulus_of.update((cp["clip_pair_id"], cp["stimulus_id"]) for cp in m["clip_pairs"])
    shown = {}
    for name in ("A", "B"):
        rows = (_csv(out / "exports" / f"psychopy_conditions_{name}.csv")
                + _csv(out / "exports" / f"psychopy_movies_{name}.csv"))
        assert sum(r["stimulus_kind"] == "video" for r in rows) == 4
        for r in rows:
            shown.setdefault((stimulus_of[r["pair_ids"]], name), set()).add(r["tear"])
    for stim in {p["stimulus_id"] for p in m["pairs"]}:
        a, b = shown[(stim, "A")], shown[(stim, "B")]
        assert len(a) == len(b) == 1 and a != b


def test06_a_rerun_reuses_the_videos_and_a_changed_file_is_made_again(clip_run, face):
    path, out, _ = clip_run
    m = json.loads((out / "manifest.json").read_text())
    c = m["clips"][0]
    webm = out / "clips" / c["webm"]
    stamp = {p: p.stat().st_mtime_ns for p in (out / "clips").glob("*.*")}
    again = run_study(path, out, face=face)
    assert again["rendered"] == 0 and again["clips"] == 3
    assert {p: p.stat().st_mtime_ns for p in (out / "clips").glob("*.*")} == stamp
    webm.write_bytes(b"broken")
    run_study(path, out, face=face)
    from fxgen.fileio import file_sha256

    assert file_sha256(webm) == c["webm_sha256"]  # encoded again, to the same bytes


@pytest.mark.parametrize("times, expected", [
    ("[{ clip = [0.5, 0.2] }]", r"factors.times.*end > start"),
    ("[{ clip = [0.0, 0.05], fps = 10 }]", r"factors.times.*1 frame.*at least 2"),
    ("[{ clip = [0.0, 100.0], fps = 60 }]", r"factors.times.*more than 600"),
    ("[{ clip = [0.0, 1.0] }, { clip = [0.0, 1.0], fps = 5 }]", r"two clips are named"),
    ("[{ clip = [0.0, 1.0], fps = 0 }]", r"factors.times.*fps"),
    ("[{ clip = [0.0, 1.0], speed = 2 }]", r"factors.times.*speed"),
])
def test07_bad_clips_name_the_file_and_key_and_write_nothing(tmp_path, face, times, expected):
    path = _clip_study(tmp_path, face, times)
    with pytest.raises(InputError, match=rf"clips.toml.*{expected}"):
        run_study(path, tmp_path / "out", face=face)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test08_a_clip_only_study_has_no_still_trials(tmp_path, face, variant):
    path = _clip_study(tmp_path, face, "[{ clip = [0.0, 0.1], fps = 10 }]",
                       '[design]\nlists = "all"\n')
    out = tmp_path / "out"
    info = run_study(path, out, face=face)
    assert info["pairs"] == 4 and info["clip_pairs"] == 2
    assert not (out / "exports" / "psychopy_conditions_all.csv").exists()
    assert len(_csv(out / "exports" / "psychopy_movies_all.csv")) == 3


@pytest.mark.slow
def test09_with_matching_a_clip_has_one_exposure_its_first_without_frames(tmp_path, face,
                                                                          variant):
    """[matching]: every frame of a clip is shown at the exposure matched on its first
    without-tear frame (no flicker), both videos of the pair alike; the frames are the EXRs
    at that exposure."""
    path = _clip_study(tmp_path, face, "[{ clip = [0.0, 0.1], fps = 10 }]",
                       '[design]\nlists = "all"\n[matching]\nface_luminance = 0.2\n')
    out = tmp_path / "out"
    run_study(path, out, face=face)
    m = json.loads((out / "manifest.json").read_text())
    images = {r["image_id"]: r for r in m["images"]}
    for c in m["clips"]:
        first = images[c["frame_images"].split("+")[0]]
        if c["tear"] == "without":
            assert c["exposure_ev"] == pytest.approx(first["exposure_ev"], abs=1e-4)
        frames = sorted((out / "clips" / c["frames_dir"]).glob("frame_*.png"))
        for png, image_id in zip(frames, c["frame_images"].split("+")):
            chans, _ = image_files.read_exr(out / "stimuli" / images[image_id]["exr"])
            rgba = np.stack([chans[k] for k in "RGBA"], axis=-1)
            shown = image_files.display_codes(rgba, background=(0.18, 0.18, 0.18),
                                              exposure_ev=c["exposure_ev"], bits=8)
            assert np.abs(image_files.read_png(png)[..., :3].astype(int) - shown).max() <= 1
    evs = {c["exposure_ev"] for c in m["clips"]}
    assert len(evs) == 1  # one exposure for the pair (the egg's frames are all alike)
