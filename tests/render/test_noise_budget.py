"""A study's spp chosen for a noise budget inside the tear (``[noise]``, :mod:`cli.noise`)."""

import json
import logging
from dataclasses import replace

import pytest
from _stand_ins import CLOSE_CAMERA, drop, drop_in_front, write_mesh

from cli.noise import choose_spp, draw_sample, flip_in_tear, reference_seed
from fxgen.errors import InputError
from fxgen.spec.study import load_study, resolve_study

CANDIDATES = [1, 4, 16, 64]
#: Drops in front of the egg (x, y, radius), one tear level each.
DROPS = [(10.0, 5.0, 6.0), (-12.0, -4.0, 5.0), (0.0, -20.0, 6.0)]


def _study(tmp_path, face, noise: str, *, drops=DROPS, meshes=None, times="[0.0]"):
    if meshes is None:
        meshes = [drop_in_front(face, x, y, radius=r) for x, y, r in drops]
    paths = [write_mesh(m, tmp_path / f"drop{i}.ply") for i, m in enumerate(meshes)]
    tears = ", ".join(f'[{{ kind = "mesh", name = "drop{i}", path = "{p}" }}]'
                      for i, p in enumerate(paths))
    cam = ", ".join(f"{k} = {json.dumps(v)}" for k, v in CLOSE_CAMERA.items())
    path = tmp_path / "study.toml"
    path.write_text(f"""
name = "noisy"
[base]
camera = {{ {cam} }}
render = {{ resolution = [32, 32], spp = 4 }}
[factors]
tears = [ {tears} ]
times = {times}
[noise]
{noise}
""")
    return path


def _with_budget(study, flip_max):
    return study.model_copy(update={"noise": study.noise.model_copy(update={"flip_max": flip_max})})


@pytest.fixture(scope="module")
def strict(face, tmp_path_factory, variant):
    """A budget nothing meets: every candidate measured in every sampled stimulus; the error
    and its table."""
    tmp = tmp_path_factory.mktemp("noise")
    path = _study(tmp, face, f"flip_max = 1e-6\nreference_spp = 256\ncandidates = {CANDIDATES}\n"
                  "sample = 2\nseed = 3")
    study, stimuli = resolve_study(path, face_fingerprint=face.fingerprint())
    with pytest.raises(InputError) as info:
        choose_spp(study, stimuli, face=face)
    return study, stimuli, info.value


@pytest.mark.slow
@pytest.mark.render
def test01_a_budget_nothing_meets_names_noise_flip_max(strict):
    study, stimuli, err = strict
    text = str(err)
    assert "noise.flip_max" in text and "noisy" in text
    table = err.table
    def best(row):  # a stimulus's lowest FLIP, and at which spp
        return min((v, int(spp)) for spp, v in row["flip"].items())

    worst = max(table["stimuli"], key=lambda r: best(r)[0])
    value, spp = best(worst)
    assert f"best reached was {value:.4f} at {spp} spp in stimulus {worst['name']}" in text
    # the sample is what draw_sample draws, and every candidate was measured in it
    assert [r["stimulus_id"] for r in table["stimuli"]] == [
        s.stimulus.id for s in draw_sample(study, stimuli)]
    assert len(table["stimuli"]) == 2 and table["chosen_spp"] is None
    assert all(list(r["flip"]) == [str(c) for c in CANDIDATES] and r["met_at"] is None
               and r["tear_pixels"] > 5 and r["time"] == 0.0 for r in table["stimuli"])
    assert table["reference_spp"] == 256 and table["ppd"] == 67.0 and table["seconds"] > 0
    json.dumps(table)  # JSON-able


@pytest.mark.slow
@pytest.mark.render
def test02_flip_against_the_reference_falls_as_spp_rises(strict):
    for row in strict[2].table["stimuli"]:
        values = [row["flip"][str(c)] for c in CANDIDATES]
        assert 0 < values[-1] < values[0] < 1, values
        # overall, not step by step: near the reference's own noise (256 spp is only 4 x 64)
        # and 8-bit codes the last steps level off
        assert max(values[1:]) < values[0] and values[-1] < 0.5 * values[0], values


