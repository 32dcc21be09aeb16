"""The work between chunks of ticks (gripperd/daemon.py): steps that wait for the slack and keep
their rate, the status JSON's fast path, the status reply's cache, log lines rendered later.

Everything runs in-process on the simulated clock; the slack is given (``_slack_end``), never
measured: no wall-clock figure is asserted here (bench/run.py measures them).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest
import zmq

from gripperd.config import load_config
from gripperd.daemon import Daemon, Step
from gripperd.drivers.bench import build_rig
from gripperd.messages import reply_error
from gripperd.supervisor import State
from tests.test_daemon import _config


class CountingNotifier:
    """What the daemon tells systemd, counted (no socket)."""

    def __init__(self) -> None:
        self.pings = 0
        self.messages: list[str] = []

    def ready(self, status: str) -> None:
        self.messages.append("READY")

    def watchdog_if_due(self, now_ns: int) -> bool:
        self.pings += 1
        return True

    def status(self, text: str) -> None:
        self.messages.append(text)

    def stopping(self, text: str) -> None:
        self.messages.append("STOPPING")

    def close(self) -> None:
        pass


def _daemon(tmp_path: Path, extra: str = "", clock: str = "sim") -> Daemon:
    cfg = load_config(_config(tmp_path, extra))
    cfg = cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"clock": clock})})
    built = build_rig(cfg)
    return Daemon(cfg, rig=built.rig, clock=built.host_clock, notifier=CountingNotifier())


def _dealer(d: Daemon) -> zmq.Socket:
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(d.cmd_endpoint)
    return sock


def _settle(d: Daemon, sock: zmq.Socket) -> None:
    """Wait (generously) until the daemon's ROUTER has the client's requests queued."""
    for _ in range(200):
        if d.router.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            return
        time.sleep(0.01)


# ----------------------------------------------------------------------------- the scheduler
def test_stats_give_the_late_ticks_causes_and_reset_clears_them(tmp_path: Path) -> None:
    d = _daemon(tmp_path, clock="host")
    try:
        c = d.clock
        t = [10**9]  # simulated time: 1 us per read, a sleep takes what it was asked

        def now() -> int:
            t[0] += 1000
            return t[0]

        def sleep(s: float) -> None:
            t[0] += round(s * 1e9)

        c._now, c._sleep = now, sleep
        c.start()
        c.wait()
        t[0] += 400_000  # the work since that tick began: 0.4 ms
        c.wait()
        c.wait()
        assert c.late_work == 1 and c.missed == 7
        for _ in range(4000):  # the histograms' quantile passes (stats reports the cached ones)
            d._refresh_quantiles()
        causes = d.stats()["late_causes"]
        assert causes["work"] == 1 and causes["carried"] == causes["sleep"] == causes["spin"] == 0
        assert causes["work_before"]["n"] == 1 and causes["work_before"]["max_s"] >= 400e-6
        assert 400e-6 <= causes["work_before"]["p50_s"] <= 2e-3
        d.reset_stats()
        causes = d.stats()["late_causes"]
        assert causes["work"] == causes["work_before"]["n"] == d.clock.missed == 0
    finally:
        d.shutdown()
    (tmp_path / "sim").mkdir()
    d = _daemon(tmp_path / "sim")
    try:
        assert d.stats()["late_causes"] is None  # no host clock
    finally:
        d.shutdown()


def test_a_step_estimate_is_robust_to_one_long_run() -> None:
    st = Step("x", max_wait=3)
    st.record(5_000)
    assert st.est_ns == 5_000  # the first cost replaces the initial guess
    st.record(900_000)  # one preemption in the step
    assert st.est_ns == 5_000
    st.record(800_000)  # twice in the last eight: the step is that long now
    assert st.est_ns == 800_000
    for _ in range(8):
        st.record(6_000)
    assert st.est_ns == 6_000


def test_fits_defers_then_forces_after_max_wait(tmp_path: Path) -> None:
    d = _daemon(tmp_path)
    try:
        t = [1_000_000]
        d._now = lambda: t[0]
        st = Step("x", max_wait=2, est_ns=10_000)
        assert d._fits(st, end_ns=t[0] + 10_000)  # fits exactly
        assert not d._fits(st, end_ns=t[0] + 5_000)
        assert not d._fits(st, end_ns=t[0] + 5_000)
        assert d._fits(st, end_ns=t[0] + 5_000)  # waited max_wait boundaries: runs anyway
        assert (st.deferred, st.forced) == (2, 1)
        other = Step("y", max_wait=0, est_ns=10_000)
        assert not d._fits(other, end_ns=t[0], must=True)  # one forced step per boundary
        d._forced = False  # the next boundary
        assert d._fits(other, end_ns=t[0], must=True) and other.forced == 1
    finally:
        d.shutdown()


def test_a_forced_step_waits_where_it_would_make_the_next_tick_late(tmp_path: Path) -> None:
    """At a boundary that began late (the slack already gone), a step past its wait limit waits
    for a boundary where it would end within FORCE_OVERRUN_NS of the slack; long past its limit
    it runs wherever it would end."""
    from gripperd.daemon import FORCE_OVERRUN_NS, HARD_WAIT

    d = _daemon(tmp_path)
    try:
        t = [1_000_000]
        d._now = lambda: t[0]
        st = Step("x", max_wait=2, est_ns=20_000)
        late = t[0] - FORCE_OVERRUN_NS  # 20 us of work would end 50 us past the slack
        waited = 0
        while True:
            d._forced = False
            st.est_ns = 20_000  # (its estimate shrinks while it waits: held here)
            if d._fits(st, end_ns=late):
                break
            waited += 1
        assert waited == HARD_WAIT + 4 * st.max_wait and st.forced == 1
        st.waiting = st.max_wait
        d._forced = False
        assert d._fits(st, end_ns=t[0] + 20_000 - FORCE_OVERRUN_NS)  # ends 30 us past: forced
    finally:
        d.shutdown()


def test_a_waiting_step_is_tried_again() -> None:
    """Each boundary a step waits shrinks its estimate a little: one that ran long once (cold)
    gets another try; its next cost sets the estimate again."""
    st = Step("x", max_wait=10_000)
    st.record(40_000)
    waits = 0
    while st.est_ns > 25_000:
        st.wait()
        waits += 1
    assert 10 <= waits <= 20
    st.record(8_000)
    assert st.est_ns == 40_000  # one cheap run: the second longest of the last 8 still 40 us
    for _ in range(7):
        st.record(8_000)
    assert st.est_ns == 8_000


def test_a_request_that_does_not_fit_is_held_and_served_first(tmp_path: Path) -> None:
    d = _daemon(tmp_path, "client_rate_Hz = 10000.0\nclient_burst = 10000\n")
    sock = _dealer(d)
    try:
        for i in range(3):
            sock.send(json.dumps({"v": 1, "id": i, "cmd": "version"}).encode())
        _settle(d, sock)
        st = d.steps["commands"]
        st.recent[:] = [20_000] * len(st.recent)
        st.est_ns = 20_000
        t = [0]
        d._now = lambda: t[0]
        for _ in range(st.max_wait):  # no slack: received, held, nothing answered
            d._poll_commands(end_ns=t[0] + 1_000)
            assert d._held is not None and not sock.poll(50)
        d._poll_commands(end_ns=t[0] + 1_000)  # the wait is over: served (forced)
        d._poll_commands()  # slack again: the rest, in order
        ids = []
        while len(ids) < 3 and sock.poll(2000):
            ids.append(json.loads(sock.recv())["id"])
        assert ids == [0, 1, 2]
        assert st.forced >= 1 and st.deferred >= st.max_wait and d.counters.deferred >= 1
    finally:
        sock.close()
        d.shutdown()


def test_without_any_slack_every_step_keeps_going(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The slack never allows a step (it ends before it begins): requests are still answered,
    in order, the status topic still goes out, the watchdog is pinged at every boundary."""
    monkeypatch.setattr(Daemon, "_slack_end", lambda self: 0)
    d = _daemon(tmp_path, "client_rate_Hz = 10000.0\nclient_burst = 10000\n"
                          "status_rate_Hz = 100.0\n")
    sock = _dealer(d)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"STS")
    sub.connect(d.tlm_endpoint)
    time.sleep(0.2)
    for i in range(40):
        sock.send(json.dumps({"v": 1, "id": i, "cmd": "status"}).encode())
    _settle(d, sock)
    check_link = d._check_link

    def stop_after_ticks() -> None:  # loop time, not wall time: a fixed number of ticks
        check_link()
        if d.engine.ticks >= 200_000:
            d.stop_requested = True

    monkeypatch.setattr(d, "_check_link", stop_after_ticks)
    d.serve()
    ids = []
    while len(ids) < 40 and sock.poll(2000):
        ids.append(json.loads(sock.recv())["id"])
    assert ids == list(range(40))
    topics = 0
    while sub.poll(100):
        sub.recv()
        topics += 1
    sock.close()
    sub.close()
    boundaries = d.engine.ticks // d.cfg.api.poll_every_ticks
    assert topics >= 10  # 100 Hz of loop time, each forced after its wait
    assert d.notifier.pings >= boundaries  # at every chunk boundary, whatever the slack
    steps = d.steps
    assert steps["commands"].forced > 0 and steps["status_topic"].forced > 0
    assert steps["quantiles"].forced > 0 and steps["checks"].forced > 0


