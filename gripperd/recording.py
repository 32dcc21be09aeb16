"""Telemetry recordings in HDF5: the writer behind `gripperctl record`, the reader behind `plot`.

One file holds one recording (format version 2), laid out so that xarray, pandas, MATLAB and
plain h5py read it without knowing gripperd:

- one 1-D dataset per telemetry column (``seq``, ``t_s``, ``state``, ``vout_V``,
  ``force_meas_N``, ... ``x0``...), each with ``units`` (``s``, ``V``, ``N``, ``1``) and
  ``long_name`` attributes; ``t_s`` is an HDF5 dimension scale attached to every other column,
  so ``xr.open_dataset(f, engine="h5netcdf")`` gives named variables on a ``t_s`` coordinate.
  ``seq`` is int64, ``state`` an HDF5 enum (IDLE 0 ... FAULT 6, uint8; also ``flag_values`` and
  ``flag_meanings`` attributes), the others little-endian float64 in SI units.  All are chunked
  and resizable; rows are written a chunk at a time and the file is flushed after each chunk, so
  an interruption or a crash loses at most the chunk being filled and leaves a readable file.
- group ``gaps``: datasets ``first_missing_seq`` (its dimension scale) and ``count`` (int64),
  one entry per run of lost samples.
- attributes: ``config_toml`` (the daemon's configuration text), ``config_json`` (the validated
  configuration), ``gains_json`` (the design: gains and matrices), ``software_version``,
  ``daemon_started_at``, ``record_started_at`` and ``time_coverage_start`` (ISO 8601, UTC),
  ``sample_rate_Hz``, ``columns_json`` (column name -> description and unit), ``column_names``
  (the columns in telemetry order, space-separated), ``lost_samples``, ``complete`` (1 once the
  requested duration was covered, else 0), plus ``format``, ``format_version``, ``n_states``,
  ``seconds_requested``, ``samples_expected``, ``samples_written``, ``gap_count``,
  ``first_seq``, ``telemetry_endpoint``, ``rig``.

Files of format version 1 (one compound dataset ``samples``, a ``(k, 2)`` dataset ``gaps``)
are still read by ``read``, ``read_gaps`` and ``gripperctl plot``/``export``.

A recording of S seconds covers the ``round(S * rate)`` ticks that start with the first sample
received: ``samples`` holds those that arrived, ``gaps`` the ones that did not, so
``samples_written + lost_samples == samples_expected`` in a complete file.

A full disk never reaches HDF5: before each chunk the writer checks the free space of the file's
file system and, when less than the chunk plus a margin (``MIN_FREE_BYTES``) is left, closes the
file as it stands (readable, ``complete`` 0, every chunk written so far) and raises ``DiskFull``
naming the file and the space left.  A write that fails anyway (ENOSPC, EFBIG, EDQUOT) gets the
same treatment instead of a cryptic HDF5 error.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import json
import math
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from gripperd import telemetry
from gripperd.client import SequenceTracker
from gripperd.config import Config, merge_tables

FORMAT = "gripperd-recording"
FORMAT_VERSION = 2
SAMPLES = "samples"  # format 1: the one compound dataset
GAPS = "gaps"  # format 2: a group (first_missing_seq, count); format 1: a (k, 2) dataset
TIME = "t_s"  # the dimension scale every column is attached to
GAP_FIRST, GAP_COUNT = "first_missing_seq", "count"
STATE_NAMES = ("IDLE", "TARE", "APPROACH", "GRIP", "RELEASE", "ESTOP", "FAULT")
"""Supervisor state codes (``supervisor.State``; a test keeps them equal)."""
STATE_DTYPE = h5py.enum_dtype({n: i for i, n in enumerate(STATE_NAMES)}, basetype="u1")
COLUMN_DTYPES: dict[str, Any] = {"seq": "<i8", "state": STATE_DTYPE}
CHUNK_S = 0.1  # rows per chunk (and per flush): this much time at the sample rate
TOML_SEPARATOR = "# ---- "  # config.load_config joins an 'extends' chain with these lines
DESIGN_KEYS = ("Kc", "Lc", "kalman_gain", "A", "B", "C", "model_source")
_UNITS = {"_s": "s", "_V": "V", "_N": "N", "_Hz": "Hz"}


class RecordingError(Exception):
    """A recording cannot be made or read; the message says why."""


class DiskFull(RecordingError):
    """The file system of the recording is (nearly) full: the file was closed as it stood."""


MIN_FREE_BYTES = 256 * 1024
"""Free space kept beyond the next chunk: what closing the file cleanly may need."""


def free_bytes(path: Path) -> int:
    """Free bytes for this user on the file system holding the file ``path``."""
    return shutil.disk_usage(path.parent).free


def free_bytes_text(n: int) -> str:
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} bytes"


class SequenceError(RecordingError):
    """Sequence numbers went backwards: the daemon restarted during the recording."""


# ----------------------------------------------------------------------------- header


def column_unit(name: str) -> str:
    """The unit of a telemetry column from its name's suffix (``1``: a number without unit)."""
    return next((u for suffix, u in _UNITS.items() if name.endswith(suffix)), "1")


