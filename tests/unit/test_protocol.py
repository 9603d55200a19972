"""The batch protocol and the fig2a command: reproducibility, outputs, user errors."""

import dataclasses
import json
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest

from imitation_ros.config import ProtocolConfig
from imitation_ros.control.exploration import EpsilonSchedule
from imitation_ros.control.mentor import Mentor
from imitation_ros.experiments.protocol import ImitationRun
from imitation_ros.seeding import component_rng

CLI = [sys.executable, "-m", "imitation_ros.cli.main"]


def test_same_seed_same_run_different_seed_different_run():
    config = ProtocolConfig(t_max=600)
    a = ImitationRun(config, "factored", run=0)
    b = ImitationRun(config, "factored", run=0)
    c = ImitationRun(ProtocolConfig(t_max=600, seed=1), "factored", run=0)
    curves = [[asdict(p) for p in r.run_all()] for r in (a, b, c)]
    for p in curves[0]:
        p.pop("fit_seconds")
    for p in curves[1] + curves[2]:
        p.pop("fit_seconds")
    np.testing.assert_equal(curves[0], curves[1])   # NaN-aware: no visited state at T = 0
    np.testing.assert_array_equal(a.learner.pi_hat, b.learner.pi_hat)
    assert not np.array_equal(a.learner.pi_hat, c.learner.pi_hat)


def test_runs_of_one_world_share_its_solved_mentor_and_run_as_with_their_own():
    config = ProtocolConfig(t_max=400)
    other_epsilon = dataclasses.replace(config, seed=3, epsilon=EpsilonSchedule(0.5, 0.1))
    shared = ImitationRun(config, "factored")
    assert ImitationRun(other_epsilon, "unfactored").mentor is shared.mentor
    assert ImitationRun(ProtocolConfig(t_max=400, slip=0.2), "factored").mentor is not \
        shared.mentor
    mdp = config.mdp()
    own = ImitationRun(config, "factored", mdp=mdp, mentor=Mentor.solve(mdp, config.value_tol))
    curves = [[dataclasses.replace(p, fit_seconds=0.0) for p in r.run_all()]
              for r in (shared, own)]
    np.testing.assert_equal([asdict(p) for p in curves[0]], [asdict(p) for p in curves[1]])
    np.testing.assert_array_equal(shared.learner.pi_hat, own.learner.pi_hat)


def test_components_draw_from_independent_streams():
    draws = {c: component_rng(7, c).random(4).tolist() for c in ("mentor", "observer", "learner")}
    assert len({tuple(v) for v in draws.values()}) == 3
    assert component_rng(7, "mentor").random(4).tolist() == draws["mentor"]
    with pytest.raises(ValueError):
        component_rng(7, "nobody")


def test_the_mentor_stream_does_not_depend_on_the_model():
    config = ProtocolConfig(t_max=400)
    runs = [ImitationRun(config, m) for m in ("unfactored", "factored")]
    for r in runs:
        r.run_all()
    assert runs[0].learner.stats.mentor_arrays()[2].tolist() == \
        runs[1].learner.stats.mentor_arrays()[2].tolist()


def test_fig2a_command_writes_results_and_figure(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run(CLI + ["experiment", "fig2a", "--runs", "2", "--t-max", "400",
                                 "--workers", "2", "--out", str(out)],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    results = json.loads((out / "results.json").read_text())
    assert (out / "fig2a.png").stat().st_size > 10_000
    assert results["config"]["runs"] == 2 and "S#F.#.G" in results["config"]["map_text"]
    assert results["uniform_error"]["unfactored"]["pi"] == pytest.approx(1.5)
    assert results["mentor_value_start"] > 0
    for model in ("unfactored", "factored"):
        entry = results["models"][model]
        assert entry["T"] == [0, 200, 400]
        for name in ("pi_error", "pi_error_visited", "tau_error", "tau_error_visited", "reward",
                     "log_likelihood", "value_start", "fit_seconds"):
            assert set(entry[name]) == {"mean", "lo", "hi"} and len(entry[name]["mean"]) == 3
    assert "mentor V(start)" in done.stdout


@pytest.mark.parametrize("args, words", [
    (["--map", "MISSING.map"], "cannot read the map file"),
    (["--t-max", "300"], "multiple of step"),
    (["--slip", "2"], "slip must be in [0, 1]"),
    (["--n-iter", "-3"], "n_iter"),
])
def test_fig2a_user_errors_are_one_line(tmp_path, args, words):
    done = subprocess.run(CLI + ["experiment", "fig2a", "--runs", "1", "--out",
                                 str(tmp_path / "o")] + args,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert words in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "o").exists()


def test_bad_map_file_error_names_line_and_column(tmp_path):
    bad = tmp_path / "bad.map"
    bad.write_text("S.G\n.?.\n")
    done = subprocess.run(CLI + ["experiment", "fig2a", "--map", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and f"{bad}:2:2: unknown character" in done.stderr
