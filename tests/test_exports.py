"""A study's experiment files (``outputs.exports``): paths that resolve from each file's own
folder, counterbalanced lists, a codebook that matches the files, and pages that run in jsPsych
from disk (headless Chromium, ``file://``), stopping with a message when an image is missing.

The study folder here is written by fxgen's own writers (``outputs.results.write_image``,
``outputs.study.StudyFolder.write_summary``) with the rows ``fxgen study`` puts in its manifest
for a grid like ``scenes/studies/tears_closeup.toml`` (2 faces x neutral/sad x 2 tears x 2
times: 16 pairs sharing 6 without-tear images, 22 images), so it has the real layout without a
render.
"""

import csv
import hashlib
import html
import io
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest
from _programs import chromium

from outputs.exports import (FACTORS, codebook, image_trials, jspsych_version, study_trials,
                             two_lists, write_exports)
from outputs.results import image_stem, write_image
from outputs.study import StudyFolder

FACES = ("seed3-tone0.35", "seed8-tone0.7")
EXPRESSIONS = ("neutral", "sad")
TEARS = ("shed_left", "drip_left")
TIMES = (0.3, 0.45)
LISTS = ("all", "A", "B")


def _id(*key) -> str:
    return hashlib.sha256(repr(key).encode()).hexdigest()[:16]


def _image(folder, label, key, k, tear):
    rgba = np.ones((24, 24, 4), np.float32)
    rgba[..., :3] = np.random.default_rng(k).random(3) * 0.8  # one flat colour per image
    image_id = _id(*key)
    w = write_image(folder, image_stem(label, image_id), rgba, channels={}, header={},
                    exposure_ev=0.0, background=(0.18, 0.18, 0.18), bits=8)
    return {"image_id": image_id, "label": label, "tear": tear, "time": key[-1], "png": w.png,
            "exr": w.exr, "png_sha256": w.png_sha256, "exr_sha256": w.exr_sha256}


