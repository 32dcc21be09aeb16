"""The design model swapped in the running daemon: ``load_model``, ``revert_model``
(gripperd/livemodel.py) and ``gripperctl retune``.

The daemon runs in process on the simulated clock (lockstep: ``engine.run`` advances the plant
tick by tick, requests go through ``Daemon._handle``), or as ``gripperd run --clock sim`` for
gripperctl; fixed seeds, nothing judged on wall-clock time.
"""

from __future__ import annotations

import itertools
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gripperd import ctl
from gripperd.client import Client
from gripperd.config import load_config
from gripperd.daemon import Daemon
from gripperd.design import design
from gripperd.drivers.hal import Rig
from gripperd.drivers.sim import SimRig
from gripperd.engine import LoopEngine, Recorder
from gripperd.gripstep import step_lists
from gripperd.livemodel import MODEL_SWAP_INTERVAL_S
from gripperd.retune import adopt_model
from gripperd.supervisor import State
from tests.conftest import SIM_PAPER as SIM

GRIP_N = 10e-6


def _short(tmp: Path) -> Path:
    """A directory whose socket paths fit the 107 bytes of a unix socket address."""
    return tmp if len(str(tmp)) < 70 else Path("/tmp")


def _config(tmp: Path, clock: str = "sim", design: str = "") -> Path:
    d = _short(tmp)
    p = tmp / "test.toml"
    p.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n[loop]\nclock = "{clock}"\n[api]\n'
                 f'command_endpoint = "ipc://{d}/lm{id(tmp)}c.sock"\n'
                 f'telemetry_endpoint = "ipc://{d}/lm{id(tmp)}t.sock"\n'
                 + (f"[design]\n{design}\n" if design else ""))
    return p


def shifted_model(cfg: Any, scale: float = 1.02) -> dict[str, Any]:
    """eq 17 with both modes' frequencies scaled by ``scale`` (the rotation angles of its two
    blocks; radii, B and C kept): a model an identification could propose."""
    A = np.array(cfg.published_model.A, dtype=float)
    for j in (0, 2):
        r = math.hypot(A[j, j], A[j, j + 1])
        th = math.atan2(A[j, j + 1], A[j, j]) * scale
        A[j:j + 2, j:j + 2] = r * np.array([[math.cos(th), math.sin(th)],
                                            [-math.sin(th), math.cos(th)]])
    pm = cfg.published_model
    return {"sample_rate_Hz": pm.sample_rate_Hz, "A": A.tolist(), "B": list(pm.B),
            "C": list(pm.C)}


class InProcess:
    """A Daemon on the simulated clock, its telemetry kept, requests from fresh clients (so
    that no per-client rate, a wall-clock figure, is ever reached)."""

    def __init__(self, tmp: Path, rig: Rig | None = None, design: str = ""):
        self.cfg = load_config(_config(tmp, design=design))
        self.d = Daemon(self.cfg, rig=rig)
        self.rec = Recorder()
        self.d.engine.telemetry.sink = self.rec
        self._ids = itertools.count()

    def req(self, cmd: str, **args: Any) -> dict[str, Any]:
        raw = json.dumps({"v": 1, "cmd": cmd, **args}).encode()
        return json.loads(self.d._handle(raw, f"client{next(self._ids)}".encode()))

    def raw(self, text: str) -> dict[str, Any]:
        return json.loads(self.d._handle(text.encode(), f"client{next(self._ids)}".encode()))

    def run(self, seconds: float) -> None:
        self.d.engine.run(round(seconds * self.cfg.loop.rate_Hz))

    def run_until(self, state: State, limit_s: float = 2.0) -> None:
        sup = self.d.sup
        self.d.engine.run(round(limit_s * self.cfg.loop.rate_Hz), until=lambda: sup.state == state)
        assert sup.state == state, State(sup.state).name

    def samples(self) -> np.ndarray:
        self.d.engine.flush()
        return self.rec.samples()

    def close(self) -> None:
        self.d.shutdown()


@pytest.fixture()
def live(tmp_path: Path):
    d = InProcess(tmp_path)
    yield d
    d.close()


def _snapshot(live: InProcess) -> dict[str, Any]:
    """What a refused command must leave as it was."""
    d = live.d
    return {"design": d.engine.design, "comp": d.engine.comp, "sup_comp": d.sup.comp,
            "step": d.sup._grip_step, "describe": live.req("describe"),
            "model": live.req("status")["model"], "state": d.sup.state}


