"""Hair strands (:mod:`fxgen.face.hair`) as Mitsuba curves with Mitsuba's ``hair`` BSDF.

One ``bsplinecurve`` shape per hair group (``hair_brows``, ``hair_lashes``, ``hair_scalp``),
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
        out.append(HairSpec(HAIR_KEY_PREFIX + name, name, cp, counts, hair_bsdf(*g.pigment[0])))
    return out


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
