"""A study's experiment files: conditions, timelines, ready pages, a codebook (``exports/``).

Every file names images by paths relative to its own folder, so an experiment saved beside it
(a PsychoPy ``.psyexp`` in ``exports/``, or the pages here, opened from disk) finds them::

    exports/
      psychopy_conditions_<list>.csv    a PsychoPy conditions file: a row per trial of the list
      psychopy_movies_<list>.csv        the list's clip trials, for a Movie component (clips)
      jspsych_timeline_<list>.json      jsPsych ``timeline_variables`` and ``preload`` of the list
      experiment_<list>.html            the list, ready to run in jsPsych from disk
      norming_sadness.html              every image once, rated for sadness, 1 to 7
      norming_realism.html              photograph or rendering? (when photographs are given)
      photographs/                      copies of those photographs
      codebook.csv                      every factor's numeric codes and labels
      jspsych/                          jsPsych 8 and its plugins (``outputs/data/jspsych``)
      README.md                         this layout, for whoever opens the folder

Lists: ``all`` holds every image once; ``A`` and ``B`` (the study's ``[design] lists =
"latin"``, the default) are the simple two-list counterbalanced design (:func:`two_lists`):
each has a trial for every pair, showing one of its two images, and no list holds both images
of any pair, so a participant given one list never sees the same face with and without its
tear. Each list's rows are in the design's seeded order (``list_order``, from ``shuffle_seed``),
each trial ``repetitions`` times. The writer takes trial rows that each carry a ``list_name``
and writes one file of each kind per list, so other designs need no other writer.

Columns (in the CSV and JSON files and in the pages' data): ``image_file`` (from the file's
folder), ``list_name``, ``list_order``, each factor's label and code (:data:`FACTORS`, then
the study's ``[[vary]]`` factors, ``<name>`` and ``<name>_code``), with the study's
``[viewing]`` the image's size as shown (``width_deg``, ``height_deg``: degrees of visual angle
at the stated distance; ``width_cm``, ``height_cm``: on the screen, for a PsychoPy Image
component in ``cm`` units), ``image_id`` and ``pair_ids`` (the pairs the trial stands for,
``+``-joined). Codes: ``tear_code`` is 1 with
the tear, 0 without; ``face_code`` is the face's place in the study's ``[factors] faces``
(from 1); the other factors number their levels 1, 2, ... in sorted order (numbers by value);
0 means the factor does not reach the image (``tears`` is ``none`` on a without-tear image;
``time_s`` is empty on an image that is the same at every time, a still face without its
tear, which the pairs of several times share; a ``[[vary]]`` factor reads ``n/a``). The names
avoid ``image``, ``list`` and ``time``: PsychoPy Builder's image component is called ``image``
by default, and a conditions column named like it, or like a Python builtin or module, clashes.

The pages load jsPsych from ``jspsych/`` and have their trials inlined (a page opened from
disk may not fetch a file), preload every image and stop with a message naming those that did
not load, give each participant a new order from a seed recorded in the data, record every
factor in each trial's data and save the data as CSV at the end (the browser's download).
``?autorun=1`` runs a page through by itself (a test; the module's ``_RUNTIME`` says how).
"""

from __future__ import annotations

import hashlib
import html
import json
import logging
import posixpath
import re
import shutil
from importlib import resources
from pathlib import Path
from urllib.parse import quote

from fxgen._version import __version__
from fxgen.errors import InputError
from fxgen.fileio import staged_dir
from fxgen.spec._base import validate
from fxgen.spec.study import NOT_APPLICABLE, Design, Viewing, clip_links, counterbalance
from outputs.results import csv_text, write_text

__all__ = ["EXPORTS_DIR", "FACTORS", "SIZE_COLUMNS", "codebook", "factor_columns", "image_size",
           "image_trials", "jspsych_version", "stimulus_key", "study_trials", "two_lists",
           "viewing_of", "write_exports"]

log = logging.getLogger(__name__)

#: The folder of the experiment files, inside a study folder.
EXPORTS_DIR = "exports"
#: Where the vendored jsPsych goes inside ``exports/`` (and the pages load it from).
JSPSYCH_DIR = "jspsych"
#: The factors of an image: (factor, label column, code column).
FACTORS = (
    ("tear", "tear", "tear_code"),
    ("face", "face_label", "face_code"),
    ("expressions", "expressions", "expressions_code"),
    ("tears", "tears", "tears_code"),
    ("time", "time_s", "time_code"),
)
#: The ``tears`` label of an image without a tear.
NO_TEAR = "none"
#: The one factor of the realism task (:func:`write_exports` with photographs).
SOURCE_FACTOR = ("source", "source", "source_code")
#: What code 0 means, by factor.
ZERO_NOTES = {
    "tear": "without the tear",
    "tears": "no tear (a without-tear image)",
    "time": "the image is the same at every time (a still face without its tear), shared by "
            "pairs at several times; or a clip (its times in clip)",
    "source": "a rendering from this study",
    "vary": "n/a: the factor does not reach the image (a tear's factor on a without-tear "
            "image, or a level this stimulus has not)",
    "clip": "n/a: a still image, not a clip",
}
#: What ``exports/`` held before lists (paths relative to the study folder): removed.
_LEGACY = ("psychopy_conditions.csv", "jspsych_timeline_variables.json")
#: File types a photograph for the realism task may have.
PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".gif", ".bmp")
_LIST_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")
#: An image's size as shown, with the study's ``[viewing]``: column -> what it holds.
SIZE_COLUMNS = {
    "width_deg": "the image's width in degrees of visual angle, 2 atan(w / 2d)",
    "height_deg": "the image's height in degrees of visual angle, 2 atan(h / 2d)",
    "width_cm": "the image's width on the screen in cm (a PsychoPy Image component in 'cm' "
                "units: size [width_cm, height_cm])",
    "height_cm": "the image's height on the screen in cm",
}



# -- trial rows --------------------------------------------------------------------------------


def viewing_of(viewing) -> Viewing | None:
    """A study's ``[viewing]`` (a :class:`~fxgen.spec.study.Viewing`, its table as a dict, or
    None) as a ``Viewing`` or None; a bad table is an :class:`InputError` naming the key."""
    if viewing is None or isinstance(viewing, Viewing):
        return viewing
    return validate(Viewing, viewing, "study", "viewing")


def image_size(row: dict, viewing) -> dict[str, float]:
    """An image's size as shown (:meth:`fxgen.spec.study.Viewing.image_size`: ``width_deg``,
    ``height_deg``, ``width_cm``, ``height_cm``) from its manifest row's ``resolution``
    (``"WxH"`` pixels) and the study's ``[viewing]``."""
    text = str(row.get("resolution", ""))
    match = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", text)
    if not match:
        raise ValueError(f"image {row.get('image_id')!r}: resolution {text!r} is not 'WxH' "
                         "pixels, so its size as shown is unknown")
    return viewing_of(viewing).image_size(int(match[1]), int(match[2]))


