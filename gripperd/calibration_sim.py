"""The S_n calibration on the simulated rig (`gripperd simulate calibrate`): the procedure of
gripperd/calibration.py through the lockstep harness, on the truth plant whose sensitivity is
off, with the true value beside the calibrated one and the 10 uN check before and after.

The truth plant (drivers/truth.py) states its true sensitivity against the configured one:
S_true = S_n (1 + sim.truth.sensitivity_error).  Adopting a calibrated S_n in simulation must
not change the plant, so ``adopt`` re-expresses the error against the new S_n:
e' = S_true / S_cal - 1.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from gripperd.calibration import (
    Calibration,
    CalibrationError,
    Plan,
    format_calibration,
    proposal_toml,
    run_calibration,
)
from gripperd.config import Config, merge_tables
from gripperd.drivers.sim import SimRig
from gripperd.drivers.sios import AbsentInterferometer
from gripperd.engine import LoopEngine, Recorder
from gripperd.harness import LockstepHarness, ScenarioResult
from gripperd.identification_run import ExperimentError
from gripperd.identification_sim import SimDriver
from gripperd.supervisor import State

CHECK_FORCE_N = 10e-6
CHECK_HOLD_S = 0.5
CHECK_WINDOW_S = (0.15, 0.5)
"""The check's steady window after GRIP: past the offset-free design's learning (60 ms after
the move) and its slow stage; averaged over 350 ms (17.5 mains periods)."""
ERROR_SEED = 0xCA1
"""Mixed into the seed for the drawn sensitivity error (independent of the noise streams)."""


def true_sensitivity(rig: SimRig) -> float:
    """The plant's own N per V of Vout (the design-model plant's is the configured S_n)."""
    return float(getattr(rig, "true_sensitivity_N_per_V", rig.cfg.sensing.sensitivity_N_per_V))


def truth_config(cfg: Config, seed: int | None) -> Config:
    """``cfg`` on the truth plant with a sensitivity error: the configured one
    (``sim.truth.sensitivity_error``) if it is not zero; otherwise one drawn from the seed,
    uniform within +-``sim.montecarlo.sensitivity_error_spread`` (a gripper whose S_n is off
    by an amount nobody knows)."""
    if cfg.sim.plant == "truth" and cfg.sim.truth.sensitivity_error != 0.0:
        return cfg
    seed = cfg.sim.seed if seed is None else seed
    spread = cfg.sim.montecarlo.sensitivity_error_spread
    return with_sensitivity_error(
        cfg, float(np.random.default_rng([seed, ERROR_SEED]).uniform(-spread, spread)))


def with_sensitivity_error(cfg: Config, error: float) -> Config:
    """``cfg`` on the truth plant with S_true = S_n (1 + error)."""
    truth = cfg.sim.truth.model_copy(update={"sensitivity_error": error})
    return cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"plant": "truth",
                                                                    "truth": truth})})


def adopt(cfg: Config, proposal: str) -> Config:
    """``cfg`` with the proposal's tables merged over it (as an ``extends`` chain would) and
    the simulated plant kept as it was."""
    data = merge_tables(cfg.model_dump(mode="json"), tomllib.loads(proposal))
    new = Config.model_validate({**data, "source_text": cfg.source_text})
    if cfg.sim.plant != "truth":
        return new
    s_true = cfg.sensing.sensitivity_N_per_V * (1.0 + cfg.sim.truth.sensitivity_error)
    e = s_true / new.sensing.sensitivity_N_per_V - 1.0
    truth = new.sim.truth.model_copy(update={"sensitivity_error": e})
    return new.model_copy(update={"sim": new.sim.model_copy(update={"truth": truth})})


def _harness(cfg: Config, seed: int | None, interferometer: bool) -> LockstepHarness:
    if interferometer:
        return LockstepHarness.build(cfg, seed)
    rig = SimRig(cfg, seed=seed)
    hal = dataclasses.replace(rig.as_rig(), interferometer=AbsentInterferometer())
    rec = Recorder()
    return LockstepHarness(cfg, rig, LoopEngine(cfg, hal, sink=rec), rec)


def calibrate_in_simulation(cfg: Config, seed: int | None = None, plan: Plan | None = None,
                            interferometer: bool = True, when: str | None = None
                            ) -> tuple[Calibration, LockstepHarness]:
    """The procedure on the simulated rig (``interferometer=False``: an absent one, nan);
    ``truth`` holds the plant's true sensitivity."""
    b = _harness(cfg, seed, interferometer)
    b.run(b.seconds(0.002))
    src = (f"simulation (seed {b.rig.seed}, {cfg.sim.plant} plant, noise {b.rig.noise_profile})")
    try:
        c = run_calibration(SimDriver(b), cfg, plan or Plan(), source=src, when=when)
    except ExperimentError as exc:
        raise CalibrationError(str(exc)) from None
    c.truth = {"sensitivity_N_per_V": true_sensitivity(b.rig),
               "sensitivity_error": cfg.sim.truth.sensitivity_error
               if cfg.sim.plant == "truth" else 0.0}
    return c, b


