"""The skin's fine relief at close range: pores and fine lines, as a tileable normal map over
texture coordinates in millimetres. Plain numpy; :mod:`render.materials` wraps the skin BSDF in
Mitsuba's ``normalmap`` with it.

Texture coordinates (:func:`skin_uv`)
    A cylindrical projection about the head's vertical axis, in millimetres: ``u = R0 theta /
    T``, ``v = y / T``, with ``theta = atan2(x - x0, z - z0)`` (0 straight ahead, growing
    toward the subject's left, +x), ``(x0, z0)`` the centre of the rest skin's bounding box,
    ``R0`` the horizontal distance of the lower lids from that axis (where close-ups look: the
    map is isometric there) and ``T`` = :data:`RELIEF_TILE_MM` the texture's tile. One
    projection, so the face has no seam: the one cut (``theta = +-pi``) runs down the back of
    the head, under the scalp hair; the triangles across it get no relief. On the front,
    (du, dv, n) is right-handed (u toward +x, v toward +y, n toward +z), as Mitsuba's normal
    map expects. A projection stretches the texture where the skin turns away from it (the
    sides of the nose, under the chin and nose): :func:`uv_quality` is 1 where the map is
    within a factor :data:`STRETCH_FADE` ``[0]`` of isometric and fades to 0 at ``[1]``, and
    the renderer fades the relief out with it rather than show streaks. Why not the model's
    own UVs: fxgen's copy of ICT-FaceKit carries none, and an artist's atlas has seams on the
    face that a shared-vertex skin cannot carry without splitting vertices.

The texture (:func:`relief_height`, :func:`relief_normal_map`)
    A periodic height field (mm) on a :data:`RELIEF_TEXTURE_PX` square tile of
    :data:`RELIEF_TILE_MM` (0.025 mm a texel): pores, Gaussian pits of diameter
    :data:`PORE_DIAMETER_MM` (log-uniform), depth :data:`PORE_DEPTH_PER_SIGMA` times their
    width, :data:`PORE_DENSITY_PER_MM2` of them per mm^2 at uniform random places; fine lines,
    grooves :data:`LINE_LENGTH_MM` long, :data:`LINE_WIDTH_MM` wide and
    :data:`LINE_DEPTH_MM` deep, slightly bent and tapered at their ends, :data:`LINE_DENSITY_PER_MM2` per mm^2
    along three direction families 60 degrees apart (skin's rhomboid micro-relief); and a
    faint band-limited undulation. Everything is splatted with wrap-around and blurred by FFT,
    so the tile repeats without a seam. The normal map is ``normalize(-s dh/du, -s dh/dv, 1)``
    for a strength ``s`` (periodic central differences): unit length, mean ``(0, 0, 1)``.
    Deterministic for a seed; built once per (seed, strength) and memoized on the rest face.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from fxgen.errors import InputError
from fxgen.spec.face import MAX_SKIN_RELIEF, REDNESS_REGIONS

#: The scan-based head's default relief strength (the procedural head and user meshes: 0).
DEFAULT_SKIN_RELIEF = 1.0

#: The texture's tile (mm a side) and its size (texels a side).
RELIEF_TILE_MM = 25.6
RELIEF_TEXTURE_PX = 1024
#: Pores: diameter range (mm, log-uniform), count per mm^2, depth per Gaussian sigma.
PORE_DIAMETER_MM = (0.05, 0.2)
PORE_DENSITY_PER_MM2 = 3.0
PORE_DEPTH_PER_SIGMA = 0.55
#: Fine lines: length range (mm), width (Gaussian sigma, mm), depth (mm), count per mm^2.
LINE_LENGTH_MM = (0.5, 2.0)
LINE_WIDTH_MM = 0.03
LINE_DEPTH_MM = 0.008
LINE_DENSITY_PER_MM2 = 0.9
#: A faint undulation: rms height (mm) and correlation length (mm).
UNDULATION_RMS_MM = 0.006
UNDULATION_MM = 0.25
#: uv stretch (surface mm per texture mm, or its anisotropy) where relief starts to fade, and
#: where it is gone.
STRETCH_FADE = (1.8, 3.0)


def check_skin_relief(value) -> float:
    """``value`` as a float in [0, MAX_SKIN_RELIEF]; :class:`InputError` otherwise."""
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not np.isfinite(value) or not 0.0 <= value <= MAX_SKIN_RELIEF):
        raise InputError(f"skin_relief = {value!r} is outside its range [0, {MAX_SKIN_RELIEF:g}]")
    return float(value)


def check_redness(redness) -> dict[str, float]:
    """Redness by region (:data:`fxgen.spec.face.REDNESS_REGIONS`), each in [0, 1], missing
    ones 0; :class:`InputError` naming the key for an unknown region or a value out of range."""
    out = {k: 0.0 for k in REDNESS_REGIONS}
    for k, v in (redness or {}).items():
        if k not in out:
            raise InputError(f"unknown redness region {k!r}; valid: {', '.join(REDNESS_REGIONS)}")
        if (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)
                or not 0.0 <= v <= 1.0):
            raise InputError(f"redness.{k} = {v!r} is outside its range [0, 1]")
        out[k] = float(v)
    return out


def with_skin_relief(face, strength):
    """``face`` with ``params["skin_relief"] = strength`` (checked); ``face`` itself for None."""
    if strength is None:
        return face
    from fxgen.face.model import Face

    params = {**face.params, "skin_relief": check_skin_relief(strength)}
    return Face(face.skin, face.landmarks, face.parts, face.skin_tone, face.source, params,
                face.morphs)


def skin_relief_strength(face) -> float:
    """The face's relief strength: ``params["skin_relief"]``, 0 without it."""
    return float(face.params.get("skin_relief", 0.0) or 0.0)


