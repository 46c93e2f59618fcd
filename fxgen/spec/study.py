"""Studies: a grid of factors expanded to stimuli (``scenes/studies/*.toml``).

A study spec holds what every stimulus shares (``[base]``: camera, lights, render, skin model,
seed, any stimulus key) and the factors crossed to make the set (``[factors]``: faces,
expression lists, tear lists, times; and ``[[vary]]``: any other stimulus key, each a named
factor whose levels are crossed with the rest, or zipped with the factors of the same
``group``). Every combination is one stimulus, shown at every time as a with-tear /
without-tear pair. ``[viewing]`` (optional) states how the images are shown: the viewing
distance and the display's pixel density give each image's size in degrees of visual angle
(:class:`Viewing`); it does not reach the renderer, so no id depends on it.

A ``[[vary]]`` key is a dotted path into the stimulus spec: ``camera``, ``lights``,
``render.spp``, ``face.skin_tone``, ``face.redness.eyes``, ``skin_model``; ``tear.<key>``
(``tear.width_mm``, ``tear.timing.c``, ``tear.full_height_mm``) sets that key of every tear of
the stimulus whose kind has it (a preset named in the tear list is read and the key set on
it), and ``expression.intensity`` the intensity of every expression. A level's label (for
tables and file names) is given in ``labels`` or made from the value.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Strict, Tag, field_validator, model_validator

from fxgen.errors import InputError
from fxgen.spec._base import (Integer, Model, Seed, merge, preset_path, read_toml, stable_hash,
                              validate)
from fxgen.spec.stimulus import ResolvedStimulus, StimulusSpec, resolve
from fxgen.spec.tear import DripTear, PoolTear, ShedTear

__all__ = ["Clip", "Design", "Factors", "Matching", "NoiseBudget", "StudySpec", "StudyStimulus",
           "Vary", "Viewing", "clip_links", "clip_pair_id", "clip_video_id", "counterbalance", "design_units",
           "expand", "load_study", "resolve_study", "visual_angle_deg"]

#: Stimulus keys that are factors of a study, never part of its base.
FACTOR_KEYS = ("face", "expressions", "tears", "times")


#: Most frames one clip may have.
MAX_CLIP_FRAMES = 600
#: Highest frame rate of a clip.
MAX_CLIP_FPS = 120.0


class Clip(Model):
    """A time level that is a clip: the stimulus from ``clip[0]`` to ``clip[1]`` seconds at
    ``fps`` frames per second (``{ clip = [0.0, 2.0], fps = 12 }`` among ``[factors] times``).

    Every frame is an image of the study like any other (with and without the tear, rendered
    once, in the manifest and ``pairs.csv``); the clip's pair is two videos of those frames,
    the with-tear and the without-tear one (:mod:`outputs.clips`).

    Attributes
    ----------
    clip : (float, float)
        Its first and last time, in seconds (the last is a frame where it lies on the frame
        grid, within 1e-9 frames).
    fps : float
        Frames per second (of the rendering and of the videos).
    label : str, optional
        Its name in tables and file names (default ``clip<start>-<end>s``).
    """

    clip: tuple[float, float]
    fps: Annotated[float, Field(gt=0.0, le=MAX_CLIP_FPS)] = 12.0
    label: str | None = None

    @field_validator("clip")
    @classmethod
    def _range(cls, v: tuple[float, float]) -> tuple[float, float]:
        start, end = v
        if not (math.isfinite(start) and math.isfinite(end)):
            raise ValueError("the clip's start and end must be finite seconds")
        if not end > start:
            raise ValueError(f"expected [start, end] with end > start, got [{start:g}, {end:g}]")
        return v

    @field_validator("label")
    @classmethod
    def _label(cls, v: str | None) -> str | None:
        if v is not None and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.+=-]*", v):
            raise ValueError(f"{v!r}: use letters, digits and '_.+=-' (it names files)")
        return v

    @model_validator(mode="after")
    def _frames(self) -> Clip:
        n = self.frame_count
        if n < 2:
            raise ValueError(f"[{self.clip[0]:g}, {self.clip[1]:g}] s at {self.fps:g} fps is "
                             f"{n} frame: a clip needs at least 2 (a longer range or a higher "
                             "fps)")
        if n > MAX_CLIP_FRAMES:
            raise ValueError(f"[{self.clip[0]:g}, {self.clip[1]:g}] s at {self.fps:g} fps is {n} "
                             f"frames, more than {MAX_CLIP_FRAMES}")
        return self

    @property
    def frame_count(self) -> int:
        return math.floor((self.clip[1] - self.clip[0]) * self.fps + 1e-9) + 1

    @property
    def frame_times(self) -> tuple[float, ...]:
        """Each frame's time: ``start + i / fps`` (rounded to 1e-9 s, so that a frame and a
        still time written alike are the same time)."""
        return tuple(round(self.clip[0] + i / self.fps, 9) for i in range(self.frame_count))

    @property
    def name(self) -> str:
        return self.label or f"clip{self.clip[0]:g}-{self.clip[1]:g}s"

    @property
    def duration_s(self) -> float:
        """How long the video plays: frames / fps."""
        return self.frame_count / self.fps


def _time_kind(v) -> str:
    return "clip" if isinstance(v, (dict, Clip)) else "time"


#: A ``times`` level: seconds, or a clip table (errors name ``times.<i>.clip.<key>``).
TimeLevel = Annotated[Annotated[float, Tag("time")] | Annotated[Clip, Tag("clip")],
                      Discriminator(_time_kind)]


class Factors(Model):
    #: Face tables as in a stimulus spec's ``[face]`` (``seed``, ``skin_tone``, ``params`` or
    #: ``mesh`` + ``landmarks``); the default is the average head.
    faces: tuple[dict[str, Any], ...] = ({},)
    #: Expression lists (each a list of presets, or ``{ preset, intensity }`` tables); ``[]`` is
    #: the neutral face.
    expressions: tuple[tuple[str | dict[str, Any], ...], ...] = ((),)
    #: Tear lists (each a list of tear presets or tear tables).
    tears: tuple[tuple[str | dict[str, Any], ...], ...]
    #: Times in seconds (each a pair of images) and clips (``{ clip = [start, end], fps }``,
    #: each a pair of videos, :class:`Clip`).
    times: tuple[TimeLevel, ...] = (1.0,)

    @field_validator("faces", "expressions", "tears", "times")
    @classmethod
    def _not_empty(cls, v):
        if not v:
            raise ValueError("give at least one level")
        return v

    @field_validator("times")
    @classmethod
    def _distinct_times(cls, v):
        stills = [t for t in v if not isinstance(t, Clip)]
        if any(not math.isfinite(t) for t in stills):
            raise ValueError("times must be finite numbers of seconds")
        if len(set(stills)) != len(stills):
            raise ValueError("a time is given twice")
        names = [c.name for c in v if isinstance(c, Clip)]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"two clips are named {dup[0]!r}: give them different 'label's")
        return v

    @property
    def still_times(self) -> tuple[float, ...]:
        """The times that are pairs of images, in the order given."""
        return tuple(float(t) for t in self.times if not isinstance(t, Clip))

    @property
    def clips(self) -> tuple[Clip, ...]:
        return tuple(t for t in self.times if isinstance(t, Clip))

    @property
    def render_times(self) -> tuple[float, ...]:
        """Every time an image is rendered at: the still times and every clip's frames, once
        each, in increasing order."""
        times = set(self.still_times)
        for c in self.clips:
            times.update(c.frame_times)
        return tuple(sorted(times))

    @field_validator("tears")
    @classmethod
    def _each_has_a_tear(cls, v):
        for i, level in enumerate(v):
            if not level:
                raise ValueError(f"level {i} has no tear (every pair's without-tear image is the "
                                 "tear-free stimulus already)")
        return v


#: The label of a ``[[vary]]`` factor in a stimulus it does not apply to (a tear key that none of
#: its tears has): the stimulus is made once, not once per level.
NOT_APPLICABLE = "n/a"
#: The tear models a ``tear.<key>`` factor can set a key of.
_TEAR_MODELS = {"drip": DripTear, "shed": ShedTear, "pool": PoolTear}


class Vary(Model):
    """A factor over any stimulus key (module text).

    Attributes
    ----------
    name : str
        The factor's name: a column of the manifests and exports, and part of file names.
    key : str
        A dotted path into the stimulus spec (``camera``, ``render.spp``, ``face.skin_tone``),
        or ``tear.<key>`` / ``expression.intensity`` for every tear / expression.
    levels : list
        The values; at least one.
    labels : list of str, optional
        A readable name per level (default: made from the value).
    group : str, optional
        Factors of one group are zipped (level i with level i; they must have as many levels);
        groups and ungrouped factors are crossed.
    """

    name: str
    key: str
    levels: tuple[Any, ...]
    labels: tuple[str, ...] | None = None
    group: str | None = None

    @field_validator("name")
    @classmethod
    def _safe(cls, v: str) -> str:
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", v):
            raise ValueError("use letters, digits and '_', starting with a letter (it names a "
                             "column)")
        if v in _RESERVED_COLUMNS:
            raise ValueError(f"{v!r} is a column fxgen writes already; choose another name")
        return v

    @field_validator("key")
    @classmethod
    def _known(cls, v: str) -> str:
        parts = v.split(".")
        if not all(parts):
            raise ValueError(f"{v!r}: expected a dotted key such as 'camera' or 'render.spp'")
        head = parts[0]
        if head == "tear":
            if len(parts) < 2 or parts[1] in ("kind", "side", "name"):
                raise ValueError(f"{v!r}: expected tear.<key> of a tear's shape or timing "
                                 "(tear.width_mm, tear.timing.c), not its kind, side or name")
            if not any(parts[1] in m.model_fields for m in _TEAR_MODELS.values()):
                raise ValueError(f"{v!r}: no tear kind has a key {parts[1]!r}")
            return v
        if head == "expression":
            if parts[1:] != ["intensity"]:
                raise ValueError(f"{v!r}: the only expression key is expression.intensity")
            return v
        if head in ("expressions", "tears", "times") or v == "face":
            raise ValueError(f"{v!r} is a factor of [factors] already")
        if head not in StimulusSpec.model_fields:
            valid = ", ".join(sorted(set(StimulusSpec.model_fields) - {"expressions", "tears",
                                                                         "times", "description"}))
            raise ValueError(f"unknown stimulus key {head!r}; valid: {valid}, or tear.<key>, "
                             "expression.intensity")
        return v

    @field_validator("levels")
    @classmethod
    def _some(cls, v):
        if not v:
            raise ValueError("give at least one level")
        return v

    @field_validator("labels")
    @classmethod
    def _labels(cls, v, info):
        levels = info.data.get("levels")
        if v is not None and levels is not None and len(v) != len(levels):
            raise ValueError(f"{len(v)} labels for {len(levels)} levels")
        if v is not None and len(set(v)) != len(v):
            raise ValueError("the labels must differ")
        return v

    @property
    def level_labels(self) -> tuple[str, ...]:
        if self.labels is not None:
            return self.labels
        out = tuple(_value_label(x) for x in self.levels)
        if len(set(out)) != len(out):  # tables that differ beyond their preset name
            out = tuple(f"{lab}-{stable_hash(x)[:6]}" for lab, x in zip(out, self.levels))
        return out

    @property
    def reaches_without_tear(self) -> bool:
        """Whether the factor changes the without-tear image (a tear key does not)."""
        return not self.key.startswith("tear.")


#: Columns fxgen writes in manifests (a ``[[vary]]`` name may not take one).
_RESERVED_COLUMNS = frozenset({
    "face", "face_label", "expressions", "tears", "time", "tear", "image_id", "pair_id",
    "stimulus_id", "expression_level", "tear_level", "png", "exr", "label", "list",
    # an image's size as shown ([viewing])
    "width_deg", "height_deg", "width_cm", "height_cm",
    # the rest of an image's and a pair's manifest row
    "png_sha256", "exr_sha256", "variance_exr", "variance_exr_sha256", "spp", "seed",
    "resolution", "integrator", "variant", "threads", "cpu", "render_seconds",
    "mean_luminance", "nonfinite_pixels", "dropped_samples", "exposure_ev", "face_luminance",
    "face_luminance_shown", "with_image", "without_image", "tear_pixels", "differing_pixels",
    "mean_abs_diff_in_tear", "mean_abs_diff_around_tear", "max_abs_diff_outside_diff_mask",
    "flip_mean", "flip_mean_in_tear", "flip_visible_share", "flip_visible_threshold", "flip_ppd",
    # the experiment files' columns (outputs.exports; a test keeps the two lists in step)
    "expressions_code", "face_code", "tear_code", "tears_code", "time_code", "time_s",
    "image", "image_file", "list_name", "list_order", "pair_ids", "stimulus", "source",
    "source_code", "photograph", "trial_type", "trial_index", "time_elapsed",
    "plugin_version", "rt", "response", "rt_key_duration", "success", "timeout",
    "failed_images", "failed_audio", "failed_video", "phase", "trial_number", "study", "page",
    "participant", "order_seed", "fxgen_version", "jspsych_version", "started",
    "image_natural_width", "image_natural_height", "sadness", "judgement",
    "judged_source",
    # clips: their manifest rows, their trial rows and the pages' data about them
    "clip", "clip_code", "clip_id", "clip_pair_id", "with_clip", "without_clip", "webm", "mp4",
    "movie", "frames_dir", "webm_sha256", "mp4_sha256", "start_s", "end_s", "fps", "frames",
    "duration_s", "frame_images", "frame_pairs", "tear_pixels_max", "frames_with_tear_seen",
    "webm_max_abs_diff_outside_diff_mask", "mp4_max_abs_diff_outside_diff_mask",
    "stimulus_kind", "webm_file", "movie_file", "video_natural_width", "video_natural_height"})


def _value_label(x) -> str:
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, (int, float)):
        return f"{x:g}"
    if isinstance(x, str):
        return Path(x).stem if x.endswith(".toml") else x
    if isinstance(x, dict) and isinstance(x.get("preset"), str):
        extra = {k: v for k, v in x.items() if k != "preset"}
        return Path(x["preset"]).stem + ("" if not extra else "-" + stable_hash(extra)[:6])
    if isinstance(x, (list, tuple)) and all(isinstance(e, (int, float)) for e in x):
        return "x".join(f"{e:g}" for e in x)
    return stable_hash(x)[:8]


class Design(Model):
    """How a study's pairs are split over participants' lists (``[design]``).

    Attributes
    ----------
    lists : {"latin", "all"} or None
        None (the default): ``latin`` where the study's pairs can be counterbalanced, else
        only the list of every image (and a warning). ``latin``: two counterbalanced lists, A
        and B, each holding one image of
        every pair, with-tear in A for half the pairs and in B for the other half (a 2 x 2 Latin
        square of pairs' halves by lists), so that no participant sees both images of a pair
        and each list shows as many with- as without-tear images; it needs an even number of
        pairs. ``all``: one list with every image.
    repetitions : int
        How often each image is shown in a list.
    shuffle_seed : int
        The seed of each list's trial order (the order is recorded in the exports).
    """

    lists: Literal["latin", "all"] | None = None
    repetitions: Integer = Field(default=1, ge=1, le=100)
    shuffle_seed: Seed = 0


#: A number > 0 (finite: the models refuse inf and nan).
Positive = Annotated[float, Strict(), Field(gt=0.0)]


def visual_angle_deg(size_cm: float, distance_cm: float) -> float:
    """The visual angle, in degrees, of a size ``size_cm`` seen face-on from ``distance_cm``
    (centred on the line of sight): ``2 atan(s / 2d)``, exact, not the small-angle
    approximation ``s / d`` rad.

    Examples
    --------
    >>> round(visual_angle_deg(1.0, 57.29), 3)  # 1 cm at 57.29 cm: one degree
    1.0
    """
    return math.degrees(2.0 * math.atan(size_cm / (2.0 * distance_cm)))


class Viewing(Model):
    """How the images are shown (``[viewing]``): from how far, on what display, at what scale.

    Attributes
    ----------
    distance_cm : float
        From the eye to the screen.
    pixels_per_cm : float, optional
        The display's pixel density (37.8 for 96 dpi); or give ``screen_width_cm`` and
        ``screen_width_px`` (the screen's visible width and its width in pixels) instead.
    screen_width_cm, screen_width_px : float, optional
        The other way to give the pixel density: ``screen_width_px / screen_width_cm``.
    scale : float
        Each image is shown at ``scale`` times its size in pixels (1: pixel for pixel).

    An image ``w`` pixels wide is then ``w / pixels_per_cm * scale`` cm wide on the screen and
    :func:`visual_angle_deg` of that wide (:meth:`image_size`).
    """

    distance_cm: Positive
    pixels_per_cm: Positive | None = None
    screen_width_cm: Positive | None = None
    screen_width_px: Positive | None = None
    scale: Positive = 1.0

    @model_validator(mode="after")
    def _one_density(self) -> Viewing:
        screen = (self.screen_width_cm, self.screen_width_px)
        if self.pixels_per_cm is not None and any(v is not None for v in screen):
            raise ValueError("give the pixel density one way: 'viewing.pixels_per_cm', or "
                             "'viewing.screen_width_cm' and 'viewing.screen_width_px', not both")
        if self.pixels_per_cm is None:
            if all(v is None for v in screen):
                raise ValueError("give the display's pixel density: 'viewing.pixels_per_cm' "
                                 "(e.g. 37.8 for 96 dpi), or 'viewing.screen_width_cm' and "
                                 "'viewing.screen_width_px' (positive numbers)")
            if None in screen:
                missing = "screen_width_cm" if self.screen_width_cm is None else "screen_width_px"
                raise ValueError(f"'viewing.{missing}' is missing: 'viewing.screen_width_cm' and "
                                 "'viewing.screen_width_px' go together (positive numbers), or "
                                 "give 'viewing.pixels_per_cm'")
        return self

    @property
    def density(self) -> float:
        """The display's pixels per cm, however given."""
        if self.pixels_per_cm is not None:
            return float(self.pixels_per_cm)
        return float(self.screen_width_px) / float(self.screen_width_cm)

    def size_cm(self, pixels: float) -> float:
        """How long ``pixels`` of an image are on the screen, in cm (``scale`` applied)."""
        return pixels / self.density * self.scale

    @property
    def pixels_per_degree(self) -> float:
        """Image pixels per degree of visual angle at the centre of the screen (FLIP's ``ppd``):
        one degree spans ``2 d tan(0.5 deg)`` cm there."""
        return 2.0 * self.distance_cm * math.tan(math.radians(0.5)) * self.density / self.scale

    def degrees(self, pixels: float) -> float:
        """The visual angle of ``pixels`` of an image, in degrees."""
        return visual_angle_deg(self.size_cm(pixels), self.distance_cm)

    def image_size(self, width_px: float, height_px: float) -> dict[str, float]:
        """An image's size as shown: ``width_deg``, ``height_deg`` (degrees of visual angle)
        and ``width_cm``, ``height_cm`` (on the screen), rounded to 3 decimals."""
        return {"width_deg": round(self.degrees(width_px), 3),
                "height_deg": round(self.degrees(height_px), 3),
                "width_cm": round(self.size_cm(width_px), 3),
                "height_cm": round(self.size_cm(height_px), 3)}

    def describe(self) -> str:
        """In words: ``57 cm from the screen, 37.8 px/cm, at scale 1``."""
        how = (f"{self.pixels_per_cm:g} px/cm" if self.pixels_per_cm is not None else
               f"{self.screen_width_px:g} px across {self.screen_width_cm:g} cm "
               f"({self.density:.4g} px/cm)")
        return f"{self.distance_cm:g} cm from the screen, {how}, at scale {self.scale:g}"


class Matching(Model):
    """Luminance matching across faces (``[matching]``): each pair's display exposure set so
    that the face in its without-tear image has the mean luminance ``face_luminance``.

    Attributes
    ----------
    face_luminance : float
        The target: the mean relative luminance Y (sRGB primaries, linear, 0 black to 1 the
        display's white) of the pixels the head covers (hair and eyes included; where the
        camera ray meets the head) in the displayed image, before the display's clipping.
        Both images of a pair get the same exposure, so the pair still differs only where the
        tear's light goes; the EXR images stay as rendered (linear, unexposed).
    """

    face_luminance: Annotated[float, Strict(), Field(gt=0.0, lt=1.0)]


class NoiseBudget(Model):
    """Samples per pixel chosen for the noise (``[noise]``): the fewest of ``candidates`` at
    which the Monte Carlo noise inside the tear is under ``flip_max``, measured with FLIP
    against a converged reference (``reference_spp``) on a sample of the study's stimuli
    (:func:`cli.noise.choose_spp`).

    Each sampled stimulus is measured at the time its tear covers the most pixels (a stimulus
    whose tear is never in view is skipped): its with-tear image at each candidate spp (its
    own seed, as the study renders it) against the reference (another seed, so that the two
    noises are independent), both as display images, by the mean of FLIP's error map over the
    pixels the tear covers. The tear mask does not depend on the spp; no image id depends on
    this table, only on the spp it chooses.

    Attributes
    ----------
    flip_max : float
        The largest mean FLIP error inside the tear (LDR display images, at the study's
        viewing's pixels per degree where it has ``[viewing]``) of a candidate render against
        the reference; 0 < flip_max < 1.
    reference_spp : int
        Samples per pixel of the converged reference (at least 4 times the largest candidate).
    candidates : list of int
        The spp tried, in increasing order; the study renders at the first that meets the
        budget in every sampled stimulus.
    sample : int
        How many stimuli (with tears) are measured, drawn with ``seed``.
    seed : int
        Which stimuli are drawn.
    """

    flip_max: Annotated[float, Strict(), Field(gt=0.0, lt=1.0)]
    reference_spp: Integer = Field(default=1024, ge=16)
    candidates: tuple[Integer, ...] = (4, 9, 16, 36, 64, 144, 256)
    sample: Integer = Field(default=2, ge=1)
    seed: Seed = 0

    @field_validator("candidates")
    @classmethod
    def _increasing(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v:
            raise ValueError("give at least one candidate spp")
        if any(c < 1 for c in v) or any(b <= a for a, b in zip(v, v[1:], strict=False)):
            raise ValueError(f"expected positive spp in increasing order, got {list(v)}")
        return v

    @model_validator(mode="after")
    def _reference_above(self) -> NoiseBudget:
        if self.reference_spp < 4 * self.candidates[-1]:
            raise ValueError(f"'noise.reference_spp' = {self.reference_spp} is not converged "
                             f"against the largest candidate ({self.candidates[-1]} spp): give "
                             f"at least {4 * self.candidates[-1]}")
        return self


def counterbalance(pairs: list[tuple[str, str, str]], design: Design, *,
                   where: str = "study", links=()) -> dict[str, list[tuple[str, str]]]:
    """The lists of a design: list name -> [(pair id, "with" or "without"), ...] in the pairs'
    order, each ``design.repetitions`` times. ``pairs``: (pair id, with-tear image id,
    without-tear image id) each.

    ``latin``: pairs that share an image (a face's pairs at one time share the without-tear
    image) form one group; the groups alternate, in the order of their first pair: a group
    at an even position puts its with-tear images in list A and its without-tear images in B,
    the next the other way round. No list then holds both images of any pair. Where that does
    not give both lists as many with-tear images (an odd number of groups of equal size), the
    design cannot counterbalance: :class:`InputError` naming ``design.lists``. ``links``: more
    (id, id) that belong to one group (:func:`design_units`: a clip's videos and its stimulus's
    images).
    """
    reps = design.repetitions
    if design.lists == "all":  # (None is taken as latin here: the caller decides)
        return {"all": [(p, tag) for p, _, _ in pairs for tag in ("with", "without")
                        for _ in range(reps)]}
    parent: dict[str, str] = {}

    def root(i: str) -> str:
        parent.setdefault(i, i)
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for _, w, wo in pairs:
        parent[root(w)] = root(wo)
    for a, b in links:
        parent[root(a)] = root(b)
    order: dict[str, int] = {}
    for _, w, _ in pairs:
        order.setdefault(root(w), len(order))
    lists: dict[str, list[tuple[str, str]]] = {"A": [], "B": []}
    for p, w, _ in pairs:
        first, second = ("A", "B") if order[root(w)] % 2 == 0 else ("B", "A")
        lists[first] += [(p, "with")] * reps
        lists[second] += [(p, "without")] * reps
    with_a = sum(t == "with" for _, t in lists["A"])
    with_b = sum(t == "with" for _, t in lists["B"])
    if with_a != with_b:
        raise InputError(f"{where}: key 'design.lists': the two-list Latin square cannot "
                         f"counterbalance these {len(pairs)} pairs ({len(order)} groups of pairs "
                         f"that share an image; list A would get {with_a // reps} with-tear "
                         f"images, B {with_b // reps}): add or drop a level, or use "
                         "lists = \"all\"")
    return lists


class StudySpec(Model):
    name: str
    description: str = ""
    #: Stimulus-spec keys every stimulus shares (camera, lights, render, skin_model, seed...).
    base: dict[str, Any] = Field(default_factory=dict)
    factors: Factors
    #: Factors over any other stimulus key (module text).
    vary: tuple[Vary, ...] = ()
    #: How the pairs are split into participants' lists.
    design: Design = Field(default_factory=Design)
    #: How the images are shown (their size in degrees of visual angle); None: not stated.
    viewing: Viewing | None = None
    #: Each pair's display exposure set for one mean face luminance; None: the spec's own.
    matching: Matching | None = None
    #: spp chosen for a noise budget inside the tear; None: the spec's own spp.
    noise: NoiseBudget | None = None

    @field_validator("vary")
    @classmethod
    def _vary(cls, v: tuple[Vary, ...]) -> tuple[Vary, ...]:
        names = [f.name for f in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"two factors are named {dup[0]!r}")
        keys = [f.key for f in v]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ValueError(f"two factors set the key {dup[0]!r}")
        groups: dict[str, list[Vary]] = {}
        for f in v:
            if f.group is not None:
                groups.setdefault(f.group, []).append(f)
        for g, fs in groups.items():
            n = {len(f.levels) for f in fs}
            if len(n) > 1:
                detail = ", ".join(f"{f.name} has {len(f.levels)}" for f in fs)
                raise ValueError(f"group {g!r} zips factors with unequal numbers of levels "
                                 f"({detail}); zipped factors need as many levels each")
        return v

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", v):
            raise ValueError("use letters, digits, '_', '-' and '.' only (it names a folder)")
        return v

    @field_validator("base")
    @classmethod
    def _no_factor_keys(cls, v: dict) -> dict:
        clash = sorted(set(FACTOR_KEYS) & set(v))
        if clash:
            raise ValueError(f"{', '.join(clash)} belong in [factors], not [base]")
        return v


def load_study(path) -> tuple[StudySpec, Path]:
    """Read and validate a study spec, given by path or by the name of a preset in
    ``scenes/studies/`` (``demo``); errors name the file and key."""
    path = preset_path("studies", path)
    return validate(StudySpec, read_toml(path), str(path)), path.parent


def _face_label(face: dict) -> str:
    if not face:
        return "average"
    if face.get("mesh"):
        parts = [Path(str(face["mesh"])).stem]
    else:
        parts = ["procedural"] if face.get("model") == "procedural" else []
        parts += [f"seed{face['seed']}"] if face.get("seed") is not None else ["average"]
        parts += [f"{k}={v:g}" for k, v in sorted(face.get("params", {}).items())]
        if face.get("identity"):
            parts.append("identity" + stable_hash(list(face["identity"]))[:6])
        if face.get("hair") is not None:
            parts.append("hair-" + ("+".join(face["hair"]) or "none"))
        for region, amount in sorted((face.get("redness") or {}).items()):
            if amount:
                parts.append(f"red-{region}{amount:g}")
    if face.get("skin_relief") is not None:
        parts.append(f"relief{face['skin_relief']:g}")
    if face.get("skin_tone") is not None:
        parts.append(f"tone{face['skin_tone']:g}")
    return "-".join(parts)


def _expression_label(entry) -> str:
    if isinstance(entry, str):
        return Path(entry).stem
    name = Path(str(entry.get("preset", "expression"))).stem
    intensity = entry.get("intensity", 1.0)
    return name if intensity == 1.0 else f"{name}@{intensity:g}"


def _tear_label(tear) -> str:
    if isinstance(tear, str):
        return Path(tear).stem
    return str(tear.get("name") or f"{tear.get('kind', 'tear')}_{tear.get('side', 'left')}")


def _vary_cells(vary: tuple[Vary, ...]) -> list[list[tuple[Vary, int]]]:
    """Every combination of the ``[[vary]]`` factors' levels: a list of (factor, level index)
    per cell; factors of one group zipped, the groups and the ungrouped crossed."""
    blocks: list[list[list[tuple[Vary, int]]]] = []
    grouped: dict[str, list[Vary]] = {}
    for f in vary:
        if f.group is None:
            blocks.append([[(f, i)] for i in range(len(f.levels))])
        else:
            grouped.setdefault(f.group, []).append(f)
    for fs in grouped.values():
        blocks.append([[(f, i) for f in fs] for i in range(len(fs[0].levels))])
    return [sum(combo, []) for combo in itertools.product(*blocks)]


def _set(table: dict, path: list[str], value) -> dict:
    """A copy of ``table`` with the nested key ``path`` set to ``value``."""
    out = dict(table)
    if len(path) == 1:
        out[path[0]] = value
    else:
        inner = out.get(path[0])
        out[path[0]] = _set(inner if isinstance(inner, dict) else {}, path[1:], value)
    return out


def _tear_table(entry, base_dir: Path | None) -> dict:
    """A tear entry as a table (a preset or file read; its name kept as the tear's name)."""
    if isinstance(entry, dict):
        return dict(entry)
    text = str(entry)
    path = Path(text)
    if base_dir is not None and (path.suffix == ".toml" or "/" in text) and not path.is_absolute():
        path = base_dir / path
    table = read_toml(preset_path("tears", path if path.suffix == ".toml" or "/" in text else text))
    table.setdefault("name", Path(text).stem)
    return table


def _apply(spec: dict, factor: Vary, value, *, base_dir: Path | None) -> tuple[dict, bool]:
    """``spec`` with the factor's key set to ``value``, and whether the key applied (a tear key
    applies only to tears whose kind has it; an intensity only to a face with expressions)."""
    parts = factor.key.split(".")
    if parts[0] == "tear":
        tears, hit = [], False
        for entry in spec.get("tears", []):
            table = _tear_table(entry, base_dir)
            model = _TEAR_MODELS.get(table.get("kind"))
            if model is not None and parts[1] in model.model_fields:
                table, hit = _set(table, parts[1:], value), True
            tears.append(table)
        return ({**spec, "tears": tears} if hit else spec), hit
    if parts[0] == "expression":
        exprs = [{"preset": e, "intensity": value} if isinstance(e, str) else {**e, "intensity": value}
                 for e in spec.get("expressions", [])]
        return ({**spec, "expressions": exprs} if exprs else spec), bool(exprs)
    return _set(spec, parts, value), True


def expand(study: StudySpec, base_dir: Path | None = None,
           where: str = "study") -> list[tuple[dict, dict]]:
    """The stimuli of a study: (factor levels, stimulus-spec table) for every combination.

    The levels hold ``face`` (its index), ``face_label``, ``expressions``, ``tears``,
    ``expression_level``, ``tear_level`` and, for ``[[vary]]`` factors, ``factors`` (name ->
    label, the factors that reach the without-tear image too) and ``tear_factors`` (those that
    reach only the with-tear image) and ``vary_levels`` (name -> level index).
    """
    f = study.factors
    out = []
    cells = _vary_cells(study.vary)
    applied: set[str] = set()
    for (fi, face), (ei, expr), (ti, tears), cell in itertools.product(
            enumerate(f.faces), enumerate(f.expressions), enumerate(f.tears), cells):
        spec = {**study.base, "face": dict(face), "expressions": list(expr), "tears": list(tears),
                "times": list(f.render_times)}
        factors, tear_factors, vary_levels = {}, {}, {}
        duplicate = False
        for factor, i in cell:
            spec, hit = _apply(spec, factor, factor.levels[i], base_dir=base_dir)
            label = factor.level_labels[i]
            if hit:
                applied.add(factor.name)
            else:  # not this stimulus's (a drip has no width): one stimulus, labelled n/a
                duplicate, label = duplicate or i > 0, NOT_APPLICABLE
            (factors if factor.reaches_without_tear else tear_factors)[factor.name] = label
            vary_levels[factor.name] = i if hit else None
        if duplicate:
            continue
        levels = {"face": fi, "face_label": _face_label(spec["face"]),
                  "expressions": "+".join(map(_expression_label, expr)) or "neutral",
                  "tears": "+".join(_tear_label(t) for t in tears),
                  "expression_level": ei, "tear_level": ti}
        if cell:
            levels.update(factors=factors, tear_factors=tear_factors, vary_levels=vary_levels)
        out.append((levels, spec))
    for factor in study.vary:
        if factor.name not in applied:
            what = ("no tear of the study has " + repr(factor.key.split(".")[1])
                    if factor.key.startswith("tear.") else "no stimulus of the study has an "
                    "expression")
            raise InputError(f"{where}: factor {factor.name!r} (key {factor.key!r}): {what}")
    return out


@dataclass(frozen=True)
class StudyStimulus:
    """One stimulus of a study: its factor levels and the resolved stimulus, the times at
    which it is a pair of images (``still_times``; None: every time it is rendered at) and its
    clips (each a pair of videos of frames among its times)."""

    index: int
    levels: dict
    stimulus: ResolvedStimulus
    still_times: tuple[float, ...] | None = None
    clips: tuple[Clip, ...] = ()

    @property
    def pair_times(self) -> tuple[float, ...]:
        """The times whose pairs are trials (the still times)."""
        return self.stimulus.times if self.still_times is None else self.still_times

    def clip_frames(self, clip: Clip) -> list[tuple[float, str, str]]:
        """A clip's frames: (time, with-tear image id, without-tear image id) each."""
        s = self.stimulus
        return [(t, s.image_id(t, True), s.image_id(t, False)) for t in clip.frame_times]


def clip_video_id(frame_ids, fps: float, exposure_ev: float | None, encoding: str) -> str:
    """The id of a clip's video: a hash of its frames' image ids in order, its frame rate, the
    display exposure its frames are shown at and how it is encoded."""
    return stable_hash({"frames": list(frame_ids), "fps": float(fps),
                        "exposure_ev": None if exposure_ev is None else round(float(exposure_ev), 6),
                        "encoding": encoding})


def clip_pair_id(with_clip: str, without_clip: str) -> str:
    """The id of a clip pair: a hash of its two videos' ids."""
    return stable_hash({"with_clip": with_clip, "without_clip": without_clip})


def design_units(stimuli: list[StudyStimulus], clip_ids=None) -> tuple[list, list]:
    """What a design counterbalances: (pairs, links). ``pairs``: (pair id, with id, without id)
    for every still pair and every clip pair (``clip_ids``: (stimulus index, clip name) ->
    (with-clip id, without-clip id); default, ids from the frames alone); ``links``: (id, id)
    that must fall in one group of :func:`counterbalance`: a clip's with-tear video with the
    stimulus's with-tear still images and its frames, and the same without, so that no list
    shows one stimulus with its tear in a clip and without it in a still (or the other way)."""
    pairs, links = [], []
    for item in stimuli:
        s = item.stimulus
        stills = [(s.pair_id(t), s.image_id(t, True), s.image_id(t, False))
                  for t in item.pair_times]
        pairs += stills
        for clip in item.clips:
            frames = item.clip_frames(clip)
            if clip_ids is None:
                w = clip_video_id([f[1] for f in frames], clip.fps, None, "design")
                wo = clip_video_id([f[2] for f in frames], clip.fps, None, "design")
            else:
                w, wo = clip_ids[(item.index, clip.name)]
            pairs.append((clip_pair_id(w, wo), w, wo))
            links += clip_links(w, wo, [f[1] for f in frames], [f[2] for f in frames],
                                [p[1] for p in stills])
    return pairs, links


def clip_links(with_clip: str, without_clip: str, with_frames, without_frames,
               still_with_images) -> list[tuple[str, str]]:
    """The (id, id) links of one clip pair for :func:`counterbalance`: each video with its
    frames' images, and the with-tear video with its stimulus's still with-tear images (the
    rule of :func:`design_units`, which the exports apply to manifest rows too)."""
    return ([(with_clip, i) for i in with_frames] + [(without_clip, i) for i in without_frames]
            + [(with_clip, i) for i in still_with_images])


def resolve_study(path, *, overrides: dict | None = None,
                  face_fingerprint: dict | None = None) -> tuple[StudySpec, list[StudyStimulus]]:
    """A study and every one of its stimuli, validated and resolved before any is rendered.

    ``overrides`` are merged into every stimulus (the command line's ``--spp`` and
    ``--resolution`` as ``{"render": {...}}``); an error names the file, the stimulus with its
    factor levels, and the key.
    """
    study, base_dir = load_study(path)
    out = []
    for k, (levels, data) in enumerate(expand(study, base_dir, where=str(path))):
        extra = {**levels.get("factors", {}), **levels.get("tear_factors", {})}
        where = (f"{path}: stimulus {k} ({levels['face_label']}; {levels['expressions']}; "
                 f"{levels['tears']}" + "".join(f"; {n} {v}" for n, v in extra.items()) + ")")
        spec = validate(StimulusSpec, merge(data, overrides), where)
        labels = {"face": levels["face_label"], "expressions": levels["expressions"],
                  "tears": levels["tears"], "factors": dict(levels.get("factors", {})),
                  "tear_factors": dict(levels.get("tear_factors", {}))}
        name = "_".join([levels["face_label"], levels["expressions"], levels["tears"],
                         *(f"{n}-{v}" for n, v in extra.items())])
        stim = resolve(spec, base_dir=base_dir, source=where, name=name,
                       face_fingerprint=face_fingerprint, labels=labels)
        out.append(StudyStimulus(k, levels, stim, still_times=study.factors.still_times,
                                 clips=study.factors.clips))
    # every pair is known now: a design asked for that cannot counterbalance fails before any
    # render
    if study.design.lists == "latin":
        pairs, links = design_units(out)
        counterbalance(pairs, study.design, where=str(path), links=links)
    return study, out
