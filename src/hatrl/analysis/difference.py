"""Tests on the difference between two arms, and rliable's view of them. numpy only.

* :func:`t_sf`, :func:`t_ppf`: Student's t distribution (the regularized incomplete beta function by its continued
  fraction), vectorized, so that a simulation can run the test itself on thousands of samples at once.
* :func:`difference_ci` (and its p-value, :func:`difference_p`): the ``level`` confidence interval of
  ``mean(a) - mean(b)``: Welch's (unequal variances, Welch-Satterthwaite degrees of freedom) for independent
  arms, the paired t interval on the per-seed differences where seed ``s`` of both arms starts from one
  pretraining. Over the last axis, any leading batch axes.
* :func:`seeds_needed`: the seeds per arm at which this test separates a given difference with 80% power
  (simulated under normal data with the observed spreads).
* rliable's view (Agarwal et al. 2021, https://arxiv.org/abs/2108.13264, and its library's definitions):
  :func:`iqm_ci`, the interquartile mean with a stratified-bootstrap CI, and :func:`probability_of_improvement`
  with its stratified independent bootstrap CI (:func:`poi_ci`).

Why these and not the library: ``docs/decisions/verdicts.md``; how they were checked by simulation:
``benchmarks/results/verdicts.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hatrl.errors import ConfigError

_LGAMMA = np.vectorize(math.lgamma, otypes=[float])


def _betacf(a: np.ndarray, b: np.ndarray, x: np.ndarray, iters: int = 300) -> np.ndarray:
    """The continued fraction of the incomplete beta function (modified Lentz; Numerical Recipes 6.4),
    for ``x < (a + 1) / (a + b + 2)``, where it converges quickly."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = np.ones_like(x)
    d = 1.0 - qab * x / qap
    d = 1.0 / np.where(np.abs(d) < tiny, tiny, d)
    h = d.copy()
    for m in range(1, iters + 1):
        m2 = 2 * m
        for aa in (m * (b - m) * x / ((qam + m2) * (a + m2)), -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1.0 + aa * d
            d = 1.0 / np.where(np.abs(d) < tiny, tiny, d)
            c = 1.0 + aa / c
            c = np.where(np.abs(c) < tiny, tiny, c)
            delta = d * c
            h = h * delta
        if np.all(np.abs(delta - 1.0) < 1e-15):
            break
    return h


def betainc(a: np.ndarray | float, b: np.ndarray | float, x: np.ndarray | float) -> np.ndarray:
    """The regularized incomplete beta function ``I_x(a, b)`` (``a, b > 0``, ``0 <= x <= 1``), elementwise."""
    a, b, x = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (a, b, x)))
    out = np.where(x >= 1.0, 1.0, 0.0)
    inner = (x > 0.0) & (x < 1.0)
    if not inner.any():
        return out
    a, b, x = a[inner], b[inner], x[inner]
    front = np.exp(_LGAMMA(a + b) - _LGAMMA(a) - _LGAMMA(b) + a * np.log(x) + b * np.log1p(-x))
    direct = x < (a + 1.0) / (a + b + 2.0)
    val = np.empty_like(x)
    if direct.any():
        val[direct] = front[direct] * _betacf(a[direct], b[direct], x[direct]) / a[direct]
    rev = ~direct
    if rev.any():  # I_x(a, b) = 1 - I_{1-x}(b, a)
        val[rev] = 1.0 - front[rev] * _betacf(b[rev], a[rev], 1.0 - x[rev]) / b[rev]
    out[inner] = val
    return out


def t_sf(t: np.ndarray | float, df: np.ndarray | float) -> np.ndarray:
    """``P(T > t)`` for Student's t with ``df > 0`` degrees of freedom (non-integer allowed), elementwise."""
    t, df = np.broadcast_arrays(np.asarray(t, dtype=float), np.asarray(df, dtype=float))
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))  # P(T > |t|)
    return np.where(t >= 0, tail, 1.0 - tail)


