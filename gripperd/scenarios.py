"""`gripperd simulate`: the paper's experiments through the loop engine, lockstep with the
simulated rig.

- ``step``   tare, approach to V_in0, contact, a 10 uN grip, hold, release (Figs 14/15)
- ``noise``  raw against Kalman-filtered force, static and after a 10 V step (Fig 11)
- ``static`` actuated-arm tip displacement against voltage, 0-200 V, 40 points (Fig 4)
- ``identify`` in-situ identification (repeated open-loop steps, output-error fit)

(``gripperd/studies.py`` adds ``robustness`` and ``sweep``, beyond the paper.)

Every figure is computed from the telemetry the engine recorded, the same columns a bench
recording has (the interferometer force stands for the true force).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.sim import SimRig
from gripperd.actuation import InputMap
from gripperd.config import Config
from gripperd.design import Design, estimator_covariances
from gripperd.engine import LoopEngine, Recorder
from gripperd.metrics import lowpass_force, noise_reduction, overshoot_pct, step_figures
from gripperd.physics import Actuator
from gripperd.supervisor import State

GRIP_FORCE_N = 10e-6
HOLD_S = 0.5
"""How long the step scenario holds the grip: the steady window (after 30 ms) must hold enough
independent estimation errors (correlation time ~5 ms) for a std good to a few per cent."""


@dataclass
class ScenarioResult:
    summary: dict[str, Any]
    text: str
    samples: np.ndarray = field(repr=False)


@dataclass
class Bench:
    """A rig, the engine on it and the recorder of its telemetry."""

    cfg: Config
    rig: SimRig
    engine: LoopEngine
    rec: Recorder
    engine_s: float = 0.0

    @classmethod
    def build(cls, cfg: Config, seed: int | None, **rig_kw: Any) -> Bench:
        rig = SimRig(cfg, seed=seed, **rig_kw)
        rec = Recorder()
        return cls(cfg, rig, LoopEngine(cfg, rig.as_rig(), sink=rec), rec)

    def seconds(self, s: float) -> int:
        return int(round(s * self.cfg.loop.rate_Hz))

    def run(self, ticks: int, until: Callable[[], bool] | None = None) -> None:
        """Run the engine, accumulating the time spent in it (the speed figure)."""
        t0 = time.perf_counter()
        self.engine.run(ticks, until=until)
        self.engine_s += time.perf_counter() - t0

    def run_until(self, cond: Callable[[], bool], limit_s: float, what: str) -> None:
        self.run(self.seconds(limit_s), until=cond)
        if not cond():
            raise RuntimeError(f"simulation: {what} not reached within {limit_s:g} s "
                               f"(state {State(self.engine.sup.state).name})")

    def samples(self) -> np.ndarray:
        self.engine.flush()
        return self.rec.samples()


def scenario_step(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    b = Bench.build(cfg, seed)
    sup = b.engine.sup
    b.run(b.seconds(0.002))
    sup.cmd_tare()
    b.run_until(lambda: sup.state == State.IDLE and sup.tared, 1.0, "tare")
    sup.cmd_grip(GRIP_FORCE_N)
    b.run_until(lambda: sup.state == State.GRIP, 1.0, "GRIP")
    b.run(b.seconds(HOLD_S))
    sup.cmd_release()
    b.run_until(lambda: sup.state == State.IDLE, 1.0, "release")
    b.run(b.seconds(0.005))
    data = b.samples()
    summary = step_summary(cfg, b.engine.design, b.engine.sup.input_map, data)
    summary.update(seed=b.rig.seed, noise_profile=b.rig.noise_profile)
    text = format_step(summary)
    if plot is not None:
        from gripperd.plots import plot_grip

        plot_grip(data, plot, title="gripperd simulate step: 10 uN grip on the simulated rig",
                  operating_voltage_V=cfg.design.operating_voltage_V)
        text += f"\n  plot           {plot}"
    return _finish(b, summary, text, data)


def _finish(b: Bench, summary: dict[str, Any], text: str, data: np.ndarray) -> ScenarioResult:
    """Add the engine's speed: ticks run, time inside the engine, ticks per second."""
    ticks = b.engine.ticks
    rate = ticks / b.engine_s if b.engine_s > 0 else float("nan")
    summary.update(ticks=ticks, engine_s=b.engine_s, ticks_per_s=rate,
                   real_time_factor=rate / b.cfg.loop.rate_Hz)
    text += (f"\n  engine         {ticks} ticks ({ticks / b.cfg.loop.rate_Hz:.3f} s of rig time)"
             f" in {b.engine_s:.3f} s: {rate:,.0f} ticks/s ({rate / b.cfg.loop.rate_Hz:.1f}x"
             " real time)")
    return ScenarioResult(summary, text, data)


