"""Tears (Lin & Cheng §4): dripping teardrops, shedding tears and the lower lid's tear pool, as
closed water meshes.

:func:`tears_at` gives every tear that exists at an animation time and the skin's wetness
(for the wet-skin look) in one pass; the models are :mod:`fxgen.tears.teardrop` (§4.1),
:mod:`fxgen.tears.shedding` (§4.2) and :mod:`fxgen.tears.meniscus` (the tear meniscus, the
``pool`` kind). Tear specs are data: :mod:`fxgen.spec.tear`.

Composition. A ``pool`` on one side changes where that side's other tears start: a ``shed``
tear with no ``path`` is traced down from where the pool overflows (the front of the lower lid
margin at the pool's ``overflow_at``, found on the rest face) instead of from the inner eye
corner, and a ``drip`` with no ``drop.anchor`` hangs from the lid margin there (without a pool
it hangs from the middle of the margin, on a face that has one).
"""

from __future__ import annotations

import numpy as np
import trimesh

from fxgen.errors import InputError
from fxgen.face.model import Face
from fxgen.spec.tear import DripTear, PoolTear, ShedTear
from fxgen.tears.meniscus import (
    Meniscus, has_lid_margin, lid_margin, lid_station, meniscus_mesh, pool_tear,
)
from fxgen.tears.shedding import ShedResult, TearPath, shed_wetness, shedding_tear, tear_path
from fxgen.tears.teardrop import drip_state, hangs_from_margin, place_teardrop, teardrop

__all__ = [
    "Meniscus",
    "ShedResult",
    "TearPath",
    "drip_state",
    "drip_wetness",
    "has_lid_margin",
    "lid_margin",
    "lid_station",
    "meniscus_mesh",
    "overflow_point",
    "place_teardrop",
    "pool_tear",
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


def drip_wetness(face: Face, spec: DripTear, time: float, *, margin_at: float | None = None) -> np.ndarray:
    """(n_skin,) float32 wetness of a drip: the skin within its widest radius of where it hangs
    (its anchor landmark, or its hang point on the lid margin) (1), falling to 0 over
    ``wet_fade_mm``, from its onset on."""
    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    if not spec.timing.active(time):
        return np.zeros(len(verts), np.float32)
    if hangs_from_margin(face, spec):
        anchor = drip_state(face, spec, time, margin_at=margin_at).hang_point
    else:
        anchor = face.landmark(spec.anchor)
    r = spec.drop.alpha / (2 * spec.timing.t0)
    d = np.linalg.norm(verts - anchor, axis=1)
    x = np.clip((d - r) / spec.wet_fade_mm, 0.0, 1.0)
    return (1.0 - x * x * (3.0 - 2.0 * x)).astype(np.float32)


def overflow_point(face: Face, pool: PoolTear) -> np.ndarray:
    """(3,) where ``pool`` overflows: the front of the lower lid margin at its ``overflow_at``,
    on ``face.rest_face``'s skin (a shed tear's path is traced there and carried with the skin)."""
    return lid_station(face.rest_face, pool.suffix, pool.overflow_at, inset_mm=pool.inset_mm)[1]


def tears_at(face: Face, specs, time: float) -> tuple[list[tuple[str, trimesh.Trimesh]], np.ndarray]:
    """The tears on ``face`` at animation ``time`` and the skin's wetness, in one pass.

    Parameters
    ----------
    face : Face
        The face at this frame (its current skin vertex positions carry shedding tears).
    specs : sequence of DripTear, ShedTear or PoolTear
    time : float

    Returns
    -------
    tears : list of (str, trimesh.Trimesh)
        One entry per tear that exists now (a tear before its onset, or a drop that has fallen
        away, is left out; a pool exists at every time), named by :func:`tear_labels`. Meshes
        are in world millimetres, ``process=False``, watertight and outward-facing.
    wetness : (n_skin,) float32
        How wet each skin vertex is, in [0, 1]: the largest over the tears. A shedding tear
        wets its covered outline (1) and a ``wet_fade_mm`` margin around it; a drip wets the
        skin within its widest radius of where it hangs, from its onset on; a pool wets the
        lid's top and margin where its water lies, at every time.
    """
    wet = np.zeros(len(face.skin.vertices), dtype=np.float32)
    out = []
    pools = {}  # side -> the first pool on that side
    for spec in specs:
        if isinstance(spec, PoolTear):
            pools.setdefault(spec.side, spec)
    for name, spec in zip(tear_labels(specs), specs):
        pool = pools.get(getattr(spec, "side", None))
        at = None if pool is None else pool.overflow_at
        if isinstance(spec, ShedTear):
            start = None if pool is None or spec.path is not None else overflow_point(face, pool)
            result = shedding_tear(face, spec, time, start=start)
            mesh, w = result.mesh, result.wetness
            active = spec.timing.active(time)
            if result.beads:
                out.append((f"{name}_beads", result.beads_mesh))
            if result.drop is not None:
                out.append((f"{name}_drop", result.drop))
        elif isinstance(spec, DripTear):
            mesh = place_teardrop(face, spec, time, margin_at=at)
            w = drip_wetness(face, spec, time, margin_at=at)
            active = spec.timing.active(time)
        elif isinstance(spec, PoolTear):
            men, w = pool_tear(face, spec, time)
            mesh, active = men.mesh, True
        else:
            raise InputError(f"tear {name!r}: expected a drip, shed or pool tear, got "
                             f"{type(spec).__name__}")
        if mesh is not None and len(mesh.faces):
            out.append((name, mesh))
        if active:
            np.maximum(wet, w, out=wet)
    return out, wet
