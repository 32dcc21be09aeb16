"""JSON Schemas of the wire protocol and of the configuration, generated from the pydantic models.

Requests come from the command table (``gripperd.commands``: one model per command); replies
from the models below, one per command (``REPLIES``; a test checks every command has one and
that real replies of the daemon validate).  ``gripperd schemas`` writes them into docs/:

- ``docs/schemas/request.schema.json``: any request (``cmd`` is the discriminator);
- ``docs/schemas/request.<cmd>.schema.json`` and ``reply.<cmd>.schema.json`` for each command;
- ``docs/schemas/reply.error.schema.json``: a refused request;
- ``docs/schemas/status.schema.json``: the status object (the ``STS\\0`` frames' JSON);
- ``docs/config.schema.json``: a configuration file, for editors (every key, type, range and
  allowed value; no key is required, since a file that ``extends`` another sets only some:
  ``gripperd config check FILE`` checks a whole chain).

Replies allow fields beyond those listed (a newer daemon may add some): a client ignores what it
does not know.  ``gripperd schemas --check`` exits 1 when a committed file is stale.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from gripperd.commands import BY_NAME, TABLE, RequestId
from gripperd.config import Config
from gripperd.messages import Request

DRAFT = "https://json-schema.org/draft/2020-12/schema"
DOCS_DIR = Path(__file__).resolve().parent.parent / "docs"
STATES = Literal["IDLE", "TARE", "APPROACH", "GRIP", "RELEASE", "ESTOP", "FAULT"]
Number = float | None  # JSON has no NaN: a figure that is not finite is null


class _Open(BaseModel):
    """A reply object: fields beyond these may appear and are to be ignored."""

    model_config = ConfigDict(extra="allow")


class Envelope(_Open):
    """Every reply: the protocol version and the request's ``id`` (null when unreadable)."""

    v: Literal[1]
    id: RequestId = None


class Ok(Envelope):
    """A served request."""

    ok: Literal[True]


class ErrorDetail(_Open):
    code: str = Field(description="machine-readable reason: bad_json, bad_request, bad_version, "
                                  "unknown_command, too_large, bad_value, out_of_range, "
                                  "bad_state, latched, ... (docs/protocol.md)")
    message: str


class ErrorReply(Envelope):
    """A refused request: nothing changed."""

    ok: Literal[False]
    error: ErrorDetail


class LoopHealth(_Open):
    rate_Hz: float
    clock: str
    ticks: int
    late_ticks: int
    missed_deadlines: int
    consecutive_late: int
    lateness_p99_s: Number = None
    lateness_max_s: Number = None
    compute_p50_s: Number = None
    compute_p99_s: Number = None
    compute_max_s: Number = None
    degraded: bool


class ModelInfo(_Open):
    """The design model in use: the configuration's, or one loaded by ``load_model``."""

    source: Literal["configured", "loaded"]
    modes: list[list[float]] = Field(description="(frequency Hz, damping ratio) of each mode")
    dc_gain_N_per_V: float


class Status(_Open):
    """The status object: the ``status`` reply's payload and each ``STS\\0`` frame."""

    state: STATES
    fault: str
    tared: bool
    tick: int
    t_s: float
    reference_N: Number
    target_N: Number
    force_meas_N: Number
    force_est_N: Number = Field(description="null outside GRIP")
    voltage_V: Number
    amplifier_enabled: bool
    loop: LoopHealth
    hardening: dict[str, str]
    version: str
    model: Literal["configured", "loaded"] | None = Field(
        default=None, description="the design model in use (describe: its modes)")


class Histogram(_Open):
    n: int | None = None
    p50_s: Number = None
    p99_s: Number = None
    p999_s: Number = None
    max_s: Number = None
    mean_s: Number = None


class Stats(_Open):
    lateness: Histogram = Field(description="empty without the host clock")
    compute: Histogram
    housekeeping: Histogram
    counters: dict[str, int]
    loop: LoopHealth
    daq: dict[str, Any] | None = Field(description="the bench DAQ link's counters; null "
                                                   "without one")


class Describe(_Open):
    version: str
    rate_Hz: float
    n_states: int
    columns: list[str] = Field(description="telemetry columns, in order")
    column_descriptions: dict[str, str]
    config_toml: str
    config_json: dict[str, Any]
    design: dict[str, Any]
    started_at: str = Field(description="ISO 8601, UTC")
    rig: str
    model: ModelInfo | None = None


