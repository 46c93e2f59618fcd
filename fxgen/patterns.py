"""The six basic pattern functions of Lin & Cheng, section 3.

Each basic pattern function of the paper is an implicit surface
``p(x, y, z, t) = f(x, y, t) - z = 0`` in the region-local Cartesian coordinates of a selected
facial area; this module returns the height ``z = f(x, y, t)`` that solves it.  The functions are
vectorised: ``x``, ``y`` and ``t`` are broadcast against each other with the usual NumPy rules
(``t`` may be a scalar or an array), and the result has the broadcast shape (a NumPy float scalar
when all three are scalars).

The printed formulas are followed literally wherever they are defined.  Where the print is
singular or ambiguous this module makes one documented decision:

* ``arctan(y/x)`` is the paper's angle, see :func:`paper_angle`: the literal ``arctan(y/x)`` for
  every ``x != 0`` (so for ``x < 0`` too: it is odd in ``y``, bounded in ``(-pi/2, pi/2)``, and
  the pattern is point-symmetric about the origin), ``sign(y) * pi/2`` on ``x = 0`` (the limit
  from ``x > 0``; ``-0.0`` counts as ``0``), and ``0`` at the origin.
* the eye-corner print ``sqrt(k^2 + y^2)`` is read as ``sqrt(x^2 + y^2)``.
* the dimple's ``log(x^2 + y^2 + t)`` takes ``t >= 0`` and clamps its argument to
  :data:`DIMPLE_ARG_FLOOR` (the only place this matters is the origin neighbourhood at ``t`` near 0).
* the eye pouch's ``|(...)^gamma| / t`` takes ``t >= 0``, divides by ``max(t, EYE_POUCH_T_MIN)``
  and reads ``|b^gamma|`` as ``|b|^gamma`` (equal wherever ``b^gamma`` is real, and equal to the
  modulus of the principal complex power where it is not).
* the frown's ``x*y / (beta + t)`` requires ``beta > 0`` and ``beta + t > 0``; otherwise
  :class:`~fxgen.errors.InputError` (a ``ValueError``) is raised.

Parameters must be real finite scalars inside the range listed in :data:`PATTERNS`; a non-number
raises ``TypeError``, NaN / infinity / out-of-range values raise ``InputError`` (a ``ValueError``)
whose message names the pattern, the parameter and the value.  Coordinates and ``t`` must be
finite real arrays.  No NaN or infinity ever leaves these functions: where a float64 intermediate
would overflow (huge coordinates or parameters) ``InputError`` is raised instead.

Offsets.  Several patterns have a large constant part (the forehead is never below 1 for
``alpha >= 0``, the eye-corner surface is ``alpha * exp(...)``, the eye pouch is ``>= 0``).
Layering code usually subtracts a constant offset so that a wrinkle layer does not inflate its
region; :func:`baseline` computes the spatial mean (or minimum) of a pattern over a set of sample
points, by default a midpoint grid on the square ``[-1, 1]^2``.  Which offset to subtract is the
caller's choice; analytic bounds are listed in each function's docstring.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from fxgen.errors import InputError
from fxgen.spec.expression import (
    PATTERN_PARAMETERS, ParamRange,
)

__all__ = [
    "DIMPLE_ARG_FLOOR",
    "EYE_POUCH_T_MIN",
    "BASELINE_GRID_N",
    "BASELINE_EXTENT",
    "PatternInfo",
    "PATTERNS",
    "paper_angle",
    "forehead",
    "eye_corner",
    "cheek",
    "frown",
    "dimple",
    "eye_pouch",
    "evaluate",
    "baseline",
    "baseline_points",
]

#: Floor of the dimple's logarithm argument ``x^2 + y^2 + t``.  At ``t = 0`` the printed dimple
#: ``log(x^2 + y^2)`` is ``-inf`` at the origin; with the floor its bottom is a flat disc of radius
#: ``sqrt(DIMPLE_ARG_FLOOR - t)`` (1e-3 at ``t = 0``) at height ``log(DIMPLE_ARG_FLOOR)`` (about -13.8).
DIMPLE_ARG_FLOOR: float = 1e-6

#: Smallest divisor of the eye pouch: ``z = |b|^gamma / max(t, EYE_POUCH_T_MIN)``.  The printed
#: ``/ t`` is singular at ``t = 0``; the clamp is applied to the divisor only, the phases
#: ``x + alpha*t`` and ``y + beta*t`` use ``t`` unchanged.
EYE_POUCH_T_MIN: float = 1e-3

#: Default sample grid of :func:`baseline`: ``BASELINE_GRID_N x BASELINE_GRID_N`` cell midpoints of
#: the square ``[-BASELINE_EXTENT, BASELINE_EXTENT]^2`` (midpoints avoid ``x = 0`` and the origin).
BASELINE_GRID_N: int = 64
BASELINE_EXTENT: float = 1.0

_LOG_FLOAT_MAX = float(np.log(np.finfo(np.float64).max))  # about 709.78


# --------------------------------------------------------------------------------------------
# Parameter metadata and validation
# --------------------------------------------------------------------------------------------


_ANY = ParamRange()


@dataclass(frozen=True)
class PatternInfo:
    """Registry entry of one basic pattern function.

    Attributes
    ----------
    name : str
        Registry key, also the function name.
    func : callable
        ``func(x, y, t, **params) -> z``.
    params : tuple of str
        Keyword parameter names, in the paper's order.
    meanings : mapping of str to str
        What each parameter does, as the paper describes it.
    ranges : mapping of str to ParamRange
        Valid values of each parameter (always finite as well); enforced by ``func``. Names
        and ranges are :data:`fxgen.spec.expression.PATTERN_PARAMETERS`, the one table of them.
    formula : str
        The height ``z`` as implemented.
    t_domain : str
        Which ``t`` the function accepts.
    """

    name: str
    func: Callable[..., np.ndarray]
    params: tuple[str, ...]
    meanings: Mapping[str, str] = field(default_factory=dict)
    ranges: Mapping[str, ParamRange] = field(default_factory=dict)
    formula: str = ""
    t_domain: str = "any finite t"


def _check_param(pattern: str, name: str, value: object) -> float:
    """Validate one scalar parameter against ``PATTERNS[pattern]`` and return it as float."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(
            f"{pattern}: parameter {name} must be a real number, got {value!r} "
            f"({type(value).__name__})"
        )
    v = float(value)
    if not np.isfinite(v):
        raise InputError(f"{pattern}: parameter {name} must be finite, got {value!r}")
    rng = PATTERNS[pattern].ranges.get(name, _ANY)
    if not rng.contains(v):
        raise InputError(
            f"{pattern}: parameter {name}={value!r} is outside its valid range {rng}"
        )
    return v


