"""Where a run's files go, and the files of a rendered stimulus: images, headers, a manifest.

* :func:`check_output_folder` is called before anything renders: a file in the way, or a folder
  that cannot be written, is an error at once, not after the rendering.
* :func:`write_image` writes one image as a linear EXR (RGB, alpha, the extra channels, the
  header) and a display PNG (and, when given, its variance as ``<stem>.variance.exr``:
  :func:`variance_name`), and returns their names and checksums.
* :func:`image_stem` is an image's file name: a readable label and the image id.

Every command writes into a staging folder (:func:`fxgen.fileio.staged_dir`) that is moved into
place when the command has finished, so nothing half-written is ever left in the output folder.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fxgen.constants import VARIANCE_SUFFIX
from fxgen.errors import InputError
from fxgen.fileio import atomic_path, file_sha256
from outputs import images

__all__ = [
    "WrittenImage",
    "check_output_folder",
    "check_writable",
    "csv_text",
    "image_stem",
    "variance_name",
    "write_image",
    "write_json",
    "write_text",
]


def check_output_folder(path, *, what: str = "output folder") -> Path:
    """``path`` as a folder fxgen can write in (existing or to be made), or an
    :class:`InputError` naming it: a file in the way, a parent that is a file, or a place this
    process may not write (checked by creating a probe folder there and removing it)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {path}: a file is in the way (expected a folder)")
    probe_at = path
    while not probe_at.exists():
        probe_at = probe_at.parent
    if not probe_at.is_dir():
        raise InputError(f"{what} {path}: {probe_at} is a file, so the folder cannot be made")
    check_writable(probe_at, what=f"{what} {path}")
    return path


def check_writable(folder, *, what: str) -> None:
    """:class:`InputError` (``"<what>: cannot write in <folder> (...)"``) unless this process can
    create and remove an entry in the existing ``folder`` (a probe folder: permissions, a
    read-only mount and immutable flags all show)."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".fxgen-probe-", dir=folder))
    except OSError as err:
        raise InputError(f"{what}: cannot write in {folder} ({err.strerror})") from None


def image_stem(label: str, image_id: str) -> str:
    """An image's file name without extension: a readable label, then the id that makes it
    unique (``shed_left_pair_t0.6s_with_1a2b3c4d5e6f7a8b``)."""
    return f"{label}_{image_id}"




def variance_name(exr_name: str) -> str:
    """The file name of the variance image beside the image ``exr_name``
    (``a_1f2e.exr`` -> ``a_1f2e.variance.exr``)."""
    if not exr_name.endswith(".exr"):
        raise ValueError(f"{exr_name!r}: expected the name of an .exr image")
    return exr_name[: -len(".exr")] + VARIANCE_SUFFIX


@dataclass(frozen=True, eq=False)
class WrittenImage:
    """One image written: its file names (in the folder it was written to), their SHA-256, and
    the display image's code values (h, w, 3) as the PNG holds them; ``variance_exr`` and its
    checksum where a variance image was written beside it."""

    exr: str
    png: str
    exr_sha256: str
    png_sha256: str
    display: np.ndarray
    variance_exr: str | None = None
    variance_exr_sha256: str | None = None


def write_image(folder, stem: str, rgba: np.ndarray, *, channels: dict, header: dict,
                exposure_ev: float, background, bits: int, variance: np.ndarray | None = None,
                variance_header: dict | None = None) -> WrittenImage:
    """Write ``<stem>.exr`` (linear RGBA, ``channels``, string ``header``) and ``<stem>.png``
    (the display image: linear times ``2**exposure_ev`` over ``background``, sRGB) in
    ``folder``.

    ``variance`` (h, w, 3), when given, goes to ``<stem>.variance.exr``: channels R, G, B
    (float32, the per-sample variance of each linear channel, not divided by spp) with the
    string header ``variance_header`` (which should hold ``spp``).
    """
    folder = Path(folder)
    chans = {"R": rgba[..., 0], "G": rgba[..., 1], "B": rgba[..., 2], "A": rgba[..., 3],
             **channels}
    exr = images.write_exr(folder / f"{stem}.exr", chans, header)
    codes = images.display_codes(rgba, background=background, exposure_ev=exposure_ev, bits=bits)
    png = images.write_encoded_png(folder / f"{stem}.png", codes)
    var_name = var_sha = None
    if variance is not None:
        if variance.shape != rgba.shape[:2] + (3,):
            raise ValueError(f"variance of shape {variance.shape} for an image of "
                             f"{rgba.shape[:2]}: expected (h, w, 3)")
        var = images.write_exr(folder / variance_name(exr.name),
                               {c: variance[..., i] for i, c in enumerate("RGB")},
                               variance_header or {})
        var_name, var_sha = var.name, file_sha256(var)
    return WrittenImage(exr.name, png.name, file_sha256(exr), file_sha256(png), codes,
                        var_name, var_sha)


def csv_text(rows: list[dict]) -> str:
    """Rows (dicts, usually with the same keys) as CSV text with a header line."""
    buf = io.StringIO()
    if rows:
        # Columns: every key any row has, in the order first seen (rows without one, e.g. an
        # image without a variance file among others with one, leave it empty).
        fields = list(dict.fromkeys(k for row in rows for k in row))
        writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return buf.getvalue()


def write_text(path, text: str) -> Path:
    """Write a text file whole or not at all."""
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_json(path, data, indent: int = 1) -> Path:
    """Write JSON whole or not at all."""
    return write_text(path, json.dumps(data, indent=indent, sort_keys=False) + "\n")
