"""Stand-in faces for benchmarks and tests: simple closed or open surfaces with landmarks.

They are not heads; they have the shape and scale features need (a curved skin in millimetres,
landmarks on it) and build in milliseconds.
"""

from __future__ import annotations

import numpy as np
import trimesh

from fxgen.face.model import Face

__all__ = ["EGG_AXES", "egg", "grid_face"]

#: Semi-axes of the egg (mm): 144 x 216 x 180 mm, about a head's size.
EGG_AXES = (72.0, 108.0, 90.0)
#: Radius of curvature of the grid face's paraboloid cap, mm.
GRID_CURVATURE_MM = 120.0


def egg(subdivisions: int = 5, tone: float = 0.3, *, source: str = "egg") -> Face:
    """An ellipsoid skin (an icosphere scaled to :data:`EGG_AXES`), a ``nose_tip`` landmark at
    its front, no parts."""
    sph = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    skin = trimesh.Trimesh(sph.vertices * np.asarray(EGG_AXES), sph.faces, process=False)
    return Face(skin, {"nose_tip": [0.0, 0.0, EGG_AXES[2]]}, skin_tone=tone, source=source)


def _cap_z(x, y):
    return -(x * x + y * y) / (2.0 * GRID_CURVATURE_MM)


def grid_face(x_range, y_range, spacing: float, landmarks_xy: dict) -> Face:
    """A regular triangle grid over ``x_range`` x ``y_range`` (mm) on the shallow paraboloid cap
    ``z = -(x^2 + y^2) / 240``, with landmarks at the given (x, y) on it."""
    xs = np.arange(x_range[0], x_range[1] + 1e-9, spacing)
    ys = np.arange(y_range[0], y_range[1] + 1e-9, spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    v = np.stack([gx.ravel(), gy.ravel(), _cap_z(gx, gy).ravel()], axis=1)
    nx, ny = len(xs), len(ys)
    i = (np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]).ravel()
    f = np.concatenate([np.stack([i, i + 1, i + nx + 1], 1), np.stack([i, i + nx + 1, i + nx], 1)])
    skin = trimesh.Trimesh(v, f, process=False)
    lm = {k: (x, y, float(_cap_z(x, y))) for k, (x, y) in landmarks_xy.items()}
    return Face(skin, lm, source="grid")
