"""A study's clips: a clip level's frames as two videos, the with-tear and the without-tear one
(``clips/`` of a study folder).

A clip (``{ clip = [start, end], fps }`` among ``[factors] times``,
:class:`fxgen.spec.study.Clip`) is rendered as images like any other time: every frame's
with-tear and without-tear image is in ``stimuli/``, in the manifest and in ``pairs.csv``.
Here each of the two frame sequences becomes::

    clips/<label>_<clip id>.webm        VP9 in WebM, lossless RGB (VP9 profile 1, ``gbrp``): the
                                        frames to the bit; what the experiment pages play
                                        (open-source Chromium and Firefox have no H.264)
    clips/<label>_<clip id>.mp4         H.264 in MP4, yuv420p, CRF 6, faststart: plays
                                        everywhere (PsychoPy's movie component, Safari,
                                        QuickTime, slides), not lossless
    clips/<label>_<clip id>/frame_NNNN.png  the frames the videos encode (8-bit sRGB)

Both videos are encoded with FFmpeg's bit-exact flags, so the same frames give the same bytes
with the same FFmpeg build (imageio-ffmpeg's). The frames are made from the images' EXRs at
one display exposure for the whole clip: the settings' own, or with ``[matching]`` the one
chosen for the clip's first without-tear frame, so a clip does not flicker where the
expression changes the face's luminance; both videos of a pair share it. A clip's id is a hash
of its frames' image ids, its frame rate, that exposure and :data:`ENCODING`, so the
without-tear video that several stimuli share (a still face's) is made once, and a video whose
file is in place with its recorded checksum is not encoded again.

The WebM holds the frames exactly (headless Chromium draws them to a canvas bit for bit), so
its two videos are identical outside the tear wherever the frames are. The MP4 is lossy (its
4:2:0 chroma keeps one colour per 2 x 2 pixels, and lossless H.264 needs a profile few
players have): its compression spreads a pair's difference past the tear's difference mask.
Each clip pair's row records, per format, the largest difference of the two decoded videos
outside the union of its frames' difference masks (``webm_max_abs_diff_outside_diff_mask``,
0; ``mp4_max_abs_diff_outside_diff_mask``, 8-bit codes), so a user can judge it; for exact
pixels in PsychoPy, point the Movie component at ``webm_file`` instead (its FFmpeg-based
backends play VP9).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from fxgen.fileio import atomic_path, file_sha256
from fxgen.spec.stimulus import slug
from fxgen.spec.study import Clip, StudyStimulus, clip_pair_id, clip_video_id
from outputs import images as image_files

__all__ = ["CLIPS_DIR", "ENCODING", "make_clips"]

#: The folder of the videos, inside a study folder.
CLIPS_DIR = "clips"
#: How the videos are encoded (part of each clip's id: change it when the settings change).
ENCODING = "webm-vp9-lossless-gbrp+mp4-h264-crf6-yuv420p-bitexact-v1"
_WEBM = ["-lossless", "1", "-deadline", "good", "-cpu-used", "4", "-row-mt", "1",
         "-fflags", "+bitexact", "-flags:v", "+bitexact"]
_MP4 = ["-crf", "6", "-preset", "medium", "-movflags", "+faststart", "-fflags", "+bitexact",
        "-flags:v", "+bitexact"]


def _writer(path: Path, fps: float, codec: str, pixelformat: str, params: list[str]):
    import imageio.v2 as iio2

    return iio2.get_writer(str(path), format="FFMPEG", fps=fps, codec=codec, quality=None,
                           macro_block_size=2, pixelformat=pixelformat, output_params=params,
                           ffmpeg_log_level="error")


def _label(item: StudyStimulus, clip: Clip, with_tear: bool, rows: list[dict]) -> str:
    """A readable file-name stem: face, expressions, tears (with the tear), the ``[[vary]]``
    factors that reach the video, the clip's name, with or without."""
    first = rows[0]
    exprs = [r.get("expressions") or "neutral" for r in rows]
    moving = [e for e in dict.fromkeys(exprs) if e != "neutral"]
    parts = [str(first.get("face_label", "")), "+".join(moving) or "neutral"]
    if with_tear:
        parts.append(str(first.get("tears", "")))
    levels = item.levels
    names = list(levels.get("factors", {}))
    if with_tear:
        names += list(levels.get("tear_factors", {}))
    parts += [f"{n}-{first[n]}" for n in names if first.get(n) not in (None, "")]
    parts += [clip.name, "with" if with_tear else "without"]
    return "_".join(slug(p, 60) for p in parts if p)


