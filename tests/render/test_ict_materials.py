"""The scan-based head's materials: eye shells (clear cornea over a textured iris), teeth,
mucosa, the skin's regional complexion, and their export."""

import numpy as np
import pytest
from _stand_ins import stimulus

from fxgen.constants import CORNEA_IOR, LUMA_REC709
from fxgen.errors import InputError
from fxgen.face.model import PART_MATERIALS
from render import eyes, materials

LUMA = np.array(LUMA_REC709)


@pytest.fixture(scope="module")
def ict():
    from fxgen.face.ict import ict_head

    return ict_head(seed=3)


def test01_part_bsdf_knows_every_part_material_and_names_them_for_an_unknown_one():
    for material in PART_MATERIALS:
        bsdf = materials.part_bsdf(material)
        assert isinstance(bsdf, dict) and bsdf["type"]
    with pytest.raises(InputError) as err:
        materials.part_bsdf("enamel")
    assert all(m in str(err.value) for m in PART_MATERIALS)
    outer = materials.part_bsdf("eye_outer")  # without textures: the per-vertex fallback
    assert outer["type"] == "blendbsdf"
    assert outer["weight"] == {"type": "mesh_attribute", "name": materials.CORNEA_ATTRIBUTE}
    assert outer["bsdf_1"] == {"type": "dielectric", "int_ior": CORNEA_IOR, "ext_ior": 1.0}


def test02_cornea_weight_is_one_on_the_axis_and_zero_at_the_back(ict):
    w = eyes.cornea_weight(np.array([0.0, 3.0, 5.6, 7.0]), 5.6)
    assert w[0] == 1.0 and w[1] == 1.0 and 0.0 < w[2] < 1.0 and w[3] == 0.0
    assert np.all(np.diff(eyes.cornea_weight(np.linspace(0, 9, 50), 5.6)) <= 0)
    outer = ict.parts["eye_l.outer"].mesh.vertices
    frame = eyes.eye_frame_of(ict, "eye_l.outer")
    wv = eyes.cornea_weight_at(outer, frame)
    h = (outer - frame.centre) @ frame.axis
    assert wv[np.argmax(h)] == 1.0 and wv[np.argmin(h)] == 0.0
    assert np.all(wv[h < 0] == 0.0)
    x, y, _ = frame.local(outer)
    rho = np.hypot(x, y)  # a disc over the iris, not the whole ball
    assert np.all(wv[rho > frame.limbus_mm + 0.5] == 0.0)
    assert np.all(wv[(h > 0) & (rho < frame.limbus_mm - 0.5)] == 1.0)


@pytest.mark.slow
def test03_eye_frames_look_forward_and_uvs_map_the_front_linearly(ict):
    for side, sign in (("l", 1.0), ("r", -1.0)):
        frame = eyes.eye_frame_of(ict, f"eye_{side}.outer")
        assert frame.axis[2] > 0.97 and sign * frame.axis[0] > 0  # forward, a little outward
        assert eyes.LIMBUS_RANGE_MM[0] <= frame.limbus_mm <= eyes.LIMBUS_RANGE_MM[1]
        for shell in ("outer", "inner"):
            _, uv = eyes.part_textures(ict, f"eye_{side}.{shell}")
            v = ict.parts[f"eye_{side}.{shell}"].mesh.vertices
            assert uv.shape == (len(v), 2) and uv.min() >= 0 and uv.max() <= 1
            x, y, h = frame.local(v)
            front = (h > 0) & (np.hypot(x, y) < eyes.UV_FRONT_MM)
            k = eyes.UV_FRONT / eyes.UV_FRONT_MM
            assert np.allclose(uv[front], 0.5 + k * np.stack([x, y], 1)[front], atol=1e-5)


def test04_iris_texture_is_deterministic_by_seed_with_a_dark_pupil():
    a = eyes.iris_texture(5, size=128)
    assert np.array_equal(a, eyes.iris_texture(5, size=128))
    assert not np.array_equal(a, eyes.iris_texture(6, size=128))
    x, y, _ = eyes.texel_positions(128)
    rho = np.hypot(x, y)
    lum = a @ LUMA
    pupil = lum[rho < 0.8 * eyes.PUPIL_DIAMETER_MM / 2]
    iris = a[(rho > 2.5) & (rho < 4.5)]
    assert pupil.max() < 0.02
    assert 0.03 < (iris @ LUMA).mean() < 0.2
    assert iris[:, 0].mean() > 1.5 * iris[:, 2].mean()  # brown
    assert np.allclose(a[rho > 8.0], eyes.INNER_SCLERA, atol=1e-6)  # white beyond the iris
    assert (iris @ LUMA).std() > 0.1 * (iris @ LUMA).mean()  # a pattern, not a flat disc


