"""The variance image (``render.variance``): the image's bits unchanged, the per-sample variance
right (exactly, where samples take two values; statistically, against the spread of the pixel
mean over seeds), the pair guarantee kept, the files written, listed and checked on resume."""

import json

import numpy as np
import pytest

from _stand_ins import CLOSE_CAMERA, drop_in_front, frame, read_pair, stimulus, write_mesh
from cli.jobs import render_stimulus, run_study
from fxgen.errors import InputError
from fxgen.spec.scene import AreaLight, CameraPreset, LightRig, RenderSettings
from outputs import images
from outputs.results import variance_name

SMALL = {"resolution": [64, 64], "spp": 16}
#: The two-valued scene's emitter radiance (a sample sees it or nothing).
PANEL = (2.0, 1.0, 0.5)


def _drop_stimulus(face, drop_file, **render):
    return stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop_file},),
                    camera=CLOSE_CAMERA, render={**SMALL, **render}, seed=7)


@pytest.fixture(scope="module")
def pairs(face, drop_file, variant, tmp_path_factory):
    """The same pair rendered with the variance image off and on."""
    out = {}
    for on in (False, True):
        stim = _drop_stimulus(face, drop_file, variance=on)
        out[on] = stim, render_stimulus(stim, tmp_path_factory.mktemp(f"pair_{on}"), pair=True,
                                        face=face)
    return out


def _panel_image(settings: RenderSettings, integrator: str):
    """A small emitting rectangle, tilted, seen directly (depth 1, emitters shown) on black:
    every sample is 0 or :data:`PANEL`. (raw RGBA, variance)."""
    from render.pair import render_estimate
    from render.scene import load_scene, scene_dict

    camera = CameraPreset(origin=(0.0, 0.0, 100.0), target=(0.0, 0.0, 0.0), fov_deg=30.0)
    rig = LightRig(lights=(AreaLight(name="panel", position=(3.3, 1.7, 0.0),
                                     target=(40.0, 30.0, 100.0), size_mm=(23.0, 15.0),
                                     radiance=PANEL),))
    settings = settings.model_copy(update={"integrator": integrator, "max_depth": 1})
    scene = scene_dict(camera, rig, settings, {}, moments=True)
    scene["integrator"]["nested"]["hide_emitters"] = False
    pixels, variance, _ = render_estimate(load_scene(scene), settings)
    return pixels, variance


def test01_setting_off_by_default_kept_out_of_ids_and_needs_the_box_filter(tmp_path):
    assert RenderSettings().variance is False
    assert "variance" not in RenderSettings().model_dump()  # ids from before the setting hold
    assert RenderSettings(variance=True).model_dump()["variance"] is True
    from fxgen.spec import load_stimulus

    spec = "scenes/stimuli/shed_left_pair.toml"
    on = load_stimulus(spec, overrides={"render": {"variance": True}})
    assert on.settings.variance and on.id != load_stimulus(spec).id  # other files: other ids
    path = tmp_path / "stim.toml"
    path.write_text("[render]\nrfilter = 'gaussian'\nvariance = true\n")
    with pytest.raises(InputError, match=r"render.variance.*needs rfilter = 'box'.*'gaussian'"):
        load_stimulus(path)
    path.write_text("[render]\nvariance = 'yes'\n")
    with pytest.raises(InputError, match=r"render.variance"):
        load_stimulus(path)


def test02_per_sample_variance_is_never_negative_nor_nan():
    from render.pair import per_sample_variance

    m1 = np.array([1.0, 2.0, np.nan, 1.0, 0.0], np.float32)
    m2 = np.array([1.0 - 1e-7, 5.0, 1.0, np.inf, 0.0], np.float32)
    v = per_sample_variance(m1, m2)
    assert v.dtype == np.float32 and np.all(np.isfinite(v)) and np.all(v >= 0.0)
    assert v[0] == 0.0 and v[1] == pytest.approx(1.0) and v[2] == 0.0 and v[4] == 0.0
    assert v[3] == np.finfo(np.float32).max


@pytest.mark.render
@pytest.mark.parametrize("integrator", ["path", "tearpath"])
def test03_two_valued_samples_give_the_exact_variance(any_variant, integrator):
    # A sample sees the panel (L) or nothing (0): E[x^2] = L E[x], so the per-sample variance
    # of a pixel with mean m is m (L - m), exactly: 0 where the panel covers the pixel or misses
    # it, p (1 - p) L^2 on its edges (p: the share of the pixel's samples on it).
    settings = RenderSettings(resolution=(32, 32), spp=16, variance=True)
    pixels, variance = _panel_image(settings, integrator)
    L = np.array(PANEL)
    m = pixels[..., :3].astype(np.float64)
    expected = m * (L - m)
    np.testing.assert_allclose(variance, expected, rtol=1e-5, atol=1e-6 * L.max() ** 2)
    covered = np.all(m == L, axis=-1)
    edge = np.all((m > 0) & (m < L), axis=-1)
    assert covered.sum() > 20 and edge.sum() > 20  # both kinds of pixel are there
    assert np.all(variance[covered] == 0.0) and np.all(variance[~covered & ~edge] == 0.0)
    assert np.all(variance[edge] > 0.0) and variance.max() <= 0.25 * L.max() ** 2 * (1 + 1e-6)


