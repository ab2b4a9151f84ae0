"""Weibull statistics of grain strength: probability-plot fits and the size effect.

A brittle grain of size d fails at a stress sigma with the two-parameter Weibull
probability

    P(sigma) = 1 - exp(-(sigma / sigma_0)^m),

so ln(-ln(1 - P)) = m ln sigma - m ln sigma_0 is a straight line of slope m (the
modulus) in a Weibull probability plot. With weakest-link scaling over the volume
(V ~ d^3), sigma_0(d) ~ d^(-3/m): the slope of ln sigma_R against ln d is -3/m,
a second, independent estimate of m (McDowell & Amon 2000; the study's size effect).

API: :func:`median_ranks`, :func:`weibull_fit` (one sample, a :class:`WeibullFit`),
:func:`size_effect_fit` (strengths at several sizes, a :class:`SizeEffectFit`),
:class:`WeibullError`.

The plotting positions are Bernard's median ranks P_i = (i - 0.3) / (n + 0.4)
(i = 1..n on the sorted sample); both fits are ordinary least squares. Neither
handles censored samples (grains that did not fail): leave them out and say so.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SizeEffectFit", "WeibullError", "WeibullFit", "median_ranks", "size_effect_fit", "weibull_fit"]


class WeibullError(ValueError):
    """A sample that cannot be fitted (too small, non-positive, non-finite, degenerate)."""


def median_ranks(n: int) -> np.ndarray:
    """Bernard's approximation of the median ranks of a sorted sample of size n.

    Parameters
    ----------
    n : int, >= 1

    Returns
    -------
    (n,) float64 array
        P_i = (i - 0.3) / (n + 0.4), i = 1..n, increasing in (0, 1).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise WeibullError(f"sample size must be an integer >= 1, got {n!r}")
    i = np.arange(1, int(n) + 1, dtype=np.float64)
    return (i - 0.3) / (n + 0.4)


def _positive_sample(values, what: str, min_size: int = 2) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64).ravel()
    if a.size < min_size:
        raise WeibullError(f"{what}: need at least {min_size} values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise WeibullError(f"{what}: values must be finite (leave unfailed runs out), got {a[~np.isfinite(a)][:3]}")
    if np.any(a <= 0.0):
        raise WeibullError(f"{what}: values must be > 0, got {a[a <= 0.0][:3]}")
    return a


def _ols(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Slope, intercept and r^2 of y = slope x + intercept."""
    xm, ym = x.mean(), y.mean()
    dx, dy = x - xm, y - ym
    sxx, syy, sxy = float(dx @ dx), float(dy @ dy), float(dx @ dy)
    slope = sxy / sxx
    r2 = 1.0 if syy == 0.0 else sxy * sxy / (sxx * syy)
    return slope, float(ym - slope * xm), r2


@dataclass(frozen=True)
class WeibullFit:
    """Two-parameter Weibull fit of one sample by its probability plot.

    Attributes
    ----------
    m : float
        Weibull modulus (slope of the probability plot).
    scale : float
        sigma_0, the stress at P = 1 - 1/e (units of the sample).
    r2 : float
        Coefficient of determination of the probability-plot line.
    n : int
        Sample size.
    x : (n,) array
        ln sigma, sorted increasing.
    y : (n,) array
        ln(-ln(1 - P_i)) at the median ranks.
    """

    m: float
    scale: float
    r2: float
    n: int
    x: np.ndarray
    y: np.ndarray

    def cdf(self, sigma) -> np.ndarray:
        """Fitted failure probability 1 - exp(-(sigma / scale)^m)."""
        s = np.asarray(sigma, dtype=np.float64)
        return 1.0 - np.exp(-(s / self.scale) ** self.m)

    def as_dict(self) -> dict:
        """The scalars (JSON-able)."""
        return {"m": self.m, "scale": self.scale, "r2": self.r2, "n": self.n}


def weibull_fit(samples) -> WeibullFit:
    """Fit a two-parameter Weibull law to a sample by linear regression on its probability plot.

    Sorts the sample, gives the i-th value the median rank P_i (:func:`median_ranks`)
    and fits ln(-ln(1 - P_i)) = m ln sigma_i - m ln sigma_0 by least squares.

    Parameters
    ----------
    samples : array_like
        Strengths (e.g. sigma_R in Pa), finite and > 0, at least 2 distinct values.

    Returns
    -------
    WeibullFit

    Raises
    ------
    WeibullError
        Fewer than 2 values, a non-finite or non-positive value, or all values equal.
    """
    s = np.sort(_positive_sample(samples, "Weibull sample"))
    if s[0] == s[-1]:
        raise WeibullError(f"Weibull sample: all {s.size} values are equal ({s[0]!r}): the modulus is undefined")
    x = np.log(s)
    y = np.log(-np.log1p(-median_ranks(s.size)))
    m, b, r2 = _ols(x, y)
    return WeibullFit(m=m, scale=float(np.exp(-b / m)), r2=r2, n=int(s.size), x=x, y=y)


@dataclass(frozen=True)
class SizeEffectFit:
    """Power-law fit sigma = A d^slope of strengths against size.

    Attributes
    ----------
    slope : float
        d ln sigma / d ln d (negative when larger grains are weaker).
    prefactor : float
        A, the strength at d = 1 (units of sigma over units of d^slope).
    m : float
        Weibull modulus from weakest-link volume scaling, -3 / slope (inf when the
        slope is 0; negative when strength grows with size, which that scaling cannot give).
    r2 : float
        Coefficient of determination in log-log.
    n : int
        Points fitted.
    n_sizes : int
        Distinct sizes among them.
    """

    slope: float
    prefactor: float
    m: float
    r2: float
    n: int
    n_sizes: int

    def predict(self, d) -> np.ndarray:
        """A d^slope."""
        return self.prefactor * np.asarray(d, dtype=np.float64) ** self.slope

    def as_dict(self) -> dict:
        """The scalars (JSON-able)."""
        return {"slope": self.slope, "prefactor": self.prefactor, "m": self.m, "r2": self.r2, "n": self.n,
                "n_sizes": self.n_sizes}


def size_effect_fit(d, sigma) -> SizeEffectFit:
    """Fit ln sigma = ln A + slope ln d by least squares and read m = -3 / slope.

    Every (d, sigma) pair is one point (several grains per size are fine: the fit then
    goes through the mean of ln sigma at each size, E[ln sigma] = ln sigma_0(d) - gamma/m,
    so the slope is that of sigma_0(d) ~ d^(-3/m)).

    Parameters
    ----------
    d : array_like, m
        Grain sizes, finite and > 0, at least 2 distinct.
    sigma : array_like
        Strengths at those sizes (same length), finite and > 0.

    Returns
    -------
    SizeEffectFit

    Raises
    ------
    WeibullError
        Mismatched lengths, fewer than 2 distinct sizes, or a non-finite or
        non-positive value.
    """
    dd = _positive_sample(d, "size effect: d")
    ss = _positive_sample(sigma, "size effect: sigma")
    if dd.size != ss.size:
        raise WeibullError(f"size effect: d and sigma differ in length ({dd.size} and {ss.size})")
    n_sizes = int(np.unique(dd).size)
    if n_sizes < 2:
        raise WeibullError(f"size effect: need at least 2 distinct sizes, got {n_sizes}")
    slope, b, r2 = _ols(np.log(dd), np.log(ss))
    m = float("inf") if slope == 0.0 else -3.0 / slope
    return SizeEffectFit(slope=slope, prefactor=float(np.exp(b)), m=m, r2=r2, n=int(dd.size), n_sizes=n_sizes)
