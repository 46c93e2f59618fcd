"""The built-in procedural human head: a sculpted signed-distance field, meshed and refined.

Construction: a signed distance field made of smooth unions / subtractions of ellipsoids,
capsules, cones and a few sculpted fields (eyelid shell with an almond aperture, ear
height-field with helix, antihelix, concha, tragus and lobule, lips with a cupid's bow,
philtrum, nasolabial folds) is sampled on a narrow band of a graded grid (1.2 mm over the
face and ears, 1.9 mm over the top and back of the cranium and the neck), polygonised by
marching cubes, and every vertex is moved onto the exact zero set by Newton steps along the
field's gradient (bisection where Newton stalls on a crease; no terracing). Bilateral
features use a smooth |x| so that the field has no kink on the midline. Wrinkle regions
(:data:`FINE_REGIONS`) are then refined by conforming edge splits until no edge there is
longer than :data:`FINE_EDGE_MM`, each new vertex projected onto the surface too. The eyeballs
are separate closed meshes of revolution (:class:`~fxgen.face.model.Part`).

Millimetres, +y up, the face looking along +z, the subject's left at +x. The centre of the
cranium sits near the origin; the chin is near y = -120, the vertex near y = +110 and the
nose tip near z = +100.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fxgen.constants import DEFAULT_SKIN_TONE
from fxgen.face import _sdf as S
from fxgen.spec.face import PROCEDURAL_GEOMETRY_VERSION, SHAPE_PARAMETERS, check_shape_parameters

EYE_RADIUS = 12.0  # eyeball (sclera sphere) radius
CORNEA_RADIUS = 7.8  # radius of curvature of the cornea
IRIS_RADIUS = 5.8  # visible iris radius (limbus)
PUPIL_RADIUS = 1.8
#: The palpebral aperture in angles about the eyeball centre (radians): the medial and lateral
#: canthus azimuths, the upper / lower lid margin elevations at the centre and the canthal tilt.
_APERTURE = {"a_med": -1.35, "a_lat": 1.25, "up": 0.36, "low": 0.44, "tilt": 0.06}


@dataclass
class _Anatomy:
    """Every point and size the construction uses, derived from the shape parameters."""

    p: dict

    def __getattr__(self, name):
        try:
            return self.__dict__["p"][name]
        except KeyError:
            raise AttributeError(name) from None


def _anatomy(v: dict) -> _Anatomy:
    """Derive the construction's anatomy from parameter values ``v``."""
    a = {}
    a.update(v)
    ipd = v["eye_spacing"]
    # eyes
    eye_y = -8.0
    cornea_apex_z = 66.0
    # cornea centre offset along the axis so that cornea meets the sclera at the limbus
    hs = np.sqrt(EYE_RADIUS**2 - IRIS_RADIUS**2)
    hc = np.sqrt(CORNEA_RADIUS**2 - IRIS_RADIUS**2)
    a["cornea_off"] = hs - hc
    a["cornea_apex_off"] = hs - hc + CORNEA_RADIUS
    eye_z = cornea_apex_z - a["cornea_apex_off"]
    a["eye_c"] = np.array([ipd / 2.0, eye_y, eye_z])  # left eye (x > 0)
    # brow / nasion
    a["brow_y"] = 8.0 + v["brow_height"]
    a["nasion"] = np.array([0.0, 0.0 + 0.5 * v["brow_height"], 76.0])
    # nose
    L = v["nose_length"]
    a["subnasale"] = np.array([0.0, a["nasion"][1] - L, 82.0])
    tip_y = a["nasion"][1] - 0.84 * L
    a["nose_tip"] = np.array([0.0, tip_y, a["subnasale"][2] + v["nose_projection"]])
    # mouth
    a["stomion"] = np.array([0.0, a["subnasale"][1] - 20.0, 81.0])
    # chin
    a["menton_y"] = a["stomion"][1] - 24.0 - v["chin_length"]
    a["mouth_half_width"] = 25.0
    return _Anatomy(a)


def _box(c, r):
    c = np.asarray(c, float)
    r = np.asarray(r, float)
    return c - r, c + r


def _sub(P, box, d, fn, mirror=True):
    """Apply ``fn(d_subset, x, y, z)`` to the points of ``P`` inside the AABB ``box``.

    With ``mirror`` the box is tested against |x| (bilateral features).
    """
    lo, hi = box
    x = np.abs(P[:, 0]) if mirror else P[:, 0]
    m = (x >= lo[0]) & (x <= hi[0])
    m &= (P[:, 1] >= lo[1]) & (P[:, 1] <= hi[1])
    m &= (P[:, 2] >= lo[2]) & (P[:, 2] <= hi[2])
    idx = np.flatnonzero(m)
    if idx.size:
        q = P[idx]
        d[idx] = fn(d[idx], q[:, 0], q[:, 1], q[:, 2])
    return d


def _sabs(x, k=1.5):
    """A smooth |x| (C-infinity, within k^2 / 2|x| of |x| away from the midline)."""
    return np.sqrt(x * x + k * k)


def _seg2(px, py, a, b):
    """Distance in a plane from points (px, py) to the segment a-b, and the segment parameter."""
    bx, by = b[0] - a[0], b[1] - a[1]
    t = np.clip(((px - a[0]) * bx + (py - a[1]) * by) / (bx * bx + by * by), 0.0, 1.0)
    return np.hypot(px - a[0] - t * bx, py - a[1] - t * by), t


def _bump(r2):
    """A compact C2 bump of the squared radius: (1 - r^2)^3 inside the unit ball, 0 outside."""
    return np.clip(1.0 - r2, 0.0, None) ** 3


