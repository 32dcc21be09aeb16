"""Studies beyond the paper, on the simulated rig: `gripperd simulate robustness` and `sweep`.

The paper's LQG has no integral action, so any difference between the plant and its model leaves
a static force error.  The offset-free design (``design.offset_free = "disturbance_observer"``)
adds one integrating state to the Kalman filter, a constant input disturbance d, and subtracts
its estimate in the control law: u = -Kc x - d + Lc r.  The estimator is fed the voltage actually
applied, so d cannot wind up against the voltage limits (the anti-windup is structural).

What d is allowed to do is the whole design (docs/model.md, "Offset-free tracking"): a model
error shows when the force moves, so after each reference change the filter learns d fast and
then with an ever longer memory (gain stages, each a steady-state DARE gain); 60 ms after the
move (``design.disturbance_learn_s``) d is all but frozen, so a slowly drifting sensor offset is
not followed.  While the input moves, d is carried along as a plant-gain error
(``design.disturbance_model = "gain"``).  The filter's measurement variance is the one TARE
measured (``design.noise_adaptive``), and the reference moves along a 1 ms minimum-jerk curve
(no corner for the learning to overshoot at).

The table runs the same 10 µN step (the `step` scenario) for both designs under each mismatch.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from gripperd.bounds import bounds_for, misses, pass_counts
from gripperd.config import Config
from gripperd.harness import ScenarioResult
from gripperd.scenarios import run_scenario

MISMATCHES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("nominal", {}),
    ("plant gain x0.7", {"gain_factor": 0.7}),
    ("plant gain x1.3", {"gain_factor": 1.3}),
    ("ball stiffness x0.5", {"ball_stiffness_factor": 0.5}),
    ("ball stiffness x2", {"ball_stiffness_factor": 2.0}),
    ("sensor offset drift 1 uN/s", {"sensor_offset_drift_N_per_s": 1e-6}),
    ("worst-case noise", {"noise_profile": "worst_case"}),
)

OFFSET_FREE_DESIGN = {"offset_free": "disturbance_observer", "noise_adaptive": True}
OFFSET_FREE_LIMITS = {"force_ramp_N_per_s": 1e-2, "force_profile": "smooth"}  # 10 uN in 1 ms
# F0 matters little with integral action; a shorter settle makes the tare younger at the grip
# (a drifting sensor's offset since the tare is the one error no sensor-based loop can see)
OFFSET_FREE_LOOP = {"settle_s": 0.02}

FIGURES = ("force_error_mean_N", "overshoot_pct", "overshoot_lowpass_pct", "t95_ms",
           "v_dev_peak_V")


def offset_free(cfg: Config) -> Config:
    """The offset-free variant of a configuration (same model, weights and noise)."""
    return cfg.model_copy(update={
        "design": cfg.design.model_copy(update=OFFSET_FREE_DESIGN),
        "limits": cfg.limits.model_copy(update=OFFSET_FREE_LIMITS),
        "loop": cfg.loop.model_copy(update=OFFSET_FREE_LOOP),
    })


def _mismatched(cfg: Config, sim: dict[str, Any]) -> Config:
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update=sim)})


def _progress(study: str, i: int, n: int, case: str, t0: float, done: str) -> None:
    """One line per case on stderr (stdout holds only the result)."""
    print(f"gripperd simulate {study}: {i}/{n} {case}: {done} ({time.monotonic() - t0:.0f} s)",
          file=sys.stderr, flush=True)


def study_robustness(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    designs = {"paper": cfg, "offset_free": offset_free(cfg)}
    rows = []
    ticks = 0
    t0 = time.monotonic()
    for i, (name, sim) in enumerate(MISMATCHES, start=1):
        row: dict[str, Any] = {"case": name}
        for label, base in designs.items():
            s = run_scenario("step", _mismatched(base, sim), seed=seed).summary
            ticks += s["ticks"]
            row[label] = {k: s[k] for k in FIGURES}
        rows.append(row)
        _progress("robustness", i, len(MISMATCHES), name, t0, ", ".join(
            f"{label} {row[label]['force_error_mean_N'] * 1e6:+.3f} uN" for label in designs))
    bounds = bounds_for("robustness")
    for row in rows:
        row["offset_free_misses"] = misses(row["offset_free"], bounds)
        row["offset_free_meets"] = not row["offset_free_misses"]
    counts = pass_counts((r["offset_free"] for r in rows), bounds)
    summary = {"rows": rows, "ticks": ticks, "seed": seed, "offset_free_pass": counts,
               "all_offset_free_met": counts["pass_all"] == counts["n"]}

    def cell(f: dict[str, float]) -> str:
        return (f"{f['force_error_mean_N'] * 1e6:+7.3f} uN {f['overshoot_pct']:4.1f} % "
                f"({f['overshoot_lowpass_pct']:4.1f}) {f['t95_ms']:6.2f} ms "
                f"{f['v_dev_peak_V']:5.2f} V")

    lines = ["gripperd simulate robustness: 10 uN step, steady-state error / overshoot (below"
             " 1 kHz) / t95 / |dV| peak",
             f"  {'case':<27} {'paper design':<42} {'offset-free design':<42} bounds met",
             "  " + "-" * 125]
    for r in rows:
        verdict = "yes" if r["offset_free_meets"] else "NO: " + ", ".join(r["offset_free_misses"])
        lines.append(f"  {r['case']:<27} {cell(r['paper']):<42} {cell(r['offset_free']):<42} "
                     f"{verdict}")
    lines.append(f"  offset-free design meets every bound in {counts['pass_all']} of {counts['n']} "
                 "cases; bounds: " + ", ".join(f"{b.label} {b.text()}" for b in bounds
                                              if b.figure in FIGURES))
    text = "\n".join(lines)
    if plot is not None:
        _plot(rows, plot)
        text += f"\n  plot           {plot}"
    return ScenarioResult(summary, text, samples=np.zeros(0))


def _plot(rows: list[dict[str, Any]], out: Path) -> None:
    from gripperd.plots import plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), sharey=True)
    names = [r["case"] for r in rows]
    y = range(len(rows))
    for ax, (key, scale, label) in zip(axes, (("force_error_mean_N", 1e6, "steady error [µN]"),
                                              ("overshoot_pct", 1.0, "overshoot [%]"),
                                              ("t95_ms", 1.0, "t95 [ms]")), strict=True):
        ax.barh([i + 0.2 for i in y], [r["paper"][key] * scale for r in rows], 0.4,
                label="paper design")
        ax.barh([i - 0.2 for i in y], [r["offset_free"][key] * scale for r in rows], 0.4,
                label="offset-free")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    table = {b.figure: b for b in bounds_for("robustness")}
    err = table["force_error_mean_N"].limit * 1e6
    for ax, lines_at in zip(axes, ((-err, err), (table["overshoot_pct"].limit,),
                                   (table["t95_ms"].limit,)), strict=True):
        for b in lines_at:  # the offset-free design's bounds
            ax.axvline(b, color="k", lw=0.8, ls="--")
    for i, r in enumerate(rows):  # a step that never settles has no bar: say so
        for dy, f in ((0.2, r["paper"]), (-0.2, r["offset_free"])):
            if f["t95_ms"] != f["t95_ms"]:
                axes[2].text(0.3, i + dy, "never within 5 %", va="center", fontsize=7)
    axes[0].set_yticks(list(y), names)
    axes[2].set_xlim(0, 20)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


BALLS_M = (60e-6, 65e-6, 70e-6, 75e-6, 80e-6, 85e-6, 90e-6, 95e-6)


def scheduled(cfg: Config) -> Config:
    """Gain scheduling: approach until contact, grip at that voltage with its own input map."""
    return cfg.model_copy(update={"design": cfg.design.model_copy(update={"schedule": "contact"})})


def study_sweep(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """Balls of 60 to 95 um, so contact at different voltages, each gripped at 10 uN."""
    from gripperd.drivers.sim import SimRig

    rows = []
    t0 = time.monotonic()
    for i, d in enumerate(BALLS_M, start=1):
        row: dict[str, Any] = {"ball_diameter_m": d}
        ball = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"ball_diameter_m": d})})
        row["contact_voltage_V"] = SimRig(ball, noise_profile="none").contact_voltage_V
        for label, c in (("fixed", ball), ("scheduled", scheduled(ball))):
            try:
                s = run_scenario("step", c, seed=seed).summary
                row[label] = {k: s[k] for k in (*FIGURES, "operating_voltage_V", "grip_voltage_V",
                                                "estimate_error_max_N", "noise_reduction_pct")}
            except RuntimeError as exc:  # e.g. the ball squeezed beyond F_max at 60 V
                row[label] = {"failed": str(exc)}
        row["scheduled_misses"] = misses(row["scheduled"])
        row["scheduled_meets"] = not row["scheduled_misses"]
        rows.append(row)
        _progress("sweep", i, len(BALLS_M), f"ball {d * 1e6:.0f} um", t0,
                  "scheduled meets every bound" if row["scheduled_meets"] else
                  "scheduled misses " + ", ".join(row["scheduled_misses"]))
    counts = pass_counts(r["scheduled"] for r in rows)
    summary = {"rows": rows, "seed": seed, "scheduled_pass": counts,
               "all_scheduled_met": counts["pass_all"] == counts["n"]}

    def cell(f: dict[str, Any]) -> str:
        if "failed" in f:
            return f"failed: {f['failed'][:44]}"
        return (f"{f['operating_voltage_V']:5.1f} V {f['force_error_mean_N'] * 1e6:+6.3f} uN "
                f"{f['overshoot_pct']:4.1f} % {f['t95_ms']:6.2f} ms {f['v_dev_peak_V']:5.2f} V")

    lines = ["gripperd simulate sweep: 10 uN on balls of 60-95 um (operating V, mean error,"
             " overshoot, t95, |dV| peak; static dV: the voltage 10 uN needs at rest)",
             f"  {'ball':>6} {'touch':>7}   {'fixed V_in0 = 60 V':<46} {'scheduled':<46}"
             f" {'static dV':>9}  bounds"]
    for r in rows:
        s = r["scheduled"]
        static = (f"{s['grip_voltage_V'] - s['operating_voltage_V']:7.2f} V"
                  if "failed" not in s else f"{'-':>9}")
        verdict = "yes" if r["scheduled_meets"] else "NO: " + ", ".join(r["scheduled_misses"])
        lines.append(f"  {r['ball_diameter_m'] * 1e6:4.0f}um {r['contact_voltage_V']:6.1f}V   "
                     f"{cell(r['fixed']):<46} {cell(s):<46} {static}  {verdict}")
    if any("|dV|" in m for r in rows for m in r["scheduled_misses"]):
        lines.append("  |dV| <= 10 V is the paper's figure at 60 V: a ball touched at a lower"
                     " voltage needs more volts for the same force (F ~ V^2), at rest as well as"
                     " at the peak")
    lines.append(f"  scheduled design meets every bound on {counts['pass_all']} of {counts['n']}"
                 " balls")
    return ScenarioResult(summary, "\n".join(lines), samples=np.zeros(0))

