"""In-situ identification: the OE fit, the proposal, the experiment on the
simulated rig, and the client-side procedure.  Fixed seeds, simulated clock."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.signal

from gripperd import ctl
from gripperd.config import Config, load_config
from gripperd.drivers.sim import SimRig
from gripperd.engine import LoopEngine
from gripperd.identification_run import (
    ExperimentError,
    IdentificationRun,
    identify_on_daemon,
)
from gripperd.identification_sim import identify_in_simulation
from gripperd.identify import (
    IdentificationError,
    failed_checks,
    identify,
    modal_model,
    proposal_toml,
    rerealise,
)
from gripperd.physics import StateSpace, published_model
from gripperd.supervisor import CommandError
from tests.conftest import SIM_PAPER as SIM

EQ17_MODES_HZ = (1775.5, 1807.7)
SENSOR_NOISE_N = math.sqrt(6.33e-5) * 50e-6  # 0.398 uN


def _freq_response(m: StateSpace, f_Hz: np.ndarray) -> np.ndarray:
    z = np.exp(2j * np.pi * f_Hz * m.dt)
    n = m.A.shape[0]
    return np.array([(m.C @ np.linalg.solve(zi * np.eye(n) - m.A, m.B)).item() for zi in z])


def _synthetic(cfg: Config, seed: int, gain: float = 1.2, reps: int = 10, hold: int = 800,
               noise_N: float = SENSOR_NOISE_N) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """eq 17 scaled by ``gain`` under up/down 10 V steps, input and output noise."""
    m = published_model(cfg.published_model)
    num, den = scipy.signal.ss2tf(m.A, m.B, m.C, np.zeros((1, 1)))
    rng = np.random.default_rng(seed)
    u = np.concatenate([np.zeros(100)] + [np.r_[np.full(hold, 10.0), np.zeros(hold)]
                                          for _ in range(reps)])
    true = 10e-6 + gain * scipy.signal.lfilter(num[0], den, u + rng.normal(0, 0.0098, u.size))
    return u, true + rng.normal(0, noise_N, u.size), true


# ----------------------------------------------------------------------------- the fit


def test_oe_fit_of_the_linear_model(sim_cfg):
    """Pure fitter on eq 17 x 1.2 with the paper's noises: unbiased within its standard errors."""
    m = published_model(sim_cfg.published_model)
    u, y, true = _synthetic(sim_cfg, seed=11)
    r = identify(u, y, 20_000.0, noise_std_N=SENSOR_NOISE_N, input_noise_std_V=0.0098,
                 force_true_N=true)
    g_true = 1.2 * m.dc_gain()
    assert abs(r.dc_gain_N_per_V - g_true) <= 4 * r.dc_gain_std_N_per_V
    assert r.dc_gain_N_per_V == pytest.approx(g_true, rel=0.01)
    for fitted, (f0, z0) in zip(r.modes, m.modes(), strict=True):
        assert abs(fitted.frequency_Hz - f0) <= 4 * fitted.frequency_std_Hz
        assert fitted.frequency_Hz == pytest.approx(f0, rel=0.01)
        assert fitted.damping == pytest.approx(z0, rel=0.25)
    assert 0 < r.modes[0].frequency_std_Hz < 5.0 and r.dc_gain_std_N_per_V > 0
    q = r.quality
    assert q.residual_to_noise == pytest.approx(1.0, abs=0.03)
    assert q.vaf_true_pct > 99.99
    assert q.input_xcorr_max < q.whiteness_band
    assert r.samples == u.size and r.input_range_V == 10.0
    assert r.offset_N == pytest.approx(10e-6, abs=0.02e-6)
    # the state-space model is the fitted transfer function: DC gain and frequency response
    assert r.model.dc_gain() == pytest.approx(r.dc_gain_N_per_V, rel=1e-12)
    f = np.array([100.0, 1790.0, 5000.0])
    h_true = 1.2 * _freq_response(m, f)
    assert np.max(np.abs(_freq_response(r.model, f) / h_true - 1)) < 0.05
    json.dumps(r.summary())


