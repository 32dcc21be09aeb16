"""The loop engine: late ticks and driver errors end in FAULT at 0 V; telemetry blocks."""

import math

import numpy as np

from gripperd.drivers.hal import DriverError, Rig
from gripperd.drivers.sim import SimRig
from gripperd.engine import LoopEngine, Recorder
from gripperd.safety import Fault
from gripperd.supervisor import State


class LateClock:
    """Wraps the sim clock; reports every tick from ``late_from`` on as two periods late."""

    lockstep = False  # a paced clock: the engine judges its lateness

    def __init__(self, inner, late_from: int):
        self.inner, self.late_from = inner, late_from
        self.period_s = inner.period_s
        self.late_after_s = inner.period_s
        self.k = -1

    def wait(self):
        self.k = self.inner.wait()
        return self.k

    def lateness_s(self):
        return 2 * self.period_s if self.k >= self.late_from else 0.0


def _gripping(cfg, clock_factory=None, rig_patch=None):
    sim = SimRig(cfg, seed=1)
    rig = sim.as_rig()
    if clock_factory is not None:
        rig = Rig(clock_factory(rig.clock), rig.readout, rig.amplifier, rig.interferometer)
    rec = Recorder()
    eng = LoopEngine(cfg, rig, sink=rec)
    eng.sup.cmd_grip(10e-6)
    eng.run(20_000, until=lambda: eng.sup.state == State.GRIP)
    assert eng.sup.state == State.GRIP
    return sim, eng, rec


def test_consecutive_late_ticks_fault(sim_cfg):
    sim, eng, _ = _gripping(sim_cfg, lambda c: LateClock(c, late_from=10**9))
    eng.rig.clock.late_from = eng.rig.clock.k + 1
    n = sim_cfg.loop.late_ticks_fault
    eng.run(n - 1)
    assert eng.sup.state == State.GRIP and eng.consecutive_late == n - 1
    eng.run(1)
    assert eng.sup.state == State.FAULT and eng.sup.fault == Fault.LATE_TICKS
    eng.run(5)
    assert sim.amplifier.read_monitor() == 0.0 and not sim.amplifier.enabled


def test_driver_error_faults_and_keeps_running(sim_cfg):
    sim, eng, rec = _gripping(sim_cfg)
    real = sim.readout.read_vout
    calls = {"n": 0}

    def flaky():
        calls["n"] += 1
        if calls["n"] == 3:
            raise DriverError("DAQ went away")
        return real()

    eng.rig = Rig(eng.rig.clock, type("R", (), {"read_vout": staticmethod(flaky),
                                                "adc_min_V": 0.0, "adc_max_V": 5.0})(),
                  eng.rig.amplifier, eng.rig.interferometer)
    eng.run(10)
    assert eng.sup.state == State.FAULT and eng.sup.fault == Fault.DRIVER
    assert eng.driver_errors == 1
    assert eng.last_driver_error == "DAQ went away"  # the daemon's FAULT log line says it
    assert sim.amplifier.read_monitor() == 0.0
    eng.flush()
    data = rec.samples()
    bad = data[np.isnan(data["vout_V"])]
    assert bad.size == 1 and bad["voltage_cmd_V"][0] == 0.0


def test_telemetry_blocks_are_contiguous_and_complete(sim_cfg):
    _, eng, rec = _gripping(sim_cfg)
    eng.run(1000)
    eng.flush()
    data = rec.samples()
    assert data.size == eng.ticks
    assert np.all(np.diff(data["seq"]) == 1) and data["seq"][0] == 0
    assert all(b.size <= sim_cfg.loop.telemetry_block for b in rec.blocks)
    grip = data[data["state"] == State.GRIP]
    assert np.all(np.isfinite(grip["force_est_N"]))
    assert math.isnan(data["force_est_N"][0])
