"""The in-situ identification experiment, one procedure for the simulator and for the daemon.

The sequence (``run_experiment``), timed by telemetry sample counts, never by sleeps:

1. ``grip`` (tares first if never tared) and wait for GRIP; let the closed loop settle
   (``SETTLE_S``) and average the commanded voltage over ``AVERAGE_S``: the grip voltage V_g
   (~68.5 V for 10 uN on the simulated rig).
2. ``hold_voltage`` dv = V_g - V_in0 (the supervisor holds V_in0 + dv, open loop, the estimator
   running): the base level, held ``hold_s`` so that the switch's small transient dies out.
3. ``repeats`` times: ``hold_voltage`` dv + step for ``hold_s``, then dv for ``hold_s``.  Each
   hold is counted from the first sample that shows its level in the telemetry.
4. ``setpoint`` (closed loop again, bumpless: the estimator kept running), settle, ``release``.

The record handed to ``gripperd.identify.identify`` runs from ``LEAD_S`` before the first step
to the end of the last down-step hold: u = voltage_cmd_V - (V_in0 + dv), y = force_meas_N.  The
input is what the telemetry says was commanded, so a hold that lasted longer than planned (the
daemon polls commands every few ticks; the client sees blocks late) costs nothing.

The steps go *up* from the grip voltage, so the jaw stays above the contact voltage (V_in0 = 60 V
on the simulated rig: below it the ball is released).  The open-loop response overshoots ~90 %
(eq 17's two lightly damped modes), so a down step of dF takes the force ~0.9 dF below the grip
force for a moment: with a 10 V step at 10 uN the model predicts a dip below 0 N.  The simulated
rig stays in (linear) contact while its voltage is above the contact voltage; a real jaw would
let go of the ball.  The run reports that minimum (``min_force_N``, from the fitted noise-free
response) and warns when it is below 0; on the bench use a smaller step (5 V keeps ~4 uN).

On any failure or interrupt after the first ``hold_voltage``, the procedure sends ``setpoint``
(back to closed loop) before it raises.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from gripperd.actuation import InputMap
from gripperd.config import Config
from gripperd.identify import IdentificationResult, failed_checks, identify, known_chain
from gripperd.supervisor import State

DEFAULT_STEP_V = 5.0
"""The identification step, on the bench and in the simulator alike: the paper's 10 V would let
go of the ball (its open-loop down-step overshoots below zero force at 10 uN); 5 V keeps ~4 uN."""
DEFAULT_REPEATS = 20
"""Up/down step pairs: 20 of 5 V give standard errors of ~0.2 % (mode 1's frequency), ~6 %
(its damping ratio) and 0.1 % (DC gain) on the simulated rig."""
DEFAULT_HOLD_S = 0.04
"""Each level's hold: 7.7 time constants of the slower-decaying mode (5.2 ms)."""
DEFAULT_GRIP_N = 10e-6
SETTLE_S = 0.03
"""Closed loop settle after GRIP and after the experiment (the 95 % time is ~3.5 ms)."""
AVERAGE_S = 0.02
"""Closed-loop window averaged for the grip voltage."""
LEAD_S = 0.005
"""Samples at rest at the base level kept before the first step (they pin the offset)."""
GRIP_LIMIT_S = 2.0
"""Loop time allowed for tare + approach + settle."""
LEVEL_LIMIT_S = 0.5
"""Loop time allowed for a held level to show in the telemetry."""
RELEASE_LIMIT_S = 1.0


class ExperimentError(RuntimeError):
    """The experiment could not be carried out (refused command, left GRIP, lost samples...)."""


def _first_hit(rows: np.ndarray, cond: Callable[[np.ndarray], np.ndarray], after_seq: int,
               what: str) -> int | None:
    """seq of the first row after ``after_seq`` meeting ``cond``; ExperimentError when the
    rows show the supervisor latched (ESTOP/FAULT) instead."""
    hit = np.flatnonzero(cond(rows) & (rows["seq"] > after_seq))
    if hit.size:
        return int(rows["seq"][hit[0]])
    if np.any((rows["state"] == State.ESTOP) | (rows["state"] == State.FAULT)):
        raise ExperimentError(f"{State(int(rows['state'][-1])).name} while waiting for {what}")
    return None


@dataclass(frozen=True)
class Plan:
    step_V: float = DEFAULT_STEP_V
    repeats: int = DEFAULT_REPEATS
    hold_s: float = DEFAULT_HOLD_S
    grip_N: float = DEFAULT_GRIP_N
    release: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_V) and self.step_V > 0):
            raise ValueError(f"the step must be a positive number of volts, not {self.step_V!r}")
        if not (isinstance(self.repeats, int) and self.repeats >= 1):
            raise ValueError(f"repeats must be a whole number >= 1, not {self.repeats!r}")
        if not (math.isfinite(self.hold_s) and self.hold_s > 0):
            raise ValueError(f"the hold must be a positive number of seconds, not {self.hold_s!r}")


