"""Tests for fxgen.face.regions: selection, frames, rho, thin shapes, errors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fxgen.errors import InputError, MissingLandmarkError
from fxgen.face.model import Face
from fxgen.face.regions import Region, region_from_landmarks, region_from_vertices

R = 80.0


@pytest.fixture(scope="module")
def sphere_face() -> Face:
    """A sphere of radius 80 mm (10242 vertices, ~2.7 mm apart) with made-up landmarks."""
    s = trimesh.creation.icosphere(subdivisions=5, radius=R)
    skin = trimesh.Trimesh(s.vertices, s.faces, process=False)
    return Face(
        skin,
        {
            "nose_tip": [0.0, 0.0, R],
            "forehead_center": [0.0, R, 0.0],
            "cheek_l": [R, 0.0, 0.0],
            "off_surface": [0.0, 0.0, R + 3.0],
        },
    )


def assert_frame(region: Region) -> None:
    f = region.frame
    np.testing.assert_allclose(f @ f.T, np.eye(3), atol=1e-9)
    u_x_v = np.cross(region.tangent_u, region.tangent_v)
    np.testing.assert_allclose(u_x_v, region.normal, atol=1e-9)


def grid(n: int, size: float, z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """An n x n vertex grid in the plane z, side ``size``, centred, faces facing +z."""
    t = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(t, t, indexing="xy")
    v = np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], axis=1)
    i = np.arange(n - 1)
    a = (i[None, :] + n * i[:, None]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return v, f


# -------------------------------------------------------------------------------------------
# Selection and rho
# -------------------------------------------------------------------------------------------


def test_selects_exactly_the_ellipse_on_the_facing_side(sphere_face):
    a, b = 20.0, 10.0
    r = region_from_landmarks(sphere_face, "frown", center="nose_tip", extents_mm=(a, b))
    v = sphere_face.skin.vertices
    np.testing.assert_allclose(r.origin, [0, 0, R], atol=1e-9)
    np.testing.assert_allclose(r.normal, [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(r.tangent_u, [1, 0, 0], atol=1e-9)  # u across the face
    np.testing.assert_allclose(r.tangent_v, [0, 1, 0], atol=1e-9)  # v up
    expected = np.flatnonzero(((v[:, 0] / a) ** 2 + (v[:, 1] / b) ** 2 <= 1) & (v[:, 2] > 0))
    np.testing.assert_array_equal(r.vertex_ids, expected)
    assert r.vertex_ids.dtype == np.int64 and len(r.vertex_ids) > 50
    assert r.shape == "ellipse"
    np.testing.assert_allclose(r.extents, [a, b])
    np.testing.assert_allclose(r.local_xy, v[r.vertex_ids][:, :2], atol=1e-9)
    # rho: in [0, 1], ~0 at the centre, ~1 at the border, equals the elliptic radius
    assert r.rho.min() >= 0 and r.rho.max() <= 1
    assert r.rho.min() < 0.1 and r.rho.max() > 0.9
    ell = np.sqrt((r.local_xy[:, 0] / a) ** 2 + (r.local_xy[:, 1] / b) ** 2)
    np.testing.assert_allclose(r.rho, ell, atol=1e-12)
    centre = r.vertex_ids[np.argmin(r.rho)]
    assert np.linalg.norm(v[centre] - r.origin) < 3.0


def test_rectangle_rho_is_the_max_norm(sphere_face):
    a, b = 12.0, 6.0
    r = region_from_landmarks(
        sphere_face, "box", center="nose_tip", extents_mm=(a, b), shape="rectangle"
    )
    v = sphere_face.skin.vertices
    expected = np.flatnonzero((np.abs(v[:, 0]) <= a) & (np.abs(v[:, 1]) <= b) & (v[:, 2] > 0))
    np.testing.assert_array_equal(r.vertex_ids, expected)
    x, y = r.local_xy.T
    np.testing.assert_allclose(r.rho, np.maximum(np.abs(x) / a, np.abs(y) / b))
    assert r.rho.max() > 0.85


def test_frame_is_orthonormal_right_handed_and_outward(sphere_face):
    c = np.array([30.0, 40.0, 60.0])
    c = c / np.linalg.norm(c) * (R + 2.0)  # off the skin: snapped onto it
    r = region_from_landmarks(sphere_face, "cheek", center=c, extents_mm=(15.0, 8.0))
    assert_frame(r)
    assert np.linalg.norm(r.origin) == pytest.approx(R, abs=0.05)  # on the skin
    radial = r.origin / np.linalg.norm(r.origin)
    assert r.normal @ radial > 0.999  # outward: away from the centroid
    assert r.tangent_u[0] > 0.9 and r.tangent_v[1] > 0.5  # u across, v roughly up
    h = r.local_coordinates(sphere_face.skin.vertices[r.vertex_ids])[:, 2]
    assert np.all(h <= 0.05) and np.all(h > -3.0)  # a sphere curves away below the plane
    assert np.mean(h < 0) > 0.9


def test_side_of_head_falls_back_to_v_up(sphere_face):
    r = region_from_landmarks(sphere_face, "ear", center="cheek_l", extents_mm=10.0)
    assert_frame(r)
    np.testing.assert_allclose(r.normal, [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(r.tangent_v, [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(r.tangent_u, [0, 0, -1], atol=1e-9)


def test_u_toward_and_angle_rotate_the_frame(sphere_face):
    up = region_from_landmarks(
        sphere_face, "up", center="nose_tip", extents_mm=(20.0, 10.0), u_toward="forehead_center"
    )
    assert_frame(up)
    np.testing.assert_allclose(up.tangent_u, [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(up.tangent_v, [-1, 0, 0], atol=1e-9)
    turned = region_from_landmarks(
        sphere_face, "turned", center="nose_tip", extents_mm=(20.0, 10.0), angle_deg=90.0
    )
    np.testing.assert_allclose(turned.tangent_u, up.tangent_u, atol=1e-9)
    np.testing.assert_allclose(turned.tangent_v, up.tangent_v, atol=1e-9)
    # a (20, 10) ellipse turned by 90 degrees covers what an unturned (10, 20) one does
    tall = region_from_landmarks(sphere_face, "tall", center="nose_tip", extents_mm=(10.0, 20.0))
    np.testing.assert_array_equal(turned.vertex_ids, tall.vertex_ids)
    plain = region_from_landmarks(sphere_face, "plain", center="nose_tip", extents_mm=(20.0, 10.0))
    assert not np.array_equal(plain.vertex_ids, tall.vertex_ids)
    thirty = region_from_landmarks(
        sphere_face, "thirty", center="nose_tip", extents_mm=(20.0, 10.0), angle_deg=30.0
    )
    assert thirty.tangent_u @ plain.tangent_u == pytest.approx(np.cos(np.deg2rad(30.0)))
    assert thirty.tangent_u @ plain.tangent_v == pytest.approx(np.sin(np.deg2rad(30.0)))


def test_offset_moves_the_centre_along_u_and_v(sphere_face):
    base = region_from_landmarks(sphere_face, "base", center="nose_tip", extents_mm=8.0)
    r = region_from_landmarks(
        sphere_face, "moved", center="nose_tip", extents_mm=8.0, offset_mm=(10.0, -5.0)
    )
    assert np.linalg.norm(r.origin) == pytest.approx(R, abs=0.05)
    x, y, _ = base.local_coordinates(r.origin)[0]
    expected = R * np.array([10.0, -5.0]) / np.sqrt(R**2 + 125.0)  # radial re-snap
    np.testing.assert_allclose([x, y], expected, atol=0.05)
    assert_frame(r)
    assert r.normal @ (r.origin / R) > 0.999
    assert len(np.intersect1d(r.vertex_ids, base.vertex_ids)) < len(base.vertex_ids)


def test_local_coordinates(sphere_face):
    r = region_from_landmarks(
        sphere_face, "lc", center="nose_tip", extents_mm=(9.0, 7.0), angle_deg=20
    )
    p = r.origin + 2.0 * r.tangent_u - 1.0 * r.tangent_v + 3.0 * r.normal
    np.testing.assert_allclose(r.local_coordinates(p), [[2.0, -1.0, 3.0]], atol=1e-12)
    np.testing.assert_allclose(
        r.local_coordinates(sphere_face.skin.vertices[r.vertex_ids])[:, :2], r.local_xy, atol=1e-12
    )
    with pytest.raises(ValueError):
        r.rho[0] = 0.5  # frozen arrays


# -------------------------------------------------------------------------------------------
# Thin and layered shapes
# -------------------------------------------------------------------------------------------


def test_thin_box_region_stays_on_its_side():
    box = trimesh.creation.box(extents=(60.0, 60.0, 1.0))
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=2.0)
    skin = trimesh.Trimesh(v, f, process=False)
    assert skin.is_watertight
    face = Face(
        skin, {"top": [0.0, 0.0, 0.5], "bottom": [0.0, 0.0, -0.5], "rim": [25.0, 0.0, 0.5]}
    )
    top = region_from_landmarks(face, "top", center="top", extents_mm=(15.0, 15.0))
    np.testing.assert_allclose(top.normal, [0, 0, 1], atol=1e-9)
    z = skin.vertices[top.vertex_ids, 2]
    assert np.all(z == 0.5)
    inside = np.hypot(skin.vertices[:, 0], skin.vertices[:, 1]) <= 15.0
    assert len(top.vertex_ids) == np.count_nonzero(inside & (skin.vertices[:, 2] == 0.5))
    bottom = region_from_landmarks(face, "bottom", center="bottom", extents_mm=(15.0, 15.0))
    np.testing.assert_allclose(bottom.normal, [0, 0, -1], atol=1e-9)
    assert np.all(skin.vertices[bottom.vertex_ids, 2] == -0.5)
    assert_frame(bottom)
    # a region reaching over the edge: connected to the underside through the rim, but the
    # underside faces away, so it is left out
    rim = region_from_landmarks(face, "rim", center="rim", extents_mm=(10.0, 10.0))
    v = skin.vertices[rim.vertex_ids]
    assert v[:, 0].max() == pytest.approx(30.0) and np.all(v[:, 2] == 0.5)


def test_stacked_sheets_same_facing_are_kept_apart_by_connectivity():
    v1, f1 = grid(31, 60.0, z=0.0)
    v2, f2 = grid(31, 60.0, z=-3.0)  # a second layer under the first, facing the same way
    skin = trimesh.Trimesh(
        np.concatenate([v1, v2]), np.concatenate([f1, f2 + len(v1)]), process=False
    )
    face = Face(skin, {"c": [0.0, 0.0, 0.0]})
    r = region_from_landmarks(face, "lip", center="c", extents_mm=(10.0, 10.0))
    assert np.all(r.vertex_ids < len(v1))
    assert len(r.vertex_ids) == np.count_nonzero(np.hypot(v1[:, 0], v1[:, 1]) <= 10.0)


def test_folded_sheet_does_not_take_the_other_fold():
    # a strip folded over itself: upper layer z = 1 (normals +z), lower layer z = -1 (-z),
    # joined along x = 30 by a half-cylinder; the upper layer faces up, the lower down
    n = 41
    s = np.linspace(0.0, 1.0, 4 * n)
    length, radius = 30.0, 1.0
    arc = np.pi * radius
    t = s * (2 * length + arc)
    phi = (t - length) / radius
    on_fold = (t >= length) & (t < length + arc)
    back = 2 * length + arc - t
    x = np.where(t < length, t, np.where(on_fold, length + radius * np.sin(phi), back))
    z = np.where(t < length, radius, np.where(on_fold, radius * np.cos(phi), -radius))
    ys = np.linspace(-10.0, 10.0, 21)
    verts = np.stack([np.repeat(x, len(ys)), np.tile(ys, len(x)), np.repeat(z, len(ys))], 1)
    m = len(ys)
    i = np.arange(len(x) - 1)[:, None] * m + np.arange(m - 1)[None, :]
    i = i.ravel()
    faces = np.concatenate([np.stack([i, i + m, i + m + 1], 1), np.stack([i, i + m + 1, i + 1], 1)])
    skin = trimesh.Trimesh(verts, faces, process=False)
    # orient so the upper layer faces +z
    if skin.face_normals[0, 2] < 0:
        skin = trimesh.Trimesh(verts, faces[:, ::-1], process=False)
    face = Face(skin, {"c": [15.0, 0.0, 1.0], "near_fold": [24.0, 0.0, 1.0]})
    r = region_from_landmarks(face, "fold", center="c", extents_mm=(8.0, 8.0))
    assert np.all(skin.vertices[r.vertex_ids, 2] > 0.99)
    assert len(r.vertex_ids) > 20
    # reaching over the fold (x up to 34) and above the lower layer: only the upward-facing
    # part of the fold comes along (normals within 75 degrees), never the lower layer
    r = region_from_landmarks(face, "fold", center="near_fold", extents_mm=(10.0, 6.0))
    v = skin.vertices[r.vertex_ids]
    assert v[:, 0].max() > 30.5
    assert np.all(v[:, 2] > np.cos(np.deg2rad(75.0)) - 0.05)
    assert np.all(v[:, 0] >= 14.0 - 1e-9)


def test_unwelded_seam_does_not_cut_a_region():
    v, f = grid(31, 60.0)
    left = v[f].mean(axis=1)[:, 0] < 0
    # give the right half its own copies of every vertex: a UV seam along x = 0
    skin = trimesh.Trimesh(
        np.concatenate([v, v]), np.concatenate([f[left], f[~left] + len(v)]), process=False
    )
    face = Face(skin, {"c": [-1.0, 0.0, 0.0]})
    r = region_from_landmarks(face, "seam", center="c", extents_mm=(10.0, 10.0))
    xs = skin.vertices[r.vertex_ids, 0]
    assert xs.min() == -10.0 and xs.max() == 8.0  # both halves, the full 10 mm radius
    assert np.any(r.vertex_ids >= len(v)) and np.any(r.vertex_ids < len(v))


# -------------------------------------------------------------------------------------------
# Errors
# -------------------------------------------------------------------------------------------


def test_empty_region_names_region_centre_and_extents(sphere_face):
    with pytest.raises(InputError) as err:
        region_from_landmarks(sphere_face, "tiny", center="nose_tip", extents_mm=(0.2, 0.1))
    msg = str(err.value)
    assert "'tiny'" in msg and "'nose_tip'" in msg and "[0.2, 0.1]" in msg


def test_missing_landmarks_raise(sphere_face):
    with pytest.raises(MissingLandmarkError, match="glabella"):
        region_from_landmarks(sphere_face, "frown", center="glabella", extents_mm=10.0)
    with pytest.raises(MissingLandmarkError, match="chin"):
        region_from_landmarks(
            sphere_face, "frown", center="nose_tip", extents_mm=10.0, u_toward="chin"
        )


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"extents_mm": (10.0, -1.0)}, "extents_mm"),
        ({"extents_mm": (10.0, 5.0), "shape": "star"}, "shape.*ellipse, rectangle"),
        ({"extents_mm": 10.0, "offset_mm": (1.0,)}, "offset_mm"),
        ({"extents_mm": 10.0, "max_normal_angle_deg": 0.0}, "max_normal_angle_deg"),
        ({"extents_mm": 10.0, "u_toward": [0.0, 0.0, 200.0]}, "u_toward"),
    ],
)
def test_bad_arguments(sphere_face, kwargs, match):
    with pytest.raises(InputError, match=match):
        region_from_landmarks(sphere_face, "bad", center="nose_tip", **kwargs)


def test_bad_center_point(sphere_face):
    with pytest.raises(InputError, match="center"):
        region_from_landmarks(sphere_face, "bad", center=[0.0, np.nan, 1.0], extents_mm=5.0)


# -------------------------------------------------------------------------------------------
# From vertices
# -------------------------------------------------------------------------------------------


def test_region_from_vertices_round_trip(sphere_face):
    src = region_from_landmarks(
        sphere_face, "src", center="nose_tip", extents_mm=(20.0, 10.0), angle_deg=15
    )
    rng = np.random.default_rng(3)
    ids = rng.permutation(np.concatenate([src.vertex_ids, src.vertex_ids[:5]]))
    r = region_from_vertices(sphere_face, "copy", ids)
    np.testing.assert_array_equal(r.vertex_ids, src.vertex_ids)
    assert_frame(r)
    assert r.normal @ np.array([0, 0, 1.0]) > 0.999
    assert np.linalg.norm(r.origin) == pytest.approx(R, abs=0.05)  # on the skin
    pts = sphere_face.skin.vertices[r.vertex_ids]
    np.testing.assert_allclose(r.local_coordinates(pts)[:, :2], r.local_xy, atol=1e-12)
    a, b = r.extents
    ell = np.sqrt((r.local_xy[:, 0] / a) ** 2 + (r.local_xy[:, 1] / b) ** 2)
    np.testing.assert_allclose(r.rho, ell, atol=1e-12)
    assert r.rho.min() >= 0 and r.rho.max() == pytest.approx(1.0)
    assert a > b  # the wide ellipse stays wide
    assert r.shape == "ellipse"


def test_region_from_vertices_origin(sphere_face):
    src = region_from_landmarks(sphere_face, "src", center="nose_tip", extents_mm=10.0)
    r = region_from_vertices(sphere_face, "o", src.vertex_ids, origin=[2.0, 1.0, R + 5.0])
    assert np.linalg.norm(r.origin) == pytest.approx(R, abs=0.05)
    assert r.origin[0] > 1.5 and r.origin[1] > 0.5


@pytest.mark.parametrize(
    "ids,match",
    [
        ([], "empty"),
        ([1, 2, 10242], "10242 is out of range.*0\\.\\.10241"),
        ([-1, 2, 3], "-1 is out of range"),
        ([1.0, 2.0, 3.0], "integer"),
        ([5], "span no area"),
    ],
)
def test_region_from_vertices_errors(sphere_face, ids, match):
    with pytest.raises(InputError, match=match) as err:
        region_from_vertices(sphere_face, "bad_ids", ids)
    assert "'bad_ids'" in str(err.value)
