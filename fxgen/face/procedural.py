"""The built-in procedural human head: a sculpted signed-distance field, meshed and refined.

Construction: a signed distance field made of smooth unions / subtractions of ellipsoids,
capsules, cones and a few sculpted fields (eyelid shell with an almond aperture, ear
height-field, lips with a cupid's bow, philtrum) is sampled on a narrow band of a 1.2 mm grid,
polygonised by marching cubes, and every vertex is moved onto the exact zero set by Newton
steps along the field's gradient (no terracing). Wrinkle regions (:data:`FINE_REGIONS`) are
then refined by conforming edge splits until no edge there is longer than
:data:`FINE_EDGE_MM`, each new vertex projected onto the surface too. The eyeballs are
separate closed meshes of revolution (:class:`~fxgen.face.model.Part`).

Millimetres, +y up, the face looking along +z, the subject's left at +x. The centre of the
cranium sits near the origin; the chin is near y = -120, the vertex near y = +110 and the
nose tip near z = +100.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fxgen.face import _sdf as S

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
    a["stomion"] = np.array([0.0, a["subnasale"][1] - 21.0, 83.0])
    # chin
    a["menton_y"] = a["stomion"][1] - 25.0 - v["chin_length"]
    a["mouth_half_width"] = 24.0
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


def head_sdf(A: _Anatomy, P):
    """Signed distance (approximate, mm) of the skin at points ``P`` (N, 3); negative inside."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    X = np.abs(x)
    fw = A.face_width / 136.0  # bizygomatic scale
    jw = A.jaw_width / 108.0
    ec = A.eye_c
    # ---------------- cranium: egg shaped, narrower toward the forehead
    cc = np.array([0.0, 28.0, -17.0])
    hl = A.head_length / 195.0
    t = np.clip((z - cc[2]) / (97.0 * hl), -1.0, 1.0)
    sx = 1.0 - 0.08 * t - 0.06 * t * t
    # a broad dome: the x-y section is a super-ellipse (p = 2.5) above the centre
    u, v, w = X / (sx * 76.0), (y - cc[1]) / 82.0, (z - cc[2]) / (97.0 * hl)
    au, av = np.abs(u), np.abs(v)
    q = np.sqrt(u * u + v * v)
    up = v > 0.0
    q[up] = (au[up] ** 2 * np.sqrt(au[up]) + av[up] ** 2 * np.sqrt(av[up])) ** 0.4
    d = (np.sqrt(q * q + w * w) - 1.0) * 80.0
    # ---------------- neck, leaning slightly forward
    ncz = -18.0 + 0.12 * (y + 60.0)
    neck = S.ellipsoid_local(x, 0.0 * y, z - ncz, (56.0, 1.0, 51.0))
    neck = S.smax(neck, y + 25.0, 10.0)
    d = S.smin(d, neck, 10.0)
    # ---------------- midface (maxilla) and the lower face
    mid = S.ellipsoid(X, y, z, (0.0, -30.0, 16.0), (56.0 * fw, 50.0, 64.0))
    d = S.smin(d, mid, 14.0)
    my = A.menton_y
    gon = (jw * 54.0 - 9.0, -84.0, -14.0)
    jaw = S.capsule(X, y, z, gon, (16.0 * jw, my + 10.0, 60.0), 9.0)
    d = S.smin(d, jaw, 10.0)
    lower = S.ellipsoid(X, y, z, (0.0, -72.0, 6.0), (34.0 * jw, 30.0, 58.0))
    d = S.smin(d, lower, 12.0)
    d = S.smax(d, -(y + 200.0), 2.0)  # the neck cut, a flat cap
    cf = A.cheek_fullness
    st = A.stomion
    by = A.brow_y

    def face_sides(d, x, y, z):
        X = np.abs(x)
        # temples: a gentle hollow behind the lateral orbital rim
        d = d + 2.5 * S.gauss(X, y, z, (60.0, 22.0, 38.0), (10.0, 16.0, 14.0))
        zyg = S.ellipsoid(X, y, z, (50.0 * fw, -18.0, 36.0), (14.0, 11.0, 20.0), S.rot_y(-35))
        d = S.smin(d, zyg, 12.0)
        arch = S.capsule(X, y, z, (60.0 * fw, -16.0, 24.0), (62.0 * fw, -18.0, 0.0), 4.0)
        d = S.smin(d, arch, 12.0)
        cheek = S.ellipsoid(X, y, z, (34.0 * fw, -40.0, 55.0), (18.0, 18.0, 13.0 + 5.0 * cf))
        d = S.smin(d, cheek, 14.0)
        # masseter / buccal fill between the cheekbone and the jaw's angle
        mas = S.ellipsoid(X, y, z, (0.5 * (50.0 * fw + jw * 54.0) - 9.0, -55.0, 12.0), (10.0, 28.0, 24.0))
        d = S.smin(d, mas, 12.0)
        chin = S.ellipsoid(X, y, z, (0.0, my + 14.0, 67.0), (17.0, 14.0, 14.5))
        d = S.smin(d, chin, 10.0)
        muz = S.ellipsoid(X, y, z, (0.0, st[1] + 2.0, 55.0), (30.0, 24.0, 23.0))
        d = S.smin(d, muz, 10.0)
        # orbits, brow, glabella
        orb = S.ellipsoid(X, y, z, (ec[0], ec[1] + 2.0, ec[2] + 12.0), (19.0, 15.0, 12.0))
        d = S.smax(d, -orb, 6.0)
        brow = S.ellipsoid(X, y, z, (ec[0] - 3.0, by, ec[2] + 13.0), (21.0, 8.0, 9.5), S.rot_z(8))
        d = S.smin(d, brow, 9.0)
        glab = S.ellipsoid(X, y, z, (0.0, by - 1.0, 71.0), (13.0, 10.0, 9.0))
        d = S.smin(d, glab, 6.0)
        return d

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
    tp = A.nose_tip
    sn = A.subnasale
    nw = A.nose_width / 34.0

    def nose(d, x, y, z):
        X = np.abs(x)
        dors = S.round_cone(
            x * 1.4, y, z, (0.0, nz[1] - 4.0, nz[2] - 4.0), (0.0, tp[1] + 8.0, tp[2] - 7.5), 4.5, 5.5
        )
        d = S.smin(d, dors, 5.0)
        side = S.ellipsoid(
            X, y, z, (0.0, 0.5 * (nz[1] + sn[1]) - 4.0, nz[2] - 12.0),
            (13.0 * nw, 0.5 * (nz[1] - sn[1]), 11.0),
        )
        d = S.smin(d, side, 6.0)
        lob = S.ellipsoid(X, y, z, (0.0, tp[1] - 0.5, tp[2] - 7.0), (9.0 * nw, 7.0, 7.0))
        d = S.smin(d, lob, 4.0)
        ala = S.ellipsoid(
            X, y, z, (12.0 * nw, tp[1] - 7.0, tp[2] - 15.5), (5.5 * nw, 5.5, 7.5), S.rot_y(-25)
        )
        d = S.smin(d, ala, 1.5)
        col = S.capsule(
            x * 1.6, y, z, (0.0, tp[1] - 4.0, tp[2] - 5.0), (0.0, sn[1] + 2.0, sn[2] + 1.0), 3.3
        )
        d = S.smin(d, col, 2.0)
        nos = S.ellipsoid(
            X, y, z, (5.8 * nw, tp[1] - 8.5, tp[2] - 12.0), (2.4 * nw, 2.2, 4.5), S.rot_y(-15)
        )
        return S.smax(d, -nos, 0.8)

    d = _sub(P, _box((0, 0.5 * (nz[1] + sn[1]), 80), (32, 40, 32)), d, nose)

    lf = A.lip_fullness

    def lips(d, x, y, z):
        X = np.abs(x)
        zb = z + X * X / 70.0  # bend the lips around the dental arch
        # upper lip: vermilion with a cupid's bow (raised border either side of the midline)
        bow = 1.1 * np.exp(-(((X - 5.5) / 4.0) ** 2)) - 0.6 * np.exp(-((X / 2.5) ** 2))
        taper = 1.0 - 0.55 * (X / 24.0) ** 2
        up = S.ellipsoid_local(X / 23.0 * 5.0, (y - (st[1] + 3.6)) / np.maximum(taper, 0.3) - 0.5 * bow,
                               zb - (st[2] - 4.5), (5.0, 4.2 + 0.6 * bow * 0.0, 7.0 + 1.8 * lf))
        d = S.smin(d, up, 1.6)
        lo = S.ellipsoid(X, y, zb, (0.0, st[1] - 5.0, st[2] - 7.0), (21.0, 5.5, 8.0 + 1.8 * lf))
        d = S.smin(d, lo, 1.0)
        # philtrum: a shallow groove between two ridges from the nose base to the lip
        yy = np.clip((y - (st[1] + 7.0)) / (sn[1] - st[1] - 7.0), 0.0, 1.0)
        env = np.sin(np.pi * yy) ** 0.5 * (y > st[1] + 6.0)
        d = d + env * (0.9 * np.exp(-((X / 2.6) ** 2)) - 0.6 * np.exp(-(((X - 5.5) / 2.2) ** 2)))
        return d

    d = _sub(P, _box((0, st[1], 75), (34, 20, 25)), d, lips)

    def ears(d, x, y, z):
        X = np.abs(x)
        eo = np.array([70.0, -22.0, -16.0])
        eu, ev, ew = X - eo[0], y - eo[1], z - eo[2]
        c15, s15 = np.cos(np.radians(15)), np.sin(np.radians(15))
        uu = c15 * ev - s15 * ew
        vv = s15 * ev + c15 * ew
        ww = eu
        fl = np.radians(22)
        vv, ww = np.cos(fl) * vv + np.sin(fl) * ww, -np.sin(fl) * vv + np.cos(fl) * ww
        o2 = S.ellipsoid_local(uu, vv + 5.0, 0.0 * ww, (31.0, 18.0, 1.0))
        ring = o2 + 3.0
        h = 1.8 + 3.5 * np.exp(-((ring / 2.6) ** 2)) + 1.6 * np.exp(-(((o2 + 9.0) / 2.4) ** 2))
        h = h - 4.0 * S.gauss(uu, vv, 0.0 * ww, (-6.0, 1.0, 0.0), (9.0, 7.0, 1.0))
        ear = S.smax(o2, ww - h, 1.0)
        ear = S.smax(ear, -ww - 6.0, 1.0)
        lobe = S.ellipsoid_local(uu + 25.0, vv + 2.0, ww - 1.0, (8.0, 9.0, 3.5))
        ear = S.smin(ear, lobe, 3.0)
        return S.smin(d, ear, 2.5)

    d = _sub(P, _box((72, -22, -16), (22, 40, 32)), d, ears)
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
    """(r, z) profiles, local to the eye centre, of the sclera, iris, pupil and cornea."""
    R, Rc, Ri, Rp = EYE_RADIUS, CORNEA_RADIUS, IRIS_RADIUS, PUPIL_RADIUS
    co = A.cornea_off
    z_limbus = np.sqrt(R * R - Ri * Ri)
    well_r = Ri + 0.05
    z_well = z_limbus - 1.9
    # sclera: sphere with a shallow well behind the limbus holding the iris
    ang0 = np.arcsin(well_r / R)
    angs = np.linspace(ang0, np.pi, 60)
    sc = [(0.0, z_well), (well_r * 0.5, z_well), (well_r, z_well), (well_r, z_limbus - 0.6)]
    sc += [(R * np.sin(a), R * np.cos(a)) for a in angs]
    sc[-1] = (0.0, -R)
    # iris: a shallow cone rising toward the limbus (front), flat back
    iris_back = z_well + 0.05
    rs = np.linspace(0.0, Ri, 24)[1:]
    ir = [(0.0, z_well + 0.35)] + [(r_, z_well + 0.35 + 1.1 * (r_ / Ri) ** 2.5) for r_ in rs]
    ir += [(Ri, iris_back), (0.0, iris_back)]
    # pupil: a thin black disc just in front of the iris centre
    pz = z_well + 0.35
    pu = [(0.0, pz + 0.12), (Rp, pz + 0.12), (Rp, pz - 0.15), (0.0, pz - 0.15)]
    # cornea: the corneal cap in front of the limbus down to a flat back in front of the iris
    back = z_well + 0.35 + 1.15 + 0.05
    rc_edge = Ri - 0.02
    z_edge = co + np.sqrt(Rc * Rc - rc_edge * rc_edge)
    angs_c = np.linspace(0.0, np.arcsin(rc_edge / Rc), 24)
    cor = [(Rc * np.sin(a), co + Rc * np.cos(a)) for a in angs_c]
    cor[0] = (0.0, co + Rc)
    cor += [(rc_edge, back), (0.0, back)]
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