def head_sdf(A: _Anatomy, P):
    """Signed distance (approximate, mm) of the skin at points ``P`` (N, 3); negative inside."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    X = _sabs(x)
    fw = A.face_width / 136.0  # bizygomatic scale
    jw = A.jaw_width / 108.0
    ec = A.eye_c
    my = A.menton_y
    st = A.stomion
    by = A.brow_y
    cf = A.cheek_fullness
    # ---------------- cranium: an ovoid, widest at the parietal eminences, squarer in plan
    cc = np.array([0.0, 35.0, -18.0])
    cz = 97.0 * A.head_length / 195.0
    w = (z - cc[2]) / cz
    # the vault is rounder above, fuller down toward the ears below the centre
    v = (y - cc[1]) / (92.5 - 17.5 * np.tanh((y - cc[1]) / 30.0))
    # wider behind and above the ears, narrower toward the forehead and the skull base
    sx = 75.0 * (1.0 - 0.03 * w - 0.05 * w * w) * (1.0 + 0.02 * np.exp(-((v - 0.1) / 0.45) ** 2))
    u = x / sx
    q = (np.abs(u) ** 2.4 + np.abs(w) ** 2.4) ** (1.0 / 2.4)
    d = (np.sqrt(q * q + v * v) - 1.0) * 82.0
    # ---------------- neck: set back under the skull, leaning forward, with a waist
    ncz = -22.0 + 0.2 * (y + 130.0)
    nsx = 47.0 + 6.0 / (1.0 + np.exp((y + 165.0) / 12.0)) - 2.0 * np.exp(-(((y + 125.0) / 35.0) ** 2))
    neck = (np.sqrt((x / nsx) ** 2 + ((z - ncz) / 56.0) ** 2) - 1.0) * 52.0
    neck = S.smax(neck, y + 45.0, 12.0)
    d = S.smin(d, neck, 16.0)
    # sternocleidomastoids: from behind the ear down to the sternal notch
    scm = S.capsule(X, y, z, (46.0, -48.0, -20.0), (12.0, -215.0, 42.0), 8.0)
    d = S.smin(d, scm, 10.0)
    # ---------------- the face mass: maxilla, mandible, chin and the mouth's muzzle, blended
    # broadly among themselves and then more tightly onto the head and neck so that the
    # jawline stands off the neck (the submandibular shadow)
    mid = S.ellipsoid(x, y, z, (0.0, -30.0, 18.0), (55.0 * fw, 40.0, 58.0))
    low = S.ellipsoid(x, y, z, (0.0, -60.0, 14.0), (0.5 * (52.0 * fw + 52.0 * jw), 44.0, 60.0 + 3.0 * cf))
    fm = S.smin(mid, low, 14.0)
    gx = 54.0 * jw - 7.0
    gon = (gx, -88.0, -6.0)
    ramus = S.capsule(X, y, z, (gx - 3.0, -30.0, -4.0), gon, 7.0)
    body = S.capsule(X, y, z, gon, (15.0, my + 9.0, 62.0), 7.0)
    mas = S.ellipsoid(X, y, z, (gx - 2.5, -58.0, 8.0), (9.0, 30.0, 22.0))
    par = S.ellipsoid(X, y, z, (56.0 * fw - 7.0, -36.0, 14.0), (8.0, 18.0, 24.0))
    mas = S.smin(mas, par, 10.0)
    jaw = S.smin(S.smin(ramus, body, 6.0), mas, 10.0)
    fm = S.smin(fm, jaw, 12.0)
    # buccal fullness in front of the masseter: rounds the lower cheek into the jaw
    bucc = S.ellipsoid(X, y, z, (37.0 * fw, -60.0, 36.0), (12.0, 17.0, 18.0 + 3.0 * cf), S.rot_y(-45))
    fm = S.smin(fm, bucc, 14.0)
    chin = S.ellipsoid(x, y, z, (0.0, my + 13.0, 65.5), (19.0, 13.0, 14.5))
    fm = S.smin(fm, chin, 10.0)
    muz = S.ellipsoid(x, y, z, (0.0, st[1] + 3.0, 56.0), (29.0, 24.0, 24.5))
    fm = S.smin(fm, muz, 10.0)
    d = S.smin(d, fm, 7.0)
    # floor of the mouth: fills the space between the jaw's two halves above the throat
    sub = S.ellipsoid(x, y, z, (0.0, my + 9.0, 28.0), (36.0 * jw, 10.0, 38.0))
    d = S.smin(d, sub, 8.0)
    d = S.smax(d, -(y + 200.0), 2.0)  # the neck cut, a flat cap

    def face_sides(d, x, y, z):
        X = _sabs(x)
        # temples: a gentle hollow behind the lateral orbital rim
        d = d + 2.2 * S.gauss(X, y, z, (56.0, 18.0, 42.0), (9.0, 14.0, 13.0))
        zyg = S.ellipsoid(X, y, z, (49.0 * fw, -19.0, 36.0), (14.0, 13.0, 20.0), S.rot_y(-35))
        d = S.smin(d, zyg, 16.0)
        arch = S.capsule(X, y, z, (60.0 * fw, -17.0, 22.0), (62.0 * fw, -19.0, 0.0), 4.0)
        d = S.smin(d, arch, 18.0)
        cheek = S.ellipsoid(X, y, z, (33.0 * fw, -38.0, 55.0), (18.0, 16.0, 12.0 + 5.0 * cf))
        d = S.smin(d, cheek, 13.0)
        # the hollow below the cheekbone, in front of the masseter
        d = d + (0.3 + 1.0 * (1.0 - cf)) * S.gauss(X, y, z, (44.0 * fw, -52.0, 44.0), (9.0, 10.0, 14.0))
        # orbits, brow ridge, glabella, nasion
        orb = S.ellipsoid(X, y, z, (ec[0], ec[1] + 2.0, ec[2] + 12.5), (19.0, 15.0, 10.0))
        d = S.smax(d, -orb, 7.0)
        brow = S.ellipsoid(X, y, z, (ec[0] - 4.0, by - 1.0, ec[2] + 11.0), (20.0, 7.0, 8.0), S.rot_z(6))
        d = S.smin(d, brow, 12.0)
        d = d - 1.6 * S.gauss(X, y, z, (17.0, by + 1.0, 72.0), (11.0, 6.0, 9.0))
        d = d - 1.2 * S.gauss(x, y, z, (0.0, by - 1.0, 77.0), (8.0, 7.0, 8.0))
        d = d + 1.2 * S.gauss(x, y, z, (0.0, A.nasion[1] - 1.0, 76.0), (7.0, 5.0, 8.0))
        # nasolabial fold: a soft groove from the ala to beside the mouth corner, full lateral
        a0 = (16.0 * nw + 2.0, tp[1] - 4.0)
        a1 = (A.mouth_half_width + 6.0, st[1] - 6.0)
        dist, t = _seg2(X, y, a0, a1)
        side = (X - a0[0]) * (a1[1] - a0[1]) - (y - a0[1]) * (a1[0] - a0[0])
        side = side / np.hypot(a1[0] - a0[0], a1[1] - a0[1])  # < 0 lateral of the line
        zenv = np.exp(-(((z - 70.0) / 16.0) ** 2))
        along = np.sin(np.pi * t) ** 2
        d = d + zenv * along * (0.9 * np.exp(-((dist / 2.2) ** 2))
                                - (0.8 + 0.8 * cf) * np.exp(-(((side + 6.0) / 5.0) ** 2)))
        return d

    nw = A.nose_width / 34.0
    tp = A.nose_tip
    d = _sub(P, _box((0, -40, 40), (95, 100, 80)), d, face_sides)

    def eyes(d, x, y, z):
        X = np.abs(x)
        qx, qy, qz = X - ec[0], y - ec[1], z - ec[2]
        shell = S.ellipsoid_local(qx + 1.0, qy + 0.3, qz + 0.3, (15.2, 14.0, 14.3))
        shell = S.smin(
            shell, S.sphere(qx, qy, qz, (0.0, 0.0, A.cornea_off), CORNEA_RADIUS + 2.0), 2.0
        )
        d = S.smin(d, shell, 3.0)
        r = np.sqrt(qx * qx + qy * qy + qz * qz)
        az = np.arctan2(qx, qz)
        el = np.arctan2(qy, np.sqrt(qx * qx + qz * qz))
        a_med, a_lat = _APERTURE["a_med"], _APERTURE["a_lat"]
        s = (az - 0.5 * (a_lat + a_med)) / (0.5 * (a_lat - a_med))
        s2 = np.clip(1.0 - s * s, 0.0, 1.0)
        sk = s + 0.18 * s2  # the upper lid's peak sits medial of centre
        e_up = _APERTURE["up"] * np.clip(1.0 - sk * sk, 0.0, 1.0) ** 0.62
        sl = s - 0.15 * s2
        e_lo = -_APERTURE["low"] * np.clip(1.0 - sl * sl, 0.0, 1.0) ** 0.75
        e_c = _APERTURE["tilt"] * s
        m = np.maximum(el - (e_c + e_up), (e_c + e_lo) - el)
        m = m + np.maximum(np.abs(s) - 1.0, 0.0) * 0.5
        cut = np.maximum(m * r, r - 19.0)
        d = S.smax(d, -cut, 0.6)
        cav = S.smin(
            S.sphere(qx, qy, qz, (0.0, 0.0, 0.0), EYE_RADIUS - 0.1),
            S.sphere(qx, qy, qz, (0.0, 0.0, A.cornea_off), CORNEA_RADIUS - 0.1),
            0.5,
        )
        return S.smax(d, -cav, 0.4)

    d = _sub(P, _box(ec, (24, 24, 24)), d, eyes)

    nz = A.nasion
    sn = A.subnasale

    def nose(d, x, y, z):
        X = _sabs(x, 1.0)
        # dorsum: a broad bridge, narrower at the root
        dors = S.round_cone(
            x * 0.78, y, z, (0.0, nz[1] - 3.0, nz[2] - 4.5), (0.0, tp[1] + 7.0, tp[2] - 6.0), 4.0, 5.0
        )
        d = S.smin(d, dors, 5.0)
        side = S.ellipsoid(
            x, y, z, (0.0, 0.5 * (nz[1] + sn[1]) - 5.0, nz[2] - 12.0),
            (12.0 * nw, 0.5 * (nz[1] - sn[1]), 11.0),
        )
        d = S.smin(d, side, 6.0)
        # the lower nose: tip lobule, alae and columella blended with each other first, then
        # set onto the face with a tight blend (the alar crease)
        lob = S.ellipsoid(x, y, z, (0.0, tp[1] + 0.5, tp[2] - 7.0), (9.0 * nw, 6.8, 7.0))
        # the alae as one broad wing across the nose base (its sides are the alar wings)
        ala = S.ellipsoid(x, y, z, (0.0, tp[1] - 5.0, tp[2] - 16.0), (18.5 * nw, 5.4, 9.5))
        low = S.smin(lob, ala, 5.0)
        col = S.capsule(
            x * 1.5, y, z, (0.0, tp[1] - 4.5, tp[2] - 5.0), (0.0, sn[1] + 1.5, sn[2] + 0.5), 3.3
        )
        low = S.smin(low, col, 2.0)
        d = S.smin(d, low, 2.2)
        # two faint domes at the tip; a shallow supra-alar groove above the ala
        d = d - 0.2 * S.gauss(X, y, z, (3.4, tp[1] + 0.5, tp[2] - 0.5), (2.6, 3.0, 3.0))
        d = d + 0.35 * S.gauss(X, y, z, (10.0 * nw, tp[1] - 1.0, tp[2] - 10.0), (2.5, 2.5, 3.0))
        nos = S.ellipsoid(
            X, y, z, (6.4 * nw, tp[1] - 8.6, tp[2] - 11.5), (2.5 * nw, 2.2, 4.6), S.rot_y(-14)
        )
        return S.smax(d, -nos, 0.8)

    d = _sub(P, _box((0, 0.5 * (nz[1] + sn[1]), 80), (34, 42, 34)), d, nose)

    lf = A.lip_fullness
    mw = A.mouth_half_width

    def lips(d, x, y, z):
        X = _sabs(x, 1.0)
        zb = z + X * X / 60.0  # bend the lips around the dental arch
        # philtrum: two soft columns with a shallow groove between them
        yy = (y - 0.5 * (sn[1] + st[1] + 8.0)) / (0.5 * (sn[1] - st[1] - 6.0))
        env = _bump(yy * yy)
        colx = 4.0 + 1.2 * (1.0 - yy)
        d = d + env * (0.55 * np.exp(-((x / 2.0) ** 2)) - 0.55 * np.exp(-(((X - colx) / 1.8) ** 2)))
        # upper lip vermilion: border with a cupid's bow (peaks either side of the midline)
        bow = np.exp(-(((X - 5.0) / 3.2) ** 2)) - 0.5 * np.exp(-((x / 2.2) ** 2))
        taper = np.sqrt(np.clip(1.0 - (X / (mw + 1.0)) ** 2, 0.0, 1.0) + 0.003)
        ay = 3.5 * taper + 0.3
        up = S.ellipsoid_local(X * (5.5 / mw), (y - (st[1] + 0.4 + ay + 0.5 * bow)) / ay * 4.0,
                               zb - (st[2] - 2.5), (5.5, 4.0, 6.5 + 1.8 * lf))
        d = S.smin(d, up, 0.9)
        # lower lip: fuller and rounder, a little behind the upper
        tl = np.sqrt(np.clip(1.0 - (X / (mw - 1.0)) ** 2, 0.0, 1.0) + 0.003)
        al = 4.8 * tl + 0.3
        lo = S.ellipsoid_local(X * (5.5 / (mw - 1.0)), (y - (st[1] - 0.3 - al)) / al * 5.0,
                               zb - (st[2] - 3.8), (5.5, 5.0, 7.4 + 2.0 * lf))
        d = S.smin(d, lo, 1.0)
        # the line between the lips: a groove where they meet
        d = d + 0.6 * _bump((X / (mw - 1.0)) ** 2) * np.exp(-(((y - st[1]) / 0.9) ** 2)) * np.exp(
            -(((zb - st[2] - 2.0) / 5.0) ** 2))
        # modiolus: the mouth corners sit a little in; the mentolabial sulcus under the lower lip
        d = d + 1.6 * S.gauss(X, y, z, (mw + 1.0, st[1], st[2] - 12.0), (4.0, 5.0, 8.0))
        d = d + 3.2 * S.gauss(x, y, z, (0.0, st[1] - 14.0, 77.0), (14.0, 4.0, 9.0))
        return d

    d = _sub(P, _box((0, st[1], 75), (40, 26, 28)), d, lips)

    def ears(d, x, y, z):
        X = np.abs(x)
        # ear frame: a along its long axis (up, leaning back 15 deg), b across (+ forward),
        # the ear's plane hinged at its root and turned out by 20 deg behind
        yc, zr, xr = -21.0, -8.0, 64.0
        c15, s15 = np.cos(np.radians(15)), np.sin(np.radians(15))
        a = c15 * (y - yc) - s15 * (z - zr)
        b = s15 * (y - yc) + c15 * (z - zr)
        cp, sp = np.cos(np.radians(22)), np.sin(np.radians(22))
        dX = X - xr
        n = cp * dX + sp * b
        bb = cp * b - sp * dX
        # outline: an egg, broader at the top, centred behind the root
        bc = bb + 16.5
        wid = 15.5 + 2.5 * np.tanh(a / 15.0)
        o2 = np.sqrt((a / 30.0) ** 2 + (bc / wid) ** 2)
        rim = 1.0 - o2
        # front-surface height above the plane
        h = 2.0
        up = 0.5 * (1.0 + np.tanh((a + 0.35 * bb + 6.0) / 3.0))  # the helix runs from the crus up and back
        h = h + 3.2 * up * np.exp(-(((rim - 0.07) / 0.055) ** 2))  # helix rim
        h = h - 1.4 * up * np.exp(-(((rim - 0.19) / 0.06) ** 2))   # scapha
        da, _ = _seg2(a, bb, (-12.0, -19.0), (8.0, -22.0))  # antihelix stem
        db_, _ = _seg2(a, bb, (8.0, -22.0), (19.0, -18.0))  # superior crus
        dc, _ = _seg2(a, bb, (8.0, -22.0), (12.0, -9.0))    # inferior crus
        ah = np.exp(-((da / 2.6) ** 2)) + np.exp(-((db_ / 2.2) ** 2)) + 0.8 * np.exp(-((dc / 2.0) ** 2))
        h = h + 2.6 * np.minimum(ah, 1.2)
        # tragus and antitragus either side of the intertragic notch, and the lobule
        h = h + 4.2 * np.exp(-((a + 7.0) / 5.0) ** 2 - ((bb + 1.5) / 2.6) ** 2)
        h = h + 2.8 * np.exp(-((a + 15.0) / 3.5) ** 2 - ((bb + 17.0) / 3.5) ** 2)
        lob = np.exp(-((a + 22.0) / 6.0) ** 2 - ((bb + 13.0) / 7.0) ** 2)
        h = h + 1.2 * lob
        back = -2.4 - 1.8 * lob
        ear = S.smax(S.smax((o2 - 1.0) * 15.0, n - h, 2.0), back - n, 1.5)
        d = S.smin(d, ear, 2.5)
        # the concha bowl in front of the antihelix, deepest toward the canal
        con = S.ellipsoid(a, bb, n, (-3.5, -8.0, 1.0), (8.5, 7.0, 5.5))
        return S.smax(d, -con, 2.5)

    d = _sub(P, _box((72, -20, -24), (26, 42, 36)), d, ears)
    return d


def _revolve(profile, n_seg=96):
    """Closed mesh of revolution about the local +z axis from a profile of (r, z) points.

    The profile starts and ends on the axis (r = 0), which become the two poles.
    Returns (vertices, faces) in local coordinates, wound outward.
    """
    prof = np.asarray(profile, dtype=float)
    assert prof[0, 0] == 0.0 and prof[-1, 0] == 0.0
    ring = prof[1:-1]
    nr = len(ring)
    th = np.linspace(0.0, 2.0 * np.pi, n_seg, endpoint=False)
    ct, st = np.cos(th), np.sin(th)
    verts = [np.array([[0.0, 0.0, prof[0, 1]]])]
    for r, zz in ring:
        verts.append(np.stack([r * ct, r * st, np.full(n_seg, zz)], axis=1))
    verts.append(np.array([[0.0, 0.0, prof[-1, 1]]]))
    V = np.concatenate(verts)
    F = []
    j = np.arange(n_seg)
    jn = (j + 1) % n_seg
    top, bot = 0, len(V) - 1
    F.append(np.stack([np.full(n_seg, top), 1 + j, 1 + jn], 1))
    for i in range(nr - 1):
        a0, b0 = 1 + i * n_seg, 1 + (i + 1) * n_seg
        F.append(np.stack([a0 + j, b0 + j, b0 + jn], 1))
        F.append(np.stack([a0 + j, b0 + jn, a0 + jn], 1))
    last = 1 + (nr - 1) * n_seg
    F.append(np.stack([last + j, np.full(n_seg, bot), last + jn], 1))
    F = np.concatenate(F).astype(np.int64)
    # orient outward
    tri = V[F]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if vol < 0:
        F = F[:, ::-1].copy()
    return V, F


def _eye_profiles(A):
    """(r, z) profiles, local to the eye centre, of the sclera, iris, pupil and cornea.

    The iris sits in a shallow well of the sclera and rises to meet the well's rim at the
    limbus; the cornea's back follows the iris (and pupil) front a hair in front of it, so
    through the cornea the iris meets the sclera with no visible wall or gap.
    """
    R, Rc, Ri, Rp = EYE_RADIUS, CORNEA_RADIUS, IRIS_RADIUS, PUPIL_RADIUS
    co = A.cornea_off
    z_limbus = np.sqrt(R * R - Ri * Ri)
    well_r = Ri + 0.03
    z_rim = np.sqrt(R * R - well_r * well_r)  # where the well's wall meets the sphere
    z_well = z_limbus - 1.6
    # sclera: sphere with a shallow well behind the limbus holding the iris
    ang0 = np.arcsin(well_r / R)
    angs = np.linspace(ang0, np.pi, 60)
    sc = [(0.0, z_well), (well_r * 0.5, z_well), (well_r, z_well)]
    sc += [(R * np.sin(a), R * np.cos(a)) for a in angs]
    sc[-1] = (0.0, -R)
    # iris: a shallow cone rising toward the limbus (front), flat back
    i0 = z_well + 0.30
    rise = (z_rim - 0.03) - i0

    def iris_front(r):
        return i0 + rise * (r / Ri) ** 2.5

    rs = np.linspace(0.0, Ri, 24)[1:]
    ir = [(0.0, i0)] + [(r_, iris_front(r_)) for r_ in rs]
    iris_back = z_well + 0.05
    ir += [(Ri, iris_back), (0.0, iris_back)]
    # pupil: a thin black disc just in front of the iris centre
    pz = z_well + 0.35
    pu = [(0.0, pz + 0.12), (Rp, pz + 0.12), (Rp, pz - 0.15), (0.0, pz - 0.15)]
    # cornea: the corneal cap in front of the limbus; its back follows the iris and pupil
    gap = 0.03
    rc_edge = Ri - 0.01
    z_edge = co + np.sqrt(Rc * Rc - rc_edge * rc_edge)
    angs_c = np.linspace(0.0, np.arcsin(rc_edge / Rc), 24)
    cor = [(Rc * np.sin(a), co + Rc * np.cos(a)) for a in angs_c]
    cor[0] = (0.0, co + Rc)
    back = [(r_, iris_front(r_) + gap) for r_ in np.linspace(rc_edge, Rp + 0.15, 20)]
    top = max(pz + 0.12, iris_front(Rp + 0.15)) + gap
    back += [(Rp + 0.05, top), (0.0, top)]
    assert all(zb < z_edge for _, zb in back)
    cor += back
    return {"sclera": sc, "iris": ir, "pupil": pu, "cornea": cor}


# ----------------------------------------------------------------------------- meshing

_BOUNDS = (np.array([-96.0, -202.0, -126.0]), np.array([96.0, 124.0, 118.0]))
_TETRA = np.array([[1, -1, -1], [-1, -1, 1], [-1, 1, -1], [1, 1, 1]], dtype=np.float64)


def _value_grad(A, V, eps=0.01):
    """SDF value and gradient at ``V`` from four tetrahedral samples."""
    n = len(V)
    Q = (V[None, :, :] + eps * _TETRA[:, None, :]).reshape(-1, 3)
    f = head_sdf(A, Q).reshape(4, n)
    val = f.mean(axis=0)
    grad = np.einsum("kn,kc->nc", f, _TETRA) / (4.0 * eps)
    return val, grad


def _bisect_onto(A, V, reach=0.6, n=49):
    """Move points onto the zero set by bisection along their gradient line: the sign change
    nearest each point within ``reach`` mm is bracketed and halved 40 times (points with no
    sign change in reach stay where they are)."""
    V = np.array(V, dtype=np.float64)
    val, g = _value_grad(A, V)
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    t = np.linspace(-reach, reach, n)
    Q = V[:, None, :] + t[None, :, None] * g[:, None, :]
    f = head_sdf(A, Q.reshape(-1, 3)).reshape(len(V), n)
    ch = np.signbit(f[:, :-1]) != np.signbit(f[:, 1:])
    mid = 0.5 * (t[:-1] + t[1:])
    score = np.where(ch, np.abs(mid)[None, :], np.inf)
    k = np.argmin(score, axis=1)
    ok = np.isfinite(score[np.arange(len(V)), k])
    a, b = t[k], t[k + 1]
    sa = np.signbit(f[np.arange(len(V)), k])
    for _ in range(40):
        c = 0.5 * (a + b)
        same = np.signbit(head_sdf(A, V + c[:, None] * g)) == sa
        a = np.where(same, c, a)
        b = np.where(same, b, c)
    c = np.where(ok, 0.5 * (a + b), 0.0)
    return V + c[:, None] * g


def _project(A, V, iters=3, tol=1e-4):
    """Move points onto the zero set with Newton steps along the SDF gradient."""
    V = np.array(V, dtype=np.float64)
    active = np.arange(len(V))
    for _ in range(iters):
        if active.size == 0:
            break
        val, g = _value_grad(A, V[active])
        g2 = np.maximum((g * g).sum(axis=1), 1e-8)
        step = (val / g2)[:, None] * g
        # never jump further than a millimetre at once
        sl = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, 1.0 / np.maximum(sl, 1e-12))[:, None]
        V[active] -= step
        active = active[np.abs(val) > tol]
    return V


#: How the base grid is graded, per axis: bands (lo, hi, spacing as a fraction of the face
#: spacing) each with a ramp of :data:`_RAMP` mm back up to the coarse spacing. A cell is
#: as fine as its three axes allow: the face, the ears and the sides of the head get the face
#: spacing, the top and back of the cranium and the neck the coarse one.
_BANDS = (
    ((-99.0, 99.0, 1.0),),
    ((-104.0, 74.0, 1.0),),
    ((-52.0, 130.0, 1.0),),
)
_RAMP = 12.0


def _axis_nodes(lo, hi, h, hf, bands):
    """Node coordinates on [lo, hi]: spacing ``hf`` x each band's factor inside it, ramping
    to ``h`` outside."""

    def spacing(t):
        out = h
        for b0, b1, f in bands:
            hb = min(hf * f, h)
            ramp = min(max(b0 - t, t - b1, 0.0) / _RAMP, 1.0)
            out = min(out, hb + (h - hb) * ramp)
        return out

    xs = [lo]
    while xs[-1] < hi:
        t = xs[-1]
        xs.append(t + spacing(t + 0.5 * spacing(t)))
    return np.array(xs)


def _narrow_band_grid(A, h, hf=None, b1=8, b2=2, lip=1.5):
    """The SDF sampled on a graded rectilinear grid, exactly only near the surface.

    The spacing is ``hf`` over the front of the face (:data:`_BANDS`) and ``h`` elsewhere.
    Two levels of blocks (``b1`` and ``b2`` cells wide) are kept only where their centre is
    within reach of the surface (``lip`` allows for a Lipschitz constant above 1); every
    other node takes the sign of its block's centre, which is all marching cubes needs there.
    Returns the grid and the node coordinates of its three axes.
    """
    lo, hi = _BOUNDS
    hf = h if hf is None else hf
    axes = []
    for k in range(3):
        a = _axis_nodes(lo[k], hi[k], h, hf, _BANDS[k])
        nb = int(np.ceil((len(a) - 1) / b1))
        pad = nb * b1 + 1 - len(a)
        a = np.concatenate([a, a[-1] + h * np.arange(1, pad + 1)])
        axes.append(a)
    n = np.array([len(a) for a in axes])
    n1 = (n - 1) // b1

    def centres_and_reach(bw, idx):
        """Physical centres and half-diagonals of blocks ``idx`` (K, 3), ``bw`` cells wide."""
        c = np.empty((len(idx), 3))
        ext2 = np.zeros(len(idx))
        for k in range(3):
            a0 = axes[k][idx[:, k] * bw]
            a1 = axes[k][idx[:, k] * bw + bw]
            c[:, k] = 0.5 * (a0 + a1)
            ext2 += (a1 - a0) ** 2
        return c, 0.5 * np.sqrt(ext2)

    i1 = np.stack(np.meshgrid(*[np.arange(m) for m in n1], indexing="ij"), -1).reshape(-1, 3)
    c1, r1 = centres_and_reach(b1, i1)
    d1 = head_sdf(A, c1)
    act1 = (np.abs(d1) < lip * r1 + h).reshape(tuple(n1))
    sg1 = np.sign(d1).astype(np.float32).reshape(tuple(n1))
    grid = np.repeat(np.repeat(np.repeat(sg1 * (b1 * h), b1, 0), b1, 1), b1, 2)
    grid = np.pad(grid, ((0, 1), (0, 1), (0, 1)), mode="edge")
    # level 2: sub-blocks of the active blocks
    r = b1 // b2
    a1 = np.argwhere(act1)  # (K, 3) block indices
    sub = np.stack(np.meshgrid(np.arange(r), np.arange(r), np.arange(r), indexing="ij"), -1).reshape(-1, 3)
    s_idx = (a1[:, None, :] * r + sub[None]).reshape(-1, 3)  # sub-block indices
    c2, r2 = centres_and_reach(b2, s_idx)
    d2 = head_sdf(A, c2)
    off = np.stack(np.meshgrid(*[np.arange(b2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nodes = (s_idx[:, None, :] * b2 + off[None]).reshape(-1, 3)
    grid[nodes[:, 0], nodes[:, 1], nodes[:, 2]] = np.repeat(np.sign(d2) * (b2 * h), len(off))
    act2 = np.abs(d2) < lip * r2 + 0.5 * h
    s_act = s_idx[act2]
    off = np.stack(np.meshgrid(*[np.arange(b2 + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nodes = (s_act[:, None, :] * b2 + off[None]).reshape(-1, 3)
    mark = np.zeros(tuple(n), bool)
    mark[nodes[:, 0], nodes[:, 1], nodes[:, 2]] = True
    flat = np.flatnonzero(mark)
    nodes = np.stack(np.unravel_index(flat, tuple(n)), axis=1)
    pts = np.stack([axes[k][nodes[:, k]] for k in range(3)], axis=1)
    vals = head_sdf(A, pts).astype(np.float32)
    # keep marching-cubes vertices off the grid nodes: no slivers of (near) zero area
    eps = np.float32(0.08 * h)
    small = np.abs(vals) < eps
    vals[small] = np.where(vals[small] < 0, -eps, eps)
    grid[nodes[:, 0], nodes[:, 1], nodes[:, 2]] = vals
    return grid, axes


def _largest_component(F, nv):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(nv, nv))
    nc, lab = connected_components(g, directed=False)
    if nc > 1:
        big = np.bincount(lab[F[:, 0]]).argmax()
        F = F[lab[F[:, 0]] == big]
    used = np.unique(F)
    remap = -np.ones(nv, np.int64)
    remap[used] = np.arange(len(used))
    return remap[F], used


def _base_mesh(A, h=None, hf=None):
    """Marching-cubes skin on the graded grid (``h`` elsewhere, ``hf`` on the face), projected
    onto the zero set. ``hf`` defaults to ``h`` scaled like the defaults."""
    from skimage import measure

    h = BASE_GRID_MM if h is None else h
    if hf is None:
        hf = h * FACE_GRID_MM / BASE_GRID_MM
    grid, axes = _narrow_band_grid(A, h, hf)
    V, F, _, _ = measure.marching_cubes(grid, 0.0, allow_degenerate=False)
    # index space -> millimetres (vertices lie on grid edges: per-axis interpolation is exact)
    V = np.stack([np.interp(V[:, k], np.arange(len(axes[k])), axes[k]) for k in range(3)], axis=1)
    F = F.astype(np.int64)
    F, used = _largest_component(F, len(V))
    V = _project(A, V[used], 2)
    return V, F


# ----------------------------------------------------------------------------- public API

#: Bumped whenever the construction changes (the head cache and image ids include it).
GEOMETRY_VERSION = PROCEDURAL_GEOMETRY_VERSION

#: Landmarks are snapped to the skin within this distance of where the anatomy puts them, mm.
SNAP_PATCH_MM = 5.0
#: Largest skin edge (mm) inside the :data:`FINE_REGIONS`.
FINE_EDGE_MM = 0.5
#: Spacing (mm) of the base marching-cubes grid away from the face.
BASE_GRID_MM = 1.9
#: Spacing (mm) of the base grid over the front of the face (graded in between).
FACE_GRID_MM = 1.2


@dataclass(frozen=True)
class FineRegion:
    """A skin patch meshed at :data:`FINE_EDGE_MM` or finer.

    The patch is the part of the skin whose (x, y) lies in the ellipse of semi-axes
    ``radii`` around ``landmark + offset`` (offset x mirrored for ``_r`` landmarks) and whose
    z is within ``depth`` of the centre, excluding the inside of the eye sockets (points
    closer than 12.5 mm to an eyeball centre).
    """

    landmark: str
    offset: tuple[float, float, float]
    radii: tuple[float, float]
    depth: float

    def center(self, landmarks) -> np.ndarray:
        c = np.asarray(landmarks[self.landmark], float).copy()
        off = np.array(self.offset, float)
        if self.landmark.endswith("_r"):
            off[0] = -off[0]
        return c + off


#: Named regions meshed finely enough for wrinkles (semi-axes in mm).
FINE_REGIONS: dict[str, FineRegion] = {
    "forehead": FineRegion("forehead_center", (0.0, 0.0, 0.0), (55.0, 27.5), 45.0),
    "glabella": FineRegion("glabella", (0.0, 0.0, 0.0), (15.0, 12.5), 20.0),
    "crows_feet_l": FineRegion("eye_outer_corner_l", (9.0, 0.0, 0.0), (15.0, 15.0), 20.0),
    "crows_feet_r": FineRegion("eye_outer_corner_r", (9.0, 0.0, 0.0), (15.0, 15.0), 20.0),
    "cheek_l": FineRegion("cheek_l", (0.0, 0.0, 0.0), (22.5, 22.5), 25.0),
    "cheek_r": FineRegion("cheek_r", (0.0, 0.0, 0.0), (22.5, 22.5), 25.0),
    "nasolabial_l": FineRegion("mouth_corner_l", (3.0, 6.0, 0.0), (13.0, 19.0), 20.0),
    "nasolabial_r": FineRegion("mouth_corner_r", (3.0, 6.0, 0.0), (13.0, 19.0), 20.0),
}


def fine_region_mask(points, landmarks, name: str, eye_centers=None) -> np.ndarray:
    """Which of ``points`` (N, 3) lie in the fine region ``name``.

    ``eye_centers`` (k, 3), if given, are eyeball centres whose sockets (points closer than
    12.5 mm) are excluded; :func:`fine_region_masks` passes the face's own eyeball centres.
    """
    reg = FINE_REGIONS[name]
    c = reg.center(landmarks)
    p = np.asarray(points, float)
    m = ((p[:, 0] - c[0]) / reg.radii[0]) ** 2 + ((p[:, 1] - c[1]) / reg.radii[1]) ** 2 <= 1.0
    m &= np.abs(p[:, 2] - c[2]) <= reg.depth
    if eye_centers is not None:
        for e in np.asarray(eye_centers, float).reshape(-1, 3):
            m &= np.linalg.norm(p - e, axis=1) >= 12.5
    return m


def in_fine_regions(points, landmarks, eye_centers, *, eye_clearance_mm: float) -> np.ndarray:
    """Which ``points`` lie in any of :data:`FINE_REGIONS` (placed from ``landmarks``), each
    grown by 1 mm across and 2 mm in depth so that the edges touching a region's rim are refined
    too, and farther than ``eye_clearance_mm`` from every eyeball centre: what a head's
    refinement refines."""
    P = np.asarray(points, float)
    m = np.zeros(len(P), bool)
    for reg in FINE_REGIONS.values():
        c = reg.center(landmarks)
        rx, ry = reg.radii[0] + 1.0, reg.radii[1] + 1.0
        mm = ((P[:, 0] - c[0]) / rx) ** 2 + ((P[:, 1] - c[1]) / ry) ** 2 <= 1.0
        mm &= np.abs(P[:, 2] - c[2]) <= reg.depth + 2.0
        for e in eye_centers:
            mm &= np.linalg.norm(P - e, axis=1) >= eye_clearance_mm
        m |= mm
    return m


def fine_region_masks(face) -> dict[str, np.ndarray]:
    """Per fine region, the boolean mask of ``face.skin`` vertices inside it."""
    eyes = _eye_centers_of(face)
    V = np.asarray(face.skin.vertices)
    return {n: fine_region_mask(V, face.landmarks, n, eyes) for n in FINE_REGIONS}


def _eye_centers_of(face):
    """Eyeball centres from the sclera parts (x, y: bounding-box centre; z: back pole + R)."""
    out = []
    for s in ("l", "r"):
        p = face.parts.get(f"eye_{s}.sclera")
        if p is not None:
            v = np.asarray(p.mesh.vertices)
            c = 0.5 * (v.min(axis=0) + v.max(axis=0))
            out.append(np.array([c[0], c[1], v[:, 2].min() + EYE_RADIUS]))
    return np.array(out) if out else None


def _resolve(seed, shape):
    """The shape parameter values (seeded draws, then ``shape``'s) and the drawn skin tone."""
    from fxgen.errors import InputError

    given = check_shape_parameters(shape)
    vals = {}
    rng = None
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
            raise InputError(f"seed must be an integer from 0 to 2**32 - 1 or None, got {seed!r}")
        rng = np.random.default_rng(int(seed))
    for name, sp in SHAPE_PARAMETERS.items():
        if rng is not None:
            # truncated normal around the default: sd = a third of the shorter half-range
            sd = min(sp.default - sp.low, sp.high - sp.default) / 2.0
            while True:
                v = sp.default + sd * rng.standard_normal()
                if sp.low <= v <= sp.high:
                    break
            v = round(float(v), 3)
        else:
            v = sp.default
        vals[name] = v
    tone = None
    if rng is not None:
        tone = round(float(rng.uniform(0.05, 0.95)), 3)
    vals.update(given)
    return vals, tone


def _ray_hit(A, origin, direction, length=200.0, step=0.25):
    """First point where the ray enters the skin (SDF goes from + to -), refined by bisection."""
    o = np.asarray(origin, float)
    dvec = np.asarray(direction, float)
    dvec = dvec / np.linalg.norm(dvec)
    t = np.arange(0.0, length, step)
    f = head_sdf(A, o + t[:, None] * dvec)
    idx = np.flatnonzero((f[:-1] > 0) & (f[1:] <= 0))
    if idx.size == 0:
        raise RuntimeError(f"landmark ray from {o} along {dvec} missed the head")
    a, b = t[idx[0]], t[idx[0] + 1]
    for _ in range(40):
        c = 0.5 * (a + b)
        if head_sdf(A, (o + c * dvec)[None])[0] > 0:
            a = c
        else:
            b = c
    return o + 0.5 * (a + b) * dvec


def _lid_dir(az, el):
    return np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])


