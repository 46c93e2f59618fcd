"""Tests of shedding tears (Lin & Cheng §4.2): closed shells embedded in the skin, growing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from _tear_faces import ellipsoid_head
from fxgen.errors import InputError, MissingLandmarkError
from fxgen.tears import shedding_tear, tear_path, tears_at
from fxgen.meshops import vertex_normals
from fxgen.proximity import SkinPatch
from fxgen.tears.shedding import (
    _polyline_coords,
    _shedding_tear,
    _truncate,
    cross_profile,
    half_width,
    subdivision_edge,
    width_noise,
)
from fxgen.spec.tear import DripTear, ShedTear, tear_from_dict

#: Signed distances of shell vertices match their targets to this, mm (flat skin triangles,
#: offsets along averaged vertex normals).
SD_TOL = 2e-3

#: A fixed-height rivulet (``thickness_mm``, the parabolic cap of ``profile_power``); the
#: contact-angle cross-section, the default, has tests of its own (test02c, test02d).
SPEC = ShedTear(kind="shed", side="left", path_length_mm=30.0, roughness=0.08, seed=3,
                thickness_mm=0.25)
TIMES = (0.0, 0.4, 0.8, 1.2)


def ray_triangle_hits(origins, directions, triangles, max_t=np.inf):
    """Nearest hit (q,) of each ray with any of its candidate triangles (q, c, 3, 3)
    (Moller-Trumbore; ``inf`` where none within ``max_t``)."""
    o = origins[:, None, :]
    d = np.broadcast_to(directions[:, None, :], triangles.shape[:2] + (3,))
    e1 = triangles[:, :, 1] - triangles[:, :, 0]
    e2 = triangles[:, :, 2] - triangles[:, :, 0]
    pv = np.cross(d, e2)
    det = np.einsum("qcd,qcd->qc", e1, pv)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - triangles[:, :, 0]
    u = np.einsum("qcd,qcd->qc", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = np.einsum("qcd,qcd->qc", d, qv) * inv
    t = np.einsum("qcd,qcd->qc", e2, qv) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= max_t)
    return np.where(hit, t, np.inf).min(axis=1)


@pytest.fixture(scope="module")
def head():
    face = ellipsoid_head(6)
    return face, SkinPatch(face.skin.vertices, face.skin.faces)


@pytest.fixture(scope="module")
def frames(head):
    face, _ = head
    return [shedding_tear(face, SPEC, t) for t in TIMES]


def _edges_twice(faces):
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    _, counts = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    return len(np.unique(e, axis=0)) == len(e) and np.all(counts == 2)


def test01_closed_manifold_outward_every_frame(head, frames):
    face, skin = head
    for r in frames:
        m, nb = r.mesh, r.n_base
        assert m.is_watertight and m.is_winding_consistent and _edges_twice(m.faces)
        assert m.volume > 0
        assert len(m.vertices) == 2 * nb
        # top faces face away from the skin, bottom faces into it
        top = m.faces[(m.faces >= nb).all(axis=1)]
        bot = m.faces[(m.faces < nb).all(axis=1)]
        c_top = m.vertices[top].mean(axis=1)
        _, _, tri, bary = skin.closest(c_top)
        n_skin = skin.normal_at(tri, bary)
        assert (np.einsum("ij,ij->i", m.face_normals[(m.faces >= nb).all(axis=1)], n_skin) > 0.5).all()
        _, _, tri, bary = skin.closest(m.vertices[bot].mean(axis=1))
        assert (np.einsum("ij,ij->i", m.face_normals[(m.faces < nb).all(axis=1)], skin.normal_at(tri, bary)) < -0.9).all()


def test02_bottom_inside_top_outside(head, frames):
    _, skin = head
    for r in frames:
        sd = skin.signed_distance(r.mesh.vertices)
        nb = r.n_base
        np.testing.assert_allclose(sd[:nb], -SPEC.embed_depth_mm, atol=SD_TOL)
        assert sd[nb:].min() >= SPEC.edge_height_mm - SD_TOL  # outside everywhere, by h_edge
        peak = SPEC.thickness_mm * SPEC.head_factor + SPEC.bump_height_mm
        assert sd[nb:].max() <= peak + SD_TOL
        assert sd[nb:].max() >= SPEC.thickness_mm * SPEC.head_factor - 0.05  # the head bead


def _profile_data(face, skin, spec, time):
    """Signed heights of the top vertices and their relative distance u from the centre line."""
    r = shedding_tear(face, spec, time)
    nb = r.n_base
    base, _, _, _ = skin.closest(r.mesh.vertices[:nb])  # the bottom's foot on the skin
    path = tear_path(face, spec)
    pts, nrm, cum = _truncate(path, r.covered_length_mm)
    dist, sigma, _ = _polyline_coords(base, pts, nrm, cum)
    u = dist / half_width(spec, sigma, r.covered_length_mm)
    return r, skin.signed_distance(r.mesh.vertices[nb:]), u, sigma


@pytest.mark.parametrize("angle", [20.0, 52.0, 85.0])
def test02c_height_follows_width_at_the_contact_angle(head, angle):
    """With a contact angle the cross-section is the circular arc meeting the skin at that
    angle: on the centre line ``a tan(theta / 2)`` of the local half-width ``a`` (so the height
    follows the width along the track), near the outline the slope ``tan(theta)``; the shell
    closed, its bottom inside and its top outside the skin."""
    face, skin = head
    spec = ShedTear(kind="shed", side="left", path_length_mm=30.0, roughness=0.0, seed=3,
                    contact_angle_deg=angle, edge_height_mm=0.02)
    assert spec.thickness_mm is None
    r, sd, u, sigma = _profile_data(face, skin, spec, 1.2)
    a = half_width(spec, sigma, r.covered_length_mm)
    body = (sigma > 0.5) & (sigma < r.covered_length_mm - spec.head_length_mm - spec.width_mm)
    th = np.radians(angle)
    centre = body & (u < 0.05)
    assert centre.sum() > 20
    np.testing.assert_allclose(sd[centre], a[centre] * np.tan(th / 2), rtol=0.04, atol=0.01)
    assert np.ptp(a[centre]) > 0.2 and np.ptp(sd[centre]) > 0.2 * np.tan(th / 2)  # follows w
    # the profile is the arc through the outline whose slope there is tan(theta): the water
    # meets the skin at the contact angle
    uu = np.array([0.0, 0.2, 0.5, 0.8, 1.0 - 1e-7, 1.0])
    hh = cross_profile(spec.model_copy(update={"edge_height_mm": 0.02}), uu, 1.0)
    R = 1.0 / np.sin(th)  # the arc's radius for a = 1, its centre R cos(theta) under the skin
    np.testing.assert_allclose(np.hypot(uu[:4], hh[:4] + R * np.cos(th)), R, rtol=1e-9)
    slope = (np.sqrt(R**2 - uu[4] ** 2) - np.sqrt(R**2 - 1.0)) / 1e-7
    assert abs(slope / np.tan(th) - 1.0) < 1e-3
    assert hh[-1] == 0.02  # the short side wall at the outline
    m, nb = r.mesh, r.n_base
    assert m.is_watertight and m.volume > 0
    full = skin.signed_distance(m.vertices)
    assert full[:nb].max() < 0 and full[nb:].min() >= spec.edge_height_mm - SD_TOL


def test02d_contact_angle_input():
    """A contact angle outside (0, 180) degrees, or one given with a fixed thickness, is
    refused naming the key."""
    for bad in (0.0, 180.0, -5.0, 200.0):
        with pytest.raises(InputError, match="contact_angle_deg"):
            tear_from_dict({"kind": "shed", "contact_angle_deg": bad})
    with pytest.raises(InputError, match="not both"):
        tear_from_dict({"kind": "shed", "contact_angle_deg": 40.0, "thickness_mm": 0.3})
    # the default: tears on skin by Zisman's rule from the cited surface tensions
    from fxgen.constants import TEAR_CONTACT_ANGLE_DEG, tear_on_skin_contact_angle_deg

    assert ShedTear(kind="shed").contact_angle_deg == TEAR_CONTACT_ANGLE_DEG
    assert 45.0 < tear_on_skin_contact_angle_deg() < 60.0


def test02b_cross_section_profile(head):
    """Away from the head, the top's height over the skin is the rounded cap h(d) of the spec."""
    face, skin = head
    spec = SPEC.model_copy(update={"roughness": 0.0})
    r, sd, u, sigma = _profile_data(face, skin, spec, 1.2)
    body = (sigma > 0.5) & (sigma < r.covered_length_mm - spec.head_length_mm - spec.width_mm)
    assert body.sum() > 500
    want = spec.edge_height_mm + (spec.thickness_mm - spec.edge_height_mm) * (
        1.0 - np.clip(u, 0, 1) ** 2
    ) ** spec.profile_power
    np.testing.assert_allclose(sd[body], want[body], atol=0.01)
    np.testing.assert_allclose(cross_profile(spec, u[body]), want[body], atol=1e-12)
    # thickest along the centre line, thin at the outline: a meniscus, not a flat belt
    centre, rim = body & (u < 0.1), body & (u > 0.97)
    assert centre.sum() > 20 and rim.sum() > 20
    assert np.all(np.abs(sd[centre] - spec.thickness_mm) < 0.01 + 0.02 * spec.thickness_mm)
    assert np.all(sd[rim] < spec.edge_height_mm + 0.05)
    assert sd[body].min() >= spec.edge_height_mm - SD_TOL
    # the cross-width resolution resolves the profile: several vertices per half-width
    assert subdivision_edge(spec) <= spec.width_mm / 8 + 1e-12
    for lo in np.arange(0.0, 1.0, 0.125):
        assert (body & (u >= lo) & (u < lo + 0.125)).sum() > 20
    # other exponents and edge heights follow too
    flat = spec.model_copy(update={"profile_power": 0.5, "edge_height_mm": 0.05, "thickness_mm": 0.4})
    r, sd, u, sigma = _profile_data(face, skin, flat, 1.2)
    body = (sigma > 0.5) & (sigma < r.covered_length_mm - flat.head_length_mm - flat.width_mm)
    np.testing.assert_allclose(sd[body], cross_profile(flat, u[body]), atol=0.015)
    assert sd.min() >= 0.05 - SD_TOL


