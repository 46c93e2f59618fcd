"""Stimuli: a face, expressions, tears, times, a camera, lights and render settings.

A stimulus spec (``scenes/stimuli/*.toml``) names presets and overrides them; :func:`resolve`
turns it into a :class:`ResolvedStimulus`: every preset expanded into values, every expression
loaded into layers, every tear into a typed tear, every file it names checked and
fingerprinted, and the id computed. Nothing here builds geometry or touches the renderer.

Ids. The stimulus id hashes the *full* spec (:attr:`ResolvedStimulus.full`: presets expanded,
expression layers and tears as data, files by content). An image's id hashes what reaches the
renderer for that one image (:meth:`ResolvedStimulus.image_key`): the without-tear image of a
stimulus does not depend on its tears, nor on the time where no expression moves the face, so
two stimuli that differ only there share it.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator

from fxgen.errors import InputError
from fxgen.fileio import file_sha256
from fxgen.spec._base import (
    Color, Model, Seed, existing_file, merge, read_toml, stable_hash, validate,
)
from fxgen.spec.expression import (
    BlendshapeLayer, Expression, ExpressionRef, Layer, combine_layers, load_expression,
)
from fxgen.spec.face import FaceSpec, resolve_face
from fxgen.spec.scene import (
    CameraPreset, LightRig, RenderSettings, check_film_memory, load_preset,
)
from fxgen.spec.tear import TEAR_MODEL_VERSION, MeshTear, load_tear, tear_from_dict

__all__ = [
    "DEFAULT_PRESETS",
    "ResolvedStimulus",
    "SUBSURFACE_MIN_DEPTH",
    "StimulusSpec",
    "load_stimulus",
    "resolve",
    "slug",
]

log = logging.getLogger(__name__)

#: Preset each section takes when it names none.
DEFAULT_PRESETS = {"camera": "frontal", "lights": "studio", "render": "stimulus"}
_SECTION_KIND = {"camera": "cameras", "lights": "lights", "render": "render"}
#: Subsurface skin needs long random walks: at least this path depth (each scattering event in
#: the medium counts as one bounce).
SUBSURFACE_MIN_DEPTH = 64
#: The first bytes of the environment map files Mitsuba reads as HDR images.
_HDR_MAGIC = {b"\x76\x2f\x31\x01": "OpenEXR", b"#?RADIANCE": "Radiance HDR", b"#?RGBE": "Radiance HDR"}


class StimulusSpec(Model):
    """One stimulus: what a TOML spec file holds (see ``scenes/stimuli/``)."""

    description: str = ""
    face: FaceSpec = Field(default_factory=FaceSpec)
    #: Expression preset names (``scenes/expressions``) or TOML files (relative to the spec's
    #: folder), or tables ``{ preset = NAME, intensity = X }``; their layers combine.
    expressions: tuple[str | dict[str, Any], ...] = ()
    #: Tear preset names (``scenes/tears``), TOML files, or tear tables (``kind`` = drip, shed or
    #: mesh).
    tears: tuple[str | dict[str, Any], ...] = ()
    times: tuple[Annotated[float, Field(strict=True, allow_inf_nan=True)], ...] = (0.0,)
    camera: dict[str, Any] = Field(default_factory=dict)
    lights: dict[str, Any] = Field(default_factory=dict)
    render: dict[str, Any] = Field(default_factory=dict)
    skin_model: Literal["principled", "subsurface"] = "principled"
    #: Optional absorption of the tear water, sigma_a per mm (R, G, B); needs volpath.
    tear_absorption_per_mm: Color | None = None
    #: The sampler seed (replaces the render preset's ``seed``).
    seed: Seed = 0

    @field_validator("times")
    @classmethod
    def _times(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v:
            raise ValueError("give at least one time")
        if any(not math.isfinite(t) for t in v):
            raise ValueError("times must be finite numbers of seconds")
        return v


def slug(text: str, limit: int = 80) -> str:
    """``text`` as a piece of a file name: letters, digits and ``_.+=-`` kept, runs of anything
    else turned into one ``-``, at most ``limit`` characters."""
    out = re.sub(r"[^A-Za-z0-9_.+=-]+", "-", str(text)).strip("-._")
    return (out or "x")[:limit]


def _format_time(t: float) -> str:
    return f"t{float(t):g}s"


@dataclass(frozen=True, eq=False)
class ResolvedStimulus:
    """A validated stimulus with everything it names loaded, as frozen values.

    Attributes
    ----------
    spec : StimulusSpec
        As written (paths as given).
    source : str
        The spec file, or ``"<inline>"``.
    base_dir : Path
        Relative paths in the spec are relative to this folder.
    name : str
        A readable name: the spec file's stem, or a study's factor levels.
    face : FaceSpec
        The face with its file paths made absolute.
    face_fingerprint : dict or None
        Set when the face is given in code (tests, benchmarks) instead of by ``face``.
    expressions : tuple of Expression
    layers : tuple of Layer
        The expressions' pattern layers combined, in order.
    blendshapes : tuple of BlendshapeLayer
        The expressions' blendshape layers combined, in order.
    tears : tuple of DripTear, ShedTear or MeshTear
        Mesh tears with absolute paths.
    camera, lights, settings : CameraPreset, LightRig, RenderSettings
        After overrides; ``settings`` is what renders (the spec's seed, volpath where a medium
        is in the scene); an environment map's path is absolute.
    full : dict
        The full spec as JSON-able data: what :attr:`id` hashes.
    labels : dict
        Readable parts of image names: ``face`` (and, in studies, ``expressions``, ``tears``).
    """

    spec: StimulusSpec
    source: str
    base_dir: Path
    name: str
    face: FaceSpec
    face_fingerprint: dict | None
    expressions: tuple[Expression, ...]
    layers: tuple[Layer, ...]
    tears: tuple
    camera: CameraPreset
    lights: LightRig
    settings: RenderSettings
    full: dict = field(default_factory=dict)
    labels: dict = field(default_factory=dict)
    blendshapes: tuple[BlendshapeLayer, ...] = ()

    @property
    def id(self) -> str:
        """Stable id: the first 16 hex digits of the SHA-256 of the canonical full spec."""
        return stable_hash(self.full)

    @property
    def times(self) -> tuple[float, ...]:
        return tuple(float(t) for t in self.spec.times)

    # -- images ---------------------------------------------------------------------------------

    def _active_expressions(self, time: float) -> list[dict]:
        """Per expression with a layer that moves the face at ``time``: its name and those
        layers with their envelope and paper ``t`` (a layer whose envelope is 0 moves nothing)."""
        out = []
        for expr in self.expressions:
            states = []
            for layer in expr.layers:
                w = layer.schedule.envelope(time)
                if w > 0.0:
                    states.append({"layer": layer.model_dump(mode="json"), "envelope": w,
                                   "paper_t": layer.schedule.paper_t(time)})
            for shape in expr.blendshapes:
                if shape.active(time):
                    state = {"blendshape": shape.model_dump(mode="json"),
                             "envelope": shape.schedule.envelope(time)}
                    if shape.track is not None:
                        state["time"] = float(time)
                    states.append(state)
            if states:
                out.append({"name": expr.label, "layers": states})
        return out

    def image_key(self, time: float, with_tear: bool) -> dict:
        """Everything that reaches the renderer for one image, as JSON-able data.

        The with-tear image depends on all of the stimulus at ``time``. The without-tear image
        does not depend on the tears (only on whether the skin has the wet-skin look, with zero
        wetness), nor on the time beyond the state of the expression layers that move the face
        then, so stimuli that differ only there share it.
        """
        key = {
            "face": self.full["face"],
            "camera": self.full["camera"],
            "lights": self.full["lights"],
            "render": self.full["render"],
            "skin_model": self.spec.skin_model,
        }
        if with_tear:
            key.update(expressions=self.full["expressions"], time=float(time),
                       tears=self.full["tears"], tear_model_version=TEAR_MODEL_VERSION,
                       tear_absorption_per_mm=self.spec.tear_absorption_per_mm)
        else:
            key.update(expressions=self._active_expressions(time), wet_skin=bool(self.tears))
        return key

    def image_id(self, time: float, with_tear: bool) -> str:
        """The id of one image: a hash of :meth:`image_key`."""
        return stable_hash(self.image_key(time, with_tear))

    def image_levels(self, time: float, with_tear: bool) -> dict:
        """The factor levels that reach one image: the expressions (for a without-tear image,
        only those moving the face then, or ``neutral``) and the tears (none without)."""
        factors = dict(self.labels.get("factors", {}))  # a study's [[vary]] factors
        if with_tear:
            return {"expressions": self.labels.get("expressions", "+".join(
                e.label for e in self.expressions) or "neutral"),
                "tears": self.labels.get("tears", "+".join(t.label for t in self.tears)),
                **factors, **self.labels.get("tear_factors", {})}
        moving = [e["name"] for e in self._active_expressions(time)]
        return {"expressions": "+".join(moving) or "neutral", "tears": "", **factors}

    def image_label(self, time: float, with_tear: bool) -> str:
        """A readable file-name stem for one image (without its id): the stimulus's name (in a
        study: its factor levels that reach the image), the time where it matters, ``with``
        or ``without``."""
        levels = self.image_levels(time, with_tear)
        if "face" in self.labels:  # a study: name the image by what reaches it
            parts = [self.labels["face"], levels["expressions"]]
            if with_tear:
                parts.append(levels["tears"])
            parts += [f"{k}-{v}" for k, v in levels.items() if k not in ("expressions", "tears")]
        else:
            parts = [self.name]
        if with_tear or levels["expressions"] != "neutral":
            parts.append(_format_time(time))
        parts.append("with" if with_tear else "without")
        return "_".join(slug(p, 60) for p in parts)

    def pair_id(self, time: float) -> str:
        """The id of the pair at ``time``: a hash of its two images' ids."""
        return stable_hash({"with": self.image_id(time, True), "without": self.image_id(time, False)})


