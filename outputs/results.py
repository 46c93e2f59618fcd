"""Where a run's files go, and the files of a rendered stimulus: images, headers, a manifest.

* :func:`check_output_folder` is called before anything renders: a file in the way, or a folder
  that cannot be written, is an error at once, not after the rendering.
* :func:`write_image` writes one image as a linear EXR (RGB, alpha, the extra channels, the
  header) and a display PNG, and returns their names and checksums.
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

from fxgen.errors import InputError
from fxgen.fileio import atomic_path, file_sha256
from outputs import images

__all__ = [
    "WrittenImage",
    "check_output_folder",
    "csv_text",
    "image_stem",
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
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".fxgen-probe-", dir=probe_at))
    except OSError as err:
        raise InputError(f"{what} {path}: cannot write in {probe_at} ({err.strerror})") from None
    return path


def image_stem(label: str, image_id: str) -> str:
    """An image's file name without extension: a readable label, then the id that makes it
    unique (``shed_left_pair_t0.6s_with_1a2b3c4d5e6f7a8b``)."""
    return f"{label}_{image_id}"


@dataclass(frozen=True, eq=False)
class WrittenImage:
    """One image written: its file names (in the folder it was written to), their SHA-256, and
    the display image's code values (h, w, 3) as the PNG holds them."""

    exr: str
    png: str
    exr_sha256: str
    png_sha256: str
    display: np.ndarray


def write_image(folder, stem: str, rgba: np.ndarray, *, channels: dict, header: dict,
                exposure_ev: float, background, bits: int) -> WrittenImage:
    """Write ``<stem>.exr`` (linear RGBA, ``channels``, string ``header``) and ``<stem>.png``
    (the display image: linear times ``2**exposure_ev`` over ``background``, sRGB) in
    ``folder``."""
    folder = Path(folder)
    chans = {"R": rgba[..., 0], "G": rgba[..., 1], "B": rgba[..., 2], "A": rgba[..., 3],
             **channels}
    exr = images.write_exr(folder / f"{stem}.exr", chans, header)
    codes = images.display_codes(rgba, background=background, exposure_ev=exposure_ev, bits=bits)
    png = images.write_encoded_png(folder / f"{stem}.png", codes)
    return WrittenImage(exr.name, png.name, file_sha256(exr), file_sha256(png), codes)


def csv_text(rows: list[dict]) -> str:
    """Rows (dicts with the same keys) as CSV text with a header line."""
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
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
