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
    corners or has eyebrow hair strands (:func:`fxgen.face.hair.hair_groups`: then the brows
    are hair, not paint); computed once per rest face, so it moves with the skin."""
    from fxgen.face.hair import hair_groups

    if "brows" in hair_groups(face):
        return None
    rest = face.rest_face  # painted on the skin at rest, so it moves with the skin
    return rest.memo(("brow_density", seed), lambda: _frozen(_brow_density(rest, seed)))


def lip_density(face: Face) -> np.ndarray | None:
    """(n_skin,) vermilion density in [0, 1] (read-only), or None if the face lacks the mouth
    corners; computed once per rest face (:attr:`~fxgen.face.model.Face.rest_face`), so the
    lips' colour stays on the lips as an expression moves them."""
    rest = face.rest_face
    return rest.memo(("lip_density",), lambda: _frozen(_lip_density(rest)))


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


# --- Complexion and mucosa of the scan-based head ---------------------------------------------
#
# Real skin is not one colour: the cheeks, the nose and the ears are redder (more superficial
# blood), the skin under and around the eyes darker and more purple-brown (thin skin over the
# orbicularis and its vessels, and more melanin), and the inside of the mouth and the
# conjunctival pockets of the eye sockets are mucosa. Densities in [0, 1] per skin vertex, as
# smooth functions of position relative to the landmarks, found on the face's rest shape (so
# they stay with the skin when an expression moves it) and computed once per face. Only for the
# scan-based head (``face.source == "ict"``): the procedural head and users' meshes keep their
# look (these functions give None for them).

#: The landmarks the complexion densities are placed from.
COMPLEXION_LANDMARKS = ("cheek_l", "cheek_r", "nose_tip", "lower_eyelid_l", "lower_eyelid_r",
                        *BROW_LANDMARKS)
#: Names of the complexion densities, in the order :func:`complexion_densities` gives them.
COMPLEXION_REGIONS = ("cheek", "nose", "ear", "periorbital", "lips")
#: How deep into a socket (mm from its rim) the mucosa reaches full density.
MUCOSA_RAMP_MM = 3.0


def _gauss(v: np.ndarray, centre, sigma) -> np.ndarray:
    d = (v - np.asarray(centre, float)) / np.asarray(sigma, float)
    return np.exp(-0.5 * np.sum(d * d, axis=1))


def complexion_densities(face: Face) -> dict[str, np.ndarray] | None:
    """Per-region (n_skin,) densities in [0, 1] (read-only), by :data:`COMPLEXION_REGIONS`:

    ``cheek``
        A broad soft patch over each malar eminence: a Gaussian about the cheek landmark raised
        3 mm, sigma 12 mm across and 9 mm up and down.
    ``nose``
        The nose tip and alae: a Gaussian about the nose tip, sigma 8 mm across, 7 mm up and
        down, 10 mm deep.
    ``ear``
        The outer ears: where the skin stands out more than 27-33 mm (soft) beyond the outer
        eye corners sideways, within a 36 x 26 mm (height x depth, half axes) ellipse about a
        point 16 mm below the eye line and 88 mm behind the outer corners.
    ``periorbital``
        Around each eye (an ellipse about the corners' midpoint, 7 mm beyond the corners, 9 mm
        above and 13 mm below, soft 5 mm edge) at 0.5, and the lower lid's hollow (a Gaussian
        4 mm below the lower-eyelid landmark, sigma 9 x 4 mm) up to 1.
    ``lips``
        The vermilion (:func:`lip_density` of the rest shape; zeros without mouth corners),
        for the scan-based head's redder lips on top of the renderer's general lip tint.

    All but ``ear`` only on skin facing the front. None for a face that is not the scan-based
    head or lacks :data:`COMPLEXION_LANDMARKS`.
    """
    rest = face.rest_face
    if rest.source != "ict" or any(n not in rest.landmarks for n in COMPLEXION_LANDMARKS):
        return None
    return rest.memo(("complexion_densities",), lambda: _complexion(rest))


