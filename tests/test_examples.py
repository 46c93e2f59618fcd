"""Every example in scenes/stimuli and scenes/studies renders, at 64 x 64 and 16 spp, to a
picture that agrees with its stored reference within the noise, on any machine.

A render's bits are a property of one machine (its CPU's instruction set and SIMD width change
the order of float operations, and a light path that is chaotic, as through a tear-filled eye,
takes another way), so nothing here compares bits recorded elsewhere. Each example image has a
reference in ``tests/data/example_references/``: its mean linear RGB at
:data:`REFERENCE_SPP` spp and the per-sample variance, averaged over :data:`BLOCK` x
:data:`BLOCK` blocks, with its alpha, depth, normals and tear mask. The test renders the
example at 16 spp and asks Mitsuba's render-test question of each block and channel
(:func:`render.compare.z_test`, on R, G, B and alpha): is the difference of the means within
the noise? The geometry-only channels (depth, normals, tear mask) are compared with tolerances that
allow a pixel on an edge to fall the other way. And the property that holds on one machine is
checked on the render itself: a pair's images are identical, to the bit, outside their
difference mask.

A change that moves the picture fails here (the failing images are written under the test's
temporary folder for a person to look at); when the change is meant, record the references
again (``FXGEN_RECORD_EXAMPLES=1 python -m pytest -q --full tests/test_examples.py``) and say
why in the commit. ``FXGEN_EXAMPLES_SEED=N`` renders the examples with another seed: every
sample differs from the reference's machine then, which is what the tolerance must absorb
(``FXGEN_LLVM_TARGET``, :mod:`render.variants`, compiles for another CPU instead).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from cli.jobs import render_stimulus, run_study
from fxgen.spec import load_stimulus
from outputs import images
from render.compare import read_variance, z_test

ROOT = Path(__file__).resolve().parents[1]
REFERENCES = ROOT / "tests" / "data" / "example_references"
RECORD = os.environ.get("FXGEN_RECORD_EXAMPLES") == "1"
SEED = os.environ.get("FXGEN_EXAMPLES_SEED")
RESOLUTION = 64
TEST_SPP = 16
#: The references' samples per pixel (their own noise is counted in the test).
REFERENCE_SPP = 256
#: The z-test's block side (pixels): 4 x 4 pixels at 16 spp is 256 samples a test.
BLOCK = 4
#: Geometry channels: at most this fraction of pixels may differ (an edge pixel falls the
#: other way), by more than these amounts.
EDGE_FRACTION = 0.01
DEPTH_REL, NORMAL_DOT, MASK_STEP = 1e-3, 0.99, 1.5 / 16

EXAMPLES = ([("stimuli", p) for p in sorted((ROOT / "scenes" / "stimuli").glob("*.toml"))]
            + [("studies", p) for p in sorted((ROOT / "scenes" / "studies").glob("*.toml"))])


def _overrides(spp: int) -> dict:
    render = {"resolution": [RESOLUTION, RESOLUTION], "spp": spp}
    if RECORD:
        render["variance"] = True
    out = {"render": render}
    if SEED is not None:
        out["seed"] = int(SEED)
    return out


def _images(kind: str, spec: Path, tmp: Path) -> tuple[dict, dict, list]:
    """Render an example: ``({name: image id}, {image id: (folder, manifest row)}, pairs)``,
    each image named by what it shows (stimulus, time, with or without the tear; in a study,
    its factor levels too)."""
    spp = REFERENCE_SPP if RECORD else TEST_SPP
    if kind == "stimuli":
        result = render_stimulus(load_stimulus(spec, overrides=_overrides(spp)), tmp)
        folder, rows, pairs = tmp, result.images, result.pairs
        names = lambda p: f"{spec.stem} t={p['time']:g}"  # noqa: E731
    else:
        run_study(spec, tmp / "out", overrides=_overrides(spp))
        manifest = json.loads((tmp / "out" / "manifest.json").read_text())
        folder, rows, pairs = tmp / "out" / "stimuli", manifest["images"], manifest["pairs"]
        names = lambda p: (f"{spec.stem} face={p['face_label']} expr={p['expressions']} "  # noqa: E731
                           f"tears={p['tears']} t={p['time']:g}")
    by_id = {r["image_id"]: (folder, r) for r in rows}
    named = {}
    for p in pairs:
        for tag, key in (("with_tear", "with_image"), ("without_tear", "without_image")):
            named[f"{names(p)} {tag}"] = p[key]
    return named, by_id, pairs


def _channels(folder: Path, row: dict) -> dict:
    ch, _ = images.read_exr(folder / row["exr"])
    out = {"rgb": np.stack([ch[c] for c in "RGB"], -1), "alpha": ch["A"], "depth": ch["depth.Z"],
           "normal": np.stack([ch[f"normal.{c}"] for c in "XYZ"], -1)}
    if "tear_mask" in ch:
        out["tear_mask"], out["diff_mask"] = ch["tear_mask"], ch["diff_mask"]
    return out


def _blocks(a: np.ndarray) -> np.ndarray:
    h, w = a.shape[:2]
    return a.reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK, -1).mean(axis=(1, 3))


def _record(path: Path, named: dict, by_id: dict) -> None:
    ids = list(dict.fromkeys(named.values()))
    arrays = {k: [] for k in ("mean", "variance", "alpha", "depth", "normal", "tear_mask")}
    for image_id in ids:
        folder, row = by_id[image_id]
        ch = _channels(folder, row)
        arrays["mean"].append(ch["rgb"].astype(np.float16))
        variance, _ = read_variance(folder / row["exr"])
        arrays["variance"].append(_blocks(variance).astype(np.float16))
        arrays["alpha"].append(ch["alpha"].astype(np.float16))
        arrays["depth"].append(ch["depth"].astype(np.float32))
        arrays["normal"].append(np.round(ch["normal"] * 127).astype(np.int8))
        arrays["tear_mask"].append(ch.get("tear_mask", np.zeros_like(ch["alpha"])).astype(np.float16))
    path.parent.mkdir(parents=True, exist_ok=True)
    index = {name: ids.index(i) for name, i in named.items()}
    np.savez_compressed(path, index=np.array(json.dumps(index, sort_keys=True)),
                        spp=np.array(REFERENCE_SPP), block=np.array(BLOCK),
                        **{k: np.stack(v) for k, v in arrays.items()})


def _failure(tmp: Path, name: str, got: dict, ref: dict, k: int, what: str) -> str:
    """Write the test and reference images for a person to look at; the message."""
    stem = tmp / "failed" / name.replace(" ", "_").replace("/", "_")
    stem.parent.mkdir(parents=True, exist_ok=True)
    for tag, rgb in (("test", got["rgb"]), ("reference", ref["mean"][k].astype(np.float32))):
        images.write_exr(f"{stem}_{tag}.exr", {c: rgb[..., i] for i, c in enumerate("RGB")})
    return f"{name}: {what} (images in {stem.parent})"


def _check_image(tmp: Path, name: str, got: dict, ref, k: int) -> list[str]:
    problems = []
    # Colour and coverage: each sample's alpha is 0 or 1, so its per-sample variance is
    # a (1 - a). The reference's own noise counts too: 1 / spp = 1 / test + 1 / reference.
    alpha = ref["alpha"][k].astype(np.float64)
    variance = np.concatenate([
        np.repeat(np.repeat(ref["variance"][k].astype(np.float64), BLOCK, 0), BLOCK, 1),
        (alpha * (1.0 - alpha))[..., None]], axis=-1)
    mean = np.concatenate([ref["mean"][k].astype(np.float64), alpha[..., None]], axis=-1)
    test = np.concatenate([got["rgb"], got["alpha"][..., None]], axis=-1)
    spp = 1.0 / (1.0 / TEST_SPP + 1.0 / REFERENCE_SPP)
    stat = z_test(test, mean, variance, spp, block=BLOCK, channels="RGBA")
    if stat.status != "pass":
        problems.append(_failure(tmp, name, got, ref, k, f"{stat.failed} of {stat.tests} "
                                 f"block-channels differ beyond the noise (min p {stat.min_p:.2g}, "
                                 f"worst {stat.worst[:3]})"))
    hit_ref, hit = ref["depth"][k] > 0, got["depth"] > 0
    both = hit_ref & hit
    depth_off = both & (np.abs(got["depth"] - ref["depth"][k]) > DEPTH_REL * ref["depth"][k])
    normals = ref["normal"][k].astype(np.float64) / 127
    cos = np.einsum("ijc,ijc->ij", normals, got["normal"]) / np.maximum(
        np.linalg.norm(normals, axis=-1), 1e-9)
    checks = {
        "pixels where the camera meets the subject": (hit_ref != hit).mean(),
        "depth": depth_off.mean(),
        "normals": (both & (cos < NORMAL_DOT)).mean(),
    }
    if "tear_mask" in got:
        diff = np.abs(got["tear_mask"] - ref["tear_mask"][k].astype(np.float32))
        checks["tear mask"] = (diff > MASK_STEP).mean()
        total = float(ref["tear_mask"][k].astype(np.float64).sum())
        if abs(float(got["tear_mask"].sum()) - total) > 0.05 * total + 1.0:
            problems.append(f"{name}: the tear covers {got['tear_mask'].sum():.1f} pixels, the "
                            f"reference {total:.1f}")
    for what, fraction in checks.items():
        if fraction > EDGE_FRACTION:
            problems.append(f"{name}: {what} differ in {fraction:.1%} of the pixels")
    return problems


@pytest.mark.slow
@pytest.mark.parametrize("kind, spec", EXAMPLES, ids=lambda x: x.stem if isinstance(x, Path) else x)
def test_examples_agree_with_their_references(kind, spec, tmp_path, variant):
    path = REFERENCES / f"{kind}_{spec.stem}.npz"
    named, by_id, pairs = _images(kind, spec, tmp_path)
    if RECORD:
        _record(path, named, by_id)
        return
    assert path.is_file(), f"no reference for {spec}: record it ({__doc__.splitlines()[0]})"
    with np.load(path) as z:
        ref = {k: z[k] for k in z.files}
    index = json.loads(str(ref["index"]))
    assert sorted(named) == sorted(index)  # the same images, by what they show
    if SEED is None:  # the spec's own seed: shared images are the same image here as there
        assert len(set(named.values())) == len(set(index.values()))
    problems = []
    for name, image_id in sorted(named.items()):
        problems += _check_image(tmp_path, name, _channels(*by_id[image_id]), ref, index[name])
    # What holds on this machine: a pair's images agree to the bit outside the difference mask.
    for p in pairs:
        w, wo = _channels(*by_id[p["with_image"]]), _channels(*by_id[p["without_image"]])
        outside = w["diff_mask"] == 0
        assert np.array_equal(w["rgb"][outside], wo["rgb"][outside])
    assert not problems, "\n".join(problems)