def test_modal_realisation_and_change_of_basis(sim_cfg):
    theta = np.array([1775.0, 0.03, 1808.0, 0.017, -0.2, 0.5, 0.3, 0.4, 0.0])
    m1 = modal_model(theta, 20_000.0)
    b = np.array(sim_cfg.published_model.B)
    m2 = rerealise(m1, b)
    assert np.allclose(m2.B.ravel(), b) and np.array_equal(m2.A, m1.A)
    f = np.array([10.0, 1700.0, 1790.0, 1810.0, 9000.0])
    assert np.allclose(_freq_response(m1, f), _freq_response(m2, f), rtol=1e-10)
    assert m2.dc_gain() == pytest.approx(m1.dc_gain(), rel=1e-12)
    assert [round(fm[0]) for fm in m1.modes()] == [1775, 1808]


def test_proposal_toml_parses_and_keeps_the_fit(sim_cfg):
    u, y, _ = _synthetic(sim_cfg, seed=2, reps=4)
    r = identify(u, y, 20_000.0, noise_std_N=SENSOR_NOISE_N)
    text = proposal_toml(r, sim_cfg, {"source": "test"})
    pm = tomllib.loads(text)["published_model"]
    assert pm["sample_rate_Hz"] == 20_000.0
    m = StateSpace(np.array(pm["A"]), np.array(pm["B"]).reshape(-1, 1),
                   np.array(pm["C"]).reshape(1, -1), 1.0 / pm["sample_rate_Hz"])
    assert m.dc_gain() == pytest.approx(r.dc_gain_N_per_V, rel=1e-9)
    for (f, z), fitted in zip(m.modes(), r.modes, strict=True):
        assert f == pytest.approx(fitted.frequency_Hz, rel=1e-9)
        assert z == pytest.approx(fitted.damping, rel=1e-6)
    # B is the configured one (state coordinates, Bryson bounds unchanged); it validates
    assert pm["B"] == list(sim_cfg.published_model.B)
    Config.model_validate({**sim_cfg.model_dump(), "published_model": pm})
    assert "# source = test" in text and "residual std" in text


def test_a_fit_that_degenerates_from_every_start_is_refused(sim_cfg, monkeypatch):
    """A response with one resonance (the truth plant's in-phase mode) can drive the second mode
    to a real pole pair, where the modal form has no C: every such start is dropped, and with
    none left the fit is refused with the reason (it used to end in 'Singular matrix')."""
    u, y, _ = _synthetic(sim_cfg, seed=2, reps=2)

    def degenerate(*_a, **_k):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr("gripperd.identify.scipy.optimize.least_squares", degenerate)
    with pytest.raises(IdentificationError, match="no fit of the two-mode model.*Singular"):
        identify(u, y, 20_000.0, noise_std_N=SENSOR_NOISE_N)


def test_bad_data_is_refused():
    with pytest.raises(IdentificationError, match="does not change"):
        identify(np.zeros(1000), np.random.default_rng(0).normal(size=1000), 20_000.0)
    with pytest.raises(IdentificationError, match="too few"):
        identify(np.ones(50), np.ones(50), 20_000.0)
    with pytest.raises(IdentificationError, match="samples"):
        identify(np.ones(500), np.ones(400), 20_000.0)


# ----------------------------------------------------------------------------- simulation


@pytest.fixture(scope="module", params=[0, 1])
def sim_run(request, sim_cfg) -> IdentificationRun:
    return identify_in_simulation(sim_cfg, seed=request.param)


def test_simulation_recovers_the_rigs_small_signal_model(sim_run):
    """Acceptance: DC gain and both modes' frequencies within 1 % of the rig's own small-signal
    figures at the operating point and step used (the default 5 V), damping ratios within 10 %;
    the fit passes its own checks."""
    r, t, e = sim_run.result, sim_run.truth, sim_run.experiment
    assert t is not None
    # the operating point: steps up from the grip voltage, not from V_in0
    assert 68.0 < e.base_voltage_V < 69.0 and e.step_V == 5.0 and e.steps == 40
    phi = sim_run.bench.rig.static_force
    secant = (phi(e.base_voltage_V + 5.0) - phi(e.base_voltage_V)) / 5.0
    assert t["dc_gain_N_per_V"] == secant
    assert secant == pytest.approx(1.288e-6, rel=0.005)  # +16 % on eq 17's 1.1084 uN/V
    assert r.dc_gain_N_per_V == pytest.approx(secant, rel=0.003)
    for fitted, f0 in zip(r.modes, EQ17_MODES_HZ, strict=True):
        assert fitted.frequency_Hz == pytest.approx(f0, rel=0.01)
    assert r.modes[0].damping == pytest.approx(0.0324, rel=0.1)
    assert r.modes[1].damping == pytest.approx(0.0174, rel=0.1)
    assert sim_run.failures() == [] and sim_run.advisories == []


