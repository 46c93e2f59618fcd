"""The scan-based head's eyes: each eye's frame, texture coordinates and procedural textures.

Plain numpy (no Mitsuba): :mod:`render.materials` turns what is here into BSDF dicts.

The ICT-FaceKit eye is two closed shells. The *outer* shell is the sclera, and the cornea where
it bulges (about 1.5-1.8 mm) in front of the *inner* shell; the inner shell carries the iris,
a nearly flat disc out to about 6 mm from the axis with the pupil a short tube into the eye.

Frame (:func:`eye_frame`). The centre is the outer shell's bounding-box centre. The axis points
from it to the cornea: the centroid of the outer shell's front vertices (within 40 degrees of
its vertex farthest from the centre in the half facing the world's +z: the farthest overall
can lie at the back) weighted by how far they stand off the inner shell (the bulge), which is symmetric about
the optical axis. The
limbus radius is :data:`LIMBUS_BEYOND_CONTACT_MM` beyond where that stand-off falls to
:data:`LIMBUS_SEPARATION_MM` (measured from the axis, in the plane perpendicular to it): the
model's iris disc runs about that far past the shells' contact.

Texture coordinates (:func:`eye_uv`). An axial projection that is exactly linear on the front:
a point at ``rho`` mm from the axis in direction ``phi`` maps to ``0.5 + g(s) (cos phi, sin
phi)``, with ``s = rho`` in front of the centre and ``s = 2 R - rho`` behind it (``R`` the
shell's largest ``rho``), ``g`` linear up to :data:`UV_FRONT_MM` (``g = UV_FRONT``) and slower
beyond. The front of the eye (iris, cornea, limbus) is therefore mapped linearly, which
triangles interpolate exactly, and the back (always sclera) folds out towards the texture's
edge, continuously, so no triangle spans a jump. Both shells of an eye use the same frame, so
the clear cornea and the iris under it line up. Texture coordinates are found on the face's
rest shape (:attr:`fxgen.face.model.Face.rest_face`) and then stay with their vertices: when
a blendshape dilates the pupil or turns the eye, the textures move with the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The stand-off of the outer shell from the inner one (mm) that marks the limbus.
LIMBUS_SEPARATION_MM = 0.3
#: How far beyond that mark the model's iris disc (and so the clear cornea) still runs, mm.
LIMBUS_BEYOND_CONTACT_MM = 0.5
#: Range (mm) the limbus radius is clamped to, and the value without an inner shell.
LIMBUS_RANGE_MM = (4.8, 6.2)
DEFAULT_LIMBUS_MM = 5.6
#: Width (mm) of the clear cornea's fade into the opaque sclera, centred on the limbus.
LIMBUS_FADE_MM = 0.7
#: The texture's linear front zone: ``UV_FRONT_MM`` from the axis is ``UV_FRONT`` in uv.
UV_FRONT_MM = 8.0
UV_FRONT = 0.45
#: Pupil diameter (mm) painted on the iris at rest (the model's own pupil tube is ~2.8 mm and
#: lies inside it).
PUPIL_DIAMETER_MM = 3.8
#: How far beyond the limbus (mm) the iris texture runs before the inner shell turns sclera.
IRIS_OVERHANG_MM = 0.5
#: The default iris: a medium brown (linear sRGB diffuse albedo), and the inner shell's sclera.
BROWN_IRIS = (0.13, 0.065, 0.028)
INNER_SCLERA = (0.70, 0.66, 0.62)
#: The sclera: warm white (linear sRGB), a little pinker towards the canthi and greyer at the
#: limbus, where it thins and lets the dark uvea show through.
SCLERA_ALBEDO = (0.70, 0.645, 0.585)
#: Per unit of skin tone, how much darker and warmer the sclera gets (conjunctival melanin is
#: more common in darker-skinned people), per channel.
SCLERA_TONE_DARKENING = (0.10, 0.13, 0.18)
SCLERA_CANTHUS_TINT = (1.0, 0.86, 0.82)
LIMBUS_SHADE = 0.55
#: Texture sizes (pixels a side).
IRIS_TEXTURE_PX = 1024
SCLERA_TEXTURE_PX = 512


@dataclass(frozen=True)
class EyeFrame:
    """Where an eye is and where it looks.

    Attributes
    ----------
    centre : (3,) float
        Centre of the outer shell (mm).
    axis : (3,) float
        Unit vector from the centre through the cornea.
    right, up : (3,) float
        Unit vectors completing the frame (``up`` towards world +y, ``right = up x axis``).
    limbus_mm : float
        Radius of the clear cornea, from the axis.
    """

    centre: np.ndarray
    axis: np.ndarray
    right: np.ndarray
    up: np.ndarray
    limbus_mm: float

    def local(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, h)`` of ``points`` (n, 3): across (right, up) and along the axis (mm)."""
        d = np.asarray(points, np.float64) - self.centre
        return d @ self.right, d @ self.up, d @ self.axis


