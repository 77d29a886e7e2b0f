"""95% bootstrap intervals of an evaluation's figures: how far its mean over episodes can be trusted.

An evaluation (``lunar-gym evaluate``, each point of ``tradeoff``, a ``montecarlo`` campaign) flies
one episode per seed and reports figures over those episodes: the dV per revolution (total dV over
total revolutions flown), the mean distance to the family (the mean over episodes of each episode's
mean) and the success rate (the fraction of episodes that stay in the tube). Each comes with a 95%
interval of that figure *over episodes*: what the figure would be with other seeds of the same
env, as far as the episodes flown tell (not the spread of single episodes, and not the
uncertainty within an episode). The intervals are bootstrap intervals, by
:func:`scipy.stats.bootstrap` (bias-corrected and accelerated, its default, resampling the episodes,
paired where a figure is a ratio of two sums): scipy is a core dependency already, and rliable's
interval estimates add a package (and arch) for a stratified bootstrap over tasks and runs, where
these figures are one task's episodes.

The resampling is seeded (a generator from :data:`SEED` unless one is passed), so the same
episodes always give the same interval. With 20 episodes an interval is about as wide as the
spread of the episodes divided by 2; a figure whose episodes all agree (a success rate of 1 over
every episode) has an interval of zero width, which says only that no episode disagreed.
"""

from __future__ import annotations

import inspect
import math

import numpy as np

__all__ = ["CONFIDENCE", "RESAMPLES", "SEED", "bootstrap_interval", "episode_intervals",
           "INTERVAL_KEYS"]  # fmt: skip

#: The confidence level of every interval.
CONFIDENCE = 0.95
#: Bootstrap resamples (scipy's default): the interval's ends move by about 1e-3 of its width
#: between resamplings.
RESAMPLES = 9999
#: Seed of the resampling's generator when none is passed: the same episodes, the same interval.
SEED = 0
#: The interval keys an evaluation's row carries, each a [low, high] pair of the figure named
#: without ``_ci95``.
INTERVAL_KEYS = ("dv_per_rev_mps_ci95", "distance_mean_km_ci95", "success_rate_ci95")


def _seeded(rng: np.random.Generator) -> dict:
    """scipy's keyword for the generator (``rng`` from scipy 1.15, ``random_state`` before)."""
    from scipy import stats

    name = "rng" if "rng" in inspect.signature(stats.bootstrap).parameters else "random_state"
    return {name: rng}


def bootstrap_interval(samples, statistic, rng: np.random.Generator | None = None) -> list[float]:
    """The :data:`CONFIDENCE` bootstrap interval ``[low, high]`` of ``statistic`` over episodes.

    Parameters
    ----------
    samples : tuple of arrays
        One array per quantity, one entry per episode; resampled together (paired: episode ``i``'s
        entries stay together).
    statistic : callable
        ``statistic(*arrays, axis)`` of the resampled arrays along ``axis``, vectorised (e.g. the
        total of the first over the total of the second).
    rng : numpy.random.Generator, optional
        The resampling's generator (default: a new one seeded with :data:`SEED`).

    Returns
    -------
    list of float
        ``[value, value]`` when there is nothing to resample (one episode, or every episode
        alike), the BCa interval otherwise, or the percentile interval where the BCa correction
        is undefined (NaNs where ``statistic`` is undefined on some resamples); widened to hold ``statistic`` of the episodes themselves should the bias
        correction move it past it (it can for very skewed samples).
    """
    from scipy import stats

    arrays = tuple(np.asarray(s, dtype=np.float64) for s in samples)
    value = float(statistic(*arrays, axis=-1))
    if arrays[0].size < 2 or all(np.ptp(a) == 0 for a in arrays):
        return [value, value]
    rng = np.random.default_rng(SEED) if rng is None else rng
    low = high = math.nan
    for method in ("BCa", "percentile"):
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # scipy warns where BCa is undefined: NaN below
                res = stats.bootstrap(arrays, statistic, n_resamples=RESAMPLES, vectorized=True,
                                      paired=True, axis=-1, confidence_level=CONFIDENCE,
                                      method=method, **_seeded(rng))  # fmt: skip
        low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(low) and math.isfinite(high):
            break
    if not (math.isfinite(low) and math.isfinite(high)):
        return [math.nan, math.nan]  # a statistic undefined on some resamples
    return [min(low, value), max(high, value)]


def _ratio(a, b, axis=-1):
    return np.sum(a, axis=axis) / np.sum(b, axis=axis)


def _mean(a, axis=-1):
    return np.mean(a, axis=axis)


def episode_intervals(dv_total_mps, revolutions, distance_mean_km, success,
                      rng: np.random.Generator | None = None) -> dict:  # fmt: skip
    """The :data:`INTERVAL_KEYS` of an evaluation from its episodes' figures (one entry each):
    ``dv_per_rev_mps_ci95`` of total dV (m/s) over total revolutions, ``distance_mean_km_ci95``
    of the mean of the episodes' mean distances (km), ``success_rate_ci95`` of the fraction of
    successes. ``rng``: the resampling's generator (default :data:`SEED`'s), drawn from in that
    order."""
    rng = np.random.default_rng(SEED) if rng is None else rng
    success = np.asarray(success, dtype=np.float64)
    return {
        "dv_per_rev_mps_ci95": bootstrap_interval((dv_total_mps, revolutions), _ratio, rng),
        "distance_mean_km_ci95": bootstrap_interval((distance_mean_km,), _mean, rng),
        "success_rate_ci95": bootstrap_interval((success,), _mean, rng),
    }
