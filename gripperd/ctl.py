"""`gripperctl`: command-line client of a running gripperd (status, grip, monitor, record, ...).

Exit status: 0 success; 1 other failure (protocol mismatch, ...); 2 usage or value error;
3 the daemon refused the command; 4 no answer (timeout, daemon not running); 5 ``record`` lost
samples (without ``--allow-gaps``); 130 interrupted (Ctrl-C).  Every failure is one line on
stderr, ``gripperctl: error: ...``.  ``--json`` prints one JSON object on stdout.  Values go over
the wire in SI units (``force_N``, ``voltage_V``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TextIO

import numpy as np
import zmq

from gripperd import __version__
from gripperd.client import (
    Client,
    ClientError,
    DaemonError,
    DaemonTimeout,
    SequenceTracker,
    TelemetrySubscriber,
)
from gripperd.commands import TABLE, Command
from gripperd.endpoints import (
    ENV_COMMAND,
    ENV_CURVE_CLIENT,
    ENV_CURVE_SERVER,
    ENV_TELEMETRY,
    client_command_endpoint,
    client_telemetry_endpoint,
)
from gripperd.messages import TOPIC_TELEMETRY, ProtocolError
from gripperd.units import (
    format_duration,
    format_force,
    format_voltage,
    parse_force,
    parse_voltage,
)

if TYPE_CHECKING:
    from gripperd.recording import Capture

PROG = "gripperctl"
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_REFUSED, EXIT_TIMEOUT = 0, 1, 2, 3, 4
EXIT_GAPS, EXIT_INTERRUPTED = 5, 130
WAIT_S = 2.0  # monitor: show "waiting for ..." after this long without any frame
TLM_ONLY_REFRESH_S = 0.2  # monitor: refresh rate from telemetry blocks when no status arrives
TELEMETRY_WAIT_S = 2.0  # record: default wait for the first block (and at most between blocks)
PROGRESS_TTY_S = 0.2  # record: redraw interval of the progress line on a terminal
PROGRESS_PLAIN_S = 5.0  # record: interval of plain progress lines when not a terminal
FALLBACK_OPERATING_VOLTAGE_V = 60.0  # plot: V_in0 when the recording's configuration lacks it
_ENVELOPE = ("v", "id", "ok")


class UsageError(Exception):
    """A bad command line or value; exit status 2."""


class CommandFailed(ClientError):
    """A failure whose message says it all (exit status 1)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (raised, so ``main`` decides the exit status)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ----------------------------------------------------------------------------- formatting


def _get(obj: Any, *path: str) -> Any:
    """``obj[path[0]][path[1]]...`` or None when any level is missing."""
    for key in path:
        if not isinstance(obj, dict):
            return None
        obj = obj.get(key)
    return obj


def _text(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value)


def _number(value: Any, fmt: str = "g") -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "-"
    return format(value, fmt)


def format_value(key: str, value: Any) -> str:
    """One value for display, its unit read from the key's suffix (``_N``, ``_V``, ``_s``...)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if key.endswith("_N"):
            return format_force(value)
        if key.endswith("_V"):
            return format_voltage(value)
        if key.endswith("_s"):
            return format_duration(value)
        if key.endswith("_Hz"):
            return f"{_number(value)} Hz"
        if key.endswith("_pct"):
            return f"{_number(value, '.3g')} %"
    if isinstance(value, list):
        return ", ".join(_text(v) for v in value) or "-"
    return _text(value)


def _flatten(obj: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    rows: list[tuple[str, Any]] = []
    for key, value in obj.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            rows.extend(_flatten(value, f"{name}."))
        else:
            rows.append((name, value))
    return rows


def format_table(payload: dict[str, Any]) -> str:
    """``key  value`` lines for any reply (nested objects as dotted keys)."""
    rows = [(k, format_value(k.rsplit(".", 1)[-1], v)) for k, v in _flatten(payload)]
    if not rows:
        return "(empty reply)"
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _state_line(s: dict[str, Any]) -> str:
    amp = _get(s, "amplifier_enabled")
    amp_text = "-" if amp is None else ("on" if amp else "off")
    return (f"{_text(_get(s, 'state')):<9} fault {_text(_get(s, 'fault'))}   "
            f"tared {_text(_get(s, 'tared'))}   amplifier {amp_text}")


def _degraded(s: dict[str, Any]) -> str:
    degraded = _get(s, "loop", "degraded")
    return "-" if degraded is None else ("YES" if degraded else "no")


def format_status(s: dict[str, Any], endpoint: str) -> str:
    """Readable summary of a status object; missing keys show as ``-``."""
    loop = _get(s, "loop") or {}
    lines = [
        f"gripperd {_text(_get(s, 'version'))} at {endpoint}",
        f"state       {_state_line(s)}",
        f"force       measured {format_force(_get(s, 'force_meas_N'))}   "
        f"estimated {format_force(_get(s, 'force_est_N'))}   "
        f"reference {format_force(_get(s, 'reference_N'))}   "
        f"target {format_force(_get(s, 'target_N'))}",
        f"voltage     {format_voltage(_get(s, 'voltage_V'))}",
        f"model       {_text(_get(s, 'model'))}",  # configured, or loaded (retune)
        f"noise       at tare {format_force(_get(s, 'tare_noise_N'))} rms   estimator for "
        f"{_number(_get(s, 'estimator_noise_factor'), '.3g')}x the configured variance",
        f"loop        {_number(_get(loop, 'rate_Hz'))} Hz, clock {_text(_get(loop, 'clock'))}, "
        f"tick {_number(_get(s, 'tick'), 'd')}, t {format_duration(_get(s, 't_s'))}, "
        f"degraded {_text(_get(loop, 'degraded'))}",
        f"late ticks  {_number(_get(loop, 'late_ticks'), 'd')} of "
        f"{_number(_get(loop, 'ticks'), 'd')} "
        f"({_number(_get(loop, 'consecutive_late'), 'd')} in a row), "
        f"lateness p99 {format_duration(_get(loop, 'lateness_p99_s'))}, "
        f"max {format_duration(_get(loop, 'lateness_max_s'))}",
        f"compute     p50 {format_duration(_get(loop, 'compute_p50_s'))}, "
        f"p99 {format_duration(_get(loop, 'compute_p99_s'))}, "
        f"max {format_duration(_get(loop, 'compute_max_s'))}",
    ]
    hardening = _get(s, "hardening")
    if isinstance(hardening, dict) and hardening:
        for i, (name, result) in enumerate(hardening.items()):
            lines.append(f"{'hardening' if i == 0 else '':<12}{name}: {_text(result)}")
    else:
        lines.append("hardening   -")
    return "\n".join(lines)


def _json_safe(value: Any) -> Any:
    """Non-finite floats become null so the output is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _payload(reply: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in reply.items() if k not in _ENVELOPE}


def _print_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(_json_safe(obj), allow_nan=False) + "\n")


# ----------------------------------------------------------------------------- commands


def _curve(args: argparse.Namespace) -> tuple[bytes, bytes, bytes] | None:
    """CURVE keys for a tcp endpoint: (server public, client public, client secret)."""
    server = getattr(args, "curve_server_key", None) or os.environ.get(ENV_CURVE_SERVER)
    client = getattr(args, "curve_client_key", None) or os.environ.get(ENV_CURVE_CLIENT)
    if not server and not client:
        return None
    if not (server and client):
        raise UsageError("CURVE needs both --curve-server-key and --curve-client-key")
    from gripperd.security import KeyError_, load_public, load_secret

    try:
        public, secret = load_secret(client)
        return load_public(server), public, secret
    except KeyError_ as exc:
        raise UsageError(str(exc)) from None


def _curve_kw(args: argparse.Namespace) -> dict[str, Any]:
    curve = _curve(args)
    return {"curve": curve} if curve is not None else {}


def _client(args: argparse.Namespace) -> Client:
    try:
        return Client(args.endpoint, timeout_s=args.timeout, curve=_curve(args))
    except zmq.ZMQError as exc:
        raise UsageError(f"cannot use command endpoint {args.endpoint!r}: {exc}") from None


