"""Presets in ``scenes/`` (TOML) read into validated, frozen models.

Every error names the file, the key and what was expected. Unknown keys are errors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from fxgen.config import describe_validation_error, read_toml, scenes_dir
from fxgen.errors import InputError

Vec3 = tuple[float, float, float]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CameraPreset(_Model):
    """A perspective camera in millimetres."""

    description: str = ""
    origin: Vec3
    target: Vec3
    up: Vec3 = (0.0, 1.0, 0.0)
    fov_deg: float = Field(gt=0.0, lt=180.0)


class AreaLight(_Model):
    """A rectangular area light facing ``target`` from ``position``."""

    name: str
    shape: Literal["rectangle"] = "rectangle"
    position: Vec3
    target: Vec3
    size_mm: tuple[float, float]
    radiance: Vec3

    @field_validator("size_mm")
    @classmethod
    def _positive(cls, v: tuple[float, float]) -> tuple[float, float]:
        if min(v) <= 0:
            raise ValueError("both sides must be > 0 mm")
        return v


class Environment(_Model):
    """Light from all around: a constant colour or an HDR environment map file."""

    kind: Literal["constant", "envmap"] = "constant"
    radiance: Vec3 = (0.0, 0.0, 0.0)
    filename: str | None = None
    scale: float = Field(default=1.0, gt=0.0)


class LightRig(_Model):
    """Area lights plus an optional environment."""

    description: str = ""
    lights: tuple[AreaLight, ...] = ()
    environment: Environment | None = None


class RenderSettings(_Model):
    """Resolution, samples, integrator and the variant to ask for."""

    resolution: tuple[int, int] = (512, 512)
    spp: int = Field(default=64, gt=0)
    #: ``tearpath`` (:mod:`render.integrator`): ``path`` with shadow rays that see through tears.
    integrator: Literal["path", "volpath", "tearpath"] = "path"
    max_depth: int = Field(default=8, ge=1)
    sampler: Literal["independent", "stratified", "multijitter", "ldsampler"] = "stratified"
    rfilter: Literal["box", "gaussian", "tent"] = "box"
    variant: str = "auto"
    seed: int = Field(default=0, ge=0)
    exposure_ev: float = 0.0
    #: Linear RGB behind the subject in the display PNG (the EXR keeps alpha instead).
    background: Vec3 = (0.18, 0.18, 0.18)
    png_bits: Literal[8, 16] = 8

    @field_validator("resolution")
    @classmethod
    def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
        if min(v) <= 0:
            raise ValueError("width and height must be positive integers")
        return v


KINDS: dict[str, type[_Model]] = {
    "cameras": CameraPreset,
    "lights": LightRig,
    "render": RenderSettings,
}
M = TypeVar("M", bound=_Model)



def preset_names(kind: str) -> list[str]:
    """Names of the presets of ``kind`` (``cameras``, ``lights``, ``render``)."""
    return sorted(p.stem for p in (scenes_dir() / kind).glob("*.toml"))



def load_model(path: Path, model: type[M]) -> M:
    """Read a TOML file into ``model``; :class:`InputError` naming the file and key if bad."""
    path = Path(path)
    data = read_toml(path)
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{path}: {describe_validation_error(err)}") from None


def load_preset(kind: str, name: str):
    """The preset ``name`` of ``kind``; an unknown name lists the valid ones."""
    if kind not in KINDS:
        raise InputError(f"unknown preset kind {kind!r}; valid: {', '.join(KINDS)}")
    path = scenes_dir() / kind / f"{name}.toml"
    if not path.is_file():
        valid = ", ".join(preset_names(kind)) or "none"
        raise InputError(f"unknown {kind} preset {name!r}; valid: {valid}")
    return load_model(path, KINDS[kind])
