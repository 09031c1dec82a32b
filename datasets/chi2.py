"""Chi-square quantiles without importing ``scipy.stats`` (about a second of import time).

:func:`chi2_ppf` inverts the regularized lower incomplete gamma function
``P(k/2, x/2)`` by Newton's method on the log of the CDF, started from the Wilson–Hilferty
approximation and safeguarded by bisection. ``P`` is evaluated by its power series below
``a + 1`` and by Lentz's continued fraction for ``Q = 1 - P`` above (Numerical Recipes,
section 6.2), both to machine precision; the tests compare with ``scipy.stats.chi2.ppf``.
"""

from __future__ import annotations

import math

__all__ = ["chi2_cdf", "chi2_ppf"]

_EPS = 1e-16
_TINY = 1e-300
_MAX_ITER = 100_000


def _log_prefactor(a: float, x: float) -> float:
    """``log(x^a e^-x / Gamma(a))``, without the cancellation of its large terms for large ``a``
    (Stirling's series for ``log Gamma``; ``a log(x/a) + a - x = a (log1p(t) - t)``)."""
    if a < 10.0:
        return -x + a * math.log(x) - math.lgamma(a)
    t = (x - a) / a
    stirling = 1.0 / (12.0 * a) - 1.0 / (360.0 * a**3) + 1.0 / (1260.0 * a**5)
    return a * (math.log1p(t) - t) + 0.5 * math.log(a) - 0.5 * math.log(2.0 * math.pi) - stirling


def _gamma_series(a: float, x: float) -> float:
    """``P(a, x)`` by its series (converges fast for ``x < a + 1``)."""
    term = total = 1.0 / a
    ap = a
    for _ in range(_MAX_ITER):
        ap += 1.0
        term *= x / ap
        total += term
        if abs(term) < abs(total) * _EPS:
            break
    return total * math.exp(_log_prefactor(a, x))


def _gamma_fraction(a: float, x: float) -> float:
    """``Q(a, x) = 1 - P(a, x)`` by its continued fraction (for ``x >= a + 1``)."""
    b = x + 1.0 - a
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for i in range(1, _MAX_ITER):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = _TINY if abs(d) < _TINY else d
        c = b + an / c
        c = _TINY if abs(c) < _TINY else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    return h * math.exp(_log_prefactor(a, x))


def chi2_cdf(x: float, dof: float) -> float:
    """``P(X <= x)`` for ``X`` chi-square with ``dof`` degrees of freedom."""
    if dof <= 0:
        msg = f"degrees of freedom must be positive, got {dof}"
        raise ValueError(msg)
    if x <= 0.0:
        return 0.0
    a, y = 0.5 * dof, 0.5 * x
    return _gamma_series(a, y) if y < a + 1.0 else 1.0 - _gamma_fraction(a, y)


def _tails(x: float, dof: float) -> tuple[float, float, float]:
    """``(P, Q, pdf)`` at ``x > 0``: both tails computed directly where each is small."""
    a, y = 0.5 * dof, 0.5 * x
    if y < a + 1.0:
        p = _gamma_series(a, y)
        q = 1.0 - p
    else:
        q = _gamma_fraction(a, y)
        p = 1.0 - q
    pdf = 0.5 * math.exp(_log_prefactor(a, y)) / y
    return p, q, pdf


def chi2_ppf(q: float, dof: float) -> float:
    """The ``q``-quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    if not 0.0 <= q <= 1.0:
        msg = f"a quantile's probability is in [0, 1], got {q}"
        raise ValueError(msg)
    if dof <= 0:
        msg = f"degrees of freedom must be positive, got {dof}"
        raise ValueError(msg)
    if q == 0.0:
        return 0.0
    if q == 1.0:
        return math.inf
    upper = q > 0.5  # Newton on the log of the smaller tail: well conditioned in both tails
    target = math.log(1.0 - q) if upper else math.log(q)
    # Wilson-Hilferty start, with the normal quantile by Acklam's rational approximation
    z = _normal_ppf(q)
    h = 2.0 / (9.0 * dof)
    x = dof * max(1.0 - h + z * math.sqrt(h), 1e-3) ** 3
    lo, hi = 0.0, math.inf
    for _ in range(500):
        p, qq, pdf = _tails(x, dof)
        if p < q:
            lo = max(lo, x)
        else:
            hi = min(hi, x)
        tail = qq if upper else p
        # d log P / dx = pdf / P;  d log Q / dx = -pdf / Q
        slope = (-pdf / tail if upper else pdf / tail) if tail > 0 else math.nan
        step = (math.log(tail) - target) / slope if tail > 0 and slope != 0 else math.nan
        candidate = x - step
        if not (math.isfinite(candidate) and lo < candidate < hi):
            candidate = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * max(x, lo)
        if abs(candidate - x) <= 4e-16 * abs(x):
            return candidate
        x = candidate
    return x


def _normal_ppf(q: float) -> float:
    """Standard normal quantile (Acklam, relative error below 1.2e-9: a start value only)."""
    a = (-39.6968302866538, 220.946098424521, -275.928510446969, 138.357751867269,
         -30.6647980661472, 2.50662827745924)  # fmt: skip
    b = (-54.4760987982241, 161.585836858041, -155.698979859887, 66.8013118877197,
         -13.2806815528857)  # fmt: skip
    c = (-7.78489400243029e-03, -0.322396458041136, -2.40075827716184, -2.54973253934373,
         4.37466414146497, 2.93816398269878)  # fmt: skip
    d = (7.78469570904146e-03, 0.32246712907004, 2.445134137143, 3.75440866190742)
    low = 0.02425
    if q < low:
        r = math.sqrt(-2.0 * math.log(q))
        return (((((c[0] * r + c[1]) * r + c[2]) * r + c[3]) * r + c[4]) * r + c[5]) / (
            (((d[0] * r + d[1]) * r + d[2]) * r + d[3]) * r + 1.0
        )
    if q > 1.0 - low:
        return -_normal_ppf(1.0 - q)
    s = q - 0.5
    r = s * s
    return (
        (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5])
        * s
        / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0)
    )