def factor_columns(extra=()) -> tuple[tuple[str, str, str], ...]:
    """The factors of the rows: :data:`FACTORS`, then each ``[[vary]]`` factor in ``extra``
    (its name is its label column, ``<name>_code`` its code column)."""
    return FACTORS + tuple((name, name, f"{name}_code") for name in extra)


def image_trials(images: list[dict], pairs: list[dict], *, stimuli: str = "stimuli",
                 factors=(), viewing=None, clips=(), clip_pairs=(),
                 clips_dir: str = "clips") -> list[dict]:
    """Every image once, as a trial row: its path from the study folder (``image``, e.g.
    ``stimuli/<name>.png``), its factor levels, each with its code, with ``viewing`` its size
    as shown (:data:`SIZE_COLUMNS`), its id and the ids of the pairs it belongs to.

    Parameters
    ----------
    images : list of dict
        The manifest's image rows (``image_id``, ``png``, ``tear``, ``time``, ``face``,
        ``face_label``, ``expressions``, ``tears`` and each ``[[vary]]`` factor), each image
        once.
    pairs : list of dict
        The manifest's pair rows (``pair_id``, ``with_image``, ``without_image``, ``time``).
    stimuli : str
        The images' folder, relative to the study folder.
    factors : sequence of str
        The study's ``[[vary]]`` factors (columns of the image rows): a factor an image lacks
        (a tear's factor on a without-tear image) reads ``n/a``, code 0.
    viewing : Viewing or dict, optional
        The study's ``[viewing]``: each row gets the image's size as shown, from its
        ``resolution`` (:func:`image_size`). None: no size columns.
    clips, clip_pairs : list of dict
        The manifest's clip rows and clip pair rows (:func:`outputs.clips.make_clips`): each
        clip video once, as a video trial row (``webm`` and ``movie``, the MP4, from the study
        folder; ``clip_id``; the clip's ``fps``, ``frames``, ``duration_s``), after the image
        rows. With clips every row has ``stimulus_kind`` (``image`` or ``video``) and the
        factor ``clip`` (the clip's name; ``n/a``, code 0, on an image), and a pair of a clip's
        frame (a pair row with a ``clip``) is no trial: its images are left out unless a still
        pair has them too.
    """
    clash = sorted(set(factors) & _COLUMNS)
    if clash:
        raise InputError(f"key 'vary.name': factor {clash[0]!r} is a column of the experiment "
                         "files already; choose another name")
    viewing = viewing_of(viewing)
    pairs = [p for p in pairs if not p.get("clip")]
    if clips:
        factors = ("clip", *factors)
        in_pairs = {p[k] for p in pairs for k in ("with_image", "without_image")}
        images = [im for im in images if im["image_id"] in in_pairs]
    pairs_of: dict[str, list[dict]] = {}
    for p in pairs:
        for key in ("with_image", "without_image"):
            pairs_of.setdefault(p[key], []).append(p)
    rows = []
    for im in images:
        members = pairs_of.get(im["image_id"], [])
        times = {float(p["time"]) for p in members}
        with_tear = im["tear"] == "with"
        # An image the pairs of several times share is the same at each of them: no time.
        time = None if len(times) > 1 else (times.pop() if times else _float(im.get("time")))
        row = {
            "image": posixpath.join(stimuli, im["png"]),
            "tear": "with" if with_tear else "without",
            "face_label": str(im.get("face_label", "")),
            "expressions": str(im.get("expressions") or "neutral"),
            "tears": str(im.get("tears") or NO_TEAR) if with_tear else NO_TEAR,
            "time_s": time,
        }
        for name in factors:
            value = im.get(name)
            row[name] = NOT_APPLICABLE if value is None or value == "" else str(value)
        if viewing is not None:
            row.update(image_size(im, viewing))
        kind = {"stimulus_kind": "image"} if clips else {}
        rows.append({**kind, **row, "image_id": im["image_id"],
                     "pair_ids": "+".join(p["pair_id"] for p in members), "_face": im.get("face")})
    clip_pairs_of: dict[str, list[dict]] = {}
    for cp in clip_pairs:
        for key in ("with_clip", "without_clip"):
            clip_pairs_of.setdefault(cp[key], []).append(cp)
    for c in clips:
        with_tear = c["tear"] == "with"
        row = {"stimulus_kind": "video",
               "webm": posixpath.join(clips_dir, c["webm"]),
               "movie": posixpath.join(clips_dir, c["mp4"]),
               "tear": "with" if with_tear else "without",
               "face_label": str(c.get("face_label", "")),
               "expressions": str(c.get("expressions") or "neutral"),
               "tears": str(c.get("tears") or NO_TEAR) if with_tear else NO_TEAR,
               "time_s": None, "clip": str(c["clip"])}
        for name in factors[1:]:
            value = c.get(name)
            row[name] = NOT_APPLICABLE if value is None or value == "" else str(value)
        if viewing is not None:
            row.update(image_size(c, viewing))
        rows.append({**row, "clip_id": c["clip_id"], "fps": c["fps"], "frames": c["frames"],
                     "duration_s": c["duration_s"],
                     "pair_ids": "+".join(cp["clip_pair_id"]
                                          for cp in clip_pairs_of.get(c["clip_id"], [])),
                     "_face": c.get("face")})
    _add_codes(rows, factors)
    for row in rows:
        del row["_face"]
    return rows


def _float(value) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _add_codes(rows: list[dict], factors) -> None:
    """Put each factor's code beside its label (the rule in the module's docstring)."""
    if all(isinstance(r["_face"], int) and not isinstance(r["_face"], bool) for r in rows):
        face_code = lambda r: r["_face"] + 1  # noqa: E731 (the face's place in the study)
    else:  # rows from elsewhere: the labels in sorted order
        faces = _levels(r["face_label"] for r in rows)
        face_code = lambda r: faces[r["face_label"]]  # noqa: E731
    codes = {"tear": lambda r: 1 if r["tear"] == "with" else 0, "face_label": face_code}
    for col in ("expressions", "tears", "time_s", *factors):
        levels = _levels(r[col] for r in rows)
        codes[col] = lambda r, col=col, levels=levels: levels[r[col]]
    names = {label_col: code_col for _, label_col, code_col in factor_columns(factors)}
    for r in rows:
        ordered = {}
        for name, value in r.items():
            ordered[name] = value
            if name in codes:
                ordered[names[name]] = codes[name](r)
        r.clear()
        r.update(ordered)


#: Labels that get code 0: the factor does not reach the image.
_ZERO_LABELS = frozenset({NO_TEAR, NOT_APPLICABLE, None})


def _levels(values) -> dict:
    """Codes 1, 2, ... for the distinct values in sorted order (numbers by value, before
    text); 0 for those in :data:`_ZERO_LABELS`."""
    values = set(values)
    ordered = sorted(values - _ZERO_LABELS, key=lambda v: (0, _float(v), "") if _float(v) is not
                     None else (1, 0.0, str(v)))
    out = {v: k + 1 for k, v in enumerate(ordered)}
    out.update({v: 0 for v in values & _ZERO_LABELS})
    return out


def stimulus_key(row: dict) -> str:
    """What a trial row shows: its image's id, or its clip's."""
    return row.get("image_id") or row["clip_id"]


