"""Equal BSDFs and bitmaps loaded once per scene (render/mesh_adapter.py: PluginCache), and the
shadow-ray cuts (render/integrator.py: SHADOW_CUTS): fewer objects, the same image to the bit."""

import numpy as np
import pytest
from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, stimulus, write_mesh

from render import materials
from render.split import parts

WET = (materials.WETNESS_ATTRIBUTE, materials.SUBMERGED_ATTRIBUTE)


def _registry_id(bsdf) -> int:
    import drjit as dr
    import mitsuba as mi

    return int(dr.reinterpret_array(mi.UInt32, mi.BSDFPtr(bsdf))[0])


def _nodes(node: dict) -> int:
    """Objects a BSDF dict loads without sharing: itself, its nested BSDFs and bitmaps."""
    return 1 + sum(_nodes(v) for k, v in node.items() if isinstance(v, dict) and (
        k.startswith("bsdf") or v.get("type") == "bitmap"))


def test01_equal_spellings_share_one_object_and_others_do_not(variant):
    from render.mesh_adapter import PluginCache, to_mitsuba

    cache = PluginCache()
    skin = materials.skin_bsdf(0.35)
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    f = np.array([[0, 1, 2]])
    a = to_mitsuba("a", v, f, skin, plugins=cache)
    b = to_mitsuba("b", v, f, dict(skin), plugins=cache)  # an equal dict, not the same one
    c = to_mitsuba("c", v, f, materials.skin_bsdf(0.5), plugins=cache)
    assert _registry_id(a.bsdf()) == _registry_id(b.bsdf()) != _registry_id(c.bsdf())
    # bitmaps by their pixels: equal arrays share, one changed pixel does not
    img = np.full((4, 4, 3), 0.5, np.float32)
    other = img.copy()
    other[0, 0, 0] = 0.25
    d = to_mitsuba("d", v, f, materials.skin_relief_bsdf(skin, img), plugins=cache)
    e = to_mitsuba("e", v, f, materials.skin_relief_bsdf(skin, img.copy()), plugins=cache)
    g = to_mitsuba("g", v, f, materials.skin_relief_bsdf(skin, other), plugins=cache)
    assert _registry_id(d.bsdf()) == _registry_id(e.bsdf()) != _registry_id(g.bsdf())
    # without sharing every mesh has its own
    alone = PluginCache(share=False)
    h = to_mitsuba("h", v, f, skin, plugins=alone)
    k = to_mitsuba("k", v, f, skin, plugins=alone)
    assert _registry_id(h.bsdf()) != _registry_id(k.bsdf())


def test02_the_skin_parts_load_each_distinct_subtree_once(variant):
    """The scan-based head's skin tree cut in parts: one cache loads each distinct BSDF and
    bitmap once, fewer than the parts' trees hold (the dry skin's leaf is in most of them)."""
    from render.mesh_adapter import PluginCache

    wet = materials.wet_skin_bsdf(0.35)
    tree = materials.moist_caruncle_bsdf(materials.skin_relief_bsdf(
        wet, np.tile([0.5, 0.5, 1.0], (4, 4, 1)).astype(np.float32)))
    n = 12
    faces = np.arange(3 * n).reshape(n, 3)
    rng = np.random.default_rng(4)
    attrs = {name: np.repeat(rng.choice([0.0, 1.0, 0.5], size=n), 3)  # one value a triangle
             for name in (materials.CARUNCLE_ATTRIBUTE, materials.RELIEF_ATTRIBUTE)}
    attrs.update({name: np.zeros(3 * n) for name in WET})
    ps = parts(tree, faces, attrs, whole=WET)
    assert len(ps) >= 4
    cache = PluginCache()
    for p in ps:
        cache.load(p.bsdf)
    total = sum(_nodes(p.bsdf) for p in ps)
    assert cache.loaded < total
    # loading them again makes nothing new
    before = cache.loaded
    for p in ps:
        cache.load({**p.bsdf})
    assert cache.loaded == before


@pytest.mark.parametrize("cut", ["share_plugins", "shadow_cuts"])
@pytest.mark.slow
def test03_the_cuts_leave_every_bit(cut, tmp_path, variant, monkeypatch):
    """The split skin of the egg with a drop in front, with and without sharing equal BSDFs
    and with and without the shadow-ray cuts: the same image to the bit."""
    import render.integrator as ti
    import render.scene as rs
    from fxgen.frames import FrameSource
    from render.pair import Renderer

    face = egg(4)
    a = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "a.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "a", "path": a},),
                    camera=CLOSE_CAMERA,
                    render={"resolution": [40, 40], "spp": 9, "integrator": "tearpath"})
    fr = FrameSource.for_stimulus(stim, face).at(0.0)
    module, name = {"share_plugins": (rs, "SHARE_PLUGINS"),
                    "shadow_cuts": (ti, "SHADOW_CUTS")}[cut]
    out = {}
    for on in (True, False):
        monkeypatch.setattr(module, name, on)
        out[on] = Renderer(stim).render(fr, with_tear=True)
    assert np.isfinite(out[True].pixels).all() and out[True].pixels[..., :3].max() > 0.05
    for key in ("pixels", "tear_mask", "depth", "normal"):
        assert np.array_equal(getattr(out[True], key), getattr(out[False], key)), key