@pytest.mark.slow
@pytest.mark.render
def test03_the_choice_is_the_first_candidate_within_the_budget_everywhere(strict, face):
    study, stimuli, err = strict
    rows = err.table["stimuli"]
    firsts = [r["flip"][str(CANDIDATES[0])] for r in rows]
    lasts = [r["flip"][str(CANDIDATES[-1])] for r in rows]
    assert max(lasts) < max(firsts)
    budget = 0.5 * (max(lasts) + max(firsts))  # met by every stimulus, not at the first spp

    def first_within(row):
        return next(c for c in CANDIDATES if row["flip"][str(c)] <= budget)

    expected = max(first_within(r) for r in rows)
    assert expected > CANDIDATES[0]
    spp, table = choose_spp(_with_budget(study, budget), stimuli, face=face)
    assert spp == expected == table["chosen_spp"]
    for new, old in zip(table["stimuli"], rows, strict=True):
        # the same renders, to the bit: the same numbers, up to each stimulus's first within
        assert new["stimulus_id"] == old["stimulus_id"] and new["met_at"] == first_within(old)
        assert new["flip"] == {k: v for k, v in old["flip"].items()
                               if int(k) <= first_within(old)}
    # ppd reaches FLIP
    _, wide = choose_spp(_with_budget(study, 0.99), stimuli, face=face, ppd=20.0)
    assert wide["ppd"] == 20.0 and wide["chosen_spp"] == CANDIDATES[0]
    assert wide["stimuli"][0]["flip"]["1"] != rows[0]["flip"]["1"]


@pytest.mark.slow
@pytest.mark.render
def test04_each_number_is_that_of_fresh_renders_of_the_stimulus(strict, face):
    """The candidate is the image the study renders at that spp, the reference has its own
    seed: both rendered here from fresh scenes give the table's FLIP."""
    from cli.jobs import _display
    from fxgen.frames import FrameSource
    from render.pair import Renderer

    _, stimuli, err = strict
    row = err.table["stimuli"][0]
    stim = next(s.stimulus for s in stimuli if s.stimulus.id == row["stimulus_id"])
    assert row["reference_seed"] == reference_seed(stim.settings.seed) != stim.settings.seed
    frame = FrameSource.for_stimulus(stim, face).at(row["time"])

    def image(spp, seed):
        s = replace(stim, settings=stim.settings.model_copy(update={"spp": spp, "seed": seed}))
        return Renderer(s).render(frame, with_tear=True)

    ref = image(256, row["reference_seed"])
    cand = image(4, stim.settings.seed)
    assert float(ref.tear_mask.sum()) == row["tear_pixels"]
    value = flip_in_tear(_display(stim, cand), _display(stim, ref), ref.tear_mask,
                         bits=stim.settings.png_bits, ppd=67.0)
    assert value == row["flip"]["4"]


def test05_the_same_seed_draws_the_same_sample(tmp_path, face):
    drops = DROPS + [(15.0, -15.0, 4.0), (-5.0, 20.0, 4.0)]
    path = _study(tmp_path, face, "flip_max = 0.05\nsample = 2\nseed = 11", drops=drops)
    study, stimuli = resolve_study(path, face_fingerprint=face.fingerprint())
    first = [s.index for s in draw_sample(study, stimuli)]
    assert first == [s.index for s in draw_sample(study, stimuli)]
    assert len(first) == len(set(first)) == 2 and first == sorted(first)
    samples = set()
    for seed in range(20):
        again = study.model_copy(update={"noise": study.noise.model_copy(update={"seed": seed})})
        samples.add(tuple(s.index for s in draw_sample(again, stimuli)))
    assert len(samples) > 3  # other seeds, other samples
    everything = study.model_copy(update={"noise": study.noise.model_copy(update={"sample": 9})})
    assert [s.index for s in draw_sample(everything, stimuli)] == list(range(len(drops)))


