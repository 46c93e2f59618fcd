"""The ``fxgen`` command line: parse, call a job (:mod:`cli.jobs`), print; exit codes.

Exit codes: 0 done, 1 an error of fxgen's own, 2 bad input (a file, a key, a value, a place that
cannot be written), 130 interrupted (Ctrl-C). Errors are one line on stderr; nothing
half-written is left behind.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import sys
import time
from pathlib import Path

from fxgen import __version__
from fxgen.errors import FxgenError, InputError, Interrupted

EXIT_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def console(stderr: bool = False):
    """The console every command prints to (messages stay on one line). Plain text: no
    markup, no emoji codes, no highlighting, so a name such as ``[red]x:smile:.obj`` prints as
    typed; a line that styles itself says ``markup=True`` and escapes what it quotes."""
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True, markup=False, emoji=False)


# -- argument types ------------------------------------------------------------------------------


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


def _frame_count(text: str) -> int:
    from fxgen.spec.times import MAX_FRAMES

    value = _positive_int(text)
    if value > MAX_FRAMES:
        raise argparse.ArgumentTypeError(f"{value} frames is more than MAX_FRAMES={MAX_FRAMES} "
                                         "(the most any animation command renders)")
    return value


def _blame(err: InputError, options: dict[str, str]) -> InputError:
    """``err`` with the spec keys the command line set named by their options too."""
    text = str(err)
    for key, option in options.items():
        text = re.sub(rf"key '{re.escape(key)}(\.\d+)?'", f"{option} (key '{key}')", text)
    return InputError(text)


# -- the face a command's options name ----------------------------------------------------------

_FACE_OPTIONS = {"face.seed": "--seed", "face.params": "--param", "face.skin_tone": "--skin-tone",
                 "face.mesh": "--face", "face.landmarks": "--landmarks", "face.model": "--model",
                 "face.identity": "--identity"}


def _parse_identity(text: str) -> tuple[int, float]:
    k, sep, v = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return int(k), float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MODE=WEIGHT (e.g. 0=1.5), got {text!r}") from None


def _add_face_source(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("face (the scan-based ICT head by default)")
    g.add_argument("--model", choices=("ict", "procedural"), default=None,
                   help="the built-in head: ict (scan-based, the default) or procedural")
    g.add_argument("--seed", type=int, default=None, help="random identity of the built-in head")
    g.add_argument(
        "--identity", type=_parse_identity, action="append", default=[], metavar="MODE=WEIGHT",
        help="an ICT identity mode's weight, mode 0-39, weight -3..3 (repeatable)",
    )
    g.add_argument(
        "--param", type=_parse_param, action="append", default=[], metavar="NAME=VALUE",
        help="a shape parameter of the procedural head (repeatable; needs --model procedural; "
             "see `fxgen face --list-params`)",
    )
    g.add_argument("--skin-tone", type=float, default=None, help="0 (very light) to 1 (very dark)")
    g.add_argument("--face", type=Path, default=None, help="a mesh of your own (OBJ, PLY, GLB, STL)")
    g.add_argument("--landmarks", type=Path, default=None, help="landmarks file for --face (JSON)")


def _face_table(args) -> dict:
    """The ``[face]`` table a command's face options give."""
    if args.face is not None and (args.seed is not None or args.param or args.identity
                                  or args.model is not None):
        raise InputError("--face cannot be combined with --model, --seed, --identity or --param")
    if args.param and args.model != "procedural":
        raise InputError("--param sets the procedural head's shape: add --model procedural")
    if args.identity and args.model == "procedural":
        raise InputError("--identity sets the ICT head's identity modes: drop --model procedural")
    if args.landmarks is not None and args.face is None:
        raise InputError("--landmarks needs --face")
    table: dict = {}
    if args.face is not None:
        table["mesh"] = str(args.face)
        if args.landmarks is not None:
            table["landmarks"] = str(args.landmarks)
    if args.model is not None:
        table["model"] = args.model
    if args.seed is not None:
        table["seed"] = args.seed
    if args.identity:
        from fxgen.spec.face import IDENTITY_MODES

        weights = dict(args.identity)
        bad = [k for k in weights if not 0 <= k < IDENTITY_MODES]
        if bad:
            raise InputError(f"--identity {bad[0]}=...: mode {bad[0]} is out of range (expected "
                             f"0 to {IDENTITY_MODES - 1})")
        table["identity"] = [weights.get(k, 0.0) for k in range(max(weights) + 1)]
    if args.param:
        table["params"] = dict(args.param)
    if args.skin_tone is not None:
        table["skin_tone"] = args.skin_tone
    return table


