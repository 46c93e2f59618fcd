"""Skin relief (pores and fine lines over cylindrical texture coordinates), redness as face
parameters, the caruncle and the sclera's vessels: pure checks, no rendering."""

import numpy as np
import pytest

from fxgen.errors import InputError
from fxgen.face import appearance, relief
from fxgen.spec.face import REDNESS_REGIONS, FaceSpec, resolve_face


@pytest.fixture(scope="module")
def ict():
    from fxgen.face.ict import ict_head

    return ict_head(seed=3)


@pytest.fixture(scope="module")
def red_ict():
    from fxgen.face.ict import ict_head

    return ict_head(seed=3, redness={"eyes": 0.8, "nose": 0.6, "cheeks": 0.5, "sclera": 0.6})


def test01_relief_texture_is_deterministic_by_seed_and_tiles():
    a, b = relief.relief_height(5, size=256), relief.relief_height(5, size=256)
    assert np.array_equal(a, b) and not np.array_equal(a, relief.relief_height(6, size=256))
    assert abs(a.mean()) < 1e-12 and a.min() < -0.01  # pits, in mm
    # no seam: the step across the tile's edge is like any other step
    inner = np.abs(np.diff(a, axis=0)).mean()
    across = np.abs(a[0] - a[-1]).mean()
    assert across < 2.0 * inner
    inner_c = np.abs(np.diff(a, axis=1)).mean()
    assert np.abs(a[:, 0] - a[:, -1]).mean() < 2.0 * inner_c


def test02_normal_map_is_unit_length_with_mean_normal_up():
    n = relief.relief_normal_map(3, size=256)
    assert n.shape == (256, 256, 3) and n.dtype == np.float32
    assert np.allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)
    mean = n.reshape(-1, 3).mean(axis=0)
    assert np.allclose(mean / np.linalg.norm(mean), (0.0, 0.0, 1.0), atol=1e-3)
    assert (n[..., 2] > 0.5).all()  # no wild slopes
    flat = relief.relief_normal_map(3, 0.0, size=64)
    assert np.array_equal(flat, np.tile(np.float32([0, 0, 1]), (64, 64, 1)))
    stronger = relief.relief_normal_map(3, 2.0, size=256)
    assert stronger[..., 2].mean() < n[..., 2].mean()


def test03_skin_uv_is_finite_and_continuous_over_the_face(ict):
    uv = relief.skin_uv(ict)
    assert uv is relief.skin_uv(ict) and uv.shape == (len(ict.skin.vertices), 2)
    assert np.isfinite(uv).all()
    v, f = ict.skin.vertices, ict.skin.faces
    z0 = relief._axis(ict)[1]
    tex_mm = uv.astype(float) * relief.RELIEF_TILE_MM
    # the face as seen: near the nose tip, facing the front, not the sockets' mucosa
    seen = ((np.linalg.norm(v - ict.landmarks["nose_tip"], axis=1) < 70.0)
            & (ict.skin.vertex_normals[:, 2] > 0.3) & (appearance.mucosa_density(ict) == 0))
    front = seen[f].all(axis=1)
    d3 = np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1)
    duv = np.linalg.norm(tex_mm[f[:, 1]] - tex_mm[f[:, 0]], axis=1)
    # no jumps on the face (the cut would be a jump of 2 pi R0, over 400 mm)
    assert duv[front].max() < 15.0 and np.median(duv[front] / d3[front]) < 1.2
    span = np.ptp(tex_mm[f, 0], axis=1)
    cut = span > 100.0
    assert cut.any() and not (cut & front).any()  # the cut runs down the back of the head
    assert v[f[cut], 2].mean(axis=1).max() < z0 + 10.0
    q = relief.uv_quality(ict)
    eyes = np.linalg.norm(v - ict.landmarks["lower_eyelid_l"], axis=1) < 15.0
    assert q[eyes & seen].mean() > 0.85  # where the close-up looks, the map is near isometric
    smax, smin = relief.uv_stretch(ict)
    tri_eyes = eyes[f].all(axis=1)
    assert np.median(smax[tri_eyes]) < 1.3 and np.median(smin[tri_eyes]) > 0.75