@dataclass
class Experiment:
    """The record of one experiment and where it was taken."""

    dv_V: np.ndarray = field(repr=False)
    """Commanded voltage minus the base level, V."""
    force_N: np.ndarray = field(repr=False)
    """Measured force (force_meas_N), N."""
    force_ifm_N: np.ndarray = field(repr=False)
    """Interferometer force (NaN where absent), N."""
    first_seq: int
    operating_voltage_V: float
    grip_voltage_V: float
    """Mean closed-loop voltage before the experiment."""
    base_voltage_V: float
    """V_in0 + dv: the lower level held."""
    step_V: float
    steps: int
    """Voltage changes in the record (2 per repeat)."""
    rate_Hz: float
    tick: np.ndarray | None = field(default=None, repr=False)
    """The loop's tick index of each sample (t_s x rate): where the loop skipped deadlines it
    jumps (the plant ran on under the held voltage)."""

    @property
    def skipped_ticks(self) -> int:
        """Ticks of the record's span that the loop skipped (no sample)."""
        if self.tick is None or self.tick.size == 0:
            return 0
        return int(self.tick[-1] - self.tick[0] + 1 - self.tick.size)

    @property
    def skips(self) -> tuple[int, int]:
        """(jumps of the tick index, the largest jump in ticks; 1 = none skipped)."""
        if self.tick is None or self.tick.size < 2:
            return 0, 1
        d = np.diff(self.tick)
        return int(np.count_nonzero(d > 1)), int(d.max())


@dataclass
class IdentificationRun:
    """An identification: the experiment, the fit, and (in simulation) the true values."""

    result: IdentificationResult
    experiment: Experiment
    cfg: Config = field(repr=False)
    source: str
    """``simulation (seed N)`` or the daemon's endpoint."""
    truth: dict[str, Any] | None = None
    bench: Any = field(default=None, repr=False)
    """The simulation's LockstepHarness (None against a daemon)."""

    @property
    def min_force_N(self) -> float:
        """The smallest force of the fitted noise-free response over the record."""
        return float(np.min(self.result.fitted_N))

    @property
    def gain_referred_to_input_map_N_per_V(self) -> float:
        """The fitted DC gain per unit of the design model's input u (the configured input map's
        equivalent of the voltages applied): the gain the design model needs with that map."""
        e = self.experiment
        imap = InputMap(self.cfg)
        du = imap.equivalent(e.base_voltage_V + e.step_V) - imap.equivalent(e.base_voltage_V)
        return self.result.dc_gain_N_per_V * e.step_V / du

    advisories: list[str] = field(default_factory=list)
    """Warnings from before the experiment (the simulator's release check)."""

    def failures(self) -> list[str]:
        """The fit's quality checks that fail (``gripperd.identify.failed_checks``): a
        non-empty list means the fit must not be used."""
        return failed_checks(self.result)

    def warnings(self) -> list[str]:
        out = list(self.advisories) + list(self.result.notes)
        e = self.experiment
        if e.skipped_ticks:
            jumps, worst = e.skips
            out.append(f"the loop skipped {e.skipped_ticks} deadlines in the record ({jumps} jumps "
                       f"of t_s, up to {worst} periods): the fit ran on the true tick grid")
        if self.min_force_N < 0.0:
            out.append(f"the fitted response dips to {self.min_force_N * 1e6:.2f} uN after a down"
                       " step: a real jaw would let go of the ball (use a smaller step or a "
                       "larger grip force)")
        return out

    def summary(self) -> dict[str, Any]:
        e, r = self.experiment, self.result
        out: dict[str, Any] = {
            "source": self.source,
            "operating_voltage_V": e.operating_voltage_V,
            "grip_voltage_V": e.grip_voltage_V,
            "base_voltage_V": e.base_voltage_V,
            "step_V": e.step_V,
            "steps": e.steps,
            "samples": r.samples,
            "min_force_N": self.min_force_N,
            "gain_referred_to_input_map_N_per_V": self.gain_referred_to_input_map_N_per_V,
            "input_linearisation": self.cfg.design.input_linearisation,
            "fit": r.summary(),
            "skipped_ticks": e.skipped_ticks,
            "skip_jumps": e.skips[0],
            "largest_skip_ticks": e.skips[1],
            "failed_checks": self.failures(),
            "trustworthy": not self.failures(),
            "warnings": self.warnings(),
        }
        if self.truth is not None:
            out["truth"] = self.truth
            out["errors"] = errors(r, self.truth)
        return out

    def context(self) -> dict[str, str]:
        """``key = value`` lines for the proposal's comments."""
        e = self.experiment
        ctx = {
            "source": self.source,
            "experiment": f"{e.steps // 2} x ({e.step_V:g} V up, back) from {e.base_voltage_V:.3f}"
                          f" V (grip voltage {e.grip_voltage_V:.3f} V, V_in0 "
                          f"{e.operating_voltage_V:g} V), holds of {self._hold_ms():.0f} ms",
            "input_map": f"{self.cfg.design.input_linearisation}: the fit referred to it has "
                         f"DC gain {self.gain_referred_to_input_map_N_per_V * 1e6:.4f} uN/V",
        }
        if self.cfg.design.input_linearisation != "none":
            factor = self.gain_referred_to_input_map_N_per_V / self.result.dc_gain_N_per_V
            ctx["caution"] = (
                "the model below is in volts at the operating point; the configured input map "
                "already models the static nonlinearity from V_in0, so for the design model "
                f"scale C by {factor:.5f}")
        return ctx

    @property
    def input_scale(self) -> float:
        """The factor on C that refers the fitted model (volts at the operating point) to the
        configured input map (1 without one): the model the design then uses."""
        if self.cfg.design.input_linearisation == "none":
            return 1.0
        return self.gain_referred_to_input_map_N_per_V / self.result.dc_gain_N_per_V

    def proposal(self) -> str:
        """The ``[published_model]`` proposal, referred to the configured input map, so that it
        can be adopted as the design model as it is (``gripperd design --model``, an
        ``extends`` chain, ``gripperctl retune``)."""
        from gripperd.identify import proposal_toml

        ctx = self.context()
        ctx.pop("caution", None)
        return proposal_toml(self.result, self.cfg, ctx, input_scale=self.input_scale)

    def _hold_ms(self) -> float:
        e = self.experiment
        return 1e3 * e.dv_V.size / max(1, e.steps) / e.rate_Hz


