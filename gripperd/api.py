"""The Python API of gripperd, for scripts and notebooks: ``from gripperd import Gripper``.

    g = Gripper.connect()                    # the daemon's default endpoints (as gripperctl)
    g.wait_ready(timeout_s=30)               # a daemon that is still starting
    g.grip(10e-6)                            # or g.grip("10uN"); returns at once ...
    g.wait_for_state("GRIP", timeout_s=5)    # ... this waits for the grip itself
    samples = g.record(1.0)                  # 1 s of every sample: a numpy structured array
    ds = samples.to_xarray()                 # with units (xarray, if installed); .to_pandas()
    g.release(wait=True)

Everything is SI (N, V, s); a force or a voltage may also be given as text with a prefixed
unit (``"10uN"``, ``"500mV"``), read by gripperd.units.  ``Gripper`` is the layer under
gripperctl, `make demo` and the identification procedure: requests with a time-out
(``request``), the typed status (``status``), waits for a state (``wait_for_state``), telemetry
as a generator of blocks (``stream``) and recordings (``record``, ``recorder``), in memory or to
an HDF5 file (gripperd.recording).  A recording that should hold a grip's step is started
first and collected after the command (``recorder``): the telemetry socket buffers the blocks
meanwhile, no thread needed.  The daemon does not notice a subscriber: a slow one loses blocks
(counted), the loop never waits for it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gripperd.client import (
    Client,
    ClientError,
    DaemonError,
    DaemonTimeout,
    SequenceTracker,
    TelemetrySubscriber,
)
from gripperd.endpoints import client_command_endpoint, client_telemetry_endpoint
from gripperd.messages import TOPIC_TELEMETRY, ProtocolError

__all__ = [
    "ClientError", "DaemonError", "DaemonTimeout", "Gripper", "LoopHealth", "Recorder",
    "Samples", "StateError", "StateTimeout", "Status", "connect", "next_block",
]

STATES = ("IDLE", "TARE", "APPROACH", "GRIP", "RELEASE", "ESTOP", "FAULT")
LATCHED = ("ESTOP", "FAULT")
POLL_S = 0.02
"""Interval of the status requests while waiting for a state."""
TELEMETRY_WAIT_S = 2.0
"""How long to wait for the first telemetry block, and at most between two."""
UNITS = {"_N": "N", "_V": "V", "_s": "s", "_Hz": "Hz"}


class StateTimeout(ClientError):
    """The state waited for was not reached within the time-out."""

    def __init__(self, message: str, status: Status | None):
        super().__init__(message)
        self.status = status


class StateError(ClientError):
    """The daemon latched (ESTOP or FAULT) while waiting for another state."""

    def __init__(self, message: str, status: Status):
        super().__init__(message)
        self.status = status


# ----------------------------------------------------------------------------- status


def _float(value: Any) -> float:
    """A number of the reply, NaN where the reply has null (JSON has no NaN) or nothing."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value)


def _int(value: Any) -> int:
    return int(value) if isinstance(value, int) and not isinstance(value, bool) else -1


@dataclass(frozen=True)
class LoopHealth:
    """The loop's health as the status reports it (docs/protocol.md, "status")."""

    rate_Hz: float
    clock: str
    ticks: int
    late_ticks: int
    missed_deadlines: int
    consecutive_late: int
    lateness_p99_s: float
    lateness_max_s: float
    compute_p50_s: float
    compute_p99_s: float
    compute_max_s: float
    degraded: bool

    @classmethod
    def from_reply(cls, d: Mapping[str, Any] | None) -> LoopHealth:
        d = d if isinstance(d, Mapping) else {}
        return cls(
            rate_Hz=_float(d.get("rate_Hz")), clock=str(d.get("clock", "")),
            ticks=_int(d.get("ticks")), late_ticks=_int(d.get("late_ticks")),
            missed_deadlines=_int(d.get("missed_deadlines")),
            consecutive_late=_int(d.get("consecutive_late")),
            lateness_p99_s=_float(d.get("lateness_p99_s")),
            lateness_max_s=_float(d.get("lateness_max_s")),
            compute_p50_s=_float(d.get("compute_p50_s")),
            compute_p99_s=_float(d.get("compute_p99_s")),
            compute_max_s=_float(d.get("compute_max_s")),
            degraded=bool(d.get("degraded", False)))


