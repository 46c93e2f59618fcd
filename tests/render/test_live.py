"""One scene brought to each image in place (render/live.py) gives the bits of a fresh load; the
tear mask, depth and normals from the render equal the second pass's; pixels whose film sums
two threads add are settled; face-derived values kept on disk come back bit for bit."""

import hashlib
import json
from dataclasses import replace

import numpy as np
import pytest
from _stand_ins import CLOSE_CAMERA, drop, drop_in_front, egg, stimulus, write_mesh

from fxgen.frames import Frame


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _timeless(rows):
    return [{k: v for k, v in r.items() if k != "render_seconds"} for r in rows]


STUDY = """
name = "live"
description = "in place against fresh"
[base]
camera = {{ preset = "eye_closeup_l" }}
render = {{ preset = "stimulus", resolution = [{res}, {res}], spp = {spp} }}
[factors]
faces = [ {{ seed = 3, skin_tone = 0.35, hair = ["brows", "lashes"] }} ]
expressions = [ [], ["sad"] ]
tears = [ ["shed_left"], ["drip_left"] ]
times = [0.3, 0.45]
"""


@pytest.mark.slow
def test01_a_study_in_place_gives_the_files_of_fresh_scenes(tmp_path, variant):
    """The scan-based head (blendshapes move skin and parts, hair rides on the skin), neutral
    and sad, a shedding tear (its mesh grows) and a drop: every image, mask and manifest row
    the same to the bit whether one scene per layout is updated in place or every image loads
    its own."""
    from cli.jobs import run_study

    path = tmp_path / "live.toml"
    path.write_text(STUDY.format(res=32, spp=4))
    runs = {}
    for mode in ("inplace", "fresh"):
        info = run_study(path, tmp_path / mode, scenes=mode)
        runs[mode] = (info, json.loads((tmp_path / mode / "manifest.json").read_text()))
    (live, m_live), (fresh, m_fresh) = runs["inplace"], runs["fresh"]
    assert live["images"] == fresh["images"] == 11 and live["pairs"] == 8
    # Without-tear images first (one layout), then each tear's: three loads, the rest in place.
    assert live["scene_loads"] == 3 and live["scene_updates"] == 8
    assert fresh["scene_loads"] == 11 and fresh["scene_updates"] == 0
    assert _timeless(m_live["images"]) == _timeless(m_fresh["images"])
    assert m_live["pairs"] == m_fresh["pairs"]
    files = sorted(p.name for p in (tmp_path / "inplace" / "stimuli").iterdir())
    assert files == sorted(p.name for p in (tmp_path / "fresh" / "stimuli").iterdir())
    for name in files:
        assert _sha(tmp_path / "inplace" / "stimuli" / name) == \
            _sha(tmp_path / "fresh" / "stimuli" / name), name
    assert (tmp_path / "inplace" / "pairs.csv").read_text() == \
        (tmp_path / "fresh" / "pairs.csv").read_text()
    # The manifest lists images in the study's order (by stimulus, time: with, without).
    first = m_live["images"][:2]
    assert [r["tear"] for r in first] == ["with", "without"]


def _drops_stimulus(tmp_path, face, spp, res=48, **extra):
    a = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "a.ply")
    b = write_mesh(drop_in_front(face, -12.0, -4.0, radius=3.0), tmp_path / "b.ply")
    return stimulus(face, tears=({"kind": "mesh", "name": "a", "path": a},
                                 {"kind": "mesh", "name": "b", "path": b}),
                    camera=CLOSE_CAMERA, render={"resolution": [res, res], "spp": spp}, **extra)


@pytest.mark.parametrize("spp", [1, 4, 9, 36])
@pytest.mark.slow
def test02_mask_depth_and_normals_from_the_render_equal_the_second_pass(tmp_path, variant, spp):
    """``primaryaov`` traces the mask's cells in the render (each sample 16 / spp of them, or
    one cell in some samples); the mask, depth and normals are the separate pass's to the bit,
    and so is every pixel of the image the film adds up in one thread."""
    from fxgen.frames import FrameSource
    from fxgen.spec.scene import MASK_SUBPIXELS
    from render.film import straddling
    from render.integrator import tear_pixel_box
    from render.masks import primary_aovs, tear_shapes_of
    from render.pair import Renderer, render_estimate
    from render.scene import load_scene

    face = egg(4)
    stim = _drops_stimulus(tmp_path, face, spp)
    fr = FrameSource.for_stimulus(stim, face).at(0.0)
    r = Renderer(stim)
    for with_tear in (True, False):
        img = r.render(fr, with_tear=with_tear)
        scene = load_scene(r.scene_dict(fr, with_tear=with_tear))
        plain = render_estimate(scene, stim.settings)[0]
        old = primary_aovs(scene, tear_shapes_of(scene) if with_tear else [],
                           subpixels=MASK_SUBPIXELS if with_tear else 1)
        if with_tear:
            # the cells are traced only in the tears' pixel box: it holds every masked pixel,
            # and is smaller than the film (the test sees the culling at work)
            x0, y0, x1, y1 = tear_pixel_box(scene.sensors()[0], tear_shapes_of(scene), 48, 48)
            ys, xs = np.nonzero(old.tear_mask)
            assert x0 <= xs.min() and xs.max() <= x1 and y0 <= ys.min() and ys.max() <= y1
            assert (x1 - x0 + 1) * (y1 - y0 + 1) < 0.9 * 48 * 48
            assert np.array_equal(img.tear_mask, old.tear_mask)
            assert img.tear_mask.max() == 1.0 and 0 < img.tear_mask.mean() < 0.5
            assert len(np.unique(img.tear_mask)) > 3  # partly covered pixels at the rims
        else:
            assert img.tear_mask is None
        assert np.array_equal(img.depth, old.depth) and np.array_equal(img.normal, old.normal)
        cut = np.zeros(48 * 48, bool)
        lay = straddling(48, 48, spp)
        cut[lay.pixels[lay.pixels >= 0]] = True
        same = ~cut.reshape(48, 48)
        assert np.array_equal(img.pixels[same], plain[same])


