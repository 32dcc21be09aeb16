"""S_n calibration against the interferometer (gripperd/calibration.py, calibration_sim.py):
on the truth plant with its sensitivity off by -5 % and +5 % the calibrated S_n is within
0.5 % of the true one and its standard error covers the error; after adopting the proposal a
10 uN grip reads 10 uN on the interferometer; no interferometer, no calibration; the daemon
names placeholder and uncalibrated sensor values.  Simulated clock, fixed seeds."""

from __future__ import annotations

import contextlib
import json
import math
import tomllib
from typing import Any

import numpy as np
import pytest

from gripperd import ctl
from gripperd.calibration import (
    NO_INTERFEROMETER,
    CalibrationError,
    Plan,
    StiffnessReference,
    fit_levels,
    measurement_order,
    proposal_toml,
    run_calibration,
)
from gripperd.calibration_sim import (
    _harness,
    adopt,
    calibrate_in_simulation,
    check_grip,
    with_sensitivity_error,
)
from gripperd.config import Config, load_config, sensor_warnings
from gripperd.identification_sim import SimDriver
from gripperd.supervisor import CommandError, State
from tests.conftest import ROOT, SIM, SIM_PAPER

SEED = 3
ERRORS = (-0.05, 0.05)


# ----------------------------------------------------------------------------- the fit


def test_fit_recovers_the_line_and_its_standard_error():
    rng = np.random.default_rng(0)
    s_true, off_true, sigma_v = 52.5e-6, 2.25, 1.3e-4
    f = np.tile(np.linspace(0.0, 20e-6, 6), 400)
    v = off_true + f / s_true + sigma_v * rng.standard_normal(f.size)
    fit = fit_levels(v, f, np.full(f.size, sigma_v))
    assert fit.sensitivity_N_per_V == pytest.approx(s_true, rel=3 * fit.sensitivity_se_N_per_V
                                                    / s_true)
    assert fit.offset_V == pytest.approx(off_true, abs=3 * fit.offset_se_V)
    # many points: the residuals' and the noise's standard errors agree
    assert fit.se_residual_N_per_V == pytest.approx(fit.se_noise_N_per_V, rel=0.1)
    exact = fit_levels([2.25, 2.35, 2.45], [0.0, 5e-6, 10e-6])
    assert exact.sensitivity_N_per_V == pytest.approx(50e-6, rel=1e-9)
    assert exact.offset_V == pytest.approx(2.25, abs=1e-12) and exact.residual_max_N < 1e-18
    with pytest.raises(CalibrationError, match="at least 3"):
        fit_levels([2.25, 2.35], [0.0, 5e-6])


def test_measurement_order_alternates_and_is_a_palindrome():
    assert measurement_order(5) == [4, 0, 3, 1, 2, 2, 1, 3, 0, 4]
    assert measurement_order(4) == [3, 0, 2, 1, 1, 2, 0, 3]
    for n in range(2, 9):
        order = measurement_order(n)
        assert sorted(order) == sorted(2 * list(range(n))) and order == order[::-1]


def test_the_stiffness_reference_and_its_uncertainty(paper_cfg: Config):
    """6.48 N/m measured, 6.439 N/m from the formulas: 0.024 N/m, 0.37 % (docs/model.md)."""
    ref = StiffnessReference.from_config(paper_cfg)
    assert ref.assumed_N_per_m == 6.48
    assert ref.formula_N_per_m == pytest.approx(6.439, abs=5e-4)
    assert ref.uncertainty_N_per_m == pytest.approx((6.48 - ref.formula_N_per_m) / math.sqrt(3))
    assert 100 * ref.relative == pytest.approx(0.366, abs=0.005)
    assert StiffnessReference.from_config(paper_cfg, 0.04).relative == pytest.approx(0.04 / 6.48)


# ----------------------------------------------------------------------------- the truth plant


@pytest.fixture(scope="module", params=ERRORS, ids=("minus5pct", "plus5pct"))
def calibrated(request: pytest.FixtureRequest) -> dict[str, Any]:
    cfg = with_sensitivity_error(load_config(SIM), request.param)
    c, b = calibrate_in_simulation(cfg, SEED, when="2000-01-01")
    return {"error": request.param, "cfg": cfg, "cal": c, "bench": b}


def test_calibrated_sensitivity_is_within_half_a_percent_and_its_error_bar_covers_it(
        calibrated: dict[str, Any]):
    c, e = calibrated["cal"], calibrated["error"]
    s_true = c.truth["sensitivity_N_per_V"]
    assert s_true == pytest.approx(50e-6 * (1.0 + e), rel=1e-12)
    s = c.sensitivity_N_per_V
    assert abs(s / s_true - 1.0) <= 0.005
    se = c.fit.sensitivity_se_N_per_V
    assert abs(s - s_true) <= 2.0 * se  # the fit's own standard error covers the actual error
    assert se / s < 0.002  # and is worth having
    # the stiffness's 0.37 % is combined into the error bar to use
    assert c.sensitivity_u_N_per_V == pytest.approx(
        s * math.hypot(se / s, c.stiffness.relative), rel=1e-12)
    assert c.sensitivity_u_N_per_V > 0.0035 * s
    assert c.change_pct == pytest.approx(100 * e, abs=0.5)
    # the levels: two zeros, five forces twice, up to ~20 uN on the interferometer
    assert [lv.direction for lv in c.levels] == ["zero"] + ["level"] * 10 + ["zero"]
    assert 19e-6 < max(lv.force_ifm_N for lv in c.levels) < 21.5e-6
    assert c.nonlinearity_pct < 0.5 and c.repeatability_pct < 0.5
    assert c.fit.offset_V == pytest.approx(calibrated["cfg"].readout.offset_V, abs=1e-3)
    # the jaws are open and the amplifier off at the end
    b = calibrated["bench"]
    assert b.engine.sup.state == State.IDLE and not b.rig.amplifier.enabled


