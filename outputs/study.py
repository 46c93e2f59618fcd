"""A study's folder: who owns it, what is finished, and the files an experiment reads.

Layout (``results/<study>/``)::

    stimuli/<label>_<image id>.exr, .png   every distinct image once
    stimuli/<label>_<image id>.variance.exr  its per-sample variance (``render.variance``)
    clips/<label>_<clip id>.webm, .mp4, /   a clip level's with-tear and without-tear videos and
                                           their frames (``outputs.clips``)
    manifest.json, manifest.csv            every image (once) and every pair (by its images' ids);
                                           with ``[viewing]``, each image's size in degrees
    pairs.csv                              per pair: how and where its two images differ (FLIP too)
    clips.csv, clip_pairs.csv              each clip's video once, each clip pair by reference
    exports/                               what experiment software reads, paths relative to
                                           each file: per list (all, A, B) a PsychoPy
                                           conditions file, a jsPsych timeline and a ready
                                           page; norming pages; a codebook; jsPsych itself
                                           (``outputs.exports``)
    index.html                             the set to look at: pairs side by side
    run.json                               versions, variant, machine, timings
    .fxgen/study.json                      which study owns the folder
    .fxgen/records/<stimulus id>.json      one per finished stimulus: its images and pairs

A stimulus's record is written as soon as its files are in place, so a run that is killed
loses only the stimulus it was rendering; the next run reuses every recorded stimulus whose
files still match their checksums.
"""

from __future__ import annotations

import html
import json
import os
import platform
import shutil

from fxgen.errors import InputError
from fxgen.fileio import file_sha256
from outputs.clips import CLIPS_DIR
from outputs.exports import (
    EXPORTS_DIR,
    image_size,
    study_trials,
    viewing_of,
    write_exports,
)
from outputs.results import check_output_folder, check_writable, csv_text, write_json, write_text

__all__ = ["StudyFolder"]

#: The folder fxgen keeps its own bookkeeping in, inside a study folder.
STATE_DIR = ".fxgen"


