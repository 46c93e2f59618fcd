"""Choosing the Mitsuba variant, in one place.

``auto`` takes ``cuda_ad_rgb`` where a CUDA device works, else ``llvm_ad_rgb`` where drjit's LLVM
is a version known to work, else ``scalar_rgb`` with a message saying how to get the fast path.

Why the LLVM check: drjit loads the newest ``libLLVM`` it finds, and Debian 12's default LLVM 15
aborts the whole process (``LLVM ERROR: Cannot select: ... fminimum``) on the first render, with
no Python exception. So the version is read *before* any LLVM render. Majors at or above
:data:`LLVM_KNOWN_GOOD_MAJOR` were measured to work; majors at or below
:data:`LLVM_KNOWN_BAD_MAJOR` to abort; anything in between is tried once in a child process
(a tiny render) so that a crash there cannot take this process down.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from dataclasses import dataclass
from functools import lru_cache

from fxgen.errors import InputError

log = logging.getLogger(__name__)

#: Variants fxgen renders with. Spectral ones are an option, never the default.
VARIANTS: tuple[str, ...] = (
    "cuda_ad_rgb",
    "llvm_ad_rgb",
    "scalar_rgb",
    "cuda_ad_spectral",
    "llvm_ad_spectral",
    "scalar_spectral",
)
#: LLVM majors measured to render correctly with drjit 1.5.0 (19.1.7 on Debian 12).
LLVM_KNOWN_GOOD_MAJOR = 19
#: LLVM majors measured to abort the process (Debian 12's default 15).
LLVM_KNOWN_BAD_MAJOR = 15
LLVM_HINT = (
    "for the fast LLVM path install LLVM 19 (Debian 12: `apt-get install -y libllvm19`) "
    "or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= "
    f"{LLVM_KNOWN_GOOD_MAJOR}"
)

_PROBE = """
import mitsuba as mi
mi.set_variant('llvm_ad_rgb')
scene = mi.load_dict({'type': 'scene', 'shape': {'type': 'sphere'}, 'light': {'type': 'constant'},
    'sensor': {'type': 'perspective', 'film': {'type': 'hdrfilm', 'width': 4, 'height': 4}}})
img = mi.render(scene, spp=1)
assert img.shape == (4, 4, 3)
"""


@dataclass(frozen=True)
class LlvmInfo:
    """What drjit's LLVM backend found: whether it loaded, its version and library path."""

    available: bool
    version: tuple[int, int, int] | None
    library: str | None


@dataclass(frozen=True)
class VariantChoice:
    """The variant to use and the reason, in words a user can act on."""

    variant: str
    requested: str
    reason: str


def _llvm_library_path() -> str | None:
    """The libLLVM file this process mapped, read from /proc (Linux), if any."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            for line in maps:
                if "libLLVM" in line:
                    return line.split()[-1]
    except OSError:
        pass
    return os.environ.get("DRJIT_LIBLLVM_PATH")


def llvm_info() -> LlvmInfo:
    """Load drjit's LLVM backend (which renders nothing) and report its version and library."""
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.LLVM):
        return LlvmInfo(False, None, None)
    version = tuple(int(v) for v in dr.detail.llvm_version())
    return LlvmInfo(True, version, _llvm_library_path())  # type: ignore[arg-type]


def cuda_available() -> bool:
    """Whether drjit's CUDA backend found a working device."""
    import drjit as dr

    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - a broken driver is "not available"
        return False


