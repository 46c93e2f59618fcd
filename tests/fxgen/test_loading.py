"""Tests for fxgen.face.loading: user meshes in OBJ/PLY/GLB/STL, units, landmarks, errors."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import trimesh
from trimesh.proximity import closest_point_naive

from fxgen.errors import InputError, MissingLandmarkError
from fxgen.face.loading import (
    SNAP_TOLERANCE_MM,
    SUPPORTED_MESH_EXTENSIONS,
    load_face,
    read_landmarks,
)
from fxgen.proximity import closest_points_on_surface

FORMATS = ("obj", "ply", "glb", "stl")
UNITS = {"cm": 10.0, "m": 1000.0, 25.4: 25.4}


def head_mm() -> trimesh.Trimesh:
    """An ellipsoidal 'head' in millimetres (semi-axes 75, 95, 85), 642 vertices."""
    s = trimesh.creation.icosphere(subdivisions=3)
    return trimesh.Trimesh(s.vertices * [75.0, 95.0, 85.0], s.faces, process=False)


def write_mesh(mesh: trimesh.Trimesh, path) -> None:
    mesh.export(str(path))


def write_json(path, data) -> str:
    path.write_text(json.dumps(data))
    return str(path)


def sphere_file(tmp_path, fmt="obj", mm_per_unit=1.0, name="head"):
    """Write head_mm() in units of ``mm_per_unit`` mm; return (path, mesh in file units)."""
    head = head_mm()
    mesh = trimesh.Trimesh(head.vertices / mm_per_unit, head.faces, process=False)
    path = tmp_path / f"{name}.{fmt}"
    write_mesh(mesh, path)
    return path, mesh


# -------------------------------------------------------------------------------------------
# Formats, units, vertex order
# -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("units", list(UNITS), ids=str)
@pytest.mark.parametrize("fmt", ["obj", "ply", "glb"])
def test_formats_keep_vertex_order_and_scale_to_mm(tmp_path, fmt, units):
    scale = UNITS[units]
    path, mesh = sphere_file(tmp_path, fmt, scale)
    lm = write_json(tmp_path / "lm.json", {"units": units, "points": {}})
    face = load_face(path, lm)
    expected = head_mm().vertices
    assert face.skin.vertices.shape == expected.shape
    # same vertices, same order, in mm (GLB stores float32, OBJ 8 decimals)
    np.testing.assert_allclose(face.skin.vertices, expected, rtol=1e-6, atol=1e-4)
    np.testing.assert_array_equal(face.skin.faces, mesh.faces)
    assert face.params["mm_per_unit"] == pytest.approx(scale)
    assert face.source == str(path)
    assert len(face.parts) == 0
    assert face.skin.is_watertight


@pytest.mark.parametrize("units", list(UNITS), ids=str)
def test_stl_soup_is_merged_in_first_appearance_order(tmp_path, units):
    scale = UNITS[units]
    path, mesh = sphere_file(tmp_path, "stl", scale)
    face = load_face(path, write_json(tmp_path / "lm.json", {"units": units, "points": {}}))
    head = head_mm()
    assert len(face.skin.vertices) == len(head.vertices)  # 3 * 1280 corners -> 642 vertices
    assert face.skin.is_watertight
    # first appearance: vertex ids increase as the corners of the triangle soup are read
    first_seen = np.unique(face.skin.faces.ravel(), return_index=True)[1]
    assert np.all(np.diff(first_seen) > 0)
    # every triangle is the original triangle, in mm
    np.testing.assert_allclose(
        face.skin.vertices[face.skin.faces], head.vertices[head.faces], rtol=1e-6, atol=1e-4
    )


def test_obj_with_objects_materials_uvs_and_polygons_keeps_v_order(tmp_path):
    path = tmp_path / "multi.obj"
    path.write_text(
        "mtllib missing.mtl\no a\nv 0 0 0\nv 1 0 0 1.0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
        "usemtl red\nf 1/1 2/2 3/3\no b\nv 0 0 1 0.5 0.5 0.5\nv 1 1 1\nusemtl blue\n"
        "f -4/1/1 -2//1 -1 1   # a quad with relative indices\n"
    )
    face = load_face(path)
    np.testing.assert_array_equal(
        face.skin.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]
    )
    np.testing.assert_array_equal(face.skin.faces, [[0, 1, 2], [1, 3, 4], [1, 4, 0]])


def test_glb_scene_concatenated_by_node_name_with_transforms(tmp_path):
    a = trimesh.creation.icosphere(subdivisions=1, radius=30.0)
    b = trimesh.creation.box(extents=(10.0, 20.0, 30.0))
    t_b = np.eye(4)
    t_b[:3, 3] = [50.0, 0.0, 0.0]
    t_a = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    scene = trimesh.Scene()
    scene.add_geometry(b, node_name="zeta", geom_name="box", transform=t_b)
    scene.add_geometry(a, node_name="alpha", geom_name="ball", transform=t_a)
    path = tmp_path / "two.glb"
    scene.export(str(path))
    face = load_face(path)
    na = len(a.vertices)
    assert len(face.skin.vertices) == na + len(b.vertices)
    expected_a = trimesh.transform_points(a.vertices, t_a)
    np.testing.assert_allclose(face.skin.vertices[:na], expected_a, atol=1e-4)
    np.testing.assert_allclose(face.skin.vertices[na:], b.vertices + [50.0, 0.0, 0.0], atol=1e-5)
    np.testing.assert_array_equal(face.skin.faces[len(a.faces):], b.faces + na)


def test_no_landmarks_means_mm_and_no_landmarks(tmp_path):
    path, mesh = sphere_file(tmp_path, "ply", 1.0)
    face = load_face(path, skin_tone=0.8)
    np.testing.assert_allclose(face.skin.vertices, mesh.vertices)
    assert dict(face.landmarks) == {}
    assert face.params["mm_per_unit"] == 1.0
    assert face.skin_tone == 0.8


def test_open_mesh_loads_with_a_warning(tmp_path, caplog):
    head = head_mm()
    keep = head.triangles_center[:, 2] > -40.0  # cut the back off: an open scan
    open_mesh = trimesh.Trimesh(head.vertices, head.faces[keep], process=False)
    path = tmp_path / "scan.ply"
    open_mesh.export(str(path))
    with caplog.at_level(logging.WARNING, logger="fxgen.face.loading"):
        face = load_face(path)
    assert not face.skin.is_watertight
    assert len(face.skin.vertices) == len(head.vertices)  # unused vertices are kept too
    assert any("not watertight" in r.getMessage() for r in caplog.records)


# -------------------------------------------------------------------------------------------
# Landmarks
# -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
def test_landmarks_are_scaled_and_snapped(tmp_path, fmt):
    scale = 10.0  # cm
    path, mesh = sphere_file(tmp_path, fmt, scale)
    # a landmark 0.5 units (5 mm) outside and one 0.3 units inside, along the normal
    i, j = 5, 300
    off = mesh.vertices[i] + 0.4 * mesh.vertex_normals[i]
    on = mesh.vertices[j] - 0.3 * mesh.vertex_normals[j]
    near = 0.5 * (mesh.vertices[mesh.faces[10, 0]] + mesh.vertices[mesh.faces[10, 1]])
    lm = write_json(
        tmp_path / "lm.json",
        {
            "units": "cm",
            "points": {"nose_tip": off.tolist(), "my_own_name": on.tolist(), "edge": near.tolist()},
            "vertices": {"chin": 7},
        },
    )
    face = load_face(path, lm)
    assert set(face.landmarks) == {"nose_tip", "my_own_name", "edge", "chin"}
    pts = np.stack([face.landmark(n) for n in ("nose_tip", "my_own_name", "edge")])
    ref, ref_d, _ = closest_point_naive(face.skin, pts)
    np.testing.assert_allclose(ref_d, 0.0, atol=1e-6)  # on the surface
    # moved onto the surface: about 4 mm and 3 mm from where they were given
    assert np.linalg.norm(pts[0] - off * scale) == pytest.approx(4.0, rel=0.05)
    assert np.linalg.norm(pts[1] - on * scale) == pytest.approx(3.0, rel=0.05)
    np.testing.assert_allclose(pts[2], near * scale, atol=1e-4)  # already on it
    np.testing.assert_allclose(face.landmark("chin"), face.skin.vertices[7])
    with pytest.raises(MissingLandmarkError, match="glabella"):
        face.require_landmarks(["nose_tip", "glabella"], feature="frown")


def test_toml_landmarks_and_numeric_units(tmp_path):
    path, mesh = sphere_file(tmp_path, "obj", 25.4)
    v = mesh.vertices[3]
    toml = tmp_path / "lm.toml"
    coords = ", ".join(repr(float(c)) for c in v)
    toml.write_text(f"units = 25.4\n[points]\nglabella = [{coords}]\n")
    mm, points, vids = read_landmarks(toml)
    assert mm == 25.4 and vids == {}
    np.testing.assert_allclose(points["glabella"], v)
    face = load_face(path, toml)
    np.testing.assert_allclose(face.landmark("glabella"), head_mm().vertices[3], atol=1e-4)


def test_closest_points_match_brute_force():
    mesh = head_mm()
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 3)) * 60.0
    q[:20] *= 3.0  # some far outside
    c, d, t = closest_points_on_surface(mesh, q)
    ref_c, ref_d, _ = closest_point_naive(mesh, q)
    np.testing.assert_allclose(d, ref_d, atol=1e-9)
    np.testing.assert_allclose(c, ref_c, atol=1e-6)
    # the point lies on the triangle it names
    tri = mesh.triangles[t]
    bary = trimesh.triangles.points_to_barycentric(tri, c)
    assert np.all(bary > -1e-6)


# -------------------------------------------------------------------------------------------
# Bad inputs
# -------------------------------------------------------------------------------------------


def test_missing_mesh_file(tmp_path):
    with pytest.raises(InputError, match=r"nope\.obj.*does not exist"):
        load_face(tmp_path / "nope.obj")


def test_unsupported_extension_lists_supported(tmp_path):
    p = tmp_path / "head.fbx"
    p.write_text("x")
    with pytest.raises(InputError) as err:
        load_face(p)
    msg = str(err.value)
    assert "head.fbx" in msg and "'.fbx'" in msg
    assert all(ext in msg for ext in SUPPORTED_MESH_EXTENSIONS)


@pytest.mark.parametrize("name", ["bad.glb", "bad.ply"])
def test_unreadable_mesh(tmp_path, name):
    p = tmp_path / name
    p.write_bytes(b"\x00\x01garbage that is no mesh\xff" * 10)
    with pytest.raises(InputError, match=name.replace(".", r"\.")):
        load_face(p)


def test_empty_mesh(tmp_path):
    p = tmp_path / "empty.obj"
    p.write_text("# nothing here\n")
    with pytest.raises(InputError, match=r"empty\.obj.*empty"):
        load_face(p)


@pytest.mark.parametrize(
    "name,text",
    [
        ("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
        ("lines.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2 3\n"),
    ],
)
def test_obj_without_triangles(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError, match=name.replace(".", r"\.") + ".*no triangles"):
        load_face(p)


def test_ply_point_cloud_has_no_triangles(tmp_path):
    p = tmp_path / "cloud.ply"
    trimesh.PointCloud(head_mm().vertices).export(str(p))
    with pytest.raises(InputError, match=r"cloud\.ply.*no triangles.*points"):
        load_face(p)


def test_nan_vertices(tmp_path):
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nv 0 0 inf\nf 1 2 3\nf 1 3 4\n")
    with pytest.raises(InputError, match=r"nan\.obj.*2 vertices with NaN or infinite.*vertex 1"):
        load_face(p)


def test_obj_face_index_out_of_range(tmp_path):
    p = tmp_path / "oob.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(InputError, match=r"oob\.obj.*outside 0\.\.2"):
        load_face(p)


def test_missing_landmarks_file(tmp_path):
    path, _ = sphere_file(tmp_path)
    with pytest.raises(InputError, match=r"landmarks file .*lm_missing\.json.*does not exist"):
        load_face(path, tmp_path / "lm_missing.json")


@pytest.mark.parametrize(
    "content,expected",
    [
        ("{not json", r"not valid JSON.*line 1"),
        ("[1, 2, 3]", r"must hold an object"),
        ('{"units": "cm"}', r"lacks 'points'"),
        ('{"points": {}}', r"lacks 'units'"),
        ('{"units": "furlong", "points": {}}', r"'furlong'.*'mm', 'cm', 'm' or a positive number"),
        ('{"units": -2, "points": {}}', r"'units' is -2.*positive"),
        ('{"units": 0, "points": {}}', r"'units' is 0.*positive"),
        ('{"units": true, "points": {}}', r"'units' is True"),
        ('{"units": "mm", "points": [1, 2]}', r"'points' must be an object"),
        ('{"units": "mm", "points": {"chin": [1, 2]}}', r"points\['chin'\].*3 finite numbers"),
        ('{"units": "mm", "points": {"chin": [1, "a", 2]}}', r"points\['chin'\].*3 finite"),
        ('{"units": "mm", "points": {"chin": [1, NaN, 2]}}', r"points\['chin'\].*3 finite"),
        ('{"units": "mm", "vertices": {"chin": 1.5}}', r"vertices\['chin'\].*integer"),
        ('{"units": "mm", "vertices": {"chin": -1}}', r"vertices\['chin'\].*non-negative"),
        ('{"units": "mm", "points": {"a": [0, 0, 0]}, "vertices": {"a": 1}}', r"'a' is given both"),
    ],
)
def test_bad_landmarks_files(tmp_path, content, expected):
    lm = tmp_path / "marks.json"
    lm.write_text(content)
    with pytest.raises(InputError, match=expected) as err:
        read_landmarks(lm)
    assert "marks.json" in str(err.value)


def test_bad_toml(tmp_path):
    lm = tmp_path / "marks.toml"
    lm.write_text("units = = 3\n")
    with pytest.raises(InputError, match=r"marks\.toml.*not valid TOML"):
        read_landmarks(lm)


def test_vertex_id_out_of_range(tmp_path):
    path, mesh = sphere_file(tmp_path)
    lm = write_json(tmp_path / "lm.json", {"units": "mm", "points": {}, "vertices": {"chin": 642}})
    with pytest.raises(InputError, match=r"lm\.json.*vertices\['chin'\] is 642.*0\.\.641"):
        load_face(path, lm)


def test_point_too_far_from_surface(tmp_path):
    path, mesh = sphere_file(tmp_path, "obj", 10.0)  # cm
    i = 11
    far = mesh.vertices[i] + 0.6 * mesh.vertex_normals[i]  # 6 mm after scaling
    lm = write_json(tmp_path / "lm.json", {"units": "cm", "points": {"nose_tip": far.tolist()}})
    with pytest.raises(InputError) as err:
        load_face(path, lm)
    msg = str(err.value)
    assert "'nose_tip'" in msg and "lm.json" in msg
    assert "tolerance 5 mm" in msg and SNAP_TOLERANCE_MM == 5.0
    dist = float(msg.split(" mm from the surface")[0].split()[-1])
    assert dist == pytest.approx(6.0, rel=0.05)
    # within a larger tolerance it snaps
    face = load_face(path, lm, snap_tolerance_mm=7.0)
    assert closest_point_naive(face.skin, face.landmark("nose_tip")[None])[1][0] < 1e-6


def test_bad_skin_tone(tmp_path):
    path, _ = sphere_file(tmp_path)
    with pytest.raises(InputError, match="skin_tone"):
        load_face(path, skin_tone=1.5)


def test_closest_points_follow_a_moved_mesh():
    mesh = head_mm()
    q = np.array([[0.0, 0.0, 200.0]])
    assert closest_points_on_surface(mesh, q)[1][0] == pytest.approx(200.0 - 85.0, abs=1e-9)
    mesh.vertices = mesh.vertices * 2.0  # the cached search index must not be reused
    assert closest_points_on_surface(mesh, q)[1][0] == pytest.approx(200.0 - 170.0, abs=1e-9)


@pytest.mark.parametrize("fmt", ["obj", "glb"])
def test_object_named_skin_is_read_alone(tmp_path, fmt):
    # the layout fxgen.meshio writes: skin plus parts as further named objects
    head = head_mm()
    eye = trimesh.creation.icosphere(subdivisions=1, radius=12.0)
    scene = trimesh.Scene()
    scene.add_geometry(head, node_name="skin", geom_name="skin")
    scene.add_geometry(eye, node_name="eye_l.sclera", geom_name="eye_l.sclera")
    path = tmp_path / f"exported.{fmt}"
    scene.export(str(path))
    face = load_face(path)
    np.testing.assert_allclose(face.skin.vertices, head.vertices, atol=1e-4)
    np.testing.assert_array_equal(face.skin.faces, head.faces)
