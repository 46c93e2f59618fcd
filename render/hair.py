"""Hair strands (:mod:`fxgen.face.hair`) as Mitsuba curves with Mitsuba's ``hair`` BSDF.

One ``bsplinecurve`` shape per hair group (``hair_brows``, ``hair_lashes`` (upper), ``hair_lashes_lower_l`` and ``_r``, ``hair_scalp``),
each with a ``hair`` BSDF (Chiang et al. 2016) coloured by the group's eumelanin and
pheomelanin concentrations.

What Mitsuba 3.9.1 allows, checked against its source (``src/shapes/bsplinecurve.cpp``) and
measured here: a curve shape is made only from a file (``filename``: one control point
``x y z radius`` a line, a blank line between curves, at least four points a B-spline curve);
its ``control_points`` (x, y, z, radius flattened) and ``control_point_count`` are exposed to
``mi.traverse``, and writing ``control_points`` (same count) followed by ``params.update()``
moves the curves and rebuilds the BVH, in JIT and scalar variants alike. So
:func:`curve_shape` writes only the curves' *topology* (zeros) to a file in a private
temporary folder, loads it, removes the folder, and then writes the real control points
through ``mi.traverse``; an animation (:mod:`render.animate`) writes new control points the
same way (:func:`set_scene_hair`).

B-spline ends. A cubic B-spline does not pass through its control points. Each strand's
polyline ``p0 .. pn`` gets a mirrored point at both ends (``2 p0 - p1`` and ``2 pn - pn-1``),
which makes the curve start exactly at the root ``p0``, heading along ``p1 - p0``, and end at
the tip ``pn``; in between it smooths the polyline (it stays within the convex hulls of four
consecutive points).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "HAIR_KEY_PREFIX",
    "HairSpec",
    "bspline_control_points",
    "build_hair_shapes",
    "curve_file_text",
    "curve_shape",
    "hair_bsdf",
    "hair_specs",
    "set_scene_hair",
    "wet_lash_specs",
]

#: Scene keys (and shape ids) of hair shapes start with this.
HAIR_KEY_PREFIX = "hair_"
#: Roughness of the hair BSDF's lobes (Mitsuba's defaults: 0.3, 0.3; tilt 2 degrees).
LONGITUDINAL_ROUGHNESS = 0.3
AZIMUTHAL_ROUGHNESS = 0.3


@dataclass(frozen=True, eq=False)
class HairSpec:
    """One hair group as plain data: what :func:`hair_specs` makes and export writes.

    Attributes
    ----------
    key : str
        The scene dict key (and shape id), ``hair_<group>``.
    name : str
        The group name.
    control_points : (n, 4) float32
        B-spline control points, curve after curve: x, y, z (mm) and radius (mm).
    counts : (k,) int64
        Control points of each curve (each at least 4).
    bsdf : dict
        The ``hair`` BSDF.
    """

    key: str
    name: str
    control_points: np.ndarray
    counts: np.ndarray
    bsdf: dict


def hair_bsdf(eumelanin: float, pheomelanin: float) -> dict:
    """Mitsuba's ``hair`` BSDF with these melanin concentrations (about 8 black, 1.3 brown,
    0.3 blonde eumelanin; pheomelanin adds red)."""
    return {"type": "hair", "eumelanin": float(eumelanin), "pheomelanin": float(pheomelanin),
            "longitudinal_roughness": LONGITUDINAL_ROUGHNESS,
            "azimuthal_roughness": AZIMUTHAL_ROUGHNESS}


def bspline_control_points(strands) -> tuple[np.ndarray, np.ndarray]:
    """B-spline control points (n, 4) float32 and per-curve counts (k,) of
    :class:`fxgen.face.hair.Strands`: each polyline with a mirrored point at both ends."""
    counts = np.diff(strands.offsets).astype(np.int64)
    if len(counts) == 0:
        return np.zeros((0, 4), np.float32), counts
    if counts.min() < 2:
        raise ValueError("every strand needs at least 2 points")
    p = np.concatenate([strands.points, strands.radius[:, None]], axis=1)
    first, last = strands.offsets[:-1], strands.offsets[1:] - 1
    head = 2.0 * p[first] - p[first + 1]
    tail = 2.0 * p[last] - p[last - 1]
    head[:, 3], tail[:, 3] = p[first, 3], p[last, 3]
    out_counts = counts + 2
    out = np.empty((int(out_counts.sum()), 4), np.float64)
    starts = np.concatenate([[0], np.cumsum(out_counts)[:-1]])
    out[starts] = head
    out[starts + out_counts - 1] = tail
    body = np.ones(len(out), bool)
    body[starts] = False
    body[starts + out_counts - 1] = False
    out[body] = p
    return out.astype(np.float32), out_counts


def hair_specs(face, groups=None) -> list[HairSpec]:
    """The hair curves of ``face`` (:func:`fxgen.face.hair.strands_at`), one spec a group;
    empty for a face without hair (every face but the scan-based head, by default). Computed
    once per face object: the with- and without-tear images of a time share their face."""
    key = ("hair_specs", None if groups is None else tuple(groups))
    return face.memo(key, lambda: _hair_specs(face, groups))


def _hair_specs(face, groups) -> list[HairSpec]:
    from fxgen.face.hair import strands_at

    strands = strands_at(face, groups)
    out = []
    for name in strands.groups:
        g = strands.select(name)
        if g.n_strands == 0:
            continue
        cp, counts = bspline_control_points(g)
        if name == "lashes":  # each eye's lower lashes their own shape (:func:`wet_lash_specs`)
            out.extend(_split_lashes(face, cp, counts, hair_bsdf(*g.pigment[0])))
            continue
        out.append(HairSpec(HAIR_KEY_PREFIX + name, name, cp, counts, hair_bsdf(*g.pigment[0])))
    return out


def _split_lashes(face, cp, counts, bsdf) -> list[HairSpec]:
    """The lashes as ``lashes`` (the upper ones) and ``lashes_lower_l`` / ``_r`` (each eye's
    lower lashes: the ones a flooded lid margin wets), in both images of a pair alike."""
    rest = face.rest_face
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    taken = np.zeros(len(counts), bool)
    lower = {}
    for side in ("l", "r"):
        idx = rest.memo(("lower_lashes", side), lambda side=side: _wet_lash_strands(rest, (side,)))
        idx = idx[~taken[idx]]
        taken[idx] = True
        lower[side] = idx

    def spec(name, idx):
        pts = (np.concatenate([cp[starts[i]:starts[i] + counts[i]] for i in idx])
               if len(idx) else np.zeros((0, 4), np.float32))
        return HairSpec(HAIR_KEY_PREFIX + name, name, pts.astype(np.float32), counts[idx], bsdf)

    out = [spec("lashes", np.flatnonzero(~taken))]
    out += [spec(f"lashes_lower_{side}", idx) for side, idx in lower.items() if len(idx)]
    return [s for s in out if len(s.counts)]


def curve_file_text(counts, control_points=None) -> str:
    """A Mitsuba curve file: ``x y z radius`` a line, a blank line after each curve; all zeros
    (the topology only) when ``control_points`` is None."""
    counts = np.asarray(counts, np.int64)
    if control_points is None:
        return "".join("0 0 0 0\n" * int(c) + "\n" for c in counts)
    cp = np.asarray(control_points, np.float64).reshape(-1, 4)
    if len(cp) != int(counts.sum()):
        raise ValueError(f"{len(cp)} control points for curves of {int(counts.sum())} in all")
    rows = ["%.7g %.7g %.7g %.7g" % r for r in map(tuple, cp.tolist())]
    starts = np.concatenate([[0], np.cumsum(counts)])
    curves = ["\n".join(rows[a:b]) for a, b in zip(starts[:-1], starts[1:])]
    return "\n\n".join(curves) + "\n"


def curve_shape(spec: HairSpec):
    """A Mitsuba ``bsplinecurve`` shape of ``spec`` with its BSDF (see the module text)."""
    import mitsuba as mi

    folder = Path(tempfile.mkdtemp(prefix="fxgen-hair-"))
    try:
        path = folder / f"{spec.key}.txt"
        path.write_text(curve_file_text(spec.counts))
        shape = mi.load_dict({"type": "bsplinecurve", "filename": str(path), "bsdf": spec.bsdf})
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    params = mi.traverse(shape)
    _write_points(params, "", spec)
    params.update()
    return shape


def _write_points(params, prefix: str, spec: HairSpec) -> None:
    """Write ``spec``'s control points into ``params`` at ``<prefix>control_points``."""
    key = prefix + "control_points"
    count = int(params[prefix + "control_point_count"])
    if count != len(spec.control_points):
        raise ValueError(f"{spec.key}: the curves have {count} control points, the new ones "
                         f"{len(spec.control_points)}: rebuild the scene instead")
    kind = type(params[key])
    params[key] = kind(np.ascontiguousarray(spec.control_points, np.float32).ravel())


