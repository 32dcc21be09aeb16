"""The one table of bounds: each bound judges as written, counts are computed."""

import math

from gripperd.bounds import SPEC_BOUNDS, bounds_for, misses, pass_counts

GOOD = {"t95_ms": 3.4, "overshoot_pct": 1.0, "v_dev_peak_V": 8.5, "force_error_mean_N": -5e-8,
        "estimate_error_max_N": 1e-7, "noise_reduction_pct": 93.0}


def test_each_bound_at_its_edge():
    for b in SPEC_BOUNDS:
        assert b.met(b.limit)
        worse = b.limit * (0.99 if b.kind == "min" else 1.01)
        assert not b.met(worse), b.figure
        assert not b.met(math.nan) and not b.met(None)
    assert BY_ABS.met(-0.1e-6) and not BY_ABS.met(-0.11e-6)


BY_ABS = next(b for b in SPEC_BOUNDS if b.kind == "abs")


def test_misses_and_counts():
    bad = GOOD | {"overshoot_pct": 2.5, "t95_ms": math.nan}
    assert misses(GOOD) == []
    assert misses(bad) == ["t95", "overshoot"]
    c = pass_counts([GOOD, bad, {"failed": "GRIP not reached"}])
    assert c["n"] == 3 and c["pass_all"] == 1
    assert c["pass"]["overshoot_pct"] == 1 and c["pass"]["v_dev_peak_V"] == 2


def test_study_exceptions_are_named_and_only_relax_what_they_name():
    rob = {b.figure: b for b in bounds_for("robustness")}
    assert rob["t95_ms"].limit == 8.0
    assert rob["overshoot_pct"].limit == 2.0
    assert misses(GOOD | {"t95_ms": 7.0}, bounds_for("robustness")) == []
    assert misses(GOOD | {"t95_ms": 7.0}) == ["t95"]
