"""The spec layer: what a stimulus, a study or a preset says, as frozen, validated models.

TOML files in ``scenes/`` (and the tables a spec writes inline) are read into pydantic models;
:func:`resolve` turns a stimulus spec into a :class:`ResolvedStimulus` with every preset,
expression, tear and file loaded and its id computed. This package imports only pydantic and
the standard library: no geometry, no renderer.

Modules: :mod:`~fxgen.spec.scene` (cameras, light rigs, render settings and their limits),
:mod:`~fxgen.spec.face`, :mod:`~fxgen.spec.expression` (pattern layers and schedules),
:mod:`~fxgen.spec.tear` (drip, shed and mesh tears), :mod:`~fxgen.spec.stimulus`,
:mod:`~fxgen.spec.study`, :mod:`~fxgen.spec.times`.
"""

from fxgen.spec._base import scenes_dir, stable_hash
from fxgen.spec.expression import Expression, Layer, RegionSpec, Schedule, Term, load_expression
from fxgen.spec.face import SHAPE_PARAMETERS, FaceSpec
from fxgen.spec.scene import CameraPreset, LightRig, RenderSettings, load_preset
from fxgen.spec.stimulus import ResolvedStimulus, StimulusSpec, load_stimulus, resolve
from fxgen.spec.study import StudySpec, load_study, resolve_study
from fxgen.spec.tear import DripTear, MeshTear, PoolTear, ShedTear, Tear, default_tear, load_tear
from fxgen.spec.times import parse_times

__all__ = [
    "CameraPreset", "DripTear", "Expression", "FaceSpec", "Layer", "LightRig", "MeshTear", "PoolTear",
    "RegionSpec", "RenderSettings", "ResolvedStimulus", "SHAPE_PARAMETERS", "Schedule",
    "ShedTear", "StimulusSpec", "StudySpec", "Tear", "Term", "default_tear", "load_expression",
    "load_preset", "load_stimulus", "load_study", "load_tear", "parse_times", "resolve",
    "resolve_study", "scenes_dir", "stable_hash",
]