def errors(r: IdentificationResult, truth: dict[str, Any]) -> dict[str, Any]:
    """Relative errors (%) of the fit against the true values."""
    gain = 100.0 * (r.dc_gain_N_per_V / truth["dc_gain_N_per_V"] - 1.0)
    modes = [{"frequency_pct": 100.0 * (m.frequency_Hz / t[0] - 1.0),
              "damping_pct": 100.0 * (m.damping / t[1] - 1.0)}
             for m, t in zip(r.modes, truth["modes"], strict=False)]
    return {"dc_gain_pct": gain, "modes": modes}


# ----------------------------------------------------------------------------- the procedure


class Driver(Protocol):
    """What the procedure needs from a rig: commands, and the telemetry they produce."""

    rate_Hz: float

    def send(self, cmd: str, **args: float) -> None:
        """Carry out one command (raise ExperimentError if refused)."""

    def last_seq(self) -> int:
        """The seq of the latest sample received (-1 before any)."""

    def wait_for(self, cond: Callable[[np.ndarray], np.ndarray], after_seq: int,
                 limit_ticks: int, what: str) -> int:
        """Advance until a sample with seq > after_seq satisfies ``cond`` (vectorised over the
        rows); its seq.  ExperimentError after ``limit_ticks`` more samples without one."""

    def wait_seq(self, seq: int) -> None:
        """Advance until the sample ``seq`` has been received."""

    def window(self, first: int, last: int) -> np.ndarray:
        """The samples first..last (inclusive), contiguous; ExperimentError if some are lost."""


def _level(v: float) -> Callable[[np.ndarray], np.ndarray]:
    def cond(rows: np.ndarray) -> np.ndarray:
        return (rows["state"] == State.GRIP) & (np.abs(rows["voltage_cmd_V"] - v) <= 1e-6)

    return cond


def _grip(rows: np.ndarray) -> np.ndarray:
    return rows["state"] == State.GRIP


