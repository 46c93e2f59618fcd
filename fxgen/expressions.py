"""Expression presets: named sets of pattern layers on the standard landmarks, as TOML data.

A preset file (``scenes/expressions/<name>.toml``; the folder is ``$FXGEN_SCENES_DIR/expressions``
when that variable is set) holds a description, optional ``include`` of other presets (by name,
looked up in the same folder) and ``[[layers]]``::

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
landmark names is replaced, and the region is mirrored (``RegionSpec.mirror``: the angle is
negated, one local axis is flipped, so the pattern is mirror-symmetric on the face).

Unknown keys are errors; every error names the file and the key.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fxgen.config import describe_validation_error, preset_dir, read_toml
from fxgen.errors import InputError
from fxgen.layers import Layer, RegionSpec, Schedule, Term

__all__ = [
    "SIDES",
    "Expression",
    "expressions_dir",
    "expression_names",
    "load_expression",
    "combine_layers",
]

log = logging.getLogger(__name__)

#: Side codes of mirrored layers: the subject's left (as described) and right (mirrored).
SIDES: tuple[str, ...] = ("l", "r")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Point = tuple[float, float, float]


class TermModel(_Model):
    pattern: str
    params: dict[str, object] = Field(default_factory=dict)
    weight: float = 1.0


class RegionModel(_Model):
    center: Union[str, Point]
    extents_mm: Union[tuple[float, float], float]
    shape: Literal["ellipse", "rectangle"] = "ellipse"
    u_toward: Union[str, Point, None] = None
    angle_deg: float = 0.0
    offset_mm: tuple[float, float] = (0.0, 0.0)
    max_normal_angle_deg: float = Field(75.0, gt=0.0, le=180.0)


class ScheduleModel(_Model):
    onset: float = 0.0
    ramp: float = Field(0.3, ge=0.0)
    hold: float = Field(math.inf, ge=0.0)
    release: float = Field(0.3, ge=0.0)
    rate: float = Field(1.0, ge=0.0)
    t0: float = Field(1.0, ge=0.0)


class LayerModel(_Model):
    name: str = Field(min_length=1)
    sides: Union[list[Literal["l", "r"]], None] = None
    region: RegionModel
    terms: list[TermModel] = Field(min_length=1)
    amplitude_mm: float = Field(gt=0.0)
    x_scale_mm: float = Field(gt=0.0)
    y_scale_mm: Union[float, None] = Field(None, gt=0.0)
    pattern_origin_mm: tuple[float, float] = (0.0, 0.0)
    schedule: ScheduleModel = Field(default_factory=ScheduleModel)
    plateau: float = Field(0.5, ge=0.0, lt=1.0)
    offset: Literal["mean", "max", "min"] = "mean"
    valid_fraction: float = Field(1.0, gt=0.0, le=1.0)
    seed: int = Field(0, ge=0)


class ExpressionModel(_Model):
    description: str = ""
    include: list[str] = Field(default_factory=list)
    layers: list[LayerModel] = Field(default_factory=list)


@dataclass(frozen=True)
class Expression:
    """A loaded preset.

    Attributes
    ----------
    name : str
        The preset name (the file's stem).
    description : str
    layers : tuple of fxgen.layers.Layer
        Included presets' layers first, then the file's own, sides expanded (l then r).
    source : Path
        The file it came from.
    """

    name: str
    description: str
    layers: tuple[Layer, ...]
    source: Path


def expressions_dir() -> Path:
    """The presets folder: ``$FXGEN_SCENES_DIR/expressions``, else ``scenes/expressions``."""
    return preset_dir("expressions")


def expression_names(folder: Path | None = None) -> list[str]:
    """Names of the shipped (or ``folder``'s) expression presets, sorted."""
    folder = expressions_dir() if folder is None else Path(folder)
    return sorted(p.stem for p in folder.glob("*.toml"))



def _sub(value, side: str | None):
    if isinstance(value, str) and side is not None:
        return value.replace("{side}", side)
    return value


def _layers_of(model: LayerModel, path: Path, index: int) -> list[Layer]:
    sides = model.sides if model.sides else [None]
    if len(set(sides)) != len(sides):
        raise InputError(f"{path}: key 'layers.{index}.sides': repeated side in {model.sides!r}")
    out = []
    for side in sides:
        name = model.name
        if side is not None:
            name = name.replace("{side}", side) if "{side}" in name else f"{name}_{side}"
        elif "{side}" in name:
            raise InputError(
                f"{path}: key 'layers.{index}.name': {model.name!r} uses {{side}} but the layer "
                "has no sides (add sides = [\"l\", \"r\"])"
            )
        r = model.region
        try:
            region = RegionSpec(
                center=_sub(r.center, side),
                extents_mm=r.extents_mm,
                shape=r.shape,
                u_toward=_sub(r.u_toward, side),
                angle_deg=r.angle_deg,
                offset_mm=r.offset_mm,
                max_normal_angle_deg=r.max_normal_angle_deg,
                mirror=side == "r",
            )
            layer = Layer(
                name=name,
                region=region,
                terms=tuple(Term(t.pattern, dict(t.params), t.weight) for t in model.terms),
                amplitude_mm=model.amplitude_mm,
                x_scale_mm=model.x_scale_mm,
                y_scale_mm=model.y_scale_mm,
                pattern_origin_mm=model.pattern_origin_mm,
                schedule=Schedule(**model.schedule.model_dump()),
                plateau=model.plateau,
                offset=model.offset,
                valid_fraction=model.valid_fraction,
                seed=model.seed,
            )
        except InputError as err:
            raise InputError(f"{path}: key 'layers.{index}' ({name!r}): {err}") from None
        out.append(layer)
    return out


def _resolve(name_or_path) -> Path:
    text = str(name_or_path)
    p = Path(text)
    looks_like_path = (
        isinstance(name_or_path, os.PathLike) or p.suffix == ".toml" or os.sep in text or "/" in text
    )
    if looks_like_path:
        if not p.is_file():
            raise InputError(f"{p}: no such expression file")
        return p
    folder = expressions_dir()
    path = folder / f"{text}.toml"
    if not path.is_file():
        valid = ", ".join(expression_names(folder)) or "none"
        raise InputError(f"unknown expression preset {text!r}; valid: {valid}")
    return path


def _load(path: Path, stack: tuple[Path, ...]) -> tuple[str, list[Layer]]:
    key = path.resolve()
    if key in stack:
        chain = " -> ".join(p.stem for p in stack + (key,))
        raise InputError(f"{path}: include cycle: {chain}")
    data = read_toml(path)
    try:
        model = ExpressionModel.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{path}: {describe_validation_error(err)}") from None
    layers: list[Layer] = []
    for j, inc in enumerate(model.include):
        inc_path = path.parent / f"{inc}.toml"
        if not inc_path.is_file():
            valid = ", ".join(expression_names(path.parent)) or "none"
            raise InputError(
                f"{path}: key 'include.{j}': unknown expression preset {inc!r}; valid: {valid}"
            )
        layers.extend(_load(inc_path, stack + (key,))[1])
    for i, lm in enumerate(model.layers):
        layers.extend(_layers_of(lm, path, i))
    if not layers:
        raise InputError(f"{path}: the expression has no layers (add [[layers]] or include)")
    names = [la.name for la in layers]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{path}: repeated layer name(s): {', '.join(dup)}")
    return model.description, layers


def load_expression(name_or_path) -> Expression:
    """Load an expression preset by name (``scenes/expressions/<name>.toml``) or from a path.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A preset name, or a path to a TOML file (anything with a ``/`` or ending in ``.toml``).

    Returns
    -------
    Expression

    Raises
    ------
    InputError
        Unknown preset (the message lists the valid ones), unreadable file, or a bad key
        (the message names the file and the key).
    """
    path = _resolve(name_or_path)
    description, layers = _load(path, ())
    return Expression(path.stem, description, tuple(layers), path)


def combine_layers(expressions: Sequence[Expression]) -> tuple[Layer, ...]:
    """All layers of several expressions, in order; a layer name used twice is an error."""
    layers: list[Layer] = []
    seen: dict[str, str] = {}
    for ex in expressions:
        for la in ex.layers:
            if la.name in seen:
                raise InputError(
                    f"layer {la.name!r} is in both expression {seen[la.name]!r} and {ex.name!r}; "
                    "combine expressions that do not share layers"
                )
            seen[la.name] = ex.name
            layers.append(la)
    return tuple(layers)