def _grid(folder, *, share=True):
    """The images and pairs ``run_study`` gives for the grid: a still (neutral) face's
    without-tear image is shared by its pairs at every time and tear, a sad face's by its pairs
    at one time (``share=False``: every pair its own)."""
    folder.mkdir(parents=True, exist_ok=True)
    images, pairs = {}, []
    for (f, face), expr, tears in itertools.product(enumerate(FACES), EXPRESSIONS, TEARS):
        for t in TIMES:
            levels = {"face": f, "face_label": face, "expressions": expr}
            with_key = (face, expr, tears, t)
            without_key = ((face, expr, "without") + ((t,) if expr != "neutral" else (TIMES[0],))
                           if share else (face, expr, tears, "without", t))
            for key, tear in ((with_key, "with"), (without_key, "without")):
                if _id(*key) not in images:
                    label = "_".join(str(k) for k in key) + f"_{tear}"
                    row = _image(folder, label, key, len(images), tear)
                    images[row["image_id"]] = {**row, **levels,
                                               "tears": tears if tear == "with" else ""}
            pairs.append({"pair_id": _id("pair", *with_key), "stimulus_id": _id(face, expr, tears),
                          "time": t, "with_image": _id(*with_key),
                          "without_image": _id(*without_key), "tear_pixels": 9.0,
                          "differing_pixels": 20, "face_label": face, "expressions": expr,
                          "tears": tears})
    return list(images.values()), pairs


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A study folder (22 images in 16 pairs) with its exports; (folder, images, pairs)."""
    out = tmp_path_factory.mktemp("exports") / "tears"
    sf = StudyFolder(out, "tears")
    sf.claim()
    images, pairs = _grid(sf.stimuli)
    sf.write_summary(description="a grid", spec={}, images=images, pairs=pairs,
                     run={"variant": "scalar_rgb"})
    return out, images, pairs


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _page_info(path):
    text = Path(path).read_text()
    return json.loads(re.search(r"id='fxgen-page'>\n(.*?)\n</script>", text, re.S).group(1))


# -- files and paths -----------------------------------------------------------------------------


def test01_every_path_resolves_from_the_folder_of_the_file_that_names_it(study):
    out, images, _ = study
    ex = out / "exports"
    assert sorted(p.name for p in ex.iterdir()) == sorted(
        [f"psychopy_conditions_{n}.csv" for n in LISTS]
        + [f"jspsych_timeline_{n}.json" for n in LISTS]
        + [f"experiment_{n}.html" for n in LISTS]
        + ["norming_sadness.html", "codebook.csv", "README.md", "jspsych"])
    for name in LISTS:
        conditions = ex / f"psychopy_conditions_{name}.csv"
        rows = _csv(conditions)  # read back as PsychoPy would: paths from the file's own folder
        assert rows and all(r["image_file"].startswith("../stimuli/") for r in rows)
        assert all((conditions.parent / r["image_file"]).is_file() for r in rows)
        assert {r["list_name"] for r in rows} == {name}
        timeline = ex / f"jspsych_timeline_{name}.json"
        js = json.loads(timeline.read_text())
        stimuli = [v["stimulus"] for v in js["timeline_variables"]]
        files = [v["image_file"] for v in js["timeline_variables"]]
        assert files == [r["image_file"] for r in rows]
        assert js["preload"] == sorted(set(stimuli))
        assert all((timeline.parent / unquote(s)).is_file() for s in stimuli)
    for page in ex.glob("*.html"):
        info, text = _page_info(page), page.read_text()
        assert info["images"] and all((page.parent / unquote(s)).is_file() for s in info["images"])
        local = re.findall(r"(?:src|href)='([^']+)'", text)
        assert len(local) == 6 and all((page.parent / s).is_file() for s in local)
        assert "http://" not in text and "https://" not in text  # nothing from the network
    # The gallery beside them names images from the study folder.
    gallery = (out / "index.html").read_text()
    assert all((out / s).is_file() for s in re.findall(r"src='([^']+)'", gallery))
    links = re.findall(r"href='([^']+)'", gallery)
    assert sorted(links) == sorted(f"exports/{p.name}" for p in ex.glob("*.html"))


def test02_jspsych_is_vendored_with_its_licence_and_version(study):
    out, _, _ = study
    vendored = out / "exports" / "jspsych"
    record = json.loads((vendored / "VERSIONS.json").read_text())
    assert record["packages"]["jspsych"]["version"] == jspsych_version() == "8.3.0"
    for info in record["packages"].values():
        for name, sha in info["files"].items():
            assert hashlib.sha256((vendored / name).read_bytes()).hexdigest() == sha, name
    licence = (vendored / "LICENSE.txt").read_text()
    assert "MIT" in licence and "Joshua R. de Leeuw" in licence and "David Bau" in licence
    assert "@font-face" not in (vendored / "jspsych.css").read_text()


# -- lists -----------------------------------------------------------------------------------------


def _lists(study):
    out, _, _ = study
    return {n: _csv(out / "exports" / f"psychopy_conditions_{n}.csv") for n in LISTS}


def test03_each_list_holds_one_image_of_every_pair_and_never_both(study):
    _, images, pairs = study
    lists = _lists(study)
    assert sorted(r["image_id"] for r in lists["all"]) == sorted(im["image_id"] for im in images)
    for name in ("A", "B"):
        rows = lists[name]
        ids = {r["image_id"] for r in rows}
        for p in pairs:  # never both images of a pair, as files
            assert (p["with_image"] in ids) + (p["without_image"] in ids) == 1, (name, p["pair_id"])
        # A trial per pair, showing one of its images.
        assert sorted(r["pair_ids"] for r in rows) == sorted(p["pair_id"] for p in pairs)
        by_pair = {p["pair_id"]: p for p in pairs}
        assert all(r["image_id"] in (by_pair[r["pair_ids"]]["with_image"],
                                     by_pair[r["pair_ids"]]["without_image"]) for r in rows)
        # Half the with-tear images each (16 pairs: 8 and 8), as many without-tear trials.
        tears = [r["tear"] for r in rows]
        assert tears.count("with") == tears.count("without") == 8
        assert sorted(int(r["list_order"]) for r in rows) == list(range(1, 17))
    assert {r["image_id"] for r in lists["A"]} | {r["image_id"] for r in lists["B"]} == {
        im["image_id"] for im in images}


def test03b_without_shared_images_pair_k_even_puts_its_tear_in_list_A(tmp_path):
    images, pairs = _grid(tmp_path / "stimuli", share=False)
    rows = two_lists(image_trials(images, pairs), pairs)
    side = {r["image_id"]: r["list_name"] for r in rows}
    assert len(side) == len(rows) == 2 * len(pairs)
    for k, p in enumerate(pairs):
        assert side[p["with_image"]] == ("A" if k % 2 == 0 else "B")
        assert side[p["without_image"]] == ("B" if k % 2 == 0 else "A")


def test03c_the_design_sets_the_lists_repetitions_and_order_and_vary_factors_get_codes(study):
    _, images, pairs = study
    # A tear factor (on with-tear images only) and one on every image, as [[vary]] makes them.
    rows = [{**im, "view": "close" if k % 3 else "far"}
            | ({"width": ["10", "2.5"][k % 2]} if im["tear"] == "with" else {})
            for k, im in enumerate(images)]
    one = study_trials(rows, pairs, design={"lists": "all"}, factors=["width", "view"])
    assert {r["list_name"] for r in one} == {"all"} and len(one) == len(images)
    assert {(r["width"], r["width_code"]) for r in one} == {("n/a", 0), ("2.5", 1), ("10", 2)}
    assert {(r["view"], r["view_code"]) for r in one} == {("close", 1), ("far", 2)}
    assert list(one[0])[list(one[0]).index("time_code") + 1:][:4] == [
        "width", "width_code", "view", "view_code"]
    book = codebook(one, FACTORS + (("width", "width", "width_code"),))
    assert [b["label"] for b in book if b["factor"] == "width"] == ["n/a", "2.5", "10"]
    twice = study_trials(rows, pairs, design={"repetitions": 2, "shuffle_seed": 5})
    again = study_trials(rows, pairs, design={"repetitions": 2, "shuffle_seed": 5})
    other = study_trials(rows, pairs, design={"repetitions": 2, "shuffle_seed": 6})
    assert [r["image_id"] for r in twice] == [r["image_id"] for r in again]
    assert [r["image_id"] for r in twice] != [r["image_id"] for r in other]
    assert len([r for r in twice if r["list_name"] == "A"]) == 2 * len(pairs)
    with pytest.raises(ValueError, match="vary.name.*factor 'list_name'"):
        study_trials(rows, pairs, factors=["list_name"])


def test04_codes_stand_beside_labels_and_the_codebook_matches_every_file(study):
    out, _, _ = study
    book = _csv(out / "exports" / "codebook.csv")
    assert list(book[0]) == ["factor", "label_column", "code_column", "code", "label", "note"]
    labels = {(b["code_column"], b["code"]): b["label"] for b in book}
    assert len(labels) == len(book)
    by_factor = {f: {b["label"]: int(b["code"]) for b in book if b["factor"] == f}
                 for f, _, _ in FACTORS}
    assert by_factor["tear"] == {"with": 1, "without": 0}
    assert by_factor["face"] == {FACES[0]: 1, FACES[1]: 2}  # the study's order of faces
    assert by_factor["expressions"] == {"neutral": 1, "sad": 2}  # sorted
    assert by_factor["tears"] == {"none": 0, "drip_left": 1, "shed_left": 2}
    assert by_factor["time"] == {"": 0, "0.3": 1, "0.45": 2}
    seen = set()
    for name, rows in _lists(study).items():
        for r in rows:
            for factor, label_col, code_col in FACTORS:
                assert labels[(code_col, r[code_col])] == r[label_col], (name, factor, r)
                seen.add((code_col, r[code_col]))
    for page in (out / "exports").glob("*.html"):
        for trial in _page_info(page)["trials"]:
            for _, label_col, code_col in FACTORS:
                value = trial["data"][label_col]
                assert labels[(code_col, str(trial["data"][code_col]))] == (
                    "" if value is None else str(value))
    assert seen == set(labels)  # every code in the codebook is used
    # A still face's without-tear image is the same at both times: no time, code 0.
    still = [r for r in _lists(study)["all"]
             if r["expressions"] == "neutral" and r["tear"] == "without"]
    assert len(still) == 2 and all(r["time_s"] == "" and r["time_code"] == "0" for r in still)
    assert codebook([]) == []


def test05_a_rewrite_replaces_its_own_files_and_leaves_the_researchers(study, tmp_path):
    out, images, pairs = study
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    ex = copy / "exports"
    (ex / "my_experiment.psyexp").write_text("<PsychoPy2experiment/>")
    (ex / "psychopy_conditions.csv").write_text("image\nstimuli/x.png\n")  # the old layout's
    record = copy / ".fxgen" / "exports.json"
    assert (ex / "experiment_B.html").name in json.loads(record.read_text())["files"]
    trials = [t for t in study_trials(images, pairs) if t["list_name"] != "B"]
    names = write_exports(copy, trials, study="tears", record=record)
    assert not (ex / "experiment_B.html").exists() and (ex / "experiment_A.html").is_file()
    files = sorted(str(p.relative_to(ex)) for p in ex.rglob("*") if p.is_file())
    assert files == sorted([*names, "my_experiment.psyexp"])
    assert json.loads(record.read_text())["files"] == sorted(names)
    with pytest.raises(ValueError, match="list name 'a b'"):
        write_exports(copy, [{**trials[0], "list_name": "a b"}], study="tears", record=record)
    assert sorted(str(p.relative_to(ex)) for p in ex.rglob("*") if p.is_file()) == files


# -- the pages, run from disk --------------------------------------------------------------------


def _chromium_dom(cmd, env, timeout=30) -> str | None:
    """Chromium's dumped DOM, or None when it hung (its whole process group is ended)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=env, start_new_session=True)
    try:
        return proc.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return None


