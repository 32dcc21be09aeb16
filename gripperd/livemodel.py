"""The design model of the running daemon: ``load_model`` and ``revert_model``
(gripperd/commands.py, docs/protocol.md).

``load_model`` carries a proposal's ``[published_model]`` table (``gripperctl identify --out``);
``LiveModel.load`` adopts it over the daemon's configuration exactly as ``gripperd design
--model`` does (``retune.adopt_model``: finite, the shapes, a stable A, the loop's sample rate, a
design that computes), computes the design and swaps it into the engine
(``LoopEngine.use_design``); ``revert`` goes back to the configured design, the very one the
daemon started with (the same ``Design`` object: the same gains, exactly).

Both run in IDLE only (``Supervisor.use_compensator``), where the swap is bumpless: IDLE
commands 0 V with the amplifier off and runs no estimator, and GRIP entry restarts the estimator
from the steady state of the voltage then applied, so nothing of the old estimator carries over.
The daemon has one thread (docs/architecture.md): the design is computed in the command's
handler, between two chunks of ticks, and the loop misses its deadlines meanwhile (~5 ms for the
paper's design, ~0.1 s for the default one; the reply's ``design_s`` says how long it took).  In
IDLE that costs nothing but the ticks: the host clock skips them (``missed_deadlines``) and the
late ticks the device clock then serves from its backlog are excused from the LATE_TICKS fault
(``LoopEngine.excuse_late``).  At most one swap per ``MODEL_SWAP_INTERVAL_S`` of loop time keeps
what a client can cost bounded.  A refusal changes nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gripperd.config import Config
from gripperd.design import Design
from gripperd.engine import LoopEngine
from gripperd.retune import ModelError, adopt_model, check_proposal, model_summary, model_toml
from gripperd.supervisor import CommandError, State

MODEL_SWAP_INTERVAL_S = 1.0
"""At most one ``load_model`` or ``revert_model`` that computes per this much loop time."""
SEPARATOR = "# ---- load_model"
"""The line before the loaded model's TOML in ``describe``'s ``config_toml`` (the separator of
an ``extends`` chain's files: the text reads as the configuration in use)."""


@dataclass(frozen=True)
class Change:
    """What a model command did: its reply's payload, and for a swap the log line's fields
    (old and new model, the time it took); ``log`` is None when nothing changed."""

    reply: dict[str, Any]
    log: dict[str, Any] | None


class LiveModel:
    """The design model in use on a daemon's engine: the configured one or a loaded one.

    ``info`` is what ``status`` and ``describe`` show (``retune.model_summary``: source
    ``configured`` or ``loaded``, modes, DC gain); ``on_swap`` is called after each swap, inside
    the time measured (the daemon rebuilds its describe payload there).
    """

    def __init__(self, cfg: Config, engine: LoopEngine,
                 on_swap: Callable[[], None] | None = None):
        self.cfg = cfg
        self.engine = engine
        self.on_swap = on_swap
        self.info = model_summary(cfg, "configured")
        # the configured engine configuration, design and summary, while another is loaded
        self._configured: tuple[Config, Design, dict[str, Any]] | None = None
        self._last_tick: int | None = None  # engine tick of the last swap that computed

    @property
    def loaded(self) -> bool:
        return self._configured is not None

    def load(self, model: dict[str, Any], stalled_s: float = 0.0) -> Change:
        """``load_model``: ``model`` (a ``[published_model]`` table) as the design model."""
        t0 = self._check("load_model", stalled_s)
        cfg = self.cfg
        try:
            check_proposal(cfg, model)  # cheap: refused before any design is computed
            self._last_tick = self.engine.ticks
            new, d = adopt_model(cfg, {"published_model": model})
        except ModelError as exc:
            raise CommandError("bad_model", str(exc)) from None
        new = new.model_copy(update={
            "source_text": f"{cfg.source_text}\n{SEPARATOR}\n{model_toml(model)}"})
        return self._swap("load_model", new, d, model_summary(new, "loaded"), t0)

    def revert(self, stalled_s: float = 0.0) -> Change:
        """``revert_model``: back to the configured design (nothing to do when in use)."""
        if self._configured is None:  # in use: nothing to compute (IDLE or not)
            self._check("revert_model", stalled_s, interval=False)
            return Change(self._reply(0), None)
        t0 = self._check("revert_model", stalled_s)
        self._last_tick = self.engine.ticks
        cfg, d, info = self._configured
        return self._swap("revert_model", cfg, d, info, t0)

    def _check(self, cmd: str, stalled_s: float, interval: bool = True) -> int:
        """CommandError unless a design may be swapped now: in IDLE, between two chunks of
        ticks (not from inside a stalled DAQ's wait), and (``interval``) not within
        ``MODEL_SWAP_INTERVAL_S`` of loop time of the last swap.  Returns the time (ns) the
        work starts."""
        self.engine.sup.check_idle(cmd)
        if stalled_s > 0.0:
            raise CommandError("bad_state", f"{cmd} not while the DAQ stalls (no sample for "
                               f"{stalled_s:.3f} s)")
        if interval and self._last_tick is not None:
            wait_s = (MODEL_SWAP_INTERVAL_S
                      - (self.engine.ticks - self._last_tick) * self.engine.period_s)
            if wait_s > 0.0:
                raise CommandError("rate_limited", f"one load_model or revert_model per "
                                   f"{MODEL_SWAP_INTERVAL_S:g} s of loop time: try again in "
                                   f"{wait_s:.2f} s")
        return time.monotonic_ns()

    def _swap(self, cmd: str, cfg: Config, d: Design, info: dict[str, Any], t0: int) -> Change:
        engine = self.engine
        configured = (engine.cfg, engine.design, self.info)
        try:
            engine.use_design(cfg, d)
        except ValueError as exc:  # a design of another size (the telemetry's columns)
            raise CommandError("bad_model", str(exc)) from None
        old, self.info = self.info, info
        if info["source"] == "configured":
            self._configured = None
        elif self._configured is None:
            self._configured = configured
        if self.on_swap is not None:
            self.on_swap()
        spent_ns = time.monotonic_ns() - t0
        # the ticks this took are served late by the device clock (its backlog): not a fault
        missed = -(-spent_ns // max(1, round(engine.period_s * 1e9)))
        engine.excuse_late(2 * missed + engine.cfg.api.poll_every_ticks)
        return Change(self._reply(spent_ns),
                      {"cmd": cmd, "old": old, "new": info, "design_s": spent_ns * 1e-9,
                       "tick": engine.ticks})

    def _reply(self, spent_ns: int) -> dict[str, Any]:
        return {"state": State(self.engine.sup.state).name, "model": self.info,
                "design_s": spent_ns * 1e-9}