def _subscriber(args: argparse.Namespace, **kw: Any) -> TelemetrySubscriber:
    """The telemetry subscriber for ``--telemetry`` (``kw``: e.g. ``topics``); one line on a bad
    endpoint, like ``_client``."""
    try:
        return TelemetrySubscriber(args.telemetry, **kw, **_curve_kw(args))
    except zmq.ZMQError as exc:
        raise UsageError(f"cannot use telemetry endpoint {args.telemetry!r}: {exc}") from None


def _request(args: argparse.Namespace, cmd: str, **fields: Any) -> dict[str, Any]:
    with _client(args) as client:
        return client.request(cmd, **fields)


def cmd_status(args: argparse.Namespace) -> int:
    payload = _payload(_request(args, "status"))
    if args.json:
        _print_json(payload)
    else:
        print(format_status(payload, args.endpoint))
    return EXIT_OK


def cmd_stats(args: argparse.Namespace) -> int:
    payload = _payload(_request(args, "stats"))
    if args.json:
        _print_json(payload)
    else:
        print(format_table(payload))
    return EXIT_OK


def _done(what: str, reply: dict[str, Any]) -> int:
    state = reply.get("state")
    print(f"{what}: ok" + (f" (state {state})" if isinstance(state, str) else ""))
    return EXIT_OK


def _value(parse: Callable[[str], float], text: str) -> float:
    try:
        return parse(text)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _quantity(kind: str, words: str | list[str]) -> float:
    """A force or a voltage from the command line's words (``10uN``, ``10 uN``, ``10e-6``);
    a unit of the other kind gets a one-line error that says so."""
    text = " ".join(words) if isinstance(words, list) else words
    try:
        return _UNITS[kind][0](text)
    except ValueError as exc:
        other = "voltage" if kind == "force" else "force"
        try:
            _UNITS[other][0](text)
        except ValueError:
            raise UsageError(str(exc)) from None
        example = "10uN or 10e-6" if kind == "force" else "30V or 500mV"
        raise UsageError(f"{text!r} is a {other}, not a {kind}: use e.g. {example}") from None


_UNITS: dict[str, tuple[Callable[[str], float], Callable[[float], str]]] = {
    "force": (parse_force, format_force),
    "voltage": (parse_voltage, format_voltage),
}


def _table_command(command: Command) -> Callable[[argparse.Namespace], int]:
    """gripperctl's subcommand for a command of the daemon's table: its argument parsed with
    units, the request sent, ``<cmd>: ok (state S)`` or the reply as a table (``--json``: the
    reply's payload as one JSON object)."""

    def run(args: argparse.Namespace) -> int:
        fields: dict[str, Any] = {}
        what = command.name
        if command.cli is not None:
            parse, show = _UNITS[command.cli.unit]
            value = _quantity(command.cli.unit, getattr(args, command.cli.field))
            fields[command.cli.field] = value
            what = f"{command.name} {show(value)}"
        payload = _payload(_request(args, command.name, **fields))
        if getattr(args, "json", False):
            _print_json(payload)
            return EXIT_OK
        if command.query:
            print(format_table(payload))
            return EXIT_OK
        return _done(what, payload)

    run.__name__ = f"cmd_{command.name}"
    return run



# ----------------------------------------------------------------------------- monitor


class Screen:
    """Redraws a block of lines in place with ANSI escapes (plain blocks when not a terminal)."""

    def __init__(self, stream: TextIO, ansi: bool):
        self.stream = stream
        self.ansi = ansi
        self.drawn = 0
        self.started = False

    def draw(self, lines: list[str]) -> None:
        if self.ansi:
            width = max(20, shutil.get_terminal_size().columns - 1)
            lines = [line[:width] for line in lines]
            out = "" if self.started else "\x1b[?25l"  # hide the cursor
            if self.drawn:
                out += f"\x1b[{self.drawn}F"  # back to the first line of the last frame
            out += "".join(f"{line}\x1b[K\n" for line in lines) + "\x1b[J"
        else:
            out = "\n".join(lines) + "\n\n"
        self.started = True
        self.drawn = len(lines)
        self.stream.write(out)
        self.stream.flush()

    def close(self) -> None:
        if self.ansi and self.started:
            self.stream.write("\x1b[?25h")  # show the cursor again
            self.stream.flush()


def _stats(values: np.ndarray) -> tuple[float, float] | None:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    return float(finite.mean()), float(finite.std())


def _mean_std(values: np.ndarray) -> str:
    st = _stats(values)
    if st is None:
        return "-"
    return f"{st[0] * 1e6:.2f} \u00b1 {st[1] * 1e6:.2f} \u00b5N"


class MonitorView:
    """What the monitor shows: last status object, last telemetry block, loss counts."""

    def __init__(self, endpoint: str):
        self.endpoint = endpoint
        self.status: dict[str, Any] | None = None
        self.block: np.ndarray | None = None
        self.tracker = SequenceTracker()
        self.bad_frames = 0
        self.last_bad = ""

    def as_json(self) -> dict[str, Any]:
        """The refresh as one object: the last status, the last block's means, the counts."""
        b = self.block
        block = None
        if b is not None and b.size:
            block = {"first_seq": int(b["seq"][0]), "samples": int(b.size),
                     "force_meas_N": (_stats(b["force_meas_N"]) or (None,))[0],
                     "force_est_N": (_stats(b["force_est_N"]) or (None,))[0]}
        t = self.tracker
        return {"status": self.status, "block": block, "received": t.received,
                "lost": t.lost, "restarts": t.restarts, "bad_frames": self.bad_frames}

    def lines(self, idle_s: float, status_age_s: float | None) -> list[str]:
        out = [f"gripperd monitor  {self.endpoint}  (Ctrl-C to quit)"]
        s = self.status
        if s is not None:
            out += [
                f"state    {_state_line(s)}",
                f"force    measured {format_force(_get(s, 'force_meas_N'))}   "
                f"estimated {format_force(_get(s, 'force_est_N'))}   "
                f"reference {format_force(_get(s, 'reference_N'))}",
                f"voltage  {format_voltage(_get(s, 'voltage_V'))}",
                f"loop     degraded {_degraded(s)}   "
                f"late ticks {_number(_get(s, 'loop', 'late_ticks'), 'd')} "
                f"({_number(_get(s, 'loop', 'consecutive_late'), 'd')} in a row)",
                f"timing   lateness p99 {format_duration(_get(s, 'loop', 'lateness_p99_s'))}   "
                f"compute p99 {format_duration(_get(s, 'loop', 'compute_p99_s'))}",
            ]
        if self.block is not None and self.block.size:
            b = self.block
            t = self.tracker
            out += [
                f"block    measured {_mean_std(b['force_meas_N'])}   "
                f"estimated {_mean_std(b['force_est_N'])}",
                f"samples  {b.size} in last block, received {t.received}, lost {t.lost} "
                f"({100.0 * t.loss_fraction:.3f} %)"
                + (f", daemon restarts {t.restarts}" if t.restarts else ""),
            ]
        if self.bad_frames:
            out.append(f"bad frames {self.bad_frames} (last: {self.last_bad})")
        if status_age_s is not None and status_age_s >= WAIT_S and idle_s < WAIT_S:
            out.append(f"status not updated for {status_age_s:.1f} s")
        if idle_s >= WAIT_S:
            out.append(f"waiting for gripperd telemetry at {self.endpoint} ... "
                       f"(nothing for {idle_s:.1f} s)")
        return out


