"""The warm-start benchmark runs and records what the docs read (never speed)."""

from support import quick_benchmark


def test_quick_warm_start_benchmark_runs(tmp_path):
    rows = {(r["model"], r["warm_start"]): r
            for r in quick_benchmark("warm_start", tmp_path)["rows"]}
    assert set(rows) == {(m, w) for m in ("factored", "unfactored") for w in (False, True)}
    for model in ("factored", "unfactored"):
        off, on = rows[(model, False)], rows[(model, True)]
        # the second start runs EM once more per refit but the first: more iterations
        assert on["iterations"] > off["iterations"]
        assert off["kept_previous_share"] == 0 and 0 <= on["kept_previous_share"] <= 1
        assert len(on["value_start_ratio_runs"]) == on["runs"] == 2
