"""Stimulus specs and pairs: validation, stable ids, bit-exact pair invariance, EXR headers."""

import json

import numpy as np
import pytest

from _stand_ins import CLOSE_CAMERA, drop, drop_in_front, film, pair_files, read_pair, stimulus, write_mesh
from cli.jobs import render_stimulus
from fxgen.errors import InputError
from fxgen.proximity import check_tears_outside_skin
from fxgen.spec import load_stimulus
from outputs import images

SMALL = {"resolution": [64, 64], "spp": 16}


def spec_file(tmp_path, body: str):
    path = tmp_path / "stim.toml"
    path.write_text(body)
    return path


@pytest.fixture(scope="module")
def pair(face, drop_file, variant, tmp_path_factory):
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop_file},),
                    camera=CLOSE_CAMERA, render=SMALL, seed=7)
    out = tmp_path_factory.mktemp("pair")
    result = render_stimulus(stim, out, pair=True, face=face)
    return stim, result


def test01_example_specs_load_and_ids_are_stable():
    a = load_stimulus("scenes/stimuli/shed_left_pair.toml")
    b = load_stimulus("scenes/stimuli/shed_left_pair.toml")
    assert a.id == b.id and len(a.id) == 16
    c = load_stimulus("scenes/stimuli/shed_left_pair.toml", overrides={"render": {"spp": 16}})
    assert c.id != a.id and c.settings.spp == 16
    sub = load_stimulus("scenes/stimuli/drip_frontal.toml")
    assert sub.settings.integrator == "volpath" and sub.settings.max_depth >= 64
    from pathlib import Path

    for spec in sorted(Path("scenes/stimuli").glob("*.toml")):  # every example loads
        stim = load_stimulus(spec)
        assert stim.tears and stim.spec.times, spec.name


@pytest.mark.parametrize("body, expected", [
    ("tims = [0.0]\n", r"stim.toml.*'tims'.*unknown key"),
    ("[camera]\npreset = 'side'\n", r"stim.toml.*camera.preset.*unknown camera preset 'side'.*eye_closeup_l.*frontal"),
    ("[camera]\nfov_dg = 3\n", r"camera.fov_dg.*unknown key"),
    ("[render]\nspp = 0\n", r"render.spp"),
    ("[render]\nresolution = [0, 64]\n", r"render.resolution"),
    ("[render]\nspp = 8\n", r"render.spp.*square"),
    ("[render]\nspp = 1e12\n", r"render.spp.*valid integer"),
    ("[render]\nresolution = [100000, 100000]\n", r"render.resolution.*pixels is more than 4294967295"),
    ("seed = -1\n", r"key 'seed'.*greater than or equal to 0"),
    ("[face]\nseed = -1\n", r"key 'face.seed'.*greater than or equal to 0"),
    ("[face]\nparams = { nose_length = 99.0 }\n", r"face.params.*nose_length.*outside its valid range"),
    ("times = [0.0, inf]\n", r"key 'times'.*finite"),
    ("tears = [{ kind = 'drip', drop = { alpha = 1e9 } }]\n", r"tears\[0\].drop.alpha"),
    ("tears = [{ kind = 'sob' }]\n", r"tears\[0\].*'sob'.*'drip', 'shed', 'pool', 'mesh'"),
    ("[face]\nmesh = 'missing.ply'\n", r"face.mesh.*missing.ply does not exist"),
    ("skin_model = 'marble'\n", r"skin_model"),
    ("tears = ['no_such_tear']\n", r"tears\[0\].*unknown tear preset 'no_such_tear'.*shed_left"),
    ("expressions = ['grin']\n", r"expressions\[0\].*grin"),
    ("[lights]\nenvironment = { kind = 'envmap', filename = 'missing.exr' }\n", r"missing.exr does not exist"),
    ("[face]\nmesh = 'a.ply'\nseed = 3\n", r"face.*either mesh"),
])
def test02_bad_specs_name_file_and_key(tmp_path, body, expected):
    with pytest.raises(InputError, match=expected):
        load_stimulus(spec_file(tmp_path, body))


