"""A study's ``[[vary]]`` factors: any stimulus key crossed or zipped, named levels, and the
without-tear image shared across factors that reach only the tear."""

import subprocess
import sys

import pytest

from fxgen.errors import InputError
from fxgen.spec.study import expand, load_study, resolve_study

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


def _write(tmp_path, extra):
    path = tmp_path / "study.toml"
    path.write_text(BASE + extra)
    return path


VARY = """
[[vary]]
name = "width"
key = "tear.width_mm"
levels = [1.0, 3.0]
[[vary]]
name = "view"
key = "camera"
levels = [ { preset = "eye_closeup_l" }, { preset = "frontal" } ]
group = "rig"
[[vary]]
name = "rig"
key = "lights"
levels = [ { preset = "studio" }, { preset = "softbox_env" } ]
labels = ["studio", "softbox"]
group = "rig"
"""


def test01_crossed_and_zipped(tmp_path):
    study, base_dir = load_study(_write(tmp_path, VARY))
    cells = expand(study, base_dir)
    # (shed x 2 widths + drip, which has no width, once) x 2 zipped (view, rig) levels
    assert len(cells) == (2 + 1) * 2
    pairs = {(lv["factors"]["view"], lv["factors"]["rig"]) for lv, _ in cells}
    assert pairs == {("eye_closeup_l", "studio"), ("frontal", "softbox")}
    for lv, spec in cells:
        assert spec["camera"] == {"preset": lv["factors"]["view"]}
        expect = ("1", "3") if lv["tears"] == "shed_left" else ("n/a",)
        assert lv["tear_factors"]["width"] in expect


def test02_a_tear_key_sets_every_tear_that_has_it(tmp_path):
    study, base_dir = load_study(_write(tmp_path, VARY))
    for lv, spec in expand(study, base_dir):
        (tear,) = spec["tears"]
        if lv["tears"] == "shed_left":  # the preset read, the key set, the preset's name kept
            assert tear["width_mm"] == float(lv["tear_factors"]["width"])
            assert tear["name"] == "shed_left" and tear["timing"]["c"] == 15.0
        else:  # a drip has no width: left as it was, once
            assert tear == "drip_left" and lv["vary_levels"]["width"] is None


def test03_labels_reach_only_the_images_they_change(tmp_path):
    _, stims = resolve_study(_write(tmp_path, VARY))
    shed = [s for s in stims if s.levels["tears"] == "shed_left"]
    by = {(s.levels["factors"]["view"], s.levels["tear_factors"]["width"]): s.stimulus for s in shed}
    a, b = by[("eye_closeup_l", "1")], by[("eye_closeup_l", "3")]
    # the width reaches the with-tear image only: one without-tear image for both widths
    assert a.image_id(0.6, True) != b.image_id(0.6, True)
    assert a.image_id(0.6, False) == b.image_id(0.6, False)
    assert "width-1" in a.image_label(0.6, True) and "width" not in a.image_label(0.6, False)
    assert "view-eye_closeup_l" in a.image_label(0.6, False)
    # the view reaches both
    c = by[("frontal", "1")]
    assert c.image_id(0.6, False) != a.image_id(0.6, False)
    assert a.image_levels(0.6, True)["rig"] == "studio" and c.image_levels(0.6, False)["rig"] == "softbox"


def test04_face_and_expression_keys(tmp_path):
    extra = """
[[vary]]
name = "tone"
key = "face.skin_tone"
levels = [0.2, 0.6]
[[vary]]
name = "strength"
key = "expression.intensity"
levels = [0.5, 1.0]
"""
    study, base_dir = load_study(_write(tmp_path, extra))
    cells = expand(study, base_dir)
    assert len(cells) == 2 * 2 * 2
    for lv, spec in cells:
        assert spec["face"] == {"seed": 3, "skin_tone": float(lv["factors"]["tone"])}
        assert lv["face_label"].endswith(f"tone{lv['factors']['tone']}")
        assert spec["expressions"] == [{"preset": "sad", "intensity": float(lv["factors"]["strength"])}]


