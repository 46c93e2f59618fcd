"""The jobs the command line runs, as functions a script can call too.

Each job takes resolved values from the spec layer (:mod:`fxgen.spec`), makes geometry with one
frame source (:class:`fxgen.frames.FrameSource`), renders it in memory (:mod:`render`) and hands
the images to the one writer (:mod:`outputs`). This is the only code that imports all of them.

Every job checks its output folder before anything is built or rendered, writes into a staging
folder that is moved into place when the job has finished (so a failure or Ctrl-C leaves no
half-written files), and turns Ctrl-C into :class:`fxgen.errors.Interrupted` saying how far it
got.
"""

from __future__ import annotations

import gc
import json
import logging
import resource
import signal
import threading
import time as _time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fxgen.errors import InputError, Interrupted
from fxgen.fileio import staged_dir
from fxgen.frames import FrameSource, build_face
from fxgen.spec import stable_hash
from fxgen.spec._base import merge
from fxgen.spec.stimulus import slug
from fxgen.spec.times import check_fps, parse_times
from outputs import images as image_files
from outputs import movie
from outputs.results import check_output_folder, image_stem, write_image, write_json
from outputs.study import StudyFolder
from render.live import Stages
from render.masks import difference_mask
from render.metrics import luminance, pair_metrics
from render.pair import Image, Renderer
from render.variants import versions

__all__ = [
    "AnimationResult",
    "FrameStats",
    "StimulusResult",
    "animate",
    "export_scene",
    "preview",
    "render_stimulus",
    "run_study",
    "write_mesh_animation",
]

log = logging.getLogger(__name__)

TONE_MAPPING = "linear x 2^{ev}, over the background by alpha, clip [0,1], sRGB (IEC 61966-2-1)"


def interrupted_by_user(err: BaseException) -> bool:
    """Whether ``err`` is Ctrl-C, or an error raised because of it: a KeyboardInterrupt inside
    ``mi.render`` (fxgen's integrator runs Python in drjit loops) comes back as a RuntimeError
    whose chain of causes holds it."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False


#: Set by :func:`note_ctrl_c`'s handler when Ctrl-C arrives, whatever becomes of the
#: KeyboardInterrupt it raises: native code that checks for signals while it runs may clear
#: the exception, and a Ctrl-C must still stop the run (:func:`check_ctrl_c`).
_CTRL_C = threading.Event()


def _on_ctrl_c(signum, frame):
    _CTRL_C.set()
    signal.default_int_handler(signum, frame)


def note_ctrl_c() -> None:
    """Have Ctrl-C noted (:data:`_CTRL_C`) besides raising KeyboardInterrupt as Python does;
    from the main thread (the command line does it once)."""
    _CTRL_C.clear()  # a Ctrl-C noted in an earlier run of this process is not this run's
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_ctrl_c)


def check_ctrl_c() -> None:
    """Raise KeyboardInterrupt if Ctrl-C arrived and its exception was lost on the way."""
    if _CTRL_C.is_set():
        raise KeyboardInterrupt


@contextmanager
def stop_on_ctrl_c(message):
    """Turn Ctrl-C (however it surfaces, or a Ctrl-C whose exception was lost) into
    :class:`Interrupted` with ``message()``."""
    try:
        yield
        check_ctrl_c()
    except (KeyboardInterrupt, RuntimeError) as err:
        if interrupted_by_user(err):
            raise Interrupted(message()) from None
        raise


def rss_mb() -> float:
    """This process's resident set size now, in MiB (Linux ``/proc/self/statm``)."""
    try:
        with open("/proc/self/statm") as fh:
            pages = int(fh.read().split()[1])
        return pages * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


#: Faces built in this process, by their spec's record: a study's identities, a preview's
#: views and the stimuli of a script share one face (and all it has computed once: its bound
#: expression layers, tear paths, search trees). The newest few are kept.
_FACES: OrderedDict[str, object] = OrderedDict()
FACES_KEPT = 2


class FaceCache:
    """The face of each stimulus: the one given in code, or the face its spec names, built once
    per process (see :data:`FACES_KEPT`)."""

    def __init__(self, given=None):
        self.given = given

    def get(self, stim):
        """The face, or None for a stimulus resolved with a face given in code that was not
        passed (:meth:`fxgen.frames.FrameSource.for_stimulus` says so)."""
        if self.given is not None or stim.face_fingerprint is not None:
            return self.given
        key = stable_hash(stim.full["face"])
        if key in _FACES:
            _FACES.move_to_end(key)
        else:
            while len(_FACES) >= FACES_KEPT:
                _FACES.popitem(last=False)
            _FACES[key] = build_face(stim.face)
        return _FACES[key]


# -- images of stimuli ------------------------------------------------------------------------


def _header(stim, renderer, image_id: str, time: float, with_tear: bool, nonfinite: int,
            variant: str | None = None, exposure_ev: float | None = None) -> dict:
    settings = stim.settings
    ev = settings.exposure_ev if exposure_ev is None else exposure_ev
    header = {
        "fxgen_spec": json.dumps(stim.image_key(time, with_tear), sort_keys=True),
        **versions(),
        "variant": variant or renderer.choice.variant,
        "seed": str(settings.seed),
        "spp": str(settings.spp),
        "image_id": image_id,
        "time": repr(float(time)),
        "tear": "with" if with_tear else "without",
        "tone_mapping": TONE_MAPPING.format(ev=repr(ev)),
        "nonfinite_pixels": str(nonfinite),
    }
    if with_tear:
        header["pair_id"] = stim.pair_id(time)
    return header


#: The variance image's ``estimator`` header attribute.
VARIANCE_ESTIMATOR = ("per-sample variance of the pixel's radiance samples, E[x^2] - E[x]^2 "
                      "over its spp samples (box filter; not divided by spp), clamped at 0; "
                      "with independent samples the variance of the pixel's mean is about "
                      "this / spp (unbiased: this / (spp - 1)), with a stratified sampler less")