def test_adopting_the_proposal_makes_a_10uN_grip_read_10uN_on_the_interferometer(
        calibrated: dict[str, Any], tmp_path):
    cfg, c, e = calibrated["cfg"], calibrated["cal"], calibrated["error"]
    proposal = proposal_toml(c, cfg)
    before = check_grip(cfg, SEED)
    after = check_grip(adopt(cfg, proposal), SEED)
    # before: the loop holds the sensed force, the interferometer sees (1 + e) times it
    assert before["force_meas_N"] == pytest.approx(10e-6, abs=0.05e-6)
    assert before["force_ifm_N"] == pytest.approx(10e-6 * (1.0 + e), abs=0.1e-6)
    assert abs(before["force_ifm_N"] - 10e-6) > 0.4e-6
    assert after["force_ifm_N"] == pytest.approx(10e-6, abs=0.1e-6)
    # the proposal is a configuration fragment: through an extends chain it is the new S_n,
    # its source names the date and the method, and the daemon's warning is gone
    path = tmp_path / "calibrated.toml"
    path.write_text(proposal_toml(c, cfg, extends=str(SIM)))
    loaded = load_config(path)
    assert loaded.sensing.sensitivity_N_per_V == pytest.approx(c.sensitivity_N_per_V, rel=1e-6)
    src = loaded.sensing.sensitivity_source
    assert src.startswith("calibrated 2000-01-01: gripperctl calibrate against the "
                          "interferometer")
    assert sensor_warnings(calibrated["cfg"]) and not sensor_warnings(adopt(cfg, proposal))


def test_adopt_keeps_the_simulated_plant(default_cfg: Config):
    cfg = with_sensitivity_error(default_cfg, 0.05)
    new = adopt(cfg, "[sensing]\nsensitivity_N_per_V = 52.5e-6\n"
                     'sensitivity_source = "calibrated x"\n')
    assert new.sensing.sensitivity_N_per_V == 52.5e-6
    assert new.sensing.sensitivity_source == "calibrated x"
    assert new.sensing.sensitivity_N_per_V * (1 + new.sim.truth.sensitivity_error) == \
        pytest.approx(50e-6 * 1.05, rel=1e-12)


# ----------------------------------------------------------------------------- refusals


def test_refused_without_an_interferometer_and_nothing_moves(sim_cfg: Config):
    cfg = with_sensitivity_error(sim_cfg, 0.05)
    b = _harness(cfg, SEED, interferometer=False)
    b.run(b.seconds(0.002))
    with pytest.raises(CalibrationError) as exc:
        run_calibration(SimDriver(b), cfg, Plan())
    assert str(exc.value) == NO_INTERFEROMETER and "\n" not in str(exc.value)
    assert "interferometer" in str(exc.value) and "tare" in str(exc.value)
    data = b.samples()
    assert np.all(data["state"] == State.IDLE) and np.all(data["voltage_cmd_V"] == 0.0)
    # the offset alone stays available
    b.engine.sup.cmd_tare()
    b.run_until(lambda: b.engine.sup.tared and b.engine.sup.state == State.IDLE, 1.0, "tare")


def test_refused_unless_idle(sim_cfg: Config):
    b = _harness(sim_cfg, 0, interferometer=True)
    b.engine.sup.cmd_move(30.0)
    b.run(b.seconds(0.002))
    with pytest.raises(CalibrationError, match="jaws open: the gripper is APPROACH"):
        run_calibration(SimDriver(b), sim_cfg, Plan())
    with pytest.raises(ValueError, match="limits.force_max_N"):
        Plan(max_force_N=200e-6).check(sim_cfg)
    with pytest.raises(ValueError, match="--points"):
        Plan(levels=1)


