"""Expressions as data: pattern layers (Lin & Cheng §3) with their regions and schedules, and the
presets in ``scenes/expressions/`` that hold them.

These models are the one definition of a layer: the TOML presets are read into them and the
geometry (:mod:`fxgen.layers`) takes them as they are.

A preset file (``scenes/expressions/<name>.toml``) holds a description, optional ``include`` of
other presets (by name, looked up in the same folder) and ``[[layers]]``::

    description = "Surprise: horizontal forehead wrinkles"
    include = []                      # other presets whose layers come first

    [[layers]]
    name = "crow_{side}"              # "{side}" becomes "l" / "r"
    sides = ["l", "r"]                # optional: one layer per side, see below
    amplitude_mm = 0.3                # peak-to-peak, see fxgen.layers
    x_scale_mm = 1.0                  # mm of skin per unit of the paper's x
    y_scale_mm = 1.0                  # (default: x_scale_mm)
    pattern_origin_mm = [-8.0, 0.0]   # the paper's origin in the region frame (mm)
    plateau = 0.4                     # damping plateau, rho in [0, 1)
    offset = "mean"                   # "mean" | "max" | "min"
    valid_fraction = 1.0              # the paper's valid vertices, (0, 1]
    seed = 0
    region = { center = "eye_outer_corner_{side}", extents_mm = [9.0, 10.0],
               u_toward = "eye_inner_corner_{side}", angle_deg = 180.0, offset_mm = [8.0, 0.0] }
    schedule = { onset = 0.0, ramp = 0.4, hold = inf, release = 0.4, rate = 6.0, t0 = 4.0 }
    [[layers.terms]]
    pattern = "eye_corner"
    params = { alpha = -1.0, beta = -1.5, gamma = 14.0 }
    weight = 1.0

Sides: a layer with ``sides`` is described for the subject's **left** (``"l"``); its ``"r"``
copy is the mirror image across the face's ``x = 0`` plane: ``{side}`` in the name and in
landmark names is replaced, and the region is mirrored (:attr:`RegionSpec.mirror`: the angle is
negated, one local axis is flipped, so the pattern is mirror-symmetric on the face).

Unknown keys are errors; every error names the file and the key.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Sequence

from pydantic import Field, field_validator, model_serializer, model_validator

from fxgen.errors import InputError
from fxgen.spec._base import (
    Model, Number, Seed, Vec3, describe_validation_error, preset_names, preset_path, read_toml,
    validate,
)

__all__ = [
    "ARKIT_NAMES",
    "BLENDSHAPE_NAMES",
    "BlendshapeLayer",
    "EYE_POUCH_GAMMA_MAX",
    "Expression",
    "ExpressionRef",
    "MAX_INTENSITY",
    "FOREHEAD_ALPHA_MAX",
    "Layer",
    "MAX_AMPLITUDE_MM",
    "PATTERN_PARAMETERS",
    "ParamRange",
    "RegionSpec",
    "SIDES",
    "Schedule",
    "Term",
    "arkit_to_blendshapes",
    "combine_layers",
    "expression_names",
    "load_expression",
    "read_arkit_track",
    "smootherstep",
]

log = logging.getLogger(__name__)

#: Side codes of mirrored layers: the subject's left (as described) and right (mirrored).
SIDES: tuple[str, ...] = ("l", "r")

#: Largest peak-to-peak amplitude of a layer, mm. Expression wrinkles are folds well under a
#: millimetre to about a millimetre deep, dimples and eye pouches a few millimetres; 10 mm is
#: beyond any fold of skin, so a larger value is a typo (a unit slip), not an expression.
MAX_AMPLITUDE_MM: float = 10.0
#: Largest ``x_scale_mm`` / ``y_scale_mm``: a metre of skin per unit of the paper's x.
MAX_SCALE_MM: float = 1000.0

#: Largest ``|alpha|`` of the forehead pattern. Its exponent is at most ``2*|alpha|``, so
#: ``|alpha| <= 350`` keeps ``exp`` (at most ``e^700``, about 1e304) finite.
FOREHEAD_ALPHA_MAX: float = 350.0
#: Largest ``gamma`` of the eye pouch: ``2^1000 / EYE_POUCH_T_MIN`` (about 1e304) is finite.
EYE_POUCH_GAMMA_MAX: float = 1000.0


@dataclass(frozen=True)
class ParamRange:
    """An interval of valid values of one scalar parameter (the value must be finite too).

    Attributes
    ----------
    low, high : float
        Bounds; ``-inf`` / ``inf`` mean unbounded.
    low_open, high_open : bool
        Whether the bound itself is excluded.
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False

    def contains(self, value: float) -> bool:
        """Whether the finite number ``value`` lies in the interval."""
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return bool(above and below)

    def __str__(self) -> str:
        lo = "(" if (self.low_open or math.isinf(self.low)) else "["
        hi = ")" if (self.high_open or math.isinf(self.high)) else "]"
        return f"{lo}{self.low:g}, {self.high:g}{hi}"


