"""Hair strands on the skin: eyebrows, eyelashes and short scalp hair, as plain arrays.

Geometry only (numpy; the renderer turns strands into curves, :mod:`render.hair`). Every strand
is a polyline whose first point, its root, lies on the skin. A strand is stored as its root on
the *rest* face -- a skin triangle and barycentric coordinates -- and its points in the local
frame of that triangle (unit edge ``v1 - v0``, ``n x e1``, the unit triangle normal ``n``), so
:func:`strands_at` rebuilds it on any face with the same skin triangles: the strands ride on the
skin as expressions move it. The rest layout is found once per rest face
(:meth:`fxgen.face.model.Face.memo`).

Groups (:data:`HAIR_GROUPS`), each from a seeded :class:`numpy.random.Generator`:

``brows``
    About 1100 strands a brow, 6-11 mm long, radius 0.035-0.045 mm at the root tapering to a
    third at the tip, rooted in a band below the brow line (the model's multi-PIE brow points
    17-26 for the scan-based head, a similar arch from the eye corners otherwise): 7.5 mm high
    at the inner head, 2.5 mm at the tail. Density is highest in the body and thins at both ends and
    edges. Hairs grow along the skin, mostly up at the inner head, outward (upper hairs slightly
    down, lower ones slightly up) in the body and outward-down at the tail, leaving the skin at
    8-18 degrees and bending back toward it, with a little sideways curl; every point is kept
    between :data:`CLEARANCE_MM` and 1.2 mm above the skin.
``lashes``
    About 130 upper lashes an eye (5-11 mm, longest in the middle and outer third) and 55
    lower ones (3-6 mm), rooted along the lid margins the model's lash cards (parts
    ``eyelashes_l`` / ``eyelashes_r``) touch, in about two rows; each leaves the lid along the
    eyeball's radial direction, fans outward toward the outer corner and curls up (upper) or
    down (lower). Points are kept out of the skin and of the eyeball (``eye_<s>.outer``).
``scalp``
    Short, cropped hair (10-22 mm, radius 0.04 mm) over the scalp: above a hairline about
    30 mm above ``forehead_center`` in front, above the ears at the sides and at the nape
    behind, lying close to the scalp (within 2.5 mm) and combed back and down.

Only the scan-based head (``face.source == "ict"``) has hair: the groups its spec names
(``[face] hair = [...]``, all of :data:`HAIR_GROUPS` by default), kept in ``face.params["hair"]``
(:func:`hair_groups`), so the hair is part of the face's identity and its images' ids.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from fxgen.errors import InputError
from fxgen.spec.face import HAIR_GROUPS, HAIR_VERSION

log = logging.getLogger(__name__)

__all__ = [
    "CLEARANCE_MM",
    "HAIR_GROUPS",
    "HAIR_PIGMENT",
    "HairLayout",
    "Strands",
    "hair_groups",
    "hair_layout",
    "strands_at",
]

#: The strand groups, in the order they are stored (the scan-based head gets all by default).
DEFAULT_GROUPS: tuple[str, ...] = HAIR_GROUPS
#: How far (mm) every strand point other than the root stays above the skin (and eyeball):
#: more than Mitsuba's ray offset at the face (about 0.01 mm).
CLEARANCE_MM = 0.06
#: Melanin concentrations per group (eumelanin, pheomelanin), as Mitsuba's ``hair`` BSDF
#: takes them (d'Eon et al. 2011; Chiang et al. 2016): dark brown.
HAIR_PIGMENT: dict[str, tuple[float, float]] = {
    "brows": (1.9, 0.35),
    "lashes": (6.0, 0.2),
    "scalp": (2.4, 0.3),
}


@dataclass(frozen=True, eq=False)
class Strands:
    """Hair strands in world space, as plain arrays.

    Attributes
    ----------
    points : (n_points, 3) float64
        Strand points (mm), strand after strand; each strand's first point is its root on the
        skin.
    radius : (n_points,) float64
        Strand radius (mm) at each point.
    offsets : (n_strands + 1,) int64
        Strand ``i`` is ``points[offsets[i]:offsets[i + 1]]`` (at least 2 points).
    group : (n_strands,) int64
        Index into ``groups`` of each strand.
    groups : tuple of str
        Group names (a subset of :data:`HAIR_GROUPS`, in its order).
    pigment : tuple of (float, float)
        Per group, (eumelanin, pheomelanin) for the hair BSDF.
    """

    points: np.ndarray
    radius: np.ndarray
    offsets: np.ndarray
    group: np.ndarray
    groups: tuple
    pigment: tuple

    @property
    def n_strands(self) -> int:
        return len(self.offsets) - 1

    def strand_of_point(self) -> np.ndarray:
        """(n_points,) the strand each point belongs to."""
        return np.repeat(np.arange(self.n_strands), np.diff(self.offsets))

    def roots(self) -> np.ndarray:
        """(n_strands, 3) each strand's first point."""
        return self.points[self.offsets[:-1]]

    def select(self, name: str) -> "Strands":
        """The strands of group ``name`` only (a group this value lacks gives none)."""
        if name not in self.groups:
            return Strands(np.zeros((0, 3)), np.zeros(0), np.zeros(1, np.int64),
                           np.zeros(0, np.int64), (), ())
        g = self.groups.index(name)
        keep = np.flatnonzero(self.group == g)
        counts = np.diff(self.offsets)[keep]
        pidx = _ranges(self.offsets[keep], counts)
        return Strands(self.points[pidx], self.radius[pidx],
                       np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                       np.zeros(len(keep), np.int64), (name,), (self.pigment[g],))