def _unchanged(live: InProcess, before: dict[str, Any]) -> None:
    d = live.d
    assert d.engine.design is before["design"] and d.engine.comp is before["comp"]
    assert d.sup.comp is before["sup_comp"] and d.sup._grip_step is before["step"]
    assert live.req("describe") == before["describe"]
    assert live.req("status")["model"] == before["model"] and d.sup.state == before["state"]


# ----------------------------------------------------------------------------- refusals


def test_load_model_only_in_idle(live: InProcess) -> None:
    model = shifted_model(live.cfg)
    assert live.req("grip", force_N=GRIP_N)["state"] == "TARE"
    for state in (State.TARE, State.APPROACH, State.GRIP, State.RELEASE):
        live.run_until(state)
        before = _snapshot(live)
        for cmd, args in (("load_model", {"model": model}), ("revert_model", {})):
            r = live.req(cmd, **args)
            assert r["ok"] is False and r["error"]["code"] == "bad_state", (state, r)
            assert f"only in IDLE (state {state.name})" in r["error"]["message"]
        _unchanged(live, before)
        if state == State.GRIP:
            live.req("release")
    live.run_until(State.IDLE)
    live.req("estop")
    before = _snapshot(live)
    r = live.req("load_model", model=model)
    assert r["error"]["code"] == "latched" and live.d.sup.state == State.ESTOP
    _unchanged(live, before)
    live.req("reset")
    live.d.stalled_s = 0.02  # as when served from inside a stalled DAQ's wait
    r = live.req("load_model", model=model)
    assert r["error"]["code"] == "bad_state" and "stalls" in r["error"]["message"]
    live.d.stalled_s = 0.0
    assert live.req("load_model", model=model)["ok"]  # in IDLE again: served


def test_a_second_load_replaces_the_first(live: InProcess) -> None:
    """load_model adopts over the configuration, never over a loaded model; revert_model goes
    back to the configured design, not to the model loaded before."""
    cfg = live.cfg
    d0 = live.d.engine.design
    interval = round(MODEL_SWAP_INTERVAL_S * cfg.loop.rate_Hz)
    assert live.req("load_model", model=shifted_model(cfg, 1.02))["ok"]
    live.d.engine.run(interval)
    second = shifted_model(cfg, 0.99)
    assert live.req("load_model", model=second)["ok"]
    _, d2 = adopt_model(cfg, {"published_model": second})
    desc = live.req("describe")
    assert desc["design"]["Kc"] == d2.Kc.ravel().tolist()
    assert desc["config_toml"].count("# ---- load_model") == 1
    assert desc["config_json"]["published_model"]["A"] == second["A"]
    live.d.engine.run(interval)
    assert live.req("revert_model")["model"]["source"] == "configured"
    assert live.d.engine.design is d0


def _bad(cfg: Any) -> list[tuple[str, Any, str, str]]:
    good = shifted_model(cfg)
    unstable = json.loads(json.dumps(good))
    unstable["A"][0][0] = 1.5
    return [
        ("unstable", {**good, "A": unstable["A"]}, "bad_model", "not stable"),
        ("B too short", {**good, "B": good["B"][:3]}, "bad_model", "must hold 4 values"),
        ("A not square", {**good, "A": [row[:3] for row in good["A"]]}, "bad_model",
         "must be square"),
        ("A ragged", {**good, "A": [good["A"][0][:3], *good["A"][1:]]}, "bad_model",
         "must be numbers"),
        ("2 states", {"sample_rate_Hz": 20000.0, "A": [[0.5, 0.1], [-0.1, 0.5]],
                      "B": [1.0, 1.0], "C": [1e-7, 1e-7]}, "bad_model", "2 states"),
        ("10 kHz", {**good, "sample_rate_Hz": 10000.0}, "bad_model", "sampled at 10000 Hz"),
        ("no DC gain", {**good, "C": [0.0] * 4}, "bad_model", "no DC gain"),
        ("infinite", {**good, "B": [1e999, *good["B"][1:]]}, "bad_request", "finite"),
        ("a string", {**good, "C": ["1e-7", *good["C"][1:]]}, "bad_request", "valid number"),
        ("a flag", {**good, "sample_rate_Hz": True}, "bad_request", "valid number"),
        ("extra field", {**good, "dt": 5e-5}, "bad_request", "Extra inputs"),
        ("no sample rate", {k: v for k, v in good.items() if k != "sample_rate_Hz"},
         "bad_request", "Field required"),
        ("not an object", [good["A"]], "bad_request", "valid dictionary"),
    ]


