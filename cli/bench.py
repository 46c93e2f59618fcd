"""Benchmarks: ``fxgen bench render | deform | memory``. Not tests: each prints a table and saves
it (Markdown and JSON) in ``results/bench/``.

* ``render``: seconds per animation frame, stage by stage, updating the scene in place, rebuilding
  it every frame, and through the ``mitsuba`` command line on exported XML; the scene is a
  ~82k-triangle egg whose vertices move every frame, plus a water drop in front of it that grows
  and changes its mesh resolution half way (a topology change), under the studio rig; then
  ``fxgen animate`` on the procedural head (``scenes/stimuli/shed_left_pair.toml``: the ``sad``
  expression animating, a shedding tear growing). Per-frame means exclude each mode's first frame
  (kernel compilation, reported apart).
* ``deform``: frames per second of :meth:`fxgen.layers.Deformer.deform` and
  :meth:`~fxgen.layers.Deformer.displacement`, for one layer (``surprise``'s forehead) and for the
  ``sad`` preset, at about 100k and 1M region vertices, on a synthetic grid face, against the
  obvious per-vertex Python loop (timed on :data:`LOOP_SAMPLE` vertices, extrapolated).
* ``memory``: RSS over a long in-place animation: it should stay flat however many frames.
* ``face``: what a face costs per stimulus: building it (the ICT head's first build in a
  process, with its on-disk refinement cache cold and warm, then a new identity), the geometry
  of one frame (the ``crying`` expression and a shedding tear), loading the scene and rendering
  one image, frontal and eye close-up, for the ICT head with and without hair and for the
  procedural head.
* ``water``: the shed tear at t = 1 s against dry skin, inside its mask: mean luminance and
  brightest-1 % ratios (:mod:`cli.bench_water`).
* ``noise``: noise per second on the eye close-up (``scenes/stimuli/drip_closeup_pair.toml``,
  384 x 384): relative RMSE on the skin against render time, by how next-event estimation
  picks a light, by sampler and Russian roulette, and Blender's Cycles on the same scene when
  a Python with ``bpy`` 4.5 is given (:mod:`cli.bench_noise`, :mod:`render.cycles_scene`).
* ``study``: the example study ``scenes/studies/tears_closeup.toml`` at its own settings and at
  128 x 128, 9 spp: wall time, Mitsuba's render time and share, images per minute, the
  harness's time by stage (:mod:`cli.bench_study`).
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from outputs.results import write_json, write_text

RENDER_CONFIGS = (((256, 256), 16), ((512, 512), 64))
RENDER_FRAMES = {"inplace": 100, "rebuild": 20, "mitsuba-cli": 5}
RENDER_FRAMES_HIGH = {"inplace": 20, "rebuild": 10, "mitsuba-cli": 4}
#: The real thing, in place: the procedural head with the `sad` expression animating and a
#: shedding tear growing down the cheek, eye close-up.
HEAD_SPEC = "shed_left_pair.toml"
HEAD_FRAMES = 20
#: Vertices the Python loop baseline of ``deform`` is timed on (then extrapolated per vertex).
LOOP_SAMPLE: int = 20000
#: Frames timed per ``deform`` case (the median is reported).
DEFORM_FRAMES: int = 40


def add_arguments(p) -> None:
    p.add_argument("which", choices=("render", "deform", "memory", "face", "water", "study",
                                     "noise", "tears"),
                   help="which benchmark")
    p.add_argument("--out", type=Path, default=Path("results/bench"), help="where the tables go")
    p.add_argument("--quick", action="store_true",
                   help="render: a tenth of the frames; study: 96x96 and 64x64 images")
    p.add_argument("--frames", type=int, default=300, help="memory: frames to render")
    p.add_argument("--cycles-python", default=None, metavar="PYTHON",
                   help="noise: a Python that imports Blender's bpy 4.5, for the Cycles rows "
                        "(default: $FXGEN_CYCLES_PYTHON; none: those rows are skipped)")
    p.add_argument("--default-only", action="store_true",
                   help="noise: only the stimulus preset's setting and Cycles, not the earlier "
                        "code paths (about 12 minutes instead of 22 with Cycles)")


def run(args) -> int:
    from outputs.results import check_output_folder

    check_output_folder(args.out, what="--out")
    if args.which == "deform":
        deform_bench(args.out)
    elif args.which == "face":
        face_bench(args.out, quick=args.quick)
    elif args.which == "study":  # cli/bench_study.py: where a study's wall time goes
        from cli.bench_study import study_bench

        study_bench(args.out, quick=args.quick)
    elif args.which == "water":  # cli/bench_water.py: luminance under a shed film vs dry skin
        from cli.bench_water import water_bench

        water_bench(args.out, quick=args.quick)
    elif args.which == "noise":  # cli/bench_noise.py: noise per second by light sampling, sampler
        from cli.bench_noise import noise_bench

        noise_bench(args.out, quick=args.quick, cycles_python=args.cycles_python,
                    default_only=args.default_only)
    elif args.which == "tears":  # cli/bench_tears.py: noise inside the tear, mirror light
        from cli.bench_tears import tears_bench

        tears_bench(args.out, quick=args.quick)
    elif args.which == "memory":
        rss = memory_bench(args.out, args.frames)
        print(f"RSS {rss[min(5, len(rss) - 1)]:.0f} MiB at frame 5, {rss[-1]:.0f} MiB at frame "
              f"{len(rss) - 1}; table in {args.out / 'memory.md'}")
    else:
        data = render_bench(quick=args.quick)
        render_report(data, args.out)
        _print_render(data)
    return 0


def _machine() -> dict:
    import drjit as dr
    import mitsuba as mi

    return {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
            "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "mitsuba": mi.__version__, "drjit": dr.__version__}


# -- render ---------------------------------------------------------------------------------------


class _EggSource:
    """The egg breathing, and a drop in front of it that grows and changes resolution at 0.5."""

    def __init__(self, face):
        self.face = face

    def at(self, t):
        from fxgen.frames import Frame

        v = self.face.skin.vertices * (1.0 + 0.01 * np.sin(3.0 * t))
        face = self.face.with_skin_vertices(v)
        r = 2.0 + 1.0 * t
        mesh = trimesh.creation.icosphere(3 if t < 0.5 else 4, radius=r)
        tear = trimesh.Trimesh(mesh.vertices + [10.0, 0.0, 91.5 + r], mesh.faces, process=False)
        return Frame(t, face, (("drop", tear),), np.zeros(len(v), np.float32))


def _egg_setup(prefix: str):
    """The egg, its frame source, a scratch folder and the drop's PLY there."""
    from fxgen.face.synthetic import egg

    face = egg(6)
    src = _EggSource(face)
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    drop_path = tmp / "drop.ply"
    src.at(0.0).tears[0][1].export(drop_path)
    return face, src, tmp, drop_path


