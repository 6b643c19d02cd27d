"""Statistics for ``oprl table``: IQM with stratified-bootstrap intervals and the probability of
improvement, after rliable (Agarwal, Schwarzer, Castro, Courville & Bellemare, "Deep
Reinforcement Learning at the Edge of the Statistical Precipice", NeurIPS 2021).

rliable is an optional extra (it pulls arch, pandas, scipy, seaborn, statsmodels):
``pip install 'oprl[stats]'``. :func:`require_rliable` raises a one-line error naming it when it
is missing (or fails to import).

* :func:`iqm_interval`: the interquartile mean over runs (rliable's ``aggregate_iqm``:
  ``scipy.stats.trim_mean(x, 0.25)``, which trims ``floor(n / 4)`` runs from each end, so for 9
  seeds the mean of the middle 5) and its percentile 95 % interval from rliable's stratified
  bootstrap (runs resampled with replacement within each task; one task here).
* :func:`improvement`: rliable's probability of improvement ``P(X > Y)`` (the Mann-Whitney U
  statistic over all pairs of runs, ties counting half) with its stratified-bootstrap interval,
  and the paired per-seed differences ``x_s - y_s`` over the seeds both have: their mean with
  a percentile bootstrap 95 % interval (seeds resampled together), wins / ties / losses, and the
  paired probability ``P(x_s > y_s)`` (ties half) with its bootstrap interval.

Every bootstrap takes a seed (``seed``, default 0) and ``reps`` resamples: same inputs, same
numbers.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from oprl_cli.errors import OprlError

#: bootstrap resamples per interval (rliable's default is 50,000; 2,000 keeps `oprl table` fast
#: and moves a 95 % bound by about 0.01 on these tables)
DEFAULT_REPS = 2000
CONFIDENCE = 0.95


def require_rliable():
    """``(rliable.library, rliable.metrics)``, or a one-line OprlError naming the extra."""
    try:
        from rliable import library, metrics
    except Exception as e:  # noqa: BLE001 - ImportError, or a broken dependency (arch / pandas)
        raise OprlError("oprl table's statistics (IQM, bootstrap intervals, probability of "
                        "improvement) need rliable: pip install 'oprl[stats]' "
                        f"({type(e).__name__}: {e})") from e
    return library, metrics


def _clean(values) -> np.ndarray:
    v = np.asarray([float(x) for x in values if x is not None and math.isfinite(float(x))],
                   np.float64)
    return v


def _interval(rly, score_dict: dict, func, reps: int, seed: int) -> tuple[dict, dict]:
    import warnings

    # rliable's StratifiedIndependentBootstrap (the probability of improvement's) draws from
    # numpy's global generator whatever random_state says: seed that too, and restore it
    state = np.random.get_state()
    np.random.seed(int(seed) & 0xFFFFFFFF)
    try:
        with warnings.catch_warnings():  # arch deprecates the RandomState rliable passes it
            warnings.simplefilter("ignore", FutureWarning)
            return rly.get_interval_estimates(score_dict, func, reps=int(reps),
                                              confidence_interval_size=CONFIDENCE,
                                              random_state=np.random.RandomState(int(seed)))
    finally:
        np.random.set_state(state)


def iqm_interval(values: Sequence[float], reps: int = DEFAULT_REPS, seed: int = 0) -> dict:
    """``{"iqm", "lo", "hi", "n"}``: the IQM of ``values`` (one per run) and its stratified
    bootstrap 95 % interval (None for fewer than 2 values: no interval)."""
    v = _clean(values)
    if v.size == 0:
        return {"iqm": None, "lo": None, "hi": None, "n": 0}
    rly, metrics = require_rliable()
    point = float(metrics.aggregate_iqm(v[:, None]))
    if v.size < 2:
        return {"iqm": point, "lo": None, "hi": None, "n": 1}
    pt, ci = _interval(rly, {"x": v[:, None]}, lambda x: np.array([metrics.aggregate_iqm(x)]),
                       reps, seed)
    return {"iqm": point, "lo": float(ci["x"][0][0]), "hi": float(ci["x"][1][0]),
            "n": int(v.size)}


def _paired_boot(d: np.ndarray, reps: int, seed: int) -> tuple[list, list]:
    """Percentile bootstrap 95 % intervals of the mean difference and of ``P(d > 0)`` (ties
    half), seeds resampled with replacement."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xB007]))
    idx = rng.integers(0, d.size, (int(reps), d.size))
    s = d[idx]
    means = s.mean(1)
    wins = ((s > 0) + 0.5 * (s == 0)).mean(1)
    a = (1 - CONFIDENCE) / 2
    q = [100 * a, 100 * (1 - a)]
    return np.percentile(means, q).tolist(), np.percentile(wins, q).tolist()