def test04_relief_strength_defaults_and_other_faces(ict):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from _tear_faces import ellipsoid_head

    assert relief.skin_relief_strength(ict) == relief.DEFAULT_SKIN_RELIEF
    other = ellipsoid_head(4)
    assert relief.skin_relief_strength(other) == 0.0 and relief.skin_normal_map(other) is None
    asked = relief.with_skin_relief(other, 0.5)
    assert relief.skin_relief_strength(asked) == 0.5
    n = relief.skin_normal_map(ict)
    assert n is relief.skin_normal_map(ict)  # once per face
    with pytest.raises(InputError, match=r"skin_relief = 9 is outside its range \[0, 4\]"):
        relief.check_skin_relief(9)


def test05_redness_in_the_face_spec_and_its_record():
    spec = FaceSpec(redness={"eyes": 0.8, "sclera": 0.6})
    rec = resolve_face(spec, ".", "s.toml")[1]
    assert rec["redness"] == {"eyes": 0.8, "nose": 0.0, "cheeks": 0.0, "sclera": 0.6}
    assert resolve_face(FaceSpec(), ".", "s.toml")[1]["redness"] == dict.fromkeys(REDNESS_REGIONS, 0.0)
    with pytest.raises(ValueError, match=r"redness\.eyes = 1\.5 is outside its range \[0, 1\]"):
        FaceSpec(redness={"eyes": 1.5})
    with pytest.raises(ValueError, match=r"redness\.nose = -0\.1 is outside its range"):
        FaceSpec(redness={"nose": -0.1})
    with pytest.raises(ValueError, match="redness acts through the ICT head"):
        FaceSpec(model="procedural", redness={"cheeks": 0.2})
    with pytest.raises(ValueError):
        FaceSpec(redness={"lips": 0.2})
    # the procedural head's record is as before unless relief is asked for
    rec = resolve_face(FaceSpec(model="procedural"), ".", "s.toml")[1]
    assert "redness" not in rec and "skin_relief" not in rec
    assert resolve_face(FaceSpec(model="procedural", skin_relief=0.5), ".", "s")[1]["skin_relief"] == 0.5
    with pytest.raises(InputError, match=r"redness\.sclera = 2 is outside its range \[0, 1\]"):
        relief.check_redness({"sclera": 2})


def test06_build_face_carries_redness(red_ict):
    from fxgen.frames import build_face

    face = build_face(FaceSpec(seed=3, redness={"cheeks": 0.25}, hair=[]))
    assert face.params["redness"]["cheeks"] == 0.25 and face.params["skin_relief"] == 1.0
    assert appearance.redness_amounts(red_ict)["eyes"] == 0.8


@pytest.mark.slow
def test07_redness_reddens_where_it_should_and_nowhere_else(ict, red_ict):
    from render import materials

    dens = appearance.redness_densities(ict)
    assert dens is appearance.redness_densities(ict)
    v = ict.skin.vertices
    forehead = np.linalg.norm(v - ict.landmarks["forehead_center"], axis=1) < 12.0
    assert all(d[forehead].max() == 0.0 for d in (dens["eyes"], dens["nose"])) \
        and dens["cheeks"][forehead].max() < 1e-3
    near_eye = np.linalg.norm(v - ict.landmarks["lower_eyelid_l"], axis=1) < 4.0
    assert np.median(dens["eyes"][near_eye]) >= 0.55

    def albedo(face):
        amounts = appearance.redness_amounts(face)
        factor = (materials.redness_factor(appearance.redness_densities(face), amounts)
                  if any(amounts.values()) else None)
        return materials.skin_albedo_map(face.skin_tone, lip=appearance.lip_density(face),
                                         complexion=appearance.complexion_densities(face),
                                         mucosa=appearance.mucosa_density(face),
                                         redness=factor, caruncle=appearance.caruncle_density(face))

    plain, red = albedo(ict), albedo(red_ict)
    rg = lambda a: a[:, 0] / a[:, 1]
    assert rg(red)[near_eye].mean() > 1.15 * rg(plain)[near_eye].mean()
    nose = np.linalg.norm(v - ict.landmarks["nose_tip"], axis=1) < 3.0
    assert rg(red)[nose].mean() > 1.1 * rg(plain)[nose].mean()
    assert np.array_equal(red[forehead], plain[forehead])  # not on the forehead, to the bit
    assert (red[:, 0] >= 0.97 * plain[:, 0]).all()  # the red channel is nearly untouched