def column_descriptions(n_states: int) -> dict[str, str]:
    """Column name -> description with its unit (``[1]``: a number without unit)."""
    out: dict[str, str] = {}
    for name, text in telemetry.BASE_FIELDS:
        out[name] = f"{text} [{column_unit(name)}]"
    for i in range(n_states):
        out[f"x{i}"] = (f"Kalman state estimate x_hat[{i}], coordinates of the design model "
                        "(nan outside GRIP) [model units]")
    return out


@dataclass(frozen=True)
class Header:
    """What a recording needs from the daemon's ``describe`` reply."""

    rate_Hz: float
    n_states: int
    attrs: dict[str, Any]
    missing: tuple[str, ...]  # fields the reply lacked (stored empty); for a warning

    @property
    def dtype(self) -> np.dtype:
        return telemetry.block_dtype(self.n_states)


def _text(value: Any) -> str:
    return value if isinstance(value, str) else ""


def header_from_describe(reply: dict[str, Any], seconds: float, telemetry_endpoint: str = ""
                         ) -> Header:
    """Validate a ``describe`` payload and turn it into the file's attributes.

    ``rate_Hz`` and ``n_states`` are required (and ``columns``, if given, must be this client's
    telemetry columns); other missing fields are stored empty and listed in ``missing``.
    """
    rate = reply.get("rate_Hz")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (
            math.isfinite(rate) and rate > 0):
        raise RecordingError(f"describe reply: rate_Hz must be a positive number, not {rate!r}")
    n_states = reply.get("n_states")
    if isinstance(n_states, bool) or not isinstance(n_states, int) or n_states < 0:
        raise RecordingError(f"describe reply: n_states must be a whole number >= 0, "
                             f"not {n_states!r}")
    expected = list(telemetry.field_names(n_states))
    columns = reply.get("columns")
    if columns is not None and list(columns) != expected:
        raise RecordingError(f"the daemon's telemetry columns {columns} differ from this "
                             f"client's {expected}: different gripperd versions?")
    missing = [k for k in ("config_toml", "config_json", "version", "started_at", "columns")
               if reply.get(k) is None]
    config = reply.get("config_json")
    if isinstance(config, str):
        try:
            config = json.loads(config)
        except json.JSONDecodeError as exc:
            raise RecordingError(f"describe reply: config_json is not JSON: {exc}") from None
    design = reply.get("design")
    if not isinstance(design, dict):
        design = {}
        missing.append("design")
    else:
        missing += [f"design.{k}" for k in DESIGN_KEYS if k not in design]
    samples_expected = max(1, round(seconds * rate))
    attrs: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config_toml": _text(reply.get("config_toml")),
        "config_json": json.dumps(config),
        "gains_json": json.dumps(design),
        "software_version": _text(reply.get("version")),
        "daemon_started_at": _text(reply.get("started_at")),
        "record_started_at": "",
        "rig": _text(reply.get("rig")),
        "telemetry_endpoint": telemetry_endpoint,
        "sample_rate_Hz": float(rate),
        "n_states": n_states,
        "columns_json": json.dumps(column_descriptions(n_states)),
        "seconds_requested": float(seconds),
        "samples_expected": samples_expected,
    }
    return Header(float(rate), n_states, attrs, tuple(missing))


