"""A study's samples per pixel, chosen for a noise budget inside the tear (``[noise]``).

:func:`choose_spp` measures, on a few of the study's stimuli, how far the display image of a
with-tear render at each candidate spp is from a converged reference, by FLIP (Andersson et
al. 2020) inside the tear, and picks the fewest spp that keep it under ``noise.flip_max``
everywhere measured (:class:`fxgen.spec.study.NoiseBudget`).

How. Every candidate and the reference must be an spp the stimuli's settings take (a
``stratified`` or ``multijitter`` sampler needs squares: 4, 9, 16, 36, 64, ...), else an
:class:`InputError` before anything renders. ``noise.sample`` stimuli are drawn (:func:`draw_sample`: a numpy Generator seeded with
``noise.seed``, without replacement, in the study's order). For each, the time at which its
tear covers the most pixels is found from 1-spp renders (the tear mask does not depend on the
spp); a stimulus whose tear is not seen at any of its times is skipped, with a warning. At
that time the with-tear image is rendered at ``noise.reference_spp`` with a seed of its own
(:func:`reference_seed`: the reference's noise is independent of the candidates'), then at
each candidate in increasing order with the stimulus's own seed (the image the study would
render at that spp, to the bit), until one is within the budget there. Both are display
images (background, exposure and bits of the stimulus's settings) compared as FLIP's LDR
images at ``ppd`` pixels per degree; the error is the mean of FLIP's map over the pixels where
the tear mask is > 0.

The chosen spp is the largest of the stimuli's first candidates within the budget: the
smallest candidate that meets it in every measured stimulus (the error falls as the spp rises,
so a stimulus is taken to meet the budget at every candidate above its first).

Scenes. A stimulus's samples depend on the seed of the scene's sampler as well as on the seed
``mi.render`` is given, so two scenes are loaded per stimulus, one after the other (one live
scene at a time, :mod:`render.live`): one with the reference's seed, brought to each time for
the 1-spp scan (the tear mask depends on neither spp nor seed) and rendering the reference,
then one with the stimulus's own seed, rendering every candidate (``mi.render`` is given the
spp; nothing else in the scene depends on it): each image the same to the bit as a fresh
scene's of that spp and seed (the tests check it).
"""

from __future__ import annotations

import gc
import logging
import time as _time
from dataclasses import replace

import numpy as np

from fxgen.errors import InputError

__all__ = ["REFERENCE_SEED_OFFSET", "choose_spp", "draw_sample", "flip_in_tear",
           "reference_seed"]

log = logging.getLogger(__name__)

#: Added to a stimulus's seed (mod 2**32) for its reference render.
REFERENCE_SEED_OFFSET = 1_000_003


def reference_seed(seed: int) -> int:
    """The sampler seed of the reference render of a stimulus whose own seed is ``seed``."""
    return (int(seed) + REFERENCE_SEED_OFFSET) % 2**32


def draw_sample(study, stimuli) -> list:
    """The stimuli measured: ``study.noise.sample`` of those with tears, drawn without
    replacement by a numpy Generator seeded with ``study.noise.seed`` (all of them where there
    are no more), in the study's order."""
    noise = _budget(study)
    with_tears = [s for s in stimuli if s.stimulus.tears]
    if len(with_tears) <= noise.sample:
        return with_tears
    rng = np.random.default_rng(noise.seed)
    picked = rng.choice(len(with_tears), size=noise.sample, replace=False)
    return [with_tears[i] for i in sorted(int(i) for i in picked)]


def flip_in_tear(test_display, reference_display, tear_mask, *, bits: int,
                 ppd: float) -> float:
    """The mean of FLIP's error map (LDR, at ``ppd``) of display code values ``test_display``
    against ``reference_display`` ((h, w, 3+) uint8 or uint16 of ``bits`` bits) over the
    pixels where ``tear_mask`` > 0."""
    import flip_evaluator

    top = np.float32(2**bits - 1)
    ref = reference_display[..., :3].astype(np.float32) / top
    test = test_display[..., :3].astype(np.float32) / top
    fmap, _, _ = flip_evaluator.evaluate(ref, test, "LDR", applyMagma=False,
                                         parameters={"ppd": float(ppd)})
    fmap = np.asarray(fmap)
    if fmap.ndim == 3:
        fmap = fmap[..., 0]
    tear = np.asarray(tear_mask) > 0
    return float(fmap[tear].mean())


def _budget(study):
    if getattr(study, "noise", None) is None:
        raise InputError(f"study {study.name!r}: key 'noise': the study has no [noise] table")
    return study.noise


