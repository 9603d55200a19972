"""Means and 95% intervals over independent runs."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
from scipy import stats


def mean_interval(samples, axis: int = 0, confidence: float = 0.95) -> dict[str, list]:
    """Mean and Student-t interval along ``axis``; NaNs (e.g. 'no visited state yet') are
    skipped. With a single run the interval collapses to the mean."""
    samples = np.asarray(samples, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN columns give NaN, on purpose
        n = np.sum(~np.isnan(samples), axis=axis)
        mean = np.nanmean(samples, axis=axis)
        sd = np.nanstd(samples, axis=axis, ddof=1)
        half = stats.t.ppf(0.5 + confidence / 2, np.maximum(n - 1, 1)) * sd / np.sqrt(
            np.maximum(n, 1))
    half = np.where(n > 1, half, 0.0)
    return {"mean": _clean(mean), "lo": _clean(mean - half), "hi": _clean(mean + half)}


def paired_difference(values, reference) -> dict:
    """``values - reference``, paired by run (run r of both has the same seeded streams): the
    mean difference, its 95% interval and the two-sided paired t-test's p-value (1 when the
    differences are all zero or there is one run, 0 when they are all the same non-zero)."""
    values, reference = np.asarray(values, dtype=float), np.asarray(reference, dtype=float)
    diff = values - reference
    if len(diff) > 1 and np.ptp(diff) > 0:
        p = float(stats.ttest_rel(values, reference).pvalue)
    else:
        p = 1.0 if len(diff) < 2 or not np.any(diff) else 0.0
    interval = mean_interval(diff)
    return {"difference": interval["mean"][0], "lo": interval["lo"][0],
            "hi": interval["hi"][0], "p": p}


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjustment of p-values (controls the family-wise error rate)."""
    p = np.asarray(p_values, dtype=float)
    order = np.argsort(p)
    scaled = (len(p) - np.arange(len(p))) * p[order]
    adjusted = np.empty_like(p)
    adjusted[order] = np.minimum(1.0, np.maximum.accumulate(scaled))
    return adjusted


def with_holm(comparisons: dict, alpha: float = 0.05, higher_is_better: bool = True) -> dict:
    """``comparisons`` (name -> :func:`paired_difference`) with Holm's adjustment over them
    all (``p_holm``) and a verdict: "better" or "worse" (by the difference's sign, and whether
    the metric is better ``higher``) where the adjusted p is below ``alpha``, else "same"."""
    names = list(comparisons)
    adjusted = holm([comparisons[n]["p"] for n in names]) if names else []
    out = {}
    for name, p in zip(names, adjusted):
        c = comparisons[name]
        gained = c["difference"] > 0 if higher_is_better else c["difference"] < 0
        verdict = "same" if p >= alpha else ("better" if gained else "worse")
        out[name] = {**c, "p_holm": float(p), "verdict": verdict}
    return out


def em_fits(counts: list[dict]) -> dict:
    """The EM fits of some runs or records (each ``{"fits", "converged"}``) and the share that
    converged before the iteration cap."""
    fits = sum(c["fits"] for c in counts)
    done = sum(c["converged"] for c in counts)
    return {"fits": fits, "converged": done, "converged_share": done / fits if fits else 1.0}


def _clean(values) -> list:
    """JSON-safe list: NaN becomes None."""
    return [None if np.isnan(v) else float(v) for v in np.atleast_1d(values)]


def write_outputs(out: Path, results: dict, figure: str, plot) -> str:
    """Write ``results.json`` and the figure ``figure`` (drawn by ``plot(results, path)``) into
    ``out``; the line that says so."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    plot(results, out / figure)
    return f"wrote {out / 'results.json'} and {out / figure} ({results['wall_seconds']:.1f} s)"