# --- Texture coordinates ----------------------------------------------------------------------


def _axis(face) -> tuple[float, float, float]:
    """``(x0, z0, R0)`` of the cylindrical projection for the rest face (see the module text)."""
    v = np.asarray(face.skin.vertices, np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    x0, z0 = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[2] + hi[2])
    lids = [face.landmarks[n] for n in ("lower_eyelid_l", "lower_eyelid_r") if n in face.landmarks]
    if lids:
        r0 = float(np.mean([np.hypot(p[0] - x0, p[2] - z0) for p in lids]))
    else:
        front = (v[:, 2] > z0) & (np.abs(v[:, 0] - x0) < 0.25 * (hi[0] - lo[0]))
        r0 = float(np.median(np.hypot(v[front, 0] - x0, v[front, 2] - z0))) if front.any() \
            else 0.5 * (hi[2] - lo[2])
    return float(x0), float(z0), max(r0, 1.0)


def skin_uv(face) -> np.ndarray:
    """(n_skin, 2) float32 texture coordinates of the skin in tiles of :data:`RELIEF_TILE_MM`
    (read-only; found on the rest face, once, so they stay with the skin as it moves)."""
    rest = face.rest_face

    def build():
        x0, z0, r0 = _axis(rest)
        v = np.asarray(rest.skin.vertices, np.float64)
        theta = np.arctan2(v[:, 0] - x0, v[:, 2] - z0)
        uv = np.stack([r0 * theta, v[:, 1]], axis=1) / RELIEF_TILE_MM
        uv = uv.astype(np.float32)
        uv.setflags(write=False)
        return uv

    return rest.memo(("skin_uv",), build)


def uv_stretch(face) -> tuple[np.ndarray, np.ndarray]:
    """Per skin triangle of the rest face, ``(sigma_max, sigma_min)``: the singular values of
    the map from texture millimetres to surface millimetres (1, 1 where it is isometric)."""
    rest = face.rest_face
    v = np.asarray(rest.skin.vertices, np.float64)
    f = np.asarray(rest.skin.faces, np.int64)
    uv = skin_uv(rest).astype(np.float64) * RELIEF_TILE_MM
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-12
    det = np.where(ok, det, 1.0)
    # J = [e1 e2] @ inv([d1 d2]): surface mm per texture mm (3 x 2)
    ju = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / det[:, None]
    jv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) / det[:, None]
    a, b, c = (ju * ju).sum(1), (ju * jv).sum(1), (jv * jv).sum(1)
    root = np.sqrt(np.maximum((a - c) ** 2 + 4 * b * b, 0.0))
    smax = np.sqrt(np.maximum(0.5 * (a + c + root), 0.0))
    smin = np.sqrt(np.maximum(0.5 * (a + c - root), 0.0))
    smax = np.where(ok, smax, np.inf)
    smin = np.where(ok, smin, 0.0)
    return smax, smin


