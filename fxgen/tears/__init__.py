"""Tears (Lin & Cheng §4): dripping teardrops and shedding tears, as closed water meshes.

Entry points for the renderer and the ``fxgen mesh --tear`` command:

* :func:`tear_meshes` -- every tear that exists at an animation time, as ``(name, mesh)``;
* :func:`skin_wetness` -- per skin vertex wetness in [0, 1] for the wet-skin look;
* :func:`load_tear` / :func:`default_tear` -- tear specs from ``scenes/tears/*.toml``.
"""

from __future__ import annotations

import numpy as np
import trimesh

from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.tears.shedding import ShedResult, TearPath, shed_wetness, shedding_tear, tear_path
from fxgen.tears.spec import DropParams, TearSpec, Timing, default_tear, load_tear, tear_names
from fxgen.tears.teardrop import drip_state, place_teardrop, teardrop

#: Bumped whenever the tear models make different meshes from the same spec (stimulus ids
#: include it): 2 = a shed tear's path is found on the rest face and carried with the skin.
TEAR_MODEL_VERSION = 2

__all__ = [
    "TEAR_MODEL_VERSION",
    "DropParams",
    "ShedResult",
    "TearPath",
    "TearSpec",
    "Timing",
    "default_tear",
    "drip_state",
    "load_tear",
    "place_teardrop",
    "shedding_tear",
    "skin_wetness",
    "tear_meshes",
    "tear_names",
    "tear_path",
    "teardrop",
]


def _specs(specs) -> list[TearSpec]:
    if isinstance(specs, TearSpec):
        specs = [specs]
    out = list(specs)
    for i, s in enumerate(out):
        if not isinstance(s, TearSpec):
            raise InputError(f"specs[{i}]: expected a TearSpec, got {type(s).__name__}")
    return out


def _names(specs: list[TearSpec]) -> list[str]:
    seen: dict[str, int] = {}
    names = []
    for s in specs:
        base = s.label
        k = seen.get(base, 0)
        seen[base] = k + 1
        names.append(base if k == 0 else f"{base}_{k}")
    return names


def tear_meshes(face: Face, specs, time: float) -> list[tuple[str, trimesh.Trimesh]]:
    """The tears on ``face`` at animation ``time`` (seconds), as named closed meshes.

    Parameters
    ----------
    face : Face
        The face at this frame (its current skin vertex positions carry shedding tears).
    specs : TearSpec or sequence of TearSpec
    time : float

    Returns
    -------
    list of (str, trimesh.Trimesh)
        One entry per tear that exists now (a tear before its onset, or a drop that has fallen
        away, is left out), named by the spec's ``label`` (``"{kind}_{side}"`` unless it has a
        ``name``; repeats get ``_1``, ``_2``...). Meshes are in world millimetres,
        ``process=False``, watertight and outward-facing.
    """
    specs = _specs(specs)
    out = []
    for name, spec in zip(_names(specs), specs):
        if spec.kind == "drip":
            mesh = place_teardrop(face, spec, time)
        else:
            mesh = shedding_tear(face, spec, time).mesh
        if mesh is not None and len(mesh.faces):
            out.append((name, mesh))
    return out


def skin_wetness(face: Face, specs, time: float) -> np.ndarray:
    """How wet each skin vertex is at ``time``: (n_skin,) float32 in [0, 1], the max over tears.

    A shedding tear wets its covered outline (1) and a ``wet_fade_mm`` margin around it; a drip
    wets the skin within its widest radius of where it hangs, from its onset on.
    """
    specs = _specs(specs)
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    wet = np.zeros(len(verts), dtype=np.float32)
    for spec in specs:
        if not spec.timing.active(time):
            continue
        if spec.kind == "shed":
            path = tear_path(face, spec)
            h = float(np.clip(spec.timing.covered_length(time), 0.0, path.length))
            w = shed_wetness(face, spec, path, h)
        else:
            anchor = face.landmark(spec.anchor)
            r = spec.drop.alpha / (2 * spec.timing.t0)
            d = np.linalg.norm(verts - anchor, axis=1)
            x = np.clip((d - r) / spec.wet_fade_mm, 0.0, 1.0)
            w = (1.0 - x * x * (3.0 - 2.0 * x)).astype(np.float32)
        np.maximum(wet, w, out=wet)
    return wet