def _settings(stim, spp: int, seed: int):
    """The stimulus's render settings at ``spp`` and ``seed``, validated (a stratified sampler
    needs a square spp: Mitsuba would round any other)."""
    from pydantic import ValidationError

    s = stim.settings
    try:
        return type(s).model_validate({**s.model_dump(), "spp": int(spp), "seed": int(seed)})
    except ValidationError as err:
        msg = err.errors()[0]["msg"]
        raise ValueError(msg.removeprefix("Value error, ")) from None


def _check_spp(study, drawn, where: str) -> None:
    """Every candidate and the reference are spp each measured stimulus's settings accept,
    or an :class:`InputError` naming the key, before anything renders."""
    noise = study.noise
    for key, values in (("noise.candidates", noise.candidates),
                        ("noise.reference_spp", (noise.reference_spp,))):
        for item in drawn:
            bad, why = [], ""
            for n in values:
                try:
                    _settings(item.stimulus, n, 0)
                except ValueError as err:
                    bad.append(n)
                    why = why or str(err)
            if bad:
                sampler = item.stimulus.settings.sampler
                hint = (" (e.g. candidates = [4, 9, 16, 36, 64, 144, 256], reference_spp = 1024)"
                        if sampler in ("stratified", "multijitter") else "")
                raise InputError(f"{where}: key {key!r}: {', '.join(map(str, bad))} spp cannot "
                                 f"render with render.sampler = {sampler!r} ({why}): give spp it "
                                 f"takes{hint}, or another sampler")


class _Scene:
    """One loaded with-tear scene of a stimulus, brought to any of its times and rendered at
    any spp and seed."""

    def __init__(self, renderer):
        self.renderer = renderer
        self.live = None
        self.time = None

    def at(self, frame) -> None:
        from render.live import LiveScene

        if self.live is not None and self.time == frame.time:
            return
        if self.live is not None and self.live.accepts(self.renderer, frame, True):
            self.live.update(self.renderer, frame, True)
        else:
            self.close()
            self.live = LiveScene(self.renderer, frame, True)
        self.time = frame.time

    def render(self, settings):
        from render.pair import render_loaded

        return render_loaded(self.live.scene, settings, with_tear=True)

    def close(self) -> None:
        if self.live is not None:
            self.live.close()
            self.live = None
            self.time = None
            gc.collect()


