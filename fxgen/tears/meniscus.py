"""The lower lid's tear meniscus as water, and the lid margin it lies on.

The meniscus is the strip of tear fluid in the groove where the lower lid margin meets the
eyeball (clinically 0.2-0.4 mm high, up to about 0.7 mm in reflex tearing, and more in an eye
that is filling before a tear sheds). It is built here, for one frame, from the face's own
surfaces: the skin (whose lower lid folds over the eyeball) and the outer eyeball shell
``eye_{side}.outer``, so it follows the lids and the eye wherever blendshapes move them.

Stations. The eye's frame is its centre ``O`` (least-squares sphere fit of the outer shell) and
its axis ``a`` (from ``O`` to the corneal apex). The stations are the half-planes through the
axis at angles ``theta`` around it, from the inner to the outer eye corner along the lower lid
(inset by ``inset_mm`` from each corner): radial planes, so each cuts the lid margin across.

Cross-section, in each station's plane (coordinates ``rho`` from the axis and ``zeta`` along it):

1. The skin and the eyeball are cut by the plane into 2-d segments.
2. The **lid margin** ``M`` is the skin point nearest the axis as seen from ``O`` (the edge of the
   palpebral fissure); its **front** is the skin point about a millimetre below it on the
   anterior lid face.
3. From a point in the air above the margin, in front of the eye, a fan of rays finds the
   boundary it sees: the eyeball from high up down into the groove, then the lid's top from
   the groove over the margin. The **groove** ``C`` is where the hits change from eye to skin.
4. The meniscus's two contact lines are found along that boundary at equal arc length from
   ``C`` (the lid arm at most up to the margin's apex, or :data:`MIN_LID_ARM_MM` over it where
   the lid's top is shorter, as when a squint presses the lid to the eye; the eye arm longer
   then) such that the straight distance between them, the clinical tear meniscus
   height (TMH, as measured by OCT meniscometry), is the wanted height.
5. The **air surface** is a rational quadratic Bezier from the lid contact to the eye contact
   with its control point where the walls' tangent lines at the contacts meet (the groove if
   that fails) and weight ``sin(beta / 2)`` (``beta`` the angle there): a concave arc tangent to
   both walls, i.e. water meeting skin and eye at zero contact angle, exactly circular where the
   arms are equal. A **brimming** pool (``bulge_mm`` > 0: an eye filling before a tear sheds,
   its contact lines pinned while the water keeps coming) has that surface lifted out of the
   groove by a parabola across the section, so that its middle stands ``bulge_mm`` out of the
   chord between the contacts: convex, the swollen, glistening lid line of a tear-filled eye.
   Where a wall runs on past a contact over the pool (narrow grooves near the corners) the lift
   stops at half the clearance to it.
6. The **wetted boundary** between the contacts (through the groove) is resampled by arc length
   and moved ``embed_depth_mm`` into the surface it lies on (stretched by one over the cosine of
   the surface's tilt out of the plane): water touches skin and eye with no air gap, as a
   shedding tear's base does.

The height tapers to :data:`END_TAPER` of its value over the last :data:`TAPER_MM` at each end,
where the strip closes with a fan cap. Near the eye corners, where the lid need not meet the
eyeball, cross-sections whose lid and eye do not form a groove are dropped (the longest run of
good ones is kept). Rings of the same vertex count per station, joined by
quads, make a closed, manifold, outward-oriented shell.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh

from fxgen.errors import FxgenError, InputError
from fxgen.face.model import Face
from fxgen.spec.tear import MAX_POOL_BULGE_FRACTION

__all__ = [
    "END_TAPER",
    "EyeFrame",
    "LidMargin",
    "Meniscus",
    "eye_frame",
    "has_lid_margin",
    "lid_margin",
    "lid_station",
    "meniscus_mesh",
    "pool_tear",
    "pool_wetness",
]

log = logging.getLogger(__name__)

#: The height at the strip's two ends, as a fraction of its height in the middle.
END_TAPER: float = 0.5
#: Length (mm, along the lid) over which the height tapers at each end.
TAPER_MM: float = 2.0
#: Over the first this many mm of bulge the concave air surface turns into the convex one.
BULGE_BLEND_MM: float = 0.1
#: How far past the lid margin's apex the meniscus may reach on the lid, mm.
LID_ARM_BEYOND_MARGIN_MM: float = 0.0
#: The walls' tangents at the contacts are taken over this much of the wall behind them, mm.
TANGENT_SPAN_MM: float = 0.12
#: Rays in each station's fan, and the fan's half-angle (radians).
_FAN_RAYS: int = 481
_FAN_HALF_ANGLE: float = np.radians(115.0)
#: Consecutive fan hits farther apart than this (mm) end a boundary chain (an occlusion).
_CHAIN_JUMP_MM: float = 1.0
#: Skin this close (mm) to what the water wets is fully wet.
WET_CORE_MM: float = 0.15
#: A cross-section is used where the lid seen from the groove reaches at least this far (mm; the
#: meniscus rests on that much of it even where the lid's top is shorter) and its margin lies at
#: most this far from the groove (near the corners the lid may not meet the eye).
MIN_LID_ARM_MM: float = 0.3
MAX_MARGIN_GROOVE_MM: float = 3.5
#: The front of the lid margin: this far (mm) down the anterior lid face from the apex.
FRONT_DROP_MM: float = 1.0


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True, eq=False)
class EyeFrame:
    """An eyeball's frame: ``centre`` (3,), unit ``axis`` (3,) toward the corneal apex, unit
    ``u`` (3,) (world x made perpendicular to the axis) and ``v = axis x u`` (about world +y),
    and the fitted sphere's ``radius`` (mm)."""

    centre: np.ndarray
    axis: np.ndarray
    u: np.ndarray
    v: np.ndarray
    radius: float