def uv_quality(face) -> np.ndarray:
    """(n_skin,) float in [0, 1] (read-only): 1 where the skin's texture coordinates are near
    isometric, fading to 0 where they stretch by :data:`STRETCH_FADE` or more and at the
    projection's cut (a vertex of a triangle across it gets 0)."""
    rest = face.rest_face

    def build():
        f = np.asarray(rest.skin.faces, np.int64)
        n = len(rest.skin.vertices)
        smax, smin = uv_stretch(rest)
        worst = np.maximum(smax, 1.0 / np.maximum(smin, 1e-9))
        worst = np.maximum(worst, smax / np.maximum(smin, 1e-9))
        lo, hi = STRETCH_FADE
        t = np.clip((worst - lo) / (hi - lo), 0.0, 1.0)
        tri_q = 1.0 - t * t * (3.0 - 2.0 * t)
        uv = skin_uv(rest)
        span = uv[f, 0].max(axis=1) - uv[f, 0].min(axis=1)
        r0 = _axis(rest)[2]
        cut = span > 0.5 * np.pi * r0 / RELIEF_TILE_MM  # wraps around theta = +-pi
        # per vertex: the worst of its triangles (so no triangle interpolates into a bad one)
        q = np.ones(n)
        np.minimum.at(q, f.ravel(), np.repeat(np.where(cut, 0.0, tri_q), 3))
        q.setflags(write=False)
        return q

    return rest.memo(("skin_uv_quality",), build)


# --- The texture ------------------------------------------------------------------------------


def _splat(img: np.ndarray, rows, cols, weights) -> None:
    """Add ``weights`` at fractional texel positions (bilinear, wrapping around the tile)."""
    n = img.shape[0]
    r0, c0 = np.floor(rows).astype(np.int64), np.floor(cols).astype(np.int64)
    fr, fc = rows - r0, cols - c0
    for dr, dc, w in ((0, 0, (1 - fr) * (1 - fc)), (1, 0, fr * (1 - fc)),
                      (0, 1, (1 - fr) * fc), (1, 1, fr * fc)):
        np.add.at(img, ((r0 + dr) % n, (c0 + dc) % n), weights * w)


def _gauss_hat(n: int, sigma_px: float) -> np.ndarray:
    """The Fourier transform of a unit-integral periodic Gaussian of ``sigma_px`` texels."""
    f = np.fft.fftfreq(n)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    return np.exp(-2.0 * np.pi ** 2 * sigma_px ** 2 * f2)


