"""Fig. 2b's comparisons: Holm's adjustment and the paired tests against a reference method."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from imitation_ros.experiments.fig2b import paired_comparisons
from imitation_ros.experiments.summary import holm


def test_holm_on_a_worked_example():
    # sorted 0.01, 0.03, 0.04, 0.2 times 4, 3, 2, 1, then the running maximum
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.2]), [0.04, 0.09, 0.09, 0.2])
    np.testing.assert_allclose(holm([0.5, 0.6]), [1.0, 1.0])


@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=12))
def test_holm_lies_between_the_raw_p_and_bonferroni_and_keeps_the_order(p):
    p = np.array(p)
    adjusted = holm(p)
    assert np.all(adjusted >= p - 1e-15) and np.all(adjusted <= np.minimum(1, len(p) * p) + 1e-15)
    order = np.argsort(p, kind="stable")
    assert np.all(np.diff(adjusted[order]) >= -1e-15)


def _entries(runs):
    return {m: {"runs": {"phase2": list(v)}} for m, v in runs.items()}


def test_paired_comparisons_follow_the_paired_t_test():
    rng = np.random.default_rng(0)
    base = rng.normal(5, 1, 10)
    runs = {"ref": base, "better": base + 1 + rng.normal(0, 0.1, 10),
            "same": base + rng.normal(0, 0.5, 10), "worse": base - 2 + rng.normal(0, 0.1, 10)}
    out = paired_comparisons(_entries(runs), "ref")
    methods = out["methods"]
    assert set(methods) == {"better", "same", "worse"}
    for name in methods:
        expected = stats.ttest_rel(runs[name], base).pvalue
        assert methods[name]["p"] == pytest.approx(expected)
        assert methods[name]["difference"] == pytest.approx(np.mean(runs[name] - base))
    np.testing.assert_allclose([methods[m]["p_holm"] for m in ("better", "same", "worse")],
                               holm([methods[m]["p"] for m in ("better", "same", "worse")]))
    assert [methods[m]["verdict"] for m in ("better", "same", "worse")] == \
        ["better", "same", "worse"]


def test_identical_runs_are_the_same_and_constant_shifts_differ():
    base = [1.0, 2.0, 3.0]
    out = paired_comparisons(_entries({"ref": base, "twin": base,
                                       "shifted": [2.0, 3.0, 4.0]}), "ref")["methods"]
    assert out["twin"]["verdict"] == "same" and out["twin"]["p"] == 1.0
    assert out["shifted"]["verdict"] == "better"


def test_a_lower_error_is_better():
    from imitation_ros.experiments.summary import paired_difference, with_holm
    lower = paired_difference([0.1, 0.12, 0.11, 0.1], [0.3, 0.33, 0.31, 0.32])
    assert lower["difference"] < 0 and lower["p"] < 0.01
    assert with_holm({"x": lower}, higher_is_better=False)["x"]["verdict"] == "better"
    assert with_holm({"x": lower})["x"]["verdict"] == "worse"
