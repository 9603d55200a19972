"""The fig2b experiment: the metric's formula, reproducibility, the CLI and its results."""

import json

import numpy as np
import pytest

from imitation_ros.cli.main import main
from imitation_ros.errors import UserError
from imitation_ros.experiments.fig2b import (
    METHODS,
    Fig2bConfig,
    block_rewards,
    run_experiment,
    run_one,
)

SHORT = dict(phase1_steps=1000, phase2_steps=1000, imitation_steps=400, runs=2)


def test_block_rewards_is_the_documented_formula():
    rng = np.random.default_rng(0)
    rewards = rng.integers(0, 4, size=600) * (rng.random(600) < 0.1)
    gamma, block = 0.99, 200
    discounted = np.mean([sum(gamma ** k * rewards[200 * b + k] for k in range(block))
                          for b in range(3)])
    undiscounted = rewards.sum() / 3
    assert block_rewards(rewards, gamma, block) == pytest.approx((discounted, undiscounted))


def test_runs_are_seeded_and_reproducible():
    config = Fig2bConfig(**SHORT, methods=("epsilon_greedy", "paramimit"))
    for method in config.methods:
        a, b = run_one(config, method, 1), run_one(config, method, 1)
        assert (a["phase1"], a["phase2"]) == (b["phase1"], b["phase2"])
    other = Fig2bConfig(**{**SHORT, "methods": ("epsilon_greedy",)}, seed=5)
    assert run_one(other, "epsilon_greedy", 1)["phase1_undiscounted"] != \
        run_one(config, "epsilon_greedy", 1)["phase1_undiscounted"]


def test_pool_and_single_process_agree():
    config = Fig2bConfig(**SHORT, methods=("boltzmann", "bco", "mentor"))
    serial = run_experiment(config, workers=1, progress=False)
    pooled = run_experiment(config, workers=2, progress=False)
    for method in config.methods:
        assert serial["methods"][method]["runs"] == pooled["methods"][method]["runs"]


def test_imitation_methods_get_the_paramimit_budget_and_are_frozen():
    config = Fig2bConfig(**SHORT)
    assert config.steps("paramimit") == {"phase1": 400, "phase2": 1000,
                                         "learning_in_phase2": False}
    assert config.steps("bco")["phase1"] == 400
    assert config.steps("rmax") == {"phase1": 1000, "phase2": 1000, "learning_in_phase2": True}
    assert config.steps("mentor")["learning_in_phase2"] is False


def test_cli_writes_results_and_figure(tmp_path, capsys):
    out = tmp_path / "fig2b"
    methods = "bco,paramimit_factored,mentor"
    assert main(["experiment", "fig2b", "--runs", "2", "--methods", methods, "--seed", "3",
                 "--slip", "0.1", "--workers", "1", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert list(results["methods"]) == methods.split(",")
    for entry in results["methods"].values():
        for phase in ("phase1", "phase2", "phase1_undiscounted", "phase2_undiscounted"):
            assert entry[phase]["lo"] <= entry[phase]["mean"] <= entry[phase]["hi"]
            assert len(entry["runs"][phase]) == 2
        assert set(entry["steps"]) == {"phase1", "phase2", "learning_in_phase2"}
        assert isinstance(entry["hyperparameters"], dict)
    assert results["methods"]["paramimit_factored"]["steps"]["phase1"] == 4000
    assert results["methods"]["paramimit_factored"]["hyperparameters"]["em"]["tau_prior"] > 0
    assert "gamma^k" in results["config"]["metric"]["discounted"]
    assert results["config"]["seed"] == 3 and results["config"]["runs"] == 2
    mentor = results["methods"]["mentor"]
    assert mentor["phase2"]["mean"] > 0.9 * results["config"]["mentor_value_start"] * (
        1 - results["config"]["gamma"] ** 200)      # the mentor's value per 200 steps, roughly
    assert (out / "fig2b.png").stat().st_size > 10_000
    assert "| `mentor` |" in capsys.readouterr().out
    assert results["methods"]["paramimit_factored"]["em_fits"]["fits"] == 2 * 4000 // 200
    assert "em_fits" not in results["methods"]["bco"]
    compared = results["comparisons"]["paramimit_factored"]["methods"]
    assert set(compared) == {"bco", "mentor"}
    assert all(c["p"] <= c["p_holm"] <= 1 for c in compared.values())


def test_cli_rejects_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "fig2b", "--methods", "uniform,nope"])
    assert exc.value.code == 2 and "nope" in capsys.readouterr().err
    code = main(["experiment", "fig2b", "--map", str(tmp_path / "missing.map"),
                 "--out", str(tmp_path)])
    assert code == 2 and "missing.map" in capsys.readouterr().err
    with pytest.raises(UserError, match="slip"):
        Fig2bConfig(slip=1.5)
    assert METHODS[-1] == "mentor" and len(METHODS) == 19
