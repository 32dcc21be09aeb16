"""S_n calibration against the interferometer: the procedure, the fit, the report, the proposal.

Every force gripperd reports is Vout x S_n; an error in S_n is the same relative error in every
force, and no feedback can see it.  The interferometer on the sensing arm's tip gives a force
that does not go through the MS3110 at all: tip displacement x the sensing arm's tip stiffness
k (``sensing.measured_tip_stiffness_N_per_m``, the telemetry's ``force_ifm_N``).  Regressing
that force on Vout over a range of static forces gives S_n (the slope) and the offset.

The procedure (``run_calibration``), timed by telemetry sample counts, never by sleeps:

1. Refuse unless the gripper is IDLE (jaws open) and the interferometer answers (a finite
   ``force_ifm_N``; an absent one reads nan): one line, nothing moved.
2. The voltages: ``move`` (open loop: ramp to a voltage and hold it) up through levels aimed at
   the forces F/N, 2F/N ... F read on the interferometer, held briefly: the first is the
   operating voltage (where the ball is touched) plus F/N over the model's DC gain, each next
   one a secant step on the interferometer force of the levels before it.
3. ``release``, a zero level (IDLE, 0 V); the N voltages in ``measurement_order`` (from the top,
   alternating ends inward, then the same backwards: each level twice), each settled
   ``settle_s`` after the voltage has arrived and averaged over ``hold_s``; ``release``, the
   zero level again.
4. Fit (``fit_levels``): ordinary least squares of the interferometer force (relative to its
   reading before anything moved) on the mean Vout of the 2N + 2 levels.

**Why open-loop voltage holds, not force setpoints.**  The regression must not lean on S_n
anywhere.  A force setpoint is a force *measured through S_n*: the loop would choose the
levels, and its force limit, in the units being calibrated, and it would feed the MS3110's noise
back into the actuator, so the true force would carry the sensor's own low-frequency noise.
With voltages held open loop the excitation comes from the actuator alone, the levels are chosen
on the interferometer, the regressor (Vout) and the reference (k x displacement) are both raw,
and S_n enters nothing but the supervisor's force-limit trip (which only stops the run).

**The reference's own error.**  k is the calibration's reference: an error in k is the same
proportional error in every reference force, so it goes straight into S_n.  The paper's
authors measured 6.48 N/m; the formulas (``physics.SensingArm.tip_stiffness``, docs/model.md)
give 6.439 N/m.  With nothing else known about either, the stiffness is taken as uniform
within +-|difference| of the adopted value: standard uncertainty |6.48 - 6.439|/sqrt(3) =
0.024 N/m (0.37 %), combined in quadrature with the regression's standard error
(``StiffnessReference``; the range the Monte Carlo study draws, 6.44-6.52 N/m, is the same).

The same procedure runs on a live daemon (``calibrate_on_daemon``, through the identification's
``DaemonDriver``) and on the simulated rig (``gripperd/calibration_sim.py``, not imported here so
that gripperctl does not import the simulator).  docs/calibration.md is the bench's guide.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from gripperd.config import CALIBRATED, Config
from gripperd.physics import SensingArm, published_model
from gripperd.supervisor import State

DEFAULT_LEVELS = 5
"""Force levels above zero, each visited going up and (but the top) going down."""
DEFAULT_MAX_FORCE_N = 20e-6
"""Twice the paper's 10 uN grip: the working force sits inside the calibrated range."""
DEFAULT_HOLD_S = 0.2
"""Averaging per level: 4000 samples at 20 kHz (the paper's 0.398 uN rms white noise gives
6.3 nN on the mean) and a whole number of mains periods (10 at 50 Hz, 12 at 60 Hz)."""
BATCHES = 10
"""Batch means per level for its standard error (20 ms each at the default hold: one mains
period at 50 Hz)."""
SEARCH_HOLD_S = 0.04
"""A search level's average (two mains periods): the interferometer force it needs is clean."""
DEFAULT_SETTLE_S = 0.03
"""After the voltage has arrived: six time constants of the slower-decaying arm mode (5 ms)."""
LEVEL_LIMIT_S = 1.0
"""Loop time allowed for a commanded level (the ramp at approach_slew) to show in telemetry."""
START_LIMIT_S = 0.05
"""Loop time to see the gripper IDLE and the interferometer answering before anything moves."""
CONTACT_FRACTION = 0.25
"""A level below this fraction of F/N on the interferometer has not reached the ball yet."""
OVERSHOOT_FACTOR = 1.25
"""A level above this many times the maximum force stops the run (released at once)."""
EXTRA_LEVELS = 12
"""Up-going levels allowed beyond N before the search gives up (ball not reached)."""
V_MARGIN_V = 1.0
"""The search stays this far below the configured voltage limit."""