# -- resolving --------------------------------------------------------------------------------


def _resolve_section(section: str, data: dict, where: str):
    kind = _SECTION_KIND[section]
    data = dict(data)
    name = data.pop("preset", DEFAULT_PRESETS[section])
    if not isinstance(name, str):
        raise InputError(f"{where}: key '{section}.preset': expected a preset name, got {name!r}")
    try:
        base = load_preset(kind, name)
    except InputError as err:
        raise InputError(f"{where}: key '{section}.preset': {err}") from None
    return name, validate(type(base), merge(base.model_dump(), data), where, section)


def _preset_or_file(entry: str, base_dir: Path):
    """A preset name as it is; a file (``.toml`` or a path) relative to the spec's folder."""
    if entry.endswith(".toml") or "/" in entry:
        path = Path(entry)
        return path if path.is_absolute() else Path(base_dir) / path
    return entry


def _tear(entry, i: int, where: str, base_dir: Path):
    """A typed tear from a preset name or a table, and its record for the full spec."""
    key = f"tears[{i}]"
    if isinstance(entry, str):
        try:
            tear = load_tear(_preset_or_file(entry, base_dir))
        except InputError as err:
            raise InputError(f"{where}: key {key!r}: {err}") from None
        return tear, tear.model_dump(mode="json")
    tear = tear_from_dict(dict(entry), where=where, prefix=key)
    if isinstance(tear, MeshTear):
        path = existing_file(base_dir, tear.path, f"{key}.path", where, "tear mesh")
        record = {**tear.model_dump(mode="json"), "sha256": file_sha256(path)}
        return tear.model_copy(update={"path": str(path)}), record
    return tear, tear.model_dump(mode="json")


