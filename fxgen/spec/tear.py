"""Tears as data: the presets in ``scenes/tears/`` and the tables a stimulus writes inline, read
into a union of frozen models discriminated by ``kind``:

* ``drip`` (:class:`DripTear`): a dripping teardrop, the paper's §4.1 surface of revolution, that
  hangs from a landmark and then falls;
* ``shed`` (:class:`ShedTear`): a shedding tear that runs down the skin, §4.2;
* ``pool`` (:class:`PoolTear`): tear-filled eyes: the lower lid's tear meniscus as water, rising
  from its normal height to a full one before a tear sheds; a shed or drip tear on the same side
  then starts from it;
* ``mesh`` (:class:`MeshTear`): a closed water mesh of the user's own, the same at every time.

Time. Animation time (seconds) maps to the paper's parameter ``t`` through the tear's timing:
``t = t0 + rate * (time - onset)`` from ``onset`` on; before ``onset`` the tear does not exist.
Unknown keys are errors, and every error names the file and the key.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Union

from pydantic import Field, TypeAdapter, model_validator

from fxgen.constants import TEAR_CONTACT_ANGLE_DEG
from fxgen.errors import InputError
from fxgen.spec._base import (
    Integer, Model, Number, Seed, Vec3, preset_names, preset_path, read_toml, validate,
)

__all__ = [
    "DripTear",
    "DripTiming",
    "DropParams",
    "MENISCUS_HEIGHT_RANGE_MM",
    "MeshTear",
    "PoolTear",
    "PoolTiming",
    "ShedTear",
    "ShedTiming",
    "TEAR_KINDS",
    "TEAR_MODEL_VERSION",
    "Tear",
    "Timing",
    "default_tear",
    "load_tear",
    "tear_from_dict",
    "tear_names",
]

#: Bumped whenever the tear models make different meshes from the same spec (image ids include
#: it): 2 = a shed tear's path is found on the rest face and carried with the skin; 3 = the
#: ``pool`` kind (the lower lid's tear meniscus), and on a face with lid margins (the scan-based
#: head) a drip with no ``drop.anchor`` hangs from the lower lid margin itself; 4 = a filling
#: pool's air surface bulges (``full_bulge_mm``).
TEAR_MODEL_VERSION = 4
#: The kinds of tear fxgen models (a ``mesh`` tear is the user's own).
TEAR_KINDS: tuple[str, ...] = ("drip", "shed", "pool")
#: The valid tear meniscus heights, mm: (low, high], low excluded. Clinically 0.2-0.4 mm in
#: normal eyes, up to about 0.7 mm in reflex tearing; up to 1.5 mm for an eye brimming over.
MENISCUS_HEIGHT_RANGE_MM: tuple[float, float] = (0.0, 1.5)
#: A brimming pool's bulge is at most this fraction of its height.
MAX_POOL_BULGE_FRACTION: float = 0.5


class Timing(Model):
    """When a tear exists and its paper ``t``.

    Attributes
    ----------
    onset : float
        Animation time (s) at which the tear appears.
    rate : float
        Paper-``t`` units per second (> 0).
    t0 : float
        Paper ``t`` at onset (>= 0).
    """

    onset: Number = 0.0
    rate: Number = Field(default=1.0, gt=0.0)
    t0: Number = Field(default=0.0, ge=0.0)

    def active(self, time: float) -> bool:
        """Whether the tear exists at animation ``time``."""
        return float(time) >= self.onset

    def paper_t(self, time: float) -> float:
        """The paper's ``t`` at animation ``time`` (``t0`` at onset, growing at ``rate``)."""
        return self.t0 + self.rate * (float(time) - self.onset)


class ShedTiming(Timing):
    """A shedding tear's timing and its growth ``h = s + c t`` (the paper's step 5).

    Attributes
    ----------
    s : float
        Covered path length at paper ``t = 0``, mm.
    c : float
        Growth of the covered length per paper-``t`` unit, mm.
    """

    s: Number = Field(default=3.0, ge=0.0)
    c: Number = Field(default=15.0, ge=0.0)

    def covered_length(self, time: float) -> float:
        """``h = s + c t`` in mm (before clipping to the path's length); 0 before onset."""
        if not self.active(time):
            return 0.0
        return self.s + self.c * self.paper_t(time)