def test_bad_models_are_refused_and_change_nothing(live: InProcess) -> None:
    before = _snapshot(live)
    for name, model, code, words in _bad(live.cfg):
        r = live.req("load_model", model=model)
        assert r["ok"] is False and r["error"]["code"] == code, (name, r)
        assert words in r["error"]["message"], (name, r["error"]["message"])
        _unchanged(live, before)
    # NaN as JSON's extension literal (Python's json reads it): refused before anything else
    good = json.dumps(shifted_model(live.cfg))
    r = live.raw('{"v": 1, "cmd": "load_model", "model": ' + good.replace("20000.0", "NaN")
                 + "}")
    assert r["error"]["code"] == "bad_request" and "finite" in r["error"]["message"]
    r = live.req("load_model")
    assert r["error"]["code"] == "bad_request"
    _unchanged(live, before)
    # a refused model does not count as a swap: a good one is served at once
    assert live.req("load_model", model=shifted_model(live.cfg))["ok"]


# ----------------------------------------------------------------------------- the swap


def test_load_model_in_idle_runs_the_new_design(live: InProcess) -> None:
    """Loaded at tick 0, the grip is sample for sample the grip of an engine built on the
    adopted design (same rig, same seed): nothing of the configured design is left."""
    cfg = live.cfg
    model = shifted_model(cfg)
    new_cfg, d_new = adopt_model(cfg, {"published_model": model})
    d0 = live.d.engine.design
    assert not np.allclose(d_new.Kc, d0.Kc)
    r = live.req("load_model", model=model)
    assert r["ok"] and r["state"] == "IDLE" and r["design_s"] > 0.0
    m = r["model"]
    assert m["source"] == "loaded" and live.req("status")["model"] == "loaded"
    f_new = [f for f, _ in d_new.plant_model.modes()]
    assert [f for f, _ in m["modes"]] == pytest.approx(f_new, rel=1e-9)
    assert m["modes"][0][0] == pytest.approx(1.02 * design(cfg).plant_model.modes()[0][0],
                                             rel=2e-3)
    desc = live.req("describe")
    assert desc["model"] == m
    assert desc["design"]["Kc"] == d_new.Kc.ravel().tolist()  # exactly the adopted design's
    assert desc["design"]["kalman_gain"] == d_new.M.ravel().tolist()
    assert desc["config_json"]["published_model"]["A"] == model["A"]
    assert desc["config_json"]["design"]["model"] == "published"
    assert "\n# ---- load_model\n[published_model]\n" in desc["config_toml"]
    eng = live.d.engine
    np.testing.assert_array_equal(eng.design.Kc, d_new.Kc)
    np.testing.assert_array_equal(eng.design.M, d_new.M)
    assert eng.comp is live.d.sup.comp and live.d.sup._s is eng.comp.s

    live.req("grip", force_N=GRIP_N)
    live.run(0.3)
    got = live.samples()
    ref_rig = SimRig(cfg)  # the same rig and seed as the daemon's, the adopted design's engine
    ref_rec = Recorder()
    ref = LoopEngine(cfg, ref_rig.as_rig(), d=d_new, sink=ref_rec)
    ref.sup.cmd_grip(GRIP_N)
    ref.run(got.size)
    ref.flush()
    want = ref_rec.samples()
    assert np.any(got["state"] == State.GRIP)
    for name in got.dtype.names:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    grip = got[got["state"] == State.GRIP]
    # holds the force, within the static error a 2 % model error leaves (no integral action)
    assert np.mean(grip["force_meas_N"][-2000:]) == pytest.approx(GRIP_N, rel=0.05)


def _replay_error(rows: np.ndarray, d: Any, sup: Any) -> float:
    """The largest error, relative to the state's size, of the telemetry's state estimate
    against one tick of design ``d``'s estimator (measurement update, time update with the
    voltage applied) from the previous row's: which design the GRIP ran on."""
    n = d.model.A.shape[0]
    x = np.stack([rows[f"x{i}"] for i in range(n)], axis=1)
    y = (rows["force_meas_N"] - sup.f0) / sup.s_n
    worst = 0.0
    for k in range(1, rows.size):
        prior = x[k - 1].reshape(n, 1)
        post = prior + d.M * (y[k] - (d.Cy @ prior)[0, 0])
        u_eq = sup.input_map.equivalent(float(rows["voltage_cmd_V"][k]))
        nxt = d.model.A @ post + d.model.B * u_eq
        scale = max(float(np.max(np.abs(x[k]))), 1e-30)
        worst = max(worst, float(np.max(np.abs(nxt.ravel() - x[k]))) / scale)
    return worst