def t_ppf(q: np.ndarray | float, df: np.ndarray | float) -> np.ndarray:
    """The ``q`` quantile of Student's t with ``df`` degrees of freedom (``0 < q < 1``), by bisection on
    :func:`t_sf` to ~1e-12 relative."""
    q, df = np.broadcast_arrays(np.asarray(q, dtype=float), np.asarray(df, dtype=float))
    if np.any((q <= 0) | (q >= 1)) or np.any(~(df > 0)):
        raise ConfigError("t_ppf needs 0 < q < 1 and df > 0")
    upper = np.where(q > 0.5, 1.0 - q, q)  # the tail probability, solved for t >= 0
    lo, hi = np.zeros_like(upper), np.ones_like(upper)
    while np.any(grow := t_sf(hi, df) > upper):
        hi = np.where(grow, hi * 2.0, hi)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        above = t_sf(mid, df) > upper
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
        if np.all(hi - lo <= 1e-12 * np.maximum(hi, 1.0)):
            break
    t = 0.5 * (lo + hi)
    return np.where(q > 0.5, t, -t)


@dataclass(frozen=True)
class DiffCI:
    """``mean(a) - mean(b)`` with its ``level`` CI; fields are arrays over the batch axes (floats for one pair)."""

    diff: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    df: np.ndarray
    paired: bool


def _check(a: np.ndarray, name: str) -> None:
    if a.shape[-1] < 2:
        raise ConfigError(f"a test on the difference needs at least 2 values in {name}, got {a.shape[-1]}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} holds NaN or infinite values: drop unfinished seeds before testing")


def _diff_stats(a: np.ndarray | list[float], b: np.ndarray | list[float],
                paired: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(difference of the means, its standard error, degrees of freedom) over the last axis."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    _check(a, "a")
    _check(b, "b")
    if paired:
        if a.shape != b.shape:
            raise ConfigError(f"a paired test needs one value of each arm per seed, got shapes {a.shape}, {b.shape}")
        d = a - b
        n = d.shape[-1]
        diff, se = d.mean(-1), d.std(-1, ddof=1) / math.sqrt(n)
        return diff, se, np.full_like(diff, n - 1.0)
    n, m = a.shape[-1], b.shape[-1]
    va, vb = a.var(-1, ddof=1) / n, b.var(-1, ddof=1) / m
    diff, se = a.mean(-1) - b.mean(-1), np.sqrt(va + vb)
    with np.errstate(invalid="ignore", divide="ignore"):
        df = (va + vb) ** 2 / (va ** 2 / (n - 1) + vb ** 2 / (m - 1))
    return diff, se, np.where(se > 0, df, n + m - 2.0)


def difference_p(a: np.ndarray | list[float], b: np.ndarray | list[float], paired: bool = False) -> np.ndarray:
    """The two-sided p-value of "equal means" by the test of :func:`difference_ci`: ``p < 1 - level`` exactly
    when that CI excludes 0. One :func:`t_sf` call where the CI needs a quantile per sample: what a simulation of
    many samples uses."""
    diff, se, df = _diff_stats(a, b, paired)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(se > 0, np.abs(diff) / np.where(se > 0, se, 1.0), np.where(diff != 0, np.inf, 0.0))
    return np.minimum(1.0, 2.0 * t_sf(t, df))


def difference_ci(a: np.ndarray | list[float], b: np.ndarray | list[float], level: float = 0.95,
                  paired: bool = False) -> DiffCI:
    """The two-sided ``level`` CI of ``mean(a) - mean(b)`` over the last axis: ``a [..., n]``, ``b [..., m]``.

    Welch's interval for independent arms (``diff ± t_{df} · sqrt(s_a²/n + s_b²/m)``, Welch-Satterthwaite ``df``);
    ``paired``: the t interval of the per-seed differences ``a - b`` (``n == m``, value ``i`` of both from one
    pretraining), ``df = n - 1``. Two arms without any spread give the point ``(diff, diff)``.
    """
    if not 0 < level < 1:
        raise ConfigError(f"level must be in (0, 1), got {level}")
    diff, se, df = _diff_stats(a, b, paired)
    half = t_ppf((1 + level) / 2, df) * se
    return DiffCI(diff, diff - half, diff + half, df, paired)


def seeds_needed(diff: float, sd_a: float, sd_b: float, paired: bool = False, sd_diff: float = math.nan,
                 level: float = 0.95, power: float = 0.8, max_seeds: int = 10, reps: int = 4000,
                 seed: int = 0) -> int | None:
    """The fewest seeds per arm (``3..max_seeds``) at which :func:`difference_ci` at ``level`` excludes 0 with
    probability ``power`` when the true difference is ``diff``: simulated, ``reps`` samples per count, normal
    arms with standard deviations ``sd_a``, ``sd_b`` (``paired``: per-seed differences with ``sd_diff``).
    None when even ``max_seeds`` do not."""
    if diff == 0 or not math.isfinite(diff):
        return None
    rng = np.random.default_rng(seed)
    for n in range(3, max_seeds + 1):
        if paired:
            d = rng.normal(diff, sd_diff, size=(reps, n))
            p = difference_p(d, np.zeros_like(d), paired=True)
        else:
            p = difference_p(rng.normal(diff, sd_a, size=(reps, n)), rng.normal(0.0, sd_b, size=(reps, n)))
        if np.mean(p < 1 - level) >= power:
            return n
    return None


def _scores(x: np.ndarray | list[float], name: str) -> np.ndarray:
    """``x [runs]`` or ``[runs, tasks]`` as ``[runs, tasks]``."""
    a = np.asarray(x, dtype=float)
    a = a[:, None] if a.ndim == 1 else a
    if a.ndim != 2 or a.shape[0] < 1 or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} must be finite scores of shape [runs] or [runs, tasks], got shape {a.shape}")
    return a


