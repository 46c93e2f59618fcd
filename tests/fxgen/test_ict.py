"""The scan-based default head (fxgen.face.ict): its data, identities, landmarks, blendshapes,
expressions as movement plus wrinkles, and ARKit tracks."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from fxgen.errors import FxgenError, InputError
from fxgen.face import ict
from fxgen.face.model import LANDMARK_NAMES
from fxgen.fileio import file_sha256
from fxgen.frames import FrameSource
from fxgen.meshops import crossing_edges
from fxgen.proximity import SurfaceIndex
from fxgen.spec import StimulusSpec, resolve
from fxgen.spec._base import validate
from fxgen.spec.expression import (
    BLENDSHAPE_NAMES, BlendshapeLayer, load_expression, read_arkit_track,
)
from fxgen.spec.face import FaceSpec

#: The emotion presets, rewritten from FACS as blendshapes plus the paper's wrinkles.
EMOTIONS = ("sad", "smile", "surprise", "anger", "disgust", "fear", "crying")


@pytest.fixture(scope="module")
def model():
    return ict.load_model()


@pytest.fixture(scope="module")
def head():
    return ict.ict_head()


@pytest.fixture(scope="module")
def head3():
    return ict.ict_head(seed=3)


def test01_data_checksum_and_counts(model):
    assert file_sha256(ict.DATA_PATH) == ict.DATA_SHA256
    assert model.neutral.shape == (26719, 3)
    assert model.skin_vertex_count == 14062
    assert model.identity.shape == (40, 26719, 3)
    assert model.expression_names == BLENDSHAPE_NAMES and len(BLENDSHAPE_NAMES) == 57
    assert len(model.landmarks68) == 68
    # millimetres: the outer eye corners are about 90 mm apart, the head about 250 mm wide
    lm = model.neutral[model.landmarks68]
    assert 80 < np.linalg.norm(lm[36] - lm[45]) < 100
    assert (ict.DATA_PATH.parent / "ICT-FaceKit-LICENSE.txt").is_file()


def test02_a_changed_data_file_is_refused(tmp_path):
    bad = tmp_path / "ict_facekit.npz"
    shutil.copy(ict.DATA_PATH, bad)
    with open(bad, "r+b") as fh:
        fh.seek(1000)
        byte = fh.read(1)
        fh.seek(1000)
        fh.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(FxgenError, match="sha256"):
        ict.load_model.__wrapped__(bad)
    with pytest.raises(FxgenError, match="missing"):
        ict.load_model.__wrapped__(tmp_path / "absent.npz")


def test03_landmarks_on_the_skin_in_the_right_places(head, head3):
    for face in (head, head3):
        assert set(LANDMARK_NAMES) <= set(face.landmarks)
        pts = np.array([face.landmarks[n] for n in LANDMARK_NAMES])
        dist = SurfaceIndex(face.skin.vertices, face.skin.faces).closest(pts)[1]
        assert dist.max() < 1e-6
        L = face.landmark
        # the subject's left is +x
        assert L("eye_outer_corner_l")[0] > L("eye_inner_corner_l")[0] > 0
        assert L("eye_outer_corner_r")[0] < L("eye_inner_corner_r")[0] < 0
        assert L("mouth_corner_l")[0] > 0 > L("mouth_corner_r")[0]
        # top to bottom
        ys = [L(n)[1] for n in ("forehead_center", "glabella", "eye_inner_corner_l",
                                "lower_eyelid_l", "eye_pouch_l", "cheek_l", "nose_tip",
                                "nasolabial_l", "mouth_corner_l", "dimple_l", "chin")]
        assert ys == sorted(ys, reverse=True)
        assert L("nose_tip")[2] == pytest.approx(face.skin.vertices[:14062, 2].max(), abs=3.0)
        for k in LANDMARK_NAMES:  # mirror symmetric names are mirror images (to a few mm)
            if k.endswith("_l"):
                r = L(k[:-2] + "_r") * [-1, 1, 1]
                assert np.linalg.norm(L(k) - r) < 4.0, k


def test04_identities_are_seeded_and_within_range():
    a, b = ict.identity_weights(7), ict.identity_weights(7)
    assert np.array_equal(a, b) and not np.array_equal(a, ict.identity_weights(8))
    big = np.abs(np.concatenate([ict.identity_weights(s) for s in range(50)]))
    assert big.max() <= ict.IDENTITY_LIMIT and 0.7 < big.std() * 1.6 < 1.8  # ~N(0, 1)
    assert np.array_equal(ict.identity_weights(None), np.zeros(40))
    w = ict.identity_weights(7, [0.5, -1.0])
    assert w[0] == 0.5 and w[1] == -1.0 and w[2] == a[2]
    with pytest.raises(InputError, match=r"identity weight 1 = 3.5 is outside"):
        ict.identity_weights(None, [0.0, 3.5])


def test05_face_spec_checks_identity_and_model():
    with pytest.raises(InputError, match=r"key 'face.identity'.*outside the model's range"):
        validate(FaceSpec, {"identity": [0.0, 4.0]}, "s.toml", "face")
    with pytest.raises(InputError, match=r"model = \"procedural\""):
        validate(FaceSpec, {"params": {"face_width": 130.0}}, "s.toml", "face")
    with pytest.raises(InputError, match="key 'face.model'"):
        validate(FaceSpec, {"model": "mannequin"}, "s.toml", "face")
    with pytest.raises(InputError, match="at most 40"):
        validate(FaceSpec, {"identity": [0.0] * 41}, "s.toml", "face")
    spec = validate(FaceSpec, {"seed": 3, "identity": [1.0]}, "s.toml", "face")
    assert spec.model == "ict"


def test06_seeded_heads_differ_but_share_topology(head, head3):
    assert np.array_equal(head.skin.faces, head3.skin.faces)
    d = np.linalg.norm(head.skin.vertices - head3.skin.vertices, axis=1)
    assert 1.0 < d.max() < 30.0
    assert np.isfinite(head3.skin.vertices).all()
    again = ict.ict_head(seed=3)
    assert np.array_equal(again.skin.vertices, head3.skin.vertices)
    assert head3.fingerprint() == again.fingerprint() != head.fingerprint()


def test07_the_skin_is_refined_where_the_wrinkles_go(head):
    from fxgen.face.procedural import FINE_REGIONS

    V, F = head.skin.vertices, head.skin.faces
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    mid = V[e].mean(axis=1)
    L = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    for name in ("forehead", "crows_feet_l", "cheek_l", "glabella"):
        reg = FINE_REGIONS[name]
        c = reg.center(head.landmarks)
        r = ((mid[:, 0] - c[0]) / reg.radii[0]) ** 2 + ((mid[:, 1] - c[1]) / reg.radii[1]) ** 2
        inner = (r < 0.5) & (np.abs(mid[:, 2] - c[2]) < reg.depth)
        assert inner.sum() > 300, name
        assert np.percentile(L[inner], 95) <= ict.FINE_EDGE_MM * 1.05, name
    # the model's coarse vertices keep their place under Phong tessellation
    m = ict.load_model()
    assert np.allclose(V[:m.skin_vertex_count], m.neutral[:m.skin_vertex_count], atol=1e-9)


def _weighted_share(delta, where):
    """Share of the displacement (summed |d|) at the vertices ``where``."""
    mag = np.linalg.norm(delta, axis=1)
    return mag[where].sum() / mag.sum()


def test08_each_blendshape_moves_the_region_it_names(head):
    V = head.skin.vertices
    L = head.landmark
    eye_line = 0.5 * (L("eye_inner_corner_l")[1] + L("eye_outer_corner_l")[1])
    for side, sign in (("L", 1), ("R", -1)):
        brow = head.morphs.skin_delta({f"browInnerUp_{side}": 1.0})
        assert _weighted_share(brow, V[:, 1] > eye_line) > 0.85
        assert _weighted_share(brow, sign * V[:, 0] > -5.0) > 0.85
        assert brow[:, 1][V[:, 1] > eye_line + 10].mean() > 0  # it raises
        mc = L(f"mouth_corner_{side.lower()}")
        smile = head.morphs.skin_delta({f"mouthSmile_{side}": 1.0})
        near_mouth = np.linalg.norm(V - mc, axis=1) < 40.0
        assert _weighted_share(smile, near_mouth) > 0.8
        assert _weighted_share(smile, sign * V[:, 0] > 0) > 0.9
        # the mouth corner goes up and outward
        k = np.argmin(np.linalg.norm(V - mc, axis=1))
        assert smile[k, 1] > 2.0 and sign * smile[k, 0] > 1.0


def test09_unknown_blendshape_and_bad_weights_are_named():
    with pytest.raises(ValueError, match="unknown blendshape 'mouthSmile'; valid names: browDown_L"):
        BlendshapeLayer(name="x", weights={"mouthSmile": 1.0})
    with pytest.raises(ValueError, match=r"mouthSmile_L = 1.2 is outside \[0, 1\]"):
        BlendshapeLayer(name="x", weights={"mouthSmile_L": 1.2})
    with pytest.raises(InputError, match=r"s.toml: key 'expressions\[0\].intensity'"):
        resolve(validate(StimulusSpec, {"expressions": [{"preset": "sad", "intensity": -0.5}]},
                         "s.toml"), source="s.toml")
    with pytest.raises(InputError, match="intensity -1 is outside"):
        load_expression("sad", -1)


def test10_intensity_zero_is_the_neutral_face_bit_for_bit(head3):
    for name in EMOTIONS:
        ex = load_expression(name, 0.0)
        src = FrameSource(head3, ex.layers, (), ex.blendshapes)
        assert src.face_at(1.5) is head3
    # and its without-tear image is the neutral face's
    a = resolve(StimulusSpec(expressions=({"preset": "sad", "intensity": 0.0},), tears=("shed_left",)))
    b = resolve(StimulusSpec(tears=("shed_left",)))
    assert a.image_id(0.5, False) == b.image_id(0.5, False)
    assert a.image_id(0.5, True) != b.image_id(0.5, True)


def test11_intensity_scales_movement_and_wrinkles(head3):
    full = load_expression("sad")
    half = load_expression("sad", 0.5)
    assert half.label == "sad@0.5" and full.label == "sad"
    for a, b in zip(full.layers, half.layers):
        assert b.amplitude_mm == pytest.approx(0.5 * a.amplitude_mm)
    m_full = FrameSource(head3, (), (), full.blendshapes)
    m_half = FrameSource(head3, (), (), half.blendshapes)
    d_full = m_full.face_at(2.0).skin.vertices - head3.skin.vertices
    d_half = m_half.face_at(2.0).skin.vertices - head3.skin.vertices
    assert np.allclose(d_half, 0.5 * d_full, atol=1e-9)


def test12_presets_are_movement_plus_wrinkles_within_the_shapes():
    for name in EMOTIONS:
        ex = load_expression(name)
        assert ex.blendshapes and ex.action_units, name
        for b in ex.blendshapes:
            assert all(0.0 < w <= 1.0 for w in b.weights.values()), name
        if name != "surprise":
            assert ex.layers, name  # the paper's wrinkles where they belong
    units = {n: set(load_expression(n).action_units) for n in EMOTIONS}
    assert {"AU1", "AU4", "AU15"} <= units["sad"]
    assert {"AU6", "AU12"} <= units["smile"]
    assert {"AU1", "AU2", "AU5", "AU26"} <= units["surprise"]
    assert {"AU4", "AU5", "AU7", "AU23"} <= units["anger"]
    assert {"AU9", "AU15", "AU16"} <= units["disgust"]


@pytest.mark.slow
def test13_expressions_move_the_face_where_their_units_say(head3):
    L = head3.landmark
    V = head3.skin.vertices

    def moved(name, time=2.0):
        ex = load_expression(name)
        return FrameSource(head3, ex.layers, (), ex.blendshapes).face_at(time)

    def at(face, name):
        k = np.argmin(np.linalg.norm(V - L(name), axis=1))
        return face.skin.vertices[k] - V[k]

    smile = moved("smile")
    assert at(smile, "mouth_corner_l")[1] > 3 and at(smile, "mouth_corner_r")[1] > 3
    sad = moved("sad")
    assert at(sad, "mouth_corner_l")[1] < -1.0
    inner_brow = L("glabella") + [12.0, 6.0, 0.0]
    k = np.argmin(np.linalg.norm(V - inner_brow, axis=1))
    assert sad.skin.vertices[k, 1] - V[k, 1] > 1.0  # AU1
    surprise = moved("surprise")
    assert surprise.skin.vertices[k, 1] - V[k, 1] > 1.0
    assert at(surprise, "chin")[1] < -3.0  # AU26: the jaw drops
    # parts move with the movement: the jaw takes the lower teeth
    teeth = surprise.parts["teeth"].mesh.vertices - head3.parts["teeth"].mesh.vertices
    assert teeth[:, 1].min() < -3.0
    # before the onset nothing moves
    assert np.array_equal(moved("smile", -1.0).skin.vertices, V)


def _mouth_and_lids(model, V):
    v0, v1, t0, t1 = model.parts["face"]
    return model.triangles[t0:t1]


@pytest.mark.slow
def test14_every_identity_and_expression_keeps_lips_lids_and_eyes_apart(model):
    """Over a sample of seeds, the extremes of the leading identity modes and every emotion at
    full intensity: the lips and lids overlap no deeper than the contact band (the model's own
    neutral mesh has its lips in contact, 0.15 mm deep; lips pressed together, as in sadness and
    anger, overlap up to about 1 mm where the soft tissue would flatten against itself, hidden
    inside the closed mouth; the model's lids rest 1.3 mm into the
    outer eyeball shell, the tear film of a real-time eye), and the eyeballs cross no visible
    skin but their own lids (the eye socket's inner wall, hidden behind the eyeball, may touch
    it)."""
    face_tris = _mouth_and_lids(model, model.neutral)
    v0, v1, t0, t1 = model.parts["head_neck"]
    head_tris = model.triangles[t0:t1]
    movements = {}
    for name in EMOTIONS:
        w: dict = {}
        for b in load_expression(name).blendshapes:
            for k, v in b.weights.items():
                w[k] = w.get(k, 0.0) + v
        movements[name] = sum(v * model.expression(k) for k, v in w.items())
    identities = [ict.identity_weights(s) for s in (0, 1, 2)]
    for k in range(2):
        for x in (-3.0, 3.0):
            w = np.zeros(40)
            w[k] = x
            identities.append(w)
    for i, w in enumerate(identities):
        base = model.neutral + np.tensordot(w, model.identity, axes=1)
        for name, d in [("neutral", 0.0)] + list(movements.items()):
            V = base + d
            lm = V[model.landmarks68]
            centre = V[face_tris].mean(axis=1)
            mouth = face_tris[np.linalg.norm(centre - lm[[48, 54, 51, 57]].mean(0), axis=1) < 35]
            _, lips = crossing_edges(V, mouth)
            assert lips.max(initial=0.0) < 1.25, (i, name)
            for s, ids in (("l", slice(42, 48)), ("r", slice(36, 42))):
                v0, v1, t0, t1 = model.parts[f"sclera_{s}"]
                eye_tris = model.triangles[t0:t1]
                near_eye = np.linalg.norm(centre - V[v0:v1].mean(0), axis=1) < 30
                edges, depth = crossing_edges(V, eye_tris, V, face_tris[near_eye])
                assert depth.max(initial=0.0) < 2.0, (i, name, s)
                assert len(crossing_edges(V, eye_tris, V, head_tris)[0]) == 0
                # only the lids: every crossing within 9 mm of the eye opening's outline
                outline = lm[ids]
                near = np.linalg.norm(V[edges].reshape(-1, 1, 3) - outline[None], axis=2).min(1)
                assert near.max(initial=0.0) < 9.0, (i, name, s)


def test15_arkit_track_drives_the_blendshapes(tmp_path, head3):
    csv = tmp_path / "take.csv"
    csv.write_text(
        "Timecode,BlendShapeCount,EyeBlinkLeft,BrowInnerUp,MouthSmileLeft,TongueOut,HeadYaw\n"
        "00:00:10:00.000,52,0.0,0.0,0.0,0.2,0.1\n"
        "00:00:10:30.000,52,1.0,0.5,0.8,0.0,0.1\n")
    track = read_arkit_track(csv, fps=60)
    assert track.times == (0.0, 0.5)
    assert set(track.weights) == {"eyeBlink_L", "browInnerUp_L", "browInnerUp_R", "mouthSmile_L"}
    assert track.at(0.25)["mouthSmile_L"] == pytest.approx(0.4)
    assert track.at(9.0)["eyeBlink_L"] == 1.0 and track.at(-1.0)["eyeBlink_L"] == 0.0
    layer = BlendshapeLayer(name="take", track=str(csv), track_fps=60,
                            schedule={"onset": 1.0})
    src = FrameSource(head3, (), (), (layer,))
    assert src.weights_at(1.25)["mouthSmile_L"] == pytest.approx(0.4)
    moved = src.face_at(2.0)
    expect = head3.skin.vertices + head3.morphs.skin_delta(
        {"eyeBlink_L": 1.0, "browInnerUp_L": 0.5, "browInnerUp_R": 0.5, "mouthSmile_L": 0.8})
    assert np.allclose(moved.skin.vertices, expect, atol=1e-9)
    # a preset that names a track: the file's checksum is part of the layer
    preset = tmp_path / "take_expr.toml"
    preset.write_text('description = "a take"\n[[blendshapes]]\nname = "take"\n'
                      'track = "take.csv"\ntrack_fps = 60\n')
    ex = load_expression(preset)
    assert ex.blendshapes[0].track_sha256 == file_sha256(csv)


def test16_bad_arkit_tracks_are_named(tmp_path):
    def track(text, **kw):
        p = tmp_path / "t.csv"
        p.write_text(text)
        return read_arkit_track(p, **kw)

    with pytest.raises(InputError, match="no column names an ARKit blendshape"):
        track("time,foo\n0,1\n")
    with pytest.raises(InputError, match="Timecode column needs the frame rate"):
        track("Timecode,JawOpen\n00:00:00:01,0.5\n")
    with pytest.raises(InputError, match=r"row 3, column 'JawOpen': '1.5' is not a weight"):
        track("time,JawOpen\n0,0.5\n0.1,1.5\n")
    with pytest.raises(InputError, match="row 3: time 0.0 does not increase"):
        track("time,JawOpen\n0,0.5\n0,0.5\n")
    with pytest.raises(InputError, match="cannot read ARKit track"):
        read_arkit_track(tmp_path / "none.csv")


def test17_faces_without_blendshapes_keep_the_wrinkles(sphere_face, caplog):
    ex = load_expression("smile")
    src = FrameSource(sphere_face, ex.layers, (), ex.blendshapes)
    assert "has no blendshapes" in caplog.text and "smile_movement" in caplog.text
    moved = src.face_at(1.0)
    assert not np.array_equal(moved.skin.vertices, sphere_face.skin.vertices)


def _timecode_track(tmp_path, stamps, name="tc.csv"):
    p = tmp_path / name
    p.write_text("Timecode,JawOpen\n" + "".join(f"{s},0.5\n" for s in stamps))
    return p


def test18_timecode_subframes_are_read_by_a_stated_rule(tmp_path, caplog):
    # Fractions of a frame (the default): 00:00:01:30.500 at 60 fps is 1 + 30.5 / 60 s.
    fractions = ["00:00:01:00.000", "00:00:01:30.500", "00:00:01:45.250", "00:00:02:00.900",
                 "00:00:02:10.100"]
    p = _timecode_track(tmp_path, fractions)
    t = read_arkit_track(p, fps=60).times
    assert t == pytest.approx([0.0, 30.5 / 60, 45.25 / 60, 1.0 + 0.9 / 60, 1.0 + 10.1 / 60])
    assert "look like milliseconds" not in caplog.text
    # Milliseconds of the second (the option): the part after the dot is the time past the second.
    ms = ["00:00:01:00.000", "00:00:01:06.105", "00:00:01:12.210", "00:00:01:18.316",
          "00:00:01:25.421", "00:00:01:31.526"]
    p = _timecode_track(tmp_path, ms, "ms.csv")
    t = read_arkit_track(p, fps=60, subframe="milliseconds").times
    assert t == pytest.approx([0.0, 0.105, 0.210, 0.316, 0.421, 0.526])
    assert "look like milliseconds" not in caplog.text
    # The same file read as fractions: a warning names the option; each sample is off by < 1 frame.
    late = read_arkit_track(p, fps=60).times
    assert "look like milliseconds" in caplog.text and "track_subframe" in caplog.text
    assert late[1] == pytest.approx(6.105 / 60) and 0 < abs(late[1] - 0.105) < 1 / 60
    with pytest.raises(InputError, match="track_subframe must be one of frames, milliseconds"):
        read_arkit_track(p, fps=60, subframe="ms")
    with pytest.raises(InputError, match=r"row 2: bad time '00:00:01:0x.5' \(expected HH:MM:SS:FF"):
        read_arkit_track(_timecode_track(tmp_path, ["00:00:01:0x.5"], "bad.csv"), fps=60)


def test19_the_subframe_option_reaches_the_layer_without_changing_default_ids(tmp_path):
    p = _timecode_track(tmp_path, ["00:00:01:00.000", "00:00:01:06.500"])
    a = BlendshapeLayer(name="take", track=str(p), track_fps=60)
    b = BlendshapeLayer(name="take", track=str(p), track_fps=60, track_subframe="milliseconds")
    assert "track_subframe" not in a.model_dump() and b.model_dump()["track_subframe"] == "milliseconds"
    with pytest.raises(ValueError, match="track_subframe"):
        BlendshapeLayer(name="take", track=str(p), track_fps=60, track_subframe="seconds")