@pytest.mark.slow
def test03_pixels_two_threads_add_up_are_settled(tmp_path, variant):
    """At 96 x 96 and 9 spp the render kernel runs in blocks of 16384 lanes, and 5 block
    boundaries fall inside a pixel's samples: those pixels are the fixed-order mean of their
    samples (within float rounding of the film's sum), and every render of the scene is the
    same to the bit."""
    import drjit as dr

    from fxgen.frames import FrameSource
    from render.film import straddling
    from render.live import LiveScene
    from render.pair import render_estimate
    from render.scene import load_scene

    face = egg(4)
    stim = _drops_stimulus(tmp_path, face, 9, res=96)
    fr = FrameSource.for_stimulus(stim, face).at(0.0)
    lay = straddling(96, 96, 9)
    if dr.thread_count() > 1:
        assert lay.block == 16384 and lay.slots == 5 and (lay.pixels >= 0).sum() == 5
    live = LiveScene(stim_renderer(stim), fr, True)
    first = live.render().pixels
    for _ in range(8):
        assert np.array_equal(live.render().pixels, first)
    plain = render_estimate(load_scene(stim_renderer(stim).scene_dict(fr)), stim.settings)[0]
    cut = lay.pixels[lay.pixels >= 0]
    y, x = np.divmod(cut, 96)
    assert np.allclose(first[y, x], plain[y, x], rtol=1e-6, atol=1e-7)
    mask = np.ones((96, 96), bool)
    mask[y, x] = False
    assert np.array_equal(first[mask], plain[mask])


def stim_renderer(stim):
    from render.pair import Renderer

    return Renderer(stim)