class CalibrationError(RuntimeError):
    """The calibration cannot be carried out (no interferometer, not IDLE, refused, ...)."""


class Driver(Protocol):
    """What the procedure needs from a rig (the identification's drivers provide it)."""

    rate_Hz: float

    def send(self, cmd: str, **args: float) -> None: ...

    def last_seq(self) -> int: ...

    def wait_for(self, cond: Callable[[np.ndarray], np.ndarray], after_seq: int,
                 limit_ticks: int, what: str) -> int: ...

    def wait_seq(self, seq: int) -> None: ...

    def window(self, first: int, last: int) -> np.ndarray: ...


# ----------------------------------------------------------------------------- the reference


@dataclass(frozen=True)
class StiffnessReference:
    """The sensing arm's tip stiffness the interferometer force assumes, and its uncertainty."""

    assumed_N_per_m: float
    """``sensing.measured_tip_stiffness_N_per_m``: what the telemetry's force_ifm_N uses."""
    formula_N_per_m: float
    """(x_eb/L)^2 48 E I_sb / L_sb^3 from the configured geometry."""
    uncertainty_N_per_m: float
    """Standard uncertainty (default |assumed - formula| / sqrt 3)."""
    basis: str

    @property
    def relative(self) -> float:
        return self.uncertainty_N_per_m / self.assumed_N_per_m

    @classmethod
    def from_config(cls, cfg: Config, uncertainty_N_per_m: float | None = None
                    ) -> StiffnessReference:
        k = cfg.sensing.measured_tip_stiffness_N_per_m
        arm = SensingArm(cfg.sensing, cfg.actuator.arm_length_m)
        k_f = float(arm.tip_stiffness(cfg.actuator.youngs_modulus_Pa))
        if uncertainty_N_per_m is None:
            u = abs(k - k_f) / math.sqrt(3.0)
            basis = (f"uniform within +-|{k:.4g} - {k_f:.4g}| N/m (configured against the "
                     "formulas)")
        else:
            if not (math.isfinite(uncertainty_N_per_m) and uncertainty_N_per_m >= 0.0):
                raise ValueError("the stiffness uncertainty must be a finite number >= 0 N/m")
            u = float(uncertainty_N_per_m)
            basis = "given"
        return cls(k, k_f, u, basis)

    def summary(self) -> dict[str, Any]:
        return {"assumed_N_per_m": self.assumed_N_per_m, "formula_N_per_m": self.formula_N_per_m,
                "uncertainty_N_per_m": self.uncertainty_N_per_m,
                "relative_pct": 100.0 * self.relative, "basis": self.basis}


# ----------------------------------------------------------------------------- the fit


@dataclass(frozen=True)
class Level:
    """One held level: its voltage, the means of Vout and of the interferometer force."""

    voltage_V: float
    vout_V: float
    force_ifm_N: float
    """Interferometer force relative to its reading before anything moved."""
    samples: int
    direction: str
    """"zero" (IDLE, jaws open), "search" (finding the voltages) or "level"."""
    vout_se_V: float = math.nan
    """Standard error of the Vout mean, from BATCHES batch means (so that noise correlated
    within a batch, 1/f and mains, counts)."""
    force_se_N: float = math.nan


