"""Cameras, light rigs and render settings: the presets in ``scenes/cameras``, ``scenes/lights``
and ``scenes/render``, read into frozen, validated models.

Limits are checked here, before anything is allocated: a film of more than :data:`MAX_PIXELS`
pixels or more than :data:`MAX_SPP` samples per pixel is refused (Mitsuba counts samples and
indexes pixels with 32-bit integers), and :func:`check_film_memory` refuses a film the machine
has no memory for.
"""

from __future__ import annotations

import math
import os
from typing import Annotated, Literal

from pydantic import (
    Field,
    StrictBool,
    ValidationInfo,
    field_validator,
    model_serializer,
    model_validator,
)

from fxgen.errors import InputError
from fxgen.spec._base import (
    Color,
    Integer,
    Model,
    Number,
    Seed,
    Vec3,
    load_model,
    preset_path,
)

__all__ = [
    "AreaLight",
    "CameraPreset",
    "Environment",
    "LightRig",
    "MASK_SUBPIXELS",
    "MAX_PIXELS",
    "MAX_LANES_PER_PASS",
    "MAX_SPP_PER_PASS",
    "MAX_SPP",
    "PRESET_KINDS",
    "RenderSettings",
    "check_film_memory",
    "load_preset",
    "sample_passes",
]

#: Stratified sub-pixel positions per pixel side of the tear-mask pass.
MASK_SUBPIXELS = 4
#: Most pixels a film may have: Mitsuba indexes a film's pixels, and the rays of a pass, with
#: 32-bit integers (larger sample counts it splits into passes itself).
MAX_PIXELS = 2**32 - 1
#: Most samples per pixel: Mitsuba's sample count is a 32-bit integer.
MAX_SPP = 2**32 - 1
#: Most samples one ``mi.render`` call traces (its wavefront: a lane a sample). Mitsuba traces
#: every sample of an image in one wavefront, and fxgen's integrator died with signal 11 at
#: 2^28 lanes (512 x 512 at 1024 spp); a render with more samples is made in passes of at most
#: this many lanes (:func:`sample_passes`). 2^26 keeps every preset in one pass (1024 x 1024 at
#: 64 spp, 512 x 512 at 256).
MAX_LANES_PER_PASS = 2**26
#: Most samples per pixel in one pass. Memory grows with a pass's samples per pixel, not only
#: with its lanes: on the frontal crying example, 2^26 lanes took 1.1 GB at 512 x 512 x 256 spp
#: but 4.1 GB at 64 x 64 x 16384 spp, and passes of those died with signal 11 at 5.2 GB; at 1024
#: spp a pass took 1.0 GB. A square and a power of two, as the samplers want.
MAX_SPP_PER_PASS = 1024
#: Bytes of memory a rendered pixel needs at the peak (the film, the image, the rays of one pass,
#: the masks, depth and normals, the files' buffers): 330 measured between 1024 x 1024 and
#: 2048 x 2048 on the procedural head, rounded up.
BYTES_PER_PIXEL = 400
#: And this many more with `variance` on (six moment channels, measured at 1024² to 2048²: ~72).
VARIANCE_BYTES_PER_PIXEL = 96
#: The share of the machine's memory one render may take (the rest is the head's meshes, the
#: scene, the operating system).
MEMORY_SHARE = 0.8

PositiveInt = Annotated[int, Field(strict=True, gt=0)]


class CameraPreset(Model):
    """A perspective camera in millimetres."""

    description: str = ""
    origin: Vec3
    target: Vec3
    up: Vec3 = (0.0, 1.0, 0.0)
    fov_deg: Number = Field(gt=0.0, lt=180.0)

    @model_validator(mode="after")
    def _aims(self) -> "CameraPreset":
        if self.origin == self.target:
            raise ValueError("origin and target are the same point: the camera looks nowhere")
        return self


class AreaLight(Model):
    """A rectangular area light facing ``target`` from ``position``."""

    name: str = Field(min_length=1)
    shape: Literal["rectangle"] = "rectangle"
    position: Vec3
    target: Vec3
    size_mm: tuple[Number, Number]
    radiance: Color

    @field_validator("size_mm")
    @classmethod
    def _positive(cls, v: tuple[float, float]) -> tuple[float, float]:
        if min(v) <= 0:
            raise ValueError("both sides must be > 0 mm")
        return v