def _frame_from_axis(centre, axis, limbus_mm) -> EyeFrame:
    axis = axis / np.linalg.norm(axis)
    up = np.array([0.0, 1.0, 0.0]) - axis[1] * axis
    up /= np.linalg.norm(up)
    right = np.cross(up, axis)
    return EyeFrame(np.asarray(centre, np.float64), axis, right, up, float(limbus_mm))


def eye_frame(outer_vertices, inner_vertices=None, inner_faces=None) -> EyeFrame:
    """The :class:`EyeFrame` of an eye from its outer shell (n, 3) and, if given, its inner
    shell (vertices and faces) for the cornea's bulge and the limbus."""
    V = np.asarray(outer_vertices, np.float64)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    d = V - centre
    r = np.linalg.norm(d, axis=1)
    # The first guess: the farthest vertex from the centre in the half facing the world's front
    # (+z). The farthest vertex overall can lie at the back: an identity that lengthens the
    # shell behind (the optic stub) would turn the eye round, and the iris with it.
    facing = d[:, 2] > 0.0
    k = np.argmax(np.where(facing, r, -np.inf)) if facing.any() else np.argmax(r)
    axis = d[k] / r[k]
    if inner_vertices is None:
        return _frame_from_axis(centre, axis, DEFAULT_LIMBUS_MM)
    from fxgen.proximity import SurfaceIndex

    _, sep, _, _ = SurfaceIndex(np.asarray(inner_vertices, np.float64),
                                np.asarray(inner_faces)).closest(V)
    front = d @ axis > np.cos(np.radians(40.0)) * r
    w = np.clip(sep - 0.2, 0.0, None) * front
    if w.sum() > 0:
        axis = (w[:, None] * d).sum(axis=0)
    frame = _frame_from_axis(centre, axis, DEFAULT_LIMBUS_MM)
    x, y, _ = frame.local(V)
    rho = np.hypot(x, y)
    # the limbus: the radius where the mean stand-off, in 0.5 mm rings, falls below the mark
    limbus = DEFAULT_LIMBUS_MM
    edges = np.arange(2.0, 8.01, 0.5)
    means = [sep[front & (rho >= a) & (rho < a + 0.5)] for a in edges[:-1]]
    means = np.array([m.mean() if len(m) else np.nan for m in means])
    mids = edges[:-1] + 0.25
    ok = np.isfinite(means)
    below = np.where(ok & (means < LIMBUS_SEPARATION_MM))[0]
    if len(below) and below[0] > 0 and ok[below[0] - 1]:
        k = below[0]
        a, b = means[k - 1], means[k]
        limbus = mids[k - 1] + (a - LIMBUS_SEPARATION_MM) / (a - b) * (mids[k] - mids[k - 1])
        limbus += LIMBUS_BEYOND_CONTACT_MM
    limbus = float(np.clip(limbus, *LIMBUS_RANGE_MM))
    return _frame_from_axis(centre, frame.axis, limbus)


def eye_uv(vertices, frame: EyeFrame) -> np.ndarray:
    """(n, 2) float32 texture coordinates of a shell's vertices (see the module text)."""
    x, y, h = frame.local(vertices)
    rho = np.hypot(x, y)
    big = max(float(rho.max()), UV_FRONT_MM + 1e-3)
    s = np.where(h >= 0.0, rho, 2.0 * big - rho)
    g = np.where(s <= UV_FRONT_MM, UV_FRONT * s / UV_FRONT_MM,
                 UV_FRONT + (0.5 - UV_FRONT) * (s - UV_FRONT_MM) / (2.0 * big - UV_FRONT_MM))
    scale = np.where(rho > 1e-9, g / np.maximum(rho, 1e-9), UV_FRONT / UV_FRONT_MM)
    return np.stack([0.5 + scale * x, 0.5 + scale * y], axis=1).astype(np.float32)


