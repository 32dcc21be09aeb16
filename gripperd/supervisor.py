"""The supervisor: the gripper's states, the commands that move between them, and the per-tick
decision of what voltage to command (estimate, supervise, control, safety, predict).

States: IDLE (0 V, amplifier off) -> TARE (average Vout, jaws open) -> APPROACH (ramp to V_in0,
then hold and average the contact force F0) -> GRIP (LQG force tracking, bumpless entry) ->
RELEASE (ramp to 0 V) -> IDLE.  ESTOP and FAULT from anywhere: 0 V at once and the amplifier
disabled, left only by ``reset``.

Commands are called by the loop thread between ticks; a bad one raises ``CommandError`` and
changes nothing.  ``tick`` is the hot path: scalar floats, no allocation beyond them, no logging
(events go to a bounded ring that is rendered outside the tick).
"""

from __future__ import annotations

import enum
import math
from collections import deque

from gripperd.actuation import InputMap, StaticCurves
from gripperd.compensator import LqgCompensator
from gripperd.config import Config
from gripperd.gripstep import build_grip_step
from gripperd.safety import Fault, SafetyChain

LOST_CONTACT_S = 0.02
"""GRIP faults NO_CONTACT when, after the grip has held force, the measured force (averaged over
~1 ms) is back within the contact threshold of F0 this long while the reference is two thresholds
above it: the ball was released or lost.  (A grip that never touches is not flagged: it shows as
a static error, e.g. a small ball at a fixed V_in0.)"""


class State(enum.IntEnum):
    IDLE = 0
    TARE = 1
    APPROACH = 2
    GRIP = 3
    RELEASE = 4
    ESTOP = 5
    FAULT = 6