def _raw_landmarks(A):
    """Landmarks from the construction's own anatomy (left side; mirrored for the right)."""
    ec = A.eye_c
    L = {}
    front = np.array([0.0, 0.0, -1.0])
    L["forehead_center"] = _ray_hit(A, (0.0, A.brow_y + 32.0, 200.0), front)
    L["glabella"] = _ray_hit(A, (0.0, A.brow_y - 1.0, 200.0), front)
    # canthi: where the lids meet, on the lid skin just outside the aperture's corners
    a_med, a_lat = _APERTURE["a_med"], _APERTURE["a_lat"]
    e_c = _APERTURE["tilt"]
    for name, az, el in (("eye_inner_corner_l", a_med - 0.06, -e_c), ("eye_outer_corner_l", a_lat + 0.06, e_c)):
        q = ec + 13.5 * _lid_dir(az, el)  # lateral is +x on the left eye
        L[name] = _project(A, q[None], 12)[0]
    el_lo = -_APERTURE["low"] - 0.10
    q = ec + 14.0 * _lid_dir(0.05, el_lo)
    L["lower_eyelid_l"] = _project(A, q[None], 12)[0]
    lz = L["lower_eyelid_l"]
    L["eye_pouch_l"] = _ray_hit(A, (lz[0], lz[1] - 7.0, 200.0), front)
    fw = A.face_width / 136.0
    L["cheek_l"] = _ray_hit(A, (40.0 * fw, -26.0, 200.0), front)
    tp = A.nose_tip
    nw = A.nose_width / 34.0
    L["nasolabial_l"] = _ray_hit(A, (17.5 * nw + 3.0, tp[1] - 10.0, 200.0), front)
    st = A.stomion
    L["mouth_corner_l"] = _ray_hit(A, (A.mouth_half_width, st[1], 200.0), front)
    mc = L["mouth_corner_l"]
    L["dimple_l"] = _ray_hit(A, (mc[0] + 12.0, mc[1] - 8.0, 200.0), front)
    L["chin"] = _ray_hit(A, (0.0, A.menton_y + 9.0, 200.0), front)
    out = {}
    for k, v in L.items():
        out[k] = v
        if k.endswith("_l"):
            out[k[:-2] + "_r"] = v * np.array([-1.0, 1.0, 1.0])
    return out