def check_grip(cfg: Config, seed: int | None, force_N: float = CHECK_FORCE_N) -> dict[str, Any]:
    """A ``force_N`` grip with the offset-free design (it holds the *sensed* force at the
    reference, so the sensor's calibration is what the true force is off by): the mean
    interferometer and measured force over the steady window."""
    from gripperd.studies import offset_free

    b = LockstepHarness.build(offset_free(cfg), seed)
    sup = b.engine.sup
    sup.cmd_tare()
    b.run_until(lambda: sup.state == State.IDLE and sup.tared, 1.0, "tare")
    sup.cmd_grip(force_N)
    b.run_until(lambda: sup.state == State.GRIP, 1.0, "GRIP")
    start = b.engine.ticks
    b.run(b.seconds(CHECK_HOLD_S))
    data = b.samples()
    lo, hi = (start + b.seconds(t) for t in CHECK_WINDOW_S)
    w = data[(data["seq"] >= lo) & (data["seq"] < hi)]
    if w.size == 0 or np.any(w["state"] != State.GRIP):
        raise RuntimeError("simulation: the check grip left GRIP")
    return {"reference_N": force_N, "force_ifm_N": float(np.mean(w["force_ifm_N"])),
            "force_meas_N": float(np.mean(w["force_meas_N"])),
            "sensitivity_N_per_V": cfg.sensing.sensitivity_N_per_V}


def simulate_calibrate(cfg: Config, seed: int | None, plot: Path | None) -> ScenarioResult:
    """`gripperd simulate calibrate`: calibrate S_n on a truth plant whose sensitivity is off,
    then the 10 uN grip read on the interferometer, with the configured and the calibrated
    S_n."""
    cfg = truth_config(cfg, seed)
    c, b = calibrate_in_simulation(cfg, seed)
    adopted = adopt(cfg, proposal_toml(c, cfg))
    c.truth["check"] = {"before": check_grip(cfg, seed), "after": check_grip(adopted, seed)}
    s, t = c.sensitivity_N_per_V, c.truth["sensitivity_N_per_V"]
    summary = c.summary()
    summary.update(seed=b.rig.seed, calibrated_error_pct=100.0 * (s / t - 1.0),
                   error_in_regression_se=abs(s - t) / c.fit.sensitivity_se_N_per_V,
                   within_half_pct=bool(abs(s / t - 1.0) <= 0.005))
    text = format_calibration(c)
    return b.finish(summary, text, b.samples())


def error_pct(c: Calibration) -> float:
    """Calibrated against true S_n, % (simulation only)."""
    if c.truth is None:
        return math.nan
    return 100.0 * (c.sensitivity_N_per_V / c.truth["sensitivity_N_per_V"] - 1.0)