@pytest.mark.slow
@pytest.mark.render
def test06_a_study_whose_tears_are_never_seen_is_refused_naming_noise(tmp_path, face, variant,
                                                                      caplog):
    # a drop far to the side of the close camera's view
    path = _study(tmp_path, face, "flip_max = 0.05\nreference_spp = 64\ncandidates = [4, 16]",
                  meshes=[drop([150.0, 0.0, 120.0], 5.0)], times="[0.0, 1.0]")
    study, stimuli = resolve_study(path, face_fingerprint=face.fingerprint())
    with caplog.at_level(logging.WARNING, logger="cli.noise"), \
            pytest.raises(InputError, match=r"key 'noise': no sampled stimulus shows a tear"):
        choose_spp(study, stimuli, face=face)
    assert any("not seen at any time" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("noise, key, words", [
    ("flip_max = 0.05\ncandidates = [4, 2]", "noise.candidates", "increasing"),
    ("flip_max = 0.05\ncandidates = []", "noise.candidates", "at least one"),
    ("flip_max = 0.05\nreference_spp = 128\ncandidates = [4, 64]", "noise.reference_spp",
     "at least 256"),
    ("flip_max = 1.5", "noise.flip_max", ""),
    ("reference_spp = 1024", "noise.flip_max", ""),
])
def test07_bad_noise_tables_are_refused_naming_the_key(tmp_path, face, noise, key, words):
    path = _study(tmp_path, face, noise, drops=DROPS[:1])
    with pytest.raises(InputError) as info:
        load_study(path)
    assert key in str(info.value) and words in str(info.value) and str(path) in str(info.value)


def test08_candidates_the_sampler_cannot_take_are_refused_before_anything_renders(tmp_path,
                                                                                 face):
    # candidates that are not squares (8, 32, 128) with the default multijitter sampler; the
    # default candidates are all squares
    path = _study(tmp_path, face, "flip_max = 0.05\ncandidates = [4, 8, 16, 32, 64, 128, 256]",
                  drops=DROPS[:1])
    study, stimuli = resolve_study(path, face_fingerprint=face.fingerprint())
    assert stimuli[0].stimulus.settings.sampler == "multijitter"
    with pytest.raises(InputError, match=r"key 'noise.candidates': 8, 32, 128 spp .*square"):
        choose_spp(study, stimuli, face=face)
    default = _study(tmp_path, face, "flip_max = 0.05", drops=DROPS[:1])
    assert all(round(c ** 0.5) ** 2 == c for c in load_study(default)[0].noise.candidates)
    squares = study.model_copy(update={"noise": study.noise.model_copy(
        update={"candidates": (4, 16), "reference_spp": 96})})
    with pytest.raises(InputError, match=r"key 'noise.reference_spp': 96 spp"):
        choose_spp(squares, stimuli, face=face)


@pytest.mark.slow
@pytest.mark.render
def test09_a_study_renders_at_the_chosen_spp_and_records_the_measurement(face, tmp_path, variant):
    """run_study measures the budget before it writes anything, renders every image at the
    chosen spp, and keeps the table in run.json; --spp on the command line skips it."""
    from cli.jobs import run_study

    path = _study(tmp_path, face, f"flip_max = 0.5\nreference_spp = 256\n"
                  f"candidates = {CANDIDATES}\nsample = 1")
    info = run_study(path, tmp_path / "out", face=face)
    chosen = info["noise_budget"]["chosen_spp"]
    assert chosen in CANDIDATES and info["spp"] == [chosen]
    m = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert {r["spp"] for r in m["images"]} == {chosen}
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["noise_budget"]["chosen_spp"] == chosen
    skipped = run_study(path, tmp_path / "given", face=face, overrides={"render": {"spp": 16}})
    assert skipped["noise_budget"] is None and skipped["spp"] == [16]
    # A budget nothing meets stops the run before anything is written.
    strict = _study(tmp_path, face, f"flip_max = 1e-6\nreference_spp = 256\n"
                    f"candidates = {CANDIDATES}\nsample = 1")
    with pytest.raises(InputError, match="noise.flip_max"):
        run_study(strict, tmp_path / "none", face=face)
    assert not (tmp_path / "none").exists()
