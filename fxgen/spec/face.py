"""Faces as data: the scan-based default head, the procedural head, or a mesh a user brings.

:class:`FaceSpec` is a stimulus's ``[face]`` table:

* ``model = "ict"`` (the default): ICT-FaceKit's scan-based head (:mod:`fxgen.face.ict`);
  ``seed`` draws an identity from its shape modes, ``identity`` sets mode weights by index;
* ``model = "procedural"``: the parametric head built from scratch; ``seed`` draws its shape
  parameters, ``params`` set them by name;
* ``mesh`` + ``landmarks`` files of the user's own.

Names, indices and ranges are checked here, before any geometry is built.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from pydantic import Field, field_validator, model_validator

from fxgen.constants import DEFAULT_SKIN_TONE
from fxgen.errors import InputError
from fxgen.fileio import file_sha256
from fxgen.spec._base import Model, Number, Seed, existing_file

__all__ = [
    "FACE_MODELS",
    "FaceSpec",
    "HAIR_GROUPS",
    "ICT_DATA_SHA256",
    "ICT_GEOMETRY_VERSION",
    "IDENTITY_LIMIT",
    "IDENTITY_MODES",
    "PROCEDURAL_GEOMETRY_VERSION",
    "REDNESS_REGIONS",
    "Redness",
    "SHAPE_PARAMETERS",
    "ShapeParameter",
    "check_shape_parameters",
    "resolve_face",
]

#: Bumped whenever the procedural head's construction changes (the head cache and image ids
#: include it).
PROCEDURAL_GEOMETRY_VERSION = 2
#: The built-in face models: the scan-based default and the procedural fallback.
FACE_MODELS = ("ict", "procedural")
#: SHA-256 of ``fxgen/data/ict_facekit.npz`` as ``tools/convert_ict_facekit.py`` writes it
#: (checked when the data are loaded; part of every ICT face's id).
ICT_DATA_SHA256 = "7216bf4cdc0497e3886756f09e46a3fd25b0ce2b1f3eb4abdf7677421330eb3d"
#: Bumped whenever what :func:`fxgen.face.ict.ict_head` builds from the data changes.
ICT_GEOMETRY_VERSION = 1
#: Bumped whenever the hair strands' construction changes (part of every ICT face's id).
HAIR_VERSION = 1
#: Identity modes the ICT data carry (the leading 40 of the model's 100 PCA modes).
IDENTITY_MODES = 40
#: The scan-based head's hair, as Mitsuba curves (:mod:`fxgen.face.hair`): all by default.
HAIR_GROUPS: tuple[str, ...] = ("brows", "lashes", "scalp")
#: The regions a face's redness names (:class:`Redness`), each 0 (none) to 1 (as after hard
#: crying): the lids and the skin around the eyes, the nose tip, the cheeks, the eye white.
REDNESS_REGIONS: tuple[str, ...] = ("eyes", "nose", "cheeks", "sclera")
#: Largest skin-relief strength (pores and fine lines; 1 is the scan-based head's default).
MAX_SKIN_RELIEF = 4.0
#: The normal lower-lid tear meniscus, mm (clinical meniscometry: 0.2 to 0.4 in normal eyes),
#: and the most a face's own may be (reflex tearing reaches about 0.7; more is a ``pool`` tear).
LID_MENISCUS_MM = 0.25
LID_MENISCUS_MAX_MM = 0.7
#: Largest magnitude of an identity weight (the modes' weights are N(0, 1): 3 standard
#: deviations).
IDENTITY_LIMIT = 3.0


@dataclass(frozen=True)
class ShapeParameter:
    """One continuous shape parameter of the procedural head.

    ``unit`` is ``"mm"`` for lengths or ``"factor"`` for a dimensionless 0..1 amount.
    """

    name: str
    low: float
    default: float
    high: float
    unit: str
    doc: str

    def check(self, value) -> float:
        """``value`` as a float; :class:`InputError` naming the parameter if out of range."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(
                f"shape parameter {self.name!r} must be a number in [{self.low:g}, {self.high:g}] "
                f"{self.unit}, got {value!r}")
        v = float(value)
        if not math.isfinite(v) or v < self.low or v > self.high:
            raise InputError(
                f"shape parameter {self.name!r} = {value!r} is outside its valid range "
                f"[{self.low:g}, {self.high:g}] {self.unit}")
        return v


def _P(name, low, default, high, unit, doc):
    return name, ShapeParameter(name, low, default, high, unit, doc)


