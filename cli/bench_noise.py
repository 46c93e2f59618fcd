"""``fxgen bench noise``: noise per second of fxgen's renders on its own eye close-up, by light
sampling and sampler, against Blender's Cycles on the same scene (not a test: it prints a
table and saves it in ``results/bench/noise.md`` and ``.json``).

The scene: ``scenes/stimuli/drip_closeup_pair.toml`` (the drop hanging at the left lower lid,
eye close-up, the studio rig) at 384 x 384 pixels, with its tear, at t = 0.3 s. Cycles renders
the same scene (:mod:`render.cycles_scene`: the same meshes, hair, camera, lights and
materials; CPU, 2 threads, no denoising, no adaptive sampling, no clamping, box filter) when a
Python with Blender's ``bpy`` 4.5 is given (``--cycles-python`` or ``$FXGEN_CYCLES_PYTHON``);
without one the Cycles rows are skipped with a message saying how to get it.

The noise: the relative RMSE of the pixels' luminance on the skin (the pixels whose centre
ray meets the skin mesh, Mitsuba's ``shape_index`` AOV; the same pixels in both renderers), of
an image against its renderer's converged image. It is measured without a converged
reference per setting: two renders of one setting at one spp with independent seeds, ``A``
and ``B``, have ``E[(A - B)^2] = 2 var``, so the relative RMSE is
``sqrt(mean((A - B)^2) / 2) / mean(R)`` over the skin, ``R`` the mean of every render of that
renderer (each setting renders the same image in the mean, the integrators being unbiased).

The time: a render's own time (``mi.render``; Cycles' ``bpy.ops.render.render`` with the
scene built and its BVH kept, persistent data), the shorter of two renders of one loaded scene
(the last seed's: its first render may compile kernels, the second never does). Per setting,
time is fitted as ``a + b spp`` (a start-up cost and a cost per sample) and the noise
interpolated between the measured spp on log-log axes (beyond the largest, falling as 1/sqrt(spp)); the spp that reaches a target
rRMSE (0.05, 0.02) and its time follow. ``rRMSE x sqrt(s)`` is the issue's figure of merit
per measured row.
"""

from __future__ import annotations

import gc
import json
import tempfile
import time as _time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