def test04_block_layout_follows_drjits_launch():
    """Tiny kernels: a packet a block; small: 2 x cores blocks; large: 16384 lanes a block."""
    import drjit as dr

    from render.film import launch_block_size, straddling

    cores = dr.thread_count()
    if cores <= 1:
        pytest.skip("one thread: one block, nothing to settle")
    assert launch_block_size(16) == 16
    small = 16384 * cores  # regime 2: 2 x cores blocks of whole packets
    assert launch_block_size(small) == (small // 16 + 2 * cores - 1) // (2 * cores) * 16
    assert launch_block_size(10_000_000) == 16384
    lay = straddling(384, 384, 36)
    assert lay.slots == -(-384 * 384 * 36 // 16384) - 1  # one per boundary between blocks
    cut = lay.pixels[lay.pixels >= 0]
    assert np.all((cut * 36) // 16384 != (cut * 36 + 35) // 16384)
    assert straddling(64, 64, 16).pixels.size == 0 or np.all(straddling(64, 64, 16).pixels < 0)


@pytest.mark.slow
def test05_a_tear_moved_far_out_under_an_environment_light_matches_a_fresh_load(tmp_path, variant):
    """The scene's bounds grow with the drop (an environment light's shadow rays depend on
    them): the in-place image still equals the fresh one."""
    from render.live import LiveScene
    from render.pair import Renderer

    face = egg(3)
    path = write_mesh(drop([0, 0, 95], 3.0), tmp_path / "d.ply")
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": path},),
                    camera=CLOSE_CAMERA,
                    lights={"lights": [], "environment": {"kind": "constant",
                                                          "radiance": [1.0, 1.0, 1.0]}},
                    render={"resolution": [32, 32], "spp": 4})

    def at(z):
        return Frame(0.0, face, (("drop", drop([0, 0, z], 3.0)),),
                     np.zeros(len(face.skin.vertices), np.float32))

    r = Renderer(stim)
    live = LiveScene(r, at(95.0), True)
    live.render()
    for z in (400.0, 96.0):
        live.update(r, at(z), True)
        assert np.array_equal(live.render().pixels, r.render(at(z), with_tear=True).pixels), z


@pytest.mark.slow
def test06_the_keeper_reloads_only_for_another_layout(tmp_path, variant):
    from fxgen.frames import FrameSource
    from render.live import SceneKeeper
    from render.pair import Renderer

    face = egg(3)
    stim = _drops_stimulus(tmp_path, face, 1, res=16)
    src = FrameSource.for_stimulus(stim, face)
    keeper = SceneKeeper()
    r = Renderer(stim)
    keeper.image(r, src.at(0.0), with_tear=True)
    keeper.image(r, src.at(1.0), with_tear=True)
    assert (keeper.loads, keeper.updates) == (1, 1)
    keeper.image(r, src.at(1.0, tears=False), with_tear=False)  # another layout: no tears
    assert (keeper.loads, keeper.updates) == (2, 1)
    other = Renderer(replace(stim, settings=stim.settings.model_copy(update={"seed": 7})))
    keeper.image(other, src.at(1.0, tears=False), with_tear=False)  # another seed
    assert keeper.loads == 3
    keeper.close()
    assert keeper.live is None
    with pytest.raises(Exception, match="unknown scene mode"):
        SceneKeeper("sometimes")


def test07_face_derived_values_kept_on_disk_come_back_bit_for_bit(tmp_path, monkeypatch):
    from fxgen.face import cache
    from fxgen.face.hair import HairLayout

    monkeypatch.setenv("FXGEN_CACHE_DIR", str(tmp_path))
    face = egg(2)
    calls = []
    value = {"tex": (np.arange(12, dtype=np.float32).reshape(3, 4), None),
             "layout": HairLayout(np.arange(3), np.ones((3, 3)), np.zeros((5, 3)), np.ones(5),
                                  np.array([0, 5]), np.zeros(1, np.int64), ("brows",),
                                  ((1.5, 0.25),)),
             "n": 3, "x": 0.1 + 0.2, "s": "a"}

    def build():
        calls.append(1)
        return value

    first = cache.stored(face, "thing", [1], build)
    again = cache.stored(face, "thing", [1], build)
    assert len(calls) == 1 and first is value
    assert np.array_equal(again["tex"][0], value["tex"][0]) and again["tex"][1] is None
    assert again["tex"][0].dtype == np.float32 and not again["tex"][0].flags.writeable
    lay = again["layout"]
    assert isinstance(lay, HairLayout) and lay.groups == ("brows",) and lay.pigment == ((1.5, 0.25),)
    assert np.array_equal(lay.local, value["layout"].local)
    assert again["x"] == value["x"] and again["n"] == 3 and again["s"] == "a"
    cache.stored(face, "thing", [2], build)  # another key: built again
    cache.stored(egg(3), "thing", [1], build)  # another face: built again
    assert len(calls) == 3
    for p in (tmp_path / "derived").glob("thing_*.npz"):  # unreadable: built again
        p.write_bytes(b"garbage")
    cache.stored(face, "thing", [1], build)
    assert len(calls) == 4


def test08_the_tear_pixel_box_holds_every_pixel_a_tear_is_seen_in(variant):
    """A sphere 40 mm before a 64 x 48 camera, seen off-centre: every pixel one of whose 8 x 8
    cell rays meets it lies in :func:`render.integrator.tear_pixel_box`, which is within four
    pixels of those (the sphere's bounding box reaches a little beyond its image); behind the
    camera, or seen through a thin lens, the box is the whole film; without shapes, empty."""
    import mitsuba as mi

    from render.integrator import tear_pixel_box

    def scene(centre, sensor="perspective"):
        cam = {"type": sensor, "fov": 30.0, "to_world": mi.ScalarTransform4f().look_at(
            origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 64, "height": 48}}
        if sensor == "thinlens":
            cam.update(aperture_radius=0.5, focus_distance=40.0)
        return mi.load_dict({"type": "scene", "sensor": cam,
                             "ball": {"type": "sphere", "center": centre, "radius": 2.5}})

    s = scene([4.0, -2.0, 40.0])
    sensor, shapes = s.sensors()[0], list(s.shapes())
    x0, y0, x1, y1 = tear_pixel_box(sensor, shapes, 64, 48)
    n = 8
    py, px, cy, cx = np.meshgrid(np.arange(48), np.arange(64), np.arange(n), np.arange(n),
                                 indexing="ij")
    pos = mi.Point2f(((px + (cx + 0.5) / n) / 64).ravel().astype(np.float32),
                     ((py + (cy + 0.5) / n) / 48).ravel().astype(np.float32))
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    hit = np.array(s.ray_intersect(ray).is_valid()).reshape(48, 64, n * n).any(axis=2)
    ys, xs = np.nonzero(hit)
    assert 10 < len(ys) < 0.2 * 64 * 48
    assert x0 <= xs.min() and xs.max() <= x1 and y0 <= ys.min() and ys.max() <= y1
    assert max(xs.min() - x0, x1 - xs.max(), ys.min() - y0, y1 - ys.max()) <= 4
    behind = scene([0.0, 0.0, -40.0])
    assert tear_pixel_box(behind.sensors()[0], list(behind.shapes()), 64, 48) == (0, 0, 63, 47)
    lens = scene([4.0, -2.0, 40.0], "thinlens")
    assert tear_pixel_box(lens.sensors()[0], list(lens.shapes()), 64, 48) == (0, 0, 63, 47)
    x0, y0, x1, y1 = tear_pixel_box(sensor, [], 64, 48)
    assert x0 > x1 and y0 > y1