def test02c_width_varies_along_the_path(head):
    face, _ = head
    spec = SPEC.model_copy(update={"roughness": 0.0})
    path = tear_path(face, spec)
    r = shedding_tear(face, spec, 1.2)
    h = r.covered_length_mm
    w0, a = spec.width_mm / 2, spec.width_variation
    s = np.linspace(0.0, h, 2000)
    hw = half_width(spec, s, h)
    assert hw.min() >= w0 * (1 - a) - 1e-12 and hw.max() <= w0 * (1 + a) + 1e-12
    behind = s < h - spec.head_length_mm - w0
    assert hw[behind].max() - hw[behind].min() > 0.8 * a * w0  # it really pinches and bulges
    assert np.all(np.abs(np.diff(hw) / np.diff(s)) < 4 * a * w0 / spec.width_wavelength_mm * 3)  # smoothly
    np.testing.assert_allclose(half_width(spec, [h, h + 3.0], h), w0)  # the head keeps the mean width
    n = width_noise(spec, np.linspace(0, 200, 5000))
    assert n.min() >= -1 and n.max() <= 1 and n.max() - n.min() > 1.2
    # the outline follows the half-width: the base's lateral extent per slice of arc length
    pts, nrm, cum = _truncate(path, h)
    base = r.mesh.vertices[: r.n_base]
    _, sigma, lateral = _polyline_coords(base, pts, nrm, cum)
    edges = np.arange(0.5, h - spec.head_length_mm - w0, 0.5)
    got = np.array([np.abs(lateral[(sigma >= e) & (sigma < e + 0.5)]).max() for e in edges])
    want = np.array([half_width(spec, np.linspace(e, e + 0.5, 20), h).max() for e in edges])
    np.testing.assert_allclose(got, want, atol=0.1)
    assert got.max() - got.min() > 0.5 * a * w0
    # a different seed gives a different outline; no variation gives the constant width
    other = half_width(spec.model_copy(update={"seed": 4}), s, h)
    assert np.abs(other - hw)[behind].max() > 0.2 * a * w0
    np.testing.assert_allclose(half_width(spec.model_copy(update={"width_variation": 0.0}), s, h), w0)
    # a point of skin well behind the front keeps its width as the tear grows
    np.testing.assert_allclose(half_width(spec, s[behind], h), half_width(spec, s[behind], h + 10.0))