def utc_now() -> str:
    """The current time, ISO 8601 in UTC."""
    return dt.datetime.now(dt.UTC).isoformat()


# ----------------------------------------------------------------------------- writer


class RecordingWriter:
    """An HDF5 recording being written: rows a chunk at a time, flushed after each chunk."""

    def __init__(self, path: str | Path, dtype: np.dtype, attrs: dict[str, Any],
                 chunk_rows: int):
        self.path = Path(path)
        self.dtype = np.dtype(dtype)
        self.chunk_rows = max(1, int(chunk_rows))
        self.written = 0
        self.lost = 0
        self.n_gaps = 0
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        names = self.dtype.names or ()
        if TIME not in names:
            raise RecordingError(f"a recording needs a '{TIME}' column, not only {names}")
        self._file: h5py.File | None = None
        self._check_space(self.chunk_rows * self.dtype.itemsize)  # before the file exists
        self._file = h5py.File(self.path, "w", track_order=True)  # columns in telemetry order
        f = self._file
        try:
            self._columns = _create_columns(f, names, self.chunk_rows)
            gaps = f.create_group(GAPS)
            self._gap_first = _series(gaps, GAP_FIRST, "<i8", 256)
            self._gap_first.make_scale(GAP_FIRST)
            self._gap_first.attrs["long_name"] = "first sequence number of a run of lost samples"
            self._gap_count = _series(gaps, GAP_COUNT, "<i8", 256)
            self._gap_count.dims[0].attach_scale(self._gap_first)
            self._gap_count.attrs["long_name"] = "number of samples lost in the run"
            for key, value in attrs.items():
                f.attrs[key] = value
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["column_names"] = " ".join(names)
            started = attrs.get("record_started_at")
            if isinstance(started, str) and started:
                f.attrs["time_coverage_start"] = started
            f.attrs["complete"] = np.int8(0)
            self._sync()
        except BaseException:
            f.close()
            self._file = None
            raise

    @property
    def rows(self) -> int:
        """Rows accepted so far (written or waiting for their chunk to fill)."""
        return self.written + self._pending_rows

    def append(self, rows: np.ndarray) -> None:
        """Add samples; every full chunk goes to disk at once."""
        if rows.dtype != self.dtype:
            raise RecordingError(f"telemetry columns {rows.dtype.names} differ from the "
                                 f"recording's {self.dtype.names}")
        if rows.size == 0:
            return
        self._pending.append(np.array(rows, copy=True))
        self._pending_rows += rows.size
        if self._pending_rows >= self.chunk_rows:
            full = self._pending_rows // self.chunk_rows * self.chunk_rows
            self._write(full)
            self._sync()

    def add_gap(self, first_missing_seq: int, count: int) -> None:
        """Record a run of ``count`` lost samples (on disk with the next flush)."""
        n = self._gap_first.shape[0]
        for ds, value in ((self._gap_first, first_missing_seq), (self._gap_count, count)):
            ds.resize(n + 1, axis=0)
            ds[n] = value
        self.n_gaps += 1
        self.lost += int(count)

    def set_attrs(self, **attrs: Any) -> None:
        assert self._file is not None
        for key, value in attrs.items():
            self._file.attrs[key] = value

    def flush(self) -> None:
        """Write every pending row (a partial chunk too) and flush the file."""
        self._write(self._pending_rows)
        self._sync()

    def close(self, complete: bool) -> None:
        """Write the rest, set ``complete`` and close; later calls do nothing."""
        if self._file is None:
            return
        try:
            self._write(self._pending_rows)
            self._file.attrs["complete"] = np.int8(bool(complete))
            self._sync()
        finally:
            self._file.close()
            self._file = None

    def _check_space(self, need: int) -> None:
        free = free_bytes(self.path)
        if free < need + MIN_FREE_BYTES:
            self._disk_full(f"{free_bytes_text(free)} free")

    def _disk_full(self, why: str) -> None:
        """Close the file as it stands (readable, incomplete) and raise DiskFull."""
        f, self._file = self._file, None
        if f is not None:
            with contextlib.suppress(Exception):
                f.attrs["complete"] = np.int8(0)
                f.flush()
            with contextlib.suppress(Exception):
                f.close()
        self._pending, self._pending_rows = [], 0
        raise DiskFull(f"{self.path}: disk full ({why} on {self.path.parent})")

    def _write(self, n: int) -> None:
        if n <= 0:
            return
        if self._file is None:
            raise RecordingError(f"{self.path} is closed")
        self._check_space(n * self.dtype.itemsize)
        try:
            self._write_rows(n)
        except (OSError, RuntimeError) as exc:  # h5py reports a failed write as either
            code = getattr(exc, "errno", None)
            if code in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT) or "space" in str(exc):
                self._disk_full(f"{free_bytes_text(free_bytes(self.path))} free, "
                                f"{errno.errorcode.get(code or 0, 'write failed')}")
            raise

    def _write_rows(self, n: int) -> None:
        data = np.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
        end = self.written + n
        for name, ds in self._columns.items():
            ds.resize(end, axis=0)
            ds[self.written:end] = data[name][:n].astype(ds.dtype)
        self.written += n
        rest = data[n:]
        self._pending = [rest] if rest.size else []
        self._pending_rows = int(rest.size)

    def _sync(self) -> None:
        if self._file is None:
            raise RecordingError(f"{self.path} is closed")
        a = self._file.attrs
        try:
            a["samples_written"] = self.written
            a["lost_samples"] = self.lost
            a["gap_count"] = self.n_gaps
            self._file.flush()
        except (OSError, RuntimeError) as exc:
            code = getattr(exc, "errno", None)
            if code in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT) or "space" in str(exc):
                self._disk_full(f"{free_bytes_text(free_bytes(self.path))} free, "
                                f"{errno.errorcode.get(code or 0, 'flush failed')}")
            raise

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close(complete=False)


