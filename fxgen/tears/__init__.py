"""Tears (Lin & Cheng §4): dripping teardrops and shedding tears, as closed water meshes.

:func:`tears_at` gives every tear that exists at an animation time and the skin's wetness
(for the wet-skin look) in one pass; the models are :mod:`fxgen.tears.teardrop` (§4.1) and
:mod:`fxgen.tears.shedding` (§4.2). Tear specs are data: :mod:`fxgen.spec.tear`.
"""

from __future__ import annotations

import numpy as np
import trimesh

from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.spec.tear import DripTear, ShedTear
from fxgen.tears.shedding import ShedResult, TearPath, shed_wetness, shedding_tear, tear_path
from fxgen.tears.teardrop import drip_state, place_teardrop, teardrop

__all__ = [
    "ShedResult",
    "TearPath",
    "drip_state",
    "drip_wetness",
    "place_teardrop",
    "shed_wetness",
    "shedding_tear",
    "tear_labels",
    "tear_path",
    "teardrop",
    "tears_at",
]


def tear_labels(specs) -> list[str]:
    """The tears' mesh names: each spec's ``label`` (``"{kind}_{side}"`` unless it has a
    ``name``), repeats numbered ``_1``, ``_2``..."""
    seen: dict[str, int] = {}
    names = []
    for s in specs:
        k = seen.get(s.label, 0)
        seen[s.label] = k + 1
        names.append(s.label if k == 0 else f"{s.label}_{k}")
    return names


def drip_wetness(face: Face, spec: DripTear, time: float) -> np.ndarray:
    """(n_skin,) float32 wetness of a drip: the skin within its widest radius of where it hangs
    (1), falling to 0 over ``wet_fade_mm``, from its onset on."""
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    if not spec.timing.active(time):
        return np.zeros(len(verts), np.float32)
    anchor = face.landmark(spec.anchor)
    r = spec.drop.alpha / (2 * spec.timing.t0)
    d = np.linalg.norm(verts - anchor, axis=1)
    x = np.clip((d - r) / spec.wet_fade_mm, 0.0, 1.0)
    return (1.0 - x * x * (3.0 - 2.0 * x)).astype(np.float32)


def tears_at(face: Face, specs, time: float) -> tuple[list[tuple[str, trimesh.Trimesh]], np.ndarray]:
    """The tears on ``face`` at animation ``time`` and the skin's wetness, in one pass.

    Parameters
    ----------
    face : Face
        The face at this frame (its current skin vertex positions carry shedding tears).
    specs : sequence of DripTear or ShedTear
    time : float

    Returns
    -------
    tears : list of (str, trimesh.Trimesh)
        One entry per tear that exists now (a tear before its onset, or a drop that has fallen
        away, is left out), named by :func:`tear_labels`. Meshes are in world millimetres,
        ``process=False``, watertight and outward-facing.
    wetness : (n_skin,) float32
        How wet each skin vertex is, in [0, 1]: the largest over the tears. A shedding tear
        wets its covered outline (1) and a ``wet_fade_mm`` margin around it; a drip wets the
        skin within its widest radius of where it hangs, from its onset on.
    """
    wet = np.zeros(len(face.skin.vertices), dtype=np.float32)
    out = []
    for name, spec in zip(tear_labels(specs), specs):
        if isinstance(spec, ShedTear):
            result = shedding_tear(face, spec, time)
            mesh, w = result.mesh, result.wetness
            active = spec.timing.active(time)
        elif isinstance(spec, DripTear):
            mesh, w = place_teardrop(face, spec, time), drip_wetness(face, spec, time)
            active = spec.timing.active(time)
        else:
            raise InputError(f"tear {name!r}: expected a drip or shed tear, got {type(spec).__name__}")
        if mesh is not None and len(mesh.faces):
            out.append((name, mesh))
        if active:
            np.maximum(wet, w, out=wet)
    return out, wet
