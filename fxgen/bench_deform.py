"""Benchmark of the per-frame deformation (``python -m fxgen.bench_deform [--out results/bench]``).

Measures frames per second of :meth:`fxgen.layers.Deformer.deform` (all skin vertices written
into a reused buffer) and of :meth:`~fxgen.layers.Deformer.displacement` (the scalar
displacement of the moving vertices only), for one layer (the ``surprise`` preset's forehead
layer) and for the combined ``sad`` preset (frown, two trembling eye pouches, forehead centre),
each at about 100k and 1M region vertices.  The surface is synthetic: a regular triangle grid
on a shallow paraboloid cap ``z = -(x^2 + y^2) / 240`` (mm), just large enough to hold the
regions, with the landmarks the presets need placed on it.  The baseline is the obvious
per-vertex Python loop (``math`` functions, one vertex at a time); it is timed on a subset of
:data:`LOOP_SAMPLE` vertices and extrapolated linearly to the full vertex count (stated in the
output).  Not a test: it prints a table and writes ``deform.md`` and ``deform.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import trimesh

from fxgen.expressions import load_expression
from fxgen.face.model import Face
from fxgen.layers import prepare

#: Vertices the Python loop baseline is timed on (then extrapolated per vertex).
LOOP_SAMPLE: int = 20000
#: Frames timed per case (the median is reported).
FRAMES: int = 40
#: Target of the issue: one layer, 1M region vertices.
TARGET_MS: float = 10.0

_CURVATURE_R = 120.0

#: Compact synthetic landmark layout (x, y) mm: the presets' regions, packed close together.
_LANDMARKS_XY = {
    "forehead_center": (0.0, 30.0),
    "glabella": (0.0, 0.0),
    "eye_pouch_l": (22.0, -12.0),
    "eye_pouch_r": (-22.0, -12.0),
}


def _surface_z(x, y):
    return -(x * x + y * y) / (2.0 * _CURVATURE_R)


def grid_face(x_range, y_range, spacing: float, landmarks_xy: dict) -> Face:
    """A triangle grid on the paraboloid cap over ``x_range`` x ``y_range`` (mm)."""
    xs = np.arange(x_range[0], x_range[1] + 1e-9, spacing)
    ys = np.arange(y_range[0], y_range[1] + 1e-9, spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    v = np.stack([gx.ravel(), gy.ravel(), _surface_z(gx, gy).ravel()], axis=1)
    nx, ny = len(xs), len(ys)
    i = np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]
    i = i.ravel()
    f = np.concatenate([np.stack([i, i + 1, i + nx + 1], 1), np.stack([i, i + nx + 1, i + nx], 1)])
    skin = trimesh.Trimesh(v, f, process=False)
    lm = {k: (x, y, float(_surface_z(x, y))) for k, (x, y) in landmarks_xy.items()}
    return Face(skin, lm, source="bench-grid")


def _single_face(target_vertices: int) -> Face:
    # Forehead region of `surprise`: 18 mm up/down, 45 mm across (ellipse) about (0, 30).
    area = math.pi * 18.0 * 45.0
    h = math.sqrt(area / target_vertices)
    return grid_face((-46.0, 46.0), (11.0, 49.0), h, {"forehead_center": (0.0, 30.0)})


def _sad_face(target_vertices: int) -> Face:
    area = math.pi * (11 * 12 + 2 * 10 * 5 + 13 * 20)
    h = math.sqrt(area / target_vertices)
    return grid_face((-33.0, 33.0), (-18.0, 44.0), h, _LANDMARKS_XY)


def _python_loop(pl, time_s: float, rest, normals, out) -> None:
    """The obvious per-vertex loop for a single-term forehead layer (the baseline)."""
    layer = pl.layer
    term = layer.terms[0]
    alpha, beta = term.params["alpha"], term.params["beta"]
    sched = layer.schedule
    w = float(sched.envelope(time_s))
    t = float(sched.paper_t(time_s))
    ids = pl.vertex_ids
    xs, ys = pl.x[pl.subset], pl.y[pl.subset]
    dmp = pl.weight[pl.subset]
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


def _time_case(label: str, face: Face, layers) -> dict:
    t0 = time.perf_counter()
    deformer = prepare(face, layers)
    prep_s = time.perf_counter() - t0
    region_vertices = int(sum(len(pl.region.vertex_ids) for pl in deformer.layers))
    times = np.linspace(0.8, 1.8, FRAMES)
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
    deform_ms = med["float64"]
    disp_ms = 1000 * float(np.median(disp))
    row = {
        "case": label,
        "layers": len(deformer.layers),
        "skin_vertices": int(len(face.skin.vertices)),
        "region_vertices": region_vertices,
        "moving_vertices": int(len(deformer.vertex_ids)),
        "prepare_s": prep_s,
        "deform_ms": deform_ms,
        "deform_fps": 1000.0 / deform_ms,
        "deform32_ms": med["float32"],
        "deform32_fps": 1000.0 / med["float32"],
        "displacement_ms": disp_ms,
        "displacement_fps": 1000.0 / disp_ms,
    }
    if len(deformer.layers) == 1 and deformer.layers[0].layer.terms[0].pattern == "forehead":
        pl = deformer.layers[0]
        k = min(LOOP_SAMPLE, len(pl.vertex_ids))
        sub = _SubLayer(pl, k)
        normals = deformer.rest_normals[:k]
        out = deformer.new_buffer()
        s = time.perf_counter()
        _python_loop(sub, 1.0, deformer.rest_vertices, normals, out)
        loop_s = (time.perf_counter() - s) * len(pl.vertex_ids) / k
        row["loop_ms_extrapolated"] = 1000 * loop_s
        row["loop_sample_vertices"] = k
        row["speedup_vs_loop"] = 1000 * loop_s / deform_ms
    return row


class _SubLayer:
    """The first ``k`` valid vertices of a prepared layer (for timing the loop on a sample)."""

    def __init__(self, pl, k: int) -> None:
        self.layer, self.scale = pl.layer, pl.scale
        self.vertex_ids = pl.vertex_ids[:k]
        self.subset = pl.subset[:k]
        self.x, self.y, self.weight = pl.x, pl.y, pl.weight


def run(out_dir: Path | None) -> list[dict]:
    surprise = load_expression("surprise")
    sad = load_expression("sad")
    rows = []
    for n in (100_000, 1_000_000):
        rows.append(_time_case(f"one layer (surprise), ~{n // 1000}k", _single_face(n),
                               surprise.layers[:1]))
        rows.append(_time_case(f"sad preset, ~{n // 1000}k", _sad_face(n), sad.layers))
    machine = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    settings = {"frames_timed": FRAMES, "kernel_dtype": "float32", "vertices": "float64",
                "loop_sample_vertices": LOOP_SAMPLE, "target_ms_one_layer_1M": TARGET_MS,
                "surface": "triangle grid on z = -(x^2+y^2)/240 mm"}
    _print(rows, machine)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "deform.json").write_text(json.dumps(
            {"machine": machine, "settings": settings, "results": rows}, indent=2) + "\n")
        (out_dir / "deform.md").write_text(_markdown(rows, machine, settings))
    return rows


def _fmt(row, key, spec):
    return format(row[key], spec) if key in row else "-"


_COLUMNS = [("case", "case", "s"), ("region vertices", "region_vertices", ","),
            ("moving", "moving_vertices", ","), ("prepare s", "prepare_s", ".2f"),
            ("deform ms", "deform_ms", ".2f"), ("deform fps", "deform_fps", ".0f"),
            ("deform f32 ms", "deform32_ms", ".2f"), ("f32 fps", "deform32_fps", ".0f"),
            ("displ. ms", "displacement_ms", ".2f"), ("displ. fps", "displacement_fps", ".0f"),
            ("python loop ms (extrap.)", "loop_ms_extrapolated", ",.0f"),
            ("speed-up", "speedup_vs_loop", ",.0f")]


def _print(rows, machine) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"fxgen deform benchmark ({machine['cpu_count']} CPUs, "
                        f"{machine['platform']})")
    for head, _, _ in _COLUMNS:
        table.add_column(head, justify="left" if head == "case" else "right")
    for r in rows:
        table.add_row(*[_fmt(r, k, s) for _, k, s in _COLUMNS])
    Console(width=220).print(table)
    Console().print(f"Python loop timed on {LOOP_SAMPLE} vertices and extrapolated per vertex.")


def _markdown(rows, machine, settings) -> str:
    lines = ["# Deformation benchmark", "",
             f"Machine: {machine['platform']}, {machine['cpu_count']} CPUs, Python "
             f"{machine['python']}, NumPy {machine['numpy']}.", "",
             f"Settings: {json.dumps(settings)}.", "",
             "| " + " | ".join(h for h, _, _ in _COLUMNS) + " |",
             "|" + "---|" * len(_COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r, k, s) for _, k, s in _COLUMNS) + " |")
    lines += ["", "deform: all skin vertices written into a reused (n, 3) float64 buffer "
              "(deform f32: a float32 buffer); "
              "displ.: the scalar displacement of the moving vertices only. The Python loop is "
              f"timed on {LOOP_SAMPLE} vertices and extrapolated linearly.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m fxgen.bench_deform", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/bench"), help="output folder")
    args = p.parse_args(argv)
    run(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