def has_lid_margin(face: Face, suffix: str) -> bool:
    """Whether ``face`` has what the lid margin is found from on side ``suffix`` (``"l"`` or
    ``"r"``): an outer eyeball shell and ICT's lacrimal strip (the scan-based head's lids wrap
    its eyeballs; a user's mesh or the procedural head need not)."""
    return f"eye_{suffix}.outer" in face.parts and f"lacrimal_{suffix}" in face.parts


def eye_frame(face: Face, suffix: str) -> EyeFrame:
    """The frame of the eyeball ``eye_{suffix}.outer`` (see the module text)."""
    name = f"eye_{suffix}.outer"
    if name not in face.parts:
        raise InputError(f"the tear meniscus needs the face's eyeball {name!r}: the scan-based "
                         f"head (face model 'ict') has it, this face ({face.source}) does not")
    v = np.asarray(face.parts[name].mesh.vertices, dtype=np.float64)
    # sphere fit: |p|^2 = 2 c.p + k
    A = np.hstack([2 * v, np.ones((len(v), 1))])
    sol, *_ = np.linalg.lstsq(A, (v * v).sum(axis=1), rcond=None)
    c = sol[:3]
    r = float(np.sqrt(max(sol[3] + c @ c, 1e-12)))
    d = np.linalg.norm(v - c, axis=1)
    apex = v[np.argsort(d)[-8:]].mean(axis=0)
    a = _unit(apex - c)
    if a[2] < 0:
        a = -a
    u = _unit(np.array([1.0, 0.0, 0.0]) - a[0] * a)
    return EyeFrame(c, a, u, np.cross(a, u), r)


# ------------------------------------------------------------------------------ sections


def _section(vertices, faces, normals, origin, plane_n, e_r, axis):
    """Segments (k, 2, 2) of the triangles cut by the plane, in (rho, zeta), with the cut
    triangles' unit normals (k, 3); only segments in the half-plane rho > 0."""
    d = (vertices - origin) @ plane_n
    d = np.where(d == 0.0, 1e-12, d)
    s = np.sign(d[faces])
    cut = ~((s[:, 0] == s[:, 1]) & (s[:, 1] == s[:, 2]))
    f, n = faces[cut], normals[cut]
    if not len(f):
        return np.zeros((0, 2, 2)), np.zeros((0, 3))
    df = d[f]
    pts = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = df[:, i], df[:, j]
        crosses = (a > 0) != (b > 0)
        t = np.where(crosses, a / np.where(crosses, a - b, 1.0), np.nan)
        p = vertices[f[:, i]] + t[:, None] * (vertices[f[:, j]] - vertices[f[:, i]])
        pts.append(p)
    pts = np.stack(pts, axis=1)  # (k, 3 edges, 3), NaN where the edge does not cross
    ok = np.isfinite(pts[:, :, 0])
    keep = ok.sum(axis=1) == 2
    pts, ok, n = pts[keep], ok[keep], n[keep]
    order = np.argsort(~ok, axis=1, kind="stable")[:, :2]
    seg = np.take_along_axis(pts, order[:, :, None], axis=1)  # (k, 2, 3)
    rel = seg - origin
    seg2 = np.stack([rel @ e_r, rel @ axis], axis=-1)
    half = (seg2[:, :, 0] > 0.0).all(axis=1)
    return seg2[half], n[half]


def _cast(origin, dirs, segs):
    """First hits of 2-d rays on 2-d segments: (t (q,), segment index (q,)); t = inf on a miss."""
    if not len(segs):
        return np.full(len(dirs), np.inf), np.full(len(dirs), -1)
    A, B = segs[:, 0], segs[:, 1]
    e = B - A
    w = A - origin  # (k, 2)
    den = dirs[:, None, 0] * e[None, :, 1] - dirs[:, None, 1] * e[None, :, 0]  # (q, k)
    ok = np.abs(den) > 1e-14
    den = np.where(ok, den, 1.0)
    t = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / den
    s = (w[None, :, 0] * dirs[:, None, 1] - w[None, :, 1] * dirs[:, None, 0]) / den
    valid = ok & (t > 1e-9) & (s >= -1e-9) & (s <= 1 + 1e-9)
    t = np.where(valid, t, np.inf)
    idx = np.argmin(t, axis=1)
    return t[np.arange(len(dirs)), idx], np.where(np.isfinite(t.min(axis=1)), idx, -1)


