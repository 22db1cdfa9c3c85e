"""The tests the comparison makes over seeds.

    mean_ci    mean and the half-width of its 95 % t-interval over seeds
    welch      Welch's two-sided t-test of two samples (rates per seed)
    logrank    the log-rank test of two samples of times with right-censoring (runs that never
               reached the target are censored at their last evaluation)
    km_curve   the Kaplan-Meier estimate of 'not yet reached' at each event time
    km_median  the Kaplan-Meier median of censored times (None while half the seeds are censored)
    holm       Holm's step-down adjustment of a family of p-values
    difference mean(a) - mean(b) and its 95 % Welch interval
    tost       two one-sided Welch tests: is |mean(a) - mean(b)| < margin?
"""

from __future__ import annotations

import math

import numpy as np


def mean_ci(values, level: float = 0.95) -> dict:
    from scipy import stats

    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"mean": None, "ci": None, "std": None, "n": 0}
    if v.size == 1:
        return {"mean": float(v[0]), "ci": None, "std": None, "n": 1}
    sem = v.std(ddof=1) / math.sqrt(v.size)
    half = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * sem)
    return {"mean": float(v.mean()), "ci": half, "std": float(v.std(ddof=1)), "n": int(v.size)}


def welch(a, b) -> float | None:
    from scipy import stats

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.size < 2 or b.size < 2:
        return None
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        return 1.0 if a.mean() == b.mean() else 0.0
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def logrank(times_a, reached_a, times_b, reached_b) -> float | None:
    """Two-sided log-rank p-value; None when neither sample has an event."""
    from scipy import stats

    if not (any(reached_a) or any(reached_b)) or len(times_a) < 2 or len(times_b) < 2:
        return None

    def data(times, reached):
        times = np.asarray(times, dtype=float)
        reached = np.asarray(reached, dtype=bool)
        return stats.CensoredData(uncensored=times[reached], right=times[~reached])

    return float(stats.logrank(data(times_a, reached_a), data(times_b, reached_b)).pvalue)


def km_curve(times, reached) -> tuple[np.ndarray, np.ndarray]:
    """The Kaplan-Meier estimate of 'not yet reached': the event times and the estimate just
    after each."""
    times = np.asarray(times, dtype=float)
    reached = np.asarray(reached, dtype=bool)
    event_times = np.unique(times[reached])
    at_risk = np.array([np.sum(times >= t) for t in event_times])
    events = np.array([np.sum((times == t) & reached) for t in event_times])
    return event_times, np.cumprod(1.0 - events / np.maximum(at_risk, 1))


def km_median(times, reached) -> float | None:
    """The smallest time at which the Kaplan-Meier estimate of 'not yet reached' falls to 0.5
    or below."""
    event_times, survival = km_curve(times, reached)
    below = np.flatnonzero(survival <= 0.5)
    return float(event_times[below[0]]) if below.size else None


def holm(pvalues: dict) -> dict:
    """Holm-adjusted p-values, same keys; None entries stay None and are not counted."""
    items = sorted(((p, k) for k, p in pvalues.items() if p is not None))
    m = len(items)
    out = {k: None for k in pvalues}
    running = 0.0
    for i, (p, k) in enumerate(items):
        running = max(running, min(1.0, (m - i) * p))
        out[k] = running
    return out


def _welch_terms(a, b) -> tuple[float, float, float]:
    """mean(a) - mean(b), its standard error and Welch-Satterthwaite degrees of freedom."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = math.sqrt(va + vb)
    denom = (va ** 2 / (a.size - 1) if va else 0) + (vb ** 2 / (b.size - 1) if vb else 0)
    df = (va + vb) ** 2 / denom if denom else math.inf
    return float(a.mean() - b.mean()), se, df


def difference(a, b, level: float = 0.95) -> dict | None:
    """mean(a) - mean(b) with the bounds of its Welch t-interval; None below two per sample."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return None
    diff, se, df = _welch_terms(a, b)
    half = float(stats.t.ppf(0.5 + level / 2, df) * se) if se else 0.0
    return {"difference": diff, "low": diff - half, "high": diff + half}


def tost(a, b, margin: float) -> float | None:
    """p-value of the equivalence |mean(a) - mean(b)| < margin (Welch's two one-sided tests:
    the larger of the two one-sided p-values); None below two samples a side or without spread
    on both sides, where the t statistic is undefined."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return None
    diff, se, df = _welch_terms(a, b)
    if se == 0:
        return None
    p_lower = 1 - stats.t.cdf((diff + margin) / se, df)
    p_upper = stats.t.cdf((diff - margin) / se, df)
    return float(max(p_lower, p_upper))


def spearman(a, b) -> dict | None:
    """Spearman's rank correlation with its two-sided p-value; None where either side is
    constant."""
    from scipy import stats

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    rho, p = stats.spearmanr(a, b)
    return {"rho": float(rho), "p": float(p), "n": int(a.size)}
