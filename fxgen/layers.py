"""Pattern layers: the paper's pattern functions over skin regions, animated in time (§3).

A layer (:class:`fxgen.spec.expression.Layer`, data) is the paper's *pattern function*: a primary function ``P = p1 + p2 + ...``
(each term a basic pattern of :mod:`fxgen.patterns` with its parameters and a weight) over a
region of skin, times a *damping* function that falls to zero at the region border, displacing
the region's vertices along their (rest-pose) normals.  :func:`prepare` turns a face and a list
of layers into a :class:`Deformer` that precomputes everything once; :meth:`Deformer.deform`
then gives the skin vertices at any animation time, fast.

The decisions, stated once (each has a named constant or option):

Coordinates
    The paper's ``(x, y)`` are the region's local coordinates (mm along ``tangent_u`` and
    ``tangent_v``, see :class:`fxgen.face.regions.Region`), shifted so that the paper's origin
    lies at ``pattern_origin_mm`` in the region frame, and divided by ``x_scale_mm`` /
    ``y_scale_mm``: ``x = (u - pattern_origin_mm[0]) / x_scale_mm``.  So one unit of the paper's
    ``x`` is ``x_scale_mm`` millimetres of skin, and e.g. the cheek's ring spacing
    ``2*pi/beta`` becomes ``2*pi/beta * x_scale_mm`` mm.  A *mirrored* layer (the right-side copy
    of a layer written for the subject's left, see ``RegionSpec.mirror``) evaluates the pattern
    with one local axis negated so that the result is the mirror image on the face.

Damping (:func:`damping`)
    ``D(rho) = 1`` on the inner plateau ``rho <= plateau`` and
    ``D = 1 - smootherstep((rho - plateau) / (1 - plateau))`` outside it, with the C2
    smootherstep ``s^3 (6 s^2 - 15 s + 10)``: value, slope and curvature are continuous and
    ``D = 0`` with zero slope at the border ``rho = 1``.  Vertices outside the region are never
    moved, so the displacement is continuous across the border.

Offset removal (``offset``)
    Several patterns carry a large constant (the forehead is ``>= 1`` everywhere); adding it
    would inflate the region.  Per frame the layer subtracts a constant ``c(t)`` from ``P``
    before damping: ``"mean"`` (default) the damping- and area-weighted mean of ``P`` over the
    displaced vertices, so ``sum_i a_i D_i (P_i - c) = 0``: the layer's area-weighted mean
    displacement over its displaced vertices is exactly zero, i.e. it changes the enclosed
    volume by nothing to first order (skin folds, it does not swell).  ``"max"`` subtracts the
    maximum, so the layer only ever moves skin inward (a dimple); ``"min"`` the minimum, so
    only outward.

Amplitude (``amplitude_mm``)
    ``amplitude_mm`` is the **peak-to-peak** height (max minus min, mm) of the layer's damped
    displacement over all its region vertices at the paper's reference time ``t = t0``
    (envelope 1), *when each term's depth parameter has its reference value* ``+-1``
    (:data:`DEPTH_PARAMETERS`: ``alpha`` of the forehead, eye corner, cheek and frown, ``gamma``
    of the eye pouch; the sign of the given value is kept).  The displacement is
    ``amplitude_mm / R * D * (P - c)`` with ``R`` that reference peak-to-peak, fixed at
    :func:`prepare`.  So with depth parameters of magnitude 1 the peak-to-peak is exactly
    ``amplitude_mm``, and changing ``alpha`` (or the eye pouch's ``gamma``) changes the depth
    as the paper says (linearly for the cheek, frown and eye corner, exponentially for the
    forehead); as ``t`` runs the paper's own dynamics change it too (the eye pouch decays like
    ``1/t``).

Schedule (:class:`fxgen.spec.expression.Schedule`)
    Animation time ``time`` (s) maps to the paper's ``t = t0 + rate * (time - onset)`` for
    ``time >= onset`` and ``t = t0`` before (``t0 >= 0``, ``rate >= 0``, so ``t >= 0`` always:
    the dimple and eye pouch need it; the default ``t0 = 1`` keeps the eye pouch's ``1/t``
    finite and well scaled).  The paper's ``t`` keeps running through hold and release (the
    running cycle).  The envelope ``w(time)`` multiplies the displacement: 0 before onset,
    smootherstep up to 1 over ``ramp`` s, 1 for ``hold`` s (may be infinite), smootherstep down
    to 0 over ``release`` s, 0 after.

Valid vertices (``valid_fraction``, ``seed``; :func:`valid_subset`)
    The paper's dynamic animation displaces only ``n`` of the region's ``N`` vertices, chosen at
    random but covering the whole region.  Method: stratified sampling.  Every vertex draws a
    random priority (``numpy.random.default_rng(seed)``); the region's ``local_xy`` is binned in
    a square grid whose cell side is ``sqrt(bbox_area / n)``, enlarged by 1.25x until at most
    ``n`` cells are occupied; the lowest-priority vertex of every occupied cell is taken (so
    every part of the region has valid vertices), and the rest of the ``n`` are the
    lowest-priority remaining vertices.  ``n = max(1, round(valid_fraction * N))``.  The other
    vertices stay where they are ("null").

Composition
    Every layer displaces along the **rest-pose** vertex normals (area-weighted, shared by
    coincident vertices so seams do not open), so the result is the plain sum of the layers'
    scalar displacements and does not depend on layer order.  Vertex order and count never
    change.  Normals of a deformed face are recomputed from its new vertices
    (:meth:`Deformer.face_at`).
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from fxgen import patterns
from fxgen.errors import InputError, MissingLandmarkError
from fxgen.face.model import Face
from fxgen.meshops import vertex_normals
from fxgen.spec.expression import Layer, Term

__all__ = [
    "DEPTH_PARAMETERS",
    "OFFSET_MODES",
    "MAX_VALID_CELL_ITERATIONS",
    "PreparedLayer",
    "Deformer",
    "prepare",
    "damping",
    "smootherstep",
    "valid_subset",
    "vertex_areas",
]

log = logging.getLogger(__name__)

#: The parameter of each pattern whose reference value (+-1, sign kept) defines ``amplitude_mm``.
DEPTH_PARAMETERS: Mapping[str, str] = {
    "forehead": "alpha",
    "eye_corner": "alpha",
    "cheek": "alpha",
    "frown": "alpha",
    "eye_pouch": "gamma",
}

#: How a layer removes the pattern's constant part (see the module docstring).
OFFSET_MODES: tuple[str, ...] = ("mean", "max", "min")

#: Cap on the grid enlargements of :func:`valid_subset` (each 1.25x).
MAX_VALID_CELL_ITERATIONS: int = 64

#: Rows are written as slices when there are at most max(64, m / 256) runs of consecutive ids.
_MAX_SLICE_RUNS_MIN = 64
_VERTICES_PER_RUN = 256

#: A reference peak-to-peak below this (in the pattern's own z units) counts as a flat pattern.
_FLAT_PATTERN = 1e-12


# --------------------------------------------------------------------------------------------
# Small pure functions
# --------------------------------------------------------------------------------------------


def smootherstep(s):
    """C2 smootherstep ``s^3 (6 s^2 - 15 s + 10)`` of ``s`` clipped to [0, 1].

    Parameters
    ----------
    s : array_like of float, shape ``S``

    Returns
    -------
    ndarray of float, shape ``S``
        0 for ``s <= 0``, 1 for ``s >= 1``; slope and curvature vanish at both ends.
    """
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def damping(rho, plateau: float = 0.5):
    """The damping function: 1 on the plateau ``rho <= plateau``, falling C2-smoothly to 0 at 1.

    Parameters
    ----------
    rho : array_like of float, shape ``S``
        Normalised region radius, 0 at the centre, 1 at the border.
    plateau : float
        Inner plateau radius in [0, 1).

    Returns
    -------
    ndarray of float, shape ``S``
        ``1 - smootherstep((rho - plateau) / (1 - plateau))``; 0 for ``rho >= 1``.
    """
    if not (0.0 <= plateau < 1.0):
        raise InputError(f"damping: plateau must be in [0, 1), got {plateau!r}")
    rho = np.asarray(rho, dtype=np.float64)
    return 1.0 - smootherstep((rho - plateau) / (1.0 - plateau))


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) float64: a third of the area of the faces around each vertex (mm^2)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return np.bincount(faces.ravel(), weights=np.repeat(area / 3.0, 3), minlength=len(vertices))


def valid_subset(local_xy: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Stratified random subset of region vertices that covers the whole region.

    Parameters
    ----------
    local_xy : (N, 2) float
        The region vertices' local coordinates (mm).
    fraction : float
        In (0, 1]; ``n = max(1, round(fraction * N))`` vertices are chosen.
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    (n,) int64
        Sorted indices into ``local_xy`` (all of ``arange(N)`` for ``fraction == 1``).
        Every occupied cell of a grid of side ``sqrt(bbox_area / n)`` (enlarged 1.25x until at
        most ``n`` cells are occupied) holds at least one chosen vertex.
    """
    xy = np.asarray(local_xy, dtype=np.float64).reshape(-1, 2)
    big_n = len(xy)
    if not (isinstance(fraction, numbers.Real) and 0.0 < fraction <= 1.0):
        raise InputError(f"valid_fraction must be in (0, 1], got {fraction!r}")
    n = max(1, int(round(float(fraction) * big_n)))
    if n >= big_n:
        return np.arange(big_n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    priority = rng.random(big_n)
    lo = xy.min(axis=0)
    span = np.maximum(xy.max(axis=0) - lo, 1e-9)
    cell = math.sqrt(float(span[0] * span[1]) / n)
    for _ in range(MAX_VALID_CELL_ITERATIONS):
        ij = np.floor((xy - lo) / cell).astype(np.int64)
        key = ij[:, 0] * (int(span[1] / cell) + 2) + ij[:, 1]
        order = np.lexsort((priority, key))
        first = order[np.flatnonzero(np.r_[True, key[order][1:] != key[order][:-1]])]
        if len(first) <= n:
            break
        cell *= 1.25
    chosen = np.zeros(big_n, dtype=bool)
    chosen[first] = True
    rest = np.flatnonzero(~chosen)
    extra = rest[np.argsort(priority[rest], kind="stable")[: n - len(first)]]
    chosen[extra] = True
    return np.flatnonzero(chosen).astype(np.int64)


def _reference_params(term: Term) -> dict[str, float]:
    """The term's parameters with its depth parameter set to +-1 (sign kept)."""
    params = {k: float(v) for k, v in term.params.items()}
    depth = DEPTH_PARAMETERS.get(term.pattern)
    if depth is not None:
        params[depth] = 1.0 if depth == "gamma" else math.copysign(1.0, params[depth])
    return params


# --------------------------------------------------------------------------------------------
# Fast kernels: the pattern functions with their time-independent parts precomputed
# --------------------------------------------------------------------------------------------


class _Kernel:
    """Evaluates one term over fixed points for many ``t`` (matches :mod:`fxgen.patterns`)."""

    def __init__(self, term: Term, x: np.ndarray, y: np.ndarray, dtype) -> None:
        self.pattern = term.pattern
        self.p = {k: float(v) for k, v in term.params.items()}
        self.weight = float(term.weight)
        self.dtype = dtype
        name, p = self.pattern, self.p
        th = patterns.paper_angle(x, y) if name in ("forehead", "eye_corner") else None
        if name == "forehead":
            self.a = (x * x + y * y).astype(dtype)
            self.b = np.sin(th).astype(dtype)
            self.c = np.sin(p["beta"] * th).astype(dtype)
        elif name == "eye_corner":
            r = np.hypot(x, y)
            self.rmax = float(r.max()) if r.size else 0.0
            self.a = r.astype(dtype)
            self.b = np.sin(p["gamma"] * th).astype(dtype)
        elif name == "cheek":
            self.a = (p["beta"] * np.hypot(x, y)).astype(dtype)
        elif name == "frown":
            self.a = (x * y).astype(dtype)
        elif name == "dimple":
            self.a = (x * x + y * y).astype(dtype)
        elif name == "eye_pouch":
            self.a, self.b = np.cos(x).astype(dtype), np.sin(x).astype(dtype)
            self.c, self.d = np.cos(y).astype(dtype), np.sin(y).astype(dtype)
        else:  # pragma: no cover - PATTERNS and this class are kept in step
            raise InputError(f"no fast kernel for pattern {name!r}")

    def __call__(self, t: float, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
        """Write ``pattern(x, y, t)`` (unweighted) into ``out``; ``tmp`` is scratch."""
        name, p = self.pattern, self.p
        if name == "forehead":
            np.multiply(self.b, self.dtype.type(t), out=out)
            np.subtract(self.a, out, out=out)
            np.sin(out, out=out)
            np.subtract(out, self.c, out=out)
            np.abs(out, out=out)
            np.multiply(out, self.dtype.type(p["alpha"]), out=out)
            np.exp(out, out=out)
        elif name == "eye_corner":
            if p["alpha"] == 0.0:
                out.fill(0.0)
                return out
            worst = p["beta"] * (self.rmax + abs(t)) if p["beta"] > 0 else 0.0
            if worst > patterns._LOG_FLOAT_MAX - math.log(abs(p["alpha"])) - 1.0:
                raise InputError(
                    f"eye_corner: exp may overflow at t={t:g} (beta={p['beta']:g}); "
                    "reduce beta, the region size or the schedule's rate"
                )
            np.multiply(self.b, self.dtype.type(t), out=out)
            np.subtract(self.a, out, out=out)
            np.abs(out, out=out)
            np.multiply(out, self.dtype.type(p["beta"]), out=out)
            np.exp(out, out=out)
            np.multiply(out, self.dtype.type(p["alpha"]), out=out)
        elif name == "cheek":
            np.add(self.a, self.dtype.type(t), out=out)
            np.sin(out, out=out)
            np.multiply(out, self.dtype.type(p["alpha"]), out=out)
        elif name == "frown":
            np.multiply(self.a, self.dtype.type(1.0 / (p["beta"] + t)), out=out)
            np.sin(out, out=out)
            np.multiply(out, self.dtype.type(p["alpha"]), out=out)
        elif name == "dimple":
            np.add(self.a, self.dtype.type(t), out=out)
            np.maximum(out, self.dtype.type(patterns.DIMPLE_ARG_FLOOR), out=out)
            np.log(out, out=out)
        else:  # eye_pouch: cos(x + a t) = cos x cos(a t) - sin x sin(a t)
            at, bt = p["alpha"] * t, p["beta"] * t
            f = self.dtype.type
            np.multiply(self.a, f(math.cos(at)), out=out)
            np.multiply(self.b, f(math.sin(at)), out=tmp)
            np.subtract(out, tmp, out=out)
            np.multiply(self.c, f(math.cos(bt)), out=tmp)
            np.add(out, tmp, out=out)
            np.multiply(self.d, f(math.sin(bt)), out=tmp)
            np.subtract(out, tmp, out=out)
            np.abs(out, out=out)
            g = p["gamma"]
            if g == 2.0:
                np.multiply(out, out, out=out)
            elif g == 0.0:
                out.fill(1.0)
            elif g != 1.0:
                np.power(out, f(g), out=out)
            np.multiply(out, f(1.0 / max(t, patterns.EYE_POUCH_T_MIN)), out=out)
        return out


# --------------------------------------------------------------------------------------------
# Prepared layers and the deformer
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PreparedLayer:
    """A layer bound to a face: everything the per-frame evaluation needs.

    Attributes
    ----------
    layer : Layer
    region : fxgen.face.regions.Region
        The selected region (all its vertices).
    vertex_ids : (n,) int64
        The valid (displaced) skin vertex ids, sorted; a subset of ``region.vertex_ids``.
    subset : (n,) int64
        Their indices into the region's arrays.
    x, y : (N,) float64
        The paper's coordinates of all region vertices (scaled, shifted, mirrored).
    weight : (N,) float64
        Damping ``D(rho)`` of all region vertices.
    scale : float
        ``amplitude_mm / R`` (mm per unit of the pattern's z).
    reference_ptp : float
        ``R``, the reference peak-to-peak in the pattern's z units.
    """

    layer: Layer
    region: object
    vertex_ids: np.ndarray
    subset: np.ndarray
    x: np.ndarray
    y: np.ndarray
    weight: np.ndarray
    scale: float
    reference_ptp: float
    _kernels: tuple = ()
    _gain: np.ndarray | None = None       # (n,) dtype: scale * D on the valid vertices
    _mean_w: np.ndarray | None = None     # (n,) dtype: a*D / sum(a*D) on the valid vertices
    _buf: np.ndarray | None = None        # (n,) dtype: P
    _tmp: np.ndarray | None = None        # (n,) dtype: one term
    _tmp2: np.ndarray | None = None       # (n,) dtype: kernel scratch

    @property
    def name(self) -> str:
        return self.layer.name

    def paper_t(self, time):
        """The paper's ``t`` of this layer at animation ``time``."""
        return self.layer.schedule.paper_t(time)

    def primary(self, t: float) -> np.ndarray:
        """``P(x, y, t)`` on the valid vertices, shape ``(n,)``, in the kernel dtype (a buffer)."""
        buf, tmp = self._buf, self._tmp
        k0 = self._kernels[0]
        k0(t, buf, self._tmp2)
        if k0.weight != 1.0:
            buf *= buf.dtype.type(k0.weight)
        for k in self._kernels[1:]:
            k(t, tmp, self._tmp2)
            if k.weight != 1.0:
                tmp *= tmp.dtype.type(k.weight)
            buf += tmp
        return buf

    def displacement(self, time: float, out: np.ndarray | None = None) -> np.ndarray:
        """Displacement (mm, along the rest normals) of the valid vertices at animation ``time``.

        Parameters
        ----------
        time : float
            Animation time, s.
        out : (n,) ndarray, optional
            Where to write (any float dtype); default a new array of the kernel dtype.

        Returns
        -------
        (n,) ndarray
            ``w(time) * scale * D * (P - c(t))``.
        """
        sched = self.layer.schedule
        w = float(sched.envelope(time))
        n = len(self.vertex_ids)
        if out is None:
            out = np.empty(n, dtype=self._buf.dtype)
        if w == 0.0:
            out.fill(0.0)
            return out
        t = float(sched.paper_t(time))
        p = self.primary(t)
        mode = self.layer.offset
        if mode == "mean":
            c = float(np.dot(self._mean_w, p))
        elif mode == "max":
            c = float(p.max())
        else:
            c = float(p.min())
        np.subtract(p, p.dtype.type(c), out=p)
        np.multiply(p, self._gain, out=p)
        np.multiply(p, p.dtype.type(w), out=out)
        return out


def _build_region(face: Face, layer: Layer):
    from fxgen.face.regions import region_from_landmarks

    spec = layer.region

    def mirror_point(p):
        if p is None or isinstance(p, str) or not spec.mirror:
            return p
        q = np.array(p, dtype=np.float64).reshape(3)
        q[0] = -q[0]
        return q

    offset = np.array(spec.offset_mm, dtype=np.float64).reshape(2)
    axis = spec.mirror_axis
    if axis is not None:
        offset[axis] = -offset[axis]
    try:
        return region_from_landmarks(
            face,
            layer.name,
            center=mirror_point(spec.center),
            extents_mm=spec.extents_mm,
            shape=spec.shape,
            u_toward=mirror_point(spec.u_toward),
            angle_deg=-spec.angle_deg if spec.mirror else spec.angle_deg,
            offset_mm=tuple(offset),
            max_normal_angle_deg=spec.max_normal_angle_deg,
        )
    except MissingLandmarkError as err:
        raise MissingLandmarkError(f"layer {layer.name!r}: region: {err}") from None
    except (InputError, TypeError) as err:
        raise InputError(f"layer {layer.name!r}: region: {err}") from None


def _pattern_coordinates(layer: Layer, region) -> tuple[np.ndarray, np.ndarray]:
    """The paper's (x, y) of the region's vertices for this layer."""
    xy = np.array(region.local_xy, dtype=np.float64)
    origin = np.array(layer.pattern_origin_mm, dtype=np.float64)
    axis = layer.region.mirror_axis
    if axis is not None:
        origin[axis] = -origin[axis]
    xy -= origin
    if axis is not None:
        xy[:, axis] = -xy[:, axis]
    return xy[:, 0] / layer.x_scale_mm, xy[:, 1] / layer.y_scale_mm


def _offset(p: np.ndarray, mode: str, mean_w: np.ndarray) -> float:
    if mode == "mean":
        return float(np.dot(mean_w, p))
    return float(p.max() if mode == "max" else p.min())


def prepare_layer(face: Face, layer: Layer, *, areas=None, dtype=np.float32) -> PreparedLayer:
    """Bind one layer to a face (region, coordinates, damping, valid subset, amplitude scale).

    Parameters
    ----------
    face : Face
    layer : Layer
    areas : (n_skin,) float, optional
        Vertex areas of the skin (computed if not given).
    dtype : numpy float dtype
        Dtype of the per-frame kernels (float32 default: fast; float64 for reference checks).

    Returns
    -------
    PreparedLayer

    Raises
    ------
    MissingLandmarkError, InputError
        Naming the layer: a landmark the face lacks, an empty region, a flat pattern.
    """
    dtype = np.dtype(dtype)
    region = _build_region(face, layer)
    if len(region.vertex_ids) == 0:
        raise InputError(f"layer {layer.name!r}: region selects no vertices")
    if areas is None:
        areas = vertex_areas(face.skin.vertices, face.skin.faces)
    x, y = _pattern_coordinates(layer, region)
    d = damping(region.rho, layer.plateau)
    a = np.asarray(areas, dtype=np.float64)[region.vertex_ids]
    t0 = layer.schedule.t0

    # Reference peak-to-peak R over all region vertices at t0 with reference depth parameters.
    aw = a * d
    total = aw.sum()
    if not total > 0:
        raise InputError(
            f"layer {layer.name!r}: the damping vanishes on every region vertex "
            f"({len(region.vertex_ids)} vertices; make the region larger or the plateau wider)"
        )
    try:
        p_ref = sum(
            term.weight * patterns.evaluate(term.pattern, x, y, t0, **_reference_params(term))
            for term in layer.terms
        )
    except (TypeError, ValueError) as err:
        raise InputError(f"layer {layer.name!r}: {err}") from None
    p_ref = np.asarray(p_ref, dtype=np.float64)
    c_ref = _offset(p_ref, layer.offset, aw / total)
    ref = d * (p_ref - c_ref)
    r_ptp = float(ref.max() - ref.min())
    if not r_ptp > _FLAT_PATTERN:
        raise InputError(
            f"layer {layer.name!r}: the pattern is flat over its region at t0={t0:g} "
            f"(reference peak-to-peak {r_ptp:.3g}), so amplitude_mm cannot be set; "
            "check x_scale_mm / y_scale_mm and the pattern parameters"
        )
    scale = layer.amplitude_mm / r_ptp

    subset = valid_subset(region.local_xy, layer.valid_fraction, layer.seed)
    xs, ys = x[subset], y[subset]
    kernels = tuple(_Kernel(term, xs, ys, dtype) for term in layer.terms)
    aw_s = aw[subset]
    tot_s = aw_s.sum()
    mean_w = (aw_s / tot_s) if tot_s > 0 else np.full(len(subset), 1.0 / len(subset))
    n = len(subset)
    for arr in (x, y, d):
        arr.setflags(write=False)
    return PreparedLayer(
        layer=layer,
        region=region,
        vertex_ids=np.asarray(region.vertex_ids)[subset],
        subset=subset,
        x=x,
        y=y,
        weight=d,
        scale=scale,
        reference_ptp=r_ptp,
        _kernels=kernels,
        _gain=(scale * d[subset]).astype(dtype),
        _mean_w=mean_w.astype(dtype),
        _buf=np.empty(n, dtype=dtype),
        _tmp=np.empty(n, dtype=dtype),
        _tmp2=np.empty(n, dtype=dtype),
    )


class Deformer:
    """Layers bound to one face; :meth:`deform` gives the skin vertices at any time, fast.

    Build with :func:`prepare`.  Every layer displaces along the rest-pose normals, so the
    displacement of a vertex is the sum of the layers' scalar displacements (order-free).

    Attributes
    ----------
    face : Face
        The rest face.
    layers : tuple of PreparedLayer
    vertex_ids : (m,) int64
        Sorted union of the layers' valid vertices: the only skin vertices that ever move.
    rest_vertices : (n_skin, 3) float64
        The rest skin vertices (read-only).
    rest_normals : (m, 3) float64
        Rest-pose unit normals of ``vertex_ids``.
    """

    def __init__(self, face: Face, layers: Sequence[PreparedLayer]) -> None:
        self.face = face
        self.layers = tuple(layers)
        names = [pl.name for pl in self.layers]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"layer names must be unique; repeated: {', '.join(dup)}")
        rest = np.array(face.skin.vertices, dtype=np.float64)
        rest.setflags(write=False)
        self.rest_vertices = rest
        if self.layers:
            ids = np.unique(np.concatenate([pl.vertex_ids for pl in self.layers]))
        else:
            ids = np.zeros(0, dtype=np.int64)
        self.vertex_ids = ids.astype(np.int64)
        normals = vertex_normals(rest, face.skin.faces)
        self.rest_normals = normals[self.vertex_ids]
        self.rest_normals.setflags(write=False)
        self._pos = [np.searchsorted(self.vertex_ids, pl.vertex_ids) for pl in self.layers]
        self._identity = [
            len(p) == len(self.vertex_ids) and bool(np.all(p == np.arange(len(p))))
            for p in self._pos
        ]
        m = len(self.vertex_ids)
        kdt = self.layers[0]._buf.dtype if self.layers else np.dtype(np.float32)
        self._s = np.zeros(m, dtype=kdt)
        self._ld = [np.empty(len(p), dtype=pl._buf.dtype) for p, pl in zip(self._pos, self.layers)]
        self._per_dtype: dict = {}
        # Runs of consecutive vertex ids: rows are then written as slices (fewer, faster copies).
        if m:
            cut = np.flatnonzero(np.diff(self.vertex_ids) != 1) + 1
            starts, ends = np.r_[0, cut], np.r_[cut, m]
            if len(starts) <= max(_MAX_SLICE_RUNS_MIN, m // _VERTICES_PER_RUN):
                self._runs = list(zip(self.vertex_ids[starts].tolist(),
                                      (self.vertex_ids[ends - 1] + 1).tolist(),
                                      starts.tolist(), ends.tolist()))
            else:
                self._runs = None
        else:
            self._runs = []

    def _buffers(self, dtype):
        """Rest positions / normals of the moving vertices and scratch, in ``dtype`` (cached)."""
        dtype = np.dtype(dtype)
        got = self._per_dtype.get(dtype)
        if got is None:
            got = (self.rest_vertices[self.vertex_ids].astype(dtype),
                   self.rest_normals.astype(dtype),
                   np.empty((len(self.vertex_ids), 3), dtype=dtype))
            self._per_dtype[dtype] = got
        return got

    # -- per frame -------------------------------------------------------------------------

    def paper_t(self, time) -> dict[str, float]:
        """The paper's ``t`` of every layer at animation ``time``."""
        return {pl.name: float(pl.paper_t(time)) for pl in self.layers}

    def displacement(self, time: float) -> np.ndarray:
        """Scalar displacement (mm along the rest normals) of :attr:`vertex_ids` at ``time``.

        Returns
        -------
        (m,) ndarray of the kernel dtype
            An internal buffer, overwritten by the next call (copy it to keep it).
        """
        time = float(time)
        if not math.isfinite(time):
            raise InputError(f"time must be finite, got {time!r}")
        s = self._s
        if len(self.layers) == 1 and self._identity[0]:
            return self.layers[0].displacement(time, out=s)
        s.fill(0.0)
        for pl, pos, buf in zip(self.layers, self._pos, self._ld):
            if pl.layer.schedule.envelope(time) == 0.0:
                continue
            pl.displacement(time, out=buf)
            s[pos] += buf  # pos is unique within a layer
        return s

    def offsets(self, time: float) -> np.ndarray:
        """(m, 3) float64 displacement vectors of :attr:`vertex_ids` at ``time`` (a new array)."""
        return self.displacement(time).astype(np.float64)[:, None] * self.rest_normals

    def deform(self, time: float, out: np.ndarray | None = None) -> np.ndarray:
        """The skin vertices at animation ``time``.

        Parameters
        ----------
        time : float
            Animation time, s.
        out : (n_skin, 3) float32 or float64 ndarray, optional
            Written in place and returned (the fast path; float32 halves the memory traffic).
            Only the rows of :attr:`vertex_ids` are written, so ``out`` must hold the rest
            vertices elsewhere: pass an array from :meth:`new_buffer` or a previous call.
            Default: a new float64 array each call.

        Returns
        -------
        (n_skin, 3) ndarray
            Vertices in the same order as the face's skin.
        """
        if out is None:
            out = self.rest_vertices.copy()
        elif out.shape != self.rest_vertices.shape or out.dtype.kind != "f":
            raise InputError(
                f"deform: out has shape {out.shape} and dtype {out.dtype}, expected "
                f"{self.rest_vertices.shape} float32 or float64"
            )
        s = self.displacement(time)
        rest_u, nrm_u, moved = self._buffers(out.dtype)
        if s.dtype != out.dtype:
            s = s.astype(out.dtype)
        if self._runs is not None:
            # Runs of consecutive ids are written straight into ``out``: no scratch pass.
            for a, b, i, j in self._runs:
                dst = out[a:b]
                np.multiply(nrm_u[i:j], s[i:j, None], out=dst)
                dst += rest_u[i:j]
        else:
            np.multiply(nrm_u, s[:, None], out=moved)
            moved += rest_u
            out[self.vertex_ids] = moved
        return out

    def new_buffer(self, dtype=np.float64) -> np.ndarray:
        """A copy of the rest vertices to pass as ``out`` to :meth:`deform`."""
        return self.rest_vertices.astype(dtype, copy=True)

    def face_at(self, time: float) -> Face:
        """The face at ``time``: same faces, parts and landmarks; normals recomputed from the
        new vertices (trimesh computes them on first use)."""
        return self.face.with_skin_vertices(self.deform(time))


def prepare(face: Face, layers: Sequence[Layer], *, dtype=np.float32) -> Deformer:
    """Bind layers to a face once; the result deforms it at any time.

    Parameters
    ----------
    face : Face
    layers : sequence of Layer
    dtype : numpy float dtype
        Kernel dtype (float32 default; the vertices are always float64).

    Returns
    -------
    Deformer

    Raises
    ------
    MissingLandmarkError, InputError
        Naming the layer and what is wrong.
    """
    if isinstance(layers, Layer):
        layers = [layers]
    layers = list(layers)
    for i, layer in enumerate(layers):
        if not isinstance(layer, Layer):
            raise InputError(f"layers[{i}] must be a Layer, got {layer!r}")
    areas = vertex_areas(face.skin.vertices, face.skin.faces)
    prepared = [prepare_layer(face, layer, areas=areas, dtype=dtype) for layer in layers]
    for pl in prepared:
        log.info("layer %s: %d of %d region vertices valid, R=%.4g",
                 pl.name, len(pl.vertex_ids), len(pl.region.vertex_ids), pl.reference_ptp)
    return Deformer(face, prepared)
