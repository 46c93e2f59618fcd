"""The built-in procedural head: mesh validity, parameters, landmarks, fine regions, cache."""

from __future__ import annotations

import numpy as np
import pytest

from fxgen.errors import InputError
from fxgen.face import procedural as P
from fxgen.face.model import LANDMARK_NAMES
from fxgen.face.refine import unique_edges


def _edges(mesh):
    F = np.asarray(mesh.faces)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    n = len(mesh.vertices)
    _, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    return counts


@pytest.mark.slow
def test_skin_is_closed_manifold_outward_single_piece(head):
    m = head.skin
    assert np.isfinite(m.vertices).all()
    counts = _edges(m)
    assert (counts == 2).all(), "every edge must be shared by exactly two faces"
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume > 2.0e6  # a head is a few litres (mm^3)
    assert m.body_count == 1
    assert len(m.split(only_watertight=False)) == 1
    assert m.area_faces.min() > 1e-6  # no degenerate faces
    assert 150_000 <= len(m.faces) <= 900_000
    # the nose tip vertex's normal points forward
    i = int(np.argmax(m.vertices[:, 2]))
    assert m.vertex_normals[i][2] > 0.9


def test_head_proportions(head):
    lo, hi = head.skin.bounds
    assert 100 < hi[1] < 120  # vertex
    assert -215 < lo[1] < -180  # the neck's cut
    height = hi[1] - head.landmark("chin")[1]
    assert 215 < height < 245  # vertex to chin
    width = hi[0] - lo[0]
    assert 145 < width < 175  # the ears stick out a little beyond the cranium
    depth = hi[2] - lo[2]
    assert 200 < depth < 240  # back of the head to the nose tip
    assert 90 < head.landmark("nose_tip")[2] < 110
    assert -130 < head.landmark("chin")[1] < -100


def test_parts_closed_and_named(head):
    for side in ("l", "r"):
        for mat in ("sclera", "iris", "pupil", "cornea"):
            part = head.parts[f"eye_{side}.{mat}"]
            assert part.material == mat
            assert part.mesh.is_watertight and part.mesh.is_winding_consistent
            assert part.mesh.volume > 0
    # the cornea bulges in front of the sclera sphere; iris and pupil sizes
    sc = head.parts["eye_l.sclera"].mesh.vertices
    co = head.parts["eye_l.cornea"].mesh.vertices
    c = np.array([sc[:, 0].mean(), sc[:, 1].mean(), sc[:, 2].min() + P.EYE_RADIUS])
    assert co[:, 2].max() - c[2] > P.EYE_RADIUS + 0.7
    ir = head.parts["eye_l.iris"].mesh.vertices
    assert 11.0 < np.ptp(ir[:, 0]) < 12.5
    pu = head.parts["eye_l.pupil"].mesh.vertices
    assert 3.0 <= np.ptp(pu[:, 0]) <= 4.0
    ipd = 2 * c[0]
    assert 61 < ipd < 65


def test_landmarks_present_on_skin_and_sided(head):
    import trimesh
    from scipy.spatial import cKDTree

    V = np.asarray(head.skin.vertices)
    F = np.asarray(head.skin.faces)
    tree = cKDTree(V)
    for name in LANDMARK_NAMES:
        p = head.landmark(name)
        assert np.isfinite(p).all()
        # on the surface: on one of the triangles around the nearest vertices
        _, nn = tree.query(p, k=30)
        fids = np.flatnonzero(np.isin(F, nn).any(axis=1))
        cp = trimesh.triangles.closest_point(V[F[fids]], np.repeat(p[None], len(fids), 0))
        assert np.linalg.norm(cp - p, axis=1).min() < 1e-6, name
        if name.endswith("_l"):
            assert p[0] > 0, name
            q = head.landmark(name[:-2] + "_r")
            assert np.allclose(p * [-1, 1, 1], q, atol=0.5), name
    tip = head.landmark("nose_tip")
    assert tip[2] == pytest.approx(V[:, 2].max())
    assert abs(tip[0]) < 0.5


