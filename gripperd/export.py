"""Recordings in other tools' formats: an xarray Dataset, CSV and NetCDF (`gripperctl export`).

Every function reads both recording formats (``gripperd.recording``).  CSV needs nothing beyond
the standard library; the Dataset needs ``xarray``, NetCDF ``xarray`` with ``h5netcdf`` or
``netCDF4`` (``pip install xarray h5netcdf``, or the ``netcdf`` extra of gripperd): without them
``MissingLibrary`` says what to install.

- CSV: a header line of column names (the unit is the name's suffix: ``t_s``, ``force_meas_N``),
  one line per sample, ``state`` by name (IDLE ... FAULT), ``seq`` as an integer, every other
  value the shortest decimal that reads back to the same float64, ``NaN`` for a missing value
  (pandas ``read_csv`` and MATLAB ``readtable`` read it as is).
- NetCDF-4: the variables of ``dataset`` (``t_s`` coordinate, ``units`` and ``long_name`` on each,
  ``state`` a netCDF enum) with the recording's attributes; the gap records in the group
  ``gaps``.
"""

from __future__ import annotations

import csv
import importlib.util
import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gripperd import recording
from gripperd.recording import RecordingError

if TYPE_CHECKING:
    import xarray as xr

INSTALL_HINT = "pip install xarray h5netcdf"


class MissingLibrary(RecordingError):
    """An optional library the export needs is not installed; the message says which."""


def _xarray() -> Any:
    try:
        import xarray
    except ImportError:
        raise MissingLibrary(f"this export needs xarray, which is not installed "
                             f"({INSTALL_HINT})") from None
    return xarray


def netcdf_engine() -> str:
    """The xarray engine that writes NetCDF-4 here: h5netcdf, else netCDF4."""
    for module, engine in (("h5netcdf", "h5netcdf"), ("netCDF4", "netcdf4")):
        if importlib.util.find_spec(module) is not None:
            return engine
    raise MissingLibrary(f"NetCDF export needs h5netcdf or netCDF4, neither is installed "
                         f"({INSTALL_HINT})")


STATE_ENUM = np.dtype("u1", metadata={"enum": {n: i for i, n in enumerate(recording.STATE_NAMES)},
                                      "enum_name": "state_t"})


def _attr(value: Any) -> Any:
    """A recording attribute as netCDF can store it (no booleans, no None)."""
    if isinstance(value, bool):
        return np.int8(value)
    if isinstance(value, list):
        return np.asarray(value)
    return value


def _variable_attrs(name: str) -> dict[str, Any]:
    out: dict[str, Any] = {"units": recording.column_unit(name)}
    text = dict(recording.telemetry.BASE_FIELDS).get(name)
    if text is None and name.startswith("x") and name[1:].isdigit():
        text = (f"Kalman state estimate x_hat[{name[1:]}], coordinates of the design model "
                "(nan outside GRIP)")
    if text is not None:
        out["long_name"] = text
    if name == "state":
        out["flag_values"] = np.arange(len(recording.STATE_NAMES), dtype=np.uint8)
        out["flag_meanings"] = " ".join(recording.STATE_NAMES)
    return out


def _typed(name: str, values: np.ndarray) -> np.ndarray:
    if name == "seq":
        return values.astype(np.int64)
    if name == "state":
        return values.astype(np.uint8).astype(STATE_ENUM)
    return values


def dataset(path: str | Path) -> xr.Dataset:
    """The recording as an xarray Dataset: one variable per column on the ``t_s`` coordinate,
    ``units`` and ``long_name`` on each, the file's attributes on the Dataset.  (A format-2
    file also opens directly: ``xr.open_dataset(path, engine="h5netcdf")``.)"""
    xr = _xarray()
    samples, attrs = recording.read(path)
    names = [n for n in samples.dtype.names or () if n != recording.TIME]
    data = {n: (recording.TIME, _typed(n, samples[n]), _variable_attrs(n)) for n in names}
    coords = {recording.TIME: (recording.TIME, samples[recording.TIME],
                               _variable_attrs(recording.TIME))}
    return xr.Dataset(data, coords=coords,
                      attrs={k: _attr(v) for k, v in attrs.items() if v is not None})


def gaps_dataset(path: str | Path) -> xr.Dataset:
    """The gap records: ``count`` on the ``first_missing_seq`` coordinate."""
    xr = _xarray()
    gaps = recording.read_gaps(path)
    return xr.Dataset(
        {recording.GAP_COUNT: (recording.GAP_FIRST, gaps[:, 1],
                               {"long_name": "number of samples lost in the run"})},
        coords={recording.GAP_FIRST: (recording.GAP_FIRST, gaps[:, 0],
                                      {"long_name": "first sequence number of a run of lost "
                                                    "samples"})})


def _cell(name: str, value: float) -> str:
    if name == "state":
        code = int(value)
        return recording.STATE_NAMES[code] if 0 <= code < len(recording.STATE_NAMES) else str(code)
    if name == "seq":
        return str(int(value))
    return repr(value) if math.isfinite(value) else ("NaN" if math.isnan(value) else
                                                     ("Inf" if value > 0 else "-Inf"))


def write_csv(path: str | Path, out: str | Path) -> int:
    """Write the samples as CSV; returns the number of rows."""
    samples, _ = recording.read(path)
    names = list(samples.dtype.names or ())
    columns = [samples[n].tolist() for n in names]
    with open(out, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        for row in zip(*columns, strict=True):
            w.writerow([_cell(n, v) for n, v in zip(names, row, strict=True)])
    return int(samples.size)


def read_csv(path: str | Path) -> np.ndarray:
    """A CSV written by ``write_csv`` back as the recording's structured array (float64)."""
    codes = {n: float(i) for i, n in enumerate(recording.STATE_NAMES)}
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    names, body = rows[0], rows[1:]
    out = np.empty(len(body), dtype=np.dtype([(n, "<f8") for n in names]))
    for j, name in enumerate(names):
        cells = [r[j] for r in body]
        out[name] = [codes[c] for c in cells] if name == "state" else [float(c) for c in cells]
    return out


def write_netcdf(path: str | Path, out: str | Path) -> str:
    """Write the recording as NetCDF-4 (samples at the root, gap records in group ``gaps``);
    returns the engine used."""
    engine = netcdf_engine()
    ds = dataset(path)
    no_fill = {name: {"_FillValue": None} for name in ds.variables}  # NaN is a value here
    with warnings.catch_warnings():  # h5netcdf warns of a fill value that is not written
        warnings.filterwarnings("ignore", message="Creating variable with default fill_value")
        ds.to_netcdf(out, mode="w", engine=engine, format="NETCDF4", encoding=no_fill)
    gaps_dataset(path).to_netcdf(out, mode="a", group=recording.GAPS, engine=engine,
                                 format="NETCDF4")
    return engine
