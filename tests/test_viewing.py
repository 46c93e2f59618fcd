"""A study's ``[viewing]``: each image's size in degrees of visual angle at the stated distance,
in the manifests and the experiment files; without it nothing changes, and no id depends on
it."""

import csv
import json
import math

import numpy as np
import pytest

from fxgen.errors import InputError
from fxgen.spec.study import Viewing, load_study, resolve_study, visual_angle_deg
from outputs.exports import SIZE_COLUMNS
from outputs.study import StudyFolder

BASE = """
name = "t"
[base]
camera = { preset = "eye_closeup_l" }
lights = { preset = "studio" }
render = { preset = "draft", resolution = [32, 32], spp = 4 }
[factors]
faces = [ { seed = 3 } ]
expressions = [ ["sad"] ]
tears = [ ["shed_left"], ["drip_left"] ]
times = [0.6]
"""
VIEWING = "\n[viewing]\ndistance_cm = 57\npixels_per_cm = 37.8\n"


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write(tmp_path, text, name="study.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# -- the formula and the display ----------------------------------------------------------------


def test01_visual_angle_is_the_exact_formula():
    # 1 cm at 57.29 cm (= 180 / pi) subtends one degree
    assert abs(visual_angle_deg(1.0, 57.29) - 1.0) < 1e-3
    assert visual_angle_deg(2.0, 1.0) == pytest.approx(90.0)  # 2 atan(1)
    # the exact angle, not the small-angle s / d: 40 cm at 57 cm is 38.67 deg, not 40.21
    assert visual_angle_deg(40.0, 57.0) == pytest.approx(38.6696, abs=1e-4)
    assert visual_angle_deg(40.0, 57.0) < math.degrees(40.0 / 57.0) - 1.5


def test02_the_two_ways_of_giving_pixel_density_agree_and_scale_scales():
    density = Viewing(distance_cm=57, pixels_per_cm=37.8)
    screen = Viewing(distance_cm=57, screen_width_cm=50.0, screen_width_px=1890)
    assert screen.density == pytest.approx(37.8)
    assert density.image_size(384, 256) == screen.image_size(384, 256)
    size = density.image_size(384, 256)
    assert size["width_cm"] == round(384 / 37.8, 3)
    assert size["width_deg"] == round(math.degrees(2 * math.atan(384 / 37.8 / 2 / 57)), 3)
    assert size["height_deg"] == round(math.degrees(2 * math.atan(256 / 37.8 / 2 / 57)), 3)
    double = Viewing(distance_cm=57, pixels_per_cm=37.8, scale=2.0)
    assert double.size_cm(384) == pytest.approx(2 * density.size_cm(384))
    assert double.degrees(384) == pytest.approx(visual_angle_deg(2 * 384 / 37.8, 57))


@pytest.mark.parametrize("table, message", [
    ("distance_cm = -57\npixels_per_cm = 37.8", r"key 'viewing.distance_cm': .*greater than 0"),
    ("distance_cm = 57\npixels_per_cm = 0", r"key 'viewing.pixels_per_cm': .*greater than 0"),
    ("distance_cm = 57\npixels_per_cm = inf", r"key 'viewing.pixels_per_cm': .*finite"),
    ("distance_cm = 57\npixels_per_cm = 37.8\nscale = -1", r"key 'viewing.scale': .*greater"),
    ("distance_cm = 57\nscreen_width_cm = 50\nscreen_width_px = -1890",
     r"key 'viewing.screen_width_px': .*greater than 0"),
    ("distance_cm = 57\npixels_per_cm = '96 dpi'", r"key 'viewing.pixels_per_cm': .*number"),
    # both ways, neither, half of the second
    ("distance_cm = 57\npixels_per_cm = 37.8\nscreen_width_cm = 50\nscreen_width_px = 1890",
     (r"key 'viewing': give the pixel density one way: 'viewing.pixels_per_cm', or "
      r"'viewing.screen_width_cm' and 'viewing.screen_width_px', not both")),
    ("distance_cm = 57", (r"key 'viewing': give the display's pixel density: "
                          r"'viewing.pixels_per_cm' .*or 'viewing.screen_width_cm' and "
                          r"'viewing.screen_width_px'")),
    ("distance_cm = 57\nscreen_width_cm = 50", r"key 'viewing': 'viewing.screen_width_px' is missing"),
    ("pixels_per_cm = 37.8", r"key 'viewing.distance_cm': Field required"),
    ("distance_cm = 57\ndpi = 96", r"key 'viewing.dpi': unknown key"),
])
def test03_bad_viewing_tables_name_the_file_and_key(tmp_path, table, message):
    path = _write(tmp_path, BASE + "\n[viewing]\n" + table + "\n")
    with pytest.raises(InputError, match=r"study.toml: " + message):
        load_study(path)


def test04_viewing_changes_no_id(tmp_path):
    plain = resolve_study(_write(tmp_path, BASE, "plain.toml"))[1]
    shown = resolve_study(_write(tmp_path, BASE + VIEWING, "shown.toml"))[1]
    assert [s.stimulus.id for s in plain] == [s.stimulus.id for s in shown]
    def ids(stimuli):
        return [(s.stimulus.image_id(t, w), s.stimulus.pair_id(t))
                for s in stimuli for t in s.stimulus.times for w in (True, False)]

    assert ids(plain) == ids(shown)
    study, _ = load_study("demo")  # the example states its viewing: 57 cm, 96 dpi
    assert study.viewing == Viewing(distance_cm=57, pixels_per_cm=37.8)
    assert load_study(_write(tmp_path, BASE, "none.toml"))[0].viewing is None


# -- the files ------------------------------------------------------------------------------------


def _fake_rows():
    """Manifest rows as ``fxgen study`` writes them, for one pair (no render)."""
    image = {"label": "x", "time": 0.6, "png": "x.png", "exr": "x.exr", "png_sha256": "0",
             "exr_sha256": "0", "spp": 4, "seed": 0, "resolution": "48x32", "face": 0,
             "face_label": "seed3", "expressions": "sad"}
    images = [{**image, "image_id": "w1", "tear": "with", "tears": "shed_left"},
              {**image, "image_id": "o1", "tear": "without", "tears": ""}]
    pairs = [{"pair_id": "p1", "stimulus_id": "s1", "time": 0.6, "with_image": "w1",
              "without_image": "o1", "tear_pixels": 1.0, "differing_pixels": 2,
              "face_label": "seed3", "expressions": "sad", "tears": "shed_left"}]
    return images, pairs


def _summary(tmp_path, spec):
    images, pairs = _fake_rows()
    folder = StudyFolder(tmp_path / "out", "t")
    folder.claim()
    folder.write_summary(description="d", spec=spec, images=images, pairs=pairs, run={})
    return folder.path


def test05_without_viewing_no_table_changes(tmp_path):
    study, _ = load_study(_write(tmp_path, BASE))
    spec = study.model_dump(mode="json")
    assert spec["viewing"] is None
    out = _summary(tmp_path / "a", spec)
    old = _summary(tmp_path / "b", {k: v for k, v in spec.items() if k != "viewing"})
    manifest = json.loads((out / "manifest.json").read_text())
    assert "viewing" not in manifest and "viewing" not in manifest["spec"]
    for name in ("manifest.json", "manifest.csv", "exports/psychopy_conditions_all.csv",
                 "exports/jspsych_timeline_all.json", "exports/codebook.csv",
                 "exports/README.md"):
        text = (out / name).read_text()
        assert text == (old / name).read_text(), name
        assert not any(c in text for c in SIZE_COLUMNS), name


def test06_viewing_reaches_the_manifests_and_every_export(tmp_path):
    study, _ = load_study(_write(tmp_path, BASE + VIEWING.replace(
        "pixels_per_cm = 37.8", "screen_width_cm = 50\nscreen_width_px = 1890\nscale = 1.5")))
    out = _summary(tmp_path, study.model_dump(mode="json"))
    v = Viewing(distance_cm=57, pixels_per_cm=37.8, scale=1.5)
    want = {"width_deg": round(visual_angle_deg(48 / 37.8 * 1.5, 57), 3),
            "height_deg": round(visual_angle_deg(32 / 37.8 * 1.5, 57), 3),
            "width_cm": round(48 / 37.8 * 1.5, 3), "height_cm": round(32 / 37.8 * 1.5, 3)}
    assert v.image_size(48, 32) == pytest.approx(want, abs=1e-9)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["viewing"] == {"distance_cm": 57.0, "screen_width_cm": 50.0,
                                   "screen_width_px": 1890.0, "scale": 1.5}
    for row in manifest["images"]:
        keys = list(row)
        assert keys[keys.index("resolution") + 1:][:2] == ["width_deg", "height_deg"]
        assert (row["width_deg"], row["height_deg"]) == (want["width_deg"], want["height_deg"])
        assert "width_cm" not in row
    for row in _csv(out / "manifest.csv"):
        assert float(row["width_deg"]) == want["width_deg"]
    ex = out / "exports"
    for row in _csv(ex / "psychopy_conditions_all.csv"):
        assert {k: float(row[k]) for k in want} == want
    timeline = json.loads((ex / "jspsych_timeline_all.json").read_text())
    assert timeline["viewing"] == manifest["viewing"]
    assert all(t[k] == want[k] for t in timeline["timeline_variables"] for k in want)
    book = {b["label_column"]: b for b in _csv(ex / "codebook.csv")}
    assert all("57 cm from the screen" in book[k]["note"] for k in SIZE_COLUMNS)
    assert "57 cm from the screen" in (ex / "README.md").read_text()
    # a factor may not take one of the new columns' names
    bad = BASE + '[[vary]]\nname = "width_deg"\nkey = "render.spp"\nlevels = [1, 2]\n'
    with pytest.raises(InputError, match="'width_deg' is a column fxgen writes already"):
        load_study(_write(tmp_path, bad, "bad.toml"))


# -- a study rendered end to end -------------------------------------------------------------------


@pytest.mark.render
@pytest.mark.slow
def test07_a_rendered_study_carries_each_image_s_size(tmp_path, variant):
    import trimesh

    from cli.jobs import run_study
    from fxgen.face.synthetic import egg

    face = egg(3)
    axes = np.array([72.0, 108.0, 90.0])  # the egg's semi-axes (tests/render/_stand_ins.py)
    x, y = 10.0, 5.0
    p = np.array([x, y, axes[2] * math.sqrt(1 - (x / axes[0]) ** 2 - (y / axes[1]) ** 2)])
    n = p / axes**2
    drop = trimesh.creation.icosphere(subdivisions=2, radius=4.0)
    drop.apply_translation(p + n / np.linalg.norm(n) * 4.3)
    drop.export(str(tmp_path / "drop.ply"))
    path = _write(tmp_path, f"""
name = "shown"
[base]
camera = {{ preset = "frontal", origin = [0.0, 0.0, 400.0], target = [0.0, 0.0, 90.0], fov_deg = 15.0 }}
render = {{ resolution = [24, 16], spp = 1 }}
[factors]
tears = [ [{{ kind = "mesh", name = "drop", path = "{tmp_path / 'drop.ply'}" }}] ]
times = [0.0]
[viewing]
distance_cm = 60
pixels_per_cm = 20
""")
    out = tmp_path / "out"
    run_study(path, out, face=face)
    want = (round(visual_angle_deg(24 / 20, 60), 3), round(visual_angle_deg(16 / 20, 60), 3))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["viewing"] == {"distance_cm": 60.0, "pixels_per_cm": 20.0, "scale": 1.0}
    assert len(manifest["images"]) == 2
    for row in manifest["images"]:
        assert row["resolution"] == "24x16"
        assert (row["width_deg"], row["height_deg"]) == want
    assert [(float(r["width_deg"]), float(r["height_deg"])) for r in _csv(out / "manifest.csv")] \
        == [want, want]
    rows = _csv(out / "exports" / "psychopy_conditions_all.csv")
    assert len(rows) == 2
    for r in rows:
        assert (float(r["width_deg"]), float(r["height_deg"])) == want
        assert (float(r["width_cm"]), float(r["height_cm"])) == (1.2, 0.8)
    # FLIP in pairs.csv sees the images at the stated viewing: 20 px/cm at 60 cm.
    ppd = 2 * 60 * math.tan(math.radians(0.5)) * 20
    assert manifest["pairs"][0]["flip_ppd"] == round(ppd, 3)
    assert float(_csv(out / "pairs.csv")[0]["flip_ppd"]) == round(ppd, 3)


def test08_pixels_per_degree_is_a_degree_at_the_screen_centre():
    from fxgen.spec.study import Viewing

    v = Viewing(distance_cm=57.29, pixels_per_cm=40.0)
    assert abs(v.pixels_per_degree - 40.0) < 0.01  # 1 cm spans a degree at 57.29 cm
    assert abs(Viewing(distance_cm=57.29, pixels_per_cm=40.0, scale=2.0).pixels_per_degree
               - 20.0) < 0.01
    assert abs(v.degrees(v.pixels_per_degree) - 1.0) < 1e-9
