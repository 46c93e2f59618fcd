"""Studies: a factor grid to pairs, manifests, experiment files and a gallery; resumable."""

import csv
import hashlib
import json
import re

import pytest

from _stand_ins import two_drop_study
from cli.jobs import run_study
from fxgen.errors import InputError
from fxgen.spec.study import expand, load_study


def _study(tmp_path, face, extra=""):
    return two_drop_study(tmp_path, face, extra=extra)


@pytest.fixture(scope="module")
def study_run(face, tmp_path_factory, variant):
    tmp = tmp_path_factory.mktemp("study")
    path = _study(tmp, face)
    out = tmp / "out"
    info = run_study(path, out, face=face)
    return path, out, info


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test01_grid_expands_to_every_combination(tmp_path, face):
    path = _study(tmp_path, face)
    study, _ = load_study(path)
    grid = expand(study)
    assert len(grid) == 2 and [lv["tear_level"] for lv, _ in grid] == [0, 1]
    assert all(spec["times"] == [0.0] and spec["render"]["spp"] == 4 for _, spec in grid)


def test02_run_writes_pairs_manifests_and_exports(study_run):
    _, out, info = study_run
    # Two pairs share their without-tear image (the same still egg): three images in all.
    assert info["images"] == 3 and info["pairs"] == 2 and info["rendered"] == 2
    manifest = json.loads((out / "manifest.json").read_text())
    rows = manifest["images"]
    assert len(rows) == 3 and sorted(r["tear"] for r in rows) == ["with", "with", "without"]
    assert len({r["image_id"] for r in rows}) == 3
    for r in rows:  # every file is there and is what the manifest says
        assert _sha(out / "stimuli" / r["png"]) == r["png_sha256"]
        assert _sha(out / "stimuli" / r["exr"]) == r["exr_sha256"]
        assert r["image_id"] in r["png"] and r["png"].startswith("average_neutral_")
    without = next(r for r in rows if r["tear"] == "without")
    assert "tear_pixels" not in without and without["tears"] == ""
    with open(out / "manifest.csv") as fh:
        assert [r["image_id"] for r in csv.DictReader(fh)] == [r["image_id"] for r in rows]
    with open(out / "pairs.csv") as fh:
        pairs = list(csv.DictReader(fh))
    assert len(pairs) == 2 and len({p["without_image"] for p in pairs}) == 1
    ids = {r["image_id"] for r in rows}
    for p in pairs:  # pairs are identical outside their difference mask, and differ at the tear
        assert {p["with_image"], p["without_image"]} <= ids
        assert float(p["max_abs_diff_outside_diff_mask"]) == 0.0
        assert float(p["tear_pixels"]) > 1 and float(p["mean_abs_diff_in_tear"]) > 0
        # FLIP sees the difference, most of all where the tear is.
        assert 0 < float(p["flip_mean"]) < float(p["flip_mean_in_tear"]) <= 1
    ex = out / "exports"  # every image once, named from the file's own folder
    with open(ex / "psychopy_conditions_all.csv") as fh:
        cond = list(csv.DictReader(fh))
    assert len(cond) == 3 and all((ex / c["image_file"]).is_file() for c in cond)
    assert sorted(c["tear"] for c in cond) == ["with", "with", "without"]
    js = json.loads((ex / "jspsych_timeline_all.json").read_text())
    assert [t["image_file"] for t in js["timeline_variables"]] == [c["image_file"] for c in cond]
    assert js["preload"] == sorted({t["stimulus"] for t in js["timeline_variables"]})
    # its two pairs share their without-tear image: one group, which two lists cannot split
    # evenly, so by default only the list of every image
    assert (ex / "experiment_all.html").is_file() and not (ex / "experiment_A.html").exists()
    page = (out / "index.html").read_text()
    srcs = re.findall(r"src='([^']+)'", page)
    assert sorted(set(srcs)) == sorted(f"stimuli/{r['png']}" for r in rows)
    assert len(srcs) == 4 and all((out / s).is_file() for s in srcs)
    run = json.loads((out / "run.json").read_text())
    assert run["images"] == 3 and run["variant"]
    assert len(list((out / ".fxgen" / "records").glob("*.json"))) == 2


