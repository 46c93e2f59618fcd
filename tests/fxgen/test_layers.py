"""Tests of fxgen.layers: pattern layers over regions, damping, schedule, valid vertices."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pydantic import ValidationError

from fxgen import patterns
from fxgen.errors import InputError, MissingLandmarkError
from fxgen.face.synthetic import grid_face
from fxgen.layers import damping, prepare, smootherstep, valid_subset, vertex_areas
from fxgen.spec.expression import Layer, RegionSpec, Schedule, Term

PARAMS = {
    "forehead": {"alpha": 1.0, "beta": 0.5},
    "eye_corner": {"alpha": -1.0, "beta": -1.5, "gamma": 14.0},
    "cheek": {"alpha": 1.0, "beta": 5.0},
    "frown": {"alpha": 1.0, "beta": 2.0},
    "dimple": {},
    "eye_pouch": {"alpha": 2.0, "beta": 1.7, "gamma": 2.0},
}
SCALES = {"forehead": 8.0, "eye_corner": 1.0, "cheek": 4.0, "frown": 2.0, "dimple": 8.0,
          "eye_pouch": 3.0}
HOLD = Schedule(onset=0.0, ramp=0.2, hold=math.inf, rate=0.0, t0=0.5)


def layer(pattern="cheek", *, name=None, center="cheek_l", extents=(14.0, 12.0), params=None,
          schedule=HOLD, **kw) -> Layer:
    kw.setdefault("x_scale_mm", SCALES[pattern])
    return Layer(
        name=name or f"test_{pattern}",
        region=RegionSpec(center=center, extents_mm=extents),
        terms=(Term(pattern=pattern, params=PARAMS[pattern] if params is None else params),),
        schedule=schedule,
        **kw,
    )


def region_displacement(deformer, time, pl_index=0):
    """Displacement of every vertex of layer ``pl_index``'s region (0 where not valid)."""
    pl = deformer.layers[pl_index]
    moved = deformer.deform(time) - deformer.rest_vertices
    return np.einsum("ij,ij->i", moved[pl.region.vertex_ids],
                     _normals(deformer)[pl.region.vertex_ids])


def _normals(deformer):
    full = np.zeros_like(deformer.rest_vertices)
    full[deformer.vertex_ids] = deformer.rest_normals
    return full


# ------------------------------------------------------------------------- damping, schedule


def test01_damping_plateau_and_border():
    rho = np.linspace(0, 1, 2001)
    d = damping(rho, 0.4)
    assert np.all(d[rho <= 0.4] == 1.0)
    assert d[-1] == 0.0 and np.all(np.diff(d) <= 1e-15)
    slope = np.gradient(d, rho)
    assert abs(slope[-1]) < 1e-2 and abs(slope[np.searchsorted(rho, 0.4)]) < 1e-2
    assert smootherstep(0.5) == pytest.approx(0.5)


def test02_schedule_envelope_and_paper_t():
    s = Schedule(onset=0.5, ramp=0.4, hold=1.0, release=0.3, rate=2.0, t0=0.25)
    times = np.linspace(0, 3, 3001)
    w = np.array([s.envelope(t) for t in times])
    assert np.all(w[times <= 0.5] == 0.0)
    assert np.all(w[(times >= 0.9) & (times <= 1.9)] == 1.0)
    assert np.all(w[times >= 2.2] == 0.0)
    assert np.all((w >= 0) & (w <= 1))
    assert np.max(np.abs(np.diff(w))) < 0.01  # continuous, smooth ramps
    assert s.paper_t(0.0) == 0.25 and s.paper_t(0.5) == 0.25
    assert s.paper_t(2.5) == pytest.approx(0.25 + 2.0 * 2.0)  # keeps running after release
    with pytest.raises(ValidationError, match="rate"):
        Schedule(rate=-1.0)
    # The scalar envelope is the vectorised smootherstep's, value for value.
    ramp = (times - 0.5) / 0.4
    rising = (times > 0.5) & (times < 0.9)
    np.testing.assert_array_equal(w[rising], smootherstep(ramp[rising]))


# ------------------------------------------------------------------------- displacement field


