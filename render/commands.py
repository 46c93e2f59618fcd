"""Command functions for ``fxgen render``, ``fxgen animate`` and ``fxgen export-scene``.

``fxgen.cli`` registers them (its ``cmd_*`` functions import this module when run, so
``import fxgen`` never imports Mitsuba).
Errors are raised; ``fxgen.cli.main`` turns them into messages and exit codes.
"""

from __future__ import annotations

from pathlib import Path

from fxgen.cli import _console


def _overrides(args) -> dict:
    out: dict = {}
    render = {}
    if getattr(args, "spp", None) is not None:
        render["spp"] = args.spp
    if getattr(args, "resolution", None) is not None:
        render["resolution"] = list(args.resolution)
    if getattr(args, "variant", None) is not None:
        render["variant"] = args.variant
    if render:
        out["render"] = render
    if getattr(args, "times", None):
        out["times"] = list(args.times)
    return out


def run_render(args) -> int:
    """``fxgen render SPEC --out DIR [--pair]``."""
    from rich.table import Table

    from render.stimulus import load_stimulus, render_stimulus

    stim = load_stimulus(args.spec, overrides=_overrides(args))
    result = render_stimulus(stim, args.out, pair=args.pair)
    table = Table(title=f"stimulus {result.stimulus_id} ({result.variant})")
    for col in ("time", "with tear", "without tear", "tear px", "differing px", "render s"):
        table.add_column(col)
    for p in result.pairs:
        secs = p.with_tear.render_seconds + (p.without_tear.render_seconds if p.without_tear else 0)
        table.add_row(f"{p.time:g}", p.with_tear.exr.name,
                      p.without_tear.exr.name if p.without_tear else "-",
                      f"{p.tear_pixels:.1f}", str(p.differing_pixels) if p.without_tear else "-",
                      f"{secs:.2f}")
    con = _console()
    con.print(table)
    con.print(f"manifest: {result.manifest}")
    return 0


def run_animate(args) -> int:
    """``fxgen animate SPEC --out DIR [--frames N --fps F]``."""
    from render.animate import frame_times, render_animation
    from render.stimulus import load_stimulus

    stim = load_stimulus(args.spec, overrides=_overrides(args))
    times = frame_times(stim, args.frames, args.fps)
    res = render_animation(stim, args.out, times=times, mode=args.mode, fps=args.fps)
    n = len(res.stats)

    def mean(attr):
        return sum(getattr(s, attr) for s in res.stats) / n

    _console().print(
        f"{n} frames in {args.out} ({res.gif.name if res.gif else 'no GIF'}"
        f"{', ' + res.movie.name if res.movie else ''}); {mean('total_s'):.3f} s a frame: "
        f"geometry {mean('geometry_s'):.3f}, Mitsuba {mean('mitsuba_s'):.3f} "
        f"(render {mean('render_s'):.3f}), the rest {mean('harness_s') - mean('geometry_s'):.3f}; "
        f"{res.rebuilds} scene load(s)"
    )
    return 0


def run_export_scene(args) -> int:
    """``fxgen export-scene SPEC --out DIR``: Mitsuba XML + PLY meshes."""
    from render.export import export_stimulus
    from render.stimulus import load_stimulus

    stim = load_stimulus(args.spec, overrides=_overrides(args))
    xml = export_stimulus(stim, args.out, time=args.time, with_tear=not args.without_tear)
    _console().print(f"wrote {xml}; render it with: mitsuba -m {stim.settings.variant if stim.settings.variant != 'auto' else 'llvm_ad_rgb'} -o image.exr {xml}")
    return 0


def run_study(args) -> int:
    """``fxgen study SPEC --out DIR [--spp N --resolution WxH]``."""
    from render.study import run_study as run

    render = {}
    if args.spp is not None:
        render["spp"] = args.spp
    if args.resolution is not None:
        render["resolution"] = list(args.resolution)
    info = run(args.spec, args.out, overrides=render or None)
    _console().print(
        f"study {info['study']}: {info['images']} images in {info['pairs']} pairs in {info['out']} "
        f"({info['rendered']} stimuli rendered, {info['reused']} reused, {info['seconds']:.1f} s); "
        f"open {Path(info['out']) / 'index.html'}"
    )
    return 0
