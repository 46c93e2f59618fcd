"""Command functions for ``fxgen render``, ``fxgen animate`` and ``fxgen export-scene``.

``fxgen.cli`` registers them (its ``cmd_*`` functions import this module when run, so
``import fxgen`` never imports Mitsuba). ``python -m render.commands ...`` runs the same commands
with the same arguments and exit codes (0 done, 1 fxgen error, 2 bad input) on its own.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fxgen.errors import FxgenError, InputError

EXIT_BAD_INPUT = 2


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


def _console(stderr: bool = False):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False)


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
    mean_render = sum(s.render_s for s in res.stats) / len(res.stats)
    mean_total = sum(s.total_s for s in res.stats) / len(res.stats)
    _console().print(
        f"{len(res.stats)} frames in {args.out} ({res.gif.name if res.gif else 'no GIF'}"
        f"{', ' + res.movie.name if res.movie else ''}); {mean_total:.3f} s a frame, "
        f"{mean_render:.3f} s of it in mi.render; {res.rebuilds} scene load(s)"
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


from fxgen.cli import _positive_int, _resolution  # one definition of each  # noqa: E402


def add_common(p: argparse.ArgumentParser, resolution=_resolution, positive_int=_positive_int) -> None:
    p.add_argument("spec", type=Path, help="stimulus spec (TOML, see scenes/stimuli/)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--times", type=float, nargs="+", default=None, help="animation times (s), replacing the spec's")
    p.add_argument("--spp", type=positive_int, default=None, help="samples per pixel")
    p.add_argument("--resolution", type=resolution, default=None, help="N or WxH pixels")
    p.add_argument("--variant", default=None, help="Mitsuba variant or auto")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m render.commands")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("render", help="render a stimulus (and with --pair its no-tear twin)")
    add_common(p)
    p.add_argument("--pair", action="store_true", help="also render the without-tear image of each time")
    p.set_defaults(func=run_render)
    p = sub.add_parser("animate", help="render a stimulus as a frame sequence, GIF and MP4")
    add_common(p)
    p.add_argument("--frames", type=_positive_int, default=None, help="frames from the spec's first time")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second")
    p.add_argument("--mode", choices=("inplace", "rebuild"), default="inplace", help="scene update strategy")
    p.set_defaults(func=run_animate)
    p = sub.add_parser("export-scene", help="write the scene as Mitsuba XML plus PLY meshes")
    add_common(p)
    p.add_argument("--time", type=float, default=None, help="which time (default: the spec's first)")
    p.add_argument("--without-tear", action="store_true", help="export the without-tear scene")
    p.set_defaults(func=run_export_scene)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as err:
        _console(stderr=True).print(f"[bold red]error:[/] {err}", markup=True)
        return EXIT_BAD_INPUT
    except FxgenError as err:
        _console(stderr=True).print(f"[bold red]error:[/] {err}", markup=True)
        return 1


if __name__ == "__main__":
    sys.exit(main())