class DripTiming(Timing):
    """A drip's timing: its paper ``t`` must stay > 0 (the teardrop formula divides by it)."""

    t0: Number = Field(default=1.0, gt=0.0)


class DropParams(Model):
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

    alpha: Number = Field(default=3.6, gt=0.0, le=100.0)
    beta: Number = Field(default=4.0, gt=0.0, le=100.0)
    lam: Number = Field(default=0.5, ge=0.0, le=100.0)
    anchor: str | None = None
    detach_after_s: Number = Field(default=0.5, ge=0.0)
    clearance_mm: Number = Field(default=0.2, ge=0.0, le=10.0)
    fall_limit_mm: Number = Field(default=300.0, gt=0.0)
    resolution: tuple[Integer, Integer] = (24, 32)

    @model_validator(mode="after")
    def _res(self) -> "DropParams":
        nu, nv = self.resolution
        if nu < 2 or nu % 2 or nv < 3 or nu * nv > 1_000_000:
            raise ValueError("resolution: expected (n_u, n_v) with n_u even >= 2, n_v >= 3 and "
                             "at most a million vertices")
        return self


class _FxgenTear(Model):
    """What fxgen's own tear models share: the subject's side, a name, a description."""

    side: Literal["left", "right"] = "left"
    name: str = ""
    description: str = ""
    #: The skin's wetness falls from 1 to 0 over this distance beyond the tear, mm.
    wet_fade_mm: Number = Field(default=1.0, gt=0.0, le=50.0)

    @property
    def suffix(self) -> str:
        """The landmark suffix of the tear's side, ``"l"`` or ``"r"``."""
        return "l" if self.side == "left" else "r"

    @property
    def label(self) -> str:
        """The tear's mesh name."""
        return self.name or f"{self.kind}_{self.side}"


class DripTear(_FxgenTear):
    """A dripping teardrop (§4.1) hanging from ``drop.anchor``, then falling. Without an anchor
    it hangs from the lower lid margin of its side on a face that has one (the scan-based head:
    at the middle of the lid, or where a ``pool`` on the same side overflows), else from the
    ``lower_eyelid_{side}`` landmark."""

    kind: Literal["drip"]
    timing: DripTiming = DripTiming()
    drop: DropParams = DropParams()

    @property
    def anchor(self) -> str:
        """The landmark the drop hangs from."""
        return self.drop.anchor or f"lower_eyelid_{self.suffix}"


