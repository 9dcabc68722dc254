"""The Wilson interval of the tables' completed / executed shares (phygile.core.stats)."""

import numpy as np
import pytest

from phygile.core.stats import percent_interval, wilson_interval


def test_wilson_interval_matches_published_values():
    # the score (Wilson) intervals of the examples in Newcombe (1998), "Two-sided confidence intervals for the
    # single proportion: comparison of seven methods"
    for (k, n), expected in {(81, 263): (0.2553, 0.3662), (15, 148): (0.0624, 0.1605), (0, 20): (0.0, 0.1611),
                             (1, 29): (0.0061, 0.1718)}.items():
        assert np.allclose(wilson_interval(k, n), expected, atol=1e-4), (k, n)


def test_wilson_interval_is_mirror_symmetric_and_narrows_with_n():
    lo, hi = wilson_interval(3, 20)
    assert np.allclose(wilson_interval(17, 20), (1 - hi, 1 - lo))
    assert wilson_interval(30, 200)[1] - wilson_interval(30, 200)[0] < hi - lo
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_percent_interval_cell_and_bad_counts():
    assert percent_interval(7, 33) == "21.2 (10.7–37.8)"
    with pytest.raises(ValueError, match="successes <= n"):
        wilson_interval(4, 3)


def test_execution_rows_carry_the_count_and_its_interval():
    from phygile.eval.execution import Pair, execution_row

    pairs = [Pair(f"c{i}", "a person walks", "1" if i < 4 else "3", 2.0) for i in range(10)]
    executed = [True, True, True, False, True, False, False, False, False, False]
    row = execution_row(pairs, executed, [1.0] * 10, [0.1] * 10)
    o, l1 = row["overall"], row["per_level"]["1"]
    assert (o["executed_count"], o["pairs"], o["executed"]) == (4, 10, 0.4)
    assert o["executed_ci95"] == list(wilson_interval(4, 10))
    assert (l1["executed_count"], row["per_level"]["3"]["executed_count"]) == (3, 1)