def _run_page(page: Path, tmp_path: Path, query="autorun=1"):
    """Open ``page`` from disk in headless Chromium with ``?query``; (title, data rows or None,
    downloaded CSV files, the page's DOM). A fresh profile and home each time: downloads land
    in ``<tmp_path>/<k>/home/Downloads``. A run that hangs is tried once more: a page that
    stalls still has its DOM dumped when the virtual time runs out, so a hang is Chromium's
    (a download, ``&save=1``, can stall its virtual time now and then)."""
    for attempt in range(2):
        home = tmp_path / f"run{attempt}" / "home"
        home.mkdir(parents=True, exist_ok=True)
        cmd = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
               f"--user-data-dir={home.parent / 'profile'}", "--virtual-time-budget=60000",
               "--dump-dom", f"{page.resolve().as_uri()}?{query}"]
        dom = _chromium_dom(cmd, {**os.environ, "HOME": str(home)})
        if dom is not None:
            break
    else:
        pytest.fail(f"headless Chromium hung twice on {page.name}?{query}")
    title = re.search(r"<title>(.*?)</title>", dom, re.S)
    data = re.search(r'<pre id="fxgen-data">(.*?)</pre>', dom, re.S)
    rows = list(csv.DictReader(io.StringIO(html.unescape(data.group(1))))) if data else None
    return (html.unescape(title.group(1)) if title else None, rows,
            sorted((home / "Downloads").glob("*.csv")), dom)