def test05_mucosa_and_complexion_of_the_ict_skin(ict):
    from fxgen.face.appearance import complexion_densities, lip_density, mucosa_density

    m = mucosa_density(ict)
    assert m is mucosa_density(ict) and m.shape == (len(ict.skin.vertices),)
    assert m.min() >= 0 and m.max() <= 1
    assert m[11300:13294].mean() > 0.5 and m[:9409].max() == 0.0  # socket, not the face
    comp = complexion_densities(ict)
    albedo = materials.skin_albedo_map(ict.skin_tone, lip=lip_density(ict), complexion=comp,
                                       mucosa=m)
    lum = albedo @ LUMA
    face = np.zeros(len(lum), bool)
    face[:9409] = True
    assert lum[m > 0.9].mean() < 0.5 * lum[face].mean()  # the mouth socket is dark
    redness = albedo[:, 0] / albedo[:, 1]
    plain = face & (sum(comp.values()) < 0.01)
    assert redness[comp["cheek"] > 0.8].mean() > 1.05 * redness[plain].mean()
    assert lum[comp["periorbital"] > 0.8].mean() < lum[plain].mean()
    assert set(comp) | {"scalp"} == set(materials.COMPLEXION_TINTS)
    # under the scalp hair the skin is darkened toward the hair's brown, the face is not
    from fxgen.face.hair import scalp_vertex_density

    scalp = scalp_vertex_density(ict)
    crown = np.argmax(ict.skin.vertices[:, 1])
    assert scalp[crown] == 1.0 and scalp[face].mean() < 0.2
    tinted = materials.skin_albedo_map(ict.skin_tone, complexion={**comp, "scalp": scalp}) @ LUMA
    assert tinted[crown] < 0.4 * lum[crown] and tinted[np.argmax(ict.skin.vertices[:, 2])] == lum[
        np.argmax(ict.skin.vertices[:, 2])]


def test06_other_faces_keep_their_look():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "fxgen"))
    from _tear_faces import ellipsoid_head

    from fxgen.face.appearance import complexion_densities, mucosa_density

    face = ellipsoid_head(4)
    assert complexion_densities(face) is None and mucosa_density(face) is None


@pytest.mark.slow
def test07_shape_specs_of_the_ict_head(ict):
    from render.scene import shape_specs

    specs = {s.name: s for s in shape_specs(ict)}
    for name, part in ict.parts.items():
        assert (name in specs) == (part.material not in materials.UNRENDERED_PART_MATERIALS)
    outer, inner = specs["eye_l.outer"], specs["eye_l.inner"]
    assert outer.uv is not None and inner.uv is not None
    assert outer.bsdf["weight"]["type"] == "bitmap" and outer.bsdf["weight"]["raw"]
    assert inner.bsdf["reflectance"]["type"] == "bitmap"
    assert specs["teeth"].uv is None and specs["teeth"].bsdf["type"] == "principled"
    assert specs["skin"].attributes[materials.ALBEDO_ATTRIBUTE].shape == (len(ict.skin.vertices), 3)


def _eye_on_axis(ict, res=64, spp=16):
    """The left eye seen straight down its axis (so the pupil is the image centre), about
    26 mm across."""
    from render.pair import render_image
    from render.scene import build_shapes, load_scene, scene_dict, shape_specs

    frame = eyes.eye_frame_of(ict, "eye_l.outer")
    stim = stimulus(ict, render={"preset": "preview", "resolution": [res, res], "spp": spp})
    cam = stim.camera.model_copy(update={
        "origin": tuple(frame.centre + 300.0 * frame.axis),
        "target": tuple(frame.centre + 16.0 * frame.axis), "up": (0.0, 1.0, 0.0),
        "fov_deg": 5.0})
    specs = shape_specs(ict)
    sc = load_scene(scene_dict(cam, stim.lights, stim.settings, build_shapes(specs)))
    mm_per_px = 2 * 284.0 * np.tan(np.radians(2.5)) / res
    return render_image(sc, stim.settings)[0], mm_per_px, frame, specs, stim, cam