def _as_coords(pattern: str, name: str, value: object) -> np.ndarray:
    """Return ``value`` as a finite float64 array, or raise naming ``name``."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged sequences
        raise TypeError(f"{pattern}: {name} must be an array of real numbers ({exc})") from exc
    if arr.dtype.kind not in "iuf":
        raise TypeError(
            f"{pattern}: {name} must be real numbers, got dtype {arr.dtype} ({value!r:.60})"
        )
    arr = arr.astype(np.float64, copy=False)
    finite = np.isfinite(arr)
    if not finite.all():
        bad = arr[~finite].flat[0]
        raise InputError(f"{pattern}: {name} must be finite, got {bad!r}")
    return arr


def _finish(pattern: str, z: np.ndarray, params: Mapping[str, float]) -> np.ndarray:
    """Refuse non-finite results (float64 overflow); 0-d arrays become NumPy scalars."""
    if not np.all(np.isfinite(z)):
        shown = ", ".join(f"{k}={v!r}" for k, v in params.items()) or "no parameters"
        raise InputError(
            f"{pattern}: result is not finite for these inputs ({shown}): a float64 "
            "intermediate overflowed; reduce the magnitude of the coordinates, t or parameters"
        )
    return z[()]


# --------------------------------------------------------------------------------------------
# The paper's angle
# --------------------------------------------------------------------------------------------


def paper_angle(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The paper's angle ``arctan(y/x)``, made well defined everywhere.

    Parameters
    ----------
    x, y : array_like of float
        Region-local coordinates, broadcast together; shape ``S`` after broadcasting.

    Returns
    -------
    ndarray of float, shape ``S``
        ``arctan(y/x)`` literally for every ``x != 0`` (for ``x < 0`` as well, *not* the polar
        angle ``atan2``: the value is odd in ``y`` and bounded in ``(-pi/2, pi/2)``);
        ``sign(y) * pi/2`` on ``x = 0`` (the limit from ``x > 0``, also for ``x = -0.0``);
        ``0`` at the origin.  Values are in ``[-pi/2, pi/2]``.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    nonzero = x != 0
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        ratio = np.divide(y, x, out=np.zeros(np.broadcast_shapes(x.shape, y.shape)), where=nonzero)
        theta = np.where(nonzero, np.arctan(ratio), np.sign(y) * (np.pi / 2))
    return theta


# --------------------------------------------------------------------------------------------
# The six basic pattern functions
# --------------------------------------------------------------------------------------------


def forehead(x, y, t, *, alpha, beta):
    """Forehead wrinkles: ``z = exp(alpha * |sin((x^2+y^2) - t*sin(th)) - sin(beta*th)|)``.

    ``th = arctan(y/x)`` is the paper's angle (:func:`paper_angle`): literal ``arctan(y/x)`` for
    ``x != 0`` including ``x < 0``, ``sign(y)*pi/2`` on ``x = 0``, 0 at the origin.

    Parameters
    ----------
    x, y : array_like of float
        Region-local coordinates, finite; broadcast with ``t`` to shape ``S``.
    t : float or array_like of float
        Time, any finite value.
    alpha : float
        Controls depth of wrinkles; ``|alpha| <= FOREHEAD_ALPHA_MAX`` (350) so that ``exp`` cannot
        overflow.  Negative ``alpha`` turns ridges into grooves.
    beta : float
        Describes the style of wrinkles; any finite value.

    Returns
    -------
    ndarray of float, shape ``S``
        Height ``z``.  The absolute value lies in ``[0, 2]``, so ``1 <= z <= exp(2*alpha)`` for
        ``alpha >= 0`` (the minimum 1 is reached in every direction) and
        ``exp(2*alpha) <= z <= 1`` for ``alpha < 0``: the pattern sits on a constant offset of
        about 1, see :func:`baseline`.

    Raises
    ------
    TypeError
        A parameter or coordinate is not a real number.
    fxgen.errors.InputError
        (a ``ValueError``) NaN/infinite input, ``alpha`` out of range, or float64 overflow.
    """
    p = {"alpha": _check_param("forehead", "alpha", alpha),
         "beta": _check_param("forehead", "beta", beta)}
    x, y, t = (_as_coords("forehead", n, v) for n, v in (("x", x), ("y", y), ("t", t)))
    th = paper_angle(x, y)
    with np.errstate(over="ignore", invalid="ignore"):
        inner = np.abs(np.sin((x * x + y * y) - t * np.sin(th)) - np.sin(p["beta"] * th))
        z = np.exp(p["alpha"] * inner)
    return _finish("forehead", z, p)


def eye_corner(x, y, t, *, alpha, beta, gamma):
    """Eye-corner wrinkles: ``z = alpha * exp(beta * |sqrt(x^2+y^2) - t*sin(gamma*th)|)``.

    The print reads ``sqrt(k^2 + y^2)``; ``k`` is taken to be ``x`` (no ``k`` is defined in the
    paper, and the other radial patterns use ``sqrt(x^2 + y^2)``).  ``th = arctan(y/x)`` is the
    paper's angle (:func:`paper_angle`): literal for ``x != 0`` including ``x < 0``,
    ``sign(y)*pi/2`` on ``x = 0``, 0 at the origin.

    Parameters
    ----------
    x, y : array_like of float
        Region-local coordinates, finite; broadcast with ``t`` to shape ``S``.
    t : float or array_like of float
        Time, any finite value.
    alpha : float
        Describes depth of eye corner wrinkles (the height scales linearly); any finite value.
    beta : float
        A preset constant (the exponential rate); any finite value.
    gamma : float
        Controls the number of eye corner wrinkles: on a circle of radius ``r > |t|`` the height
        has ``gamma/2`` angular lobes over the half plane ``x > 0`` (``th`` spans ``pi``);
        any finite value.

    Returns
    -------
    ndarray of float, shape ``S``
        Height ``z``; ``z/alpha >= 1`` for ``beta >= 0`` and grows like ``exp(beta*r)``.

    Raises
    ------
    TypeError
        A parameter or coordinate is not a real number.
    fxgen.errors.InputError
        (a ``ValueError``) NaN/infinite input, or ``log|alpha| + beta*|...|`` above the float64
        limit (about 709.78) somewhere: the exponential would overflow.  Keep ``beta * (r + |t|)``
        moderate.
    """
    p = {"alpha": _check_param("eye_corner", "alpha", alpha),
         "beta": _check_param("eye_corner", "beta", beta),
         "gamma": _check_param("eye_corner", "gamma", gamma)}
    x, y, t = (_as_coords("eye_corner", n, v) for n, v in (("x", x), ("y", y), ("t", t)))
    shape = np.broadcast_shapes(x.shape, y.shape, t.shape)
    if p["alpha"] == 0.0:
        return _finish("eye_corner", np.zeros(shape), p)
    th = paper_angle(x, y)
    with np.errstate(over="ignore", invalid="ignore"):
        expo = p["beta"] * np.abs(np.hypot(x, y) - t * np.sin(p["gamma"] * th))
        expo = np.broadcast_to(expo, shape)
        limit = _LOG_FLOAT_MAX - np.log(abs(p["alpha"]))
        worst = float(np.max(expo)) if expo.size else 0.0
        if not worst <= limit:  # also catches NaN from an overflowed intermediate
            raise InputError(
                f"eye_corner: exp overflows: beta*|sqrt(x^2+y^2) - t*sin(gamma*th)| reaches "
                f"{worst:g} > {limit:g} (alpha={alpha!r}, beta={beta!r}, gamma={gamma!r}); "
                "reduce beta or the coordinate / time scale"
            )
        z = p["alpha"] * np.exp(expo)
    return _finish("eye_corner", z, p)


def cheek(x, y, t, *, alpha, beta):
    """Cheek wrinkles: ``z = alpha * sin(beta * sqrt(x^2 + y^2) + t)``.

    Parameters
    ----------
    x, y : array_like of float
        Region-local coordinates, finite; broadcast with ``t`` to shape ``S``.
    t : float or array_like of float
        Time (a phase: rings travel inward for increasing ``t`` when ``beta > 0``); any finite value.
    alpha : float
        Describes depth of cheek wrinkles: the amplitude, ``|z| <= |alpha|``; any finite value.
    beta : float
        Controls the number of cheek wrinkles: concentric rings of radial wavelength
        ``2*pi/|beta|``; any finite value.

    Returns
    -------
    ndarray of float, shape ``S``
        Height ``z`` in ``[-|alpha|, |alpha|]``; no singular points (the origin is a cone tip).

    Raises
    ------
    TypeError
        A parameter or coordinate is not a real number.
    fxgen.errors.InputError
        (a ``ValueError``) NaN/infinite input or float64 overflow of ``beta * r``.
    """
    p = {"alpha": _check_param("cheek", "alpha", alpha),
         "beta": _check_param("cheek", "beta", beta)}
    x, y, t = (_as_coords("cheek", n, v) for n, v in (("x", x), ("y", y), ("t", t)))
    with np.errstate(over="ignore", invalid="ignore"):
        z = p["alpha"] * np.sin(p["beta"] * np.hypot(x, y) + t)
    return _finish("cheek", z, p)


def frown(x, y, t, *, alpha, beta):
    """Frown wrinkles: ``z = alpha * sin(x * y / (beta + t))``.

    The print divides by ``beta + t``, singular at ``beta + t = 0``.  Decision: ``beta`` must be
    ``> 0`` (it is the spacing scale of the wrinkles) and ``beta + t > 0`` must hold for every
    ``t`` given; otherwise :class:`~fxgen.errors.InputError` is raised (no clamping: a vanishing
    spacing has no meaningful surface).

    Parameters
    ----------
    x, y : array_like of float
        Region-local coordinates, finite; broadcast with ``t`` to shape ``S``.
    t : float or array_like of float
        Time, finite, with ``t > -beta`` everywhere.
    alpha : float
        Controls depth of frown wrinkles: the amplitude, ``|z| <= |alpha|``; any finite value.
    beta : float
        Controls distance between wrinkles, ``beta > 0``: the zero lines are the hyperbolas
        ``x*y = k*pi*(beta + t)``, so larger ``beta`` spreads the wrinkles farther apart (along the
        diagonal ``x = y = s`` the ``k``-th zero is at ``s = sqrt(k*pi*(beta + t))``).

    Returns
    -------
    ndarray of float, shape ``S``
        Height ``z`` in ``[-|alpha|, |alpha|]``.

    Raises
    ------
    TypeError
        A parameter or coordinate is not a real number.
    fxgen.errors.InputError
        (a ``ValueError``) NaN/infinite input, ``beta <= 0``, ``beta + t <= 0`` or overflow.
    """
    p = {"alpha": _check_param("frown", "alpha", alpha),
         "beta": _check_param("frown", "beta", beta)}
    x, y, t = (_as_coords("frown", n, v) for n, v in (("x", x), ("y", y), ("t", t)))
    denom = p["beta"] + t
    if denom.size and float(np.min(denom)) <= 0.0:
        raise InputError(
            f"frown: beta + t must be > 0 everywhere (the wrinkle spacing), got beta={beta!r} "
            f"and min t = {float(np.min(t))!r}"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        z = p["alpha"] * np.sin(x * y / denom)
    return _finish("frown", z, p)


def dimple(x, y, t):
    """Dimple: ``z = log(max(x^2 + y^2 + t, DIMPLE_ARG_FLOOR))``.

    The printed ``log(x^2 + y^2 + t)`` is ``-inf`` at the origin for ``t = 0`` and undefined where
    the argument is negative.  Decisions: ``t`` must be ``>= 0`` (time; negative ``t`` raises),
    and the argument is clamped to the module constant :data:`DIMPLE_ARG_FLOOR` (1e-6), which
    only changes the surface within radius ``sqrt(DIMPLE_ARG_FLOOR - t)`` of the origin when
    ``t < DIMPLE_ARG_FLOOR``; elsewhere the printed formula is exact.

    Parameters
    ----------
    x, y : array_like of float
        Region-local coordinates, finite; broadcast with ``t`` to shape ``S``.
    t : float or array_like of float
        Time, finite, ``t >= 0``; the depth at the centre is ``log(max(t, DIMPLE_ARG_FLOOR))``.

    Returns
    -------
    ndarray of float, shape ``S``
        Height ``z``: deepest at the centre, increasing monotonically with the radius
        (``z >= log(max(t, DIMPLE_ARG_FLOOR))``).

    Raises
    ------
    TypeError
        A coordinate is not a real number.
    fxgen.errors.InputError
        (a ``ValueError``) NaN/infinite input, negative ``t`` or overflow of ``x^2 + y^2``.
    """
    x, y, t = (_as_coords("dimple", n, v) for n, v in (("x", x), ("y", y), ("t", t)))
    if t.size and float(np.min(t)) < 0.0:
        raise InputError(f"dimple: t must be >= 0, got min t = {float(np.min(t))!r}")
    with np.errstate(over="ignore", invalid="ignore"):
        z = np.log(np.maximum(x * x + y * y + t, DIMPLE_ARG_FLOOR))
    return _finish("dimple", z, {})


def eye_pouch(x, y, t, *, alpha, beta, gamma):
    """Eye pouch trembling: ``z = |cos(x + alpha*t) + cos(y + beta*t)|^gamma / max(t, t_min)``.

    Decisions on the printed ``|(cos(x + alpha*t) + cos(y + beta*t))^gamma| / t``:

    * ``|b^gamma|`` is read as ``|b|^gamma``.  The two agree wherever ``b^gamma`` is real (any
      ``b >= 0``, or integer ``gamma``), and for ``b < 0`` with fractional ``gamma`` ``|b|^gamma``
      is the modulus of the principal complex power, so the reading is exact there too.
    * ``gamma`` must lie in ``[0, EYE_POUCH_GAMMA_MAX]``: negative ``gamma`` is infinite where
      ``b = 0``; ``gamma = 0`` gives the flat ``1 / t`` (with ``0^0 = 1``).
    * ``t`` must be ``>= 0`` (negative time would turn the pouch inside out; it raises) and the
      divisor is clamped: ``t_min = EYE_POUCH_T_MIN`` (1e-3).  The phases use ``t`` unclamped.

    Parameters
    ----------
    x, y : array_like of float
        Region-local coordinates, finite; broadcast with ``t`` to shape ``S``.
    t : float or array_like of float
        Time, finite, ``t >= 0``.
    alpha, beta : float
        Describe trembling styles: the phase speeds of the two cosine waves along ``x`` and
        ``y``; any finite values.
    gamma : float
        Controls the height of the trembling skin that is sticking out, in
        ``[0, EYE_POUCH_GAMMA_MAX]``: the peaks (``|b| = 2``) are ``2^gamma / t`` high, so larger
        ``gamma`` raises them, while skin with ``|b| < 1`` is flattened towards 0.

    Returns
    -------
    ndarray of float, shape ``S``
        Height ``z`` in ``[0, 2^gamma / max(t, t_min)]``; it decays like ``1/t`` in time.

    Raises
    ------
    TypeError
        A parameter or coordinate is not a real number.
    fxgen.errors.InputError
        (a ``ValueError``) NaN/infinite input, ``gamma`` out of range, negative ``t``, overflow.
    """
    p = {"alpha": _check_param("eye_pouch", "alpha", alpha),
         "beta": _check_param("eye_pouch", "beta", beta),
         "gamma": _check_param("eye_pouch", "gamma", gamma)}
    x, y, t = (_as_coords("eye_pouch", n, v) for n, v in (("x", x), ("y", y), ("t", t)))
    if t.size and float(np.min(t)) < 0.0:
        raise InputError(f"eye_pouch: t must be >= 0, got min t = {float(np.min(t))!r}")
    with np.errstate(over="ignore", invalid="ignore"):
        b = np.cos(x + p["alpha"] * t) + np.cos(y + p["beta"] * t)
        z = np.power(np.abs(b), p["gamma"]) / np.maximum(t, EYE_POUCH_T_MIN)
    return _finish("eye_pouch", z, p)


# --------------------------------------------------------------------------------------------
# Registry, dispatcher, offsets
# --------------------------------------------------------------------------------------------

PATTERNS: dict[str, PatternInfo] = {
    "forehead": PatternInfo(
        name="forehead",
        func=forehead,
        params=tuple(PATTERN_PARAMETERS["forehead"]),
        meanings={"alpha": "controls depth of wrinkles",
                  "beta": "describes the style of wrinkles"},
        ranges=PATTERN_PARAMETERS["forehead"],
        formula="exp(alpha*|sin((x^2+y^2) - t*sin(arctan(y/x))) - sin(beta*arctan(y/x))|)",
    ),
    "eye_corner": PatternInfo(
        name="eye_corner",
        func=eye_corner,
        params=tuple(PATTERN_PARAMETERS["eye_corner"]),
        meanings={"alpha": "describes depth of eye corner wrinkles",
                  "beta": "a preset constant",
                  "gamma": "controls the number of eye corner wrinkles"},
        ranges=PATTERN_PARAMETERS["eye_corner"],
        formula="alpha*exp(beta*|sqrt(x^2+y^2) - t*sin(gamma*arctan(y/x))|)",
    ),
    "cheek": PatternInfo(
        name="cheek",
        func=cheek,
        params=tuple(PATTERN_PARAMETERS["cheek"]),
        meanings={"alpha": "describes depth of cheek wrinkles",
                  "beta": "controls the number of cheek wrinkles"},
        ranges=PATTERN_PARAMETERS["cheek"],
        formula="alpha*sin(beta*sqrt(x^2+y^2) + t)",
    ),
    "frown": PatternInfo(
        name="frown",
        func=frown,
        params=tuple(PATTERN_PARAMETERS["frown"]),
        meanings={"alpha": "controls depth of frown wrinkles",
                  "beta": "controls distance between wrinkles"},
        ranges=PATTERN_PARAMETERS["frown"],
        formula="alpha*sin(x*y/(beta + t))",
        t_domain="finite t with beta + t > 0",
    ),
    "dimple": PatternInfo(
        name="dimple",
        func=dimple,
        params=tuple(PATTERN_PARAMETERS["dimple"]),
        ranges=PATTERN_PARAMETERS["dimple"],
        formula="log(max(x^2 + y^2 + t, DIMPLE_ARG_FLOOR))",
        t_domain="finite t >= 0",
    ),
    "eye_pouch": PatternInfo(
        name="eye_pouch",
        func=eye_pouch,
        params=tuple(PATTERN_PARAMETERS["eye_pouch"]),
        meanings={"alpha": "describes trembling styles",
                  "beta": "describes trembling styles",
                  "gamma": "controls the height of the trembling skin that is sticking out"},
        ranges=PATTERN_PARAMETERS["eye_pouch"],
        formula="|cos(x + alpha*t) + cos(y + beta*t)|^gamma / max(t, EYE_POUCH_T_MIN)",
        t_domain="finite t >= 0",
    ),
}


def _lookup(name: object, params: Mapping[str, object]) -> PatternInfo:
    """Validate a pattern name and the set of parameter names."""
    if not isinstance(name, str):
        raise TypeError(f"pattern name must be a str, got {name!r} ({type(name).__name__})")
    info = PATTERNS.get(name)
    if info is None:
        raise InputError(
            f"unknown pattern {name!r}; valid patterns: {', '.join(sorted(PATTERNS))}"
        )
    expected = set(info.params)
    unknown = sorted(set(params) - expected)
    missing = [p for p in info.params if p not in params]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"unknown parameter(s) {', '.join(unknown)}")
        if missing:
            parts.append(f"missing parameter(s) {', '.join(missing)}")
        want = ", ".join(info.params) if info.params else "none"
        raise InputError(f"pattern {name!r}: {'; '.join(parts)}; expected parameters: {want}")
    return info


def evaluate(name: str, x, y, t, **params) -> np.ndarray:
    """Evaluate the basic pattern ``name`` at ``(x, y, t)``.

    Parameters
    ----------
    name : str
        A key of :data:`PATTERNS`.
    x, y : array_like of float
        Region-local coordinates; broadcast with ``t`` to shape ``S``.
    t : float or array_like of float
        Time.
    **params : float
        Exactly the parameters listed in ``PATTERNS[name].params``.

    Returns
    -------
    ndarray of float, shape ``S``
        The height ``z`` (a NumPy scalar when all inputs are scalars).

    Raises
    ------
    TypeError
        ``name`` is not a str, or a value is not a real number.
    fxgen.errors.InputError
        (a ``ValueError``) unknown ``name`` (the message lists the valid ones), unknown or missing
        parameter names (the message lists the expected ones), or any error of the pattern.
    """
    info = _lookup(name, params)
    return info.func(x, y, t, **params)


def baseline_points(n: int = BASELINE_GRID_N, extent: float = BASELINE_EXTENT):
    """Cell midpoints of an ``n x n`` grid on ``[-extent, extent]^2``.

    Parameters
    ----------
    n : int
        Cells per side, ``>= 1``.
    extent : float
        Half side of the square, ``> 0``.

    Returns
    -------
    x, y : ndarray of float, shape ``(n*n,)``
        Sample coordinates; none lies on ``x = 0`` for even ``n``.
    """
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise InputError(f"baseline_points: n must be an integer >= 1, got {n!r}")
    if not (isinstance(extent, numbers.Real) and np.isfinite(extent) and extent > 0):
        raise InputError(f"baseline_points: extent must be a finite number > 0, got {extent!r}")
    c = (np.arange(n) + 0.5) / n * (2.0 * extent) - extent
    gx, gy = np.meshgrid(c, c, indexing="xy")
    return gx.ravel(), gy.ravel()


def baseline(name: str, t, *, points=None, reduce: str = "mean", **params) -> np.ndarray:
    """Constant offset of a pattern: its mean (or minimum) over sample points, per time.

    Layering code may subtract this from ``evaluate(name, x, y, t, **params)`` so that a wrinkle
    layer does not inflate its region (e.g. the forehead pattern is ``>= 1`` for ``alpha >= 0``).
    ``reduce="mean"`` makes the layer's average displacement over the samples zero;
    ``reduce="min"`` makes it non-negative there.  Which to use is the caller's decision.

    Parameters
    ----------
    name : str
        A key of :data:`PATTERNS`.
    t : float or array_like of float
        Time(s), shape ``T`` (``()`` for a scalar).
    points : tuple of (array_like, array_like), optional
        Sample coordinates ``(x, y)``, broadcast together and flattened to ``P`` samples
        (``P >= 1``).  Default: :func:`baseline_points` (64 x 64 midpoints of ``[-1, 1]^2``).
        Pass the region's own vertices in local coordinates for an offset matched to the mesh.
    reduce : {"mean", "min"}
        Reduction over the samples.
    **params : float
        Exactly the parameters of the pattern.

    Returns
    -------
    ndarray of float, shape ``T``
        The offset for each time (a NumPy scalar for scalar ``t``).
    """
    info = _lookup(name, params)
    if reduce not in ("mean", "min"):
        raise InputError(f"baseline: reduce must be 'mean' or 'min', got {reduce!r}")
    if points is None:
        px, py = baseline_points()
    else:
        try:
            px, py = points
        except (TypeError, ValueError) as exc:
            raise InputError("baseline: points must be a pair (x, y) of arrays") from exc
        px = _as_coords(name, "points x", px)
        py = _as_coords(name, "points y", py)
        px, py = (a.ravel() for a in np.broadcast_arrays(px, py))
    if px.size == 0:
        raise InputError("baseline: points must contain at least one sample")
    tt = _as_coords(name, "t", t)
    z = info.func(px, py, tt[..., None], **params)  # shape T + (P,)
    out = z.mean(axis=-1) if reduce == "mean" else z.min(axis=-1)
    return np.asarray(out)[()]
