"""Tear specifications: data (TOML presets in ``scenes/tears/``) read into frozen, validated models.

A :class:`TearSpec` describes one tear, either a dripping teardrop (``kind = "drip"``, §4.1) or a
shedding tear that runs down the skin (``kind = "shed"``, §4.2). Unknown keys are errors, and
every error names the file and the key.

Time. Animation time (seconds) maps to the paper's parameter ``t`` through the tear's
:class:`Timing`: ``t = t0 + rate * (time - onset)`` from ``onset`` on; before ``onset`` the
tear does not exist yet.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fxgen.config import describe_validation_error, preset_dir, read_toml
from fxgen.errors import InputError

__all__ = [
    "DropParams",
    "TearSpec",
    "Timing",
    "default_tear",
    "load_tear",
    "tear_names",
    "tears_dir",
]

Vec3 = tuple[float, float, float]

#: A drip's paper ``t`` at onset when its timing gives none (its formula needs ``t > 0``).
DRIP_DEFAULT_T0: float = 1.0


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Timing(_Model):
    """The tear's schedule: animation time (s) to the paper's ``t``, and the growth ``h = s + c t``.

    Attributes
    ----------
    onset : float
        Animation time (s) at which the tear appears.
    rate : float
        Paper-``t`` units per second (> 0).
    t0 : float
        Paper ``t`` at onset (>= 0; a drip needs > 0 because its formula divides by ``t``, and
        its default is :data:`DRIP_DEFAULT_T0`).
    s : float
        Covered path length at paper ``t = 0``, mm (shedding tears).
    c : float
        Growth of the covered length per paper-``t`` unit, mm (shedding tears).
    """

    onset: float = 0.0
    rate: float = Field(default=1.0, gt=0.0)
    t0: float = Field(default=0.0, ge=0.0)
    s: float = Field(default=3.0, ge=0.0)
    c: float = Field(default=15.0, ge=0.0)

    def active(self, time: float) -> bool:
        """Whether the tear exists at animation ``time``."""
        return float(time) >= self.onset

    def paper_t(self, time: float) -> float:
        """The paper's ``t`` at animation ``time`` (``t0`` at onset, growing at ``rate``)."""
        return self.t0 + self.rate * (float(time) - self.onset)

    def covered_length(self, time: float) -> float:
        """``h = s + c t`` in mm (before clipping to the path's length); 0 before onset."""
        if not self.active(time):
            return 0.0
        return self.s + self.c * self.paper_t(time)


class DropParams(_Model):
    """A dripping teardrop's shape (Lin & Cheng eq. of §4.1) and how it hangs and falls.

    With the paper's ``t`` the drop is ``beta t`` long, ``alpha / (2 t)`` in widest radius, and
    hangs ``lam t`` below its anchor point (see :func:`fxgen.tears.teardrop.teardrop`).

    Attributes
    ----------
    alpha : float
        Width parameter, mm (widest radius ``alpha / (2 t)``).
    beta : float
        Length parameter, mm (length ``beta t``).
    lam : float
        Drip travel parameter, mm (``lam t`` between the hang point and the drop's neck).
    anchor : str or None
        Landmark it hangs from; None means ``lower_eyelid_{side}``.
    detach_after_s : float
        Seconds after onset at which it lets go and falls freely under gravity.
    clearance_mm : float
        Smallest gap between the hanging drop and the skin.
    fall_limit_mm : float
        The drop is gone once it has fallen this far (out of the picture).
    resolution : (int, int)
        ``(n_u, n_v)`` of the drop's mesh (n_u even, so the widest ring is sampled).
    """

    alpha: float = Field(default=3.6, gt=0.0)
    beta: float = Field(default=4.0, gt=0.0)
    lam: float = Field(default=0.5, ge=0.0)
    anchor: str | None = None
    detach_after_s: float = Field(default=0.5, ge=0.0)
    clearance_mm: float = Field(default=0.2, ge=0.0)
    fall_limit_mm: float = Field(default=300.0, gt=0.0)
    resolution: tuple[int, int] = (24, 32)

    @model_validator(mode="after")
    def _res(self) -> "DropParams":
        nu, nv = self.resolution
        if nu < 2 or nu % 2 or nv < 3:
            raise ValueError("resolution: expected (n_u, n_v) with n_u even >= 2 and n_v >= 3")
        return self


