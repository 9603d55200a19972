"""`imitation-ros experiment noise`: the sensed protocol, its records, its command."""

import json
import subprocess
import sys

import numpy as np
import pytest

from imitation_ros.config import ProtocolConfig
from imitation_ros.domain.sensor import make_sensor
from imitation_ros.experiments.noise import SensedRun, run_experiment

CLI = [sys.executable, "-m", "imitation_ros.cli.main"]
METRICS = ("value_start_ratio", "pi_error_visited", "tau_error")


@pytest.mark.parametrize("model", ["unfactored", "factored"])
def test_without_noise_the_aware_learner_is_the_naive_one(model):
    config = ProtocolConfig(t_max=400, step=200)
    sensor = make_sensor(config.grid(), "cell", 0.0)
    naive = SensedRun(config, model, 1, sensor, "naive").final()
    aware = SensedRun(config, model, 1, sensor, "aware").final()
    for name in METRICS:
        assert aware[name] == pytest.approx(naive[name], rel=1e-9, abs=1e-12)


def test_naive_factored_learner_drops_and_counts_impossible_transitions():
    config = ProtocolConfig(t_max=400, step=200)
    sensor = make_sensor(config.grid(), "cell", 0.3)
    run = SensedRun(config, "factored", 0, sensor, "naive")
    result = run.final()
    assert result["impossible"] > 0
    assert run.learner.stats.n_mentor + result["impossible"] <= 400


def test_records_hold_every_point_with_intervals():
    config = ProtocolConfig(t_max=200, step=100)
    results = run_experiment(config, "location", (0.0, 0.2), (0.0, 0.5), ("factored",), runs=2,
                             progress=False)
    assert results["config"]["observation"] == "location"
    records = results["results"]
    assert len(records) == 2 * 2 * 2
    assert {(r["noise"], r["dropout"], r["learner"]) for r in records} == {
        (n, d, lr) for n in (0.0, 0.2) for d in (0.0, 0.5) for lr in ("naive", "aware")}
    for record in records:
        for name in METRICS:
            metric = record[name]
            assert metric["lo"] <= metric["mean"] <= metric["hi"]
            assert np.isfinite(metric["mean"])
    # the flags are hidden: even without noise and dropout the two learners differ, and are
    # compared at every point
    assert {(p["noise"], p["dropout"]) for p in results["paired"]} == {
        (n, d) for n in (0.0, 0.2) for d in (0.0, 0.5)}


def test_paired_tests_compare_each_run_of_aware_with_the_same_run_of_naive():
    config = ProtocolConfig(t_max=300, step=150)
    results = run_experiment(config, "cell", (0.0, 0.3), (0.0,), ("factored",), runs=3,
                             progress=False)
    by_learner = {r["learner"]: r for r in results["results"] if r["noise"] == 0.3}
    (paired,) = results["paired"]           # rho = 0 is left out: there the two are one
    assert (paired["noise"], paired["dropout"], paired["model"]) == (0.3, 0.0, "factored")
    for name in ("value_start_ratio", "pi_error_visited"):
        aware, naive = (np.array(by_learner[k]["runs"][name]) for k in ("aware", "naive"))
        # the runs are the runs: each one again, alone, gives its value
        again = SensedRun(config, "factored", 2, make_sensor(config.grid(), "cell", 0.3),
                          "aware").final()[name]
        assert aware[2] == pytest.approx(again, rel=1e-12)
        assert aware.mean() == pytest.approx(by_learner["aware"][name]["mean"])
        tested = paired[name]
        assert tested["difference"] == pytest.approx(np.mean(aware - naive))
        assert tested["lo"] <= tested["difference"] <= tested["hi"]
        assert tested["p_holm"] == pytest.approx(tested["p"])     # a family of one
    # aware sees through rho = 0.3 where naive learns the noise: pi error is lower, every run
    assert paired["pi_error_visited"]["hi"] < 0


def test_noise_command_writes_results_and_figure(tmp_path):
    out = tmp_path / "out"
    args = ["experiment", "noise", "--observation", "pose", "--noise", "0.3", "--dropout",
            "0,0.2", "--models", "factored", "--runs", "2", "--t-max", "200", "--step", "100",
            "--workers", "2", "--out", str(out)]
    done = subprocess.run(CLI + args, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    results = json.loads((out / "results.json").read_text())
    assert (out / "noise.png").stat().st_size > 10_000
    assert len(results["results"]) == 4 and results["config"]["runs"] == 2
    assert "| sigma |" in done.stdout and "aware - naive" in done.stdout
    assert len(results["paired"]) == 2 and results["paired"][0]["model"] == "factored"
    again = subprocess.run(CLI + args, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "--force" in again.stderr


@pytest.mark.parametrize("args, words", [
    (["--noise", "0,2"], "numbers in [0, 1]"),
    (["--noise", "x"], "not a list of numbers"),
    (["--models", "dense"], "choose from"),
    (["--observation", "pose", "--noise", "0,0.5"], "sigma"),
])
def test_noise_user_errors_are_one_line(tmp_path, args, words):
    done = subprocess.run(CLI + ["experiment", "noise", "--out", str(tmp_path / "o")] + args,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert words in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "o").exists()