class CommandError(Exception):
    """A command that cannot be carried out now; ``code`` is machine-readable."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


_IDLE, _TARE, _APPROACH, _GRIP, _RELEASE, _ESTOP, _FAULT = (int(s) for s in State)


class Supervisor:
    """State machine plus the per-tick control law and safety chain."""

    def __init__(self, cfg: Config, compensator: LqgCompensator, amplifier):
        self.cfg = cfg
        self.comp = compensator
        self.amp = amplifier
        self.safety = SafetyChain.from_config(cfg)
        dt = 1.0 / cfg.loop.rate_Hz
        self.dt = dt
        self.v0 = cfg.design.operating_voltage_V
        self.input_map = InputMap(cfg)
        self._base_map = self.input_map
        self._step_counts = [0, 0]  # [clamped, slewed] of the fused GRIP steps, all of them
        self.v_design = self.v0
        # gain scheduling: one input map and fused step per volt over the range (the maps built
        # once; the steps by _build_steps, again when the compensator is swapped)
        self.schedule: dict[int, tuple[InputMap, object, list[int]]] = {}
        self.detecting = cfg.design.schedule == "contact"
        if self.detecting:
            curves = StaticCurves(cfg)
            lo, hi = cfg.design.schedule_range_V
            hi = min(hi, cfg.limits.voltage_max_V - 1.0)  # never creep past the limit
            for volts in range(math.ceil(lo), math.floor(hi) + 1):
                imap = InputMap(cfg, float(volts), curves, points=2001)
                self.schedule[volts] = (imap, None, self._step_counts)
        self._build_steps()
        self._detect = False
        self.schedule_lo = float(min(self.schedule)) if self.schedule else 0.0
        self.detect_step = cfg.limits.detect_slew_V_per_s * dt
        self.contact_threshold = cfg.limits.contact_threshold_N
        self._lost = 0  # GRIP ticks in a row without the force the reference asks for
        self._held = False
        self._lost_ticks = max(1, round(LOST_CONTACT_S / dt))
        self.contact_voltage = math.nan
        self._f_avg = 0.0
        self.s_n = cfg.sensing.sensitivity_N_per_V
        self.f_max = cfg.limits.force_max_N
        rms = math.sqrt(cfg.noise.measurement_variance_V2) * self.s_n
        worst = cfg.noise.worst_case_peak_to_peak_N / cfg.noise.peak_to_peak_per_rms
        # the raw measurement may exceed F_max by noise alone; trip on it only well beyond that
        self.f_max_raw = self.f_max + 10.0 * max(rms, worst)
        margin = cfg.readout.saturation_margin_V
        self.vout_ref = cfg.readout.offset_V  # TARE sums deviations from it (no cancellation)
        self.vout_lo = cfg.readout.adc_min_V + margin
        self.vout_hi = cfg.readout.adc_max_V - margin
        self.approach_step = cfg.limits.approach_slew_V_per_s * dt
        self.ramp_step = cfg.limits.force_ramp_N_per_s * dt
        self.smooth = cfg.limits.force_profile == "smooth" and self.ramp_step > 0.0
        # smooth profile: from _p_from to _p_to over _p_n ticks, _p_k of them done
        self._p_from = self._p_to = 0.0
        self._p_k = self._p_n = 0
        self.tare_ticks = max(1, round(cfg.loop.tare_s / dt))
        self.settle_ticks = max(1, round(cfg.loop.settle_s / dt))
        self.noise_adaptive = cfg.design.noise_adaptive
        self._use_estimator()
        self.tare_noise_V = math.nan  # Vout rms measured by the last TARE
        self._acc2 = 0.0
        # mutable state, all scalars
        self.state = _IDLE
        self.fault = Fault.NONE
        self.tare_V = cfg.readout.offset_V
        self.tared = False
        self.f0 = 0.0  # contact force at V_in0 (operating point of the design model)
        self.target = 0.0
        self.reference = 0.0
        self.v_cmd = 0.0
        self.force_meas = 0.0
        self.force_est = math.nan
        self._acc = 0.0
        self._count = 0
        self._grip_after = False
        self.approach_target = self.v0
        self.open_loop = False
        self.hold_dv = 0.0
        self.tick_index = 0.0  # a float: an int above 256 would be a new object every tick
        self.events: deque[tuple[int, str, str]] = deque(maxlen=4096)

    # ------------------------------------------------------------------ the compensator
    def _build_steps(self) -> None:
        """The fused GRIP steps of ``self.comp``: at V_in0 and at each scheduled volt, sharing
        one pair of safety counters; the one in use follows the input map in use."""
        comp, counts = self.comp, self._step_counts
        base, _, _ = build_grip_step(comp, self._base_map, self.safety, counts=counts)
        current = base
        for volts, (imap, _, c) in self.schedule.items():
            step, _, _ = build_grip_step(comp, imap, self.safety, counts=counts)
            self.schedule[volts] = (imap, step, c)
            if imap is self.input_map:
                current = step
        self._grip_step = current

    def _use_estimator(self) -> None:
        """The estimator's state and gain schedule of ``self.comp`` (gripperd/design.py): one
        schedule per measurement variance, stages restarted at every reference change."""
        comp = self.comp
        self._n = comp.n
        self._s = comp.s
        d = comp.design
        self._schedules = d.gain_schedules
        self.gain_level = d.nominal_schedule
        self._stages = self._schedules[self.gain_level].stages if self._schedules else ()
        self._stage = 0
        self._stage_left = 0  # ticks until the next stage (0: in the last one, for good)

    def check_idle(self, what: str) -> None:
        """CommandError unless in IDLE: ``latched`` in ESTOP or FAULT, ``bad_state`` otherwise
        (``what``: the message's subject)."""
        self._blocked()
        if self.state != _IDLE:
            raise CommandError("bad_state", f"{what} only in IDLE (state "
                               f"{State(self.state).name}): release first")

    def use_compensator(self, comp: LqgCompensator) -> None:
        """Run on ``comp`` (another design) from now on: in IDLE only, else CommandError and
        nothing changes.  Bumpless: IDLE commands 0 V and runs no estimator, TARE and APPROACH
        do not use it, and GRIP entry restarts it from the steady state of the voltage then
        applied (``_enter_grip``: ``comp.reset``), so nothing of the old estimator's state is
        used.  The tare stands (a sensor figure); a noise-adaptive design gets the gains of the
        variance the last TARE measured, as TARE would have chosen them."""
        self.check_idle("the design model is swapped")
        if comp.n != self._n:
            raise ValueError(f"the new compensator has {comp.n} states, the running one "
                             f"{self._n} (the telemetry's columns are fixed)")
        self.comp = comp
        self._build_steps()
        self._use_estimator()
        if self.noise_adaptive and self._schedules and self.tare_noise_V == self.tare_noise_V:
            self._select_noise_level(self.tare_noise_V ** 2)

    # ------------------------------------------------------------------ commands
    def limits(self) -> dict[str, float]:
        """The limits in force (SI units): what the safety chain and the commands enforce."""
        lim = self.cfg.limits
        return {"voltage_max_V": self.safety.v_max,
                "slew_V_per_s": self.safety.slew_per_tick * self.cfg.loop.rate_Hz,
                "approach_slew_V_per_s": lim.approach_slew_V_per_s,
                "force_max_N": self.f_max, "force_ramp_N_per_s": lim.force_ramp_N_per_s,
                "hold_voltage_max_V": 2.0 * self.cfg.design.voltage_bound_V}

    def _check_force(self, force_N: float) -> float:
        if not isinstance(force_N, (int, float)) or not math.isfinite(force_N):
            raise CommandError("bad_value", "force must be a finite number of newtons")
        if not 0.0 < force_N <= self.f_max:
            raise CommandError("out_of_range",
                               f"force {force_N:.3g} N outside (0, {self.f_max:.3g}] N")
        return float(force_N)

    def _to(self, state: int, why: str) -> None:
        self.events.append((int(self.tick_index), State(state).name, why))
        if state != _GRIP:
            self.reference = 0.0
            self.force_est = math.nan
        self.state = state

    def _blocked(self) -> None:
        if self.state in (_ESTOP, _FAULT):
            raise CommandError("latched", f"{State(self.state).name} is latched: reset first")

    def cmd_tare(self) -> None:
        self._blocked()
        if self.state != _IDLE:
            raise CommandError("bad_state", "tare only in IDLE (jaws open, 0 V)")
        self._start_tare(grip_after=False)

    def _start_tare(self, grip_after: bool) -> None:
        self._acc, self._acc2, self._count, self._grip_after = 0.0, 0.0, 0, grip_after
        self._to(_TARE, "tare")

    def cmd_grip(self, force_N: float) -> None:
        """Close on the object and hold ``force_N`` (tares first if never tared)."""
        self._blocked()
        force = self._check_force(force_N)
        st = self.state
        if st == _GRIP:
            if force != self.target or self.open_loop:
                self._restart_gain(force)
            self.target = force
            self.open_loop = False
            return
        self.target = force
        self.approach_target = self.v0
        if st == _TARE or (st == _APPROACH and self._grip_after):
            self._grip_after = True
            return
        if st == _IDLE and not self.tared:
            self._start_tare(grip_after=True)
            return
        self._start_approach(grip_after=True)

    def cmd_move(self, volts: float) -> None:
        """Ramp the actuator to ``volts`` and hold it there, open loop (no grip)."""
        self._blocked()
        if not isinstance(volts, (int, float)) or not math.isfinite(volts):
            raise CommandError("bad_value", "voltage must be a finite number of volts")
        if not 0.0 <= volts <= self.safety.v_max:
            raise CommandError("out_of_range",
                               f"voltage {volts:.4g} V outside [0, {self.safety.v_max:g}] V")
        if self.state not in (_IDLE, _APPROACH, _RELEASE):
            raise CommandError("bad_state", "move only from IDLE, APPROACH or RELEASE")
        self.approach_target = float(volts)
        self._start_approach(grip_after=False)

    def cmd_hold_voltage(self, dv_V: float) -> None:
        """While gripping: hold V_in0 + dv open loop, the estimator still running."""
        self._blocked()
        if not isinstance(dv_V, (int, float)) or not math.isfinite(dv_V):
            raise CommandError("bad_value", "voltage step must be a finite number of volts")
        if self.state != _GRIP:
            raise CommandError("bad_state", "hold_voltage only while gripping")
        bound = 2.0 * self.cfg.design.voltage_bound_V
        if abs(dv_V) > bound:
            raise CommandError("out_of_range", f"|dV| {abs(dv_V):.3g} V above {bound:g} V")
        self.hold_dv = float(dv_V)
        self.open_loop = True

    def cmd_setpoint(self, force_N: float) -> None:
        """Change the force reference while gripping (or approaching to grip)."""
        self._blocked()
        force = self._check_force(force_N)
        if not (self.state == _GRIP or self._grip_after):
            raise CommandError("bad_state", "setpoint only while gripping; use grip")
        if self.state == _GRIP and (force != self.target or self.open_loop):
            self._restart_gain(force)
        self.target = force
        self.open_loop = False

    def cmd_release(self) -> None:
        self._blocked()
        if self.state in (_IDLE, _RELEASE):
            return
        if self.state == _TARE:
            self._grip_after = False
            return
        self._to(_RELEASE, "release")

    def cmd_estop(self) -> None:
        self._latch(_ESTOP, Fault.NONE, "estop")

    def fail(self, fault: Fault) -> None:
        """Enter FAULT from anywhere (driver error, late ticks, ...)."""
        if self.state != _FAULT:
            self._latch(_FAULT, fault, fault.name)

    def cmd_reset(self) -> None:
        if self.state not in (_ESTOP, _FAULT):
            raise CommandError("bad_state", "nothing to reset (not in ESTOP or FAULT)")
        self.fault = Fault.NONE
        self._to(_IDLE, "reset")

    def _latch(self, state: int, fault: Fault, why: str) -> None:
        self.v_cmd = 0.0
        self.amp.write_voltage(0.0)
        self.amp.disable()
        self.fault = fault
        self._grip_after = False
        self._to(state, why)

    def _start_approach(self, grip_after: bool) -> None:
        self.amp.enable()
        self._count, self._acc, self._grip_after = 0, 0.0, grip_after
        self._detect = grip_after and self.detecting
        if self._detect:
            self._f_avg = 0.0
            self.approach_target = float(max(self.schedule))
        self._to(_APPROACH, "approach" if grip_after else "move")

    def _felt(self, v: float) -> None:
        """The ball is felt at ``v``: estimate the touch, hold at the grid volt just above it and
        use its map.  The filtered force crossed the threshold after the touch by the threshold's
        worth of voltage plus the filter's lag (~20 samples of creeping)."""
        self._detect = False
        near = self.schedule[max(min(self.schedule), min(round(v), max(self.schedule)))][0]
        gain = self.comp.design.plant_model.dc_gain() * near.slope0  # N per V near the touch
        touch = v - self.contact_threshold / gain - 20 * self.detect_step
        self.contact_voltage = touch
        # the first grid volt at or above the touch: a map whose touch lies below the real one
        # would promise force where the jaw is still free (a static error the LQG keeps)
        grid = max(min(self.schedule), min(math.ceil(touch), max(self.schedule)))
        imap, step, counts = self.schedule[grid]
        self.input_map, self._grip_step, self._step_counts = imap, step, counts
        self.v0 = float(grid)
        self.approach_target = float(grid)
        self.events.append((int(self.tick_index), "APPROACH",
                            f"ball felt at {v:.2f} V, touch ~{touch:.2f} V: grip at {grid} V"))

    # ------------------------------------------------------------------ the tick
    def tick(self, vout: float) -> float:
        """One tick: given Vout, the voltage to command for the next interval."""
        self.tick_index += 1.0
        if not (self.vout_lo < vout < self.vout_hi):
            if self.state not in (_ESTOP, _FAULT):
                self._latch(_FAULT, Fault.NONFINITE if vout != vout else Fault.SENSOR_SATURATED,
                            "sensor")
            return 0.0
        fmeas = (vout - self.tare_V) * self.s_n
        self.force_meas = fmeas
        st = self.state
        if st == _GRIP:
            ref = self.reference
            tgt = self.target
            step = self.ramp_step
            if self.smooth:
                if tgt != self._p_to:  # a new target: move from where the reference is now
                    self._p_from, self._p_to, self._p_k = ref, tgt, 0
                    self._p_n = max(1, math.ceil(abs(tgt - ref) / step))
                if self._p_k < self._p_n:
                    self._p_k += 1
                    p = self._p_k / self._p_n
                    ref = tgt if p == 1.0 else self._p_from + (tgt - self._p_from) * p * p * p * (
                        10.0 + p * (6.0 * p - 15.0))
            elif step == 0.0 or abs(tgt - ref) <= step:
                ref = tgt
            else:
                ref = ref + step if tgt > ref else ref - step
            self.reference = ref
            f0 = self.f0
            s_n = self.s_n
            if self.open_loop:
                v = self._open_loop_step((fmeas - f0) / s_n, ref - f0)
            else:
                v = self._grip_step((fmeas - f0) / s_n, ref - f0, self.v_cmd)
                if self._stage_left:
                    self._stage_left -= 1
                    if not self._stage_left:
                        self._next_stage()
            if v != v:
                self._latch(_FAULT, Fault.NONFINITE, "control")
                return 0.0
            fest = self._s[self._n] + f0
            self.force_est = fest
            if fest > self.f_max or fmeas > self.f_max_raw:
                self._latch(_FAULT, Fault.FORCE_LIMIT, "force")
                return 0.0
            # contact lost (the ball released or gone): once this grip has held force, the
            # measured force (~1 ms average) falls back within the contact threshold of F0 for
            # LOST_CONTACT_S while the reference asks for more
            f_lp = self._f_avg + (fmeas - self._f_avg) * 0.05
            self._f_avg = f_lp
            if f_lp - f0 >= self.contact_threshold:
                self._held = True
            if (self._held and not self.open_loop and ref - f0 > 2.0 * self.contact_threshold
                    and f_lp - f0 < self.contact_threshold):
                self._lost += 1
                if self._lost >= self._lost_ticks:
                    self._latch(_FAULT, Fault.NO_CONTACT, "contact lost")
                    return 0.0
            else:
                self._lost = 0
            self.v_cmd = v
            return v
        if st == _APPROACH:
            v = self.v_cmd
            goal = self.approach_target
            if self._detect:  # scheduled: creep up until the ball is felt
                self._f_avg += (fmeas - self._f_avg) * 0.05  # ~20-sample average
                if self._f_avg > self.contact_threshold:
                    self._felt(v)  # from the next tick: back to the grid volt, settle, GRIP
                elif v >= goal:
                    self._latch(_FAULT, Fault.NO_CONTACT, "no contact")
                    return 0.0
                else:  # fast to the start of the scheduled range, then slow
                    step = self.approach_step if v < self.schedule_lo else self.detect_step
                    v = min(goal, v + step)
            elif v < goal:
                v = min(goal, v + self.approach_step)
            elif v > goal:
                v = max(goal, v - self.approach_step)
            elif self._grip_after:
                self._acc += fmeas
                self._count += 1
                if self._count >= self.settle_ticks:
                    self._enter_grip(self._acc / self._count)
            if fmeas > self.f_max_raw:
                self._latch(_FAULT, Fault.FORCE_LIMIT, "force")
                return 0.0
            v = self.safety.apply(v, self.v_cmd)  # ramps are within limits; checked anyway
            self.v_cmd = v
            return v
        if st == _RELEASE:
            v = self.safety.apply(max(0.0, self.v_cmd - self.approach_step), self.v_cmd)
            self.v_cmd = v
            if v == 0.0:
                self.amp.disable()
                self._to(_IDLE, "released")
            return v
        if st == _TARE:
            dv = vout - self.vout_ref
            self._acc += dv
            self._acc2 += dv * dv
            self._count += 1
            if self._count >= self.tare_ticks:
                mean = self._acc / self._count
                self.tare_V = self.vout_ref + mean
                self.tare_noise_V = math.sqrt(max(0.0, self._acc2 / self._count - mean * mean))
                if self.noise_adaptive:
                    self._select_noise_level(self.tare_noise_V ** 2)
                self.tared = True
                if self._grip_after:
                    self._start_approach(grip_after=True)
                else:
                    self._to(_IDLE, "tared")
            self.v_cmd = 0.0
            return 0.0
        self.v_cmd = 0.0
        return 0.0

    def _restart_gain(self, target: float) -> None:
        """A reference change to ``target``: the estimator's gain schedule from its first stage,
        which lasts as long as the reference moves and then its own time."""
        self._stage = -1
        self._next_stage()
        if self._stage_left and self.ramp_step > 0.0:
            self._stage_left += math.ceil(abs(target - self.reference) / self.ramp_step)

    def _next_stage(self) -> None:
        stages = self._stages
        if not stages:
            return
        i = min(self._stage + 1, len(stages) - 1)
        self._stage = i
        self.comp.set_gain(stages[i].M, stages[i].theta_min_input_V)
        self._stage_left = stages[i].ticks

    def _select_noise_level(self, variance_V2: float) -> None:
        """Use the gain schedule of the variance nearest to the one TARE measured."""
        level = self.comp.design.schedule_for(variance_V2)
        self.gain_level = level
        self._stages = self._schedules[level].stages
        self._stage = len(self._stages) - 1
        self._stage_left = 0
        self.comp.set_gain(self._stages[-1].M, self._stages[-1].theta_min_input_V)

    def _open_loop_step(self, y: float, r: float) -> float:
        """GRIP with the voltage held at V_in0 + dV: estimate, safety, predict (rare path)."""
        self.comp.update(y, r)
        v = self.safety.apply(self.v0 + self.hold_dv, self.v_cmd)
        if v == v:
            self.comp.predict(self.input_map.equivalent(v))
        return v

    @property
    def noise_factor(self) -> float:
        """The measurement variance the estimator's gains are for, over the configured one."""
        if not self._schedules:
            return 1.0
        d = self.comp.design
        return self._schedules[self.gain_level].measurement_variance_V2 / d.Rv

    @property
    def clamped(self) -> int:
        """Voltages the safety chain clamped to [0, V_max], all paths."""
        return self.safety.clamped + self._step_counts[0]

    @property
    def slewed(self) -> int:
        """Voltages the safety chain slew-limited, all paths."""
        return self.safety.slewed + self._step_counts[1]

    def _enter_grip(self, f0: float) -> None:
        """Bumpless: estimator at the steady state of V = V_in0, reference from F0."""
        self.f0 = f0
        self.reference = f0
        self._p_from = self._p_to = f0
        self._p_k = self._p_n = 0
        self.comp.reset(self.v_cmd - self.v0)
        self._restart_gain(self.target)
        self.force_est = f0
        self._grip_after = False
        self.open_loop = False
        self._lost = 0
        self._f_avg = f0
        self._held = False  # this grip has held force (only then can contact be lost)
        self._to(_GRIP, "grip")
