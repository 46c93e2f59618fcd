"""Tests of dripping teardrops (Lin & Cheng §4.1) and tear specs."""

from __future__ import annotations

import numpy as np
import pytest

from _tear_faces import ellipsoid_head
from fxgen.errors import InputError, MissingLandmarkError
from fxgen.spec.tear import DripTear, load_tear, tear_from_dict
from fxgen.tears import drip_state, place_teardrop, tears_at, teardrop
from fxgen.proximity import SkinPatch
from fxgen.tears.teardrop import GRAVITY_MM_S2

ALPHA, BETA, LAM = 3.6, 4.0, 0.5


@pytest.fixture(scope="module")
def head():
    face = ellipsoid_head(5)
    return face, SkinPatch(face.skin.vertices, face.skin.faces)


@pytest.mark.parametrize("t", [0.4, 1.0, 1.7, 3.0])
def test01_closed_drop_with_the_papers_sizes(t):
    m = teardrop(t, alpha=ALPHA, beta=BETA, lam=LAM, resolution=(24, 32))
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume > 0  # outward-facing
    assert m.area_faces.min() > 0  # no degenerate triangles at the poles
    assert len(m.vertices) == 2 + 23 * 32 and len(m.faces) == 2 * 23 * 32
    z = m.vertices[:, 2]
    r = np.hypot(m.vertices[:, 0], m.vertices[:, 1])
    np.testing.assert_allclose(np.ptp(z), BETA * t, rtol=1e-12)  # length beta t
    np.testing.assert_allclose(z.min(), LAM * t, rtol=1e-12)  # travel lam t
    np.testing.assert_allclose(r.max(), ALPHA / (2 * t), rtol=1e-12)  # widest radius
    # the widest ring sits where u = pi/4: z = beta t / sqrt(2) + lam t
    np.testing.assert_allclose(z[np.argmax(r)], BETA * t / np.sqrt(2) + LAM * t, rtol=1e-12)
    exact = 2 * np.pi * ALPHA**2 * BETA / (15 * t)  # integral of pi r^2 dz
    assert abs(m.volume - exact) / exact < 0.02


def test02_shape_changes_with_t():
    a = teardrop(1.0, alpha=ALPHA, beta=BETA, lam=LAM)
    b = teardrop(2.0, alpha=ALPHA, beta=BETA, lam=LAM)
    assert np.ptp(b.vertices[:, 2]) > np.ptp(a.vertices[:, 2])
    assert np.abs(b.vertices[:, 0]).max() < np.abs(a.vertices[:, 0]).max()


@pytest.mark.parametrize("t", [0.0, -1.0, float("nan")])
def test03_t_must_be_positive(t):
    with pytest.raises(InputError, match="t > 0"):
        teardrop(t, alpha=ALPHA, beta=BETA, lam=LAM)


def test04_bad_resolution_and_sizes():
    with pytest.raises(InputError, match="resolution"):
        teardrop(1.0, alpha=ALPHA, beta=BETA, lam=LAM, resolution=(7, 16))
    with pytest.raises(InputError, match="alpha"):
        teardrop(1.0, alpha=0.0, beta=BETA, lam=LAM)


def test05_hangs_clear_of_the_skin_pointing_down(head):
    face, skin = head
    spec = load_tear("drip_left")
    d = spec.drop
    for time in np.linspace(0.0, d.detach_after_s, 5):
        st = drip_state(face, spec, time)
        m = place_teardrop(face, spec, time)
        assert st.attached and m.is_watertight and m.volume > 0
        assert skin.signed_distance(m.vertices).min() >= d.clearance_mm - 1e-3
        y = m.vertices[:, 1]
        t = st.t
        np.testing.assert_allclose(y.max(), st.hang_point[1] - d.lam * t, atol=1e-9)  # neck up
        np.testing.assert_allclose(np.ptp(y), d.beta * t, atol=1e-9)  # falls along -y
    first = drip_state(face, spec, 0.0).hang_point
    last = drip_state(face, spec, d.detach_after_s).hang_point
    np.testing.assert_allclose(first, last)  # the same hang point every frame


