"""Animation times from the command line or a spec: ``start:stop:step``, a number, a list."""

from __future__ import annotations

import math
import re

from fxgen.errors import InputError

__all__ = ["GRID_TOLERANCE", "MAX_FRAMES", "check_fps", "parse_times"]

#: Most frames one animation may have (an animated GLB's weights hold frames^2 floats).
MAX_FRAMES: int = 2000
#: ``stop`` of ``start:stop:step`` is included when it lies this close (in steps) to the grid.
GRID_TOLERANCE: float = 1e-9


def _number(text: str, spec: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"times {spec!r}: {what} {text.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"times {spec!r}: {what} must be finite, got {text.strip()!r}")
    return v


def _checked(values: list[float], spec) -> tuple[float, ...]:
    if not values:
        raise InputError(f"times {spec!r}: expected at least one time (a list of seconds)")
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"times {spec!r}: every time must be finite")
    if len(values) > MAX_FRAMES:
        raise InputError(f"times {spec!r}: {len(values)} frames, more than MAX_FRAMES={MAX_FRAMES}")
    for k in range(len(values) - 1):
        if not values[k + 1] > values[k]:
            raise InputError(f"times {spec!r}: times must increase strictly (time {k + 1} = "
                             f"{values[k + 1]!r} follows {values[k]!r})")
    return tuple(values)


def parse_times(spec) -> tuple[float, ...]:
    """Animation times (s) from a spec.

    Parameters
    ----------
    spec : str, float or sequence of float
        ``"start:stop:step"`` (``step > 0``, ``stop >= start``; ``stop`` included when it lies on
        the grid within :data:`GRID_TOLERANCE` steps), a single number ``"1.5"``, or a comma
        list ``"0,0.5,1"`` (strictly increasing). Numbers and sequences are taken as they are.

    Returns
    -------
    tuple of float
        Strictly increasing, finite, at most :data:`MAX_FRAMES`.

    Raises
    ------
    InputError
        A malformed spec, with what is wrong.

    Examples
    --------
    >>> parse_times("0:1:0.25")
    (0.0, 0.25, 0.5, 0.75, 1.0)
    """
    if isinstance(spec, bool):
        raise InputError(f"times {spec!r}: expected a number, a list or 'start:stop:step'")
    if isinstance(spec, (int, float)):
        return _checked([float(spec)], spec)
    if not isinstance(spec, str):
        try:
            values = [float(v) for v in spec]
        except (TypeError, ValueError):
            raise InputError(f"times {spec!r}: expected numbers") from None
        return _checked(values, spec)
    text = spec.strip()
    if not text:
        raise InputError("times '': empty; expected 'start:stop:step', a number or a comma list")
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise InputError(f"times {spec!r}: expected start:stop:step (3 numbers), got {len(parts)}")
        start, stop, step = (_number(p, spec, w) for p, w in zip(parts, ("start", "stop", "step")))
        if not step > 0:
            raise InputError(f"times {spec!r}: step must be > 0, got {step!r}")
        if stop < start:
            raise InputError(f"times {spec!r}: stop {stop!r} is before start {start!r}")
        k = (stop - start) / step
        if k + 1 > MAX_FRAMES:
            raise InputError(f"times {spec!r}: {int(k) + 1} frames, more than MAX_FRAMES={MAX_FRAMES}")
        n = int(math.floor(k + GRID_TOLERANCE)) + 1
        values = [start + step * float(i) for i in range(n)]
        if abs(k - round(k)) <= GRID_TOLERANCE:
            values[-1] = stop
        return _checked(values, spec)
    items = re.split(r"\s*,\s*", text)
    if any(not s for s in items):
        raise InputError(f"times {spec!r}: empty item in the comma list")
    return _checked([_number(s, spec, "time") for s in items], spec)


def check_fps(fps: float) -> float:
    """Frames per second as a float: finite and > 0 (and at most 1000)."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) \
            or not 0 < fps <= 1000:
        raise InputError(f"--fps {fps!r}: expected frames per second, a number in (0, 1000]")
    return float(fps)