@pytest.mark.parametrize("extra, message", [
    ('[[vary]]\nname = "x"\nkey = "camra"\nlevels = [1]\n', r"unknown stimulus key 'camra'; valid: .*camera"),
    ('[[vary]]\nname = "x"\nkey = "tears"\nlevels = [1]\n', r"'tears' is a factor of \[factors\]"),
    ('[[vary]]\nname = "x"\nkey = "tear.wdth_mm"\nlevels = [1]\n', r"no tear kind has a key 'wdth_mm'"),
    ('[[vary]]\nname = "time"\nkey = "skin_model"\nlevels = ["subsurface"]\n', r"'time' is a column"),
    ('[[vary]]\nname = "x"\nkey = "camera"\nlevels = []\n', r"at least one level"),
    ('[[vary]]\nname = "x"\nkey = "camera"\nlevels = [1, 2]\nlabels = ["a"]\n', r"1 labels for 2 levels"),
    ('[[vary]]\nname = "a"\nkey = "camera"\nlevels = [1, 2]\ngroup = "g"\n'
     '[[vary]]\nname = "b"\nkey = "lights"\nlevels = [1, 2, 3]\ngroup = "g"\n',
     r"group 'g' zips factors with unequal numbers of levels \(a has 2, b has 3\)"),
])
def test05_bad_factors_name_file_and_key(tmp_path, extra, message):
    path = _write(tmp_path, extra)
    with pytest.raises(InputError, match=message) as err:
        load_study(path)
    assert str(path) in str(err.value) and "vary" in str(err.value)


def test06_a_tear_key_no_tear_has_is_refused(tmp_path):
    extra = '[[vary]]\nname = "h"\nkey = "tear.full_height_mm"\nlevels = [0.5, 1.0]\n'
    path = _write(tmp_path, extra)  # neither shed_left nor drip_left is a pool
    with pytest.raises(InputError, match=r"study.toml: factor 'h' \(key 'tear.full_height_mm'\): "
                                         r"no tear of the study has 'full_height_mm'"):
        resolve_study(path)


@pytest.mark.slow
def test07_cli_exit_2_and_nothing_written(tmp_path):
    path = _write(tmp_path, '[[vary]]\nname = "x"\nkey = "camra"\nlevels = [1]\n')
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "cli", "study", str(path), "--out", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "unknown stimulus key 'camra'" in done.stderr
    assert not out.exists()


def test08_latin_square_lists_hold_one_image_of_every_pair():
    from fxgen.spec.study import Design, counterbalance

    def check(pairs):
        lists = counterbalance(pairs, Design())
        assert set(lists) == {"A", "B"}
        ids = [p for p, _, _ in pairs]
        for trials in lists.values():
            assert sorted(p for p, _ in trials) == sorted(ids)  # one image of each pair, once
            tags = [t for _, t in trials]
            assert tags.count("with") == tags.count("without") == len(pairs) // 2
        # no participant sees both images of a pair, nor the same image as with and without
        image = {(p, "with"): w for p, w, _ in pairs} | {(p, "without"): wo for p, _, wo in pairs}
        for p in ids:
            (a,) = [t for q, t in lists["A"] if q == p]
            (b,) = [t for q, t in lists["B"] if q == p]
            assert {a, b} == {"with", "without"}
        for name, trials in lists.items():
            shown = {image[t] for t in trials}
            for p, w, wo in pairs:
                assert not (w in shown and wo in shown), (name, p)
        return lists

    check([(f"p{k}", f"w{k}", f"o{k}") for k in range(6)])
    # a still face: two tears share each time's without-tear image, groups of two pairs
    check([("p0", "w0", "o0"), ("p1", "w1", "o0"), ("p2", "w2", "o1"), ("p3", "w3", "o1")])
    rep = counterbalance([("p0", "w0", "o0")], Design(lists="all", repetitions=2))["all"]
    assert rep == [("p0", "with")] * 2 + [("p0", "without")] * 2


def test09_a_design_that_cannot_counterbalance_is_refused(tmp_path):
    # one tear list at three times of a moving face: three pairs, three groups
    text = BASE.replace('tears = [ ["shed_left"], ["drip_left"] ]', 'tears = [ ["shed_left"] ]') \
        .replace("times = [0.6]", "times = [0.3, 0.6, 0.9]")
    path = tmp_path / "odd.toml"
    path.write_text(text)
    assert len(resolve_study(path)[1]) == 1  # by default: only the list of every image
    path.write_text(text + '\n[design]\nlists = "latin"\n')  # asked for: refused
    with pytest.raises(InputError, match=r"odd.toml: key 'design.lists': the two-list Latin square "
                                         r"cannot counterbalance these 3 pairs \(3 groups"):
        resolve_study(path)
    path.write_text(text + '\n[design]\nlists = "all"\n')
    assert len(resolve_study(path)[1]) == 1