def cmd_monitor(args: argparse.Namespace) -> int:
    view = MonitorView(args.telemetry)
    screen = Screen(sys.stdout, ansi=sys.stdout.isatty() and not args.json)
    refreshes = 0
    received = False
    try:
        sub = _subscriber(args)
        with sub:
            start = last_rx = last_draw = time.monotonic()
            last_status: float | None = None
            while args.count is None or refreshes < args.count:
                wait = max(last_rx, last_draw) + WAIT_S - time.monotonic()
                try:
                    msg = sub.recv(max(0.0, wait) + 1e-3)
                except ProtocolError as exc:
                    view.bad_frames += 1
                    view.last_bad = str(exc)
                    continue
                now = time.monotonic()
                if msg is None:
                    draw = now - last_rx >= WAIT_S and now - last_draw >= WAIT_S
                elif msg[0] == "status":
                    view.status = msg[1]
                    last_rx = last_status = now
                    draw = True
                else:
                    view.block = msg[1]
                    view.tracker.update(msg[1]["seq"])
                    last_rx = now
                    stale = last_status is None or now - last_status >= 1.0
                    draw = stale and now - last_draw >= TLM_ONLY_REFRESH_S
                received = received or msg is not None
                if draw:
                    age = None if last_status is None else now - last_status
                    if args.json:
                        _print_json(view.as_json())
                        sys.stdout.flush()
                    else:
                        screen.draw(view.lines(now - last_rx, age))
                    last_draw = now
                    refreshes += 1
    except KeyboardInterrupt:
        return EXIT_OK
    finally:
        screen.close()
    if not received:
        raise DaemonTimeout(f"no telemetry from gripperd at {args.telemetry} within "
                            f"{time.monotonic() - start:.1f} s: is it running?")
    return EXIT_OK


# ----------------------------------------------------------------------------- wait, scope


WAIT_READY_S = 30.0  # wait ready / recording: default limit (a daemon starts in ~3 s)
WAIT_STATE_S = 10.0  # wait STATE: default limit


def cmd_wait(args: argparse.Namespace) -> int:
    """Until the daemon answers (``ready``), is in a state, or a background ``record`` has its
    first sample (``recording FILE``: the recorder creates FILE then)."""
    from gripperd.api import STATES, Gripper

    what = args.what.upper()
    if what not in (*STATES, "READY", "RECORDING"):
        raise UsageError(f"wait for what? ready, recording FILE or a state ({', '.join(STATES)})"
                         f", not {args.what!r}")
    limit = args.timeout if args.timeout_given else (
        WAIT_STATE_S if what in STATES else WAIT_READY_S)
    deadline = time.monotonic() + limit
    if what == "RECORDING":
        if args.file is None:
            raise UsageError("wait recording needs the recording's FILE.h5")
        path = Path(args.file)
        while not path.exists():
            if time.monotonic() > deadline:
                raise DaemonTimeout(f"no recording {str(path)!r} within {limit:g} s: is "
                                    "'gripperctl record' running?")
            time.sleep(0.02)
        if args.json:
            _print_json({"recording": str(path), "started": True})
        else:
            print(f"recording {path}: started")
        return EXIT_OK
    if args.file is not None:
        raise UsageError(f"wait {args.what}: unexpected {args.file!r}")
    with Gripper(args.endpoint, args.telemetry, timeout_s=min(1.0, limit),
                 curve=_curve(args)) as g:
        status = g.wait_ready(limit)
        if what in STATES:
            status = g.wait_for_state(what, max(0.0, deadline - time.monotonic()))
    if args.json:
        _print_json(dict(status.raw))
    elif what == "READY":
        print(f"ready: gripperd {status.version} at {args.endpoint} (state {status.state})")
    else:
        print(f"{status.state}: reached (force estimated {format_force(status.force_est_N)}, "
              f"reference {format_force(status.reference_N)}, voltage "
              f"{format_voltage(status.voltage_V)})")
    return EXIT_OK


def cmd_scope(args: argparse.Namespace) -> int:
    from gripperd import scope

    if scope.headless() and (args.seconds is None or args.save is None):
        raise UsageError("no display for the scope (matplotlib backend "
                         f"{scope.matplotlib.get_backend()}): give --seconds S and --save "
                         "FILE.png to save a frame")
    save = _writable(Path(args.save)) if args.save is not None else None
    rate = 20000.0
    with _client(args) as client:
        reply = _payload(client.request("describe"))
    if isinstance(reply.get("rate_Hz"), (int, float)) and reply["rate_Hz"] > 0:
        rate = float(reply["rate_Hz"])
    _, result = scope.run(args.telemetry, seconds=args.seconds, save=save,
                          window_s=args.window, rate_Hz=rate, max_points=args.points,
                          curve=_curve(args),
                          telemetry_wait_s=max(TELEMETRY_WAIT_S, args.timeout))
    if args.json:
        _print_json(result.as_dict())
    else:
        print(f"scope: {result.samples} samples ({result.seconds:.2f} s of loop time), lost "
              f"{result.lost}" + (f"; saved {', '.join(result.saved)}" if result.saved else ""))
    return EXIT_OK


# ----------------------------------------------------------------------------- record


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


class RecordProgress:
    """One progress line redrawn in place on a terminal; plain lines every few seconds otherwise.
    """

    def __init__(self, stream: TextIO, ansi: bool, seconds: float, rate_Hz: float):
        self.stream = stream
        self.ansi = ansi
        self.seconds = seconds
        self.rate_Hz = rate_Hz
        self.last = -math.inf
        self.drawn = False

    def line(self, cap: Capture) -> str:
        return (f"recording {cap.covered / self.rate_Hz:.1f} / {self.seconds:g} s   "
                f"samples {cap.received}   lost {cap.lost}")

    def update(self, cap: Capture) -> None:
        now = time.monotonic()
        if now - self.last < (PROGRESS_TTY_S if self.ansi else PROGRESS_PLAIN_S):
            return
        self.last = now
        if self.ansi:
            self.stream.write(f"\r{self.line(cap)}\x1b[K")
        else:
            self.stream.write(self.line(cap) + "\n")
        self.drawn = True
        self.stream.flush()

    def finish(self, cap: Capture) -> None:
        """The final figures; on a terminal the line is ended so later output starts afresh."""
        if self.ansi and self.drawn:
            self.stream.write(f"\r{self.line(cap)}\x1b[K\n")
            self.stream.flush()


def _writable(path: Path) -> Path:
    if path.is_dir():
        raise UsageError(f"cannot write {str(path)!r}: it is a directory")
    if not path.parent.is_dir():
        raise UsageError(f"cannot write {str(path)!r}: no directory {str(path.parent)!r}")
    return path


def _first_block(sub: TelemetrySubscriber, endpoint: str, wait_s: float) -> np.ndarray:
    """The first non-empty telemetry block within ``wait_s``; DaemonTimeout otherwise."""
    deadline = time.monotonic() + wait_s
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            msg = sub.recv(remaining)
        except ProtocolError:
            continue
        if msg is not None and msg[0] == "telemetry" and msg[1].size:
            return msg[1]
    raise DaemonTimeout(f"no telemetry from gripperd at {endpoint} within {wait_s:g} s "
                        "(its command socket answered: is --telemetry right?)")


def _triggered(sub: TelemetrySubscriber, block: np.ndarray, args: argparse.Namespace,
               rate: float, wait_s: float, info: TextIO) -> list[np.ndarray]:
    """The rows a recording starts with: the first block, or with ``--trigger`` the rows from
    ``--pre`` seconds before the trigger (the first change of state or reference, or entering
    a state), however long it takes to come."""
    if args.trigger is None:
        return [block]
    from gripperd.api import STATES

    trigger = args.trigger.upper()
    pre = max(0, round(args.pre * rate))
    print(f"recording from {args.pre:g} s before "
          + ("the first change of state or reference" if trigger == "CHANGE" else
             f"the daemon enters {trigger}") + " ...", file=info, flush=True)
    kept: list[np.ndarray] = []
    prev_state, prev_ref = block["state"][0], block["reference_N"][0]
    last_rx = time.monotonic()
    while True:
        state = np.concatenate([[prev_state], block["state"]])
        if trigger == "CHANGE":
            ref = np.concatenate([[prev_ref], block["reference_N"]])
            hit = np.flatnonzero((np.diff(state) != 0) | (np.diff(ref) != 0))
        else:
            code = STATES.index(trigger)
            hit = np.flatnonzero((state[1:] == code) & (state[:-1] != code))
        kept = [*kept, block]
        if hit.size:
            rows = np.concatenate(kept)
            start = int(block["seq"][hit[0]]) - pre
            return [rows[rows["seq"] >= start]]
        while sum(b.size for b in kept[1:]) > pre:  # what --pre needs, no more
            kept.pop(0)
        prev_state, prev_ref = block["state"][-1], block["reference_N"][-1]
        try:
            msg = sub.recv(PROGRESS_TTY_S)
        except ProtocolError:
            continue
        if msg is not None and msg[0] == "telemetry" and msg[1].size:
            block = msg[1]
            last_rx = time.monotonic()
        elif time.monotonic() - last_rx > wait_s:
            raise DaemonTimeout(f"telemetry from gripperd at {args.telemetry} stopped for "
                                f"{wait_s:g} s before the trigger")