def choose_spp(study, stimuli, *, ppd: float | None = None, variant: str | None = None,
               face=None) -> tuple[int, dict]:
    """The spp a study renders at for its noise budget (``study.noise``, see the module text),
    and the table of what was measured.

    Parameters
    ----------
    study : StudySpec
        With a ``[noise]`` table.
    stimuli : list of StudyStimulus
        The study's stimuli (:func:`fxgen.spec.study.resolve_study`).
    ppd : float, optional
        FLIP's pixels per degree (a study's ``Viewing.pixels_per_degree``); default
        :data:`render.metrics.FLIP_PPD`.
    variant : str, optional
        The Mitsuba variant (default: each stimulus's settings).
    face : Face, optional
        A face given in code for every stimulus (as in :func:`cli.jobs.run_study`).

    Returns
    -------
    (int, dict)
        The chosen spp, and a JSON-able table: ``flip_max``, ``reference_spp``, ``ppd``,
        ``candidates``, ``sample_seed``, ``chosen_spp``, ``seconds`` and ``stimuli``: per
        measured stimulus its ``stimulus_id``, ``name``, ``time``, ``tear_pixels``,
        ``reference_seed``, ``flip`` (candidate spp as a string -> mean FLIP inside the tear,
        the candidates measured, in increasing order) and ``met_at`` (its first candidate within
        the budget, or None); ``skipped``: the drawn stimuli whose tear is never seen.

    Raises
    ------
    InputError
        Naming ``noise`` where no sampled stimulus shows its tear at any time; naming
        ``noise.flip_max`` where no candidate meets the budget in every measured stimulus
        (with the best FLIP reached, at which spp, in which stimulus). The error's ``table``
        attribute holds what was measured.
    """
    from cli.jobs import FaceCache, _display
    from fxgen.frames import FrameSource
    from render.metrics import FLIP_PPD
    from render.pair import Renderer

    start = _time.perf_counter()
    noise = _budget(study)
    ppd = FLIP_PPD if ppd is None else float(ppd)
    where = f"study {study.name!r}"
    drawn = draw_sample(study, stimuli)
    _check_spp(study, drawn, where)
    log.info("noise: measuring %d of %d stimuli (seed %d) against %d spp references, "
             "candidates %s, FLIP budget %g inside the tear at %.3g pixels per degree",
             len(drawn), len(stimuli), noise.seed, noise.reference_spp,
             list(noise.candidates), noise.flip_max, ppd)
    faces = FaceCache(face)
    rows, skipped = [], []
    table = {"flip_max": noise.flip_max, "reference_spp": noise.reference_spp,
             "ppd": round(ppd, 3), "candidates": list(noise.candidates),
             "sample_seed": noise.seed, "chosen_spp": None, "stimuli": rows, "skipped": skipped}
    for item in drawn:
        stim = item.stimulus
        source = FrameSource.for_stimulus(stim, faces.get(stim))
        ref_seed = reference_seed(stim.settings.seed)
        # the scene's sampler seed reaches the samples as well as mi.render's: the reference
        # renders from a scene loaded with its seed, the candidates from one with theirs
        scene = _Scene(Renderer(replace(stim, settings=_settings(stim, 1, ref_seed)),
                                variant=variant))
        try:
            # the time its tear covers the most pixels (the first such), from 1-spp renders
            best_t, best_px, frames = None, 0.0, {}
            for t in stim.times:
                frames[t] = frame = source.at(t)
                scene.at(frame)
                px = float(np.asarray(scene.render(scene.renderer.settings).tear_mask).sum())
                if px > best_px:
                    best_t, best_px = t, px
            if best_t is None:
                log.warning("noise: stimulus %s (%s): its tear is not seen at any time (%s); "
                            "skipped", stim.id, stim.name,
                            ", ".join(f"{t:g}" for t in stim.times))
                skipped.append({"stimulus_id": stim.id, "name": stim.name,
                                "reason": "tear not seen at any time"})
                continue
            scene.at(frames[best_t])
            ref = scene.render(_settings(stim, noise.reference_spp, ref_seed))
        finally:
            scene.close()
        mask = ref.tear_mask
        ref_display = _display(stim, ref)
        log.info("noise: stimulus %s (%s) at t=%g: %.1f tear pixels; reference %d spp "
                 "(seed %d) in %.2f s", stim.id, stim.name, best_t, best_px,
                 noise.reference_spp, ref_seed, ref.seconds)
        flips: dict[str, float] = {}
        met = None
        scene = _Scene(Renderer(replace(stim, settings=_settings(stim, 1, stim.settings.seed)),
                                variant=variant))
        try:
            scene.at(frames[best_t])
            for spp in noise.candidates:
                img = scene.render(_settings(stim, spp, stim.settings.seed))
                value = flip_in_tear(_display(stim, img), ref_display, mask,
                                     bits=stim.settings.png_bits, ppd=ppd)
                flips[str(spp)] = value
                ok = value <= noise.flip_max
                log.info("noise: stimulus %s: %d spp: FLIP %.4f inside the tear (%s %g)",
                         stim.id, spp, value, "within" if ok else "over", noise.flip_max)
                if ok:
                    met = spp
                    break
        finally:
            scene.close()
        rows.append({"stimulus_id": stim.id, "name": stim.name, "time": float(best_t),
                     "tear_pixels": best_px, "reference_seed": ref_seed, "flip": flips,
                     "met_at": met})
    table["seconds"] = round(_time.perf_counter() - start, 3)
    if not rows:
        err = InputError(f"{where}: key 'noise': no sampled stimulus shows a tear (of "
                         f"{len(drawn)} drawn with noise.seed = {noise.seed}, none has its "
                         "tear in view at any of its times): nothing to measure the noise in")
        err.table = table
        raise err
    failing = [r for r in rows if r["met_at"] is None]
    if failing:
        def best(r):
            spp, value = min(r["flip"].items(), key=lambda kv: (kv[1], int(kv[0])))
            return value, int(spp)

        worst = max(failing, key=lambda r: best(r)[0])
        value, spp = best(worst)
        others = (f" ({len(failing)} of {len(rows)} measured stimuli are over it)"
                  if len(failing) > 1 else "")
        err = InputError(
            f"{where}: key 'noise.flip_max' = {noise.flip_max:g}: no candidate spp "
            f"({', '.join(map(str, noise.candidates))}) keeps FLIP inside the tear within it; "
            f"the best reached was {value:.4f} at {spp} spp in stimulus {worst['name']} "
            f"({worst['stimulus_id']}, t={worst['time']:g}){others}: add larger "
            "'noise.candidates' (with 'noise.reference_spp' at least 4 times the largest) or "
            "raise 'noise.flip_max'")
        err.table = table
        raise err
    chosen = max(r["met_at"] for r in rows)
    table["chosen_spp"] = chosen
    log.info("noise: %d spp meets FLIP %g inside the tear in all %d measured stimuli "
             "(%.1f s)", chosen, noise.flip_max, len(rows), table["seconds"])
    return chosen, table