def _shown(dom: str) -> str:
    """What the page shows: its body up to the inlined settings and scripts."""
    return dom[dom.index("<body"):dom.index("<!-- SETTINGS")]


@pytest.mark.parametrize("name", ["A", "all"])
def test06_experiment_page_runs_every_trial_from_disk_with_every_image_loaded(study, tmp_path,
                                                                              name):
    out, _, _ = study
    expected = _csv(out / "exports" / f"psychopy_conditions_{name}.csv")
    title, rows, downloads, dom = _run_page(out / "exports" / f"experiment_{name}.html", tmp_path,
                                            "autorun=1&save=1")
    n, m = len(expected), len({r["image_id"] for r in expected})
    assert title == f"done {n} trials, {m} images loaded, 0 failed, 0 blank"
    trials = [r for r in rows if r["phase"] == "trial"]
    assert sorted(r["image_id"] for r in trials) == sorted(r["image_id"] for r in expected)
    assert sum(r["phase"] == "fixation" for r in rows) == n
    for r in trials:  # shown with its pixels, answered, every factor in the data
        assert int(r["image_natural_width"]) == 24 and r["judgement"] in ("sad", "not sad")
        for _, label_col, code_col in FACTORS:
            assert label_col in r and code_col in r
        assert r["list_name"] == name and r["study"] == "tears" and r["order_seed"]
        assert r["jspsych_version"] == jspsych_version()
    preload = next(r for r in rows if r["phase"] == "preload")
    assert preload["success"] == "true"
    # The data are saved at the end, as the browser's download (which headless Chromium may
    # not have finished writing when it exits: checked where it has).
    saved = re.search(r"saved as <code>(tears_experiment_" + name + r"_\w+\.csv)</code>",
                      _shown(dom))
    assert saved and "could not be saved" not in _shown(dom)
    for path in downloads:
        assert path.name == saved.group(1)
        assert len([r for r in _csv(path) if r["phase"] == "trial"]) == n