@dataclass(frozen=True, eq=False)
class HairLayout:
    """Strands defined on the rest skin: roots as (triangle, barycentric), shapes in the
    roots' triangle frames (see the module text).

    Attributes
    ----------
    triangle : (n_strands,) int64
        Skin triangle of each root.
    bary : (n_strands, 3) float64
        The root's barycentric coordinates in it.
    local : (n_points, 3) float64
        Each point relative to its root, in the root triangle's (e1, e2, n) frame (mm).
    radius, offsets, group, groups, pigment
        As in :class:`Strands`.
    """

    triangle: np.ndarray
    bary: np.ndarray
    local: np.ndarray
    radius: np.ndarray
    offsets: np.ndarray
    group: np.ndarray
    groups: tuple
    pigment: tuple


# ----------------------------------------------------------------------------------------------
# Public entry points
# ----------------------------------------------------------------------------------------------


def hair_groups(face) -> tuple[str, ...]:
    """The hair groups ``face`` has: those its params name for the scan-based head (all of
    :data:`HAIR_GROUPS` when they name none), none for any other face."""
    if getattr(face, "source", None) != "ict":
        return ()
    named = getattr(face, "params", {}).get("hair")
    return DEFAULT_GROUPS if named is None else tuple(g for g in HAIR_GROUPS if g in named)


def hair_layout(face, groups=None, *, seed: int | None = None) -> HairLayout:
    """The strands of ``face``'s rest face (:attr:`~fxgen.face.model.Face.rest_face`), built
    once per rest face, groups and seed.

    Parameters
    ----------
    face : fxgen.face.model.Face
    groups : sequence of str, optional
        Which of :data:`HAIR_GROUPS` (default :func:`hair_groups`).
    seed : int, optional
        Seeds the strands (default: the face's own ``params["seed"]``, else 0).
    """
    rest = face.rest_face
    groups = hair_groups(rest) if groups is None else _check_groups(groups)
    if seed is None:
        s = rest.params.get("seed") if hasattr(rest, "params") else None
        seed = int(s) if isinstance(s, (int, np.integer)) else 0
    key = ("hair_layout", HAIR_VERSION, tuple(groups), int(seed))
    from fxgen.face.cache import stored  # seconds per face: kept across runs too

    return rest.memo(key, lambda: stored(rest, "hair_layout", list(key[1:]),
                                         lambda: _build_layout(rest, tuple(groups), int(seed))))


def strands_at(face, groups=None, *, seed: int | None = None) -> Strands:
    """The strands of ``face`` in world space: the rest layout (:func:`hair_layout`) carried
    to this face's skin, which must have the rest face's triangles (any vertex positions)."""
    layout = hair_layout(face, groups, seed=seed)
    return place(layout, np.asarray(face.skin.vertices, np.float64),
                 np.asarray(face.skin.faces, np.int64))