def _envmap_dir(lights: dict, preset: str, base_dir: Path) -> Path:
    """The folder a relative environment-map filename is read from: the spec's own folder when
    the spec's ``[lights]`` table gives the filename, else the light preset's folder (a preset
    such as ``scenes/lights/softbox_env.toml`` names its map next to itself)."""
    env = dict(lights or {}).get("environment")
    if isinstance(env, dict) and "filename" in env:
        return base_dir
    from fxgen.spec._base import preset_path

    try:
        return preset_path("lights", preset).parent
    except InputError:
        return base_dir


def _environment(rig: LightRig, base_dir: Path, where: str) -> tuple[LightRig, dict]:
    env = rig.environment
    record = rig.model_dump(mode="json")
    if env is None or env.kind != "envmap":
        return rig, record
    key = "lights.environment.filename"
    path = existing_file(base_dir, env.filename, key, where, "environment map")
    with open(path, "rb") as fh:
        head = fh.read(16)
    kind = next((k for magic, k in _HDR_MAGIC.items() if head.startswith(magic)), None)
    if kind is None:
        raise InputError(f"{where}: key {key!r}: {path} is not an OpenEXR or Radiance HDR image "
                         f"(its first bytes are {head[:8]!r}); an environment map must hold "
                         "linear HDR radiance")
    record["environment"]["sha256"] = file_sha256(path)
    return rig.model_copy(update={"environment": env.model_copy(update={"filename": str(path)})}), record


