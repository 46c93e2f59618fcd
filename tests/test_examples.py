"""Every example in scenes/stimuli and scenes/studies renders, at 64 x 64 and 4 spp, to the very
bits it rendered to before the pipeline was cut into layers (tests/data/: checksums of each
image's linear RGBA, depth and normals, display PNG, and with-tear masks, recorded with the
earlier code on this machine kind; same seed, same process-independent result)."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest

from cli.jobs import render_stimulus, run_study
from fxgen.spec import load_stimulus
from outputs import images

ROOT = Path(__file__).resolve().parents[1]
EXPECTED = json.loads((ROOT / "tests" / "data" / "example_checksums_64px_4spp.json").read_text())
SMALL = {"render": {"resolution": [64, 64], "spp": 4}}


def _h(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _digest(folder: Path, row: dict) -> dict:
    ch, _ = images.read_exr(folder / row["exr"])
    out = {"rgba": _h([ch[c] for c in "RGBA"]),
           "aovs": _h([ch[c] for c in ("depth.Z", "normal.X", "normal.Y", "normal.Z")]),
           "png": _h([images.read_png(folder / row["png"])])}
    if row["tear"] == "with":
        out["masks"] = _h([ch["tear_mask"], ch["diff_mask"]])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("spec", sorted((ROOT / "scenes" / "stimuli").glob("*.toml")), ids=lambda p: p.stem)
def test_stimulus_examples_render_bit_identically(spec, tmp_path, variant):
    result = render_stimulus(load_stimulus(spec, overrides=SMALL), tmp_path)
    rows = {r["image_id"]: r for r in result.images}
    seen = 0
    for p in result.pairs:
        for tag, key in (("with_tear", "with_image"), ("without_tear", "without_image")):
            name = f"stimuli/{spec.stem} t={p['time']:g} {tag}"
            assert _digest(tmp_path, rows[p[key]]) == EXPECTED[name], name
            seen += 1
    assert seen == sum(1 for k in EXPECTED if k.startswith(f"stimuli/{spec.stem} "))


@pytest.mark.slow
@pytest.mark.parametrize("spec", sorted((ROOT / "scenes" / "studies").glob("*.toml")), ids=lambda p: p.stem)
def test_study_examples_render_bit_identically(spec, tmp_path, variant):
    info = run_study(spec, tmp_path / "out", overrides=SMALL)
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    rows = {r["image_id"]: r for r in manifest["images"]}
    assert info["images"] == len(rows) < 2 * info["pairs"]  # without-tear images are shared
    seen = 0
    for p in manifest["pairs"]:
        m = re.fullmatch(r"seed(\d+)-tone([\d.]+)", p["face_label"])
        face = f"seed={m.group(1)},skin_tone={m.group(2)}"  # the labels the earlier code wrote
        expr = "none" if p["expressions"] == "neutral" else p["expressions"]
        for tag, key in (("with_tear", "with_image"), ("without_tear", "without_image")):
            name = (f"studies/{spec.stem} face={face} expr={expr} tears={p['tears']} "
                    f"t={p['time']:g} {tag}")
            assert _digest(tmp_path / "out" / "stimuli", rows[p[key]]) == EXPECTED[name], name
            seen += 1
    assert seen == sum(1 for k in EXPECTED if k.startswith(f"studies/{spec.stem} "))