def improvement(x: dict[int, float], y: dict[int, float], reps: int = DEFAULT_REPS,
                seed: int = 0) -> dict:
    """How ``x`` (seed -> score) compares with ``y`` (seed -> score; Random, say).

    ``poi``, ``poi_lo``, ``poi_hi``: rliable's probability of improvement over all runs and its
    stratified-bootstrap 95 % interval; ``paired``: over the seeds both have, ``n``, the
    per-seed differences ``diffs`` (sorted by seed), ``mean_diff`` and its interval
    (``diff_lo``, ``diff_hi``), ``wins`` / ``ties`` / ``losses``, and ``p_better`` (the
    fraction of seeds where x is higher, ties half) with its interval. ``significant``: the
    rliable interval lies above 0.5.
    """
    xv, yv = _clean(x.values()), _clean(y.values())
    out: dict = {"n_x": int(xv.size), "n_y": int(yv.size), "poi": None, "poi_lo": None,
                 "poi_hi": None, "significant": False, "paired": None}
    if xv.size == 0 or yv.size == 0:
        return out
    rly, metrics = require_rliable()
    out["poi"] = float(metrics.probability_of_improvement(xv[:, None], yv[:, None]))
    if xv.size >= 2 and yv.size >= 2:
        _, ci = _interval(rly, {"x,y": [xv[:, None], yv[:, None]]},
                          lambda a, b: np.array([metrics.probability_of_improvement(a, b)]),
                          reps, seed)
        out["poi_lo"], out["poi_hi"] = float(ci["x,y"][0][0]), float(ci["x,y"][1][0])
        out["significant"] = out["poi_lo"] > 0.5
    seeds = sorted(s for s in set(x) & set(y)
                   if x[s] is not None and y[s] is not None and
                   math.isfinite(float(x[s])) and math.isfinite(float(y[s])))
    if seeds:
        d = np.asarray([float(x[s]) - float(y[s]) for s in seeds])
        p = {"n": len(seeds), "seeds": seeds, "diffs": d.tolist(), "mean_diff": float(d.mean()),
             "wins": int((d > 0).sum()), "ties": int((d == 0).sum()),
             "losses": int((d < 0).sum()),
             "p_better": float(((d > 0) + 0.5 * (d == 0)).mean()),
             "diff_lo": None, "diff_hi": None, "p_lo": None, "p_hi": None}
        if len(seeds) >= 2:
            (p["diff_lo"], p["diff_hi"]), (p["p_lo"], p["p_hi"]) = _paired_boot(d, reps, seed)
        out["paired"] = p
    return out


def fmt_interval(st: dict | None, key: str = "iqm", digits: int = 3) -> str:
    """``iqm [lo, hi]`` (``-`` for none)."""
    if not st or st.get(key) is None:
        return "-"
    s = f"{st[key]:.{digits}f}"
    if st.get("lo") is not None:
        s += f" [{st['lo']:.{digits}f}, {st['hi']:.{digits}f}]"
    return s


def fmt_poi(imp: dict | None) -> str:
    """``0.78 [0.55, 0.95]*`` (``*``: the interval lies above 0.5)."""
    if not imp or imp.get("poi") is None:
        return "-"
    s = f"{imp['poi']:.2f}"
    if imp.get("poi_lo") is not None:
        s += f" [{imp['poi_lo']:.2f}, {imp['poi_hi']:.2f}]"
    return s + ("*" if imp.get("significant") else "")


def fmt_paired(imp: dict | None, digits: int = 3) -> str:
    """``+0.012 [-0.004, 0.030], 6/1/2`` (mean per-seed difference, its interval, W/T/L)."""
    p = (imp or {}).get("paired")
    if not p:
        return "-"
    s = f"{p['mean_diff']:+.{digits}f}"
    if p.get("diff_lo") is not None:
        s += f" [{p['diff_lo']:+.{digits}f}, {p['diff_hi']:+.{digits}f}]"
    return s + f", {p['wins']}/{p['ties']}/{p['losses']}"