def test03_zero_outside_region_and_continuous_at_border(sphere_face):
    la = layer("cheek", plateau=0.5)
    d = prepare(sphere_face, [la])
    pl = d.layers[0]
    verts = d.deform(1.0)
    outside = np.ones(len(verts), dtype=bool)
    outside[pl.region.vertex_ids] = False
    assert np.array_equal(verts[outside], d.rest_vertices[outside])
    disp = region_displacement(d, 1.0)
    rho = pl.region.rho
    assert np.max(np.abs(disp)) > 0.1 * la.amplitude_mm
    # bounded by the damping, so it goes to 0 at the border
    assert np.all(np.abs(disp) <= 2.0 * la.amplitude_mm * damping(rho, 0.5) + 1e-7)
    assert np.max(np.abs(disp[rho > 0.95])) < 2e-3 * la.amplitude_mm


def test04_zero_before_onset(sphere_face):
    la = layer("forehead", center="forehead_center", extents=(30.0, 15.0),
               schedule=Schedule(onset=0.5, ramp=0.3, rate=1.0))
    d = prepare(sphere_face, [la])
    for t in (-1.0, 0.0, 0.4999, 0.5):
        assert np.array_equal(d.deform(t), d.rest_vertices)
    assert not np.array_equal(d.deform(0.7), d.rest_vertices)


@pytest.mark.parametrize("pattern", sorted(PARAMS))
def test05_amplitude_is_peak_to_peak_and_scales_with_envelope(sphere_face, pattern):
    center = {"eye_corner": "eye_outer_corner_l", "dimple": "dimple_l"}.get(pattern, "cheek_l")
    params = dict(PARAMS[pattern])
    if pattern == "eye_pouch":
        params["gamma"] = 1.0  # amplitude_mm holds at the reference depth parameter
    la = layer(pattern, center=center, amplitude_mm=0.4, params=params,
               schedule=Schedule(onset=0.0, ramp=0.5, rate=0.0, t0=0.5))
    d = prepare(sphere_face, [la])
    full = region_displacement(d, 1.0)
    assert np.ptp(full) == pytest.approx(0.4, rel=1e-4)
    w = float(la.schedule.envelope(0.2))
    assert 0 < w < 1
    np.testing.assert_allclose(region_displacement(d, 0.2), w * full, atol=1e-6)


def test06_offset_removal(sphere_face):
    # The forehead pattern is >= 1 everywhere; the layer must not inflate its region.
    la = layer("forehead", center="forehead_center", extents=(30.0, 15.0))
    d = prepare(sphere_face, [la])
    pl = d.layers[0]
    raw = patterns.evaluate("forehead", pl.x, pl.y, 0.5, **PARAMS["forehead"])
    assert raw.min() >= 1.0
    disp = region_displacement(d, 1.0)
    a = vertex_areas(sphere_face.skin.vertices, sphere_face.skin.faces)[pl.region.vertex_ids]
    assert abs(np.sum(a * disp)) < 1e-5 * np.sum(a * np.abs(disp))
    inward = prepare(sphere_face, [la.with_options(offset="max")])
    assert region_displacement(inward, 1.0).max() <= 1e-7
    outward = prepare(sphere_face, [la.with_options(offset="min")])
    assert region_displacement(outward, 1.0).min() >= -1e-7


@pytest.mark.parametrize("pattern,param", [("cheek", "alpha"), ("frown", "alpha"),
                                           ("forehead", "alpha"), ("eye_corner", "alpha"),
                                           ("eye_pouch", "gamma")])
def test07_depth_parameter_acts_as_the_paper_says(sphere_face, pattern, param):
    center = "eye_outer_corner_l" if pattern == "eye_corner" else "cheek_l"
    base = layer(pattern, center=center, amplitude_mm=0.4)
    p2 = dict(PARAMS[pattern])
    p2[param] = 2.0 * p2[param]
    deeper = layer(pattern, center=center, amplitude_mm=0.4, params=p2)
    d1, d2 = prepare(sphere_face, [base]), prepare(sphere_face, [deeper])
    pp1, pp2 = np.ptp(region_displacement(d1, 1.0)), np.ptp(region_displacement(d2, 1.0))
    pl = d1.layers[0]
    dmp = pl.weight

    def ref_ptp(params):
        z = patterns.evaluate(pattern, pl.x, pl.y, 0.5, **params)
        return np.ptp(dmp * (z - np.average(z, weights=dmp * _areas(sphere_face, pl))))

    expected = ref_ptp(p2) / ref_ptp(PARAMS[pattern])
    assert pp2 / pp1 == pytest.approx(expected, rel=1e-3)
    if pattern in ("cheek", "frown", "eye_corner"):
        assert pp2 / pp1 == pytest.approx(2.0, rel=1e-3)  # linear in alpha
    else:
        assert pp2 / pp1 > 1.2


