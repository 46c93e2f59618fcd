"""``fxgen diff REF TEST``: regression diffs of two images or two stimulus sets.

Two images (OpenEXR or PNG): OpenImageIO idiff's numbers, thresholds and verdict, then FLIP, SSIM
and CIEDE2000 (:func:`render.compare.compare`), and optionally a statistical test of noisy
renders against their variance images (:func:`render.compare.stat_compare`). Two folders: two
studies, two runs of one, or two ``fxgen render`` output folders; images are paired by id (or
label) from their manifests, each pair compared as above; missing and extra ids are reported,
one row per image and a summary.

Exit codes are idiff's, so that scripts and CI written for idiff read them unchanged:

====  =================================================================================
0     pass
1     warning (and only a warning: idiff 3.2.2 never exits 1 unless failures are allowed)
2     failure
3     the images differ in size, or have no channels in common
4     could not compare: a file missing or unreadable, bad input (an option's value, a usage
      error, a mask that does not fit, an output place that cannot be written), or an error
      of fxgen's own
130   interrupted (Ctrl-C)
====  =================================================================================

Here, and only here, a usage error exits 4 rather than argparse's (and fxgen's) usual 2, which
idiff uses for "failure": a typo must not read as "the images differ". For a set, the exit code
is the largest of its rows' (a missing image counts as a failure and an extra one as a warning,
unless ``--missing`` / ``--extra`` say otherwise).

``--out DIR`` writes the error maps (``images/<key>.absdiff.png``: the absolute difference,
scaled; ``images/<key>.flip.png``: FLIP's magma heat map), the reference and test display
images, ``report.html`` (every pair side by side with its status), ``diff.json`` and
``diff.csv``, all at once through a staging folder, so nothing half-written is left.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

__all__ = ["EXIT_FAIL", "EXIT_FILE", "EXIT_PASS", "EXIT_SIZE", "EXIT_WARN", "add_arguments",
           "load_set", "run"]

log = logging.getLogger(__name__)

EXIT_PASS = 0
EXIT_WARN = 1
EXIT_FAIL = 2
EXIT_SIZE = 3
EXIT_FILE = 4
#: The statistical tests' default block (K x K pixels): a single pixel's mean at stimulus sample
#: counts is too noisy (16 spp on the eye close-up: a 25 % darkening of the whole image is about
#: one standard error per pixel, far below the Sidak-corrected threshold), a 4 x 4 block's is not.
DEFAULT_BLOCK = 4
_STATUS_CODE = {"pass": EXIT_PASS, "warn": EXIT_WARN, "fail": EXIT_FAIL}
_VERDICT = {EXIT_PASS: "PASS", EXIT_WARN: "WARNING"}  # anything else: FAILURE, as idiff prints
_POLICY_CODE = {"fail": EXIT_FAIL, "warn": EXIT_WARN, "ignore": EXIT_PASS}

EPILOG = """\
exit codes (idiff's):
  0 pass; 1 warning; 2 failure; 3 the images differ in size or share no channels;
  4 could not compare: a missing or unreadable file, bad input (an option's value, a usage
    error, a mask that does not fit), or an error of fxgen's own; 130 interrupted.
  A usage error exits 4 here, not argparse's 2, which idiff uses for "failure". For two
  folders the code is the worst row's; a missing image counts as a failure and an extra one
  as a warning (--missing, --extra).

verdict (idiff's rules): FAILURE when more than --allowfailures pixels are over --fail and
  either more than --failpercent % of them are or the largest error exceeds --hardfail;
  else WARNING when more than --warnpercent % are over --warn or the largest error exceeds
  --hardwarn (idiff 3.2.2 skips this whenever failures are within --allowfailures, so it never
  warns by default; here a warning is a warning); else PASS. A pixel is over a threshold when
  any channel's |a - b| exceeds it and |a - b| / ((|a| + |b|) / 2) exceeds the relative one.
  --flip-fail / --flip-warn add FLIP thresholds; --stat adds a statistical test, and then
  --fail and --warn default to inf (the test judges the noise).

examples:
  fxgen diff before.exr after.exr --fail 0.016 --failpercent 1     (Blender's render tests)
  fxgen diff a.png b.png --flip-fail 0.05 --viewing 0.6,1920,0.53 --out diffs/
  fxgen diff ref.exr test.exr --stat z                 (ref.variance.exr beside ref.exr)
  fxgen diff results/run1 results/run2 --fail 1e-3 --out diffs/ --csv rows.csv
  fxgen diff with.exr with2.exr --mask-channel tear_mask   (only inside the tear)
"""

#: One CSV row per image: these columns, in this order.
COLUMNS = ("key", "image_id", "label", "status", "exit_code", "reference", "test", "width",
           "height", "channels", "pixels", "mask", "mean_error", "rms_error", "psnr",
           "max_error", "max_x", "max_y", "max_channel", "warn_count", "warn_percent",
           "fail_count", "fail_percent", "nonfinite", "flip_mode", "flip_ppd", "flip_mean",
           "flip_weighted_median", "flip_max", "ssim", "de2000_mean", "de2000_p95",
           "de2000_max", "stat_method", "stat_status", "stat_tests", "stat_failed",
           "stat_failed_fraction", "stat_alpha", "note")


class _DiffParser(argparse.ArgumentParser):
    """``fxgen diff``'s parser: a usage error exits 4 (idiff's "could not compare"), not
    argparse's 2 (idiff's "failure"); unknown arguments are refused here, where the top-level
    parser would exit 2."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_FILE, f"{self.prog}: error: {message}\n")

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras


# -- argument types ------------------------------------------------------------------------------


def _threshold(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0 or inf, got {text!r}") from None
    if math.isnan(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0 or inf, got {text!r}")
    return value


def _percent(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a percentage 0-100, got {text!r}") from None
    if not 0.0 <= value <= 100.0:
        raise argparse.ArgumentTypeError(f"expected a percentage 0-100, got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def _flip_threshold(text: str) -> float:
    value = _threshold(text)
    if value > 1.0:
        raise argparse.ArgumentTypeError(f"expected a FLIP value in [0, 1], got {text!r}")
    return value


def _viewing(text: str) -> tuple[float, float, float]:
    parts = [p for p in text.replace(" ", "").split(",") if p]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(
            f"expected DIST_M,WIDTH_PX,WIDTH_M (e.g. 0.7,3840,0.7), got {text!r}")
    return tuple(_positive(p) for p in parts)


def _channels(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"expected distinct channel names, e.g. R,G,B, got {text!r}")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``fxgen diff``'s options (idiff's spelling where idiff has the option; its single-dash
    forms, ``-fail 0.016``, work too)."""
    if type(p) is argparse.ArgumentParser:
        p.__class__ = _DiffParser  # usage errors exit 4 (see _DiffParser)
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = EPILOG
    p.add_argument("reference", type=Path, metavar="REF",
                   help="the reference: an OpenEXR or PNG image, or a folder of stimuli "
                        "(a study, or `fxgen render` output)")
    p.add_argument("test", type=Path, metavar="TEST", help="the image or folder to compare with it")
    g = p.add_argument_group("thresholds (idiff's; a pixel counts once, whichever channels are over)")
    g.add_argument("--fail", "-fail", type=_threshold, default=None, metavar="VAL",
                   help="failure absolute difference threshold (default 1e-6; inf with --stat)")
    g.add_argument("--failrelative", "-failrelative", type=_threshold, default=0.0, metavar="VAL",
                   help="failure relative threshold, on |a-b| / ((|a|+|b|)/2) (default 0)")
    g.add_argument("--failpercent", "-failpercent", type=_percent, default=0.0, metavar="PERCENT",
                   help="allow this percentage of pixels over --fail (default 0)")
    g.add_argument("--hardfail", "-hardfail", type=_threshold, default=math.inf, metavar="VAL",
                   help="fail if any one pixel's error exceeds this (default inf)")
    g.add_argument("--allowfailures", "-allowfailures", type=_count, default=0, metavar="N",
                   help="this many pixels may fail by any amount (default 0)")
    g.add_argument("--warn", "-warn", type=_threshold, default=None, metavar="VAL",
                   help="warning absolute difference threshold (default 1e-6; inf with --stat)")
    g.add_argument("--warnrelative", "-warnrelative", type=_threshold, default=0.0, metavar="VAL",
                   help="warning relative threshold (default 0)")
    g.add_argument("--warnpercent", "-warnpercent", type=_percent, default=0.0, metavar="PERCENT",
                   help="allow this percentage of pixels over --warn (default 0)")
    g.add_argument("--hardwarn", "-hardwarn", type=_threshold, default=math.inf, metavar="VAL",
                   help="warn if any one pixel's error exceeds this (default inf)")
    g = p.add_argument_group("perceptual differences (FLIP, SSIM, CIEDE2000 of the display images)")
    vc = g.add_mutually_exclusive_group()
    vc.add_argument("--ppd", type=_positive, default=None,
                    help="FLIP's viewing condition in pixels per degree (default 67)")
    vc.add_argument("--viewing", type=_viewing, default=None, metavar="DIST_M,WIDTH_PX,WIDTH_M",
                    help="or as a display: distance in m, width in pixels, width in m "
                         "(FLIP's Python order; its command line's -vc puts metres before pixels)")
    g.add_argument("--flip-fail", type=_flip_threshold, default=None, metavar="VAL",
                   help="fail if the FLIP statistic (--flip-stat) exceeds this")
    g.add_argument("--flip-warn", type=_flip_threshold, default=None, metavar="VAL",
                   help="warn if the FLIP statistic exceeds this")
    g.add_argument("--flip-stat", choices=("mean", "weighted-median", "max"), default="mean",
                   help="the FLIP statistic the FLIP thresholds apply to (default mean)")
    g.add_argument("--flip-mode", choices=("auto", "ldr", "hdr"), default="auto",
                   help="auto: HDR-FLIP on EXR, LDR-FLIP on PNG (default)")
    g.add_argument("--no-perceptual", action="store_true",
                   help="skip FLIP, SSIM and CIEDE2000 (faster)")
    g = p.add_argument_group("what is compared")
    g.add_argument("--channels", type=_channels, default=None, metavar="R,G,B",
                   help="channels to compare (default R,G,B and A where both have it)")
    g.add_argument("--mask", type=Path, default=None, metavar="FILE",
                   help="compare only inside (or outside) this mask: a PNG or EXR, nonzero inside")
    g.add_argument("--mask-channel", default=None, metavar="NAME",
                   help="the mask's channel (an EXR's; e.g. tear_mask or diff_mask); without "
                        "--mask, the reference EXR's own channel (in a set: each reference's, "
                        "an image without it compared whole)")
    g.add_argument("--mask-mode", choices=("inside", "outside"), default="inside",
                   help="compare inside the mask (default) or outside it")
    g.add_argument("--display", action="store_true",
                   help="compare the display images (an EXR encoded as fxgen's PNG of it): "
                        "needed to compare an EXR with a PNG")
    g = p.add_argument_group("statistical test of noisy renders (NAME.variance.exr beside NAME.exr)")
    g.add_argument("--stat", choices=("z", "welch"), default=None,
                   help="z: against a converged reference with its variance image (Mitsuba's "
                        "render tests); welch: two noisy renders, each with its variance image")
    g.add_argument("--significance", type=_positive, default=None, metavar="P",
                   help="family-wise significance before the Sidak correction (default 0.01)")
    g.add_argument("--min-pass", type=_percent, default=None, metavar="PERCENT",
                   help="pass when at least this percentage of tests pass (default 99.75)")
    g.add_argument("--block", type=_positive_int, default=None, metavar="K",
                   help=f"test blocks of KxK pixels (default {DEFAULT_BLOCK}: at stimulus sample "
                        "counts a single pixel's mean is too noisy for any test to see even a "
                        "global 25 %% shift; 1 is Mitsuba's per-pixel test)")
    g.add_argument("--spp", type=_positive, default=None,
                   help="the test's samples per pixel (default: from its headers)")
    g.add_argument("--ref-spp", type=_positive, default=None,
                   help="the reference's samples per pixel, for welch (default: its headers)")
    g = p.add_argument_group("two folders")
    g.add_argument("--kind", choices=("exr", "png"), default="exr",
                   help="which file of each image to compare (default exr)")
    g.add_argument("--match", choices=("id", "label"), default="id",
                   help="pair images by id (default) or by label (after a preset changed ids)")
    g.add_argument("--missing", choices=("fail", "warn", "ignore"), default="fail",
                   help="an image of REF missing from TEST counts as this (default fail)")
    g.add_argument("--extra", choices=("fail", "warn", "ignore"), default="warn",
                   help="an image of TEST not in REF counts as this (default warn)")
    g = p.add_argument_group("output")
    g.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write error maps, the display images, report.html, diff.json, diff.csv")
    g.add_argument("--diff-scale", type=_positive, default=None, metavar="X",
                   help="scale of the absolute-difference map (default: the largest error is white)")
    g.add_argument("--json", action="store_true", help="print the results as JSON (not text)")
    g.add_argument("--csv", type=Path, default=None, metavar="FILE", help="write one row per image")
    g.add_argument("-q", "--quiet", action="store_true", help="print only the verdict")


# -- running -------------------------------------------------------------------------------------


def run(args) -> int:
    """``fxgen diff``: compare, print, write; the exit code (the module's table). Errors are one
    line on stderr (and, with ``--json``, a JSON object on stdout)."""
    from fxgen.errors import FxgenError, InputError
    from render.compare import ImageMismatch

    try:
        return _run(args)
    except ImageMismatch as err:
        return _fail(args, str(err), EXIT_SIZE)
    except InputError as err:
        return _fail(args, str(err), EXIT_FILE)
    except FxgenError as err:
        return _fail(args, str(err), EXIT_FILE)
    except Exception as err:
        log.info("fxgen diff failed", exc_info=True)
        return _fail(args, f"an error of fxgen's own ({type(err).__name__}: {err}); run with "
                           "-v for the traceback", EXIT_FILE)


def _console(stderr: bool = False):
    from cli.main import console

    return console(stderr=stderr)


def _fail(args, message: str, code: int) -> int:
    from rich.markup import escape

    _console(stderr=True).print(f"[bold red]error:[/] {escape(message)}", markup=True)
    if getattr(args, "json", False):
        print(json.dumps({"status": "error", "exit_code": code, "error": message}))
    return code


@dataclass
class _Options:
    """Everything the options say, checked, for every pair."""

    compare: dict
    stat: dict | None
    mask: Path | None
    mask_channel: str | None
    mask_mode: str


def _options(args) -> _Options:
    from fxgen.errors import InputError
    from render.compare import MIN_PASS_FRACTION, SIGNIFICANCE, Thresholds, Viewing

    default = math.inf if args.stat else 1e-6
    try:
        thresholds = Thresholds(
            fail=default if args.fail is None else args.fail, failrelative=args.failrelative,
            failpercent=args.failpercent, hardfail=args.hardfail, allowfailures=args.allowfailures,
            warn=default if args.warn is None else args.warn, warnrelative=args.warnrelative,
            warnpercent=args.warnpercent, hardwarn=args.hardwarn, flip_fail=args.flip_fail,
            flip_warn=args.flip_warn, flip_stat=args.flip_stat.replace("-", "_"))
    except InputError as err:
        raise InputError(f"--{err}") from None
    try:
        if args.viewing is not None:
            d, px, m = args.viewing
            viewing = Viewing(distance_m=d, width_px=px, width_m=m)
        else:
            viewing = Viewing(ppd=args.ppd)
    except InputError as err:
        option = "--viewing" if args.viewing is not None else "--ppd"
        raise InputError(f"{option}: {err}") from None
    if args.no_perceptual and (args.flip_fail is not None or args.flip_warn is not None):
        raise InputError("--flip-fail / --flip-warn need FLIP: drop --no-perceptual")
    if (args.significance is not None or args.min_pass is not None or args.block is not None
            or args.ref_spp is not None) and not args.stat:
        raise InputError("--significance, --min-pass, --block and --ref-spp set the statistical "
                         "test: add --stat z or --stat welch")
    if args.spp is not None and not args.stat:
        raise InputError("--spp is the test's samples per pixel for --stat: add --stat z or welch")
    if args.significance is not None and not args.significance < 0.5:
        raise InputError(f"--significance {args.significance:g}: expected a level below 0.5, "
                         "e.g. 0.01")
    if args.stat == "z" and args.ref_spp is not None:
        raise InputError("--ref-spp is for --stat welch (the z-test uses the test's samples only)")
    stat = None
    if args.stat:
        stat = {"method": args.stat, "spp": args.spp, "ref_spp": args.ref_spp,
                "significance": SIGNIFICANCE if args.significance is None else args.significance,
                "min_pass_fraction": (MIN_PASS_FRACTION if args.min_pass is None
                                      else args.min_pass / 100.0),
                "block": DEFAULT_BLOCK if args.block is None else args.block}
    compare = {"thresholds": thresholds, "viewing": viewing, "channels": args.channels,
               "display": args.display, "flip_mode": args.flip_mode,
               "perceptual": not args.no_perceptual, "mask_mode": args.mask_mode,
               "heatmap": args.out is not None}
    return _Options(compare, stat, args.mask, args.mask_channel, args.mask_mode)


def _check_outputs(args) -> None:
    from fxgen.errors import InputError
    from outputs.results import check_output_folder

    if args.out is not None:
        check_output_folder(args.out, what="--out")
    if args.csv is not None:
        if args.csv.is_dir():
            raise InputError(f"--csv {args.csv}: is a folder (expected a file name)")
        check_output_folder(args.csv.parent if str(args.csv.parent) else Path("."), what="--csv")


def _run(args) -> int:
    from fxgen.errors import InputError

    opts = _options(args)
    ref_dir, test_dir = args.reference.is_dir(), args.test.is_dir()
    if ref_dir != test_dir:
        folder, other = (args.reference, args.test) if ref_dir else (args.test, args.reference)
        raise InputError(f"{folder} is a folder and {other} is not: give two images or two "
                         "folders of stimuli")
    _check_outputs(args)
    if ref_dir:
        return _diff_sets(args, opts)
    return _diff_images(args, opts)


# -- one pair ------------------------------------------------------------------------------------


@dataclass
class _Row:
    """One image of the comparison: its key, files, outcome and numbers."""

    key: str
    status: str  # pass, warn, fail, size, error, missing, extra
    code: int
    image_id: str = ""
    label: str = ""
    reference: str = ""
    test: str = ""
    comparison: object = None
    stat: object = None
    note: str = ""
    files: dict | None = None  # report images, relative to --out
    scale: float | None = None


def _compare_pair(ref_path: Path, test_path: Path, opts: _Options, *, key: str, in_set: bool,
                  stage: Path | None, args) -> _Row:
    """Compare one pair (already known to exist or not), catching what makes only this row
    fail in a set; a single pair's errors propagate."""
    from fxgen.errors import InputError
    from render.compare import (
        ImageMismatch,
        StatResult,
        compare,
        read_image,
        stat_compare,
    )

    row = _Row(key=key, status="pass", code=EXIT_PASS, reference=str(ref_path), test=str(test_path))
    try:
        ref = read_image(ref_path, what="reference")
        test = read_image(test_path, what="test")
        mask, channel, notes = opts.mask, opts.mask_channel, []
        if mask is None and channel is not None:
            if in_set and channel not in ref.channels:
                notes.append(f"no {channel} channel in the reference: compared whole")
                channel = None
            else:
                mask = ref
        c = compare(ref, test, mask=mask, mask_channel=channel, **opts.compare)
        if c.pixels == 0 and not in_set:
            what = (f"--mask {opts.mask}" if opts.mask is not None
                    else f"--mask-channel {channel} of {ref_path}")
            raise InputError(f"{what}: no pixels {opts.mask_mode} it, nothing to compare")
        s: StatResult | None = None
        if opts.stat is not None:
            s = stat_compare(ref, test, channels=opts.compare["channels"], mask=mask,
                             mask_mode=opts.mask_mode, mask_channel=channel, **opts.stat)
    except ImageMismatch as err:
        if not in_set:
            raise
        row.status, row.code, row.note = "size", EXIT_SIZE, str(err)
        return row
    except InputError as err:
        if not in_set:
            raise
        row.status, row.code, row.note = "error", EXIT_FILE, str(err)
        return row
    row.comparison, row.stat = c, s
    worst = max(_STATUS_CODE[c.status], _STATUS_CODE[s.status] if s else EXIT_PASS)
    row.code = worst
    row.status = {EXIT_PASS: "pass", EXIT_WARN: "warn", EXIT_FAIL: "fail"}[worst]
    row.note = "; ".join(list(c.notes) + notes)
    if stage is not None:
        row.files, row.scale = _write_maps(stage, key, ref, test, c, args.diff_scale)
    return row


def _diff_images(args, opts: _Options) -> int:
    from fxgen.fileio import staged_dir

    key = _slug(args.test.stem)
    with (staged_dir(args.out) if args.out else nullcontext(None)) as stage:
        row = _compare_pair(args.reference, args.test, opts, key=key, in_set=False,
                            stage=stage, args=args)
        doc = {"mode": "images", **_row_doc(row)}
        if stage is not None:
            _write_report(stage, args, [row], doc, title=f"{args.reference.name} vs {args.test.name}")
    if args.csv:
        _write_csv(args.csv, [row])
    if args.json:
        print(json.dumps(doc, indent=1))
    elif args.quiet:
        print(_VERDICT.get(row.code, "FAILURE"))
    else:
        _print_pair(row, args)
    return row.code


# -- two sets ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SetImage:
    """One image of a stimulus set, from its manifest."""

    image_id: str
    label: str
    exr: Path | None
    png: Path | None


def load_set(folder: Path, *, what: str = "folder") -> tuple[dict[str, SetImage], str]:
    """The images of a stimulus set by id, and what the folder is, from its manifests.

    A study folder (``manifest.json``: every image once, files under ``stimuli/``), or an
    ``fxgen render`` output folder (``<name>_<stimulus id>.json``, one per stimulus rendered
    there: their images together, each id once).

    Raises
    ------
    InputError
        No manifest, or one that cannot be read.
    """
    from fxgen.errors import InputError

    folder = Path(folder)
    study = folder / "manifest.json"
    sources: list[tuple[Path, Path]] = []
    kind = ""
    if study.is_file():
        data = _read_manifest(study)
        if isinstance(data.get("images"), list):
            sources, kind = [(study, folder / "stimuli")], f"study {data.get('study', '?')!s}"
    if not sources:
        for path in sorted(folder.glob("*.json")):
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if isinstance(data, dict) and "stimulus_id" in data and isinstance(data.get("images"), list):
                sources.append((path, folder))
        kind = f"{len(sources)} stimulus manifest(s)"
    if not sources:
        raise InputError(f"{what} {folder}: no fxgen manifest (a study's manifest.json, or the "
                         "<name>_<stimulus id>.json that fxgen render writes)")
    images: dict[str, SetImage] = {}
    for manifest, base in sources:
        data = _read_manifest(manifest)
        for i, row in enumerate(data["images"]):
            try:
                image_id = str(row["image_id"])
                exr, png = row.get("exr"), row.get("png")
            except (KeyError, TypeError, AttributeError):
                raise InputError(f"{manifest}: images[{i}] has no image_id") from None
            label = str(row.get("label") or image_id)
            images.setdefault(image_id, SetImage(image_id, label, base / exr if exr else None,
                                                 base / png if png else None))
    return images, kind


def _read_manifest(path: Path) -> dict:
    from fxgen.errors import InputError

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise InputError(f"{path}: cannot be read ({err.strerror})") from None
    except ValueError as err:
        raise InputError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object (an fxgen manifest)")
    return data


def _by_key(images: dict, match: str, folder: Path) -> dict:
    from fxgen.errors import InputError

    if match == "id":
        return dict(images)
    out: dict = {}
    for im in images.values():
        if im.label in out:
            raise InputError(f"--match label: {folder} has two images labelled {im.label!r} "
                             f"({out[im.label].image_id} and {im.image_id}); pair by id")
        out[im.label] = im
    return out


def _diff_sets(args, opts: _Options) -> int:
    from fxgen.fileio import staged_dir

    ref_images, ref_kind = load_set(args.reference, what="REF")
    test_images, test_kind = load_set(args.test, what="TEST")
    ref, test = (_by_key(ref_images, args.match, args.reference),
                 _by_key(test_images, args.match, args.test))
    common = [k for k in ref if k in test]
    missing = [k for k in ref if k not in test]
    extra = [k for k in test if k not in ref]
    rows: list[_Row] = []
    with (staged_dir(args.out) if args.out else nullcontext(None)) as stage:
        for k in common:
            r, t = ref[k], test[k]
            rp, tp = (r.exr, t.exr) if args.kind == "exr" else (r.png, t.png)
            info = {"image_id": r.image_id, "label": r.label}
            if rp is None or tp is None:
                rows.append(_Row(key=k, status="error", code=EXIT_FILE, **info,
                                 note=f"the manifest lists no {args.kind} file for it"))
                continue
            row = _compare_pair(rp, tp, opts, key=_slug(k), in_set=True, stage=stage, args=args)
            row.image_id, row.label = info["image_id"], info["label"]
            rows.append(row)
        for k in missing:
            rows.append(_Row(key=k, status="missing", code=_POLICY_CODE[args.missing],
                             image_id=ref[k].image_id, label=ref[k].label,
                             reference=str(getattr(ref[k], args.kind) or ""),
                             note="in REF, not in TEST"))
        for k in extra:
            rows.append(_Row(key=k, status="extra", code=_POLICY_CODE[args.extra],
                             image_id=test[k].image_id, label=test[k].label,
                             test=str(getattr(test[k], args.kind) or ""),
                             note="in TEST, not in REF"))
        code = max((r.code for r in rows), default=EXIT_PASS)
        counts = {s: sum(r.status == s for r in rows)
                  for s in ("pass", "warn", "fail", "size", "error", "missing", "extra")}
        relabelled = ({ref[k].label for k in missing} & {test[k].label for k in extra}
                      if args.match == "id" else set())
        hint = (f"{len(relabelled)} missing and extra images share labels (new ids for the same "
                "stimuli, after a change of settings?): pair them by label with --match label"
                if relabelled else "")
        doc = {"mode": "sets", "reference": str(args.reference), "test": str(args.test),
               "reference_holds": ref_kind, "test_holds": test_kind, "match": args.match,
               "kind": args.kind, "status": _status_word(code), "exit_code": code,
               "summary": {"compared": len(common), **counts}, "hint": hint,
               "missing": missing, "extra": extra,
               "images": [{"key": r.key, "image_id": r.image_id, "label": r.label,
                           **_row_doc(r)} for r in rows]}
        if stage is not None:
            for r in rows:
                if r.status in ("missing", "extra") and (r.reference or r.test):
                    r.files = _write_single(stage, r)
            _write_report(stage, args, rows, doc,
                          title=f"{args.reference.name} vs {args.test.name}")
    if args.csv:
        _write_csv(args.csv, rows)
    if args.json:
        print(json.dumps(doc, indent=1))
    elif args.quiet:
        print(_VERDICT.get(code, "FAILURE"))
    else:
        _print_set(rows, doc, args)
    return code


def _status_word(code: int) -> str:
    return {EXIT_PASS: "pass", EXIT_WARN: "warn", EXIT_FAIL: "fail", EXIT_SIZE: "size"}.get(
        code, "error")


# -- records: JSON, CSV --------------------------------------------------------------------------


def _row_doc(row: _Row) -> dict:
    return {"status": row.status, "exit_code": row.code, "reference": row.reference,
            "test": row.test, "note": row.note,
            "comparison": row.comparison.to_dict() if row.comparison is not None else None,
            "stat": row.stat.to_dict() if row.stat is not None else None,
            "files": row.files}


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    return v


def _csv_row(row: _Row) -> dict:
    out = dict.fromkeys(COLUMNS, "")
    out.update(key=row.key, image_id=row.image_id, label=row.label, status=row.status,
               exit_code=row.code, reference=row.reference, test=row.test, note=row.note)
    c = row.comparison
    if c is not None:
        for name in ("width", "height", "pixels", "mask", "mean_error", "rms_error", "psnr",
                     "max_error", "max_channel", "warn_count", "warn_percent", "fail_count",
                     "fail_percent", "nonfinite", "flip_mode", "flip_mean",
                     "flip_weighted_median", "flip_max", "ssim", "de2000_mean", "de2000_p95",
                     "de2000_max"):
            out[name] = _csv_value(getattr(c, name))
        out["channels"] = ",".join(c.channels)
        if c.max_pixel is not None:
            out["max_x"], out["max_y"] = c.max_pixel
        if c.flip_mode is not None:
            out["flip_ppd"] = _csv_value(c.viewing.ppd)
    s = row.stat
    if s is not None:
        out.update(stat_method=s.method, stat_status=s.status, stat_tests=s.tests,
                   stat_failed=s.failed, stat_failed_fraction=_csv_value(s.failed_fraction),
                   stat_alpha=_csv_value(s.alpha))
    return out


def _write_csv(path: Path, rows: list[_Row]) -> None:
    from outputs.results import csv_text, write_text

    write_text(path, csv_text([_csv_row(r) for r in rows]))


# -- text ----------------------------------------------------------------------------------------


def _g(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    return f"{x:g}"


def _pair_lines(row: _Row) -> list[str]:
    """idiff's report, then FLIP, SSIM, CIEDE2000, the statistical test and notes."""
    c, s = row.comparison, row.stat
    t = c.thresholds
    lines = [f'Comparing "{row.reference}" and "{row.test}"']
    where = f", {c.mask_mode} mask {c.mask}" if c.mask else ""
    lines.append(f"  {c.width} x {c.height}, channels {', '.join(c.channels)}: {c.pixels} pixels "
                 f"compared{where}")
    lines += [f"  Mean error = {_g(c.mean_error)}", f"  RMS error = {_g(c.rms_error)}",
              f"  Peak SNR = {_g(c.psnr)}"]
    line = f"  Max error  = {_g(c.max_error)}"
    if c.max_pixel is not None:
        a, b = c.max_values
        line += (f" @ ({c.max_pixel[0]}, {c.max_pixel[1]}, {c.max_channel})  values are "
                 f"{', '.join(map(_g, a))} vs {', '.join(map(_g, b))}")
    lines.append(line)
    lines.append(f"  {c.warn_count} pixels ({c.warn_percent:1.3g}%) over {_g(t.warn)} (warn)")
    lines.append(f"  {c.fail_count} pixels ({c.fail_percent:1.3g}%) over {_g(t.fail)} (fail)")
    if c.nonfinite:
        lines.append(f"  {c.nonfinite} values NaN or infinite in one image only")
    if c.flip_mode is not None:
        at = f" @ ({c.flip_max_pixel[0]}, {c.flip_max_pixel[1]})" if c.flip_max_pixel else ""
        lines.append(f"  FLIP ({c.flip_mode.upper()}, {c.viewing.describe()}): mean "
                     f"{c.flip_mean:.4g}, weighted median {c.flip_weighted_median:.4g}, max "
                     f"{c.flip_max:.4g}{at}")
    if c.ssim is not None:
        lines.append(f"  SSIM = {c.ssim:.6g}")
    if c.de2000_mean is not None:
        lines.append(f"  CIEDE2000: mean {c.de2000_mean:.4g}, 95th percentile "
                     f"{c.de2000_p95:.4g}, max {c.de2000_max:.4g}")
    if s is not None:
        name = "z-test" if s.method == "z-test" else "Welch's t-test"
        block = f" {s.block}x{s.block}-pixel blocks," if s.block > 1 else ""
        lines.append(f"  {name}:{block} {s.failed} of {s.tests} tests fail "
                     f"({100 * s.failed_fraction:.3g}%; alpha {s.alpha:.3g} after Sidak over "
                     f"{s.corrected_over}; pass needs {100 * s.min_pass_fraction:g}%): "
                     f"{s.status.upper()}")
        if s.bbox is not None:
            lines.append(f"    failing within x {s.bbox[0]}-{s.bbox[2]}, y {s.bbox[1]}-{s.bbox[3]}; "
                         "worst: " + ", ".join(f"({w.x}, {w.y}, {w.channel}) p={w.p:.2g}"
                                              for w in s.worst[:3]))
    for reason in c.reasons:
        lines.append(f"  because {reason}")
    if row.note:
        lines.append(f"  note: {row.note}")
    return lines


def _print_pair(row: _Row, args) -> None:
    con = _console()
    for line in _pair_lines(row):
        con.print(line, markup=False)
    if args.out:
        con.print(f"  report: {args.out / 'report.html'}", markup=False)
    con.print(_VERDICT.get(row.code, "FAILURE"), markup=False)


def _print_set(rows: list[_Row], doc: dict, args) -> None:
    from rich.table import Table

    con = _console()
    table = Table(title=f"{doc['reference']} ({doc['reference_holds']}) vs {doc['test']} "
                        f"({doc['test_holds']})")
    for col in ("image", "id", "status", "max error", "fail %", "FLIP", "SSIM", "ΔE00"):
        table.add_column(col, overflow="fold")
    for r in rows:
        c = r.comparison
        short = r.image_id[:8]
        if c is None:
            table.add_row(r.label or r.key, short, r.status, "-", "-", "-", "-", "-")
            continue
        at = f" ({c.max_pixel[0]},{c.max_pixel[1]},{c.max_channel})" if c.max_pixel else ""
        status = r.status + (f" ({r.stat.method} {r.stat.status})" if r.stat is not None else "")
        table.add_row(r.label or r.key, short, status, f"{_g(c.max_error)}{at}",
                      f"{c.fail_percent:1.3g}", _g(c.flip_mean), _g(c.ssim), _g(c.de2000_mean))
    con.print(table)
    for r in rows:
        if r.note and r.status not in ("missing", "extra"):
            con.print(f"{r.label or r.key}: {r.note}", markup=False)
    sm = doc["summary"]
    con.print(f"{sm['compared']} images compared: {sm['pass']} pass, {sm['warn']} warn, "
              f"{sm['fail']} fail, {sm['size']} of another size, {sm['error']} unreadable; "
              f"{sm['missing']} missing from TEST, {sm['extra']} only in TEST", markup=False)
    if doc["hint"]:
        con.print(doc["hint"], markup=False)
    if args.out:
        con.print(f"report: {args.out / 'report.html'}", markup=False)
    con.print(_VERDICT.get(doc["exit_code"], "FAILURE"), markup=False)


# -- files: error maps and the report ----------------------------------------------------------------


def _slug(text: str) -> str:
    out = "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in str(text))
    return out.strip("._") or "image"


def _codes(x):
    import numpy as np

    return np.rint(np.clip(np.nan_to_num(x), 0.0, 1.0) * 255).astype(np.uint8)


def _dim_outside(rgb, selection):
    """Pixels outside the compared region, darkened and tinted blue, so the mask shows."""
    import numpy as np

    if selection is None or selection.all():
        return rgb
    out = rgb.copy()
    out[~selection] = out[~selection] * 0.25 + np.array([0.0, 0.0, 0.2])
    return out


def _absdiff_rgb(c, scale: float | None):
    """(h, w, 3) in [0, 1]: the absolute difference times ``scale`` (default: 1 / the largest
    finite error), per R, G, B where those were compared, else the largest over the channels
    in grey; a NaN or infinity in one image only in magenta."""
    import numpy as np

    d = c.abs_diff
    if all(ch in c.channels for ch in ("R", "G", "B")):
        d = d[..., [c.channels.index(ch) for ch in ("R", "G", "B")]]
    else:
        d = np.repeat(d.max(axis=-1, keepdims=True), 3, axis=-1)
    finite = np.isfinite(d)
    dd = np.where(finite, d, 0.0)
    sel = c.selection if c.selection is not None else np.ones(d.shape[:2], bool)
    top = float(dd[sel].max()) if sel.any() and dd.size else 0.0
    if scale is None:
        scale = 1.0 / top if top > 0 else 1.0
    rgb = np.clip(dd * scale, 0.0, 1.0)
    rgb[~finite.all(axis=-1)] = (1.0, 0.0, 1.0)
    return _dim_outside(rgb, c.selection), scale


def _write_maps(stage: Path, key: str, ref, test, c, scale):
    """Write a pair's report images into the staging folder; their paths relative to it."""
    from fxgen.errors import InputError
    from outputs.images import write_encoded_png
    from render.compare import display_image

    files = {}
    for tag, img in (("ref", ref), ("test", test)):
        try:
            rgb = display_image(img).pixels
        except InputError:  # an image without colour channels has no picture
            continue
        files[tag] = f"images/{key}.{tag}.png"
        write_encoded_png(stage / files[tag], _codes(rgb))
    diff, used = _absdiff_rgb(c, scale)
    files["absdiff"] = f"images/{key}.absdiff.png"
    write_encoded_png(stage / files["absdiff"], _codes(diff))
    if c.flip_heatmap is not None:
        files["flip"] = f"images/{key}.flip.png"
        write_encoded_png(stage / files["flip"], _codes(_dim_outside(c.flip_heatmap.astype(float),
                                                                     c.selection)))
    return files, used


def _write_single(stage: Path, row: _Row) -> dict | None:
    """A missing or extra image's display picture for the report (if it can be read)."""
    from fxgen.errors import InputError
    from outputs.images import write_encoded_png
    from render.compare import display_image, read_image

    path, tag = (row.reference, "ref") if row.reference else (row.test, "test")
    try:
        rgb = display_image(read_image(path)).pixels
    except InputError:
        return None
    rel = f"images/{_slug(row.key)}.{tag}.png"
    write_encoded_png(stage / rel, _codes(rgb))
    return {tag: rel}


_BADGE = {"pass": "#2e7d32", "warn": "#f9a825", "fail": "#c62828", "size": "#6a1b9a",
          "error": "#6a1b9a", "missing": "#c62828", "extra": "#f9a825"}


def _write_report(stage: Path, args, rows: list[_Row], doc: dict, *, title: str) -> None:
    from outputs.results import write_json, write_text

    write_text(stage / "report.html", report_html(rows, doc, title=title))
    write_json(stage / "diff.json", doc)
    _write_csv(stage / "diff.csv", rows)


def report_html(rows: list[_Row], doc: dict, *, title: str) -> str:
    """A self-contained HTML page: the verdict and settings, then per image, the worst first, its
    status, numbers and four pictures side by side (reference, test, absolute difference, FLIP
    heat map; pictures by relative path, in ``images/``)."""
    import html

    e = html.escape
    code = doc["exit_code"]
    verdict = _VERDICT.get(code, "FAILURE")
    first = next((r.comparison for r in rows if r.comparison is not None), None)
    settings = []
    if first is not None:
        t = first.thresholds
        settings.append(f"fail {_g(t.fail)} (relative {_g(t.failrelative)}, {_g(t.failpercent)}% "
                        f"allowed, hard {_g(t.hardfail)}, {t.allowfailures} pixels forgiven); "
                        f"warn {_g(t.warn)} (relative {_g(t.warnrelative)}, "
                        f"{_g(t.warnpercent)}% allowed, hard {_g(t.hardwarn)})")
        if t.flip_fail is not None or t.flip_warn is not None:
            settings.append(f"FLIP {t.flip_stat.replace('_', ' ')}: fail over {_g(t.flip_fail)}, "
                            f"warn over {_g(t.flip_warn)}")
        settings.append(f"FLIP viewing condition: {first.viewing.describe()}")
    cards = []
    for r in sorted(rows, key=lambda r: -r.code):  # the worst first, else in manifest order
        c = r.comparison
        badge = (f"<span class='badge' style='background:{_BADGE.get(r.status, '#555')}'>"
                 f"{e(r.status.upper())}</span>")
        name = e(r.label or r.key) + (f" <code>{e(r.image_id)}</code>" if r.image_id else "")
        facts = []
        if c is not None:
            at = (f" @ ({c.max_pixel[0]}, {c.max_pixel[1]}, {e(c.max_channel)})"
                  if c.max_pixel else "")
            facts.append(f"max error {_g(c.max_error)}{at}; mean {_g(c.mean_error)}, RMS "
                         f"{_g(c.rms_error)}, PSNR {_g(c.psnr)}")
            facts.append(f"{c.fail_count} px ({c.fail_percent:1.3g}%) over fail, "
                         f"{c.warn_count} px ({c.warn_percent:1.3g}%) over warn, of {c.pixels}"
                         + (f" ({e(c.mask_mode)} {e(c.mask)})" if c.mask else ""))
            if c.flip_mode is not None:
                facts.append(f"FLIP {c.flip_mode.upper()} mean {c.flip_mean:.4g}, weighted median "
                             f"{c.flip_weighted_median:.4g}, max {c.flip_max:.4g}; SSIM "
                             f"{_g(c.ssim)}; CIEDE2000 mean {_g(c.de2000_mean)}, p95 "
                             f"{_g(c.de2000_p95)}, max {_g(c.de2000_max)}")
            for reason in c.reasons:
                facts.append("because " + e(reason))
        if r.stat is not None:
            s = r.stat
            facts.append(f"{e(s.method)}: {s.failed} of {s.tests} tests fail (alpha {s.alpha:.3g}) "
                         f"&rarr; {e(s.status)}")
        if r.note:
            facts.append(e(r.note))
        pics = []
        files = r.files or {}
        captions = (("ref", "reference"), ("test", "test"),
                    ("absdiff", f"|difference| &times; {r.scale:.3g}" if r.scale else "|difference|"),
                    ("flip", "FLIP (magma)"))
        for tag, caption in captions:
            if tag in files:
                pics.append(f"<figure><img src='{e(files[tag])}' alt='{e(tag)}'>"
                            f"<figcaption>{caption}</figcaption></figure>")
        cards.append(f"<section class='row {e(r.status)}'><h2>{badge} {name}</h2>"
                     f"<div class='pics'>{''.join(pics)}</div>"
                     f"<ul>{''.join(f'<li>{f}</li>' for f in facts)}</ul></section>")
    summary = ""
    if doc.get("mode") == "sets":
        sm = doc["summary"]
        summary = (f"<p>{sm['compared']} compared: {sm['pass']} pass, {sm['warn']} warn, "
                   f"{sm['fail']} fail, {sm['size']} of another size, {sm['error']} unreadable; "
                   f"{sm['missing']} missing from TEST, {sm['extra']} only in TEST.</p>")
        if doc.get("hint"):
            summary += f"<p>{e(doc['hint'])}</p>"
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{e(title)}</title><style>"
        "body{font:14px system-ui,sans-serif;margin:1.5em;background:#fafafa;color:#222}"
        ".badge{color:#fff;padding:2px 10px;border-radius:4px;font-size:13px;"
        "display:inline-block;min-width:5em;text-align:center}"
        ".verdict{font-size:20px}"
        "section.row{background:#fff;border:1px solid #ddd;border-radius:6px;padding:.6em 1em;"
        "margin:0 0 1em 0}"
        "section.row h2{font-size:15px;margin:.2em 0 .5em 0}"
        ".pics{display:flex;gap:8px;flex-wrap:wrap}"
        "figure{margin:0}figure img{width:200px;height:auto;image-rendering:pixelated;"
        "background:#000;display:block}"
        "figcaption{font-size:12px;color:#555}"
        "ul{margin:.5em 0 0 1.2em;padding:0}</style></head><body>"
        f"<h1>{e(title)}</h1>"
        f"<p class='verdict'><span class='badge' style='background:"
        f"{_BADGE.get(_status_word(code), '#555')}'>{verdict}</span> exit code {code}</p>"
        f"<p>reference <code>{e(doc['reference'])}</code>, test <code>{e(doc['test'])}</code></p>"
        + summary + "".join(f"<p>{s}</p>" for s in settings) + "".join(cards)
        + "</body></html>\n")