def _block_centres(lo, H, nb):
    ax = [lo[i] + H * (np.arange(nb[i]) + 0.5) for i in range(3)]
    return np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)


def _narrow_band_grid(A, h, b1=8, b2=2, lip=1.5):
    """The SDF sampled on a grid of spacing ``h``, exactly only near the surface.

    Two levels of blocks (``b1`` and ``b2`` cells wide) are kept only where their centre is
    within reach of the surface (``lip`` allows for a Lipschitz constant above 1); every
    other node takes the sign of its block's centre, which is all marching cubes needs there.
    """
    lo, hi = _BOUNDS
    n1 = np.ceil((hi - lo) / (h * b1)).astype(int)
    n = n1 * b1 + 1  # nodes per axis
    H1 = h * b1
    d1 = head_sdf(A, _block_centres(lo, H1, n1)).reshape(tuple(n1))
    act1 = np.abs(d1) < lip * 0.5 * np.sqrt(3.0) * H1 + h
    grid = np.repeat(np.repeat(np.repeat(np.sign(d1).astype(np.float32) * H1, b1, 0), b1, 1), b1, 2)
    grid = np.pad(grid, ((0, 1), (0, 1), (0, 1)), mode="edge")
    # level 2: sub-blocks of the active blocks
    r = b1 // b2
    a1 = np.argwhere(act1)  # (K, 3) block indices
    sub = np.stack(np.meshgrid(np.arange(r), np.arange(r), np.arange(r), indexing="ij"), -1).reshape(-1, 3)
    s_idx = (a1[:, None, :] * r + sub[None]).reshape(-1, 3)  # sub-block indices
    H2 = h * b2
    d2 = head_sdf(A, lo + H2 * (s_idx + 0.5))
    # write the sub-block signs into the grid (their nodes)
    off = np.stack(np.meshgrid(*[np.arange(b2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nodes = (s_idx[:, None, :] * b2 + off[None]).reshape(-1, 3)
    grid[nodes[:, 0], nodes[:, 1], nodes[:, 2]] = np.repeat(np.sign(d2) * H2, len(off))
    act2 = np.abs(d2) < lip * 0.5 * np.sqrt(3.0) * H2 + 0.5 * h
    s_act = s_idx[act2]
    off = np.stack(np.meshgrid(*[np.arange(b2 + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nodes = (s_act[:, None, :] * b2 + off[None]).reshape(-1, 3)
    flat = np.unique(np.ravel_multi_index(nodes.T, tuple(n)))
    nodes = np.stack(np.unravel_index(flat, tuple(n)), axis=1)
    vals = head_sdf(A, lo + h * nodes).astype(np.float32)
    # keep marching-cubes vertices off the grid nodes: no slivers of (near) zero area
    eps = np.float32(0.08 * h)
    small = np.abs(vals) < eps
    vals[small] = np.where(vals[small] < 0, -eps, eps)
    grid[nodes[:, 0], nodes[:, 1], nodes[:, 2]] = vals
    return grid, lo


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


def _base_mesh(A, h=1.2):
    from skimage import measure

    grid, lo = _narrow_band_grid(A, h)
    V, F, _, _ = measure.marching_cubes(grid, 0.0, spacing=(h, h, h), allow_degenerate=False)
    V = V.astype(np.float64) + lo
    F = F.astype(np.int64)
    F, used = _largest_component(F, len(V))
    V = _project(A, V[used], 4)
    return V, F


# ----------------------------------------------------------------------------- public API

GEOMETRY_VERSION = 1

#: Largest skin edge (mm) inside the :data:`FINE_REGIONS`.
FINE_EDGE_MM = 0.5
#: Edge length (mm) of the base marching-cubes grid elsewhere.
BASE_GRID_MM = 1.2


@dataclass(frozen=True)
class ShapeParameter:
    """One continuous shape parameter of the procedural head.

    ``unit`` is ``"mm"`` for lengths or ``"factor"`` for a dimensionless 0..1 amount.
    """

    name: str
    low: float
    default: float
    high: float
    unit: str
    doc: str

    def check(self, value) -> float:
        from fxgen.errors import InputError

        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InputError(
                f"shape parameter {self.name!r} must be a number in [{self.low:g}, {self.high:g}] "
                f"{self.unit}, got {value!r}"
            ) from None
        if not np.isfinite(v) or v < self.low or v > self.high:
            raise InputError(
                f"shape parameter {self.name!r} = {value!r} is outside its valid range "
                f"[{self.low:g}, {self.high:g}] {self.unit}"
            )
        return v


def _P(name, low, default, high, unit, doc):
    return name, ShapeParameter(name, low, default, high, unit, doc)


#: The shape parameters, in the order a seed draws them.
SHAPE_PARAMETERS: dict[str, ShapeParameter] = dict(
    [
        _P("face_width", 124.0, 136.0, 150.0, "mm", "bizygomatic (cheekbone) width of the face"),
        _P("jaw_width", 94.0, 108.0, 124.0, "mm", "bigonial width of the jaw at its angles"),
        _P("chin_length", 12.0, 20.0, 30.0, "mm", "drop of the chin below the lower lip "
           "(larger = longer lower face; menton = stomion - 25 - chin_length)"),
        _P("nose_length", 42.0, 50.0, 60.0, "mm", "vertical nasion-to-subnasale length; the tip "
           "and nostrils sit lower on a longer nose"),
        _P("nose_width", 28.0, 34.0, 42.0, "mm", "alar width (across the nostril wings)"),
        _P("nose_projection", 13.0, 18.0, 24.0, "mm", "how far the nose tip stands in front of "
           "the subnasale"),
        _P("brow_height", -5.0, 0.0, 5.0, "mm", "vertical offset of the brow ridge and glabella"),
        _P("cheek_fullness", 0.0, 0.5, 1.0, "factor", "soft-tissue fullness of the cheeks "
           "(0 gaunt .. 1 full)"),
        _P("lip_fullness", 0.0, 0.5, 1.0, "factor", "lip volume and forward projection "
           "(0 thin .. 1 full)"),
        _P("eye_spacing", 57.0, 63.0, 70.0, "mm", "interpupillary distance"),
        _P("head_length", 182.0, 195.0, 208.0, "mm", "front-to-back length of the cranium"),
    ]
)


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
    from fxgen.errors import InputError

    unknown = [k for k in shape if k not in SHAPE_PARAMETERS]
    if unknown:
        raise InputError(
            f"unknown shape parameter {unknown[0]!r}; valid names: "
            + ", ".join(SHAPE_PARAMETERS)
        )
    vals = {}
    rng = None
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise InputError(f"seed must be an integer or None, got {seed!r}")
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
    for k, v in shape.items():
        vals[k] = SHAPE_PARAMETERS[k].check(v)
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


def _snap(V, F, pts):
    """Closest points on the mesh (V, F) to ``pts`` (exactly on its triangles)."""
    import trimesh
    from scipy.spatial import cKDTree

    tree = cKDTree(V)
    # faces incident to the nearest vertices
    order = np.argsort(F.ravel(), kind="stable")
    vid = F.ravel()[order]
    starts = np.searchsorted(vid, np.arange(len(V) + 1))
    out = []
    for p in pts:
        _, nn = tree.query(p, k=24)
        fids = np.unique(np.concatenate([order[starts[i]:starts[i + 1]] // 3 for i in nn]))
        tri = V[F[fids]]
        cp = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(fids), axis=0))
        dd = np.linalg.norm(cp - p, axis=1)
        out.append(cp[np.argmin(dd)])
    return np.array(out)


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
    from fxgen.face.refine import refine

    A = _anatomy(vals)
    V, F = _base_mesh(A, BASE_GRID_MM)
    raw = _raw_landmarks(A)
    ec = np.array([A.eye_c, A.eye_c * [-1, 1, 1]])

    def inside(P):
        m = np.zeros(len(P), bool)
        for name, reg in FINE_REGIONS.items():
            c = reg.center(raw)
            # grown by 2 mm so that edges touching the region's rim are refined too
            rx, ry = reg.radii[0] + 2.0, reg.radii[1] + 2.0
            mm = ((P[:, 0] - c[0]) / rx) ** 2 + ((P[:, 1] - c[1]) / ry) ** 2 <= 1.0
            mm &= np.abs(P[:, 2] - c[2]) <= reg.depth + 2.0
            for e in ec:
                mm &= np.linalg.norm(P - e, axis=1) >= 12.0
            m |= mm
        return m

    V, F = refine(V, F, inside, FINE_EDGE_MM * 0.98, project=lambda Q: _project(A, Q, 1))
    # a last pass for the few vertices one Newton step left off the surface
    off = np.flatnonzero(np.abs(head_sdf(A, V)) > 1e-3)
    if off.size:
        V[off] = _project(A, V[off], 6)
    lm = {}
    names = list(raw)
    snapped = _snap(V, F, np.array([raw[k] for k in names]))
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
        0 (very light) .. 1 (very dark); default 0.3, or drawn from the seed.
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
        tone = drawn_tone if drawn_tone is not None else 0.3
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