def _eye_ring(v, inner, outer, *, pad: float, up: float, down: float, gain: float):
    """A soft ring about an eye (the ellipse through its corners widened by ``pad`` mm, ``up`` /
    ``down`` mm high above / below the corners' midpoint, within 25 mm in depth), ``gain`` at
    most: ``(density, elliptic radius r, depth mask)`` per vertex."""
    mid = 0.5 * (inner + outer)
    ax = 0.5 * abs(outer[0] - inner[0]) + pad
    dy = v[:, 1] - mid[1]
    ay = np.where(dy >= 0.0, up, down)
    r = np.hypot((v[:, 0] - mid[0]) / ax, dy / ay)
    near = np.abs(v[:, 2] - mid[2]) < 25.0
    return gain * _smooth_inside((r - 1.0) * min(ax, up), 5.0) * near, r, near


def _complexion(face: Face) -> dict[str, np.ndarray]:
    lm = face.landmarks
    v = np.asarray(face.skin.vertices, dtype=np.float64)
    front = _front_facing(face)
    cheek = np.zeros(len(v))
    ear = np.zeros(len(v))
    peri = np.zeros(len(v))
    for side, sign in (("l", 1.0), ("r", -1.0)):
        c = lm[f"cheek_{side}"] + np.array([0.0, 3.0, 0.0])
        cheek = np.maximum(cheek, _gauss(v, c, (12.0, 9.0, 14.0)))
        inner, outer = lm[f"eye_inner_corner_{side}"], lm[f"eye_outer_corner_{side}"]
        eye_y = 0.5 * (inner[1] + outer[1])
        lateral = sign * v[:, 0] - abs(outer[0])
        out_side = _smooth_inside(30.0 - lateral, 6.0)  # 1 beyond 33 mm, 0 inside 27 mm
        ecy, ecz = eye_y - 16.0, outer[2] - 88.0
        ell = np.hypot((v[:, 1] - ecy) / 36.0, (v[:, 2] - ecz) / 26.0)
        ear = np.maximum(ear, out_side * _smooth_inside((ell - 1.0) * 20.0, 8.0))
        ring, r, near = _eye_ring(v, inner, outer, pad=7.0, up=9.0, down=13.0, gain=0.5)
        hollow = _gauss(v[:, :2], lm[f"lower_eyelid_{side}"][:2] + np.array([0.0, -4.0]),
                        (9.0, 4.0)) * near
        peri = np.maximum(peri, np.maximum(ring, hollow))
    nose = _gauss(v, lm["nose_tip"], (8.0, 7.0, 10.0))
    lips = lip_density(face)
    lips = np.zeros(len(v)) if lips is None else lips
    out = {"cheek": cheek * front, "nose": nose * front, "ear": ear, "periorbital": peri * front,
           "lips": lips}
    return {k: _frozen(np.clip(d, 0.0, 1.0)) for k, d in out.items()}


def mucosa_density(face: Face) -> np.ndarray | None:
    """(n_skin,) density in [0, 1] (read-only) of mucosa: the scan-based head's mouth socket
    and eye sockets (its model vertices 11248-14061), 0 at their rims rising smoothly to 1
    :data:`MUCOSA_RAMP_MM` inside. Interpolated onto the refined skin by each fine vertex's
    place on the model's surface. None for other faces (or a skin that is not the model's
    refinement)."""
    rest = face.rest_face
    if rest.source != "ict":
        return None
    return rest.memo(("mucosa_density",), lambda: _frozen(_mucosa(rest)))


def _mucosa(face: Face) -> np.ndarray | None:
    from scipy.spatial import cKDTree

    from fxgen.face.ict import load_model, refinement

    model = load_model()
    ref = refinement()
    if len(ref.triangle) != len(face.skin.vertices):
        return None
    nv = model.skin_vertex_count
    coarse_faces = model.skin_triangles()
    socket = np.zeros(nv, bool)
    for name in ("mouth_socket", "eye_socket_l", "eye_socket_r"):
        v0, v1, _, _ = model.parts[name]
        socket[v0:v1] = True
    v = np.asarray(face.skin.vertices, dtype=np.float64)[:nv]  # fine vertex i < nv is coarse i
    rim = np.unique(coarse_faces[socket[coarse_faces].any(axis=1)])
    rim = rim[~socket[rim]]  # the face's vertices that the sockets share
    dist = np.zeros(nv)
    if len(rim):
        dist[socket] = cKDTree(v[rim]).query(v[socket])[0]
    s = np.clip(dist / MUCOSA_RAMP_MM, 0.0, 1.0)
    coarse = np.where(socket, s * s * (3.0 - 2.0 * s), 0.0)
    fine = (coarse[coarse_faces[ref.triangle]] * ref.bary).sum(axis=1)
    return np.clip(fine, 0.0, 1.0)


