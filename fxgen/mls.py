"""Moving least squares (MLS), as Lin & Cheng use it to smooth a tear's top surface (§4.2).

For a query point ``x`` the MLS value is the value at ``x`` of the polynomial ``F`` of total
degree ``<= r`` in ``d`` variables that minimises the weighted squared error

    sum_i w(||x - p_i||) (F(p_i) - f_i)^2,    w(theta) = 1 / (theta^2 + eps^2),

i.e. ``f(x) = b(x)^T A^{-1} sum_i w_i b(p_i) f_i`` with ``A = sum_i w_i b(p_i) b(p_i)^T``, the
basis ``b`` being all ``m = (d + r)! / (d! r!)`` monomials of total degree ``<= r``.

Numerics (decisions, documented here once):

* The basis is evaluated in coordinates centred on the query and divided by a per-query length
  scale (the largest distance to a supporting point), so ``b(x) = (1, 0, ..., 0)`` and ``f(x)``
  is the first coefficient; the weights of a query are divided by their largest value. Neither
  changes the minimiser; both keep ``A`` well conditioned.
* ``eps = 0`` makes the weight infinite at a data point. A query that coincides with data points
  (distance ``<= COINCIDENT_TOL`` times the problem's length scale) returns their value exactly
  (the mean, if several points coincide) instead of solving a system: the limit of the MLS fit.
* A local system is *singular* when the reciprocal condition number of ``A`` (smallest over
  largest eigenvalue) is below ``RCOND``: too few supporting points, points on a line for a
  planar fit, and so on. With ``fallback=True`` (the default) such a query is solved again at
  the next lower degree, down to degree 0 (the weighted mean, never singular); with
  ``fallback=False`` :class:`~fxgen.errors.InputError` is raised. No NaN is ever returned.
* ``neighbours=k`` restricts each query's support to its ``k`` nearest data points (a KD-tree),
  an approximation of the global fit for speed. Polynomial reproduction and interpolation at
  ``eps = 0`` still hold exactly, because they hold for any support set whose system is regular.

Reference: Lin & Cheng, §4.2 (the weight and the normal equations are printed there); the
standard MLS literature (Lancaster & Salkauskas 1981; Nealen 2004, "An as-short-as-possible
introduction to the least squares, weighted least squares and moving least squares methods").

Examples
--------
>>> import numpy as np
>>> p = np.random.default_rng(0).uniform(-1, 1, (50, 2))
>>> f = 1 + 2 * p[:, 0] - p[:, 1]          # a plane: reproduced exactly at degree >= 1
>>> q = np.array([[0.1, 0.2], [0.5, -0.3]])
>>> np.allclose(moving_least_squares(p, f, q, degree=1, eps=0.1), 1 + 2 * q[:, 0] - q[:, 1])
True
"""

from __future__ import annotations

import logging
from functools import lru_cache
from math import comb

import numpy as np
from scipy.spatial import cKDTree

from fxgen.errors import InputError

__all__ = ["COINCIDENT_TOL", "RCOND", "basis_exponents", "moving_least_squares"]

log = logging.getLogger(__name__)

#: A local system whose smallest/largest eigenvalue ratio is below this is treated as singular.
RCOND: float = 1e-10
#: Query-to-data distances at or below this fraction of the data's length scale are "coincident".
COINCIDENT_TOL: float = 1e-12
#: Work arrays are kept to about this many float64 elements per batch of queries.
_BATCH_ELEMENTS: int = 4_000_000


@lru_cache(maxsize=64)
def basis_exponents(dim: int, degree: int) -> np.ndarray:
    """Exponents of the monomials of total degree ``<= degree`` in ``dim`` variables.

    Parameters
    ----------
    dim : int
        Number of variables ``d`` (>= 1).
    degree : int
        Total degree ``r`` (>= 0).

    Returns
    -------
    (m, dim) int64
        One row per monomial, ``m = (d + r)! / (d! r!)``, sorted by total degree; row 0 is the
        constant (all zeros).
    """
    rows: list[tuple[int, ...]] = []

    def rec(prefix: tuple[int, ...], left: int, total: int) -> None:
        if len(prefix) == dim - 1:
            rows.append(prefix + (total,))
            return
        for e in range(total, -1, -1):
            rec(prefix + (e,), left - 1, total - e)

    for total in range(degree + 1):
        if dim == 1:
            rows.append((total,))
        else:
            rec((), dim, total)
    out = np.array(rows, dtype=np.int64).reshape(-1, dim)
    assert len(out) == comb(dim + degree, degree)
    out.setflags(write=False)
    return out


def _basis(x: np.ndarray, exps: np.ndarray) -> np.ndarray:
    """Monomials ``prod_k x_k^e_k``: x (..., d), exps (m, d) -> (..., m)."""
    return np.prod(x[..., None, :] ** exps, axis=-1)


def _check(points, values, queries, degree, eps, neighbours):
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 1:
        p = p[:, None]
    if p.ndim != 2 or len(p) == 0:
        raise InputError(f"points: expected an (n, d) array with n >= 1, got shape {p.shape}")
    f = np.asarray(values, dtype=np.float64)
    vector = f.ndim == 2
    if f.ndim not in (1, 2) or len(f) != len(p):
        raise InputError(
            f"values: expected shape ({len(p)},) or ({len(p)}, k) to match points, got {f.shape}"
        )
    q = np.asarray(queries, dtype=np.float64)
    if q.ndim == 1 and p.shape[1] == 1:
        q = q[:, None]
    if q.ndim != 2 or q.shape[1] != p.shape[1]:
        raise InputError(f"queries: expected a (q, {p.shape[1]}) array, got shape {q.shape}")
    for name, a in (("points", p), ("values", f), ("queries", q)):
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name}: must be finite (found NaN or infinity)")
    if not isinstance(degree, (int, np.integer)) or degree < 0:
        raise InputError(f"degree: expected an integer >= 0, got {degree!r}")
    if not np.isfinite(eps) or eps < 0:
        raise InputError(f"eps: expected a finite number >= 0, got {eps!r}")
    if neighbours is not None and (not isinstance(neighbours, (int, np.integer)) or neighbours < 1):
        raise InputError(f"neighbours: expected None or an integer >= 1, got {neighbours!r}")
    return p, (f if vector else f[:, None]), q, vector


