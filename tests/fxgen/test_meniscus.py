"""The lower lid's tear meniscus and the pool (tear-filled eyes) on the scan-based head; shed and
drip tears that start from it."""

import numpy as np
import pytest

from fxgen.errors import InputError
from fxgen.frames import FrameSource
from fxgen.proximity import (
    MAX_TEAR_EMBED_MM,
    closest_points_on_surface,
    penetration_depth,
)
from fxgen.spec.expression import BlendshapeLayer
from fxgen.spec.tear import PoolTear, load_tear, tear_from_dict
from fxgen.tears import (
    lid_margin,
    lid_station,
    meniscus_mesh,
    overflow_point,
    pool_tear,
    tears_at,
)
from fxgen.tears.meniscus import END_TAPER
from fxgen.tears.teardrop import drip_state, place_teardrop


@pytest.fixture(scope="module")
def face():
    from fxgen.face.ict import ict_head

    return ict_head(seed=3)


def _closed(mesh):
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward
    assert np.isfinite(mesh.vertices).all()
    e = mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    assert len(np.unique(e, axis=0)) == len(e)  # manifold: each directed edge once


@pytest.mark.parametrize("suffix", ["l", "r"])
@pytest.mark.parametrize("height", [0.2, 0.7, 1.5])
def test01_closed_manifold_outward_and_outside_skin_and_eye(face, suffix, height):
    men = meniscus_mesh(face, suffix, height)
    _closed(men.mesh)
    v = np.asarray(men.mesh.vertices)
    skin = penetration_depth(face.skin, v)
    eye = penetration_depth(face.parts[f"eye_{suffix}.outer"].mesh, v)
    assert skin.max() <= MAX_TEAR_EMBED_MM and eye.max() <= MAX_TEAR_EMBED_MM
    # it touches both: its wetted boundary lies inside each, deeper than the ray offset
    assert skin.max() > 0.015 and eye.max() > 0.015
    # and the air surface is outside both (but at the contact lines, where it meets the wall
    # between the wall's vertices)
    top = v[: len(men.height_mm) * men.ring].reshape(-1, men.ring, 3)[:, men.n_bottom:].reshape(-1, 3)
    assert penetration_depth(face.skin, top).max() < 0.02
    assert penetration_depth(face.parts[f"eye_{suffix}.outer"].mesh, top).max() < 0.02


def test02_lies_along_the_lower_lid_from_corner_to_corner(face):
    lm = lid_margin(face, "l")
    inner, outer = face.landmark("eye_inner_corner_l"), face.landmark("eye_outer_corner_l")
    assert np.linalg.norm(lm.margin[0] - inner) < 6.0 and np.linalg.norm(lm.margin[-1] - outer) < 4.0
    assert lm.arc_mm[-1] > 0.6 * np.linalg.norm(outer - inner)
    # the groove is below the margin's apex and behind it (the lid's top runs back to the eye)
    assert np.all(lm.groove[:, 2] < lm.margin[:, 2])
    men = meniscus_mesh(face, "l", 0.3)
    assert np.all(men.eye_contact[:, 1] > men.lid_contact[:, 1] - 0.1)  # eye contact higher