def test02d_edge_height(head):
    face, skin = head
    for he in (0.02, 0.08):
        spec = SPEC.model_copy(update={"edge_height_mm": he})
        r = shedding_tear(face, spec, 0.8)
        nb = r.n_base
        sd = skin.signed_distance(r.mesh.vertices[nb:])
        assert sd.min() >= he - SD_TOL
        # the outline's top vertices (on the side walls) stand h_edge above the skin
        e = r.mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        e = e[(e >= nb).all(axis=1) == False]  # noqa: E712
        walls = np.unique(e[(e >= nb).any(axis=1)].max(axis=1)) - nb
        assert len(walls) > 50
        np.testing.assert_allclose(np.median(sd[walls]), he, atol=0.01)
    with pytest.raises(InputError, match="edge_height_mm"):
        tear_from_dict({"kind": "shed", "edge_height_mm": 0.01})
    with pytest.raises(InputError, match="edge_height_mm"):
        tear_from_dict({"kind": "shed", "thickness_mm": 0.1, "edge_height_mm": 0.2})


def test03_no_air_gap_under_the_film(head, frames):
    """Rays from the top surface straight down meet the skin before leaving the water."""
    face, _ = head
    r = frames[-1]
    m, nb = r.mesh, r.n_base
    is_top = (m.faces >= nb).all(axis=1)
    origins = m.vertices[m.faces[is_top]].mean(axis=1)
    _, _, tri, bary = SkinPatch(face.skin.vertices, face.skin.faces).closest(origins)
    dirs = -SkinPatch(face.skin.vertices, face.skin.faces).normal_at(tri, bary)  # straight down
    sv, sf = np.asarray(face.skin.vertices), np.asarray(face.skin.faces)
    _, near = cKDTree(sv[sf].mean(axis=1)).query(origins, k=12)
    t_skin = ray_triangle_hits(origins, dirs, sv[sf[near]], max_t=5.0)
    exits = m.faces[~is_top]  # bottom and side walls: where a ray would leave the water
    _, nearb = cKDTree(m.vertices[exits].mean(axis=1)).query(origins, k=64)
    t_exit = ray_triangle_hits(origins, dirs, m.vertices[exits[nearb]], max_t=5.0)
    assert np.isfinite(t_skin).all() and np.isfinite(t_exit).all()
    assert (t_skin < t_exit).all()


