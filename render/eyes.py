"""The scan-based head's eyes: each eye's frame, texture coordinates and procedural textures.

Plain numpy (no Mitsuba): :mod:`render.materials` turns what is here into BSDF dicts.

The ICT-FaceKit eye is two closed shells. The *outer* shell is the sclera, and the cornea where
it bulges (about 1.5-1.8 mm) in front of the *inner* shell; the inner shell carries the iris,
a nearly flat disc out to about 6 mm from the axis with the pupil a short tube into the eye.

Frame (:func:`eye_frame`). The centre is the outer shell's bounding-box centre. The axis points
from it to the cornea: the centroid of the outer shell's front vertices weighted by how far
they stand off the inner shell (the bulge), which is symmetric about the optical axis. The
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
    axis = d[np.argmax(r)] / r.max()  # the most forward bulge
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


def sclera_texture(seed: int, *, limbus_mm: float = DEFAULT_LIMBUS_MM, tone: float = 0.3,
                   size: int = SCLERA_TEXTURE_PX) -> np.ndarray:
    """(size, size, 3) float32 linear albedo of the outer shell over its uv: warm white sclera,
    pinker towards the canthi (left and right), faintly mottled, greyer in a ring just outside
    the limbus; a little darker and warmer for darker skin ``tone``. Under the clear cornea it
    does not show (the cornea's weight is 1 there)."""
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
    return np.clip(out, 0.0, 1.0).astype(np.float32)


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
            tex = {"sclera": sclera_texture(eye_seed, limbus_mm=frame.limbus_mm,
                                            tone=face.skin_tone),
                   "cornea": cornea_mask_texture(frame.limbus_mm)}
        else:
            tex = {"iris": iris_texture(eye_seed, limbus_mm=frame.limbus_mm,
                                        color=iris_color(seed))}
        for a in (uv, *tex.values()):
            a.setflags(write=False)
        return tex, uv

    return rest.memo(("eye_textures", name), build)
