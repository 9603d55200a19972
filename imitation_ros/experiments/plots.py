"""Figures: the four panels of the paper's Fig. 2a (factored curves beside, as in Fig. 3b)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")   # files only; no display on robots or CI
import matplotlib.pyplot as plt  # noqa: E402

from imitation_ros.experiments.summary import em_fits  # noqa: E402

MODEL_STYLE = {"unfactored": {"color": "tab:blue", "label": "unfactored"},
               "factored": {"color": "tab:orange", "label": "factored"}}


def _band(ax, T, curve, color, label, linestyle="-"):
    mean = [float("nan") if v is None else v for v in curve["mean"]]
    lo = [float("nan") if v is None else v for v in curve["lo"]]
    hi = [float("nan") if v is None else v for v in curve["hi"]]
    ax.plot(T, mean, color=color, linestyle=linestyle, label=label)
    ax.fill_between(T, lo, hi, color=color, alpha=0.2, linewidth=0)


def plot_fig2a(results: dict, path: Path, title: str | None = None) -> Path:
    """Errors, reward per phase, log-likelihood and V(start), mean with 95% bands."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    ax_err, ax_rew, ax_ll, ax_val = axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]
    step = results["config"]["step"]
    for model, entry in results["models"].items():
        style = MODEL_STYLE.get(model, {"color": "tab:green", "label": model})
        color, name, T = style["color"], style["label"], entry["T"]
        _band(ax_err, T, entry["pi_error"], color, f"π^m, all states ({name})")
        _band(ax_err, T, entry["pi_error_visited"], color, f"π^m, mentor-visited ({name})", ":")
        _band(ax_err, T, entry["tau_error"], color, f"τ, all pairs ({name})", "--")
        _band(ax_err, T, entry["tau_error_visited"], color, f"τ, visited pairs ({name})", "-.")
        _band(ax_rew, T[1:], _tail(entry["reward"]), color, f"observer ({name})")
        _band(ax_ll, T, entry["log_likelihood"], color, name)
        _band(ax_val, T, entry["value_start"], color, f"observer, current ε ({name})")
        _band(ax_val, T, entry["value_start_greedy"], color, f"observer, greedy ({name})", ":")
    first = next(iter(results["models"].values()))
    _band(ax_rew, first["T"][1:], _tail(first["mentor_reward"]), "black", "mentor", "--")
    for model, err in results["uniform_error"].items():
        color = MODEL_STYLE.get(model, {"color": "gray"})["color"]
        ax_err.axhline(err["pi"], color="gray", linewidth=0.8)
        ax_err.axhline(err["tau"], color=color, linewidth=0.8, linestyle="--", alpha=0.6)
    ax_val.axhline(results["mentor_value_start"], color="black", linestyle="--", label="mentor V*")
    ax_err.set(title="Error in parameters (mean abs. difference; grey/thin: uniform)",
               xlabel="T (steps)", ylabel="error")
    ax_rew.set(title=f"Reward in the last {step} steps", xlabel="T (steps)", ylabel="reward")
    ax_ll.set(title="Log-likelihood of the learned parameters", xlabel="T (steps)",
              ylabel="log P(evidence | θ̂)")
    ax_val.set(title="Value of the start state, V_π̂o(S), true τ", xlabel="T (steps)",
               ylabel="V(start)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    runs = results["config"]["runs"]
    map_name = results["config"].get("map_name", "FlagWorld")
    converged = ", ".join(f"{model} {100 * entry['em_fits']['converged_share']:.0f}%"
                          for model, entry in results["models"].items() if "em_fits" in entry)
    policy = results["config"].get("plan", {}).get("policy", "imitate")
    fig.suptitle(title or f"EM imitation learning on {map_name}"
                 f"{' (ParamImit+R)' if policy == 'plan' else ''}"
                 f" ({runs} runs, mean and 95% interval; EM fits converged: {converged})")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _tail(curve: dict) -> dict:
    """A curve without its T = 0 point (no steps taken yet, nothing to report)."""
    return {key: values[1:] for key, values in curve.items()}


LEARNER_STYLE = {"naive": "--", "aware": "-"}


def _converged_share(results: dict, model: str) -> float:
    """The share of a noise run's EM fits of ``model`` that converged."""
    return em_fits([r["em_fits"] for r in results["results"] if r["model"] == model])[
        "converged_share"]


def plot_noise(results: dict, path: Path) -> Path:
    """V(start)/V* and the pi^m error against the noise, one line per model, learner and
    dropout, with 95% intervals (``imitation-ros experiment noise``)."""
    config = results["config"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    markers = dict(zip(config["dropout"], ("o", "s", "^", "D", "v")))
    for model in config["models"]:
        color = MODEL_STYLE.get(model, {"color": "tab:green"})["color"]
        for learner, dropout in ((lr, d) for lr in LEARNER_STYLE for d in config["dropout"]):
            rows = [r for r in results["results"] if r["model"] == model and
                    r["learner"] == learner and r["dropout"] == dropout]
            x = [r["noise"] for r in rows]
            for ax, name in zip(axes, ("value_start_ratio", "pi_error_visited")):
                mean = [r[name]["mean"] for r in rows]
                err = [[m - r[name]["lo"] for m, r in zip(mean, rows)],
                       [r[name]["hi"] - m for m, r in zip(mean, rows)]]
                ax.errorbar(x, mean, yerr=err, color=color, linestyle=LEARNER_STYLE[learner],
                            marker=markers[dropout], capsize=3,
                            label=f"{model}, {learner}, δ = {dropout}")
    noise = "σ (cells)" if config["observation"] == "pose" else "ρ"
    axes[0].set(title="V(start) / V*(start) at T = t_max", xlabel=noise, ylabel="ratio")
    axes[1].set(title="π^m error on the mentor's states", xlabel=noise, ylabel="error")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    shares = ", ".join(f"{model} {100 * _converged_share(results, model):.0f}%"
                       for model in config["models"])
    fig.suptitle(f"Mentor seen through a sensor: {config['observation']} observations, "
                 f"T = {config['t_max']}, {config['runs']} runs\n(mean and 95% interval; "
                 f"solid aware, dashed naive; EM fits converged: {shares})", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