def run_experiment(d: Driver, plan: Plan, v0: float, dv_bound: float) -> Experiment:
    """The sequence of the module docstring on driver ``d``; V_in0 = ``v0``, |dv| <= dv_bound."""
    rate = d.rate_Hz
    hold = max(1, round(plan.hold_s * rate))
    settle, avg, lead = (max(1, round(s * rate)) for s in (SETTLE_S, AVERAGE_S, LEAD_S))
    lead = min(lead, hold)
    now = d.last_seq()
    d.send("grip", force_N=plan.grip_N)
    at = d.wait_for(_grip, now, round(GRIP_LIMIT_S * rate), "GRIP")
    d.wait_seq(at + settle + avg - 1)
    closed = d.window(at + settle, at + settle + avg - 1)
    if np.any(closed["state"] != State.GRIP):
        raise ExperimentError("the gripper left GRIP while settling")
    v_grip = float(np.mean(closed["voltage_cmd_V"]))
    dv = v_grip - v0
    top = dv + plan.step_V
    if max(abs(dv), abs(top)) > dv_bound:
        raise ExperimentError(f"the step would hold V_in0 {top:+.2f} V; hold_voltage allows "
                              f"|dV| <= {dv_bound:g} V (grip voltage {v_grip:.2f} V): use a "
                              "smaller step or grip force")
    open_loop = False
    try:
        def hold_at(dv_V: float) -> int:
            nonlocal open_loop
            before = d.last_seq()
            d.send("hold_voltage", dv_V=dv_V)
            open_loop = True
            return d.wait_for(_level(v0 + dv_V), before, round(LEVEL_LIMIT_S * rate),
                              f"the held level {v0 + dv_V:.3f} V")

        s = hold_at(dv)
        first = s + hold - lead
        for _ in range(plan.repeats):
            d.wait_seq(s + hold - 1)
            s = hold_at(top)
            d.wait_seq(s + hold - 1)
            s = hold_at(dv)
        last = s + hold - 1
        d.wait_seq(last)
        rows = d.window(first, last)
        d.send("setpoint", force_N=plan.grip_N)
        open_loop = False
    finally:
        if open_loop:  # back to closed loop before the error goes up
            with contextlib.suppress(Exception):  # the original error matters more
                d.send("setpoint", force_N=plan.grip_N)
    if np.any(rows["state"] != State.GRIP):
        raise ExperimentError("the gripper left GRIP during the experiment")
    back = d.last_seq()
    d.wait_seq(back + settle)
    if plan.release:
        now = d.last_seq()
        d.send("release")
        d.wait_for(lambda r: r["state"] == State.IDLE, now, round(RELEASE_LIMIT_S * rate), "IDLE")
    base = v0 + dv
    u = rows["voltage_cmd_V"] - base
    tick = np.rint(np.asarray(rows["t_s"], dtype=float) * rate).astype(np.int64)
    if np.any(np.diff(tick) < 1):
        raise ExperimentError("the telemetry's t_s does not increase tick by tick")
    return Experiment(
        dv_V=np.asarray(u, dtype=float), force_N=np.asarray(rows["force_meas_N"], dtype=float),
        force_ifm_N=np.asarray(rows["force_ifm_N"], dtype=float), first_seq=first,
        operating_voltage_V=v0, grip_voltage_V=v_grip, base_voltage_V=base, step_V=plan.step_V,
        steps=int(np.count_nonzero(np.diff(u))), rate_Hz=rate, tick=tick)


def fit(e: Experiment, noise_std_N: float | None, input_noise_std_V: float | None,
        with_truth: bool, cfg: Config | None = None) -> IdentificationResult:
    """The OE fit of an experiment's record (the interferometer as the true force, if asked)
    on its true tick grid, through the chain ``cfg``'s design model adds (``known_chain``)."""
    truth = e.force_ifm_N if with_truth and np.all(np.isfinite(e.force_ifm_N)) else None
    chain = known_chain(cfg)[0] if cfg is not None else None
    return identify(e.dv_V, e.force_N, e.rate_Hz, noise_std_N=noise_std_N,
                    input_noise_std_V=input_noise_std_V, force_true_N=truth, tick=e.tick,
                    chain=chain)


def _noise(cfg: Config) -> tuple[float, float]:
    return (math.sqrt(cfg.noise.measurement_variance_V2) * cfg.sensing.sensitivity_N_per_V,
            math.sqrt(cfg.noise.input_variance_V2))


# ----------------------------------------------------------------------------- the daemon