_ANY = ParamRange()

#: The six basic pattern functions of the paper (§3) and their parameters, in the paper's
#: order, with the values each may take (:mod:`fxgen.patterns` evaluates them).
PATTERN_PARAMETERS: dict[str, dict[str, ParamRange]] = {
    "forehead": {"alpha": ParamRange(-FOREHEAD_ALPHA_MAX, FOREHEAD_ALPHA_MAX), "beta": _ANY},
    "eye_corner": {"alpha": _ANY, "beta": _ANY, "gamma": _ANY},
    "cheek": {"alpha": _ANY, "beta": _ANY},
    "frown": {"alpha": _ANY, "beta": ParamRange(0.0, math.inf, low_open=True)},
    "dimple": {},
    "eye_pouch": {"alpha": _ANY, "beta": _ANY, "gamma": ParamRange(0.0, EYE_POUCH_GAMMA_MAX)},
}


#: The scan-based head's blendshapes (ICT-FaceKit: ARKit's names with ``_L``/``_R`` for the
#: subject's left and right, plus ``cheekRaiser_L/_R`` and ``PupilDilate_L/_R``), in the model's
#: order. A blendshape layer's weights name these.
BLENDSHAPE_NAMES: tuple[str, ...] = (
    "browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L",
    "browOuterUp_R", "cheekPuff_L", "cheekPuff_R", "cheekSquint_L", "cheekSquint_R",
    "eyeBlink_L", "eyeBlink_R", "eyeLookDown_L", "eyeLookDown_R", "eyeLookIn_L", "eyeLookIn_R",
    "eyeLookOut_L", "eyeLookOut_R", "eyeLookUp_L", "eyeLookUp_R", "eyeSquint_L", "eyeSquint_R",
    "eyeWide_L", "eyeWide_R", "jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose",
    "mouthDimple_L", "mouthDimple_R", "mouthFrown_L", "mouthFrown_R", "mouthFunnel", "mouthLeft",
    "mouthLowerDown_L", "mouthLowerDown_R", "mouthPress_L", "mouthPress_R", "mouthPucker",
    "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthSmile_L", "mouthSmile_R", "mouthStretch_L", "mouthStretch_R", "mouthUpperUp_L",
    "mouthUpperUp_R", "noseSneer_L", "noseSneer_R", "cheekRaiser_L", "cheekRaiser_R",
    "PupilDilate_L", "PupilDilate_R",
)
#: Largest blendshape weight a preset or a track may give at intensity 1 (0 is the neutral
#: face, 1 the shape as the model's artists sculpted it).
MAX_WEIGHT: float = 1.0
#: Largest expression intensity: it scales blendshape weights and wrinkle amplitudes, so 1.5
#: drives a shape half again past its sculpted extreme (an exaggeration, asked for explicitly).
MAX_INTENSITY: float = 1.5


def _arkit_names() -> dict[str, tuple[str, ...]]:
    """ARKit's 52 blendshape names (``eyeBlinkLeft`` ...) -> the blendshapes they drive."""
    out: dict[str, tuple[str, ...]] = {}
    for name in BLENDSHAPE_NAMES:
        if name.startswith(("cheekRaiser", "PupilDilate")):
            continue
        if name.endswith(("_L", "_R")):
            base, side = name[:-2], name[-1]
            if base in ("browInnerUp", "cheekPuff"):  # one shape per side here, one in ARKit
                out[base] = out.get(base, ()) + (name,)
            else:
                out[base + ("Left" if side == "L" else "Right")] = (name,)
        else:
            out[name] = (name,)
    out["tongueOut"] = ()  # the model has no tongue shape: read and ignored
    return out


#: ARKit's 52 names (the columns of a face-capture track) and the blendshapes each drives.
ARKIT_NAMES: dict[str, tuple[str, ...]] = _arkit_names()


def arkit_to_blendshapes(column: str) -> tuple[str, ...] | None:
    """The blendshapes an ARKit column drives (its first letter in either case, as phone apps
    export ``EyeBlinkLeft``); None for a column that is not an ARKit blendshape."""
    if not column:
        return None
    return ARKIT_NAMES.get(column[0].lower() + column[1:])


