"""Stimulus specs (TOML) and rendering matched with/without-tear pairs.

A stimulus spec names a face, expressions, tears, times, presets (with overrides), the skin
model and a seed. :func:`load_stimulus` validates it and resolves every preset into values, so
that :attr:`Stimulus.full` -- the *full* spec, presets expanded, the face's mesh fingerprinted --
is what the stimulus id hashes and what each EXR header carries.

Pairs. Both images of a pair are rendered from scenes that differ only by the tear: the same
camera, lights, sampler, seed, spp and box filter, and the same skin BSDF (the wet-skin blend,
with the tear's wetness in one image and zero wetness in the other), loaded with
``optimize=False``. Mitsuba's samplers draw a pixel's random numbers from (seed, pixel, sample
index) alone, so a path that never meets the tear (nor its wetness) computes the same numbers
in both images, bit for bit. The difference mask says where that does not hold.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from fxgen import __version__
from fxgen.config import describe_validation_error, read_toml
from fxgen.errors import InputError
from render import presets

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
#: Preset each section takes when it names none.
DEFAULT_PRESETS = {"camera": "frontal", "lights": "studio", "render": "stimulus"}
_SECTION_KIND = {"camera": "cameras", "lights": "lights", "render": "render"}
#: How deep (mm) a tear's vertices may lie inside the skin. A shedding tear's base is sunk a
#: little (about 0.05 mm) below the skin on purpose; anything deeper is an intersection.
MAX_TEAR_EMBED_MM = 0.1
#: Subsurface skin needs long random walks: at least this path depth (each scattering event
#: in the medium counts as one bounce).
SUBSURFACE_MIN_DEPTH = 64
#: Stratified sub-pixel positions per pixel side for the tear mask.
MASK_SUBPIXELS = 4


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FaceSpec(_Model):
    """The face: the procedural head (``seed`` + ``params``) or a user mesh with landmarks."""

    seed: int | None = None
    params: dict[str, float] = Field(default_factory=dict)
    skin_tone: float | None = Field(default=None, ge=0.0, le=1.0)
    mesh: str | None = None
    landmarks: str | None = None

    @model_validator(mode="after")
    def _one_source(self) -> "FaceSpec":
        if self.mesh is not None and (self.seed is not None or self.params):
            raise ValueError("give either mesh (+ landmarks) or seed/params, not both")
        if self.landmarks is not None and self.mesh is None:
            raise ValueError("landmarks needs mesh")
        return self


class MeshTear(_Model):
    """A tear brought as a closed mesh file (static: the same at every time)."""

    kind: Literal["mesh"]
    name: str
    path: str
    embed_depth_mm: float = Field(default=0.0, ge=0.0)


class StimulusSpec(_Model):
    """One stimulus: what a TOML spec file holds (see ``scenes/stimuli/``)."""

    description: str = ""
    face: FaceSpec = Field(default_factory=FaceSpec)
    expressions: tuple[str, ...] = ()
    #: Tear preset names (``scenes/tears``), inline tear tables, or ``kind = "mesh"`` tables.
    tears: tuple[str | dict[str, Any], ...] = ()
    times: tuple[float, ...] = (0.0,)
    camera: dict[str, Any] = Field(default_factory=dict)
    lights: dict[str, Any] = Field(default_factory=dict)
    render: dict[str, Any] = Field(default_factory=dict)
    skin_model: Literal["principled", "subsurface"] = "principled"
    #: Optional absorption of the tear water, sigma_a per mm (R, G, B); needs volpath.
    tear_absorption_per_mm: Vec3 | None = None
    #: The sampler seed (replaces the render preset's ``seed``).
    seed: int = Field(default=0, ge=0)

    @field_validator("times")
    @classmethod
    def _times(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v:
            raise ValueError("give at least one time")
        if any(not np.isfinite(t) for t in v):
            raise ValueError("times must be finite numbers of seconds")
        return v


@dataclass(frozen=True, eq=False)
class Stimulus:
    """A validated spec with every preset resolved.

    Attributes
    ----------
    spec : StimulusSpec
    camera, lights, settings : preset models after overrides (``settings`` is what renders)
    tears : tuple
        :class:`fxgen.tears.TearSpec` or :class:`MeshTear` values.
    base_dir : Path
        Relative paths in the spec are relative to this folder (the spec file's).
    source : str
        The spec file, or ``"<inline>"``.
    full : dict
        The full spec as JSON-able data: what :attr:`id` hashes.
    face : Face or None
        A face given in code (tests, the benchmark) instead of the spec's ``face``.
    """

    spec: StimulusSpec
    camera: presets.CameraPreset
    lights: presets.LightRig
    settings: presets.RenderSettings
    tears: tuple
    base_dir: Path
    source: str
    full: dict = field(default_factory=dict)
    face: Any = None

    @property
    def id(self) -> str:
        """Stable id: the first 16 hex digits of the SHA-256 of the canonical full spec."""
        return stable_hash(self.full)


def stable_hash(data) -> str:
    """First 16 hex digits of SHA-256 of ``data`` as canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _resolve_section(section: str, data: dict, where: str):
    kind = _SECTION_KIND[section]
    data = dict(data)
    name = data.pop("preset", DEFAULT_PRESETS[section])
    if not isinstance(name, str):
        raise InputError(f"{where}: key '{section}.preset': expected a preset name, got {name!r}")
    try:
        base = presets.load_preset(kind, name)
    except InputError as err:
        raise InputError(f"{where}: key '{section}.preset': {err}") from None
    model = type(base)
    try:
        return name, model.model_validate({**base.model_dump(), **data})
    except ValidationError as err:
        raise InputError(f"{where}: {describe_validation_error(err, section)}") from None


def _resolve_tear(entry, i: int, where: str, base_dir: Path):
    key = f"tears[{i}]"
    if isinstance(entry, dict) and entry.get("kind") == "mesh":
        try:
            tear = MeshTear.model_validate(entry)
        except ValidationError as err:
            raise InputError(f"{where}: {describe_validation_error(err, key)}") from None
        path = Path(tear.path)
        if not path.is_absolute():
            path = base_dir / path
        if not path.is_file():
            raise InputError(f"{where}: key '{key}.path': tear mesh {path} does not exist")
        return tear.model_copy(update={"path": str(path)})
    try:
        from fxgen import tears as fxtears
    except ImportError as err:  # the tears module is another engineer's, maybe not there yet
        raise InputError(f"{where}: key {key!r}: fxgen.tears is not available ({err})") from None
    if isinstance(entry, str):
        try:
            return fxtears.load_tear(entry)
        except InputError as err:
            raise InputError(f"{where}: key {key!r}: {err}") from None
    try:
        from fxgen.tears.spec import tear_from_dict

        return tear_from_dict(dict(entry), where=f"{where}: key {key!r}")
    except ImportError:
        try:
            return fxtears.TearSpec.model_validate(entry)
        except ValidationError as err:
            raise InputError(f"{where}: {describe_validation_error(err, key)}") from None


def _tear_record(tear) -> dict:
    if isinstance(tear, MeshTear):
        digest = hashlib.sha256(Path(tear.path).read_bytes()).hexdigest()
        return {**tear.model_dump(mode="json"), "sha256": digest}
    return tear.model_dump(mode="json")


def effective_settings(spec: StimulusSpec, settings: presets.RenderSettings) -> presets.RenderSettings:
    """The settings that render: the spec's seed; volpath (and a long enough path) where a
    medium is in the scene (subsurface skin, absorbing tears)."""
    if settings.sampler in ("stratified", "multijitter") and round(settings.spp**0.5) ** 2 != settings.spp:
        raise InputError(
            f"key 'render.spp': the {settings.sampler} sampler needs a square sample count "
            f"(4, 9, 16, 64, ...); Mitsuba would silently round {settings.spp}"
        )
    changes: dict[str, Any] = {"seed": spec.seed}
    if spec.skin_model == "subsurface" or spec.tear_absorption_per_mm is not None:
        changes["integrator"] = "volpath"
    if spec.skin_model == "subsurface" and settings.max_depth < SUBSURFACE_MIN_DEPTH:
        log.info("subsurface skin: max_depth %d -> %d", settings.max_depth, SUBSURFACE_MIN_DEPTH)
        changes["max_depth"] = SUBSURFACE_MIN_DEPTH
    return settings.model_copy(update=changes)


def resolve(spec: StimulusSpec, *, base_dir: Path | None = None, source: str = "<inline>",
            face=None) -> Stimulus:
    """Resolve presets and tears of a validated spec (see :class:`Stimulus`)."""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    cam_name, camera = _resolve_section("camera", spec.camera, source)
    rig_name, rig = _resolve_section("lights", spec.lights, source)
    set_name, settings = _resolve_section("render", spec.render, source)
    try:
        settings = effective_settings(spec, settings)
    except InputError as err:
        raise InputError(f"{source}: {err}") from None
    if rig.environment is not None and rig.environment.kind == "envmap":
        env_path = Path(rig.environment.filename or "")
        if not env_path.is_absolute():
            env_path = base_dir / env_path
        if not env_path.is_file():
            raise InputError(f"{source}: key 'lights.environment.filename': environment map "
                             f"file {env_path} does not exist")
    tears = tuple(_resolve_tear(t, i, source, base_dir) for i, t in enumerate(spec.tears))
    from fxgen.expressions import load_expression

    expression_records = []
    for i, name in enumerate(spec.expressions):
        try:
            expr = load_expression(name)
        except InputError as err:
            raise InputError(f"{source}: key 'expressions[{i}]': {err}") from None
        # The id follows the preset's content (and the files it includes), not just its name.
        expression_records.append({"name": expr.name, "layers": repr(expr.layers)})
    full = {
        "spec": spec.model_dump(mode="json"),
        "camera": {"preset": cam_name, **camera.model_dump(mode="json")},
        "lights": {"preset": rig_name, **rig.model_dump(mode="json")},
        "render": {"preset": set_name, **settings.model_dump(mode="json")},
        "tears": [_tear_record(t) for t in tears],
        "expressions": expression_records,
    }
    if spec.tears:
        from fxgen.tears import TEAR_MODEL_VERSION

        full["tear_model_version"] = TEAR_MODEL_VERSION
    if spec.face.mesh is None:  # the procedural head: its construction is part of the spec
        from fxgen.face.procedural import GEOMETRY_VERSION

        full["procedural_geometry_version"] = GEOMETRY_VERSION
    stim = Stimulus(spec, camera, rig, settings, tears, base_dir, source, full, face)
    if face is not None:
        full["face"] = face_fingerprint(face)
    return stim


def load_stimulus(path, *, face=None, overrides: dict | None = None) -> Stimulus:
    """Read, validate and resolve a stimulus spec TOML file; errors name the file and key.

    ``overrides`` are merged into the top level (and into ``render`` for a ``render`` dict)
    before validation: the command line's ``--spp`` and friends.
    """
    path = Path(path)
    data = read_toml(path)
    for key, value in (overrides or {}).items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    try:
        spec = StimulusSpec.model_validate(data)
    except ValidationError as err:
        raise InputError(f"{path}: {describe_validation_error(err)}") from None
    return resolve(spec, base_dir=path.parent, source=str(path), face=face)


# --- geometry at a time -----------------------------------------------------------------------


def face_fingerprint(face) -> dict:
    """What identifies a face's geometry and look: a hash of its mesh, tone, source, params."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(face.skin.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(face.skin.faces, np.int64).tobytes())
    for name in sorted(face.parts):
        h.update(name.encode())
        h.update(np.ascontiguousarray(face.parts[name].mesh.vertices, np.float64).tobytes())
    return {"skin_sha256": h.hexdigest(), "skin_tone": float(face.skin_tone),
            "source": str(face.source), "params": {k: float(v) for k, v in face.params.items()}}


def build_face(stim: Stimulus):
    """The stimulus's face: the one given in code, a user mesh, or the procedural head."""
    if stim.face is not None:
        return stim.face
    fs = stim.spec.face
    if fs.mesh is not None:
        from fxgen.face.loading import load_face

        mesh = Path(fs.mesh) if Path(fs.mesh).is_absolute() else stim.base_dir / fs.mesh
        lms = None
        if fs.landmarks is not None:
            lms = Path(fs.landmarks) if Path(fs.landmarks).is_absolute() else stim.base_dir / fs.landmarks
        return load_face(mesh, lms, skin_tone=0.3 if fs.skin_tone is None else fs.skin_tone)
    from fxgen.face.procedural import procedural_head

    return procedural_head(fs.seed, skin_tone=fs.skin_tone, **fs.params)


@dataclass(frozen=True, eq=False)
class FrameGeometry:
    """Everything geometric at one time: the deformed face, its tears and the skin's wetness."""

    time: float
    face: Any
    tears: list
    wetness: np.ndarray
    #: Names of the tears fxgen's own models built on this frame's face (drip, shed): outside
    #: the skin by construction; a user's tear meshes are not among them.
    generated: tuple = ()


class GeometrySource:
    """The face, expressions and tears of a stimulus, evaluated at any time."""

    def __init__(self, stim: Stimulus, face=None):
        self.stim = stim
        self.face = face if face is not None else build_face(stim)
        self.deformer = None
        if stim.spec.expressions:
            from fxgen.expressions import combine_layers, load_expression
            from fxgen.layers import prepare

            layers = combine_layers([load_expression(n) for n in stim.spec.expressions])
            self.deformer = prepare(self.face, layers)
        self.tear_specs = [t for t in stim.tears if not isinstance(t, MeshTear)]
        self.mesh_tears = []
        for t in stim.tears:
            if isinstance(t, MeshTear):
                import trimesh

                mesh = trimesh.load(t.path, process=False, force="mesh")
                self.mesh_tears.append((t.name, mesh, t.embed_depth_mm))

    def at(self, time: float) -> FrameGeometry:
        face = self.face if self.deformer is None else self.deformer.face_at(time)
        tears = []
        wet = np.zeros(len(face.skin.vertices), np.float32)
        if self.tear_specs:
            from fxgen import tears as fxtears

            tears = list(fxtears.tear_meshes(face, self.tear_specs, time))
            wet = np.asarray(fxtears.skin_wetness(face, self.tear_specs, time), np.float32)
        generated = tuple(name for name, _ in tears)
        tears += [(name, mesh) for name, mesh, _ in self.mesh_tears]
        return FrameGeometry(float(time), face, tears, wet, generated)


from fxgen.proximity import check_tears_outside_skin, penetration_depth as skin_penetration  # noqa: E402,F401


def frame_shape_specs(stim: Stimulus, geo: FrameGeometry, *, with_tear: bool):
    """The shape specs of one image: the tear and its wetness only ``with_tear``.

    The wet-skin BSDF is used in both images of a stimulus that has tears (zero wetness in the
    without-tear one), so the skin's code path and random-number use are the same in both.
    """
    from render.scene import shape_specs

    has_tears = bool(stim.tears)
    return shape_specs(
        geo.face,
        tears=geo.tears if with_tear else (),
        wetness=geo.wetness if (with_tear and has_tears) else None,
        wet=has_tears,
        skin_model=stim.spec.skin_model,
        tear_absorption=stim.spec.tear_absorption_per_mm,
    )


def stimulus_scene_dict(stim: Stimulus, geo: FrameGeometry, *, with_tear: bool = True) -> dict:
    """The Mitsuba scene dict of one image (meshes built through the mesh adapter)."""
    from render.scene import build_shapes, scene_dict

    shapes = build_shapes(frame_shape_specs(stim, geo, with_tear=with_tear))
    return scene_dict(stim.camera, stim.lights, stim.settings, shapes, base_dir=stim.base_dir)


def render_image(scene, settings: presets.RenderSettings) -> tuple[np.ndarray, float]:
    """``mi.render`` with the settings' spp and seed (always explicit: spp sticks otherwise);
    the raw (h, w, 4) float32 image and the seconds it took."""
    import mitsuba as mi

    start = _time.perf_counter()
    img = mi.render(scene, spp=settings.spp, seed=settings.seed)
    arr = np.array(img, dtype=np.float32)
    return arr, _time.perf_counter() - start


@dataclass(frozen=True)
class RenderedImage:
    """One written image."""

    image_id: str
    time: float
    with_tear: bool
    exr: Path
    png: Path
    render_seconds: float
    nonfinite_pixels: int


@dataclass(frozen=True)
class RenderedPair:
    """A pair (or a single with-tear image) at one time, with its mask statistics."""

    pair_id: str
    time: float
    with_tear: RenderedImage
    without_tear: RenderedImage | None
    tear_pixels: float
    differing_pixels: int


@dataclass(frozen=True)
class StimulusResult:
    stimulus_id: str
    variant: str
    manifest: Path
    pairs: list


def _versions() -> dict:
    import drjit as dr
    import mitsuba as mi

    return {"fxgen_version": __version__, "mitsuba_version": mi.__version__,
            "drjit_version": dr.__version__}


def _write_image(path_stem: Path, img: np.ndarray, aovs, tear_mask, diff, header: dict,
                 settings: presets.RenderSettings) -> tuple[Path, Path, int]:
    from render import imageio

    bad = int(np.count_nonzero(~np.all(np.isfinite(img), axis=-1)))
    img = np.nan_to_num(img, nan=0.0, posinf=0.0, neginf=0.0)
    chans = {"R": img[..., 0], "G": img[..., 1], "B": img[..., 2], "A": img[..., 3],
             "tear_mask": tear_mask, "depth.Z": aovs.depth,
             "normal.X": aovs.normal[..., 0], "normal.Y": aovs.normal[..., 1],
             "normal.Z": aovs.normal[..., 2]}
    if diff is not None:
        chans["diff_mask"] = diff.astype(np.float32)
    header = {**header, "nonfinite_pixels": str(bad)}
    exr = imageio.write_exr(path_stem.with_suffix(".exr"), chans, header)
    png = imageio.write_png(path_stem.with_suffix(".png"), imageio.composite(img, settings.background),
                            exposure_ev=settings.exposure_ev, bits=settings.png_bits)
    return exr, png, bad


def render_stimulus(stim: Stimulus, out_dir, *, pair: bool = True, times=None,
                    variant: str | None = None) -> StimulusResult:
    """Render ``stim`` at each of its times (or ``times``) to ``out_dir``.

    Writes ``<image_id>.exr`` / ``.png`` per image (with-tear, and without-tear if ``pair``),
    and ``<stimulus_id>.json``: the full spec, versions, and per time the pair's files, tear
    pixels (summed fractional coverage) and differing pixels.
    """
    from render.masks import difference_mask, primary_aovs, tear_shapes_of
    from render.scene import load_scene
    from render.variants import use_variant

    settings = stim.settings
    if pair and settings.rfilter != "box":
        raise InputError(
            f"{stim.source}: key 'render.rfilter': pairs need 'box' (got {settings.rfilter!r}): "
            "other filters splat across pixels in an order that varies with threads"
        )
    choice = use_variant(variant or settings.variant)
    source = GeometrySource(stim)
    out_dir = Path(out_dir)
    sid = stim.id
    versions = _versions()
    results = []
    for t in (stim.spec.times if times is None else times):
        geo = source.at(t)
        check_tears_outside_skin(geo.face, geo.tears)
        pair_id = stable_hash({"stimulus": sid, "time": float(t)})
        sc_w = load_scene(stimulus_scene_dict(stim, geo, with_tear=True))
        img_w, sec_w = render_image(sc_w, settings)
        aov_w = primary_aovs(sc_w, tear_shapes_of(sc_w), subpixels=MASK_SUBPIXELS)
        del sc_w
        imgs = {True: (img_w, sec_w, aov_w)}
        diff = None
        if pair:
            sc_o = load_scene(stimulus_scene_dict(stim, geo, with_tear=False))
            img_o, sec_o = render_image(sc_o, settings)
            aov_o = primary_aovs(sc_o, [], subpixels=1)
            del sc_o
            imgs[False] = (img_o, sec_o, aov_o)
            diff = difference_mask(img_w, img_o)
        written = {}
        for with_tear, (img, sec, aov) in imgs.items():
            tag = "with" if with_tear else "without"
            image_id = stable_hash({"stimulus": sid, "time": float(t), "tear": tag})
            header = {
                "fxgen_spec": json.dumps({**stim.full, "time": float(t), "tear": tag}, sort_keys=True),
                **versions,
                "variant": choice.variant,
                "seed": str(settings.seed),
                "spp": str(settings.spp),
                "stimulus_id": sid,
                "pair_id": pair_id,
                "image_id": image_id,
                "time": repr(float(t)),
                "tear": tag,
                "tone_mapping": f"linear x 2^{settings.exposure_ev!r}, clip [0,1], sRGB (IEC 61966-2-1)",
            }
            exr, png, bad = _write_image(out_dir / image_id, img, aov, aov_w.tear_mask, diff, header, settings)
            if bad:
                log.warning("%s: %d pixels were NaN/inf (written as 0)", image_id, bad)
            written[with_tear] = RenderedImage(image_id, float(t), with_tear, exr, png, sec, bad)
        results.append(RenderedPair(pair_id, float(t), written[True], written.get(False),
                                    float(aov_w.tear_mask.sum()),
                                    int(diff.sum()) if diff is not None else -1))
        log.info("t=%g: rendered %s in %.2f s", t, pair_id, sum(r[1] for r in imgs.values()))
    manifest = {
        "stimulus_id": sid,
        "source": stim.source,
        "variant": choice.variant,
        "variant_reason": choice.reason,
        **versions,
        "spec": stim.full,
        "pairs": [
            {"pair_id": p.pair_id, "time": p.time, "tear_pixels": p.tear_pixels,
             "differing_pixels": p.differing_pixels,
             "with_tear": {"image_id": p.with_tear.image_id, "exr": p.with_tear.exr.name,
                           "png": p.with_tear.png.name, "render_seconds": p.with_tear.render_seconds},
             "without_tear": None if p.without_tear is None else {
                 "image_id": p.without_tear.image_id, "exr": p.without_tear.exr.name,
                 "png": p.without_tear.png.name, "render_seconds": p.without_tear.render_seconds}}
            for p in results
        ],
    }
    from fxgen.fileio import atomic_path

    mpath = out_dir / f"{sid}.json"
    with atomic_path(mpath) as tmp:
        tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return StimulusResult(sid, choice.variant, mpath, results)