def build_hair_shapes(specs) -> dict:
    """Mitsuba curve shapes for :class:`HairSpec` values, by key."""
    return {s.key: curve_shape(s) for s in specs}


def set_scene_hair(params, spec: HairSpec, *, update: bool = True) -> None:
    """Write a hair group's new control points through the scene's parameters
    (``mi.traverse(scene)``); the curve count and lengths must be the same as when loaded."""
    _write_points(params, f"{spec.key}.", spec)
    if update:
        params.update()


# --- Wet lashes ------------------------------------------------------------------------------
#
# Where a tear-filled eye (a ``pool`` tear) floods its lower lid margin the lower lashes of that
# eye are wet: a water film makes a hair darker (light no longer scatters at its rough cuticle
# in air: more enters the fibre and is absorbed) and glossier (the film's smooth surface), and
# surface tension pulls neighbouring wet lashes together into clumps, tip first. Each eye's
# lower lashes are their own hair shape in every image (``lashes_lower_l`` / ``_r``: roots
# within :data:`WET_ROOT_REACH_MM` of that lid's lash root line, decided on the rest face so
# that the same lashes are chosen in every frame), so that the rest of the hair is the same
# shape in both images of a pair; in the with-tear image a pool's side has them with pigment times
# :data:`WET_DARKEN`, lobe roughness :data:`WET_LONGITUDINAL_ROUGHNESS`, and each run of
# :data:`CLUMP_SIZE` neighbours pulled toward its mean, by :data:`CLUMP_PULL` at the tip,
# falling as ``w^1.5`` to 0 at the root.