def _variance_header(header: dict, renderer, exr_name: str) -> dict:
    """The variance image's header: the image's (its spec, versions, seed, ``spp``), what the
    numbers are, and which image they belong to."""
    s = renderer.settings
    out = {k: v for k, v in header.items() if k not in ("tone_mapping", "nonfinite_pixels")}
    out.update(variance_of=exr_name, estimator=VARIANCE_ESTIMATOR,
               integrator=renderer.integrator, sampler=s.sampler, rfilter=s.rfilter,
               spp=str(s.spp), quantity="R, G, B: variance of the linear R, G, B radiance")
    return out


def _write_with_variance(stage: Path, stem: str, img: Image, renderer, header: dict,
                         channels: dict, exposure_ev: float | None = None):
    """:func:`outputs.results.write_image` of one rendered image, with its variance image where
    it has one; ``exposure_ev`` the display's (default the settings')."""
    s = renderer.settings
    ev = s.exposure_ev if exposure_ev is None else exposure_ev
    variance_header = None
    if img.variance is not None:
        variance_header = _variance_header(header, renderer, f"{stem}.exr")
    return write_image(stage, stem, img.rgba, channels=channels, header=header,
                       exposure_ev=ev, background=s.background, bits=s.png_bits,
                       variance=img.variance, variance_header=variance_header)


def _write(stage: Path, stim, renderer, img: Image, time: float, with_tear: bool,
           diff_mask=None, *, config: dict | None = None,
           exposure_ev: float | None = None) -> tuple[dict, np.ndarray]:
    """Write one image into ``stage``: its manifest row and its display image's code values.
    ``config`` (:func:`cli.workers.render_config`, default this process's) is what rendered it:
    its variant, Dr.Jit threads and CPU go into the row. ``exposure_ev``: the display's
    exposure where it is not the settings' (``[matching]``)."""
    if config is None:
        from cli.workers import render_config

        config = render_config()
    image_id = stim.image_id(time, with_tear)
    label = stim.image_label(time, with_tear)
    channels = {"depth.Z": img.depth, "normal.X": img.normal[..., 0],
                "normal.Y": img.normal[..., 1], "normal.Z": img.normal[..., 2]}
    if with_tear:
        channels["tear_mask"] = img.tear_mask
    if diff_mask is not None:
        channels["diff_mask"] = diff_mask.astype(np.float32)
    nonfinite = img.nonfinite
    if nonfinite:
        log.warning("%s: %d pixels were NaN/inf (written as 0)", label, nonfinite)
    if img.dropped_samples:
        log.info("%s: %d NaN/inf samples dropped", label, img.dropped_samples)
    s = stim.settings
    rgba = img.rgba
    written = _write_with_variance(stage, image_stem(label, image_id), img, renderer,
                                   _header(stim, renderer, image_id, time, with_tear, nonfinite,
                                           config["variant"], exposure_ev),
                                   channels, exposure_ev)
    files = {"png": written.png, "exr": written.exr,
             "png_sha256": written.png_sha256, "exr_sha256": written.exr_sha256}
    if written.variance_exr is not None:
        files.update(variance_exr=written.variance_exr,
                     variance_exr_sha256=written.variance_exr_sha256)
    return {
        "image_id": image_id, "label": label, "tear": "with" if with_tear else "without",
        "time": float(time), **files,
        "spp": s.spp, "seed": s.seed, "resolution": "x".join(str(v) for v in s.resolution),
        "integrator": s.integrator, "variant": config["variant"],
        "threads": config["threads"], "cpu": config["cpu"],
        "render_seconds": round(img.seconds, 3), "mean_luminance": float(luminance(rgba).mean()),
        "nonfinite_pixels": nonfinite, "dropped_samples": img.dropped_samples,
    }, written.display


@dataclass
class _Work:
    """One stimulus to render: its renderer, its frame source and (in a study) its levels."""

    stim: object
    renderer: Renderer
    source: object
    levels: dict | None = None


def _display(stim, img: Image, exposure_ev: float | None = None) -> np.ndarray:
    s = stim.settings
    ev = s.exposure_ev if exposure_ev is None else exposure_ev
    return image_files.display_codes(img.rgba, background=s.background, exposure_ev=ev,
                                     bits=s.png_bits)


def _face_luminance(img: Image, display: np.ndarray | None = None, bits: int = 8) -> float | None:
    """The mean relative luminance of the pixels where the camera ray meets the head: of the
    linear image, or with ``display`` of the displayed one (its sRGB codes decoded)."""
    mask = img.depth > 0
    if not mask.any():
        return None
    if display is None:
        return float(luminance(img.rgba)[mask].mean())
    import colour

    linear = colour.cctf_decoding(display[..., :3].astype(np.float64) / (2**bits - 1),
                                  function="sRGB")
    return float(luminance(linear)[mask].mean())


def _matched_exposure(stim, img: Image, matching) -> float:
    """The display exposure (EV) that gives the head in ``img`` (a without-tear image) the mean
    luminance ``matching.face_luminance`` (``[matching]``)."""
    y = _face_luminance(img)
    if y is None or y <= 0.0:
        raise InputError(f"[matching]: the without-tear image of {stim.name} shows no lit face "
                         "to match (the camera sees nothing of the head)")
    return float(np.log2(matching.face_luminance / y))


def _matching_columns(img: Image, display: np.ndarray, ev: float, bits: int) -> dict:
    """A row's ``[matching]`` columns: the exposure, and the face's mean luminance as rendered
    and as shown (after the display's clipping)."""
    return {"exposure_ev": round(ev, 4), "face_luminance": _face_luminance(img),
            "face_luminance_shown": _face_luminance(img, display, bits)}


