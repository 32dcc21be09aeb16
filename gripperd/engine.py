"""The loop engine: one tick, always in the same order, against whatever rig it is given.

    wait (clock) -> read Vout -> supervisor.tick (estimate, supervise, control, safety, predict)
    -> write voltage -> telemetry row (-> block hand-off)

The engine does not know whether the rig is simulated; the ``sim`` clock simply makes ``wait``
advance the plant.  A driver error anywhere in a tick puts the supervisor in FAULT (0 V, amplifier
disabled).  ``run`` is the hot loop: locals bound once, scalar floats only.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

import numpy as np

from gripperd.clocks import Histogram
from gripperd.compensator import LqgCompensator
from gripperd.config import Config
from gripperd.design import Design, design
from gripperd.drivers.hal import DriverError, Rig
from gripperd.safety import Fault
from gripperd.supervisor import Supervisor
from gripperd.telemetry import TelemetryBuffer


class LoopEngine:
    """Runs the supervisor against a rig, tick by tick."""

    def __init__(self, cfg: Config, rig: Rig, d: Design | None = None,
                 sink: Callable[[np.ndarray], None] | None = None):
        self.cfg = cfg
        self.rig = rig
        self.design = d if d is not None else design(cfg)
        self.comp = LqgCompensator(self.design)
        self.sup = Supervisor(cfg, self.comp, rig.amplifier)
        self.telemetry = TelemetryBuffer(cfg.loop.telemetry_block, self.comp.n, sink)
        self.period_s = 1.0 / cfg.loop.rate_Hz
        self.k_ifm = cfg.sensing.measured_tip_stiffness_N_per_m
        self.ticks = 0
        self.late_ticks = 0
        self.consecutive_late = 0
        self.driver_errors = 0
        self.last_driver_error: str | None = None  # the message of the last DriverError

    def run(self, max_ticks: int, until: Callable[[], bool] | None = None,
            check_every: int = 1, compute: Histogram | None = None) -> int:
        """Run up to ``max_ticks`` ticks, or until ``until()`` is true (checked every
        ``check_every`` ticks).  With ``compute``, each tick's work (from the clock's return to
        the telemetry hand-off) is added to that histogram in ns.  Returns the ticks run."""
        rig, sup, tel = self.rig, self.sup, self.telemetry
        wait, lateness = rig.clock.wait, rig.clock.lateness_s
        read, write = rig.readout.read_vout, rig.amplifier.write_voltage
        ifm = rig.interferometer.read_displacement
        tick = sup.tick
        buf, rows = tel.buf, tel.rows
        pack, offsets = tel.pack, tel.offsets
        s = self.comp.s
        k_ifm, period = self.k_ifm, self.period_s
        late_limit = rig.clock.late_after_s
        late_fault = self.cfg.loop.late_ticks_fault
        paced = not rig.clock.lockstep
        now = time.monotonic_ns
        t_wake = now()
        fill = tel.fill
        ticks0 = self.ticks
        # the sample published this tick, as a float (the row is doubles): a float is recycled by
        # the interpreter's free list, an int above 256 is a new object every tick
        seq, last = float(ticks0 - 1), float(ticks0 + max_ticks - 1)
        next_check = seq + check_every
        if compute is not None:  # the histogram's add, inlined (a method call is ~0.2 us)
            c_counts, c_bin, c_last = compute.counts, compute.bin_ns, compute.last
            c_max, c_total = compute.max_ns, compute.total_ns
        while seq < last:
            seq += 1.0
            try:
                k = wait()
                if compute is not None:
                    t_wake = now()
                vout = read()
                v = tick(vout)
                write(v)
                f_ifm = k_ifm * ifm()
            except DriverError as exc:
                self.driver_errors += 1
                self.last_driver_error = str(exc)
                sup.fail(Fault.DRIVER)
                with contextlib.suppress(DriverError):
                    write(0.0)
                k, vout, v, f_ifm = seq, float("nan"), 0.0, float("nan")
            if paced:
                if lateness() > late_limit:
                    self.late_ticks += 1
                    self.consecutive_late += 1
                    if self.consecutive_late >= late_fault:
                        sup.fail(Fault.LATE_TICKS)
                else:
                    self.consecutive_late = 0
            # seq counts the samples published (no holes: a missing seq is a lost sample);
            # t_s is the clock's tick, so a skipped deadline shows as a jump in t_s
            pack(buf, offsets[fill], seq, k * period, sup.state, vout, sup.force_meas,
                 sup.force_est, f_ifm, sup.reference, v, s)
            fill += 1
            if fill == rows:
                tel.fill = fill
                tel.emit()
                fill = 0
            if compute is not None:
                dt_ns = now() - t_wake
                i = dt_ns // c_bin
                c_counts[i if i < c_last else c_last] += 1
                c_total += dt_ns
                if dt_ns > c_max:
                    c_max = dt_ns
            if until is not None and seq == next_check:
                next_check += check_every
                tel.fill = fill
                self.ticks = int(seq) + 1
                if until():
                    break
        tel.fill = fill
        self.ticks = int(seq) + 1
        done = self.ticks - ticks0
        if compute is not None:
            compute.n += done
            compute.max_ns, compute.total_ns = c_max, c_total
        return done

    def flush(self) -> None:
        """Hand over the partly filled telemetry block."""
        self.telemetry.emit()

    def use_design(self, cfg: Config, d: Design) -> None:
        """Run design ``d`` (``cfg``: the configuration it was computed from) from the next tick
        on: a new compensator, swapped into the supervisor in IDLE only
        (``Supervisor.use_compensator``: CommandError otherwise, and nothing changes).  Called
        between ticks, never inside ``run``."""
        comp = LqgCompensator(d)
        self.sup.use_compensator(comp)
        self.cfg, self.design, self.comp = cfg, d, comp

    def excuse_late(self, ticks: int) -> None:
        """The next ``ticks`` late ticks in a row do not count towards the LATE_TICKS fault: a
        pause the loop took on purpose in IDLE (a design computed there) leaves the device
        clock a backlog of samples to serve late.  Any tick on time ends the excuse."""
        self.consecutive_late = min(self.consecutive_late, 0) - max(0, int(ticks))


class Recorder:
    """A telemetry sink that keeps every block (simulations, tests)."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []

    def __call__(self, block: np.ndarray) -> None:
        self.blocks.append(block)

    def samples(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else np.zeros(0)
