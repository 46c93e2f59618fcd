"""``fxgen bench water``: does tear water read as water? Luminance under a shed film against dry skin.

For each case (a stimulus spec, a camera, a light rig) the with-tear and without-tear images
of the pair at ``t`` are rendered, and inside the tear mask (``tear_mask`` > 0.5: pixels that see
the tear directly) two ratios are taken, on the linear image and on the display image:

* ``mean_ratio``: mean luminance of the masked pixels with the tear over the mean of the *same*
  pixels without it (the issue's target under the studio rig: 0.7 to 1.1);
* ``top1_ratio``: the mean of the brightest 1 % of the masked pixels with the tear over the mean
  of the brightest 1 % of the same pixels dry (each image's own brightest 1 %; target >= 1.2).

Display values are the sRGB code values (the PNG) over 255, weighted by the Rec. 709 luma
weights. The table goes to ``water.md`` and ``water.json`` in ``--out``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from outputs.results import write_json, write_text

#: The stimulus measured (a shed tear on the left cheek, the sad expression), at this time.
WATER_SPEC = Path(__file__).resolve().parents[1] / "scenes" / "stimuli" / "shed_left_pair.toml"
WATER_TIME = 1.0
#: (camera preset, light preset) cases; the first is the one the targets are stated for.
WATER_CASES = (("eye_closeup_l", "studio"), ("frontal", "studio"),
               ("eye_closeup_l", "softbox_env"))
WATER_RENDER = ((384, 384), 64)
WATER_RENDER_QUICK = ((192, 192), 32)
#: Targets of issue 11 (studio rig, shed film at t = 1 s).
MEAN_RANGE = (0.7, 1.1)
TOP1_MIN = 1.2
MASK_THRESHOLD = 0.5
TOP_FRACTION = 0.01


def _top_mean(values: np.ndarray, fraction: float = TOP_FRACTION) -> float:
    k = max(1, round(fraction * values.size))
    return float(np.partition(values, values.size - k)[-k:].mean())


def water_ratios(with_rgba, without_rgba, tear_mask, *, threshold: float = MASK_THRESHOLD,
                 display=None) -> dict:
    """Linear-luminance ratios inside the tear mask (module docstring): ``mean_ratio``,
    ``top1_ratio``, ``pixels``; with ``display_`` versions on sRGB codes.

    Parameters
    ----------
    with_rgba, without_rgba : (h, w, 4) float
        Linear images of the pair (NaN-free).
    tear_mask : (h, w) float
        The tear's coverage per pixel.
    display : callable or None
        Linear RGBA -> (h, w, 3) uint8 sRGB codes (the PNG); default: plain sRGB encoding.
    """
    from outputs.images import encode_srgb
    from render.metrics import luminance

    if display is None:
        display = lambda im: encode_srgb(im[..., :3])

    mask = np.asarray(tear_mask) > threshold
    n = int(mask.sum())
    if n == 0:
        raise ValueError("the tear mask is empty: nothing to measure")
    out = {"pixels": n}
    for prefix, conv in (("", lambda im: luminance(im)),
                         ("display_", lambda im: luminance(display(im) / 255.0))):
        wet, dry = conv(with_rgba)[mask], conv(without_rgba)[mask]
        out[prefix + "mean_ratio"] = float(wet.mean() / dry.mean())
        out[prefix + "top1_ratio"] = _top_mean(wet) / _top_mean(dry)
    return out


def _case(spec_path: Path, camera: str, lights: str, res, spp, t: float, png_dir: Path | None):
    from cli.jobs import FaceCache
    from fxgen.frames import FrameSource
    from fxgen.spec import load_stimulus
    from outputs.images import display_codes, write_encoded_png
    from render.pair import Renderer

    stim = load_stimulus(spec_path, overrides={
        "times": [t], "camera": {"preset": camera}, "lights": {"preset": lights},
        "render": {"resolution": list(res), "spp": spp}})
    source = FrameSource.for_stimulus(stim, FaceCache().get(stim))
    frame = source.at(t)
    start = time.perf_counter()
    pair = Renderer(stim).pair(frame)
    seconds = time.perf_counter() - start
    s = stim.settings

    def display(im):
        return display_codes(im, background=s.background, exposure_ev=s.exposure_ev, bits=8)

    w, d = pair.with_tear.rgba, pair.without_tear.rgba
    row = {"camera": camera, "lights": lights, "t": t, "resolution": list(res), "spp": spp,
           **water_ratios(w, d, pair.with_tear.tear_mask, display=display),
           "seconds": round(seconds, 2)}
    if png_dir is not None:
        png_dir.mkdir(parents=True, exist_ok=True)
        for tag, img in (("with", w), ("without", d)):
            write_encoded_png(png_dir / f"water_{camera}_{lights}_{tag}.png", display(img))
    return row


def water_bench(out_dir: Path, quick: bool = False, cases=WATER_CASES, spec_path: Path = WATER_SPEC,
                t: float = WATER_TIME, png: bool = True) -> list[dict]:
    """The water benchmark; ``water.md`` and ``water.json`` (and the pairs' PNGs) in ``out_dir``."""
    from rich.console import Console
    from rich.table import Table

    from cli.bench import _machine

    res, spp = WATER_RENDER_QUICK if quick else WATER_RENDER
    rows = [_case(spec_path, cam, lights, res, spp, t, out_dir / "water_png" if png else None)
            for cam, lights in cases]
    cols = [("camera", "camera", "s"), ("lights", "lights", "s"), ("mask px", "pixels", ",d"),
            ("mean wet/dry", "mean_ratio", ".3f"), ("top 1% wet/dry", "top1_ratio", ".3f"),
            ("display mean", "display_mean_ratio", ".3f"),
            ("display top 1%", "display_top1_ratio", ".3f"), ("pair s", "seconds", ".1f")]
    machine = _machine()
    title = (f"fxgen water benchmark: shed tear at t = {t} s, {res[0]}x{res[1]}, {spp} spp "
             f"(targets, studio: mean {MEAN_RANGE[0]}-{MEAN_RANGE[1]}, top 1% >= {TOP1_MIN})")
    table = Table(title=title)
    for head, _, _ in cols:
        table.add_column(head, justify="left" if head in ("camera", "lights") else "right")
    for r in rows:
        table.add_row(*[format(r[k], f) for _, k, f in cols])
    Console(width=200, highlight=False).print(table)
    lines = ["# Water benchmark: luminance under a shed tear against dry skin", "",
             f"Machine: {machine['platform']}, {machine['cpus']} CPUs, Mitsuba {machine['mitsuba']}.",
             "", (f"`{spec_path.name}` at t = {t} s, {res[0]}x{res[1]}, {spp} spp. Inside the tear "
             f"mask (coverage > {MASK_THRESHOLD}): mean luminance with the tear over the same "
             "pixels without it, and the mean of the brightest 1 % with the tear over the "
             "brightest 1 % of the same pixels dry; linear EXR values and display (sRGB) codes. "
             f"Targets under the studio rig: mean {MEAN_RANGE[0]}-{MEAN_RANGE[1]}, top 1 % "
             f">= {TOP1_MIN}."), "",
             "| " + " | ".join(h for h, _, _ in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(format(r[k], f) for _, k, f in cols) + " |" for r in rows]
    write_text(out_dir / "water.md", "\n".join(lines) + "\n")
    write_json(out_dir / "water.json", {"machine": machine, "render": [list(res), spp], "t": t,
                                        "targets": {"mean": MEAN_RANGE, "top1_min": TOP1_MIN},
                                        "results": rows})
    return rows