class DaemonDriver:
    """The procedure's driver on a running gripperd: ``Client`` commands, telemetry from a
    ``TelemetrySubscriber`` (subscribed to TLM), loss counted by a ``SequenceTracker``."""

    def __init__(self, client: Any, sub: Any, rate_Hz: float, telemetry_wait_s: float = 2.0):
        from gripperd.client import SequenceTracker

        self.client = client
        self.sub = sub
        self.rate_Hz = rate_Hz
        self.wait_s = telemetry_wait_s
        self.tracker = SequenceTracker()
        self._blocks: list[np.ndarray] = []
        self._last = -1

    def send(self, cmd: str, **args: float) -> None:
        """A refusal raises the client's DaemonError (gripperctl: exit status 3)."""
        self.client.request(cmd, **args)

    def _next(self) -> np.ndarray:
        from gripperd.api import next_block  # the Python API's reader (DaemonTimeout)

        block = next_block(self.sub, self.wait_s, self.tracker)
        if self.tracker.restarts:
            raise ExperimentError("the daemon restarted during the experiment")
        self._blocks.append(block)
        self._last = int(block["seq"][-1])
        return block

    def last_seq(self) -> int:
        if self._last < 0:
            self._next()
        return self._last

    def wait_for(self, cond: Callable[[np.ndarray], np.ndarray], after_seq: int,
                 limit_ticks: int, what: str) -> int:
        for block in self._blocks:  # rows already received
            hit = np.flatnonzero(cond(block) & (block["seq"] > after_seq))
            if hit.size:
                return int(block["seq"][hit[0]])
        start = max(after_seq, self.last_seq())
        while True:
            seq = _first_hit(self._next(), cond, after_seq, what)
            if seq is not None:
                return seq
            if self._last - start > limit_ticks:
                raise ExperimentError(f"{what} not reached within "
                                      f"{limit_ticks / self.rate_Hz:g} s of loop time")

    def wait_seq(self, seq: int) -> None:
        while self.last_seq() < seq:
            self._next()

    def window(self, first: int, last: int) -> np.ndarray:
        rows = np.concatenate(self._blocks)
        self._blocks = [rows[rows["seq"] >= first - 1]] if rows.size else []
        sel = rows[(rows["seq"] >= first) & (rows["seq"] <= last)]
        if sel.size != last - first + 1:
            raise ExperimentError(f"{last - first + 1 - sel.size} telemetry samples of the "
                                  "experiment were lost (PUB high-water mark?): try again")
        return sel


def identify_on_daemon(client: Any, sub: Any, step_V: float = DEFAULT_STEP_V,
                       repeats: int = DEFAULT_REPEATS, hold_s: float = DEFAULT_HOLD_S,
                       grip_N: float = DEFAULT_GRIP_N, telemetry_wait_s: float = 2.0,
                       release: bool = True) -> IdentificationRun:
    """The experiment on a running gripperd and the fit (its configuration from ``describe``).
    ``sub`` must be subscribed to telemetry before this is called."""
    describe = client.request("describe")
    cfg_json = describe.get("config_json")
    if not isinstance(cfg_json, dict):
        raise ExperimentError("the daemon's describe reply carries no configuration")
    try:
        cfg = Config.model_validate({**cfg_json, "source_text": describe.get("config_toml", "")})
    except ValueError as exc:
        raise ExperimentError(f"the daemon's configuration does not validate here: "
                              f"{str(exc).splitlines()[0]}") from None
    rate = float(describe.get("rate_Hz") or cfg.loop.rate_Hz)
    plan = Plan(step_V=step_V, repeats=repeats, hold_s=hold_s, grip_N=grip_N, release=release)
    drv = DaemonDriver(client, sub, rate, telemetry_wait_s)
    e = run_experiment(drv, plan, cfg.design.operating_voltage_V,
                       2.0 * cfg.design.voltage_bound_V)
    meas, inp = _noise(cfg)
    result = fit(e, meas, inp, with_truth=False, cfg=cfg)
    return IdentificationRun(result, e, cfg, f"gripperd at {client.endpoint}")


# ----------------------------------------------------------------------------- report


