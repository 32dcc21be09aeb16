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


def plot_grip(data: np.ndarray, out: Path, title: str, operating_voltage_V: float,
              window_s: tuple[float, float] | None = None) -> Path:
    """Force (reference, measured, estimated, interferometer), voltage and states."""
    if window_s is not None:
        keep = (data["t_s"] >= window_s[0]) & (data["t_s"] <= window_s[1])
        data = data[keep]
    t = data["t_s"] * 1e3
    fig, (ax_f, ax_v) = plt.subplots(2, 1, sharex=True, figsize=(10, 7),
                                     gridspec_kw={"height_ratios": [3, 2]})
    _state_bands(ax_f, t, data["state"], label=True)
    _state_bands(ax_v, t, data["state"], label=False)
    ax_f.plot(t, data["force_meas_N"] * 1e6, color="0.65", lw=0.5, label="measured (sensor)")
    if np.any(np.isfinite(data["force_ifm_N"])):
        ax_f.plot(t, data["force_ifm_N"] * 1e6, color="tab:green", lw=1.2,
                  label="interferometer (true)")
    ax_f.plot(t, data["force_est_N"] * 1e6, color="tab:blue", lw=1.2, label="estimated (Kalman)")
    ax_f.plot(t, data["reference_N"] * 1e6, color="k", lw=1.0, ls="--", label="reference")
    ax_f.set_ylabel("force [µN]")
    ax_f.set_title(title)
    ax_f.legend(loc="lower right", fontsize=8, ncol=2)
    ax_f.grid(alpha=0.3)
    ax_v.plot(t, data["voltage_cmd_V"], color="tab:red", lw=1.0, label="commanded voltage")
    ax_v.axhline(operating_voltage_V, color="0.4", lw=0.8, ls=":",
                 label=f"V_in0 = {operating_voltage_V:g} V")
    ax_v.set_ylabel("voltage [V]")
    ax_v.set_xlabel("time [ms]")
    ax_v.legend(loc="lower right", fontsize=8)
    ax_v.grid(alpha=0.3)
    fig.tight_layout()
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
