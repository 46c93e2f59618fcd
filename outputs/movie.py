"""Animations as movies: an H.264 MP4 streamed frame by frame, and a looping GIF."""

from __future__ import annotations

import logging
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from fxgen.fileio import atomic_path

__all__ = ["has_ffmpeg", "mp4_writer", "to_8bit", "write_gif"]

log = logging.getLogger(__name__)


def has_ffmpeg() -> bool:
    """Whether imageio-ffmpeg (which brings its own ffmpeg) is installed."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


@contextmanager
def mp4_writer(path: Path, fps: float):
    """An ``append(frame)`` that streams (h, w, 3) uint8 frames into an H.264 MP4 at ``path``
    (written whole or not at all)."""
    import imageio.v2 as iio2

    with atomic_path(Path(path)) as tmp:
        w = iio2.get_writer(str(tmp), format="FFMPEG", fps=fps, codec="libx264", quality=8,
                            macro_block_size=2, pixelformat="yuv420p")
        try:
            yield lambda f: w.append_data(np.ascontiguousarray(f[..., :3]))
        finally:
            w.close()


def write_gif(frames, path: Path, fps: float) -> Path:
    """A looping GIF of (h, w, 3) uint8 frames (any iterable; all are held while writing)."""
    import imageio.v3 as iio

    path = Path(path)
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, np.stack(list(frames)), extension=".gif", duration=1000.0 / fps, loop=0)
    return path


def to_8bit(codes: np.ndarray) -> np.ndarray:
    """8-bit code values from 8- or 16-bit ones (for the movies)."""
    return codes if codes.dtype == np.uint8 else np.round(codes / 257.0).astype(np.uint8)