def _egg_stimulus(face, res, spp, drop_path, integrator="path"):
    from fxgen.spec import StimulusSpec, resolve

    cam = {"preset": "frontal", "origin": [0.0, 0.0, 500.0], "target": [0.0, 0.0, 0.0], "fov_deg": 30.0}
    spec = StimulusSpec(tears=({"kind": "mesh", "name": "drop", "path": str(drop_path)},),
                        camera=cam, render={"resolution": list(res), "spp": spp,
                                            "integrator": integrator})
    return resolve(spec, face_fingerprint=face.fingerprint())


def _summary(name, res, spp, stats, n):
    """A table row from per-frame :class:`cli.jobs.FrameStats` (first frame apart)."""
    rest = stats[1:] or stats

    def mean(attr):
        return statistics.fmean(getattr(s, attr) for s in rest)

    total, mitsuba, render = mean("total_s"), mean("mitsuba_s"), mean("render_s")
    harness = mean("harness_s")
    return {"mode": name, "resolution": f"{res[0]}x{res[1]}", "spp": spp, "frames": n,
            "s_per_frame": total, "s_in_render": render, "s_in_update": mean("update_s"),
            "s_geometry": mean("geometry_s"), "s_check": mean("check_s"),
            "s_upload": mean("upload_s"), "s_write": mean("write_s"), "s_harness": harness,
            "overhead_pct": 100.0 * harness / mitsuba,
            "outside_render_pct": 100.0 * (total - render) / total,
            "first_frame_s": stats[0].total_s}