class StudyFolder:
    """The folder of one study: checked, claimed and written through this object.

    Parameters
    ----------
    path : path
        The folder (made if missing).
    study : str
        The study's name. A folder another study owns is refused (the message names both)
        unless ``replace``, which first removes the files that study wrote there.
    replace : bool
        Take over a folder another study owns.
    what : str
        How messages name the folder (the command line's ``--out``).
    """

    def __init__(self, path, study: str, *, replace: bool = False, what: str = "study folder"):
        self.path = check_output_folder(path, what=what)
        self.new = not self.path.exists()
        self.study = study
        self.what = what
        self.stimuli = self.path / "stimuli"
        self.state = self.path / STATE_DIR
        self.records = self.state / "records"
        owner = self.owner()
        if owner is not None and owner != study:
            if not replace:
                raise InputError(
                    f"{what} {self.path} holds study {owner!r}, not {study!r}: choose another "
                    f"folder, or pass --replace to remove {owner!r}'s files and render {study!r} "
                    "there")
        elif owner is None and self.path.is_dir() and any(self.path.iterdir()):
            raise InputError(
                f"{what} {self.path} is not empty and holds no fxgen study: choose an empty or "
                "new folder (fxgen will not mix a study with other files)")
        # A folder an earlier fxgen wrote (a manifest, no marker) holds images under names and
        # ids this one does not use: its files are replaced too.
        earlier = owner is not None and not (self.state / "study.json").is_file()
        self._replace = (replace and owner is not None and owner != study) or earlier
        # A resumed study writes into the folders it made before: each must be writable now,
        # or the run would render for nothing and fail at its first write.
        for sub in (self.stimuli, self.path / CLIPS_DIR, self.path / "exports", self.state,
                    self.records):
            if sub.is_dir():
                check_writable(sub, what=f"{what} {self.path}")

    def owner(self) -> str | None:
        """The name of the study that owns the folder (its marker, or the manifest an earlier
        fxgen wrote), or None."""
        for path in (self.state / "study.json", self.path / "manifest.json"):
            try:
                return str(json.loads(path.read_text())["study"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
        return None

    def claim(self) -> None:
        """Make the folder this study's (after removing another study's files with ``replace``)."""
        if self._replace:
            self._remove_owned()
        self.records.mkdir(parents=True, exist_ok=True)
        # a record's temporary file, left by a run killed while writing it (kill -9)
        for tmp in self.records.glob(".*.json"):
            tmp.unlink(missing_ok=True)
        write_json(self.state / "study.json", {"study": self.study})

    def abandon(self) -> None:
        """After a run that failed before finishing any stimulus: remove the folder again if
        this run made it (so a failed first run leaves nothing)."""
        if self.new and not self.completed():
            shutil.rmtree(self.path, ignore_errors=True)

    def _remove_owned(self) -> None:
        for name in ("manifest.json", "manifest.csv", "pairs.csv", "clips.csv",
                     "clip_pairs.csv", "index.html", "run.json"):
            (self.path / name).unlink(missing_ok=True)
        for sub in ("stimuli", CLIPS_DIR, "exports", STATE_DIR):
            shutil.rmtree(self.path / sub, ignore_errors=True)

    # -- finished stimuli --------------------------------------------------------------------

    def completed(self) -> dict[str, dict]:
        """Every recorded stimulus, by id (unreadable records are ignored)."""
        out = {}
        for path in sorted(self.records.glob("*.json")) if self.records.is_dir() else ():
            if path.name.startswith("."):  # a record being written (or left half-written)
                continue
            try:
                record = json.loads(path.read_text())
                out[record["stimulus_id"]] = record
            except (OSError, ValueError, KeyError, TypeError):
                continue
        return out

    def still_valid(self, record: dict) -> bool:
        """Whether every file of a record (each image's PNG and EXR, and its variance image
        where it has one) is there with the checksum it had."""
        for image in record.get("images", ()):
            for kind in ("png", "exr", "variance_exr"):
                if kind == "variance_exr" and not image.get(kind):
                    continue
                path = self.stimuli / image[kind]
                if not path.is_file() or file_sha256(path) != image[f"{kind}_sha256"]:
                    return False
        return bool(record.get("images"))

    def record(self, record: dict) -> None:
        """Note a stimulus as finished (its files must be in place already)."""
        write_json(self.records / f"{record['stimulus_id']}.json", record)

    # -- the files an experiment reads -------------------------------------------------------

    def write_summary(self, *, description: str, spec: dict, images: list[dict],
                      pairs: list[dict], run: dict, photographs=(), clips=(),
                      clip_pairs=()) -> None:
        """The manifests, the experiment files (:func:`outputs.exports.write_exports`: a
        conditions file, a timeline and a ready page per list of the ``spec``'s ``[design]``,
        norming pages, a codebook; ``photographs`` add the realism task), the gallery and
        ``run.json``.

        With the ``spec``'s ``viewing`` table (``[viewing]``), each image row gets its size in
        degrees of visual angle (``width_deg``, ``height_deg``, after its ``resolution``) and
        ``manifest.json`` the table; the experiment files get the sizes too. Without it (or
        with ``viewing`` None) nothing of that is written.

        ``clips`` and ``clip_pairs`` (:func:`outputs.clips.make_clips`, their videos in
        ``clips/`` already) go into ``manifest.json``, ``clips.csv`` and ``clip_pairs.csv``, the
        experiment files (a video trial per clip) and the gallery; the frames' pairs (those with
        a ``clip``) are in ``pairs.csv`` but are no trials."""
        viewing = viewing_of(spec.get("viewing"))
        if viewing is None:
            spec = {k: v for k, v in spec.items() if k != "viewing"}
            stated = {}
        else:
            images = [_with_size(im, viewing) for im in images]
            clips = [_with_size(c, viewing) for c in clips]
            stated = {"viewing": viewing.model_dump(mode="json", exclude_none=True)}
        clips, clip_pairs = list(clips), list(clip_pairs)
        videos = {"clips": clips, "clip_pairs": clip_pairs} if clips else {}
        write_json(self.path / "manifest.json", {
            "study": self.study, "description": description, **stated, "spec": spec,
            "images": images, "pairs": pairs, **videos})
        write_text(self.path / "manifest.csv", csv_text(images))
        write_text(self.path / "pairs.csv", csv_text(pairs))
        for name, rows in (("clips.csv", clips), ("clip_pairs.csv", clip_pairs)):
            if rows:
                write_text(self.path / name, csv_text(rows))
            else:
                (self.path / name).unlink(missing_ok=True)
        by_id = {im["image_id"]: im for im in images}
        # The study's [[vary]] factors are columns too; its [design] makes the lists.
        factors = [v["name"] for v in spec.get("vary", ()) if isinstance(v, dict) and "name" in v]
        trials = study_trials(images, pairs, stimuli=self.stimuli.name, factors=factors,
                              design=spec.get("design"), viewing=viewing, clips=clips,
                              clip_pairs=clip_pairs, clips_dir=CLIPS_DIR)
        exported = write_exports(self.path, trials, study=self.study, description=description,
                                 factors=(["clip"] if clips else []) + factors,
                                 photographs=photographs,
                                 record=self.state / "exports.json", viewing=viewing)
        pages = [f"{EXPORTS_DIR}/{name}" for name in exported if name.endswith(".html")]
        write_text(self.path / "index.html",
                   _gallery(self.study, description, [p for p in pairs if not p.get("clip")],
                            by_id, pages=pages, clips=clips, clip_pairs=clip_pairs))
        write_json(self.path / "run.json", {
            "study": self.study,
            "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                        "python": platform.python_version()},
            **run, "images": len(images), "pairs": len(pairs),
            **({"clips": len(clips), "clip_pairs": len(clip_pairs)} if clips else {})})


def _with_size(row: dict, viewing) -> dict:
    """A copy of a manifest image row with its size in degrees (``width_deg``, ``height_deg``)
    after its ``resolution`` (or last)."""
    size = image_size(row, viewing)
    deg = {k: size[k] for k in ("width_deg", "height_deg")}
    out = {}
    for key, value in row.items():
        if key not in deg:
            out[key] = value
        if key == "resolution":
            out.update(deg)
    out.update((k, v) for k, v in deg.items() if k not in out)
    return out


def _gallery(study: str, description: str, pairs: list[dict], by_id: dict, *,
             pages=(), clips=(), clip_pairs=()) -> str:
    """A self-contained HTML page: every pair side by side with its factors and differences
    (every clip pair as its two videos, playing in a loop), and links to the experiment
    ``pages`` (paths from the study folder)."""
    e = html.escape
    links = " · ".join(f"<a href='{e(p)}'>{e(p.rsplit('/', 1)[-1])}</a>" for p in pages)
    rows = []
    clip_by_id = {c["clip_id"]: c for c in clips}

    def video(c: dict, alt: str) -> str:
        return (f"<video autoplay loop muted playsinline title='{alt}'>"
                f"<source src='{CLIPS_DIR}/{e(c['webm'])}' type='video/webm'>"
                f"<source src='{CLIPS_DIR}/{e(c['mp4'])}' type='video/mp4'></video>")

    for cp in clip_pairs:
        w, wo = clip_by_id[cp["with_clip"]], clip_by_id[cp["without_clip"]]
        rows.append(
            "<figure>"
            f"<div class='pair'>{video(w, 'with tear')}{video(wo, 'without tear')}</div>"
            f"<figcaption><b>{e(str(cp['face_label']))}</b> · {e(str(cp['expressions']))} · "
            f"{e(str(cp['tears']))} · clip {e(cp['clip'])}: {cp['start_s']:g} to "
            f"{cp['end_s']:g} s, {cp['frames']} frames at {cp['fps']:g} fps<br>tear up to "
            f"{cp['tear_pixels_max']:.0f} px, seen in {cp['frames_with_tear_seen']} frames · "
            f"clip pair {e(cp['clip_pair_id'])}</figcaption></figure>")
    for p in pairs:
        with_png, without_png = by_id[p["with_image"]]["png"], by_id[p["without_image"]]["png"]
        rows.append(
            "<figure>"
            f"<div class='pair'><img src='stimuli/{e(with_png)}' alt='with tear' loading='lazy'>"
            f"<img src='stimuli/{e(without_png)}' alt='without tear' loading='lazy'></div>"
            f"<figcaption><b>{e(p['face_label'])}</b> · {e(p['expressions'])} · {e(p['tears'])} · "
            f"t = {p['time']:g} s<br>tear {p['tear_pixels']:.0f} px, differs on "
            f"{p['differing_pixels']} px · pair {e(p['pair_id'])}</figcaption></figure>")
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{e(study)}</title><style>"
        "body{font:14px system-ui,sans-serif;margin:1.5em;background:#222;color:#ddd}"
        "figure{display:inline-block;margin:0 1em 1.5em 0;vertical-align:top}"
        ".pair img,.pair video{width:256px;height:auto;margin-right:2px;image-rendering:auto}"
        "figcaption{max-width:520px}a{color:#9cf}</style></head><body>"
        f"<h1>{e(study)}</h1><p>{e(description)}</p>"
        f"<p>{len(pairs)} pairs" + (f" and {len(clip_pairs)} clip pairs" if clip_pairs else "")
        + "; in each, left: with the tear, right: without.</p>"
        + (f"<p>Run in a browser, from disk: {links}</p>" if links else "")
        + "".join(rows) + "</body></html>\n")