def _cast_each(origins, d, segs):
    """First hits of 2-d rays from each of ``origins`` (q, 2) along one direction ``d`` (2,):
    (t (q,), segment index (q,)); t = inf on a miss."""
    hits = [_cast(o, d[None], segs) for o in origins]
    return np.array([t[0] for t, _ in hits]), np.array([i[0] for _, i in hits])


def _arc(p):
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]


def _at(p, cum, s):
    """Points of polyline ``p`` (k, 2) at arc lengths ``s`` (clipped to its length)."""
    s = np.clip(np.atleast_1d(np.asarray(s, dtype=np.float64)), 0.0, cum[-1])
    return np.stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])], axis=-1)


@dataclass(frozen=True, eq=False)
class _Station:
    e_r: np.ndarray  # (3,)
    margin: np.ndarray  # (2,) lid margin apex
    front: np.ndarray  # (2,) on the anterior lid face below it
    groove: np.ndarray  # (2,)
    eye_chain: np.ndarray  # (k, 2) from the groove up the eyeball
    eye_normals: np.ndarray  # (k, 3)
    lid_chain: np.ndarray  # (j, 2) from the groove over the lid's top
    lid_normals: np.ndarray  # (j, 3)
    lid_arm_max: float  # arc length from the groove to the margin apex (+ allowance)


@dataclass(frozen=True, eq=False)
class LidMargin:
    """The lower lid margin of one eye on one frame, as stations from the inner to the outer
    corner (see the module text).

    Attributes
    ----------
    frame : EyeFrame
    arc_mm : (n,) float
        Distance along the margin from the first station.
    margin : (n, 3) float
        The lid margin's apex at each station (on the skin).
    front : (n, 3) float
        A skin point about :data:`FRONT_DROP_MM` down the anterior lid face from the apex.
    groove : (n, 3) float
        Where the lid meets the eyeball.
    """

    frame: EyeFrame
    arc_mm: np.ndarray
    margin: np.ndarray
    front: np.ndarray
    groove: np.ndarray
    stations: tuple

    def to_world(self, i: int, p2) -> np.ndarray:
        """2-d points (k, 2) of station ``i``'s plane in world millimetres (k, 3)."""
        p2 = np.asarray(p2, dtype=np.float64).reshape(-1, 2)
        f = self.frame
        return f.centre + p2[:, :1] * self.stations[i].e_r + p2[:, 1:] * f.axis

    def at_fraction(self, fraction: float) -> int:
        """The station nearest ``fraction`` (0 = inner end, 1 = outer end) of the margin's length."""
        return int(np.argmin(np.abs(self.arc_mm - fraction * self.arc_mm[-1])))


def _corner_angles(face: Face, fr: EyeFrame, suffix: str) -> tuple[float, float]:
    names = [f"eye_inner_corner_{suffix}", f"eye_outer_corner_{suffix}"]
    face.require_landmarks(names, feature="the lower lid margin")
    out = []
    for n in names:
        p = face.landmark(n) - fr.centre
        out.append(float(np.arctan2(p @ fr.v, p @ fr.u)))
    th_in, th_out = out
    # the lower lid: the arc between the corners that passes below the axis (theta = -pi/2)
    lo, hi = min(th_in, th_out), max(th_in, th_out)
    if not lo < -np.pi / 2 < hi:  # the short way does not pass below: go round the other way
        if th_in > th_out:
            th_out += 2 * np.pi
        else:
            th_in += 2 * np.pi
    return th_in, th_out