@lru_cache(maxsize=None)
def probe_llvm_render() -> bool:
    """Render 4x4 pixels with ``llvm_ad_rgb`` in a child process; True if it exited cleanly."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE], capture_output=True, timeout=300, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def llvm_usable(info: LlvmInfo) -> tuple[bool, str]:
    """Whether rendering with this LLVM is safe, and why."""
    if not info.available or info.version is None:
        return False, "drjit found no LLVM library"
    text = ".".join(map(str, info.version))
    where = f" ({info.library})" if info.library else ""
    major = info.version[0]
    if major >= LLVM_KNOWN_GOOD_MAJOR:
        return True, f"LLVM {text}{where} is a version known to work"
    if major <= LLVM_KNOWN_BAD_MAJOR:
        return False, f"LLVM {text}{where} aborts drjit on the first render"
    if probe_llvm_render():
        return True, f"LLVM {text}{where} passed a test render in a child process"
    return False, f"LLVM {text}{where} failed a test render in a child process"


def choose_variant(requested: str = "auto") -> VariantChoice:
    """Pick the variant for ``requested`` (``auto`` or one of :data:`VARIANTS`), checking first.

    A forced LLVM variant with an LLVM that would abort the process raises
    :class:`~fxgen.errors.InputError` instead of crashing.
    """
    import mitsuba as mi

    compiled = set(mi.variants())
    if requested != "auto" and requested not in VARIANTS:
        raise InputError(
            f"unknown variant {requested!r}; valid: auto, {', '.join(VARIANTS)}"
        )
    if requested != "auto":
        if requested not in compiled:
            raise InputError(f"variant {requested!r} is not compiled into this Mitsuba")
        if requested.startswith("cuda") and not cuda_available():
            raise InputError(f"variant {requested!r} needs a working CUDA GPU; none was found")
        if requested.startswith("llvm"):
            ok, why = llvm_usable(llvm_info())
            if not ok:
                raise InputError(f"variant {requested!r} cannot run: {why}; {LLVM_HINT}")
        return VariantChoice(requested, requested, "forced")
    if "cuda_ad_rgb" in compiled and cuda_available():
        return VariantChoice("cuda_ad_rgb", "auto", "a CUDA GPU works")
    ok, why = llvm_usable(llvm_info())
    if ok and "llvm_ad_rgb" in compiled:
        return VariantChoice("llvm_ad_rgb", "auto", f"no CUDA GPU; {why}")
    return VariantChoice(
        "scalar_rgb", "auto", f"no CUDA GPU and no usable LLVM ({why}); {LLVM_HINT}"
    )


def use_variant(requested: str = "auto") -> VariantChoice:
    """Choose a variant (see :func:`choose_variant`), set it in Mitsuba, log the choice."""
    import mitsuba as mi

    choice = choose_variant(requested)
    mi.set_variant(choice.variant)
    if choice.variant.startswith("llvm"):
        llvm_target_from_env()
    level = logging.WARNING if choice.variant.startswith("scalar") and requested == "auto" else logging.INFO
    log.log(level, "Mitsuba variant %s: %s", choice.variant, choice.reason)
    return choice


#: ``CPU:FEATURES:WIDTH`` (e.g. ``haswell:+avx2,+fma,+f16c:8``): make drjit's LLVM backend
#: compile for another CPU than this one (its instruction set and SIMD width), so that renders
#: here take another machine's numerics. For testing that nothing depends on the bits of one
#: machine (see the README's tests); the CPU must be able to run the code (a subset of its own).
LLVM_TARGET_ENV = "FXGEN_LLVM_TARGET"


@lru_cache(maxsize=1)
def llvm_target_from_env() -> str | None:
    """Apply :data:`LLVM_TARGET_ENV` once per process (after the LLVM backend started, before
    a kernel is compiled); the target applied, or None. A malformed value is an
    :class:`InputError` naming the variable."""
    text = os.environ.get(LLVM_TARGET_ENV, "").strip()
    if not text:
        return None
    parts = text.split(":")
    if len(parts) != 3 or not parts[0] or not parts[2].isdigit() or int(parts[2]) not in (1, 4, 8, 16):
        raise InputError(f"{LLVM_TARGET_ENV}={text!r}: expected CPU:FEATURES:WIDTH, e.g. "
                         "'haswell:+avx2,+fma,+f16c:8' (width 4, 8 or 16)")
    import ctypes

    import drjit as dr

    x = dr.arange(dr.llvm.Float, 4)  # the backend starts here, and keeps the target set after it
    dr.eval(x)
    lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
    set_target = lib._Z19jit_llvm_set_targetPKcS0_j  # jit_llvm_set_target(cpu, features, width)
    set_target.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    set_target.restype = None
    set_target(parts[0].encode(), parts[1].encode(), int(parts[2]))
    log.info("drjit's LLVM backend compiles for %s (%s), SIMD width %s (%s)", parts[0],
                parts[1] or "no extra features", parts[2], LLVM_TARGET_ENV)
    return text


def versions() -> dict[str, str]:
    """The versions every result records: fxgen's, Mitsuba's and drjit's."""
    import drjit as dr
    import mitsuba as mi

    from fxgen import __version__

    return {"fxgen_version": __version__, "mitsuba_version": mi.__version__,
            "drjit_version": dr.__version__}