def two_lists(trials: list[dict], pairs: list[dict], *, repetitions: int = 1, clips=(),
              clip_pairs=()) -> list[dict]:
    """The simple two-list counterbalanced design: the trial rows of lists ``A`` and ``B``,
    one per pair (``repetitions`` times), each with its ``list_name``, as
    :func:`fxgen.spec.study.counterbalance` assigns them: pairs that share an image are one
    group and the groups alternate, so no list holds both images of any pair. A shared
    without-tear image is a trial of each pair it stands for (``pair_ids`` names the one), so a
    list can show it more than once. Images in no pair are left out.

    Clip pairs (``clip_pairs``, their videos in ``clips``) are pairs too, in one group with
    their stimulus's still pairs and with whatever shares their frames
    (:func:`fxgen.spec.study.design_units`), so no list shows a stimulus with its tear in one
    form and without it in the other. A frame's pair (a pair row with a ``clip``) is none.
    """
    by_id = {stimulus_key(t): t for t in trials}
    pairs = [p for p in pairs if not p.get("clip")]
    units = {p["pair_id"]: (p["with_image"], p["without_image"]) for p in pairs}
    links = []
    clip_by_id = {c["clip_id"]: c for c in clips}
    for cp in clip_pairs:
        units[cp["clip_pair_id"]] = (cp["with_clip"], cp["without_clip"])
        frames = [str(clip_by_id[cp[f"{tag}_clip"]]["frame_images"]).split("+")
                  for tag in ("with", "without")]
        links += clip_links(cp["with_clip"], cp["without_clip"], *frames,
                            [p["with_image"] for p in pairs
                             if p.get("stimulus_id") == cp["stimulus_id"]])
    lists = counterbalance([(pid, w, wo) for pid, (w, wo) in units.items()],
                           Design(lists="latin", repetitions=repetitions), links=links)
    return [{"list_name": name, **by_id[units[pid][0 if tag == "with" else 1]], "pair_ids": pid}
            for name in ("A", "B") for pid, tag in lists[name]]


def study_trials(images: list[dict], pairs: list[dict], *, stimuli: str = "stimuli",
                 design: dict | None = None, factors=(), viewing=None, clips=(),
                 clip_pairs=(), clips_dir: str = "clips") -> list[dict]:
    """The trial rows of a study's lists, each list in its seeded order (``list_order``).

    ``all`` holds every image once; with the study's ``[design]`` ``lists = "latin"`` (the
    default) and pairs, ``A`` and ``B`` follow (:func:`two_lists`). ``design`` (the
    ``[design]`` table as a dict) also gives ``repetitions`` (each trial that often) and
    ``shuffle_seed``: each list's rows are in the order of a SHA-256 hash of (seed, list,
    image, repetition), the same on every machine and Python. ``factors``: the study's
    ``[[vary]]`` factors; ``viewing``: its ``[viewing]``; ``clips``, ``clip_pairs``: its
    videos, a trial each (:func:`image_trials`).
    """
    design = {"lists": None, "repetitions": 1, "shuffle_seed": 0, **(design or {})}
    reps = int(design["repetitions"])
    trials = image_trials(images, pairs, stimuli=stimuli, factors=factors, viewing=viewing,
                          clips=clips, clip_pairs=clip_pairs, clips_dir=clips_dir)
    rows = [{"list_name": "all", **t} for t in trials for _ in range(reps)]
    if design["lists"] != "all" and (any(not p.get("clip") for p in pairs) or clip_pairs):
        try:
            rows += two_lists(trials, pairs, repetitions=reps, clips=clips,
                              clip_pairs=clip_pairs)
        except InputError as err:
            if design["lists"] == "latin":  # asked for: checked before rendering already
                raise
            log.warning("no counterbalanced lists A and B, only 'all': %s", err)
    out = []
    for name in dict.fromkeys(r["list_name"] for r in rows):
        mine = _shuffled([r for r in rows if r["list_name"] == name], design["shuffle_seed"])
        out += [{"list_name": name, "list_order": i + 1,
                 **{k: v for k, v in r.items() if k != "list_name"}} for i, r in enumerate(mine)]
    return out


def _shuffled(rows: list[dict], seed) -> list[dict]:
    """One list's rows in the order of a SHA-256 hash of (seed, list, image, pair ids, which
    repetition): a shuffle that is the same on every machine and Python version."""
    seen: dict[tuple, int] = {}
    keyed = []
    for r in rows:
        what = (r["list_name"], stimulus_key(r), r["pair_ids"])
        seen[what] = seen.get(what, -1) + 1
        key = hashlib.sha256(json.dumps([seed, *what, seen[what]]).encode()).hexdigest()
        keyed.append((key, r))
    return [r for _, r in sorted(keyed, key=lambda kr: kr[0])]


def codebook(trials: list[dict], factors=FACTORS) -> list[dict]:
    """Every factor's codes in the rows: one row per (factor, code), with the label the rows
    give it, the columns they are in, and what code 0 means (``note``)."""
    out = []
    for factor, label_col, code_col in factors:
        seen = {}
        for t in trials:
            if t.get(code_col) is not None:
                seen.setdefault(t[code_col], t.get(label_col))
        for code in sorted(seen):
            label = seen[code]
            out.append({"factor": factor, "label_column": label_col, "code_column": code_col,
                        "code": code, "label": "" if label is None else str(label),
                        "note": ZERO_NOTES.get(factor, ZERO_NOTES["vary"]) if code == 0 else ""})
    return out


# -- writing -----------------------------------------------------------------------------------


def jspsych_version() -> str:
    """The vendored jsPsych's version (``outputs/data/jspsych/VERSIONS.json``)."""
    record = json.loads((_vendored() / "VERSIONS.json").read_text())
    return record["packages"]["jspsych"]["version"]


def _vendored():
    return resources.files("outputs") / "data" / "jspsych"