def _series(group: h5py.Group, name: str, dtype: Any, chunk_rows: int) -> h5py.Dataset:
    return group.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype,
                                chunks=(chunk_rows,))


def _create_columns(f: h5py.File, names: tuple[str, ...], chunk_rows: int
                    ) -> dict[str, h5py.Dataset]:
    """One dataset per column, ``t_s`` first (the dimension scale the others attach to)."""
    descriptions = dict(telemetry.BASE_FIELDS)
    time = _series(f, TIME, "<f8", chunk_rows)
    time.make_scale(TIME)
    columns = {TIME: time}
    for name in names:
        ds = columns.get(name) or _series(f, name, COLUMN_DTYPES.get(name, "<f8"), chunk_rows)
        if name != TIME:
            ds.dims[0].attach_scale(time)
        columns[name] = ds
        ds.attrs["units"] = column_unit(name)
        if name in descriptions:
            ds.attrs["long_name"] = descriptions[name]
        elif name.startswith("x") and name[1:].isdigit():
            ds.attrs["long_name"] = (f"Kalman state estimate x_hat[{name[1:]}], coordinates of "
                                     "the design model (nan outside GRIP)")
    if "state" in columns:
        columns["state"].attrs["flag_values"] = np.arange(len(STATE_NAMES), dtype=np.uint8)
        columns["state"].attrs["flag_meanings"] = " ".join(STATE_NAMES)
    return {name: columns[name] for name in names}


def find_gaps(expected: int | None, seq: np.ndarray) -> list[tuple[int, int]]:
    """Runs ``(first_missing_seq, count)`` missing before ``seq`` (from ``expected``) and
    inside it; ``seq`` is increasing."""
    gaps: list[tuple[int, int]] = []
    if seq.size == 0:
        return gaps
    if expected is not None and int(seq[0]) > expected:
        gaps.append((expected, int(seq[0]) - expected))
    steps = np.diff(seq)
    for i in np.flatnonzero(steps > 1):
        gaps.append((int(seq[i]) + 1, int(steps[i]) - 1))
    return gaps