def _areas(face, pl):
    return vertex_areas(face.skin.vertices, face.skin.faces)[pl.region.vertex_ids]


@pytest.fixture(scope="module")
def flat_face():
    return grid_face((-20.0, 20.0), (-20.0, 20.0), 0.2, {"c": (0.0, 0.0)})


@pytest.mark.parametrize("beta,x_scale", [(5.0, 4.0), (8.0, 2.5)])
def test08_cheek_ring_spacing_in_mm(flat_face, beta, x_scale):
    la = Layer(name="rings", region=RegionSpec(center="c", extents_mm=(18.0, 18.0)),
               terms=(Term(pattern="cheek", params={"alpha": 1.0, "beta": beta}),),
               x_scale_mm=x_scale, schedule=HOLD, plateau=0.8)
    d = prepare(flat_face, [la])
    pl = d.layers[0]
    disp = region_displacement(d, 1.0)
    xy = pl.region.local_xy
    line = (np.abs(xy[:, 1]) < 0.05) & (xy[:, 0] > 1.0) & (pl.region.rho < 0.8)
    x, z = xy[line, 0], disp[line]
    order = np.argsort(x)
    x, z = x[order], z[order]
    up = np.flatnonzero((z[:-1] < 0) & (z[1:] >= 0))
    xc = x[up] - z[up] * (x[up + 1] - x[up]) / (z[up + 1] - z[up])
    assert len(xc) >= 2
    assert np.mean(np.diff(xc)) == pytest.approx(2 * np.pi / beta * x_scale, rel=0.03)


def test09_paper_t_runs_the_pattern(sphere_face):
    la = layer("cheek", schedule=Schedule(ramp=0.1, rate=2.0, t0=0.0))
    d = prepare(sphere_face, [la])
    a, b = region_displacement(d, 0.5), region_displacement(d, 1.0)
    assert np.ptp(a) == pytest.approx(np.ptp(b), rel=0.1)
    assert np.max(np.abs(a - b)) > 0.1 * np.ptp(a)  # the rings moved
    assert d.paper_t(1.0) == {"test_cheek": pytest.approx(2.0)}


def test10_fast_kernels_match_fxgen_patterns(sphere_face):
    for pattern in sorted(PARAMS):
        center = "eye_outer_corner_l" if pattern == "eye_corner" else "cheek_l"
        d = prepare(sphere_face, [layer(pattern, center=center)], dtype=np.float64)
        pl = d.layers[0]
        x, y = pl.x[pl.subset], pl.y[pl.subset]
        for t in (0.0, 0.5, 3.7):
            want = patterns.evaluate(pattern, x, y, t, **PARAMS[pattern])
            np.testing.assert_allclose(pl.primary(t), want, rtol=1e-12, atol=1e-12,
                                       err_msg=pattern)


# ------------------------------------------------------------------------- valid vertices


def test11_valid_subset_seeded_covering_and_sized(sphere_face):
    la = layer("cheek", valid_fraction=0.2, seed=3, extents=(20.0, 16.0))
    a = prepare(sphere_face, [la]).layers[0]
    b = prepare(sphere_face, [la]).layers[0]
    c = prepare(sphere_face, [la.with_options(seed=4)]).layers[0]
    big_n = len(a.region.vertex_ids)
    assert len(a.vertex_ids) == round(0.2 * big_n)
    assert np.array_equal(a.vertex_ids, b.vertex_ids)
    assert not np.array_equal(a.vertex_ids, c.vertex_ids)
    xy = a.region.local_xy
    lo, hi = xy.min(0), xy.max(0)
    cell = np.minimum(((xy - lo) / (hi - lo) * 4).astype(int), 3)
    key = cell[:, 0] * 4 + cell[:, 1]
    chosen = np.isin(a.region.vertex_ids, a.vertex_ids)
    for k in np.unique(key):
        if np.sum(key == k) >= 10:
            assert chosen[key == k].any(), f"grid cell {k} has no valid vertex"
    # null vertices stay where they are
    d = prepare(sphere_face, [la])
    moved = np.any(d.deform(1.0) != d.rest_vertices, axis=1)
    assert np.all(np.isin(np.flatnonzero(moved), a.vertex_ids))
    assert set(np.flatnonzero(moved)) <= set(a.vertex_ids.tolist())