def _put_without(stage: Path, stim, renderer, t: float, img: Image, written: dict,
                 levels: dict | None = None, config: dict | None = None,
                 matching=None) -> tuple:
    """Write the without-tear image ``img`` of ``stim`` at ``t`` into ``stage`` unless
    ``written`` (image id -> manifest row) has it: ``(img, display codes, exposure)``, what
    :func:`_put_pair` takes as its partner. With ``matching`` (``[matching]``) the display
    exposure is chosen for the face's mean luminance (else the settings' own: None)."""
    image_id = stim.image_id(t, False)
    ev = _matched_exposure(stim, img, matching) if matching is not None else None
    if image_id in written:
        return img, _display(stim, img, ev), ev
    written[image_id], display = _write(stage, stim, renderer, img, t, False, config=config,
                                        exposure_ev=ev)
    if ev is not None:
        written[image_id].update(_matching_columns(img, display, ev, stim.settings.png_bits))
    if levels is not None:
        _levels(written[image_id], stim, levels)
    return img, display, ev


def _put_pair(stage: Path, stim, renderer, t: float, img_w: Image, without: dict,
              written: dict, stages: Stages, levels: dict | None = None,
              config: dict | None = None, ppd: float | None = None) -> dict:
    """Write the with-tear image ``img_w`` of ``stim`` at ``t`` (unless ``written`` has it)
    with its difference mask against its partner in ``without`` (image id ->
    :func:`_put_without`'s triple), at its partner's exposure; the pair's row."""
    with_id, without_id = stim.image_id(t, True), stim.image_id(t, False)
    img_o, display_o, ev = without[without_id]
    with stages.timer("metrics"):
        diff = difference_mask(img_w.pixels, img_o.pixels)
    with stages.timer("write"):
        if with_id in written:  # written already (by another pair, or an earlier run)
            display_w = _display(stim, img_w, ev)
        else:
            written[with_id], display_w = _write(stage, stim, renderer, img_w, t, True, diff,
                                                 config=config, exposure_ev=ev)
            if ev is not None:
                written[with_id].update(_matching_columns(img_w, display_w, ev,
                                                          stim.settings.png_bits))
            if levels is not None:
                _levels(written[with_id], stim, levels)
    with stages.timer("metrics"):
        metrics = pair_metrics(img_w.rgba, img_o.rgba, img_w.tear_mask, diff, display_w,
                               display_o, bits=stim.settings.png_bits, ppd=ppd)
    return {"pair_id": stim.pair_id(t), "stimulus_id": stim.id, "time": float(t),
            "with_image": with_id, "without_image": without_id, **metrics}


def _without_images(works, keeper, stage: Path, written: dict, stages: Stages,
                    config: dict | None = None) -> dict:
    """Every without-tear image the pairs of ``works`` need, rendered once each, in order:
    ``{image id: (Image, display codes, exposure)}``. Those not in ``written`` (image id -> manifest
    row) are written into ``stage`` and added to it.

    They come first, before any with-tear image: they share one scene layout (no tears), so
    the scene is loaded once and brought to each in place, and each with-tear image then
    finds its partner ready for the difference mask it is written with.
    """
    out: dict = {}
    for w in works:
        for t in w.stim.times:
            image_id = w.stim.image_id(t, False)
            if image_id in out:
                continue
            with stages.timer("frame"):
                frame = w.source.at(t, tears=False)
            img = keeper.image(w.renderer, frame, with_tear=False)
            with stages.timer("write"):
                out[image_id] = _put_without(stage, w.stim, w.renderer, t, img, written,
                                             w.levels, config)
    return out


def _with_images(w: _Work, keeper, stage: Path, written: dict, without: dict | None,
                 stages: Stages, on_image=None, config: dict | None = None) -> list[dict]:
    """``w``'s with-tear image at each of its times, written into ``stage`` unless
    ``written`` has it; with ``without`` (see :func:`_without_images`) its pair rows."""
    pairs = []
    stim = w.stim
    for t in stim.times:
        with stages.timer("frame"):
            frame = w.source.at(t)
        with stages.timer("check"):
            frame.check_tears()
        with_id = stim.image_id(t, True)
        if without is None:
            if with_id not in written:
                img_w = keeper.image(w.renderer, frame, with_tear=True)
                with stages.timer("write"):
                    written[with_id], _ = _write(stage, stim, w.renderer, img_w, t, True,
                                                 config=config)
            if on_image:
                on_image()
            continue
        img_w = keeper.image(w.renderer, frame, with_tear=True)
        pairs.append(_put_pair(stage, stim, w.renderer, t, img_w, without, written, stages,
                               w.levels, config))
        if on_image:
            on_image()
    return pairs


def _image_order(stim, pair: bool) -> list[str]:
    """The ids of a rendered stimulus's images in manifest order: by time, with then without."""
    out = []
    for t in stim.times:
        out.append(stim.image_id(t, True))
        if pair:
            out.append(stim.image_id(t, False))
    return out


def _tear_set(w: _Work) -> tuple:
    """The labels of a stimulus's tears: stimuli with the same set share a scene layout."""
    return tuple(t.label for t in w.stim.tears)


@dataclass(frozen=True)
class StimulusResult:
    """What :func:`render_stimulus` wrote: the manifest and its image and pair rows."""

    stimulus_id: str
    variant: str
    manifest: Path
    images: list
    pairs: list