class ShedTear(_FxgenTear):
    """A shedding tear (§4.2): a film of water along a path down the skin. Lengths in mm.

    Attributes
    ----------
    path : list of landmark names or (x, y, z) points, optional
        The route, snapped onto the skin; by default it is traced downhill from
        ``eye_inner_corner_{side}``, nudged toward ``nasolabial_{side}``.
    timing : ShedTiming
    contact_angle_deg : float
        The angle (degrees, in (0, 180)) at which the water meets the skin along its outline:
        the cross-section is then the circular arc that meets the skin at that angle (surface
        tension's shape at a rivulet's width, which is under the capillary length of tears,
        about 2 mm), so the height follows the local width, ``(w / 2) tan(theta / 2)`` on the
        centre line. Default :data:`fxgen.constants.TEAR_CONTACT_ANGLE_DEG` (52: tears on skin,
        from measurements; the sources are there). Above 90 degrees the arc would overhang its
        footprint: the half-disc is taken (a rivulet that steep breaks into beads).
    thickness_mm : float, optional
        Instead of the contact angle, a fixed height above the skin along the centre line,
        0.02 to 2 mm, with the cross-section of ``profile_power`` (not both).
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
        Relative amplitude (0..0.6) of the half-width's smooth variation along the path.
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
        Target edge length of the subdivided base surface (at most about an eighth of the
        width is used, so the rounded cross-section is resolved).
    path_length_mm : float
        Longest traced path.
    nudge : float
        Weight of the pull toward ``nasolabial_{side}`` while tracing (0 = steepest descent).
    uphill_tolerance_mm : float
        A path may rise at most this much anywhere.
    drain_after_s : float or None
        Seconds after onset at which the eye stops feeding the rivulet (None: it never does):
        from then on its tail runs down the path at ``drain_mm_s``, the water flowing on ahead
        of it, and behind the tail the track stays wet (glossy) with beads of water left where
        the rivulet was widest (the bulges of its width).
    drain_mm_s : float
        How fast the tail runs down, mm/s.
    bead_fraction : float
        A bead's contact radius as a fraction of the rivulet's local half-width where it is
        left (0 to 1; 0: no beads); it meets the skin at the contact angle, a spherical cap.
    drop_inflow_mm3_s : float
        Once the rivulet's head has reached the end of its path (the jaw line, where a traced
        path leaves the face's underside), the water it brings gathers there as a drop at this
        rate (mm^3/s; 0: no drop), until the drop's weight beats surface tension (Tate's law,
        :func:`fxgen.tears.shedding.jaw_drop_volume`) and it falls; the next one gathers.
        Inflow stops when a draining rivulet's tail reaches the end.
    seed : int
        Seed of the noise.
    """

    kind: Literal["shed"]
    path: tuple[str | Vec3, ...] | None = None
    timing: ShedTiming = ShedTiming()
    contact_angle_deg: Number = Field(default=TEAR_CONTACT_ANGLE_DEG, gt=0.0, lt=180.0)
    thickness_mm: Number | None = Field(default=None, ge=0.02, le=2.0)
    edge_height_mm: Number = Field(default=0.03, ge=0.02, le=2.0)
    profile_power: Number = Field(default=1.0, ge=0.25, le=2.0)
    width_mm: Number = Field(default=2.0, gt=0.0, le=20.0)
    width_variation: Number = Field(default=0.25, ge=0.0, le=0.6)
    width_wavelength_mm: Number = Field(default=7.0, gt=0.0, le=100.0)
    head_factor: Number = Field(default=2.5, ge=1.0, le=10.0)
    head_length_mm: Number = Field(default=2.5, gt=0.0, le=100.0)
    roughness: Number = Field(default=0.05, ge=0.0, le=1.0)
    bump_height_mm: Number = Field(default=0.15, ge=0.0, le=2.0)
    bump_radius_mm: Number = Field(default=0.3, gt=0.0, le=20.0)
    mls_degree: Integer = Field(default=1, ge=0, le=3)
    embed_depth_mm: Number = Field(default=0.05, gt=0.0, le=1.0)
    edge_mm: Number = Field(default=0.25, ge=0.02, le=5.0)
    path_length_mm: Number = Field(default=80.0, gt=0.0, le=500.0)
    nudge: Number = Field(default=1.0, ge=0.0, le=100.0)
    uphill_tolerance_mm: Number = Field(default=0.5, ge=0.0, le=50.0)
    drain_after_s: Number | None = Field(default=None, ge=0.0)
    drain_mm_s: Number = Field(default=12.0, gt=0.0, le=1000.0)
    bead_fraction: Number = Field(default=0.55, ge=0.0, le=1.0)
    drop_inflow_mm3_s: Number = Field(default=4.0, ge=0.0, le=1000.0)
    seed: Seed = 0

    @model_validator(mode="after")
    def _check(self) -> "ShedTear":
        if self.thickness_mm is not None and "contact_angle_deg" in self.model_fields_set:
            raise ValueError(
                "give contact_angle_deg (the height follows the width) or thickness_mm (a "
                "fixed height), not both")
        if self.thickness_mm is not None and self.edge_height_mm > self.thickness_mm:
            raise ValueError(
                f"edge_height_mm ({self.edge_height_mm}) must not exceed thickness_mm "
                f"({self.thickness_mm}): the film is thickest along its centre line")
        narrow = self.width_mm / 2 * (1.0 - self.width_variation)
        if self.thickness_mm is None and self.edge_height_mm > self.centre_height_mm(narrow):
            raise ValueError(
                f"edge_height_mm ({self.edge_height_mm}) must not exceed the centre height at "
                f"the narrowest width ({self.centre_height_mm(narrow):.3f} mm at "
                f"contact_angle_deg = {self.contact_angle_deg}): the film is thickest along its "
                "centre line")
        if self.path is not None and len(self.path) < 2:
            raise ValueError("path: needs at least two points or landmark names")
        return self

    def tail_at(self, time: float) -> float:
        """Where the rivulet's tail is on its path at ``time`` (mm of arc length): 0 until
        ``drain_after_s`` after onset, then running down at ``drain_mm_s``."""
        if self.drain_after_s is None:
            return 0.0
        since = float(time) - self.timing.onset - float(self.drain_after_s)
        return max(since, 0.0) * float(self.drain_mm_s)

    @property
    def arc_angle_rad(self) -> float:
        """The contact angle the cross-section's arc is drawn with (radians): the contact
        angle, at most 90 degrees (a height field cannot overhang its footprint)."""
        return math.radians(min(float(self.contact_angle_deg), 90.0))

    def centre_height_mm(self, half_width: float) -> float:
        """The height on the centre line (mm) where the half-width is ``half_width`` (mm):
        ``thickness_mm`` if given, else ``half_width tan(theta / 2)`` (the circular arc that
        meets the skin at the contact angle)."""
        if self.thickness_mm is not None:
            return float(self.thickness_mm)
        return float(half_width) * math.tan(self.arc_angle_rad / 2.0)


