"""Studies: a grid of factors expanded to stimuli, rendered as pairs into ``results/<study>/``.

A study spec (``scenes/studies/*.toml``) holds what every stimulus shares (``[base]``: camera,
lights, render, skin model, seed, any stimulus key) and the factors crossed to make the set
(``[factors]``: faces, expression lists, tear lists, times). Every combination of face,
expressions and tears is one stimulus, rendered at every time as a with-tear / without-tear
pair. What a run leaves (DESIGN's ``results/<study>/``)::

    stimuli/<image id>.exr, .png     one image each; ids are hashes of the full spec
    stimuli/<stimulus id>.json       each stimulus's own manifest
    manifest.json, manifest.csv      every image: its factors, pair, files, sha256, settings, stats
    pairs.csv                        every pair: how and where its two images differ (and FLIP)
    exports/psychopy_conditions.csv  a PsychoPy conditions file (one row per image)
    exports/jspsych_timeline_variables.json   jsPsych ``timeline_variables`` and ``preload``
    index.html                       the set to look at: pairs side by side
    run.json                         versions, variant, machine, timings

A run is resumable: a stimulus whose files all exist and match the previous manifest's sha256 is
not rendered again. Every file is written whole or not at all.
"""

from __future__ import annotations

import csv
import hashlib
import html
import io
import itertools
import json
import logging
import os
import platform
import re
import time as _time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from fxgen.config import describe_validation_error, read_toml
from fxgen.errors import InputError
from fxgen.fileio import atomic_path

log = logging.getLogger(__name__)

LUMA = np.array([0.2126, 0.7152, 0.0722])