@dataclass(frozen=True)
class ArkitTrack:
    """An ARKit weight track: sample times (s, from 0, increasing) and per blendshape its
    weights there (the ARKit columns mapped to :data:`BLENDSHAPE_NAMES`)."""

    times: tuple[float, ...]
    weights: dict[str, tuple[float, ...]]
    path: str

    def at(self, time: float) -> dict[str, float]:
        """Weights at ``time`` s (linear between samples, held before the first and after the
        last)."""
        ts = self.times
        if time <= ts[0]:
            return {k: v[0] for k, v in self.weights.items()}
        if time >= ts[-1]:
            return {k: v[-1] for k, v in self.weights.items()}
        import bisect

        j = bisect.bisect_right(ts, time)
        a = (time - ts[j - 1]) / (ts[j] - ts[j - 1])
        return {k: v[j - 1] + a * (v[j] - v[j - 1]) for k, v in self.weights.items()}


#: How the part after the dot of a ``HH:MM:SS:FF.xxx`` timecode is read
#: (:func:`read_arkit_track`): ``frames``, a fraction of a frame (SMPTE sub-frames, as Unreal's
#: Live Link writes ``FF.fff``), or ``milliseconds``, the milliseconds of the second (``FF`` is
#: then only the frame the milliseconds fall in).
TIMECODE_SUBFRAMES = ("frames", "milliseconds")


def _timecode_parts(text: str) -> tuple[int, int, int, int, str]:
    """``(hh, mm, ss, ff, digits after the dot or "")`` of ``HH:MM:SS:FF[.xxx]``."""
    hh, mm, ss, ff = text.strip().split(":")
    frame, _, sub = ff.partition(".")
    if sub and not sub.isdigit():
        raise ValueError(text)
    return int(hh), int(mm), int(ss), int(frame), sub


def _timecode_seconds(text: str, fps: float, subframe: str = "frames") -> float:
    """Seconds of ``HH:MM:SS:FF`` or ``HH:MM:SS:FF.xxx`` at ``fps``: ``(FF + 0.xxx) / fps``
    past the second where ``subframe`` is ``frames``; ``xxx`` milliseconds past the second where
    it is ``milliseconds`` (and the timecode has them)."""
    hh, mm, ss, ff, sub = _timecode_parts(text)
    whole = hh * 3600 + mm * 60 + ss
    if subframe == "milliseconds" and sub:
        return whole + int(sub) / 1000.0
    return whole + (ff + (int(sub) / 10 ** len(sub) if sub else 0.0)) / fps


_WARNED_MILLISECONDS: set[str] = set()


def _subframes_look_like_milliseconds(stamps, fps: float) -> bool:
    """Whether a track's sub-frame parts read as milliseconds of the second: in most rows (90 %)
    the milliseconds fall inside the frame ``FF`` names, which fractions of a frame would do only
    by chance (about one row in ``fps``)."""
    hits = n = 0
    for hh, mm, ss, ff, sub in stamps:
        if not sub:
            continue
        n += 1
        ms = int(sub) / 1000.0
        hits += ff / fps - 1e-6 <= ms < (ff + 1) / fps + 1e-6
    return n >= 4 and hits >= 0.9 * n