def render_stimulus(stim, out_dir, *, pair: bool = True, face=None, variant: str | None = None,
                    what: str = "output folder", scenes: str = "inplace") -> StimulusResult:
    """Render a resolved stimulus at each of its times into ``out_dir``.

    Writes each distinct image once, as ``<label>_<image id>.exr`` / ``.png`` (the with-tear
    image, and with ``pair`` the without-tear one; with ``render.variance`` each with its
    ``.variance.exr``), and ``<name>_<stimulus id>.json``: the full
    spec, versions, every image and every pair (by its images' ids) with its metrics.
    ``face`` is the face when the stimulus was resolved with a fingerprint of one. ``scenes``
    (:data:`render.live.MODES`): one scene brought to each image in place, or ``"fresh"``
    loaded for each (the same bits, slower).
    """
    from render.live import SceneKeeper, Stages

    out = check_output_folder(out_dir, what=what)
    renderer = Renderer(stim, variant=variant, pairs=pair)
    source = FrameSource.for_stimulus(stim, FaceCache(face).get(stim))
    done = 0
    message = (lambda: f"interrupted: {done} of {len(stim.times)} times complete; nothing was "
                       "written, run again to render them")
    stages = Stages()
    keeper = SceneKeeper(scenes, stages)
    work = _Work(stim, renderer, source)
    with stop_on_ctrl_c(message):
        try:
            with staged_dir(out) as stage:
                written: dict = {}

                def count():
                    nonlocal done
                    done += 1

                without = _without_images([work], keeper, stage, written, stages) if pair else None
                pairs = _with_images(work, keeper, stage, written, without, stages, on_image=count)
                rows = [written[i] for i in dict.fromkeys(_image_order(stim, pair))]
                manifest = {
                    "stimulus_id": stim.id, "name": stim.name, "source": stim.source,
                    "variant": renderer.choice.variant, "variant_reason": renderer.choice.reason,
                    **versions(), "spec": stim.full,
                    "images": rows, "pairs": pairs,
                }
                name = f"{slug(stim.name)}_{stim.id}.json"
                write_json(stage / name, manifest)
        finally:
            keeper.close()
    return StimulusResult(stim.id, renderer.choice.variant, out / name, rows, pairs)


# -- studies -------------------------------------------------------------------------------------


def run_study(path, out_dir=None, *, overrides: dict | None = None, face=None,
              replace: bool = False, variant: str | None = None, what: str = "study folder",
              scenes: str = "inplace", workers: int | None = None, scheduler: str | None = None,
              progress=None, photographs=()) -> dict:
    """Render a study into ``out_dir`` (default ``results/<name>``); ``run.json``'s data.

    Every stimulus is validated before any is rendered; the folder is checked and claimed;
    each finished stimulus is recorded at once, so a second run (after a kill, a crash or
    Ctrl-C) renders only what is missing or no longer matches its checksums.
    ``overrides`` are merged into every stimulus (``{"render": {"spp": 16}}``); ``face`` (for
    tests and scripts) replaces every stimulus's face.

    Where. In this process by default; ``workers`` local worker processes or the Dask
    cluster at ``scheduler`` (:mod:`cli.workers`): stimuli that share without-tear images are
    one task, rendered in one worker. This process writes every file.

    Order. In this process the stimuli of one face are rendered together: first every
    without-tear image they need, then their with-tear images, stimuli with the same tears one
    after another, so that one loaded scene serves each run of images
    (:class:`render.live.SceneKeeper`; ``scenes="fresh"`` loads a scene for every image, to
    the same bits). A stimulus is recorded as soon as its with-tear images are written. The
    manifests list images and pairs in the study's own order whatever the rendering order.

    A stimulus that fails (a tear through the skin, a renderer error) is reported in the
    returned ``failed`` list with its error, and the others go on; when every stimulus to render
    fails, nothing is kept and the first error is raised. ``progress(done, total)`` is called
    as images are written. ``photographs`` (image files of real faces) add the realism task to
    the exports (``norming_realism.html``), checked before anything renders. The returned data
    (and ``run.json``) hold the seconds spent per stage (``stages_s``).
    """
    from cli.workers import DaskPool
    from fxgen.errors import FxgenError
    from fxgen.spec.study import resolve_study
    from render.live import SceneKeeper, Stages

    start = _time.perf_counter()
    stages = Stages()
    parallel = workers is not None or scheduler is not None
    from outputs.exports import PHOTO_SUFFIXES

    photographs = [Path(p) for p in photographs or ()]
    for photo in photographs:  # before anything renders
        if not photo.is_file() or photo.suffix.lower() not in PHOTO_SUFFIXES:
            raise InputError(f"--photographs {photo}: expected an image file "
                             f"({', '.join(PHOTO_SUFFIXES)})")
    with stages.timer("setup"):
        fingerprint = face.fingerprint() if face is not None else None
        study, stimuli = resolve_study(path, overrides=overrides, face_fingerprint=fingerprint)
        out = Path(out_dir) if out_dir is not None else Path("results") / study.name
        folder = StudyFolder(out, study.name, replace=replace, what=what)
        renderers = {}
        for item in stimuli:  # the variant is chosen (and checked) before anything renders
            renderers[item.index] = Renderer(item.stimulus, variant=variant)
    noise = None
    if study.noise is not None and "spp" in (overrides or {}).get("render", {}):
        log.warning("[noise]: spp given on the command line (%s): the noise budget is not "
                    "measured", overrides["render"]["spp"])
    elif study.noise is not None:  # measured before anything is written
        from cli.noise import choose_spp

        with stages.timer("noise budget"):
            ppd = study.viewing.pixels_per_degree if study.viewing is not None else None
            spp, noise = choose_spp(study, stimuli, ppd=ppd, variant=variant, face=face)
            chosen = merge(overrides or {}, {"render": {"spp": spp}})
            study, stimuli = resolve_study(path, overrides=chosen, face_fingerprint=fingerprint)
            renderers = {item.index: Renderer(item.stimulus, variant=variant)
                         for item in stimuli}
        log.info("[noise]: %d spp meets flip_max %g in every sampled stimulus", spp,
                 study.noise.flip_max)
    with stages.timer("setup"):
        if parallel and face is not None:
            raise InputError("a face given in code cannot be sent to worker processes: name "
                             "it in the study (a mesh file or the built-in head)")
    with ExitStack() as stack:
        if parallel:  # before the folder is claimed: a bad address writes nothing
            with stages.timer("workers start"):
                pool = stack.enter_context(DaskPool(workers=workers, scheduler=scheduler,
                                                    variant=variant))
        with stages.timer("setup"):
            folder.claim()
            done = folder.completed()
        info = _study_body(study, stimuli, folder, out, renderers, done, stages, start,
                           pool=pool if parallel else None, face=face, scenes=scenes, noise=noise,
                           variant=variant, progress=progress,
                           photographs=photographs,
                           keeper=SceneKeeper(scenes, stages))
    if info["failed"] and not (info["rendered"] or info["reused"]):
        first = info["failed"][0]
        n = len(info["failed"])
        text = (f"{first['error']}" if n == 1 else
                f"all {n} stimuli failed; the first ({first['stimulus_id']}): {first['error']}")
        raise (InputError if first["bad_input"] else FxgenError)(text)
    return info


