"""The lockstep harness: a simulated rig, the loop engine on it and a recorder of its telemetry.

Every simulated experiment (``gripperd simulate``, the studies, the simulated identification,
the benchmarks and the tests) builds one of these and drives the supervisor through it; the
engine is the daemon's, only the clock is the simulated one (the plant advances one sample per
tick, as fast as the CPU goes, deterministic from the seed).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gripperd.config import Config
from gripperd.drivers.sim import SimRig
from gripperd.engine import LoopEngine, Recorder
from gripperd.supervisor import State


@dataclass
class ScenarioResult:
    """What an experiment hands the command line: figures, their text, the samples."""

    summary: dict[str, Any]
    text: str
    samples: np.ndarray = field(repr=False)


@dataclass
class LockstepHarness:
    """A rig, the engine on it and the recorder of its telemetry."""

    cfg: Config
    rig: SimRig
    engine: LoopEngine
    rec: Recorder
    engine_s: float = 0.0

    @classmethod
    def build(cls, cfg: Config, seed: int | None, **rig_kw: Any) -> LockstepHarness:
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

    def finish(self, summary: dict[str, Any], text: str, data: np.ndarray) -> ScenarioResult:
        """The result, with the engine's speed: ticks run, time inside it, ticks per second."""
        ticks = self.engine.ticks
        rate_Hz = self.cfg.loop.rate_Hz
        rate = ticks / self.engine_s if self.engine_s > 0 else float("nan")
        summary.update(ticks=ticks, engine_s=self.engine_s, ticks_per_s=rate,
                       real_time_factor=rate / rate_Hz)
        text += (f"\n  engine         {ticks} ticks ({ticks / rate_Hz:.3f} s of rig time)"
                 f" in {self.engine_s:.3f} s: {rate:,.0f} ticks/s ({rate / rate_Hz:.1f}x"
                 " real time)")
        return ScenarioResult(summary, text, data)
