"""Tests of fxgen.animation: times specs, PLY frames, the animated GLB, the mesh command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _programs import bpy_python
import trimesh

from fxgen.animation import read_accessor, read_glb, write_animation
from fxgen.errors import InputError
from fxgen.frames import FrameSource
from fxgen.spec import load_expression
from fxgen.spec.times import parse_times


@pytest.mark.parametrize("spec,expected", [
    ("0:1:0.25", [0.0, 0.25, 0.5, 0.75, 1.0]),
    ("0:1:0.3", [0.0, 0.3, 0.6, 0.9]),
    ("0.5", [0.5]),
    (" 0, 0.5 ,1 ", [0.0, 0.5, 1.0]),
    (1.25, [1.25]),
    ([0.0, 0.1], [0.0, 0.1]),
    ("-1:0:0.5", [-1.0, -0.5, 0.0]),
])
def test01_parse_times(spec, expected):
    np.testing.assert_allclose(parse_times(spec), expected, rtol=0, atol=1e-12)


def test02_parse_times_grid_end():
    t = parse_times("0:2:0.04")
    assert len(t) == 51 and t[-1] == 2.0 and t[0] == 0.0
    assert len(parse_times("0:0.3:0.1")) == 4  # 0.3/0.1 = 2.9999999999999996 lands on the grid


@pytest.mark.parametrize("spec,match", [
    ("0:1", "3 numbers"), ("a:1:0.1", "start 'a'"), ("0:1:0", "step must be > 0"),
    ("1:0:0.1", "before start"), ("1,0.5", "increase strictly"), ("", "empty"),
    ("0:1e9:1e-3", "MAX_FRAMES"), ("nan", "finite"), ("0,,1", "empty item"), (True, "expected"),
])
def test03_parse_times_errors(spec, match):
    with pytest.raises(InputError, match=match):
        parse_times(spec)


@pytest.fixture(scope="module")
def eyed_face(face_factory):
    return face_factory(subdivisions=6, with_eyes=True)


@pytest.fixture(scope="module")
def written(eyed_face, tmp_path_factory):
    out = tmp_path_factory.mktemp("anim")
    source = FrameSource(eyed_face, load_expression("smile").layers)
    files = write_animation(source, "0:1:0.25", out)
    return source.deformer, files, out


def test04_ply_frames_keep_vertex_order(written, eyed_face):
    deformer, files, out = written
    assert [p.name for p in files.frames] == [f"frame_{k:04d}.ply" for k in range(5)]
    for k, t in enumerate(files.times):
        m = trimesh.load(files.frames[k], process=False)
        assert np.array_equal(m.faces, eyed_face.skin.faces)
        np.testing.assert_array_equal(m.vertices, deformer.deform(float(t)))
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left


def test05_glb_round_trip(written, eyed_face):
    deformer, files, _ = written
    doc, binary = read_glb(files.glb)
    raw = files.glb.read_bytes()
    assert raw[:4] == b"glTF" and int.from_bytes(raw[8:12], "little") == len(raw)
    assert doc["asset"]["version"] == "2.0"
    assert len(doc["buffers"]) == 1 and doc["buffers"][0]["byteLength"] == len(binary)
    n = len(eyed_face.skin.vertices)
    skin_node = next(nd for nd in doc["nodes"] if nd.get("name") == "skin")
    prim = doc["meshes"][skin_node["mesh"]]["primitives"][0]
    base = read_accessor(doc, binary, prim["attributes"]["POSITION"])
    assert base.shape == (n, 3)
    acc = doc["accessors"][prim["attributes"]["POSITION"]]
    np.testing.assert_allclose(acc["min"], base.min(0)) and np.testing.assert_allclose(acc["max"], base.max(0))
    idx = read_accessor(doc, binary, prim["indices"]).reshape(-1, 3)
    assert np.array_equal(idx, eyed_face.skin.faces)
    targets = prim["targets"]
    assert len(targets) == len(files.times) == len(doc["meshes"][skin_node["mesh"]]["weights"])
    for k, t in enumerate(files.times):
        tacc = doc["accessors"][targets[k]["POSITION"]]
        assert tacc["count"] == n and tacc["sparse"]["count"] == len(deformer.vertex_ids)
        delta = read_accessor(doc, binary, targets[k]["POSITION"])
        np.testing.assert_allclose(tacc["min"], delta.min(0), rtol=1e-6)
        np.testing.assert_allclose(tacc["max"], delta.max(0), rtol=1e-6)
        frame = deformer.deform(float(t)).astype(np.float32)
        np.testing.assert_allclose(base + delta, frame, rtol=0, atol=2e-5)  # float32 precision
        nrm = read_accessor(doc, binary, targets[k]["NORMAL"])
        rest_n = read_accessor(doc, binary, prim["attributes"]["NORMAL"])
        new_n = trimesh.Trimesh(frame, eyed_face.skin.faces, process=False).vertex_normals
        cos = np.einsum("ij,ij->i", (rest_n + nrm), new_n) / np.linalg.norm(rest_n + nrm, axis=1)
        assert np.percentile(cos, 1) > 0.999
    anim = doc["animations"][0]
    assert anim["channels"][0]["target"] == {"node": doc["nodes"].index(skin_node), "path": "weights"}
    sampler = anim["samplers"][0]
    assert sampler["interpolation"] in ("LINEAR", "STEP")
    key_t = read_accessor(doc, binary, sampler["input"]).ravel()
    np.testing.assert_allclose(key_t, files.times, atol=1e-7)
    weights = read_accessor(doc, binary, sampler["output"]).reshape(len(key_t), -1)
    assert np.array_equal(weights, np.eye(len(key_t)))
    names = {nd.get("name") for nd in doc["nodes"]}
    assert {"eye_l.sclera", "eye_r.sclera"} <= names
    root = doc["nodes"][doc["scenes"][0]["nodes"][0]]
    assert len(root["children"]) == 3


def test06_manifest(written):
    _, files, out = written
    m = json.loads(files.manifest.read_text())
    assert m["times"] == [0.0, 0.25, 0.5, 0.75, 1.0]
    names = [la["name"] for la in m["layers"]]
    assert "dimple_l" in names and "crow_r" in names
    crow = next(la for la in m["layers"] if la["name"] == "crow_l")
    assert crow["paper_t"][0] == 4.0 and crow["paper_t"][-1] == pytest.approx(10.0)
    assert crow["envelope"][0] == 0.0 and crow["envelope"][-1] == 1.0
    assert m["files"]["glb"] == "animation.glb" and len(m["files"]["frames"]) == 5
    assert all((out / f).is_file() for f in m["files"]["frames"])


def test07_bad_times_and_a_failing_frame_leave_nothing(eyed_face, tmp_path):
    source = FrameSource(eyed_face, load_expression("frown").layers)
    files = write_animation(source, [0.0, 0.5], tmp_path / "a", ply=False)
    assert files.frames == () and files.glb.is_file()
    with pytest.raises(InputError, match="times"):
        write_animation(source, "0:1:-1", tmp_path / "b")
    assert not (tmp_path / "b").exists()

    class FailsLater(FrameSource):
        calls = 0

        def at(self, time, **kw):
            FailsLater.calls += 1
            if FailsLater.calls == 3:
                raise InputError("the third frame cannot be built")
            return super().at(time, **kw)

    with pytest.raises(InputError, match="third frame"):
        write_animation(FailsLater(eyed_face, load_expression("frown").layers), "0:1:0.25",
                        tmp_path / "c")
    assert not (tmp_path / "c").exists()  # the first two frames were not left behind


def test08_mesh_command(eyed_face, tmp_path):
    from cli.main import main
    from fxgen.meshio import write_face

    mesh, landmarks = write_face(eyed_face, tmp_path / "face.ply")
    out = tmp_path / "m"
    assert main(["mesh", "--face", str(mesh), "--landmarks", str(landmarks),
                 "--expression", "frown", "--expression", "tremble", "--times", "0:0.5:0.25",
                 "--out", str(out), "--valid-fraction", "0.5", "--no-frames"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert [e["name"] for e in m["expressions"]] == ["frown", "tremble"]
    for la in m["layers"]:
        assert la["valid_vertices"] == round(0.5 * la["region_vertices"])
    assert (out / "animation.glb").is_file()
    assert main(["mesh", "--face", str(mesh), "--landmarks", str(landmarks), "--expression",
                 "frown", "--out", str(tmp_path / "bad"), "--valid-fraction", "1.5"]) == 2
    assert not (tmp_path / "bad").exists()


def test_tears_follow_frames_in_ply_and_glb(tmp_path):
    """Each frame gets its own closed tear mesh; the GLB shows tear k only at times[k]."""
    import sys
    from pathlib import Path

    import trimesh as _trimesh

    sys.path.insert(0, str(Path(__file__).parent))
    from _tear_faces import ellipsoid_head

    from fxgen.spec import default_tear

    face = ellipsoid_head(5)
    files = write_animation(FrameSource(face, tears=[default_tear("shed", "left")]), "0.5:1.5:0.5",
                            tmp_path)
    tear_plys = sorted(tmp_path.glob("shed_left_frame_*.ply"))
    assert len(tear_plys) == 3
    sizes = []
    for p in tear_plys:
        mesh = _trimesh.load(p, process=False)
        assert mesh.is_watertight and mesh.volume > 0
        sizes.append(len(mesh.faces))
    assert sizes == sorted(sizes) and sizes[0] < sizes[-1]  # the tear grows
    doc, binary = read_glb(files.glb)
    anim = doc["animations"][0]
    tear_channels = [c for c in anim["channels"] if c["target"]["path"] == "scale"]
    assert len(tear_channels) == 3
    for k, ch in enumerate(tear_channels):
        sampler = anim["samplers"][ch["sampler"]]
        assert sampler["interpolation"] == "STEP"
        scale = read_accessor(doc, binary, sampler["output"])
        assert np.array_equal(scale[:, 0], (np.arange(3) == k).astype(np.float32))
        node = doc["nodes"][ch["target"]["node"]]
        assert node["name"] == f"shed_left_{files.frames[k].stem}"


# -- the scan-based head: blendshape movement, parts and tears in the GLB --------------------------

_BLENDER_DUMP = """
import sys, numpy as np, bpy
glb, script, out = sys.argv[sys.argv.index("--") + 1:]
ns = {"__name__": "fxgen_blender_open"}
exec(open(script).read(), ns)
ns["open_animation"](glb)
scene = bpy.context.scene
result = {"range": np.array([scene.frame_start, scene.frame_end, scene.render.fps])}
for name in ("skin", "eyelashes_l"):
    obj = bpy.data.objects[name]
    world = obj.matrix_world
    rest = np.array([(world @ v.co)[:] for v in obj.data.vertices])
    result[name + "_rest"] = rest
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        m = ev.to_mesh()
        result[f"{name}_{f}"] = np.array([(world @ v.co)[:] for v in m.vertices])
        ev.to_mesh_clear()
