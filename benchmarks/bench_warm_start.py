"""The second EM start of every refit (``em_warm_start``): what it costs and what it buys.

The protocol of Fig. 2a (FlagWorld, seed 0, the defaults: T = 5000, a refit every 200 steps,
the observer epsilon-greedy around the latest pi-hat^m) run twice per run and model, with the
warm start off and on; everything else, the seeded streams included, is the same. Recorded per
setting: the EM iterations of all refits summed (both starts' when on) and the fits' seconds
(the cost), the share of refits that kept the previous estimate's fit, and V(start) of the
observer's policy at T over the mentor's V*(start): mean, lowest and how many runs end below
0.8 (EM's local optima put the observer on a wrong action: docs/noise.md, "The exact learner's
low tail").
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from imitation_ros.config import EMSettings, ProtocolConfig
from imitation_ros.experiments.protocol import ImitationRun

MODELS = ("factored", "unfactored")
#: a run below this share of V*(start) is one of the low tail
LOW = 0.8


def one_run(model: str, run: int, warm: bool, t_max: int) -> dict:
    config = ProtocolConfig(seed=0, t_max=t_max, em=EMSettings(warm_start=warm))
    protocol = ImitationRun(config, model, run)
    iterations, seconds, kept_previous = 0, 0.0, 0
    for _ in range(config.t_max // config.step):
        protocol.phase()
        fitted = protocol.learner.model
        iterations += fitted.n_iter_total_
        seconds += fitted.fit_seconds_
        kept_previous += fitted.start_ == "previous"
    ratio = protocol.metrics().value_start / protocol.mentor.values[protocol.mdp.start_state]
    return {"iterations": iterations, "seconds": seconds, "kept_previous": kept_previous,
            "fits": config.t_max // config.step, "value_start_ratio": float(ratio)}


def run(quick: bool) -> dict:
    runs, t_max = (2, 1000) if quick else (10, 5000)
    rows = []
    tasks = [(model, warm) for model in MODELS for warm in (False, True)]
    for model, warm in tqdm(tasks, desc="warm start", unit="setting"):
        results = [one_run(model, r, warm, t_max) for r in range(runs)]
        ratios = np.array([r["value_start_ratio"] for r in results])
        rows.append({"model": model, "warm_start": warm, "runs": runs,
                     "iterations": int(sum(r["iterations"] for r in results)),
                     "seconds": float(sum(r["seconds"] for r in results)),
                     "kept_previous_share": sum(r["kept_previous"] for r in results) /
                     sum(r["fits"] for r in results),
                     "value_start_ratio_mean": float(ratios.mean()),
                     "value_start_ratio_min": float(ratios.min()),
                     "runs_below_low": int(np.sum(ratios < LOW)),
                     "value_start_ratio_runs": ratios.tolist()})
    return {"config": {"seed": 0, "t_max": t_max, "runs": runs, "quick": quick, "low": LOW},
            "rows": rows}


def table(result: dict) -> str:
    rows = {(r["model"], r["warm_start"]): r for r in result["rows"]}
    lines = [f"{result['config']['runs']} runs per model, T = {result['config']['t_max']}",
             "| model | warm start | V(start)/V* mean | lowest | runs < "
             f"{result['config']['low']} | EM iterations | × | fit s | kept the previous's |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for (model, warm), r in rows.items():
        ratio = r["iterations"] / rows[(model, False)]["iterations"]
        lines.append(f"| {model} | {'on' if warm else 'off'} | {r['value_start_ratio_mean']:.3f} "
                     f"| {r['value_start_ratio_min']:.3f} | {r['runs_below_low']} | "
                     f"{r['iterations']:,} | {ratio:.2f} | {r['seconds']:.1f} | "
                     f"{100 * r['kept_previous_share']:.0f}% |")
    return "\n".join(lines)