class MeshTear(Model):
    """A tear brought as a closed mesh file (OBJ, PLY, STL...), the same at every time.

    Attributes
    ----------
    name : str
        The tear's name in the scene and in messages.
    path : str
        The mesh file (a relative path is from the spec file's folder), in millimetres.
    embed_depth_mm : float
        How deep the mesh lies inside the skin on purpose (a film whose base is sunk into the
        skin, as fxgen's shedding tears are): the tear-in-skin check allows this much more than
        :data:`fxgen.proximity.MAX_TEAR_EMBED_MM`.
    """

    kind: Literal["mesh"]
    name: str = Field(min_length=1)
    path: str
    embed_depth_mm: Number = Field(default=0.0, ge=0.0, le=2.0)

    @property
    def label(self) -> str:
        return self.name


class PoolTiming(Model):
    """When a pool's meniscus rises.

    Attributes
    ----------
    onset : float
        Animation time (s) at which the meniscus starts to rise from ``meniscus_height_mm``.
    rise_s : float
        Seconds it takes to reach ``full_height_mm`` (a smoothstep in time; 0 = at once).
    """

    onset: Number = 0.0
    rise_s: Number = Field(default=1.0, ge=0.0, le=600.0)


_HEIGHT = dict(gt=MENISCUS_HEIGHT_RANGE_MM[0], le=MENISCUS_HEIGHT_RANGE_MM[1])