def test_simulation_fit_quality_is_sane(sim_run):
    q = sim_run.result.quality
    assert q.residual_std_N == pytest.approx(SENSOR_NOISE_N, rel=0.2)
    assert q.residual_to_noise == pytest.approx(1.0, abs=0.05)
    assert q.vaf_true_pct > 99.99
    assert q.input_xcorr_max < q.whiteness_band
    assert q.ljung_box_p > 1e-3
    # the fit referred to the configured (static) input map is eq 17's gain: the rig and the
    # map share the static model
    assert sim_run.gain_referred_to_input_map_N_per_V == pytest.approx(1.1084e-6, rel=0.01)
    # a 5 V down step keeps ~4 uN on the ball (the default: bench and simulator alike)
    assert sim_run.min_force_N > 3e-6 and not any("let go" in w for w in sim_run.warnings())
    json.dumps(sim_run.summary())


def test_simulation_warns_of_a_step_that_lets_go(sim_cfg):
    """The paper's 10 V: the open-loop down step overshoots below 0 N, warned before the run
    (and by the fitted response after it)."""
    with pytest.warns(UserWarning, match="let go of the ball"):
        run = identify_in_simulation(sim_cfg, seed=0, step_V=10.0, repeats=2)
    assert run.min_force_N < 0 and sum("let go" in w for w in run.warnings()) == 2


def test_bench_and_simulator_share_the_step_default():
    from gripperd.identification_run import DEFAULT_STEP_V

    args = ctl.build_parser().parse_args(["identify"])
    assert args.step is None and DEFAULT_STEP_V == 5.0  # cmd_identify: None -> DEFAULT_STEP_V
    assert identify_in_simulation.__defaults__[1] == DEFAULT_STEP_V


def test_simulation_noise_free_is_exact(sim_cfg):
    cfg = sim_cfg.model_copy(update={"sim": sim_cfg.sim.model_copy(
        update={"noise_profile": "none"})})
    run = identify_in_simulation(cfg, seed=0, repeats=2)
    r, t = run.result, run.truth
    assert r.dc_gain_N_per_V == pytest.approx(t["dc_gain_N_per_V"], rel=5e-4)
    for fitted, (f0, z0) in zip(r.modes, t["modes"], strict=True):
        assert fitted.frequency_Hz == pytest.approx(f0, rel=1e-4)
        assert fitted.damping == pytest.approx(z0, rel=2e-3)
    assert r.quality.residual_std_N < 5e-9 and r.quality.residual_to_noise is None


def test_simulation_sensor_drift_is_fitted(sim_cfg):
    cfg = sim_cfg.model_copy(update={"sim": sim_cfg.sim.model_copy(
        update={"sensor_offset_drift_N_per_s": 10e-6})})
    run = identify_in_simulation(cfg, seed=0, repeats=4)
    r, t = run.result, run.truth
    assert r.drift_N_per_s == pytest.approx(10e-6, rel=0.05)
    assert r.dc_gain_N_per_V == pytest.approx(t["dc_gain_N_per_V"], rel=0.005)
    assert r.quality.residual_to_noise == pytest.approx(1.0, abs=0.05)


def test_simulation_step_beyond_the_hold_bound_is_refused(sim_cfg):
    with pytest.raises(ExperimentError, match="hold_voltage allows"), \
            pytest.warns(UserWarning, match="let go"):
        identify_in_simulation(sim_cfg, seed=0, step_V=15.0, repeats=1)