def test08_redness_zero_is_the_same_albedo_as_without_it(ict):
    from fxgen.face.ict import ict_head
    from render import materials

    zero = ict_head(seed=3, redness=dict.fromkeys(REDNESS_REGIONS, 0.0))
    assert materials.redness_factor(appearance.redness_densities(zero),
                                    appearance.redness_amounts(zero)) is None
    comp = appearance.complexion_densities(ict)
    a = materials.skin_albedo_map(ict.skin_tone, lip=appearance.lip_density(ict), complexion=comp)
    b = materials.skin_albedo_map(ict.skin_tone, lip=appearance.lip_density(ict), complexion=comp,
                                  redness=None, caruncle=None)
    assert np.array_equal(a, b)


def test09_sclera_redness_and_vessels():
    from render import eyes

    base = eyes.sclera_texture(11, size=256)
    assert np.array_equal(base, eyes.sclera_texture(11, size=256, redness=0.0))
    assert not np.array_equal(base, eyes.sclera_texture(12, size=256))
    v0 = eyes.sclera_vessels(11, 0.0, size=256)
    v1 = eyes.sclera_vessels(11, 1.0, size=256)
    assert 0.0 < np.percentile(v0[v0 > 0.01], 99) <= 0.32 and v0.max() < 0.5  # faint at 0
    assert v1.sum() > 4.0 * v0.sum() and v1.max() > 0.5
    red = eyes.sclera_texture(11, size=256, redness=0.6)
    x, y, front = eyes.texel_positions(256)
    white = front & (np.hypot(x, y) > eyes.DEFAULT_LIMBUS_MM + 1.0) & (np.hypot(x, y) < 7.5)
    rg = lambda t: (t[..., 0] / t[..., 1])[white].mean()
    assert rg(red) > 1.04 * rg(base)
    cornea = np.hypot(x, y) < 2.0  # under the clear cornea nothing changes
    assert np.array_equal(red[cornea], base[cornea])


def test10_caruncle_at_the_inner_corners_only(ict):
    c = appearance.caruncle_density(ict)
    v = ict.skin.vertices
    assert c.max() > 0.5
    for s in ("l", "r"):
        inner = ict.landmarks[f"eye_inner_corner_{s}"]
        outer = ict.landmarks[f"eye_outer_corner_{s}"]
        hot = (c > 0.3) & (np.sign(v[:, 0]) == np.sign(inner[0]))
        assert hot.any()
        assert np.linalg.norm(v[hot] - inner, axis=1).max() < 5.0
        assert np.linalg.norm(v[hot] - outer, axis=1).min() > 15.0
    assert appearance.relief_density(ict)[c > 0.5].max() < 0.5  # moist, no pores


def test11_bad_redness_in_a_spec_file_exits_2(tmp_path, capsys):
    from cli.main import main

    spec = tmp_path / "stim.toml"
    spec.write_text("[face]\nredness = { eyes = 1.4 }\n")
    assert main(["render", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "face.redness.eyes" in err and "outside its range [0, 1]" in err
    spec.write_text("[face]\nredness = { sclera = -0.5 }\n")
    assert main(["render", str(spec), "--out", str(tmp_path / "out")]) == 2
    assert "redness.sclera = -0.5" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