def place(layout: HairLayout, vertices: np.ndarray, faces: np.ndarray) -> Strands:
    """A layout's strands on a skin with these vertex positions (same triangles as at rest)."""
    if len(layout.triangle) == 0:
        pts = np.zeros((0, 3))
    else:
        origin, frame = _frames(vertices, faces, layout.triangle, layout.bary)
        s = np.repeat(np.arange(len(layout.triangle)), np.diff(layout.offsets))
        pts = origin[s] + np.einsum("pk,pkd->pd", layout.local, frame[s])
    return Strands(pts, layout.radius, layout.offsets, layout.group, layout.groups,
                   layout.pigment)


def _check_groups(groups) -> tuple[str, ...]:
    groups = tuple(groups)
    bad = [g for g in groups if g not in HAIR_GROUPS]
    if bad:
        raise InputError(f"unknown hair group {bad[0]!r}; valid: " + ", ".join(HAIR_GROUPS))
    return tuple(g for g in HAIR_GROUPS if g in groups)


# ----------------------------------------------------------------------------------------------
# Frames and helpers
# ----------------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _frames(vertices, faces, triangle, bary):
    """Root points (k, 3) and triangle frames (k, 3, 3) whose rows are e1, e2, n."""
    idx = faces[triangle]
    a, b, c = vertices[idx[:, 0]], vertices[idx[:, 1]], vertices[idx[:, 2]]
    origin = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:3] * c
    e1 = _unit(b - a)
    n = _unit(np.cross(b - a, c - a))
    e2 = np.cross(n, e1)
    return origin, np.stack([e1, e2, n], axis=1)


def _ranges(starts, counts) -> np.ndarray:
    """Concatenated ``arange(s, s + c)`` for each start and count."""
    counts = np.asarray(counts, np.int64)
    if counts.sum() == 0:
        return np.zeros(0, np.int64)
    base = np.repeat(np.asarray(starts, np.int64) - np.cumsum(counts) + counts, counts)
    return base + np.arange(counts.sum())


