"""Writing images: linear EXR through OpenEXR, display PNG through colour-science's sRGB.

Files are written whole or not at all: to a temporary name beside the target, then renamed.

Tone mapping for the PNG is deliberately minimal, so that displayed luminance stays
proportional to rendered radiance: multiply linear RGB by ``2**exposure_ev``, clip to [0, 1],
encode with the sRGB transfer function (IEC 61966-2-1), quantise with rounding.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from fxgen.fileio import atomic_path


def encode_srgb(linear: np.ndarray, *, exposure_ev: float = 0.0, bits: int = 8) -> np.ndarray:
    """Linear RGB -> integer sRGB code values (uint8 or uint16)."""
    import warnings

    with warnings.catch_warnings():  # colour warns that matplotlib is absent; we never plot
        warnings.simplefilter("ignore")
        import colour

    if bits not in (8, 16):
        raise ValueError(f"bits must be 8 or 16, got {bits}")
    scaled = np.clip(np.nan_to_num(np.asarray(linear, np.float64)) * 2.0**exposure_ev, 0.0, 1.0)
    encoded = colour.cctf_encoding(scaled, function="sRGB")
    top = 2**bits - 1
    return np.round(encoded * top).astype(np.uint8 if bits == 8 else np.uint16)


def composite(linear_rgba: np.ndarray, background) -> np.ndarray:
    """Linear RGB over a uniform linear ``background`` colour, by the image's alpha."""
    rgb, alpha = linear_rgba[..., :3], linear_rgba[..., 3:4]
    return rgb + (1.0 - np.clip(alpha, 0.0, 1.0)) * np.asarray(background, dtype=np.float64)


def write_png(path: Path, linear_rgb: np.ndarray, *, alpha=None, exposure_ev: float = 0.0, bits: int = 8) -> Path:
    """Write an sRGB PNG from linear RGB (h, w, 3); ``alpha`` (h, w) in [0, 1] is optional."""
    img = encode_srgb(linear_rgb[..., :3], exposure_ev=exposure_ev, bits=bits)
    return write_encoded_png(path, img, alpha=alpha)


def write_encoded_png(path: Path, img: np.ndarray, *, alpha=None) -> Path:
    """Write already-encoded sRGB code values (h, w, 3) of uint8 or uint16 as a PNG."""
    import imageio.v3 as iio

    bits = 16 if img.dtype == np.uint16 else 8
    if alpha is not None:
        top = 2**bits - 1
        a = np.round(np.clip(alpha, 0, 1) * top).astype(img.dtype)[..., None]
        img = np.concatenate([img, a], axis=-1)
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, img, extension=".png")
    return Path(path)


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

    with OpenEXR.File(str(path), separate_channels=True) as f:
        part = f.parts[0]
        chans = {name: np.array(ch.pixels) for name, ch in part.channels.items()}
        return chans, dict(part.header)
