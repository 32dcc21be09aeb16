"""The recording's file format: xarray (h5netcdf), plain h5py and MATLAB-style readers see named
columns with units on a time axis; format-1 files still read."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import h5py
import numpy as np
import pytest

from gripperd import recording, telemetry
from gripperd.supervisor import State

N_STATES = 4


def _samples(n: int, seed: int = 7) -> np.ndarray:
    """A grip's worth of telemetry rows: IDLE, TARE, APPROACH, GRIP (fixed seed)."""
    rng = np.random.default_rng(seed)
    b = np.zeros(n, dtype=telemetry.block_dtype(N_STATES))
    b["seq"] = np.arange(1000, 1000 + n)
    b["t_s"] = b["seq"] / 20000.0
    b["state"] = np.repeat([0, 1, 2, 3], -(-n // 4))[:n]
    b["vout_V"] = 2.25 + rng.normal(0.0, 8e-3, n)
    b["force_meas_N"] = rng.normal(5e-6, 4e-7, n)
    b["force_est_N"] = np.where(b["state"] == 3, rng.normal(1e-5, 1e-8, n), np.nan)
    b["force_ifm_N"] = np.nan
    b["reference_N"] = np.where(b["state"] == 3, 1e-5, 0.0)
    b["voltage_cmd_V"] = np.linspace(0.0, 60.0, n)
    for i in range(N_STATES):
        b[f"x{i}"] = rng.normal(size=n)
    return b


def write(path: Path, samples: np.ndarray, lost: tuple[int, int] | None = None) -> Path:
    started = recording.utc_now()
    attrs = {"sample_rate_Hz": 20000.0, "record_started_at": started, "config_toml": "x = 1",
             "gains_json": "{}", "n_states": N_STATES}
    with recording.RecordingWriter(path, samples.dtype, attrs, chunk_rows=64) as w:
        cap = recording.Capture(w, samples.size + (lost[1] if lost else 0))
        if lost is None:
            cap.add(samples)
        else:  # a run of lost samples in the middle
            cut = lost[0]
            cap.add(samples[:cut])
            rest = samples[cut:].copy()
            rest["seq"] += lost[1]
            cap.add(rest)
        w.close(complete=cap.done)
    return path


@pytest.fixture(scope="module")
def data() -> np.ndarray:
    return _samples(500)


@pytest.fixture
def h5(tmp_path: Path, data: np.ndarray) -> Path:
    return write(tmp_path / "grip.h5", data, lost=(200, 30))


def test_xarray_opens_it_in_one_line(h5: Path, data: np.ndarray) -> None:
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    ds = xr.open_dataset(h5, engine="h5netcdf")
    assert list(ds.coords) == ["t_s"] and ds["t_s"].attrs["units"] == "s"
    assert list(ds.data_vars) == [n for n in data.dtype.names if n != "t_s"]  # telemetry order
    for name in ("vout_V", "voltage_cmd_V"):
        assert ds[name].attrs["units"] == "V" and ds[name].dims == ("t_s",)
    assert ds["force_meas_N"].attrs["units"] == "N"
    assert "Kalman" in ds["force_est_N"].attrs["long_name"]
    assert ds["x0"].attrs["units"] == "1"
    assert ds["seq"].dtype == np.int64 and ds["state"].dtype == np.uint8
    assert ds["state"].dtype.metadata["enum"] == {s.name: s.value for s in State}
    np.testing.assert_array_equal(ds["t_s"].values, data["t_s"])
    np.testing.assert_array_equal(ds["force_est_N"].values, data["force_est_N"])  # NaN kept
    # pandas through xarray: one column per variable, indexed by time
    df = ds.to_dataframe()
    assert df.index.name == "t_s" and len(df) == data.size
    assert df["force_meas_N"].iloc[3] == data["force_meas_N"][3]
    # the gap records are a group of their own
    gaps = xr.open_dataset(h5, engine="h5netcdf", group="gaps")
    assert gaps["first_missing_seq"].values.tolist() == [1200]
    assert gaps["count"].values.tolist() == [30]
    assert ds.attrs["format_version"] == 2 and ds.attrs["complete"] == 1


def test_plain_h5py_gives_plain_arrays(h5: Path, data: np.ndarray) -> None:
    with h5py.File(h5, "r") as f:
        assert f["t_s"].is_scale
        assert f["force_meas_N"].dims[0][0] == f["t_s"]  # every column on the time scale
        np.testing.assert_array_equal(f["force_meas_N"][...], data["force_meas_N"])
        assert f["force_meas_N"].attrs["units"] == "N"
        assert h5py.check_enum_dtype(f["state"].dtype) == {s.name: s.value for s in State}
        assert f["state"].attrs["flag_meanings"] == " ".join(s.name for s in State)
        np.testing.assert_array_equal(f["state"][...], data["state"].astype(np.uint8))
        assert f["seq"].dtype == np.int64
        assert f.attrs["column_names"].split() == list(data.dtype.names)
        start = dt.datetime.fromisoformat(f.attrs["time_coverage_start"])
        assert start.utcoffset() == dt.timedelta(0)
        assert f.attrs["time_coverage_start"] == f.attrs["record_started_at"]
        assert f.attrs["lost_samples"] == 30 and f.attrs["complete"] == 1
    samples, attrs = recording.read(h5)
    assert samples.dtype == data.dtype  # the reader gives the telemetry dtype back
    for name in data.dtype.names:
        np.testing.assert_array_equal(samples[name], data[name] + (
            np.where(np.arange(data.size) >= 200, 30, 0) if name == "seq" else 0))
    assert attrs["complete"] is True
    assert recording.read_gaps(h5).tolist() == [[1200, 30]]


def test_state_codes_are_the_supervisors() -> None:
    assert tuple(s.name for s in sorted(State, key=int)) == recording.STATE_NAMES


def test_format_1_files_still_read(tmp_path: Path, data: np.ndarray) -> None:
    old = tmp_path / "v1.h5"
    with h5py.File(old, "w") as f:
        f.create_dataset("samples", data=data)
        f.create_dataset("gaps", data=np.array([[7, 2]], dtype="<i8"))
        f.attrs["format_version"] = 1
        f.attrs["complete"] = True
    samples, attrs = recording.read(old)
    np.testing.assert_array_equal(samples["force_meas_N"], data["force_meas_N"])
    assert attrs["complete"] is True
    assert recording.read_gaps(old).tolist() == [[7, 2]]
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.create_dataset("something", data=np.zeros((3, 3)))
    with pytest.raises(recording.RecordingError, match="not a gripperd recording"):
        recording.read(foreign)


def test_a_crash_mid_chunk_reads_the_rows_every_column_has(tmp_path: Path,
                                                           data: np.ndarray) -> None:
    h5 = write(tmp_path / "c.h5", data)
    with h5py.File(h5, "a") as f:  # as if the writer died after resizing some columns only
        f["x3"].resize(data.size + 10, axis=0)
    samples, _ = recording.read(h5)
    assert samples.size == data.size
