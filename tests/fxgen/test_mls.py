"""Tests of fxgen.mls: moving least squares with w(d) = 1 / (d^2 + eps^2) (Lin & Cheng §4.2)."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from fxgen.errors import InputError
from fxgen.mls import basis_exponents, moving_least_squares


def _poly(x, exps, coef):
    return np.prod(x[:, None, :] ** exps, axis=-1) @ coef


def _reference(p, f, q, degree, eps, neighbours=None):
    """Slow, obvious MLS: one weighted lstsq per query, raw (unscaled) monomials."""
    exps = basis_exponents(p.shape[1], degree)
    out = []
    for x in q:
        d = np.linalg.norm(p - x, axis=1)
        idx = np.argsort(d, kind="stable")[:neighbours] if neighbours else np.arange(len(p))
        w = 1.0 / (d[idx] ** 2 + eps**2)
        B = np.prod(p[idx][:, None, :] ** exps, axis=-1)
        c, *_ = np.linalg.lstsq(B * np.sqrt(w)[:, None], f[idx] * np.sqrt(w), rcond=None)
        out.append(np.prod(x[None, :] ** exps, axis=-1) @ c)
    return np.array(out)


def test01_basis_size():
    for d in (1, 2, 3):
        for r in range(4):
            e = basis_exponents(d, r)
            assert e.shape == (comb(d + r, r), d)
            assert (e.sum(axis=1) <= r).all() and len(np.unique(e, axis=0)) == len(e)
            assert (e[0] == 0).all()


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("neighbours", [None, 40])
def test02_reproduces_polynomials(dim, degree, neighbours):
    rng = np.random.default_rng(10 * dim + degree)
    p = rng.uniform(-2, 3, (120, dim))
    q = rng.uniform(-1.5, 2.5, (30, dim))
    exps = basis_exponents(dim, degree)
    coef = rng.normal(size=len(exps))
    got = moving_least_squares(p, _poly(p, exps, coef), q, degree=degree, eps=0.4, neighbours=neighbours)
    np.testing.assert_allclose(got, _poly(q, exps, coef), rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("dim,degree", [(1, 2), (2, 1), (2, 2), (3, 1)])
def test03_interpolates_at_eps_zero(dim, degree):
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (60, dim))
    f = rng.normal(size=(60, 2))  # vector values, not a polynomial: only interpolation can match
    q = p[::3]
    got = moving_least_squares(p, f, q, degree=degree, eps=0.0)
    np.testing.assert_array_equal(got, f[::3])
    got_knn = moving_least_squares(p, f[:, 0], q, degree=degree, eps=0.0, neighbours=12)
    np.testing.assert_array_equal(got_knn, f[::3, 0])
    # off the data it is finite and not just nearest-neighbour
    off = moving_least_squares(p, f[:, 0], q + 1e-3, degree=degree, eps=0.0)
    assert np.all(np.isfinite(off))


@pytest.mark.parametrize("dim,degree,eps,neighbours", [(1, 2, 0.1, None), (2, 2, 0.3, None), (2, 1, 0.0, 15), (3, 2, 0.5, 30)])
def test04_matches_slow_reference(dim, degree, eps, neighbours):
    rng = np.random.default_rng(7 + dim)
    p = rng.uniform(-1, 1, (80, dim))
    f = np.sin(3 * p).sum(axis=1) + rng.normal(scale=0.1, size=80)
    q = rng.uniform(-1, 1, (25, dim))
    got = moving_least_squares(p, f, q, degree=degree, eps=eps, neighbours=neighbours)
    np.testing.assert_allclose(got, _reference(p, f, q, degree, eps, neighbours), rtol=1e-7, atol=1e-9)


def test05_singular_systems_fall_back_or_raise():
    t = np.linspace(0, 1, 20)
    line = np.stack([t, 2 * t], axis=1)  # collinear: a plane fit is singular
    f = 1 + 3 * t
    q = np.array([[0.5, 1.0], [0.2, 0.1]])
    got = moving_least_squares(line, f, q, degree=1, eps=0.1)
    assert np.all(np.isfinite(got))
    assert np.all((got >= f.min()) & (got <= f.max()))  # the weighted mean of degree 0
    with pytest.raises(InputError, match="singular"):
        moving_least_squares(line, f, q, degree=1, eps=0.1, fallback=False)
    two = moving_least_squares(np.array([[0.0, 0], [1, 1]]), np.array([1.0, 3.0]), q, degree=2, eps=0.0)
    assert np.all(np.isfinite(two))


def test06_bad_inputs_name_the_argument():
    p = np.zeros((5, 2))
    with pytest.raises(InputError, match="values"):
        moving_least_squares(p, np.zeros(4), p)
    with pytest.raises(InputError, match="queries"):
        moving_least_squares(p, np.zeros(5), np.zeros((3, 3)))
    with pytest.raises(InputError, match="eps"):
        moving_least_squares(p, np.zeros(5), p, eps=-1)
    with pytest.raises(InputError, match="degree"):
        moving_least_squares(p, np.zeros(5), p, degree=-1)
    with pytest.raises(InputError, match="points"):
        moving_least_squares(np.full((5, 2), np.nan), np.zeros(5), p)
