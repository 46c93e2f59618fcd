"""Expression presets (fxgen.spec.expression): the TOML files, sides, validation, faces of
different shapes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fxgen.errors import InputError
from fxgen.spec.expression import combine_layers, expression_names, load_expression
from fxgen.layers import prepare

REQUIRED = {"surprise", "frown", "smile_eyes", "cheek", "dimples", "tremble", "sad", "smile",
            "neutral", "happy", "anger", "disgust", "fear", "crying", "glabella_lines"}


def moved_mm(deformer, time=1.0):
    d = deformer.deform(time) - deformer.rest_vertices
    return np.linalg.norm(d, axis=1)


def test01_every_shipped_preset_loads_and_applies(sphere_face):
    names = expression_names()
    assert REQUIRED <= set(names)
    for name in names:
        ex = load_expression(name)
        assert ex.description
        if name == "neutral":
            assert not ex.layers and not ex.blendshapes
            continue
        if not ex.layers:  # movement only
            assert ex.blendshapes, name
            continue
        d = prepare(sphere_face, ex.layers)
        v = d.deform(1.0)
        assert v.shape == sphere_face.skin.vertices.shape and np.all(np.isfinite(v))
        m = moved_mm(d)
        assert 0.05 < m.max() < 2.5, name  # physical scale: well under 1 mm to ~2 mm
        assert np.array_equal(d.deform(-0.1), d.rest_vertices)


def test02_combined_presets_hold_their_parts():
    sad = {la.name for la in load_expression("sad").layers}
    assert {"frown_l", "frown_r", "eye_pouch_l", "eye_pouch_r"} <= sad
    smile = {la.name for la in load_expression("smile").layers}
    assert {"crow_l", "crow_r", "cheek_l", "cheek_r", "dimple_l", "dimple_r"} == smile


@pytest.fixture(scope="module")
def loaded_cm_face(ellipsoid_cm_files):
    from fxgen.face.loading import load_face

    mesh, lm = ellipsoid_cm_files
    return load_face(mesh, lm)


def test03_same_preset_same_places_on_different_faces(sphere_face, loaded_cm_face):
    assert loaded_cm_face.skin.vertices[:, 1].max() == pytest.approx(110.0, rel=1e-3)  # mm
    for face in (sphere_face, loaded_cm_face):
        d = prepare(face, load_expression("surprise").layers)
        m = moved_mm(d)
        where = face.skin.vertices[m > 0.02]
        dist = np.linalg.norm(where - face.landmark("forehead_center"), axis=1)
        assert len(where) > 100 and dist.max() < 50.0
        d = prepare(face, load_expression("dimples").layers)
        disp = d.deform(1.0) - d.rest_vertices
        for side in ("l", "r"):
            pl = next(p for p in d.layers if p.name == f"dimple_{side}")
            depth = np.einsum("ij,ij->i", disp[pl.vertex_ids],
                              d.rest_normals[np.searchsorted(d.vertex_ids, pl.vertex_ids)])
            deepest = face.skin.vertices[pl.vertex_ids[np.argmin(depth)]]
            assert np.linalg.norm(deepest - face.landmark(f"dimple_{side}")) < 3.0
            assert depth.min() == pytest.approx(-1.5, rel=0.05)  # 1.5 mm deep


@pytest.mark.parametrize("name", ["smile_eyes", "cheek", "tremble", "dimples"])
def test04_sides_are_mirror_images(sphere_face, name):
    d = prepare(sphere_face, load_expression(name).layers)
    disp = np.zeros(len(d.rest_vertices))
    disp[d.vertex_ids] = d.displacement(1.0)
    v = d.rest_vertices
    mirrored = v * np.array([-1.0, 1.0, 1.0])
    dist, j = cKDTree(v).query(mirrored)
    assert np.all(dist < 1e-6)  # the icosphere is mirror-symmetric
    peak = np.abs(disp).max()
    assert peak > 0
    np.testing.assert_allclose(disp[j], disp, atol=2e-3 * peak)
    left = d.vertex_ids[v[d.vertex_ids, 0] > 0]
    assert len(left) > 0 and np.abs(disp[left]).max() > 0.5 * peak


def test05_crows_feet_point_away_from_the_eye(sphere_face):
    ex = load_expression("smile_eyes")
    d = prepare(sphere_face, ex.layers)
    for pl in d.layers:
        side = pl.name[-1]
        outer = sphere_face.landmark(f"eye_outer_corner_{side}")
        inner = sphere_face.landmark(f"eye_inner_corner_{side}")
        away = (outer - inner) / np.linalg.norm(outer - inner)
        assert np.dot(pl.region.tangent_u, away) > 0.9
        centroid = sphere_face.skin.vertices[pl.vertex_ids].mean(axis=0)
        assert np.dot(centroid - outer, away) > 3.0  # lateral of the corner


def test06_unknown_preset_lists_valid_ones():
    with pytest.raises(InputError, match=r"unknown expression preset 'grin'.*surprise"):
        load_expression("grin")
    with pytest.raises(InputError, match="no such expression file"):
        load_expression("missing/grin.toml")


GOOD = """
description = "test"
[[layers]]
name = "w_{side}"
sides = ["l", "r"]
amplitude_mm = 0.3
x_scale_mm = 4.0
region = { center = "cheek_{side}", extents_mm = [12.0, 10.0] }
[[layers.terms]]
pattern = "cheek"
params = { alpha = 1.0, beta = 5.0 }
"""


def test07_user_file_and_errors_name_file_and_key(tmp_path, sphere_face):
    p = tmp_path / "mine.toml"
    p.write_text(GOOD)
    ex = load_expression(p)
    assert [la.name for la in ex.layers] == ["w_l", "w_r"]
    assert ex.layers[1].region.mirror and not ex.layers[0].region.mirror
    prepare(sphere_face, ex.layers)

    cases = {
        GOOD.replace("x_scale_mm", "xscale_mm"): r"mine\.toml.*layers\.0\.xscale_mm.*unknown key",
        GOOD.replace('pattern = "cheek"', 'pattern = "wrinkle"'):
            r"mine\.toml.*layers\.0.*unknown pattern 'wrinkle'.*cheek",
        GOOD.replace("alpha = 1.0", 'alpha = "deep"'): r"mine\.toml.*layers\.0.*alpha.*'deep'",
        GOOD.replace("amplitude_mm = 0.3", "amplitude_mm = -0.3"):
            r"mine\.toml.*layers\.0\.amplitude_mm",
        GOOD.replace("amplitude_mm = 0.3", "amplitude_mm = 1e9"):
            r"mine\.toml.*layers\.0\.amplitude_mm.*less than or equal to 10",
        GOOD.replace("x_scale_mm = 4.0", "x_scale_mm = nan"): r"mine\.toml.*layers\.0\.x_scale_mm.*finite",
        GOOD.replace('sides = ["l", "r"]', 'sides = ["left"]'): r"mine\.toml.*layers\.0\.sides",
        GOOD.replace('sides = ["l", "r"]\n', ""): r"mine\.toml.*layers\.0\.name.*\{side\}",
        "layers = [": r"mine\.toml.*not valid TOML",
        'description = "x"': r"mine\.toml.*no layers",
    }
    for text, pattern in cases.items():
        p.write_text(text)
        with pytest.raises(InputError, match=pattern):
            load_expression(p)


def test08_missing_landmark_names_layer_and_landmark(tmp_path, sphere_face):
    p = tmp_path / "temple.toml"
    p.write_text(GOOD.replace('"cheek_{side}"', '"temple_{side}"'))
    with pytest.raises(InputError, match=r"'w_l'.*'temple_l'"):
        prepare(sphere_face, load_expression(p).layers)


def test09_scenes_dir_override_and_include(tmp_path, monkeypatch):
    folder = tmp_path / "expressions"
    folder.mkdir()
    (folder / "a.toml").write_text(GOOD)
    (folder / "b.toml").write_text('include = ["a"]\n')
    (folder / "c.toml").write_text('include = ["d"]\n')
    (folder / "d.toml").write_text('include = ["c"]\n')
    monkeypatch.setenv("FXGEN_SCENES_DIR", str(tmp_path))
    assert expression_names() == ["a", "b", "c", "d"]
    assert [la.name for la in load_expression("b").layers] == ["w_l", "w_r"]
    with pytest.raises(InputError, match="include cycle"):
        load_expression("c")
    with pytest.raises(InputError, match=r"unknown expression preset 'sad'.*a, b"):
        load_expression("sad")


def test10_combine_refuses_shared_layers():
    sad, frown = load_expression("sad"), load_expression("frown")
    with pytest.raises(InputError, match="'frown_l' is in both"):
        combine_layers([sad, frown])
    assert len(combine_layers([load_expression("smile"), load_expression("sad")])) == 11
