"""The closed-loop acceptance table: one set of bounds for every study, report and test.

The table (docs/architecture.md, "Acceptance") is the paper's experimental figures turned into
bounds for a 10 µN grip with the paper's noise.  Every study judges its figures here and prints
the pass counts the program computes; a study that needs other bounds names its exceptions in
``EXCEPTIONS`` (one place, printed with its results).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Bound:
    """One row of the table: ``figure`` (a key of a step summary) compared with ``limit``."""

    figure: str
    label: str
    limit: float
    kind: str  # "max": value <= limit; "min": value >= limit; "abs": |value| <= limit
    scale: float  # display factor for ``unit``
    unit: str

    def met(self, value: float | None) -> bool:
        """True when ``value`` meets the bound (a missing or non-finite value never does)."""
        if value is None or not math.isfinite(value):
            return False
        if self.kind == "max":
            return value <= self.limit
        if self.kind == "min":
            return value >= self.limit
        return abs(value) <= self.limit

    def text(self) -> str:
        op = {"max": "<=", "min": ">=", "abs": "|.| <="}[self.kind]
        return f"bound {op} {self.limit * self.scale:g} {self.unit}".rstrip()


SPEC_BOUNDS: tuple[Bound, ...] = (
    Bound("t95_ms", "t95", 6.0, "max", 1.0, "ms"),
    Bound("overshoot_pct", "overshoot", 2.0, "max", 1.0, "%"),
    Bound("v_dev_peak_V", "|dV| peak", 10.0, "max", 1.0, "V"),
    Bound("force_error_mean_N", "mean error", 0.1e-6, "abs", 1e6, "uN"),
    Bound("estimate_error_max_N", "est. max err", 0.15e-6, "max", 1e6, "uN"),
    Bound("noise_reduction_pct", "noise reduct.", 90.0, "min", 1.0, "%"),
)
"""The acceptance table for a 10 µN step with the paper's noise (docs/architecture.md)."""

BY_FIGURE: dict[str, Bound] = {b.figure: b for b in SPEC_BOUNDS}

NOISE_FREE_BOUNDS: dict[str, Bound] = {
    "overshoot_pct": Bound("overshoot_pct", "overshoot", 0.1, "max", 1.0, "%"),
}
"""Tighter bounds for a step without noise (the design report's figures, the noise-free tests):
the 2 % of the table leaves room for the modes the sensor noise excites; without noise the
design holds 0.1 %.  Figures not named here keep their ``SPEC_BOUNDS`` bound."""

EXCEPTIONS: dict[str, dict[str, Bound]] = {
    # the mismatch table judges the offset-free design on what integral action can promise
    # whatever the mismatch: the settling bound is 8 ms (a plant 30 % weaker needs more volts)
    # and the voltage is judged against the actuator's limits, not the paper's 10 V
    "robustness": {
        "t95_ms": Bound("t95_ms", "t95", 8.0, "max", 1.0, "ms"),
        "v_dev_peak_V": Bound("v_dev_peak_V", "|dV| peak", 140.0, "max", 1.0, "V"),
    },
}
"""Per-study departures from ``SPEC_BOUNDS``, each with its reason."""


def bounds_for(study: str | None = None) -> tuple[Bound, ...]:
    """The table as a study applies it: ``SPEC_BOUNDS`` with that study's exceptions."""
    over = EXCEPTIONS.get(study or "", {})
    return tuple(over.get(b.figure, b) for b in SPEC_BOUNDS)


def misses(summary: Mapping[str, Any], bounds: Iterable[Bound] = SPEC_BOUNDS) -> list[str]:
    """The labels of the bounds a step summary misses (``["failed"]`` for a run that failed;
    a figure the summary lacks is skipped, so a study may judge a subset)."""
    if "failed" in summary:
        return ["failed"]
    return [b.label for b in bounds if b.figure in summary and not b.met(summary[b.figure])]


def pass_counts(summaries: Iterable[Mapping[str, Any]],
                bounds: Iterable[Bound] = SPEC_BOUNDS) -> dict[str, Any]:
    """Counts over many runs: per figure and for all bounds together, computed, never typed."""
    bounds = tuple(bounds)
    rows = list(summaries)
    per = {b.figure: sum(1 for s in rows if "failed" not in s and b.met(s.get(b.figure)))
           for b in bounds}
    all_met = sum(1 for s in rows if not misses(s, bounds))
    return {"n": len(rows), "pass": per, "pass_all": all_met}


def classify_misses(summaries: Iterable[Mapping[str, Any]], floors: Iterable[Mapping[str, Any]],
                    bounds: Iterable[Bound] = SPEC_BOUNDS) -> list[dict[str, str]]:
    """Each miss of ``summaries[i]`` against ``floors[i]``, the same run by a reference that
    knows more (the Monte Carlo oracle: the LQG designed on that draw's exact plant):
    ``"unreachable"`` when the floor misses that bound too, ``"reachable"`` when it meets it,
    ``"unmeasured"`` when the floor run failed.  One dict {label: class} per run (empty: no
    miss); a run that failed (fault, no grip) where the floor did not misses ``"failed"``,
    reachable."""
    bounds = tuple(bounds)
    out: list[dict[str, str]] = []
    for s, f in zip(summaries, floors, strict=True):
        missed = misses(s, bounds)
        if "failed" in f:
            out.append({label: "unmeasured" for label in missed})
            continue
        floor_missed = set(misses(f, bounds))
        if missed == ["failed"]:  # a run that faulted or never gripped: never a floor's
            out.append({"failed": "reachable"})
            continue
        out.append({label: "unreachable" if label in floor_missed else "reachable"
                    for label in missed})
    return out


REACHABILITY = ("unreachable", "reachable", "unmeasured")


def reachability_counts(classes: Iterable[Mapping[str, str]],
                        bounds: Iterable[Bound] = SPEC_BOUNDS) -> dict[str, Any]:
    """Counts of ``classify_misses``: per bound (by figure) how many runs miss it and how many
    of those misses are unreachable / reachable / unmeasured; per run, how many miss anything,
    how many of those miss only unreachable bounds, and ``pass_or_unreachable``: the runs that
    meet every bound a linear controller knowing the plant meets (computed, never typed)."""
    bounds = tuple(bounds)
    rows = list(classes)
    per: dict[str, dict[str, int]] = {}
    for b in bounds:
        per[b.figure] = {"missed": sum(1 for c in rows if b.label in c),
                         **{k: sum(1 for c in rows if c.get(b.label) == k)
                            for k in REACHABILITY}}
    missing = [c for c in rows if c]
    only_unreachable = sum(1 for c in missing if all(v == "unreachable" for v in c.values()))
    some_reachable = sum(1 for c in missing if any(v == "reachable" for v in c.values()))
    return {"n": len(rows), "per_bound": per, "missed_any": len(missing),
            "only_unreachable": only_unreachable, "some_reachable": some_reachable,
            "pass_or_unreachable": len(rows) - len(missing) + only_unreachable}