SCENE = "scenes/stimuli/drip_closeup_pair.toml"
TIME = 0.3
RESOLUTION = (384, 384)
SEEDS = (11, 23)
#: The code paths a setting may take back to what fxgen did before: ``split_skin``
#: (:data:`render.scene.SPLIT_SKIN`: the skin split where its blend weights are constant),
#: ``skin_diffuse_sampling_rate`` (:data:`render.materials.SKIN_DIFFUSE_SAMPLING_RATE`),
#: ``fixed_cost_cuts`` (:data:`render.integrator.FIXED_COST_CUTS`), ``shadow_cuts``
#: (:data:`render.integrator.SHADOW_CUTS`) and ``share_plugins``
#: (:data:`render.scene.SHARE_PLUGINS`).
BEFORE_SHADOW = {"shadow_cuts": False, "share_plugins": False}
#: The code paths of the last default before the fixed cost cuts.
BEFORE_CUTS = {"fixed_cost_cuts": False, **BEFORE_SHADOW}
BEFORE_CODE = {"split_skin": False, "skin_diffuse_sampling_rate": 1.0, **BEFORE_CUTS}
#: The stimulus preset's light selection and sampler, with Russian roulette from depth 3 (the
#: earlier default) and from depth 2 (now).
_RR3 = {"emitter_sampling": "contribution", "sampler": "multijitter", "rr_depth": 3}
_RR2 = {**_RR3, "rr_depth": 2}
#: (label, render overrides, spp measured, code paths). The first is "before" (this bench's
#: baseline); the one marked default is the stimulus preset's setting and today's code.
SETTINGS = (
    ("uniform lights, stratified (before)", {"emitter_sampling": "uniform", "sampler": "stratified"},
     (16, 64), BEFORE_CODE),
    ("contribution lights, stratified", {"emitter_sampling": "contribution",
                                         "sampler": "stratified"}, (16, 64), BEFORE_CODE),
    ("contribution lights, ldsampler", {"emitter_sampling": "contribution",
                                        "sampler": "ldsampler"}, (16, 64), BEFORE_CODE),
    ("contribution lights, multijitter", {"emitter_sampling": "contribution",
                                          "sampler": "multijitter"}, (16, 64), BEFORE_CODE),
    ("local lights, multijitter", {"emitter_sampling": "local", "sampler": "multijitter"},
     (16, 64), BEFORE_CODE),
    ("contribution lights, multijitter, roulette from depth 3", _RR3, (16, 64), BEFORE_CODE),
    ("+ the skin split where its blend weights are constant", _RR3, (16, 64),
     {**BEFORE_CODE, "split_skin": True}),
    ("+ the skin's diffuse lobe sampled 9 times as often as its specular one", _RR3, (16, 64),
     BEFORE_CUTS),
    ("+ roulette from depth 2", _RR2, (16, 64), BEFORE_CUTS),
    (("+ the fixed cost a render cut (mask cells near tears only, each loop traced once, one "
      "BSDF call a vertex)"), _RR2, (16, 64), BEFORE_SHADOW),
    (("+ no shadow ray where the BSDF sends no light to the light sample, the least hit record "
      "for shadow rays, equal BSDFs loaded once (default)"), _RR2, (16, 64, 256), {}),
)
#: The index in :data:`SETTINGS` of the stimulus preset's setting (``--default-only``).
DEFAULT = len(SETTINGS) - 1
#: (label, Cycles settings, spp measured): the first, unbiased, is what fxgen is compared with;
#: the second is Blender's own defaults, which clamp indirect light and blur glossy paths
#: (less noise, and less light: a bias no noise figure shows).
CYCLES_SETTINGS = (
    ("Cycles: no clamping, no glossy blur",
     {"sample_clamp_direct": 0.0, "sample_clamp_indirect": 0.0, "blur_glossy": 0.0},
     (16, 64, 256)),
    ("Cycles: Blender's defaults (indirect clamped at 10, glossy blur 1)",
     {"sample_clamp_direct": 0.0, "sample_clamp_indirect": 10.0, "blur_glossy": 1.0},
     (16, 64, 256)),
)
CYCLES_LABEL = CYCLES_SETTINGS[0][0]
TARGETS = (0.05, 0.02)
QUICK_SPP = (4, 16)