class PoolTear(_FxgenTear):
    """Tear-filled eyes: the lower lid's tear meniscus as water, rising before a tear sheds.

    The water lies in the groove where the lower lid margin meets the eyeball, from near the
    inner eye corner to near the outer one, with a concave air surface meeting lid and eyeball
    at zero contact angle (:mod:`fxgen.tears.meniscus`); it needs a face with eyeballs and lids
    that wrap them (the scan-based head). Unlike the other kinds it exists at every time: a
    normal eye has a meniscus, at ``meniscus_height_mm``, until ``timing.onset``; then it rises
    to ``full_height_mm`` over ``timing.rise_s``. The skin it wets (the lid's top, the margin
    and a ``wet_fade_mm`` border) is wet at every time. A ``shed`` tear on the same side with no
    ``path`` starts where the pool overflows, on the lid margin at ``overflow_at`` of its length
    from the inner corner; a ``drip`` with no ``drop.anchor`` hangs from the margin there.

    Attributes
    ----------
    meniscus_height_mm : float
        The meniscus height (distance between its contact lines on the eyeball and the lid, as
        OCT meniscometry measures it) along the middle of the lid before the rise, in
        :data:`MENISCUS_HEIGHT_RANGE_MM` (0 excluded, 1.5 mm): 0.2-0.4 normal, ~0.7 reflex
        tearing. It tapers to half at the strip's ends.
    full_height_mm : float or None
        The height after the rise, same range; None (the default) keeps the meniscus at
        ``meniscus_height_mm``: a static meniscus.
    full_bulge_mm : float
        How far the brimming pool's air surface bulges out (its sagitta beyond the chord
        between its contact lines, mm) after the rise: a filling eye's meniscus is pinned at the
        lid margin and swells convex, which is what makes a tear-filled eye glisten. It grows
        with the rise from 0 (the concave meniscus of a normal eye); at most
        :data:`MAX_POOL_BULGE_FRACTION` of ``full_height_mm``; ignored for a static meniscus.
    timing : PoolTiming
    overflow_at : float
        Where along the lid (0 = inner end, 1 = outer end) the pool overflows.
    embed_depth_mm : float
        How deep the water's wetted boundary lies inside the skin and the eyeball (more than
        the renderer's ray offset, ~0.01 mm; less than the allowed embedding, 0.1 mm).
    stations : int
        Cross-sections along the lid.
    inset_mm : float
        How far from each eye corner the strip ends.
    """

    kind: Literal["pool"]
    meniscus_height_mm: Number = Field(default=0.3, **_HEIGHT)
    full_height_mm: Number | None = Field(default=None, **_HEIGHT)
    full_bulge_mm: Number = Field(default=0.0, ge=0.0, le=MENISCUS_HEIGHT_RANGE_MM[1])
    timing: PoolTiming = PoolTiming()
    overflow_at: Number = Field(default=0.3, ge=0.0, le=1.0)
    embed_depth_mm: Number = Field(default=0.04, ge=0.015, le=0.06)
    stations: Integer = Field(default=48, ge=8, le=400)
    inset_mm: Number = Field(default=1.0, ge=0.0, le=10.0)
    wet_fade_mm: Number = Field(default=0.6, gt=0.0, le=50.0)

    @model_validator(mode="after")
    def _bulge(self):
        top = MAX_POOL_BULGE_FRACTION * (self.full_height_mm or 0.0)
        if self.full_height_mm is not None and self.full_bulge_mm > top:
            raise ValueError(f"full_bulge_mm = {self.full_bulge_mm:g} is more than "
                             f"{MAX_POOL_BULGE_FRACTION:g} x full_height_mm = {top:g} mm")
        return self

    def rise_at(self, time: float) -> float:
        """How far the rise has gone at animation ``time``, 0 to 1: 0 until onset, then a
        smoothstep in time to 1 at ``onset + rise_s`` (0 always for a static meniscus)."""
        if self.full_height_mm is None:
            return 0.0
        since = float(time) - self.timing.onset
        if since <= 0:
            return 0.0
        if self.timing.rise_s <= 0:
            return 1.0
        x = min(since / self.timing.rise_s, 1.0)
        return float(x * x * (3.0 - 2.0 * x))

    def height_at(self, time: float) -> float:
        """The meniscus height (mm) at animation ``time``: ``meniscus_height_mm`` until onset,
        then a smoothstep in time to ``full_height_mm`` at ``onset + rise_s``."""
        h0 = self.meniscus_height_mm
        h1 = h0 if self.full_height_mm is None else self.full_height_mm
        return float(h0 + (h1 - h0) * self.rise_at(time))

    def bulge_at(self, time: float) -> float:
        """The pool's bulge (mm) at animation ``time``: ``full_bulge_mm`` times the rise."""
        return float(self.full_bulge_mm * self.rise_at(time))


#: One tear of any kind, told apart by its ``kind`` key.
Tear = Annotated[Union[DripTear, ShedTear, PoolTear, MeshTear], Field(discriminator="kind")]
_TEAR = TypeAdapter(Tear)


def tear_names() -> list[str]:
    """Names of the tear presets."""
    return preset_names("tears")


def tear_from_dict(data: dict, *, where: str = "tear spec", prefix: str = ""):
    """Validate a table into a :class:`DripTear`, :class:`ShedTear`, :class:`PoolTear` or
    :class:`MeshTear`;
    :class:`InputError` names ``where`` and the key."""
    if not isinstance(data, dict):
        raise InputError(f"{where}: key {prefix or '(top level)'!r}: expected a tear preset name "
                         f"or a table with a 'kind' ({', '.join(TEAR_KINDS)} or mesh), "
                         f"got {data!r}")
    return validate(_TEAR, data, where, prefix, tags=(*TEAR_KINDS, "mesh"))


def load_tear(name_or_path) -> DripTear | ShedTear | PoolTear:
    """A tear preset by name (``scenes/tears/<name>.toml``) or a TOML file by path; an unknown
    name lists the valid ones."""
    path = preset_path("tears", name_or_path)
    return tear_from_dict(read_toml(path), where=str(path))


def default_tear(kind: str, side: str = "left") -> DripTear | ShedTear | PoolTear:
    """The preset ``{kind}_{side}`` if there is one, else the built-in defaults for them."""
    if kind not in TEAR_KINDS:
        raise InputError(f"tear kind {kind!r}: expected {' or '.join(map(repr, TEAR_KINDS))}")
    if side not in ("left", "right"):
        raise InputError(f"tear side {side!r}: expected 'left' or 'right'")
    if f"{kind}_{side}" in tear_names():
        return load_tear(f"{kind}_{side}")
    return tear_from_dict({"kind": kind, "side": side})
