"""Per-pixel masks and geometry AOVs from primary rays, and the difference mask of a pair.

What the masks *are* is defined here. Stimulus images in the JIT variants get them from their
own render (the ``primaryaov`` integrator traces these very rays inside ``mi.render``, to the
same bits: :mod:`render.integrator`); this second pass serves scalar variants, scenes rendered
with another integrator, and the tests, as the reference.

The tear mask is the fraction of a pixel in which a camera ray's *first* hit is a tear shape:
``n x n`` stratified sub-pixel positions per pixel (cell centres, no randomness), each traced
with ``sensor.sample_ray`` + ``scene.ray_intersect``, one cell of every pixel at a time (so the
rays in memory are one a pixel, whatever ``n``); the hit shape is compared against the tear
shapes. In the JIT variants the comparison is on shape registry ids
(``dr.reinterpret_array(mi.UInt32, si.shape)`` against the same of ``mi.ShapePtr(tear)``), all
rays at once; scalar variants trace ray by ray in Python (same answer, slower).

Depth and normals come from one ray through each pixel's centre: ``depth`` is the distance
along the camera's viewing axis (camera-space z, millimetres), ``normal`` the world-space
shading normal; pixels that see nothing hold 0 in both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PrimaryAovs:
    """What primary rays see: tear coverage, depth and normals, each (h, w) or (h, w, 3)."""

    tear_mask: np.ndarray
    depth: np.ndarray
    normal: np.ndarray


def _film_size(sensor) -> tuple[int, int]:
    size = sensor.film().crop_size()
    return int(size[0]), int(size[1])


def cell_positions(width: int, height: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The film x of cell column ``c`` of pixel column ``x`` at ``[x * n + c]`` (``width * n``
    float32), and the film y likewise (``height * n``): the positions :func:`_positions`
    traces, for the ``primaryaov`` integrator to gather (:mod:`render.integrator`)."""
    cells = (np.arange(n) % n + 0.5) / n
    xs = (np.arange(width)[:, None] + cells[None, :]) / width
    ys = (np.arange(height)[:, None] + cells[None, :]) / height
    return xs.ravel().astype(np.float32), ys.ravel().astype(np.float32)


def _positions(width: int, height: int, n: int, k: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Film positions in [0, 1]^2 of cell ``k`` (row-major) of the n x n cells of every pixel,
    its centre, pixel-major (h, w)."""
    sx, sy = (k % n + 0.5) / n, (k // n + 0.5) / n
    px, py = np.meshgrid(np.arange(width), np.arange(height))  # (h, w)
    return ((px + sx) / width).ravel(), ((py + sy) / height).ravel()


def _camera(sensor) -> tuple[np.ndarray, np.ndarray]:
    """The camera's position and unit viewing direction (world)."""
    m = np.array(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
    f = m[:3, 2]
    return m[:3, 3], f / np.linalg.norm(f)


def _trace_jit(scene, sensor, x, y, tear_shapes):
    import drjit as dr
    import mitsuba as mi

    pos = mi.Point2f(mi.Float(x.astype(np.float32)), mi.Float(y.astype(np.float32)))
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    si = scene.ray_intersect(ray)
    valid = si.is_valid()
    hit_id = dr.reinterpret_array(mi.UInt32, si.shape)
    is_tear = mi.Bool(False)
    for shape in tear_shapes:
        is_tear |= valid & (hit_id == dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape)))
    n = si.sh_frame.n
    return (
        np.array(is_tear, dtype=bool),
        np.array(valid, dtype=bool),
        np.where(np.array(valid, dtype=bool)[:, None],
                 np.stack([np.array(si.p.x), np.array(si.p.y), np.array(si.p.z)], -1), 0.0).astype(np.float64),
        np.stack([np.array(n.x), np.array(n.y), np.array(n.z)], -1).astype(np.float64),
    )


def _trace_scalar(scene, sensor, x, y, tear_shapes):
    import mitsuba as mi

    tear_ids = {s.id() for s in tear_shapes}
    count = len(x)
    is_tear = np.zeros(count, bool)
    valid = np.zeros(count, bool)
    hit = np.zeros((count, 3))
    nrm = np.zeros((count, 3))
    for i in range(count):
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(float(x[i]), float(y[i])), mi.Point2f(0.5, 0.5))
        si = scene.ray_intersect(ray)
        if si.is_valid():
            valid[i] = True
            hit[i] = [si.p.x, si.p.y, si.p.z]
            n = si.sh_frame.n
            nrm[i] = [n.x, n.y, n.z]
            is_tear[i] = si.shape is not None and si.shape.id() in tear_ids
    return is_tear, valid, hit, nrm


def _trace(scene, sensor, x, y, tear_shapes):
    import mitsuba as mi

    if mi.variant().startswith("scalar"):
        return _trace_scalar(scene, sensor, x, y, tear_shapes)
    return _trace_jit(scene, sensor, x, y, tear_shapes)


def tear_shapes_of(scene, prefix: str = "tear_") -> list:
    """The shapes of ``scene`` whose id starts with ``prefix``."""
    return [s for s in scene.shapes() if s.id().startswith(prefix)]


def tear_coverage(scene, tear_shapes=None, *, subpixels: int = 4) -> np.ndarray:
    """Fraction (h, w) float32 of each pixel where the first thing seen is a tear.

    ``subpixels`` n gives n x n stratified positions per pixel, so values are multiples of 1/n^2.
    """
    sensor = scene.sensors()[0]
    width, height = _film_size(sensor)
    if tear_shapes is None:
        tear_shapes = tear_shapes_of(scene)
    if not tear_shapes:
        return np.zeros((height, width), np.float32)
    n = int(subpixels)
    hits = np.zeros(width * height, np.int32)
    for k in range(n * n):  # one cell of every pixel at a time: a pixel's worth of rays in memory
        x, y = _positions(width, height, n, k)
        hits += _trace(scene, sensor, x, y, tear_shapes)[0]
    return (hits / (n * n)).reshape(height, width).astype(np.float32)


def primary_aovs(scene, tear_shapes=None, *, subpixels: int = 4) -> PrimaryAovs:
    """Tear coverage (see :func:`tear_coverage`), depth and normals for ``scene``'s sensor."""
    sensor = scene.sensors()[0]
    width, height = _film_size(sensor)
    mask = tear_coverage(scene, tear_shapes, subpixels=subpixels)
    x, y = _positions(width, height, 1)
    _, valid, hit, nrm = _trace(scene, sensor, x, y, [])
    origin, forward = _camera(sensor)
    depth = np.where(valid, (hit - origin) @ forward, 0.0)
    nrm = np.where(valid[:, None], nrm, 0.0)
    return PrimaryAovs(
        mask,
        depth.reshape(height, width).astype(np.float32),
        nrm.reshape(height, width, 3).astype(np.float32),
    )


def difference_mask(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(h, w) bool: pixels where two images differ in any channel, to the bit."""
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} vs {b.shape}")
    if a.ndim == 2:
        return a != b
    return np.any(a != b, axis=-1)