def test_landmarks_anatomy(head):
    L = head.landmark
    for s in ("l", "r"):
        sc = head.parts[f"eye_{s}.sclera"].mesh.vertices
        c = np.array([sc[:, 0].mean(), sc[:, 1].mean(), sc[:, 2].min() + P.EYE_RADIUS])
        for corner in ("inner", "outer"):
            r = np.linalg.norm(L(f"eye_{corner}_corner_{s}") - c)
            assert P.EYE_RADIUS - 1.0 < r < P.EYE_RADIUS + 4.0
        assert L(f"lower_eyelid_{s}")[1] < c[1] - 4.0
        assert 4.0 < L(f"lower_eyelid_{s}")[1] - L(f"eye_pouch_{s}")[1] < 10.0
    assert L("glabella")[1] > L("eye_inner_corner_l")[1]
    assert L("forehead_center")[1] > L("glabella")[1] + 20
    assert L("chin")[1] < L("mouth_corner_l")[1] - 25
    assert abs(L("mouth_corner_l")[0]) > abs(L("nasolabial_l")[0]) - 5
    assert L("dimple_l")[0] > L("mouth_corner_l")[0] + 5
    assert L("dimple_l")[1] < L("mouth_corner_l")[1]
    assert L("eye_outer_corner_l")[0] > L("eye_inner_corner_l")[0] + 20


def test_fine_regions_edges(head):
    masks = P.fine_region_masks(head)
    E, _ = unique_edges(np.asarray(head.skin.faces))
    V = np.asarray(head.skin.vertices)
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    for name, m in masks.items():
        sel = m[E[:, 0]] & m[E[:, 1]]
        assert sel.sum() > 2000, name
        assert L[sel].max() <= P.FINE_EDGE_MM + 1e-9, name
    # elsewhere the mesh is coarser (it is refined locally, not everywhere)
    assert np.median(L) < 1.0 and L.max() > 0.8


def _build(**kw):
    vals, _ = P._resolve(None, kw)
    return P._build(vals)


@pytest.fixture(scope="module")
def variants():
    """Landmarks and anatomy of heads with one parameter at each end of its range."""
    out = {}
    for name in ("nose_length", "eye_spacing", "face_width", "jaw_width", "brow_height",
                 "lip_fullness", "nose_width", "nose_projection", "chin_length",
                 "cheek_fullness"):
        sp = P.SHAPE_PARAMETERS[name]
        vals_lo, _ = P._resolve(None, {name: sp.low})
        vals_hi, _ = P._resolve(None, {name: sp.high})
        out[name] = (vals_lo, vals_hi)
    return out


def _lm(vals):
    A = P._anatomy(vals)
    return A, P._raw_landmarks(A)


def _ray_hits(A, origins, direction, length=200.0, step=0.25):
    """Where each ray from ``origins`` (k, 3) along ``direction`` first enters the skin (the
    field goes from + to -), refined by bisection, all rays at once; NaN rows for misses."""
    o = np.asarray(origins, float)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    t = np.arange(0.0, length, step)
    f = P.head_sdf(A, (o[:, None, :] + t[None, :, None] * d).reshape(-1, 3)).reshape(len(o), len(t))
    crossing = (f[:, :-1] > 0) & (f[:, 1:] <= 0)
    hit = crossing.any(axis=1)
    first = np.argmax(crossing, axis=1)
    a, b = t[first], t[np.minimum(first + 1, len(t) - 1)]
    for _ in range(40):
        c = 0.5 * (a + b)
        outside = P.head_sdf(A, o + c[:, None] * d) > 0
        a, b = np.where(outside, c, a), np.where(outside, b, c)
    out = o + (0.5 * (a + b))[:, None] * d
    out[~hit] = np.nan
    return out


