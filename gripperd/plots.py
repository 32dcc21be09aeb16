"""Figures a reader of the paper would compare (Figs 4, 11, 14, 15): µN, V, ms at the edges."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gripperd.supervisor import State  # noqa: E402

STATE_COLOURS = {
    State.IDLE: "#ffffff", State.TARE: "#e8f0ff", State.APPROACH: "#fff4d6",
    State.GRIP: "#e6f6e6", State.RELEASE: "#f3e6f6", State.ESTOP: "#ffd6d6",
    State.FAULT: "#ffb3b3",
}


def _state_bands(ax, t_ms: np.ndarray, state: np.ndarray, label: bool) -> None:
    if t_ms.size == 0:
        return
    edges = np.flatnonzero(np.diff(state)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(state) - 1]])
    seen: set[int] = set()
    for a, b in zip(starts, ends, strict=True):
        st = State(int(state[a]))
        ax.axvspan(t_ms[a], t_ms[b], color=STATE_COLOURS[st], zorder=0, lw=0,
                   label=st.name if label and st not in seen else None)
        seen.add(st)


FORCE_TRACES = (  # column, colour, width, style, label: drawn only where it has finite samples
    ("force_meas_N", "0.65", 0.5, "-", "measured (sensor)"),
    ("force_ifm_N", "tab:green", 1.2, "-", "interferometer (true)"),
    ("force_est_N", "tab:blue", 1.2, "-", "estimated (Kalman)"),
    ("reference_N", "k", 1.0, "--", "reference"),
)
ZOOM_S = 0.015
"""The step panel: the first 15 ms after the first reference change (the paper's Figs 14/15)."""


def _force_traces(ax, data: np.ndarray, t_ms: np.ndarray, label: bool) -> None:
    for col, colour, lw, ls, name in FORCE_TRACES:
        if np.any(np.isfinite(data[col])):
            ax.plot(t_ms, data[col] * 1e6, color=colour, lw=lw, ls=ls,
                    label=name if label else None)


def _step_panel(ax_f, ax_v, data: np.ndarray, step: dict, operating_voltage_V: float) -> None:
    """The first ZOOM_S of a reference change: the traces, the 5 % band, t95 and the peak."""
    t0 = step["start_s"]
    keep = (data["t_s"] >= t0 - 0.001) & (data["t_s"] <= t0 + ZOOM_S)
    z = data[keep]
    t = (z["t_s"] - t0) * 1e3
    _state_bands(ax_f, t, z["state"], label=False)
    _force_traces(ax_f, z, t, label=False)
    f0, target = step["from_N"] * 1e6, step["reference_N"] * 1e6
    band = 0.05 * abs(target - f0)
    ax_f.axhspan(target - band, target + band, color="tab:orange", alpha=0.15, lw=0,
                 label="±5 % of the step")
    source = "force_ifm_N" if step["force_source"] == "interferometer" else "force_est_N"
    what = "true force" if source == "force_ifm_N" else "Kalman estimate"
    if step.get("t95_ms") is not None:
        ax_f.axvline(step["t95_ms"], color="tab:orange", lw=1.2,
                     label=f"t95 = {step['t95_ms']:.2f} ms ({what})")
    y = z[source][t >= 0]
    if y.size and np.any(np.isfinite(y)) and step.get("overshoot_pct") is not None:
        sign = 1.0 if target >= f0 else -1.0
        i = int(np.nanargmax(y * sign))
        ax_f.plot(t[t >= 0][i], y[i] * 1e6, "v" if sign > 0 else "^", color="tab:red", ms=7,
                  label=f"peak: overshoot {step['overshoot_pct']:.2f} %")
    ax_f.set_title(f"the step: {f0:.2f} → {target:.2f} µN, first "
                   f"{ZOOM_S * 1e3:g} ms", fontsize=9)
    ax_f.set_ylabel("force [µN]")
    ax_f.grid(alpha=0.3)
    ax_v.plot(t, z["voltage_cmd_V"], color="tab:red", lw=1.0)
    ax_v.axhline(operating_voltage_V, color="0.4", lw=0.8, ls=":")
    ax_v.set_xlabel("time from the change [ms]")
    ax_v.set_ylabel("voltage [V]")
    ax_v.grid(alpha=0.3)
    ax_v.set_xlim(-1.0, ZOOM_S * 1e3)
    ax_f.set_xlim(-1.0, ZOOM_S * 1e3)


def plot_grip(data: np.ndarray, out: Path, title: str, operating_voltage_V: float,
              window_s: tuple[float, float] | None = None,
              steps: list[dict] | None = None) -> Path:
    """Force (reference, measured, estimated, interferometer: those with samples), voltage
    and states; with ``steps`` (rows of grip_summary.reference_steps) each change marked, and
    a panel on the first 15 ms of the first one with its t95 and overshoot.  The legend lists
    only what is drawn, below the axes."""
    if window_s is not None:
        keep = (data["t_s"] >= window_s[0]) & (data["t_s"] <= window_s[1])
        data = data[keep]
    t = data["t_s"] * 1e3
    zoom = bool(steps) and data.size > 0
    fig = plt.figure(figsize=(13 if zoom else 10, 7.5), layout="constrained")
    grid = fig.add_gridspec(2, 2 if zoom else 1, height_ratios=[3, 2],
                            width_ratios=[2.2, 1] if zoom else [1])
    ax_f = fig.add_subplot(grid[0, 0])
    ax_v = fig.add_subplot(grid[1, 0], sharex=ax_f)
    _state_bands(ax_f, t, data["state"], label=True)
    _state_bands(ax_v, t, data["state"], label=False)
    _force_traces(ax_f, data, t, label=True)
    for step in steps or []:
        ax_f.axvline(step["start_s"] * 1e3, color="tab:orange", lw=0.8, ls=":")
        ax_f.annotate(f"#{step['change']}", (step["start_s"] * 1e3, 1.0),
                      xycoords=("data", "axes fraction"), xytext=(2, -10),
                      textcoords="offset points", fontsize=8, color="tab:orange")
    ax_f.set_ylabel("force [µN]")
    ax_f.set_title(title, fontsize=10)
    ax_f.grid(alpha=0.3)
    ax_v.plot(t, data["voltage_cmd_V"], color="tab:red", lw=1.0, label="commanded voltage")
    ax_v.axhline(operating_voltage_V, color="0.4", lw=0.8, ls=":",
                 label=f"V_in0 = {operating_voltage_V:g} V")
    ax_v.set_ylabel("voltage [V]")
    ax_v.set_xlabel("time [ms]")
    ax_v.grid(alpha=0.3)
    axes = [ax_f, ax_v]
    if zoom:
        assert steps is not None
        axes.append(fig.add_subplot(grid[0, 1]))
        _step_panel(axes[-1], fig.add_subplot(grid[1, 1]), data, steps[0], operating_voltage_V)
    handles, labels = [], []
    for ax in axes:
        h, lab = ax.get_legend_handles_labels()
        handles += h
        labels += lab
    if steps:
        handles.append(plt.Line2D([], [], color="tab:orange", lw=0.8, ls=":"))
        labels.append("reference change (#: row of the table)")
    fig.legend(handles, labels, loc="outside lower center", ncol=min(6, len(labels)),
               fontsize=8, frameon=False)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def plot_noise(data: np.ndarray, step_tick: int, out: Path) -> Path:
    """Fig 11: raw against filtered force, static and dynamic."""
    grip = data[data["state"] == State.GRIP]
    period_s = float(grip["t_s"][1] - grip["t_s"][0]) / float(grip["seq"][1] - grip["seq"][0])
    t = grip["t_s"] * 1e3
    t_step = step_tick * period_s * 1e3
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.5))
    for ax, (lo, hi, name) in zip(axes, ((None, None, "(a) 10 V step around V_in0"),
                                         (t_step - 2, t_step + 10, "(b) dynamic"),
                                         (t_step - 40, t_step - 5, "(c) static")), strict=True):
        keep = np.ones_like(t, dtype=bool) if lo is None else (t >= lo) & (t <= hi)
        ax.plot(t[keep], grip["force_meas_N"][keep] * 1e6, color="0.65", lw=0.5, label="raw")
        ax.plot(t[keep], grip["force_ifm_N"][keep] * 1e6, color="tab:green", lw=1.0,
                label="interferometer")
        ax.plot(t[keep], grip["force_est_N"][keep] * 1e6, color="tab:blue", lw=1.2,
                label="Kalman")
        ax.set_title(name)
        ax.set_xlabel("time [ms]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("force [µN]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def plot_static(volts: np.ndarray, measured: np.ndarray, model: np.ndarray, linear: np.ndarray,
                polynomial: np.ndarray, out: Path) -> Path:
    """Fig 4: tip displacement against voltage, simulated rig against both theories."""
    fig, ax = plt.subplots(figsize=(7, 5))
    vv = np.linspace(volts[0], volts[-1], 400)
    ax.plot(volts, linear * 1e6, "k--", lw=1.0, label="linear theory")
    ax.plot(volts, model * 1e6, color="tab:blue", lw=1.2, label="nonlinear theory (default u(V))")
    ax.plot(volts, polynomial * 1e6, color="tab:orange", lw=1.0, ls="-.",
            label="nonlinear, eq 9 polynomial")
    ax.plot(volts, measured * 1e6, "o", ms=4, color="tab:red", label="simulated rig (40 points)")
    ax.set_xlim(vv[0], vv[-1])
    ax.set_ylim(0, max(float(np.max(model)), float(np.max(measured))) * 1.6e6)
    ax.set_xlabel("actuation voltage [V]")
    ax.set_ylabel("actuated arm tip displacement [µm]")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)