def test_a_load_after_a_grip_restarts_the_estimator(live: InProcess) -> None:
    """Grip on the configured design, release, load, grip again: the estimator starts afresh
    at GRIP entry (no state of the old one carries over) and runs the loaded design."""
    cfg = live.cfg
    d0 = live.d.engine.design
    live.req("grip", force_N=GRIP_N)
    live.run_until(State.GRIP)
    live.run(0.05)
    live.req("release")
    live.run_until(State.IDLE)
    old_state = list(live.d.engine.comp.state())
    assert any(v != 0.0 for v in old_state)  # the configured estimator's last state
    _, d_new = adopt_model(cfg, {"published_model": shifted_model(cfg, 0.98)})
    first = live.samples().size
    assert live.req("load_model", model=shifted_model(cfg, 0.98))["ok"]
    assert live.d.sup.v_cmd == 0.0 and not live.d.rig.amplifier.enabled  # IDLE: 0 V, off
    live.req("grip", force_N=GRIP_N)
    live.run_until(State.GRIP)
    live.run(0.2)
    rows = live.samples()[first:]
    assert np.all(rows["voltage_cmd_V"][rows["state"] == State.IDLE] == 0.0)
    at = int(np.flatnonzero(rows["state"] == State.GRIP)[0])
    grip = rows[at:]
    assert np.all(grip["state"] == State.GRIP)
    # GRIP entry: the prior is the new design's steady state of the voltage applied then
    du = float(rows["voltage_cmd_V"][at - 1]) - live.d.sup.v0
    entry = np.array([grip[f"x{i}"][0] for i in range(d_new.model.A.shape[0])])
    np.testing.assert_allclose(entry, d_new.steady_state_per_volt * du, rtol=0, atol=1e-15)
    assert grip["force_est_N"][0] == live.d.sup.f0
    # every GRIP tick after entry is one tick of the new design's estimator, not the old one's
    assert _replay_error(grip, d_new, live.d.sup) < 1e-9
    assert _replay_error(grip, d0, live.d.sup) > 1e-3
    assert np.mean(grip["force_meas_N"][-2000:]) == pytest.approx(GRIP_N, rel=0.05)


def test_revert_restores_the_configured_design_exactly(live: InProcess) -> None:
    """Load, one interval of IDLE, revert, grip: sample for sample the configured design's grip
    on the same rig (an engine that never swapped), and the same describe."""
    cfg = live.cfg
    d0, comp0 = live.d.engine.design, live.d.engine.comp
    m0 = list(comp0.m)
    describe0 = live.req("describe")
    r = live.req("revert_model")  # the configured design in use: nothing to do
    assert r["ok"] and r["design_s"] == 0.0 and r["model"] == describe0["model"]
    assert live.req("load_model", model=shifted_model(cfg))["ok"]  # (the no-op was no swap)
    r = live.req("revert_model")
    assert r["error"]["code"] == "rate_limited"  # one design computation a second
    assert live.d.models.loaded
    idle_ticks = round(MODEL_SWAP_INTERVAL_S * cfg.loop.rate_Hz)
    live.d.engine.run(idle_ticks)
    r = live.req("revert_model")
    assert r["ok"] and r["model"]["source"] == "configured" and r["model"] == describe0["model"]
    assert live.req("status")["model"] == "configured" and not live.d.models.loaded
    eng = live.d.engine
    assert eng.design is d0 and eng.comp is not comp0 and eng.comp.m == m0
    np.testing.assert_array_equal(eng.comp.design.Kc, d0.Kc)
    assert eng.comp.source == comp0.source  # the same generated tick code
    assert live.req("describe") == describe0
    live.req("grip", force_N=GRIP_N)
    live.run(0.15)
    got = live.samples()
    ref_rec = Recorder()
    ref = LoopEngine(cfg, SimRig(cfg).as_rig(), sink=ref_rec)
    ref.run(idle_ticks)
    ref.sup.cmd_grip(GRIP_N)
    ref.run(got.size - idle_ticks)
    ref.flush()
    want = ref_rec.samples()
    for name in got.dtype.names:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