def cmd_record(args: argparse.Namespace) -> int:
    from gripperd import recording

    out = _writable(Path(args.out))
    out.unlink(missing_ok=True)  # replaced: `gripperctl wait recording` waits for the new one
    if args.trigger is not None:
        from gripperd.api import STATES

        if args.trigger.upper() not in ("CHANGE", *STATES):
            raise UsageError(f"--trigger {args.trigger!r}: 'change' or a state "
                             f"({', '.join(STATES)})")
    with _client(args) as client:
        reply = _payload(client.request("describe"))
    try:
        header = recording.header_from_describe(reply, args.seconds, args.telemetry)
    except recording.RecordingError as exc:
        raise CommandFailed(str(exc)) from None
    if header.missing:
        print(f"{PROG}: warning: the daemon's describe reply lacks {', '.join(header.missing)}"
              "; the recording will not carry them", file=sys.stderr)
    rate = header.rate_Hz
    wait_s = args.telemetry_timeout or max(TELEMETRY_WAIT_S, args.timeout)
    sub = _subscriber(args, topics=(TOPIC_TELEMETRY,))
    info = sys.stderr if args.json else sys.stdout  # --json: stdout holds the one object
    progress = RecordProgress(info, info.isatty(), args.seconds, rate)
    with sub:
        try:
            block = _first_block(sub, args.telemetry, wait_s)
        except KeyboardInterrupt:
            print(f"{PROG}: interrupted before any telemetry arrived; nothing written",
                  file=sys.stderr)
            return EXIT_INTERRUPTED
        attrs = {**header.attrs, "record_started_at": recording.utc_now()}
        try:
            writer = recording.RecordingWriter(out, header.dtype, attrs,
                                               recording.chunk_rows(rate))
        except (OSError, recording.RecordingError) as exc:  # DiskFull: nothing written
            raise CommandFailed(f"cannot write {str(out)!r}: {exc}") from None
        cap = recording.Capture(writer, attrs["samples_expected"])
        if not progress.ansi:
            print(f"recording {args.seconds:g} s ({attrs['samples_expected']} samples at "
                  f"{rate:g} Hz) from {args.telemetry} to {out}", flush=True, file=info)
        complete = False
        try:
            try:
                last_rx = time.monotonic()
                for rows in _triggered(sub, block, args, rate, wait_s, info):
                    cap.add(rows)
                while not cap.done:
                    progress.update(cap)
                    try:
                        msg = sub.recv(PROGRESS_TTY_S)
                    except ProtocolError:
                        continue  # its samples show up as a gap
                    if msg is not None and msg[0] == "telemetry":
                        cap.add(msg[1])
                        last_rx = time.monotonic()
                    elif time.monotonic() - last_rx > wait_s:
                        raise DaemonTimeout(
                            f"telemetry from gripperd at {args.telemetry} stopped for "
                            f"{wait_s:g} s; kept {cap.received} samples "
                            f"({cap.covered / rate:.3f} s) in {out}, marked incomplete")
                complete = True
            finally:
                writer.close(complete)
                progress.finish(cap)
        except KeyboardInterrupt:
            print(f"{PROG}: interrupted: kept {cap.covered / rate:.3f} of {args.seconds:g} s "
                  f"({cap.received} samples, lost {cap.lost}) in {out}, marked incomplete",
                  file=sys.stderr)
            return EXIT_INTERRUPTED
        except recording.RecordingError as exc:
            raise CommandFailed(f"{exc}; kept {cap.received} samples in {out}, marked "
                                "incomplete") from None
    if args.json:
        _print_json({"file": str(out), "seconds": cap.covered / rate, "samples": cap.received,
                     "lost_samples": cap.lost, "gaps": writer.n_gaps, "rate_Hz": rate,
                     "complete": True})
    else:
        print(f"recorded {cap.covered / rate:g} s: {cap.received} samples at {rate:g} Hz, "
              f"lost {cap.lost}, to {out}")
    if cap.lost:
        lost = f"lost {_plural(cap.lost, 'sample')} in {_plural(writer.n_gaps, 'gap')}"
        if args.allow_gaps:
            print(f"{PROG}: warning: {lost} (recorded in the file's 'gaps')", file=sys.stderr)
        else:
            print(f"{PROG}: error: {lost} (the file is complete otherwise; --allow-gaps "
                  "accepts this)", file=sys.stderr)
            return EXIT_GAPS
    return EXIT_OK


# ----------------------------------------------------------------------------- plot


def _closed_loop(data: np.ndarray, attrs: dict[str, Any]) -> tuple[Any, str]:
    """grip_summary.reference_steps of the plotted samples (one row per reference change, each
    against its own reference), or None and the reason there is none; and the notes."""
    from gripperd import recording
    from gripperd.supervisor import State

    if not np.any(data["state"] == State.GRIP):
        return None, "no GRIP phase in the plotted samples: no closed-loop figures"
    try:
        cfg = recording.config_from_attrs(attrs)
    except recording.RecordingError as exc:
        return None, f"no closed-loop figures: {exc}"
    from gripperd.actuation import InputMap
    from gripperd.design import design
    from gripperd.grip_summary import reference_steps

    d = design(cfg)
    notes = []
    try:
        kc = json.loads(attrs.get("gains_json") or "{}").get("Kc")
    except (json.JSONDecodeError, AttributeError):
        kc = None
    if kc is not None and not np.allclose(np.ravel(kc), d.Kc.ravel(), rtol=1e-9, atol=0.0):
        notes.append("the design rebuilt from the recorded configuration differs from the "
                     "recorded gains (another gripperd version?); the optimum figures use the "
                     "rebuilt one")
    try:
        table = reference_steps(cfg, data, d, InputMap(cfg))
    except (RuntimeError, ValueError, IndexError) as exc:
        return None, f"no closed-loop figures: {exc}"
    return table, "; ".join([*table.notes, *notes])


