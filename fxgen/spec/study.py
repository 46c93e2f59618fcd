"""Studies: a grid of factors expanded to stimuli (``scenes/studies/*.toml``).

A study spec holds what every stimulus shares (``[base]``: camera, lights, render, skin model,
seed, any stimulus key) and the factors crossed to make the set (``[factors]``: faces,
expression lists, tear lists, times). Every combination of face, expressions and tears is one
stimulus, shown at every time as a with-tear / without-tear pair.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field, field_validator

from fxgen.spec._base import Model, merge, preset_path, read_toml, stable_hash, validate
from fxgen.spec.stimulus import ResolvedStimulus, StimulusSpec, resolve

__all__ = ["Factors", "StudySpec", "StudyStimulus", "expand", "load_study", "resolve_study"]

#: Stimulus keys that are factors of a study, never part of its base.
FACTOR_KEYS = ("face", "expressions", "tears", "times")


class Factors(Model):
    #: Face tables as in a stimulus spec's ``[face]`` (``seed``, ``skin_tone``, ``params`` or
    #: ``mesh`` + ``landmarks``); the default is the average head.
    faces: tuple[dict[str, Any], ...] = ({},)
    #: Expression lists (each a list of presets, or ``{ preset, intensity }`` tables); ``[]`` is
    #: the neutral face.
    expressions: tuple[tuple[str | dict[str, Any], ...], ...] = ((),)
    #: Tear lists (each a list of tear presets or tear tables).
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


class StudySpec(Model):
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


def expand(study: StudySpec) -> list[tuple[dict, dict]]:
    """The stimuli of a study: (factor levels, stimulus-spec table) for every combination."""
    f = study.factors
    out = []
    for (fi, face), (ei, expr), (ti, tears) in itertools.product(
            enumerate(f.faces), enumerate(f.expressions), enumerate(f.tears)):
        levels = {"face": fi, "face_label": _face_label(face),
                  "expressions": "+".join(map(_expression_label, expr)) or "neutral",
                  "tears": "+".join(_tear_label(t) for t in tears),
                  "expression_level": ei, "tear_level": ti}
        spec = {**study.base, "face": dict(face), "expressions": list(expr), "tears": list(tears),
                "times": list(f.times)}
        out.append((levels, spec))
    return out


@dataclass(frozen=True)
class StudyStimulus:
    """One stimulus of a study: its factor levels and the resolved stimulus."""

    index: int
    levels: dict
    stimulus: ResolvedStimulus


def resolve_study(path, *, overrides: dict | None = None,
                  face_fingerprint: dict | None = None) -> tuple[StudySpec, list[StudyStimulus]]:
    """A study and every one of its stimuli, validated and resolved before any is rendered.

    ``overrides`` are merged into every stimulus (the command line's ``--spp`` and
    ``--resolution`` as ``{"render": {...}}``); an error names the file, the stimulus with its
    factor levels, and the key.
    """
    study, base_dir = load_study(path)
    out = []
    for k, (levels, data) in enumerate(expand(study)):
        where = (f"{path}: stimulus {k} ({levels['face_label']}; {levels['expressions']}; "
                 f"{levels['tears']})")
        spec = validate(StimulusSpec, merge(data, overrides), where)
        labels = {"face": levels["face_label"], "expressions": levels["expressions"],
                  "tears": levels["tears"]}
        name = f"{levels['face_label']}_{levels['expressions']}_{levels['tears']}"
        stim = resolve(spec, base_dir=base_dir, source=where, name=name,
                       face_fingerprint=face_fingerprint, labels=labels)
        out.append(StudyStimulus(k, levels, stim))
    return study, out