def test_a_scheduled_design_swaps_every_operating_point(tmp_path: Path) -> None:
    """Gain scheduling (``design.schedule = "contact"``): the fused step of every scheduled
    volt is rebuilt on the loaded compensator, and the grip felt at its volt runs on it."""
    live = InProcess(tmp_path, design='schedule = "contact"')
    try:
        sup = live.d.sup
        assert live.req("load_model", model=shifted_model(live.cfg))["ok"]
        s = live.d.engine.comp.s
        assert sup.schedule and all(step_lists(step)[0] is s
                                    for _, step, _ in sup.schedule.values())
        assert step_lists(sup._grip_step)[0] is s
        live.req("grip", force_N=GRIP_N)
        live.run_until(State.GRIP, limit_s=5.0)
        assert step_lists(sup._grip_step)[0] is s
        assert sup.input_map is not sup._base_map
        live.run(0.1)
        assert sup.state == State.GRIP and sup.fault.name == "NONE"
    finally:
        live.close()


def test_a_noise_adaptive_design_keeps_the_level_tare_chose(tmp_path: Path) -> None:
    """After a TARE the loaded noise-adaptive design runs the gains of the variance TARE
    measured (as TARE would have chosen them), its staged offset-free estimator too."""
    live = InProcess(tmp_path, design='noise_adaptive = true\n'
                                      'offset_free = "disturbance_observer"')
    try:
        sup = live.d.sup
        live.req("tare")
        live.run_until(State.IDLE)
        assert sup.tared and sup.tare_noise_V > 0.0
        assert live.req("load_model", model=shifted_model(live.cfg))["ok"]
        d = live.d.engine.design
        level = d.schedule_for(sup.tare_noise_V ** 2)
        assert sup.gain_level == level and sup._schedules is d.gain_schedules
        assert live.d.engine.comp.m == list(d.gain_schedules[level].stages[-1].M)
        live.req("grip", force_N=GRIP_N)
        live.run_until(State.GRIP)
        live.run(0.2)
        grip = live.samples()
        grip = grip[grip["state"] == State.GRIP]
        # offset-free: the 2 % model error leaves no static error
        assert np.mean(grip["force_meas_N"][-1000:]) == pytest.approx(GRIP_N, abs=0.1e-6)
    finally:
        live.close()


class LateClock:
    """The simulated clock, not lockstep, reporting each tick ``late_s`` late while
    ``late_left`` lasts: a device clock serving a backlog."""

    lockstep = False

    def __init__(self, inner: Any, period_s: float):
        self.inner = inner
        self.period_s = period_s
        self.late_after_s = period_s
        self.late_left = 0

    def wait(self) -> int:
        if self.late_left:
            self.late_left -= 1
            self._late = 2.0 * self.period_s
        else:
            self._late = 0.0
        return self.inner.wait()

    def lateness_s(self) -> float:
        return self._late


def test_the_backlog_of_a_design_computation_is_not_a_fault(tmp_path: Path) -> None:
    """On a clock that judges lateness, the ticks served late after the computation (a
    device clock's backlog: ~1.25 x the ticks the computation took) do not latch LATE_TICKS;
    the same lateness without a swap does (the excuse is for the swap's pause only)."""
    cfg = load_config(_config(tmp_path))
    sim = SimRig(cfg)
    clock = LateClock(sim.clock, 1.0 / cfg.loop.rate_Hz)
    live = InProcess(tmp_path, rig=Rig(clock, sim.readout, sim.amplifier, sim.interferometer,
                                       name="sim"))
    try:
        r = live.req("load_model", model=shifted_model(cfg))
        # at least enough late ticks in a row for the fault, were they not excused
        backlog = max(math.ceil(1.25 * r["design_s"] * cfg.loop.rate_Hz) + 1,
                      cfg.loop.late_ticks_fault + 1)
        clock.late_left = backlog
        live.run(0.5)
        s = live.req("status")
        assert s["state"] == "IDLE" and s["fault"] == "NONE"
        assert s["loop"]["late_ticks"] == backlog and s["loop"]["consecutive_late"] == 0
        clock.late_left = cfg.loop.late_ticks_fault  # later, no swap: a fault as ever
        live.run(0.1)
        s = live.req("status")
        assert s["state"] == "FAULT" and s["fault"] == "LATE_TICKS"
    finally:
        live.close()