def cmd_plot(args: argparse.Namespace) -> int:
    from gripperd import recording
    from gripperd.grip_summary import format_step, format_steps
    from gripperd.plots import plot_grip

    src, out = Path(args.file), _writable(Path(args.out))
    try:
        samples, attrs = recording.read(src)
    except recording.RecordingError as exc:
        raise CommandFailed(str(exc)) from None
    if samples.size == 0:
        raise CommandFailed(f"{src}: the recording holds no samples")
    data = samples.copy()
    data["t_s"] -= data["t_s"][0]  # the time axis (and --window) start at the first sample
    span_s = float(data["t_s"][-1])
    shown, window = data, None
    if args.window is not None:
        t0, t1 = args.window
        if not t1 > t0:
            raise UsageError(f"--window {t0:g} {t1:g}: T1 must be after T0")
        shown = data[(data["t_s"] >= t0) & (data["t_s"] <= t1)]
        if shown.size == 0:
            raise UsageError(f"--window {t0:g} {t1:g} s holds no samples: the recording spans "
                             f"0 to {span_s:.6g} s")
        window = (t0, t1)
    v0 = recording.operating_voltage_V(attrs)
    if v0 is None:
        v0 = FALLBACK_OPERATING_VOLTAGE_V
        print(f"{PROG}: warning: no design.operating_voltage_V in the recorded configuration; "
              f"assuming {v0:g} V", file=sys.stderr)
    complete = attrs.get("complete")
    state = "complete" if complete else "incomplete"
    title = (f"{src.name}: {shown.size} samples, {attrs.get('sample_rate_Hz', 0):g} Hz, "
             f"{state}, lost {attrs.get('lost_samples', 0)}; "
             f"recorded {attrs.get('record_started_at', '?')}")
    table, note = _closed_loop(shown, attrs)
    rows = table.rows if table is not None else []
    try:
        plot_grip(data, out, title=title, operating_voltage_V=v0, window_s=window, steps=rows)
    except OSError as exc:
        raise CommandFailed(f"cannot write {str(out)!r}: {exc}") from None
    if note and not rows:
        print(f"{PROG}: warning: {note}", file=sys.stderr)
    if args.json:
        _print_json({
            "plot": str(out), "file": str(src), "samples": int(shown.size),
            "start_s": float(shown["t_s"][0]), "end_s": float(shown["t_s"][-1]),
            "complete": complete, "lost_samples": attrs.get("lost_samples"),
            "operating_voltage_V": v0, "closed_loop": rows[0] if rows else None,
            "steps": rows, "force_source": None if table is None else table.force_source,
            "note": note or None,
        })
        return EXIT_OK
    print(f"plot {out}: {shown.size} samples, {float(shown['t_s'][0]) * 1e3:.1f} to "
          f"{float(shown['t_s'][-1]) * 1e3:.1f} ms of {src} ({state}, lost "
          f"{attrs.get('lost_samples', 0)})")
    if len(rows) == 1 and rows[0]["force_source"] == "interferometer" and \
            rows[0]["noise_reduction_pct"] is not None:
        # the table of `gripperd simulate step`, without its title line (seed, noise profile)
        r = {k: (math.nan if v is None else v) for k, v in rows[0].items()}
        body = format_step({**r, "seed": None, "noise_profile": None}).splitlines()[1:]
        print(f"closed-loop figures of the reference change at {r['start_s'] * 1e3:.1f} ms "
              "(true force: interferometer)")
        print("\n".join(body))
    elif table is not None and rows:
        print(format_steps(table))
    if note and rows:
        print(f"{PROG}: note: {note}", file=sys.stderr)
    return EXIT_OK


# ----------------------------------------------------------------------------- identify


def cmd_identify(args: argparse.Namespace) -> int:
    from gripperd.identification_run import (
        DEFAULT_STEP_V,
        ExperimentError,
        format_run,
        identify_on_daemon,
    )
    from gripperd.identify import IdentificationError

    step = DEFAULT_STEP_V if args.step is None else _value(parse_voltage, args.step)
    if not (math.isfinite(step) and step > 0):
        raise UsageError(f"--step must be a positive voltage, not {args.step!r}")
    out = _writable(Path(args.out)) if args.out is not None else None
    sub = _subscriber(args, topics=(TOPIC_TELEMETRY,))
    with sub, _client(args) as client:
        try:
            run = identify_on_daemon(client, sub, step_V=step, repeats=args.repeats,
                                     telemetry_wait_s=max(TELEMETRY_WAIT_S, args.timeout))
        except (ExperimentError, IdentificationError) as exc:
            raise CommandFailed(str(exc)) from None
    failed = run.failures()
    if failed:  # the figures for the record, no proposal, one line on stderr, exit status 1
        if args.json:
            _print_json({**run.summary(), "proposal": None})
        else:
            print(format_run(run))
        raise CommandFailed(f"identification refused: {failed[0]}"
                            + (f" (and {len(failed) - 1} more failed checks)"
                               if len(failed) > 1 else ""))
    if out is not None:
        _write_text(out, run.proposal())
    if args.json:
        _print_json({**run.summary(), "proposal": None if out is None else str(out)})
    else:
        print(format_run(run))
        if out is not None:
            print(f"proposal ([published_model]) written to {out}")
    return EXIT_OK


def _write_text(out: Path, text: str) -> None:
    """A proposal file, or one line naming the file and why it cannot be written."""
    try:
        out.write_text(text)
    except OSError as exc:
        raise CommandFailed(f"cannot write {str(out)!r}: {exc}") from None


# ----------------------------------------------------------------------------- retune


MODEL_TIMEOUT_S = 30.0
"""load_model and revert_model: how long to wait at least for the answer (the daemon computes
the design before it answers: ~5 ms for the paper's, ~0.1 s for the default; more on a loaded
host)."""


def _read_proposal(path: Path) -> dict[str, Any]:
    """The ``[published_model]`` table of a proposal file (``gripperctl identify --out``); a
    one-line UsageError naming the file otherwise."""
    import tomllib

    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise UsageError(f"{path}: not UTF-8 text") from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not TOML: {exc}") from None
    pm = table.get("published_model")
    if not isinstance(pm, dict):
        raise UsageError(f"{path}: no [published_model] table (a proposal of 'gripperctl "
                         "identify --out')")
    return pm


def _model_request(client: Client, cmd: str, **fields: Any) -> dict[str, Any]:
    """load_model / revert_model, waiting for the design the daemon computes first."""
    timeout = client.timeout_s
    client.timeout_s = max(timeout, MODEL_TIMEOUT_S)
    try:
        return _payload(client.request(cmd, **fields))
    finally:
        client.timeout_s = timeout


def _modes_text(modes: Any) -> str:
    if not isinstance(modes, list) or not modes:
        return "-"
    return ", ".join(f"{_number(m[0], '.1f')} Hz (zeta {_number(m[1], '.4f')})"
                     for m in modes if isinstance(m, list) and len(m) == 2)


def _model_line(reply: dict[str, Any]) -> str:
    """``<source> model: modes ..., DC gain ...; design computed in X`` of a model reply."""
    m = reply.get("model") if isinstance(reply.get("model"), dict) else {}
    gain = m.get("dc_gain_N_per_V")
    gain_text = "-" if not isinstance(gain, (int, float)) else f"{gain * 1e6:.4f} uN/V"
    spent = reply.get("design_s")
    return (f"{_text(m.get('source'))} model in use: {_modes_text(m.get('modes'))}, DC gain "
            f"{gain_text}; " + (f"design computed in {format_duration(spent)}" if spent else
                                "nothing to compute (it was in use)"))


def cmd_load_model(args: argparse.Namespace) -> int:
    """``load_model`` with a proposal file's ``[published_model]`` (no comparison, no
    confirmation: ``gripperctl retune --from`` shows both first)."""
    pm = _read_proposal(Path(args.proposal))
    with _client(args) as client:
        reply = _model_request(client, "load_model", model=pm)
    if args.json:
        _print_json(reply)
    else:
        print(f"load_model: ok (state {_text(reply.get('state'))}): {_model_line(reply)}")
    return EXIT_OK


def _daemon_config(client: Client) -> Any:
    """The daemon's configuration of the design in use, from ``describe``."""
    from gripperd.config import Config

    describe = _payload(client.request("describe"))
    cfg_json = describe.get("config_json")
    if not isinstance(cfg_json, dict):
        raise CommandFailed("the daemon's describe reply carries no configuration")
    try:
        return Config.model_validate({**cfg_json, "source_text": describe.get("config_toml", "")})
    except ValueError as exc:
        raise CommandFailed(f"the daemon's configuration does not validate here: "
                            f"{str(exc).splitlines()[0]}") from None