def _eye_parts(A):
    import trimesh

    from fxgen.face.model import Part

    parts = {}
    profiles = _eye_profiles(A)
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        c = A.eye_c * np.array([sgn, 1.0, 1.0])
        for mat in ("sclera", "iris", "pupil", "cornea"):
            nseg = 128 if mat in ("sclera", "cornea", "iris") else 64
            V, F = _revolve(profiles[mat], nseg)
            parts[f"eye_{side}.{mat}"] = Part(
                trimesh.Trimesh(vertices=V + c, faces=F, process=False), mat
            )
    return parts


def _build(vals):
    """Build (skin V, F, landmarks dict) for parameter values ``vals``."""
    from scipy.spatial import cKDTree

    from fxgen.face.refine import refine
    from fxgen.proximity import SurfaceIndex

    A = _anatomy(vals)
    V, F = _base_mesh(A, BASE_GRID_MM, FACE_GRID_MM)
    raw = _raw_landmarks(A)
    ec = np.array([A.eye_c, A.eye_c * [-1, 1, 1]])

    def inside(P):
        return in_fine_regions(P, raw, ec, eye_clearance_mm=12.0)

    V, F = refine(V, F, inside, FINE_EDGE_MM * 0.98, project=lambda Q: _project(A, Q, 1))
    # a last pass for the few vertices one Newton step left off the surface
    off = np.flatnonzero(np.abs(head_sdf(A, V)) > 1e-3)
    if off.size:
        V[off] = _project(A, V[off], 16, tol=1e-6)
        # where Newton stalls (on a crease of the field) bracket the zero along the normal
        off = off[np.abs(head_sdf(A, V[off])) > 1e-3]
        if off.size:
            V[off] = _bisect_onto(A, V[off])
    lm = {}
    names = list(raw)
    points = np.array([raw[k] for k in names])
    # The raw landmarks lie on the field's zero set, so within a hair of the mesh: only the skin
    # within SNAP_PATCH_MM of them is searched (the same answer as the whole skin, far cheaper).
    near, _ = cKDTree(points).query(V, distance_upper_bound=SNAP_PATCH_MM)
    patch = SurfaceIndex(V, F, np.flatnonzero(np.isfinite(near)[F].any(axis=1)))
    snapped = patch.closest(points)[0]
    for k, p in zip(names, snapped):
        lm[k] = p
    # the nose tip is the most forward skin point
    lm["nose_tip"] = V[np.argmax(V[:, 2])].copy()
    return A, V, F, lm