def test12_valid_subset_function():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-10, 10, (5000, 2))
    s = valid_subset(xy, 0.05, seed=1)
    assert len(s) == 250 and np.all(np.diff(s) > 0)
    assert np.array_equal(valid_subset(xy, 1.0, 0), np.arange(5000))
    with pytest.raises(InputError):
        valid_subset(xy, 0.0, 0)


# ------------------------------------------------------------------------- composition


def test13_layers_compose_and_order_does_not_matter(sphere_face):
    a = layer("cheek", name="a")
    b = layer("eye_pouch", name="b", extents=(12.0, 10.0), amplitude_mm=0.3)
    ab = prepare(sphere_face, [a, b]).deform(1.0)
    ba = prepare(sphere_face, [b, a]).deform(1.0)
    rest = np.asarray(sphere_face.skin.vertices)
    da = prepare(sphere_face, [a]).deform(1.0) - rest
    db = prepare(sphere_face, [b]).deform(1.0) - rest
    np.testing.assert_allclose(ab, ba, atol=1e-9)
    np.testing.assert_allclose(ab - rest, da + db, atol=1e-6)
    both = prepare(sphere_face, [a, b])
    overlap = np.intersect1d(both.layers[0].vertex_ids, both.layers[1].vertex_ids)
    assert len(overlap) > 10


def test14_vertex_order_count_and_no_nan(sphere_face):
    d = prepare(sphere_face, [layer("forehead", center="forehead_center"),
                              layer("dimple", center="dimple_l")])
    f = d.face_at(1.0)
    assert len(f.skin.vertices) == len(sphere_face.skin.vertices)
    assert np.array_equal(f.skin.faces, sphere_face.skin.faces)
    assert np.all(np.isfinite(f.skin.vertices)) and np.all(np.isfinite(f.skin.vertex_normals))
    buf = d.new_buffer(np.float32)
    np.testing.assert_allclose(d.deform(1.0, out=buf), f.skin.vertices, atol=1e-4)
    assert set(f.landmarks) == set(sphere_face.landmarks)


# ------------------------------------------------------------------------- errors


def test15_errors_name_the_key_and_value(sphere_face):
    region = RegionSpec(center="cheek_l", extents_mm=(10, 10))
    with pytest.raises(ValidationError, match=r"unknown pattern 'wrinkle'.*cheek, dimple"):
        Term(pattern="wrinkle")
    with pytest.raises(ValidationError, match=r"(?s)params.alpha.*'deep'"):
        Term(pattern="cheek", params={"alpha": "deep", "beta": 1})
    with pytest.raises(ValidationError, match=r"gamma=-1"):
        Term(pattern="eye_pouch", params={"alpha": 1, "beta": 1, "gamma": -1})
    with pytest.raises(ValidationError, match=r"missing parameter.*beta"):
        Term(pattern="cheek", params={"alpha": 1})
    with pytest.raises(ValidationError, match=r"amplitude_mm"):
        layer("cheek", name="bad", amplitude_mm=-1.0)
    with pytest.raises(ValidationError, match=r"(?s)amplitude_mm.*less than or equal to 10"):
        layer("cheek", name="bad", amplitude_mm=1e9)  # a unit slip, not an expression
    with pytest.raises(ValidationError, match=r"terms"):
        Layer(name="bad", region=region, terms=())
    with pytest.raises(InputError, match=r"'tiny'.*region.*selects"):
        prepare(sphere_face, [layer("cheek", name="tiny", extents=(0.01, 0.01))])
    face = sphere_face
    with pytest.raises(MissingLandmarkError, match=r"'lost'.*'temple_l'"):
        prepare(face, [layer("cheek", name="lost", center="temple_l")])
    with pytest.raises(InputError, match="unique"):
        prepare(face, [layer("cheek", name="x"), layer("cheek", name="x")])
