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

from pathlib import Path
from typing import Any

import numpy as np

from gripperd.config import Config
from gripperd.grip_summary import format_step, noise_reduction, step_summary
from gripperd.harness import LockstepHarness, ScenarioResult
from gripperd.physics import Actuator
from gripperd.supervisor import State

GRIP_FORCE_N = 10e-6
HOLD_S = 0.5
"""How long the step scenario holds the grip: the steady window (after 30 ms) must hold enough
independent estimation errors (correlation time ~5 ms) for a std good to a few per cent."""


def scenario_step(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    b = LockstepHarness.build(cfg, seed)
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
    return b.finish(summary, text, data)


def scenario_noise(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """Fig 11: the Kalman filter on the gripped ball, static, then across a 10 V step (open
    loop, as the paper's identification experiment)."""
    b = LockstepHarness.build(cfg, seed)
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
    return b.finish(out, text, data)


def scenario_static(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """Fig 4: free actuator (no ball), interferometer on the actuated arm's tip."""
    b = LockstepHarness.build(cfg, seed, ball_present=False, interferometer_target="actuated")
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
    return b.finish(summary, text, b.samples())


def scenario_identify(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """`gripperctl identify` on the simulated rig (repeated 10 V open-loop steps from
    the grip voltage, OE fit), the fitted figures against the rig's true ones."""
    from gripperd.identification_run import format_run
    from gripperd.identification_sim import identify_in_simulation

    run = identify_in_simulation(cfg, seed)
    summary = {"seed": run.bench.rig.seed, **run.summary()}
    text = format_run(run)
    if plot is not None:
        text += "\n  plot           not available for this scenario"
    return run.bench.finish(summary, text, run.bench.samples())


def run_scenario(name: str, cfg: Config, seed: int | None = None,
                 plot: Path | None = None) -> ScenarioResult:
    """Run one of the registered experiments (gripperd.experiments) by name."""
    from gripperd.experiments import BY_NAME

    return BY_NAME[name].load()(cfg, seed, plot)