# --- Redness, the caruncle and where the lids meet the eye (scan-based head) ------------------
#
# Crying reddens the lids and the skin around the eyes (most at the lid margins and the inner
# corner), the nose tip and wings, and the cheeks: more blood in the superficial dermis. The
# face's ``params["redness"]`` (fxgen.spec.face.Redness) says how much per region; the maps
# here say where, as densities in [0, 1] found once on the rest face; the renderer turns
# density times amount into a haemoglobin tint (render.materials.REDNESS_ABSORBANCE).

#: The face's eye shells (outer) whose distance places the lid margins and the caruncle.
EYE_SHELLS = {"l": "eye_l.outer", "r": "eye_r.outer"}
#: Lid margins: skin within ``[0]`` mm of the eyeball is at full density, fading to 0 at ``[1]``.
LID_MARGIN_MM = (1.0, 4.0)
#: The caruncle: a Gaussian (sigma, mm) about a point this far (mm) from the inner eye corner
#: toward the outer one, on skin within CARUNCLE_NEAR_EYE_MM of the eyeball.
CARUNCLE_OFFSET_MM = 1.6
CARUNCLE_SIGMA_MM = 1.1
CARUNCLE_NEAR_EYE_MM = 1.6


def _eye_distance(face: Face, side: str, idx: np.ndarray) -> np.ndarray:
    """Distance (mm) from skin vertices ``idx`` to the eye shell on ``side`` (inf without one)."""
    name = EYE_SHELLS[side]
    if name not in face.parts or not len(idx):
        return np.full(len(idx), np.inf)
    from fxgen.proximity import SurfaceIndex

    eye = face.parts[name].mesh
    v = np.asarray(face.skin.vertices, np.float64)[idx]
    return SurfaceIndex(eye.vertices, eye.faces).closest(v)[1]


def _near_eye(face: Face, radius: float):
    """Per side, (skin vertex ids within ``radius`` mm of the eye's bounding box, their
    distance to the eye shell)."""
    v = np.asarray(face.skin.vertices, np.float64)
    out = {}
    for side, name in EYE_SHELLS.items():
        if name not in face.parts:
            continue
        ev = np.asarray(face.parts[name].mesh.vertices)
        lo, hi = ev.min(axis=0) - radius, ev.max(axis=0) + radius
        idx = np.flatnonzero(np.all((v >= lo) & (v <= hi), axis=1))
        out[side] = (idx, _eye_distance(face, side, idx))
    return out


def redness_densities(face: Face) -> dict[str, np.ndarray] | None:
    """Where each redness region (``eyes``, ``nose``, ``cheeks``) of the scan-based head lies:
    (n_skin,) densities in [0, 1] (read-only), computed once per rest face.

    ``eyes``
        An ellipse about each eye (the corners' midpoint; 6 mm beyond the corners, 8 mm above,
        10 mm below, 5 mm soft edge) at 0.55, rising to 1 at the lid margins (skin within
        :data:`LID_MARGIN_MM` of the eyeball) and toward the inner corner (a Gaussian of
        4 mm about it).
    ``nose``, ``cheeks``
        The complexion's ``nose`` and ``cheek`` densities (:func:`complexion_densities`).

    Only skin that faces the front; densities below 0.001 are 0. None for other faces (see
    :func:`complexion_densities`).
    """
    comp = complexion_densities(face)
    if comp is None:
        return None
    rest = face.rest_face
    return rest.memo(("redness_densities",), lambda: _redness(rest, comp))