def format_compare(figures: dict[str, Any], lost: list[str]) -> str:
    """The running and the proposed design side by side (``retune.compare``), the noise-free
    bounds of the design report, and the verdict of ``retune.verify``."""
    from gripperd.bounds import NOISE_FREE_BOUNDS, SPEC_BOUNDS

    old, new = figures["old"], figures["new"]
    lines = ["  design       running                          proposed",
             f"  DC gain      {old['dc_gain'] * 1e6:<32.4f} {new['dc_gain'] * 1e6:.4f}   uN/V"]
    for j in range(max(len(old["modes"]), len(new["modes"]))):
        cells = []
        for f in (old, new):
            m = f["modes"][j] if j < len(f["modes"]) else None
            cells.append("-" if m is None else f"{m[0]:.1f} Hz, zeta {m[1]:.4f}")
        lines.append(f"  mode {j + 1:<7} {cells[0]:<32} {cells[1]}")
    for b in SPEC_BOUNDS:
        b = NOISE_FREE_BOUNDS.get(b.figure, b)
        if b.figure not in old["closed_loop"]:
            continue
        cells = [_number(None if f["closed_loop"][b.figure] is None
                         else f["closed_loop"][b.figure] * b.scale, ".3f") for f in (old, new)]
        lines.append(f"  {b.label:<12} {cells[0] + ' ' + b.unit:<32} {cells[1] + ' ' + b.unit:<14}"
                     f" noise-free {b.text()}")
    lines.append("  verify       " + (f"the proposed design misses {', '.join(lost)}, which the "
                                      "running one meets" if lost else
                                      "the proposed design keeps every noise-free bound the "
                                      "running one meets"))
    return "\n".join(lines)


def _confirm(question: str, info: TextIO) -> bool:
    print(f"{question} [y/N] ", end="", file=info, flush=True)
    answer = sys.stdin.readline()
    return answer.strip().lower() in ("y", "yes")


def _idle_or_refuse(client: Client) -> None:
    state = _payload(client.request("status")).get("state")
    if state != "IDLE":
        raise CommandFailed(f"the daemon is in {state}, not IDLE: the design model is swapped "
                            "only in IDLE; release first ('gripperctl release'); nothing loaded")


def cmd_retune(args: argparse.Namespace) -> int:
    """identify -> redesign -> verify -> confirm -> load_model (``--from``: a proposal instead
    of the identification; ``--revert``: revert_model)."""
    info = sys.stderr if args.json else sys.stdout  # --json: stdout holds the one object
    if args.revert:
        given = [o for o, v in (("--from", args.from_file), ("--step", args.step),
                                ("--repeats", args.repeats), ("--out", args.out)) if v]
        if given:
            raise UsageError(f"--revert takes no {', '.join(given)}")
        with _client(args) as client:
            reply = _model_request(client, "revert_model")
        if args.json:
            _print_json(reply)
        else:
            print(f"retune --revert: ok (state {_text(reply.get('state'))}): "
                  f"{_model_line(reply)}")
        return EXIT_OK
    if args.from_file is not None and (args.step is not None or args.repeats is not None
                                       or args.out is not None):
        raise UsageError("--step, --repeats and --out are for the identification; --from skips "
                         "it")
    if not args.yes and not sys.stdin.isatty():
        raise UsageError("retune asks before it loads the design and stdin is not a terminal: "
                         "give --yes to load without asking")
    from gripperd.design import design
    from gripperd.retune import ModelError, adopt_model, compare, verify

    pm = _read_proposal(Path(args.from_file)) if args.from_file is not None else None
    step = None
    if args.step is not None:
        step = _value(parse_voltage, args.step)
        if not (math.isfinite(step) and step > 0):
            raise UsageError(f"--step must be a positive voltage, not {args.step!r}")
    out = _writable(Path(args.out)) if args.out is not None else None
    run = None
    with _client(args) as client:
        if pm is None:  # identify: grips, steps, releases
            import tomllib

            from gripperd.identification_run import (
                DEFAULT_REPEATS,
                DEFAULT_STEP_V,
                ExperimentError,
                format_run,
                identify_on_daemon,
            )
            from gripperd.identify import IdentificationError

            with _subscriber(args, topics=(TOPIC_TELEMETRY,)) as sub:
                try:
                    run = identify_on_daemon(
                        client, sub, step_V=DEFAULT_STEP_V if step is None else step,
                        repeats=DEFAULT_REPEATS if args.repeats is None else args.repeats,
                        telemetry_wait_s=max(TELEMETRY_WAIT_S, args.timeout))
                except (ExperimentError, IdentificationError) as exc:
                    raise CommandFailed(str(exc)) from None
            if not args.json:
                print(format_run(run))
            failed = run.failures()
            if failed:
                if args.json:
                    _print_json({"identification": run.summary(), "loaded": False})
                raise CommandFailed(f"identification refused: {failed[0]}"
                                    + (f" (and {len(failed) - 1} more failed checks)"
                                       if len(failed) > 1 else "") + "; nothing loaded")
            text = run.proposal()
            if out is not None:
                _write_text(out, text)
                print(f"proposal ([published_model]) written to {out}", file=info)
            pm = tomllib.loads(text)["published_model"]
        else:
            _idle_or_refuse(client)
        cfg = _daemon_config(client)
        try:
            _, new = adopt_model(cfg, {"published_model": pm})
        except ModelError as exc:
            if args.from_file is not None:
                raise UsageError(f"{args.from_file}: {exc}") from None
            raise CommandFailed(f"the identified model cannot be adopted: {exc}; nothing "
                                "loaded") from None
        old = design(cfg)
        figures, lost = compare(old, new), verify(old, new)
        summary = {"identification": None if run is None else run.summary(),
                   "proposal": args.from_file if out is None else str(out), "model": pm,
                   "compare": figures, "lost_bounds": lost}
        if not args.json:
            print(f"gripperctl retune  (gripperd at {args.endpoint})")
            print(format_compare(figures, lost))
        if lost:
            if args.json:
                _print_json({**summary, "loaded": False})
            raise CommandFailed(f"verify: the proposed design misses {', '.join(lost)} "
                                "(noise-free), which the running one meets; nothing loaded")
        if not args.yes and not _confirm("load the proposed design into the daemon?", info):
            if args.json:
                _print_json({**summary, "loaded": False})
            raise CommandFailed("not loaded: declined")
        _idle_or_refuse(client)
        reply = _model_request(client, "load_model", model=pm)
    if args.json:
        _print_json({**summary, "loaded": True, "reply": reply})
    else:
        print(f"retune: ok (state {_text(reply.get('state'))}): {_model_line(reply)}")
    return EXIT_OK


# ----------------------------------------------------------------------------- calibrate


def cmd_calibrate(args: argparse.Namespace) -> int:
    from gripperd.calibration import (
        CalibrationError,
        Plan,
        calibrate_on_daemon,
        format_calibration,
        proposal_toml,
    )

    max_force = _value(parse_force, args.max_force)
    start = _value(parse_voltage, args.start) if args.start is not None else None
    try:
        plan = Plan(levels=args.points, max_force_N=max_force, hold_s=args.hold, start_V=start)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = _writable(Path(args.out)) if args.out is not None else None
    sub = _subscriber(args, topics=(TOPIC_TELEMETRY,))
    with sub, _client(args) as client:
        try:
            cal = calibrate_on_daemon(client, sub, plan,
                                      telemetry_wait_s=max(TELEMETRY_WAIT_S, args.timeout),
                                      stiffness_uncertainty_N_per_m=args.stiffness_uncertainty)
        except CalibrationError as exc:
            raise CommandFailed(str(exc)) from None
        except ValueError as exc:  # the plan against the daemon's limits
            raise UsageError(str(exc)) from None
    proposal = None
    if out is not None:
        _write_text(out, proposal_toml(cal, cal.cfg, args.extends))
        proposal = str(out)
    if args.json:
        _print_json({**cal.summary(), "proposal": proposal})
    else:
        print(format_calibration(cal))
        if out is not None:
            print(f"proposal ([sensing] S_n and its source) written to {out}")
    return EXIT_OK


# ----------------------------------------------------------------------------- export, send


def cmd_export(args: argparse.Namespace) -> int:
    from gripperd import export

    if args.csv is None and args.netcdf is None:
        raise UsageError("export needs --csv OUT.csv or --netcdf OUT.nc (or both)")
    src = Path(args.file)
    targets = [(Path(o), kind) for o, kind in ((args.csv, "csv"), (args.netcdf, "netcdf"))
               if o is not None]
    for out, _ in targets:
        _writable(out)
    try:
        for out, kind in targets:
            if kind == "csv":
                n = export.write_csv(src, out)
                print(f"exported {n} samples of {src} to {out} (CSV)")
            else:
                engine = export.write_netcdf(src, out)
                print(f"exported {src} to {out} (NetCDF-4, {engine})")
    except export.RecordingError as exc:
        raise CommandFailed(str(exc)) from None
    except OSError as exc:
        raise CommandFailed(f"cannot export {str(src)!r}: {exc}") from None
    return EXIT_OK