def _stimulus(root: Path, overrides: dict, spp: int, seed: int):
    from fxgen.spec.stimulus import load_stimulus

    return load_stimulus(root / SCENE, overrides={
        "render": {"resolution": list(RESOLUTION), "spp": int(spp), "rr_depth": 5, **overrides},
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
    # (0: no hit), measured on this scene; the skin is split in parts (render.split)
    ids = [s.id() for s in scene.shapes() if not s.is_emitter()]
    img = np.asarray(mi.render(scene, spp=1))
    skin = [i + 1.0 for i, key in enumerate(ids) if key == "skin" or key.startswith("skin_")]
    mask = np.isin(np.rint(img[..., -1]), skin)
    if mask.mean() < 0.3:
        raise RuntimeError(f"the skin mask covers {mask.mean():.1%} of the image: the "
                           "shape_index numbering is not what this benchmark assumes")
    return mask


def luminance(rgba: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of linear RGB(A) pixels, as float64."""
    x = np.asarray(rgba, dtype=np.float64)
    return x[..., 0] * 0.2126 + x[..., 1] * 0.7152 + x[..., 2] * 0.0722


def rrmse(a: np.ndarray, b: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> float:
    """Relative RMSE of one image from two of independent seeds, ``a`` and ``b``
    (``E[(a - b)^2] = 2 var``), over ``mask``, relative to ``ref``'s mean there."""
    return float(np.sqrt(np.mean((a - b)[mask] ** 2) / 2.0) / ref[mask].mean())


def time_fit(spps, seconds) -> tuple[float, float]:
    """``(a, b)`` of ``seconds = a + b spp`` (least squares; ``a`` >= 0)."""
    x, y = np.asarray(spps, float), np.asarray(seconds, float)
    if len(x) < 2:
        return 0.0, float(y[0] / x[0])
    b, a = np.polyfit(x, y, 1)
    if a < 0.0:
        a, b = 0.0, float(np.sum(x * y) / np.sum(x * x))
    return float(a), float(b)


def spp_for(target: float, spps, noise) -> float:
    """The spp at which the relative RMSE reaches ``target``: log-log interpolation between
    the measured ``(spps, noise)``, falling as 1/sqrt(spp) beyond the last (and before the
    first)."""
    x, y = np.log(np.asarray(spps, float)), np.log(np.asarray(noise, float))
    t = np.log(target)
    if t >= y[0]:
        return float(np.exp(x[0] - 2.0 * (t - y[0])))
    for i in range(len(x) - 1):
        if y[i] >= t >= y[i + 1]:
            f = (y[i] - t) / (y[i] - y[i + 1]) if y[i] != y[i + 1] else 0.0
            return float(np.exp(x[i] + f * (x[i + 1] - x[i])))
    return float(np.exp(x[-1] - 2.0 * (t - y[-1])))


def _frame(root: Path):
    """The bench scene's geometry at ``TIME`` (the same for every render setting)."""
    from cli.jobs import FaceCache
    from fxgen.frames import FrameSource

    stim = _stimulus(root, {}, 16, SEEDS[0])
    return FrameSource.for_stimulus(stim, FaceCache(None).get(stim)).at(TIME)


#: The module constants :func:`code_paths` sets, by its argument names.
_CODE_PATHS = {"split_skin": ("render.scene", "SPLIT_SKIN", bool),
               "skin_diffuse_sampling_rate": ("render.materials", "SKIN_DIFFUSE_SAMPLING_RATE",
                                              float),
               "fixed_cost_cuts": ("render.integrator", "FIXED_COST_CUTS", bool),
               "shadow_cuts": ("render.integrator", "SHADOW_CUTS", bool),
               "share_plugins": ("render.scene", "SHARE_PLUGINS", bool)}


@contextmanager
def code_paths(**paths):
    """Within the block, renders take the given code paths (the names of
    :data:`_CODE_PATHS`; see :data:`BEFORE_CODE`)."""
    import importlib

    unknown = sorted(set(paths) - set(_CODE_PATHS))
    if unknown:
        raise TypeError(f"code_paths: no code path {', '.join(unknown)}")
    saved = {}
    try:
        for name, value in paths.items():
            module, attr, kind = _CODE_PATHS[name]
            mod = importlib.import_module(module)
            saved[name] = (mod, attr, getattr(mod, attr))
            setattr(mod, attr, kind(value))
        yield
    finally:
        for mod, attr, value in saved.values():
            setattr(mod, attr, value)


def _mitsuba_setting(root: Path, overrides: dict, spps, frame, code=None) -> dict:
    """{spp: ([lum A, lum B], seconds)} of fxgen's renders of ``frame`` at one setting, with
    the code paths ``code`` (:func:`code_paths`)."""
    with code_paths(**(code or {})):
        return _mitsuba_renders(root, overrides, spps, frame)


def _mitsuba_renders(root: Path, overrides: dict, spps, frame) -> dict:
    from render.live import LiveScene
    from render.pair import Renderer

    out = {}
    for spp in spps:
        lum, secs = [], []
        for k, seed in enumerate(SEEDS):
            gc.collect()  # the last scene freed before the next loads
            live = LiveScene(Renderer(_stimulus(root, overrides, spp, seed), pairs=False), frame,
                             True)
            try:
                img = live.render()
                lum.append(luminance(img.rgba))
                if k == len(SEEDS) - 1:  # a loaded scene's first render may compile
                    secs += [img.seconds, live.render().seconds]  # kernels: the shorter
            finally:
                live.close()
        out[spp] = (lum, float(np.min(secs)))
    return out


def _cycles_settings(root: Path, python: str, settings, frame) -> dict:
    """{label: {spp: ([lum A, lum B], seconds)}} of Cycles' renders of ``frame``, for each of
    ``settings`` (one Blender process: the scene is built once)."""
    from render.cycles_scene import render_cycles, write_cycles_scene
    from render.pair import Renderer

    stim = _stimulus(root, {}, 16, SEEDS[0])
    with tempfile.TemporaryDirectory(prefix="fxgen-cycles-") as tmp:
        scene_dir = write_cycles_scene(Path(tmp), Renderer(stim, pairs=False), frame)
        jobs = [{"spp": 1, "seed": 1, "out": str(Path(tmp) / "warm.exr"),
                 "cycles": dict(settings[0][1])}]  # builds the BVH, loads the kernels
        for i, (label, options, spps) in enumerate(settings):
            for spp in spps:
                # the last seed twice: the shorter of its two renders is the time
                for k, seed in enumerate(SEEDS + SEEDS[-1:]):
                    jobs.append({"spp": int(spp), "seed": int(seed), "setting": i,
                                 "cycles": dict(options),
                                 "out": str(Path(tmp) / f"cycles_{i}_{spp}_{k}.exr")})
        done = render_cycles(python, scene_dir, jobs)
        out = {}
        for i, (label, _, spps) in enumerate(settings):
            out[label] = {}
            for spp in spps:
                mine = [j for j in done if j.get("setting") == i and j["spp"] == spp]
                lum = [luminance(read_render(mine[k]["out"])) for k in range(len(SEEDS))]
                out[label][spp] = (lum, float(min(j["seconds"] for j in mine[1:])))
    return out


def read_render(path: Path) -> np.ndarray:
    """A Cycles render that :mod:`render.cycles_blender` wrote: (h, w, 4) linear RGBA."""
    from outputs.images import read_exr

    chans, _ = read_exr(Path(path))
    missing = [c for c in "RGBA" if c not in chans]
    if missing:
        raise ValueError(f"{path}: no {', '.join(missing)} channel in the Cycles render")
    return np.stack([chans[c] for c in "RGBA"], axis=-1).astype(np.float32)


def _summary(label: str, renderer: str, measured: dict, mask: np.ndarray) -> tuple[list, dict]:
    ref = np.mean([im for lum, _ in measured.values() for im in lum], axis=0)
    rows = []
    for spp, (lum, secs) in sorted(measured.items()):
        e = rrmse(lum[0], lum[1], ref, mask)
        rows.append({"renderer": renderer, "setting": label, "spp": spp, "seconds": secs,
                     "rrmse": e, "rrmse_sqrt_s": e * float(np.sqrt(secs))})
    spps = [r["spp"] for r in rows]
    a, b = time_fit(spps, [r["seconds"] for r in rows])
    s = {"renderer": renderer, "setting": label, "start_s": a, "s_per_spp": b}
    for t in TARGETS:
        n = spp_for(t, spps, [r["rrmse"] for r in rows])
        s[f"spp_to_{t:g}"] = n
        s[f"seconds_to_{t:g}"] = a + b * n
    return rows, s


def noise_bench(out_dir: Path, *, root: Path | None = None, quick: bool = False,
                cycles_python: str | None = None, settings=SETTINGS,
                default_only: bool = False) -> dict:
    """Measure, print and save the tables (module text). ``default_only``: only the stimulus
    preset's setting and Cycles (no earlier rows; no "vs before" column)."""
    from cli.bench import _machine
    from render.cycles_scene import find_python
    from render.pair import Renderer

    root = Path(root or Path(__file__).resolve().parents[1])
    if default_only:
        settings = (settings[DEFAULT],)
    frame = _frame(root)
    mask = _skin_mask(Renderer(_stimulus(root, {}, 1, SEEDS[0]), pairs=False), frame)
    measured = {}
    for label, overrides, spps, code in settings:
        spps = QUICK_SPP if quick else spps
        measured[label] = ("fxgen (Mitsuba)", _mitsuba_setting(root, overrides, spps, frame, code))
        for spp, (_, secs) in measured[label][1].items():
            print(f"{label}, {spp} spp: {secs:.2f} s", flush=True)
    python, why = find_python(cycles_python)
    if python is None:
        print(f"Cycles skipped: {why}", flush=True)
    else:
        print(f"Cycles: {why}", flush=True)
        name = "Cycles " + why.split()[1]
        cycles = [(label, options, QUICK_SPP if quick else spps)
                  for label, options, spps in CYCLES_SETTINGS]
        for label, data in _cycles_settings(root, python, cycles, frame).items():
            measured[label] = (name, data)
    # the skin, where fxgen's converged image is not black
    first = next(iter(measured.values()))[1]
    ref0 = np.mean([im for lum, _ in first.values() for im in lum], axis=0)
    m = mask & (ref0 > 1e-4)
    rows, summary = [], []
    for label, (renderer, data) in measured.items():
        r, s = _summary(label, renderer, data, m)
        rows += r
        summary.append(s)
    base = None if default_only else summary[0]  # the first setting is "before"
    cyc = next((s for s in summary if s["setting"] == CYCLES_LABEL), None)
    cyc_default = next((s for s in summary if s["setting"] == CYCLES_SETTINGS[1][0]), None)
    for s in summary:
        for t in TARGETS:
            if base is not None:
                s[f"speedup_vs_before_{t:g}"] = (base[f"seconds_to_{t:g}"]
                                                 / s[f"seconds_to_{t:g}"])
            if cyc is not None:
                s[f"speedup_vs_cycles_{t:g}"] = cyc[f"seconds_to_{t:g}"] / s[f"seconds_to_{t:g}"]
                s[f"speedup_vs_cycles_defaults_{t:g}"] = (cyc_default[f"seconds_to_{t:g}"]
                                                          / s[f"seconds_to_{t:g}"])
    data = {"scene": SCENE, "time_s": TIME, "resolution": list(RESOLUTION),
            "skin_pixels": int(m.sum()), "machine": _machine(),
            "cycles": why, "date": _time.strftime("%Y-%m-%d %H:%M"), "rows": rows,
            "summary": summary}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "noise.json").write_text(json.dumps(data, indent=1) + "\n")
    text = report(data)
    (out_dir / "noise.md").write_text(text)
    print(text)
    return data


def report(data: dict) -> str:
    mc = data["machine"]
    title = (f"# Noise per second: {data['scene']} at {data['resolution'][0]} x "
             f"{data['resolution'][1]}, t = {data['time_s']} s")
    about = (f"{mc['cpus']} CPUs, {mc['processor']}, Mitsuba {mc['mitsuba']}; Cycles: "
             f"{data['cycles']}; skin pixels: {data['skin_pixels']}. rRMSE of the luminance "
             "on the skin against each renderer's own converged image, from two independent "
             "seeds; time per render with the scene built (module text of cli/bench_noise.py).")
    lines = [title, "", about,
             "", "| renderer | setting | spp | render s | rRMSE | rRMSE x sqrt(s) |",
             "|---|---|---|---|---|---|"]
    for r in data["rows"]:
        lines.append(f"| {r['renderer']} | {r['setting']} | {r['spp']} | {r['seconds']:.2f} | "
                     f"{r['rrmse']:.4f} | {r['rrmse_sqrt_s']:.4f} |")
    cyc = any("speedup_vs_cycles_0.05" in s for s in data["summary"])
    head = ("| renderer | setting | start s | s per spp | spp to 0.05 | s to 0.05 | spp to 0.02 "
            "| s to 0.02 | vs before (0.05 / 0.02) |"
            + (" vs Cycles (0.05 / 0.02) | vs Cycles' defaults (0.05 / 0.02) |" if cyc else ""))
    lines += ["", head, "|---" * (head.count("|") - 1) + "|"]
    for s in data["summary"]:
        line = (f"| {s['renderer']} | {s['setting']} | {s['start_s']:.2f} | {s['s_per_spp']:.3f} "
                f"| {s['spp_to_0.05']:.0f} | {s['seconds_to_0.05']:.1f} | {s['spp_to_0.02']:.0f} "
                f"| {s['seconds_to_0.02']:.1f} | {_ratio(s, 'before')} |")
        if cyc:
            line += f" {_ratio(s, 'cycles')} | {_ratio(s, 'cycles_defaults')} |"
        lines.append(line)
    return "\n".join(lines) + "\n"


def _ratio(summary: dict, what: str) -> str:
    """``"a / b"``: the speed-ups against ``what`` at 0.05 and 0.02, or "n/a" (not measured)."""
    keys = [f"speedup_vs_{what}_{t:g}" for t in TARGETS]
    if not all(k in summary for k in keys):
        return "n/a"
    return " / ".join(f"{summary[k]:.2f}" for k in keys)