# ----------------------------------------------------------------------------- gripperctl


class Served:
    """``gripperd run --clock sim`` on the design-model plant."""

    def __init__(self, tmp: Path):
        cfg = _config(tmp)
        self.cfg = load_config(cfg)
        d = _short(tmp)
        self.command = f"ipc://{d}/lm{id(tmp)}c.sock"
        self.telemetry = f"ipc://{d}/lm{id(tmp)}t.sock"
        sock = Path(self.command[len("ipc://"):])
        self.proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config",
                                      str(cfg), "--clock", "sim"], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        for _ in range(400):
            if sock.exists() or self.proc.poll() is not None:
                break
            time.sleep(0.05)
        assert sock.exists(), self.proc.stderr.read() if self.proc.poll() is not None else ""
        self.client = Client(self.command, timeout_s=30.0)

    def ctl(self, *argv: str) -> int:
        return ctl.main(["--endpoint", self.command, "--telemetry", self.telemetry,
                         "--timeout", "10", *argv])

    def ticks(self) -> int:
        return int(self.client.request("status")["tick"])

    def after_interval(self, since: int) -> None:
        """Until one swap interval of loop time has passed since tick ``since``."""
        need = since + round(MODEL_SWAP_INTERVAL_S * self.cfg.loop.rate_Hz) + 1
        while self.ticks() < need:
            time.sleep(0.02)

    def wait_state(self, state: str) -> None:
        for _ in range(1000):
            if self.client.request("status")["state"] == state:
                return
            time.sleep(0.02)
        raise AssertionError(f"{state} not reached")

    def stop(self) -> None:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory):
    s = Served(tmp_path_factory.mktemp("retune"))
    yield s
    s.stop()


class FakeTerminal:
    """stdin as a terminal that answers ``answer``."""

    def __init__(self, answer: str):
        self.answer = answer

    def isatty(self) -> bool:
        return True

    def readline(self) -> str:
        return self.answer


def _proposal(tmp: Path, cfg: Any, scale: float) -> tuple[Path, dict[str, Any]]:
    model = shifted_model(cfg, scale)
    rows = ",\n     ".join(repr(row) for row in model["A"])
    p = tmp / f"proposal{scale}.toml"
    p.write_text(f"# a proposal\n[published_model]\nsample_rate_Hz = {model['sample_rate_Hz']!r}"
                 f"\nA = [{rows}]\nB = {model['B']!r}\nC = {model['C']!r}\n")
    return p, model