@dataclass(frozen=True)
class Status:
    """The daemon's status reply, typed.  Forces in N, voltages in V, times in s; a figure the
    daemon reports as null (``force_est_N`` outside GRIP, ``tare_noise_N`` before a tare) is
    NaN here.  ``raw`` is the reply as received."""

    state: str
    fault: str
    tared: bool
    tick: int
    t_s: float
    reference_N: float
    target_N: float
    force_meas_N: float
    force_est_N: float
    voltage_V: float
    amplifier_enabled: bool
    tare_noise_N: float
    estimator_noise_factor: float
    version: str
    loop: LoopHealth
    hardening: Mapping[str, str] = field(default_factory=dict)
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_reply(cls, d: Mapping[str, Any]) -> Status:
        hardening = d.get("hardening")
        return cls(
            state=str(d.get("state", "")), fault=str(d.get("fault", "")),
            tared=bool(d.get("tared", False)), tick=_int(d.get("tick")),
            t_s=_float(d.get("t_s")), reference_N=_float(d.get("reference_N")),
            target_N=_float(d.get("target_N")), force_meas_N=_float(d.get("force_meas_N")),
            force_est_N=_float(d.get("force_est_N")), voltage_V=_float(d.get("voltage_V")),
            amplifier_enabled=bool(d.get("amplifier_enabled", False)),
            tare_noise_N=_float(d.get("tare_noise_N")),
            estimator_noise_factor=_float(d.get("estimator_noise_factor")),
            version=str(d.get("version", "")), loop=LoopHealth.from_reply(d.get("loop")),
            hardening=dict(hardening) if isinstance(hardening, Mapping) else {},
            raw={k: v for k, v in d.items() if k not in ("v", "id", "ok")})

    @property
    def latched(self) -> bool:
        """ESTOP or FAULT: only ``reset`` leaves it."""
        return self.state in LATCHED


# ----------------------------------------------------------------------------- samples


def unit_of(name: str) -> str:
    """The unit of a telemetry column from its name's suffix (``""``: a number or a code)."""
    return next((u for suffix, u in UNITS.items() if name.endswith(suffix)), "")


