"""[matching]: each pair's display exposure set so that the face in its without-tear image has
the target mean luminance; the EXRs stay as rendered, a pair's two images share the exposure,
and the displayed pair still differs only inside its difference mask."""

import json

import numpy as np
import OpenEXR
import pytest
from _stand_ins import CLOSE_CAMERA, drop_in_front, egg, write_mesh
from PIL import Image as PILImage

from cli.jobs import run_study
from fxgen.errors import InputError

TARGET = 0.18
#: One soft key light (its radiance set per level).
KEY = ('{ name = "key", shape = "rectangle", position = [-450.0, 380.0, 650.0], '
       'target = [0.0, 0.0, 0.0], size_mm = [500.0, 500.0]')


def _study(tmp_path, face, matching: bool):
    drop = write_mesh(drop_in_front(face, 10.0, 5.0), tmp_path / "drop.ply")
    cam = ", ".join(f"{k} = {json.dumps(v)}" for k, v in CLOSE_CAMERA.items())
    path = tmp_path / ("matched.toml" if matching else "plain.toml")
    path.write_text(f"""
name = "{'matched' if matching else 'plain'}"
[base]
camera = {{ {cam} }}
render = {{ resolution = [32, 32], spp = 4 }}
[factors]
tears = [ [{{ kind = "mesh", name = "drop", path = "{drop}" }}] ]
times = [0.0]
[[vary]]
name = "light"
key = "lights"
levels = [ {{ lights = [ {KEY}, radiance = [6.0, 6.0, 6.0] }} ] }},
           {{ lights = [ {KEY}, radiance = [2.0, 2.0, 2.0] }} ] }} ]
labels = ["bright", "dim"]
""" + (f"[matching]\nface_luminance = {TARGET}\n" if matching else ""))
    return path


def _exr_rgba(path):
    return np.asarray(OpenEXR.File(str(path)).channels()["RGBA"].pixels)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, variant):
    tmp = tmp_path_factory.mktemp("matching")
    face = egg(4)
    out = {}
    for matching in (False, True):
        folder = tmp / ("matched" if matching else "plain")
        run_study(_study(tmp, face, matching), folder, face=face)
        out[matching] = (folder, json.loads((folder / "manifest.json").read_text()))
    return out


@pytest.mark.slow
def test01_every_face_is_shown_at_the_target_luminance(runs):
    plain_dir, plain = runs[False]
    folder, matched = runs[True]
    rows = {r["image_id"]: r for r in matched["images"]}
    without = [r for r in matched["images"] if r["tear"] == "without"]
    assert len(without) == 2
    # One rig lights the face three times as brightly; matched, each is shown at the target.
    ys = [r["face_luminance"] for r in without]
    assert max(ys) / min(ys) > 2.0
    for r in without:
        assert r["exposure_ev"] == round(float(np.log2(TARGET / r["face_luminance"])), 4)
        assert abs(r["face_luminance_shown"] - TARGET) < 0.02  # the display clips a little
    for p in matched["pairs"]:  # a pair's two images share the exposure
        assert rows[p["with_image"]]["exposure_ev"] == rows[p["without_image"]]["exposure_ev"]
    # Without [matching] no row has the columns, and the EXRs are the same either way.
    assert all("exposure_ev" not in r for r in plain["images"])
    by_label = {r["label"]: r for r in plain["images"]}
    for r in matched["images"]:
        a = _exr_rgba(folder / "stimuli" / r["exr"])
        b = _exr_rgba(plain_dir / "stimuli" / by_label[r["label"]]["exr"])
        assert np.array_equal(a, b)


def test02_the_shown_pair_differs_only_inside_its_difference_mask(runs):
    folder, matched = runs[True]
    rows = {r["image_id"]: r for r in matched["images"]}
    for p in matched["pairs"]:
        w, o = rows[p["with_image"]], rows[p["without_image"]]
        a = np.asarray(PILImage.open(folder / "stimuli" / w["png"]))
        b = np.asarray(PILImage.open(folder / "stimuli" / o["png"]))
        diff = np.asarray(OpenEXR.File(str(folder / "stimuli" / w["exr"])).channels()["diff_mask"].pixels) > 0
        assert diff.any() and np.array_equal(a[~diff], b[~diff])
        assert p["tear_pixels"] > 0


def test03_a_target_outside_0_1_is_refused_naming_the_key(tmp_path, variant):
    face = egg(2)
    path = _study(tmp_path, face, True)
    path.write_text(path.read_text().replace(f"face_luminance = {TARGET}", "face_luminance = 1.5"))
    with pytest.raises(InputError, match="matching.face_luminance"):
        run_study(path, tmp_path / "out", face=face)
    assert not (tmp_path / "out").exists()