def _intensity(args) -> float:
    """``--intensity``, checked: 0 (neutral) to the largest an expression takes."""
    from fxgen.spec.expression import MAX_INTENSITY

    x = args.intensity
    if not (math.isfinite(x) and 0.0 <= x <= MAX_INTENSITY):
        raise InputError(f"--intensity {x:g}: expected a number from 0 (the neutral face) to "
                         f"{MAX_INTENSITY:g} (1 is each preset as written)")
    if x != 1.0 and not args.expression:
        raise InputError("--intensity needs an --expression")
    return x


def _tear_entries(args) -> list:
    """``--tear shed|drip`` on ``--side`` (a preset if there is one), or presets / files."""
    from fxgen.spec.tear import TEAR_KINDS, default_tear

    out = []
    for t in args.tear:
        out.append(default_tear(t, args.side).model_dump(mode="json") if t in TEAR_KINDS else t)
    return out


# -- commands -----------------------------------------------------------------------------------


def cmd_info(args) -> int:
    import platform

    import drjit as dr
    import mitsuba as mi
    from rich.table import Table

    from render import variants

    table = Table(title="fxgen", show_header=False)
    table.add_row("fxgen", __version__)
    table.add_row("python", platform.python_version())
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
    console().print(table)
    return 0


def cmd_face(args) -> int:
    from fxgen.frames import build_face
    from fxgen.meshio import MESH_FORMATS, write_face
    from fxgen.spec import FaceSpec
    from fxgen.spec._base import validate
    from outputs.results import check_output_folder

    if args.list_params:
        from rich.table import Table

        from fxgen.spec import SHAPE_PARAMETERS

        table = Table("parameter", "low", "default", "high", "meaning")
        for p in SHAPE_PARAMETERS.values():
            table.add_row(p.name, f"{p.low:g}", f"{p.default:g}", f"{p.high:g}", p.doc)
        console().print(table)
        return 0
    if args.out is None:
        raise InputError("--out FILE is required (.ply, .obj or .glb)")
    out = Path(args.out)
    if out.suffix.lower() not in MESH_FORMATS:
        raise InputError(f"--out {out}: unsupported mesh format {out.suffix or '(none)'!r}; "
                         f"valid: {', '.join(MESH_FORMATS)}")
    if out.is_dir():
        raise InputError(f"--out {out}: is a folder (expected a mesh file name)")
    check_output_folder(out.parent, what="--out")
    start = time.perf_counter()
    try:
        spec = validate(FaceSpec, _face_table(args), "face options", "face")
    except InputError as err:
        raise _blame(err, _FACE_OPTIONS) from None
    face = build_face(_resolved_face(spec))
    written = write_face(face, out)
    console().print(
        f"wrote {', '.join(map(str, written))}: {len(face.skin.vertices)} skin vertices, "
        f"{len(face.skin.faces)} triangles, {len(face.parts)} parts ({time.perf_counter() - start:.1f} s)"
    )
    return 0


def _resolved_face(spec):
    """A face spec with its files checked (paths from the working folder)."""
    from fxgen.spec.face import resolve_face

    try:
        return resolve_face(spec, Path.cwd(), "face options")[0]
    except InputError as err:
        raise _blame(err, _FACE_OPTIONS) from None


def _stimulus_overrides(args) -> tuple[dict, dict]:
    """The spec keys a command's options set, and which option set which key."""
    render, options = {}, {}
    if getattr(args, "spp", None) is not None:
        render["spp"], options["render.spp"] = args.spp, f"--spp {args.spp}"
    if getattr(args, "resolution", None) is not None:
        render["resolution"] = list(args.resolution)
        options["render.resolution"] = f"--resolution {args.resolution[0]}x{args.resolution[1]}"
    if getattr(args, "variant", None) is not None:
        render["variant"], options["render.variant"] = args.variant, f"--variant {args.variant}"
    if getattr(args, "variance", False):
        render["variance"], options["render.variance"] = True, "--variance"
    out = {"render": render} if render else {}
    if getattr(args, "times", None):
        out["times"], options["times"] = list(args.times), "--times"
    return out, options


def _load(args):
    from fxgen.spec import load_stimulus

    overrides, options = _stimulus_overrides(args)
    try:
        return load_stimulus(args.spec, overrides=overrides)
    except InputError as err:
        raise _blame(err, options) from None


