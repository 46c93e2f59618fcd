"""Where a face's skin is not plain skin: eyebrows and the lips' vermilion, from landmarks.

Geometry only: each map is a per-vertex density in [0, 1]; the renderer turns densities into
colours (:mod:`render.materials`). The maps are built from the eye and mouth corners, so they
follow any face that has those landmarks, the procedural head or a user's mesh.

Eyebrow: a band along an arch above each eye, from 1 mm inside the inner eye corner to 6 mm
beyond the outer one, its centre 13 mm above the eye line at the inner end, 19 mm at 65 % of the
way out and 13 mm at the outer end; half as thick as 5 mm at the inner end, tapering to 2 mm; a
2 mm soft edge; a fine, seeded (position-hashed) variation of 30 % for a hair-like texture.
Vermilion: above and below the mouth line between the mouth corners, 0.32 and 0.40 of the half
mouth width high at the centre, thinning to the corners as (1 - (x/w)^2)^0.6; a 1 mm soft edge.
Both only on skin facing the front (normal z above -0.3, fully from 0.1) near the feature's depth.
"""

from __future__ import annotations

import numpy as np

from fxgen.face.model import Face

BROW_LANDMARKS = ("eye_inner_corner_l", "eye_outer_corner_l", "eye_inner_corner_r", "eye_outer_corner_r")
LIP_LANDMARKS = ("mouth_corner_l", "mouth_corner_r")


def _smooth_inside(signed: np.ndarray, soft: float) -> np.ndarray:
    """1 well inside (signed < -soft/2), 0 well outside, smoothstep across the soft edge."""
    s = np.clip(0.5 - signed / soft, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _hash01(points: np.ndarray, seed: int) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per point, from its position (0.25 mm grid)."""
    q = np.floor(points / 0.25).astype(np.int64)
    h = (q[:, 0] * 73856093) ^ (q[:, 1] * 19349663) ^ (q[:, 2] * 83492791) ^ (seed * 2654435761)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFFFF).astype(np.float64) / float(0x1000000)


def _front_facing(face: Face) -> np.ndarray:
    """1 where the skin faces the front (normal z >= 0.1), fading to 0 at normal z = -0.3."""
    nz = np.asarray(face.skin.vertex_normals)[:, 2]
    return np.clip((nz + 0.3) / 0.4, 0.0, 1.0)


def brow_density(face: Face, *, seed: int = 0) -> np.ndarray | None:
    """(n_skin,) eyebrow hair density in [0, 1] (read-only), or None if the face lacks the eye
    corners; computed once per face."""
    return face.memo(("brow_density", seed), lambda: _frozen(_brow_density(face, seed)))


def lip_density(face: Face) -> np.ndarray | None:
    """(n_skin,) vermilion density in [0, 1] (read-only), or None if the face lacks the mouth
    corners; computed once per face."""
    return face.memo(("lip_density",), lambda: _frozen(_lip_density(face)))


def _frozen(a):
    if a is not None:
        a.setflags(write=False)
    return a


def _brow_density(face: Face, seed: int) -> np.ndarray | None:
    if any(name not in face.landmarks for name in BROW_LANDMARKS):
        return None
    v = np.asarray(face.skin.vertices, dtype=np.float64)
    front = _front_facing(face)
    out = np.zeros(len(v))
    for side, sign in (("l", 1.0), ("r", -1.0)):
        inner = face.landmarks[f"eye_inner_corner_{side}"]
        outer = face.landmarks[f"eye_outer_corner_{side}"]
        x_in, x_out = sign * inner[0] - 1.0, sign * outer[0] + 6.0
        if x_out <= x_in:
            continue
        eye_y = 0.5 * (inner[1] + outer[1])
        s = (sign * v[:, 0] - x_in) / (x_out - x_in)  # 0 at the inner end, 1 at the outer
        # centre line: a parabola through (0, 13), (0.65, 19), (1, 13) mm above the eye line
        peak = 0.65
        k = 6.0 / (peak * peak)
        lift = np.where(s < peak, 19.0 - k * (s - peak) ** 2,
                        19.0 - 6.0 * ((s - peak) / (1.0 - peak)) ** 2)
        half = 5.0 - 3.0 * np.clip(s, 0.0, 1.0)
        across = np.abs(v[:, 1] - (eye_y + lift)) - half
        along = np.maximum(-s, s - 1.0) * (x_out - x_in)
        depth_ok = v[:, 2] > min(inner[2], outer[2]) - 12.0
        d = _smooth_inside(np.maximum(across, along), 2.0) * front * depth_ok
        out = np.maximum(out, d)
    texture = 0.7 + 0.3 * _hash01(v, seed)
    return np.clip(out * texture, 0.0, 1.0)


def _lip_density(face: Face) -> np.ndarray | None:
    if any(name not in face.landmarks for name in LIP_LANDMARKS):
        return None
    v = np.asarray(face.skin.vertices, dtype=np.float64)
    left, right = face.landmarks["mouth_corner_l"], face.landmarks["mouth_corner_r"]
    centre = 0.5 * (left + right)
    w = 0.5 * abs(left[0] - right[0])
    if w <= 0:
        return None
    x = (v[:, 0] - centre[0]) / w
    prof = np.clip(1.0 - x * x, 0.0, 1.0) ** 0.6
    dy = v[:, 1] - centre[1]
    height = np.where(dy >= 0, 0.32 * w, 0.40 * w) * prof
    signed = np.maximum(np.abs(dy) - height, (np.abs(x) - 1.0) * w)
    depth_ok = v[:, 2] > min(left[2], right[2]) - 4.0
    return np.clip(_smooth_inside(signed, 1.0) * _front_facing(face) * depth_ok, 0.0, 1.0)
