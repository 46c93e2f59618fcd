"""Stimulus specs and pairs: validation, stable ids, bit-exact pair invariance, EXR headers."""

import json
import shutil

import numpy as np
import pytest

from _stand_ins import CLOSE_CAMERA, drop, drop_in_front, egg, film, read_pair, write_mesh
from fxgen.errors import InputError
from render import imageio
from render.stimulus import (
    StimulusSpec, check_tears_outside_skin, load_stimulus, render_stimulus, resolve,
)

SMALL = {"resolution": [64, 64], "spp": 16}


@pytest.fixture(scope="module")
def face():
    return egg(4)


@pytest.fixture(scope="module")
def drop_file(face, tmp_path_factory):
    return write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path_factory.mktemp("tears") / "drop.ply")


def spec_file(tmp_path, body: str):
    path = tmp_path / "stim.toml"
    path.write_text(body)
    return path


@pytest.fixture(scope="module")
def pair(face, drop_file, variant, tmp_path_factory):
    spec = StimulusSpec(tears=({"kind": "mesh", "name": "drop", "path": drop_file},),
                        camera=CLOSE_CAMERA, render=SMALL, seed=7)
    stim = resolve(spec, face=face)
    out = tmp_path_factory.mktemp("pair")
    result = render_stimulus(stim, out, pair=True)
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
    ("[camera]\npreset = 'side'\n", r"stim.toml.*camera.preset.*unknown cameras preset 'side'.*eye_closeup_l.*frontal"),
    ("[camera]\nfov_dg = 3\n", r"camera.fov_dg.*unknown key"),
    ("[render]\nspp = 0\n", r"render.spp"),
    ("[render]\nresolution = [0, 64]\n", r"render.resolution"),
    ("[render]\nspp = 8\n", r"render.spp.*square"),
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
    stim = load_stimulus(spec_file(tmp_path, "[render]\nvariant = 'llvm_rgb'\n"), face=face)
    with pytest.raises(InputError, match="unknown variant 'llvm_rgb'.*llvm_ad_rgb"):
        render_stimulus(stim, tmp_path / "out")


def test04_tear_inside_skin_is_an_error_naming_it(face):
    inside = drop([0.0, 0.0, 88.0], radius=3.0)  # centre 2 mm under the skin
    with pytest.raises(InputError, match="tear 'sunk' intersects the skin.*mm deep"):
        check_tears_outside_skin(face, [("sunk", inside)])
    # A film whose base sits 0.05 mm inside the skin is allowed; 0.3 mm is not.
    check_tears_outside_skin(face, [("film", film(face, [0, 0, 90], 12.0, bottom=0.05))])
    with pytest.raises(InputError, match="tear 'deep'"):
        check_tears_outside_skin(face, [("deep", film(face, [0, 0, 90], 12.0, bottom=0.3))])


def test05_pair_is_bit_identical_outside_the_difference_mask(pair):
    stim, result = pair
    img_w, img_o, w, o, hw, ho = read_pair(result.pairs[0])
    diff = w["diff_mask"] > 0
    assert np.array_equal(diff, o["diff_mask"] > 0)
    assert np.array_equal(img_w[~diff], img_o[~diff])  # to the bit
    assert np.array_equal(diff, np.any(img_w != img_o, axis=-1))
    tear = w["tear_mask"]
    assert np.array_equal(tear, o["tear_mask"])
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
    for key in ("seed", "spp", "variant", "stimulus_id", "pair_id"):
        assert hw[key] == ho[key]
    assert hw["seed"] == "7" and hw["spp"] == "16"


def test06_exr_channels_and_header_round_trip_the_spec(pair):
    stim, result = pair
    p = result.pairs[0]
    chans, header = imageio.read_exr(p.with_tear.exr)
    assert {"R", "G", "B", "A", "tear_mask", "diff_mask", "depth.Z", "normal.X", "normal.Y",
            "normal.Z"} <= set(chans)
    spec = json.loads(header["fxgen_spec"])
    assert spec["tear"] == "with" and spec["time"] == 0.0
    del spec["tear"], spec["time"]
    assert spec == json.loads(json.dumps(stim.full))
    import mitsuba as mi
    import fxgen

    assert header["mitsuba_version"] == mi.__version__ and header["fxgen_version"] == fxgen.__version__
    # Depth: the camera-to-egg (or drop) distance where something is seen; normals face the camera.
    a = chans["A"] > 0.99
    z = chans["depth.Z"]
    assert np.all((z[a] > 295) & (z[a] < 345)) and abs(z[32, 32] - 310) < 1.5
    assert np.median(chans["normal.Z"][a]) > 0.9
    assert p.with_tear.png.stat().st_size > 0
    manifest = json.loads(result.manifest.read_text())
    assert manifest["stimulus_id"] == stim.id and manifest["pairs"][0]["pair_id"] == p.pair_id


def test07_same_spec_twice_gives_identical_exr_pixels(pair, face, drop_file, tmp_path):
    stim, result = pair
    again = render_stimulus(resolve(stim.spec, face=face), tmp_path, pair=False)
    assert again.stimulus_id == result.stimulus_id
    a, _ = imageio.read_exr(result.pairs[0].with_tear.exr)
    b, _ = imageio.read_exr(again.pairs[0].with_tear.exr)
    for c in ("R", "G", "B", "A", "tear_mask", "depth.Z"):
        assert np.array_equal(a[c], b[c]), c


def test08_cli_render_pair_and_bad_input_exit_codes(tmp_path, face, variant):
    from fxgen.cli import main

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
    assert len(list((tmp_path / "out").glob("*.exr"))) == 4
    assert main(["render", str(spec), "--out", str(tmp_path / "o2"), "--variant", "nope"]) == 2
    assert main(["render", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o3")]) == 2
    write_mesh(drop([0.0, 0.0, 86.0], 3.0), tmp_path / "drop.ply")  # now sunk in the skin
    assert main(["render", str(spec), "--out", str(tmp_path / "o4")]) == 2


def test09_scalar_mask_fallback_matches_llvm(tmp_path, variant):
    """The tear mask, depth and normals come out alike from the scalar ray-by-ray fallback."""
    import subprocess
    import sys
    from pathlib import Path

    probe = Path(__file__).with_name("_mask_probe.py")
    for v in ("scalar_rgb", variant):
        subprocess.run([sys.executable, str(probe), v, str(tmp_path)], check=True, timeout=300)
    s = np.load(tmp_path / "scalar_rgb.npz")
    j = np.load(tmp_path / f"{variant}.npz")
    assert s["mask"].sum() > 2
    assert np.abs(s["mask"] - j["mask"]).sum() <= 0.5  # at most two sub-pixel rays disagree
    assert np.allclose(s["depth"], j["depth"], atol=1e-2)
    assert np.allclose(s["normal"], j["normal"], atol=1e-3)


def test_skin_penetration_cropped_search_equals_whole_skin():
    """Searching only the skin near the points gives the whole-skin answer."""
    import trimesh

    from render.stimulus import skin_penetration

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
    from render.stimulus import skin_penetration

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