#: The shape parameters of the procedural head, in the order a seed draws them.
SHAPE_PARAMETERS: dict[str, ShapeParameter] = dict(
    [
        _P("face_width", 124.0, 136.0, 150.0, "mm", "bizygomatic (cheekbone) width of the face"),
        _P("jaw_width", 94.0, 108.0, 124.0, "mm", "bigonial width of the jaw at its angles"),
        _P("chin_length", 12.0, 20.0, 30.0, "mm", "drop of the chin below the lower lip "
           "(larger = longer lower face; menton = stomion - 24 - chin_length)"),
        _P("nose_length", 42.0, 50.0, 60.0, "mm", "vertical nasion-to-subnasale length; the tip "
           "and nostrils sit lower on a longer nose"),
        _P("nose_width", 28.0, 34.0, 42.0, "mm", "alar width (across the nostril wings)"),
        _P("nose_projection", 13.0, 18.0, 24.0, "mm", "how far the nose tip stands in front of "
           "the subnasale"),
        _P("brow_height", -5.0, 0.0, 5.0, "mm", "vertical offset of the brow ridge and glabella"),
        _P("cheek_fullness", 0.0, 0.5, 1.0, "factor", "soft-tissue fullness of the cheeks "
           "(0 gaunt .. 1 full)"),
        _P("lip_fullness", 0.0, 0.5, 1.0, "factor", "lip volume and forward projection "
           "(0 thin .. 1 full)"),
        _P("eye_spacing", 57.0, 63.0, 70.0, "mm", "interpupillary distance"),
        _P("head_length", 182.0, 195.0, 208.0, "mm", "front-to-back length of the cranium"),
    ]
)


def check_shape_parameters(params) -> dict[str, float]:
    """The parameters as floats; :class:`InputError` for an unknown name (listing the valid
    ones) or a value out of its range."""
    unknown = [k for k in params if k not in SHAPE_PARAMETERS]
    if unknown:
        raise InputError(f"unknown shape parameter {unknown[0]!r}; valid names: "
                         + ", ".join(SHAPE_PARAMETERS))
    return {k: SHAPE_PARAMETERS[k].check(v) for k, v in params.items()}


class Redness(Model):
    """How red a face is, per region (:data:`REDNESS_REGIONS`), each in [0, 1] (default 0):
    ``eyes`` (the lids and the skin around the eyes), ``nose`` (its tip and wings),
    ``cheeks``, ``sclera`` (more and redder vessels on the eye white, pinker toward the
    corners). Only the ICT head has the complexion maps these act through."""

    eyes: Number = 0.0
    nose: Number = 0.0
    cheeks: Number = 0.0
    sclera: Number = 0.0

    @field_validator("eyes", "nose", "cheeks", "sclera")
    @classmethod
    def _unit(cls, v: float, info) -> float:
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"redness.{info.field_name} = {v!r} is outside its range [0, 1] "
                             "(0: none, 1: as after hard crying)")
        return v

    @property
    def any(self) -> bool:
        """Whether any region is red at all."""
        return any(getattr(self, k) != 0.0 for k in REDNESS_REGIONS)

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in REDNESS_REGIONS}