def _frames(stimuli_dir: Path, rows: list[dict], background, exposure_ev: float):
    """The display frames (8-bit sRGB) of the frames' EXRs at one exposure."""
    for r in rows:
        chans, _ = image_files.read_exr(stimuli_dir / r["exr"])
        rgba = np.stack([chans[c] for c in "RGBA"], axis=-1)
        yield image_files.display_codes(np.nan_to_num(rgba, nan=0.0, posinf=0.0, neginf=0.0),
                                        background=background, exposure_ev=exposure_ev, bits=8)


def _encode(folder: Path, stem: str, frames, fps: float) -> None:
    """Write ``<stem>.webm``, ``<stem>.mp4`` and ``<stem>/frame_NNNN.png`` in ``folder``, each
    whole or not at all."""
    frame_dir = folder / stem
    tmp_dir = folder / f".{stem}.frames"
    shutil.rmtree(tmp_dir, ignore_errors=True)
    tmp_dir.mkdir(parents=True)
    try:
        with atomic_path(folder / f"{stem}.webm") as webm, atomic_path(folder / f"{stem}.mp4") as mp4:
            writers = [_writer(webm, fps, "libvpx-vp9", "gbrp", _WEBM),
                       _writer(mp4, fps, "libx264", "yuv420p", _MP4)]
            try:
                for k, codes in enumerate(frames):
                    image_files.write_encoded_png(tmp_dir / f"frame_{k:04d}.png", codes)
                    for w in writers:
                        w.append_data(np.ascontiguousarray(codes))
            finally:
                for w in writers:
                    w.close()
        shutil.rmtree(frame_dir, ignore_errors=True)
        tmp_dir.replace(frame_dir)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


def _ffmpeg_frames(path: Path):
    import imageio.v2 as iio2

    reader = iio2.get_reader(str(path), format="FFMPEG")
    try:
        yield from reader
    finally:
        reader.close()


def _diff_masks(stimuli_dir: Path, rows: list[dict]) -> np.ndarray:
    """The union of the with-tear frames' difference masks (where the pair's frames differ)."""
    union = None
    for r in rows:
        chans, _ = image_files.read_exr(stimuli_dir / r["exr"])
        mask = chans.get("diff_mask")
        if mask is None:
            continue
        union = mask > 0 if union is None else union | (mask > 0)
    return union


def _record(folder: Path, stem: str) -> dict:
    return {"webm": f"{stem}.webm", "mp4": f"{stem}.mp4", "frames_dir": stem,
            "webm_sha256": file_sha256(folder / f"{stem}.webm"),
            "mp4_sha256": file_sha256(folder / f"{stem}.mp4")}


def _in_place(folder: Path, known: dict | None, n_frames: int) -> bool:
    """Whether an earlier run's video files are there as it recorded them."""
    if not known:
        return False
    for kind in ("webm", "mp4"):
        path = folder / known[kind]
        if not path.is_file() or file_sha256(path) != known[f"{kind}_sha256"]:
            return False
    frame_dir = folder / known["frames_dir"]
    return frame_dir.is_dir() and len(list(frame_dir.glob("frame_*.png"))) == n_frames


