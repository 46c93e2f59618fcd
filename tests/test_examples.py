"""Every example in scenes/stimuli and scenes/studies renders, at 64 x 64 and 4 spp, to the very
bits it rendered to when its checksums were recorded (tests/data/: checksums of each image's
linear RGBA, depth and normals, display PNG, and with-tear masks; same seed, same
process-independent result on the same kind of machine and variant). A change that moves any
pixel of any example fails here; when the change is meant, record the checksums again with
``FXGEN_RECORD_EXAMPLES=1 python -m pytest -q tests/test_examples.py`` (in one process:
the recording rewrites one file) and say why in the
commit."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from cli.jobs import render_stimulus, run_study
from fxgen.spec import load_stimulus
from outputs import images

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "example_checksums_64px_4spp.json"
RECORD = os.environ.get("FXGEN_RECORD_EXAMPLES") == "1"
EXPECTED = json.loads(DATA.read_text()) if DATA.is_file() else {}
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


def _check(prefix: str, got: dict) -> None:
    if RECORD:
        data = json.loads(DATA.read_text()) if DATA.is_file() else {}
        data = {k: v for k, v in data.items() if not k.startswith(prefix)}
        data.update(got)
        DATA.write_text(json.dumps(dict(sorted(data.items())), indent=1) + "\n")
        return
    expected = {k: v for k, v in EXPECTED.items() if k.startswith(prefix)}
    assert sorted(got) == sorted(expected)
    for name in sorted(got):
        assert got[name] == expected[name], name


@pytest.mark.slow
@pytest.mark.parametrize("spec", sorted((ROOT / "scenes" / "stimuli").glob("*.toml")), ids=lambda p: p.stem)
def test_stimulus_examples_render_bit_identically(spec, tmp_path, variant):
    result = render_stimulus(load_stimulus(spec, overrides=SMALL), tmp_path)
    rows = {r["image_id"]: r for r in result.images}
    got = {}
    for p in result.pairs:
        for tag, key in (("with_tear", "with_image"), ("without_tear", "without_image")):
            got[f"stimuli/{spec.stem} t={p['time']:g} {tag}"] = _digest(tmp_path, rows[p[key]])
    _check(f"stimuli/{spec.stem} ", got)


@pytest.mark.slow
@pytest.mark.parametrize("spec", sorted((ROOT / "scenes" / "studies").glob("*.toml")), ids=lambda p: p.stem)
def test_study_examples_render_bit_identically(spec, tmp_path, variant):
    info = run_study(spec, tmp_path / "out", overrides=SMALL)
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    rows = {r["image_id"]: r for r in manifest["images"]}
    assert info["images"] == len(rows) < 2 * info["pairs"]  # without-tear images are shared
    got = {}
    for p in manifest["pairs"]:
        for tag, key in (("with_tear", "with_image"), ("without_tear", "without_image")):
            name = (f"studies/{spec.stem} face={p['face_label']} expr={p['expressions']} "
                    f"tears={p['tears']} t={p['time']:g} {tag}")
            got[name] = _digest(tmp_path / "out" / "stimuli", rows[p[key]])
    _check(f"studies/{spec.stem} ", got)