def texel_positions(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For a ``size`` x ``size`` texture: each texel's ``(x, y)`` mm in the eye plane (front
    zone; meaningless beyond) and whether it lies in the linear front zone.

    Row 0 is uv v = 0 (Mitsuba's bitmap lookup maps v to rows in this order, and its textures
    here are symmetric enough that a flip would not show).
    """
    c = (np.arange(size) + 0.5) / size - 0.5
    u, v = np.meshgrid(c, c)
    mm = UV_FRONT_MM / UV_FRONT
    return u * mm, v * mm, np.hypot(u, v) <= UV_FRONT


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def cornea_weight(rho_mm, limbus_mm: float, *, front=True) -> np.ndarray:
    """How clear the outer shell is at ``rho_mm`` from the axis: 1 over the cornea, 0 over the
    sclera, a smooth fade :data:`LIMBUS_FADE_MM` wide across the limbus; 0 wherever ``front``
    is False (behind the eye's centre)."""
    half = 0.5 * LIMBUS_FADE_MM
    w = 1.0 - _smoothstep(limbus_mm - half, limbus_mm + half, np.asarray(rho_mm, np.float64))
    return np.where(front, w, 0.0)


def cornea_weight_at(vertices, frame: EyeFrame) -> np.ndarray:
    """(n,) :func:`cornea_weight` at points (n, 3) of the outer shell."""
    x, y, h = frame.local(vertices)
    return cornea_weight(np.hypot(x, y), frame.limbus_mm, front=h > 0.0)


def cornea_mask_texture(limbus_mm: float, size: int = IRIS_TEXTURE_PX) -> np.ndarray:
    """(size, size, 1) float32: the clear cornea's weight over the outer shell's uv."""
    x, y, front = texel_positions(size)
    return cornea_weight(np.hypot(x, y), limbus_mm, front=front)[..., None].astype(np.float32)


# --- Procedural textures ----------------------------------------------------------------------


def _polar_noise(rng, n_r: int, n_phi: int, sigma_r: float, sigma_phi: float) -> np.ndarray:
    """Gaussian noise on a (radius, angle) grid, smoothed by ``sigma`` cells (periodic in the
    angle, and, harmlessly, in the radius), scaled to unit standard deviation."""
    a = rng.standard_normal((n_r, n_phi))
    fr = np.fft.fftfreq(n_r)[:, None]
    fp = np.fft.fftfreq(n_phi)[None, :]
    k = np.exp(-2.0 * np.pi**2 * ((fr * sigma_r) ** 2 + (fp * sigma_phi) ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(a) * k))
    return out / (out.std() + 1e-12)


def _sample_polar(grid, r_norm, phi):
    """Bilinear lookup of ``grid`` (n_r, n_phi) at ``r_norm`` in [0, 1] and angle ``phi``."""
    from scipy.ndimage import map_coordinates

    n_r, n_phi = grid.shape
    rr = np.clip(r_norm, 0.0, 1.0) * (n_r - 1)
    pp = (phi % (2 * np.pi)) / (2 * np.pi) * n_phi
    wrapped = np.concatenate([grid, grid[:, :1]], axis=1)
    return map_coordinates(wrapped, [rr.ravel(), pp.ravel()], order=1,
                           mode="nearest").reshape(np.shape(r_norm))


def iris_color(seed: int) -> np.ndarray:
    """A seeded medium-to-dark brown around :data:`BROWN_IRIS` (linear sRGB, (3,))."""
    rng = np.random.default_rng([int(seed), 0x1215])
    base = np.asarray(BROWN_IRIS)
    bright = np.exp(rng.normal(0.0, 0.18))
    warm = np.array([1.0, np.exp(rng.normal(0.0, 0.08)), np.exp(rng.normal(0.0, 0.12))])
    return base * bright * warm


def iris_texture(seed: int, *, limbus_mm: float = DEFAULT_LIMBUS_MM, color=None,
                 pupil_diameter_mm: float = PUPIL_DIAMETER_MM,
                 size: int = IRIS_TEXTURE_PX) -> np.ndarray:
    """(size, size, 3) float32 linear albedo of an eye's inner shell over its uv: the iris with
    its pattern, the pupil, and white sclera beyond the iris.

    The pattern, in polar coordinates about the axis (``t`` from 0 at the pupil margin to 1 at
    the iris edge, ``limbus_mm + IRIS_OVERHANG_MM``): radial fibres (noise stretched along the
    radius, fine across it), the collarette (a lighter, thicker, wavy ring a third of the way
    out, with a warmer pupillary zone inside it), crypts (dark radially elongated pits near the
    collarette and in the ciliary zone), two or three faint concentric contraction furrows, a
    dark pupillary ruff at the margin and the darker limbal ring at the edge. Deterministic for
    a ``seed``; ``color`` (3,) is the mean colour (default :func:`iris_color` of the seed).
    """
    rng = np.random.default_rng([int(seed), 0x1215, 1])
    base = iris_color(seed) if color is None else np.asarray(color, np.float64)
    x, y, front = texel_positions(size)
    rho = np.hypot(x, y)
    phi = np.arctan2(y, x)
    r_p = 0.5 * pupil_diameter_mm
    r_i = limbus_mm + IRIS_OVERHANG_MM
    t = (rho - r_p) / (r_i - r_p)
    tn = np.clip(t, 0.0, 1.0)

    n_phi = 2048
    fibres = _polar_noise(rng, 96, n_phi, 6.0, 1.2)  # long radially, fine across
    coarse = _polar_noise(rng, 48, n_phi, 3.0, 14.0)
    wobble = _polar_noise(rng, 8, 256, 1.0, 5.0)[0]
    f = _sample_polar(fibres, tn, phi)
    cz = _sample_polar(coarse, tn, phi)
    wob = np.interp((phi % (2 * np.pi)) / (2 * np.pi) * 256, np.arange(257),
                    np.append(wobble, wobble[0]))

    # luminance modulation
    lum = 1.0 + 0.22 * f + 0.10 * cz
    t_col = 0.33 + 0.035 * wob  # the collarette's wavy radius
    collarette = np.exp(-0.5 * ((t - t_col) / 0.035) ** 2)
    lum *= 1.0 + 0.45 * collarette
    for k in range(int(rng.integers(2, 4))):  # contraction furrows in the ciliary zone
        tf = 0.62 + 0.12 * k + 0.02 * wob
        lum *= 1.0 - 0.18 * np.exp(-0.5 * ((t - tf) / 0.012) ** 2)
    # crypts: dark, radially elongated pits
    crypt = np.zeros_like(rho)
    n_crypts = int(rng.integers(18, 34))
    for _ in range(n_crypts):
        tc = float(np.clip(rng.normal(0.42, 0.12), 0.2, 0.85))
        pc = rng.uniform(0.0, 2 * np.pi)
        length, width = rng.uniform(0.05, 0.12), rng.uniform(0.05, 0.11)
        dphi = np.angle(np.exp(1j * (phi - pc)))
        q = ((t - tc) / length) ** 2 + (dphi / width) ** 2
        crypt = np.maximum(crypt, np.exp(-2.0 * q) * rng.uniform(0.4, 0.8))
    lum *= 1.0 - 0.7 * crypt
    lum *= 1.0 - 0.55 * _smoothstep(0.78, 1.0, t)  # the limbal ring
    lum *= 1.0 - 0.5 * np.exp(-0.5 * (t / 0.03) ** 2)  # the pupillary ruff
    lum = np.clip(lum, 0.05, None)

    # hue: a warmer, more orange pupillary zone, a slightly greyer ciliary rim
    inner = 1.0 - _smoothstep(t_col - 0.05, t_col + 0.05, t)
    hue = np.stack([1.0 + 0.25 * inner, 1.0 + 0.05 * inner, 1.0 - 0.25 * inner], axis=-1)
    rim = _smoothstep(0.8, 1.0, t)[..., None]
    hue = hue * (1.0 - 0.3 * rim) + 0.3 * rim * np.array([0.8, 0.85, 1.1])
    iris = base * hue * lum[..., None]

    pupil = np.full(3, 0.008)
    sclera = np.asarray(INNER_SCLERA)
    # soft pupil margin (0.05 mm) and soft iris edge (0.1 mm)
    m = _smoothstep(r_p - 0.05, r_p + 0.05, rho)[..., None]
    out = pupil * (1.0 - m) + iris * m
    e = _smoothstep(r_i - 0.1, r_i + 0.1, rho)[..., None]
    out = out * (1.0 - e) + sclera * e
    out = np.where(front[..., None], out, sclera)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def sclera_albedo(tone: float = 0.3) -> np.ndarray:
    """(3,) the sclera's base albedo for a skin tone in [0, 1]."""
    return np.asarray(SCLERA_ALBEDO) * (1.0 - float(tone) * np.asarray(SCLERA_TONE_DARKENING))


#: Conjunctival vessels on the sclera (:func:`sclera_vessels`): how many may show, how many of
#: them show at redness 0, and how strong those are then (1: full); what a full-strength
#: vessel takes from the sclera's albedo per channel (blood under the thin conjunctiva).
SCLERA_VESSEL_COUNT = 64
SCLERA_BASE_VESSELS = 14
SCLERA_VESSEL_FAINT = 0.22
SCLERA_VESSEL_ABSORB = (0.35, 0.86, 0.85)
#: The pink of a red eye white at full sclera redness (linear factor), strongest toward the
#: corners and away from the limbus.
SCLERA_REDNESS_TINT = (1.0, 0.80, 0.78)
#: Lid contact: the sclera darkened by up to LID_CONTACT_DARKEN where the lids touch it,
#: fading out between LID_CONTACT_MM[0] and [1] (mm from the nearest skin).
LID_CONTACT_DARKEN = 0.6
LID_CONTACT_MM = (0.35, 1.4)


def uv_radius(s_mm, shell_radius_mm: float = 12.0):
    """The uv radius (0 on the axis, 0.5 at the back) of a point ``s_mm`` from the axis in the
    unfolded measure of :func:`eye_uv` (``s = rho`` in front, ``2 R - rho`` behind)."""
    big = max(float(shell_radius_mm), UV_FRONT_MM + 1e-3)
    s = np.asarray(s_mm, np.float64)
    return np.where(s <= UV_FRONT_MM, UV_FRONT * s / UV_FRONT_MM,
                    UV_FRONT + (0.5 - UV_FRONT) * (s - UV_FRONT_MM) / (2.0 * big - UV_FRONT_MM))


def sclera_vessels(seed: int, redness: float = 0.0, *, limbus_mm: float = DEFAULT_LIMBUS_MM,
                   shell_radius_mm: float = 12.0, size: int = SCLERA_TEXTURE_PX) -> np.ndarray:
    """(size, size) float in [0, 0.85]: how much conjunctival blood each texel of the outer
    shell's uv shows.

    :data:`SCLERA_VESSEL_COUNT` tortuous vessels run from the fornices (mostly the canthi,
    some from above and below, 10-12.5 mm from the axis, fading in from 10.5 to 9 mm) in toward the limbus, ending 0.3 to
    2.5 mm outside it, a few with a branch; 0.04-0.09 mm wide. The first
    :data:`SCLERA_BASE_VESSELS` always show, at :data:`SCLERA_VESSEL_FAINT` at redness 0; the
    others appear one after another as ``redness`` (0..1) rises, and all grow stronger, to 1
    at redness 1. Deterministic for a ``seed``; the vessels' layout does not depend on
    ``redness``, only their strength.
    """
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng([int(seed), 0x5C1E, 2])
    r = float(np.clip(redness, 0.0, 1.0))
    strength = SCLERA_VESSEL_FAINT + (1.0 - SCLERA_VESSEL_FAINT) * r
    classes = (np.zeros((size, size)), np.zeros((size, size)))  # thin, thick
    step = 0.03  # mm along a vessel
    for i in range(SCLERA_VESSEL_COUNT):
        on = 1.0 if i < SCLERA_BASE_VESSELS else None
        tau = 0.0 if on else rng.uniform(0.05, 0.9)
        side = rng.random()
        phi0 = (rng.normal(0.0, 0.35) + (np.pi if side < 0.42 else 0.0)) if side < 0.84 else \
            rng.choice([0.5, -0.5]) * np.pi + rng.normal(0.0, 0.4)
        s0 = rng.uniform(10.0, 12.5)
        s_end = limbus_mm + rng.uniform(0.3, 2.5)
        thick = rng.random() < 0.35
        amp = rng.uniform(0.6, 1.0) * (1.0 if on else
                                       float(_smoothstep(tau, tau + 0.15, r)))
        paths = [(s0, phi0, s_end, 1.0)]
        if rng.random() < 0.4:  # one branch from part way along
            sb = rng.uniform(s_end + 1.0, s0 - 0.5) if s0 - 0.5 > s_end + 1.0 else s0
            paths.append((sb, None, limbus_mm + rng.uniform(1.0, 4.0), 0.7))
        trail = []
        for k, (s_a, phi_a, s_b, a) in enumerate(paths):
            if k == 0:
                n = max(2, int((s_a - s_b) / step))
                turn = np.cumsum(rng.normal(0.0, 0.5, n)) * step  # a tortuous heading
                drift = np.cumsum(np.sin(turn + rng.uniform(-0.6, 0.6)) * step)
                ss = np.linspace(s_a, s_b, n)
                pp = phi_a + drift / np.maximum(ss, 1.0)
                trail = (ss, pp)
            else:
                ss0, pp0 = trail
                j = int(np.argmin(np.abs(ss0 - s_a)))
                n = max(2, int((ss0[j] - s_b) / step))
                ss = np.linspace(ss0[j], s_b, n)
                side_dir = rng.choice([-1.0, 1.0])
                spread = side_dir * np.radians(rng.uniform(20.0, 45.0))
                pp = pp0[j] + np.cumsum(np.full(n, np.tan(spread) * step)) / np.maximum(ss, 1.0)
                pp += np.cumsum(rng.normal(0.0, 0.3, n)) * step / np.maximum(ss, 1.0)
            if amp <= 0.0:
                continue
            g = uv_radius(ss, shell_radius_mm)
            cols = (0.5 + g * np.cos(pp)) * size - 0.5
            rows = (0.5 + g * np.sin(pp)) * size - 0.5
            d = np.hypot(np.diff(cols, append=cols[-1]), np.diff(rows, append=rows[-1]))
            d[-1] = d[-2] if len(d) > 1 else 1.0
            taper = np.clip((ss - s_b) / 0.6, 0.0, 1.0)  # thins out before it ends
            taper = taper * (1.0 - _smoothstep(9.0, 10.5, ss))  # fades into the fornix
            sig = 1.2 if thick else 0.75
            w = amp * a * taper * d * np.sqrt(2.0 * np.pi) * sig
            img = classes[1 if thick else 0]
            r0, c0 = np.floor(rows).astype(int), np.floor(cols).astype(int)
            fr, fc = rows - r0, cols - c0
            for dr, dc, ww in ((0, 0, (1 - fr) * (1 - fc)), (1, 0, fr * (1 - fc)),
                               (0, 1, (1 - fr) * fc), (1, 1, fr * fc)):
                rr, cc = np.clip(r0 + dr, 0, size - 1), np.clip(c0 + dc, 0, size - 1)
                np.add.at(img, (rr, cc), w * ww)
    out = gaussian_filter(classes[0], 0.75, mode="constant") + \
        gaussian_filter(classes[1], 1.2, mode="constant")
    return np.clip(out * strength, 0.0, 0.85)


def sclera_texture(seed: int, *, limbus_mm: float = DEFAULT_LIMBUS_MM, tone: float = 0.3,
                   size: int = SCLERA_TEXTURE_PX, redness: float = 0.0,
                   shell_radius_mm: float = 12.0) -> np.ndarray:
    """(size, size, 3) float32 linear albedo of the outer shell over its uv: warm white sclera,
    pinker towards the canthi (left and right), faintly mottled, greyer in a ring just outside
    the limbus, with faint conjunctival vessels (:func:`sclera_vessels`); a little darker and
    warmer for darker skin ``tone``. ``redness`` (0..1) brings out more and redder vessels
    and a pink tint toward the corners (:data:`SCLERA_REDNESS_TINT`); 0 adds nothing. Under
    the clear cornea it does not show (the cornea's weight is 1 there)."""
    rng = np.random.default_rng([int(seed), 0x5C1E])
    x, y, front = texel_positions(size)
    rho = np.hypot(x, y)
    phi = np.arctan2(y, x)
    base = sclera_albedo(tone)
    # pink towards the canthi: where the eye is exposed sideways, from ~8 mm out and behind
    side = np.abs(np.cos(phi)) ** 2
    away = np.where(front, _smoothstep(7.0, 11.0, rho), 1.0)
    pink = (side * away)[..., None] * (np.asarray(SCLERA_CANTHUS_TINT) - 1.0) + 1.0
    mottle = 1.0 + 0.03 * _polar_noise(rng, 32, 512, 2.0, 6.0)[
        np.clip((rho / 12.0 * 31).astype(int), 0, 31),
        ((phi % (2 * np.pi)) / (2 * np.pi) * 511).astype(int)]
    ring = np.where(front, np.exp(-0.5 * ((rho - limbus_mm - 0.25) / 0.45) ** 2), 0.0)
    shade = 1.0 - (1.0 - LIMBUS_SHADE) * ring
    tint = np.array([0.92, 0.95, 1.0])  # the limbal ring is a little bluish-grey
    out = base * pink * mottle[..., None] * shade[..., None]
    out = out * (1.0 - ring[..., None] * (1.0 - tint))
    vessels = sclera_vessels(seed, redness, limbus_mm=limbus_mm,
                             shell_radius_mm=shell_radius_mm, size=size)
    out = out * (1.0 - vessels[..., None] * np.asarray(SCLERA_VESSEL_ABSORB))
    if redness > 0.0:
        # the unfolded distance from the axis of each texel (see eye_uv)
        g = np.hypot(*np.meshgrid((np.arange(size) + 0.5) / size - 0.5,
                                  (np.arange(size) + 0.5) / size - 0.5))
        big = max(float(shell_radius_mm), UV_FRONT_MM + 1e-3)
        s_mm = np.where(g <= UV_FRONT, g * UV_FRONT_MM / UV_FRONT,
                        UV_FRONT_MM + (g - UV_FRONT) / (0.5 - UV_FRONT) * (2 * big - UV_FRONT_MM))
        w = (0.3 + 0.7 * np.abs(np.cos(phi))) * _smoothstep(limbus_mm + 0.3, limbus_mm + 4.0, s_mm)
        out = out * (1.0 + float(redness) * w[..., None] * (np.asarray(SCLERA_REDNESS_TINT) - 1.0))
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _surface_samples(vertices, faces, spacing: float) -> np.ndarray:
    """Points on triangles ``faces`` at most about ``spacing`` mm apart (a barycentric grid per
    triangle, finer for larger ones): for nearest-surface distances by a KD-tree."""
    tri = vertices[faces]
    edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    k_of = np.clip(np.ceil(edge / spacing).astype(int), 1, 12)
    out = []
    for k in np.unique(k_of):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1))
        keep = i + j <= k
        b = np.stack([i[keep], j[keep]], axis=1) / k
        w = np.column_stack([1.0 - b.sum(axis=1), b])  # (m, 3)
        t = tri[k_of == k]
        out.append(np.einsum("mk,tkd->tmd", w, t).reshape(-1, 3))
    return np.concatenate(out)