class Capture:
    """A fixed span of ticks into a RecordingWriter, from the first sample it is given.

    Samples after the span are dropped; gaps in ``seq`` become gap records (counted with
    SequenceTracker); a sequence number going backwards raises SequenceError.
    """

    def __init__(self, writer: RecordingWriter, samples_expected: int):
        self.writer = writer
        self.samples_expected = int(samples_expected)
        self.tracker = SequenceTracker()
        self.first_seq: int | None = None
        self.next_seq: int | None = None

    @staticmethod
    def _restarted(last: int, now: int) -> None:
        raise SequenceError(f"telemetry sequence number went back from {last} to {now}: "
                            "gripperd restarted")

    @property
    def covered(self) -> int:
        """Ticks of the span accounted for: received or known lost."""
        if self.first_seq is None or self.next_seq is None:
            return 0
        return self.next_seq - self.first_seq

    @property
    def done(self) -> bool:
        return self.covered >= self.samples_expected

    @property
    def lost(self) -> int:
        return self.writer.lost

    @property
    def received(self) -> int:
        return self.writer.rows

    def add(self, block: np.ndarray) -> bool:
        """Account for and store one telemetry block; returns ``done``."""
        if block.size == 0 or self.done:
            return self.done
        if block.dtype != self.writer.dtype:
            raise RecordingError(f"telemetry has columns {block.dtype.names}, the daemon "
                                 f"described {self.writer.dtype.names}")
        seq = block["seq"].astype(np.int64)
        expected = self.next_seq
        back = np.flatnonzero(np.diff(seq) < 1)
        if expected is not None and seq[0] < expected:
            self._restarted(expected - 1, int(seq[0]))
        if back.size:
            self._restarted(int(seq[back[0]]), int(seq[back[0] + 1]))
        if self.first_seq is None:
            self.first_seq = int(seq[0])
            self.writer.set_attrs(first_seq=self.first_seq)
        end = self.first_seq + self.samples_expected
        keep = seq < end
        kept = seq if keep.all() else seq[keep]
        gaps = find_gaps(expected, kept)
        if kept.size:
            lost = self.tracker.update(kept)
            assert lost == sum(n for _, n in gaps), "gap records disagree with SequenceTracker"
            self.next_seq = int(kept[-1]) + 1
        if not keep.all():  # the span ends inside this block: samples missing at its end
            assert self.next_seq is not None
            if self.next_seq < end:
                gaps.append((self.next_seq, end - self.next_seq))
            self.next_seq = end
        for first, count in gaps:
            self.writer.add_gap(first, count)
        self.writer.append(block if keep.all() else block[keep])
        return self.done


# ----------------------------------------------------------------------------- reader