# ----------------------------------------------------------------------------- status
def _both(d: Daemon) -> tuple[dict, dict]:
    fast = json.loads(d._status_json())
    exact = json.loads(d._status_json_exact(d.status()))
    return fast, exact


@pytest.mark.parametrize("clock", ["sim", "host"])
def test_the_status_json_fast_path_is_the_status_object(tmp_path: Path, clock: str) -> None:
    d = _daemon(tmp_path, clock=clock)
    try:
        fast, exact = _both(d)
        assert fast == exact and list(fast) == list(exact)  # the keys in the same order
        assert fast["force_est_N"] is None  # NaN outside GRIP: null
        d.sup.cmd_grip(10e-6)
        if clock == "sim":
            for _ in range(2000):
                d.engine.run(100)
                if d.sup.state == State.GRIP:
                    break
            assert d.sup.state == State.GRIP
        for h in d._hists:
            while not h.refresh(1000):
                pass
        d.warnings = ["a sensor figure", 'with "quotes"']
        d.link_loss = 0.25
        d.stalled_s = 0.02
        d.limits.last_refusal = time.monotonic()  # COMMAND_ABUSE
        d.hardening.results.update({"sched_fifo": "failed: no (LimitRTPRIO?)", "x": "ok: y"})
        fast, exact = _both(d)
        assert fast == exact
        assert fast["alarms"] == ["DAQ_STALLED", "DAQ_LINK", "COMMAND_ABUSE"]
        assert fast["loop"]["degraded"] is True and fast["warnings"] == d.warnings
        d.sup.v_cmd = math.nan  # a figure JSON cannot carry: the exact way, null
        fast, exact = _both(d)
        assert fast == exact and fast["voltage_V"] is None
    finally:
        d.shutdown()