def _study_body(study, stimuli, folder, out, renderers, done, stages, start, *, pool, face,
                scenes, variant, progress, keeper, noise=None,
                photographs=()) -> dict:
    """:func:`run_study` after the folder is claimed."""
    from cli.workers import iter_task, make_tasks

    images: dict[str, dict] = {}
    stim_pairs: dict = {}  # stimulus index -> its pair rows (labels added)
    reused: dict = {}  # stimulus index -> its record's image ids
    counts = {"rendered": 0, "reused": 0}
    failed: list[dict] = []
    by_index = {item.index: item for item in stimuli}
    tallies = {"loads": 0, "updates": 0}
    configs: dict = {}
    worker_stages = Stages()
    # FLIP's pixels per degree: the study's viewing, where it states one.
    ppd = study.viewing.pixels_per_degree if getattr(study, "viewing", None) else None
    matching = getattr(study, "matching", None)  # [matching]: display exposure per pair

    def message():
        n = counts["rendered"] + counts["reused"]
        return f"interrupted: {n} of {len(stimuli)} stimuli complete; run again to finish"

    def labels_of(levels):
        return {**{k: levels[k] for k in ("face_label", "expressions", "tears")},
                **levels.get("factors", {}), **levels.get("tear_factors", {})}

    todo = []
    for item in stimuli:
        stim = item.stimulus
        record = done.get(stim.id)
        if record is not None and folder.still_valid(record):
            log.info("stimulus %s: files match the record, not rendered again", stim.id)
            for row in record["images"]:
                images.setdefault(row["image_id"], row)
            reused[item.index] = [row["image_id"] for row in record["images"]]
            stim_pairs[item.index] = [{**p, **labels_of(item.levels)} for p in record["pairs"]]
            counts["reused"] += 1
            continue
        todo.append(item)
    tasks = make_tasks(todo, variant=variant, scenes=scenes, by_face=pool is None)
    total = len({i for item in todo for t in item.stimulus.times
                 for i in (item.stimulus.image_id(t, True), item.stimulus.image_id(t, False))})
    seen: set = set()

    def advance(ids):
        seen.update(ids)
        if progress is not None:
            progress(len(seen), total)

    def fail(job_index, error, bad_input):
        stim = by_index[job_index].stimulus
        failed.append({"stimulus_id": stim.id, "name": stim.name, "error": error,
                       "bad_input": bool(bad_input)})
        log.error("stimulus %s (%s) failed: %s", stim.id, stim.name, error)

    def collect(task, parts):
        """Write what a task's parts hold (this process is the one writer)."""
        without: dict = {}
        for part in parts:
            check_ctrl_c()
            configs[json.dumps(part.config, sort_keys=True)] = part.config
            tallies["loads"] += part.loads
            tallies["updates"] += part.updates
            if part.index is None:  # the task's without-tear images
                with staged_dir(folder.stimuli) as stage:
                    for job in task.jobs:
                        for t in job.stimulus.times:
                            i = job.stimulus.image_id(t, False)
                            if i in part.images and i not in without:
                                with stages.timer("write"):
                                    without[i] = _put_without(
                                        stage, job.stimulus, renderers[job.index], t,
                                        part.images[i], images, job.levels, part.config,
                                        matching)
                                advance([i])
                continue
            item = by_index[part.index]
            stim = item.stimulus
            if part.error is not None:
                fail(part.index, part.error, part.bad_input)
                continue
            t0 = _time.perf_counter()
            with staged_dir(folder.stimuli) as stage:
                pairs = [_put_pair(stage, stim, renderers[item.index], t,
                                   part.images[stim.image_id(t, True)], without, images, stages,
                                   item.levels, part.config, ppd) for t in stim.times]
            with stages.timer("record"):
                ids = sorted({p[c] for p in pairs for c in ("with_image", "without_image")})
                folder.record({"stimulus_id": stim.id, "levels": item.levels,
                               "images": [images[i] for i in ids], "pairs": pairs})
            stim_pairs[item.index] = [{**p, **labels_of(item.levels)} for p in pairs]
            counts["rendered"] += 1
            advance([p["with_image"] for p in pairs])
            log.info("stimulus %s written in %.1f s", stim.id, _time.perf_counter() - t0)
        return parts

    with stop_on_ctrl_c(message), _abandon_on_failure(folder):
        try:
            if pool is None:
                faces = FaceCache(face)
                for task in tasks:
                    collect(task, iter_task(task, keeper=keeper, faces=faces, stages=stages))
            else:
                for task, parts, error in pool.run(tasks):
                    if error is not None:  # the task's worker died too often
                        for job in task.jobs:
                            fail(job.index, f"its worker died: {error}", False)
                        continue
                    collect(task, parts)
                    if parts:
                        for k, v in parts[-1].stages.items():
                            worker_stages.add(k, v)
        finally:
            keeper.close()
    if pool is None:
        tallies = {"loads": keeper.loads, "updates": keeper.updates}
    pairs = [p for item in stimuli for p in stim_pairs.get(item.index, ())]
    any_clips = any(item.clips for item in stimuli)
    if any_clips:  # a frame's pair names its clips; a still pair none
        for item in stimuli:
            stills = set(item.pair_times)
            for p in stim_pairs.get(item.index, ()):
                p["clip"] = "" if p["time"] in stills else "+".join(
                    c.name for c in item.clips if p["time"] in c.frame_times)
    for p in pairs:
        if p["tear_pixels"] == 0 and not p.get("clip"):
            log.warning("pair %s (%s; %s; %s; t = %g s): no tear is seen, the two images differ only "
                        "by the tear's shadow and light, if at all (not formed yet, or fallen away?)",
                        p["pair_id"], p["face_label"], p["expressions"], p["tears"], p["time"])
    order: dict[str, None] = {}
    for item in stimuli:  # the manifest's order: the study's, however the images were rendered
        if item.index not in stim_pairs:
            continue  # failed
        ids = reused.get(item.index) or _image_order(item.stimulus, True)
        order.update(dict.fromkeys(ids))
    image_rows = [images[i] for i in order if i in images]
    where = pool.where if pool is not None else "this process"
    run = {"variant": renderers[stimuli[0].index].choice.variant if stimuli else None,
           **versions(), **counts, "failed": failed, "rendered_on": where,
           "configurations": list(configs.values()),
           "scene_loads": tallies["loads"], "scene_updates": tallies["updates"],
           "stages_s": stages.as_dict()}
    if pool is not None:
        run["worker_stages_s"] = worker_stages.as_dict()
    if noise is not None:  # [noise]: what was measured, and the spp chosen
        run["noise_budget"] = noise
    clips, clip_pairs = [], []
    if counts["rendered"] or counts["reused"] or not failed:
        if any_clips:
            from outputs.clips import make_clips

            with stages.timer("clips"):
                kept = [item for item in stimuli if item.index in stim_pairs]
                clips, clip_pairs = make_clips(folder.path, kept, images, pairs,
                                               record=folder.state / "clips.json")
            for cp in clip_pairs:
                if cp["frames_with_tear_seen"] == 0:
                    log.warning("clip pair %s (%s; %s; %s; %s): no frame shows the tear",
                                cp["clip_pair_id"], cp["face_label"], cp["expressions"],
                                cp["tears"], cp["clip"])
        with stages.timer("summary"):
            run["seconds"] = round(_time.perf_counter() - start, 2)
            folder.write_summary(description=study.description,
                                 spec=study.model_dump(mode="json"), images=image_rows,
                                 pairs=pairs, run=run, photographs=photographs,
                                 clips=clips, clip_pairs=clip_pairs)
    else:
        folder.abandon()
    return {"study": study.name, "out": str(out), "images": len(image_rows), "pairs": len(pairs),
            "clips": len(clips), "clip_pairs": len(clip_pairs), "stimuli": len(stimuli), **counts, "failed": failed, "rendered_on": where,
            "spp": sorted({item.stimulus.settings.spp for item in stimuli}),
            "noise_budget": noise,
            "seconds": round(_time.perf_counter() - start, 2),
            "scene_loads": tallies["loads"], "scene_updates": tallies["updates"],
            "stages_s": stages.as_dict()}


