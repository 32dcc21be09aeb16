"""`gripperctl`: command-line client of a running gripperd (status, grip, monitor, ...).

Exit status: 0 success; 1 other failure (protocol mismatch, ...); 2 usage or value error;
3 the daemon refused the command; 4 no answer (timeout, daemon not running).  Every failure is
one line on stderr, ``gripperctl: error: ...``.  ``--json`` prints one JSON object on stdout.
Values go over the wire in SI units (``force_N``, ``voltage_V``).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NoReturn, TextIO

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
from gripperd.endpoints import (
    ENV_COMMAND,
    ENV_TELEMETRY,
    client_command_endpoint,
    client_telemetry_endpoint,
)
from gripperd.messages import ProtocolError
from gripperd.units import (
    format_duration,
    format_force,
    format_voltage,
    parse_force,
    parse_voltage,
)

PROG = "gripperctl"
EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_REFUSED, EXIT_TIMEOUT = 0, 1, 2, 3, 4
WAIT_S = 2.0  # monitor: show "waiting for ..." after this long without any frame
TLM_ONLY_REFRESH_S = 0.2  # monitor: refresh rate from telemetry blocks when no status arrives
_ENVELOPE = ("v", "id", "ok")


class UsageError(Exception):
    """A bad command line or value; exit status 2."""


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


def _client(args: argparse.Namespace) -> Client:
    try:
        return Client(args.endpoint, timeout_s=args.timeout)
    except zmq.ZMQError as exc:
        raise UsageError(f"cannot use command endpoint {args.endpoint!r}: {exc}") from None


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


def cmd_grip(args: argparse.Namespace) -> int:
    force = _value(parse_force, args.force)
    return _done(f"grip {format_force(force)}", _request(args, "grip", force_N=force))


def cmd_setpoint(args: argparse.Namespace) -> int:
    force = _value(parse_force, args.force)
    return _done(f"setpoint {format_force(force)}", _request(args, "setpoint", force_N=force))


def cmd_move(args: argparse.Namespace) -> int:
    volts = _value(parse_voltage, args.volts)
    return _done(f"move to {format_voltage(volts)}", _request(args, "move", voltage_V=volts))


def _simple(cmd: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        return _done(cmd, _request(args, cmd))

    run.__name__ = f"cmd_{cmd}"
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
    screen = Screen(sys.stdout, ansi=sys.stdout.isatty())
    refreshes = 0
    received = False
    try:
        try:
            sub = TelemetrySubscriber(args.telemetry)
        except zmq.ZMQError as exc:
            raise UsageError(f"cannot use telemetry endpoint {args.telemetry!r}: {exc}") from None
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


# ----------------------------------------------------------------------------- parser


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, not {text!r}")
    return value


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
    p.add_argument("--timeout", type=_positive_float, default=default(1.0), metavar="SECONDS",
                   help="how long to wait for the daemon's answer (default: 1.0)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG, description="Command-line client of gripperd, the microgripper force "
        "control daemon. Forces accept SI numbers or prefixed units (10e-6, 10uN, 10µN).",
        epilog="exit status: 0 ok, 2 usage error, 3 refused by the daemon, 4 no answer")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    _connection_options(parser, suppress=False)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, func: Callable[[argparse.Namespace], int], help_: str
            ) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        _connection_options(p, suppress=True)
        p.set_defaults(func=func)
        return p

    p = add("status", cmd_status, "state, forces, voltage and loop health of the daemon")
    p.add_argument("--json", action="store_true",
                   help="one JSON object on stdout (the daemon's status reply)")
    p = add("stats", cmd_stats, "the daemon's loop and timing statistics")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p = add("grip", cmd_grip, "close on the object and hold FORCE (tares first if never tared)")
    p.add_argument("force", metavar="FORCE", help="grip force, e.g. 10uN, 10µN, 0.01mN or 10e-6")
    p = add("setpoint", cmd_setpoint, "change the force reference while gripping")
    p.add_argument("force", metavar="FORCE", help="new force reference, e.g. 12uN or 12e-6")
    add("release", _simple("release"), "ramp the jaws open (to 0 V) and return to IDLE")
    add("tare", _simple("tare"), "zero the force sensor (only in IDLE, jaws open)")
    add("estop", _simple("estop"),
        "emergency stop: 0 V at once, amplifier off, latched until reset "
        "(software stop; not a substitute for the bench's hardware E-stop)")
    add("reset", _simple("reset"), "clear a latched ESTOP or FAULT and return to IDLE")
    p = add("move", cmd_move,
            "ramp the actuator open loop to VOLTS and hold it (bench check; no force control)")
    p.add_argument("volts", metavar="VOLTS", help="actuator voltage, e.g. 30, 30V or 500mV")
    p = add("monitor", cmd_monitor,
            "live view of state, forces, voltage and loop health from the telemetry socket")
    p.add_argument("--count", type=_positive_int, default=None, metavar="N",
                   help="stop after N refreshes (for scripts; exit status 4 if nothing arrived)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gripperctl`` console script; returns the exit status."""
    command = None
    try:
        args = build_parser().parse_args(argv)
        command = args.command
        args.endpoint = client_command_endpoint(args.endpoint)
        args.telemetry = client_telemetry_endpoint(args.telemetry)
        return args.func(args)
    except SystemExit as exc:  # --help, --version
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or EXIT_OK
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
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
