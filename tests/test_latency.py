"""The bare paced loop: structure and bookkeeping of the figures, never wall-clock bounds."""

import json
import math

from gripperd.latency import assess, format_latency, run_latency_test


def check_counts(r):
    """Every deadline is either run (one histogram count) or missed; nothing else."""
    assert r["deadlines"] == r["ticks"] + r["missed"]
    h = r["histogram"]
    assert sum(c for _, c in h["bins"]) + h["overflow"] == r["ticks"] == r["lateness"]["n"]
    # the loop stops at the first deadline at or past the planned count; a skip may overshoot
    assert r["planned_ticks"] <= r["deadlines"] <= r["planned_ticks"] + r["missed"]
    assert r["late_tick_rate"] == r["missed"] / r["deadlines"]
    # late ticks: started more than a period late, each put down to one cause
    c = r["late_causes"]
    assert r["late_ticks"] == c["work"] + c["carried"] + c["sleep"] + c["spin"]
    period_ns = round(r["period_s"] * 1e9)
    above = sum(n for edge, n in h["bins"] if round(edge * 1e9) > period_ns) + h["overflow"]
    from_edge = sum(n for edge, n in h["bins"] if round(edge * 1e9) >= period_ns) + h["overflow"]
    assert above <= r["late_ticks"] <= from_edge
    assert c["work_before"]["n"] == c["work"]


def test_short_run_on_the_host_clock():
    r = run_latency_test(0.2)
    assert r["planned_ticks"] == 4000 and r["period_s"] == 50e-6
    check_counts(r)
    lat = r["lateness"]
    assert 0 <= lat["p50_s"] <= lat["p99_s"] <= lat["p999_s"] <= lat["max_s"]
    assert all(math.isfinite(v) for v in lat.values())
    assert r["elapsed_s"] > 0
    assert isinstance(r["kernel"]["preempt_rt"], bool)
    assert "hardening" not in r
    assert r["failures"] == assess(r)
    json.dumps(r)  # the CLI's --json prints it as is


def test_prepare_runs_first_and_its_report_is_included():
    calls = []

    def prepare():
        calls.append("prepare")
        return {"sched_fifo": "failed: Operation not permitted (LimitRTPRIO?)", "mlockall": "ok"}

    r = run_latency_test(0.01, rate_Hz=1000, prepare=prepare)
    assert calls == ["prepare"]
    assert r["hardening"]["mlockall"] == "ok"
    text = format_latency(r)
    assert "# rt sched_fifo: failed: Operation not permitted (LimitRTPRIO?)" in text


class FakeTime:
    """A monotonic clock that advances only when read or slept, with scripted stalls."""

    def __init__(self, step_ns=100, stalls=None):
        self.t = 1_000_000_000
        self.step = step_ns
        self.reads = 0
        self.stalls = stalls or {}  # read number -> extra ns before that read returns

    def now(self):
        self.reads += 1
        self.t += self.step + self.stalls.get(self.reads, 0)
        return self.t

    def sleep(self, s):
        self.t += round(s * 1e9)


def test_missed_deadlines_are_counted_and_skipped_not_run():
    ft = FakeTime(stalls={2000: 1_000_000})  # one 1 ms stall: 20 periods of 50 us
    r = run_latency_test(0.05, prepare=None, now_ns=ft.now, sleep=ft.sleep)
    check_counts(r)
    assert 17 <= r["missed"] <= 20  # the stall costs 20 periods, less what the tick absorbs
    assert r["ticks"] < r["planned_ticks"]
    assert r["failures"] and "missed deadlines" in r["failures"][-1]
    text = format_latency(r)
    assert "# Verdict: FAIL" in text and "missed" in text


def test_a_clean_run_passes_and_the_table_adds_up():
    ft = FakeTime(step_ns=200)
    r = run_latency_test(0.01, now_ns=ft.now, sleep=ft.sleep)
    check_counts(r)
    assert r["missed"] == 0 and r["failures"] == []
    assert r["lateness"]["max_s"] < 1e-6
    text = format_latency(r)
    assert "# Verdict: PASS" in text
    rows = [line.split() for line in text.splitlines() if not line.startswith("#")]
    assert sum(int(row[2]) for row in rows) == r["ticks"]
    assert float(rows[-1][3]) == 100.0


def test_wide_histograms_are_merged_into_at_most_max_rows():
    ft = FakeTime(stalls={k: (k * 7919) % 40_000 for k in range(1, 5000, 3)})
    r = run_latency_test(0.05, now_ns=ft.now, sleep=ft.sleep)
    check_counts(r)
    text = format_latency(r, max_rows=10)
    rows = [line.split() for line in text.splitlines() if not line.startswith("#")]
    assert 1 <= len(rows) <= 11  # + the overflow row
    assert sum(int(row[2]) for row in rows) == r["ticks"]
    widths = {round(float(row[1]) - float(row[0]), 3) for row in rows if row[1] != "inf"}
    assert len(widths) == 1 and widths.pop() > 0.5
