"""Tests of fxgen.patterns: the six basic pattern functions of Lin & Cheng section 3."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fxgen import patterns as P
from fxgen.errors import InputError
from fxgen.spec.expression import FOREHEAD_ALPHA_MAX

# Points with x > 0, where the printed formulas are defined literally.
POINTS = [(0.3, 0.7, 0.5), (1.1, -0.4, 2.0), (0.05, 0.9, 0.0), (2.5, 1.5, 3.7)]

PARAMS = {
    "forehead": {"alpha": 1.2, "beta": 3.0},
    "eye_corner": {"alpha": 0.8, "beta": 0.6, "gamma": 5.0},
    "cheek": {"alpha": 0.4, "beta": 7.0},
    "frown": {"alpha": 0.9, "beta": 0.5},
    "dimple": {},
    "eye_pouch": {"alpha": 1.3, "beta": -0.7, "gamma": 2.5},
}


# ---------------------------------------------------------------- literal formulas (math.*)


def ref_forehead(x, y, t, alpha, beta):
    th = math.atan(y / x)
    return math.exp(alpha * abs(math.sin((x**2 + y**2) - t * math.sin(th)) - math.sin(beta * th)))


def ref_eye_corner(x, y, t, alpha, beta, gamma):
    th = math.atan(y / x)
    return alpha * math.exp(beta * abs(math.sqrt(x**2 + y**2) - t * math.sin(gamma * th)))


def ref_cheek(x, y, t, alpha, beta):
    return alpha * math.sin(beta * math.sqrt(x**2 + y**2) + t)


def ref_frown(x, y, t, alpha, beta):
    return alpha * math.sin(x * y / (beta + t))


def ref_dimple(x, y, t):
    return math.log(x**2 + y**2 + t)


def ref_eye_pouch(x, y, t, alpha, beta, gamma):
    b = math.cos(x + alpha * t) + math.cos(y + beta * t)
    return abs(b) ** gamma / t


REFS = {
    "forehead": ref_forehead,
    "eye_corner": ref_eye_corner,
    "cheek": ref_cheek,
    "frown": ref_frown,
    "dimple": ref_dimple,
    "eye_pouch": ref_eye_pouch,
}


@pytest.mark.parametrize("name", sorted(REFS))
@pytest.mark.parametrize("x,y,t", POINTS)
def test_matches_printed_formula(name, x, y, t):
    if name in ("eye_pouch",) and t == 0.0:
        t = 0.25  # the printed formula divides by t
    if name == "dimple" and t == 0.0:
        t = 0.1
    expected = REFS[name](x, y, t, **PARAMS[name])
    got = getattr(P, name)(x, y, t, **PARAMS[name])
    assert np.isscalar(got) or np.ndim(got) == 0
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-14)
    assert P.evaluate(name, x, y, t, **PARAMS[name]) == pytest.approx(expected, rel=1e-12, abs=1e-14)


def test_hand_values_at_reference_point():
    # (0.3, 0.7, t=0.5) written out once more, term by term
    x, y, t = 0.3, 0.7, 0.5
    th = math.atan(0.7 / 0.3)
    assert P.forehead(x, y, t, alpha=2.0, beta=1.5) == pytest.approx(
        math.exp(2.0 * abs(math.sin(0.58 - 0.5 * math.sin(th)) - math.sin(1.5 * th))), rel=1e-13)
    assert P.eye_corner(x, y, t, alpha=0.5, beta=1.0, gamma=3.0) == pytest.approx(
        0.5 * math.exp(abs(math.sqrt(0.58) - 0.5 * math.sin(3.0 * th))), rel=1e-13)
    assert P.cheek(x, y, t, alpha=0.2, beta=4.0) == pytest.approx(
        0.2 * math.sin(4.0 * math.sqrt(0.58) + 0.5), rel=1e-13)
    assert P.frown(x, y, t, alpha=1.5, beta=0.25) == pytest.approx(
        1.5 * math.sin(0.21 / 0.75), rel=1e-13)
    assert P.dimple(x, y, t) == pytest.approx(math.log(1.08), rel=1e-13)
    assert P.eye_pouch(x, y, t, alpha=1.0, beta=2.0, gamma=3.0) == pytest.approx(
        abs((math.cos(0.8) + math.cos(1.7)) ** 3) / 0.5, rel=1e-13)


# ---------------------------------------------------------------- singular / ambiguous cases


def test_paper_angle_conventions():
    x = np.array([0.5, -0.5, 0.0, -0.0, 0.0, 0.0, 1e-300, -2.0])
    y = np.array([0.5, 0.5, 2.0, 2.0, -3.0, 0.0, 1.0, 0.0])
    th = P.paper_angle(x, y)
    np.testing.assert_allclose(
        th, [math.pi / 4, -math.pi / 4, math.pi / 2, math.pi / 2, -math.pi / 2, 0.0,
             math.pi / 2, 0.0])
    assert np.all(np.abs(th) <= math.pi / 2)


def dense_grid():
    c = np.concatenate([np.linspace(-3.0, 3.0, 61), [0.0, -0.0, 1e-12, -1e-12]])
    return np.meshgrid(c, c, indexing="ij")


@pytest.mark.parametrize("name", sorted(PARAMS))
@pytest.mark.parametrize("t", [0.0, 1e-9, 0.5, 3.0])
def test_finite_on_dense_grid(name, t):
    gx, gy = dense_grid()
    z = P.evaluate(name, gx, gy, t, **PARAMS[name])
    assert z.shape == gx.shape
    assert np.all(np.isfinite(z))


@pytest.mark.parametrize("name", ["forehead", "eye_corner", "cheek"])
def test_negative_time_allowed_where_defined(name):
    gx, gy = dense_grid()
    z = P.evaluate(name, gx, gy, -1.5, **PARAMS[name])
    assert np.all(np.isfinite(z))


def test_x_zero_is_limit_from_positive_x():
    y = np.array([0.4, -0.9])
    for name in ("forehead", "eye_corner"):
        at0 = P.evaluate(name, 0.0, y, 0.7, **PARAMS[name])
        near = P.evaluate(name, 1e-10, y, 0.7, **PARAMS[name])
        np.testing.assert_allclose(at0, near, rtol=1e-8)
        np.testing.assert_array_equal(at0, P.evaluate(name, -0.0, y, 0.7, **PARAMS[name]))


def test_negative_x_uses_literal_arctan():
    # arctan(y/x) for x < 0 equals the angle at (-x, -y): the surfaces are point-symmetric
    x, y, t = -0.6, 0.35, 0.8
    for name in ("forehead", "eye_corner"):
        assert P.evaluate(name, x, y, t, **PARAMS[name]) == pytest.approx(
            P.evaluate(name, -x, -y, t, **PARAMS[name]), rel=1e-13)
    th = math.atan(y / x)
    a, b = PARAMS["forehead"]["alpha"], PARAMS["forehead"]["beta"]
    assert P.forehead(x, y, t, alpha=a, beta=b) == pytest.approx(
        math.exp(a * abs(math.sin(x * x + y * y - t * math.sin(th)) - math.sin(b * th))))


def test_dimple_at_t_zero():
    z0 = P.dimple(0.0, 0.0, 0.0)
    assert np.isfinite(z0)
    assert z0 == pytest.approx(math.log(P.DIMPLE_ARG_FLOOR))
    # away from the origin the floor does not touch the printed formula
    assert P.dimple(0.3, 0.4, 0.0) == pytest.approx(math.log(0.25))
    z = P.dimple(np.linspace(-1, 1, 101), 0.0, 0.0)
    assert np.all(np.isfinite(z))


def test_dimple_negative_t_raises():
    with pytest.raises(ValueError, match="dimple: t must be >= 0"):
        P.dimple(0.1, 0.1, -0.5)


def test_eye_pouch_at_t_zero():
    z = P.eye_pouch(0.0, 0.0, 0.0, alpha=1.0, beta=1.0, gamma=2.0)
    assert np.isfinite(z)
    assert z == pytest.approx(4.0 / P.EYE_POUCH_T_MIN)
    zz = P.eye_pouch(*dense_grid(), 0.0, alpha=1.0, beta=1.0, gamma=2.0)
    assert np.all(np.isfinite(zz)) and np.all(zz >= 0)


def test_eye_pouch_fractional_gamma_negative_base():
    # b = cos(pi) + cos(pi) = -2 < 0 with gamma = 0.5: |b^gamma| = |b|^gamma = sqrt(2)
    z = P.eye_pouch(math.pi, math.pi, 1.0, alpha=0.0, beta=0.0, gamma=0.5)
    assert z == pytest.approx(math.sqrt(2.0))
    assert z == pytest.approx(abs(complex(-2.0) ** 0.5))


def test_eye_pouch_negative_t_raises():
    with pytest.raises(ValueError, match="t must be >= 0"):
        P.eye_pouch(0.0, 0.0, -1.0, alpha=1.0, beta=1.0, gamma=1.0)


def test_frown_singular_denominator_raises():
    with pytest.raises(ValueError, match="beta"):
        P.frown(0.1, 0.2, np.array([0.0, -0.5]), alpha=1.0, beta=0.5)
    with pytest.raises(ValueError, match="beta"):
        P.frown(0.1, 0.2, 0.0, alpha=1.0, beta=0.0)
    with pytest.raises(ValueError, match="beta"):
        P.frown(0.1, 0.2, 1.0, alpha=1.0, beta=-0.5)


def test_forehead_alpha_range_and_overflow():
    z = P.forehead(*dense_grid(), 0.3, alpha=FOREHEAD_ALPHA_MAX, beta=2.0)
    assert np.all(np.isfinite(z))
    with pytest.raises(ValueError, match="alpha"):
        P.forehead(0.1, 0.2, 0.0, alpha=FOREHEAD_ALPHA_MAX + 1, beta=1.0)


def test_eye_corner_overflow_raises_not_inf():
    with pytest.raises(ValueError, match="overflow"):
        P.eye_corner(1000.0, 0.0, 0.0, alpha=1.0, beta=10.0, gamma=1.0)
    # alpha = 0 is exactly zero, no 0 * inf
    z = P.eye_corner(np.array([1.0, 2.0]), 0.0, 0.0, alpha=0.0, beta=1e3, gamma=1.0)
    np.testing.assert_array_equal(z, [0.0, 0.0])


def test_overflow_of_intermediate_raises():
    with pytest.raises(ValueError, match="not finite"):
        P.cheek(1e200, 1e200, 0.0, alpha=1.0, beta=1e200)


# ---------------------------------------------------------------- broadcasting


@pytest.mark.parametrize("name", sorted(PARAMS))
def test_broadcasting_matches_scalar_calls(name):
    rng = np.random.default_rng(1)
    x = rng.uniform(-2, 2, size=(3, 1, 1))
    y = rng.uniform(-2, 2, size=(1, 4, 1))
    t = rng.uniform(0.1, 2.0, size=(1, 1, 2))
    z = P.evaluate(name, x, y, t, **PARAMS[name])
    assert z.shape == (3, 4, 2)
    for i, j, k in np.ndindex(z.shape):
        s = P.evaluate(name, float(x[i, 0, 0]), float(y[0, j, 0]), float(t[0, 0, k]), **PARAMS[name])
        assert z[i, j, k] == pytest.approx(s, rel=1e-13, abs=1e-15)
    # scalar t against a 2-d grid
    z2 = P.evaluate(name, x[:, :, 0], y[:, :, 0], 0.75, **PARAMS[name])
    assert z2.shape == (3, 4)
    np.testing.assert_allclose(
        z2, P.evaluate(name, x[:, :, 0], y[:, :, 0], np.full((3, 4), 0.75), **PARAMS[name]))


def test_integer_and_list_inputs():
    z = P.cheek([1, 2], [0, 0], 0, alpha=1, beta=2)
    np.testing.assert_allclose(z, [math.sin(2.0), math.sin(4.0)])


# ---------------------------------------------------------------- the parameters do what the paper says


def test_cheek_amplitude_and_wavelength():
    r = np.linspace(0.0, 6.0, 60001)
    z1 = P.cheek(r, 0.0, 0.0, alpha=1.0, beta=3.0)
    np.testing.assert_allclose(P.cheek(r, 0.0, 0.0, alpha=2.5, beta=3.0), 2.5 * z1, rtol=1e-13)
    assert np.max(np.abs(z1)) == pytest.approx(1.0, abs=1e-6)
    for beta in (2.0, 3.0, 5.0):
        z = P.cheek(r, 0.0, 0.0, alpha=1.0, beta=beta)
        interior = (z[1:-1] > z[:-2]) & (z[1:-1] >= z[2:])
        peaks = r[1:-1][interior]
        assert len(peaks) >= 2
        np.testing.assert_allclose(np.diff(peaks), 2 * math.pi / beta, atol=2e-4)
        # the same along a diagonal: the rings are radial
        d = r / math.sqrt(2.0)
        np.testing.assert_allclose(P.cheek(d, d, 0.0, alpha=1.0, beta=beta), z, atol=1e-12)


def test_frown_amplitude_and_spacing():
    s = np.linspace(0.0, 4.0, 40001)
    z1 = P.frown(s, s, 0.3, alpha=1.0, beta=0.7)
    np.testing.assert_allclose(P.frown(s, s, 0.3, alpha=-3.0, beta=0.7), -3.0 * z1, rtol=1e-13)

    def zero_crossings(beta, t=0.3):
        z = P.frown(s, s, t, alpha=1.0, beta=beta)
        idx = np.nonzero(np.sign(z[1:]) * np.sign(z[:-1]) < 0)[0]
        return s[idx]

    first = []
    for beta in (0.2, 0.7, 1.5):
        zc = zero_crossings(beta)
        assert zc[0] == pytest.approx(math.sqrt(math.pi * (beta + 0.3)), abs=2e-4)
        first.append((zc[0], len(zc)))
    # larger beta: wrinkles farther apart (first zero farther out, fewer wrinkles in the window)
    assert first[0][0] < first[1][0] < first[2][0]
    assert first[0][1] > first[1][1] > first[2][1]


def test_eye_corner_gamma_sets_lobes_alpha_scales():
    th = np.linspace(-math.pi / 2 + 1e-6, math.pi / 2 - 1e-6, 20001)
    r, t = 1.0, 0.5  # r > |t|: z = alpha*e^{beta r}*e^{-beta t sin(gamma th)}
    x, y = r * np.cos(th), r * np.sin(th)
    for gamma in (4.0, 6.0, 8.0, 12.0):
        z = P.eye_corner(x, y, t, alpha=1.0, beta=2.0, gamma=gamma)
        interior = (z[1:-1] > z[:-2]) & (z[1:-1] >= z[2:])
        assert interior.sum() == int(gamma // 2)
    z = P.eye_corner(x, y, t, alpha=1.0, beta=2.0, gamma=5.0)
    np.testing.assert_allclose(P.eye_corner(x, y, t, alpha=0.3, beta=2.0, gamma=5.0), 0.3 * z,
                               rtol=1e-13)


def test_forehead_alpha_deepens():
    gx, gy = np.meshgrid(np.linspace(0.05, 2.0, 120), np.linspace(-2.0, 2.0, 120))
    spans = []
    for alpha in (0.5, 1.0, 2.0):
        z = P.forehead(gx, gy, 0.4, alpha=alpha, beta=3.0)
        assert z.min() >= 1.0  # exp(alpha*|...|) >= 1 for alpha >= 0
        spans.append(z.max() - z.min())
    assert spans[0] < spans[1] < spans[2]
    assert P.forehead(gx, gy, 0.4, alpha=2.0, beta=3.0).max() <= math.exp(4.0)


def test_eye_pouch_gamma_height():
    a, b, t = 1.3, -0.7, 0.8
    # the peak |b| = 2 sits where both cosines are 1: x = -alpha*t, y = -beta*t
    px, py = -a * t, -b * t
    heights = [P.eye_pouch(px, py, t, alpha=a, beta=b, gamma=g) for g in (1.0, 2.0, 3.0)]
    np.testing.assert_allclose(heights, [2.0 / t, 4.0 / t, 8.0 / t], rtol=1e-12)
    # skin with |b| < 1 is flattened by larger gamma
    qx, qy = -a * t + math.pi / 2, -b * t + 2.0  # b = 0 + cos(2) ~ -0.416
    low = [P.eye_pouch(qx, qy, t, alpha=a, beta=b, gamma=g) for g in (1.0, 2.0, 3.0)]
    assert low[0] > low[1] > low[2]
    # the height decays like 1/t
    g = np.array([0.1, 0.7])
    for tt in (0.5, 2.0):
        zz = P.eye_pouch(g - a * tt, g - b * tt, tt, alpha=a, beta=b, gamma=2.0)
        np.testing.assert_allclose(zz * tt, np.abs(2 * np.cos(g)) ** 2, rtol=1e-12)


def test_dimple_deepest_at_centre():
    r = np.linspace(0.0, 2.0, 201)
    for t in (0.0, 0.05, 1.0):
        z = P.dimple(r, 0.0, t)
        assert np.argmin(z) == 0
        assert np.all(np.diff(z) >= 0)
        assert z[-1] > z[0]
    gx, gy = np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41))
    z = P.dimple(gx, gy, 0.1)
    assert np.unravel_index(np.argmin(z), z.shape) == (20, 20)


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_parameter(bad):
    with pytest.raises(ValueError, match=r"forehead: parameter alpha must be finite, got (nan|inf|-inf)"):
        P.forehead(0.1, 0.2, 0.3, alpha=bad, beta=1.0)
    with pytest.raises(ValueError, match="gamma"):
        P.evaluate("eye_pouch", 0.1, 0.2, 0.3, alpha=1.0, beta=1.0, gamma=bad)


@pytest.mark.parametrize("bad", ["1.0", None, 1j, True, [1.0]])
def test_non_number_parameter(bad):
    with pytest.raises(TypeError, match=r"cheek: parameter beta must be a real number"):
        P.cheek(0.1, 0.2, 0.3, alpha=1.0, beta=bad)


def test_out_of_range_parameter_message():
    with pytest.raises(ValueError, match=r"eye_pouch: parameter gamma=-1\.0 is outside .*\[0, 1000\]"):
        P.eye_pouch(0.1, 0.2, 0.3, alpha=1.0, beta=1.0, gamma=-1.0)
    with pytest.raises(ValueError, match=r"frown: parameter beta=0 is outside .*\(0, inf\)"):
        P.evaluate("frown", 0.1, 0.2, 0.3, alpha=1.0, beta=0)


def test_bad_coordinates():
    with pytest.raises(ValueError, match="x must be finite"):
        P.cheek(np.array([0.0, np.nan]), 0.0, 0.0, alpha=1.0, beta=1.0)
    with pytest.raises(ValueError, match="t must be finite"):
        P.dimple(0.0, 0.0, np.inf)
    with pytest.raises(TypeError, match="y must be real numbers"):
        P.frown(0.0, "a", 0.0, alpha=1.0, beta=1.0)


def test_unknown_name_lists_valid_ones():
    with pytest.raises(ValueError, match="unknown pattern 'chin'") as info:
        P.evaluate("chin", 0.0, 0.0, 0.0)
    for name in P.PATTERNS:
        assert name in str(info.value)
    with pytest.raises(TypeError):
        P.evaluate(3, 0.0, 0.0, 0.0)


def test_missing_and_unknown_parameters():
    with pytest.raises(ValueError, match=r"missing parameter\(s\) beta; expected parameters: alpha, beta"):
        P.evaluate("cheek", 0.0, 0.0, 0.0, alpha=1.0)
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) delta.*expected parameters: alpha, beta, gamma"):
        P.evaluate("eye_corner", 0.0, 0.0, 0.0, alpha=1.0, beta=1.0, gamma=1.0, delta=2.0)
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) alpha; expected parameters: none"):
        P.evaluate("dimple", 0.0, 0.0, 0.0, alpha=1.0)
    with pytest.raises(InputError):
        P.baseline("frown", 0.0, alpha=1.0)


# ---------------------------------------------------------------- registry and baseline


def test_registry_contents():
    assert set(P.PATTERNS) == {"forehead", "eye_corner", "cheek", "frown", "dimple", "eye_pouch"}
    for name, info in P.PATTERNS.items():
        assert info.name == name
        assert info.func is getattr(P, name)
        assert set(info.meanings) == set(info.params) == set(info.ranges)
        assert set(info.params) == set(PARAMS[name])
        assert info.formula
    m = {n: i.meanings for n, i in P.PATTERNS.items()}
    assert m["forehead"]["alpha"] == "controls depth of wrinkles"
    assert m["forehead"]["beta"] == "describes the style of wrinkles"
    assert "number" in m["eye_corner"]["gamma"]
    assert "number" in m["cheek"]["beta"]
    assert "distance between wrinkles" in m["frown"]["beta"]
    assert "trembling styles" in m["eye_pouch"]["alpha"]
    assert "trembling styles" in m["eye_pouch"]["beta"]
    assert "height" in m["eye_pouch"]["gamma"]
    assert P.PATTERNS["dimple"].params == ()


def test_baseline_mean_and_min():
    px, py = P.baseline_points()
    assert px.shape == (P.BASELINE_GRID_N**2,)
    assert not np.any(px == 0)
    p = PARAMS["forehead"]
    b = P.baseline("forehead", 0.4, **p)
    assert np.ndim(b) == 0
    assert b == pytest.approx(P.forehead(px, py, 0.4, **p).mean())
    assert b >= 1.0
    bt = P.baseline("forehead", [0.0, 0.4, 1.0], reduce="min", **p)
    assert bt.shape == (3,)
    assert bt[1] == pytest.approx(P.forehead(px, py, 0.4, **p).min())
    # custom sample points, 2-d, flattened
    gx, gy = np.meshgrid(np.linspace(0.1, 0.5, 5), np.linspace(-0.2, 0.2, 3))
    bc = P.baseline("cheek", 1.0, points=(gx, gy), **PARAMS["cheek"])
    assert bc == pytest.approx(P.cheek(gx, gy, 1.0, **PARAMS["cheek"]).mean())
    # subtracting the mean leaves a zero-mean layer
    z = P.evaluate("eye_pouch", px, py, 0.6, **PARAMS["eye_pouch"])
    assert abs((z - P.baseline("eye_pouch", 0.6, **PARAMS["eye_pouch"])).mean()) < 1e-12
    with pytest.raises(ValueError, match="reduce"):
        P.baseline("dimple", 0.1, reduce="median")