np.savez(out, **result)
"""


@pytest.fixture(scope="module")
def crying_glb(tmp_path_factory):
    """``fxgen mesh --expression crying --tear shed --side left --times 0:1:0.25`` on the
    default head (its mean identity, no hair)."""
    from cli.jobs import write_mesh_animation
    from fxgen.face.ict import ict_head
    from fxgen.spec import default_tear

    face = ict_head(None, hair=())
    ex = load_expression("crying")
    out = tmp_path_factory.mktemp("crying")
    files = write_mesh_animation(face, ex.layers, [default_tear("shed", "left")], "0:1:0.25",
                                 out, blendshapes=ex.blendshapes)
    return face, files, out


def _glb_positions(doc, binary, mesh_index, weights):
    """A mesh's positions with its morph targets at ``weights`` (float64)."""
    prim = doc["meshes"][mesh_index]["primitives"][0]
    pos = read_accessor(doc, binary, prim["attributes"]["POSITION"]).astype(np.float64)
    for w, t in zip(weights, prim.get("targets", [])):
        if w:
            pos += w * read_accessor(doc, binary, t["POSITION"])
    return pos


def _weights_at_keys(doc, binary, node_index):
    anim = doc["animations"][0]
    ch = next(c for c in anim["channels"]
              if c["target"] == {"node": node_index, "path": "weights"})
    sampler = anim["samplers"][ch["sampler"]]
    keys = read_accessor(doc, binary, sampler["input"]).ravel()
    return read_accessor(doc, binary, sampler["output"]).reshape(len(keys), -1)


