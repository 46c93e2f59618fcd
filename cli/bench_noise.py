"""``fxgen bench noise``: noise per second of fxgen's renders on its own eye close-up, by
integrator setting and sampler (not a test: it prints a table and saves it in
``results/bench/noise.md`` and ``.json``).

The scene: ``scenes/stimuli/drip_closeup_pair.toml`` (the drop hanging at the left lower lid,
eye close-up, the studio rig) at 384 x 384 pixels, with its tear, at t = 0.3 s. The noise: the
relative RMSE of the pixels' luminance on the skin (the pixels whose centre ray meets the skin
mesh, Mitsuba's ``shape_index`` AOV), of an image against the converged image.

How the noise is measured without a converged reference per setting. Two renders of one
setting at one spp with independent seeds, ``A`` and ``B``, have ``E[(A - B)^2] = 2 var``:
the relative RMSE is ``sqrt(mean((A - B)^2) / 2) / mean(R)`` over the skin, ``R`` a low-noise
image of the same scene (the mean of every render made; every setting renders the same image
in the mean, the integrator being unbiased), so no setting is measured against another's
noise or a reference's. The render time is ``mi.render``'s, the shorter of two renders after
the first of a setting and spp (which compiles its kernels). ``rRMSE x sqrt(time)`` is then constant for a setting (the noise falls as
1/sqrt(spp)): the time to reach a target rRMSE ``e`` is ``(rRMSE sqrt(t) / e)^2``, given for
0.05 and 0.02.
"""

from __future__ import annotations

import json
import time as _time
from pathlib import Path

import numpy as np

SCENE = "scenes/stimuli/drip_closeup_pair.toml"
TIME = 0.3
RESOLUTION = (384, 384)
#: (label, emitter_sampling, sampler)
SETTINGS = (
    ("uniform lights, stratified (before)", "uniform", "stratified"),
    ("uniform lights, independent", "uniform", "independent"),
    ("contribution lights, stratified", "contribution", "stratified"),
    ("contribution lights, independent", "contribution", "independent"),
    ("contribution lights, multijitter", "contribution", "multijitter"),
    ("contribution lights, ldsampler", "contribution", "ldsampler"),
)
SPP = (16, 64)
TARGETS = (0.05, 0.02)


def _stimulus(root: Path, emitter_sampling: str, sampler: str, spp: int, seed: int):
    from fxgen.spec.stimulus import load_stimulus

    return load_stimulus(root / SCENE, overrides={
        "render": {"resolution": list(RESOLUTION), "spp": int(spp), "sampler": sampler,
                   "emitter_sampling": emitter_sampling},
        "seed": int(seed), "times": [TIME]})


def _skin_mask(renderer, frame) -> np.ndarray:
    """Pixels whose centre ray meets the skin: Mitsuba's ``shape_index`` AOV at 1 spp."""
    import mitsuba as mi

    from render.scene import load_scene

    d = renderer.scene_dict(frame, with_tear=True, moments=False)
    d = {**d, "integrator": {"type": "aov", "aovs": "s:shape_index"}}
    d["sensor"] = {**d["sensor"], "sampler": {"type": "independent", "sample_count": 1}}
    scene = load_scene(d)
    # Mitsuba 3.9.1's shape_index: 1 + the shape's place among the shapes that emit nothing
    # (0: no hit), measured on this scene
    ids = [s.id() for s in scene.shapes() if not s.is_emitter()]
    img = np.asarray(mi.render(scene, spp=1))
    mask = np.isclose(img[..., -1], float(ids.index("skin") + 1))
    if mask.mean() < 0.3:
        raise RuntimeError(f"the skin mask covers {mask.mean():.1%} of the image: the "
                           "shape_index numbering is not what this benchmark assumes")
    return mask


def _luminance(rgba: np.ndarray) -> np.ndarray:
    return rgba[..., 0] * 0.2126 + rgba[..., 1] * 0.7152 + rgba[..., 2] * 0.0722


def noise_bench(out_dir: Path, *, root: Path | None = None, quick: bool = False) -> dict:
    from cli.bench import _machine
    from fxgen.frames import FrameSource
    from render.pair import Renderer

    root = Path(root or Path(__file__).resolve().parents[1])
    spps = (4, 16) if quick else SPP
    rows, images, mask = [], {}, None
    face = None
    for label, emitters, sampler in SETTINGS:
        for spp in spps:
            lum, secs = [], []
            for k, seed in enumerate((11, 23)):
                stim = _stimulus(root, emitters, sampler, spp, seed)
                if face is None:
                    from cli.jobs import FaceCache

                    face = FaceCache(None).get(stim)
                frame = FrameSource.for_stimulus(stim, face).at(TIME)
                renderer = Renderer(stim, pairs=False)
                if mask is None:
                    mask = _skin_mask(renderer, frame)
                img = renderer.render(frame, with_tear=True)
                lum.append(_luminance(img.rgba).astype(np.float64))
                if k == 1:  # the first render of a setting and spp compiles its kernels
                    secs.append(img.seconds)
                    secs.append(renderer.render(frame, with_tear=True).seconds)
                images.setdefault((label, spp), []).append(lum[-1])
            rows.append({"setting": label, "emitter_sampling": emitters, "sampler": sampler,
                         "spp": spp, "seconds": float(np.min(secs)), "_pair": lum})
            print(f"{label}, {spp} spp: {np.min(secs):.2f} s", flush=True)
    ref = np.mean([im for ims in images.values() for im in ims], axis=0)
    m = mask & (ref > 1e-4)
    for r in rows:
        a, b = r.pop("_pair")
        r["rrmse"] = float(np.sqrt(np.mean((a - b)[m] ** 2) / 2.0) / ref[m].mean())
        r["rrmse_sqrt_s"] = r["rrmse"] * np.sqrt(r["seconds"])
        for e in TARGETS:
            r[f"seconds_to_{e:g}"] = (r["rrmse_sqrt_s"] / e) ** 2
    base = {r["spp"]: r for r in rows if r["setting"] == SETTINGS[0][0]}
    for r in rows:
        r["speedup_vs_before"] = base[r["spp"]]["rrmse_sqrt_s"] ** 2 / r["rrmse_sqrt_s"] ** 2
    data = {"scene": SCENE, "time_s": TIME, "resolution": list(RESOLUTION),
            "skin_pixels": int(m.sum()), "machine": _machine(),
            "date": _time.strftime("%Y-%m-%d %H:%M"), "rows": rows}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "noise.json").write_text(json.dumps(data, indent=1) + "\n")
    about = (f"{data['machine']['cpus']} CPUs, {data['machine']['processor']}, Mitsuba "
             f"{data['machine']['mitsuba']}; skin pixels: {data['skin_pixels']}; rRMSE of the "
             "luminance on the skin (RMSE over the mean), from two independent seeds (module "
             "text).")
    header = ("| setting | spp | mi.render s | rRMSE | rRMSE x sqrt(s) | s to 0.05 | s to 0.02 "
              "| speed-up |")
    lines = [f"# Noise per second: {SCENE} at {RESOLUTION[0]} x {RESOLUTION[1]}, t = {TIME} s",
             "", about, "", header, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['setting']} | {r['spp']} | {r['seconds']:.2f} | {r['rrmse']:.4f} | "
                     f"{r['rrmse_sqrt_s']:.4f} | {r['seconds_to_0.05']:.1f} | "
                     f"{r['seconds_to_0.02']:.1f} | {r['speedup_vs_before']:.2f} |")
    (out_dir / "noise.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return data