@pytest.mark.slow
def test07_norming_rates_every_image_1_to_7_in_an_order_its_seed_repeats(study, tmp_path):
    out, images, _ = study
    page = out / "exports" / "norming_sadness.html"
    orders = []
    for k, seed in enumerate(("11", "11", "12")):
        title, rows, _, _ = _run_page(page, tmp_path / str(k), f"autorun=1&seed={seed}")
        assert title == f"done {len(images)} trials, {len(images)} images loaded, 0 failed, 0 blank"
        trials = [r for r in rows if r["phase"] == "trial"]
        assert sorted(r["image_id"] for r in trials) == sorted(im["image_id"] for im in images)
        assert all(r["order_seed"] == seed and 1 <= int(r["sadness"]) <= 7 for r in trials)
        assert all(r["tear_code"] in ("0", "1") and r["face_label"] in FACES for r in trials)
        orders.append([r["image_id"] for r in trials])
    assert orders[0] == orders[1] != orders[2]


def test08_a_missing_image_stops_the_page_with_a_message_naming_it(study, tmp_path):
    out, _, _ = study
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    rows = _csv(copy / "exports" / "psychopy_conditions_B.csv")
    missing = rows[0]["image_file"]
    (copy / "exports" / missing).unlink()
    title, data, downloads, dom = _run_page(copy / "exports" / "experiment_B.html", tmp_path)
    assert title == f"failed: 1 of {len({r['image_id'] for r in rows})} images could not be loaded"
    status = re.search(r'<div id="fxgen-status"[^>]*>(.*?)</div>', dom, re.S).group(1)
    assert missing in html.unescape(status) and "cannot run" in status
    assert "hidden" not in re.search(r'<div id="fxgen-status"[^>]*>', dom).group(0)
    assert data is None and "saved as" not in _shown(dom)  # no trial ran, nothing saved


def test09_photographs_make_a_realism_task_among_the_renders(study, tmp_path):
    out, images, _ = study
    copy = tmp_path / "study"
    shutil.copytree(out, copy)
    photo = copy / "stimuli" / images[0]["png"]
    shutil.copyfile(photo, tmp_path / "portrait 1.png")
    names = write_exports(copy, study_trials(images, []), study="tears",
                          photographs=[tmp_path / "portrait 1.png"])
    assert "photographs/001_portrait-1.png" in names and "norming_realism.html" in names
    book = _csv(copy / "exports" / "codebook.csv")
    assert {(b["code"], b["label"]) for b in book if b["factor"] == "source"} == {
        ("0", "render"), ("1", "photograph")}
    title, rows, _, _ = _run_page(copy / "exports" / "norming_realism.html", tmp_path)
    n = len(images) + 1
    assert title == f"done {n} trials, {n} images loaded, 0 failed, 0 blank"
    trials = [r for r in rows if r["phase"] == "trial"]
    assert sorted(r["source"] for r in trials).count("photograph") == 1
    assert all(r["judged_source"] in ("photograph", "rendering") for r in trials)
    with pytest.raises(ValueError, match="photograph .*expected an image file"):
        write_exports(copy, study_trials(images, []), study="tears",
                      photographs=[copy / "manifest.json"])


def test10_every_column_fxgen_writes_is_reserved_from_factor_names():
    """A [[vary]] factor may not be named like a column of the manifests or the experiment
    files (it would overwrite it)."""
    from fxgen.spec.study import _RESERVED_COLUMNS
    from outputs.exports import _COLUMNS

    assert _COLUMNS <= _RESERVED_COLUMNS, sorted(_COLUMNS - _RESERVED_COLUMNS)