def test_the_usual_status_request_is_answered_as_the_validated_one(tmp_path: Path) -> None:
    d = _daemon(tmp_path)
    try:
        usual = json.loads(d._handle(b'{"v": 1, "id": 17, "cmd": "status"}', b"a"))
        other = json.loads(d._handle(b'{"cmd": "status", "id": 17, "v": 1}', b"a"))
        assert usual == other and usual["ok"] is True and usual["id"] == 17
        for raw in (b'{"v": 1, "id": -3, "cmd": "status"}',
                    b'{"v": 1, "id": 0, "cmd": "status"}'):
            assert json.loads(d._handle(raw, b"a"))["ok"] is True
        # not the usual form: the validator answers
        assert json.loads(d._handle(b'{"v": 1, "id": 007, "cmd": "status"}', b"a"))[
            "error"]["code"] == "bad_json"
        assert json.loads(d._handle(b'{"v": 2, "id": 1, "cmd": "status"}', b"a"))[
            "error"]["code"] == "bad_version"
    finally:
        d.shutdown()


def test_a_status_reply_follows_the_command_before_it(tmp_path: Path) -> None:
    """The reply's status JSON is kept for STATUS_MAX_AGE_S, but never across a command."""
    d = _daemon(tmp_path)
    try:
        assert json.loads(d._handle(b'{"v": 1, "id": 1, "cmd": "status"}', b"a"))["state"] == \
            "IDLE"
        assert json.loads(d._handle(b'{"v": 1, "id": 2, "cmd": "tare"}', b"a"))["ok"] is True
        assert json.loads(d._handle(b'{"v": 1, "id": 3, "cmd": "status"}', b"a"))["state"] == \
            "TARE"
    finally:
        d.shutdown()