class TearSpec(_Model):
    """One tear. Lengths in millimetres.

    Attributes
    ----------
    kind : "drip" or "shed"
    side : "left" or "right"
        The subject's own side (left = +x); picks default landmarks ``*_l`` / ``*_r``.
    name : str
        Name of the tear's mesh in :func:`fxgen.tears.tear_meshes` (default ``"{kind}_{side}"``).
    path : list of landmark names or (x, y, z) points, optional
        A shedding tear's route, snapped onto the skin; by default it is traced downhill from
        ``eye_inner_corner_{side}``, nudged toward ``nasolabial_{side}``.
    timing : Timing
    thickness_mm : float
        A shedding tear's film height above the skin along its centre line, 0.02 to 2 mm (the
        cross-section is a rounded cap, see ``profile_power``).
    edge_height_mm : float
        The film's height at its outline, where it meets the skin (>= 0.02 mm, at most
        ``thickness_mm``): short side walls keep the shell closed and its top outside the skin.
    profile_power : float
        Exponent ``p`` of the cross-section ``h(d) = h_edge + (thickness - h_edge) (1 -
        (d / half_width)^2)^p``: 1 is a parabola (the small-contact-angle limit of a circular
        arc), 0.5 a half-ellipse (steep rim).
    width_mm : float
        Mean rivulet width (twice the mean half-width around the path).
    width_variation : float
        Relative amplitude (0..0.6) of the half-width's smooth variation along the path: the
        half-width stays within ``(1 +- width_variation) * width_mm / 2``.
    width_wavelength_mm : float
        Typical distance between a bulge and the next along the path.
    head_factor : float
        The head bead's peak thickness, as a multiple of ``thickness_mm`` (>= 1).
    head_length_mm : float
        How far behind the front the bead extends.
    roughness : float
        Fraction (0..1) of top-surface vertices raised by skin-roughness noise.
    bump_height_mm : float
        Largest raise of a chosen vertex (before MLS smoothing).
    bump_radius_mm : float
        The MLS smoothing length ``eps`` of the bumps.
    mls_degree : int
        Degree of the MLS fit that smooths the bumps.
    embed_depth_mm : float
        How deep the tear's bottom surface lies inside the skin.
    edge_mm : float
        Target edge length of the subdivided base surface (the subdivision uses at most
        ``width_mm * (1 - width_variation / 2) / 8``, about an eighth of the width, so the rounded
        cross-section is resolved).
    path_length_mm : float
        Longest traced path.
    nudge : float
        Weight of the pull toward ``nasolabial_{side}`` while tracing (0 = pure steepest descent).
    uphill_tolerance_mm : float
        A user path may rise at most this much anywhere.
    wet_fade_mm : float
        The skin's wetness falls from 1 to 0 over this distance beyond the tear's outline.
    seed : int
        Seed of the noise (and any other random choice).
    drop : DropParams
    """

    kind: Literal["drip", "shed"]
    side: Literal["left", "right"] = "left"
    name: str = ""
    description: str = ""
    path: list[Union[str, Vec3]] | None = None
    timing: Timing = Timing()
    thickness_mm: float = Field(default=0.25, ge=0.02, le=2.0)
    edge_height_mm: float = Field(default=0.03, ge=0.02, le=2.0)
    profile_power: float = Field(default=1.0, ge=0.25, le=2.0)
    width_mm: float = Field(default=2.0, gt=0.0, le=20.0)
    width_variation: float = Field(default=0.25, ge=0.0, le=0.6)
    width_wavelength_mm: float = Field(default=7.0, gt=0.0, le=100.0)
    head_factor: float = Field(default=2.5, ge=1.0, le=10.0)
    head_length_mm: float = Field(default=2.5, gt=0.0)
    roughness: float = Field(default=0.05, ge=0.0, le=1.0)
    bump_height_mm: float = Field(default=0.15, ge=0.0, le=2.0)
    bump_radius_mm: float = Field(default=0.3, gt=0.0)
    mls_degree: int = Field(default=1, ge=0, le=3)
    embed_depth_mm: float = Field(default=0.05, gt=0.0, le=1.0)
    edge_mm: float = Field(default=0.25, ge=0.02, le=5.0)
    path_length_mm: float = Field(default=80.0, gt=0.0)
    nudge: float = Field(default=1.0, ge=0.0)
    uphill_tolerance_mm: float = Field(default=0.5, ge=0.0)
    wet_fade_mm: float = Field(default=1.0, gt=0.0)
    seed: int = Field(default=0, ge=0)
    drop: DropParams = DropParams()

    @model_validator(mode="before")
    @classmethod
    def _drip_t0(cls, data):
        # A drip's formula needs t > 0: its default t0 is DRIP_DEFAULT_T0 unless one is given.
        if isinstance(data, dict) and data.get("kind") == "drip":
            timing = data.get("timing", {})
            if isinstance(timing, dict) and "t0" not in timing:
                data = {**data, "timing": {**timing, "t0": DRIP_DEFAULT_T0}}
        return data

    @model_validator(mode="after")
    def _check(self) -> "TearSpec":
        if self.kind == "drip" and self.timing.t0 <= 0:
            raise ValueError(
                "timing.t0 must be > 0 for a drip (the teardrop formula divides by t)"
            )
        if self.kind == "shed" and self.edge_height_mm > self.thickness_mm:
            raise ValueError(
                f"edge_height_mm ({self.edge_height_mm}) must not exceed thickness_mm "
                f"({self.thickness_mm}): the film is thickest along its centre line"
            )
        if self.path is not None and len(self.path) < 2:
            raise ValueError("path: needs at least two points or landmark names")
        return self

    @property
    def suffix(self) -> str:
        """The landmark suffix of the tear's side, ``"l"`` or ``"r"``."""
        return "l" if self.side == "left" else "r"

    @property
    def label(self) -> str:
        """The tear's mesh name."""
        return self.name or f"{self.kind}_{self.side}"

    @property
    def anchor(self) -> str:
        """The landmark a drip hangs from."""
        return self.drop.anchor or f"lower_eyelid_{self.suffix}"


