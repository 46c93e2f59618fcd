"""Benchmark: seconds per animation frame, in-place update vs rebuild vs the mitsuba command line.

``python -m render.bench [--quick]`` writes ``results/bench/render.md`` and ``render.json`` and
prints a rich table. The scene: a ~82k-triangle egg (icosphere, 6 subdivisions, 144 x 216 x
180 mm) whose vertices move every frame, plus a water drop in front of it that grows and changes
its mesh resolution halfway (a topology change), under the studio rig. The slow modes render
fewer frames (stated in the table); per-frame means exclude each mode's first frame (kernel
compilation) and the first frame is reported apart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

CONFIGS = (((256, 256), 16), ((512, 512), 64))
FRAMES = {"inplace": 100, "rebuild": 20, "mitsuba-cli": 5}
FRAMES_HIGH = {"inplace": 20, "rebuild": 10, "mitsuba-cli": 4}


def _face():
    from fxgen.face.model import Face

    sph = trimesh.creation.icosphere(subdivisions=6, radius=1.0)
    skin = trimesh.Trimesh(sph.vertices * [72.0, 108.0, 90.0], sph.faces, process=False)
    return Face(skin, {"nose_tip": [0.0, 0.0, 90.0]}, skin_tone=0.3, source="bench-egg")


class Source:
    def __init__(self, face):
        self.face = face

    def at(self, t):
        from render.stimulus import FrameGeometry

        v = self.face.skin.vertices * (1.0 + 0.01 * np.sin(3.0 * t))
        face = self.face.with_skin_vertices(v)
        r = 2.0 + 1.0 * t
        mesh = trimesh.creation.icosphere(3 if t < 0.5 else 4, radius=r)
        tear = trimesh.Trimesh(mesh.vertices + [10.0, 0.0, 91.5 + r], mesh.faces, process=False)
        return FrameGeometry(t, face, [("drop", tear)], np.zeros(len(v), np.float32))


def _setup(prefix: str):
    """The variant, the egg, its animation source, a scratch folder and the drop's PLY there."""
    from render.variants import use_variant

    choice = use_variant("auto")
    face = _face()
    src = Source(face)
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    drop_path = tmp / "drop.ply"
    src.at(0.0).tears[0][1].export(drop_path)
    return choice, face, src, tmp, drop_path


def _stim(face, res, spp, drop_path, integrator="path"):
    from render.stimulus import StimulusSpec, resolve

    cam = {"preset": "frontal", "origin": [0.0, 0.0, 500.0], "target": [0.0, 0.0, 0.0], "fov_deg": 30.0}
    return resolve(StimulusSpec(tears=({"kind": "mesh", "name": "drop", "path": drop_path},),
                                camera=cam, render={"resolution": list(res), "spp": spp,
                                                    "integrator": integrator}), face=face)


#: The real thing: the procedural head with the `sad` expression animating and a shedding tear
#: growing down the cheek, eye close-up (scenes/stimuli/shed_left_pair.toml), in place.
HEAD_SPEC = "shed_left_pair.toml"
HEAD_FRAMES = 20


def head_rows(quick: bool = False) -> list[dict]:
    """Per-stage seconds per frame of ``fxgen animate`` on the procedural head (256x256, 16 spp)."""
    from fxgen.config import scenes_dir
    from render.animate import render_animation
    from render.stimulus import load_stimulus

    rows = []
    n = 4 if quick else HEAD_FRAMES
    for integrator in ("path", "tearpath"):
        stim = load_stimulus(scenes_dir() / "stimuli" / HEAD_SPEC,
                             overrides={"render": {"resolution": [256, 256], "spp": 16,
                                                   "integrator": integrator}})
        tmp = Path(tempfile.mkdtemp(prefix="fxgen-bench-head-"))
        r = render_animation(stim, tmp, times=np.linspace(0.2, 1.0, n), write_frames=True, movie=False)
        rows.append(_summary(f"head, {integrator}", (256, 256), 16, r.stats, n))
    return rows


