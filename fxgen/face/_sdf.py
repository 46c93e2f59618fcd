"""Small vectorised signed-distance toolkit used by the procedural head (millimetres).

Every function takes point coordinates as separate float arrays ``x, y, z`` (any equal shape)
and returns an array of (approximate) signed distances: negative inside, positive outside.
The smooth blends are the polynomial ones (C1), so sums of them stay smooth.
"""

from __future__ import annotations

import numpy as np


def smin(a, b, k):
    """Smooth union of two distances with blend radius ``k`` (mm)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def smax(a, b, k):
    """Smooth intersection (or, with ``-b``, smooth subtraction) with blend radius ``k``."""
    return -smin(-a, -b, k)


def sphere(x, y, z, c, r):
    return np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) - r


def local(x, y, z, c, rot=None):
    """Coordinates of the points in a frame at ``c`` whose rows of ``rot`` are its axes."""
    dx, dy, dz = x - c[0], y - c[1], z - c[2]
    if rot is None:
        return dx, dy, dz
    r = np.asarray(rot, dtype=float)
    return (
        r[0, 0] * dx + r[0, 1] * dy + r[0, 2] * dz,
        r[1, 0] * dx + r[1, 1] * dy + r[1, 2] * dz,
        r[2, 0] * dx + r[2, 1] * dy + r[2, 2] * dz,
    )


def ellipsoid_local(u, v, w, r):
    """Approximate distance to an axis-aligned ellipsoid of semi-axes ``r`` at the origin."""
    a, b, c = r
    k0 = np.sqrt((u / a) ** 2 + (v / b) ** 2 + (w / c) ** 2)
    k1 = np.sqrt((u / (a * a)) ** 2 + (v / (b * b)) ** 2 + (w / (c * c)) ** 2)
    k1 = np.maximum(k1, 1e-12)
    return k0 * (k0 - 1.0) / k1


def ellipsoid(x, y, z, c, r, rot=None):
    u, v, w = local(x, y, z, c, rot)
    return ellipsoid_local(u, v, w, r)


def capsule(x, y, z, a, b, r):
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    ba = b - a
    px, py, pz = x - a[0], y - a[1], z - a[2]
    h = np.clip((px * ba[0] + py * ba[1] + pz * ba[2]) / float(ba @ ba), 0.0, 1.0)
    return np.sqrt((px - h * ba[0]) ** 2 + (py - h * ba[1]) ** 2 + (pz - h * ba[2]) ** 2) - r


def round_cone(x, y, z, a, b, r1, r2):
    """Distance to a cone with spherical caps of radius ``r1`` at ``a`` and ``r2`` at ``b``."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    ba = b - a
    l2 = float(ba @ ba)
    rr = r1 - r2
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    px, py, pz = x - a[0], y - a[1], z - a[2]
    yv = px * ba[0] + py * ba[1] + pz * ba[2]
    zv = yv - l2
    qx = px * l2 - ba[0] * yv
    qy = py * l2 - ba[1] * yv
    qz = pz * l2 - ba[2] * yv
    x2 = qx * qx + qy * qy + qz * qz
    y2 = yv * yv * l2
    z2 = zv * zv * l2
    k = np.sign(rr) * rr * rr * x2
    out = (np.sqrt(x2 * a2 * il2) + yv * rr) * il2 - r1
    cap_b = np.sign(zv) * a2 * z2 > k
    cap_a = np.sign(yv) * a2 * y2 < k
    out = np.where(cap_b, np.sqrt(x2 + z2) * il2 - r2, out)
    out = np.where(cap_a & ~cap_b, np.sqrt(x2 + y2) * il2 - r1, out)
    return out


def gauss(x, y, z, c, s):
    """An anisotropic Gaussian bump of unit height at ``c`` with widths ``s`` (mm)."""
    return np.exp(
        -(((x - c[0]) / s[0]) ** 2) - ((y - c[1]) / s[1]) ** 2 - ((z - c[2]) / s[2]) ** 2
    )


def rot_y(deg):
    t = np.radians(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], float)


def rot_z(deg):
    t = np.radians(deg)
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)