class Environment(Model):
    """Light from all around: a constant colour or an HDR environment map file (OpenEXR or
    Radiance HDR; a relative path is from the spec file's folder)."""

    kind: Literal["constant", "envmap"] = "constant"
    radiance: Color = (0.0, 0.0, 0.0)
    filename: str | None = None
    scale: Number = Field(default=1.0, gt=0.0)

    @model_validator(mode="after")
    def _file(self) -> "Environment":
        if self.kind == "envmap" and not self.filename:
            raise ValueError("an envmap environment needs filename = 'path/to/map.exr'")
        return self


class LightRig(Model):
    """Area lights plus an optional environment."""

    description: str = ""
    lights: tuple[AreaLight, ...] = ()
    environment: Environment | None = None


class RenderSettings(Model):
    """Resolution, samples, integrator, the variant to ask for, and the display image."""

    description: str = ""
    resolution: tuple[PositiveInt, PositiveInt] = (512, 512)
    sampler: Literal["independent", "stratified", "multijitter", "ldsampler"] = "stratified"
    spp: Integer = Field(default=64, gt=0, le=MAX_SPP)
    #: How next-event estimation picks a light: ``uniform`` (Mitsuba's default, each emitter
    #: alike), ``contribution`` (in proportion to an estimate of the irradiance each gives
    #: at the camera's target, :func:`render.scene.emitter_weights`) or ``local`` (the
    #: ``tearpath`` integrator's estimate at each shading point, :mod:`render.integrator`;
    #: another integrator takes ``contribution`` instead).
    emitter_sampling: Literal["uniform", "contribution", "local"] = "uniform"
    #: ``tearpath`` (:mod:`render.integrator`): ``path`` with shadow rays that see through tears.
    integrator: Literal["path", "volpath", "tearpath"] = "path"
    #: ``tearpath``: the light that tear water mirrors, traced at every water vertex
    #: (the mirror direction's first segment; the image's mean is unchanged, its noise in
    #: highlights far lower); False: found only by the paths that happen to reflect, with
    #: probability the Fresnel reflectance (2 to 4 %), as Mitsuba's ``path`` does.
    mirror_light: StrictBool = True
    max_depth: Integer = Field(default=8, ge=1, le=1024)
    #: The path depth from which Russian roulette may end a path (Mitsuba's ``rr_depth``;
    #: unbiased at any value, fewer deep bounces traced the lower it is).
    rr_depth: Integer = Field(default=5, ge=1, le=1024)
    rfilter: Literal["box", "gaussian", "tent"] = "box"
    variant: str = "auto"
    seed: Seed = 0
    #: The display PNG is the linear image times 2**exposure_ev.
    exposure_ev: Number = Field(default=0.0, ge=-30.0, le=30.0)
    #: Linear RGB behind the subject in the display PNG (the EXR keeps alpha instead).
    background: Color = (0.18, 0.18, 0.18)
    png_bits: Literal[8, 16] = 8
    #: Also write each image's per-sample variance, ``<image>.variance.exr`` (for statistical
    #: regression tests: :mod:`render.integrator`'s ``rgbmoment``). Needs the box filter.
    variance: StrictBool = False

    @field_validator("variance")
    @classmethod
    def _variance_filter(cls, v: bool, info: ValidationInfo) -> bool:
        rfilter = info.data.get("rfilter")
        if v and rfilter is not None and rfilter != "box":
            raise ValueError(
                f"variance = true needs rfilter = 'box' (got {rfilter!r}): with the box filter "
                "a pixel's variance is that of its own samples; a wider filter mixes weighted "
                "samples of neighbouring pixels, whose spread is no per-sample variance")
        return v

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        # ``variance`` is left out while it is off, so that adding the setting changed no
        # stimulus or image id (ids hash the dumped settings; results folders stay resumable).
        data = handler(self)
        if not self.variance:
            data.pop("variance", None)
        if self.emitter_sampling == "uniform":  # as before the setting: the same ids
            data.pop("emitter_sampling", None)
        if self.rr_depth == 5:  # Mitsuba's default, as before the setting
            data.pop("rr_depth", None)
        if self.mirror_light:  # the default: the same ids (the same image in the mean)
            data.pop("mirror_light", None)
        return data

    @field_validator("resolution")
    @classmethod
    def _pixels(cls, v: tuple[int, int]) -> tuple[int, int]:
        w, h = v
        if w * h > MAX_PIXELS:
            raise ValueError(f"{w} x {h} = {w * h} pixels is more than {MAX_PIXELS} (Mitsuba indexes "
                             "a film's pixels with 32-bit integers)")
        return v

    @field_validator("spp")
    @classmethod
    def _square(cls, v: int, info: ValidationInfo) -> int:
        sampler = info.data.get("sampler")
        if sampler in ("stratified", "multijitter") and round(v**0.5) ** 2 != v:
            raise ValueError(f"the {sampler} sampler needs a square sample count (4, 9, 16, 64, "
                             f"...); Mitsuba would silently round {v}")
        return v

    @property
    def pixels(self) -> int:
        return int(self.resolution[0]) * int(self.resolution[1])

    @property
    def passes(self) -> tuple[int, ...]:
        """The samples per pixel of each render pass (:func:`sample_passes`)."""
        return sample_passes(self.spp, self.pixels, self.sampler)