def test04_covered_length_grows_as_s_plus_ct(head, frames):
    face, _ = head
    path = tear_path(face, SPEC)
    hw = SPEC.width_mm / 2
    for time, r in zip(TIMES, frames):
        h = min(SPEC.timing.s + SPEC.timing.c * SPEC.timing.paper_t(time), path.length)
        assert r.covered_length_mm == pytest.approx(h)
        base = r.mesh.vertices[: r.n_base]
        pts, nrm, cum = _truncate(path, path.length)
        _, sigma, lateral = _polyline_coords(base, pts, nrm, cum)
        # the outline: the capsule of half-width hw around the path's first h mm
        assert sigma.max() == pytest.approx(h + hw, abs=0.1)  # the head keeps the mean width
        assert sigma.min() == pytest.approx(-float(half_width(SPEC, 0.0, h)), abs=0.1)
        a = SPEC.width_variation
        assert hw * (1 - a) - 0.1 < np.abs(lateral).max() <= hw * (1 + a) + 0.1
    late = shedding_tear(face, SPEC, 2.5)  # s + c t = 40.5 mm > the 30 mm path
    assert late.covered_length_mm == pytest.approx(path.length)  # clipped at the end
    assert np.all(np.diff([r.mesh.volume for r in frames]) > 0)


def _heights(r):
    v = r.mesh.vertices
    return np.linalg.norm(v[r.n_base :] - v[: r.n_base], axis=1) - SPEC.embed_depth_mm


def test05_noise_only_raises(head):
    face, _ = head
    plain = _shedding_tear(face, SPEC.model_copy(update={"roughness": 0.0}), 0.6)
    raw = _shedding_tear(face, SPEC, 0.6, smooth=False)
    smooth = _shedding_tear(face, SPEC, 0.6)
    assert plain.n_base == raw.n_base == smooth.n_base
    d_raw, d_smooth = _heights(raw) - _heights(plain), _heights(smooth) - _heights(plain)
    assert d_raw.min() >= -1e-12 and d_smooth.min() >= -1e-12  # before and after MLS
    frac = np.mean(d_raw > 1e-9)
    assert 0.5 * SPEC.roughness < frac < 2 * SPEC.roughness  # density follows roughness
    assert d_smooth.max() < d_raw.max()  # MLS smoothed the spikes...
    assert np.mean(d_smooth > 1e-6) > 2 * frac  # ...into wider bumps