@lru_cache(maxsize=4)
def _relief_height(seed: int, size: int, tile_mm: float) -> np.ndarray:
    rng = np.random.default_rng([int(seed), 0x9025])
    px = tile_mm / size  # mm per texel
    area = tile_mm * tile_mm
    spectrum = np.zeros((size, size), np.complex128)

    # pores: Gaussian pits, grouped by width so each group is one FFT
    n_pores = rng.poisson(PORE_DENSITY_PER_MM2 * area)
    lo, hi = np.log(PORE_DIAMETER_MM[0]), np.log(PORE_DIAMETER_MM[1])
    diam = np.exp(rng.uniform(lo, hi, n_pores))
    rows, cols = rng.uniform(0, size, n_pores), rng.uniform(0, size, n_pores)
    depth_jitter = rng.uniform(0.6, 1.4, n_pores)
    sigma = diam / 3.0  # mm: the pit's visible diameter is about 3 sigma
    edges = np.exp(np.linspace(lo, hi, 7))
    which = np.clip(np.searchsorted(edges, diam) - 1, 0, 5)
    for k in range(6):
        sel = which == k
        if not sel.any():
            continue
        s_px = float(np.exp(0.5 * (np.log(edges[k]) + np.log(edges[k + 1])))) / 3.0 / px
        imp = np.zeros((size, size))
        depth = PORE_DEPTH_PER_SIGMA * sigma[sel] * depth_jitter[sel]
        _splat(imp, rows[sel], cols[sel], -depth * 2.0 * np.pi * s_px ** 2)
        spectrum += np.fft.fft2(imp) * _gauss_hat(size, s_px)

    # fine lines: tapered grooves along three direction families
    n_lines = rng.poisson(LINE_DENSITY_PER_MM2 * area)
    base = rng.uniform(0.0, np.pi)
    angle = base + rng.integers(0, 3, n_lines) * (np.pi / 3.0) + rng.normal(0.0, 0.18, n_lines)
    length = rng.uniform(*LINE_LENGTH_MM, n_lines) / px
    r_c, c_c = rng.uniform(0, size, n_lines), rng.uniform(0, size, n_lines)
    depth = LINE_DEPTH_MM * rng.uniform(0.5, 1.5, n_lines)
    step = 0.5  # texels between samples along a line
    counts = np.maximum(2, np.ceil(length / step).astype(np.int64))
    line = np.repeat(np.arange(n_lines), counts)
    start = np.cumsum(counts) - counts
    t = (np.arange(counts.sum()) - np.repeat(start, counts)) / np.repeat(counts - 1, counts)
    along = (t - 0.5) * length[line]
    bend = rng.normal(0.0, 0.12, n_lines)[line] * length[line] * ((2.0 * t - 1.0) ** 2 - 1.0 / 3.0)
    sin, cos = np.sin(angle[line]), np.cos(angle[line])
    rows_l = r_c[line] + along * sin + bend * cos
    cols_l = c_c[line] + along * cos - bend * sin
    s_px = LINE_WIDTH_MM / px
    taper = np.sqrt(np.sin(np.pi * t))
    imp = np.zeros((size, size))
    _splat(imp, rows_l, cols_l, -depth[line] * taper * step * np.sqrt(2.0 * np.pi) * s_px)
    spectrum += np.fft.fft2(imp) * _gauss_hat(size, s_px)

    # a faint undulation
    noise = np.fft.fft2(rng.standard_normal((size, size)))
    und = np.real(np.fft.ifft2(noise * _gauss_hat(size, UNDULATION_MM / px)))
    h = np.real(np.fft.ifft2(spectrum)) + und * (UNDULATION_RMS_MM / (und.std() + 1e-12))
    h -= h.mean()
    h.setflags(write=False)
    return h


def relief_height(seed: int, *, size: int = RELIEF_TEXTURE_PX,
                  tile_mm: float = RELIEF_TILE_MM) -> np.ndarray:
    """(size, size) float64 height (mm, mean 0, read-only) of the skin's pores and fine lines
    over one periodic tile (rows along v, columns along u; see the module text)."""
    return _relief_height(int(seed), int(size), float(tile_mm))


def relief_normal_map(seed: int, strength: float = DEFAULT_SKIN_RELIEF, *,
                      size: int = RELIEF_TEXTURE_PX,
                      tile_mm: float = RELIEF_TILE_MM) -> np.ndarray:
    """(size, size, 3) float32 unit normals in the tangent frame (x along u, y along v, z out
    of the skin) of :func:`relief_height` with its slopes times ``strength``."""
    h = relief_height(seed, size=size, tile_mm=tile_mm) * float(strength)
    px = tile_mm / size
    dh_du = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) / (2.0 * px)
    dh_dv = (np.roll(h, -1, axis=0) - np.roll(h, 1, axis=0)) / (2.0 * px)
    n = np.stack([-dh_du, -dh_dv, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n.astype(np.float32)


def face_relief_seed(face) -> int:
    seed = face.params.get("seed")
    return 0 if seed is None else int(seed)


def skin_normal_map(face) -> np.ndarray | None:
    """The face's relief normal map (:func:`relief_normal_map` of its seed and strength;
    read-only), once per rest face; None where the strength is 0."""
    strength = skin_relief_strength(face)
    if strength <= 0.0:
        return None
    rest = face.rest_face

    def build():
        n = relief_normal_map(face_relief_seed(rest), strength)
        n.setflags(write=False)
        return n

    from fxgen.face.cache import stored  # about a second per face: kept across runs too

    return rest.memo(("skin_normal_map", strength), lambda: stored(
        rest, "skin_normal_map", [face_relief_seed(rest), float(strength)], build))