def format_run(run: IdentificationRun) -> str:
    """The fitted figures (and the true ones in simulation), readable."""
    r, e, q = run.result, run.experiment, run.result.quality
    t = run.truth
    err = errors(r, t) if t is not None else None
    lines = [
        f"gripperd identify  ({run.source})",
        f"  experiment   {e.steps // 2} x {e.step_V:g} V steps up from {e.base_voltage_V:.3f} V "
        f"(grip voltage {e.grip_voltage_V:.3f} V, V_in0 {e.operating_voltage_V:g} V), "
        f"{r.samples} samples at {e.rate_Hz:g} Hz",
    ]
    gain = (f"  DC gain      {r.dc_gain_N_per_V * 1e6:.4f} +- {r.dc_gain_std_N_per_V * 1e6:.4f}"
            " uN/V")
    if t is not None and err is not None:
        gain += (f"   true {t['dc_gain_N_per_V'] * 1e6:.4f} uN/V (secant of the rig's static "
                 f"force over the step): {err['dc_gain_pct']:+.2f} %")
    lines.append(gain)
    for j, m in enumerate(r.modes):
        row = (f"  mode {j + 1}       {m.frequency_Hz:8.1f} +- {m.frequency_std_Hz:.1f} Hz, zeta "
               f"{m.damping:.4f} +- {m.damping_std:.4f}")
        if t is not None and err is not None and j < len(t["modes"]):
            f0, z0 = t["modes"][j]
            row += (f"   true {f0:.1f} Hz, {z0:.4f}: {err['modes'][j]['frequency_pct']:+.2f} %,"
                    f" {err['modes'][j]['damping_pct']:+.1f} %")
        lines.append(row)
    noise = "-" if q.noise_std_N is None else f"{q.noise_std_N * 1e6:.4f}"
    ratio = "-" if q.residual_to_noise is None else f"{q.residual_to_noise:.3f}"
    lines += [
        f"  residual     std {q.residual_std_N * 1e6:.4f} uN, expected noise {noise} uN "
        f"(ratio {ratio}); VAF {q.vaf_pct:.2f} %"
        + (f", noise-free {q.vaf_noise_free_pct:.3f} %" if q.vaf_noise_free_pct is not None
           else "")
        + (f", against the true force {q.vaf_true_pct:.4f} %" if q.vaf_true_pct is not None
           else ""),
        f"  whiteness    autocorrelation max {q.whiteness_max_rho:.4f} (99 % band "
        f"{q.whiteness_band:.4f}, {q.whiteness_outside} of 25 lags outside, Ljung-Box p "
        f"{q.ljung_box_p:.3g}); input cross-correlation max {q.input_xcorr_max:.4f}",
        f"  input map    ({run.cfg.design.input_linearisation}) the fit referred to it: DC gain "
        f"{run.gain_referred_to_input_map_N_per_V * 1e6:.4f} uN/V"
        + (f" (eq 17: {t['eq17_dc_gain_N_per_V'] * 1e6:.4f} uN/V)" if t is not None else ""),
        f"  offset       {r.offset_N * 1e6:.3f} uN at the base level, drift "
        f"{r.drift_N_per_s * 1e6:+.4f} +- {r.drift_std_N_per_s * 1e6:.4f} uN/s (fitted)",
        f"  min force    {run.min_force_N * 1e6:.2f} uN (fitted response)",
    ]
    jumps, worst = e.skips
    lines.append(f"  loop time    {e.skipped_ticks} deadlines skipped in the record "
                 f"({jumps} jumps of t_s, largest {worst} periods)")
    lines += [f"  WARNING      {w}" for w in run.warnings()]
    lines += [f"  FAILED       {f}" for f in run.failures()]
    return "\n".join(lines)


def release_dip_N(cfg: Config, step_V: float, grip_N: float,
                  static_force: Callable[[float], float]) -> float:
    """The smallest force an open-loop down step of ``step_V`` back to the grip voltage takes
    the jaw to: grip_N - (r - 1) dF, with dF the step's static force change on
    ``static_force`` (a rig's curve, N of V) and r the configured model's step-response peak
    over its DC gain (~1.9: eq 17's modes overshoot ~90 %).  Below 0 N a real jaw lets go."""
    from gripperd.physics import published_model

    m = published_model(cfg.published_model)
    x, peak = np.zeros((m.A.shape[0], 1)), 0.0
    for _ in range(round(DEFAULT_HOLD_S / m.dt)):  # the unit step response's peak
        x = m.A @ x + m.B
        peak = max(peak, float((m.C @ x)[0, 0]))
    lo, hi = cfg.design.operating_voltage_V, cfg.limits.voltage_max_V
    for _ in range(60):  # the grip voltage on the static curve
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if static_force(mid) < grip_N else (lo, mid)
    v = 0.5 * (lo + hi)
    df = static_force(v + step_V) - static_force(v)
    return grip_N - (peak / m.dc_gain() - 1.0) * df