def _station(skin_v, skin_f, skin_n, eye_v, eye_f, eye_n, fr: EyeFrame, theta: float, where: str):
    e_r = np.cos(theta) * fr.u + np.sin(theta) * fr.v
    plane_n = np.cross(fr.axis, e_r)
    sk, skn = _section(skin_v, skin_f, skin_n, fr.centre, plane_n, e_r, fr.axis)
    ey, eyn = _section(eye_v, eye_f, eye_n, fr.centre, plane_n, e_r, fr.axis)
    if not len(ey) or not len(sk):
        raise InputError(f"{where}: no lid or eyeball in the plane at {np.degrees(theta):.0f} deg")
    R = fr.radius
    # 2. the lid margin: skin point nearest the axis (smallest polar angle) near the eyeball
    pts = sk.reshape(-1, 2)
    r = np.linalg.norm(pts, axis=1)
    near = (r > R - 3.0) & (r < R + 5.0) & (pts[:, 1] > 0.0)
    if not near.any():
        raise InputError(f"{where}: no lid skin near the eyeball at {np.degrees(theta):.0f} deg")
    psi = np.arctan2(pts[:, 0], pts[:, 1])
    M = pts[near][np.argmin(psi[near])]
    psi_m = float(np.arctan2(M[0], M[1]))

    def eye_r(psi_):
        d = np.array([[np.sin(psi_), np.cos(psi_)]])
        t, _ = _cast(np.zeros(2), d, ey)
        if not np.isfinite(t[0]):
            raise InputError(f"{where}: the eyeball has no surface at {np.degrees(psi_):.0f} deg")
        return float(t[0])

    gap = max(float(np.linalg.norm(M)) - eye_r(psi_m), 0.2)
    psi0 = psi_m - 1.0 / R
    P0 = (eye_r(psi0) + max(0.7, 0.9 * gap)) * np.array([np.sin(psi0), np.cos(psi0)])
    # 3. the fan
    eye_at_m = eye_r(psi_m) * np.array([np.sin(psi_m), np.cos(psi_m)])
    ref = np.arctan2(*(eye_at_m - P0)[::-1])
    ang = ref + np.linspace(-_FAN_HALF_ANGLE, _FAN_HALF_ANGLE, _FAN_RAYS)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    segs = np.concatenate([ey, sk])
    nrm = np.concatenate([eyn, skn])
    t, idx = _cast(P0, dirs, segs)
    hit = np.isfinite(t)
    tag = np.where(idx < len(ey), 0, 1)  # 0 eye, 1 skin
    P = P0 + np.where(hit, t, 0.0)[:, None] * dirs
    # orient: eye hits first (as the angle grows)
    eye_pos = np.flatnonzero(hit & (tag == 0))
    skin_pos = np.flatnonzero(hit & (tag == 1))
    if not len(eye_pos) or not len(skin_pos):
        raise InputError(f"{where}: no groove between lid and eyeball at {np.degrees(theta):.0f} deg")
    if eye_pos.mean() > skin_pos.mean():
        P, tag, hit, idx = P[::-1], tag[::-1], hit[::-1], idx[::-1]
    # the switch from eye to skin nearest the eye at the margin
    sw = np.flatnonzero(hit[:-1] & hit[1:] & (tag[:-1] == 0) & (tag[1:] == 1))
    if not len(sw):
        raise InputError(f"{where}: no groove between lid and eyeball at {np.degrees(theta):.0f} deg")
    k = int(sw[np.argmin(np.linalg.norm(P[sw] - eye_at_m, axis=1))])
    C = 0.5 * (P[k] + P[k + 1])

    link = hit[:-1] & hit[1:] & (np.linalg.norm(np.diff(P, axis=0), axis=1) < _CHAIN_JUMP_MM)

    def chain(start, step, want):
        """Fan indices from ``start`` while hits stay on surface ``want`` and close together."""
        ok = link & (tag[:-1] == want) & (tag[1:] == want)  # ok[i]: i and i+1 belong together
        if step > 0:
            bad = np.flatnonzero(~ok[start:])
            end = start + (bad[0] if len(bad) else len(ok) - start)
            return np.arange(start, end + 1)
        bad = np.flatnonzero(~ok[:start][::-1])
        end = start - (bad[0] if len(bad) else start)
        return np.arange(start, end - 1, -1)

    ie, il = chain(k, -1, 0), chain(k + 1, 1, 1)
    eye_chain, lid_chain = np.vstack([C, P[ie]]), np.vstack([C, P[il]])
    eye_nrm = np.vstack([nrm[idx[ie[0]]], nrm[idx[ie]]])
    lid_nrm = np.vstack([nrm[idx[il[0]]], nrm[idx[il]]])
    cum_l = _arc(lid_chain)
    j = int(np.argmin(np.linalg.norm(lid_chain - M, axis=1)))
    # up to the margin's apex; over it, onto the lid's front, where the lid's top is short (a lid
    # pressed against the eye, as in a squint)
    lid_arm = min(max(cum_l[j] + LID_ARM_BEYOND_MARGIN_MM, MIN_LID_ARM_MM), cum_l[-1])
    # 2'. the front of the margin: down the anterior face (cast from in front, back at the lid)
    down = np.array([np.sin(psi_m), np.cos(psi_m)])  # outward from the eye's centre at M
    tang = np.array([np.cos(psi_m), -np.sin(psi_m)])  # toward larger polar angle: down the lid
    probe = M + FRONT_DROP_MM * tang + 3.0 * down
    tt, _ = _cast(probe, -down[None], sk)
    front = probe - tt[0] * down if np.isfinite(tt[0]) else M
    return _Station(e_r, M, front, C, eye_chain, eye_nrm, lid_chain, lid_nrm, float(lid_arm))


def _near_eye_faces(vertices, faces, fr: EyeFrame, reach: float) -> np.ndarray:
    rel = vertices - fr.centre
    near = (np.linalg.norm(rel, axis=1) < fr.radius + reach) & (rel @ fr.axis > -3.0)
    return np.flatnonzero(near[faces].any(axis=1))


