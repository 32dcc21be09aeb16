"""The identification procedure on the simulated rig: the same experiment and fit as
`gripperctl identify` (gripperd/identification_run.py), driven through the lockstep harness,
with the rig's true small-signal figures beside the fitted ones (`gripperd simulate identify`).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from gripperd.config import Config
from gripperd.harness import LockstepHarness
from gripperd.identification_run import (
    DEFAULT_GRIP_N,
    DEFAULT_HOLD_S,
    DEFAULT_REPEATS,
    DEFAULT_STEP_V,
    ExperimentError,
    IdentificationRun,
    Plan,
    _first_hit,
    fit,
    release_dip_N,
    run_experiment,
)
from gripperd.physics import published_model
from gripperd.supervisor import CommandError


class SimDriver:
    """The procedure's driver on a LockstepHarness: commands to the supervisor, the engine run
    in chunks of ``CHUNK`` ticks (the daemon polls commands every 20)."""

    CHUNK = 20

    def __init__(self, bench: Any):
        self.b = bench
        self.rate_Hz = bench.cfg.loop.rate_Hz
        self._blocks: list[np.ndarray] = []
        self._seen = 0
        self._rows = 0

    @property
    def sup(self) -> Any:
        """The supervisor the command table's handlers act on (``commands.Host``)."""
        return self.b.engine.sup

    def send(self, cmd: str, **args: float) -> None:
        """One command through the daemon's table and request validation."""
        from gripperd.commands import BY_NAME
        from gripperd.messages import PROTOCOL_VERSION, ProtocolError, parse_request

        try:
            req = parse_request(json.dumps({"v": PROTOCOL_VERSION, "cmd": cmd, **args}).encode())
            BY_NAME[cmd].run(self, req)
        except ProtocolError as exc:
            raise ExperimentError(f"{cmd} refused: {exc.code}: {exc}") from None
        except CommandError as exc:
            raise ExperimentError(f"{cmd} refused: {exc.code}: {exc}") from None

    def _advance(self, ticks: int) -> np.ndarray:
        self.b.run(ticks)
        self.b.engine.flush()
        new = self.b.rec.blocks[self._seen:]
        self._seen = len(self.b.rec.blocks)
        rows = np.concatenate(new) if new else np.zeros(0, self.b.engine.telemetry.dtype)
        self._blocks.append(rows)
        self._rows += rows.size
        return rows

    def last_seq(self) -> int:
        return self._rows - 1

    def wait_for(self, cond: Callable[[np.ndarray], np.ndarray], after_seq: int,
                 limit_ticks: int, what: str) -> int:
        done = 0
        while done < limit_ticks:
            rows = self._advance(self.CHUNK)
            done += rows.size
            seq = _first_hit(rows, cond, after_seq, what)
            if seq is not None:
                return seq
        raise ExperimentError(f"{what} not reached within {limit_ticks / self.rate_Hz:g} s")

    def wait_seq(self, seq: int) -> None:
        if seq > self.last_seq():
            self._advance(seq - self.last_seq())

    def window(self, first: int, last: int) -> np.ndarray:
        rows = np.concatenate(self._blocks)
        self._blocks = [rows]
        return rows[first:last + 1]


def true_modes(rig: Any, cfg: Config) -> list[list[float]]:
    """(Hz, damping) of the rig's own modes: eq 17's on the design-model plant, the linearised
    contact chain's on the truth plant (drivers/truth.py)."""
    if hasattr(rig, "contact_modes"):
        return [[float(f), float(z)] for f, z in rig.contact_modes()]
    return [list(m) for m in published_model(cfg.published_model).modes()]


def identify_in_simulation(cfg: Config, seed: int | None = None, step_V: float = DEFAULT_STEP_V,
                           repeats: int = DEFAULT_REPEATS, hold_s: float = DEFAULT_HOLD_S,
                           grip_N: float = DEFAULT_GRIP_N, **rig_kw: Any) -> IdentificationRun:
    """The experiment on the simulated rig through the loop engine, and the fit; ``truth``
    holds the rig's own small-signal figures over the step applied."""
    b = LockstepHarness.build(cfg, seed, **rig_kw)
    advisories = []
    dip = release_dip_N(cfg, step_V, grip_N, b.rig.static_force)
    if dip < 0.0:
        msg = (f"a {step_V:g} V open-loop down step from a {grip_N * 1e6:g} uN grip would dip to "
               f"{dip * 1e6:.1f} uN: a real jaw would let go of the ball (the simulated rig "
               f"stays in contact); the default step is {DEFAULT_STEP_V:g} V")
        warnings.warn(msg, stacklevel=2)
        advisories.append(msg)
    plan = Plan(step_V=step_V, repeats=repeats, hold_s=hold_s, grip_N=grip_N)
    e = run_experiment(SimDriver(b), plan, cfg.design.operating_voltage_V,
                       2.0 * cfg.design.voltage_bound_V)
    rig = b.rig
    meas = rig.measurement_noise_std_V * cfg.sensing.sensitivity_N_per_V
    inp = math.sqrt(cfg.noise.input_variance_V2) if rig.noise_profile != "none" else 0.0
    result = fit(e, meas, inp, with_truth=True, cfg=cfg)
    v, dv = e.base_voltage_V, e.step_V
    phi = rig.static_force
    h = 1e-3
    truth = {
        "dc_gain_N_per_V": (phi(v + dv) - phi(v)) / dv,
        "tangent_gain_at_base_N_per_V": (phi(v + h) - phi(v)) / h,
        "eq17_dc_gain_N_per_V": published_model(cfg.published_model).dc_gain(),
        "modes": true_modes(rig, cfg),
        "measurement_noise_std_N": meas,
        "plant": cfg.sim.plant,
    }
    return IdentificationRun(result, e, cfg, f"simulation (seed {rig.seed}, {cfg.sim.plant} "
                             f"plant, noise {rig.noise_profile})", truth, bench=b,
                             advisories=advisories)



