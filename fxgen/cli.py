"""The ``fxgen`` command line.

Importing this module imports no Mitsuba; the commands that render import ``render`` when run.
Exit codes: 0 done, 1 an error of fxgen's own, 2 bad input (a file, a key, a value).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from fxgen import __version__
from fxgen.errors import FxgenError, InputError

EXIT_BAD_INPUT = 2


def _console(stderr: bool = False):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True)  # messages stay one line


def _parse_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: expected a number, got {value!r}") from None


def _resolution(text: str) -> tuple[int, int]:
    parts = text.lower().replace("x", " ").split()
    try:
        vals = [int(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or WxH, got {text!r}") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) <= 0:
        raise argparse.ArgumentTypeError(f"expected positive N or WxH, got {text!r}")
    return vals[0], vals[1]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _add_face_source(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("face (the procedural head by default)")
    g.add_argument("--seed", type=int, default=None, help="random identity of the procedural head")
    g.add_argument(
        "--param", type=_parse_param, action="append", default=[], metavar="NAME=VALUE",
        help="a shape parameter of the procedural head (repeatable; see `fxgen face --list-params`)",
    )
    g.add_argument("--skin-tone", type=float, default=None, help="0 (very light) to 1 (very dark)")
    g.add_argument("--face", type=Path, default=None, help="a mesh of your own (OBJ, PLY, GLB, STL)")
    g.add_argument("--landmarks", type=Path, default=None, help="landmarks file for --face (JSON)")


def _face_from_args(args):
    if args.face is not None:
        if args.seed is not None or args.param:
            raise InputError("--face cannot be combined with --seed or --param")
        from fxgen.face.loading import load_face

        tone = 0.3 if args.skin_tone is None else args.skin_tone
        return load_face(args.face, args.landmarks, skin_tone=tone)
    if args.landmarks is not None:
        raise InputError("--landmarks needs --face")
    from fxgen.face.procedural import procedural_head

    return procedural_head(args.seed, skin_tone=args.skin_tone, **dict(args.param))


def cmd_info(args) -> int:
    import platform

    from rich.table import Table

    con = _console()
    table = Table(title="fxgen", show_header=False)
    table.add_row("fxgen", __version__)
    table.add_row("python", platform.python_version())
    import drjit as dr
    import mitsuba as mi

    from render import variants

    table.add_row("mitsuba", mi.__version__)
    table.add_row("drjit", dr.__version__)
    table.add_row("variants compiled", ", ".join(mi.variants()))
    info = variants.llvm_info()
    llvm = ".".join(map(str, info.version)) if info.version else "none"
    table.add_row("LLVM", f"{llvm} ({info.library or 'no library found'})")
    table.add_row("CUDA GPU", "yes" if variants.cuda_available() else "no")
    choice = variants.choose_variant("auto")
    table.add_row("auto variant", choice.variant)
    table.add_row("because", choice.reason)
    con.print(table)
    return 0


def cmd_face(args) -> int:
    from fxgen.meshio import write_face

    if args.list_params:
        from fxgen.face.procedural import SHAPE_PARAMETERS
        from rich.table import Table

        table = Table("parameter", "low", "default", "high", "meaning")
        for p in SHAPE_PARAMETERS.values():
            table.add_row(p.name, f"{p.low:g}", f"{p.default:g}", f"{p.high:g}", p.doc)
        _console().print(table)
        return 0
    if args.out is None:
        raise InputError("--out FILE is required (.ply, .obj or .glb)")
    start = time.perf_counter()
    face = _face_from_args(args)
    written = write_face(face, args.out)
    _console().print(
        f"wrote {', '.join(map(str, written))}: {len(face.skin.vertices)} skin vertices, "
        f"{len(face.skin.faces)} triangles, {len(face.parts)} parts ({time.perf_counter() - start:.1f} s)"
    )
    return 0


def _face_at_time(face, expressions, time: float):
    """``face`` with the named expressions' layers applied at animation ``time`` (seconds)."""
    if not expressions:
        return face
    from fxgen.expressions import combine_layers, load_expression
    from fxgen.layers import prepare

    layers = combine_layers([load_expression(e) for e in expressions])
    return prepare(face, layers).face_at(time)


def cmd_preview(args) -> int:
    from render.preview import render_preview

    face = _face_at_time(_face_from_args(args), args.expression, args.time)
    tears, wetness = (), None
    if args.tear:
        from fxgen.tears import default_tear, load_tear, skin_wetness, tear_meshes

        specs = [default_tear(t, args.side) if t in ("shed", "drip") else load_tear(t)
                 for t in args.tear]
        tears = tear_meshes(face, specs, args.time)
        wetness = skin_wetness(face, specs, args.time)
    choice, views = render_preview(
        face, args.out, views=tuple(args.views), lights=args.lights, settings=args.settings,
        resolution=args.resolution, spp=args.spp, variant=args.variant,
        tears=tears, wetness=wetness,
    )
    con = _console()
    con.print(f"variant {choice.variant} ({choice.reason})")
    for v in views:
        con.print(f"{v.view}: {v.png} and {v.exr} ({v.seconds:.1f} s)")
    return 0