def cmd_preview(args) -> int:
    from cli import jobs
    from fxgen.spec import StimulusSpec, resolve
    from fxgen.spec._base import validate
    from outputs.results import check_output_folder

    check_output_folder(args.out, what="--out")
    if not math.isfinite(args.time):
        raise InputError(f"--time {args.time}: expected a finite number of seconds")
    table = {
        "face": _face_table(args),
        "expressions": [e if _intensity(args) == 1.0 else {"preset": e, "intensity": args.intensity}
                        for e in args.expression],
        "tears": _tear_entries(args), "times": [args.time],
        "lights": {"preset": args.lights},
        "render": {"preset": args.settings},
    }
    overrides, options = _stimulus_overrides(args)
    table["render"].update(overrides.get("render", {}))
    options.update(_FACE_OPTIONS, times="--time", expressions="--expression", tears="--tear")
    stimuli = []
    try:
        for view in args.views:
            spec = validate(StimulusSpec, {**table, "camera": {"preset": view}}, "preview options")
            stimuli.append(resolve(spec, source="preview options", name=view))
    except InputError as err:
        raise _blame(err, {**options, "camera.preset": "--views"}) from None
    views = jobs.preview(stimuli, args.out, what="--out")
    con = console()
    con.print(f"variant {views[0]['variant']} ({views[0]['variant_reason']})")
    for v in views:
        con.print(f"{v['view']}: {v['png']} and {v['exr']} ({v['seconds']:.2f} s to render)")
    return 0


def cmd_mesh(args) -> int:
    from pydantic import ValidationError

    from cli import jobs
    from fxgen.frames import build_face
    from fxgen.spec import FaceSpec
    from fxgen.spec._base import describe_validation_error, validate
    from fxgen.spec.expression import combine_layers, load_expression
    from fxgen.spec.tear import load_tear, tear_from_dict
    from fxgen.spec.times import parse_times
    from outputs.results import check_output_folder

    if not args.expression and not args.tear:
        raise InputError("fxgen mesh needs at least one --expression or --tear")
    check_output_folder(args.out, what="--out")
    start = time.perf_counter()
    times = parse_times(args.times)
    tears = [load_tear(e) if isinstance(e, str) else tear_from_dict(e, where="--tear")
             for e in _tear_entries(args)]
    exprs = [load_expression(e, _intensity(args)) for e in args.expression]
    layers = list(combine_layers(exprs))
    shapes = combine_layers(exprs, "blendshapes")
    changes = {}
    if args.valid_fraction is not None:
        changes["valid_fraction"] = args.valid_fraction
    if changes or args.seed_layers is not None:
        try:
            layers = [la.with_options(**changes, **({} if args.seed_layers is None
                                                    else {"seed": args.seed_layers + i}))
                      for i, la in enumerate(layers)]
        except ValidationError as err:
            raise InputError(f"--valid-fraction / --seed-layers: "
                             f"{describe_validation_error(err)}") from None
    try:
        spec = validate(FaceSpec, _face_table(args), "face options", "face")
    except InputError as err:
        raise _blame(err, _FACE_OPTIONS) from None
    face = build_face(_resolved_face(spec))
    files = jobs.write_mesh_animation(
        face, layers, tears, times, args.out, ply=not args.no_frames, glb=not args.no_glb,
        blendshapes=shapes,
        info={"expressions": [{"name": e.name, "source": e.source} for e in exprs]}, what="--out")
    moved = files.manifest.parent
    console().print(
        f"{len(times)} frames of {', '.join([e.name for e in exprs] + list(args.tear))} "
        f"({len(layers)} pattern layers, {len(shapes)} blendshape layers) -> {moved} "
        f"({time.perf_counter() - start:.1f} s)"
    )
    return 0


def cmd_render(args) -> int:
    from rich.table import Table

    from cli import jobs
    from outputs.results import check_output_folder

    check_output_folder(args.out, what="--out")
    stim = _load(args)
    result = jobs.render_stimulus(stim, args.out, pair=args.pair, what="--out")
    by_id = {r["image_id"]: r for r in result.images}
    table = Table(title=f"stimulus {result.stimulus_id} ({result.variant})")
    for col in ("time", "with tear", "without tear", "tear px", "differing px"):
        table.add_column(col, overflow="fold")
    if args.pair:
        for p in result.pairs:
            table.add_row(f"{p['time']:g}", by_id[p["with_image"]]["png"],
                          by_id[p["without_image"]]["png"], f"{p['tear_pixels']:.1f}",
                          str(p["differing_pixels"]))
    else:
        for r in result.images:
            table.add_row(f"{r['time']:g}", r["png"], "-", "-", "-")
    con = console()
    con.print(table)
    con.print(f"manifest: {result.manifest}")
    return 0