def _head_rows(quick: bool) -> list[dict]:
    from cli.jobs import animate
    from fxgen.spec import load_stimulus, scenes_dir

    rows = []
    n = 4 if quick else HEAD_FRAMES
    for integrator in ("path", "tearpath"):
        stim = load_stimulus(scenes_dir() / "stimuli" / HEAD_SPEC,
                             overrides={"render": {"resolution": [256, 256], "spp": 16,
                                                   "integrator": integrator}})
        tmp = Path(tempfile.mkdtemp(prefix="fxgen-bench-head-"))
        r = animate(stim, tmp, times=np.linspace(0.2, 1.0, n), movie_files=False)
        rows.append(_summary(f"head, {integrator}", (256, 256), 16, r.stats, n))
    return rows


def render_bench(quick: bool = False) -> dict:
    from cli.jobs import animate, rss_mb
    from render.export import render_with_cli, stimulus_scene_files
    from render.pair import Renderer

    face, src, tmp, drop_path = _egg_setup("fxgen-bench-")
    rows, rss = [], {}
    variant = None
    for (res, spp), counts in zip(RENDER_CONFIGS, (RENDER_FRAMES, RENDER_FRAMES_HIGH)):
        if quick:
            counts = {k: max(2, v // 10) for k, v in counts.items()}
        for mode, integrator in (("inplace", "path"), ("rebuild", "path"), ("inplace", "tearpath")):
            n = counts[mode]
            stim = _egg_stimulus(face, res, spp, drop_path, integrator)
            r = animate(stim, tmp / f"{mode}_{integrator}_{res[0]}", times=np.linspace(0.0, 1.0, n),
                        mode=mode, source=src, movie_files=False, face=face)
            rows.append(_summary(mode if integrator == "path" else f"{mode}, {integrator}",
                                 res, spp, r.stats, n))
            rss[f"{mode}_{integrator}_{res[0]}"] = [round(s.rss_mb, 1) for s in r.stats]
        # The mitsuba command line: export each frame (XML + PLY) and run the renderer on it.
        stim = _egg_stimulus(face, res, spp, drop_path)
        renderer = Renderer(stim, pairs=False)
        variant = renderer.choice
        n = counts["mitsuba-cli"]
        per, cli_only = [], []
        for i, t in enumerate(np.linspace(0.0, 1.0, n)):
            start = time.perf_counter()
            files, _ = stimulus_scene_files(renderer, src.at(float(t)))
            folder = tmp / f"cli_{res[0]}_{i}"
            for rel, data in files.items():
                (folder / rel).parent.mkdir(parents=True, exist_ok=True)
                (folder / rel).write_bytes(data)
            cli_s = render_with_cli(folder / "scene.xml", tmp / f"cli_{res[0]}_{i}.exr",
                                    variant=renderer.choice.variant, threads=None)
            per.append(time.perf_counter() - start)  # `-t N` makes 3.9.1 hang after writing
            cli_only.append(cli_s)
        rows.append({"mode": "mitsuba-cli", "resolution": f"{res[0]}x{res[1]}", "spp": spp,
                     "frames": n, "s_per_frame": statistics.fmean(per[1:]),
                     "cli_process_s": statistics.fmean(cli_only[1:]), "first_frame_s": per[0]})
    rows += _head_rows(quick)
    return {
        "variant": variant.variant, "variant_reason": variant.reason, "machine": _machine(),
        "scene": f"{len(face.skin.faces)}-triangle egg + growing drop (topology change at t=0.5), "
                 "studio rig, path depth 8",
        "rows": rows, "rss_mb": rss, "final_rss_mb": rss_mb(),
    }


def render_report(data: dict, out_dir: Path) -> tuple[Path, Path]:
    """``render.md`` and ``render.json`` in ``out_dir``."""
    m = data["machine"]
    lines = [
        "# Render benchmark", "",
        f"Variant `{data['variant']}` ({data['variant_reason']}); {m['cpus']} cores "
        f"({m['processor']}), Mitsuba {m['mitsuba']}, drjit {m['drjit']}.",
        f"Scene: {data['scene']}.", "",
        "Per-frame means exclude each mode's first frame (reported apart: kernel compile, scene load).",
        "`inplace`: mi.traverse + params.update per frame; `rebuild`: mi.load_dict per frame;",
        "`mitsuba-cli`: export XML + PLY per frame and run the `mitsuba` command line on it.",
        "All with the `path` integrator, except the rows marked `tearpath` (fxgen's default for stimuli).",
        f"`head`: `fxgen animate` on the procedural head, scenes/stimuli/{HEAD_SPEC} (sad expression",
        "animating, a shedding tear growing), 256x256, 16 spp, frames at t = 0.2 ... 1.0 s.", "",
        "Columns, seconds per frame: *render* is `mi.render` plus reading the image back; *update* is",
        "Mitsuba bringing the scene up to date (`params.update()`, whose Embree BVH rebuild covers",
        "every mesh, or `mi.load_dict`); *geometry* is building the frame's meshes (for the egg, the",
        "benchmark's own deforming egg and drop); *check* the tear-in-skin test (a user's tear mesh:",
        "every frame; fxgen's own tears: the first frame); *upload* copying arrays into Mitsuba;",
        "*write* encoding the frame and handing its PNG to a second thread, which compresses and",
        "writes it alongside the next frame. *Harness overhead* is everything that is not Mitsuba",
        "(geometry + check + upload + write) over Mitsuba's time (update + render).", "",
        "| mode | resolution | spp | frames | s / frame | render | update | geometry | check | upload "
        "| write | harness overhead | outside mi.render | first frame s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["rows"]:
        if r["mode"] == "mitsuba-cli":
            lines.append(f"| {r['mode']} | {r['resolution']} | {r['spp']} | {r['frames']} | "
                         f"{r['s_per_frame']:.3f} | (process {r['cli_process_s']:.3f}) | - | - | - "
                         f"| - | - | - | - | {r['first_frame_s']:.2f} |")
            continue
        lines.append(f"| {r['mode']} | {r['resolution']} | {r['spp']} | {r['frames']} | "
                     f"{r['s_per_frame']:.3f} | {r['s_in_render']:.3f} | {r['s_in_update']:.3f} | "
                     f"{r['s_geometry']:.4f} | {r['s_check']:.4f} | {r['s_upload']:.4f} | "
                     f"{r['s_write']:.4f} | {r['overhead_pct']:.1f} % | "
                     f"{r['outside_render_pct']:.1f} % | {r['first_frame_s']:.2f} |")
    for key, vals in data["rss_mb"].items():
        if len(vals) > 6:
            lines += ["", f"RSS {key}: frame 5 {vals[5]:.0f} MiB -> last {vals[-1]:.0f} MiB over "
                          f"{len(vals)} frames."]
    return (write_text(out_dir / "render.md", "\n".join(lines) + "\n"),
            write_json(out_dir / "render.json", data))


def _print_render(data: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"render benchmark ({data['variant']}, {data['machine']['cpus']} cores)")
    for col in ("mode", "res", "spp", "frames", "s/frame", "render", "update", "harness",
                "overhead", "first"):
        table.add_column(col)
    for r in data["rows"]:
        cli = r["mode"] == "mitsuba-cli"
        table.add_row(r["mode"], r["resolution"], str(r["spp"]), str(r["frames"]),
                      f"{r['s_per_frame']:.3f}",
                      f"proc {r['cli_process_s']:.3f}" if cli else f"{r['s_in_render']:.3f}",
                      "-" if cli else f"{r['s_in_update']:.3f}",
                      "-" if cli else f"{r['s_harness']:.4f}",
                      "-" if cli else f"{r['overhead_pct']:.1f}%",
                      f"{r['first_frame_s']:.2f}")
    Console(width=160, highlight=False).print(table)


# -- memory ----------------------------------------------------------------------------------------


def memory_bench(out: Path, frames: int = 300) -> list[float]:
    """RSS (MiB) per frame over a long in-place animation (128x128, 4 spp), written to
    ``out/memory.md``."""
    from cli.jobs import animate

    face, src, tmp, drop_path = _egg_setup("fxgen-bench-mem-")
    stim = _egg_stimulus(face, (128, 128), 4, drop_path)
    r = animate(stim, tmp / "o", times=np.linspace(0.0, 1.0, frames), source=src, face=face)
    rss = [s.rss_mb for s in r.stats]
    step = max(1, frames // 10)
    marks = sorted({*range(0, frames, step), frames - 1})
    half = frames // 2
    # Growth per 100 frames, by least squares, over each half (the drop's topology changes
    # at the half-way frame): a leak shows as a slope; a high-water mark as a one-off step.
    slopes = []
    for lo_, hi_ in ((min(100, half // 2), half), (half + min(100, half // 2), frames)):
        xs = np.arange(lo_, hi_)
        slopes.append(100.0 * float(np.polyfit(xs, np.asarray(rss)[lo_:hi_], 1)[0])
                      if len(xs) > 2 else float("nan"))
    lines = [
        "# Memory over a long in-place animation", "",
        f"{frames} frames, 128x128, 4 spp, {len(face.skin.faces)}-triangle egg plus a drop that "
        f"changes topology at t = 0.5 (frame {half}); every frame written as a PNG and streamed "
        "into the MP4, as `fxgen animate` does.", "",
        "| frame | " + " | ".join(str(k) for k in marks) + " |",
        "|---|" + "---|" * len(marks),
        "| RSS MiB | " + " | ".join(f"{rss[k]:.0f}" for k in marks) + " |", "",
        f"Least-squares growth, MiB per 100 frames: {slopes[0]:+.2f} over frames "
        f"{min(100, half // 2)}-{half - 1}, {slopes[1]:+.2f} over frames "
        f"{half + min(100, half // 2)}-{frames - 1} (each half after its first 100 frames).", "",
    ]
    write_text(out / "memory.md", "\n".join(lines))
    return rss


# -- deform ----------------------------------------------------------------------------------------

#: Compact synthetic landmark layout (x, y) mm of the ``sad`` case: the presets' regions, packed.
_SAD_LANDMARKS_XY = {
    "forehead_center": (0.0, 30.0),
    "glabella": (0.0, 0.0),
    "eye_pouch_l": (22.0, -12.0),
    "eye_pouch_r": (-22.0, -12.0),
}


def _single_face(target_vertices: int):
    from fxgen.face.synthetic import grid_face

    # Forehead region of `surprise`: 18 mm up/down, 45 mm across (ellipse) about (0, 30).
    h = math.sqrt(math.pi * 18.0 * 45.0 / target_vertices)
    return grid_face((-46.0, 46.0), (11.0, 49.0), h, {"forehead_center": (0.0, 30.0)})


def _sad_face(target_vertices: int):
    from fxgen.face.synthetic import grid_face

    h = math.sqrt(math.pi * (11 * 12 + 2 * 10 * 5 + 13 * 20) / target_vertices)
    return grid_face((-33.0, 33.0), (-18.0, 44.0), h, _SAD_LANDMARKS_XY)


def _python_loop(pl, k: int, time_s: float, rest, normals, out) -> None:
    """The obvious per-vertex loop for the first ``k`` valid vertices of a single-term forehead
    layer (the baseline)."""
    layer = pl.layer
    term = layer.terms[0]
    alpha, beta = term.params["alpha"], term.params["beta"]
    w = layer.schedule.envelope(time_s)
    t = layer.schedule.paper_t(time_s)
    ids = pl.vertex_ids[:k]
    xs, ys = pl.x[pl.subset[:k]], pl.y[pl.subset[:k]]
    dmp = pl.weight[pl.subset[:k]]
    vals = []
    for i in range(len(ids)):
        x, y = float(xs[i]), float(ys[i])
        th = math.atan(y / x) if x != 0 else math.copysign(math.pi / 2, y)
        vals.append(math.exp(alpha * abs(math.sin(x * x + y * y - t * math.sin(th))
                                         - math.sin(beta * th))))
    mean = sum(vals) / len(vals)
    for i in range(len(ids)):
        s = w * pl.scale * float(dmp[i]) * (vals[i] - mean)
        v = int(ids[i])
        for c in range(3):
            out[v, c] = rest[v, c] + s * normals[i, c]


def _deform_case(label: str, face, layers) -> dict:
    from fxgen.layers import prepare

    t0 = time.perf_counter()
    deformer = prepare(face, layers)
    prep_s = time.perf_counter() - t0
    times = np.linspace(0.8, 1.8, DEFORM_FRAMES)
    med = {}
    for dt in (np.float64, np.float32):
        buf = deformer.new_buffer(dt)
        deformer.deform(1.0, out=buf)  # warm up
        per = []
        for t in times:
            s = time.perf_counter()
            deformer.deform(float(t), out=buf)
            per.append(time.perf_counter() - s)
        med[np.dtype(dt).name] = 1000 * float(np.median(per))
    disp = []
    for t in times:
        s = time.perf_counter()
        deformer.displacement(float(t))
        disp.append(time.perf_counter() - s)
    deform_ms, disp_ms = med["float64"], 1000 * float(np.median(disp))
    row = {
        "case": label, "layers": len(deformer.layers),
        "skin_vertices": int(len(face.skin.vertices)),
        "region_vertices": int(sum(len(pl.region.vertex_ids) for pl in deformer.layers)),
        "moving_vertices": int(len(deformer.vertex_ids)), "prepare_s": prep_s,
        "deform_ms": deform_ms, "deform_fps": 1000.0 / deform_ms,
        "deform32_ms": med["float32"], "deform32_fps": 1000.0 / med["float32"],
        "displacement_ms": disp_ms, "displacement_fps": 1000.0 / disp_ms,
    }
    if len(deformer.layers) == 1 and deformer.layers[0].layer.terms[0].pattern == "forehead":
        pl = deformer.layers[0]
        k = min(LOOP_SAMPLE, len(pl.vertex_ids))
        out = deformer.new_buffer()
        s = time.perf_counter()
        _python_loop(pl, k, 1.0, deformer.rest_vertices, deformer.rest_normals[:k], out)
        loop_s = (time.perf_counter() - s) * len(pl.vertex_ids) / k
        row.update(loop_ms_extrapolated=1000 * loop_s, loop_sample_vertices=k,
                   speedup_vs_loop=1000 * loop_s / deform_ms)
    return row


_DEFORM_COLUMNS = [("case", "case", "s"), ("region vertices", "region_vertices", ","),
                   ("moving", "moving_vertices", ","), ("prepare s", "prepare_s", ".2f"),
                   ("deform ms", "deform_ms", ".2f"), ("deform fps", "deform_fps", ".0f"),
                   ("deform f32 ms", "deform32_ms", ".2f"), ("f32 fps", "deform32_fps", ".0f"),
                   ("displ. ms", "displacement_ms", ".2f"), ("displ. fps", "displacement_fps", ".0f"),
                   ("python loop ms (extrap.)", "loop_ms_extrapolated", ",.0f"),
                   ("speed-up", "speedup_vs_loop", ",.0f")]


def _fmt(row, key, spec):
    return format(row[key], spec) if key in row else "-"


def deform_bench(out_dir: Path) -> list[dict]:
    """The deformation benchmark; ``deform.md`` and ``deform.json`` in ``out_dir``."""
    from rich.console import Console
    from rich.table import Table

    from fxgen.spec import load_expression

    surprise, sad = load_expression("surprise"), load_expression("sad")
    rows = []
    for n in (100_000, 1_000_000):
        rows.append(_deform_case(f"one layer (surprise), ~{n // 1000}k", _single_face(n),
                                 surprise.layers[:1]))
        rows.append(_deform_case(f"sad preset, ~{n // 1000}k", _sad_face(n), sad.layers))
    machine = {k: v for k, v in _machine().items() if k not in ("mitsuba", "drjit")}
    settings = {"frames_timed": DEFORM_FRAMES, "kernel_dtype": "float32", "vertices": "float64",
                "loop_sample_vertices": LOOP_SAMPLE,
                "surface": "triangle grid on z = -(x^2+y^2)/240 mm"}
    table = Table(title=f"fxgen deform benchmark ({machine['cpus']} CPUs, {machine['platform']})")
    for head, _, _ in _DEFORM_COLUMNS:
        table.add_column(head, justify="left" if head == "case" else "right")
    for r in rows:
        table.add_row(*[_fmt(r, k, s) for _, k, s in _DEFORM_COLUMNS])
    Console(width=220, highlight=False).print(table)
    lines = ["# Deformation benchmark", "",
             f"Machine: {machine['platform']}, {machine['cpus']} CPUs, Python "
             f"{machine['python']}, NumPy {machine['numpy']}.", "",
             f"Settings: {json.dumps(settings)}.", "",
             "| " + " | ".join(h for h, _, _ in _DEFORM_COLUMNS) + " |",
             "|" + "---|" * len(_DEFORM_COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r, k, s) for _, k, s in _DEFORM_COLUMNS) + " |" for r in rows]
    lines += ["", "deform: all skin vertices written into a reused (n, 3) float64 buffer "
              "(deform f32: a float32 buffer); displ.: the scalar displacement of the moving "
              f"vertices only. The Python loop is timed on {LOOP_SAMPLE} vertices and "
              "extrapolated linearly.", ""]
    write_text(out_dir / "deform.md", "\n".join(lines))
    write_json(out_dir / "deform.json", {"machine": machine, "settings": settings, "results": rows})
    return rows


# -- face -----------------------------------------------------------------------------------------

#: Render settings of ``bench face``: the study's (384 px, 36 spp) and a quick check.
FACE_RENDER = ((384, 384), 36)
FACE_RENDER_QUICK = ((128, 128), 4)


def _face_case(label: str, build, res, spp) -> list[dict]:
    from fxgen.frames import FrameSource
    from fxgen.spec import StimulusSpec, resolve
    from render.pair import Renderer, render_image
    from render.scene import load_scene

    t0 = time.perf_counter()
    face = build()
    build_s = time.perf_counter() - t0
    rows = []
    for camera in ("frontal", "eye_closeup_l"):
        stim = resolve(StimulusSpec(expressions=("crying",), tears=("shed_left",), times=(0.6,),
                                    camera={"preset": camera},
                                    render={"preset": "stimulus", "resolution": list(res),
                                            "spp": spp}),
                       face_fingerprint=face.fingerprint())
        source = FrameSource.for_stimulus(stim, face)
        t1 = time.perf_counter()
        frame = source.at(0.6)
        frame_s = time.perf_counter() - t1
        renderer = Renderer(stim)
        t1b = time.perf_counter()
        first = load_scene(renderer.scene_dict(frame))  # the face's hair and eye textures
        first_s = time.perf_counter() - t1b
        render_image(first, stim.settings)  # warm the kernel
        del first
        t2 = time.perf_counter()
        scene = load_scene(renderer.scene_dict(frame))
        t3 = time.perf_counter()
        render_image(scene, stim.settings)
        t4 = time.perf_counter()
        rows.append({"face": label, "camera": camera, "skin_vertices": len(face.skin.vertices),
                     "skin_triangles": len(face.skin.faces), "build_s": build_s,
                     "first_scene_s": first_s, "frame_s": frame_s, "scene_s": t3 - t2, "render_s": t4 - t3,
                     "image_s": frame_s + t4 - t2})
        build_s = float("nan")  # the build counts once per face
    return rows


def face_bench(out_dir: Path, quick: bool = False) -> list[dict]:
    """The face-cost benchmark; ``face.md`` and ``face.json`` in ``out_dir``."""
    from rich.console import Console
    from rich.table import Table

    from fxgen.face import ict
    from fxgen.face.procedural import procedural_head

    res, spp = FACE_RENDER_QUICK if quick else FACE_RENDER
    cold = {}
    with tempfile.TemporaryDirectory() as tmp:  # the ICT refinement cache, cold then warm
        old = os.environ.get("FXGEN_CACHE_DIR")
        os.environ["FXGEN_CACHE_DIR"] = tmp
        try:
            ict._refinement.cache_clear()
            t = time.perf_counter()
            ict.ict_head(seed=1)
            cold["ict first build, cache cold"] = time.perf_counter() - t
            ict._refinement.cache_clear()
            t = time.perf_counter()
            ict.ict_head(seed=1)
            cold["ict first build, cache warm"] = time.perf_counter() - t
        finally:
            if old is None:
                os.environ.pop("FXGEN_CACHE_DIR", None)
            else:
                os.environ["FXGEN_CACHE_DIR"] = old
    rows = []
    rows += _face_case("ict (hair)", lambda: ict.ict_head(seed=3), res, spp)
    rows += _face_case("ict (no hair)", lambda: ict.ict_head(seed=3, hair=()), res, spp)
    rows += _face_case("procedural", lambda: procedural_head(seed=3, cache=False), res, spp)
    machine = _machine()
    cols = [("face", "face", "s"), ("camera", "camera", "s"), ("skin tris", "skin_triangles", ",d"),
            ("build s", "build_s", ".2f"), ("first scene s", "first_scene_s", ".2f"),
            ("frame s", "frame_s", ".2f"),
            ("scene s", "scene_s", ".2f"), ("render s", "render_s", ".2f"),
            ("per image s", "image_s", ".2f")]

    def cell(r, k, f):
        v = r[k]
        return "-" if isinstance(v, float) and math.isnan(v) else format(v, f)

    table = Table(title=f"fxgen face benchmark ({res[0]}x{res[1]}, {spp} spp, "
                        f"{machine['cpus']} CPUs)")
    for head, _, _ in cols:
        table.add_column(head, justify="left" if head in ("face", "camera") else "right")
    for r in rows:
        table.add_row(*[cell(r, k, f) for _, k, f in cols])
    Console(width=200, highlight=False).print(table)
    for k, v in cold.items():
        print(f"{k}: {v:.2f} s")
    lines = ["# Face benchmark: what a face costs per stimulus", "",
             f"Machine: {machine['platform']}, {machine['cpus']} CPUs, Mitsuba "
             f"{machine['mitsuba']}.", "",
             f"Each image: the `crying` expression and the `shed_left` tear at t = 0.6 s, "
             f"stimulus render preset at {res[0]}x{res[1]}, {spp} spp; frame = the geometry of "
             "the frame (expression, tear, wetness), scene = building and loading the Mitsuba "
             "scene, render = `mi.render` (its kernel warmed by one render first). build = "
             "the face's build in this process (the ICT head's refinement cache warm; the "
             "procedural head without its cache); first scene = the first scene of a face, "
             "which also grows its hair and paints its eyes' textures (once per face).", "",
             "| " + " | ".join(h for h, _, _ in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(r, k, f) for _, k, f in cols) + " |" for r in rows]
    lines += [""] + [f"- {k}: {v:.2f} s" for k, v in cold.items()] + [""]
    write_text(out_dir / "face.md", "\n".join(lines))
    write_json(out_dir / "face.json", {"machine": machine, "render": [list(res), spp],
                                       "builds": cold, "results": rows})
    return rows