def moving_least_squares(
    points,
    values,
    queries,
    *,
    degree: int = 1,
    eps: float = 0.0,
    neighbours: int | None = None,
    fallback: bool = True,
) -> np.ndarray:
    """Evaluate the MLS fit of ``values`` given at ``points`` at every query point.

    Parameters
    ----------
    points : (n, d) float
        Data sites ``p_i`` (a 1-d array is read as ``d = 1``).
    values : (n,) or (n, k) float
        Data values ``f_i`` (k value channels are fitted independently, with the same weights).
    queries : (q, d) float
        Where to evaluate the fit.
    degree : int
        Total degree ``r`` of the local polynomials (0 = weighted mean, 1 = plane, 2 = quadric...).
    eps : float
        The weight's smoothing length, same units as the points; 0 interpolates the data.
    neighbours : int or None
        Support of each query: its ``neighbours`` nearest data points (KD-tree), or every point
        when None (cost ``q * n``).
    fallback : bool
        On a singular local system, drop to a lower degree (True) or raise (False).

    Returns
    -------
    (q,) or (q, k) float
        The fit at the queries, shaped like ``values`` per row.

    Raises
    ------
    InputError
        Malformed arrays or parameters; a singular local system with ``fallback=False``.
    """
    p, f, q, vector = _check(points, values, queries, degree, eps, neighbours)
    n, dim = p.shape
    k = f.shape[1]
    out = np.empty((len(q), k), dtype=np.float64)
    if len(q) == 0:
        return out if vector else out[:, 0]
    scale = max(float(np.ptp(p, axis=0).max()), float(np.abs(p).max()), 1e-300)
    tol = COINCIDENT_TOL * scale

    support = n if neighbours is None else min(int(neighbours), n)
    m_max = comb(dim + degree, degree)
    batch = max(1, _BATCH_ELEMENTS // max(1, support * (m_max + dim + k)))
    tree = cKDTree(p) if neighbours is not None else None
    for lo in range(0, len(q), batch):
        qb = q[lo : lo + batch]
        if tree is None:
            idx = np.broadcast_to(np.arange(n), (len(qb), n))
        else:
            _, idx = tree.query(qb, k=support)
            idx = np.asarray(idx).reshape(len(qb), support)
        out[lo : lo + batch] = _solve_batch(p, f, qb, idx, degree, eps, tol, fallback)
    return out if vector else out[:, 0]


def _solve_batch(p, f, qb, idx, degree, eps, tol, fallback):
    """MLS at a batch of queries with supports ``idx`` (b, s)."""
    rel = p[idx] - qb[:, None, :]  # (b, s, d)
    dist2 = np.einsum("bsd,bsd->bs", rel, rel)
    fs = f[idx]  # (b, s, k)
    res = np.empty((len(qb), f.shape[1]), dtype=np.float64)

    coincident = dist2 <= tol * tol
    hit = coincident.any(axis=1)
    if eps == 0.0 and hit.any():  # infinite weight: the limit is the coincident data value
        c = coincident[hit]
        res[hit] = np.einsum("bs,bsk->bk", c, fs[hit]) / c.sum(axis=1)[:, None]
    todo = ~hit if eps == 0.0 else np.ones(len(qb), dtype=bool)
    if not todo.any():
        return res

    rel, dist2, fs = rel[todo], dist2[todo], fs[todo]
    w = 1.0 / (dist2 + eps * eps)
    w /= w.max(axis=1, keepdims=True)
    length = np.sqrt(dist2.max(axis=1))
    length[length <= 0] = 1.0
    x = rel / length[:, None, None]

    sub = np.empty((len(x), f.shape[1]))
    pending = np.arange(len(x))
    for r in range(degree, -1, -1):
        exps = basis_exponents(x.shape[2], r)
        B = _basis(x[pending], exps)  # (b, s, m)
        Bw = B * w[pending][:, :, None]
        A = np.einsum("bsm,bsn->bmn", Bw, B)
        rhs = np.einsum("bsm,bsk->bmk", Bw, fs[pending])
        if r == 0:
            sub[pending] = rhs[:, 0, :] / A[:, 0, 0][:, None]
            break
        ev = np.linalg.eigvalsh(A)
        ok = ev[:, 0] > RCOND * ev[:, -1]
        if ok.any():
            c = np.linalg.solve(A[ok], rhs[ok])
            sub[pending[ok]] = c[:, 0, :]
        if ok.all():
            break
        if not fallback:
            bad = int(np.count_nonzero(~ok))
            raise InputError(
                f"moving_least_squares: {bad} local system(s) of degree {r} are singular "
                f"(too few or degenerate supporting points); lower degree, add points, "
                f"or pass fallback=True"
            )
        log.debug("MLS: %d singular degree-%d system(s), falling back", np.count_nonzero(~ok), r)
        pending = pending[~ok]
    res[todo] = sub
    return res