@pytest.mark.slow
def test20_the_glb_is_the_animation_the_ply_frames_are(crying_glb):
    """Every moving skin vertex, the parts with them (lashes, teeth), tears on the skin, and
    the timeline: at each key the GLB's skin is the PLY frame (the blendshapes' movement
    included, not only the wrinkle layers' vertices)."""
    import trimesh as _trimesh

    from fxgen.frames import FrameSource
    from fxgen.proximity import SurfaceIndex

    face, files, out = crying_glb
    doc, binary = read_glb(files.glb)
    nodes = {nd["name"]: i for i, nd in enumerate(doc["nodes"])}
    skin_w = _weights_at_keys(doc, binary, nodes["skin"])
    ex = load_expression("crying")
    src = FrameSource(face, ex.layers, (), ex.blendshapes)
    moved_most = 0.0
    for k, t in enumerate(files.times):
        ply = _trimesh.load(files.frames[k], process=False).vertices
        glb = _glb_positions(doc, binary, doc["nodes"][nodes["skin"]]["mesh"], skin_w[k])
        assert np.abs(glb - ply).max() < 1e-3, k  # float32 of ~100 mm coordinates
        moved_most = max(moved_most, float(np.linalg.norm(ply - face.skin.vertices, axis=1).max()))
        # the parts: the lashes move with the lid, as the frame source moves them
        lashes = _weights_at_keys(doc, binary, nodes["eyelashes_l"])[k]
        part = _glb_positions(doc, binary, doc["nodes"][nodes["eyelashes_l"]]["mesh"], lashes)
        expect = src.face_at(float(t)).parts["eyelashes_l"].mesh.vertices
        assert np.abs(part - expect).max() < 1e-3, k
        # the tear of the frame lies on the frame's skin: its nearest skin point within 0.3 mm
        tear = _trimesh.load(out / f"shed_left_{files.frames[k].stem}.ply", process=False)
        gap = SurfaceIndex(glb, face.skin.faces).closest(tear.vertices)[1]
        assert np.percentile(gap, 5) < 0.3, k
    assert moved_most > 3.0  # crying moves the face by millimetres, not only the wrinkles
    extras = doc["scenes"][0]["extras"]
    assert extras == {"time_start_s": 0.0, "time_end_s": 1.0, "fps": 4}
    assert (out / "blender_open_animation.py").is_file()