def _face_normals(v, f):
    return _unit(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]))


def lid_margin(face: Face, suffix: str, *, stations: int = 48, inset_mm: float = 1.0) -> LidMargin:
    """The lower lid margin of eye ``suffix`` on ``face``, found once per face (memoised).

    Raises
    ------
    InputError
        The face has no eyeball part for that side, or its lid does not meet the eyeball.
    """
    key = ("lid_margin", suffix, int(stations), float(inset_mm))
    return face.memo(key, lambda: _lid_margin(face, suffix, int(stations), float(inset_mm)))


@dataclass(frozen=True, eq=False)
class _LidSetup:
    frame: EyeFrame
    skin_v: np.ndarray
    skin_f: np.ndarray
    skin_n: np.ndarray
    eye_v: np.ndarray
    eye_f: np.ndarray
    eye_n: np.ndarray
    theta0: float  # the inner end's angle about the eye's axis
    theta1: float  # the outer end's


def _setup(face: Face, suffix: str, inset_mm: float) -> _LidSetup:
    where = f"the lower lid margin of eye_{suffix}"
    fr = eye_frame(face, suffix)
    sv = np.asarray(face.skin.vertices, dtype=np.float64)
    sf = np.asarray(face.skin.faces, dtype=np.int64)
    used, local = np.unique(sf[_near_eye_faces(sv, sf, fr, 6.0)], return_inverse=True)
    sv, skin_f = sv[used], local.reshape(-1, 3)  # only the skin near the eye
    eye = face.parts[f"eye_{suffix}.outer"].mesh
    ev, ef = np.asarray(eye.vertices, dtype=np.float64), np.asarray(eye.faces, dtype=np.int64)
    th_in, th_out = _corner_angles(face, fr, suffix)
    # inset by inset_mm of arc at the corners' distance from the axis
    rad = []
    for nm in (f"eye_inner_corner_{suffix}", f"eye_outer_corner_{suffix}"):
        p = face.landmark(nm) - fr.centre
        rad.append(max(float(np.linalg.norm(p - (p @ fr.axis) * fr.axis)), 1.0))
    sgn = np.sign(th_out - th_in)
    a0, a1 = th_in + sgn * inset_mm / rad[0], th_out - sgn * inset_mm / rad[1]
    if sgn * (a1 - a0) <= 0:
        raise InputError(f"{where}: inset_mm = {inset_mm} leaves no lid between the corners")
    return _LidSetup(fr, sv, skin_f, _face_normals(sv, skin_f), ev, ef, _face_normals(ev, ef),
                     float(a0), float(a1))


def lid_station(face: Face, suffix: str, fraction: float, *, inset_mm: float = 1.0):
    """One cross-section of the lower lid margin at ``fraction`` (0 inner end, 1 outer end, by
    angle about the eye's axis): ``(margin, front, groove)``, each (3,) in world millimetres
    (see :class:`LidMargin`). Cheaper than :func:`lid_margin` when one point is needed."""
    key = ("lid_station", suffix, float(fraction), float(inset_mm))
    return face.memo(key, lambda: _lid_station(face, suffix, float(fraction), float(inset_mm)))


def _lid_station(face, suffix, fraction, inset_mm):
    su = _setup(face, suffix, inset_mm)
    th = su.theta0 + fraction * (su.theta1 - su.theta0)
    s = _station(su.skin_v, su.skin_f, su.skin_n, su.eye_v, su.eye_f, su.eye_n, su.frame, th,
                 f"the lower lid margin of eye_{suffix}")
    fr = su.frame
    world = lambda p: fr.centre + p[0] * s.e_r + p[1] * fr.axis
    return world(s.margin), world(s.front), world(s.groove)


def _lid_margin(face: Face, suffix: str, n: int, inset_mm: float) -> LidMargin:
    where = f"the lower lid margin of eye_{suffix}"
    su = _setup(face, suffix, inset_mm)
    fr = su.frame
    sv, skin_f, skin_n, ev, ef, eye_n = su.skin_v, su.skin_f, su.skin_n, su.eye_v, su.eye_f, su.eye_n
    thetas = np.linspace(su.theta0, su.theta1, n)
    st = []
    for th in thetas:
        try:
            st.append(_station(sv, skin_f, skin_n, ev, ef, eye_n, fr, th, where))
        except InputError:
            st.append(None)
    # near the corners the lid may not meet the eyeball: keep the longest run of good stations
    good = np.array([s is not None and s.lid_arm_max >= MIN_LID_ARM_MM - 1e-9
                     and np.linalg.norm(s.groove - s.margin) <= MAX_MARGIN_GROOVE_MM for s in st])
    runs, start = [], None
    for i, g in enumerate(np.r_[good, False]):
        if g and start is None:
            start = i
        elif not g and start is not None:
            runs.append((i - start, start, i))
            start = None
    if not runs or max(runs)[0] < max(4, n // 2):
        raise InputError(f"{where}: the lower lid does not meet the eyeball along most of its "
                         f"length ({int(good.sum())} of {n} cross-sections)")
    _, i0, i1 = max(runs)
    if i1 - i0 < n:
        log.debug("%s: %d of %d cross-sections kept", where, i1 - i0, n)
    st = tuple(st[i0:i1])
    n = len(st)
    out = LidMargin(fr, np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), st)
    margin = np.vstack([out.to_world(i, s.margin) for i, s in enumerate(st)])
    front = np.vstack([out.to_world(i, s.front) for i, s in enumerate(st)])
    groove = np.vstack([out.to_world(i, s.groove) for i, s in enumerate(st)])
    arc = _arc(margin)
    for a in (arc, margin, front, groove):
        a.setflags(write=False)
    return LidMargin(fr, arc, margin, front, groove, st)