def expected_std_at(d: Design, imap: InputMap, volts: float) -> float:
    """The running filter's predicted estimate-error std when the plant sits at ``volts``.

    The input noise is a voltage noise; in the model's input coordinate it is worth
    du/dV = imap.slope(V) times more (the electrostatic force grows ~V), so the process noise
    at the grip voltage is larger than at V_in0, where the design's optimum is computed.
    """
    _, post = estimator_covariances(d.model.A, d.Cy, d.M, d.Qw * imap.slope(volts) ** 2, d.Rv)
    return float(np.sqrt((d.model.C @ post @ d.model.C.T).item()))


def step_summary(cfg: Config, d: Design, imap: InputMap, data: np.ndarray) -> dict[str, Any]:
    """SPEC's closed-loop table, measured on a recording of one grip."""
    kalman_optimum_std_N = d.estimate_error_std_N
    grip = np.flatnonzero(data["state"] == State.GRIP)
    if grip.size == 0:
        raise RuntimeError("the recording has no GRIP phase")
    g = data[grip[0]:grip[-1] + 1]
    t = g["t_s"] - g["t_s"][0]
    f0 = float(g["reference_N"][0])
    target = float(g["reference_N"][-1])
    f_true = g["force_ifm_N"]
    # the voltage excursion from the operating point (V_in0, or the scheduled contact voltage)
    fig = step_figures(t, f_true, f0, target, g["voltage_cmd_V"] - g["voltage_cmd_V"][0])
    # the same peak without the arms' ~1.8 kHz ringing (the amplifier's noise excites it in any
    # design): the controller's own overshoot
    lowpass = overshoot_pct(lowpass_force(f_true, cfg.loop.rate_Hz), f0, target)
    steady = g[t >= 0.03]
    err_true = steady["force_ifm_N"] - steady["reference_N"]
    est_err = steady["force_est_N"] - steady["force_ifm_N"]
    meas_err = steady["force_meas_N"] - steady["force_ifm_N"]
    reduction = noise_reduction(est_err, meas_err)
    meas_std = float(np.std(meas_err))
    optimum = 1.0 - kalman_optimum_std_N / meas_std
    v_grip = float(np.mean(steady["voltage_cmd_V"]))
    at_grip = expected_std_at(d, imap, v_grip)
    return {
        "reference_N": target,
        "operating_voltage_V": float(g["voltage_cmd_V"][0]),
        "contact_force_N": f0,
        **fig.as_dict(),
        "overshoot_lowpass_pct": lowpass,
        "force_error_mean_N": float(np.mean(err_true)),
        "estimate_error_max_N": float(np.max(np.abs(est_err))),
        "estimate_error_mean_N": float(np.mean(est_err)),
        "estimate_error_std_N": float(np.std(est_err)),
        "measurement_error_std_N": float(np.std(meas_err)),
        "kalman_optimum_std_N": kalman_optimum_std_N,
        "noise_reduction_pct": 100.0 * reduction,
        "noise_reduction_optimum_pct": 100.0 * optimum,
        "grip_voltage_V": v_grip,
        "expected_std_at_grip_N": at_grip,
        "noise_reduction_expected_at_grip_pct": 100.0 * (1.0 - at_grip / meas_std),
        "steady_window_s": float(t[-1] - 0.03),
    }