def test03_unknown_variant_lists_valid(tmp_path, face, variant):
    stim = stimulus(face, render={"variant": "llvm_rgb"})
    with pytest.raises(InputError, match="unknown variant 'llvm_rgb'.*llvm_ad_rgb"):
        render_stimulus(stim, tmp_path / "out", face=face)
    assert not (tmp_path / "out").exists()


def test04_tear_inside_skin_is_an_error_naming_it(face):
    inside = drop([0.0, 0.0, 88.0], radius=3.0)  # centre 2 mm under the skin
    with pytest.raises(InputError, match="tear 'sunk' intersects the skin.*mm deep"):
        check_tears_outside_skin(face, [("sunk", inside)])
    # A film whose base sits 0.05 mm inside the skin is allowed; 0.3 mm is not.
    check_tears_outside_skin(face, [("film", film(face, [0, 0, 90], 12.0, bottom=0.05))])
    with pytest.raises(InputError, match="tear 'deep'"):
        check_tears_outside_skin(face, [("deep", film(face, [0, 0, 90], 12.0, bottom=0.3))])


def test04b_a_mesh_tear_may_be_sunk_as_deep_as_it_says(face, tmp_path):
    """``embed_depth_mm`` of a mesh tear is how deep its base lies in the skin on purpose: the
    tear-in-skin check allows that much more."""
    from _stand_ins import frame

    deep = write_mesh(film(face, [0, 0, 90], 12.0, bottom=0.3), tmp_path / "deep.ply")
    plain = stimulus(face, tears=({"kind": "mesh", "name": "deep", "path": deep},))
    with pytest.raises(InputError, match=r"tear 'deep'.*at most 0.1 mm"):
        frame(plain, face).check_tears()
    sunk = stimulus(face, tears=({"kind": "mesh", "name": "deep", "path": deep, "embed_depth_mm": 0.25},))
    frame(sunk, face).check_tears()
    assert sunk.id != plain.id  # and it is part of the id


@pytest.mark.slow
def test05_pair_is_bit_identical_outside_the_difference_mask(pair):
    stim, result = pair
    img_w, img_o, w, o, hw, ho = read_pair(result)
    diff = w["diff_mask"] > 0
    assert "diff_mask" not in o and "tear_mask" not in o  # a without-tear image may serve pairs
    assert np.array_equal(img_w[~diff], img_o[~diff])  # to the bit
    assert np.array_equal(diff, np.any(img_w != img_o, axis=-1))
    tear = w["tear_mask"]
    # Inside the tear's footprint the images differ; the tear covers ~30 px of 4096.
    assert 10 < tear.sum() < 100 and np.all(diff[tear > 0.5])
    # The difference is small and around the tear (the drop, its shadows and what it bends):
    # none farther than 32 px (of 64; ~40 mm on the egg) from the tear's footprint centre,
    # 90 % within 20 px, and under 15 % of the frame in all.
    ys, xs = np.nonzero(tear > 0)
    cy, cx = ys.mean(), xs.mean()
    yy, xx = np.mgrid[:64, :64]
    dist = np.hypot(yy - cy, xx - cx)
    assert not diff[dist > 32].any()
    assert np.percentile(dist[diff], 90) < 20
    assert diff.mean() < 0.15
    # Both images share sampler, seed, spp.
    for key in ("seed", "spp", "variant"):
        assert hw[key] == ho[key]
    assert hw["seed"] == "7" and hw["spp"] == "16"
    p = result.pairs[0]
    assert hw["pair_id"] == p["pair_id"] == stim.pair_id(0.0)
    assert p["tear_pixels"] == pytest.approx(float(tear.sum())) and p["differing_pixels"] == diff.sum()
    assert p["max_abs_diff_outside_diff_mask"] == 0.0 and p["flip_mean_in_tear"] > p["flip_mean"] > 0


