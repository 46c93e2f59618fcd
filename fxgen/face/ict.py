"""The default face: ICT-FaceKit's scan-based morphable head (USC ICT, MIT licence).

The model's data live in ``fxgen/data/ict_facekit.npz``, made from a pinned commit of
ICT-FaceKit by ``tools/convert_ict_facekit.py`` (its licence beside it, as
``fxgen/data/ICT-FaceKit-LICENSE.txt``); :data:`DATA_SHA256` is checked on first load, and
nothing is fetched at run time.

What :func:`ict_head` builds, in millimetres (+y up, facing +z, the subject's left at +x),
moved by :data:`WORLD_OFFSET_MM` so that it stands where the procedural head does:

Identity
    ``neutral + sum_k w_k * identity_k`` over the model's leading :data:`IDENTITY_MODES` PCA
    modes (the converter keeps 40 of 100: about 98 % of the shape variance).  A seed draws
    ``w_k ~ N(0, 1)`` (``numpy.random.default_rng(seed)``) truncated to
    ``|w_k| <= IDENTITY_LIMIT`` (redrawn, not clipped); explicit weights must lie in that range.

Skin
    The model's face, head and neck, mouth socket and eye sockets as one open surface (they
    share their border vertices), refined where the paper's wrinkles go: every edge that touches
    one of :data:`fxgen.face.procedural.FINE_REGIONS` (placed from this head's landmarks) is
    split until it is at most :data:`FINE_EDGE_MM` long.  The refinement is found once, on the
    model's neutral mesh, so every identity has the same fine topology; each fine vertex keeps
    the coarse triangle it lies in and its barycentric coordinates.  A fine vertex is placed on
    the identity's coarse surface by Phong tessellation (Boubekeur & Alexa 2008, shape factor
    :data:`PHONG_ALPHA`), so the refined skin is smooth rather than faceted; blendshape
    deltas are carried to the fine vertices by the same barycentric weights (linearly: the
    deltas are smooth).

Parts
    ``eye_l.outer`` / ``eye_r.outer`` (the model's outer eyeball shell: sclera, and the cornea
    where it bulges over the iris), ``eye_l.inner`` / ``eye_r.inner`` (the inner shell that
    carries the iris and pupil), ``teeth``, ``gums_tongue``, ``lacrimal_l/_r`` (the open
    lacrimal-fluid strips along the lid margins), ``eyelashes_l/_r`` (the model's lash cards)
    and ``eye_occlusion_l/_r`` (its lid-contact strips).  The model's eye-blend helpers are
    not used.

Landmarks
    fxgen's names (:data:`fxgen.face.model.LANDMARK_NAMES`) placed from the model's 68
    multi-PIE landmark vertices (:data:`LANDMARKS_FROM_68`) and, where the 68 have no such
    point, by casting a ray along -z onto the skin at a position measured from them (the same
    anatomy the procedural head uses: e.g. the forehead centre 33 mm above the glabella).

Expressions
    The model's blendshapes (named as ARKit's, with ``_L``/``_R``, plus ``cheekRaiser_L/_R`` and
    ``PupilDilate_L/_R``: :data:`fxgen.spec.expression.BLENDSHAPE_NAMES`) are the face's
    :class:`Morphs`: the frame source adds ``sum_i w_i(t) * delta_i`` to the skin and every part before the paper's
    pattern layers are laid on top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from fxgen.constants import DEFAULT_SKIN_TONE
from fxgen.errors import FxgenError, InputError
from fxgen.fileio import file_sha256
from fxgen.spec.expression import BLENDSHAPE_NAMES
from fxgen.spec.face import (
    HAIR_GROUPS, ICT_DATA_SHA256, ICT_GEOMETRY_VERSION, IDENTITY_LIMIT, IDENTITY_MODES,
)

DATA_PATH = Path(__file__).resolve().parents[1] / "data" / "ict_facekit.npz"
#: SHA-256 of :data:`DATA_PATH` as ``tools/convert_ict_facekit.py`` writes it.
DATA_SHA256 = ICT_DATA_SHA256
#: Where the model sits in fxgen's world (mm, added to every vertex): its mean eyeball centre
#: where the procedural head's is (the centre of the cranium near the origin), so that every
#: camera preset frames both heads alike (the nose tips then lie within 2.5 mm of each other).
WORLD_OFFSET_MM = (0.0, -44.1, -28.7)
#: The coarse parts that make up the skin, in this order.
SKIN_PARTS = ("face", "head_neck", "mouth_socket", "eye_socket_l", "eye_socket_r")
#: Longest skin edge (mm) inside the wrinkle regions after refinement.
FINE_EDGE_MM = 0.6
#: Phong tessellation's shape factor (0: flat triangles, 1: full projection).
PHONG_ALPHA = 0.75
#: The parts a face built here carries, by fxgen name: (model part, material).
PARTS = {
    "eye_l.outer": ("sclera_l", "eye_outer"),
    "eye_r.outer": ("sclera_r", "eye_outer"),
    "eye_l.inner": ("iris_l", "eye_inner"),
    "eye_r.inner": ("iris_r", "eye_inner"),
    "teeth": ("teeth", "teeth"),
    "gums_tongue": ("gums_tongue", "gums"),
    "lacrimal_l": ("lacrimal_l", "lacrimal"),
    "lacrimal_r": ("lacrimal_r", "lacrimal"),
    "eyelashes_l": ("eyelashes_l", "eyelash"),
    "eyelashes_r": ("eyelashes_r", "eyelash"),
    "eye_occlusion_l": ("eye_occlusion_l", "eye_occlusion"),
    "eye_occlusion_r": ("eye_occlusion_r", "eye_occlusion"),
}
#: Landmarks taken from the multi-PIE 68 (0-based; the subject's right eye is 36-41): a
#: vertex, or the mean of several vertices snapped to the skin.
LANDMARKS_FROM_68 = {
    "eye_outer_corner_r": (36,),
    "eye_inner_corner_r": (39,),
    "eye_inner_corner_l": (42,),
    "eye_outer_corner_l": (45,),
    "mouth_corner_r": (48,),
    "mouth_corner_l": (54,),
    "nose_tip": (30,),
}


@dataclass(frozen=True, eq=False)
class Model:
    """The converted ICT-FaceKit data (see ``tools/convert_ict_facekit.py``)."""

    neutral: np.ndarray  # (V, 3) float64 mm
    triangles: np.ndarray  # (T, 3) int64
    parts: dict  # name -> (v0, v1, t0, t1), half-open
    identity: np.ndarray  # (K, V, 3) float32 mm
    expression_names: tuple
    expression_q: np.ndarray  # (E, V, 3) int16
    expression_scale: np.ndarray  # (E,)
    landmarks68: np.ndarray  # (68,)

    @property
    def skin_vertex_count(self) -> int:
        return max(self.parts[p][1] for p in SKIN_PARTS)

    def skin_triangles(self) -> np.ndarray:
        return np.concatenate([self.triangles[self.parts[p][2]:self.parts[p][3]]
                               for p in SKIN_PARTS])

    def expression(self, name: str) -> np.ndarray:
        """The (V, 3) float64 delta (mm) of the blendshape ``name``."""
        i = self.expression_names.index(name)
        return self.expression_q[i].astype(np.float64) * float(self.expression_scale[i])


@lru_cache(maxsize=1)
def load_model(path: Path | None = None) -> Model:
    """The model data, read once per process; :class:`FxgenError` if the file is missing or its
    checksum is not :data:`DATA_SHA256` (a damaged or hand-edited file)."""
    path = DATA_PATH if path is None else Path(path)
    if not path.is_file():
        raise FxgenError(f"the ICT-FaceKit data {str(path)!r} is missing; reinstall fxgen or run "
                         "tools/convert_ict_facekit.py")
    digest = file_sha256(path)
    if digest != DATA_SHA256:
        raise FxgenError(f"the ICT-FaceKit data {str(path)!r} has sha256 {digest}, expected "
                         f"{DATA_SHA256}: the file is damaged or was changed; reinstall fxgen or "
                         "rerun tools/convert_ict_facekit.py and update DATA_SHA256")
    with np.load(path, allow_pickle=False) as z:
        if tuple(str(n) for n in z["expression_names"]) != BLENDSHAPE_NAMES:
            raise FxgenError(f"the ICT-FaceKit data {str(path)!r} name other blendshapes than "
                             "fxgen.spec.expression.BLENDSHAPE_NAMES")
        if z["identity_q"].shape[0] != IDENTITY_MODES:
            raise FxgenError(f"the ICT-FaceKit data {str(path)!r} hold "
                             f"{z['identity_q'].shape[0]} identity modes, expected {IDENTITY_MODES}")
        names = [str(n) for n in z["part_names"]]
        parts = {n: (int(v[0]), int(v[1]), int(t[0]), int(t[1]))
                 for n, v, t in zip(names, z["part_vertices"], z["part_triangles"])}
        identity = z["identity_q"].astype(np.float32) * z["identity_scale"][:, None, None]
        return Model(
            neutral=z["neutral"].astype(np.float64) + np.asarray(WORLD_OFFSET_MM),
            triangles=z["triangles"].astype(np.int64),
            parts=parts,
            identity=identity,
            expression_names=tuple(str(n) for n in z["expression_names"]),
            expression_q=z["expression_q"],
            expression_scale=z["expression_scale"].astype(np.float64),
            landmarks68=z["landmarks68"].astype(np.int64),
        )



def identity_weights(seed: int | None = None, weights=None) -> np.ndarray:
    """The (:data:`IDENTITY_MODES`,) identity weights: drawn from ``seed`` (truncated N(0, 1),
    redrawn beyond :data:`IDENTITY_LIMIT`), then ``weights`` (a sequence, or a mapping from mode
    index to weight) set over them; zeros without either (the model's mean face)."""
    w = np.zeros(IDENTITY_MODES)
    if seed is not None:
        rng = np.random.default_rng([int(seed), 0x1C7])
        for k in range(IDENTITY_MODES):
            x = rng.standard_normal()
            while abs(x) > IDENTITY_LIMIT:
                x = rng.standard_normal()
            w[k] = x
    if weights is not None:
        items = weights.items() if hasattr(weights, "items") else enumerate(weights)
        for k, x in items:
            k = int(k)
            if not 0 <= k < IDENTITY_MODES:
                raise InputError(f"identity weight index {k} is out of range (expected 0 to "
                                 f"{IDENTITY_MODES - 1})")
            if (isinstance(x, bool) or not isinstance(x, (int, float))
                    or not math.isfinite(x) or abs(x) > IDENTITY_LIMIT):
                raise InputError(f"identity weight {k} = {x!r} is outside the model's range "
                                 f"[-{IDENTITY_LIMIT:g}, {IDENTITY_LIMIT:g}]")
            w[k] = float(x)
    return w


# ----------------------------------------------------------------------------------------------
# Refinement and Phong tessellation
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Refinement:
    """The refined skin's topology and where each fine vertex lies on the coarse skin."""

    faces: np.ndarray  # (m, 3) int64 fine triangles
    triangle: np.ndarray  # (n,) coarse skin triangle of each fine vertex
    bary: np.ndarray  # (n, 3) its barycentric coordinates there

    def matrix(self, coarse_faces: np.ndarray, n_coarse: int):
        """The sparse (n, n_coarse) matrix of barycentric weights: fine = M @ coarse."""
        from scipy.sparse import csr_matrix

        rows = np.repeat(np.arange(len(self.triangle)), 3)
        cols = coarse_faces[self.triangle].ravel()
        return csr_matrix((self.bary.ravel(), (rows, cols)), shape=(len(self.triangle), n_coarse))


def phong_tessellate(coarse_vertices, coarse_faces, normals, triangle, bary,
                     alpha: float = PHONG_ALPHA) -> np.ndarray:
    """Points of the Phong-tessellated coarse surface at (``triangle``, ``bary``).

    ``p = sum_i b_i v_i``; ``p* = (1 - alpha) p + alpha sum_i b_i (p - ((p - v_i) . n_i) n_i)``.
    At a coarse vertex (``b = e_i``) this is the vertex itself, and on a coarse edge it uses
    only that edge's two vertices, so the tessellated surface has no cracks.
    """
    idx = coarse_faces[triangle]  # (n, 3)
    V = coarse_vertices[idx]  # (n, 3, 3)
    N = normals[idx]
    b = bary[:, :, None]
    p = (b * V).sum(axis=1)
    proj = p[:, None, :] - ((p[:, None, :] - V) * N).sum(axis=2, keepdims=True) * N
    return (1.0 - alpha) * p + alpha * (b * proj).sum(axis=1)


def _ray_down_z(vertices, faces, xy) -> np.ndarray:
    """Where lines through ``xy`` (k, 2) parallel to z first meet the surface from +z (the
    front-most hit); :class:`FxgenError` if one misses."""
    tri = vertices[faces]
    out = []
    for x, y in np.asarray(xy, float).reshape(-1, 2):
        a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
        v0, v1, v2 = b - a, c - a, np.array([x, y]) - a
        d = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        ok = np.abs(d) > 1e-12
        d = np.where(ok, d, 1.0)
        s = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / d
        t = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / d
        inside = ok & (s >= 0) & (t >= 0) & (s + t <= 1)
        if not inside.any():
            raise FxgenError(f"internal: no skin at x={x:.1f}, y={y:.1f} mm")
        z = tri[:, 0, 2] + s * (tri[:, 1, 2] - tri[:, 0, 2]) + t * (tri[:, 2, 2] - tri[:, 0, 2])
        z = np.where(inside, z, -np.inf)
        out.append([x, y, z.max()])
    return np.array(out)


def raw_landmarks(skin_vertices, skin_faces, lm68_points) -> dict[str, np.ndarray]:
    """fxgen's landmarks on the coarse skin from the 68 points (k, 3), before snapping."""
    P = np.asarray(lm68_points, float)
    out = {name: P[list(ids)].mean(axis=0) for name, ids in LANDMARKS_FROM_68.items()}

    def hit(name, x, y):
        out[name] = _ray_down_z(skin_vertices, skin_faces, [(x, y)])[0]

    eye_line = 0.25 * (P[36, 1] + P[39, 1] + P[42, 1] + P[45, 1])
    brow_mid = 0.5 * (P[21] + P[22])
    hit("glabella", 0.0, 0.5 * (P[27, 1] + brow_mid[1]) + 2.0)  # above the nasion
    hit("forehead_center", 0.0, out["glabella"][1] + 33.0)
    drop = eye_line - P[30, 1]  # eye line to nose tip
    for s, lid, outer, wing, sign in (("l", (46, 47), 45, 35, 1.0), ("r", (40, 41), 36, 31, -1.0)):
        lid_mid = P[list(lid)].mean(axis=0)
        hit(f"lower_eyelid_{s}", lid_mid[0], lid_mid[1] - 1.5)
        hit(f"eye_pouch_{s}", lid_mid[0], lid_mid[1] - 7.0)
        hit(f"cheek_{s}", 0.9 * P[outer, 0], eye_line - 0.52 * drop)
        hit(f"nasolabial_{s}", P[wing, 0] + sign * 3.0, P[30, 1] - 10.0)
        mc = out[f"mouth_corner_{s}"]
        hit(f"dimple_{s}", mc[0] + sign * 12.0, mc[1] - 8.0)
    hit("chin", 0.0, P[8, 1] + 9.0)
    return out


def _eye_centres(model: Model, vertices) -> np.ndarray:
    """(2, 3) centres of the outer eyeball shells (left, right): bounding-box centres."""
    out = []
    for s in ("l", "r"):
        v0, v1, _, _ = model.parts[f"sclera_{s}"]
        v = vertices[v0:v1]
        out.append(0.5 * (v.min(axis=0) + v.max(axis=0)))
    return np.array(out)


def _inside_fine(landmarks, eyes):
    from fxgen.face.procedural import in_fine_regions

    return lambda P: in_fine_regions(P, landmarks, eyes, eye_clearance_mm=14.0)


def _build_refinement(model: Model) -> Refinement:
    from fxgen.face.refine import refine
    from fxgen.proximity import SurfaceIndex

    nv = model.skin_vertex_count
    V = model.neutral[:nv]
    F = model.skin_triangles()
    lm = raw_landmarks(V, F, model.neutral[model.landmarks68])
    Vf, Ff = refine(V, F, _inside_fine(lm, _eye_centres(model, model.neutral)),
                    FINE_EDGE_MM * 0.98)
    tri = np.empty(len(Vf), np.int64)
    bary = np.zeros((len(Vf), 3))
    # coarse vertices keep their place: find one triangle each
    order = np.argsort(F.ravel(), kind="stable")
    first = np.searchsorted(F.ravel()[order], np.arange(nv))
    corner = order[first]
    tri[:nv] = corner // 3
    bary[np.arange(nv), corner % 3] = 1.0
    # new vertices are midpoints, on the coarse triangles' planes
    if len(Vf) > nv:
        _, dist, t, b = SurfaceIndex(V, F).closest(Vf[nv:])
        if dist.max() > 1e-6:
            raise FxgenError("internal: a refined skin vertex left the coarse surface")
        tri[nv:], bary[nv:] = t, b
    return Refinement(np.asarray(Ff, np.int64), tri, bary)


def refinement(cache: bool = True) -> Refinement:
    """The skin refinement (built on the neutral mesh once; cached on disk by data checksum)."""
    return _refinement(bool(cache))


@lru_cache(maxsize=2)
def _refinement(cache: bool) -> Refinement:
    from fxgen.face import cache as C

    model = load_model()
    key = C.cache_key({"fine_edge_mm": FINE_EDGE_MM, "offset_y": WORLD_OFFSET_MM[1],
                       "offset_z": WORLD_OFFSET_MM[2]}, ICT_GEOMETRY_VERSION)
    path = C.cache_dir() / f"ict_refinement_{DATA_SHA256[:12]}_{key}.npz"
    data = C.load(path) if cache else None
    if data is not None:
        try:
            r = Refinement(np.asarray(data["faces"], np.int64),
                           np.asarray(data["triangle"], np.int64),
                           np.asarray(data["bary"], np.float64))
            n_coarse_tris = len(model.skin_triangles())
            if (r.faces.max() < len(r.triangle) and r.triangle.max() < n_coarse_tris
                    and np.isfinite(r.bary).all()):
                return r
        except Exception:
            pass
    r = _build_refinement(model)
    if cache:
        try:
            C.save(path, {"faces": r.faces, "triangle": r.triangle, "bary": r.bary})
        except OSError:
            pass
    return r


# ----------------------------------------------------------------------------------------------
# Morphs (blendshapes) and the head
# ----------------------------------------------------------------------------------------------


class Morphs:
    """A face's blendshapes: per name, a delta for the skin and for each part.

    ``skin_delta(weights)`` and ``part_deltas(weights)`` give ``sum_i w_i * delta_i`` (mm) for a
    mapping of names to weights; shapes with weight 0 are skipped, so all-zero weights give
    exact zeros.
    """

    def __init__(self, model: Model, fine_matrix, part_ranges: dict):
        self._model = model
        self._fine = fine_matrix
        self._ranges = part_ranges
        self._nv = model.skin_vertex_count
        self.names: tuple[str, ...] = model.expression_names

    def check(self, name: str) -> None:
        if name not in self.names:
            raise InputError(f"unknown blendshape {name!r}; valid names: " + ", ".join(self.names))

    def coarse_delta(self, weights) -> np.ndarray:
        total = np.zeros_like(self._model.neutral)
        for name, w in weights.items():
            self.check(name)
            if w != 0.0:
                total += float(w) * _expression_delta(name)
        return total

    def skin_delta(self, weights, coarse=None) -> np.ndarray:
        coarse = self.coarse_delta(weights) if coarse is None else coarse
        return np.asarray(self._fine @ coarse[:self._nv])

    def part_deltas(self, weights, coarse=None) -> dict[str, np.ndarray]:
        coarse = self.coarse_delta(weights) if coarse is None else coarse
        return {name: coarse[v0:v1] for name, (v0, v1) in self._ranges.items()}



@lru_cache(maxsize=64)
def _expression_delta(name: str) -> np.ndarray:
    d = load_model().expression(name)
    d.setflags(write=False)
    return d


def ict_head(seed: int | None = None, *, identity=None, skin_tone: float | None = None,
             hair=None, redness=None, skin_relief: float | None = None, cache: bool = True):
    """The scan-based default head as a :class:`~fxgen.face.model.Face` (see the module text).

    Parameters
    ----------
    seed : int or None
        Draws the identity weights (None: the model's mean face).
    identity : sequence or mapping of int to float, optional
        Identity weights by mode index (0 to 39), each within ``+-IDENTITY_LIMIT``; they
        replace the drawn ones.
    skin_tone : float, optional
        0 (very light) .. 1 (very dark); drawn from the seed when None (uniform over 0.05-0.85),
        else :data:`fxgen.constants.DEFAULT_SKIN_TONE`.
    hair : sequence of str, optional
        Hair groups (:data:`fxgen.spec.face.HAIR_GROUPS`, all by default; ``()`` for none):
        strands are grown by :mod:`fxgen.face.hair` and rendered as curves.
    redness : mapping of str to float, optional
        Redness by region (:data:`fxgen.spec.face.REDNESS_REGIONS`, each in [0, 1], missing
        ones 0): kept as ``params["redness"]`` for the renderer's complexion and sclera.
    skin_relief : float, optional
        Strength of the skin's pores and fine lines (:mod:`fxgen.face.relief`; None:
        :data:`fxgen.face.relief.DEFAULT_SKIN_RELIEF`), kept as ``params["skin_relief"]``.
    cache : bool
        Read / write the skin refinement from the on-disk cache.
    """
    import trimesh

    from fxgen.face.model import Face, Part
    from fxgen.face.relief import DEFAULT_SKIN_RELIEF, check_redness, check_skin_relief
    from fxgen.meshops import vertex_normals
    from fxgen.proximity import SurfaceIndex

    model = load_model()
    w = identity_weights(seed, identity)
    if skin_tone is None:
        tone = (DEFAULT_SKIN_TONE if seed is None
                else float(np.random.default_rng([int(seed), 0x70E]).uniform(0.05, 0.85)))
    else:
        if (isinstance(skin_tone, bool) or not isinstance(skin_tone, (int, float))
                or not 0.0 <= skin_tone <= 1.0):
            raise InputError(f"skin_tone = {skin_tone!r} is outside its valid range [0, 1]")
        tone = float(skin_tone)
    V = model.neutral + np.tensordot(w, model.identity, axes=1)
    nv = model.skin_vertex_count
    Fc = model.skin_triangles()
    ref = refinement(cache)
    normals = vertex_normals(V[:nv], Fc)
    Vf = phong_tessellate(V[:nv], Fc, normals, ref.triangle, ref.bary)
    skin = trimesh.Trimesh(vertices=Vf, faces=ref.faces, process=False)

    raw = raw_landmarks(V[:nv], Fc, V[model.landmarks68])
    names = list(raw)
    snapped = SurfaceIndex(Vf, ref.faces).closest(np.array([raw[n] for n in names]))[0]
    landmarks = dict(zip(names, snapped))

    parts, ranges = {}, {}
    for name, (src, material) in PARTS.items():
        v0, v1, t0, t1 = model.parts[src]
        mesh = trimesh.Trimesh(vertices=V[v0:v1], faces=model.triangles[t0:t1] - v0,
                               process=False)
        parts[name] = Part(mesh, material)
        ranges[name] = (v0, v1)
    morphs = Morphs(model, ref.matrix(Fc, nv), ranges)
    hair = HAIR_GROUPS if hair is None else tuple(hair)
    bad = [g for g in hair if g not in HAIR_GROUPS]
    if bad:
        raise InputError(f"unknown hair group {bad[0]!r}; valid: {', '.join(HAIR_GROUPS)}")
    params = {"seed": None if seed is None else int(seed),
              "identity": [float(x) for x in w], "model": "ict",
              "hair": [g for g in HAIR_GROUPS if g in hair],
              "geometry_version": ICT_GEOMETRY_VERSION, "redness": check_redness(redness),
              "skin_relief": check_skin_relief(DEFAULT_SKIN_RELIEF if skin_relief is None
                                               else skin_relief)}
    return Face(skin=skin, landmarks=landmarks, parts=parts, skin_tone=tone,
                source="ict", params=params, morphs=morphs)
