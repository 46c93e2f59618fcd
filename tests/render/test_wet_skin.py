"""Wet skin: which skin is under a water shell, the wet-skin BSDF's parts, the softbox light."""

import numpy as np
import pytest
import trimesh

from fxgen.constants import SKIN_IOR, WATER_IOR
from fxgen.errors import InputError
from render import materials
from render.submersion import submerged_weight


def _flat_skin(n=21, size=10.0):
    x, y = np.meshgrid(np.linspace(-size, size, n), np.linspace(-size, size, n))
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    return v


def test01_submerged_weight_is_one_inside_a_shell_and_zero_outside():
    skin = _flat_skin()
    # a slab whose base lies 0.05 mm under the skin, over |x| <= 3, |y| <= 5
    slab = trimesh.creation.box(extents=[6.0, 10.0, 0.3])
    slab.apply_translation([0.0, 0.0, 0.1])
    w = submerged_weight(skin, [("film", slab)])
    inside = (np.abs(skin[:, 0]) < 3) & (np.abs(skin[:, 1]) < 5)
    outside = (np.abs(skin[:, 0]) > 3) | (np.abs(skin[:, 1]) > 5)
    assert w.dtype == np.float32 and w.shape == (len(skin),)
    assert np.all(w[inside] == 1.0) and np.all(w[outside] == 0.0)
    # a drop floating in front of the skin covers none of it; no tears, no water
    drop = trimesh.creation.icosphere(2, radius=1.0)
    drop.apply_translation([0.0, 0.0, 2.0])
    assert not submerged_weight(skin, [("drop", drop)]).any()
    assert not submerged_weight(skin, []).any()


def test02_wet_skin_bsdf_dry_damp_and_under_water():
    tone = 0.35
    bsdf = materials.wet_skin_bsdf(tone)
    assert bsdf["weight"]["name"] == materials.SUBMERGED_ATTRIBUTE
    in_air, under = bsdf["bsdf_0"], bsdf["bsdf_1"]
    assert in_air["weight"]["name"] == materials.WETNESS_ATTRIBUTE
    assert in_air["bsdf_0"] == materials.skin_bsdf(tone)
    damp = in_air["bsdf_1"]
    # no constant darkening anywhere: damp skin's factor is the optics' (about 0.99)
    assert damp["base_color"]["value"] == pytest.approx(
        list(materials.skin_albedo(tone) * materials.damp_skin_factor(tone)))
    assert np.all(np.abs(materials.damp_skin_factor(tone) - 0.99) < 0.01)
    assert damp["specular"] == pytest.approx(((WATER_IOR - 1) / (WATER_IOR + 1)) ** 2 / 0.08)
    # under water the skin meets water: relative index 1.4 / 1.333, and more light leaves it
    m = SKIN_IOR / WATER_IOR
    assert under["specular"] == pytest.approx(((m - 1) / (m + 1)) ** 2 / 0.08)
    assert np.all(np.array(under["base_color"]["value"]) > 1.2 * materials.skin_albedo(tone))
    assert np.all(materials.immersed_skin_albedo(np.ones(3)) <= 0.98)


def test03_subsurface_skin_meets_water_under_a_shell():
    bsdf, medium = materials.skin_material(0.35, "subsurface", wet=True)
    assert bsdf["weight"]["name"] == materials.SUBMERGED_ATTRIBUTE
    assert bsdf["bsdf_1"]["ext_ior"] == pytest.approx(WATER_IOR)
    assert bsdf["bsdf_0"]["bsdf_0"]["ext_ior"] == 1.0 and medium["type"] == "homogeneous"


def test04_shape_specs_mark_the_skin_inside_a_tear():
    """A film over the stand-in head: the skin vertices under it (the patch's own vertices,
    its base 0.05 mm inside) are submerged, the rest not; the dry image has none."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from _stand_ins import egg, film

    from render import scene

    face = egg(4)
    centre = np.asarray(face.skin.vertices)[np.argmax(np.asarray(face.skin.vertices)[:, 2])]
    tear = film(face, centre, 10.0, top=0.2, bottom=0.05)
    n = len(face.skin.vertices)
    skin = scene.shape_specs(face, tears=[("f", tear)], wetness=np.zeros(n))[0]
    sub = skin.attributes[materials.SUBMERGED_ATTRIBUTE]
    d = np.linalg.norm(np.asarray(face.skin.vertices) - centre, axis=1)
    assert sub[d < 6.0].min() == 1.0 and sub[d > 14.0].max() == 0.0
    dry = scene.shape_specs(face, wetness=None, wet=True)[0]
    assert not dry.attributes[materials.SUBMERGED_ATTRIBUTE].any()


def test05_softbox_preset_reads_its_map_next_to_itself(tmp_path):
    """``scenes/lights/softbox_env.toml`` names ``softboxes.exr`` relative to its own folder,
    whatever folder the spec is in; a relative filename in a spec's own table is from the
    spec's folder; a map that is not HDR is refused."""
    from fxgen.spec import StimulusSpec, resolve, scenes_dir

    stim = resolve(StimulusSpec(lights={"preset": "softbox_env"}), base_dir=tmp_path)
    env = stim.lights.environment
    assert env.kind == "envmap"
    assert env.filename == str(scenes_dir() / "lights" / "softboxes.exr")
    assert len(stim.full["lights"]["environment"]["sha256"]) == 64
    (tmp_path / "mine.exr").write_bytes((scenes_dir() / "lights" / "softboxes.exr").read_bytes())
    own = resolve(StimulusSpec(lights={"preset": "softbox_env",
                                       "environment": {"filename": "mine.exr"}}), base_dir=tmp_path)
    assert own.lights.environment.filename == str(tmp_path / "mine.exr")
    (tmp_path / "fake.exr").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(32))
    with pytest.raises(InputError, match="fake.exr is not an OpenEXR or Radiance HDR image"):
        resolve(StimulusSpec(lights={"preset": "softbox_env", "environment": {"filename": "fake.exr"}}),
                base_dir=tmp_path)


def test06_softbox_map_is_small_hdr_and_oriented():
    """The bundled map: a few hundred KB at most, HDR (boxes far above the room), the key
    where the studio rig has it (Mitsuba's lat-long convention)."""
    import sys
    from pathlib import Path

    from fxgen.spec import scenes_dir
    from outputs.images import read_exr

    path = scenes_dir() / "lights" / "softboxes.exr"
    assert path.stat().st_size < 300_000
    chans, _ = read_exr(path)
    img = np.stack([chans[c] for c in "RGB"], axis=-1)
    assert img.shape == (256, 512, 3) and img.min() > 0 and img.max() > 50 * np.median(img)
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
    from make_softbox_env import SOFTBOXES, directions

    d = directions(512)
    key = np.array(SOFTBOXES[0][1]) / np.linalg.norm(SOFTBOXES[0][1])
    i, j = np.unravel_index(np.argmax(d @ key), d.shape[:2])
    assert img[i, j, 1] == pytest.approx(SOFTBOXES[0][4][1], rel=0.01)