class Samples(np.ndarray):
    """Telemetry samples: a numpy structured array, one row per tick, a field per column
    (``seq``, ``t_s``, ``state``, ``force_meas_N``, ``force_est_N``, ``force_ifm_N``,
    ``reference_N``, ``voltage_cmd_V``, ``x0``...; SI units, docs/protocol.md).

    Slicing and masks keep the type; a single column (``s["force_meas_N"]``) is a plain float
    array.  ``rate_Hz``, ``lost`` (samples of the span the telemetry socket dropped) and
    ``attrs`` (a recording's attributes: configuration, gains...) ride along.
    """

    rate_Hz: float
    lost: int
    attrs: dict[str, Any]

    def __new__(cls, rows: np.ndarray, rate_Hz: float = math.nan, lost: int = 0,
                attrs: Mapping[str, Any] | None = None) -> Samples:
        obj = np.asarray(rows).view(cls)
        if obj.dtype.names is None:
            raise TypeError("Samples needs a structured array of telemetry rows")
        obj.rate_Hz = float(rate_Hz)
        obj.lost = int(lost)
        obj.attrs = dict(attrs or {})
        return obj

    def __array_finalize__(self, obj: Any) -> None:
        self.rate_Hz = getattr(obj, "rate_Hz", math.nan)
        self.lost = getattr(obj, "lost", 0)
        self.attrs = getattr(obj, "attrs", {})

    def __getitem__(self, key: Any) -> Any:
        out = super().__getitem__(key)
        if isinstance(out, np.ndarray) and out.dtype.names is None:
            return out.view(np.ndarray)
        return out

    def __reduce__(self) -> Any:  # pickling (multiprocessing, joblib) keeps a plain array
        return np.asarray(self).view(np.ndarray).__reduce__()

    @classmethod
    def from_file(cls, path: str | Path) -> Samples:
        """A recording made by `gripperctl record` or ``Gripper.record(out=...)``."""
        from gripperd import recording

        rows, attrs = recording.read(path)
        return cls(rows, rate_Hz=float(attrs.get("sample_rate_Hz") or math.nan),
                   lost=int(attrs.get("lost_samples") or 0), attrs=attrs)

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(self.dtype.names or ())

    @property
    def states(self) -> list[str]:
        """The state name of every row."""
        return [STATES[int(c)] if 0 <= c < len(STATES) else "?" for c in self["state"]]

    def to_pandas(self) -> Any:
        """A pandas DataFrame indexed by loop time ``t_s`` [s]; ``state`` as a categorical of
        state names; the units in ``df.attrs["units"]``.  Needs pandas."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Samples.to_pandas needs pandas (pip install pandas)") from None
        data = {name: np.asarray(self[name]) for name in self.columns if name != "t_s"}
        data["seq"] = data["seq"].astype(np.int64)
        data["state"] = pd.Categorical(self.states, categories=[*STATES, "?"])
        df = pd.DataFrame(data, index=pd.Index(np.asarray(self["t_s"]), name="t_s"))
        df.attrs["units"] = {name: unit_of(name) for name in self.columns}
        df.attrs["rate_Hz"] = self.rate_Hz
        return df

    def to_xarray(self) -> Any:
        """An xarray Dataset on the dimension ``time`` (coordinate ``t_s`` [s], loop time);
        every column a variable with ``attrs["units"]`` (N, V, s; ``state`` carries its codes
        in ``flag_values``/``flag_meanings``).  Needs xarray."""
        try:
            import xarray as xr
        except ImportError:
            raise ImportError("Samples.to_xarray needs xarray (pip install xarray)") from None
        from gripperd.recording import column_descriptions

        n_states = sum(1 for c in self.columns if c.startswith("x") and c[1:].isdigit())
        desc = column_descriptions(n_states)
        variables = {}
        for name in self.columns:
            if name == "t_s":
                continue
            attrs = {"long_name": desc.get(name, name).rsplit(" [", 1)[0]}
            unit = unit_of(name)
            if unit:
                attrs["units"] = unit
            values = np.asarray(self[name])
            if name == "state":
                values = values.astype(np.int8)
                attrs.update(flag_values=list(range(len(STATES))),
                             flag_meanings=" ".join(STATES))
            elif name == "seq":
                values = values.astype(np.int64)
            variables[name] = ("time", values, attrs)
        ds = xr.Dataset(variables, coords={"t_s": ("time", np.asarray(self["t_s"]),
                                                   {"units": "s", "long_name": "loop time"})})
        ds.attrs.update(rate_Hz=self.rate_Hz, lost_samples=self.lost)
        return ds

    def step_figures(self, cfg: Any = None) -> Any:
        """The closed-loop figures of every reference change in these samples, each against
        its own reference (gripperd.grip_summary.reference_steps): a StepTable.  ``cfg``: the
        daemon's configuration (default: the one these samples were recorded with)."""
        from gripperd import recording
        from gripperd.grip_summary import reference_steps

        if cfg is None:
            cfg = recording.config_from_attrs(self.attrs)
        return reference_steps(cfg, np.asarray(self).view(np.ndarray))


# ----------------------------------------------------------------------------- telemetry


def next_block(sub: Any, wait_s: float, tracker: SequenceTracker | None = None
               ) -> np.ndarray:
    """The next non-empty telemetry block from a TelemetrySubscriber within ``wait_s``
    (malformed frames are skipped: their samples show up as a gap); DaemonTimeout otherwise.
    ``tracker`` (a SequenceTracker) is updated with it."""
    deadline = time.monotonic() + wait_s
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            msg = sub.recv(remaining)
        except ProtocolError:
            continue
        if msg is None or msg[0] != "telemetry" or not msg[1].size:
            continue
        if tracker is not None:
            tracker.update(msg[1]["seq"])
        return msg[1]
    raise DaemonTimeout(f"no telemetry from gripperd at {getattr(sub, 'endpoint', '?')} for "
                        f"{wait_s:g} s: is it running (is the telemetry endpoint right)?")