def cmd_mesh(args) -> int:
    from fxgen.animation import run_mesh

    return run_mesh(args, _face_from_args(args))


def cmd_render(args) -> int:
    from render.commands import run_render

    return run_render(args)


def cmd_animate(args) -> int:
    from render.commands import run_animate

    return run_animate(args)


def cmd_export_scene(args) -> int:
    from render.commands import run_export_scene

    return run_export_scene(args)


def cmd_study(args) -> int:
    from render.commands import run_study

    return run_study(args)


def _stimulus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, help="stimulus spec (TOML, see scenes/stimuli/)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--times", type=float, nargs="+", default=None, help="times (s), replacing the spec's")
    p.add_argument("--spp", type=_positive_int, default=None, help="samples per pixel")
    p.add_argument("--resolution", type=_resolution, default=None, help="N or WxH pixels")
    p.add_argument("--variant", default=None, help="Mitsuba variant or auto")


def build_parser() -> argparse.ArgumentParser:
    version = f"fxgen {__version__}"
    parser = argparse.ArgumentParser(
        prog="fxgen",
        description="Physically based faces with expression wrinkles and tears (Lin & Cheng).",
    )
    parser.add_argument("--version", action="version", version=version)
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name, func, help_text):
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--version", action="version", version=version)
        p.set_defaults(func=func)
        return p

    add("info", cmd_info, "versions, Mitsuba variants, the LLVM found, and the variant `auto` takes")

    p = add("face", cmd_face, "write a head to a mesh file (.ply, .obj, .glb) with its landmarks")
    _add_face_source(p)
    p.add_argument("--out", type=Path, help="output mesh file")
    p.add_argument("--list-params", action="store_true", help="list the shape parameters and exit")

    p = add("preview", cmd_preview, "render a head frontal and three-quarter to EXR and PNG")
    _add_face_source(p)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--views", nargs="+", default=["frontal", "three_quarter"], help="camera presets")
    p.add_argument("--lights", default="studio", help="light rig preset (scenes/lights)")
    p.add_argument("--settings", default="preview", help="render settings preset (scenes/render)")
    p.add_argument("--resolution", type=_resolution, default=None, help="N or WxH pixels")
    p.add_argument("--spp", type=_positive_int, default=None, help="samples per pixel")
    p.add_argument("--variant", default=None, help="Mitsuba variant or auto")
    p.add_argument(
        "--expression", action="append", default=[], metavar="NAME",
        help="expression preset (scenes/expressions) or TOML file; repeatable, layers combine",
    )
    p.add_argument("--time", type=float, default=1.0, help="animation time in seconds (default 1)")
    p.add_argument(
        "--tear", action="append", default=[], metavar="KIND_OR_PRESET",
        help="a tear: 'shed' or 'drip' (on --side), a preset (scenes/tears) or a TOML file",
    )
    p.add_argument("--side", choices=("left", "right"), default="left", help="side for --tear")

    from fxgen.animation import add_mesh_arguments  # numpy and trimesh only, never mitsuba

    p = add("mesh", cmd_mesh, "write an animated face: PLY frames, animation.glb and manifest.json")
    _add_face_source(p)
    add_mesh_arguments(p)

    p = add("render", cmd_render, "render a stimulus spec to EXR + PNG (--pair: with and without its tears)")
    _stimulus_args(p)
    p.add_argument("--pair", action="store_true", help="also render the without-tear image of each time")

    p = add("animate", cmd_animate, "render a stimulus as frames, GIF and MP4, updating the scene in place")
    _stimulus_args(p)
    p.add_argument("--frames", type=_positive_int, default=None, help="frames from the spec's first time")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second")
    p.add_argument("--mode", choices=("inplace", "rebuild"), default="inplace", help="scene update strategy")

    p = add("study", cmd_study, "render a study (a grid of faces, expressions, tears, times) as pairs, "
            "with manifests, PsychoPy and jsPsych files and a gallery")
    p.add_argument("spec", type=Path, help="study spec (TOML, see scenes/studies/)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/<study name>)")
    p.add_argument("--spp", type=_positive_int, default=None, help="samples per pixel, for every stimulus")
    p.add_argument("--resolution", type=_resolution, default=None, help="N or WxH pixels, for every stimulus")

    p = add("export-scene", cmd_export_scene, "write a stimulus's scene as Mitsuba XML plus PLY meshes")
    _stimulus_args(p)
    p.add_argument("--time", type=float, default=None, help="which time (default: the spec's first)")
    p.add_argument("--without-tear", action="store_true", help="export the without-tear scene")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return args.func(args)
    except FxgenError as err:
        from rich.markup import escape

        # Escaped: a message quoting a value such as [nan] or [bold] is not markup.
        _console(stderr=True).print(f"[bold red]error:[/] {escape(str(err))}", markup=True)
        return EXIT_BAD_INPUT if isinstance(err, InputError) else 1


if __name__ == "__main__":
    sys.exit(main())