def test_only_the_refusal_that_raises_the_abuse_alarm_renews_the_status(tmp_path: Path) -> None:
    """A flood's refusals cost no status rebuild each: the first refusal (COMMAND_ABUSE comes on)
    drops the cached status JSON, the refusals after it keep it, and the status then served
    carries the alarm."""
    d = _daemon(tmp_path, "client_burst = 1\nclient_rate_Hz = 1.0\n")
    try:
        status = b'{"v": 1, "id": 1, "cmd": "status"}'
        assert json.loads(d._handle(status, b"flood"))["alarms"] == []
        assert d._status_cache is not None
        refused = json.loads(d._handle(status, b"flood"))
        assert refused["error"]["code"] == "rate_limited" and d._status_cache is None
        assert "COMMAND_ABUSE" in json.loads(d._handle(status, b"other"))["alarms"]
        cached = d._status_cache
        assert cached is not None
        for _ in range(5):
            assert json.loads(d._handle(status, b"flood"))["error"]["code"] == "rate_limited"
            assert d._status_cache is cached
        # the refusal of the usual status request, built without a parse, is reply_error's
        for rid in (0, 7, -12, 123456789012345678):
            req = json.dumps({"v": 1, "id": rid, "cmd": "status"}).encode()
            assert d._handle(req, b"flood") == reply_error(rid, "rate_limited",
                                                           d._rate_limited_message)
        assert json.loads(d._handle(b'{"v": 1, "id": "s", "cmd": "status"}', b"flood"))[
            "id"] == "s"
    finally:
        d.shutdown()


def test_command_log_lines_are_rendered_between_ticks(tmp_path: Path) -> None:
    d = _daemon(tmp_path)
    try:
        lines = []
        d.log = type("L", (), {"info": lambda self, e, **kw: lines.append((e, kw)),
                               "warning": lambda self, e, **kw: lines.append((e, kw)),
                               "error": lambda self, e, **kw: lines.append((e, kw))})()
        d._handle(b'{"v": 1, "id": 1, "cmd": "grip", "force_N": 1e-05}', b"a")
        assert lines == []  # the handler only queued it
        while d._render_log():
            pass
        assert lines[0][0] == "command" and lines[0][1]["cmd"] == "grip"
        assert any(e == "state" for e, _ in lines[1:])  # then the supervisor's events
    finally:
        d.shutdown()


def test_the_loops_histograms_take_every_other_refresh(tmp_path: Path) -> None:
    """Status reports compute, housekeeping and lateness: their quantiles come round twice as
    often as the steps' (each refresh scans a few bins of one histogram)."""
    d = _daemon(tmp_path, clock="host")
    try:
        for h in d._hists:
            h.add(1000)
        for _ in range(4000):
            d._refresh_quantiles()
        loop = [h.passes for h in d._hists[:d._loop_hists]]
        steps = [h.passes for h in d._hists[d._loop_hists:]]
        # and the overruns' and the work before the host clock's work-late ticks
        assert len(loop) == 3 and len(steps) == len(d.steps) + 2
        assert min(loop) >= 1 and min(steps) >= 1
        assert min(loop) > max(steps)
    finally:
        d.shutdown()