def read_arkit_track(path, fps: float | None = None, subframe: str = "frames") -> ArkitTrack:
    """Read an ARKit blendshape track: a CSV with a header row naming ARKit's blendshapes
    (``eyeBlinkLeft`` or ``EyeBlinkLeft``, as face-capture apps export them; other columns such
    as ``BlendShapeCount`` or head angles are ignored) and one row per frame.

    Time comes from a ``time`` column (seconds), else from a ``Timecode`` column
    (``HH:MM:SS:FF[.xxx]``, needs ``fps``), else from the row number at ``fps``; times are made
    to start at 0. Weights must lie in [0, 1].

    A timecode's part after the dot is read by ``subframe`` (:data:`TIMECODE_SUBFRAMES`): as a
    fraction of frame ``FF`` (``frames``, the default: ``HH:MM:SS + (FF + 0.xxx) / fps``) or as
    the milliseconds of the second (``milliseconds``: ``HH:MM:SS + xxx / 1000``). Writers
    differ; where the file is read as fractions but its values look like milliseconds (in
    nearly every row they fall inside the frame ``FF`` names), a warning says so and names the
    option.

    Raises
    ------
    InputError
        An unreadable file, no ARKit column, a missing ``fps``, a non-number or out-of-range
        weight, or times that do not increase; the message names the file, row and column.
    """
    import csv

    where = str(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read ARKit track {where!r}: {err}") from None
    if len(rows) < 2:
        raise InputError(f"ARKit track {where!r}: expected a header row and at least one frame")
    header = [h.strip() for h in rows[0]]
    columns = {i: arkit_to_blendshapes(h) for i, h in enumerate(header)}
    columns = {i: t for i, t in columns.items() if t is not None}
    if not columns:
        raise InputError(f"ARKit track {where!r}: no column names an ARKit blendshape (expected "
                         "e.g. eyeBlinkLeft, jawOpen, mouthSmileLeft)")
    lower = [h.lower() for h in header]
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise InputError(f"ARKit track {where!r}: track_fps must be a positive number, got {fps!r}")
    if subframe not in TIMECODE_SUBFRAMES:
        raise InputError(f"ARKit track {where!r}: track_subframe must be one of "
                         f"{', '.join(TIMECODE_SUBFRAMES)}, got {subframe!r}")
    times: list[float] = []
    stamps: list[tuple] = []
    values: dict[int, list[float]] = {i: [] for i in columns}
    for r, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) < len(header):
            raise InputError(f"ARKit track {where!r}: row {r} has {len(row)} cells, the header "
                             f"{len(header)}")
        if "time" not in lower and fps is None:
            what = "its Timecode column needs" if "timecode" in lower else "no time column: give"
            raise InputError(f"ARKit track {where!r}: {what} the frame rate: give track_fps")
        try:
            if "time" in lower:
                t = float(row[lower.index("time")])
            elif "timecode" in lower:
                stamps.append(_timecode_parts(row[lower.index("timecode")]))
                t = _timecode_seconds(row[lower.index("timecode")], fps, subframe)
            else:
                t = len(times) / fps
        except ValueError:
            column = ("time" if "time" in lower else "timecode" if "timecode" in lower
                      else None)
            cell = row[lower.index(column)] if column else ""
            expected = (" (expected seconds)" if column == "time"
                        else " (expected HH:MM:SS:FF or HH:MM:SS:FF.xxx)" if column else "")
            raise InputError(f"ARKit track {where!r}: row {r}: bad time {cell!r}{expected}") from None
        if not math.isfinite(t) or (times and t <= times[-1]):
            raise InputError(f"ARKit track {where!r}: row {r}: time {t!r} does not increase")
        times.append(t)
        for i in columns:
            try:
                v = float(row[i])
            except ValueError:
                v = math.nan
            if not (math.isfinite(v) and 0.0 <= v <= MAX_WEIGHT):
                raise InputError(f"ARKit track {where!r}: row {r}, column {header[i]!r}: "
                                 f"{row[i]!r} is not a weight in [0, {MAX_WEIGHT:g}]")
            values[i].append(v)
    if not times:
        raise InputError(f"ARKit track {where!r}: expected at least one frame")
    if (subframe == "frames" and _subframes_look_like_milliseconds(stamps, fps)
            and where not in _WARNED_MILLISECONDS):
        _WARNED_MILLISECONDS.add(where)  # once per file and process: it is read more than once
        log.warning("ARKit track %r: its timecodes' parts after the dot look like milliseconds "
                    "of the second, not fractions of a frame (read as fractions, each sample is "
                    "off by up to a frame); if the app wrote milliseconds, set track_subframe = "
                    "\"milliseconds\"", where)
    t0 = times[0]
    weights: dict[str, tuple[float, ...]] = {}
    for i, names in columns.items():
        for name in names:
            weights[name] = tuple(values[i])
    return ArkitTrack(tuple(t - t0 for t in times), weights, where)