class Factors(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Face tables as in a stimulus spec's ``[face]`` (``seed``, ``skin_tone``, ``params`` or
    #: ``mesh`` + ``landmarks``); the default is the average head.
    faces: tuple[dict[str, Any], ...] = ({},)
    #: Expression lists (each a list of presets); ``[]`` is the neutral face.
    expressions: tuple[tuple[str, ...], ...] = ((),)
    #: Tear lists (each a list of tear presets or inline tear tables).
    tears: tuple[tuple[str | dict[str, Any], ...], ...]
    times: tuple[float, ...] = (1.0,)

    @field_validator("faces", "expressions", "tears", "times")
    @classmethod
    def _not_empty(cls, v):
        if not v:
            raise ValueError("give at least one level")
        return v

    @field_validator("tears")
    @classmethod
    def _each_has_a_tear(cls, v):
        for i, level in enumerate(v):
            if not level:
                raise ValueError(f"level {i} has no tear (every pair's without-tear image is the "
                                 "tear-free stimulus already)")
        return v


class StudySpec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    description: str = ""
    #: Stimulus-spec keys every stimulus shares (camera, lights, render, skin_model, seed...).
    base: dict[str, Any] = Field(default_factory=dict)
    factors: Factors

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", v):
            raise ValueError("use letters, digits, '_', '-' and '.' only (it names a folder)")
        return v

    @field_validator("base")
    @classmethod
    def _no_factor_keys(cls, v: dict) -> dict:
        clash = sorted({"face", "expressions", "tears", "times"} & set(v))
        if clash:
            raise ValueError(f"{', '.join(clash)} belong in [factors], not [base]")
        return v


def load_study(path) -> tuple[StudySpec, Path]:
    """Read and validate a study spec; errors name the file and key."""
    path = Path(path)
    data = read_toml(path)
    try:
        return StudySpec.model_validate(data), path.parent
    except ValidationError as err:
        raise InputError(f"{path}: {describe_validation_error(err)}") from None


def _label(value) -> str:
    """A short, stable text for a factor level (for tables and captions)."""
    if isinstance(value, dict):
        if not value:
            return "average"
        return ",".join(f"{k}={_label(v)}" for k, v in sorted(value.items()))
    if isinstance(value, (list, tuple)):
        return "+".join(_label(v) for v in value) or "none"
    return str(value)


def expand(study: StudySpec) -> list[tuple[dict, dict]]:
    """The stimuli of a study: (factor levels, stimulus-spec dict) for every combination."""
    f = study.factors
    out = []
    for (fi, face), (ei, expr), (ti, tears) in itertools.product(
            enumerate(f.faces), enumerate(f.expressions), enumerate(f.tears)):
        levels = {"face": fi, "face_label": _label(face), "expressions": _label(expr),
                  "tears": _label(tears), "expression_level": ei, "tear_level": ti}
        spec = {**study.base, "face": dict(face), "expressions": list(expr), "tears": list(tears),
                "times": list(f.times)}
        out.append((levels, spec))
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _previous(out_dir: Path) -> tuple[dict[str, list[dict]], dict[str, list[dict]]]:
    """The previous run's image rows and pair rows, by stimulus id (empty if none or unreadable)."""
    try:
        manifest = json.loads((out_dir / "manifest.json").read_text())
        images, pairs = manifest["images"], manifest["pairs"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}, {}
    by_image, by_pair = {}, {}
    for r in images:
        by_image.setdefault(r["stimulus_id"], []).append(r)
    for r in pairs:
        by_pair.setdefault(r["stimulus_id"], []).append(r)
    return by_image, by_pair


def _still_valid(rows: list[dict], stim_dir: Path) -> bool:
    for r in rows:
        for kind in ("png", "exr"):
            p = stim_dir / r[kind]
            if not p.is_file() or _sha256(p) != r[f"{kind}_sha256"]:
                return False
    return bool(rows)


#: FLIP's viewing condition: pixels per degree of visual angle (FLIP's default, 67, is a 0.7 m
#: viewing distance from a 24-inch 4K display).
FLIP_PPD = 67.0


def _measure_pair(with_exr: Path, without_exr: Path, with_png: Path, without_png: Path):
    """Each image's mean luminance, and how and where the pair differs, from one read of each
    file: (mean luminance with, mean luminance without, the pair's metrics).

    The metrics: mean |difference| of linear luminance inside the tear mask, in the rest of the
    difference mask, the largest difference outside it (0 by design); and the perceptual
    difference of the display images by FLIP (Andersson et al. 2020) at :data:`FLIP_PPD`, over
    the whole image and inside the tear mask."""
    import flip_evaluator
    import imageio.v3 as iio

    from render import imageio

    w, _ = imageio.read_exr(with_exr)
    o, _ = imageio.read_exr(without_exr)
    rgba_w = np.stack([w[c] for c in "RGBA"], -1)
    rgba_o = np.stack([o[c] for c in "RGBA"], -1)
    y_w, y_o = rgba_w[..., :3] @ LUMA, rgba_o[..., :3] @ LUMA
    d = np.abs(y_w - y_o)
    tear = w["tear_mask"] > 0
    diff = w["diff_mask"] > 0
    halo = diff & ~tear
    ref, test = (iio.imread(p)[..., :3].astype(np.float32) / np.float32(255) for p in (without_png, with_png))
    fmap, fmean, _ = flip_evaluator.evaluate(ref, test, "LDR", applyMagma=False,
                                             parameters={"ppd": FLIP_PPD})
    fmap = np.asarray(fmap)[..., 0]
    return float(y_w.mean()), float(y_o.mean()), {
        "tear_pixels": float(w["tear_mask"].sum()),
        "differing_pixels": int(diff.sum()),
        "mean_abs_diff_in_tear": float(d[tear].mean()) if tear.any() else 0.0,
        "mean_abs_diff_around_tear": float(d[halo].mean()) if halo.any() else 0.0,
        "max_abs_diff_outside_diff_mask": float(np.abs(rgba_w - rgba_o)[~diff].max()) if (~diff).any() else 0.0,
        "flip_mean": float(fmean),
        "flip_mean_in_tear": float(fmap[tear].mean()) if tear.any() else 0.0,
    }


def run_study(path, out_dir=None, *, overrides: dict | None = None, face=None) -> dict:
    """Render a study into ``out_dir`` (default ``results/<name>``); returns ``run.json``'s data.

    ``overrides`` are merged into every stimulus's ``render`` table (the command line's ``--spp``,
    ``--resolution``); ``face`` (for tests and scripts) replaces every stimulus's face.
    """
    from render.stimulus import StimulusSpec, render_stimulus, resolve
    from render.variants import use_variant

    study, base_dir = load_study(path)
    out_dir = Path(out_dir) if out_dir is not None else Path("results") / study.name
    stim_dir = out_dir / "stimuli"
    grid = expand(study)
    # Validate every stimulus before rendering any, so a bad level fails fast.
    stimuli = []
    for k, (levels, data) in enumerate(grid):
        if overrides:
            data = {**data, "render": {**data.get("render", {}), **overrides}}
        try:
            spec = StimulusSpec.model_validate(data)
        except ValidationError as err:
            raise InputError(f"{path}: stimulus {k} ({levels['face_label']}; {levels['expressions']}; "
                             f"{levels['tears']}): {describe_validation_error(err)}") from None
        stimuli.append((levels, resolve(spec, base_dir=base_dir, source=f"{path} stimulus {k}", face=face)))
    previous, previous_pairs = _previous(out_dir)
    images, pairs, timings = [], [], {"rendered": 0, "reused": 0, "seconds": 0.0}
    variant = None
    start = _time.perf_counter()
    for levels, stim in stimuli:
        sid = stim.id
        labels = {k: levels[k] for k in ("face_label", "expressions", "tears")}
        if previous_pairs.get(sid) and _still_valid(previous.get(sid, []), stim_dir):
            log.info("stimulus %s: files match the manifest, not rendered again", sid)
            images += [{**r, **levels} for r in previous[sid]]  # this run's factor labels
            pairs += [{**r, **labels} for r in previous_pairs[sid]]
            timings["reused"] += 1
            continue
        t0 = _time.perf_counter()
        result = render_stimulus(stim, stim_dir, pair=True)
        variant = result.variant
        timings["rendered"] += 1
        log.info("stimulus %s rendered in %.1f s", sid, _time.perf_counter() - t0)
        for p in result.pairs:
            w, o = p.with_tear, p.without_tear
            lum_w, lum_o, metrics = _measure_pair(w.exr, o.exr, w.png, o.png)
            for img, lum in ((w, lum_w), (o, lum_o)):
                images.append({
                    "image_id": img.image_id, "stimulus_id": sid, "pair_id": p.pair_id,
                    "time": p.time, "tear": "with" if img.with_tear else "without",
                    **levels,
                    "png": img.png.name, "exr": img.exr.name,
                    "png_sha256": _sha256(img.png), "exr_sha256": _sha256(img.exr),
                    "spp": stim.settings.spp, "seed": stim.settings.seed,
                    "resolution": "x".join(str(v) for v in stim.settings.resolution),
                    "integrator": stim.settings.integrator, "variant": result.variant,
                    "render_seconds": round(img.render_seconds, 3),
                    "mean_luminance": lum, "tear_pixels": p.tear_pixels,  # both EXRs hold the mask
                })
            pairs.append({"pair_id": p.pair_id, "stimulus_id": sid, "time": p.time, **labels,
                          "with_tear": w.png.name, "without_tear": o.png.name, **metrics})
    for p in pairs:
        if p["tear_pixels"] == 0:
            log.warning("pair %s (%s; %s; %s; t = %g s): no tear is seen, the two images differ only "
                        "by the tear's shadow and light, if at all (not formed yet, or fallen away?)",
                        p["pair_id"], p["face_label"], p["expressions"], p["tears"], p["time"])
    timings["seconds"] = round(_time.perf_counter() - start, 2)
    variant = variant or (images[0]["variant"] if images else use_variant("auto").variant)
    _write_outputs(study, out_dir, images, pairs, timings, variant)
    return {"study": study.name, "out": str(out_dir), "images": len(images), "pairs": len(pairs),
            **timings}


def _csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


def _write(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _write_outputs(study, out_dir: Path, images, pairs, timings, variant) -> None:
    import drjit as dr
    import mitsuba as mi

    import fxgen

    _write(out_dir / "manifest.json", json.dumps({"study": study.name, "description": study.description,
                                                  "spec": study.model_dump(mode="json"),
                                                  "images": images, "pairs": pairs}, indent=1))
    _write(out_dir / "manifest.csv", _csv_text(images))
    _write(out_dir / "pairs.csv", _csv_text(pairs))
    # PsychoPy: a conditions file for a loop (TrialHandler / Builder); `image` is relative to the
    # study folder: put the experiment there, or prepend the folder in the experiment.
    keep = ("pair_id", "stimulus_id", "time", "tear", "face_label", "expressions", "tears")
    conditions = [{"image": f"stimuli/{r['png']}", **{k: r[k] for k in keep}} for r in images]
    _write(out_dir / "exports" / "psychopy_conditions.csv", _csv_text(conditions))
    # jsPsych: `timeline_variables` (use jsPsych.timelineVariable("stimulus") in any image plugin)
    # and the list to preload; paths relative to the study folder.
    _write(out_dir / "exports" / "jspsych_timeline_variables.json", json.dumps({
        "timeline_variables": [{"stimulus": c["image"], **{k: c[k] for k in keep}} for c in conditions],
        "preload": [c["image"] for c in conditions],
    }, indent=1))
    _write(out_dir / "index.html", _gallery(study, pairs))
    _write(out_dir / "run.json", json.dumps({
        "study": study.name, "variant": variant, "fxgen_version": fxgen.__version__,
        "mitsuba_version": mi.__version__, "drjit_version": dr.__version__,
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version()},
        **timings, "images": len(images), "pairs": len(pairs),
    }, indent=1))


def _gallery(study, pairs) -> str:
    """A self-contained HTML page: every pair side by side with its factors and differences."""
    e = html.escape
    rows = []
    for p in pairs:
        rows.append(
            "<figure>"
            f"<div class='pair'><img src='stimuli/{e(p['with_tear'])}' alt='with tear' loading='lazy'>"
            f"<img src='stimuli/{e(p['without_tear'])}' alt='without tear' loading='lazy'></div>"
            f"<figcaption><b>{e(p['face_label'])}</b> · {e(p['expressions'])} · {e(p['tears'])} · "
            f"t = {p['time']:g} s<br>tear {p['tear_pixels']:.0f} px, differs on "
            f"{p['differing_pixels']} px · pair {e(p['pair_id'])}</figcaption></figure>")
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{e(study.name)}</title><style>"
        "body{font:14px system-ui,sans-serif;margin:1.5em;background:#222;color:#ddd}"
        "figure{display:inline-block;margin:0 1em 1.5em 0;vertical-align:top}"
        ".pair img{width:256px;height:auto;margin-right:2px;image-rendering:auto}"
        "figcaption{max-width:520px}</style></head><body>"
        f"<h1>{e(study.name)}</h1><p>{e(study.description)}</p>"
        f"<p>{len(pairs)} pairs; in each, left: with the tear, right: without.</p>"
        + "".join(rows) + "</body></html>\n")
