"""Image files: linear EXR through OpenEXR, display PNG through colour-science's sRGB.

Files are written whole or not at all: to a temporary name beside the target, then renamed.

Tone mapping for the PNG is deliberately minimal, so that displayed luminance stays
proportional to rendered radiance: multiply linear RGB by ``2**exposure_ev``, clip to [0, 1],
encode with the sRGB transfer function (IEC 61966-2-1), quantise with rounding.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Mapping

import numpy as np

from fxgen.fileio import atomic_path


def _colour():
    import warnings

    with warnings.catch_warnings():  # colour warns that matplotlib is absent; we never plot
        warnings.simplefilter("ignore")
        import colour
    return colour


@lru_cache(maxsize=2)
def _code_thresholds(bits: int) -> np.ndarray:
    """The linear values at which the sRGB code value steps up: code ``k`` (k >= 1) covers
    linear values from ``decode((k - 0.5) / top)`` on, by colour-science's sRGB decoding."""
    top = 2**bits - 1
    return _colour().cctf_decoding((np.arange(top) + 0.5) / top, function="sRGB")


def encode_srgb(linear: np.ndarray, *, exposure_ev: float = 0.0, bits: int = 8) -> np.ndarray:
    """Linear RGB -> integer sRGB code values (uint8 or uint16).

    The same as ``round(colour.cctf_encoding(x, function="sRGB") * (2**bits - 1))`` on the
    exposed, clipped values (NaN as 0), computed faster, which matters once a frame: a
    single-precision evaluation of IEC 61966-2-1 guesses each code to within one, and the code
    values' linear thresholds from colour-science (:func:`_code_thresholds`) settle it.
    """
    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {bits}")
    top = 2**bits - 1
    x = np.clip(np.nan_to_num(np.asarray(linear, np.float64)) * 2.0**exposure_ev, 0.0, 1.0)
    x32 = x.astype(np.float32)
    guess = np.where(x32 <= 0.0031308, 12.92 * x32, 1.055 * np.power(x32, 1.0 / 2.4) - 0.055)
    code = np.clip(np.rint(guess * top), 0, top).astype(np.int32)
    # code(x) = number of thresholds <= x; thr[k] is where code k becomes k + 1.
    thr = np.append(_code_thresholds(bits), np.inf)
    code += x >= thr[code]
    code -= x < thr[np.maximum(code - 1, 0)] * (code > 0)
    return code.astype(np.uint8 if bits == 8 else np.uint16)


def display_codes(linear_rgba: np.ndarray, *, background, exposure_ev: float = 0.0,
                  bits: int = 8) -> np.ndarray:
    """The display image's sRGB code values (h, w, 3): linear RGB over ``background`` by the
    alpha, times ``2**exposure_ev``, clipped and encoded (what the PNG holds)."""
    return encode_srgb(composite(linear_rgba, background), exposure_ev=exposure_ev, bits=bits)


def composite(linear_rgba: np.ndarray, background) -> np.ndarray:
    """Linear RGB over a uniform linear ``background`` colour, by the image's alpha."""
    rgb, alpha = linear_rgba[..., :3], linear_rgba[..., 3:4]
    return rgb + (1.0 - np.clip(alpha, 0.0, 1.0)) * np.asarray(background, dtype=np.float64)


def write_png(path: Path, linear_rgb: np.ndarray, *, alpha=None, exposure_ev: float = 0.0, bits: int = 8) -> Path:
    """Write an sRGB PNG from linear RGB (h, w, 3); ``alpha`` (h, w) in [0, 1] is optional."""
    img = encode_srgb(linear_rgb[..., :3], exposure_ev=exposure_ev, bits=bits)
    return write_encoded_png(path, img, alpha=alpha)


def write_encoded_png(path: Path, img: np.ndarray, *, alpha=None, compress_level: int = 6) -> Path:
    """Write already-encoded sRGB code values (h, w, 3) of uint8 or uint16 as a PNG.

    8-bit images go through Pillow (imageio); 16-bit ones through pypng, because Pillow has no
    16-bit RGB mode. ``compress_level`` (zlib, 0-9) trades size for time only: 1 writes a
    256x256 frame in about 5 ms instead of 25 ms, for a file about a fifth larger.
    """
    import imageio.v3 as iio

    if img.dtype not in (np.uint8, np.uint16) or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected (h, w, 3) uint8 or uint16 code values, got {img.shape} {img.dtype}")
    bits = 16 if img.dtype == np.uint16 else 8
    if alpha is not None:
        top = 2**bits - 1
        a = np.round(np.clip(alpha, 0, 1) * top).astype(img.dtype)[..., None]
        img = np.concatenate([img, a], axis=-1)
    with atomic_path(path) as tmp:
        if bits == 8:
            iio.imwrite(tmp, img, extension=".png", compress_level=compress_level)
        else:
            import png

            h, w, c = img.shape
            writer = png.Writer(w, h, greyscale=False, alpha=c == 4, bitdepth=16,
                                compression=compress_level)
            with open(tmp, "wb") as fh:
                writer.write_array(fh, np.ascontiguousarray(img).ravel())
    return Path(path)


def read_png(path: Path) -> np.ndarray:
    """A PNG's code values as (h, w, channels) uint8 or uint16, 16-bit kept (pypng)."""
    import png

    w, h, rows, info = png.Reader(filename=str(path)).asDirect()
    dtype = np.uint16 if info["bitdepth"] > 8 else np.uint8
    return np.vstack([np.asarray(r, dtype=dtype) for r in rows]).reshape(h, w, info["planes"])


def write_exr(path: Path, channels: Mapping[str, np.ndarray], header: Mapping[str, str] | None = None) -> Path:
    """Write float32 channels (each (h, w)) to an EXR with string header attributes."""
    import OpenEXR

    chans = {name: np.ascontiguousarray(np.asarray(a, dtype=np.float32)) for name, a in channels.items()}
    for name, a in chans.items():
        if not np.all(np.isfinite(a)):
            raise ValueError(f"channel {name!r} holds NaN or infinite values")
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (header or {}).items():
        hdr[key] = str(value)
    with atomic_path(path) as tmp:
        OpenEXR.File(hdr, chans).write(str(tmp))
    return Path(path)


def read_exr(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Read an EXR's channels (name -> (h, w) float32) and header."""
    import OpenEXR

    from fxgen.fileio import native_output_captured

    with native_output_captured(), OpenEXR.File(str(path), separate_channels=True) as f:
        part = f.parts[0]
        chans = {name: np.array(ch.pixels) for name, ch in part.channels.items()}
        return chans, dict(part.header)
