"""``fxgen bench study``: where a study's wall time goes.

Runs the example study ``scenes/studies/tears_closeup.toml`` (2 faces x 2 expressions x 2 tears
x 2 times: 16 pairs, 22 distinct images) at its own settings (384 x 384, 36 spp) and at
128 x 128, 9 spp in this process, and at its own settings on 1 and 2 local workers and on a
Dask LocalCluster of 2 (``--quick``: 96 x 96 at 9 spp and 64 x 64 at 4 spp, and 96 x 96 on 2
local workers), each in a fresh process
(no face or scene kept from the one before; drjit's kernel cache and fxgen's face caches on
disk are as they are), and reports per configuration the images, the wall time, Mitsuba's
render time (the time inside ``mi.render``, kernel compilation included and shown apart), its
share of the wall time, images per minute, and the harness's time by stage.

Stages are measured from outside, by wrapping the functions that do each stage's work
(:data:`STAGES`) with timers that count a nested call's time once, in the innermost stage, so
the same benchmark measures any version of the harness (a stage it lacks shows 0). What no
wrapped function covers is ``other``.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from outputs.results import write_json, write_text

SPEC = "tears_closeup.toml"
#: (label, resolution or None for the study's own, spp or None, where: None in the process,
#: N for ``workers=N``, ``"dask:N"`` for a Dask LocalCluster of N workers started beforehand).
CONFIGS = (("study's own (384x384, 36 spp)", None, None, None),
           ("128x128, 9 spp", (128, 128), 9, None),
           ("study's own, 1 local worker", None, None, 1),
           ("study's own, 2 local workers", None, None, 2),
           ("study's own, Dask LocalCluster of 2", None, None, "dask:2"))
QUICK_CONFIGS = (("96x96, 9 spp", (96, 96), 9, None), ("64x64, 4 spp", (64, 64), 4, None),
                 ("96x96, 9 spp, 2 local workers", (96, 96), 9, 2))

#: Stage -> the functions whose (exclusive) time it is: ``module:attribute[.attribute]``. A
#: function bound under another name elsewhere (``from m import f``) is wrapped there too.
STAGES = {
    "face": ["cli.jobs:FaceCache.get"],
    "frame geometry": ["fxgen.frames:FrameSource.at", "fxgen.frames:FrameSource.__init__"],
    "tear check": ["fxgen.frames:Frame.check_tears"],
    "shape specs": ["render.scene:shape_specs", "render.hair:hair_specs",
                    "render.live:LiveScene._geometry"],
    "mesh building": ["render.scene:build_shapes", "render.hair:build_hair_shapes"],
    "scene load (mi.load_dict)": ["render.scene:load_scene"],
    "scene upload": ["render.mesh_adapter:set_scene_geometry", "render.hair:set_scene_hair"],
    "scene update (params.update, BVH)": ["mitsuba:SceneParameters.update"],
    "tear mask pass": ["render.masks:primary_aovs"],
    "AOV readout": ["render.pair:render_loaded"],
    "write images": ["cli.jobs:_write"],
    "pair metrics": ["render.metrics:pair_metrics", "render.masks:difference_mask",
                     "outputs.images:display_codes"],
    "records": ["outputs.study:StudyFolder.record", "outputs.study:StudyFolder.still_valid"],
    "summary (manifests, exports, gallery)": ["outputs.study:StudyFolder.write_summary"],
    "Mitsuba render": ["mitsuba:render"],
}
#: Stages that are not the harness's work.
NOT_HARNESS = ("Mitsuba render", "probe overhead")


class _Probe:
    """Exclusive seconds per stage of wrapped functions (nested calls counted once)."""

    def __init__(self):
        self.seconds: dict[str, float] = {s: 0.0 for s in STAGES}
        self.seconds["probe overhead"] = 0.0  # reading drjit's kernel history
        self.calls: dict[str, int] = {s: 0 for s in STAGES}
        self.compile_s = 0.0
        self.kernels_compiled = 0
        self._stack: list[float] = []

    def _wrapper(self, fn, stage):
        probe = self
        is_render = stage == "Mitsuba render"

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if is_render:  # kernel history on for the render only (it is costly to keep)
                import drjit as dr

                dr.set_flag(dr.JitFlag.KernelHistory, True)
            probe._stack.append(0.0)
            start = time.perf_counter()
            try:
                out = fn(*args, **kwargs)
                if is_render:
                    dr.eval(out)
                    dr.sync_thread()
                return out
            finally:
                dt = time.perf_counter() - start
                inner = probe._stack.pop()
                probe.seconds[stage] += dt - inner
                probe.calls[stage] += 1
                if is_render:
                    t0 = time.perf_counter()
                    for k in dr.kernel_history():
                        if not k.get("cache_hit", True):
                            probe.kernels_compiled += 1
                            probe.compile_s += (k.get("codegen_time", 0.0)
                                                + k.get("backend_time", 0.0)) / 1000.0
                    dr.set_flag(dr.JitFlag.KernelHistory, False)
                    overhead = time.perf_counter() - t0
                    probe.seconds["probe overhead"] += overhead
                    dt += overhead
                if probe._stack:
                    probe._stack[-1] += dt

        timed.__fxgen_probe__ = True
        return timed

    def install(self) -> list[str]:
        """Wrap every function of :data:`STAGES` that this version of fxgen has; the ones
        found."""
        import importlib

        found = []
        for stage, targets in STAGES.items():
            for target in targets:
                module, attr = target.split(":")
                try:
                    owner = importlib.import_module(module)
                except ImportError:
                    continue
                parts = attr.split(".")
                for p in parts[:-1]:
                    owner = getattr(owner, p, None)
                    if owner is None:
                        break
                fn = getattr(owner, parts[-1], None) if owner is not None else None
                if fn is None or getattr(fn, "__fxgen_probe__", False):
                    continue
                wrapped = self._wrapper(fn, stage)
                setattr(owner, parts[-1], wrapped)
                if len(parts) == 1:  # `from module import fn` elsewhere
                    for mod in list(sys.modules.values()):
                        if mod is None or not getattr(mod, "__name__", "").startswith(
                                ("cli", "render", "outputs", "fxgen")):
                            continue
                        if getattr(mod, parts[-1], None) is fn:
                            setattr(mod, parts[-1], wrapped)
                found.append(target)
        return found


def _child(config: dict) -> dict:
    """One configuration, in this process (called in a fresh one by :func:`study_bench`)."""
    import drjit as dr

    import cli.jobs  # noqa: F401  (import what the probes wrap)
    import outputs.study  # noqa: F401
    from fxgen.spec import scenes_dir
    from render.variants import use_variant

    for mod in ("render.live", "render.pair", "render.masks", "render.hair", "render.metrics",
                "outputs.images", "render.mesh_adapter", "fxgen.frames"):
        try:  # what this version of fxgen has
            __import__(mod)
        except ImportError:
            pass
    use_variant("auto")
    probe = _Probe()
    found = probe.install()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    overrides = None
    if config["resolution"] is not None:
        overrides = {"render": {"resolution": list(config["resolution"]), "spp": config["spp"]}}
    from cli.jobs import run_study
    from fxgen.face.cache import cache_dir

    derived = cache_dir() / "derived"
    before = len(list(derived.glob("*.npz"))) if derived.is_dir() else 0
    where = config.get("where")
    kwargs, cluster, workers = {}, None, 1
    if isinstance(where, int):
        kwargs["workers"] = workers = where
    elif isinstance(where, str) and where.startswith("dask:"):
        from distributed import LocalCluster

        workers = int(where.split(":")[1])
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        kwargs["scheduler"] = cluster.scheduler_address
    try:
        with tempfile.TemporaryDirectory(prefix="fxgen-bench-study-") as tmp:
            start = time.perf_counter()
            info = run_study(scenes_dir() / "studies" / SPEC, Path(tmp) / "out",
                             overrides=overrides, **kwargs)
            wall = time.perf_counter() - start
            run = json.loads((Path(tmp) / "out" / "run.json").read_text())
    finally:
        if cluster is not None:
            cluster.close()
    after = len(list(derived.glob("*.npz"))) if derived.is_dir() else 0
    seconds = probe.seconds
    if "worker_stages_s" in run:  # the workers' own stage times (they ran the renders)
        ws = run["worker_stages_s"]
        seconds = {s: 0.0 for s in probe.seconds}
        seconds["Mitsuba render"] = ws.get("render", 0.0)
        seconds["scene load (mi.load_dict)"] = ws.get("scene_load", 0.0)
        seconds["scene update (params.update, BVH)"] = ws.get("scene_update", 0.0)
        seconds["scene upload"] = ws.get("scene_upload", 0.0)
        seconds["frame geometry"] = ws.get("frame", 0.0)
        seconds["tear check"] = ws.get("check", 0.0)
        seconds["face"] = ws.get("face", 0.0)
        seconds["AOV readout"] = ws.get("aovs", 0.0)
        for k, v in probe.seconds.items():  # this process: writing, metrics, records
            if k in ("write images", "pair metrics", "records",
                     "summary (manifests, exports, gallery)", "probe overhead"):
                seconds[k] = v
    return {"config": config["label"], "images": info["images"], "pairs": info["pairs"],
            "workers": workers, "where": info.get("rendered_on", "this process"),
            "wall_s": wall, "stages_s": seconds, "calls": probe.calls,
            "compile_s": probe.compile_s, "kernels_compiled": probe.kernels_compiled,
            "scene_loads": info.get("scene_loads"), "scene_updates": info.get("scene_updates"),
            "derived_cache_files_before": before, "derived_cache_files_written": after - before,
            "probes": found}


def study_bench(out_dir: Path, quick: bool = False, *, tag: str = "") -> dict:
    """Run every configuration in its own process; print and save ``study{tag}.md`` /
    ``.json`` in ``out_dir``."""
    from cli.bench import _machine
    from render.variants import use_variant

    choice = use_variant("auto")
    root = Path(__file__).resolve().parents[1]  # this checkout, whatever is installed
    rows = []
    for label, res, spp, where in (QUICK_CONFIGS if quick else CONFIGS):
        config = {"label": label, "resolution": res, "spp": spp, "where": where}
        env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        code = ("import json, sys; from cli.bench_study import _child; "
                f"print('FXGEN-BENCH ' + json.dumps(_child(json.loads({json.dumps(json.dumps(config))}))))")
        proc = subprocess.run([sys.executable, "-c", code], cwd=root, env=env,
                              capture_output=True, text=True, check=False)
        line = next((x for x in proc.stdout.splitlines() if x.startswith("FXGEN-BENCH ")), None)
        if proc.returncode != 0 or line is None:
            raise RuntimeError(f"bench study, {label}: the run failed:\n{proc.stderr[-3000:]}")
        rows.append(_row(json.loads(line[len("FXGEN-BENCH "):])))
    data = {"variant": choice.variant, "machine": _machine(), "spec": f"scenes/studies/{SPEC}",
            "code": _code_version(root), "rows": rows}
    _print(data)
    _report(data, Path(out_dir), tag)
    return data


def _row(r: dict) -> dict:
    stages = dict(r["stages_s"])
    render = stages.pop("Mitsuba render")
    n = max(1, int(r.get("workers", 1)))
    # With N workers the time available is N x wall (the workers render side by side).
    other = r["wall_s"] * n - render - sum(stages.values())
    harness = r["wall_s"] * n - render - stages.get("probe overhead", 0.0)
    return {**r, "render_s": render, "render_share_pct": 100.0 * render / (r["wall_s"] * n),
            "images_per_min": 60.0 * r["images"] / r["wall_s"], "harness_s": harness,
            "harness_stages_s": {**{k: v for k, v in stages.items() if v > 0.0005},
                                 "other": other}}


def _code_version(root: Path) -> str:
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=False).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                "cli", "render", "fxgen", "outputs"],
                               capture_output=True, text=True, check=False).stdout.strip()
        return head + (" + working-tree changes" if dirty else "")
    except OSError:
        return "unknown"


def _print(data: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"study benchmark ({data['spec']}, {data['variant']}, "
                        f"{data['machine']['cpus']} cores)")
    for col in ("configuration", "images", "wall s", "mi.render s", "of which compile s",
                "render share", "images/min", "harness s", "largest harness stages"):
        table.add_column(col)
    for r in data["rows"]:
        top = sorted(r["harness_stages_s"].items(), key=lambda kv: -kv[1])[:4]
        table.add_row(r["config"], str(r["images"]), f"{r['wall_s']:.1f}", f"{r['render_s']:.1f}",
                      f"{r['compile_s']:.1f}", f"{r['render_share_pct']:.0f} %",
                      f"{r['images_per_min']:.1f}", f"{r['harness_s']:.1f}",
                      ", ".join(f"{k} {v:.1f}" for k, v in top))
    Console(width=200, highlight=False).print(table)


def _report(data: dict, out_dir: Path, tag: str = "") -> tuple[Path, Path]:
    m = data["machine"]
    stages = []
    for r in data["rows"]:
        for k in r["harness_stages_s"]:
            if k not in stages:
                stages.append(k)
    lines = [
        "# Study benchmark", "",
        f"`{data['spec']}` (16 pairs, 22 distinct images), variant `{data['variant']}`, "
        f"{m['cpus']} cores ({m['processor']}), Mitsuba {m['mitsuba']}, drjit {m['drjit']}; "
        f"code {data['code']}.", "",
        "Each configuration runs in a fresh process. *mi.render* is the time inside Mitsuba's "
        "render call (kernel compilation included, shown apart where measured: not inside "
        "workers); *share* is it over the wall time (with N workers, over N x the wall time: "
        "each worker's time in Mitsuba); the harness is everything else, by stage (exclusive "
        "seconds of the functions doing each stage's work; *other* is what none of them "
        "covers). Worker runs count their start (spawning, imports) in the wall time; the Dask "
        "LocalCluster is started before the clock starts, as a running cluster would be.", "",
        "| configuration | images | wall s | mi.render s | of which compile s | render share "
        "| images / min | harness s | scene loads / updates |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["rows"]:
        here = r.get("where", "this process") == "this process"
        compiled = (f"{r['compile_s']:.1f} ({r['kernels_compiled']} kernels)" if here else "-")
        lines.append(f"| {r['config']} | {r['images']} | {r['wall_s']:.1f} | {r['render_s']:.1f} "
                     f"| {compiled} "
                     f"| {r['render_share_pct']:.1f} % | {r['images_per_min']:.1f} "
                     f"| {r['harness_s']:.1f} | {r['scene_loads'] or '-'} / "
                     f"{r['scene_updates'] if r['scene_updates'] is not None else '-'} |")
    lines += ["", "Harness seconds by stage:", "",
              "| stage | " + " | ".join(r["config"] for r in data["rows"]) + " |",
              "|---|" + "---|" * len(data["rows"])]
    for k in stages:
        lines.append(f"| {k} | " + " | ".join(f"{r['harness_stages_s'].get(k, 0.0):.2f}"
                                              for r in data["rows"]) + " |")
    lines += ["", "Face caches on disk before each run (derived values, "
              "`$FXGEN_CACHE_DIR/derived`): " + ", ".join(
                  f"{r['config']}: {r['derived_cache_files_before']} files, "
                  f"{r['derived_cache_files_written']} written" for r in data["rows"]) + ".", ""]
    name = f"study{tag}"
    return (write_text(out_dir / f"{name}.md", "\n".join(lines) + "\n"),
            write_json(out_dir / f"{name}.json", data))