@pytest.mark.render
@pytest.mark.parametrize("integrator", ["path", "tearpath"])
@pytest.mark.slow
def test04_image_bits_unchanged_by_the_moments(any_variant, integrator):
    off, _ = _panel_image(RenderSettings(resolution=(32, 32), spp=16), integrator)
    from render.pair import render_estimate
    from render.scene import load_scene, scene_dict

    # and through the full light transport of a lit scene (depth 8, hidden emitters)
    camera = CameraPreset(origin=(0.0, 0.0, 100.0), target=(0.0, 0.0, 0.0), fov_deg=30.0)
    rig = LightRig(lights=(AreaLight(name="key", position=(30.0, 30.0, 60.0), target=(0, 0, 0),
                                     size_mm=(20.0, 20.0), radiance=(5.0, 5.0, 5.0)),))
    settings = RenderSettings(resolution=(32, 32), spp=16, integrator=integrator,
                              variance=True)
    import mitsuba as mi

    images_ = []
    for moments in (False, True):
        plane = {"type": "rectangle", "bsdf": {"type": "diffuse"},
                 "to_world": mi.ScalarTransform4f().scale([20.0, 20.0, 1.0])}
        scene = load_scene(scene_dict(camera, rig, settings, {"plane": plane}, moments=moments))
        images_.append(render_estimate(scene, settings))
    (a, var_a, _), (b, var_b, _) = images_
    assert var_a is None and var_b.shape == (32, 32, 3)
    assert a[..., :3].max() > 0.0 and np.array_equal(a, b)  # lit, and the same to the bit
    on, _ = _panel_image(RenderSettings(resolution=(32, 32), spp=16, variance=True), integrator)
    assert np.array_equal(off, on)


@pytest.mark.render
@pytest.mark.slow
def test05_variance_over_spp_is_the_variance_of_the_pixel_mean(face, drop_file, variant):
    # The egg and its drop (tearpath, depth 12), independent samples: over K seeds, the
    # spread of each pixel's mean (A, unbiased for sigma^2 / spp) against the variance image
    # (B = var / (spp - 1), unbiased for sigma^2 / spp since E[var] = sigma^2 (spp - 1) / spp),
    # summed over the pixels and channels. Measured over 12 sets of 16 seeds: A / B within
    # 0.977-1.028 (standard deviation 0.016), so 10 % is more than 6 of them; an image of the
    # variance of the mean (var / spp) would give 8, of a standard deviation about 10.
    from render.pair import Renderer, render_estimate
    from render.scene import load_scene

    spp, K = 8, 16
    stim = _drop_stimulus(face, drop_file, resolution=[32, 32], spp=spp, sampler="independent",
                          variance=True)
    scene = load_scene(Renderer(stim, pairs=False).scene_dict(frame(stim, face)))
    means, variances = [], []
    for k in range(K):
        px, var, _ = render_estimate(scene, stim.settings.model_copy(update={"seed": 1 + k}))
        means.append(px[..., :3].astype(np.float64))
        variances.append(var.astype(np.float64))
    A = np.var(means, axis=0, ddof=1)
    B = np.mean(variances, axis=0) / (spp - 1)
    assert np.count_nonzero(B) > 0.9 * B.size
    assert A.sum() / B.sum() == pytest.approx(1.0, abs=0.1)

    # A stratified sampler's pixel mean varies less than var / spp (measured: 0.41 of it): a
    # z-test with var / spp is then conservative, never too strict.
    stim = _drop_stimulus(face, drop_file, resolution=[32, 32], spp=9, variance=True)
    scene = load_scene(Renderer(stim, pairs=False).scene_dict(frame(stim, face)))
    runs = [render_estimate(scene, stim.settings.model_copy(update={"seed": 1 + k}))
            for k in range(K)]
    A = np.var([px[..., :3].astype(np.float64) for px, _, _ in runs], axis=0, ddof=1)
    B = np.mean([var.astype(np.float64) for _, var, _ in runs], axis=0) / (9 - 1)
    assert A.sum() < 0.8 * B.sum()