# ------------------------------------------------------------------------------ the meniscus


@dataclass(frozen=True, eq=False)
class Meniscus:
    """One frame of a lower-lid tear meniscus.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Closed, manifold, outward-facing water shell (mm, ``process=False``). Vertex layout:
        ``n_stations`` rings of ``ring`` vertices (bottom: ``n_bottom`` wetted-boundary vertices
        from the eye contact through the groove to the lid contact, inside the surfaces; then
        the air surface's interior vertices from the lid contact back toward the eye contact),
        then the two cap centres.
    eye_contact, lid_contact : (n_stations, 3) float
        The contact lines on the eyeball and on the lid (on the surfaces).
    height_mm : (n_stations,) float
        The height at each station (the distance between the contact lines there).
    wet_points : (p, 3) float
        Points on the skin the water wets (the lid's top from the groove to past the margin).
    """

    mesh: trimesh.Trimesh
    eye_contact: np.ndarray
    lid_contact: np.ndarray
    height_mm: np.ndarray
    wet_points: np.ndarray
    n_bottom: int
    ring: int


def _profile(s: _Station, height: float, n_arm: int, where: str):
    """One station's wetted boundary (2-d, on the surfaces, (2 n_arm + 1, 2)), its in-plane
    normals toward the air, the surfaces' 3-d normals there, and the two contacts."""
    ce, cl = _arc(s.eye_chain), _arc(s.lid_chain)
    amax_l = s.lid_arm_max

    def contacts(a):
        al = min(a, amax_l)
        ae = a if a <= amax_l else a + (a - amax_l)  # past the lid's reach the eye arm grows
        return _at(s.eye_chain, ce, ae)[0], _at(s.lid_chain, cl, al)[0], ae, al

    def chord(a):
        te, tl, _, _ = contacts(a)
        return float(np.linalg.norm(te - tl))

    hi = ce[-1] + amax_l
    if chord(hi) < height:
        raise InputError(f"{where}: a meniscus {height:.2f} mm high does not fit this lid "
                         f"(at most {chord(hi):.2f} mm here)")
    lo = 0.0
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chord(mid) < height else (lo, mid)
    te, tl, ae, al = contacts(0.5 * (lo + hi))
    # wetted boundary: eye contact -> groove -> lid contact, by arc length
    se = np.linspace(ae, 0.0, n_arm, endpoint=False)
    sl = np.linspace(0.0, al, n_arm + 1)
    b_eye, b_lid = _at(s.eye_chain, ce, se), _at(s.lid_chain, cl, sl)
    bottom = np.vstack([b_eye, b_lid])
    n3 = np.vstack([s.eye_normals[np.clip(np.searchsorted(ce, se), 0, len(ce) - 1)],
                    s.lid_normals[np.clip(np.searchsorted(cl, sl), 0, len(cl) - 1)]])
    # in-plane normals of the boundary, toward the air (the side the Bezier is on)
    tan = np.gradient(bottom, axis=0)
    n2 = _unit(np.stack([tan[:, 1], -tan[:, 0]], axis=1))
    mid_air = 0.5 * (te + tl)
    if np.mean(np.einsum("kd,kd->k", mid_air - bottom, n2)) < 0:
        n2 = -n2
    return bottom, n2, n3, te, tl