def _python(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _open(path: str | Path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: not a readable HDF5 recording ({exc})") from None


def _attrs(f: h5py.File) -> dict[str, Any]:
    attrs = {key: _python(value) for key, value in f.attrs.items()}
    if "complete" in attrs:  # format 1 stored a boolean, format 2 an int8 (netCDF has none)
        attrs["complete"] = bool(attrs["complete"])
    return attrs


def column_names(f: h5py.File) -> list[str]:
    """The columns of a format-2 file, in telemetry order."""
    names = _python(f.attrs.get("column_names"))
    if isinstance(names, str) and names:
        return names.split()
    # a file without the attribute: every 1-D dataset on the time axis, seq and t_s first
    found = [k for k, v in f.items() if isinstance(v, h5py.Dataset) and v.ndim == 1]
    order = list(telemetry.field_names(0))
    return sorted(found, key=lambda k: (order.index(k) if k in order else len(order), k))


def is_legacy(f: h5py.File) -> bool:
    """A format-1 file: one compound dataset ``samples``."""
    return SAMPLES in f and isinstance(f[SAMPLES], h5py.Dataset) and \
        f[SAMPLES].dtype.names is not None


def _samples(f: h5py.File, path: str | Path) -> np.ndarray:
    if is_legacy(f):
        return f[SAMPLES][...]
    names = column_names(f)
    if TIME not in f or not names or any(n not in f for n in names):
        raise RecordingError(f"{path}: no '{TIME}' column dataset (and no '{SAMPLES}'): not a "
                             "gripperd recording")
    n = min(f[name].shape[0] for name in names)  # a crash mid-chunk: the rows all columns have
    out = np.empty(n, dtype=np.dtype([(name, "<f8") for name in names]))
    for name in names:
        out[name] = f[name][:n]
    return out


def read(path: str | Path) -> tuple[np.ndarray, dict[str, Any]]:
    """The samples (structured array, telemetry dtype: float64 columns, SI units) and the
    file's attributes (Python values; the ``*_json`` ones still JSON text).  Reads both format
    versions."""
    with _open(path) as f:
        return _samples(f, path), _attrs(f)


def read_gaps(path: str | Path) -> np.ndarray:
    """The gap records, int64 rows ``(first_missing_seq, count)``."""
    with _open(path) as f:
        g = f.get(GAPS)
        if isinstance(g, h5py.Group) and GAP_FIRST in g and GAP_COUNT in g:
            return np.stack([g[GAP_FIRST][...], g[GAP_COUNT][...]], axis=1).astype(np.int64)
        if isinstance(g, h5py.Dataset):  # format 1
            return g[...].astype(np.int64).reshape(-1, 2)
        return np.zeros((0, 2), dtype=np.int64)


def config_from_attrs(attrs: dict[str, Any]) -> Config:
    """The daemon's validated configuration, rebuilt from ``config_json`` (``source_text``: the
    recorded TOML text)."""
    text = attrs.get("config_json")
    data = json.loads(text) if isinstance(text, str) and text else None
    if not isinstance(data, dict):
        raise RecordingError("the recording carries no configuration (attribute config_json)")
    try:
        return Config.model_validate({**data, "source_text": _text(attrs.get("config_toml"))})
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        raise RecordingError(f"the recorded configuration does not validate here: "
                             f"{str(exc).splitlines()[0]}") from None


def load_config(path: str | Path) -> Config:
    """The configuration the daemon ran with during the recording at ``path``."""
    return config_from_attrs(read_attrs(path))


def read_attrs(path: str | Path) -> dict[str, Any]:
    """Only the attributes (no samples)."""
    with _open(path) as f:
        return _attrs(f)


def merged_toml(text: str) -> dict[str, Any]:
    """The recorded TOML text as one table: the files of an ``extends`` chain, joined by
    ``# ---- name`` lines (base first), merged key by key as config.load_config does."""
    parts: list[list[str]] = [[]]
    for line in text.splitlines():
        if line.startswith(TOML_SEPARATOR):
            parts.append([])
        else:
            parts[-1].append(line)
    merged: dict[str, Any] = {}
    for lines in parts:
        merged = merge_tables(merged, tomllib.loads("\n".join(lines)))
    merged.pop("extends", None)
    return merged


def operating_voltage_V(attrs: dict[str, Any]) -> float | None:
    """``design.operating_voltage_V`` of the recorded configuration (TOML text first, then
    config_json); None when neither has it."""
    sources: list[Any] = []
    with contextlib.suppress(tomllib.TOMLDecodeError):
        sources.append(merged_toml(_text(attrs.get("config_toml"))))
    with contextlib.suppress(json.JSONDecodeError):
        sources.append(json.loads(_text(attrs.get("config_json")) or "null"))
    for data in sources:
        design = data.get("design") if isinstance(data, dict) else None
        value = design.get("operating_voltage_V") if isinstance(design, dict) else None
        if isinstance(value, (int, float)) and not isinstance(value, bool) and \
                math.isfinite(value):
            return float(value)
    return None


def chunk_rows(rate_Hz: float) -> int:
    """Rows per chunk for a sample rate: CHUNK_S of samples."""
    return max(1, round(rate_Hz * CHUNK_S))