class _InProcessDaemon:
    """gripperctl's Client and TelemetrySubscriber over a lockstep harness: commands take effect
    at the next poll (every 10 ticks), telemetry comes in 200-row blocks."""

    endpoint = "inproc://fake"

    def __init__(self, cfg: Config, seed: int, interferometer: bool):
        self.cfg = cfg
        self.blocks: list[np.ndarray] = []
        self.engine = _harness(cfg, seed, interferometer).engine
        self.engine.telemetry.sink = self.blocks.append
        self.pending: list[tuple[str, dict[str, Any]]] = []
        self.commands: list[str] = []

    def __call__(self, *args: Any, **kw: Any) -> _InProcessDaemon:  # stands for both classes
        return self

    def __enter__(self) -> _InProcessDaemon:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        if cmd == "describe":
            return {"ok": True, "rate_Hz": self.cfg.loop.rate_Hz,
                    "config_json": self.cfg.model_dump(mode="json"), "config_toml": ""}
        self.commands.append(cmd)
        self.pending.append((cmd, args))
        return {"ok": True}

    def recv(self, timeout_s: float | None) -> tuple[str, np.ndarray]:
        sup = self.engine.sup
        while not self.blocks:
            self.engine.run(10)
            for cmd, args in self.pending:
                with contextlib.suppress(CommandError):  # a refusal changes nothing
                    {"move": lambda a: sup.cmd_move(a["voltage_V"]),
                     "release": lambda a: sup.cmd_release()}[cmd](args)
            self.pending.clear()
        return "telemetry", self.blocks.pop(0)


def _gripperctl(monkeypatch: pytest.MonkeyPatch, fake: _InProcessDaemon, *argv: str) -> int:
    monkeypatch.setattr(ctl, "Client", fake)
    monkeypatch.setattr(ctl, "TelemetrySubscriber", fake)
    return ctl.main(["--endpoint", "ipc:///tmp/gripperd-test-c", "--telemetry",
                     "ipc:///tmp/gripperd-test-t", *argv])


def test_gripperctl_calibrate_refuses_in_one_line_without_an_interferometer(
        sim_cfg: Config, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]):
    fake = _InProcessDaemon(sim_cfg, 0, interferometer=False)
    assert _gripperctl(monkeypatch, fake, "calibrate") == ctl.EXIT_FAILURE
    err = capsys.readouterr().err
    assert err == f"gripperctl: error: {NO_INTERFEROMETER}\n"
    assert fake.commands == []  # nothing was moved
    # a usage error never reaches the daemon
    assert _gripperctl(monkeypatch, fake, "calibrate", "--max-force", "5V") == ctl.EXIT_USAGE


def test_gripperctl_calibrate_writes_a_proposal(sim_cfg: Config, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str], tmp_path):
    """The design-model plant's sensor is exactly the configured 50 uN/V."""
    fake = _InProcessDaemon(sim_cfg, 1, interferometer=True)
    out = tmp_path / "cal.toml"
    code = _gripperctl(monkeypatch, fake, "calibrate", "--points", "3", "--max-force", "12uN",
                       "--hold", "0.1", "--out", str(out), "--extends", str(SIM_PAPER), "--json")
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    s = json.loads(stdout)
    assert s["proposal"] == str(out) and len(s["levels"]) == 8
    assert s["sensitivity_N_per_V"] == pytest.approx(50e-6, abs=3 * s["sensitivity_se_N_per_V"])
    assert s["stiffness"]["assumed_N_per_m"] == 6.48
    assert fake.commands[-1] == "release" and set(fake.commands) == {"move", "release"}
    text = out.read_text()
    assert tomllib.loads(text)["sensing"]["sensitivity_source"].startswith("calibrated ")
    assert load_config(out).sensing.sensitivity_N_per_V == pytest.approx(
        s["sensitivity_N_per_V"], rel=1e-6)


# ----------------------------------------------------------------------------- the warnings


def test_sensor_warnings_name_the_placeholder_and_uncalibrated_fields(default_cfg: Config):
    rig = load_config(ROOT / "config" / "rig.toml")
    w = sensor_warnings(rig)
    assert len(w) == 2
    assert "sensing.sensitivity_N_per_V" in w[0] and \
        "hardware.ms3110.calibration.sensitivity_N_per_V" in w[0] and "not calibrated" in w[0]
    assert "hardware.ms3110.config" in w[1] and "placeholder" in w[1]
    # the simulated sensor is the configuration itself unless the truth plant's is off
    assert sensor_warnings(default_cfg) == [] and sensor_warnings(load_config(SIM_PAPER)) == []
    off = with_sensitivity_error(default_cfg, -0.05)
    assert len(sensor_warnings(off)) == 1 and "sensing.sensitivity_N_per_V" in \
        sensor_warnings(off)[0]
    marked = off.model_copy(update={"sensing": off.sensing.model_copy(
        update={"sensitivity_source": "calibrated 2000-01-01: gripperctl calibrate"})})
    assert sensor_warnings(marked) == []


def test_the_daemon_lists_them_in_its_status(tmp_path):
    from gripperd.daemon import Daemon

    p = tmp_path / "test.toml"
    p.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n[api]\n'
                 f'command_endpoint = "ipc://{tmp_path}/c.sock"\n'
                 f'telemetry_endpoint = "ipc://{tmp_path}/t.sock"\n'
                 "[sim.truth]\nsensitivity_error = 0.05\n")
    d = Daemon(load_config(p))
    try:
        status = d.status()
        assert status["warnings"] == sensor_warnings(d.cfg) and len(status["warnings"]) == 1
        assert "sensing.sensitivity_N_per_V" in status["warnings"][0]
    finally:
        d.shutdown()