def make_clips(study_folder, stimuli: list[StudyStimulus], images: dict[str, dict],
               pairs: list[dict], *, record=None) -> tuple[list[dict], list[dict]]:
    """Every clip of the study's (rendered) ``stimuli`` as two videos in ``<study_folder>/clips``
    (the layout in the module's docstring): (clip rows, clip pair rows) for the manifest, each
    video once.

    ``images``: the manifest's image rows by id (their files in ``stimuli/``); ``pairs``: its
    pair rows (each frame's pair among them). ``record`` (a JSON file, the study folder's
    ``.fxgen/clips.json``) keeps each video's files and checksums, so a video in place is not
    encoded again; files of ``clips/`` no clip of this run names are removed.
    """
    folder = Path(study_folder) / CLIPS_DIR
    stimuli_dir = Path(study_folder) / "stimuli"
    try:
        known = json.loads(Path(record).read_text()) if record is not None else {}
    except (OSError, ValueError):
        known = {}
    pair_by_id = {p["pair_id"]: p for p in pairs}
    decoded: dict[str, np.ndarray] = {}  # video file -> its frames (a shared video decoded once)
    clips: dict[str, dict] = {}
    clip_pairs: list[dict] = []
    for item in stimuli:
        stim = item.stimulus
        s = stim.settings
        for clip in item.clips:
            frames = item.clip_frames(clip)
            if not all(w in images and wo in images for _, w, wo in frames):
                continue  # a failed stimulus: no clip
            without_rows = [images[wo] for _, _, wo in frames]
            with_rows = [images[w] for _, w, _ in frames]
            ev = without_rows[0].get("exposure_ev")
            ev = s.exposure_ev if ev in (None, "") else float(ev)
            ids = {}
            for with_tear, rows in ((True, with_rows), (False, without_rows)):
                clip_id = clip_video_id([r["image_id"] for r in rows], clip.fps, ev, ENCODING)
                ids[with_tear] = clip_id
                if clip_id in clips:
                    continue
                stem = f"{_label(item, clip, with_tear, rows)}_{clip_id}"
                previous = known.get(clip_id)
                if previous is not None and previous.get("frames_dir") != stem:
                    previous = None
                if not _in_place(folder, previous, len(rows)):
                    folder.mkdir(parents=True, exist_ok=True)
                    _encode(folder, stem, _frames(stimuli_dir, rows, s.background, ev), clip.fps)
                    previous = _record(folder, stem)
                first = rows[0]
                row = {"clip_id": clip_id, "clip": clip.name, "tear": "with" if with_tear else
                       "without", "label": stem, **previous,
                       "start_s": float(clip.clip[0]), "end_s": float(clip.frame_times[-1]),
                       "fps": float(clip.fps), "frames": len(rows),
                       "duration_s": round(clip.duration_s, 6),
                       "resolution": first.get("resolution"), "exposure_ev": round(ev, 4),
                       "face": first.get("face"), "face_label": first.get("face_label"),
                       "expressions": "+".join(e for e in dict.fromkeys(
                           r.get("expressions") or "neutral" for r in rows)
                           if e != "neutral") or "neutral",
                       "tears": first.get("tears", "") if with_tear else ""}
                for name in (*item.levels.get("factors", {}),
                             *(item.levels.get("tear_factors", {}) if with_tear else ())):
                    row[name] = first.get(name)
                row["frame_images"] = "+".join(r["image_id"] for r in rows)
                clips[clip_id] = row
            frame_pairs = [pair_by_id.get(stim.pair_id(t)) for t, _, _ in frames]
            frame_pairs = [p for p in frame_pairs if p is not None]
            w, wo = clips[ids[True]], clips[ids[False]]
            clip_pairs.append({
                "clip_pair_id": clip_pair_id(ids[True], ids[False]), "stimulus_id": stim.id,
                "clip": clip.name, "start_s": w["start_s"], "end_s": w["end_s"],
                "fps": w["fps"], "frames": w["frames"], "with_clip": ids[True],
                "without_clip": ids[False],
                "face_label": w["face_label"], "expressions": w["expressions"],
                "tears": w["tears"],
                "tear_pixels_max": max((float(p["tear_pixels"]) for p in frame_pairs),
                                       default=0.0),
                "frames_with_tear_seen": sum(float(p["tear_pixels"]) > 0 for p in frame_pairs),
                "max_abs_diff_outside_diff_mask": max(
                    (float(p.get("max_abs_diff_outside_diff_mask", 0.0)) for p in frame_pairs),
                    default=0.0),
                **_video_leaks(folder, w, wo, _diff_masks(stimuli_dir, with_rows), decoded),
                "frame_pairs": "+".join(p["pair_id"] for p in frame_pairs)})
    keep = set()
    for row in clips.values():
        keep.update((row["webm"], row["mp4"], row["frames_dir"]))
    if folder.is_dir():
        for path in folder.iterdir():
            if path.name not in keep:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        if not any(folder.iterdir()):
            folder.rmdir()
    if record is not None:
        Path(record).parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(Path(record)) as tmp:
            tmp.write_text(json.dumps({cid: {k: r[k] for k in ("webm", "mp4", "frames_dir",
                                                              "webm_sha256", "mp4_sha256")}
                                       for cid, r in clips.items()}, indent=1) + "\n")
    return list(clips.values()), clip_pairs


def _video_leaks(folder: Path, with_row: dict, without_row: dict, mask, decoded: dict) -> dict:
    """Per format, the largest difference (8-bit codes) between a clip pair's two decoded
    videos outside ``mask`` (the union of the with-tear frames' difference masks), as the
    clip pair row's ``<format>_max_abs_diff_outside_diff_mask``; ``decoded`` caches each video
    file's frames."""
    def frames(name: str) -> np.ndarray:
        if name not in decoded:
            decoded[name] = np.stack(list(_ffmpeg_frames(folder / name))).astype(np.int16)
        return decoded[name]

    out = {}
    for kind in ("webm", "mp4"):
        a, b = frames(with_row[kind]), frames(without_row[kind])
        n = min(len(a), len(b))
        diff = np.abs(a[:n] - b[:n]).max(axis=-1)
        if mask is not None and mask.shape == diff.shape[1:]:
            diff = diff[:, ~mask]
        out[f"{kind}_max_abs_diff_outside_diff_mask"] = int(diff.max()) if diff.size else 0
    return out