def effective_settings(spec: StimulusSpec, settings: RenderSettings) -> RenderSettings:
    """The settings that render: the spec's seed; volpath (and a long enough path) where a
    medium is in the scene (subsurface skin, absorbing tears)."""
    changes: dict[str, Any] = {"seed": spec.seed}
    if spec.skin_model == "subsurface" or spec.tear_absorption_per_mm is not None:
        changes["integrator"] = "volpath"
    if spec.skin_model == "subsurface" and settings.max_depth < SUBSURFACE_MIN_DEPTH:
        log.info("subsurface skin: max_depth %d -> %d", settings.max_depth, SUBSURFACE_MIN_DEPTH)
        changes["max_depth"] = SUBSURFACE_MIN_DEPTH
    return settings.model_copy(update=changes)


def resolve(spec: StimulusSpec, *, base_dir=None, source: str = "<inline>", name: str | None = None,
            face_fingerprint: dict | None = None, labels: dict | None = None) -> ResolvedStimulus:
    """Resolve a validated spec's presets, expressions, tears and files (see
    :class:`ResolvedStimulus`); :class:`InputError` names ``source`` and the key.

    ``face_fingerprint`` (from :func:`fxgen.face.fingerprint`) stands for a face given in code
    instead of the spec's ``face``; ``labels`` are a study's readable factor levels.
    """
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    cam_name, camera = _resolve_section("camera", spec.camera, source)
    rig_name, rig = _resolve_section("lights", spec.lights, source)
    set_name, settings = _resolve_section("render", spec.render, source)
    settings = effective_settings(spec, settings)
    check_film_memory(settings, source)
    rig, rig_record = _environment(rig, _envmap_dir(spec.lights, rig_name, base_dir), source)
    if face_fingerprint is not None:
        face, face_record = spec.face, {"kind": "given", **face_fingerprint}
    else:
        face, face_record = resolve_face(spec.face, base_dir, source)
    tears, tear_records = [], []
    for i, entry in enumerate(spec.tears):
        tear, record = _tear(entry, i, source, base_dir)
        tears.append(tear)
        tear_records.append(record)
    expressions = []
    for i, entry in enumerate(spec.expressions):
        key = f"expressions[{i}]"
        ref = (ExpressionRef(preset=entry) if isinstance(entry, str)
               else validate(ExpressionRef, dict(entry), source, key))
        try:
            expressions.append(load_expression(_preset_or_file(ref.preset, base_dir),
                                               ref.intensity))
        except InputError as err:
            raise InputError(f"{source}: key {key!r}: {err}") from None
    try:
        layers = combine_layers(expressions)
        blendshapes = combine_layers(expressions, "blendshapes")
        combine_layers([e.model_copy(update={"layers": e.layers + e.blendshapes})
                        for e in expressions])
    except InputError as err:
        raise InputError(f"{source}: key 'expressions': {err}") from None
    full = {
        "spec": spec.model_dump(mode="json"),
        "face": face_record,
        "camera": {"preset": cam_name, **camera.model_dump(mode="json")},
        "lights": {"preset": rig_name, **rig_record},
        "render": {"preset": set_name, **settings.model_dump(mode="json")},
        "expressions": [{"name": e.name, "intensity": e.intensity,
                         "layers": [la.model_dump(mode="json") for la in e.layers],
                         "blendshapes": [b.model_dump(mode="json") for b in e.blendshapes]}
                        for e in expressions],
        "tears": tear_records,
    }
    if tears:
        full["tear_model_version"] = TEAR_MODEL_VERSION
    if name is None:
        name = Path(source).stem if source != "<inline>" else "stimulus"
    return ResolvedStimulus(
        spec=spec, source=source, base_dir=base_dir, name=name, face=face,
        face_fingerprint=face_fingerprint, expressions=tuple(expressions), layers=layers,
        tears=tuple(tears), camera=camera, lights=rig, settings=settings, full=full,
        labels=dict(labels or {}), blendshapes=blendshapes)


def parse_spec(data: dict, where: str, overrides: dict | None = None) -> StimulusSpec:
    """A stimulus spec from a table (with ``overrides`` merged into it, one level deep)."""
    return validate(StimulusSpec, merge(data, overrides), where)


def load_stimulus(path, *, overrides: dict | None = None,
                  face_fingerprint: dict | None = None) -> ResolvedStimulus:
    """Read, validate and resolve a stimulus spec TOML file; errors name the file and key.

    ``overrides`` are merged into the top level (and key by key into ``render`` for a
    ``render`` table) before validation: the command line's ``--spp`` and friends.
    """
    path = Path(path)
    spec = parse_spec(read_toml(path), str(path), overrides)
    return resolve(spec, base_dir=path.parent, source=str(path), name=path.stem,
                   face_fingerprint=face_fingerprint)