def _smoothstep(e0, e1, x):
    t = np.clip((np.asarray(x, float) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _rotate(v, axis, angle):
    """Rotate vectors ``v`` (k, 3) about unit ``axis`` (k, 3) by ``angle`` (k,) (Rodrigues)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * np.einsum("kd,kd->k", axis, v)[:, None] * (1 - c)


def _patch(face, lo, hi):
    """A :class:`fxgen.proximity.SkinPatch` over the skin triangles inside the box."""
    from fxgen.proximity import SkinPatch, crop_faces

    v = np.asarray(face.skin.vertices, np.float64)
    ids = crop_faces(v, face.skin.faces, lo, hi)
    return SkinPatch(v, face.skin.faces, ids, normals=np.asarray(face.skin.vertex_normals))


def _keep_off(points, patch, movable, clearance, max_height=None, rounds: int = 3):
    """Move ``movable`` points to at least ``clearance`` (and at most ``max_height``) above the
    patch, along the smooth normal at their closest point."""
    pts = points.copy()
    idx = np.flatnonzero(movable)
    for _ in range(rounds):
        if len(idx) == 0:
            break
        cp, d, tri, bary = patch.closest(pts[idx])
        n = patch.normal_at(tri, bary)
        side = np.einsum("qd,qd->q", pts[idx] - cp, n)
        h = np.where(side < 0, -d, d)
        low = h < clearance
        high = np.zeros_like(low) if max_height is None else h > max_height
        fix = low | high
        if not fix.any():
            break
        target = np.where(low, clearance * 1.05, max_height if max_height is not None else 0.0)
        pts[idx[fix]] = cp[fix] + n[fix] * target[fix, None]
        idx = idx[fix]
    return pts


def _grow(start, directions, lengths):
    """Polylines from ``start`` (k, 3) along per-segment unit ``directions`` (k, m, 3), each
    segment ``lengths`` (k,) / m long: (k, m + 1, 3)."""
    m = directions.shape[1]
    steps = directions * (lengths / m)[:, None, None]
    return np.concatenate([start[:, None, :], start[:, None, :] + np.cumsum(steps, axis=1)],
                          axis=1)


@dataclass
class _Group:
    """One group's strands at rest, before they become a layout."""

    points: np.ndarray  # (k, m, 3) world
    radius: np.ndarray  # (k, m)
    triangle: np.ndarray  # (k,)
    bary: np.ndarray  # (k, 3)


def _build_layout(rest, groups, seed) -> HairLayout:
    builders = {"brows": _brows, "lashes": _lashes, "scalp": _scalp}
    v = np.asarray(rest.skin.vertices, np.float64)
    f = np.asarray(rest.skin.faces, np.int64)
    tris, barys, locs, rads, counts, gids = [], [], [], [], [], []
    names, pigment = [], []
    # one hair colour per identity: brows and scalp from black-brown to mid brown (eumelanin
    # times 0.55-1.45, drawn from the seed), the lashes always near black
    shade = float(np.random.default_rng([int(seed), 0x4A1, 99]).uniform(0.55, 1.45))
    for name in groups:
        rng = np.random.default_rng([int(seed), 0x4A1, HAIR_GROUPS.index(name)])
        parts = _nonempty(builders[name](rest, rng))
        if not parts:
            continue
        for grp in parts:  # one array per point count
            k, m, _ = grp.points.shape
            origin, frame = _frames(v, f, grp.triangle, grp.bary)
            grp.points[:, 0] = origin  # the root exactly on the skin
            local = np.einsum("kmd,ked->kme", grp.points - origin[:, None, :], frame)
            local[:, 0] = 0.0
            tris.append(grp.triangle)
            barys.append(grp.bary)
            locs.append(local.reshape(-1, 3))
            rads.append(grp.radius.reshape(-1))
            counts.append(np.full(k, m, np.int64))
            gids.append(np.full(k, len(names), np.int64))
        names.append(name)
        eu, pheo = HAIR_PIGMENT[name]
        pigment.append((eu if name == "lashes" else eu * shade, pheo))
    if not names:
        return HairLayout(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                          np.zeros(1, np.int64), np.zeros(0, np.int64), (), ())
    counts = np.concatenate(counts)
    layout = HairLayout(
        triangle=np.concatenate(tris).astype(np.int64),
        bary=np.concatenate(barys),
        local=np.concatenate(locs),
        radius=np.concatenate(rads),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        group=np.concatenate(gids),
        groups=tuple(names),
        pigment=tuple(pigment),
    )
    for a in (layout.triangle, layout.bary, layout.local, layout.radius, layout.offsets,
              layout.group):
        a.setflags(write=False)
    return layout


def _snap(face, points, lo, hi):
    """Closest skin points (k, 3), triangle ids (k,) and barycentric coordinates (k, 3)."""
    patch = _patch(face, lo, hi)
    cp, _, tri, bary = patch.closest(points)
    return cp, patch.face_ids[tri], bary, patch


def _tangent_frame(face, triangle, bary, lateral):
    """At roots: smooth unit normal, the unit ``lateral`` direction in the tangent plane, and
    ``n x lateral``."""
    vn = np.asarray(face.skin.vertex_normals, np.float64)
    idx = np.asarray(face.skin.faces)[triangle]
    n = _unit(np.einsum("kj,kjd->kd", bary, vn[idx]))
    t = _unit(lateral - n * np.einsum("kd,kd->k", lateral, n)[:, None])
    return n, t, np.cross(n, t)


# ----------------------------------------------------------------------------------------------
# Eyebrows
# ----------------------------------------------------------------------------------------------

#: Multi-PIE 68 brow point indices (0-based) per side, inner to outer.
_BROW68 = {"l": (22, 23, 24, 25, 26), "r": (21, 20, 19, 18, 17)}


def brow_lines(face) -> dict[str, np.ndarray]:
    """Per side ``"l"``/``"r"``, five points (5, 3) along the top of the brow, inner to outer.

    The scan-based head's are its model's multi-PIE brow vertices; another face's are an arch
    above its eye corners (the same proportions), on its front-most skin.
    """
    if getattr(face, "source", None) == "ict":
        from fxgen.face.ict import load_model

        model = load_model()
        lm = model.landmarks68
        v = np.asarray(face.skin.vertices)
        if len(v) >= model.skin_vertex_count:
            return {s: v[lm[list(ids)]].copy() for s, ids in _BROW68.items()}
    face.require_landmarks(("eye_inner_corner_l", "eye_outer_corner_l", "eye_inner_corner_r",
                            "eye_outer_corner_r"), feature="eyebrow hair")
    v = np.asarray(face.skin.vertices, np.float64)
    front = np.asarray(face.skin.vertex_normals)[:, 2] > 0.2
    out = {}
    for s, sign in (("l", 1.0), ("r", -1.0)):
        inner = face.landmark(f"eye_inner_corner_{s}")
        outer = face.landmark(f"eye_outer_corner_{s}")
        eye_y = 0.5 * (inner[1] + outer[1])
        span = abs(outer[0] - inner[0])
        xs = inner[0] + sign * span * np.array([-0.28, 0.21, 0.74, 1.17, 1.55])
        ys = eye_y + np.array([24.5, 27.5, 28.5, 26.0, 18.0])
        pts = []
        for x, y in zip(xs, ys):
            d = np.hypot(v[:, 0] - x, v[:, 1] - y) + np.where(front, 0.0, 1e3) - 1e-3 * v[:, 2]
            pts.append(v[np.argmin(d)])
        out[s] = np.array(pts)
    return out


def _brows(face, rng) -> list:
    per_brow = 850
    m = 6  # points a strand
    lines = brow_lines(face)
    groups = []
    for side, sign in (("l", 1.0), ("r", -1.0)):
        top = lines[side]
        # a smooth brow line: cubic fits of y and z against x through the five points
        x = top[:, 0] * sign
        cy, cz = np.polyfit(x, top[:, 1], 3), np.polyfit(x, top[:, 2], 3)
        xs = np.linspace(x[0] + 0.5, x[-1] - 1.0, 400)
        line = np.stack([xs * sign, np.polyval(cy, xs), np.polyval(cz, xs)], axis=1)
        arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
        s_line = arc / arc[-1]
        # sample (s, v) by rejection: s along the brow, v across it (0 bottom, 1 top)
        n_try = per_brow * 8
        s = rng.random(n_try)
        v = rng.random(n_try)
        height = _brow_height(s)
        along = _smoothstep(0.0, 0.12, s) * (1.0 - 0.75 * _smoothstep(0.6, 1.0, s))
        across = 1.0 - 0.7 * np.abs(2.0 * v - 1.0) ** 3
        accept = rng.random(n_try) < along * across * height / 7.5
        s, v = s[accept][:per_brow], v[accept][:per_brow]
        height = height[accept][:per_brow]
        k = len(s)
        p_top = np.stack([np.interp(s, s_line, line[:, d]) for d in range(3)], axis=1)
        tangent = np.stack([np.interp(s, s_line, np.gradient(line[:, d])) for d in range(3)],
                           axis=1)
        tangent = _unit(tangent) * 1.0  # lateral (away from the nose)
        # "up" across the brow: perpendicular to the line, in the plane facing the viewer
        up = _unit(np.array([0.0, 1.0, 0.0]) - tangent * tangent[:, 1:2])
        guess = p_top - up * ((1.0 - v) * height + 0.4)[:, None]
        lo, hi = line.min(axis=0) - 15.0, line.max(axis=0) + 15.0
        root, tri, bary, patch = _snap(face, guess, lo, hi)
        n, t, u = _tangent_frame(face, tri, bary, tangent)
        u *= np.sign(np.einsum("kd,kd->k", u, up))[:, None]  # u points up the brow
        # heading in the tangent plane: up at the head, outward in the body, down at the tail
        theta = np.interp(s, [0.0, 0.12, 0.3, 0.65, 1.0], np.radians([72, 45, 18, 2, -16]))
        body = _smoothstep(0.1, 0.3, s) * (1.0 - 0.5 * _smoothstep(0.75, 1.0, s))
        theta += (0.5 - v) * np.radians(30.0) * body + rng.normal(0, np.radians(7), k)
        length = np.interp(s, [0.0, 0.15, 0.5, 1.0], [6.0, 8.0, 9.5, 7.5]) * rng.uniform(0.8, 1.15, k)
        elev0 = np.radians(rng.uniform(8, 18, k))
        elev1 = np.radians(rng.uniform(-6, 0, k))
        curl = rng.normal(0, np.radians(10), k)
        w = (np.arange(m - 1) + 0.5) / (m - 1)  # segment midpoints along the strand
        th = theta[:, None] + curl[:, None] * w
        el = elev0[:, None] + (elev1 - elev0)[:, None] * w
        d = (np.cos(el)[..., None] * (np.cos(th)[..., None] * t[:, None] + np.sin(th)[..., None]
                                      * u[:, None]) + np.sin(el)[..., None] * n[:, None])
        pts = _grow(root, d, length)
        movable = np.ones(pts.shape[:2], bool)
        movable[:, 0] = False
        flat = _keep_off(pts.reshape(-1, 3), patch, movable.ravel(), CLEARANCE_MM, 1.2)
        pts = flat.reshape(k, m, 3)
        r0 = rng.uniform(0.035, 0.045, k)
        radius = r0[:, None] * np.interp(np.linspace(0, 1, m), [0, 0.6, 1], [1, 0.85, 0.35])
        groups.append(_Group(pts, radius, tri, bary))
    return groups


def _brow_height(s):
    """Brow height (mm) along it: 9 at the inner head, 3 at the tail."""
    return np.interp(s, [0.0, 0.2, 0.55, 1.0], [7.5, 6.5, 5.0, 2.5])


def _nonempty(groups) -> list:
    """The groups (a list, one :class:`_Group` or None) that hold strands."""
    if groups is None:
        return []
    if isinstance(groups, _Group):
        groups = [groups]
    return [g for g in groups if len(g.triangle)]


# ----------------------------------------------------------------------------------------------
# Eyelashes
# ----------------------------------------------------------------------------------------------


def lash_root_lines(face, side: str) -> dict[str, np.ndarray] | None:
    """The upper and lower lid's lash root lines of eye ``side`` as dense (400, 3) polylines,
    inner corner to outer, from where the model's lash cards touch the skin (None without
    cards)."""
    part = face.parts.get(f"eyelashes_{side}")
    if part is None:
        return None
    import trimesh

    from fxgen.proximity import SurfaceIndex

    cards = part.mesh
    cv = np.asarray(cards.vertices, np.float64)
    lo, hi = cv.min(axis=0) - 5.0, cv.max(axis=0) + 5.0
    from fxgen.proximity import crop_faces

    skin_v = np.asarray(face.skin.vertices, np.float64)
    idx = SurfaceIndex(skin_v, face.skin.faces, crop_faces(skin_v, face.skin.faces, lo, hi))
    _, dist, _, _ = idx.closest(cv)
    eye_y = 0.5 * (face.landmark(f"eye_inner_corner_{side}")[1]
                   + face.landmark(f"eye_outer_corner_{side}")[1])
    sign = 1.0 if side == "l" else -1.0
    comps = trimesh.graph.connected_components(cards.edges, nodes=np.arange(len(cv)))
    rows = {"upper": [], "lower": []}
    for c in comps:
        c = np.asarray(c)
        near = c[dist[c] < 0.3]
        if len(near) < 4:
            continue
        rows["upper" if cv[near, 1].mean() > eye_y else "lower"].append(cv[near])
    out = {}
    for lid, chunks in rows.items():
        if not chunks:
            continue
        p = np.concatenate(chunks)
        x = p[:, 0] * sign
        deg = min(4, len(p) - 1)
        cy, cz = np.polyfit(x, p[:, 1], deg), np.polyfit(x, p[:, 2], deg)
        xs = np.linspace(x.min(), x.max(), 400)
        out[lid] = np.stack([xs * sign, np.polyval(cy, xs), np.polyval(cz, xs)], axis=1)
    return out


def _lashes(face, rng) -> list:
    from fxgen.proximity import SkinPatch

    groups = []
    for side, sign in (("l", 1.0), ("r", -1.0)):
        lines = lash_root_lines(face, side)
        eye = face.parts.get(f"eye_{side}.outer")
        if not lines or eye is None:
            log.info("no lash cards or eyeball on the %s eye: no lashes there", side)
            continue
        ev = np.asarray(eye.mesh.vertices, np.float64)
        centre = 0.5 * (ev.min(axis=0) + ev.max(axis=0))
        eye_patch = SkinPatch(ev, eye.mesh.faces)
        for lid, line in lines.items():
            upper = lid == "upper"
            k = 130 if upper else 55
            m = 8 if upper else 6
            arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
            sl = arc / arc[-1]
            # more lashes in the middle and outer part than at the inner corner
            s = rng.random(k * 6)
            dens = _smoothstep(0.0, 0.25, s) * (0.4 + 0.6 * _smoothstep(0.0, 0.5, s)) * (
                1.0 - 0.6 * _smoothstep(0.85, 1.0, s))
            s = np.sort(s[rng.random(len(s)) < dens][:k])
            k = len(s)
            p = np.stack([np.interp(s, sl, line[:, d]) for d in range(3)], axis=1)
            tang = _unit(np.stack([np.interp(s, sl, np.gradient(line[:, d])) for d in range(3)],
                                  axis=1))  # lateral, away from the nose
            radial = _unit(p - centre)
            radial = _unit(radial - tang * np.einsum("kd,kd->k", radial, tang)[:, None])
            lift = _unit(np.cross(tang, radial))  # across the lid, in the lash's plane
            lift *= np.where(lift[:, 1:2] * (1 if upper else -1) >= 0, 1.0, -1.0)
            # two rows: a little in front of / behind the margin line
            p = p + radial * rng.uniform(-0.1, 0.3, k)[:, None]
            lo, hi = p.min(axis=0) - 6.0, p.max(axis=0) + 6.0
            root, tri, bary, patch = _snap(face, p, lo, hi)
            if upper:
                length = np.interp(s, [0.0, 0.2, 0.55, 0.85, 1.0], [5.0, 7.5, 10.5, 10.0, 7.0])
                phi0 = np.radians(rng.normal(-8.0, 4.0, k))
                curl = np.radians(rng.uniform(55.0, 80.0, k))
                r0 = rng.uniform(0.05, 0.06, k)
            else:
                length = np.interp(s, [0.0, 0.3, 0.7, 1.0], [3.0, 5.0, 6.0, 4.5])
                phi0 = np.radians(rng.normal(5.0, 4.0, k))
                curl = np.radians(rng.uniform(15.0, 35.0, k))
                r0 = rng.uniform(0.035, 0.045, k)
            length = length * rng.uniform(0.85, 1.1, k)
            fan = np.radians(np.interp(s, [0.0, 0.5, 1.0], [-12.0, 5.0, 35.0])
                             + rng.normal(0, 4.0, k))
            heading = _unit(np.cos(fan)[:, None] * radial + np.sin(fan)[:, None] * tang)
            w = (np.arange(m - 1) + 0.5) / (m - 1)
            phi = phi0[:, None] + curl[:, None] * w ** 1.6
            d = (np.cos(phi)[..., None] * heading[:, None] + np.sin(phi)[..., None]
                 * lift[:, None])
            pts = _grow(root, d, length)
            movable = np.ones(pts.shape[:2], bool)
            movable[:, 0] = False
            flat = pts.reshape(-1, 3)
            for _ in range(2):
                flat = _keep_off(flat, patch, movable.ravel(), CLEARANCE_MM)
                flat = _keep_off(flat, eye_patch, movable.ravel(), 2 * CLEARANCE_MM)
            radius = r0[:, None] * np.interp(np.linspace(0, 1, m), [0, 0.5, 1], [1, 0.8, 0.25])
            groups.append(_Group(flat.reshape(k, m, 3), radius, tri, bary))
    return groups


# ----------------------------------------------------------------------------------------------
# Scalp
# ----------------------------------------------------------------------------------------------

#: Hairline height (mm above ``forehead_center``) against the azimuth about the y axis
#: (degrees from the front, either side).
_HAIRLINE_AZ = (0.0, 35.0, 55.0, 66.0, 75.0, 100.0, 115.0, 140.0, 180.0)
_HAIRLINE_DY = (30.0, 24.0, 12.0, -22.0, -30.0, -30.0, -47.0, -87.0, -104.0)


def scalp_density(face) -> np.ndarray:
    """(n_triangles,) 0-1 scalp hair density of each skin triangle (at its centroid)."""
    v = np.asarray(face.skin.vertices, np.float64)
    return _scalp_density_at(v[np.asarray(face.skin.faces)].mean(axis=1),
                             face.landmark("forehead_center"))


def _scalp_density_at(points, fore) -> np.ndarray:
    """0-1 scalp hair density at ``points``: above the hairline (its height over
    ``forehead_center`` by azimuth), faded over 6 mm, none over the ears."""
    c = np.asarray(points, np.float64)
    az = np.degrees(np.arctan2(np.abs(c[:, 0]), c[:, 2]))
    line = fore[1] + np.interp(az, _HAIRLINE_AZ, _HAIRLINE_DY)
    d = _smoothstep(0.0, 6.0, c[:, 1] - line)
    ear = (np.abs(c[:, 0]) > 64.0) & (c[:, 1] < fore[1] - 32.0) & (c[:, 2] > -28.0) & (
        c[:, 2] < 36.0)
    return np.where(ear, 0.0, d)


def scalp_vertex_density(face) -> np.ndarray:
    """(n_vertices,) 0-1 scalp hair density at each skin vertex of the rest face (the skin
    under the hair is tinted by it, so that the scalp does not show pale between strands);
    computed once per rest face."""
    rest = face.rest_face

    def build():
        out = _scalp_density_at(rest.skin.vertices, rest.landmark("forehead_center"))
        out = out.astype(np.float32)
        out.setflags(write=False)
        return out

    return rest.memo(("scalp_vertex_density", HAIR_VERSION), build)


def _scalp(face, rng) -> _Group | None:
    n_strands = 30000
    m = 5
    if "forehead_center" not in face.landmarks:
        return None
    v = np.asarray(face.skin.vertices, np.float64)
    f = np.asarray(face.skin.faces, np.int64)
    dens = scalp_density(face)
    tri_v = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri_v[:, 1] - tri_v[:, 0], tri_v[:, 2] - tri_v[:, 0]),
                                axis=1)
    w = dens * area
    if w.sum() <= 0:
        return None
    tri = rng.choice(len(f), size=n_strands, p=w / w.sum())
    r1, r2 = rng.random(n_strands), rng.random(n_strands)
    sq = np.sqrt(r1)
    bary = np.stack([1 - sq, sq * (1 - r2), sq * r2], axis=1)
    root = np.einsum("kj,kjd->kd", bary, tri_v[tri])
    # combed back and down: from the crown's front toward the nape, following the skin
    fore = face.landmark("forehead_center")
    crown = np.array([0.0, fore[1] + 45.0, fore[2] - 60.0])
    flow = _unit(root - crown) + np.array([0.0, -0.6, -0.4])
    n, t, u = _tangent_frame(face, tri, bary, flow)
    theta = rng.normal(0, np.radians(12), n_strands)
    length = rng.uniform(10.0, 22.0, n_strands)
    elev0 = np.radians(rng.uniform(20, 35, n_strands))
    elev1 = np.radians(rng.uniform(-10, -2, n_strands))
    curl = rng.normal(0, np.radians(15), n_strands)
    ww = (np.arange(m - 1) + 0.5) / (m - 1)
    th = theta[:, None] + curl[:, None] * ww
    el = elev0[:, None] + (elev1 - elev0)[:, None] * ww
    d = (np.cos(el)[..., None] * (np.cos(th)[..., None] * t[:, None] + np.sin(th)[..., None]
                                  * u[:, None]) + np.sin(el)[..., None] * n[:, None])
    pts = _grow(root, d, length)
    sel = np.unique(tri)
    lo = tri_v[sel].reshape(-1, 3).min(axis=0) - 5.0
    hi = tri_v[sel].reshape(-1, 3).max(axis=0) + 5.0
    patch = _patch(face, lo, hi)
    movable = np.ones(pts.shape[:2], bool)
    movable[:, 0] = False
    flat = _keep_off(pts.reshape(-1, 3), patch, movable.ravel(), CLEARANCE_MM, 2.5)
    radius = np.full((n_strands, m), 0.04) * np.interp(np.linspace(0, 1, m), [0, 0.7, 1],
                                                       [1, 0.9, 0.5])
    return _Group(flat.reshape(n_strands, m, 3), radius, tri.astype(np.int64), bary)