def format_step(s: dict[str, Any]) -> str:
    def row(name: str, value: str, bound: str) -> str:
        return f"  {name:<14} {value:<18} {bound}"

    return "\n".join([
        f"gripperd simulate step  (seed {s['seed']}, noise {s['noise_profile']})",
        row("reference", f"{s['reference_N'] * 1e6:.2f} uN", f"(contact force F0 "
            f"{s['contact_force_N'] * 1e6:+.3f} uN)"),
        row("t95", f"{s['t95_ms']:.2f} ms", "bound <= 6 ms"),
        row("overshoot", f"{s['overshoot_pct']:.2f} %",
            f"bound <= 2 % ({s['overshoot_lowpass_pct']:.2f} % below 1 kHz)"),
        row("|dV| peak", f"{s['v_dev_peak_V']:.2f} V", "bound <= 10 V"),
        row("mean error", f"{s['force_error_mean_N'] * 1e6:+.4f} uN", "bound |.| <= 0.1 uN"),
        row("est. max err", f"{s['estimate_error_max_N'] * 1e6:.4f} uN", "bound <= 0.15 uN"),
        row("est. std err", f"{s['estimate_error_std_N'] * 1e6:.4f} uN",
            f"Kalman optimum {s['kalman_optimum_std_N'] * 1e6:.4f} uN"),
        row("noise reduct.", f"{s['noise_reduction_pct']:.1f} %",
            f"bound >= 90 %, optimum {s['noise_reduction_optimum_pct']:.1f} % at V_in0,"
            f" {s['noise_reduction_expected_at_grip_pct']:.1f} % expected at"
            f" {s['grip_voltage_V']:.1f} V"),
    ])