class ModelChange(_Open):
    """``load_model`` and ``revert_model``: the state, the design model now in use, and how
    long the loop's thread spent computing it (the loop misses its deadlines meanwhile)."""

    state: STATES
    model: ModelInfo
    design_s: float


class Limits(_Open):
    voltage_max_V: float
    slew_V_per_s: float
    approach_slew_V_per_s: float
    force_max_N: float
    force_ramp_N_per_s: float
    hold_voltage_max_V: float


class Version(_Open):
    version: str
    protocol: int


class StateChange(_Open):
    """A state-changing command: the state after it."""

    state: STATES


def _reply(name: str, payload: type[BaseModel]) -> type[BaseModel]:
    doc = f"Reply to '{name}' when served. {payload.__doc__ or ''}".strip()
    return type(f"{''.join(p.capitalize() for p in name.split('_'))}Reply", (Ok, payload),
                {"__doc__": doc, "__module__": __name__})


_PAYLOADS: dict[str, type[BaseModel]] = {"status": Status, "stats": Stats,
                                         "describe": Describe, "limits": Limits,
                                         "version": Version, "load_model": ModelChange,
                                         "revert_model": ModelChange}
REPLIES: dict[str, type[BaseModel]] = {
    c.name: _reply(c.name, _PAYLOADS.get(c.name, StateChange if not c.query else _Open))
    for c in TABLE}
"""The reply model of each command of the table (success; a refusal is ``ErrorReply``)."""

_REQUEST: TypeAdapter[Any] = TypeAdapter(Request)


def _schema(title: str, schema: dict[str, Any], description: str | None = None
            ) -> dict[str, Any]:
    out = {"$schema": DRAFT, **schema, "title": title}
    if description:
        out["description"] = description
    return out


def _drop_required(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _drop_required(v) for k, v in node.items() if k != "required"}
    if isinstance(node, list):
        return [_drop_required(v) for v in node]
    return node


def config_schema() -> dict[str, Any]:
    """The configuration file's schema, for editors: no key required (``extends``)."""
    schema = Config.model_json_schema(mode="validation")
    schema["properties"].pop("source_text", None)
    schema["properties"] = {"extends": {
        "type": "string", "title": "Extends",
        "description": "another configuration file (relative to this one) loaded first; this "
                       "file's tables are merged over it key by key"},
        **schema["properties"]}
    return _schema("gripperd configuration", _drop_required(schema),
                   "A gripperd configuration file (TOML). SI units in every field name. "
                   "Validate a whole extends chain with 'gripperd config check FILE'.")


def protocol_schemas() -> dict[str, dict[str, Any]]:
    """File name -> schema, for docs/schemas/."""
    out: dict[str, dict[str, Any]] = {
        "request.schema.json": _schema(
            "gripperd request", _REQUEST.json_schema(),
            "Any request of protocol version 1: one JSON object per message"),
        "reply.error.schema.json": _schema("gripperd error reply", ErrorReply.model_json_schema()),
        "status.schema.json": _schema("gripperd status", Status.model_json_schema()),
    }
    for c in TABLE:
        out[f"request.{c.name}.schema.json"] = _schema(
            f"gripperd request '{c.name}'", BY_NAME[c.name].model.model_json_schema(), c.help)
        out[f"reply.{c.name}.schema.json"] = _schema(
            f"gripperd reply to '{c.name}'", REPLIES[c.name].model_json_schema())
    return out


def _text(schema: dict[str, Any]) -> str:
    return json.dumps(schema, indent=2, ensure_ascii=False, sort_keys=False) + "\n"


def generated(docs: Path = DOCS_DIR) -> dict[Path, str]:
    """Every generated file under ``docs`` with its text."""
    files = {docs / "config.schema.json": _text(config_schema())}
    files.update({docs / "schemas" / name: _text(s) for name, s in protocol_schemas().items()})
    return files


def stale(docs: Path = DOCS_DIR) -> list[Path]:
    """Generated files that are missing or differ, and files in docs/schemas/ no command has."""
    files = generated(docs)
    out = [p for p, text in files.items()
           if not p.exists() or p.read_text(encoding="utf-8") != text]
    extra = sorted(set((docs / "schemas").glob("*.json")) - set(files))
    return out + extra


def write(docs: Path = DOCS_DIR) -> list[Path]:
    """Write every generated file (and remove stale ones in docs/schemas/); returns those
    written."""
    written = []
    (docs / "schemas").mkdir(parents=True, exist_ok=True)
    for p in stale(docs):
        text = generated(docs).get(p)
        if text is None:
            p.unlink()
        else:
            p.write_text(text, encoding="utf-8")
        written.append(p)
    return written