def _skip_deadlines(e, jumps: int = 95, seed: int = 3) -> np.ndarray:
    """Indices kept of a lockstep record with ``jumps`` runs of 1-10 ticks removed (a host
    clock skipping deadlines: the plant ran on under the held voltage, so only runs inside a
    level are removed, as the actuator then held the level anyway)."""
    rng = np.random.default_rng(seed)
    keep = np.ones(e.dv_V.size, bool)
    change = np.flatnonzero(np.diff(e.dv_V) != 0) + 1
    done = 0
    while done < jumps:
        start, length = int(rng.integers(100, e.dv_V.size - 20)), int(rng.integers(1, 11))
        if np.any((change >= start) & (change < start + length + 1)) or not keep[start - 1]:
            continue
        keep[start:start + length] = False
        done += 1
    return np.flatnonzero(keep)


def test_fit_uses_the_true_tick_grid(sim_run):
    """A record with 95 skipped-deadline gaps (up to 10 ticks): fitted on the tick grid it
    stays within the bounds; taken as contiguous it does not."""
    e, t = sim_run.experiment, sim_run.truth
    keep = _skip_deadlines(e)
    assert e.tick is not None and e.dv_V.size - keep.size > 400
    args = (e.dv_V[keep], e.force_N[keep], e.rate_Hz)
    r = identify(*args, noise_std_N=SENSOR_NOISE_N, tick=e.tick[keep])
    assert r.dc_gain_N_per_V == pytest.approx(t["dc_gain_N_per_V"], rel=0.01)
    for m, (f0, z0) in zip(r.modes, t["modes"], strict=True):
        assert m.frequency_Hz == pytest.approx(f0, rel=0.01)
        assert m.damping == pytest.approx(z0, rel=0.1)
    assert failed_checks(r) == []
    blind = identify(*args, noise_std_N=SENSOR_NOISE_N)
    assert failed_checks(blind)  # the gaps show: refused


def test_identify_scenario_json():
    out = subprocess.run([sys.executable, "-m", "gripperd.cli", "simulate", "identify",
                          "--config", str(SIM), "--seed", "2", "--json"], capture_output=True,
                         text=True, timeout=120, check=True).stdout
    s = json.loads(out)
    assert s["seed"] == 2 and abs(s["errors"]["dc_gain_pct"]) < 3.0
    assert all(abs(m["frequency_pct"]) < 3.0 for m in s["errors"]["modes"])
    assert s["fit"]["model"]["sample_rate_Hz"] == 20_000.0 and s["ticks"] > 0


# ----------------------------------------------------------------------------- the client side


class _InProcessDaemon:
    """A Client and a TelemetrySubscriber stand-in over the engine and the simulated rig:
    commands take effect at the next poll (every 10 ticks), telemetry comes in 200-row blocks."""

    def __init__(self, cfg: Config, seed: int):
        self.cfg = cfg
        self.rig = SimRig(cfg, seed=seed)
        self.blocks: list[np.ndarray] = []
        self.engine = LoopEngine(cfg, self.rig.as_rig(), sink=self.blocks.append)
        self.endpoint = "inproc://fake"
        self.pending: list[tuple[str, dict[str, Any]]] = []
        self.commands: list[str] = []
        self.refused: list[str] = []

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        if cmd == "describe":
            return {"ok": True, "rate_Hz": self.cfg.loop.rate_Hz,
                    "config_json": self.cfg.model_dump(mode="json"), "config_toml": ""}
        self.commands.append(cmd)
        self.pending.append((cmd, args))
        return {"ok": True}

    def _apply(self) -> None:
        sup = self.engine.sup
        for cmd, args in self.pending:
            try:
                {"grip": lambda a: sup.cmd_grip(a["force_N"]),
                 "setpoint": lambda a: sup.cmd_setpoint(a["force_N"]),
                 "hold_voltage": lambda a: sup.cmd_hold_voltage(a["dv_V"]),
                 "release": lambda a: sup.cmd_release()}[cmd](args)
            except CommandError as exc:
                self.refused.append(f"{cmd}: {exc}")
        self.pending.clear()

    def recv(self, timeout_s: float | None) -> tuple[str, np.ndarray]:
        while not self.blocks:
            for _ in range(20):
                self.engine.run(10)
                self._apply()
        return "telemetry", self.blocks.pop(0)


