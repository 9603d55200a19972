"""The tuning protocol: the same budget for every method, candidates from each method's declared
space, the best-scoring one chosen, tuning and reporting seeds kept apart, and fig2a/fig2b
running with what the file chose."""

import json

import pytest

from imitation_ros import settings
from imitation_ros.cli.main import main
from imitation_ros.errors import UserError
from imitation_ros.experiments import tuned
from imitation_ros.experiments.fig2b import (
    METHODS,
    SEARCH_SPACES,
    Fig2bConfig,
    run_one,
    settings_used,
)
from imitation_ros.experiments.tune import BUDGET, TUNING_SEED, candidates, default_settings, tune
from support import REPO

SHORT = dict(phase1_steps=1000, phase2_steps=1000, imitation_steps=400, runs=1,
             seed=TUNING_SEED)


def test_every_method_declares_a_space_holding_its_defaults_and_the_whole_budget():
    config = Fig2bConfig()
    for method in METHODS:
        space = SEARCH_SPACES[method]
        tried = candidates(method, config, BUDGET, TUNING_SEED)
        if not space:
            assert tried == [] and method in ("uniform", "mentor")
            continue
        assert len(tried) == BUDGET, method                     # the same budget for all
        assert tried[0] == default_settings(method, config)      # the defaults come first
        assert len({tuple(sorted(c.items())) for c in tried}) == BUDGET     # all distinct
        assert all(c[k] in space[k] for c in tried for k in space)


def test_the_draw_is_seeded_per_method():
    config = Fig2bConfig()
    draw = candidates("epsilon_greedy", config, BUDGET, TUNING_SEED)
    assert draw == candidates("epsilon_greedy", config, BUDGET, TUNING_SEED)
    assert draw != candidates("epsilon_greedy", config, BUDGET, TUNING_SEED + 1)


def test_tune_scores_every_candidate_on_the_tuning_seed_and_keeps_the_best():
    config = Fig2bConfig(**SHORT, methods=("rmax", "paramimit_factored", "uniform"))
    result = tune(config, budget=3, progress=False)
    assert result["seed"] == TUNING_SEED and result["budget"]["configurations"] == 3
    assert result["methods"]["uniform"] == {"space": {}, "chosen": {}, "chosen_score": None,
                                            "default_score": None, "trials": []}
    for method in ("rmax", "paramimit_factored"):
        entry = result["methods"][method]
        scores = [t["score"] for t in entry["trials"]]
        assert len(scores) == 3 and entry["chosen_score"] == max(scores)
        assert entry["default_score"] == scores[0]
        # a trial's score is the run of fig2b's protocol with those settings on the seed
        best = entry["trials"][scores.index(max(scores))]
        again = Fig2bConfig(**{**SHORT, "methods": (method,)},
                            method_settings={method: best["settings"]})
        assert run_one(again, method, 0)["phase2"] == best["runs"][0] == best["score"]


def test_tuning_and_reporting_seeds_are_disjoint(tmp_path, capsys):
    with pytest.raises(UserError, match="tuning seed"):
        tune(Fig2bConfig(**{**SHORT, "seed": tuned.REPORTING_SEED}), budget=1, progress=False)
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"seed": 7, "budget": {}, "methods": {}}))
    code = main(["experiment", "fig2b", "--runs", "1", "--methods", "uniform", "--seed", "7",
                 "--tuned", str(path), "--out", str(tmp_path / "out")])
    assert code == 2 and "seed 7 is the tuning seed" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_committed_tuning_and_figures_keep_the_rule():
    """The committed file was tuned on its own seed; the committed figures report on another
    and ran with the file's choices."""
    committed = tuned.load(tuned.TUNED_FILE)
    assert committed["seed"] != tuned.REPORTING_SEED
    # every method with something to tune, with the same budget of configurations and runs
    assert list(committed["methods"]) == [m for m in METHODS if SEARCH_SPACES[m]]
    assert committed["budget"]["runs"] >= 3
    assert {len(t["runs"]) for e in committed["methods"].values() for t in e["trials"]} == \
        {committed["budget"]["runs"]}
    budgets = {len(e["trials"]) for e in committed["methods"].values() if e["space"]}
    assert budgets == {committed["budget"]["configurations"]}
    fig2b = json.loads((REPO / "docs/fig2b/results.json").read_text())
    assert fig2b["config"]["seed"] == tuned.REPORTING_SEED
    assert fig2b["config"]["tuning"]["seed"] == committed["seed"]
    for method, entry in fig2b["methods"].items():
        chosen = committed["methods"].get(method, {}).get("chosen", {})
        used = settings_used(method, entry["hyperparameters"])
        assert {k: used[k] for k in chosen} == chosen, method
    fig2a = json.loads((REPO / "docs/fig2a/results.json").read_text())
    assert fig2a["config"]["seed"] == tuned.REPORTING_SEED
    for model, entry in fig2a["models"].items():
        method = {"unfactored": "paramimit", "factored": "paramimit_factored"}[model]
        schedule = entry.get("epsilon_schedule", fig2a["config"].get("epsilon"))
        used = {f"epsilon_{k}": v for k, v in schedule.items()}
        if fig2a["config"].get("tuning"):
            chosen = committed["methods"][method]["chosen"]
            assert {k: used[k] for k in chosen} == chosen, model
        else:       # a figure that records no tuning ran with the table's defaults
            assert used == {k: settings.default(k) for k in used}, model