@pytest.mark.render
@pytest.mark.slow
def test08_the_eye_renders_a_dark_pupil_a_brown_iris_and_an_opaque_sclera(ict, variant):
    img, mm, frame, *_ = _eye_on_axis(ict)
    assert np.isfinite(img).all()
    n = img.shape[0]
    yy, xx = np.mgrid[:n, :n]
    r = np.hypot(xx - (n - 1) / 2, yy - (n - 1) / 2) * mm
    lum = img[..., :3] @ LUMA
    pupil = lum[r < 1.0].mean()
    iris_rgb = img[..., :3][(r > 2.8) & (r < 4.5)].mean(axis=0)
    sclera = lum[(r > frame.limbus_mm + 1.5) & (r < frame.limbus_mm + 3.0)
                 & (np.abs(yy - n / 2) < 4)]  # left and right of the iris, between the lids
    assert pupil < 0.6 * (LUMA @ iris_rgb), (pupil, iris_rgb)
    assert iris_rgb[0] > 1.3 * iris_rgb[2]  # brown, seen through the cornea
    assert np.median(sclera) > 2.0 * (LUMA @ iris_rgb), (np.median(sclera), iris_rgb)


@pytest.mark.render
@pytest.mark.slow
def test09_export_writes_the_eye_textures_beside_the_scene(ict, variant, tmp_path):
    import mitsuba as mi

    from render.export import scene_files
    from render.scene import scene_dict

    _, _, _, specs, stim, cam = _eye_on_axis(ict, res=16, spp=1)
    keep = [s for s in specs if s.key in ("part_eye_l_outer", "part_eye_l_inner")]
    files, _ = scene_files(scene_dict(cam, stim.lights, stim.settings, {}), keep)
    textures = sorted(k for k in files if k.startswith("textures/"))
    assert textures == ["textures/part_eye_l_inner_reflectance.exr",
                        "textures/part_eye_l_outer_bsdf_0_base_color.exr",
                        "textures/part_eye_l_outer_weight.exr"]
    xml = files["scene.xml"].decode()
    assert all(t in xml for t in textures)
    for rel, data in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(data)
    sc = mi.load_file(str(tmp_path / "scene.xml"))
    assert all(s.has_vertex_texcoords() for s in sc.shapes())
    tex = mi.Bitmap(str(tmp_path / textures[0]))
    assert np.array_equal(np.array(tex), keep[1].bsdf["reflectance"]["data"])


def _eye_shells(model, w, side):
    """The outer and inner shell (vertices, faces) of one eye of identity weights ``w``, straight
    from the model's modes (no head built)."""
    from fxgen.face.ict import PARTS

    out = []
    for shell in ("outer", "inner"):
        v0, v1, t0, t1 = model.parts[PARTS[f"eye_{side}.{shell}"][0]]
        V = model.neutral[v0:v1] + np.tensordot(w, model.identity[:, v0:v1], axes=1)
        out.append((V, model.triangles[t0:t1] - v0))
    return out


@pytest.mark.slow
def test11_every_identity_looks_forward_with_its_iris_under_the_clear_cornea():
    """Over 128 identities: the eye's axis looks forward, the eye's front-most point (what a
    frontal camera sees first) is clear cornea, and the inner shell straight ahead of the eye's
    centre maps into the painted iris, well inside the limbus. Seeds 0, 2 and 4 once had the axis turned to the back of the eyeball: white eyes."""
    from fxgen.face.ict import identity_weights, load_model

    model = load_model()
    uv_per_mm = eyes.UV_FRONT / eyes.UV_FRONT_MM
    bad = []
    for seed in range(128):
        w = identity_weights(seed)
        for side in ("l", "r"):
            (Vo, _), (Vi, Fi) = _eye_shells(model, w, side)
            frame = eyes.eye_frame(Vo, Vi, Fi)
            front_o = Vo[np.argmax(Vo[:, 2])]
            # the inner shell's vertex on the line of sight of a frontal camera through the eye
            ahead = Vi[:, 2] > frame.centre[2]
            off = np.hypot(*(Vi[:, :2] - frame.centre[:2]).T)
            front_i = Vi[np.argmin(np.where(ahead, off, np.inf))]
            uv = eyes.eye_uv(front_i[None], frame)[0]
            ok = (frame.axis[2] > 0.97
                  and eyes.cornea_weight_at(front_o[None], frame)[0] == 1.0
                  and np.hypot(*(uv - 0.5)) < uv_per_mm * (frame.limbus_mm - 1.0))
            if not ok:
                bad.append((seed, side))
    assert bad == []