def meniscus_mesh(face: Face, suffix: str, height_mm, *, bulge_mm: float = 0.0,
                  embed_depth_mm: float = 0.05, stations: int = 48, inset_mm: float = 1.0,
                  n_arm: int = 6, n_top: int = 10, where: str = "meniscus") -> Meniscus:
    """The lower-lid tear meniscus of eye ``suffix`` on ``face`` (module text).

    Parameters
    ----------
    face : Face
        The face at this frame (its skin and eyeball as moved by the expressions).
    suffix : {"l", "r"}
    height_mm : float
        The meniscus height (distance between its contact lines on the eyeball and the lid)
        along the middle of the lid, > 0; it tapers to :data:`END_TAPER` of that at the ends.
    bulge_mm : float
        0 (the default): the concave air surface of a meniscus at zero contact angle. More: a
        brimming pool whose contact lines are pinned while it keeps filling, so that its air
        surface bulges out convexly, by this sagitta (mm, beyond the chord between the contacts)
        along the middle of the lid, tapering with the height at the ends.
    embed_depth_mm : float
        How deep the wetted boundary lies inside the skin and the eyeball.
    stations, inset_mm : int, float
        Cross-sections along the lid, and how far from each eye corner the strip ends.
    n_arm, n_top : int
        Wetted-boundary vertices on each arm, and the air surface's interior vertices.

    Returns
    -------
    Meniscus

    Raises
    ------
    InputError
        No eyeball part on that side, a lid that does not meet the eyeball, or a height that
        does not fit the lid.
    """
    height = float(height_mm)
    if not np.isfinite(height) or height <= 0:
        raise InputError(f"{where}: the meniscus height must be > 0 mm, got {height_mm!r}")
    bulge = float(bulge_mm)
    if not np.isfinite(bulge) or bulge < 0 or bulge > MAX_POOL_BULGE_FRACTION * height:
        raise InputError(f"{where}: the pool's bulge must be in [0, {MAX_POOL_BULGE_FRACTION:g} x the "
                         f"height = {MAX_POOL_BULGE_FRACTION * height:.2f}] mm, got {bulge_mm!r}")
    lm = lid_margin(face, suffix, stations=stations, inset_mm=inset_mm)
    fr = lm.frame
    n = len(lm.stations)
    L = lm.arc_mm[-1]
    ends = np.minimum(lm.arc_mm, L - lm.arc_mm)
    heights = height * (END_TAPER + (1.0 - END_TAPER) * _smoothstep(ends / TAPER_MM))
    rings, eye_c, lid_c, wet = [], [], [], []
    for i, s in enumerate(lm.stations):
        bottom, n2, n3, te, tl = _profile(s, heights[i], n_arm, where)
        n2w = n2[:, :1] * s.e_r + n2[:, 1:] * fr.axis  # (k, 3) in-plane normal toward the air
        cos = np.abs(np.einsum("kd,kd->k", n2w, n3))
        push = embed_depth_mm / np.clip(cos, 0.7, 1.0)
        bottom_w = lm.to_world(i, bottom) - push[:, None] * n2w
        # the air surface: rational quadratic Bezier from the lid contact to the eye contact
        K = _control_point(te, tl, s)
        a, b = te - K, tl - K
        beta = np.arccos(np.clip(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300), -1, 1))
        w = float(np.clip(np.sin(beta / 2), 0.2, 0.98))
        tau = np.linspace(0.0, 1.0, n_top + 2)[1:-1, None]
        b0, b1, b2 = (1 - tau) ** 2, 2 * w * tau * (1 - tau), tau ** 2
        top = (b0 * tl + b1 * K + b2 * te) / (b0 + b1 + b2)
        if bulge > 0:
            # a brimming pool: the concave surface lifted out, away from the groove, by a
            # parabola in tau, so that its middle lies ``sag`` out of the chord between the
            # contacts (r: blends from the concave surface over the first BULGE_BLEND_MM). Lifted
            # from the concave surface rather than drawn from the chord: where an arm is long
            # the chord cuts through the convex eyeball.
            chord_d = te - tl
            out = _unit(np.array([chord_d[1], -chord_d[0]]))
            if out @ (s.groove - 0.5 * (te + tl)) > 0:
                out = -out
            sag = bulge * heights[i] / height
            r = min(sag / BULGE_BLEND_MM, 1.0)
            mid = (0.25 * tl + 0.5 * w * K + 0.25 * te) / (0.5 + 0.5 * w)
            depth = float((mid - 0.5 * (te + tl)) @ out)  # < 0: the concave surface's sagitta
            shape = 4.0 * tau * (1.0 - tau)
            # where a wall runs on past a contact over the pool (a narrow groove near the eye
            # corners), the lift stops at half the clearance to it
            walls = np.concatenate([np.stack([c[:-1], c[1:]], axis=1)
                                    for c in (s.eye_chain, s.lid_chain)])
            clear, _ = _cast_each(top, out, walls)
            lift = min(r * (sag - depth), float(np.min(0.5 * clear / shape[:, 0])))
            top = top + lift * shape * out
        rings.append(np.vstack([bottom_w, lm.to_world(i, top)]))
        eye_c.append(lm.to_world(i, te)[0])
        lid_c.append(lm.to_world(i, tl)[0])
        # the wetted skin: the lid's top from the groove over the margin, down to its front
        cl = _arc(s.lid_chain)
        f = np.linspace(0.0, 1.0, 6)[:, None]
        wet.append(lm.to_world(i, np.vstack([s.lid_chain[cl <= s.lid_arm_max + 1e-9],
                                             s.margin + f * (s.front - s.margin)])))
    ring = len(rings[0])
    V = np.vstack(rings + [rings[0].mean(axis=0), rings[-1].mean(axis=0)])
    faces = _sweep_faces(n, ring)
    mesh = trimesh.Trimesh(vertices=V, faces=faces, process=False)
    if mesh.volume < 0:
        mesh = trimesh.Trimesh(vertices=V, faces=faces[:, ::-1], process=False)
    if not np.isfinite(V).all():
        raise FxgenError("internal: the tear meniscus has non-finite vertices")
    return Meniscus(mesh, np.array(eye_c), np.array(lid_c),
                    np.linalg.norm(np.array(eye_c) - np.array(lid_c), axis=1),
                    np.vstack(wet), 2 * n_arm + 1, ring)