class Recorder:
    """A recording of ``seconds`` of loop time from the first block after ``start``: every
    sample in memory (and in an HDF5 file when ``out`` is given, as `gripperctl record`).

    ``start`` returns once the first block is in, so a command sent after it is recorded from
    its first tick; ``wait`` collects the rest and returns the Samples.
    """

    def __init__(self, gripper: Gripper, seconds: float, out: str | Path | None = None,
                 telemetry_wait_s: float = TELEMETRY_WAIT_S):
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"seconds must be a positive number, not {seconds!r}")
        self.gripper = gripper
        self.seconds = float(seconds)
        self.out = None if out is None else Path(out)
        self.wait_s = telemetry_wait_s
        self._sub: TelemetrySubscriber | None = None
        self._blocks: list[np.ndarray] = []
        self._writer: Any = None
        self._capture: Any = None
        self.first_seq: int | None = None
        self.expected = 0
        self.rate_Hz = math.nan
        self.attrs: dict[str, Any] = {}
        self.tracker = SequenceTracker()

    def start(self) -> Recorder:
        from gripperd import recording

        header = recording.header_from_describe(self.gripper.describe(), self.seconds,
                                                self.gripper.telemetry)
        self.rate_Hz = header.rate_Hz
        self.expected = int(header.attrs["samples_expected"])
        self._sub = self.gripper.subscribe(telemetry=True, status=False)
        try:
            block = next_block(self._sub, self.wait_s)
            self.attrs = {**header.attrs, "record_started_at": recording.utc_now()}
            if self.out is not None:
                self._writer = recording.RecordingWriter(self.out, header.dtype, self.attrs,
                                                         recording.chunk_rows(self.rate_Hz))
                self._capture = recording.Capture(self._writer, self.expected)
            self.first_seq = int(block["seq"][0])
            self._add(block)
        except BaseException:
            self.close(complete=False)
            raise
        return self

    @property
    def done(self) -> bool:
        return self.first_seq is not None and self.tracker.next_seq is not None and \
            self.tracker.next_seq >= self.first_seq + self.expected

    def _add(self, block: np.ndarray) -> None:
        assert self.first_seq is not None
        seq = block["seq"]
        if self.tracker.next_seq is not None and seq[0] < self.tracker.next_seq:
            raise ClientError("telemetry sequence numbers went back: gripperd restarted "
                              "during the recording")
        keep = block[seq < self.first_seq + self.expected]
        if keep.size:
            self.tracker.update(keep["seq"])
            self._blocks.append(keep)
        if keep.size < block.size:  # the span ends inside this block
            self.tracker.next_seq = self.first_seq + self.expected
        if self._capture is not None:
            self._capture.add(block)

    def wait(self) -> Samples:
        """Collect until the span is covered; the samples (``lost``: those the socket
        dropped).  DaemonTimeout when the telemetry stops for ``telemetry_wait_s``."""
        if self._sub is None and self.first_seq is None:
            self.start()
        complete = False
        try:
            while not self.done:
                assert self._sub is not None
                self._add(next_block(self._sub, self.wait_s))
            complete = True
        finally:
            self.close(complete)
        rows = np.concatenate(self._blocks) if self._blocks else np.zeros(0)
        lost = self.expected - int(rows.size)
        return Samples(rows, rate_Hz=self.rate_Hz, lost=lost,
                       attrs={**self.attrs, "lost_samples": lost, "complete": complete})

    def close(self, complete: bool = False) -> None:
        if self._writer is not None:
            self._writer.close(complete)
            self._writer = None
        if self._sub is not None:
            self._sub.close()
            self._sub = None

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close(complete=False)


# ----------------------------------------------------------------------------- the client


def _force(value: float | str) -> float:
    if isinstance(value, str):
        from gripperd.units import parse_force

        return parse_force(value)
    return float(value)


def _voltage(value: float | str) -> float:
    if isinstance(value, str):
        from gripperd.units import parse_voltage

        return parse_voltage(value)
    return float(value)


