"""Hair curves (render.hair): B-spline ends, Mitsuba curve shapes updated in place, export,
and a tiny render of the scan-based head with brows and lashes."""

from __future__ import annotations

import numpy as np
import pytest

from fxgen.face import hair as fhair
from render import hair as rhair

FAST = ("brows", "lashes")


def _strands():
    pts = np.array([[0, 0, 0], [0, 1, 0.2], [0, 2, 0.6], [1, 0, 0], [1, 1, 0], [1, 2, 0],
                    [1, 3, 0.5]], float)
    return fhair.Strands(pts, np.full(7, 0.05), np.array([0, 3, 7]), np.zeros(2, np.int64),
                         ("brows",), ((2.0, 0.3),))


def _bspline_start_end(cp):
    """Cubic uniform B-spline curve's first and last point for control points (n, 4)."""
    start = (cp[0] + 4 * cp[1] + cp[2]) / 6.0
    end = (cp[-3] + 4 * cp[-2] + cp[-1]) / 6.0
    return start[:3], end[:3]


def test01_bspline_curves_start_at_the_root_and_end_at_the_tip():
    s = _strands()
    cp, counts = rhair.bspline_control_points(s)
    assert counts.tolist() == [5, 6] and len(cp) == 11 and cp.dtype == np.float32
    starts = np.concatenate([[0], np.cumsum(counts)])
    for i in range(2):
        a, b = _bspline_start_end(cp[starts[i]:starts[i + 1]].astype(float))
        pts = s.points[s.offsets[i]:s.offsets[i + 1]]
        np.testing.assert_allclose(a, pts[0], atol=1e-6)
        np.testing.assert_allclose(b, pts[-1], atol=1e-6)
    text = rhair.curve_file_text(counts, cp)
    assert text.count("\n\n") == 1 and len(text.strip().splitlines()) == 12
    assert rhair.curve_file_text(counts).count("0 0 0 0") == 11


@pytest.mark.render
def test02_curve_shape_takes_the_points_and_moves_in_place(variant):
    import mitsuba as mi

    cp, counts = rhair.bspline_control_points(_strands())
    spec = rhair.HairSpec("hair_brows", "brows", cp, counts, rhair.hair_bsdf(2.0, 0.3))
    scene = mi.load_dict({"type": "scene", "hair_brows": rhair.curve_shape(spec)})
    params = mi.traverse(scene)
    got = np.array(params["hair_brows.control_points"]).reshape(-1, 4)
    np.testing.assert_allclose(got, cp, atol=1e-6)
    moved = rhair.HairSpec(spec.key, spec.name, cp + np.float32([1, 2, 3, 0]), counts, spec.bsdf)
    rhair.set_scene_hair(params, moved)
    got = np.array(mi.traverse(scene)["hair_brows.control_points"]).reshape(-1, 4)
    np.testing.assert_allclose(got, moved.control_points, atol=1e-6)
    box = scene.bbox()  # the scene's box moved with the curves (phantom end points included)
    lo = cp[:, :3].min(axis=0) - cp[:, 3].max() + [1, 2, 3]
    np.testing.assert_allclose([box.min[0], box.min[1], box.min[2]], lo, atol=1e-5)
    short = rhair.HairSpec(spec.key, spec.name, cp[:-1], counts, spec.bsdf)
    with pytest.raises(ValueError, match="rebuild"):
        rhair.set_scene_hair(params, short)


@pytest.fixture(scope="module")
def ict3():
    from fxgen.face.ict import ict_head

    return ict_head(seed=3)


@pytest.mark.render
@pytest.mark.slow
def test03_tiny_render_shows_dark_opaque_brows(variant, ict3):
    from fxgen.face.ict import ict_head
    from tests.render._stand_ins import render_frame, stimulus

    ict3 = ict_head(seed=3, hair=FAST)
    eye = ict3.landmarks["eye_inner_corner_l"]  # framing the left brow and eye
    x, y, z = (float(c) for c in eye + [4.0, 12.0, 0.0])
    camera = {"preset": "frontal", "origin": [x, y, z + 330.0], "target": [x, y, z],
              "fov_deg": 9.0}
    stim = stimulus(ict3, camera=camera, times=(0.0,),
                    render={"preset": "draft", "resolution": [64, 64], "spp": 4})
    with_hair, scene = render_frame(stim, ict3)
    ids = [s.id() for s in scene.shapes()]
    assert "hair_brows" in ids and "hair_lashes" in ids
    bald = ict_head(seed=3, hair=())
    bare, scene0 = render_frame(stimulus(bald, camera=camera, times=(0.0,),
                                         render={"preset": "draft", "resolution": [64, 64],
                                                 "spp": 4}), bald)
    assert not any(i.startswith(rhair.HAIR_KEY_PREFIX) for i in (s.id() for s in scene0.shapes()))
    assert np.isfinite(with_hair).all()
    assert with_hair[..., 3].min() > 0.99  # hair is opaque in the alpha channel (tearpath)
    lum = with_hair[..., :3].mean(axis=-1)
    lum0 = bare[..., :3].mean(axis=-1)
    assert (lum < 0.5 * lum0).mean() > 0.05  # the brows darken a good part of the frame