def _control_point(te, tl, s: _Station):
    """Where the walls' tangent lines at the contacts meet (the groove when they do not meet on
    the air side, are nearly parallel, or meet far off)."""
    def toward_groove(chain, p):
        # one-sided, from the contact back toward the groove (where the chains start), so a
        # bend of the wall beyond the contact does not tilt it
        j = int(np.argmin(np.linalg.norm(chain - p, axis=1)))
        back = chain[:j + 1][np.linalg.norm(chain[:j + 1] - p, axis=1) >= 0.5 * TANGENT_SPAN_MM]
        if not len(back):
            return _unit(chain[0] - p)
        k = int(np.argmin(np.abs(np.linalg.norm(back - p, axis=1) - TANGENT_SPAN_MM)))
        return _unit(back[k] - p)

    te_t, tl_t = toward_groove(s.eye_chain, te), toward_groove(s.lid_chain, tl)
    A = np.stack([te_t, -tl_t], axis=1)  # te + x te_t = tl + y tl_t
    if abs(np.linalg.det(A)) > 1e-6:
        x, y = np.linalg.solve(A, tl - te)
        K = te + x * te_t
        if x > 0 and y > 0 and np.linalg.norm(K - s.groove) < 2.0 * np.linalg.norm(te - tl):
            return K
    return s.groove


def _sweep_faces(n: int, ring: int) -> np.ndarray:
    i = np.arange(n - 1)[:, None]
    j = np.arange(ring)[None, :]
    jn = (j + 1) % ring
    a, b = i * ring + j, i * ring + jn
    c, d = (i + 1) * ring + j, (i + 1) * ring + jn
    side = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                           np.stack([a, d, c], -1).reshape(-1, 3)])
    c0, c1 = n * ring, n * ring + 1
    jj = np.arange(ring)
    cap0 = np.stack([np.full(ring, c0), (jj + 1) % ring, jj], axis=1)
    cap1 = np.stack([np.full(ring, c1), (n - 1) * ring + jj, (n - 1) * ring + (jj + 1) % ring], axis=1)
    return np.concatenate([side, cap0, cap1]).astype(np.int64)


# ------------------------------------------------------------------------------ the pool


def pool_wetness(face: Face, wet_points: np.ndarray, fade_mm: float) -> np.ndarray:
    """(n_skin,) float32: 1 within :data:`WET_CORE_MM` of the points the water wets, falling
    with a smoothstep to 0 over ``fade_mm`` beyond."""
    from scipy.spatial import cKDTree

    verts = np.asarray(face.skin.vertices, dtype=np.float64)
    out = np.zeros(len(verts), dtype=np.float32)
    reach = WET_CORE_MM + fade_mm
    lo, hi = wet_points.min(axis=0) - reach, wet_points.max(axis=0) + reach
    near = np.flatnonzero(np.all((verts >= lo) & (verts <= hi), axis=1))
    if len(near):
        d, _ = cKDTree(wet_points).query(verts[near])
        out[near] = (1.0 - _smoothstep((d - WET_CORE_MM) / fade_mm)).astype(np.float32)
    return out


def pool_tear(face: Face, spec, time: float) -> tuple[Meniscus, np.ndarray]:
    """One frame of a ``pool`` tear (:class:`fxgen.spec.tear.PoolTear`): its meniscus at
    ``spec.height_at(time)`` on ``face`` and the skin's wetness.

    Raises
    ------
    InputError
        The face has no eyeball or lid margin on that side, or the meniscus does not fit.
    """
    if spec.kind != "pool":
        raise InputError(f"kind: pool_tear needs a 'pool' tear spec, got {spec.kind!r}")
    where = f"tear {spec.label!r}"
    if not has_lid_margin(face, spec.suffix):
        raise InputError(f"{where}: a pool needs a face with eyeballs and lids that wrap them "
                         f"(the scan-based head, face model 'ict'); this face ({face.source}) "
                         f"has no eye_{spec.suffix}.outer and lacrimal_{spec.suffix} parts")
    men = meniscus_mesh(face, spec.suffix, spec.height_at(time), bulge_mm=spec.bulge_at(time),
                        embed_depth_mm=spec.embed_depth_mm,
                        stations=spec.stations, inset_mm=spec.inset_mm, where=where)
    return men, pool_wetness(face, men.wet_points, spec.wet_fade_mm)
