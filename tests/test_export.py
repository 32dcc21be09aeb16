"""`gripperctl export`: CSV and NetCDF that read back equal to the recording; a clear message
when the optional library is missing."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from gripperd import ctl, export, recording
from tests.test_recording_format import _samples, write


@pytest.fixture
def h5(tmp_path: Path) -> Path:
    return write(tmp_path / "grip.h5", _samples(300, seed=3), lost=(100, 5))


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = ctl.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _same(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype.names == b.dtype.names
    for name in a.dtype.names:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)  # NaN == NaN here


def test_csv_reads_back_equal(h5: Path, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "grip.csv"
    code, text, err = _run(["export", str(h5), "--csv", str(out)], capsys)
    assert (code, err) == (0, "") and f"exported 300 samples of {h5} to {out}" in text
    samples, _ = recording.read(h5)
    _same(export.read_csv(out), samples)
    header, first = out.read_text().splitlines()[:2]
    assert header.split(",") == list(samples.dtype.names)
    assert first.split(",")[2] == "IDLE" and "NaN" in first.split(",")
    pd = pytest.importorskip("pandas")
    df = pd.read_csv(out)
    assert df["force_meas_N"].tolist() == samples["force_meas_N"].tolist()
    assert math.isnan(df["force_est_N"].iloc[0]) and df["state"].iloc[-1] == "GRIP"


def test_netcdf_reads_back_equal(h5: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    xr = pytest.importorskip("xarray")
    out = tmp_path / "grip.nc"
    code, text, err = _run(["export", str(h5), "--netcdf", str(out)], capsys)
    assert (code, err) == (0, ""), err
    assert "NetCDF-4" in text
    back = xr.open_dataset(out).load()
    xr.testing.assert_identical(back, export.dataset(h5))
    assert back["force_meas_N"].attrs["units"] == "N" and list(back.coords) == ["t_s"]
    assert back["state"].dtype.metadata["enum"]["GRIP"] == 3
    samples, attrs = recording.read(h5)
    np.testing.assert_array_equal(back["force_est_N"].values, samples["force_est_N"])
    assert back.attrs["config_toml"] == attrs["config_toml"] and back.attrs["complete"] == 1
    gaps = xr.open_dataset(out, group="gaps")
    assert gaps["first_missing_seq"].values.tolist() == [1100]
    assert gaps["count"].values.tolist() == [5]


def test_format_1_file_exports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import h5py

    data = _samples(40)
    old = tmp_path / "v1.h5"
    with h5py.File(old, "w") as f:
        f.create_dataset("samples", data=data)
        f.attrs["complete"] = True
    out = tmp_path / "v1.csv"
    assert _run(["export", str(old), "--csv", str(out)], capsys)[0] == 0
    _same(export.read_csv(out), data)


def test_missing_library_and_usage(h5: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("h5netcdf", "netCDF4") else
                        real(name, *a))
    code, _, err = _run(["export", str(h5), "--netcdf", str(tmp_path / "x.nc")], capsys)
    assert code == 1 and err.count("\n") == 1
    assert "needs h5netcdf or netCDF4" in err and "pip install xarray h5netcdf" in err
    code, _, err = _run(["export", str(h5)], capsys)
    assert code == 2 and "--csv OUT.csv or --netcdf OUT.nc" in err
    code, _, err = _run(["export", str(tmp_path / "absent.h5"), "--csv",
                         str(tmp_path / "a.csv")], capsys)
    assert code == 1 and "no such file" in err