def lid_contact_shade(face, name: str, frame: EyeFrame, size: int = SCLERA_TEXTURE_PX,
                      grid: int = 256) -> np.ndarray:
    """(size, size) float in [1 - LID_CONTACT_DARKEN, 1]: the outer shell's sclera darkened
    where the lids meet the eyeball (a soft dark line along the lid margins: the lid's shadow
    and the tear meniscus's dark edge, which the path tracer alone leaves too faint), from
    each texel's distance to the rest face's skin (:data:`LID_CONTACT_MM`; the skin sampled
    every 0.2 mm). A texel's place on the eye is found on a sphere of the sclera's radius
    through :func:`eye_uv`'s unfolding, on a ``grid``-square raster bilinearly enlarged."""
    from scipy.ndimage import zoom
    from scipy.spatial import cKDTree

    rest = face.rest_face
    shell = np.asarray(rest.parts[name].mesh.vertices, np.float64)
    x, y, _ = frame.local(shell)
    rho = np.hypot(x, y)
    big = max(float(rho.max()), UV_FRONT_MM + 1e-3)
    sclera = rho > frame.limbus_mm + 1.0
    radius = float(np.median(np.linalg.norm(shell[sclera] - frame.centre, axis=1))) \
        if sclera.any() else big
    c = (np.arange(grid) + 0.5) / grid - 0.5
    du, dv = np.meshgrid(c, c)
    g = np.hypot(du, dv)
    s_mm = np.where(g <= UV_FRONT, g * UV_FRONT_MM / UV_FRONT,
                    UV_FRONT_MM + (g - UV_FRONT) / (0.5 - UV_FRONT) * (2 * big - UV_FRONT_MM))
    front = s_mm <= big
    r = np.where(front, s_mm, 2 * big - s_mm)
    r = np.clip(r * radius / big, 0.0, radius)
    hh = np.sqrt(np.maximum(radius ** 2 - r ** 2, 0.0)) * np.where(front, 1.0, -1.0)
    scale = np.where(g > 1e-9, r / np.maximum(g, 1e-9), 0.0)
    pos = (frame.centre + (scale * du)[..., None] * frame.right
           + (scale * dv)[..., None] * frame.up + hh[..., None] * frame.axis)
    skin = np.asarray(rest.skin.vertices, np.float64)
    faces = np.asarray(rest.skin.faces, np.int64)
    lo, hi = shell.min(axis=0) - 5.0, shell.max(axis=0) + 5.0
    near = np.flatnonzero(np.all((skin >= lo) & (skin <= hi), axis=1)[faces].all(axis=1))
    if not len(near):
        return np.ones((size, size))
    d = cKDTree(_surface_samples(skin, faces[near], 0.2)).query(pos.reshape(-1, 3))[0]
    dark = 1.0 - _smoothstep(LID_CONTACT_MM[0], LID_CONTACT_MM[1], d.reshape(grid, grid))
    shade = 1.0 - LID_CONTACT_DARKEN * dark
    return np.clip(zoom(shade, size / grid, order=1, mode="nearest"), 0.0, 1.0)