def test_client_procedure_on_an_in_process_daemon(sim_cfg):
    fake = _InProcessDaemon(sim_cfg, seed=4)
    run = identify_on_daemon(fake, fake, repeats=4)
    assert fake.commands == ["grip"] + ["hold_voltage"] * 9 + ["setpoint", "release"]
    assert fake.refused == []
    e, r = run.experiment, run.result
    assert e.steps == 8 and 68.0 < e.base_voltage_V < 69.0
    assert r.samples >= 8 * 800
    phi = fake.rig.static_force
    secant = (phi(e.base_voltage_V + 5.0) - phi(e.base_voltage_V)) / 5.0
    assert r.dc_gain_N_per_V == pytest.approx(secant, rel=0.03)
    for fitted, f0 in zip(r.modes, EQ17_MODES_HZ, strict=True):
        assert fitted.frequency_Hz == pytest.approx(f0, rel=0.03)
    assert run.truth is None and "gripperd at" in run.source


def test_client_procedure_reports_lost_samples(sim_cfg):
    fake = _InProcessDaemon(sim_cfg, seed=0)
    recv = fake.recv
    count = {"n": 0}

    def lossy(timeout_s):
        msg = recv(timeout_s)
        count["n"] += 1
        return recv(timeout_s) if count["n"] == 40 else msg  # drop one block mid-experiment

    fake.recv = lossy
    with pytest.raises(ExperimentError, match="lost"):
        identify_on_daemon(fake, fake, repeats=4)
    assert fake.commands[-1] == "setpoint"  # back to closed loop before the error


def test_gripperctl_identify_against_the_daemon(tmp_path, capsys):
    """End to end: `gripperd run --clock sim` (unpaced lockstep) and `gripperctl identify`."""
    d = tmp_path if len(str(tmp_path)) < 80 else Path("/tmp")
    cfg = tmp_path / "test.toml"
    cmd_sock, tlm_sock = d / f"id{id(tmp_path)}c.sock", d / f"id{id(tmp_path)}t.sock"
    cfg.write_text(f'extends = "{SIM}"\n[rt]\nenabled = false\n[api]\n'
                   f'command_endpoint = "ipc://{cmd_sock}"\n'
                   f'telemetry_endpoint = "ipc://{tlm_sock}"\n')
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "run", "--config", str(cfg),
                             "--clock", "sim"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(300):
            if cmd_sock.exists() or proc.poll() is not None:
                break
            time.sleep(0.05)
        assert cmd_sock.exists(), proc.stderr.read() if proc.poll() is not None else "no socket"
        out = tmp_path / "proposal.toml"
        code = ctl.main(["--endpoint", f"ipc://{cmd_sock}", "--telemetry", f"ipc://{tlm_sock}",
                         "--timeout", "5", "identify", "--out", str(out), "--json"])
        stdout, stderr = capsys.readouterr()
        assert code == 0, stderr
        s = json.loads(stdout)
        assert s["proposal"] == str(out) and s["steps"] == 40 and s["trustworthy"]
        fit = s["fit"]
        # the truth: the daemon's simulated rig's secant gain over the step actually applied
        rig = SimRig(load_config(cfg), noise_profile="none")
        vb, dv = s["base_voltage_V"], s["step_V"]
        true_gain = (rig.static_force(vb + dv) - rig.static_force(vb)) / dv
        assert fit["dc_gain_N_per_V"] == pytest.approx(true_gain, rel=0.03)
        for m, f0 in zip(fit["modes"], EQ17_MODES_HZ, strict=True):
            assert m["frequency_Hz"] == pytest.approx(f0, rel=0.03)
        pm = tomllib.loads(out.read_text())["published_model"]
        m = StateSpace(np.array(pm["A"]), np.array(pm["B"]).reshape(-1, 1),
                       np.array(pm["C"]).reshape(1, -1), 1.0 / pm["sample_rate_Hz"])
        # the proposal is referred to the configured input map: adoptable as the design model
        assert m.dc_gain() == pytest.approx(s["gain_referred_to_input_map_N_per_V"], rel=1e-9)
        assert ctl.main(["--endpoint", f"ipc://{cmd_sock}", "status", "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["state"] == "IDLE"  # released
        # usage errors exit 2 without touching the daemon
        assert ctl.main(["--endpoint", f"ipc://{cmd_sock}", "identify", "--step", "-3"]) == 2
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=20)