# ------------------------------------------------------------------------------------ presets


def tears_dir() -> Path:
    """The tear presets folder: ``$FXGEN_SCENES_DIR/tears``, else ``scenes/tears``."""
    return preset_dir("tears")


def tear_names() -> list[str]:
    """Names of the tear presets."""
    d = tears_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []



def tear_from_dict(data: dict, *, where: str = "tear spec") -> TearSpec:
    """Validate a plain dict into a :class:`TearSpec`; :class:`InputError` names the key."""
    try:
        return TearSpec.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{where}: {describe_validation_error(err)}") from None


def load_tear(name_or_path) -> TearSpec:
    """A tear preset by name (``scenes/tears/<name>.toml``) or a TOML file by path.

    An unknown name lists the valid ones; ``FXGEN_SCENES_DIR`` overrides the scenes folder.
    """
    text = str(name_or_path)
    path = Path(text)
    if not (path.suffix.lower() == ".toml" or path.is_file()):
        path = tears_dir() / f"{text}.toml"
        if not path.is_file():
            valid = ", ".join(tear_names()) or "none"
            raise InputError(f"unknown tear preset {text!r}; valid: {valid}")
    data = read_toml(path)
    return tear_from_dict(data, where=str(path))


def default_tear(kind: str, side: str = "left") -> TearSpec:
    """The preset ``{kind}_{side}`` if there is one, else the built-in defaults for them."""
    if kind not in ("drip", "shed"):
        raise InputError(f"tear kind {kind!r}: expected 'drip' or 'shed'")
    if side not in ("left", "right"):
        raise InputError(f"tear side {side!r}: expected 'left' or 'right'")
    if f"{kind}_{side}" in tear_names():
        return load_tear(f"{kind}_{side}")
    return TearSpec(kind=kind, side=side)