def _largest_allowed(n: int, sampler: str) -> int:
    """The largest sample count at most ``n`` (>= 1) that ``sampler`` takes as it is: a square
    for ``stratified`` and ``multijitter``, a power of two for ``ldsampler``, any for
    ``independent``."""
    if sampler in ("stratified", "multijitter"):
        return math.isqrt(n) ** 2
    if sampler == "ldsampler":
        return 1 << (n.bit_length() - 1)
    return n


def sample_passes(spp: int, pixels: int, sampler: str = "independent", *,
                  max_lanes: int | None = None) -> tuple[int, ...]:
    """How a render of ``spp`` samples per pixel over ``pixels`` pixels is split into passes of
    at most ``max_lanes`` (default :data:`MAX_LANES_PER_PASS`) samples each and at most
    :data:`MAX_SPP_PER_PASS` samples a pixel: ``(spp,)`` where it fits in one (so such renders are as they always were), else the passes' sample counts,
    summing to ``spp``. Each pass's count is one the sampler takes as it is (a square for the
    stratified samplers; see :func:`_largest_allowed`), as large as the bound allows: equal
    passes of the largest such count, and smaller ones for the rest. A film whose every pixel
    cannot get even one sample in a pass has been refused by :func:`check_film_memory`; here
    such a film gets passes of 1.
    """
    max_lanes = MAX_LANES_PER_PASS if max_lanes is None else int(max_lanes)
    spp, pixels = int(spp), int(pixels)
    most = min(MAX_SPP_PER_PASS, max(1, max_lanes // max(pixels, 1)))
    if spp <= most:
        return (spp,)
    cap = most
    out = []
    left = spp
    while left:
        n = _largest_allowed(min(left, cap), sampler)
        reps = left // n
        out += [n] * reps
        left -= n * reps
    return tuple(out)


def _machine_memory() -> int | None:
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_film_memory(settings: RenderSettings, where: str = "", *, memory: int | None = None) -> None:
    """:class:`InputError` (key ``render.resolution``) for a film the machine cannot hold.

    Rendering needs about :data:`BYTES_PER_PIXEL` bytes a pixel at its peak (and
    :data:`VARIANCE_BYTES_PER_PIXEL` more with ``variance``: six moment channels); a film that needs
    more than :data:`MEMORY_SHARE` of the machine's memory (``memory`` bytes; default: this
    machine's) is refused before anything is allocated.
    """
    if settings.pixels > MAX_LANES_PER_PASS:
        w, h = settings.resolution
        prefix = f"{where}: " if where else ""
        raise InputError(
            f"{prefix}key 'render.resolution': a {w} x {h} film is {settings.pixels} pixels, more "
            f"than the {MAX_LANES_PER_PASS} samples one render pass may trace "
            "(MAX_LANES_PER_PASS): one sample a pixel would not fit in a pass")
    memory = _machine_memory() if memory is None else memory
    need = settings.pixels * (BYTES_PER_PIXEL + (VARIANCE_BYTES_PER_PIXEL if settings.variance else 0))
    if memory is not None and need > MEMORY_SHARE * memory:
        w, h = settings.resolution
        prefix = f"{where}: " if where else ""
        raise InputError(
            f"{prefix}key 'render.resolution': a {w} x {h} film needs about {need / 2**30:.1f} GiB "
            f"to render, more than {MEMORY_SHARE:.0%} of this machine's {memory / 2**30:.1f} GiB")


#: Preset kind (folder under scenes/) -> the model it holds.
PRESET_KINDS: dict[str, type[Model]] = {
    "cameras": CameraPreset,
    "lights": LightRig,
    "render": RenderSettings,
}


def load_preset(kind: str, name: str):
    """The preset ``name`` of ``kind`` (``cameras``, ``lights``, ``render``); an unknown name lists
    the valid ones."""
    if kind not in PRESET_KINDS:
        raise InputError(f"unknown preset kind {kind!r}; valid: {', '.join(PRESET_KINDS)}")
    if not isinstance(name, str) or "/" in name or name.endswith(".toml"):
        raise InputError(f"{kind} preset {name!r}: expected a preset name")
    return load_model(preset_path(kind, name), PRESET_KINDS[kind])