def write_exports(study_folder, trials: list[dict], *, study: str, description: str = "",
                  factors=(), photographs=(), record=None, viewing=None) -> list[str]:
    """Write ``<study_folder>/exports/`` (the layout in the module's docstring); the names
    written, relative to it.

    Parameters
    ----------
    study_folder : path
        The study folder; the rows' ``image`` paths are relative to it.
    trials : list of dict
        Trial rows (:func:`study_trials`), each with its ``list_name`` (letters, digits,
        ``_`` and ``-``: it names files) and ``image``; the other keys become columns, in the
        order of the first row. One file of each kind per list, in the order first seen.
    study, description : str
        Named in the pages and their data.
    factors : sequence of str
        The study's ``[[vary]]`` factors: in the codebook beside :data:`FACTORS`.
    photographs : sequence of paths
        Photographs for the realism task (``norming_realism.html``): each is copied into
        ``exports/photographs/`` and shown among every rendered image. None: no such page.
    record : path, optional
        Where to keep the names of the files written (JSON), so that the next run removes
        those it does not write again, and no others (a study folder's ``.fxgen/exports.json``).
    viewing : Viewing or dict, optional
        The study's ``[viewing]`` (the rows carry the sizes it gives, :func:`study_trials`):
        in each timeline file, and the size columns in the codebook with the stated distance.

    The files are written into a staging folder and moved into place together; the files an
    earlier run recorded and this one did not write are removed (and the two files of the
    layout before lists), no others.
    """
    folder = Path(study_folder) / EXPORTS_DIR
    viewing = viewing_of(viewing)
    stated = {} if viewing is None else {"viewing": viewing.model_dump(mode="json",
                                                                        exclude_none=True)}
    lists: dict[str, list[dict]] = {}
    for t in trials:
        name = str(t.get("list_name", ""))
        if not _LIST_NAME.fullmatch(name):
            raise ValueError(f"list name {name!r}: use letters, digits, '_' and '-' (it names "
                             "files)")
        lists.setdefault(name, []).append(t)
    photos = [Path(p) for p in photographs or ()]
    for p in photos:
        if not p.is_file() or p.suffix.lower() not in PHOTO_SUFFIXES:
            raise InputError(f"photograph {p}: expected an image file "
                             f"({', '.join(PHOTO_SUFFIXES)})")
    # The norming tasks show every image once, whatever list it is in.
    seen: dict[str, dict] = {}
    for t in trials:
        seen.setdefault(stimulus_key(t), {k: v for k, v in t.items()
                                          if k not in ("list_name", "list_order")})
    distinct = list(seen.values())
    written: list[str] = []

    def put(stage: Path, name: str, text: str) -> None:
        write_text(stage / name, text)
        written.append(name)

    old = _previous(record)
    with staged_dir(folder) as stage:
        for name, rows in lists.items():
            files = _files(rows, EXPORTS_DIR)
            stills = [f for f in files if "image_file" in f]
            movies = [f for f in files if "image_file" not in f]
            if stills or not movies:
                put(stage, f"psychopy_conditions_{name}.csv", csv_text(stills))
            if movies:  # a Movie component's conditions: movie_file (MP4) per trial
                put(stage, f"psychopy_movies_{name}.csv", csv_text(
                    [{"movie_file": f["movie_file"], **{k: v for k, v in f.items()
                                                        if k not in ("movie_file", "webm_file")}}
                     for f in movies]))
            put(stage, f"jspsych_timeline_{name}.json", _json_text({
                "study": study, "list_name": name, **stated,
                "timeline_variables": [{"stimulus": _stimulus_url(f), **f} for f in files],
                "preload": sorted({_url(f["image_file"]) for f in stills}),
                **({"videos": sorted({_url(f[k]) for f in movies
                                      for k in ("webm_file", "movie_file")})} if movies else {})}))
            put(stage, f"experiment_{name}.html", _page(
                study, description, f"experiment_{name}", "keyboard", files, list_name=name))
        book = codebook(trials, factor_columns(factors))
        if viewing is not None:
            book += _size_codebook(viewing)
        if distinct:
            put(stage, "norming_sadness.html", _page(
                study, description, "norming_sadness", "rating", _files(distinct, EXPORTS_DIR)))
        if photos:
            realism = [{**f, "source": "render", "source_code": 0}
                       for f in _files(distinct, EXPORTS_DIR)]
            for k, p in enumerate(photos):
                name = f"photographs/{k + 1:03d}_{re.sub(r'[^A-Za-z0-9_.+=-]+', '-', p.name)}"
                (stage / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(p, stage / name)
                written.append(name)
                realism.append({"image_file": name, "source": "photograph", "source_code": 1,
                                "photograph": p.name})
            put(stage, "norming_realism.html", _page(
                study, description, "norming_realism", "choice", realism))
            book += codebook(realism, (SOURCE_FACTOR,))
        put(stage, "codebook.csv", csv_text(book))
        put(stage, "README.md", _readme(study, lists, photos, viewing))
        vendored = _vendored()
        for entry in sorted(vendored.iterdir(), key=lambda e: e.name):
            if entry.is_file():
                name = f"{JSPSYCH_DIR}/{entry.name}"
                (stage / JSPSYCH_DIR).mkdir(exist_ok=True)
                (stage / name).write_bytes(entry.read_bytes())
                written.append(name)
    _prune(folder, old, set(written))
    if record is not None:
        write_text(record, _json_text({"files": sorted(written)}))
    return written


def _size_codebook(viewing: Viewing) -> list[dict]:
    """The codebook's rows for the size columns (:data:`SIZE_COLUMNS`): no codes, a note
    stating the viewing condition."""
    return [{"factor": column, "label_column": column, "code_column": "", "code": "",
             "label": "", "note": f"{what}; {viewing.describe()}"}
            for column, what in SIZE_COLUMNS.items()]


def _files(rows: list[dict], where: str) -> list[dict]:
    """Rows as a file in ``where`` (relative to the study folder) names them: ``image``
    becomes ``image_file`` (a video's ``webm`` and ``movie``, ``webm_file`` and
    ``movie_file``), relative to ``where``, first."""
    out = []
    paths = {"image": "image_file", "webm": "webm_file", "movie": "movie_file"}
    for r in rows:
        row = {new: posixpath.relpath(r[old], where) for old, new in paths.items() if old in r}
        row.update((k, v) for k, v in r.items() if k not in paths)
        out.append(row)
    return out


def _stimulus_url(row: dict):
    """A timeline variable's ``stimulus``: an image's URL, or a video's sources (WebM first:
    the browser plays the first it can)."""
    if "image_file" in row:
        return _url(row["image_file"])
    return [_url(row["webm_file"]), _url(row["movie_file"])]


def _url(path: str) -> str:
    """A relative path as a URL path (characters a file name may hold, percent-encoded)."""
    return quote(path, safe="/+=@,;:!$'()*")


def _json_text(data) -> str:
    return json.dumps(data, indent=1) + "\n"


def _previous(record) -> set[str]:
    """The files an earlier run wrote (its ``record``), and those of the layout before lists
    (a conditions file and a timeline that named images from the study folder)."""
    try:
        names = set(json.loads(Path(record).read_text())["files"])
    except (OSError, ValueError, KeyError, TypeError):
        names = set()
    return names | set(_LEGACY)


def _prune(folder: Path, old: set[str], keep: set[str]) -> None:
    """Remove the files of ``old`` that are not in ``keep``, and folders left empty by that;
    files fxgen did not write (an experiment saved beside its files) stay."""
    for name in sorted(old - keep):
        path = folder / name
        if ".." in Path(name).parts or not path.is_file():
            continue
        path.unlink()
        for parent in path.parents:
            if parent == folder or any(parent.iterdir()):
                break
            parent.rmdir()


# -- pages -------------------------------------------------------------------------------------

#: What each kind of page asks, shows and records (the ``SETTINGS`` block of the page, which a
#: researcher may edit in place).
TASKS = {
    "keyboard": {
        "title": "experiment",
        "instructions": "<p>You will see a series of faces, one at a time, each after a cross "
                        "in the middle of the screen.</p><p>For each face, press <b>J</b> if the "
                        "person looks sad and <b>F</b> if not. Answer as quickly and as "
                        "accurately as you can.</p>",
        "prompt": "<p>F: not sad &nbsp; &middot; &nbsp; J: sad</p>",
        "keys": {"f": "not sad", "j": "sad"},
        "response_column": "judgement",
    },
    "rating": {
        "title": "sadness norming",
        "instructions": "<p>You will see a series of faces, one at a time.</p><p>Rate how sad "
                        "each face looks, from 1 (not at all sad) to 7 (very sad), by clicking "
                        "a number. There are no right or wrong answers.</p>",
        "prompt": "<p>How sad is this face?<br>1 = not at all sad, 7 = very sad</p>",
        "buttons": ["1", "2", "3", "4", "5", "6", "7"],
        "response_column": "sadness",
        "numeric": True,
    },
    "choice": {
        "title": "realism norming",
        "instructions": "<p>You will see a series of pictures of faces, one at a time. Some are "
                        "photographs of real people, some are computer renderings.</p><p>For "
                        "each, click whether you think it is a photograph or a rendering.</p>",
        "prompt": "<p>Is this a photograph or a computer rendering?</p>",
        "buttons": ["photograph", "rendering"],
        "response_column": "judged_source",
        "numeric": False,
    },
}
#: Settings every page shares.
COMMON_SETTINGS = {
    "fixation_ms": 500,
    "stimulus_duration_ms": None,
    "trial_duration_ms": None,
    "image_height_px": None,
    "video_height_px": None,
    "randomize": True,
    "background": "#767676",
    "max_load_time_ms": 120000,
    "autorun_ms": 50,
    "end_message": "<p>Thank you! That is the end.</p>",
}

#: Columns of the experiment files and the pages' data besides the factors' (a ``[[vary]]``
#: factor of one of these names is refused): the rows', jsPsych's and the pages' own.
_COLUMNS = frozenset(
    {"image", "image_file", "list_name", "list_order", "image_id", "pair_ids", "stimulus",
     "source", "source_code", "photograph"}
    | set(SIZE_COLUMNS)
    | {c for f in FACTORS for c in f[1:]}
    | {"trial_type", "trial_index", "time_elapsed", "plugin_version", "rt", "response",
       "rt_key_duration", "success", "timeout", "failed_images", "failed_audio",
       "failed_video"}
    | {"phase", "trial_number", "study", "page", "participant", "order_seed", "fxgen_version",
       "jspsych_version", "started", "image_natural_width", "image_natural_height"}
    | {"stimulus_kind", "webm_file", "movie_file", "clip_id", "fps", "frames", "duration_s",
       "video_natural_width", "video_natural_height", "webm", "movie", "clip", "clip_code"}
    | {task["response_column"] for task in TASKS.values()})

#: What a row's ``stimulus_kind`` may be (a row without one is an image).
STIMULUS_KINDS = ("image", "video")
#: The vendored plugins every page loads, and those a page with video rows loads besides.
_SCRIPTS = ("jspsych.js", "plugin-preload.js", "plugin-html-keyboard-response.js",
            "plugin-image-keyboard-response.js", "plugin-image-button-response.js")
_VIDEO_SCRIPTS = ("plugin-video-keyboard-response.js", "plugin-video-button-response.js")


def _script_json(data, indent=None) -> str:
    """JSON that is safe inside a ``<script>`` element: no ``</`` (written ``<\\/``, which
    JSON reads as ``</``) and no ``<!--``, so the HTML stays readable where it is edited."""
    text = json.dumps(data, indent=indent, ensure_ascii=False)
    return text.replace("</", "<\\/").replace("<!--", "\\u003c!--")


def _stimulus_kind(row: dict) -> str:
    """A row's kind (``stimulus_kind``; none: an image, or a video where the row has a
    ``webm_file`` and no ``image_file``), checked against the keys it needs."""
    kind = row.get("stimulus_kind") or (
        "video" if "webm_file" in row and "image_file" not in row else "image")
    if kind not in STIMULUS_KINDS:
        raise ValueError(f"stimulus_kind {kind!r}: expected one of {', '.join(STIMULUS_KINDS)}")
    need = ("webm_file", "movie_file") if kind == "video" else ("image_file",)
    lacking = [k for k in need if not row.get(k)]
    if lacking:
        raise ValueError(f"a {kind} row needs {' and '.join(need)} (this one has no "
                         f"{', '.join(lacking)})")
    return kind


def _trial_entry(row: dict) -> dict:
    """A row as the page's trial: its kind, what the plugin shows (an image's URL; a clip's
    WebM and MP4, in that order: the browser plays the first it can) and its data."""
    if _stimulus_kind(row) == "video":
        return {"kind": "video", "stimulus": [_url(row["webm_file"]), _url(row["movie_file"])],
                "data": row}
    return {"kind": "image", "stimulus": _url(row["image_file"]), "data": row}


def _page(study: str, description: str, page: str, task: str, rows: list[dict], *,
          list_name: str | None = None) -> str:
    """A self-contained jsPsych page (from ``exports/``) running ``rows``: the trials inlined,
    the vendored jsPsych loaded from ``jspsych/``. A row is an image (``image_file``) or, with
    ``stimulus_kind`` "video", a clip (``webm_file`` and ``movie_file``, the same clip as VP9
    WebM and H.264 MP4); the page loads the video plugins only when it has clips."""
    settings = {**{k: v for k, v in TASKS[task].items() if k != "title"}, **COMMON_SETTINGS}
    trials = [_trial_entry(r) for r in rows]
    videos = sorted({tuple(t["stimulus"]) for t in trials if t["kind"] == "video"})
    info = {
        "study": study, "page": page, "task": task, "list_name": list_name,
        "fxgen_version": __version__,
        "images": sorted({t["stimulus"] for t in trials if t["kind"] == "image"}),
        "videos": [list(v) for v in videos],
        "trials": trials,
    }
    title = f"{study}: {TASKS[task]['title']}" + (f", list {list_name}" if list_name else "")
    e = html.escape
    scripts = "".join(f"<script src='{JSPSYCH_DIR}/{name}'></script>\n"
                      for name in _SCRIPTS + (_VIDEO_SCRIPTS if videos else ()))
    return (
        "<!doctype html>\n<html lang='en'>\n<head>\n<meta charset='utf-8'>\n"
        f"<title>{e(title)}</title>\n"
        f"<!-- fxgen {e(__version__)}: {e(description)}. Runs from disk: open this file in a "
        "browser. Test run: add ?autorun=1 to the address (answers every trial by itself and "
        "shows the data instead of saving them; &save=1 saves them too). "
        "Other options: ?participant=ID, ?seed=S (the order's seed). -->\n"
        f"<link rel='stylesheet' href='{JSPSYCH_DIR}/jspsych.css'>\n{scripts}"
        f"<style>{_CSS}</style>\n</head>\n<body>\n"
        "<div id='fxgen-status' role='alert' hidden></div>\n"
        "<div id='fxgen-experiment'></div>\n"
        "<!-- SETTINGS: what the page asks and shows; edit here (JSON). instructions, prompt: "
        "HTML; keys (key: answer) or buttons, and the data column the answer goes in "
        "(response_column); fixation_ms: the cross before each image or clip (0: none); "
        "stimulus_duration_ms: how long an image shows (null: until the answer; a clip plays "
        "once, muted, and its last frame stays); trial_duration_ms: the longest a trial waits "
        "(null: no limit); image_height_px (null: the image's own size); video_height_px "
        "(null: the clip's own size); randomize: true, a new order per participant "
        "(order_seed in the data), false, the list's order (list_order); background; "
        "max_load_time_ms: how long loading the images and clips may take; autorun_ms: the "
        "answer's delay in a test run. -->\n"
        "<script type='application/json' id='fxgen-settings'>\n"
        f"{_script_json(settings, indent=1)}\n</script>\n"
        "<script type='application/json' id='fxgen-page'>\n"
        f"{_script_json(info)}\n</script>\n"
        f"<script>\n{_RUNTIME}</script>\n</body>\n</html>\n")


_CSS = """
html, body { margin: 0; height: 100%; }
#fxgen-experiment { height: 100vh; }
#fxgen-status { position: fixed; top: 0; left: 0; right: 0; z-index: 10; padding: 0.5em 1.5em;
  background: #fff3f0; color: #600; border-bottom: 2px solid #a00; font: 15px sans-serif;
  max-height: 45vh; overflow-y: auto; }
.fxgen-fixation { font-size: 60px; font-weight: bold; }
/* A trial's image or clip stands alone in the middle, where the fixation cross was; the prompt
   and the buttons hang below it (in that order), out of the layout. */
.fxgen-trial { position: relative; }
.fxgen-trial .fxgen-prompt, .fxgen-trial #jspsych-image-button-response-btngroup,
.fxgen-trial #jspsych-video-button-response-btngroup {
  position: absolute; left: 50%; transform: translateX(-50%); width: max-content;
  max-width: 90vw; }
.fxgen-trial .fxgen-prompt { top: 100%; }
.fxgen-trial #jspsych-image-button-response-btngroup,
.fxgen-trial #jspsych-video-button-response-btngroup { top: calc(100% + 1em); }
.fxgen-trial:has(.fxgen-prompt) #jspsych-image-button-response-btngroup,
.fxgen-trial:has(.fxgen-prompt) #jspsych-video-button-response-btngroup {
  top: calc(100% + 5.5em); }
#fxgen-data { text-align: left; font-size: 11px; max-width: 95vw; overflow-x: auto; }
"""

# The page's program: read the settings and the trials, check that every image and clip loads
# (stopping with a message naming what did not), run the trials in an order seeded and
# recorded, and save the data as CSV at the end. Images go through jsPsych's preload; clips
# through the page's own check (jsPsych's preload reads videos with XMLHttpRequest, which a
# browser refuses to a page opened from disk, file://): a muted <video> per clip, its WebM and
# MP4 as sources (the browser takes the first it can play), waiting for its first frame or an
# error, a few clips at a time, alongside the preload; the instructions wait for both. A clip
# trial plays muted (a muted clip may autoplay in every browser; fxgen's clips have no sound).
# With ?autorun=1 it answers each trial after autorun_ms (a clip's: once its first frame is
# there) and writes a summary into the title, "done N trials, M images loaded, F failed, B
# blank" (B: trials whose image had no pixels when shown), on a page with clips "done N
# trials, M images loaded, V videos loaded, F failed, B blank" (B counting clips without a
# frame too), and the data into <pre id="fxgen-data"> instead of the download (&save=1: that
# too; a download can stall headless Chromium's virtual time).
_RUNTIME = r"""
"use strict";
(function () {
  const read = (id) => JSON.parse(document.getElementById(id).textContent);
  const S = read("fxgen-settings");
  const PAGE = read("fxgen-page");
  const VIDEOS = PAGE.videos || [];
  const params = new URLSearchParams(window.location.search);
  const AUTORUN = params.get("autorun") === "1";
  const status = document.getElementById("fxgen-status");
  const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({"&": "&amp;", "<": "&lt;",
    ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]));
  document.body.style.background = S.background;

  const jsPsych = initJsPsych({display_element: "fxgen-experiment", on_finish: finish});
  const participant = params.get("participant") || jsPsych.randomization.randomID(8);
  const seed = jsPsych.randomization.setSeed(params.get("seed") || undefined);
  jsPsych.data.addProperties({
    study: PAGE.study, page: PAGE.page, participant: participant, order_seed: seed,
    fxgen_version: PAGE.fxgen_version, jspsych_version: jsPsych.version(),
    started: new Date().toISOString(),
  });

  // Images loaded and failed (their URLs; "timeout" when the preload ran out of time), clips
  // loaded (their sources) and failed (the sources of each).
  const loaded = [], failed = [], clipsLoaded = [], clipsFailed = [];
  const nImages = PAGE.images.length, nVideos = VIDEOS.length;
  let stopped = false;
  const counted = (parts) => parts.filter(Boolean).join(" and ");
  function settle(timedOut) {
    const answered = loaded.length + failed.length + clipsLoaded.length + clipsFailed.length >=
      nImages + nVideos;
    if (stopped || !(timedOut || ((failed.length || clipsFailed.length) && answered))) return;
    stopped = true;
    const missing = failed.filter((f) => f !== "timeout");
    const images = (k) => `${k} of ${nImages} images`;
    const videos = (k) => `${k} of ${nVideos} videos`;
    const notImages = nImages - loaded.length, notVideos = nVideos - clipsLoaded.length;
    const what = timedOut ? `loading stopped after ${S.max_load_time_ms / 1000} s with ` +
      (nVideos ? counted([notImages && images(notImages), notVideos && videos(notVideos)])
       : images(notImages)) + " not loaded"
      : (nVideos ? counted([missing.length && images(missing.length),
                            clipsFailed.length && videos(clipsFailed.length)])
         : images(missing.length)) + " could not be loaded";
    document.title = `failed: ${what}`;
    const items = missing.map((f) => `<li><code>${esc(f)}</code></li>`).concat(clipsFailed.map(
      (clip) => "<li>" + clip.map((f) => `<code>${esc(f)}</code>`).join(", ") + "</li>"));
    status.innerHTML = `<p><b>The experiment cannot run: ${esc(what)}.</b> This page looks for ` +
      `its ${nVideos ? "images and videos" : "images"} at paths relative to itself: keep the ` +
      "study folder whole, with <code>stimuli/</code> beside <code>exports/</code>.</p>" +
      (items.length ? "<ul>" + items.join("") + "</ul>" : "");
    status.hidden = false;
    console.error("fxgen: " + what, missing, clipsFailed);
  }

  // Headless Chromium's virtual time (--virtual-time-budget, as a test runs a page) runs on
  // while a clip loads on the browser's media threads, hundreds of times faster than the
  // clock, and may run out before the clip's first frame: a test run keeps the page's thread
  // busy (a loop of messages) while it waits for a clip, which holds virtual time back.
  let holds = 0;
  const pump = new MessageChannel();
  pump.port1.onmessage = () => { if (holds > 0) pump.port2.postMessage(null); };
  const hold = () => {
    if (!AUTORUN) return () => {};
    if (holds++ === 0) pump.port2.postMessage(null);
    let held = true;
    return () => { if (held) { held = false; holds -= 1; } };
  };

  // The clips' check: a muted, detached <video> per clip, a few at a time, each answered by
  // its first frame (loadeddata, or canplaythrough) or an error (its last source's, after the
  // browser tried every source, or the element's own). The plugins' rule gives the type.
  const videoType = (url) => "video/" + url.split("?")[0].split(".").pop().toLowerCase();
  let clipsDone = nVideos === 0, clipsWaiting = null;
  const wake = () => {
    const waiting = clipsWaiting;
    clipsWaiting = null;
    if (waiting) waiting();
  };
  function checkClips() {
    const queue = VIDEOS.slice();
    let active = 0;
    const timer = setTimeout(() => {
      if (clipsDone) return;
      settle(true);
      wake();
    }, S.max_load_time_ms);
    const next = () => {
      while (active < 4 && queue.length && !stopped) {
        active += 1;
        checkClip(queue.shift(), answered);
      }
    };
    function answered(sources, ok) {
      active -= 1;
      (ok ? clipsLoaded : clipsFailed).push(sources);
      if (clipsLoaded.length + clipsFailed.length === nVideos) {
        clearTimeout(timer);
        clipsDone = true;
      }
      settle(false);
      if (clipsDone) wake();
      next();
    }
    next();
  }
  function checkClip(sources, answered) {
    const video = document.createElement("video");
    video.muted = true;
    video.preload = "auto";
    const release = hold();
    let over = false;
    const end = (ok) => {
      if (over) return;
      over = true;
      release();
      video.removeAttribute("src");
      video.replaceChildren();
      video.load();  // let the decoder go
      answered(sources, ok);
    };
    sources.forEach((src, k) => {
      const source = document.createElement("source");
      source.src = src;
      source.type = videoType(src);
      if (k === sources.length - 1) source.addEventListener("error", () => end(false));
      video.appendChild(source);
    });
    video.addEventListener("loadeddata", () => end(true));
    video.addEventListener("canplaythrough", () => end(true));
    video.addEventListener("error", () => end(false));
    video.load();
  }
  if (nVideos) checkClips();

  const auto = (respond) => AUTORUN ? {on_load: () => setTimeout(respond, S.autorun_ms)} : {};
  function press(key) {
    const target = jsPsych.getDisplayContainerElement();
    for (const type of ["keydown", "keyup"]) {
      target.dispatchEvent(new KeyboardEvent(type, {key: key, bubbles: true}));
    }
  }
  function click(index) {
    const buttons = document.querySelectorAll(
      "#jspsych-image-button-response-btngroup button, " +
      "#jspsych-video-button-response-btngroup button");
    buttons[Math.min(index, buttons.length - 1)].click();
  }

  const loading = `<p>Loading ${nImages} images` + (nVideos ? ` and ${nVideos} videos` : "") +
    "…</p>";
  const timeline = [{
    type: jsPsychPreload, images: PAGE.images, message: loading,
    continue_after_error: false, show_detailed_errors: true, max_load_time: S.max_load_time_ms,
    error_message: "<p>The experiment cannot start: not every image could be loaded.</p>",
    on_success: (file) => { loaded.push(file); settle(false); },
    on_error: (file) => { failed.push(file); settle(file === "timeout"); },
    data: {phase: "preload"},
  }];
  if (nVideos) {  // waits for the clips' check; stays, with a message, when one failed
    timeline.push({
      type: jsPsychHtmlKeyboardResponse, choices: "NO_KEYS", stimulus: loading,
      data: {phase: "video_check"},
      on_load: () => {
        const go = () => {
          if (stopped || clipsFailed.length) {
            jsPsych.getDisplayElement().innerHTML = "<p>The experiment cannot start: not " +
              "every video could be loaded.</p>";
          } else {
            jsPsych.finishTrial({success: true});
          }
        };
        if (clipsDone || stopped) go(); else clipsWaiting = go;
      },
    });
  }
  timeline.push({
    type: jsPsychHtmlKeyboardResponse, choices: [" "], data: {phase: "instructions"},
    stimulus: S.instructions + "<p>Press the space bar to begin.</p>", ...auto(() => press(" ")),
  });
  const rows = S.randomize ? jsPsych.randomization.shuffle(PAGE.trials) : PAGE.trials.slice();
  rows.forEach((row, i) => {
    if (S.fixation_ms > 0) {
      timeline.push({type: jsPsychHtmlKeyboardResponse, choices: "NO_KEYS",
        stimulus: "<div class='fxgen-fixation'>+</div>", trial_duration: S.fixation_ms,
        data: {phase: "fixation"}});
    }
    timeline.push(stimulusTrial(row, i + 1));
  });

  function stimulusTrial(row, order) {
    const keyboard = PAGE.task === "keyboard";
    const choices = keyboard ? Object.keys(S.keys) : S.buttons;
    const answer = () => {
      const pick = Math.floor(Math.random() * choices.length);
      keyboard ? press(choices[pick]) : click(pick);
    };
    const labelled = (data) => {
      const label = data.response === null || data.response === undefined ? null
        : keyboard ? S.keys[data.response] : choices[data.response];
      data[S.response_column] = label !== null && S.numeric ? Number(label) : label;
    };
    const common = {
      stimulus: row.stimulus, choices: choices, ...(keyboard ? {} : {button_layout: "flex"}),
      prompt: S.prompt ? `<div class='fxgen-prompt'>${S.prompt}</div>` : null,
      css_classes: ["fxgen-trial"], trial_duration: S.trial_duration_ms,
      data: {phase: "trial", trial_number: order, ...row.data},
    };
    if (row.kind === "video") return {...common, ...clipTrial(keyboard, answer, labelled)};
    let shown = null;
    const look = () => {
      const img = document.querySelector("#jspsych-image-keyboard-response-stimulus, " +
                                         "#jspsych-image-button-response-stimulus");
      shown = img ? [img.naturalWidth || 0, img.naturalHeight || 0] : [0, 0];
    };
    return {...common,
      type: keyboard ? jsPsychImageKeyboardResponse : jsPsychImageButtonResponse,
      stimulus_height: S.image_height_px, render_on_canvas: false,
      stimulus_duration: S.stimulus_duration_ms,
      on_load: () => {
        look();
        if (AUTORUN) setTimeout(answer, S.autorun_ms);
      },
      on_finish: (data) => {
        data.image_natural_width = shown[0];
        data.image_natural_height = shown[1];
        labelled(data);
      }};
  }

  // A clip's trial: it plays muted, once, from the start, without controls; the answer may
  // come while it plays and ends the trial. The data get the size of the clip's frames as
  // shown (0 when it had no frame).
  function clipTrial(keyboard, answer, labelled) {
    let video = null, shown = [0, 0];
    const look = () => {
      if (video && video.readyState >= 2) shown = [video.videoWidth || 0, video.videoHeight || 0];
    };
    return {
      type: keyboard ? jsPsychVideoKeyboardResponse : jsPsychVideoButtonResponse,
      autoplay: true, controls: false, response_allowed_while_playing: true,
      trial_ends_after_video: false, width: null, height: S.video_height_px,
      on_load: () => {
        video = document.querySelector("#jspsych-video-keyboard-response-stimulus, " +
                                       "#jspsych-video-button-response-stimulus");
        if (!video) return;
        video.muted = true;
        video.addEventListener("loadeddata", look);
        if (!AUTORUN) return;
        let asked = false;
        const release = video.readyState >= 2 ? () => {} : hold();
        const ask = () => {
          if (asked) return;
          asked = true;
          release();
          setTimeout(answer, S.autorun_ms);
        };
        if (video.readyState >= 2) ask();
        video.addEventListener("loadeddata", ask);
        video.addEventListener("error", (e) => {  // the element's, or its last source's
          if (e.target === video || !e.target.nextElementSibling) ask();
        }, true);
        setTimeout(ask, S.max_load_time_ms);
      },
      on_finish: (data) => {
        look();
        data.video_natural_width = shown[0];
        data.video_natural_height = shown[1];
        labelled(data);
      }};
  }

  function finish() {
    const data = jsPsych.data.get();
    const trials = data.filter({phase: "trial"}).count();
    const blank = data.filter({phase: "trial", image_natural_width: 0}).count() +
      data.filter({phase: "trial", video_natural_width: 0}).count();
    const name = `${PAGE.study}_${PAGE.page}_${participant}.csv`;
    let saved = "";
    if (!AUTORUN || params.get("save") === "1") {
      try {
        data.localSave("csv", name);
        saved = `<p>Your responses were saved as <code>${esc(name)}</code> (in your browser's ` +
          "downloads).</p><p><button class='jspsych-btn' id='fxgen-save'>Save again</button></p>";
      } catch (err) {
        saved = `<p>The responses could not be saved (${esc(err)}): please tell the ` +
          "experimenter.</p>";
      }
    }
    const display = jsPsych.getDisplayElement();
    display.innerHTML = S.end_message + saved;
    const again = document.getElementById("fxgen-save");
    if (again) again.onclick = () => data.localSave("csv", name);
    if (AUTORUN) {
      document.title = `done ${trials} trials, ${loaded.length} images loaded, ` +
        (nVideos ? `${clipsLoaded.length} videos loaded, ` : "") +
        `${failed.length + clipsFailed.length} failed, ${blank} blank`;
      const pre = document.createElement("pre");
      pre.id = "fxgen-data";
      pre.textContent = data.csv();
      display.appendChild(pre);
    }
  }

  jsPsych.run(timeline);
})();
"""


def _readme(study: str, lists: dict, photos: list, viewing: Viewing | None = None) -> str:
    """``exports/README.md``: what each file is, for whoever opens the folder."""
    names = ", ".join(f"`{n}` ({len(rows)} trials)" for n, rows in lists.items())
    videos = any("image" not in r for rows in lists.values() for r in rows)
    files = [
        *([("`psychopy_movies_<list>.csv`", "the list's clip trials as a PsychoPy conditions "
            "file for a Movie component: `movie_file` (the MP4; `webm_file`, the WebM, holds "
            "the frames exactly, for FFmpeg-based backends), every factor")] if videos else []),
        ("`psychopy_conditions_<list>.csv`", "a PsychoPy conditions file (a loop's Conditions): "
         "a row per trial, `image_file` and every factor"),
        ("`jspsych_timeline_<list>.json`", "jsPsych `timeline_variables` (`stimulus` is the "
         "image) and the `preload` list"),
        ("`experiment_<list>.html`", "the list, ready to run in jsPsych: open it in a browser, "
         "from disk"),
        ("`norming_sadness.html`", "every image once, rated for sadness from 1 (not at all sad) "
         "to 7 (very sad)"),
        *([("`norming_realism.html`, `photographs/`", "photograph or rendering? The photographs "
            "given, among every image")] if photos else []),
        ("`codebook.csv`", "every factor's numeric codes and labels (factor, its columns, code, "
         "label, what 0 means)"),
        ("`jspsych/`", "jsPsych 8 and its plugins, with their licence (the pages load them "
         "from here)"),
    ]
    table = "\n".join(f"| {name} | {holds} |" for name, holds in files)
    shown = "" if viewing is None else f"""
Sizes: the study states its viewing condition ({viewing.describe()}), so every row has the
image's size as shown: `width_deg`, `height_deg` in degrees of visual angle (2 atan(s / 2d),
for a size s at a distance d) and `width_cm`, `height_cm` on the screen (a PsychoPy Image
component in `cm` units shows it so with size `$[width_cm, height_cm]`).
"""
    clips = "" if not videos else """
Clips: a clip of the study (`clip` is its name; `stimulus_kind` is `video`) is a trial with two
files of the same frames in `../clips/`: `webm_file`, VP9, lossless (the pages play it; its
with- and without-tear videos are identical outside the tear, as the frames are), and
`movie_file`, H.264 MP4 (plays everywhere, compressed). Its frames, as PNGs, are in the folder
of the same name, and every frame is an image of the study's manifest. The still images'
trials are in `psychopy_conditions_<list>.csv` and the clips' in `psychopy_movies_<list>.csv`
(a routine with an Image component and one with a Movie component); the jsPsych timelines
and pages hold both, in one order. The pages check that every clip loads (jsPsych cannot
preload videos from disk) and record `video_natural_width` and `video_natural_height`.
"""
    return f"""# {study}: experiment files

Every file here names images by paths relative to this folder (`../stimuli/<name>.png`):
keep the study folder whole (its `stimuli/` beside `exports/`), and save your own experiment
here, beside them: a later `fxgen study` run rewrites the files it wrote (listed in the study
folder's `.fxgen/exports.json`) and leaves yours. Lists: {names}. `all` holds every image once. `A` and `B` are the simple
two-list counterbalanced design: each has a trial for every with/without-tear pair showing
one of its two images, and no list holds both images of any pair, so give each participant
one of them (a without-tear image that several pairs share is a trial of each: `pair_ids`).
`list_order` is the study's seeded order (`[design] shuffle_seed`).

| file | holds |
|---|---|
{table}

The pages preload every image and stop with a message naming any that did not load; each
participant gets a new random order from a seed recorded in the data (`order_seed`; `?seed=S`
in the address repeats an order, `?participant=ID` names the participant; `"randomize": false`
keeps the list's own order); at the end the data are saved as CSV through the browser's
download, one row per trial with every factor. What a page asks and shows is in its
`SETTINGS` block (JSON, near the end of the file). `?autorun=1` runs it through once,
answering by itself, to check it.

Codes: `tear_code` 1 with the tear, 0 without; `face_code` the face's place in the study's
`faces`; the others number the levels 1, 2, ... in sorted order; 0 where a factor does not
reach the image (`tears` is `none` without a tear; `time_s` is empty on an image that is the
same at every time; a `[[vary]]` factor reads `n/a`).
{clips}{shown}"""