@dataclass(frozen=True)
class Fit:
    """F_ifm = S (Vout - offset): ordinary least squares over the levels."""

    sensitivity_N_per_V: float
    sensitivity_se_N_per_V: float
    """The larger of the two below: what the fit claims."""
    se_residual_N_per_V: float
    """From the residuals (n - 2 degrees of freedom): sees everything, but from few points."""
    se_noise_N_per_V: float
    """From the levels' own noise (batch means, pooled): a floor when the residuals happen to
    be small (nan without the levels' standard errors)."""
    offset_V: float
    """Vout at zero interferometer force (the sensing arm at rest, jaws open)."""
    offset_se_V: float
    residuals_N: np.ndarray = field(repr=False)
    points: int = 0

    @property
    def residual_rms_N(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_N ** 2)))

    @property
    def residual_max_N(self) -> float:
        return float(np.max(np.abs(self.residuals_N)))


def _batch_se(x: np.ndarray, batches: int = BATCHES) -> float:
    """Standard error of the mean of ``x`` from ``batches`` consecutive batch means."""
    n = x.size // batches
    if n < 1:
        return math.nan
    means = np.asarray(x[: n * batches], dtype=float).reshape(batches, n).mean(axis=1)
    return float(np.std(means, ddof=1) / math.sqrt(batches))