def cmd_send(args: argparse.Namespace) -> int:
    """One raw request: the JSON object as given (``v`` and ``id`` filled in), the reply as
    one JSON object on stdout, also when the daemon refuses it (exit status 3)."""
    try:
        obj = json.loads(args.request)
    except json.JSONDecodeError as exc:
        raise UsageError(f"the request is not JSON: {exc}") from None
    if not isinstance(obj, dict) or not isinstance(obj.get("cmd"), str):
        raise UsageError('the request must be a JSON object with a "cmd", e.g. '
                         '\'{"cmd": "grip", "force_N": 1e-05}\'')
    if obj.get("v", 1) != 1 or isinstance(obj.get("v"), bool):
        raise UsageError(f"gripperctl speaks protocol version 1, not v={obj['v']!r}")
    fields = {k: v for k, v in obj.items() if k not in ("v", "id", "cmd")}
    with _client(args) as client:
        try:
            reply = client.request(obj["cmd"], **fields)
        except DaemonError as exc:
            _print_json({"v": 1, "ok": False,
                         "error": {"code": exc.code, "message": exc.message}})
            raise
    _print_json(reply)
    return EXIT_OK


def cmd_completion(args: argparse.Namespace) -> int:
    from gripperd.completion import script

    sys.stdout.write(script(args.shell, build_parser(), PROG))
    return EXIT_OK


# ----------------------------------------------------------------------------- parser