def _width_at(A, y, z_lo=10.0, z_hi=80.0):
    """Half width of the head at height ``y``, probed by rays from the side at every depth."""
    z = np.arange(z_lo, z_hi, 2.0)
    hits = _ray_hits(A, np.stack([np.full_like(z, 120.0), np.full_like(z, y), z], 1),
                     (-1.0, 0.0, 0.0), length=120.0, step=0.5)
    return float(np.nanmax(np.r_[hits[:, 0], 0.0]))


@pytest.mark.slow
def test_parameters_move_their_features(variants):
    lo, hi = (_lm(v) for v in variants["nose_length"])
    assert hi[0].nose_tip[1] < lo[0].nose_tip[1] - 5
    assert hi[0].subnasale[1] < lo[0].subnasale[1] - 5
    lo, hi = (_lm(v) for v in variants["eye_spacing"])
    d = lambda L: L["eye_outer_corner_l"][0] - L["eye_outer_corner_r"][0]
    assert d(hi[1]) > d(lo[1]) + 8
    lo, hi = (_lm(v) for v in variants["brow_height"])
    assert hi[1]["glabella"][1] > lo[1]["glabella"][1] + 5
    lo, hi = (_lm(v) for v in variants["lip_fullness"])
    lip = lambda A: P._ray_hit(A, (0.0, A.stomion[1] + 3.0, 200.0), (0, 0, -1))[2]
    assert lip(hi[0]) > lip(lo[0]) + 1.5
    lo, hi = (_lm(v) for v in variants["nose_projection"])
    assert hi[0].nose_tip[2] > lo[0].nose_tip[2] + 6
    lo, hi = (_lm(v) for v in variants["chin_length"])
    assert hi[1]["chin"][1] < lo[1]["chin"][1] + -10
    lo, hi = (_lm(v) for v in variants["face_width"])
    assert _width_at(hi[0], -18.0) > _width_at(lo[0], -18.0) + 6
    lo, hi = (_lm(v) for v in variants["jaw_width"])
    assert _width_at(hi[0], -92.0) > _width_at(lo[0], -92.0) + 6
    lo, hi = (_lm(v) for v in variants["nose_width"])
    nw = lambda A: _width_at_x(A, A.nose_tip[1] - 8.0)
    assert nw(hi[0]) > nw(lo[0]) + 5
    lo, hi = (_lm(v) for v in variants["cheek_fullness"])
    ck = lambda A: P._ray_hit(A, (40.0, -45.0, 200.0), (0, 0, -1))[2]
    assert ck(hi[0]) > ck(lo[0]) + 1.5


def _width_at_x(A, y):
    """Half width of the nose at height ``y``: the largest |x| where a forward ray hits z > 75."""
    x = np.arange(0.0, 30.0, 0.25)
    hits = _ray_hits(A, np.stack([x, np.full_like(x, y), np.full_like(x, 200.0)], 1), (0.0, 0.0, -1.0))
    assert not np.isnan(hits).any()
    front = hits[:, 2] > A.nose_tip[2] - 22.0
    return float(x[front].max()) if front.any() else 0.0


@pytest.mark.slow
def test_seeds():
    a, _ = P._resolve(3, {})
    b, _ = P._resolve(3, {})
    c, _ = P._resolve(8, {})
    assert a == b and a != c
    for name, v in a.items():
        sp = P.SHAPE_PARAMETERS[name]
        assert sp.low <= v <= sp.high
    # explicit values win and do not disturb the other draws
    d, _ = P._resolve(3, {"nose_length": 55.0})
    assert d["nose_length"] == 55.0
    assert {k: v for k, v in d.items() if k != "nose_length"} == {
        k: v for k, v in a.items() if k != "nose_length"
    }
    # A seeded head (built once per run; the examples share it and test_examples checks that a
    # fresh build renders to the very bits it did before: the build is deterministic).
    f1 = P.procedural_head(3)
    assert f1.params["seed"] == 3 and f1.source == "procedural"
    assert set(P.SHAPE_PARAMETERS) <= set(f1.params)
    assert {k: f1.params[k] for k in a} == a
    assert 0.0 <= f1.skin_tone <= 1.0
    # the same seed meshes the same, another seed another head (on a quick coarse mesh)
    va, fa = P._base_mesh(P._anatomy(a), 3.0)
    vb, fb = P._base_mesh(P._anatomy(b), 3.0)
    vc, _ = P._base_mesh(P._anatomy(c), 3.0)
    assert np.array_equal(va, vb) and np.array_equal(fa, fb)
    assert va.shape != vc.shape or not np.allclose(va, vc)
    with pytest.raises(InputError, match="seed must be an integer from 0"):
        P.procedural_head(-1)