def smootherstep(s: float) -> float:
    """C2 smootherstep ``s^3 (6 s^2 - 15 s + 10)`` of ``s`` clipped to [0, 1]."""
    s = min(max(float(s), 0.0), 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


class Term(Model):
    """One basic pattern of the primary function ``P = sum(weight * pattern(x, y, t))``.

    Attributes
    ----------
    pattern : str
        A key of :data:`PATTERN_PARAMETERS`.
    params : mapping of str to float
        Exactly that pattern's parameters, each in its range.
    weight : float
        Multiplies the term (default 1).
    """

    pattern: str
    params: dict[str, Number] = Field(default_factory=dict)
    weight: Number = 1.0

    @model_validator(mode="after")
    def _known(self) -> "Term":
        ranges = PATTERN_PARAMETERS.get(self.pattern)
        if ranges is None:
            raise ValueError(f"unknown pattern {self.pattern!r}; valid patterns: "
                             f"{', '.join(sorted(PATTERN_PARAMETERS))}")
        unknown = sorted(set(self.params) - set(ranges))
        missing = [p for p in ranges if p not in self.params]
        if unknown or missing:
            parts = ([f"unknown parameter(s) {', '.join(unknown)}"] if unknown else []) + (
                [f"missing parameter(s) {', '.join(missing)}"] if missing else [])
            raise ValueError(f"pattern {self.pattern!r}: {'; '.join(parts)}; expected "
                             f"parameters: {', '.join(ranges) or 'none'}")
        for name, rng in ranges.items():
            if not rng.contains(self.params[name]):
                raise ValueError(f"{self.pattern}: parameter {name}={self.params[name]!r} is "
                                 f"outside its valid range {rng}")
        return self


class RegionSpec(Model):
    """Where a layer acts: the arguments of :func:`fxgen.face.regions.region_from_landmarks`.

    Attributes
    ----------
    center : str or (3,) float
        Landmark name or point (mm).
    extents_mm : (2,) float or float
        Half extents along (u, v), mm.
    shape : str
        ``"ellipse"`` or ``"rectangle"``.
    u_toward : str or (3,) float or None
        Landmark or point that ``u`` points toward (before ``angle_deg``).
    angle_deg : float
        Rotation of ``u`` about the normal, counter-clockwise seen from outside.
    offset_mm : (2,) float
        Shift of the region centre along (u, v), mm.
    max_normal_angle_deg : float
        See ``region_from_landmarks``.
    mirror : bool
        This is the mirror image (across the face's ``x = 0`` plane) of the region described for
        the other side: ``angle_deg`` is negated, a point ``center`` / ``u_toward`` has its x
        negated, and one local axis is negated (``v`` if ``u_toward`` is given, whose mirror
        keeps ``u`` and reverses handedness through ``v``; else ``u``, since the default ``u``
        is world +x on both sides), in ``offset_mm``, in ``pattern_origin_mm`` and in the
        pattern's coordinates. Landmark names are not changed here (``{side}`` names are
        replaced when a preset's sides are expanded).
    """

    center: str | Vec3
    extents_mm: tuple[Annotated[float, Field(strict=True, gt=0.0)],
                      Annotated[float, Field(strict=True, gt=0.0)]] \
        | Annotated[float, Field(strict=True, gt=0.0)]
    shape: Literal["ellipse", "rectangle"] = "ellipse"
    u_toward: str | Vec3 | None = None
    angle_deg: Number = 0.0
    offset_mm: tuple[Number, Number] = (0.0, 0.0)
    max_normal_angle_deg: Number = Field(75.0, gt=0.0, le=180.0)
    mirror: bool = False

    @property
    def mirror_axis(self) -> int | None:
        """The local axis (0: u, 1: v) negated for a mirrored region; None if not mirrored."""
        if not self.mirror:
            return None
        return 1 if self.u_toward is not None else 0


class Schedule(Model):
    """Maps animation time (s) to the paper's ``t`` and to the envelope weight.

    Attributes
    ----------
    onset : float
        Animation time (s) at which the layer starts to appear.
    ramp : float
        Seconds from 0 to full weight (smootherstep), ``>= 0``.
    hold : float
        Seconds at full weight, ``>= 0``; may be ``inf`` (never released).
    release : float
        Seconds from full weight back to 0, ``>= 0``.
    rate : float
        Paper-``t`` per second, ``>= 0``.
    t0 : float
        The paper's ``t`` at onset (and before), ``>= 0``; default 1.
    """

    onset: Number = 0.0
    ramp: Number = Field(0.3, ge=0.0)
    hold: Annotated[float, Field(strict=True, ge=0.0, allow_inf_nan=True)] = math.inf
    release: Number = Field(0.3, ge=0.0)
    rate: Number = Field(1.0, ge=0.0)
    t0: Number = Field(1.0, ge=0.0)

    def paper_t(self, time: float) -> float:
        """The paper's ``t`` at animation ``time`` (s): ``t0 + rate * max(time - onset, 0)``."""
        return self.t0 + self.rate * max(float(time) - self.onset, 0.0)

    def envelope(self, time: float) -> float:
        """The weight ``w(time)`` in [0, 1]: 0 before onset, smootherstep up over ``ramp``, 1 over
        ``hold``, down over ``release``, 0 after."""
        since = float(time) - self.onset
        if since < 0:
            up = 0.0
        elif since >= self.ramp:
            up = 1.0
        else:
            up = smootherstep(since / self.ramp) if self.ramp > 0 else 0.0
        if math.isinf(self.hold):
            return up
        after = since - self.ramp - self.hold
        if after <= 0:
            return up
        if self.release > 0:
            down = 1.0 - smootherstep(after / self.release)
        else:
            down = 0.0
        return min(up, down)


class Layer(Model):
    """A pattern function over a region, animated by a schedule (see :mod:`fxgen.layers`).

    Attributes
    ----------
    name : str
        Unique name (messages, manifests).
    region : RegionSpec
        Where it acts.
    terms : tuple of Term
        The primary function's basic patterns, at least one.
    amplitude_mm : float
        Peak-to-peak displacement (mm) at ``t = t0`` with reference depth parameters, in
        ``(0, MAX_AMPLITUDE_MM]``.
    x_scale_mm, y_scale_mm : float
        Millimetres of skin per unit of the paper's ``x`` / ``y``, ``> 0``
        (``y_scale_mm`` defaults to ``x_scale_mm``).
    pattern_origin_mm : (2,) float
        Where the paper's origin lies in the region's local frame (mm).
    schedule : Schedule
        Time mapping and envelope.
    plateau : float
        Inner plateau of the damping, in [0, 1).
    offset : str
        ``"mean"``, ``"max"`` or ``"min"``: which constant of the pattern is removed.
    valid_fraction : float
        Fraction of region vertices displaced (the paper's valid vertices), in (0, 1].
    seed : int
        Seed of the valid-vertex choice.
    """

    name: str = Field(min_length=1)
    region: RegionSpec
    terms: tuple[Term, ...] = Field(min_length=1)
    amplitude_mm: Number = Field(0.5, gt=0.0, le=MAX_AMPLITUDE_MM)
    x_scale_mm: Number = Field(5.0, gt=0.0, le=MAX_SCALE_MM)
    y_scale_mm: Number = Field(5.0, gt=0.0, le=MAX_SCALE_MM)
    pattern_origin_mm: tuple[Number, Number] = (0.0, 0.0)
    schedule: Schedule = Field(default_factory=Schedule)
    plateau: Number = Field(0.5, ge=0.0, lt=1.0)
    offset: Literal["mean", "max", "min"] = "mean"
    valid_fraction: Number = Field(1.0, gt=0.0, le=1.0)
    seed: Seed = 0

    @model_validator(mode="before")
    @classmethod
    def _y_scale(cls, data):
        if isinstance(data, dict) and data.get("y_scale_mm") is None:
            data = {**data, "y_scale_mm": data.get("x_scale_mm", 5.0)}
        return data

    def with_options(self, **changes) -> "Layer":
        """A copy with some fields replaced, validated again."""
        return type(self).model_validate({**self.model_dump(), **changes})


def _check_weights(v: dict) -> dict:
    for name, w in v.items():
        if name not in BLENDSHAPE_NAMES:
            raise ValueError(f"unknown blendshape {name!r}; valid names: "
                             + ", ".join(BLENDSHAPE_NAMES))
        if not 0.0 <= w <= MAX_WEIGHT:
            raise ValueError(f"blendshape weight {name} = {w!r} is outside [0, {MAX_WEIGHT:g}]")
    return dict(sorted(v.items()))


class BlendshapeLayer(Model):
    """Movement: blendshape weights (FACS action units as the scan-based head's shapes), over
    time by a schedule or an ARKit track, composed with the pattern layers in one deformation
    (see :mod:`fxgen.frames`).

    The weights at animation time ``t`` are ``scale * (envelope(t) * weights + track(t - onset))``
    (the schedule's envelope, :meth:`Schedule.envelope`; a track's samples held before its first
    and after its last; the schedule's ``rate`` and ``t0`` are unused here).

    Attributes
    ----------
    name : str
        Unique name (messages, manifests).
    weights : mapping of str to float
        Blendshape name (:data:`BLENDSHAPE_NAMES`) -> weight in [0, :data:`MAX_WEIGHT`].
    schedule : Schedule
        Onset, ramp, hold and release of the weights (the same schedule as a pattern layer's).
    track : str or None
        An ARKit weight track (CSV, :func:`read_arkit_track`); a relative path is from the
        preset's folder.
    track_fps : float or None
        The track's frame rate, where its time comes from a Timecode or the row number.
    track_subframe : str
        How a Timecode's part after the dot is read: ``frames`` (a fraction of a frame, the
        default) or ``milliseconds`` (of the second); see :func:`read_arkit_track`.
    track_sha256 : str or None
        The track file's checksum (set when it is loaded; part of the stimulus id).
    scale : float
        The expression's intensity (set by :func:`load_expression`), in [0, :data:`MAX_INTENSITY`].
    """

    name: str = Field(min_length=1)
    weights: dict[str, Number] = Field(default_factory=dict)
    schedule: Schedule = Field(default_factory=Schedule)
    track: str | None = None
    track_fps: Number | None = Field(default=None, gt=0.0)
    track_subframe: Literal["frames", "milliseconds"] = "frames"
    track_sha256: str | None = None
    scale: Number = Field(1.0, ge=0.0, le=MAX_INTENSITY)

    @field_validator("weights")
    @classmethod
    def _weights(cls, v: dict) -> dict:
        return _check_weights(v)

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        # The default reading is left out, so that adding the setting changed no stimulus id.
        data = handler(self)
        if self.track_subframe == "frames":
            data.pop("track_subframe", None)
        return data

    @model_validator(mode="after")
    def _something(self) -> "BlendshapeLayer":
        if not self.weights and self.track is None:
            raise ValueError("a blendshape layer needs weights or a track")
        return self

    def static_weights(self, time: float) -> dict[str, float]:
        """The schedule part of the weights at ``time`` (the track's part is added by the
        frame source, which reads the track)."""
        w = self.schedule.envelope(time) * self.scale
        return {k: w * v for k, v in self.weights.items()} if w > 0.0 else {}

    def active(self, time: float) -> bool:
        """Whether the layer moves the face at ``time`` (a track always does)."""
        return self.scale > 0.0 and (self.track is not None or self.schedule.envelope(time) > 0)


class _LayerEntry(Layer):
    """A layer as a preset file writes it: optionally for both sides, ``{side}`` in its names."""

    sides: tuple[Literal["l", "r"], ...] | None = None

    @field_validator("sides")
    @classmethod
    def _unique(cls, v):
        if v is not None and len(set(v)) != len(v):
            raise ValueError(f"repeated side in {list(v)!r}")
        return v

    def expand(self) -> list[Layer]:
        """The concrete layers: one per side (the ``"r"`` one mirrored), or this one."""
        data = self.model_dump(exclude={"sides"})
        if not self.sides:
            if "{side}" in self.name:
                raise ValueError(f"name {self.name!r} uses {{side}} but the layer has no sides "
                                 "(add sides = [\"l\", \"r\"])")
            return [Layer.model_validate(data)]
        out = []
        for side in self.sides:
            name = self.name.replace("{side}", side) if "{side}" in self.name \
                else f"{self.name}_{side}"
            region = {k: (v.replace("{side}", side) if isinstance(v, str) else v)
                      for k, v in data["region"].items()}
            region["mirror"] = side == "r"
            out.append(Layer.model_validate({**data, "name": name, "region": region}))
        return out


class _ExpressionFile(Model):
    description: str = ""
    include: tuple[str, ...] = ()
    #: FACS action units the preset stands for (documentation: shown by ``fxgen expressions``).
    action_units: tuple[str, ...] = ()
    #: True for the preset of the face at rest: the one preset allowed no layers.
    neutral: bool = False
    blendshapes: tuple[BlendshapeLayer, ...] = ()
    layers: tuple[_LayerEntry, ...] = ()


class ExpressionRef(Model):
    """An expression as a stimulus names it with an intensity: ``{ preset = "sad",
    intensity = 0.5 }`` (a bare name is intensity 1)."""

    preset: str = Field(min_length=1)
    intensity: Number = Field(1.0, ge=0.0, le=MAX_INTENSITY)


class Expression(Model):
    """A loaded expression preset.

    Attributes
    ----------
    name : str
        The preset name (the file's stem).
    description : str
    layers : tuple of Layer
        Included presets' pattern layers first, then the file's own, sides expanded (l then r),
        amplitudes times ``intensity`` (none at intensity 0).
    source : str
        The file it came from.
    blendshapes : tuple of BlendshapeLayer
        Included presets' blendshape layers first, then the file's own, ``scale`` =
        ``intensity`` (none at intensity 0).
    action_units : tuple of str
        The FACS action units the preset stands for (its own and its includes').
    intensity : float
        One number for the whole preset, in [0, :data:`MAX_INTENSITY`]: 0 is the neutral face.
    """

    name: str
    description: str = ""
    layers: tuple[Layer, ...]
    source: str = ""
    blendshapes: tuple[BlendshapeLayer, ...] = ()
    action_units: tuple[str, ...] = ()
    intensity: Number = 1.0

    @property
    def label(self) -> str:
        """The name, with ``@intensity`` where it is not 1."""
        return self.name if self.intensity == 1.0 else f"{self.name}@{self.intensity:g}"


def expression_names(folder: Path | None = None) -> list[str]:
    """Names of the shipped (or ``folder``'s) expression presets, sorted."""
    return preset_names("expressions", folder)


def _track(layer: BlendshapeLayer, i: int, path: Path) -> BlendshapeLayer:
    """The layer with its track's path made absolute, read once to check it, and fingerprinted."""
    if layer.track is None:
        return layer
    from fxgen.fileio import file_sha256

    track = Path(layer.track)
    track = track if track.is_absolute() else path.parent / track
    if not track.is_file():
        raise InputError(f"{path}: key 'blendshapes.{i}.track': no such file {str(track)!r} "
                         "(expected an ARKit weight track, CSV)")
    try:
        read_arkit_track(track, layer.track_fps, layer.track_subframe)
    except InputError as err:
        raise InputError(f"{path}: key 'blendshapes.{i}.track': {err}") from None
    return layer.model_copy(update={"track": str(track), "track_sha256": file_sha256(track)})


def _load(path: Path, stack: tuple[Path, ...]):
    key = path.resolve()
    if key in stack:
        chain = " -> ".join(p.stem for p in stack + (key,))
        raise InputError(f"{path}: include cycle: {chain}")
    model = validate(_ExpressionFile, read_toml(path), str(path))
    layers: list[Layer] = []
    shapes: list[BlendshapeLayer] = []
    units: list[str] = []
    for j, inc in enumerate(model.include):
        inc_path = path.parent / f"{inc}.toml"
        if not inc_path.is_file():
            valid = ", ".join(expression_names(path.parent)) or "none"
            raise InputError(
                f"{path}: key 'include.{j}': unknown expression preset {inc!r}; valid: {valid}")
        _, inc_layers, inc_shapes, inc_units = _load(inc_path, stack + (key,))
        layers.extend(inc_layers)
        shapes.extend(inc_shapes)
        units.extend(u for u in inc_units if u not in units)
    for i, entry in enumerate(model.layers):
        try:
            layers.extend(entry.expand())
        except ValueError as err:  # the only thing expanding can find: {side} without sides
            raise InputError(f"{path}: key 'layers.{i}.name': {err}") from None
    shapes.extend(_track(b, i, path) for i, b in enumerate(model.blendshapes))
    units.extend(u for u in model.action_units if u not in units)
    if model.neutral and (layers or shapes):
        raise InputError(f"{path}: key 'neutral': a neutral preset has no layers, blendshapes or "
                         "includes with layers")
    if not layers and not shapes and not model.neutral:
        raise InputError(f"{path}: the expression has no layers (add [[layers]], [[blendshapes]] "
                         "or include)")
    names = [la.name for la in layers] + [b.name for b in shapes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{path}: repeated layer name(s): {', '.join(dup)}")
    return model.description, layers, shapes, units


def load_expression(name_or_path, intensity: float = 1.0) -> Expression:
    """An expression preset by name (``scenes/expressions/<name>.toml``) or from a TOML file,
    at ``intensity`` (0 .. :data:`MAX_INTENSITY`): the pattern layers' amplitudes and the
    blendshape layers' weights are scaled by it, and at 0 no layer is left (the neutral face).

    Raises
    ------
    InputError
        Unknown preset (the message lists the valid ones), unreadable file, a bad key (the
        message names the file and the key), or an intensity out of range.
    """
    path = preset_path("expressions", name_or_path)
    if (isinstance(intensity, bool) or not isinstance(intensity, (int, float))
            or not math.isfinite(intensity) or not 0.0 <= intensity <= MAX_INTENSITY):
        raise InputError(f"expression {path.stem!r}: intensity {intensity!r} is outside "
                         f"[0, {MAX_INTENSITY:g}] (0 is the neutral face, 1 the preset as written)")
    description, layers, shapes, units = _load(path, ())
    intensity = float(intensity)
    if intensity == 0.0:
        layers, shapes = [], []
    elif intensity != 1.0:
        try:
            layers = [la.with_options(amplitude_mm=la.amplitude_mm * intensity) for la in layers]
        except ValueError as err:
            raise InputError(f"expression {path.stem!r} at intensity {intensity:g}: "
                             f"{describe_validation_error(err)}") from None
        shapes = [b.model_copy(update={"scale": intensity}) for b in shapes]
    return Expression(name=path.stem, description=description, layers=tuple(layers),
                      source=str(path), blendshapes=tuple(shapes), action_units=tuple(units),
                      intensity=intensity)


def combine_layers(expressions: Sequence[Expression], attribute: str = "layers") -> tuple:
    """All layers (``attribute="blendshapes"``: all blendshape layers) of several expressions,
    in order; a layer name used twice is an error."""
    layers: list = []
    seen: dict[str, str] = {}
    for ex in expressions:
        for la in getattr(ex, attribute):
            if la.name in seen:
                raise InputError(
                    f"layer {la.name!r} is in both expression {seen[la.name]!r} and {ex.name!r}; "
                    "combine expressions that do not share layers")
            seen[la.name] = ex.name
            layers.append(la)
    return tuple(layers)