def scenario_noise(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """Fig 11: the Kalman filter on the gripped ball, static, then across a 10 V step (open
    loop, as the paper's identification experiment)."""
    b = Bench.build(cfg, seed)
    sup = b.engine.sup
    sup.cmd_tare()
    b.run_until(lambda: sup.tared and sup.state == State.IDLE, 1.0, "tare")
    sup.cmd_grip(GRIP_FORCE_N)
    b.run_until(lambda: sup.state == State.GRIP, 1.0, "GRIP")
    sup.cmd_hold_voltage(0.0)
    b.run(b.seconds(0.05))
    t_step = b.engine.ticks
    sup.cmd_hold_voltage(10.0)
    b.run(b.seconds(0.05))
    sup.cmd_release()
    b.run_until(lambda: sup.state == State.IDLE, 1.0, "release")
    data = b.samples()
    grip = data[data["state"] == State.GRIP]
    k = grip["seq"]
    static = grip[(k >= t_step - b.seconds(0.04)) & (k < t_step)]
    dynamic = grip[(k >= t_step) & (k < t_step + b.seconds(0.01))]
    settled = grip[k >= t_step + b.seconds(0.02)]
    out: dict[str, Any] = {"seed": b.rig.seed, "noise_profile": b.rig.noise_profile,
                           "kalman_optimum_std_N": b.engine.design.estimate_error_std_N}
    for name, w in (("static", static), ("dynamic", dynamic), ("after_step", settled)):
        est = w["force_est_N"] - w["force_ifm_N"]
        raw = w["force_meas_N"] - w["force_ifm_N"]
        out[name] = {
            "raw_std_N": float(np.std(raw)),
            "raw_peak_to_peak_N": float(np.ptp(raw)),
            "filtered_std_N": float(np.std(est)),
            "filtered_peak_to_peak_N": float(np.ptp(est)),
            "filtered_max_abs_error_N": float(np.max(np.abs(est))),
            "noise_reduction_pct": 100.0 * noise_reduction(est, raw),
        }
    step_size = float(np.mean(settled["force_ifm_N"]) - np.mean(static["force_ifm_N"]))
    out["step_force_N"] = step_size
    lines = [f"gripperd simulate noise  (seed {out['seed']}, noise {out['noise_profile']})",
             f"  10 V step around {cfg.design.operating_voltage_V:g} V gives"
             f" {step_size * 1e6:.2f} uN (paper: 11 uN)"]
    for name in ("static", "dynamic", "after_step"):
        w = out[name]
        lines.append(f"  {name:<11} raw {w['raw_std_N'] * 1e6:.3f} uN rms"
                     f" ({w['raw_peak_to_peak_N'] * 1e6:.2f} p-p), filtered"
                     f" {w['filtered_std_N'] * 1e6:.4f} uN rms, max |err|"
                     f" {w['filtered_max_abs_error_N'] * 1e6:.3f} uN:"
                     f" {w['noise_reduction_pct']:.1f} % reduction")
    text = "\n".join(lines)
    if plot is not None:
        from gripperd.plots import plot_noise

        plot_noise(data, t_step, plot)
        text += f"\n  plot           {plot}"
    return _finish(b, out, text, data)


def scenario_static(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """Fig 4: free actuator (no ball), interferometer on the actuated arm's tip."""
    b = Bench.build(cfg, seed, ball_present=False, interferometer_target="actuated")
    sup = b.engine.sup
    act = Actuator(cfg.actuator)
    volts = np.linspace(0.0, cfg.limits.voltage_max_V, 40)
    measured = np.empty_like(volts)
    read = b.rig.interferometer.read_displacement
    for i, v in enumerate(volts):
        sup.cmd_move(float(v))
        b.run_until(lambda v=v: sup.v_cmd == v, 1.0, f"{v:.1f} V")
        b.run(b.seconds(0.06))  # settle: > 20 time constants of the free mode (2.8 ms)
        samples = []
        for _ in range(100):  # one interferometer sample per tick
            b.run(1)
            samples.append(read())
        measured[i] = float(np.mean(samples))
    sup.cmd_release()
    b.run_until(lambda: sup.state == State.IDLE, 1.0, "release")
    model = act.tip_displacement(volts)
    linear = act.linear_tip_displacement(volts)
    denom = np.maximum(np.abs(model), 1e-9)
    rel = np.abs(measured - model) / denom
    points = [{"voltage_V": float(v), "measured_m": float(m), "nonlinear_m": float(n),
               "linear_m": float(lin)} for v, m, n, lin in zip(volts, measured, model, linear,
                                                              strict=True)]
    summary = {"seed": b.rig.seed, "u_of_v": cfg.actuator.u_of_v,
               "points": points, "max_rel_error_vs_model": float(np.max(rel[1:])),
               "max_abs_error_m": float(np.max(np.abs(measured - model)))}
    lines = [f"gripperd simulate static  (u(V): {cfg.actuator.u_of_v})",
             "      V   measured um   nonlinear um   linear um"]
    lines += [f"  {p['voltage_V']:6.1f}   {p['measured_m'] * 1e6:10.3f}   "
              f"{p['nonlinear_m'] * 1e6:11.3f}   {p['linear_m'] * 1e6:9.3f}" for p in points]
    lines.append(f"  max relative error against the model: {summary['max_rel_error_vs_model']:.2e}")
    text = "\n".join(lines)
    if plot is not None:
        from gripperd.plots import plot_static

        plot_static(volts, measured, model, linear,
                    act.tip_displacement(volts, "polynomial"), plot)
        text += f"\n  plot           {plot}"
    return _finish(b, summary, text, b.samples())


def scenario_identify(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """Issue 9: `gripperctl identify` on the simulated rig (repeated 10 V open-loop steps from
    the grip voltage, OE fit), the fitted figures against the rig's true ones."""
    from gripperd.identification_run import format_run, identify_in_simulation

    run = identify_in_simulation(cfg, seed)
    summary = {"seed": run.bench.rig.seed, **run.summary()}
    text = format_run(run)
    if plot is not None:
        text += "\n  plot           not available for this scenario"
    return _finish(run.bench, summary, text, run.bench.samples())


SCENARIOS: dict[str, Callable[[Config, int | None, Path | None], ScenarioResult]] = {
    "step": scenario_step,
    "noise": scenario_noise,
    "static": scenario_static,
    "identify": scenario_identify,
}


def run_scenario(name: str, cfg: Config, seed: int | None = None,
                 plot: Path | None = None) -> ScenarioResult:
    """Run one of SCENARIOS."""
    return SCENARIOS[name](cfg, seed, plot)