def test06_seed(head):
    face, _ = head
    a = shedding_tear(face, SPEC, 0.6).mesh
    b = shedding_tear(face, SPEC, 0.6).mesh
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    c = shedding_tear(face, SPEC.model_copy(update={"seed": 4}), 0.6).mesh
    assert len(a.vertices) != len(c.vertices) or np.abs(a.vertices - c.vertices).max() > 1e-3  # outline
    # with a constant width, a seed moves only the bumps: same base, different top
    still = SPEC.model_copy(update={"width_variation": 0.0})
    a = shedding_tear(face, still, 0.6).mesh
    c = shedding_tear(face, still.model_copy(update={"seed": 4}), 0.6).mesh
    assert len(a.vertices) == len(c.vertices)
    nb = len(a.vertices) // 2
    np.testing.assert_array_equal(a.vertices[:nb], c.vertices[:nb])
    assert np.abs(a.vertices[nb:] - c.vertices[nb:]).max() > 1e-3


def test07_bumps_stay_on_the_same_skin_as_the_tear_grows(head):
    face, _ = head
    r1, r2 = (_shedding_tear(face, SPEC, t, smooth=False) for t in (0.3, 0.6))
    b1, b2 = r1.mesh.vertices[: r1.n_base], r2.mesh.vertices[: r2.n_base]
    bumps1 = _heights(r1) - SPEC.thickness_mm
    d, j = cKDTree(b2).query(b1)
    # away from both heads (the bead moves with the front): the first 3 mm of the path
    same = (d < 1e-9) & (np.linalg.norm(b1 - face.landmark("eye_inner_corner_l"), axis=1) < 3)
    assert same.sum() > 100
    np.testing.assert_allclose(bumps1[same], (_heights(r2) - SPEC.thickness_mm)[j[same]], atol=1e-12)