#: The time model of :func:`plan_study`, from ``fxgen bench study`` and the demo study on a
#: 2-core x86_64 machine (llvm_ad_rgb; the ICT head with brows, lashes and hair): Mitsuba's
#: samples per second on 2 cores (0.62 M on the eye close-up, 0.29 M on the frontal demo: a
#: rough middle), its seconds per render call besides the samples, the harness's seconds per
#: image (geometry, scene update, writing), and the kernel compilation of a new scene layout
#: (first run only: drjit keeps compiled kernels on disk).
PLAN_SAMPLES_PER_S_2_CORES = 0.4e6
PLAN_RENDER_OVERHEAD_S = 0.2
PLAN_HARNESS_S_PER_IMAGE = 1.5
PLAN_COMPILE_S_PER_LAYOUT = 3.0


def plan_study(path, out_dir=None, *, overrides: dict | None = None, face=None,
               replace: bool = False, variant: str | None = None, what: str = "study folder",
               workers: int | None = None) -> dict:
    """What :func:`run_study` would do, without rendering or writing anything (``--dry-run``):
    the stimuli, distinct images and pairs, how many are complete in the folder already, the
    estimated time (:data:`PLAN_SAMPLES_PER_S_2_CORES` and the figures beside it, scaled by
    this machine's cores) and where the files go."""
    from cli.workers import local_threads, make_tasks
    from fxgen.spec.study import resolve_study

    study, stimuli = resolve_study(path, overrides=overrides,
                                   face_fingerprint=face.fingerprint() if face is not None
                                   else None)
    out = Path(out_dir) if out_dir is not None else Path("results") / study.name
    folder = StudyFolder(out, study.name, replace=replace, what=what)  # checks; writes nothing
    for item in stimuli:
        Renderer(item.stimulus, variant=variant)
    if workers is not None and int(workers) < 1:
        raise InputError(f"--workers {workers}: expected at least 1 worker process")
    done = folder.completed() if folder.path.is_dir() else {}
    kept, todo = set(), []
    for item in stimuli:
        record = done.get(item.stimulus.id)
        if record is not None and folder.still_valid(record):
            kept.update(r["image_id"] for r in record["images"])
        else:
            todo.append(item)
    all_ids, pairs = set(), 0
    for item in stimuli:
        for t in item.stimulus.times:
            all_ids.update((item.stimulus.image_id(t, True), item.stimulus.image_id(t, False)))
            pairs += 1
    render_s = harness_s = 0.0
    new: set = set()
    layouts = set()
    cores = local_threads(1)
    for item in todo:
        s = item.stimulus.settings
        per = (s.resolution[0] * s.resolution[1] * s.spp
               / (PLAN_SAMPLES_PER_S_2_CORES * cores / 2.0) + PLAN_RENDER_OVERHEAD_S)
        layouts.add((tuple(s.resolution), s.spp, tuple(t.label for t in item.stimulus.tears)))
        for t in item.stimulus.times:
            for i in (item.stimulus.image_id(t, False), item.stimulus.image_id(t, True)):
                if i not in new:  # rendered even when kept: a pair needs its partner
                    new.add(i)
                    render_s += per
                    harness_s += PLAN_HARNESS_S_PER_IMAGE
    tasks = make_tasks(todo, by_face=workers is None)
    spread = max(1, min(int(workers or 1), len(tasks), cores))
    seconds = render_s + harness_s / spread + PLAN_COMPILE_S_PER_LAYOUT * len(layouts)
    variance = any(item.stimulus.settings.variance for item in stimuli)
    return {"study": study.name, "out": str(out), "stimuli": len(stimuli),
            "stimuli_to_render": len(todo), "stimuli_complete": len(stimuli) - len(todo),
            "images": len(all_ids), "pairs": pairs,
            "clip_pairs": sum(len(item.clips) for item in stimuli),
            "images_to_render": len(new),
            "images_complete": len(kept & all_ids), "tasks": len(tasks),
            "estimated_seconds": round(seconds, 1), "cores": cores,
            "files": {"stimuli": str(out / "stimuli"),
                      "per_image": ["EXR", "PNG"] + (["variance EXR"] if variance else []),
                      "manifests": [str(out / "manifest.json"), str(out / "manifest.csv"),
                                    str(out / "pairs.csv")],
                      "exports": str(out / "exports"), "gallery": str(out / "index.html")}}