@pytest.mark.parametrize("height", [0.2, 0.3, 0.7, 1.2])
def test03_the_height_measured_on_the_mesh_is_the_spec(face, height):
    men = meniscus_mesh(face, "l", height, embed_depth_mm=0.04)
    n = len(men.height_mm)
    rings = np.asarray(men.mesh.vertices)[: n * men.ring].reshape(n, men.ring, 3)
    # the wetted boundary's two ends (the contact lines, 0.04 mm inside the surfaces)
    measured = np.linalg.norm(rings[:, 0] - rings[:, men.n_bottom - 1], axis=1)
    middle = slice(n // 3, 2 * n // 3)
    np.testing.assert_allclose(measured[middle], height, atol=0.1)
    np.testing.assert_allclose(men.height_mm[middle], height, rtol=1e-3)
    assert men.height_mm.min() >= END_TAPER * height - 1e-6  # tapered at the ends, not beyond


def test04_the_pool_rises_as_scheduled(face):
    spec = load_tear("pool_left")
    assert spec.height_at(0.0) == spec.meniscus_height_mm == 0.3
    assert spec.height_at(spec.timing.onset) == 0.3
    assert spec.height_at(spec.timing.onset + spec.timing.rise_s) == pytest.approx(1.0)
    assert spec.height_at(99.0) == pytest.approx(1.0)
    times = [0.0, 0.5, 0.8, 1.2, 2.0]
    hs = [spec.height_at(t) for t in times]
    assert all(a < b for a, b in zip(hs[:-2], hs[1:-1]))
    vols, mids = [], []
    for t in times:
        men, wet = pool_tear(face, spec, t)
        _closed(men.mesh)
        vols.append(men.mesh.volume)
        mids.append(float(np.median(men.height_mm)))
        assert wet.max() == 1.0 and (wet > 0.5).sum() > 100
    assert all(a < b for a, b in zip(vols[:-2], vols[1:-1]))
    np.testing.assert_allclose(mids, hs, rtol=1e-3)
    # a pool exists at every time, at its normal height before the onset
    assert pool_tear(face, spec, -5.0)[0].mesh.volume == pytest.approx(vols[0])


def test05_static_meniscus_preset(face):
    spec = load_tear("meniscus_right")
    assert spec.side == "right" and spec.full_height_mm is None
    assert spec.height_at(0.0) == spec.height_at(10.0) == 0.3
    tears, wet = tears_at(face, [spec], 1.0)
    assert [n for n, _ in tears] == ["pool_right"]
    # the wet skin is the right lower lid's margin
    v = np.asarray(face.skin.vertices)[wet > 0.5]
    assert np.all(v[:, 0] < 0) and np.linalg.norm(v.mean(axis=0) - face.landmark("lower_eyelid_r")) < 8


def test06_a_shed_tear_with_a_pool_starts_where_it_overflows(face):
    pool, shed = load_tear("pool_left"), load_tear("shed_left")
    ((_, alone),), _ = tears_at(face, [shed], 0.6)
    tears, _ = tears_at(face, [pool, shed], 0.6)
    names = [n for n, _ in tears]
    assert names == ["pool_left", "shed_left"]
    start = overflow_point(face, pool)
    from fxgen.tears.shedding import tear_path

    path = tear_path(face, shed, start)
    assert np.linalg.norm(path.points[0] - start) < 0.5
    margin = lid_station(face, "l", pool.overflow_at)[0]
    assert np.linalg.norm(path.points[0] - margin) < 2.5  # just below the lid margin
    inner = face.landmark("eye_inner_corner_l")
    assert np.linalg.norm(path.points[0] - inner) > 3.0  # not from the inner corner
    shell = dict(tears)["shed_left"]
    assert not np.array_equal(np.asarray(shell.vertices[:10]), np.asarray(alone.vertices[:10]))
    FrameSource(face, tears=[pool, shed]).at(0.6).check_tears()


@pytest.mark.parametrize("with_pool", [False, True])
def test07_a_drip_hangs_from_the_lid_margin(face, with_pool):
    drip = load_tear("drip_left")
    at = load_tear("pool_left").overflow_at if with_pool else None
    for t in (0.0, 0.25, drip.drop.detach_after_s):
        st = drip_state(face, drip, t, margin_at=at)
        assert st.on_margin and st.attached and st.exists
        mesh = place_teardrop(face, drip, t, margin_at=at)
        _closed(mesh)
        v = np.asarray(mesh.vertices)
        top = v[np.argmax(v[:, 1])]
        assert closest_points_on_surface(face.skin, top[None])[1][0] < 0.3
        margin = lid_station(face, "l", 0.5 if at is None else at)[0]
        assert np.linalg.norm(top - margin) < 2.5 and top[1] < margin[1]
        assert penetration_depth(face.skin, v).max() <= MAX_TEAR_EMBED_MM
        assert penetration_depth(face.parts["eye_l.outer"].mesh, v).max() == 0.0
        # it hangs below the lid, in front of it, leaning at most 30 degrees
        assert np.degrees(np.arccos(-st.margin_axis[1])) < 30.0
    tears = [load_tear("pool_left"), drip] if with_pool else [drip]
    FrameSource(face, tears=tears).at(0.3).check_tears()


def test08_follows_the_lids_when_blendshapes_move_them(face):
    squint = BlendshapeLayer(name="squint", weights={"eyeSquint_L": 0.8, "eyeBlink_L": 0.3})
    pool = load_tear("meniscus_left")
    src = FrameSource(face, tears=[pool], blendshapes=[squint])
    rest = dict(FrameSource(face, tears=[pool]).at(1.0).tears)["pool_left"]
    frame = src.at(1.0)
    frame.check_tears()
    moved = dict(frame.tears)["pool_left"]
    _closed(moved)
    eye = frame.face.parts["eye_l.outer"].mesh
    assert penetration_depth(eye, moved.vertices).max() <= MAX_TEAR_EMBED_MM
    from scipy.spatial import cKDTree

    shift, _ = cKDTree(rest.vertices).query(moved.vertices)
    assert np.median(shift) > 0.1  # it moved with the lid (a squint lifts the lower lid)
    assert moved.vertices[:, 1].mean() > rest.vertices[:, 1].mean()


def test09_deterministic(face):
    a = meniscus_mesh(face, "l", 0.5).mesh
    from fxgen.face.ict import ict_head

    b = meniscus_mesh(ict_head(seed=3), "l", 0.5).mesh
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


@pytest.mark.parametrize("bad", [0.0, -0.2, 1.6, 3.0])
def test10_height_out_of_range_is_an_error_naming_the_key(tmp_path, bad):
    with pytest.raises(InputError, match="meniscus_height_mm"):
        tear_from_dict({"kind": "pool", "meniscus_height_mm": bad}, where="x.toml")
    with pytest.raises(InputError, match="full_height_mm"):
        tear_from_dict({"kind": "pool", "full_height_mm": bad}, where="x.toml")
    with pytest.raises(InputError, match="meniscus_height_mm"):
        tear_from_dict({"kind": "pool", "meniscus_height_mm": "0.3"}, where="x.toml")  # strict


def test11_cli_exit_2_names_file_and_key(tmp_path, capsys):
    from cli.main import main

    tear = tmp_path / "bad_pool.toml"
    tear.write_text('kind = "pool"\nmeniscus_height_mm = 2.0\n')
    stim = tmp_path / "stim.toml"
    stim.write_text(f'tears = ["{tear}"]\ntimes = [0.0]\n[render]\nresolution = [16, 16]\nspp = 1\n')
    assert main(["render", str(stim), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "bad_pool.toml" in err and "meniscus_height_mm" in err


def test12_a_face_without_lids_is_refused(face):
    from _tear_faces import ellipsoid_head

    with pytest.raises(InputError, match="pool"):
        pool_tear(ellipsoid_head(4), PoolTear(kind="pool"), 0.0)
    # and a drip there still hangs from its landmark
    assert not drip_state(ellipsoid_head(4), load_tear("drip_left"), 0.1).on_margin


def test13_labels_and_version():
    from fxgen.spec.tear import TEAR_KINDS, TEAR_MODEL_VERSION, default_tear
    from fxgen.tears import tear_labels

    assert "pool" in TEAR_KINDS and TEAR_MODEL_VERSION >= 3
    assert default_tear("pool", "right").side == "right"
    assert tear_labels([load_tear("pool_left"), load_tear("pool_left"), load_tear("shed_left")]) \
        == ["pool_left", "pool_left_1", "shed_left"]


def _sagitta(men) -> np.ndarray:
    """Per station: how far the air surface's middle lies out of the chord between the contact
    lines (mm; > 0 convex, away from the groove; < 0 concave, toward it)."""
    v = np.asarray(men.mesh.vertices)[: len(men.height_mm) * men.ring].reshape(-1, men.ring, 3)
    top = v[:, men.n_bottom:]
    te, tl = men.eye_contact, men.lid_contact
    chord = te - tl
    c_hat = chord / np.linalg.norm(chord, axis=1, keepdims=True)
    groove = v[:, men.n_bottom // 2]
    out = 0.5 * (te + tl) - groove
    out -= np.einsum("kd,kd->k", out, c_hat)[:, None] * c_hat
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    # the air-surface vertex whose projection on the chord is nearest its middle
    s = np.einsum("kjd,kd->kj", top - tl[:, None], c_hat) / np.linalg.norm(chord, axis=1)[:, None]
    j = np.argmin(np.abs(s - 0.5), axis=1)
    mid = top[np.arange(len(top)), j]
    return np.einsum("kd,kd->k", mid - 0.5 * (te + tl), out)


@pytest.mark.parametrize("bulge", [0.3, 0.5])
def test14_a_brimming_pool_bulges_convex_and_stays_outside_skin_and_eye(face, bulge):
    flat = meniscus_mesh(face, "l", 1.0)
    men = meniscus_mesh(face, "l", 1.0, bulge_mm=bulge)
    _closed(men.mesh)
    assert men.mesh.volume > flat.mesh.volume
    np.testing.assert_allclose(men.height_mm, flat.height_mm)  # same contact lines
    mid = len(men.height_mm) // 2
    assert np.median(_sagitta(flat)[mid - 5:mid + 5]) < 0  # a normal meniscus is concave
    # the middle of the lid: the sagitta, at the air-surface vertex nearest the chord's middle
    # (the rational curve's vertices are not evenly spaced, hence 10 %)
    np.testing.assert_allclose(_sagitta(men)[mid - 5:mid + 5], bulge, rtol=0.1)
    v = np.asarray(men.mesh.vertices)
    top = v[: len(men.height_mm) * men.ring].reshape(-1, men.ring, 3)[:, men.n_bottom:].reshape(-1, 3)
    assert penetration_depth(face.skin, top).max() < 0.02
    assert penetration_depth(face.parts["eye_l.outer"].mesh, top).max() < 0.02


def test15_the_pool_swells_as_it_rises_and_its_bulge_is_bounded(face):
    spec = load_tear("pool_left")
    assert spec.bulge_at(0.0) == 0.0 and spec.full_bulge_mm > 0
    assert spec.bulge_at(99.0) == pytest.approx(spec.full_bulge_mm)
    half = spec.timing.onset + 0.5 * spec.timing.rise_s
    assert spec.bulge_at(half) == pytest.approx(0.5 * spec.full_bulge_mm)
    static = tear_from_dict({"kind": "pool", "full_bulge_mm": 0.3})
    assert static.bulge_at(99.0) == 0.0  # a static meniscus keeps its concave surface
    with pytest.raises(InputError, match="full_bulge_mm"):
        tear_from_dict({"kind": "pool", "full_height_mm": 0.6, "full_bulge_mm": 0.4}, where="x.toml")
    with pytest.raises(InputError, match="bulge"):
        meniscus_mesh(face, "l", 0.4, bulge_mm=0.3)


def test14_a_drop_fallen_clear_of_the_face_falls_on_until_it_leaves_the_picture(face):
    """After it lets go, a lid-hung drop slides down the lid; once it has fallen past the
    cheek, no skin is near it, and it falls on freely (it used to be an error: 'the skin has
    no triangles near the requested feature'), until ``fall_limit_mm``."""
    drip = load_tear("drip_left")
    d = drip.drop
    det = drip.timing.onset + d.detach_after_s
    clear = det + 0.2  # 196 mm below where it hung: below the chin
    st = drip_state(face, drip, clear)
    assert st.on_margin and not st.attached and st.exists
    np.testing.assert_allclose(st.fall_mm, 0.5 * 9810.0 * 0.2**2, rtol=1e-3)
    mesh = place_teardrop(face, drip, clear)
    _closed(mesh)
    assert np.asarray(mesh.vertices)[:, 1].max() < face.skin.vertices[:, 1].min() + 60.0
    FrameSource(face, tears=[drip]).at(clear).check_tears()
    gone = det + np.sqrt(2.0 * d.fall_limit_mm / 9810.0) + 0.01
    assert place_teardrop(face, drip, gone) is None


def test10_every_eye_has_its_normal_meniscus_in_both_images(face):
    """The face's own lid meniscus (``lid_meniscus_mm``, default 0.25 mm) is on both eyes in
    both images of a pair, closed and outside skin and eye, its height the face's; a ``pool``
    tear on one side replaces that side's in the with-tear image only; 0 turns them off, and a
    height beyond the range is refused naming the key."""
    from fxgen.spec.face import LID_MENISCUS_MM, FaceSpec

    assert FaceSpec().lid_meniscus_mm == LID_MENISCUS_MM
    src = FrameSource(face, lid_meniscus_mm=LID_MENISCUS_MM)
    fr = src.at(0.5, tears=False)
    assert [name for name, _ in fr.lid_menisci(False)] == ["lid_meniscus_l", "lid_meniscus_r"]
    assert fr.lid_menisci(True) == fr.lid_menisci(False)  # no pool: the same in both
    for suffix, _, mesh in fr.menisci:
        _closed(mesh)
        v = np.asarray(mesh.vertices)
        assert penetration_depth(face.skin, v).max() <= MAX_TEAR_EMBED_MM
        assert penetration_depth(face.parts[f"eye_{suffix}.outer"].mesh, v).max() <= MAX_TEAR_EMBED_MM
    men = meniscus_mesh(face, "l", LID_MENISCUS_MM)
    mid = len(men.height_mm) // 2
    assert abs(men.height_mm[mid] - LID_MENISCUS_MM) < 0.02
    pooled = FrameSource(face, tears=[load_tear("pool_left")], lid_meniscus_mm=LID_MENISCUS_MM)
    w, o = pooled.at(0.5), pooled.at(0.5, tears=False)
    assert [n for n, _ in w.lid_menisci(True)] == ["lid_meniscus_r"]
    assert [n for n, _ in o.lid_menisci(False)] == ["lid_meniscus_l", "lid_meniscus_r"]
    assert any(name.startswith("pool") for name, _ in w.tears)
    assert FrameSource(face, lid_meniscus_mm=0.0).at(0.5).menisci == ()
    with pytest.raises(Exception, match="lid_meniscus_mm"):
        FaceSpec(lid_meniscus_mm=0.9)