def cmd_animate(args) -> int:
    from cli import jobs
    from fxgen.spec.times import check_fps
    from outputs.results import check_output_folder

    check_output_folder(args.out, what="--out")
    fps = check_fps(args.fps)
    stim = _load(args)
    res = jobs.animate(stim, args.out, times=jobs.frame_times(stim, args.frames, fps), mode=args.mode,
                       fps=fps, what="--out")
    n = len(res.stats)

    def mean(attr):
        return sum(getattr(s, attr) for s in res.stats) / n

    console().print(
        f"{n} frames in {args.out} ({res.gif.name if res.gif else 'no GIF'}"
        f"{', ' + res.movie.name if res.movie else ''}); {mean('total_s'):.3f} s a frame: "
        f"geometry {mean('geometry_s'):.3f}, Mitsuba {mean('mitsuba_s'):.3f} "
        f"(render {mean('render_s'):.3f}), the rest {mean('harness_s') - mean('geometry_s'):.3f}; "
        f"{res.rebuilds} scene load(s)"
    )
    return 0


def cmd_export_scene(args) -> int:
    from cli import jobs
    from outputs.results import check_output_folder

    check_output_folder(args.out, what="--out")
    if args.time is not None and not math.isfinite(args.time):
        raise InputError(f"--time {args.time}: expected a finite number of seconds")
    stim = _load(args)
    xml = jobs.export_scene(stim, args.out, time=args.time, with_tear=not args.without_tear,
                            what="--out")
    variant = stim.settings.variant if stim.settings.variant != "auto" else "llvm_ad_rgb"
    console().print(f"wrote {xml}; render it with: mitsuba -m {variant} -o image.exr {xml}")
    return 0


def cmd_study(args) -> int:
    from cli import jobs

    overrides, options = _stimulus_overrides(args)
    what = "--out" if args.out else "study folder"
    if args.workers is not None and args.scheduler is not None:
        raise InputError("--workers and --scheduler: give one (local worker processes, or a "
                         "running Dask cluster)")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: expected at least 1 worker process")
    try:
        if args.dry_run:
            return _print_plan(jobs.plan_study(args.spec, args.out, overrides=overrides or None,
                                               replace=args.replace, what=what,
                                               workers=args.workers))
        with _progress_bar(args.no_progress) as progress:
            info = jobs.run_study(args.spec, args.out, overrides=overrides or None,
                                  replace=args.replace, what=what, workers=args.workers,
                                  scheduler=args.scheduler, progress=progress,
                                  photographs=args.photographs)
    except InputError as err:
        raise _blame(err, options) from None
    con = console()
    con.print(
        f"study {info['study']}: {info['images']} images in {info['pairs']} pairs"
        + (f" ({info['clip_pairs']} clip pairs of {info['clips']} videos)" if info.get("clips")
           else "") + f" in {info['out']} "
        f"({info['rendered']} of {info['stimuli']} stimuli rendered, {info['reused']} reused, "
        f"{info['seconds']:.1f} s, on {info['rendered_on']})"
    )
    out = Path(info["out"])
    con.print(f"gallery: {out / 'index.html'}")
    con.print(f"experiment files (PsychoPy, jsPsych): {out / 'exports'}{os.sep}")
    con.print(f"manifests: {out / 'manifest.json'}, {out / 'pairs.csv'}")
    if info.get("clips"):
        con.print(f"videos (WebM, MP4 and frames): {out / 'clips'}{os.sep}")
    if info["failed"]:
        from rich.markup import escape

        err = console(stderr=True)
        for f in info["failed"]:
            err.print(f"[bold red]failed:[/] stimulus {f['stimulus_id']} ({escape(f['name'])}): "
                      f"{escape(f['error'])}", markup=True)
        err.print(f"{len(info['failed'])} of {info['stimuli']} stimuli failed; the others are "
                  "complete (run again to retry the failed ones)")
        return EXIT_BAD_INPUT if all(f["bad_input"] for f in info["failed"]) else EXIT_ERROR
    return 0