def fit_levels(vout_V: np.ndarray, force_N: np.ndarray,
               vout_se_V: np.ndarray | list[float] | None = None) -> Fit:
    """OLS of ``force_N`` on ``vout_V`` (at least three points).  The noise is Vout's (the
    interferometer's is a thousand times smaller), of the same size on every level (equal holds),
    and small against the span, so regressing the force on Vout has no attenuation bias worth
    the name (sigma_V^2 / var(Vout) ~ 1e-7).  ``vout_se_V``: each level's standard error."""
    x = np.asarray(vout_V, dtype=float)
    y = np.asarray(force_N, dtype=float)
    n = x.size
    if n < 3 or y.size != n:
        raise CalibrationError(f"the fit needs at least 3 levels, not {n}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise CalibrationError("a level's mean is not finite")
    xm = float(x.mean())
    sxx = float(np.sum((x - xm) ** 2))
    if sxx <= 0.0 or float(np.ptp(y)) <= 0.0:
        raise CalibrationError("the levels do not span a range of Vout and force")
    s = float(np.sum((x - xm) * (y - y.mean())) / sxx)
    c = float(y.mean())  # F at Vout = xm
    res = y - (c + s * (x - xm))
    sigma_res = math.sqrt(float(np.sum(res ** 2)) / (n - 2))  # force per level
    sigma_noise = math.nan
    if vout_se_V is not None:
        se = np.asarray(vout_se_V, dtype=float)
        if se.size == n and np.all(np.isfinite(se)):
            sigma_noise = abs(s) * math.sqrt(float(np.mean(se ** 2)))
    sigma = max(sigma_res, sigma_noise) if math.isfinite(sigma_noise) else sigma_res
    se_s = sigma / math.sqrt(sxx)
    se_c = sigma / math.sqrt(n)
    # offset = xm - c / s; c and s are uncorrelated in the centred parametrisation
    offset = xm - c / s
    se_off = math.sqrt((se_c / s) ** 2 + (c * se_s / s ** 2) ** 2)
    return Fit(s, se_s, sigma_res / math.sqrt(sxx), sigma_noise / math.sqrt(sxx), offset, se_off,
               res, n)


# ----------------------------------------------------------------------------- the result


@dataclass
class Calibration:
    """A calibration: the levels, the fit, the reference and what it was compared to."""

    levels: list[Level]
    fit: Fit
    stiffness: StiffnessReference
    configured_N_per_V: float
    configured_source: str
    source: str
    """Where it ran: ``gripperd at ENDPOINT`` or ``simulation (...)``."""
    hold_s: float
    max_force_N: float
    when: str = field(default_factory=lambda: dt.datetime.now(dt.UTC).strftime("%Y-%m-%d"))
    truth: dict[str, Any] | None = None
    """In simulation: the plant's true sensitivity (and what the check found)."""
    cfg: Config | None = field(default=None, repr=False)
    """The configuration it ran with (the daemon's)."""

    @property
    def sensitivity_N_per_V(self) -> float:
        return self.fit.sensitivity_N_per_V

    @property
    def sensitivity_u_N_per_V(self) -> float:
        """Combined standard uncertainty: regression and the stiffness (proportional)."""
        s = self.fit.sensitivity_N_per_V
        return s * math.hypot(self.fit.sensitivity_se_N_per_V / s, self.stiffness.relative)

    @property
    def span_N(self) -> float:
        f = [lv.force_ifm_N for lv in self.levels]
        return max(f) - min(f)

    @property
    def nonlinearity_pct(self) -> float:
        """Largest deviation from the fitted line, % of the force span (best-fit linearity)."""
        return 100.0 * self.fit.residual_max_N / self.span_N

    @property
    def repeatability_pct(self) -> float:
        """Largest difference between the two readings of a level (in residual), % of the span:
        the hysteresis and drift the fit averages."""
        by_v: dict[float, list[float]] = {}
        for lv, r in zip(self.levels, self.fit.residuals_N, strict=True):
            if lv.direction == "level":
                by_v.setdefault(lv.voltage_V, []).append(float(r))
        diffs = [max(rs) - min(rs) for rs in by_v.values() if len(rs) > 1]
        return 100.0 * max(diffs, default=0.0) / self.span_N

    @property
    def zero_shift_V(self) -> float:
        """Vout at the closing zero level minus the opening one (offset drift over the run)."""
        zeros = [lv.vout_V for lv in self.levels if lv.direction == "zero"]
        return zeros[-1] - zeros[0] if len(zeros) > 1 else math.nan

    @property
    def change_pct(self) -> float:
        return 100.0 * (self.sensitivity_N_per_V / self.configured_N_per_V - 1.0)

    def source_line(self) -> str:
        """The ``source`` the proposal writes: date, method, reference, uncertainty."""
        s = self.sensitivity_N_per_V
        return (f"{CALIBRATED} {self.when}: gripperctl calibrate against the interferometer "
                f"(tip x {self.stiffness.assumed_N_per_m:g} N/m), {len(self.levels)} levels to "
                f"{self.max_force_N * 1e6:.3g} uN by open-loop voltage holds, S_n +- "
                f"{100 * self.sensitivity_u_N_per_V / s:.2f} % (1 sigma, with the stiffness)")

    def summary(self) -> dict[str, Any]:
        f = self.fit
        out: dict[str, Any] = {
            "source": self.source,
            "date": self.when,
            "sensitivity_N_per_V": f.sensitivity_N_per_V,
            "sensitivity_se_N_per_V": f.sensitivity_se_N_per_V,
            "sensitivity_se_residual_N_per_V": f.se_residual_N_per_V,
            "sensitivity_se_noise_N_per_V": f.se_noise_N_per_V,
            "sensitivity_u_N_per_V": self.sensitivity_u_N_per_V,
            "offset_V": f.offset_V,
            "offset_se_V": f.offset_se_V,
            "configured_sensitivity_N_per_V": self.configured_N_per_V,
            "configured_source": self.configured_source,
            "change_pct": self.change_pct,
            "residual_rms_N": f.residual_rms_N,
            "residual_max_N": f.residual_max_N,
            "nonlinearity_pct": self.nonlinearity_pct,
            "repeatability_pct": self.repeatability_pct,
            "zero_shift_V": self.zero_shift_V,
            "span_N": self.span_N,
            "max_force_N": self.max_force_N,
            "hold_s": self.hold_s,
            "stiffness": self.stiffness.summary(),
            "levels": [{"direction": lv.direction, "voltage_V": lv.voltage_V,
                        "vout_V": lv.vout_V, "vout_se_V": lv.vout_se_V,
                        "force_ifm_N": lv.force_ifm_N, "residual_N": float(r),
                        "samples": lv.samples}
                       for lv, r in zip(self.levels, f.residuals_N, strict=True)],
        }
        if self.truth is not None:
            out["truth"] = self.truth
        return out


# ----------------------------------------------------------------------------- the procedure


@dataclass(frozen=True)
class Plan:
    levels: int = DEFAULT_LEVELS
    max_force_N: float = DEFAULT_MAX_FORCE_N
    hold_s: float = DEFAULT_HOLD_S
    settle_s: float = DEFAULT_SETTLE_S
    start_V: float | None = None
    """The search's first voltage less F/N over the gain (None: the operating voltage)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.levels, int) and 2 <= self.levels <= 50):
            raise ValueError(f"--points must be a whole number from 2 to 50, not {self.levels!r}")
        if not (math.isfinite(self.max_force_N) and self.max_force_N > 0.0):
            raise ValueError(f"--max-force must be a positive force, not {self.max_force_N!r}")
        for name in ("hold_s", "settle_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a positive number of seconds, not {v!r}")

    def check(self, cfg: Config) -> None:
        """Against the configuration: the force and voltage limits."""
        f_max = cfg.limits.force_max_N
        if self.max_force_N > f_max:
            raise ValueError(f"--max-force {self.max_force_N * 1e6:g} uN is above "
                             f"limits.force_max_N ({f_max * 1e6:g} uN)")
        if self.start_V is not None and not (
                math.isfinite(self.start_V) and 0.0 <= self.start_V < cfg.limits.voltage_max_V):
            raise ValueError(f"the start voltage must lie in [0, {cfg.limits.voltage_max_V:g}) V")


def _idle(rows: np.ndarray) -> np.ndarray:
    return rows["state"] == State.IDLE


def _at(v: float) -> Callable[[np.ndarray], np.ndarray]:
    def cond(rows: np.ndarray) -> np.ndarray:
        return (rows["state"] == State.APPROACH) & (np.abs(rows["voltage_cmd_V"] - v) <= 1e-6)

    return cond


NO_INTERFEROMETER = ("no interferometer: its force reads nan (ABSENT); calibrating S_n needs "
                     "the SIOS interferometer on the sensing arm's tip (the offset alone: "
                     "gripperctl tare)")


def measurement_order(n: int) -> list[int]:
    """The order the n levels (indices 0..n-1, ascending force) are measured in, twice: from
    the top, alternating ends inward, then the same backwards (n = 5: 4 0 3 1 2 2 1 3 0 4).

    Between two zero levels this puts the force's pattern in time at the rate levels change,
    not at the run's length: low-frequency noise and drift of the offset (1/f, temperature)
    barely project on the slope, and any drift linear in time cancels (the run is symmetric)."""
    lo, hi, half = 0, n - 1, []
    while lo <= hi:
        half.append(hi)
        if lo != hi:
            half.append(lo)
        lo, hi = lo + 1, hi - 1
    return half + half[::-1]


def run_calibration(d: Driver, cfg: Config, plan: Plan,
                    stiffness: StiffnessReference | None = None, source: str = "",
                    when: str | None = None) -> Calibration:
    """The procedure of the module docstring on driver ``d`` (configuration ``cfg``)."""
    plan.check(cfg)
    ref = stiffness if stiffness is not None else StiffnessReference.from_config(cfg)
    rate = d.rate_Hz
    hold = max(2 * BATCHES, round(plan.hold_s * rate))
    short = max(2, round(SEARCH_HOLD_S * rate))
    settle = max(1, round(plan.settle_s * rate))
    limit = round(LEVEL_LIMIT_S * rate)
    # 1. IDLE and an interferometer, before anything moves
    now = d.last_seq()
    d.wait_seq(now + max(2, round(START_LIMIT_S * rate)))
    probe = d.window(now + 1, d.last_seq())
    state = State(int(probe["state"][-1]))
    if not np.all(np.isfinite(probe["force_ifm_N"])):
        raise CalibrationError(NO_INTERFEROMETER)
    if state != State.IDLE or not np.all(_idle(probe)):
        raise CalibrationError(f"calibrate starts with the jaws open: the gripper is {state.name}"
                               " (release, or reset, and run it from IDLE)")
    ifm_zero = float(np.mean(probe["force_ifm_N"]))
    levels: list[Level] = []

    def average(first: int, n: int, direction: str, volts: float,
                cond: Callable[[np.ndarray], np.ndarray]) -> Level:
        d.wait_seq(first + n - 1)
        rows = d.window(first, first + n - 1)
        if not np.all(cond(rows)):
            states = {State(int(s)).name for s in np.unique(rows["state"])}
            raise CalibrationError(f"the level at {volts:.3f} V did not hold (states "
                                   f"{', '.join(sorted(states))})")
        ifm = rows["force_ifm_N"]
        if not np.all(np.isfinite(ifm)):
            raise CalibrationError(f"the interferometer lost its signal at {volts:.3f} V (beam "
                                   "break? re-zero it and start again)")
        return Level(volts, float(np.mean(rows["vout_V"])), float(np.mean(ifm)) - ifm_zero,
                     int(rows.size), direction, _batch_se(rows["vout_V"]), _batch_se(ifm))

    def move(volts: float) -> int:
        before = d.last_seq()
        d.send("move", voltage_V=volts)
        return d.wait_for(_at(volts), before, limit, f"{volts:.3f} V") + settle

    def zero() -> None:
        before = d.last_seq()
        d.send("release")
        s = d.wait_for(_idle, before, limit, "IDLE")
        levels.append(average(s + settle, hold, "zero", 0.0, _idle))

    step_F = plan.max_force_N / plan.levels
    gain = published_model(cfg.published_model).dc_gain()  # N/V near V_in0: a first guess only
    v_top = cfg.limits.voltage_max_V - V_MARGIN_V
    v = (plan.start_V if plan.start_V is not None else cfg.design.operating_voltage_V) \
        + step_F / gain
    targets = [step_F * (j + 1) for j in range(plan.levels)]
    clean = False
    try:
        # 2. the voltages: up, short holds, a secant search on the interferometer force
        found: list[Level] = []
        for _ in range(plan.levels + EXTRA_LEVELS):
            if v > v_top:
                got = found[-1].force_ifm_N if found else 0.0
                raise CalibrationError(f"the force reached only {got * 1e6:.2f} uN below "
                                       f"{v_top:g} V: is the ball between the jaws?")
            v = round(v, 4)
            lv = average(move(v), short, "search", v, _at(v))
            f = lv.force_ifm_N
            if f > OVERSHOOT_FACTOR * plan.max_force_N:
                raise CalibrationError(f"{f * 1e6:.2f} uN at {v:.3f} V is beyond "
                                       f"{OVERSHOOT_FACTOR:g} x the maximum force: start lower "
                                       "(--start)")
            if f < CONTACT_FRACTION * step_F:  # not on the ball yet: one level's worth up
                v += step_F / gain
                continue
            found.append(lv)
            nxt = [t for t in targets if t > f + 0.3 * step_F]
            if not nxt:
                break
            slope = gain
            if len(found) > 1:
                a, b = found[-2], found[-1]
                secant = (b.force_ifm_N - a.force_ifm_N) / (b.voltage_V - a.voltage_V)
                slope = secant if secant > 0.25 * gain else gain
            v += min(max((nxt[0] - f) / slope, 0.05), 4.0 * step_F / gain)
        else:
            raise CalibrationError(f"the maximum force was not reached in "
                                   f"{plan.levels + EXTRA_LEVELS} levels")
        volts = [lv.voltage_V for lv in found]
        if len(volts) < 2:
            raise CalibrationError("the search found fewer than two force levels: use more "
                                   "--points or a larger --max-force")
        # 3. zero, the levels in the measurement order (long holds), zero
        zero()
        last = math.nan
        for i in measurement_order(len(volts)):
            v = volts[i]
            first = move(v) if v != last else d.last_seq() + 1
            levels.append(average(first, hold, "level", v, _at(v)))
            last = v
        zero()
        clean = True
    finally:
        if not clean:  # the jaws open before the error goes up
            with contextlib.suppress(Exception):  # the original error matters more
                d.send("release")
    pts = np.array([(lv.vout_V, lv.force_ifm_N) for lv in levels])
    result = Calibration(levels, fit_levels(pts[:, 0], pts[:, 1],
                                            [lv.vout_se_V for lv in levels]),
                         ref, cfg.sensing.sensitivity_N_per_V, cfg.sensing.sensitivity_source,
                         source, plan.hold_s, plan.max_force_N, cfg=cfg)
    if when is not None:
        result.when = when
    return result


# ----------------------------------------------------------------------------- the daemon


def calibrate_on_daemon(client: Any, sub: Any, plan: Plan, telemetry_wait_s: float = 2.0,
                        stiffness_uncertainty_N_per_m: float | None = None) -> Calibration:
    """The procedure on a running gripperd (its configuration from ``describe``); ``sub`` must
    be subscribed to telemetry before this is called."""
    from gripperd.identification_run import DaemonDriver, ExperimentError

    describe = client.request("describe")
    cfg_json = describe.get("config_json")
    if not isinstance(cfg_json, dict):
        raise CalibrationError("the daemon's describe reply carries no configuration")
    try:
        cfg = Config.model_validate({**cfg_json, "source_text": describe.get("config_toml", "")})
    except ValueError as exc:
        raise CalibrationError(f"the daemon's configuration does not validate here: "
                               f"{str(exc).splitlines()[0]}") from None
    ref = StiffnessReference.from_config(cfg, stiffness_uncertainty_N_per_m)
    rate = float(describe.get("rate_Hz") or cfg.loop.rate_Hz)
    drv = DaemonDriver(client, sub, rate, telemetry_wait_s)
    plan.check(cfg)  # ValueError: a usage error, before anything moves
    try:
        return run_calibration(drv, cfg, plan, ref, f"gripperd at {client.endpoint}")
    except ExperimentError as exc:
        raise CalibrationError(str(exc)) from None


# ----------------------------------------------------------------------------- report


def format_calibration(c: Calibration) -> str:
    """The calibration's figures (and, in simulation, the true S_n and the checks), readable."""
    f, k = c.fit, c.stiffness
    s = f.sensitivity_N_per_V

    def pct(x: float) -> str:
        return f"{100.0 * x / s:.3f} %"

    se, u = f.sensitivity_se_N_per_V, c.sensitivity_u_N_per_V
    configured = c.configured_source or "no source"
    lines = [
        f"gripperd calibrate  ({c.source})",
        f"  levels       {len(c.levels)}: zero, {len(c.levels) // 2 - 1} forces up to "
        f"{c.span_N * 1e6:.2f} uN twice, zero; open-loop voltage holds of "
        f"{c.hold_s * 1e3:.0f} ms",
        f"  S_n          {s * 1e6:.4f} uN/V +- {se * 1e6:.4f} ({pct(se)}, the fit: residuals "
        f"{pct(f.se_residual_N_per_V)}, noise {pct(f.se_noise_N_per_V)})",
        f"               +- {u * 1e6:.4f} uN/V ({pct(u)}) with the stiffness's uncertainty: "
        "the error bar to use",
        f"  configured   {c.configured_N_per_V * 1e6:.4f} uN/V ({configured}): calibrated "
        f"{c.change_pct:+.2f} %",
    ]
    if c.truth is not None:
        t = c.truth["sensitivity_N_per_V"]
        lines.append(f"  true S_n     {t * 1e6:.4f} uN/V (the simulated plant's): calibrated "
                     f"{100 * (s / t - 1):+.3f} %, {abs(s - t) / f.sensitivity_se_N_per_V:.2f} "
                     "standard errors of the fit")
    lines += [
        f"  offset       {f.offset_V:.5f} V +- {f.offset_se_V * 1e6:.1f} uV (Vout at zero "
        f"force); the zero moved {c.zero_shift_V * 1e6:+.1f} uV over the run",
        f"  residual     rms {f.residual_rms_N * 1e9:.2f} nN, max {f.residual_max_N * 1e9:.2f} nN:"
        f" linearity {c.nonlinearity_pct:.3f} % of the span, repeatability "
        f"{c.repeatability_pct:.3f} %",
        f"  stiffness    {k.assumed_N_per_m:g} +- {k.uncertainty_N_per_m:.3f} N/m "
        f"({100 * k.relative:.2f} %) assumed: sensing.measured_tip_stiffness_N_per_m; the "
        f"formulas give {k.formula_N_per_m:.4g} N/m ({k.basis})",
        "  level           voltage      Vout         force (ifm)   residual",
    ]
    for lv, r in zip(c.levels, f.residuals_N, strict=True):
        lines.append(f"    {lv.direction:<10}  {lv.voltage_V:8.3f} V  {lv.vout_V:.5f} V  "
                     f"{lv.force_ifm_N * 1e6:9.4f} uN  {r * 1e9:+7.2f} nN")
    for name, chk in (c.truth or {}).get("check", {}).items():
        err = chk["force_ifm_N"] - chk["reference_N"]
        lines.append(f"  grip check   {name:<6} (S_n {chk['sensitivity_N_per_V'] * 1e6:.4f} uN/V): "
                     f"{chk['reference_N'] * 1e6:g} uN reads {chk['force_ifm_N'] * 1e6:.3f} uN on "
                     f"the interferometer ({err * 1e6:+.3f} uN)")
    return "\n".join(lines)


def proposal_toml(c: Calibration, cfg: Config | None = None, extends: str | None = None) -> str:
    """A TOML fragment for ``[sensing]`` (and ``[hardware.ms3110.calibration]`` on a bench) with
    the calibrated S_n and a ``source`` naming the date and the method; with ``extends`` it is a
    whole configuration file that extends the one named."""
    cfg = cfg if cfg is not None else c.cfg
    f = c.fit
    s = f.sensitivity_N_per_V
    src = c.source_line().replace('"', "'")
    lines = [
        f"# gripperctl calibrate, {c.when}: S_n against the interferometer ({c.source})",
        f"# S_n {s * 1e6:.4f} uN/V +- {f.sensitivity_se_N_per_V * 1e6:.4f} (regression) +- "
        f"{c.sensitivity_u_N_per_V * 1e6:.4f} uN/V with the stiffness "
        f"({c.stiffness.assumed_N_per_m:g} +- {c.stiffness.uncertainty_N_per_m:.3f} N/m)",
        f"# was {c.configured_N_per_V * 1e6:.4f} uN/V ({c.configured_source or 'no source'}): "
        f"{c.change_pct:+.2f} %",
        f"# offset {f.offset_V:.5f} V +- {f.offset_se_V * 1e6:.1f} uV; residual rms "
        f"{f.residual_rms_N * 1e9:.2f} nN; linearity {c.nonlinearity_pct:.3f} %, repeatability "
        f"{c.repeatability_pct:.3f} % of {c.span_N * 1e6:.2f} uN",
        "# Adopt: save beside the configuration the daemon runs and run it with --config;",
        "# docs/calibration.md, \"Adopting the result\".",
    ]
    if extends is not None:
        lines.append(f"extends = {_toml_str(extends)}")
    lines += ["", "[sensing]", f"sensitivity_N_per_V = {s:.6e}",
              f"sensitivity_source = \"{src}\""]
    if cfg is not None and cfg.hardware is not None:
        lines += ["", "[hardware.ms3110.calibration]", f"sensitivity_N_per_V = {s:.6e}",
                  f"offset_V = {f.offset_V:.6f}", f"source = \"{src}\""]
    return "\n".join(lines) + "\n"


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