def _summary(name, res, spp, stats, n):
    """A table row from per-frame :class:`render.animate.FrameStats` (first frame apart)."""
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


def _cli_summary(res, spp, per_frame, process_s, n):
    return {"mode": "mitsuba-cli", "resolution": f"{res[0]}x{res[1]}", "spp": spp, "frames": n,
            "s_per_frame": statistics.fmean(per_frame[1:]),
            "cli_process_s": statistics.fmean(process_s[1:]), "first_frame_s": per_frame[0]}


def bench(quick: bool = False) -> dict:
    from render.animate import render_animation, rss_mb
    from render.export import export_scene_dict, render_with_cli
    from render.scene import scene_dict
    from render.stimulus import frame_shape_specs

    choice, face, src, tmp, drop_path = _setup("fxgen-bench-")
    rows = []
    rss = {}
    for (res, spp), counts in zip(CONFIGS, (FRAMES, FRAMES_HIGH)):
        if quick:
            counts = {k: max(2, v // 10) for k, v in counts.items()}
        stim = _stim(face, res, spp, str(drop_path))
        for mode, integrator in (("inplace", "path"), ("rebuild", "path"), ("inplace", "tearpath")):
            n = counts[mode]
            times = np.linspace(0.0, 1.0, n)
            out = tmp / f"{mode}_{integrator}_{res[0]}"
            r = render_animation(stim if integrator == "path" else _stim(face, res, spp, str(drop_path), integrator),
                                 out, times=times, mode=mode, source=src, write_frames=True, movie=False)
            name = mode if integrator == "path" else f"{mode}, {integrator}"
            rows.append(_summary(name, res, spp, r.stats, n))
            rss[f"{mode}_{integrator}_{res[0]}"] = [round(s.rss_mb, 1) for s in r.stats]
        # mitsuba command line: export each frame (XML + PLY) and run the renderer on it.
        n = counts["mitsuba-cli"]
        per, cli_only = [], []
        for i, t in enumerate(np.linspace(0.0, 1.0, n)):
            start = time.perf_counter()
            geo = src.at(float(t))
            xml = export_scene_dict(scene_dict(stim.camera, stim.lights, stim.settings, {}),
                                    frame_shape_specs(stim, geo, with_tear=True), tmp / f"cli_{res[0]}_{i}")
            cli_s = render_with_cli(xml, tmp / f"cli_{res[0]}_{i}.exr", variant=choice.variant,
                                    threads=None)  # `-t N` makes 3.9.1 hang after writing
            per.append(time.perf_counter() - start)
            cli_only.append(cli_s)
        rows.append(_cli_summary(res, spp, per, cli_only, n))
    rows += head_rows(quick)
    import drjit as dr
    import mitsuba as mi

    return {
        "variant": choice.variant, "variant_reason": choice.reason,
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version(), "mitsuba": mi.__version__, "drjit": dr.__version__},
        "scene": f"{len(face.skin.faces)}-triangle egg + growing drop (topology change at t=0.5), studio rig, path depth 12",
        "rows": rows, "rss_mb": rss, "final_rss_mb": rss_mb(),
    }


def write_report(data: dict, out_dir: Path) -> tuple[Path, Path]:
    from fxgen.fileio import atomic_path

    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Render benchmark", "",
        f"Variant `{data['variant']}` ({data['variant_reason']}); {data['machine']['cpus']} cores "
        f"({data['machine']['processor']}), Mitsuba {data['machine']['mitsuba']}, drjit {data['machine']['drjit']}.",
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
        "| mode | resolution | spp | frames | s / frame | render | update | geometry | check | upload | write | harness overhead | outside mi.render | first frame s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in data["rows"]:
        if r["mode"] == "mitsuba-cli":
            lines.append(f"| {r['mode']} | {r['resolution']} | {r['spp']} | {r['frames']} | "
                         f"{r['s_per_frame']:.3f} | (process {r['cli_process_s']:.3f}) | - | - | - | - "
                         f"| - | - | - | {r['first_frame_s']:.2f} |")
            continue
        lines.append(f"| {r['mode']} | {r['resolution']} | {r['spp']} | {r['frames']} | "
                     f"{r['s_per_frame']:.3f} | {r['s_in_render']:.3f} | {r['s_in_update']:.3f} | "
                     f"{r['s_geometry']:.4f} | {r['s_check']:.4f} | {r['s_upload']:.4f} | "
                     f"{r['s_write']:.4f} | {r['overhead_pct']:.1f} % | "
                     f"{r['outside_render_pct']:.1f} % | {r['first_frame_s']:.2f} |")
    for key, vals in data["rss_mb"].items():
        if len(vals) > 6:
            lines.append("")
            lines.append(f"RSS {key}: frame 5 {vals[5]:.0f} MiB -> last {vals[-1]:.0f} MiB over {len(vals)} frames.")
    md = out_dir / "render.md"
    js = out_dir / "render.json"
    with atomic_path(md) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    with atomic_path(js) as tmp:
        tmp.write_text(json.dumps(data, indent=1))
    return md, js


def memory_run(out: Path, frames: int = 300) -> list[float]:
    """RSS (MiB) per frame over a long in-place animation (128x128, 4 spp), written to
    ``out/memory.md``: memory should stay flat however many frames are rendered."""
    from fxgen.fileio import atomic_path
    from render.animate import render_animation

    choice, face, src, tmp, drop_path = _setup("fxgen-bench-mem-")
    stim = _stim(face, (128, 128), 4, str(drop_path))
    r = render_animation(stim, tmp / "o", times=np.linspace(0.0, 1.0, frames), mode="inplace",
                         source=src, write_frames=True, movie=True)
    rss = [s.rss_mb for s in r.stats]
    step = max(1, frames // 10)
    marks = sorted({*range(0, frames, step), frames - 1})
    half = frames // 2
    # Growth per 100 frames, by least squares, over each half (the drop's topology changes
    # at the half-way frame): a leak shows as a slope; a high-water mark as a one-off step.
    slopes = []
    for lo_, hi_ in ((min(100, half // 2), half), (half + min(100, half // 2), frames)):
        xs = np.arange(lo_, hi_)
        slopes.append(100.0 * float(np.polyfit(xs, np.asarray(rss)[lo_:hi_], 1)[0]) if len(xs) > 2 else float("nan"))
    lines = [
        "# Memory over a long in-place animation", "",
        f"Variant `{choice.variant}`; {frames} frames, 128x128, 4 spp, 81920-triangle egg plus a "
        f"drop that changes topology (642 to 2562 vertices) at t = 0.5 (frame {half}); every frame "
        "written as a PNG and streamed into the MP4, as `fxgen animate` does.", "",
        "| frame | " + " | ".join(str(k) for k in marks) + " |",
        "|---|" + "---|" * len(marks),
        "| RSS MiB | " + " | ".join(f"{rss[k]:.0f}" for k in marks) + " |", "",
        f"Least-squares growth, MiB per 100 frames: {slopes[0]:+.2f} over frames "
        f"{min(100, half // 2)}-{half - 1}, {slopes[1]:+.2f} over frames "
        f"{half + min(100, half // 2)}-{frames - 1} (each half after its first 100 frames).", "",
    ]
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "memory.md") as tmp_md:
        tmp_md.write_text("\n".join(lines))
    return rss


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m render.bench")
    p.add_argument("--quick", action="store_true", help="a tenth of the frames")
    p.add_argument("--memory", type=int, metavar="FRAMES", default=None,
                   help="only the memory run: RSS over FRAMES in-place frames (memory.md)")
    p.add_argument("--out", type=Path, default=Path("results/bench"))
    args = p.parse_args(argv)
    if args.memory is not None:
        rss = memory_run(args.out, args.memory)
        print(f"RSS {rss[min(5, len(rss) - 1)]:.0f} MiB at frame 5, {rss[-1]:.0f} MiB at frame {len(rss) - 1}; "
              f"table in {args.out / 'memory.md'}")
        return 0
    data = bench(quick=args.quick)
    write_report(data, args.out)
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
    Console().print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
