"""A with/without-tear pair on the scan-based default head: the half of the face away from the
tear and its light is bit-identical; an expression at intensity 0 renders the neutral face."""

import numpy as np
import pytest

from _stand_ins import read_pair
from cli.jobs import render_stimulus
from fxgen.spec import StimulusSpec, resolve

pytestmark = pytest.mark.render

TINY = {"preset": "preview", "resolution": [64, 64], "spp": 4}


@pytest.fixture(scope="module")
def pair(variant, tmp_path_factory):
    stim = resolve(StimulusSpec(face={"seed": 3}, expressions=("crying",), tears=("shed_left",),
                                times=(0.6,), render=TINY, seed=5))
    result = render_stimulus(stim, tmp_path_factory.mktemp("ict_pair"), pair=True)
    return stim, result


@pytest.mark.slow
def test01_the_half_away_from_the_tear_is_bit_identical(pair):
    stim, result = pair
    img_w, img_o, w, o, hw, ho = read_pair(result)
    tear = w["tear_mask"] > 0
    diff = w["diff_mask"] > 0
    assert tear.sum() > 3 and np.array_equal(diff, np.any(img_w != img_o, axis=-1))
    # frontal camera: the image's right is +x, the subject's left, where the tear runs
    ys, xs = np.nonzero(tear)
    assert xs.min() > 32
    # the subject's right half of the image (columns left of the nose), to the bit
    assert np.array_equal(img_w[:, :28], img_o[:, :28])
    assert not diff[:, :28].any()
    face_pixels = img_w[:, :28, 3] > 0
    assert face_pixels.mean() > 0.3  # and that half holds face, not only background
    assert np.isfinite(img_w).all() and np.isfinite(img_o).all()


@pytest.mark.slow
def test01b_both_images_hold_the_lid_menisci(pair):
    """The face's own lid menisci are water in the scenes of both images (the identical half
    above holds the right eye's), and no part of the tear mask."""
    from cli.jobs import FaceCache
    from fxgen.frames import FrameSource
    from render.pair import Renderer

    stim, _ = pair
    frame = FrameSource.for_stimulus(stim, FaceCache(None).get(stim)).at(0.6)
    renderer = Renderer(stim, pairs=True)
    for with_tear in (True, False):
        keys = {s.key: s for s in renderer.shape_specs(frame, with_tear=with_tear)}
        for side in ("l", "r"):
            spec = keys[f"face_lid_meniscus_{side}"]
            assert spec.bsdf["type"] == "dielectric" and len(spec.faces) > 100
        assert not any(k.startswith("tear_lid") for k in keys)


@pytest.mark.slow
def test02_intensity_zero_renders_the_neutral_face(variant, tmp_path):
    base = dict(face={"seed": 3}, times=(1.0,), render=TINY, seed=5)
    zero = resolve(StimulusSpec(expressions=({"preset": "smile", "intensity": 0.0},), **base))
    neutral = resolve(StimulusSpec(**base))
    a = render_stimulus(zero, tmp_path / "a", pair=False)
    b = render_stimulus(neutral, tmp_path / "b", pair=False)
    from outputs import images

    ia, _ = images.read_exr(a.manifest.parent / a.images[0]["exr"])
    ib, _ = images.read_exr(b.manifest.parent / b.images[0]["exr"])
    assert all(np.array_equal(ia[c], ib[c]) for c in "RGBA")


@pytest.mark.slow
def test03_animation_moves_the_parts_in_place(variant):
    import mitsuba as mi

    from fxgen.frames import FrameSource
    from render.animate import AnimationScene
    from render.pair import Renderer

    stim = resolve(StimulusSpec(face={"seed": 3}, expressions=("surprise",), times=(0.0, 1.0),
                                render=TINY))
    source = FrameSource.for_stimulus(stim)
    anim = AnimationScene(Renderer(stim, pairs=False))
    assert anim.update(source.at(0.0))  # loaded
    later = source.at(1.0)
    assert not anim.update(later)  # in place
    params = mi.traverse(anim.scene)
    teeth = np.asarray(params["part_teeth.vertex_positions"]).reshape(-1, 3)
    assert np.allclose(teeth, later.face.parts["teeth"].mesh.vertices, atol=1e-4)
    rest = source.face.parts["teeth"].mesh.vertices
    assert np.abs(teeth - rest).max() > 3.0  # the jaw dropped and took the teeth
