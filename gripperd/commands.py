"""The command table: every request the daemon serves, in one entry each.

An entry holds the command's name, its help (gripperctl's and the docs' one line), its
arguments (the request model is generated from them: strict types, nothing else allowed), how
the daemon serves it, and how gripperctl takes its argument.  The daemon, the simulated driver of
the identification procedure and gripperctl all read this table; ``messages.parse_request``
validates against the union of its request models.  Adding a command is one entry here, the
method that does the work (usually on the Supervisor; the design model's on the daemon) and its
section in docs/protocol.md.

Argument types are strict: a force is a JSON number (``false`` or ``"1e-5"`` is refused), a flag
is a JSON boolean (``"yes"`` is refused), and no number may be NaN or infinite.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, create_model

from gripperd import __version__

StrictFinite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
StrictBool = Annotated[bool, Field(strict=True)]
RequestId = Annotated[int, Field(strict=True)] | Annotated[str, Field(strict=True,
                                                                     max_length=128)] | None


MAX_MODEL_STATES = 16
"""The largest design model a ``load_model`` request may carry (the request is at most 4096
bytes anyway: a 4-state model at full precision takes ~700)."""
StrictRow = Annotated[list[StrictFinite], Field(min_length=1, max_length=MAX_MODEL_STATES)]


class ModelArgument(BaseModel):
    """A design model: the ``[published_model]`` table of a proposal (``gripperctl identify
    --out``), eq 17's discrete state-space form.  Shapes, stability and the sample rate are
    checked by the daemon (gripperd/retune.py), not here."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    sample_rate_Hz: StrictFinite
    A: Annotated[list[StrictRow], Field(min_length=1, max_length=MAX_MODEL_STATES)]
    B: StrictRow
    C: StrictRow


class RequestBase(BaseModel):
    """Fields every request carries: the protocol version and an optional id (echoed)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    v: Literal[1]
    id: RequestId = None


class Host(Protocol):
    """What a command runs against: the daemon (every command) or a simulated driver (the
    supervisor's commands only)."""

    sup: Any

    def status(self) -> dict[str, Any]: ...

    def stats_reply(self, reset: bool) -> dict[str, Any]: ...

    def describe(self) -> dict[str, Any]: ...

    def load_model(self, model: dict[str, Any]) -> dict[str, Any]: ...

    def revert_model(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class CliArg:
    """gripperctl's positional argument for a request field: ``FORCE`` parsed with units."""

    field: str
    metavar: str
    unit: Literal["force", "voltage"]
    help: str


@dataclass(frozen=True)
class Command:
    """One command: ``run(host, request)`` returns the reply's payload, or None for a command
    that changes the state (the reply then carries the state after it, and it is logged)."""

    name: str
    help: str
    run: Callable[[Host, Any], dict[str, Any] | None]
    fields: tuple[tuple[str, Any, Any], ...] = ()  # (name, type, default or ... if required)
    cli: CliArg | None = None
    query: bool = False  # answers without changing anything (not logged)

    @property
    def model(self) -> type[RequestBase]:
        return _MODELS[self.name]


TABLE: tuple[Command, ...] = (
    Command("status", "state, forces, voltage and loop health of the daemon",
            lambda h, r: h.status(), query=True),
    Command("stats", "the daemon's loop and timing statistics (reset=true starts them afresh)",
            lambda h, r: h.stats_reply(r.reset), fields=(("reset", StrictBool, False),),
            query=True),
    Command("describe", "configuration, design gains, telemetry columns and version",
            lambda h, r: h.describe(), query=True),
    Command("version", "the daemon's software and protocol versions",
            lambda h, r: {"version": __version__, "protocol": 1}, query=True),
    Command("limits", "the limits the daemon enforces: voltage, slew, force, reference ramp",
            lambda h, r: h.sup.limits(), query=True),
    Command("grip", "close on the object and hold FORCE (tares first if never tared)",
            lambda h, r: h.sup.cmd_grip(r.force_N), fields=(("force_N", StrictFinite, ...),),
            cli=CliArg("force_N", "FORCE", "force",
                       "grip force, e.g. 10uN, 10µN, 0.01mN or 10e-6")),
    Command("setpoint", "change the force reference while gripping",
            lambda h, r: h.sup.cmd_setpoint(r.force_N), fields=(("force_N", StrictFinite, ...),),
            cli=CliArg("force_N", "FORCE", "force", "new force reference, e.g. 12uN or 12e-6")),
    Command("release", "ramp the jaws open (to 0 V) and return to IDLE",
            lambda h, r: h.sup.cmd_release()),
    Command("tare", "zero the force sensor (only in IDLE, jaws open)",
            lambda h, r: h.sup.cmd_tare()),
    Command("estop", "emergency stop: 0 V at once, amplifier off, latched until reset "
            "(software stop; not a substitute for the bench's hardware E-stop)",
            lambda h, r: h.sup.cmd_estop()),
    Command("reset", "clear a latched ESTOP or FAULT and return to IDLE",
            lambda h, r: h.sup.cmd_reset()),
    Command("move", "ramp the actuator open loop to VOLTS and hold it (bench check; no force "
            "control)", lambda h, r: h.sup.cmd_move(r.voltage_V),
            fields=(("voltage_V", StrictFinite, ...),),
            cli=CliArg("voltage_V", "VOLTS", "voltage", "actuator voltage, e.g. 30, 30V or 500mV")),
    Command("hold_voltage", "while gripping: hold V_in0 + DV open loop, the estimator running "
            "(Fig 11)", lambda h, r: h.sup.cmd_hold_voltage(r.dv_V),
            fields=(("dv_V", StrictFinite, ...),),
            cli=CliArg("dv_V", "DV", "voltage", "voltage step from V_in0, e.g. 5V or -5V")),
    Command("load_model", "in IDLE: adopt a proposal's [published_model] as the design "
            "model and run its design (computed at once: the loop misses deadlines meanwhile)",
            lambda h, r: h.load_model(r.model.model_dump()),
            fields=(("model", ModelArgument, ...),)),
    Command("revert_model", "in IDLE: back to the configured design model and design",
            lambda h, r: h.revert_model()),
)

BY_NAME: dict[str, Command] = {c.name: c for c in TABLE}
COMMANDS: tuple[str, ...] = tuple(c.name for c in TABLE)


def _model(c: Command) -> type[RequestBase]:
    name = "".join(p.capitalize() for p in c.name.split("_")) + "Request"
    fields: dict[str, Any] = {"cmd": (Literal[c.name], ...)}
    fields.update({f: (t, d) for f, t, d in c.fields})
    model = create_model(name, __base__=RequestBase, __doc__=c.help, **fields)
    return model


_MODELS: dict[str, type[RequestBase]] = {c.name: _model(c) for c in TABLE}
REQUEST_MODELS: tuple[type[RequestBase], ...] = tuple(_MODELS.values())