class FaceSpec(Model):
    """The face: a built-in head (``model``, ``seed``, ``identity`` or ``params``) or a user
    mesh with landmarks.

    Attributes
    ----------
    model : str
        ``"ict"`` (default, the scan-based head) or ``"procedural"``; ignored with ``mesh``.
    seed : int or None
        Draws an identity (None: the model's average head).
    identity : list of float
        ICT identity weights by mode index (at most :data:`IDENTITY_MODES`, each in
        ``[-IDENTITY_LIMIT, IDENTITY_LIMIT]``); they replace the seed's draws for those modes.
    params : mapping of str to float
        Shape parameters of the procedural head (:data:`SHAPE_PARAMETERS`), each in its range.
    hair : list of str or None
        The ICT head's hair groups (:data:`HAIR_GROUPS`; None: all of them; ``[]``: none, a
        bald head with painted brows).
    skin_tone : float or None
        0 (very light) to 1 (very dark); None: drawn from the seed, or
        :data:`fxgen.constants.DEFAULT_SKIN_TONE`.
    redness : Redness
        Redness of the ICT head's lids, nose, cheeks and sclera, each in [0, 1] (default 0).
    skin_relief : float or None
        Strength of the skin's fine relief (pores and fine lines, a normal map; 0 to
        :data:`MAX_SKIN_RELIEF`); None: the model's default (1 for the ICT head, 0, none, for
        the procedural head and user meshes).
    lid_meniscus_mm : float
        The height of the normal tear meniscus along each lower lid (mm; clinical meniscometry
        gives 0.2 to 0.4 in normal eyes), part of the face: water in both images of a pair,
        the wet line that makes a living eye. 0: none. A face without eyeballs that its lids
        wrap (the procedural head, most user meshes) has none. A ``pool`` tear on a side
        replaces that side's in the with-tear image.
    mesh, landmarks : str or None
        A mesh file of the user's (OBJ, PLY, STL, GLB) and its landmarks file (a relative path
        is from the spec file's folder).
    """

    model: Literal["ict", "procedural"] = "ict"
    seed: Seed | None = None
    identity: tuple[Number, ...] = Field(default=(), max_length=IDENTITY_MODES)
    params: dict[str, Number] = Field(default_factory=dict)
    hair: tuple[Literal["brows", "lashes", "scalp"], ...] | None = None
    skin_tone: Number | None = Field(default=None, ge=0.0, le=1.0)
    redness: Redness = Field(default_factory=Redness)
    skin_relief: Number | None = Field(default=None, ge=0.0, le=MAX_SKIN_RELIEF)
    lid_meniscus_mm: Number = Field(default=LID_MENISCUS_MM, ge=0.0, le=LID_MENISCUS_MAX_MM)
    mesh: str | None = None
    landmarks: str | None = None

    @field_validator("params")
    @classmethod
    def _params(cls, v: dict) -> dict:
        try:
            return check_shape_parameters(v)
        except InputError as err:
            raise ValueError(str(err)) from None

    @field_validator("identity")
    @classmethod
    def _identity(cls, v: tuple) -> tuple:
        for k, w in enumerate(v):
            if abs(w) > IDENTITY_LIMIT:
                raise ValueError(f"identity[{k}] = {w!r} is outside the model's range "
                                 f"[-{IDENTITY_LIMIT:g}, {IDENTITY_LIMIT:g}] (its weights are "
                                 "N(0, 1))")
        return v

    @model_validator(mode="after")
    def _one_source(self) -> "FaceSpec":
        if self.mesh is not None and (self.seed is not None or self.params or self.identity):
            raise ValueError("give either mesh (+ landmarks) or seed/identity/params, not both")
        if self.mesh is None and self.params and self.model != "procedural":
            raise ValueError("params are the procedural head's shape parameters: add "
                             "model = \"procedural\" (the default ICT head takes seed and identity)")
        if self.hair is not None and (self.model != "ict" or self.mesh is not None):
            raise ValueError("hair is the ICT head's (brows, lashes, scalp as curves); the "
                             "procedural head and user meshes have none")
        if self.hair is not None and len(set(self.hair)) != len(self.hair):
            raise ValueError(f"repeated hair group in {list(self.hair)!r}")
        if self.redness.any and (self.model != "ict" or self.mesh is not None):
            raise ValueError("redness acts through the ICT head's complexion maps: it needs "
                             "model = \"ict\" (the procedural head and user meshes have none)")
        if self.identity and self.model != "ict":
            raise ValueError("identity weights are the ICT head's: they need model = \"ict\"")
        if self.landmarks is not None and self.mesh is None:
            raise ValueError("landmarks needs mesh")
        return self

    @property
    def tone(self) -> float | None:
        """The skin tone a user mesh gets (its own, or the default); None for the procedural
        head, which may draw it from its seed."""
        if self.mesh is None:
            return self.skin_tone
        return DEFAULT_SKIN_TONE if self.skin_tone is None else self.skin_tone


def resolve_face(spec: FaceSpec, base_dir, where: str) -> tuple[FaceSpec, dict]:
    """The face spec with its files checked and made absolute, and its record for an id: the
    procedural head's parameters and construction version, or the files' checksums."""
    if spec.mesh is None and spec.model == "ict":
        hair = list(HAIR_GROUPS if spec.hair is None else spec.hair)
        return spec, {"kind": "ict", "seed": spec.seed, "identity": list(spec.identity),
                      "hair": hair, "hair_version": HAIR_VERSION,
                      "skin_tone": spec.skin_tone, "data_sha256": ICT_DATA_SHA256,
                      "geometry_version": ICT_GEOMETRY_VERSION,
                      "redness": spec.redness.as_dict(), "skin_relief": spec.skin_relief}
    relief = {} if spec.skin_relief is None else {"skin_relief": spec.skin_relief}
    if spec.mesh is None:
        return spec, {"kind": "procedural", "seed": spec.seed,
                      "params": dict(sorted(spec.params.items())), "skin_tone": spec.skin_tone,
                      "geometry_version": PROCEDURAL_GEOMETRY_VERSION, **relief}
    mesh = existing_file(base_dir, spec.mesh, "face.mesh", where, "mesh file")
    record = {"kind": "mesh", "mesh": spec.mesh, "mesh_sha256": file_sha256(mesh),
              "skin_tone": spec.tone, **relief}
    update = {"mesh": str(mesh)}
    if spec.landmarks is not None:
        lms = existing_file(base_dir, spec.landmarks, "face.landmarks", where, "landmarks file")
        record.update(landmarks=spec.landmarks, landmarks_sha256=file_sha256(lms))
        update["landmarks"] = str(lms)
    return spec.model_copy(update=update), record
