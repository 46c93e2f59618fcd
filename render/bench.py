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


def _stim(face, res, spp, drop_path):
    from render.stimulus import StimulusSpec, resolve

    cam = {"preset": "frontal", "origin": [0.0, 0.0, 500.0], "target": [0.0, 0.0, 0.0], "fov_deg": 30.0}
    return resolve(StimulusSpec(tears=({"kind": "mesh", "name": "drop", "path": drop_path},),
                                camera=cam, render={"resolution": list(res), "spp": spp}), face=face)


def _summary(name, res, spp, per_frame, render, first, n):
    mean = statistics.fmean(per_frame) if per_frame else float("nan")
    rmean = statistics.fmean(render) if render else float("nan")
    return {"mode": name, "resolution": f"{res[0]}x{res[1]}", "spp": spp, "frames": n,
            "s_per_frame": mean, "s_in_render": rmean,
            "overhead_pct": 100.0 * (mean - rmean) / mean if render else None,
            "first_frame_s": first}


def bench(quick: bool = False) -> dict:
    from render.animate import render_animation, rss_mb
    from render.export import export_stimulus, render_with_cli
    from render.stimulus import GeometrySource
    from render.variants import use_variant

    choice = use_variant("auto")
    face = _face()
    src = Source(face)
    tmp = Path(tempfile.mkdtemp(prefix="fxgen-bench-"))
    drop_path = tmp / "drop.ply"
    src.at(0.0).tears[0][1].export(drop_path)
    rows = []
    rss = {}
    for (res, spp), counts in zip(CONFIGS, (FRAMES, FRAMES_HIGH)):
        if quick:
            counts = {k: max(2, v // 10) for k, v in counts.items()}
        stim = _stim(face, res, spp, str(drop_path))
        for mode in ("inplace", "rebuild"):
            n = counts[mode]
            times = np.linspace(0.0, 1.0, n)
            out = tmp / f"{mode}_{res[0]}"
            r = render_animation(stim, out, times=times, mode=mode, source=src,
                                 write_frames=False, movie=False)
            tot = [s.total_s for s in r.stats]
            rend = [s.render_s for s in r.stats]
            rows.append(_summary(mode, res, spp, tot[1:], rend[1:], tot[0], n))
            rss[f"{mode}_{res[0]}"] = [round(s.rss_mb, 1) for s in r.stats]
        # mitsuba command line: export each frame (XML + PLY) and run the renderer on it.
        n = counts["mitsuba-cli"]
        per, cli_only = [], []
        for i, t in enumerate(np.linspace(0.0, 1.0, n)):
            start = time.perf_counter()
            geo_stim = stim
            from render.export import export_scene_dict
            from render.scene import scene_dict
            from render.stimulus import frame_shape_specs

            geo = src.at(float(t))
            xml = export_scene_dict(scene_dict(geo_stim.camera, geo_stim.lights, geo_stim.settings, {}),
                                    frame_shape_specs(geo_stim, geo, with_tear=True), tmp / f"cli_{res[0]}_{i}")
            cli_s = render_with_cli(xml, tmp / f"cli_{res[0]}_{i}.exr", variant=choice.variant,
                                    threads=None)  # `-t N` makes 3.9.1 hang after writing
            per.append(time.perf_counter() - start)
            cli_only.append(cli_s)
        row = _summary("mitsuba-cli", res, spp, per[1:], [], per[0], n)
        row["cli_process_s"] = statistics.fmean(cli_only[1:])
        rows.append(row)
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
        "`mitsuba-cli`: export XML + PLY per frame and run the `mitsuba` command line on it.", "",
        "| mode | resolution | spp | frames | s / frame | s in mi.render | harness overhead | first frame s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in data["rows"]:
        over = "-" if r["overhead_pct"] is None else f"{r['overhead_pct']:.1f} %"
        rend = "-" if r["s_in_render"] != r["s_in_render"] else f"{r['s_in_render']:.3f}"
        if r["mode"] == "mitsuba-cli":
            rend = f"(process {r['cli_process_s']:.3f})"
        lines.append(f"| {r['mode']} | {r['resolution']} | {r['spp']} | {r['frames']} | "
                     f"{r['s_per_frame']:.3f} | {rend} | {over} | {r['first_frame_s']:.2f} |")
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
    from render.variants import use_variant

    choice = use_variant("auto")
    face = _face()
    src = Source(face)
    tmp = Path(tempfile.mkdtemp(prefix="fxgen-bench-mem-"))
    drop_path = tmp / "drop.ply"
    src.at(0.0).tears[0][1].export(drop_path)
    stim = _stim(face, (128, 128), 4, str(drop_path))
    r = render_animation(stim, tmp / "o", times=np.linspace(0.0, 1.0, frames), mode="inplace",
                         source=src, write_frames=False, movie=False)
    rss = [s.rss_mb for s in r.stats]
    marks = sorted({min(frames - 1, k) for k in (5, 50, 100, 150, 200, 250, frames - 1)})
    lines = [
        "# Memory over a long in-place animation", "",
        f"Variant `{choice.variant}`; {frames} frames, 128x128, 4 spp, 81920-triangle egg plus a "
        "drop that changes topology at t = 0.5 (frame {0}).".format(frames // 2), "",
        "| frame | " + " | ".join(str(k) for k in marks) + " |",
        "|---|" + "---|" * len(marks),
        "| RSS MiB | " + " | ".join(f"{rss[k]:.0f}" for k in marks) + " |", "",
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
    for col in ("mode", "res", "spp", "frames", "s/frame", "s in render", "overhead", "first"):
        table.add_column(col)
    for r in data["rows"]:
        table.add_row(r["mode"], r["resolution"], str(r["spp"]), str(r["frames"]),
                      f"{r['s_per_frame']:.3f}",
                      f"{r['s_in_render']:.3f}" if r["mode"] != "mitsuba-cli" else f"proc {r['cli_process_s']:.3f}",
                      "-" if r["overhead_pct"] is None else f"{r['overhead_pct']:.1f}%",
                      f"{r['first_frame_s']:.2f}")
    Console().print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