def procedural_head(seed: int | None = None, *, skin_tone: float | None = None,
                    cache: bool = True, **shape):
    """The built-in parametric human head as a :class:`~fxgen.face.model.Face`.

    Parameters
    ----------
    seed : int or None
        ``None`` gives the default (average) head; an integer draws every shape parameter not
        given explicitly from a truncated normal around its default (``numpy`` ``default_rng``).
    skin_tone : float, optional
        0 (very light) .. 1 (very dark); drawn from the seed, else
        :data:`fxgen.constants.DEFAULT_SKIN_TONE`.
    cache : bool
        Read / write the on-disk cache (``$FXGEN_CACHE_DIR`` or ``~/.cache/fxgen``).
    **shape
        Values for :data:`SHAPE_PARAMETERS` (see each one's unit and range).

    Raises
    ------
    fxgen.errors.InputError
        For an unknown parameter name or a value outside its range.
    """
    import trimesh

    from fxgen.errors import InputError
    from fxgen.face import cache as C
    from fxgen.face.model import LANDMARK_NAMES, Face

    vals, drawn_tone = _resolve(seed, shape)
    if skin_tone is None:
        tone = drawn_tone if drawn_tone is not None else DEFAULT_SKIN_TONE
    else:
        try:
            tone = float(skin_tone)
        except (TypeError, ValueError):
            tone = float("nan")
        if not (0.0 <= tone <= 1.0):
            raise InputError(f"skin_tone = {skin_tone!r} is outside its valid range [0, 1]")
    parts = _eye_parts(_anatomy(vals))
    key = C.cache_key(vals, GEOMETRY_VERSION)
    path = C.cache_path(key)
    data = C.load(path) if cache else None
    V = F = lm = None
    if data is not None:
        try:
            V = np.asarray(data["vertices"], np.float64)
            F = np.asarray(data["faces"], np.int64)
            names = [str(n) for n in data["landmark_names"]]
            P = np.asarray(data["landmarks"], np.float64)
            if (F.ndim != 2 or F.shape[1] != 3 or V.ndim != 2 or V.shape[1] != 3
                    or F.min() < 0 or F.max() >= len(V) or not np.isfinite(V).all()
                    or set(names) != set(LANDMARK_NAMES)):
                raise ValueError("bad cache content")
            lm = dict(zip(names, P))
        except Exception:
            V = F = lm = None
    if V is None:
        _, V, F, lm = _build(vals)
        if cache:
            names = list(LANDMARK_NAMES)
            arrays = {
                "vertices": V,
                "faces": F,
                "landmark_names": np.array(names),
                "landmarks": np.array([lm[n] for n in names]),
            }
            for pname, part in parts.items():
                arrays[f"part.{pname}.vertices"] = np.asarray(part.mesh.vertices)
                arrays[f"part.{pname}.faces"] = np.asarray(part.mesh.faces)
            try:
                C.save(path, arrays)
            except OSError:
                pass  # an unwritable cache is not an error
    skin = trimesh.Trimesh(vertices=V, faces=F, process=False)
    params = dict(vals)
    params["seed"] = None if seed is None else int(seed)
    return Face(skin=skin, landmarks=lm, parts=parts, skin_tone=tone,
                source="procedural", params=params)