def _print_plan(plan: dict) -> int:
    con = console()
    minutes = plan["estimated_seconds"] / 60.0
    con.print(f"study {plan['study']}: {plan['stimuli']} stimuli, {plan['images']} distinct "
              f"images in {plan['pairs']} pairs"
              + (f", {plan['clip_pairs']} clip pairs (their frames among the pairs)"
                 if plan.get("clip_pairs") else ""))
    con.print(f"complete in {plan['out']}: {plan['stimuli_complete']} stimuli "
              f"({plan['images_complete']} images); to render: {plan['stimuli_to_render']} "
              f"stimuli, {plan['images_to_render']} images in {plan['tasks']} task(s)")
    con.print(f"estimated time: {minutes:.1f} min on {plan['cores']} cores (from fxgen bench "
              "study's figures; the first run of a new image size also compiles kernels)")
    f = plan["files"]
    con.print(f"files: {f['stimuli']}{os.sep} ({' + '.join(f['per_image'])} per image), "
              f"{', '.join(f['manifests'])}, {f['exports']}{os.sep}, {f['gallery']}")
    con.print("dry run: nothing was rendered or written")
    return 0


class _progress_bar:
    """A progress bar on stderr while a study renders (images done, rate, time left): a live
    bar on a terminal, else a log line (``-v``) at most every :attr:`EVERY_S` seconds."""

    EVERY_S = 10.0

    def __init__(self, off: bool = False):
        self.off = off
        self.bar = None
        self.last = 0.0

    def __enter__(self):
        import time

        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.start = time.perf_counter()
        self.err = console(stderr=True)
        if not self.off and self.err.is_terminal:
            self.bar = Progress(TextColumn("images"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("{task.fields[rate]}"), TimeElapsedColumn(),
                                TextColumn("left"), TimeRemainingColumn(), console=self.err)
            self.bar.__enter__()
            self.task = self.bar.add_task("images", total=None, rate="")
        return self

    def __call__(self, done: int, total: int) -> None:
        import time

        now = time.perf_counter()
        rate = 60.0 * done / max(now - self.start, 1e-9)
        if self.bar is not None:
            self.bar.update(self.task, completed=done, total=total,
                            rate=f"{rate:.1f} images/min")
        elif not self.off and (now - self.last >= self.EVERY_S or done == total):
            self.last = now  # a log line (shown with -v): stderr stays for errors
            left = (total - done) / rate * 60.0 if rate > 0 else float("nan")
            logging.getLogger("fxgen.progress").info(
                "%d/%d images, %.1f images/min, %.1f min left", done, total, rate, left / 60.0)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)
        return False


def cmd_bench(args) -> int:
    from cli import bench

    return bench.run(args)


def cmd_diff(args) -> int:
    """``fxgen diff``: idiff's exit codes (0 pass, 1 warning, 2 failure, 3 different size, 4 could
    not compare, usage errors included), not the ones above; see :mod:`cli.diff`."""
    from cli import diff

    return diff.run(args)


# -- the parser ---------------------------------------------------------------------------------


def _stimulus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, help="stimulus spec (TOML, see scenes/stimuli/)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--times", type=float, nargs="+", default=None, help="times (s), replacing the spec's")
    p.add_argument("--spp", type=_positive_int, default=None, help="samples per pixel")
    p.add_argument("--resolution", type=_resolution, default=None, help="N or WxH pixels")
    p.add_argument("--variant", default=None, help="Mitsuba variant or auto")


