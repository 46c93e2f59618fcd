"""The film's pixel sums that depend on thread timing, and how to make them not.

drjit's LLVM backend runs a kernel over its lanes in blocks, one thread a block
(``LLVMThreadState::launch`` in drjit-core: a SIMD packet a block for tiny kernels, ``2 x
cores`` blocks for small ones, blocks of ``jit_llvm_block_size()`` = 16384 lanes beyond).
Mitsuba's render kernel has ``width x height x spp`` lanes, a pixel's samples next to each
other, and adds each sample into the film where it is made. When ``spp`` does not divide the
block size (any spp that is not a power of two: 9, 36, 144), the pixel a block boundary cuts
gets its samples from two threads, and the order of its float additions, so its last bits,
depends on which thread gets there first. Measured here (2 threads, 384 x 384, 36 spp): 10 to
30 of an image's 324 cut pixels differ by one ulp between renders of the same scene (the 1.5e-8
in one pixel that two runs of the same image showed); every other pixel is the same to the bit
in every run, and so is every pixel with a power-of-two spp.

So the ``primaryaov`` integrator (:mod:`render.integrator`) keeps the samples of each cut pixel
apart (one slot per block boundary) and :func:`settle` replaces those pixels by their sum in a
fixed order (float64, then divided by spp and rounded to float32): an image's bits then depend
on its scene alone, and a pair's two images agree to the bit wherever the tear did not change
the samples. The replaced values differ from a lucky film sum by at most an ulp or so.
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["Straddle", "launch_block_size", "settle", "straddling"]

#: drjit-core's defaults, used where its library does not say (``jit_llvm_block_size``,
#: ``jit_llvm_vector_width``).
DEFAULT_BLOCK = 16384
DEFAULT_PACKET = 16


@lru_cache(maxsize=1)
def _drjit_core():
    import drjit

    try:
        return ctypes.CDLL(os.path.join(os.path.dirname(drjit.__file__), "libdrjit-core.so"))
    except OSError:
        return None


def _core_u32(symbol: str, default: int) -> int:
    lib = _drjit_core()
    try:
        fn = getattr(lib, symbol)
    except (AttributeError, TypeError):
        return default
    fn.restype = ctypes.c_uint32
    fn.argtypes = []
    return int(fn())


def launch_block_size(lanes: int) -> int:
    """Lanes per block when drjit's LLVM backend runs a kernel of ``lanes`` lanes (drjit-core
    1.x ``LLVMThreadState::launch``); the whole kernel where one thread runs it."""
    import drjit as dr

    cores = int(dr.thread_count())
    packet = _core_u32("_Z21jit_llvm_vector_widthv", DEFAULT_PACKET) or DEFAULT_PACKET
    block = _core_u32("_Z19jit_llvm_block_sizev", DEFAULT_BLOCK) or DEFAULT_BLOCK
    packets = (lanes + packet - 1) // packet
    if cores <= 1:
        return max(int(lanes), 1)
    if packets <= cores:
        return packet
    if lanes <= block * cores * 2:
        blocks = 2 * cores
        return (packets + blocks - 1) // blocks * packet
    return block


@dataclass(frozen=True)
class Straddle:
    """Where a render's block boundaries cut pixels.

    Attributes
    ----------
    block : int
        Lanes per block.
    spp : int
    pixels : (k,) int64
        The cut pixels (row-major index), one per slot: slot ``s`` is the pixel holding the
        lanes either side of boundary ``(s + 1) * block``; -1 where that boundary falls between
        two pixels.
    """

    block: int
    spp: int
    pixels: np.ndarray

    @property
    def slots(self) -> int:
        return len(self.pixels)


def straddling(width: int, height: int, spp: int, lanes: int | None = None) -> Straddle:
    """The pixels of a ``width x height`` render at ``spp`` whose samples two blocks share."""
    lanes = int(width) * int(height) * int(spp) if lanes is None else int(lanes)
    block = launch_block_size(lanes)
    bounds = np.arange(block, lanes, block, dtype=np.int64)  # first lane of each later block
    if spp <= 1 or len(bounds) == 0:
        return Straddle(block, int(spp), np.zeros(0, np.int64))
    pixel = bounds // spp
    cut = bounds % spp != 0
    return Straddle(block, int(spp), np.where(cut, pixel, -1))


def settle(image: np.ndarray, samples, layout: Straddle, *, moments_at: int | None = None) -> int:
    """Replace ``image``'s cut pixels (in place) by the fixed-order mean of their samples.

    Parameters
    ----------
    image : (h, w, c) float32
        The developed film: R, G, B, A first; with ``moments_at`` the six moment AOVs of
        :data:`render.integrator.MOMENT_AOVS` from that channel on (their means too).
    samples : (slots * spp, 4) float32
        The cut pixels' samples as ``primaryaov`` recorded them: R, G, B, alpha.
    layout : Straddle

    Returns
    -------
    int
        How many pixels were replaced.
    """
    if not layout.slots:
        return 0
    h, w = image.shape[:2]
    s = np.asarray(samples, np.float32).reshape(layout.slots, layout.spp, 4)
    keep = layout.pixels >= 0
    s, pix = s[keep], layout.pixels[keep]
    flat = image.reshape(h * w, image.shape[-1])
    wide = s.astype(np.float64)
    flat[pix, :4] = (wide.sum(axis=1) / layout.spp).astype(np.float32)
    if moments_at is not None:
        rgb = s[..., :3]
        m1 = rgb.astype(np.float64).sum(axis=1) / layout.spp
        m2 = np.square(rgb).astype(np.float64).sum(axis=1) / layout.spp
        flat[pix, moments_at:moments_at + 3] = m1.astype(np.float32)
        flat[pix, moments_at + 3:moments_at + 6] = m2.astype(np.float32)
    return len(pix)