#: A lower lash is on the flooded margin when its root lies this close to the lid's root line.
WET_ROOT_REACH_MM = 0.6
#: Wet hair's eumelanin factor (darker) and lobe roughnesses (glossier than the dry 0.3).
WET_DARKEN = 1.6
WET_LONGITUDINAL_ROUGHNESS = 0.15
WET_AZIMUTHAL_ROUGHNESS = 0.25
#: Lashes a clump, and how far the tips move to the clump's mean (1: all to one point).
CLUMP_SIZE = 4
CLUMP_PULL = 0.7


def _wet_lash_strands(rest_face, sides) -> np.ndarray:
    """Indices (into the lashes group's strands) of the lower lashes of eyes ``sides`` on
    ``rest_face`` (the face's rest pose)."""
    from scipy.spatial import cKDTree

    from fxgen.face.hair import lash_root_lines, strands_at

    g = strands_at(rest_face).select("lashes")  # the face's own layout, built once
    roots = g.points[g.offsets[:-1]]
    wet = np.zeros(len(roots), bool)
    for side in sides:
        lines = lash_root_lines(rest_face, side)
        if not lines:
            continue
        d, _ = cKDTree(lines["lower"]).query(roots)
        wet |= d <= WET_ROOT_REACH_MM
    return np.flatnonzero(wet)


def _clumped(cp: np.ndarray, counts: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """The control points of curves ``chosen`` (indices, in lid order), each run of
    :data:`CLUMP_SIZE` pulled together (module notes), their mirrored ends kept."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = []
    for k in range(0, len(chosen), CLUMP_SIZE):
        run = chosen[k:k + CLUMP_SIZE]
        curves = [cp[starts[i]:starts[i] + counts[i]].copy() for i in run]
        m = min(len(c) for c in curves)
        if len({len(c) for c in curves}) == 1 and len(curves) > 1:
            inner = np.stack([c[1:m - 1, :3] for c in curves])  # the strands' own points
            mean = inner.mean(axis=0)
            w = np.linspace(0.0, 1.0, m - 2)[:, None] ** 1.5 * CLUMP_PULL
            for c, p in zip(curves, inner):
                c[1:m - 1, :3] = p + w * (mean - p)
                c[0, :3] = 2.0 * c[1, :3] - c[2, :3]  # the mirrored ends again
                c[m - 1, :3] = 2.0 * c[m - 2, :3] - c[m - 3, :3]
        out.extend(curves)
    return out


def wet_lash_specs(specs: list[HairSpec], face, sides) -> list[HairSpec]:
    """``specs`` with the lower lashes of eyes ``sides`` (``"l"``, ``"r"``: the groups
    ``lashes_lower_{side}``) wet and clumped (module notes): the same shapes and curve counts,
    other control points and BSDF; every other group untouched (the same objects)."""
    sides = set(sides)
    out = []
    for s in specs:
        side = s.name[len("lashes_lower_"):] if s.name.startswith("lashes_lower_") else None
        if side not in sides:
            out.append(s)
            continue
        curves = _clumped(s.control_points, s.counts, np.arange(len(s.counts)))
        bsdf = dict(s.bsdf, eumelanin=float(s.bsdf["eumelanin"]) * WET_DARKEN,
                    longitudinal_roughness=WET_LONGITUDINAL_ROUGHNESS,
                    azimuthal_roughness=WET_AZIMUTHAL_ROUGHNESS)
        out.append(HairSpec(s.key, s.name, np.concatenate(curves).astype(np.float32), s.counts,
                            bsdf))
    return out