# --- Per face ---------------------------------------------------------------------------------

#: Part materials that :func:`part_textures` gives textures to.
EYE_MATERIALS = ("eye_outer", "eye_inner")


def _partner(name: str, material: str) -> tuple[str, str]:
    """(outer shell's part name, inner shell's) of the eye that part ``name`` belongs to."""
    stem = name.rsplit(".", 1)[0] if "." in name else name
    return f"{stem}.outer", f"{stem}.inner"


def eye_frame_of(face, name: str) -> EyeFrame:
    """The :class:`EyeFrame` of the eye whose shell is part ``name``, on the face's rest shape
    (computed once per face)."""
    rest = face.rest_face
    part = rest.parts[name]
    outer, inner = _partner(name, part.material)

    def build():
        if outer in rest.parts:
            o = rest.parts[outer].mesh
            i = rest.parts[inner].mesh if inner in rest.parts else None
            return eye_frame(o.vertices, None if i is None else i.vertices,
                             None if i is None else i.faces)
        return eye_frame(part.mesh.vertices)

    return rest.memo(("eye_frame", outer), build)


def _face_seed(face) -> int:
    seed = face.params.get("seed") if hasattr(face, "params") else None
    return 0 if seed is None else int(seed)


def part_textures(face, name: str) -> tuple[dict | None, np.ndarray | None]:
    """``(textures, uv)`` of part ``name``: for an eye shell, its texture arrays by role
    (``"sclera"`` and ``"cornea"`` for the outer shell, ``"iris"`` for the inner one; see
    :func:`render.materials.part_bsdf`) and (n, 2) texture coordinates; ``(None, None)`` for
    any other part. Read-only arrays, computed once per face."""
    part = face.parts[name]
    if part.material not in EYE_MATERIALS:
        return None, None
    rest = face.rest_face

    def build():
        frame = eye_frame_of(face, name)
        uv = eye_uv(rest.parts[name].mesh.vertices, frame)
        seed = _face_seed(face)
        eye_seed = [seed, 1 if "_r" in name.split(".")[0] else 0]
        eye_seed = int(np.random.default_rng(eye_seed).integers(2**31))
        if part.material == "eye_outer":
            redness = float(dict(face.params.get("redness") or {}).get("sclera", 0.0))
            x, y, _ = frame.local(rest.parts[name].mesh.vertices)
            sclera = sclera_texture(eye_seed, limbus_mm=frame.limbus_mm, tone=face.skin_tone,
                                    redness=redness, shell_radius_mm=float(np.hypot(x, y).max()))
            if face.source == "ict":  # its lids hug the eyeball
                sclera = (sclera * lid_contact_shade(face, name, frame)[..., None]).astype(np.float32)
            tex = {"sclera": sclera, "cornea": cornea_mask_texture(frame.limbus_mm)}
        else:
            tex = {"iris": iris_texture(eye_seed, limbus_mm=frame.limbus_mm,
                                        color=iris_color(seed))}
        for a in (uv, *tex.values()):
            a.setflags(write=False)
        return tex, uv

    from fxgen.face.cache import stored  # seconds per face: kept across runs too

    return rest.memo(("eye_textures", name),
                     lambda: stored(rest, "eye_textures", [name], build))