@contextmanager
def _abandon_on_failure(folder):
    try:
        yield
    except BaseException:
        folder.abandon()
        raise


def _levels(row: dict, stim, levels: dict) -> None:
    """Add a new image row's factor levels: those that reach the image."""
    row.update(face=levels["face"], face_label=levels["face_label"],
               **stim.image_levels(row["time"], row["tear"] == "with"))


# -- animations ---------------------------------------------------------------------------------


@dataclass
class FrameStats:
    """Seconds one frame spent in each stage, and the process's memory after it.

    ``geometry_s``: building the frame's face and tears (fxgen); ``check_s``: the tear-in-skin
    check; ``upload_s``: copying arrays into Mitsuba's buffers (or building the scene dict);
    ``update_s``: Mitsuba bringing the scene up to date (``params.update()``'s BVH rebuild, or
    ``mi.load_dict``); ``render_s``: ``mi.render`` and reading the image back; ``write_s``:
    encoding the frame and handing it to the movie and the PNG writer (which compresses and
    writes on a second thread, alongside the next frame).
    """

    time: float
    geometry_s: float
    check_s: float
    upload_s: float
    update_s: float
    render_s: float
    write_s: float
    rebuilt: bool
    rss_mb: float

    @property
    def total_s(self) -> float:
        return (self.geometry_s + self.check_s + self.upload_s + self.update_s + self.render_s
                + self.write_s)

    @property
    def mitsuba_s(self) -> float:
        """Time inside Mitsuba: the scene update and the render."""
        return self.update_s + self.render_s

    @property
    def harness_s(self) -> float:
        """Everything that is not Mitsuba's own work."""
        return self.total_s - self.mitsuba_s


@dataclass
class AnimationResult:
    out_dir: Path
    frames: list = field(default_factory=list)
    stats: list = field(default_factory=list)
    movie: Path | None = None
    gif: Path | None = None
    rebuilds: int = 0


def frame_times(stim, frames: int | None = None, fps: float = 25.0) -> tuple[float, ...]:
    """The spec's times, or ``frames`` times at ``fps`` from its first time."""
    if frames is None:
        return stim.times
    from fxgen.spec.times import MAX_FRAMES

    if not 0 < int(frames) <= MAX_FRAMES:
        raise InputError(f"frames = {frames!r}: expected 1 to MAX_FRAMES={MAX_FRAMES}")
    fps = check_fps(fps)
    t0 = stim.times[0]
    return parse_times([t0 + i / fps for i in range(int(frames))])