def test08_follows_a_deformed_face(head):
    face, _ = head
    path = tear_path(face, SPEC)
    centre = path.points[len(path.points) // 2]
    v = np.asarray(face.skin.vertices)
    n = vertex_normals(v, np.asarray(face.skin.faces))
    bump = 1.5 * np.exp(-np.sum((v - centre) ** 2, axis=1) / (2 * 6.0**2))
    moved = face.with_skin_vertices(v + bump[:, None] * n)
    skin2 = SkinPatch(moved.skin.vertices, moved.skin.faces)
    r = shedding_tear(moved, SPEC, 1.2)
    sd = skin2.signed_distance(r.mesh.vertices)
    np.testing.assert_allclose(sd[: r.n_base], -SPEC.embed_depth_mm, atol=SD_TOL)
    assert sd[r.n_base :].min() >= SPEC.edge_height_mm - SD_TOL
    near = np.linalg.norm(r.mesh.vertices - centre, axis=1) < 2.0
    assert near.any()
    _, d_before, _, _ = SkinPatch(face.skin.vertices, face.skin.faces).closest(r.mesh.vertices[near])
    assert d_before.min() > 1.0  # it moved out with the skin


def test09_wetness(head, frames):
    face, _ = head
    r = frames[1]
    w = r.wetness
    assert w.dtype == np.float32 and w.shape == (len(face.skin.vertices),)
    assert w.min() >= 0 and w.max() <= 1
    path = tear_path(face, SPEC)
    pts, nrm, cum = _truncate(path, r.covered_length_mm)
    dist, sigma, _ = _polyline_coords(np.asarray(face.skin.vertices), pts, nrm, cum)
    hw = half_width(SPEC, sigma, r.covered_length_mm)  # the outline's local half-width
    assert (dist < hw).sum() > 5 and np.all(w[dist < hw] == 1)
    assert np.all(w[dist > hw + SPEC.wet_fade_mm] == 0)
    np.testing.assert_array_equal(tears_at(face, [SPEC], TIMES[1])[1], w)
    later = SPEC.model_copy(update={"timing": SPEC.timing.model_copy(update={"onset": 5.0})})
    meshes, wet = tears_at(face, [later], 1.0)
    assert meshes == [] and not wet.any()


def test10_user_path_and_entry_point(head):
    face, skin = head
    spec = SPEC.model_copy(update={"path": ("eye_inner_corner_l", "nasolabial_l", (24.0, -35.0, 85.0),)})
    p = tear_path(face, spec)
    assert np.abs(skin.signed_distance(p.points)).max() < 1e-6  # snapped onto the skin
    assert np.all(np.diff(p.points[:, 1]) <= 1e-9)
    out, _ = tears_at(face, [spec, SPEC.model_copy(update={"timing": SPEC.timing.model_copy(update={"onset": 9.0})})], 0.5)
    assert [n for n, _ in out] == ["shed_left"] and out[0][1].is_watertight


def test11_bad_inputs(head):
    face, _ = head
    with pytest.raises(InputError, match="thickness_mm"):
        tear_from_dict({"kind": "shed", "thickness_mm": 0.01})
    with pytest.raises(InputError, match="thickness_mm"):
        tear_from_dict({"kind": "shed", "thickness_mm": 2.5})
    with pytest.raises(InputError, match="uphill"):
        tear_path(face, SPEC.model_copy(update={"path": ("nasolabial_l", "eye_inner_corner_l",)}))
    with pytest.raises(InputError, match="leaves the face"):
        tear_path(face, SPEC.model_copy(update={"path": ("eye_inner_corner_l", (20.0, -10.0, 140.0),)}))
    with pytest.raises(InputError, match="leaves the face"):  # the chord cuts through the head
        tear_path(face, SPEC.model_copy(update={"path": ((0.0, 100.0, 30.0), (0.0, -100.0, 30.0),)}))
    bare = ellipsoid_head(6, drop=("nasolabial_l",))
    with pytest.raises(MissingLandmarkError, match="nasolabial_l"):
        shedding_tear(bare, SPEC, 0.5)
    with pytest.raises(InputError, match="kind"):
        shedding_tear(face, DripTear(kind="drip"), 0.5)


def test12_path_traced_once_on_the_rest_face_and_carried_with_the_skin(head, monkeypatch):
    """Every moved copy of a face shares one path traced on the face before it moved: a frame's
    tear mesh and wetness, later frames, other copies. Moving the skin rigidly moves the path
    with it; and the answer does not depend on which frame asked first."""
    import fxgen.tears.shedding as sh
    from _tear_faces import ellipsoid_head

    face = ellipsoid_head(6)
    calls = []
    real = sh._trace_downhill
    monkeypatch.setattr(sh, "_trace_downhill", lambda f, s: calls.append(f) or real(f, s))
    v = np.asarray(face.skin.vertices)
    shift = np.array([0.3, -0.2, 0.5])
    moved = face.with_skin_vertices(v + shift)
    first = tear_path(moved, SPEC)  # asked for by a moved frame before the rest face
    for t in (0.4, 0.8):
        shedding_tear(moved, SPEC, t)
        tears_at(moved, [SPEC], t)
    other = moved.with_skin_vertices(v * 1.01)
    tear_path(other, SPEC)
    assert calls == [face] and other.rest_face is face
    rest = tear_path(face, SPEC)
    np.testing.assert_allclose(first.points, rest.points + shift, atol=1e-9)
    np.testing.assert_allclose(first.normals, rest.normals, atol=1e-9)
    again = ellipsoid_head(6)  # a fresh face, asked in the other order: the same answer
    assert np.array_equal(tear_path(again, SPEC).points, rest.points)
    assert np.allclose(tear_path(again.with_skin_vertices(v + shift), SPEC).points, first.points, atol=0)


def test16_a_draining_rivulet_leaves_beads_and_a_wet_track(head):
    """After ``drain_after_s`` the rivulet's tail runs down at ``drain_mm_s``; behind it beads
    of water stay at the bulges of the width, each a closed cap meeting the skin at the contact
    angle (its top ``a tan(theta / 2)`` over the skin) outside the skin, and the whole covered
    track stays wet; from frame to frame the beads stay where they were left."""
    from fxgen.tears.shedding import bead_radius, bead_sites

    face, skin = head
    spec = ShedTear(kind="shed", side="left", path_length_mm=30.0, roughness=0.0, seed=3,
                    width_variation=0.4, width_wavelength_mm=5.0, drain_after_s=0.4,
                    drain_mm_s=20.0, timing={"c": 30.0})
    before = shedding_tear(face, spec, 0.4)
    assert before.tail_mm == 0.0 and before.beads == ()
    r = shedding_tear(face, spec, 1.2)
    assert abs(r.tail_mm - 16.0) < 1e-9 and r.covered_length_mm > r.tail_mm
    sites = bead_sites(spec, r.covered_length_mm)
    assert len(r.beads) == int((sites < r.tail_mm).sum()) >= 2
    th = np.radians(spec.contact_angle_deg)
    for sigma, mesh in r.beads:
        assert mesh.is_watertight and mesh.volume > 0 and _edges_twice(mesh.faces)
        sd = skin.signed_distance(mesh.vertices)
        a = float(bead_radius(spec, sigma))
        assert sd.max() == pytest.approx(a * np.tan(th / 2), rel=0.05)
        assert sd.min() >= -spec.embed_depth_mm - SD_TOL
    # the rivulet itself starts at the tail now
    m = r.mesh
    _, sig, _ = _polyline_coords(np.asarray(m.vertices), *_truncate(tear_path(face, spec), r.covered_length_mm))
    assert sig.min() > r.tail_mm - spec.width_mm
    # the track stays wet behind the tail: the skin the rivulet covered is as wet as before
    assert r.wetness.sum() >= before.wetness.sum()
    later = shedding_tear(face, spec, 1.3)
    same = [s for s, _ in later.beads if s in dict(r.beads)]
    assert len(same) == len(r.beads)
    for s_, mesh in r.beads:
        np.testing.assert_allclose(dict(later.beads)[s_].vertices, mesh.vertices)
    # drained past its end: beads only
    gone = shedding_tear(face, spec, 3.0)
    assert len(gone.mesh.faces) == 0 and len(gone.beads) >= len(r.beads)
    with pytest.raises(InputError, match="bead_fraction"):
        tear_from_dict({"kind": "shed", "bead_fraction": -0.1})


def test17_a_drop_gathers_at_the_jaw_hangs_and_falls(head):
    """Once the head reaches the path's end the water gathers there as a drop at
    ``drop_inflow_mm3_s``: its mesh's volume is the water that came, to a percent, until it
    reaches Tate's volume (with Harkins and Brown's factor) and falls; the falling drop keeps
    its volume and moves down as g t^2 / 2; every drop mesh is closed, its cap outside the
    skin."""
    from fxgen.tears.shedding import _arrival_time, jaw_drop_volume

    face, skin = head
    spec = ShedTear(kind="shed", side="left", path_length_mm=30.0, roughness=0.0, seed=3,
                    width_mm=3.0, drop_inflow_mm3_s=10.0)
    length = tear_path(face, spec).length
    arrive = _arrival_time(spec, length)
    vmax = jaw_drop_volume(spec)
    assert 20.0 < vmax < 30.0  # 0.6 * 2 pi a gamma / (rho g), a = 1.5 mm, gamma = 44 mN/m
    assert shedding_tear(face, spec, arrive - 0.05).drop is None
    vols = []
    for dt in (0.3, 1.0, 2.0):
        drop = shedding_tear(face, spec, arrive + dt).drop
        assert drop.is_watertight and drop.volume > 0 and _edges_twice(drop.faces)
        slab = np.pi * 1.5**2 * spec.embed_depth_mm  # the base disc's depth in the skin
        assert drop.volume == pytest.approx(10.0 * dt + slab, rel=0.03, abs=0.05)
        vols.append(drop.volume)
        sd = skin.signed_distance(drop.vertices)
        assert sd.min() >= -spec.embed_depth_mm - SD_TOL  # only the base disc inside
    assert vols == sorted(vols)
    t_fall = arrive + vmax / 10.0
    for tau in (0.02, 0.05):
        r = shedding_tear(face, spec, t_fall + tau)
        parts = r.drop.split(only_watertight=True)
        falling = max(parts, key=lambda m: -m.centroid[1])  # the lower one
        assert falling.volume == pytest.approx(vmax, rel=0.02)
        assert falling is not None
    a = shedding_tear(face, spec, t_fall + 0.02).drop.split(only_watertight=True)
    b = shedding_tear(face, spec, t_fall + 0.05).drop.split(only_watertight=True)
    ya = min(m.centroid[1] for m in a)
    yb = min(m.centroid[1] for m in b)
    assert (ya - yb) == pytest.approx(0.5 * 9810.0 * (0.05**2 - 0.02**2), rel=0.05)
    with pytest.raises(InputError, match="drop_inflow_mm3_s"):
        tear_from_dict({"kind": "shed", "drop_inflow_mm3_s": -1.0})