def _redness(face: Face, comp) -> dict[str, np.ndarray]:
    lm = face.landmarks
    v = np.asarray(face.skin.vertices, np.float64)
    eyes = np.zeros(len(v))
    near = _near_eye(face, LID_MARGIN_MM[1] + 1.0)
    for side in ("l", "r"):
        inner, outer = lm[f"eye_inner_corner_{side}"], lm[f"eye_outer_corner_{side}"]
        ring, r, _ = _eye_ring(v, inner, outer, pad=6.0, up=8.0, down=10.0, gain=0.55)
        corner = _gauss(v, inner, (4.0, 4.0, 6.0))
        margin = np.zeros(len(v))
        if side in near:
            idx, dist = near[side]
            lo, hi = LID_MARGIN_MM
            margin[idx] = np.clip((hi - dist) / (hi - lo), 0.0, 1.0)
        eyes = np.maximum(eyes, np.maximum(ring, np.maximum(margin * (r < 1.6), corner)))
    out = {"eyes": eyes * _front_facing(face), "nose": np.asarray(comp["nose"]),
           "cheeks": np.asarray(comp["cheek"])}
    # exactly 0 beyond the regions (no Gaussian tails), so skin elsewhere keeps its very bits
    return {k: _frozen(np.where(d < 1e-3, 0.0, np.clip(d, 0.0, 1.0))) for k, d in out.items()}


def redness_amounts(face: Face) -> dict[str, float]:
    """The face's redness per region (``params["redness"]``; zeros without it)."""
    from fxgen.spec.face import REDNESS_REGIONS

    given = dict(face.params.get("redness") or {})
    return {k: float(given.get(k, 0.0)) for k in REDNESS_REGIONS}


def caruncle_density(face: Face) -> np.ndarray | None:
    """(n_skin,) density in [0, 1] (read-only) of the caruncle, the small pink mound at each
    inner eye corner: a Gaussian of :data:`CARUNCLE_SIGMA_MM` about a point
    :data:`CARUNCLE_OFFSET_MM` from the inner corner toward the outer one, on skin within
    :data:`CARUNCLE_NEAR_EYE_MM` of the eyeball (the skin of the scan-based head's inner
    canthus). None for faces that are not the scan-based head."""
    rest = face.rest_face
    if rest.source != "ict" or any(n not in rest.landmarks for n in BROW_LANDMARKS):
        return None
    from fxgen.face.cache import stored  # a second per face: kept across runs too

    return rest.memo(("caruncle_density",), lambda: stored(
        rest, "caruncle_density", [], lambda: _frozen(_caruncle(rest))))


def _caruncle(face: Face) -> np.ndarray:
    lm = face.landmarks
    v = np.asarray(face.skin.vertices, np.float64)
    out = np.zeros(len(v))
    for side, (idx, dist) in _near_eye(face, CARUNCLE_NEAR_EYE_MM + 4.0).items():
        inner, outer = lm[f"eye_inner_corner_{side}"], lm[f"eye_outer_corner_{side}"]
        d = outer - inner
        c = inner + CARUNCLE_OFFSET_MM * d / np.linalg.norm(d)
        g = _gauss(v[idx], c, (CARUNCLE_SIGMA_MM,) * 3)
        near = _smooth_inside(dist - CARUNCLE_NEAR_EYE_MM, 1.0)
        out[idx] = np.maximum(out[idx], g * near)
    return np.clip(out, 0.0, 1.0)


def relief_density(face: Face) -> np.ndarray:
    """(n_skin,) how much of the skin's fine relief (:mod:`fxgen.face.relief`) shows, in
    [0, 1] (read-only): the texture coordinates' quality (:func:`fxgen.face.relief.uv_quality`:
    none across the projection's cut or where it stretches), none on mucosa and the caruncle,
    0.4 on the lips' vermilion. Once per rest face."""
    from fxgen.face.relief import uv_quality

    rest = face.rest_face

    def build():
        d = np.array(uv_quality(rest), np.float64)
        lip, muc, car = lip_density(rest), mucosa_density(rest), caruncle_density(rest)
        if lip is not None:
            d *= 1.0 - 0.6 * lip
        for m in (muc, car):
            if m is not None:
                d *= 1.0 - m
        return _frozen(np.clip(d, 0.0, 1.0))

    return rest.memo(("relief_density",), build)