def test06_exr_channels_header_names_and_manifest(pair):
    stim, result = pair
    (w_exr, w_png), (o_exr, o_png) = pair_files(result)
    chans, header = images.read_exr(w_exr)
    assert {"R", "G", "B", "A", "tear_mask", "diff_mask", "depth.Z", "normal.X", "normal.Y",
            "normal.Z"} <= set(chans)
    # The header holds everything that reached the renderer for this image: its key.
    spec = json.loads(header["fxgen_spec"])
    assert spec == json.loads(json.dumps(stim.image_key(0.0, True)))
    assert header["image_id"] == stim.image_id(0.0, True) and header["tear"] == "with"
    import mitsuba as mi
    import fxgen

    assert header["mitsuba_version"] == mi.__version__ and header["fxgen_version"] == fxgen.__version__
    # Depth: the camera-to-egg (or drop) distance where something is seen; normals face the camera.
    a = chans["A"] > 0.99
    z = chans["depth.Z"]
    assert np.all((z[a] > 295) & (z[a] < 345)) and abs(z[32, 32] - 310) < 1.5
    assert np.median(chans["normal.Z"][a]) > 0.9
    # Names a person can read, with the image id for uniqueness.
    assert w_exr.name == f"stimulus_t0s_with_{stim.image_id(0.0, True)}.exr"
    assert o_png.name == f"stimulus_without_{stim.image_id(0.0, False)}.png"
    manifest = json.loads(result.manifest.read_text())
    assert result.manifest.name == f"stimulus_{stim.id}.json"
    assert manifest["stimulus_id"] == stim.id and manifest["pairs"][0]["pair_id"] == stim.pair_id(0.0)
    assert [r["image_id"] for r in manifest["images"]] == [stim.image_id(0.0, True), stim.image_id(0.0, False)]
    assert all((result.manifest.parent / r[k]).is_file() for r in manifest["images"] for k in ("exr", "png"))


def test07_same_spec_twice_gives_identical_exr_pixels(pair, face, drop_file, tmp_path):
    stim, result = pair
    again = render_stimulus(stim, tmp_path, pair=False, face=face)
    assert again.stimulus_id == result.stimulus_id
    a, _ = images.read_exr(pair_files(result)[0][0])
    b, _ = images.read_exr(tmp_path / again.images[0]["exr"])
    for c in ("R", "G", "B", "A", "tear_mask", "depth.Z"):
        assert np.array_equal(a[c], b[c]), c


def test07b_a_without_tear_image_serves_every_time_it_does_not_change(face, drop_file, variant, tmp_path):
    """A still face: the without-tear image is the same at every time, rendered and written once,
    and every pair refers to it; the with-tear images differ by time only in their ids."""
    stim = stimulus(face, tears=({"kind": "mesh", "name": "drop", "path": drop_file},),
                    camera=CLOSE_CAMERA, render={"resolution": [32, 32], "spp": 4}, times=(0.0, 0.5, 1.0))
    result = render_stimulus(stim, tmp_path, face=face)
    without = {p["without_image"] for p in result.pairs}
    assert len(without) == 1 and len(result.images) == 4
    assert len(list(tmp_path.glob("*_without_*.exr"))) == 1