def _iqm_flat(s: np.ndarray) -> np.ndarray:
    """IQM over the last two axes flattened (rliable's ``aggregate_iqm``: ``trim_mean(·, 0.25)`` of all scores)."""
    flat = np.sort(s.reshape(*s.shape[:-2], -1), axis=-1)
    cut = int(0.25 * flat.shape[-1])
    return flat[..., cut:flat.shape[-1] - cut].mean(-1)


def _stratified(rng: np.random.Generator, s: np.ndarray, reps: int) -> np.ndarray:
    """``reps`` resamples of ``s [runs, tasks]``, runs drawn with replacement within each task: ``[reps, runs,
    tasks]``."""
    idx = rng.integers(0, s.shape[0], size=(reps, *s.shape))
    return np.take_along_axis(np.broadcast_to(s, (reps, *s.shape)), idx, axis=1)


def iqm_ci(x: np.ndarray | list[float], level: float = 0.95, reps: int = 10_000,
           seed: int = 0) -> tuple[float, float, float]:
    """(IQM, lo, hi): the interquartile mean of the scores ``x [runs]`` or ``[runs, tasks]`` and its percentile
    CI over a stratified bootstrap (runs resampled within each task)."""
    s = _scores(x, "x")
    boot = _iqm_flat(_stratified(np.random.default_rng(seed), s, reps))
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
    return float(_iqm_flat(s)), float(lo), float(hi)


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y)/2 per task (Mann-Whitney U / nm), averaged over tasks; leading batch axes kept."""
    gt = (x[..., :, None, :] > y[..., None, :, :]).mean(axis=(-3, -2))
    eq = (x[..., :, None, :] == y[..., None, :, :]).mean(axis=(-3, -2))
    return (gt + 0.5 * eq).mean(-1)


def probability_of_improvement(x: np.ndarray | list[float], y: np.ndarray | list[float]) -> float:
    """rliable's probability of improvement of X over Y: per task, the probability that a run of X scores above
    a run of Y (ties count half), averaged over tasks. ``x [n]`` or ``[n, tasks]``, ``y [m]`` or ``[m, tasks]``."""
    sx, sy = _scores(x, "x"), _scores(y, "y")
    if sx.shape[1] != sy.shape[1]:
        raise ConfigError(f"x and y must score the same tasks, got {sx.shape[1]} and {sy.shape[1]}")
    return float(_poi(sx, sy))


def poi_ci(x: np.ndarray | list[float], y: np.ndarray | list[float], level: float = 0.95, reps: int = 10_000,
           seed: int = 0) -> tuple[float, float, float]:
    """(P(X > Y), lo, hi): :func:`probability_of_improvement` and its percentile CI over rliable's stratified
    independent bootstrap (X's and Y's runs resampled apart, within each task)."""
    p = probability_of_improvement(x, y)
    sx, sy = _scores(x, "x"), _scores(y, "y")
    rng = np.random.default_rng(seed)
    boot = _poi(_stratified(rng, sx, reps), _stratified(rng, sy, reps))
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
    return p, float(lo), float(hi)