def _state_names(state: str | Iterable[str]) -> tuple[str, ...]:
    names = (state,) if isinstance(state, str) else tuple(state)
    out = tuple(str(getattr(s, "name", s)).upper() for s in names)
    unknown = [s for s in out if s not in STATES]
    if unknown or not out:
        raise ValueError(f"unknown state {', '.join(unknown) or '(none)'}: one of "
                         f"{', '.join(STATES)}")
    return out


class Gripper:
    """A connection to a running gripperd: its command socket (a ``Client``), and its
    telemetry socket when telemetry is asked for.  Use as a context manager, or ``close``."""

    def __init__(self, endpoint: str | None = None, telemetry: str | None = None,
                 timeout_s: float = 1.0, curve: tuple[bytes, bytes, bytes] | None = None):
        self.endpoint = client_command_endpoint(endpoint)
        self.telemetry = client_telemetry_endpoint(telemetry)
        self.timeout_s = float(timeout_s)
        self.curve = curve
        self.client = Client(self.endpoint, timeout_s=timeout_s, curve=curve)
        self._describe: dict[str, Any] | None = None

    @classmethod
    def connect(cls, endpoint: str | None = None, telemetry: str | None = None,
                timeout_s: float = 1.0, wait_s: float | None = None,
                curve: tuple[bytes, bytes, bytes] | None = None) -> Gripper:
        """Endpoints as gripperctl finds them (argument, ``GRIPPERD_ENDPOINT`` /
        ``GRIPPERD_TELEMETRY``, the daemon's defaults); with ``wait_s``, wait that long for a
        daemon that is still starting."""
        g = cls(endpoint, telemetry, timeout_s, curve)
        if wait_s is not None:
            try:
                g.wait_ready(wait_s)
            except BaseException:
                g.close()
                raise
        return g

    # ------------------------------------------------------------------ requests
    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        """One request; the reply's payload.  DaemonError when refused, DaemonTimeout when
        nothing answers within ``timeout_s``."""
        reply = self.client.request(cmd, **args)
        return {k: v for k, v in reply.items() if k not in ("v", "id", "ok")}

    def status(self) -> Status:
        return Status.from_reply(self.request("status"))

    def describe(self) -> dict[str, Any]:
        """Configuration, gains and telemetry columns (cached after the first call)."""
        if self._describe is None:
            self._describe = self.request("describe")
        return self._describe

    def stats(self, reset: bool = False) -> dict[str, Any]:
        return self.request("stats", reset=reset) if reset else self.request("stats")

    def limits(self) -> dict[str, Any]:
        return self.request("limits")

    def version(self) -> dict[str, Any]:
        return self.request("version")

    def grip(self, force_N: float | str, wait: bool = False, timeout_s: float = 5.0) -> str:
        """Tare if never tared, approach, grip at ``force_N``; in GRIP a new target.  Returns
        the state after the command (TARE or APPROACH: the grip is under way); with ``wait``,
        returns once in GRIP."""
        state = self.request("grip", force_N=_force(force_N)).get("state", "")
        return self.wait_for_state("GRIP", timeout_s).state if wait else state

    def setpoint(self, force_N: float | str) -> str:
        return self.request("setpoint", force_N=_force(force_N)).get("state", "")

    def release(self, wait: bool = False, timeout_s: float = 5.0) -> str:
        state = self.request("release").get("state", "")
        return self.wait_for_state("IDLE", timeout_s).state if wait else state

    def tare(self, wait: bool = False, timeout_s: float = 5.0) -> str:
        state = self.request("tare").get("state", "")
        return self.wait_for_state("IDLE", timeout_s).state if wait else state

    def estop(self) -> str:
        return self.request("estop").get("state", "")

    def reset(self) -> str:
        return self.request("reset").get("state", "")

    def move(self, voltage_V: float | str) -> str:
        return self.request("move", voltage_V=_voltage(voltage_V)).get("state", "")

    def hold_voltage(self, dv_V: float | str) -> str:
        return self.request("hold_voltage", dv_V=_voltage(dv_V)).get("state", "")

    # ------------------------------------------------------------------ waiting
    def wait_ready(self, timeout_s: float = 30.0) -> Status:
        """Until the daemon answers (it needs a few seconds to start: design, generated tick,
        warm-up); its status.  DaemonTimeout after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            try:
                with Client(self.endpoint, timeout_s=max(0.05, min(1.0, remaining)),
                            curve=self.curve) as probe:
                    return Status.from_reply(probe.request("status"))
            except DaemonTimeout:
                if time.monotonic() >= deadline:
                    raise DaemonTimeout(f"gripperd at {self.endpoint} did not answer within "
                                        f"{timeout_s:g} s: is it running?") from None
            time.sleep(min(POLL_S * 5, max(0.0, deadline - time.monotonic())))

    def wait_for_state(self, state: str | Iterable[str], timeout_s: float = 10.0,
                       poll_s: float = POLL_S) -> Status:
        """Until the daemon is in ``state`` (a name, or several: any of them); its status.
        StateError when it latches (ESTOP, FAULT) instead, StateTimeout after ``timeout_s``.
        """
        wanted = _state_names(state)
        deadline = time.monotonic() + timeout_s
        last: Status | None = None
        while True:
            last = self.status()
            if last.state in wanted:
                return last
            if last.latched:
                reason = f" (fault {last.fault})" if last.state == "FAULT" else ""
                raise StateError(f"gripperd is in {last.state}{reason} while waiting for "
                                 f"{' or '.join(wanted)}: 'reset' first", last)
            if time.monotonic() >= deadline:
                raise StateTimeout(f"gripperd did not reach {' or '.join(wanted)} within "
                                   f"{timeout_s:g} s (state {last.state})", last)
            time.sleep(min(poll_s, max(0.0, deadline - time.monotonic())))

    # ------------------------------------------------------------------ telemetry
    def subscribe(self, telemetry: bool = True, status: bool = True) -> TelemetrySubscriber:
        """A TelemetrySubscriber on the daemon's PUB socket (the caller closes it)."""
        from gripperd.messages import TOPIC_STATUS

        topics = tuple(t for t, on in ((TOPIC_TELEMETRY, telemetry), (TOPIC_STATUS, status))
                       if on)
        kw = {"curve": self.curve} if self.curve is not None else {}
        return TelemetrySubscriber(self.telemetry, topics=topics, **kw)

    def stream(self, seconds: float | None = None,
               telemetry_wait_s: float = TELEMETRY_WAIT_S) -> Iterator[Samples]:
        """Telemetry blocks as they arrive (10 ms each by default), as Samples; for
        ``seconds`` of loop time, or until the caller stops iterating.  Each block's
        ``lost`` counts the samples dropped just before it (a slow reader loses whole
        blocks at the socket's high-water mark; the daemon never waits)."""
        rate = float(self.describe().get("rate_Hz") or math.nan)
        tracker = SequenceTracker()
        end: int | None = None
        with self.subscribe(telemetry=True, status=False) as sub:
            while True:
                before = tracker.lost
                block = next_block(sub, telemetry_wait_s, tracker)
                if end is None and seconds is not None:
                    end = int(block["seq"][0]) + max(1, round(seconds * rate))
                if end is not None and block["seq"][0] >= end:
                    return
                yield Samples(block, rate_Hz=rate, lost=tracker.lost - before)

    def recorder(self, seconds: float, out: str | Path | None = None,
                 telemetry_wait_s: float = TELEMETRY_WAIT_S) -> Recorder:
        """A Recorder (not started): ``rec = g.recorder(0.5).start(); g.grip(10e-6);
        samples = rec.wait()`` records the grip from its first tick."""
        return Recorder(self, seconds, out, telemetry_wait_s)

    def record(self, seconds: float, out: str | Path | None = None,
               telemetry_wait_s: float = TELEMETRY_WAIT_S) -> Samples:
        """``seconds`` of every sample from now, as Samples (and an HDF5 file at ``out``)."""
        return self.recorder(seconds, out, telemetry_wait_s).start().wait()

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> Gripper:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Gripper(endpoint={self.endpoint!r}, telemetry={self.telemetry!r})"


def connect(endpoint: str | None = None, telemetry: str | None = None, timeout_s: float = 1.0,
            wait_s: float | None = None) -> Gripper:
    """``Gripper.connect``: the daemon at gripperctl's default endpoints."""
    return Gripper.connect(endpoint, telemetry, timeout_s, wait_s)
