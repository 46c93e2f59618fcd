"""``fxgen bench tears``: how noisy the tear is at study sample counts, with the light that water
and the cornea mirror found by chance (``mirror_light = false``, Mitsuba's ``path``) and traced
at every water vertex (the default). Not a test: it prints a table and saves it in
``results/bench/tears.md`` and ``.json``.

The scenes: the frontal crying example (``scenes/stimuli/shed_frontal_pair.toml`` at t = 2.5 s,
512 px) and the same face seen in the eye close-up (``eye_closeup_l``, 384 px), each at 16 spp
and at 64 spp, with two seeds. The noise of a region is the relative RMSE of luminance,
``sqrt(mean((A - B)^2) / 2) / mean((A + B) / 2)`` over the region (``A``, ``B`` the two seeds:
``E[(A - B)^2] = 2 var``); the regions are the tear (pixels whose tear-mask coverage is at
least a half) and the skin (the pixels where the two images of the pair agree to the bit,
seen by the camera: everything the tear does not touch, its eye included). Time is the
render's own (the shorter of the two seeds' renders of one loaded scene, kernels compiled).

``variance x time`` in the tear, relative to the before row at the same spp, is the figure of
merit at equal time (the issue's goal: at least 4 times lower); ``tear / skin`` is the tear's
relative noise over the skin's at 16 spp (goal: at most 1).
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from outputs.results import write_json, write_text

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "scenes" / "stimuli" / "shed_frontal_pair.toml"
TIME = 2.5
#: (label, camera overrides, resolution)
VIEWS = (("frontal crying example, 512 px", {"preset": "frontal"}, (512, 512)),
         ("eye close-up, 384 px", {"preset": "eye_closeup_l"}, (384, 384)))
SETTINGS = (("mirror light found by chance (before)", {"mirror_light": False}),
            ("mirror light traced at every water vertex", {}))
SPPS = (16, 64)
QUICK = ((256, 256), (16,))
SEEDS = (11, 23)
MASK_THRESHOLD = 0.5


def region_noise(a, b, mask) -> float:
    """Relative RMSE of luminance over ``mask`` from two images of independent seeds
    (:func:`cli.bench_noise.rrmse` against their mean)."""
    from cli.bench_noise import luminance, rrmse

    ya, yb = luminance(a), luminance(b)
    mean = (ya + yb) / 2
    return rrmse(ya, yb, mean, mask) if mean[mask].mean() > 0 else 0.0


def _render(camera: dict, resolution, spp: int, seed: int, overrides: dict):
    from cli.jobs import FaceCache
    from fxgen.frames import FrameSource
    from fxgen.spec.stimulus import load_stimulus
    from render.live import LiveScene
    from render.pair import Renderer

    stim = load_stimulus(SPEC, overrides={
        "camera": camera, "times": [TIME], "seed": int(seed),
        "render": {"resolution": list(resolution), "spp": int(spp), **overrides}})
    renderer = Renderer(stim, pairs=True)
    frame = FrameSource.for_stimulus(stim, FaceCache(None).get(stim)).at(TIME)
    out = {}
    for with_tear in (True, False):
        live = LiveScene(renderer, frame, with_tear)
        try:
            img = live.render()
            t0 = _time.perf_counter()
            img = live.render()  # the second: kernels compiled
            seconds = _time.perf_counter() - t0
        finally:
            live.close()
        out[with_tear] = (img, seconds)
    return out


def tears_bench(out_dir: Path, *, quick: bool = False) -> list[dict]:
    """The table (module docstring), printed and written to ``tears.md`` / ``tears.json``."""
    from cli.bench import _machine

    rows = []
    for view, camera, resolution in VIEWS:
        spps = SPPS
        if quick:
            resolution, spps = QUICK
        for label, overrides in SETTINGS:
            for spp in spps:
                runs = [_render(camera, resolution, spp, s, overrides) for s in SEEDS]
                (wa, ta), (oa, _) = runs[0][True], runs[0][False]
                (wb, tb), _ = runs[1][True], runs[1][False]
                tear = (wa.tear_mask >= MASK_THRESHOLD) & (wb.tear_mask >= MASK_THRESHOLD)
                seen = wa.rgba[..., 3] > 0.999
                skin = seen & np.all(wa.rgba == oa.rgba, axis=-1) & (wa.tear_mask == 0)
                row = {"view": view, "setting": label, "spp": spp,
                       "resolution": list(resolution), "tear_pixels": int(tear.sum()),
                       "seconds": round(min(ta, tb), 3),
                       "tear_rrmse": region_noise(wa.rgba, wb.rgba, tear),
                       "skin_rrmse": region_noise(wa.rgba, wb.rgba, skin)}
                row["tear_over_skin"] = row["tear_rrmse"] / max(row["skin_rrmse"], 1e-12)
                row["tear_var_time"] = row["tear_rrmse"] ** 2 * row["seconds"]
                rows.append(row)
                print(f"{view} | {label} | {spp} spp: tear rRMSE {row['tear_rrmse']:.4f}, skin "
                      f"{row['skin_rrmse']:.4f}, {row['seconds']:.1f} s", flush=True)
    for row in rows:
        base = next(r for r in rows if r["view"] == row["view"] and r["spp"] == row["spp"])
        row["gain_at_equal_time"] = base["tear_var_time"] / max(row["tear_var_time"], 1e-30)
    lines = ["# Noise inside the tear: the mirror light found by chance against traced", "",
             f"Scene: `{SPEC.relative_to(ROOT)}` at t = {TIME} s; seeds {SEEDS}; "
             "luminance relative RMSE from two seeds; time: one render, kernels compiled.", "",
             "| view | setting | spp | tear px | s / image | tear rRMSE | skin rRMSE | "
             "tear / skin | variance x time gain in the tear |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['view']} | {r['setting']} | {r['spp']} | {r['tear_pixels']} | "
                     f"{r['seconds']:.2f} | {r['tear_rrmse']:.4f} | {r['skin_rrmse']:.4f} | "
                     f"{r['tear_over_skin']:.2f} | {r['gain_at_equal_time']:.2f} |")
    machine = _machine()
    lines += ["", "Machine: " + ", ".join(f"{k} {v}" for k, v in machine.items())]
    write_text(out_dir / "tears.md", "\n".join(lines) + "\n")
    write_json(out_dir / "tears.json", {"rows": rows, "machine": machine, "quick": quick})
    print("\n".join(lines))
    return rows