def test03_a_second_run_reuses_what_matches_and_redoes_what_does_not(study_run, face):
    path, out, _ = study_run
    again = run_study(path, out, face=face)
    assert again["rendered"] == 0 and again["reused"] == 2
    rows = json.loads((out / "manifest.json").read_text())["images"]
    victim_row = next(r for r in rows if r["tear"] == "with")
    victim = out / "stimuli" / victim_row["png"]
    victim.write_bytes(b"not a png")
    third = run_study(path, out, face=face)
    assert third["rendered"] == 1 and third["reused"] == 1
    assert _sha(victim) == victim_row["png_sha256"]  # rendered again, to the same bits


def test03b_a_folder_belongs_to_one_study(study_run, face, tmp_path):
    path, out, _ = study_run
    other = tmp_path / "other.toml"
    other.write_text(path.read_text().replace('name = "tiny"', 'name = "other"'))
    before = sorted(p.name for p in (out / "stimuli").iterdir())
    with pytest.raises(InputError, match=r"holds study 'tiny', not 'other'.*--replace"):
        run_study(other, out, face=face)
    assert sorted(p.name for p in (out / "stimuli").iterdir()) == before
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("my own file")
    with pytest.raises(InputError, match="not empty and holds no fxgen study"):
        run_study(path, tmp_path / "mine", face=face)
    taken = run_study(other, tmp_path / "taken", face=face)
    replaced = run_study(path, tmp_path / "taken", face=face, replace=True)
    assert taken["rendered"] == replaced["rendered"] == 2
    assert json.loads((tmp_path / "taken" / "manifest.json").read_text())["study"] == "tiny"


@pytest.mark.parametrize("extra, expected", [
    ("expressions = [[], ['grin']]\n", r"stimulus 2.*grin"),
    ("faces = []\n", r"factors.faces"),
    ("colour = 1\n", r"factors.colour"),
])
def test04_bad_studies_name_the_file_and_key(tmp_path, face, extra, expected):
    path = _study(tmp_path, face, extra)
    with pytest.raises(InputError, match=rf"study.toml.*{expected}"):
        run_study(path, tmp_path / "out", face=face)
    assert not (tmp_path / "out").exists()  # nothing rendered or half-written


def test05_factor_keys_in_base_and_empty_tear_levels_are_refused(tmp_path, face):
    path = _study(tmp_path, face)
    text = path.read_text()
    path.write_text(text.replace("[base]\n", "[base]\ntimes = [1.0]\n"))
    with pytest.raises(InputError, match=r"study.toml.*base.*times belong in \[factors\]"):
        load_study(path)
    path.write_text(text.replace("tears = [ [", "tears = [ [], ["))
    with pytest.raises(InputError, match=r"factors.tears.*no tear"):
        load_study(path)


def test_photographs_add_the_realism_task_and_a_bad_one_is_refused_first(tmp_path, face,
                                                                          variant, capsys):
    """``photographs`` (``--photographs`` on the command line) add norming_realism.html with
    copies of the photographs; a missing or non-image file is refused before anything renders
    (exit 2, naming it, nothing written)."""
    import numpy as np
    from PIL import Image as PILImage

    from cli.main import main

    photo = tmp_path / "real.png"
    PILImage.fromarray(np.full((8, 8, 3), 128, np.uint8)).save(photo)
    path = _study(tmp_path, face)
    out = tmp_path / "out"
    run_study(path, out, face=face, photographs=[photo])
    page = (out / "exports" / "norming_realism.html").read_text()
    assert "photographs/001_real.png" in page
    assert (out / "exports" / "photographs" / "001_real.png").read_bytes() == photo.read_bytes()
    bad = tmp_path / "notes.txt"
    bad.write_text("x")
    for given in (tmp_path / "missing.jpg", bad):
        assert main(["study", str(path), "--out", str(tmp_path / "cli"), "--photographs",
                     str(given)]) == 2
        assert f"--photographs {given}: expected an image file" in capsys.readouterr().err
    assert not (tmp_path / "cli").exists()