@pytest.mark.render
@pytest.mark.slow
def test06_pair_bits_files_headers_and_manifest(pairs):
    _, off = pairs[False]
    _, on = pairs[True]
    w_off, o_off, *_ = read_pair(off)
    w_on, o_on, ch_w, *_ = read_pair(on)
    assert np.array_equal(w_off, w_on) and np.array_equal(o_off, o_on)  # the images' bits
    folder_off, folder_on = off.manifest.parent, on.manifest.parent
    assert not list(folder_off.glob("*.variance.exr"))
    assert all("variance_exr" not in row for row in off.images)
    manifest = json.loads(on.manifest.read_text())
    assert len(manifest["images"]) == 2
    variances = {}
    for row in manifest["images"]:
        assert row["variance_exr"] == variance_name(row["exr"])
        path = folder_on / row["variance_exr"]
        from fxgen.fileio import file_sha256

        assert file_sha256(path) == row["variance_exr_sha256"]
        chans, header = images.read_exr(path)
        assert sorted(chans) == ["B", "G", "R"]
        assert all(c.dtype == np.float32 and c.shape == (64, 64) for c in chans.values())
        var = np.stack([chans[c] for c in "RGB"], -1)
        assert np.all(np.isfinite(var)) and np.all(var >= 0.0) and var.max() > 0.0
        assert header["spp"] == "16" and header["integrator"] == "tearpath"
        assert "not divided by spp" in header["estimator"]
        assert header["variance_of"] == row["exr"] and header["image_id"] == row["image_id"]
        variances[row["tear"]] = var
    # Where no light of the tear reaches (the pair's diff mask), both variances agree too.
    untouched = ch_w["diff_mask"] == 0.0
    assert untouched.mean() > 0.5
    assert np.array_equal(variances["with"][untouched], variances["without"][untouched])


@pytest.mark.render
def _study(tmp_path, face):
    """A study of two pairs: two drops on the egg, 32 x 32, 4 spp."""
    a = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "a.ply")
    b = write_mesh(drop_in_front(face, -12.0, -4.0, radius=3.0), tmp_path / "b.ply")
    cam = ", ".join(f"{k} = {json.dumps(v)}" for k, v in CLOSE_CAMERA.items())
    path = tmp_path / "study.toml"
    path.write_text(f"""
name = "tiny"
[base]
camera = {{ {cam} }}
render = {{ resolution = [32, 32], spp = 4 }}
[factors]
tears = [ [{{ kind = "mesh", name = "drop", path = "{a}" }}],
          [{{ kind = "mesh", name = "drop", path = "{b}" }}] ]
times = [0.0]
""")
    return path


@pytest.mark.slow
def test07_study_lists_variance_files_and_resumes_only_when_they_match(face, tmp_path, variant):
    path = _study(tmp_path, face)
    out = tmp_path / "out"
    on = {"render": {"variance": True}}
    info = run_study(path, out, face=face, overrides=on)
    assert info["rendered"] == 2
    manifest = json.loads((out / "manifest.json").read_text())
    for row in manifest["images"]:
        assert (out / "stimuli" / row["variance_exr"]).is_file()
    header = (out / "manifest.csv").read_text().splitlines()[0].split(",")
    assert "variance_exr" in header and "variance_exr_sha256" in header
    assert run_study(path, out, face=face, overrides=on)["reused"] == 2
    gone = out / "stimuli" / manifest["images"][0]["variance_exr"]
    gone.unlink()
    again = run_study(path, out, face=face, overrides=on)
    assert again["rendered"] >= 1 and gone.is_file()


@pytest.mark.render
def test08_preview_animation_and_export_with_the_setting(face, drop_file, tmp_path, variant):
    from cli.jobs import animate, export_scene, preview

    stim = _drop_stimulus(face, drop_file, resolution=[32, 32], spp=4, variance=True)
    views = preview([stim], tmp_path / "preview", face=face)
    assert views[0]["variance_exr"].name == "stimulus.variance.exr"
    assert views[0]["variance_exr"].is_file()
    res = animate(stim, tmp_path / "anim", times=[0.0], movie_files=False, face=face)
    assert len(res.frames) == 1 and not list((tmp_path / "anim").rglob("*.variance.exr"))
    xml = export_scene(stim, tmp_path / "export", face=face).read_text()
    assert "rgbmoment" not in xml  # the mitsuba command line knows no fxgen integrator


def test09_command_line_switch(tmp_path, capsys):
    from cli.main import _stimulus_overrides, build_parser, main

    for argv in (["render", "s.toml", "--out", "o", "--variance"],
                 ["study", "s.toml", "--variance"],
                 ["preview", "--out", "o", "--variance"]):
        overrides, options = _stimulus_overrides(build_parser().parse_args(argv))
        assert overrides["render"]["variance"] is True
        assert options["render.variance"] == "--variance"
    assert "variance" not in _stimulus_overrides(
        build_parser().parse_args(["render", "s.toml", "--out", "o"]))[0].get("render", {})
    spec = tmp_path / "g.toml"
    spec.write_text("[render]\nrfilter = 'gaussian'\n")
    assert main(["render", str(spec), "--out", str(tmp_path / "out"), "--variance"]) == 2
    assert "--variance (key 'render.variance')" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