def _seconds(text: str, positive: bool) -> float:
    """A number of seconds from the command line (finite; > 0 when ``positive``)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or (positive and value <= 0):
        kind = "a positive number" if positive else "a number"
        raise argparse.ArgumentTypeError(f"must be {kind} of seconds, not {text!r}")
    return value


def _positive_float(text: str) -> float:
    return _seconds(text, positive=True)


def _finite_float(text: str) -> float:
    return _seconds(text, positive=False)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, not {text!r}")
    return value


def _connection_options(p: argparse.ArgumentParser, suppress: bool) -> None:
    """--endpoint/--telemetry/--timeout, accepted before or after the subcommand."""

    def default(value: Any) -> Any:
        return argparse.SUPPRESS if suppress else value

    p.add_argument("--endpoint", default=default(None), metavar="ENDPOINT",
                   help=f"command socket (default: ${ENV_COMMAND} or the daemon's ipc socket "
                        "in its runtime directory)")
    p.add_argument("--telemetry", default=default(None), metavar="ENDPOINT",
                   help=f"telemetry PUB socket (default: ${ENV_TELEMETRY} or the daemon's ipc "
                        "socket in its runtime directory)")
    p.add_argument("--timeout", type=_positive_float, default=default(None), metavar="SECONDS",
                   help="how long to wait for the daemon's answer (default: 1.0; for 'wait': "
                        "how long to wait in all)")
    p.add_argument("--curve-server-key", default=default(None), metavar="FILE",
                   help=f"tcp with CURVE: the daemon's public .key file (or ${ENV_CURVE_SERVER})")
    p.add_argument("--curve-client-key", default=default(None), metavar="FILE",
                   help=f"tcp with CURVE: this client's .key_secret file (or ${ENV_CURVE_CLIENT})")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG, description="Command-line client of gripperd, the microgripper force "
        "control daemon. Forces accept SI numbers or prefixed units (10e-6, 10uN, 10µN).",
        epilog="exit status: 0 ok, 1 other failure, 2 usage error, 3 refused by the daemon, "
        "4 no answer, 5 record lost samples, 130 interrupted")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    _connection_options(parser, suppress=False)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, func: Callable[[argparse.Namespace], int], help_: str
            ) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        _connection_options(p, suppress=True)
        p.set_defaults(func=func)
        return p

    # their own text (load-model: its argument from a file); the rest generic
    custom = {"status": cmd_status, "stats": cmd_stats, "load_model": cmd_load_model}
    for command in TABLE:
        p = add(command.name.replace("_", "-"),
                custom.get(command.name) or _table_command(command), command.help)
        if command.cli is not None:
            p.add_argument(command.cli.field, metavar=command.cli.metavar, nargs="+",
                           help=command.cli.help + " (a space before the unit is fine)")
        if command.name == "load_model":
            p.add_argument("proposal", metavar="PROPOSAL.toml",
                           help="a proposal with a [published_model] table ('gripperctl "
                                "identify --out'); 'retune --from' compares and asks first")
        p.add_argument("--json", action="store_true",
                       help="one JSON object on stdout (the daemon's reply)")
    p = add("monitor", cmd_monitor,
            "live view of state, forces, voltage and loop health from the telemetry socket")
    p.add_argument("--count", type=_positive_int, default=None, metavar="N",
                   help="stop after N refreshes (for scripts; exit status 4 if nothing arrived)")
    p.add_argument("--json", action="store_true",
                   help="one JSON object per refresh on stdout (JSON lines): status, block, "
                        "counts")
    p = add("wait", cmd_wait,
            "wait until the daemon answers (ready), is in a state (e.g. GRIP), or a 'record' "
            "started in the background has its first sample (recording FILE)")
    p.add_argument("what", metavar="ready|STATE|recording",
                   help="ready, recording, or a state: IDLE TARE APPROACH GRIP RELEASE ESTOP "
                        "FAULT")
    p.add_argument("file", nargs="?", default=None, metavar="FILE.h5",
                   help="for 'recording': the file 'gripperctl record --out' writes")
    p.epilog = (f"--timeout S: how long to wait in all (default: {WAIT_READY_S:g} s for ready "
                f"and recording, {WAIT_STATE_S:g} s for a state).  Exit status 4 when the "
                "daemon never answers, 1 when the state is not reached (or it latched in "
                "ESTOP/FAULT).")
    p.add_argument("--json", action="store_true",
                   help="one JSON object on stdout (the status at that moment)")
    p = add("scope", cmd_scope,
            "live plot of measured, estimated and reference force and the voltage over a "
            "rolling window, state changes marked (space/p: pause, s: save a PNG)")
    p.add_argument("--window", type=_positive_float, default=2.0, metavar="S",
                   help="seconds of loop time shown (default: 2)")
    p.add_argument("--seconds", type=_positive_float, default=None, metavar="S",
                   help="stop after S seconds of loop time (default: until the window closes)")
    p.add_argument("--save", default=None, metavar="FILE.png",
                   help="save the last frame there (and name the frames saved with 's' after "
                        "it); without a display, with --seconds, the headless scope")
    p.add_argument("--points", type=_positive_int, default=2000, metavar="N",
                   help="points drawn per trace (min/max envelope; the window keeps every "
                        "sample; default: 2000)")
    p.add_argument("--json", action="store_true",
                   help="one JSON object on stdout at the end (samples, lost, saved frames)")
    p = add("record", cmd_record,
            "record S seconds of telemetry (every field of every sample, SI units) into an HDF5 "
            "file with the daemon's configuration and gains")
    p.epilog = ("The file covers the S x rate ticks from the first block received; lost samples "
                "are counted from the sequence numbers and stored as gaps.  Ctrl-C keeps a "
                "valid file marked incomplete (exit 130).  Exit status 5 when samples were lost "
                "(unless --allow-gaps), 4 when the daemon or its telemetry does not answer.")
    p.add_argument("--seconds", type=_positive_float, required=True, metavar="S",
                   help="how long to record, in seconds of the daemon's loop time")
    p.add_argument("--out", required=True, metavar="FILE.h5",
                   help="the HDF5 file to write (replaced if it exists)")
    p.add_argument("--json", action="store_true",
                   help="one JSON object on stdout at the end (file, samples, lost); progress "
                        "on stderr")
    p.add_argument("--trigger", default=None, metavar="change|STATE",
                   help="start at the first change of state or reference ('change') or when the "
                        "daemon enters STATE (e.g. GRIP), --pre seconds before it, however late "
                        "it comes: start the recorder, then the command")
    p.add_argument("--pre", type=_finite_float, default=0.2, metavar="S",
                   help="with --trigger: seconds kept before the trigger (default: 0.2)")
    p.add_argument("--allow-gaps", action="store_true",
                   help="exit 0 even if samples were lost (they are still reported and stored)")
    p.add_argument("--telemetry-timeout", type=_positive_float, default=None, metavar="SECONDS",
                   help=f"how long to wait for the first telemetry block, and at most between "
                        f"blocks (default: {TELEMETRY_WAIT_S:g} s, or --timeout if longer)")
    p = add("plot", cmd_plot,
            "plot a recording like the paper's Figs 14/15 (reference, measured, estimated and "
            "interferometer force in \u00b5N, commanded voltage, states as bands, time in ms) and "
            "print its closed-loop figures when it holds a GRIP phase")
    p.add_argument("file", metavar="FILE.h5", help="a recording made by 'gripperctl record'")
    p.add_argument("--out", required=True, metavar="FILE.png", help="the image to write")
    p.add_argument("--window", nargs=2, type=_finite_float, default=None, metavar=("T0", "T1"),
                   help="show only T0 <= t <= T1, in seconds from the recording's first sample "
                        "(relative to its start, like the time axis); the closed-loop figures "
                        "are computed on the same window")
    p.add_argument("--json", action="store_true",
                   help="one JSON object on stdout (plot path, window, closed-loop figures)")
    p = add("identify", cmd_identify,
            "identify the gripped ball's small-signal model in situ: grip, open-loop voltage "
            "steps up from the grip voltage (the estimator running), least-squares output-error "
            "fit of DC gain and modes, fit quality, and a [published_model] proposal; releases "
            "at the end")
    p.add_argument("--step", default=None, metavar="VOLTS",
                   help="the voltage step, e.g. 5, 5V or 5000mV (default: 5 V, as in the "
                        "simulator; the paper used 10 V, whose open-loop down-step overshoots "
                        "below zero force, i.e. would let go of the ball on the bench)")
    p.add_argument("--repeats", type=_positive_int, default=20, metavar="N",
                   help="up/down step pairs, 40 ms per level (default: 20)")
    p.add_argument("--out", default=None, metavar="PROPOSAL.toml",
                   help="write the fitted model as a [published_model] TOML fragment")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p = add("retune", cmd_retune,
            "identify, redesign, verify, load: identify the model in situ (as 'identify': grips "
            "the ball, steps, releases), compute the design on it, compare it with the running "
            "one, and after a confirmation load it into the daemon (load_model, in IDLE only)")
    p.epilog = ("The proposed design must keep every noise-free closed-loop bound the running "
                "one meets (else nothing is loaded, exit 1).  Exit status 1 also when the "
                "identification fails its checks, the answer is not yes, or the daemon is not "
                "IDLE for --from; 2 for a bad proposal file or no terminal without --yes; 3 "
                "when the daemon refuses.")
    p.add_argument("--from", dest="from_file", default=None, metavar="PROPOSAL.toml",
                   help="adopt this proposal ([published_model], e.g. from 'identify --out') "
                        "instead of identifying; the daemon must be IDLE")
    p.add_argument("--revert", action="store_true",
                   help="back to the design model of the daemon's configuration (revert_model; "
                        "in IDLE only)")
    p.add_argument("--yes", action="store_true",
                   help="load without asking (needed when stdin is not a terminal)")
    p.add_argument("--step", default=None, metavar="VOLTS",
                   help="the identification's voltage step (default: 5 V, as 'identify')")
    p.add_argument("--repeats", type=_positive_int, default=None, metavar="N",
                   help="the identification's up/down step pairs (default: 20)")
    p.add_argument("--out", default=None, metavar="PROPOSAL.toml",
                   help="also write the identified proposal there")
    p.add_argument("--json", action="store_true",
                   help="one JSON object on stdout (identification, figures compared, reply); "
                        "the question on stderr")
    p = add("calibrate", cmd_calibrate,
            "calibrate the force sensor's sensitivity S_n against the interferometer: with the "
            "jaws on the ball, open-loop voltage holds (move) from zero up to --max-force and "
            "back, interferometer force (tip displacement x the sensing arm's stiffness) "
            "regressed on Vout; S_n and the offset with standard errors, linearity, and a "
            "[sensing] proposal; refused without an interferometer (docs/calibration.md)")
    p.add_argument("--points", type=_positive_int, default=5, metavar="N",
                   help="force levels above zero, each measured twice (default: 5)")
    p.add_argument("--max-force", default="20uN", metavar="F",
                   help="the top level, read on the interferometer, e.g. 20uN (default: 20 uN)")
    p.add_argument("--hold", type=_positive_float, default=0.2, metavar="SECONDS",
                   help="averaging per level, a whole number of mains periods (default: 0.2)")
    p.add_argument("--start", default=None, metavar="VOLTS",
                   help="where the ball is touched (default: the operating voltage V_in0)")
    p.add_argument("--stiffness-uncertainty", type=_positive_float, default=None,
                   metavar="N_PER_M", help="standard uncertainty of the sensing arm's stiffness "
                   "(default: |measured - formulas| / sqrt(3), 0.024 N/m for the paper's arm)")
    p.add_argument("--out", default=None, metavar="PROPOSAL.toml",
                   help="write the calibrated S_n as a TOML fragment ([sensing], and "
                        "[hardware.ms3110.calibration] on a bench) with its source")
    p.add_argument("--extends", default=None, metavar="FILE",
                   help="with --out: start the proposal with extends = FILE (the configuration "
                        "the daemon runs), making it a whole configuration")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p = add("export", cmd_export,
            "write a recording as CSV (state by name, NaN for missing values) or NetCDF-4 "
            "(variables with units on the t_s coordinate; needs xarray and h5netcdf)")
    p.add_argument("file", metavar="FILE.h5", help="a recording made by 'gripperctl record'")
    p.add_argument("--csv", default=None, metavar="OUT.csv", help="the CSV file to write")
    p.add_argument("--netcdf", default=None, metavar="OUT.nc", help="the NetCDF file to write")
    p = add("send", cmd_send,
            "send one raw JSON request (v and id are filled in) and print the reply as JSON")
    p.add_argument("request", metavar="JSON", help='e.g. \'{"cmd": "grip", "force_N": 1e-05}\'')
    p = add("completion", cmd_completion, "print a shell completion script (bash)")
    p.add_argument("shell", choices=["bash"], help="the shell")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gripperctl`` console script; returns the exit status."""
    command = None
    try:
        args = build_parser().parse_args(argv)
        command = args.command
        args.endpoint = client_command_endpoint(args.endpoint)
        args.telemetry = client_telemetry_endpoint(args.telemetry)
        args.timeout_given = args.timeout is not None
        if args.timeout is None:
            args.timeout = 1.0
        return args.func(args)
    except SystemExit as exc:  # --help, --version
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or EXIT_OK
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `gripperctl watch | head`: the reader left, nothing to report
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush stays quiet
        return 141
    except Exception as exc:  # every failure becomes one line and an exit status
        status = _exit_status(exc)
        if isinstance(exc, DaemonError):
            text = f"gripperd refused {command!r}: {exc}"
        elif status == EXIT_FAILURE and not isinstance(exc, ClientError):
            text = f"{type(exc).__name__}: {exc}"
        else:
            text = str(exc)
        print(f"{PROG}: error: {_one_line(text)}", file=sys.stderr)
        return status


def _exit_status(exc: Exception) -> int:
    if isinstance(exc, UsageError):
        return EXIT_USAGE
    if isinstance(exc, DaemonError):
        return EXIT_REFUSED
    if isinstance(exc, DaemonTimeout):
        return EXIT_TIMEOUT
    return EXIT_FAILURE


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in text.splitlines() if line.strip()) or "failed"


if __name__ == "__main__":
    sys.exit(main())