def test06_falls_freely_after_detaching(head):
    face, skin = head
    spec = load_tear("drip_chin")
    d = spec.drop
    det = spec.timing.onset + d.detach_after_s
    for tau in (0.05, 0.1, 0.15):
        st = drip_state(face, spec, det + tau)
        m = place_teardrop(face, spec, det + tau)
        assert not st.attached
        np.testing.assert_allclose(st.fall_mm, 0.5 * GRAVITY_MM_S2 * tau**2)
        np.testing.assert_allclose(
            m.vertices[:, 1].max(), st.hang_point[1] - d.lam * st.t - st.fall_mm, atol=1e-9
        )
        assert skin.signed_distance(m.vertices).min() > 0
    assert place_teardrop(face, spec, det + 1.0) is None  # fell out of the picture
    assert place_teardrop(face, spec.model_copy(update={"timing": spec.timing.model_copy(update={"onset": 1.0})}), 0.5) is None
    names = [n for n, _ in tears_at(face, [spec, load_tear("drip_left")], 0.1)[0]]
    assert names == ["drip_chin", "drip_left"]


def test07_missing_anchor(head):
    face = ellipsoid_head(5, drop=("lower_eyelid_l",))
    with pytest.raises(MissingLandmarkError, match="lower_eyelid_l"):
        place_teardrop(face, load_tear("drip_left"), 0.0)


def test08_spec_errors_name_the_key(tmp_path):
    with pytest.raises(InputError, match="timing.t0"):
        tear_from_dict({"kind": "drip", "timing": {"t0": 0.0}})
    with pytest.raises(InputError, match="drop.alpha"):
        tear_from_dict({"kind": "drip", "drop": {"alpha": -1}})
    with pytest.raises(InputError, match="'colour'.*unknown key"):
        tear_from_dict({"kind": "drip", "colour": "blue"})
    bad = tmp_path / "bad.toml"
    bad.write_text('kind = "drip"\n[drop]\nresolution = [7, 16]\n')
    with pytest.raises(InputError, match="bad.toml.*resolution"):
        load_tear(bad)
    with pytest.raises(InputError, match="unknown tear preset 'nope'.*drip_left"):
        load_tear("nope")
    assert DripTear(kind="drip").timing.t0 > 0  # a drip's default t0 makes the formula valid


def test09_scenes_dir_override(tmp_path, monkeypatch):
    (tmp_path / "tears").mkdir()
    (tmp_path / "tears" / "mine.toml").write_text('kind = "drip"\nname = "mine"\n')
    monkeypatch.setenv("FXGEN_SCENES_DIR", str(tmp_path))
    assert load_tear("mine").label == "mine"


def test10_hang_point_found_once_per_face_and_anew_for_a_moved_face(head, monkeypatch):
    """The clearance search runs once per face however many frames use it; a face with moved
    skin gets its own search, whose answer equals a search on a fresh copy."""
    import importlib

    td = importlib.import_module("fxgen.tears.teardrop")  # fxgen.tears.teardrop is also a function
    face, _ = head
    spec = load_tear("drip_left")
    calls = []
    real = td._hang_point
    monkeypatch.setattr(td, "_hang_point", lambda f, s: calls.append(f) or real(f, s))
    first = [drip_state(face, spec, t).hang_point for t in (0.0, 0.1, 0.2)]
    assert len(calls) <= 1
    v = np.asarray(face.skin.vertices)
    moved = face.with_skin_vertices(v + [0.0, 0.0, 1.0])
    again = drip_state(moved, spec, 0.1).hang_point
    assert calls[-1] is moved
    assert not np.allclose(again, first[0])  # searched on the moved skin (landmarks stay put)
    fresh = face.with_skin_vertices(v)
    assert np.array_equal(drip_state(fresh, spec, 0.1).hang_point, first[1])