def test_fig2a_and_fig2b_run_with_the_tuned_settings(tmp_path):
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"seed": 9, "budget": {}, "methods": {
        "epsilon_greedy": {"chosen": {"alpha": 0.5, "epsilon_half_life": 500.0}},
        "paramimit_factored": {"chosen": {"epsilon_half_life": 250.0}}}}))
    out = tmp_path / "b"
    assert main(["experiment", "fig2b", "--runs", "1", "--methods",
                 "epsilon_greedy,paramimit_factored", "--workers", "1", "--tuned", str(path),
                 "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    greedy = results["methods"]["epsilon_greedy"]["hyperparameters"]
    assert (greedy["alpha"], greedy["epsilon_half_life"], greedy["epsilon_end"]) == \
        (0.5, 500.0, 0.05)
    assert results["methods"]["paramimit_factored"]["hyperparameters"]["epsilon"][
        "half_life"] == 250.0
    assert results["config"]["tuning"]["seed"] == 9
    for flags, half_life in (([], 250.0), (["--epsilon-half-life", "700"], 700.0)):
        out = tmp_path / f"a{half_life}"
        assert main(["experiment", "fig2a", "--runs", "1", "--t-max", "200", "--model",
                     "factored", "--workers", "1", "--tuned", str(path), *flags,
                     "--out", str(out)]) == 0
        entry = json.loads((out / "results.json").read_text())["models"]["factored"]
        assert entry["epsilon_schedule"]["half_life"] == half_life


def test_update_adds_methods_tuned_the_same_way(tmp_path, capsys):
    out = tmp_path / "tuned.json"
    common = ["experiment", "tune", "--budget", "1", "--runs", "1", "--workers", "1",
              "--out", str(out)]
    assert main([*common, "--methods", "bco"]) == 0
    assert main([*common, "--methods", "paramimit_factored"]) == 2       # exists: no --force
    assert main([*common, "--methods", "paramimit_factored", "--update"]) == 0
    assert list(json.loads(out.read_text())["methods"]) == ["bco", "paramimit_factored"]
    capsys.readouterr()
    assert main([*common, "--methods", "bco", "--update", "--slip", "0.2"]) == 2
    assert "another budget" in capsys.readouterr().err


def test_fig2b_update_reruns_only_the_methods_whose_settings_changed(tmp_path, capsys):
    before, after = tmp_path / "before.json", tmp_path / "after.json"
    before.write_text(json.dumps({"seed": 9, "budget": {}, "methods": {}}))
    after.write_text(json.dumps({"seed": 9, "budget": {}, "methods": {
        "bco": {"chosen": {"refit_every": 400}}}}))
    out = tmp_path / "b"
    common = ["experiment", "fig2b", "--runs", "1", "--workers", "1", "--out", str(out)]
    assert main([*common, "--methods", "bco,mentor", "--tuned", str(before)]) == 0
    first = json.loads((out / "results.json").read_text())
    capsys.readouterr()
    assert main([*common, "--methods", "mentor", "--update", "--tuned", str(after)]) == 2
    assert "bco ran with other settings" in capsys.readouterr().err
    assert main([*common, "--methods", "bco", "--update", "--tuned", str(after),
                 "--slip", "0.2"]) == 2
    assert main([*common, "--methods", "bco", "--update", "--tuned", str(after)]) == 0
    merged = json.loads((out / "results.json").read_text())
    assert list(merged["methods"]) == ["bco", "mentor"] and merged["config"]["updated"] == ["bco"]
    assert merged["methods"]["bco"]["hyperparameters"]["refit_every"] == 400
    assert merged["methods"]["mentor"] == first["methods"]["mentor"]


def test_results_record_the_tuned_file_relative_to_the_repository(tmp_path, monkeypatch):
    """config.tuning.file means the same file on every clone: the committed file is recorded as
    imitation_ros/experiments/tuned.json however it was named, a file elsewhere as given."""
    expected = "imitation_ros/experiments/tuned.json"
    assert tuned.recorded_path(tuned.TUNED_FILE) == expected
    monkeypatch.chdir(REPO / "imitation_ros")
    assert tuned.recorded_path("experiments/../experiments/tuned.json") == expected
    elsewhere = tmp_path / "tuned.json"
    assert tuned.recorded_path(elsewhere) == str(elsewhere)
    elsewhere.write_text(json.dumps({"seed": 9, "budget": {}, "methods": {}}))
    assert tuned.for_report(tuned.TUNED_FILE, 0)[1]["file"] == expected
    for figure in ("fig2a", "fig2b"):
        recorded = json.loads((REPO / "docs" / figure / "results.json").read_text())
        assert recorded["config"]["tuning"]["file"] == expected, figure