def test_defaults_and_params(head):
    assert head.source == "procedural"
    assert head.skin_tone == pytest.approx(0.3)
    assert head.params["seed"] is None
    for name, sp in P.SHAPE_PARAMETERS.items():
        assert head.params[name] == sp.default
        assert sp.low < sp.default < sp.high
        assert sp.unit in ("mm", "factor") and sp.doc
    assert len(P.SHAPE_PARAMETERS) >= 10


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"nose_length": 99.0}, ["nose_length", "99", "42", "60"]),
        ({"eye_spacing": 10.0}, ["eye_spacing", "10", "57", "70"]),
        ({"lip_fullness": -0.5}, ["lip_fullness", "-0.5", "0", "1"]),
        ({"nose_lenght": 50.0}, ["nose_lenght", "nose_length", "face_width"]),
        ({"skin_tone": 1.5}, ["skin_tone", "1.5"]),
    ],
)
def test_bad_parameters_raise(kw, words):
    with pytest.raises(InputError) as ei:
        P.procedural_head(cache=False, **kw)
    msg = str(ei.value)
    for w in words:
        assert w in msg


def test_cache_hit_and_corrupt_file(head, tmp_path, monkeypatch):
    """Built once, then read from the cache (skin tone shares the entry); a corrupt file is
    ignored and built again. The build itself is stood in for by the run's head (its own tests
    are above): this checks the cache."""
    monkeypatch.setenv("FXGEN_CACHE_DIR", str(tmp_path))
    builds = []

    def build(vals):
        builds.append(vals)
        return None, np.array(head.skin.vertices), np.array(head.skin.faces), dict(head.landmarks)

    monkeypatch.setattr(P, "_build", build)
    first = P.procedural_head()
    files = list(tmp_path.glob("procedural_head_*.npz"))
    assert len(builds) == 1 and len(files) == 1
    again = P.procedural_head()
    assert len(builds) == 1  # read, not built
    assert np.array_equal(again.skin.vertices, first.skin.vertices)
    assert np.array_equal(again.skin.faces, first.skin.faces)
    for k in LANDMARK_NAMES:
        assert np.array_equal(again.landmark(k), first.landmark(k))
    # skin tone does not change the geometry, so it shares the cache entry
    toned = P.procedural_head(skin_tone=0.8)
    assert toned.skin_tone == 0.8 and len(builds) == 1
    assert len(list(tmp_path.glob("procedural_head_*.npz"))) == 1
    # a corrupt file is ignored and rebuilt
    files[0].write_bytes(b"not an npz file")
    rebuilt = P.procedural_head()
    assert len(builds) == 2
    assert np.array_equal(rebuilt.skin.vertices, head.skin.vertices)
    assert files[0].stat().st_size > 1000
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))


def test_skin_vertices_on_the_zero_set(head):
    """Every skin vertex lies on the field's zero level set (Newton projection converged)."""
    A = P._anatomy({k: head.params[k] for k in P.SHAPE_PARAMETERS})
    d = np.abs(P.head_sdf(A, np.asarray(head.skin.vertices)))
    assert d.max() < 0.005, f"{(d >= 0.005).sum()} vertices off the surface, worst {d.max():.4f} mm"