def _add_expression_and_tear(p, *, what: str) -> None:
    p.add_argument(
        "--expression", action="append", default=[], metavar="NAME",
        help="expression preset (scenes/expressions) or TOML file; repeatable, layers combine",
    )
    p.add_argument(
        "--intensity", type=float, default=1.0, metavar="X",
        help="intensity of every --expression: 0 neutral, 1 as the preset is written (max 1.5)",
    )
    p.add_argument(
        "--tear", action="append", default=[], metavar="KIND_OR_PRESET",
        help=f"a tear {what}: 'shed' or 'drip' (on --side), a preset (scenes/tears) or a TOML file",
    )
    p.add_argument("--side", choices=("left", "right"), default="left", help="side for --tear")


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
    p.add_argument("--time", type=float, default=1.0, help="animation time in seconds (default 1)")
    p.add_argument("--variance", action="store_true",
                   help="also write each image's per-sample variance, <image>.variance.exr")
    _add_expression_and_tear(p, what="on the face at --time")

    p = add("mesh", cmd_mesh, "write an animated face: PLY frames, animation.glb and manifest.json")
    _add_face_source(p)
    g = p.add_argument_group("expression and animation")
    _add_expression_and_tear(g, what="built on every frame")
    g.add_argument("--times", default="0:2:0.04",
                   help="animation times in s: start:stop:step, a number or a comma list "
                        "(default 0:2:0.04)")
    g.add_argument("--out", type=Path, required=True, help="output folder")
    g.add_argument("--valid-fraction", type=float, default=None,
                   help="override every layer's valid_fraction, in (0, 1]")
    g.add_argument("--seed-layers", type=int, default=None,
                   help="override every layer's valid-vertex seed (layer i gets seed + i)")
    g.add_argument("--no-frames", action="store_true", help="write no PLY frames")
    g.add_argument("--no-glb", action="store_true", help="write no animation.glb")

    p = add("render", cmd_render, "render a stimulus spec to EXR + PNG (--pair: with and without its tears)")
    _stimulus_args(p)
    p.add_argument("--pair", action="store_true", help="also render the without-tear image of each time")
    p.add_argument("--variance", action="store_true",
                   help="also write each image's per-sample variance, <image>.variance.exr")

    p = add("animate", cmd_animate, "render a stimulus as frames, GIF and MP4, updating the scene in place")
    _stimulus_args(p)
    p.add_argument("--frames", type=_frame_count, default=None,
                   help="frames from the spec's first time (at most 2000)")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second")
    p.add_argument("--mode", choices=("inplace", "rebuild"), default="inplace", help="scene update strategy")

    p = add("study", cmd_study, "render a study (a grid of faces, expressions, tears, times) as pairs, "
            "with manifests, PsychoPy and jsPsych files and a gallery")
    p.add_argument("spec", help="study spec: a TOML file, or the name of one in scenes/studies/ (demo, tears_closeup)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/<study name>)")
    p.add_argument("--spp", type=_positive_int, default=None, help="samples per pixel, for every stimulus")
    p.add_argument("--resolution", type=_resolution, default=None, help="N or WxH pixels, for every stimulus")
    p.add_argument("--variant", default=None, help="Mitsuba variant or auto")
    p.add_argument("--replace", action="store_true",
                   help="render into a folder another study owns, removing that study's files first")
    p.add_argument("--variance", action="store_true",
                   help="also write each image's per-sample variance, <image>.variance.exr")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="render on N local worker processes (Dask LocalCluster; the cores "
                        "shared among them)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="render on the running Dask cluster at this address (SLURM, PBS: "
                        "dask-jobqueue)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the images, pairs, estimated time and where files go; render "
                        "nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--photographs", nargs="+", type=Path, default=(), metavar="IMAGE",
                   help="photographs of real faces (PNG, JPEG): adds the photograph-or-render "
                        "task, exports/norming_realism.html")

    p = add("export-scene", cmd_export_scene, "write a stimulus's scene as Mitsuba XML plus PLY meshes")
    _stimulus_args(p)
    p.add_argument("--time", type=float, default=None, help="which time (default: the spec's first)")
    p.add_argument("--without-tear", action="store_true", help="export the without-tear scene")

    p = add("bench", cmd_bench, "benchmarks: seconds per frame (render), deformation speed (deform), "
            "memory over a long animation (memory); tables printed and saved in results/bench/")
    from cli.bench import add_arguments

    add_arguments(p)

    p = add("diff", cmd_diff, "compare two images or two stimulus sets: idiff's thresholds and "
            "exit codes, FLIP, SSIM, CIEDE2000, statistical tests of noisy renders")
    from cli.diff import add_arguments as add_diff_arguments

    add_diff_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from cli.jobs import note_ctrl_c

    note_ctrl_c()
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    from rich.markup import escape

    err_console = console(stderr=True)
    try:
        return args.func(args)
    except Interrupted as err:
        err_console.print(escape(str(err)))
        return EXIT_INTERRUPTED
    except (KeyboardInterrupt, RuntimeError) as err:
        from cli.jobs import interrupted_by_user

        if not interrupted_by_user(err):
            raise
        err_console.print("interrupted; nothing half-written was left")
        return EXIT_INTERRUPTED
    except FxgenError as err:
        # Escaped: a message quoting a value such as [nan] or [bold] is not markup.
        err_console.print(f"[bold red]error:[/] {escape(str(err))}", markup=True)
        return EXIT_BAD_INPUT if isinstance(err, InputError) else EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