def test08_cli_render_pair_and_bad_input_exit_codes(tmp_path, face, variant):
    from cli.main import main

    face.skin.export(tmp_path / "egg.ply")
    (tmp_path / "lm.json").write_text('{"units": "mm", "points": {"nose_tip": [0, 0, 90]}}')
    write_mesh(drop_in_front(face, -10.0, 0.0), tmp_path / "drop.ply")
    cam = "\n".join(f"{k} = {json.dumps(v)}" for k, v in CLOSE_CAMERA.items())
    body = (
        'tears = [{kind = "mesh", name = "drop", path = "drop.ply"}]\n'
        "times = [0.0, 0.5]\n"
        '[face]\nmesh = "egg.ply"\nlandmarks = "lm.json"\n'
        f"[camera]\n{cam}\n"
        "[render]\nresolution = [32, 32]\nspp = 4\n"
    )
    spec = spec_file(tmp_path, body)
    assert main(["render", str(spec), "--out", str(tmp_path / "out"), "--pair"]) == 0
    assert len(list((tmp_path / "out").glob("*.exr"))) == 3  # the still egg: one without-tear image
    assert main(["render", str(spec), "--out", str(tmp_path / "o2"), "--variant", "nope"]) == 2
    assert main(["render", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o3")]) == 2
    write_mesh(drop([0.0, 0.0, 86.0], 3.0), tmp_path / "drop.ply")  # now sunk in the skin
    assert main(["render", str(spec), "--out", str(tmp_path / "o4")]) == 2
    assert not (tmp_path / "o2").exists() and not (tmp_path / "o4").exists()


@pytest.mark.slow
def test09_scalar_mask_fallback_matches_llvm(tmp_path, variant, scalar_variant):
    """The tear mask, depth and normals come out alike from the scalar ray-by-ray fallback."""
    import subprocess
    import sys
    from pathlib import Path

    probe = Path(__file__).with_name("_mask_probe.py")
    for v in (scalar_variant, variant):
        subprocess.run([sys.executable, str(probe), v, str(tmp_path)], check=True, timeout=300)
    s = np.load(tmp_path / f"{scalar_variant}.npz")
    j = np.load(tmp_path / f"{variant}.npz")
    assert s["mask"].sum() > 2
    assert np.abs(s["mask"] - j["mask"]).sum() <= 0.5  # at most two sub-pixel rays disagree
    assert np.allclose(s["depth"], j["depth"], atol=1e-2)
    assert np.allclose(s["normal"], j["normal"], atol=1e-3)


def test_skin_penetration_cropped_search_equals_whole_skin():
    """Searching only the skin near the points gives the whole-skin answer."""
    import trimesh

    from fxgen.proximity import penetration_depth as skin_penetration

    skin = trimesh.creation.icosphere(subdivisions=5, radius=90.0)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(400, 3)) * [0.2, 0.2, 1.0] + [0, 0, 3.0]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pts = dirs * (90.0 + rng.uniform(-1.0, 1.0, size=(400, 1)))
    cropped = skin_penetration(skin, pts)
    whole = skin_penetration(skin, pts, margin_mm=1e6)
    assert np.allclose(cropped, whole, atol=1e-9)
    assert (cropped > 0).any() and (cropped == 0).any()


def test_skin_penetration_with_edges_equals_point_by_point():
    """Deciding whole far-from-skin sets of a tear by one search gives the point-by-point
    answer: for drops outside, drops straddling the skin and drops sunk deep inside it."""
    import trimesh

    from fxgen.face.model import Face
    from fxgen.proximity import penetration_depth as skin_penetration

    skin = trimesh.creation.icosphere(subdivisions=5, radius=90.0)
    cases = {"outside": 94.0, "straddling": 90.5, "sunk": 84.0}
    seen = {}
    for name, height in cases.items():
        drop = trimesh.creation.icosphere(subdivisions=3, radius=3.0)
        drop.apply_translation([0.0, 0.0, height])
        fast = skin_penetration(skin, drop.vertices, edges=drop.edges_unique)
        slow = skin_penetration(skin, drop.vertices)
        indexed = skin_penetration(skin, drop.vertices, edges=drop.edges_unique,
                                   vertex_faces=Face(skin, {}).skin_vertex_faces())
        assert np.array_equal(fast, slow), name
        assert np.array_equal(indexed, slow), name
        seen[name] = (int((slow > 0).sum()), len(slow))
    assert seen["outside"][0] == 0
    assert 0 < seen["straddling"][0] < seen["straddling"][1]
    assert seen["sunk"][0] == seen["sunk"][1]