@pytest.mark.slow
def test21_blender_imports_the_glb_as_the_ply_frames(crying_glb, tmp_path):
    """Blender 4.5 (``$FXGEN_CYCLES_PYTHON``, a Python with ``bpy``) opens the GLB through the
    script beside it: the timeline spans the animation's frames, and at each frame the skin and
    the lashes, evaluated with their shape keys, are the PLY frame's and the frame source's."""
    import subprocess

    import trimesh as _trimesh
    from scipy.spatial import cKDTree

    from fxgen.frames import FrameSource
    exe = bpy_python()
    face, files, out = crying_glb
    script = tmp_path / "dump.py"
    script.write_text(_BLENDER_DUMP)
    dump = tmp_path / "dump.npz"
    done = subprocess.run([exe, str(script), "--", str(files.glb),
                           str(out / "blender_open_animation.py"), str(dump)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    got = np.load(dump)
    assert list(got["range"]) == [0, 4, 4]
    ex = load_expression("crying")
    src = FrameSource(face, ex.layers, (), ex.blendshapes)
    # Blender's world is in metres, +z up (glTF's +y up turned), and its mesh may repeat vertices:
    # each of its vertices is matched to the rest vertex it sits on.
    def to_mm(v):
        return np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1) * 1000.0

    for name, rest in (("skin", face.skin.vertices), ("eyelashes_l",
                                                       face.parts["eyelashes_l"].mesh.vertices)):
        dist, match = cKDTree(rest).query(to_mm(got[f"{name}_rest"]))
        assert dist.max() < 1e-3, name
        for f, t in enumerate(files.times):
            if name == "skin":
                expect = _trimesh.load(files.frames[f], process=False).vertices
            else:
                expect = src.face_at(float(t)).parts[name].mesh.vertices
            err = np.abs(to_mm(got[f"{name}_{f}"]) - expect[match]).max()
            assert err < 2e-3, (name, f, err)