def animate(stim, out_dir, *, times=None, mode: str = "inplace", fps: float = 25.0,
            write_frames: bool = True, movie_files: bool = True, source=None, face=None,
            variant: str | None = None, what: str = "output folder") -> AnimationResult:
    """Render ``stim`` at ``times`` (default its own) into ``out_dir``, updating one scene.

    Writes ``frames/frame_NNNN.png`` (display sRGB), ``animation.gif`` (and ``animation.mp4``
    where imageio-ffmpeg is installed) and ``animation.json`` with per-frame timings and RSS,
    all together when the last frame is done. ``source`` may be any object with
    ``at(time) -> Frame`` (default: the stimulus's frame source). A user's tear meshes are
    checked against the skin every frame (the skin moves under them), fxgen's own tears on the
    first (they are outside the skin by construction).
    """
    from render.animate import AnimationScene

    out = check_output_folder(out_dir, what=what)
    fps = check_fps(fps)
    times = parse_times(stim.times if times is None else times)
    renderer = Renderer(stim, variant=variant, pairs=False)
    source = source or FrameSource.for_stimulus(stim, FaceCache(face).get(stim))
    live = AnimationScene(renderer, mode)
    res = AnimationResult(out)
    settings = stim.settings
    message = (lambda: f"interrupted: {len(res.stats)} of {len(times)} frames rendered; nothing "
                       "was written, run again to render them")
    with stop_on_ctrl_c(message):
        with staged_dir(out) as stage, ExitStack() as stack:
            # Memory stays flat however many frames: the MP4 is streamed as frames arrive and
            # the GIF is made afterwards from the frames on disk (kept in memory only without
            # write_frames).
            kept: list = []
            appends = []
            if movie_files:
                if not write_frames:
                    appends.append(kept.append)
                if movie.has_ffmpeg():
                    appends.append(stack.enter_context(movie.mp4_writer(stage / "animation.mp4", fps)))
                else:
                    log.warning("imageio-ffmpeg is not installed: no animation.mp4 (pip install "
                                "imageio-ffmpeg)")
            # Each frame's meshes (trimesh objects refer to themselves through their caches)
            # are reference cycles that only a full collection frees, and full collections are
            # rare in a process this size: memory would creep up by a few MiB every 100 frames.
            # So the objects alive before the loop are frozen out of the collector and each
            # frame ends with a collection, which then costs well under a millisecond.
            gc.collect()
            gc.freeze()
            stack.callback(gc.unfreeze)
            writer = stack.enter_context(ThreadPoolExecutor(max_workers=1,
                                                            thread_name_prefix="fxgen-png"))
            pending = None
            # Only the PNG's compression and writing run on the second thread, while the next
            # frame is built (one write in flight; its errors re-raised here). Moving the tear
            # check and the encoding there too was measured slower on 2 cores: they compete
            # with the render.
            for i, t in enumerate(times):
                s0 = _time.perf_counter()
                frame = source.at(t)
                s1 = _time.perf_counter()
                frame.check_tears(generated=i == 0)
                s2 = _time.perf_counter()
                res.rebuilds += int(live.update(frame))
                pixels, render_s = live.render()
                s4 = _time.perf_counter()
                if appends or write_frames:
                    codes = image_files.display_codes(
                        np.nan_to_num(pixels, nan=0.0, posinf=0.0, neginf=0.0),
                        background=settings.background, exposure_ev=settings.exposure_ev,
                        bits=settings.png_bits)
                    for append in appends:
                        append(movie.to_8bit(codes))
                    if write_frames:
                        name = f"frames/frame_{i:04d}.png"
                        (stage / "frames").mkdir(exist_ok=True)
                        if pending is not None:
                            pending.result()
                        pending = writer.submit(image_files.write_encoded_png, stage / name, codes,
                                                compress_level=1)
                        res.frames.append(out / name)
                del frame
                gc.collect()  # this frame's garbage
                if live.rebuilt and mode == "inplace":
                    gc.freeze()  # the scene just loaded lives on: out of every later collection
                res.stats.append(FrameStats(t, s1 - s0, s2 - s1, live.upload_s, live.update_s,
                                            render_s, _time.perf_counter() - s4, live.rebuilt,
                                            rss_mb()))
            if pending is not None:
                pending.result()
            writer.shutdown()
            if movie_files and res.stats:
                if movie.has_ffmpeg():
                    res.movie = out / "animation.mp4"
                frames = (movie.to_8bit(image_files.read_png(stage / p.relative_to(out)))
                          for p in res.frames) if write_frames else kept
                movie.write_gif(frames, stage / "animation.gif", fps)
                res.gif = out / "animation.gif"
            write_json(stage / "animation.json", {
                "stimulus_id": stim.id, "variant": renderer.choice.variant, "mode": mode,
                "fps": fps, "rebuilds": res.rebuilds, "spec": stim.full,
                "frames": [{**asdict(s), "total_s": s.total_s, "mitsuba_s": s.mitsuba_s,
                            "harness_s": s.harness_s} for s in res.stats]})
    return res


# -- previews -----------------------------------------------------------------------------------


def preview(stimuli, out_dir, *, face=None, variant: str | None = None,
            what: str = "output folder") -> list[dict]:
    """``fxgen preview``: each resolved stimulus (one per camera view, named after it) rendered
    with its tears to ``<view>.exr`` and ``<view>.png`` (with ``render.variance`` also
    ``<view>.variance.exr``) in ``out_dir``; the face is built once
    (``face``: the face given in code that the stimuli were resolved with)."""
    out = check_output_folder(out_dir, what=what)
    faces = FaceCache(face)
    views = []
    with staged_dir(out) as stage:
        for stim in stimuli:
            renderer = Renderer(stim, variant=variant, pairs=False)
            source = FrameSource.for_stimulus(stim, faces.get(stim))
            t = stim.times[0]
            frame = source.at(t)
            frame.check_tears()
            img = renderer.render(frame, with_tear=True)
            written = _write_with_variance(
                stage, stim.name, img, renderer,
                _header(stim, renderer, stim.image_id(t, True), t, True, img.nonfinite),
                {"tear_mask": img.tear_mask, "depth.Z": img.depth,
                 "normal.X": img.normal[..., 0], "normal.Y": img.normal[..., 1],
                 "normal.Z": img.normal[..., 2]})
            views.append({"view": stim.name, "exr": out / written.exr, "png": out / written.png,
                          "seconds": img.seconds, "variant": renderer.choice.variant,
                          "variant_reason": renderer.choice.reason})
            if written.variance_exr is not None:
                views[-1]["variance_exr"] = out / written.variance_exr
    return views


# -- scene export -----------------------------------------------------------------------------


def export_scene(stim, out_dir, *, time: float | None = None, with_tear: bool = True, face=None,
                 variant: str | None = None, what: str = "output folder") -> Path:
    """Write one image of a stimulus (its first time unless ``time``) as Mitsuba XML + PLY
    meshes in ``out_dir``; the path of ``scene.xml``."""
    import shutil

    from render.export import stimulus_scene_files

    out = check_output_folder(out_dir, what=what)
    renderer = Renderer(stim, variant=variant, pairs=False)
    t = stim.times[0] if time is None else float(time)
    frame = FrameSource.for_stimulus(stim, FaceCache(face).get(stim)).at(t)
    frame.check_tears()
    files, copies = stimulus_scene_files(renderer, frame, with_tear=with_tear)
    with staged_dir(out) as stage:
        for rel, data in files.items():
            (stage / rel).parent.mkdir(parents=True, exist_ok=True)
            (stage / rel).write_bytes(data)
        for rel, src in copies.items():
            (stage / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, stage / rel)
    return out / "scene.xml"


# -- meshes -------------------------------------------------------------------------------------


def write_mesh_animation(face, layers, tears, times, out_dir, *, ply: bool = True, glb: bool = True,
                         info: dict | None = None, what: str = "output folder", blendshapes=()):
    """``fxgen mesh``: the animated face as PLY frames, ``animation.glb`` and ``manifest.json``."""
    from fxgen.animation import write_animation

    out = check_output_folder(out_dir, what=what)
    return write_animation(FrameSource(face, layers, tears, blendshapes), times, out, ply=ply,
                           glb=glb, info=info)