@pytest.mark.render
@pytest.mark.slow
def test04_export_writes_curve_files(variant, ict3):
    from fxgen.face.ict import ict_head
    from render.export import scene_files
    from render.scene import scene_dict
    from tests.render._stand_ins import stimulus

    ict3 = ict_head(seed=3, hair=("lashes",))
    stim = stimulus(ict3, camera={"preset": "frontal"}, times=(0.0,),
                    render={"preset": "draft", "resolution": [16, 16], "spp": 1})
    specs = rhair.hair_specs(ict3)
    assert [s.key for s in specs] == ["hair_lashes", "hair_lashes_lower_l", "hair_lashes_lower_r"]
    scene = scene_dict(stim.camera, stim.lights, stim.settings, {})
    files, _ = scene_files(scene, [], specs)
    xml = files["scene.xml"].decode()
    assert 'type="bsplinecurve"' in xml and 'type="hair"' in xml
    text = files["curves/hair_lashes.txt"].decode()
    assert len(text.strip().splitlines()) == len(specs[0].control_points) + len(specs[0].counts) - 1


@pytest.mark.slow
def test_wet_lashes_where_a_pool_floods_the_lid(ict3):
    """Each eye's lower lashes are their own shape (``lashes_lower_l`` / ``_r``, about 55 an
    eye, the same curves whatever the tears); with a ``pool`` tear on the left the left ones
    become darker and glossier, their tips pulled into clumps (each run's tips closer together
    than before) with the roots in place and the curve counts kept; every other group is the
    very same spec, so the rest of the hair is identical in both images of a pair."""
    import numpy as np

    import render.hair as rhair

    specs = rhair.hair_specs(ict3)
    by0 = {s.name: s for s in specs}
    assert {"lashes", "lashes_lower_l", "lashes_lower_r"} <= set(by0)
    for side in ("l", "r"):
        assert 20 < len(by0[f"lashes_lower_{side}"].counts) < 80
    wet = rhair.wet_lash_specs(specs, ict3, {"l"})
    by = {s.name: s for s in wet}
    assert [s.name for s in wet] == [s.name for s in specs]
    for name in by0:
        if name != "lashes_lower_l":
            assert by[name] is by0[name]
    w, d = by["lashes_lower_l"], by0["lashes_lower_l"]
    np.testing.assert_array_equal(w.counts, d.counts)
    assert w.bsdf["eumelanin"] > d.bsdf["eumelanin"]
    assert w.bsdf["longitudinal_roughness"] < d.bsdf["longitudinal_roughness"]
    assert w.control_points[:, 0].mean() > 0  # the subject's left: +x
    starts = np.concatenate([[0], np.cumsum(w.counts)[:-1]])
    spread_dry, spread_wet = [], []
    for k in range(0, len(w.counts) - rhair.CLUMP_SIZE + 1, rhair.CLUMP_SIZE):
        idx = range(k, k + rhair.CLUMP_SIZE)
        tip = lambda s, i: s.control_points[starts[i] + s.counts[i] - 2, :3]  # noqa: E731
        root = lambda s, i: s.control_points[starts[i] + 1, :3]  # noqa: E731
        np.testing.assert_allclose([root(w, i) for i in idx], [root(d, i) for i in idx], atol=1e-5)
        spread_dry.append(np.ptp([tip(d, i) for i in idx], axis=0).max())
        spread_wet.append(np.ptp([tip(w, i) for i in idx], axis=0).max())
    assert np.mean(spread_wet) < 0.5 * np.mean(spread_dry)
    assert all(a is b for a, b in zip(rhair.wet_lash_specs(specs, ict3, ()), specs))