def test_gripperctl_retune_from_a_proposal_and_revert(served: Served, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = served.cfg
    kc0 = served.client.request("describe")["design"]["Kc"]
    path, model = _proposal(tmp_path, cfg, 1.02)
    _, d_new = adopt_model(cfg, {"published_model": model})
    # not on a terminal and no --yes: refused before anything is sent
    assert served.ctl("retune", "--from", str(path)) == ctl.EXIT_USAGE
    assert "--yes" in capsys.readouterr().err
    # on a terminal, answered no: the figures, the question, nothing loaded
    monkeypatch.setattr(sys, "stdin", FakeTerminal("n\n"))
    assert served.ctl("retune", "--from", str(path)) == ctl.EXIT_FAILURE
    out, err = capsys.readouterr()
    assert "running" in out and "proposed" in out and "load the proposed design" in out
    assert "declined" in err and served.client.request("status")["model"] == "configured"
    # answered yes: loaded, the daemon runs the adopted design's gains exactly
    monkeypatch.setattr(sys, "stdin", FakeTerminal("y\n"))
    assert served.ctl("retune", "--from", str(path)) == ctl.EXIT_OK
    out, _ = capsys.readouterr()
    assert "retune: ok (state IDLE): loaded model in use" in out
    loaded_at = served.ticks()
    desc = served.client.request("describe")
    assert desc["design"]["Kc"] == d_new.Kc.ravel().tolist() != kc0
    assert desc["model"]["source"] == "loaded"
    assert served.client.request("status")["model"] == "loaded"
    # --revert: the configured design's gains, exactly
    served.after_interval(loaded_at)
    assert served.ctl("retune", "--revert", "--json") == ctl.EXIT_OK
    reply = json.loads(capsys.readouterr().out)
    assert reply["model"]["source"] == "configured" and reply["state"] == "IDLE"
    assert served.client.request("describe")["design"]["Kc"] == kc0
    reverted_at = served.ticks()
    # --yes --json: one JSON object, the comparison in it
    served.after_interval(reverted_at)
    assert served.ctl("retune", "--from", str(path), "--yes", "--json") == ctl.EXIT_OK
    s = json.loads(capsys.readouterr().out)
    assert s["loaded"] is True and s["reply"]["model"]["source"] == "loaded"
    assert s["compare"]["new"]["modes"][0][0] == pytest.approx(
        1.02 * s["compare"]["old"]["modes"][0][0], rel=2e-3)
    assert s["lost_bounds"] == [] and s["model"] == model
    loaded_at = served.ticks()
    served.after_interval(loaded_at)
    assert served.ctl("revert-model") == ctl.EXIT_OK
    assert "revert_model: ok (state IDLE)" in capsys.readouterr().out
    assert served.client.request("describe")["design"]["Kc"] == kc0


def test_gripperctl_retune_refusals(served: Served, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    cfg = served.cfg
    path, _ = _proposal(tmp_path, cfg, 1.01)
    bad = tmp_path / "bad.toml"
    bad.write_text("[published_model]\nA = [[1.5]]\nB = [1]\nC = [1]\nsample_rate_Hz = 20000.0\n")
    assert served.ctl("retune", "--from", str(bad), "--yes") == ctl.EXIT_USAGE
    assert "not stable" in capsys.readouterr().err
    (tmp_path / "empty.toml").write_text("[sensing]\n")
    assert served.ctl("retune", "--from", str(tmp_path / "empty.toml"), "--yes") == 2
    assert "no [published_model]" in capsys.readouterr().err
    assert served.ctl("retune", "--from", str(path), "--step", "5", "--yes") == 2
    assert served.ctl("retune", "--revert", "--from", str(path)) == 2
    capsys.readouterr()
    # the daemon gripping: refused with the reason, nothing loaded
    served.client.request("grip", force_N=GRIP_N)
    served.wait_state("GRIP")
    assert served.ctl("retune", "--from", str(path), "--yes") == ctl.EXIT_FAILURE
    assert "release first" in capsys.readouterr().err
    # the daemon's own refusal comes through as such (exit 3)
    assert served.ctl("load-model", str(path)) == ctl.EXIT_REFUSED
    assert "bad_state" in capsys.readouterr().err
    assert served.client.request("status")["model"] == "configured"
    served.client.request("release")
    served.wait_state("IDLE")


def test_gripperctl_retune_identifies_and_loads(served: Served,
                                                capsys: pytest.CaptureFixture[str],
                                                tmp_path: Path) -> None:
    """The whole procedure on the design-model plant: identify (grip, steps, release), adopt,
    compare, load; the identified model is eq 17 within the fit's errors.  The daemon's sim
    clock runs free of the client, so each run steps at other ticks: about one run in five,
    the fit's own whiteness check refuses (Ljung-Box p ~ 0.001 at 38 000 samples); then
    nothing may have been loaded, and the procedure is run again (at most three times)."""
    out = tmp_path / "identified.toml"
    for _ in range(3):
        served.after_interval(served.ticks())
        rc = served.ctl("retune", "--yes", "--json", "--out", str(out))
        s = json.loads(capsys.readouterr().out)
        if rc == ctl.EXIT_OK:
            break
        failed = s["identification"]["failed_checks"]
        assert s["loaded"] is False and failed and "not white" in " ".join(failed)
        assert served.client.request("status")["model"] == "configured"
        served.wait_state("IDLE")
    assert rc == ctl.EXIT_OK
    assert s["loaded"] is True and s["identification"]["trustworthy"] is True
    assert s["proposal"] == str(out) and out.exists()
    old, new = s["compare"]["old"], s["compare"]["new"]
    assert new["dc_gain"] == pytest.approx(old["dc_gain"], rel=0.01)
    for (f_new, _), (f_old, _) in zip(new["modes"], old["modes"], strict=True):
        assert f_new == pytest.approx(f_old, rel=0.01)
    status = served.client.request("status")
    assert status["model"] == "loaded" and status["state"] == "IDLE"
    loaded_at = served.ticks()
    served.after_interval(loaded_at)
    assert served.ctl("retune", "--revert") == ctl.EXIT_OK
    assert served.client.request("status")["model"] == "configured"
