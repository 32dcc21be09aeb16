"""The acceptance figures of one recorded grip, and their text beside the bounds.

``step_summary`` measures the closed-loop table (gripperd/bounds.py) on the telemetry of a grip
(the interferometer force stands for the true force); ``format_step`` prints it.  Used by
`gripperd simulate`, the studies and `gripperctl plot`, on simulated and bench recordings alike.

``reference_steps`` measures the same figures on every reference change of a record (the grip's
entry, each ``setpoint``), each against its own reference, one row per change (``format_steps``
prints them); without an interferometer it measures the Kalman estimate and says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gripperd.actuation import InputMap
from gripperd.bounds import SPEC_BOUNDS, Bound
from gripperd.config import Config
from gripperd.design import Design, estimator_covariances
from gripperd.metrics import lowpass_force, noise_reduction, overshoot_pct, step_figures
from gripperd.supervisor import State


def expected_std_at(d: Design, imap: InputMap, volts: float) -> float:
    """The running filter's predicted estimate-error std when the plant sits at ``volts``.

    The input noise is a voltage noise; in the model's input coordinate it is worth
    du/dV = imap.slope(V) times more (the electrostatic force grows ~V), so the process noise
    at the grip voltage is larger than at V_in0, where the design's optimum is computed.
    """
    _, post = estimator_covariances(d.model.A, d.Cy, d.M, d.Qw * imap.slope(volts) ** 2, d.Rv)
    return float(np.sqrt((d.model.C @ post @ d.model.C.T).item()))


def step_summary(cfg: Config, d: Design, imap: InputMap, data: np.ndarray) -> dict[str, Any]:
    """The acceptance table's figures (gripperd.bounds), measured on a recording of one grip."""
    kalman_optimum_std_N = d.estimate_error_std_N
    grip = np.flatnonzero(data["state"] == State.GRIP)
    if grip.size == 0:
        raise RuntimeError("the recording has no GRIP phase")
    g = data[grip[0]:grip[-1] + 1]
    t = g["t_s"] - g["t_s"][0]
    f0 = float(g["reference_N"][0])
    target = float(g["reference_N"][-1])
    f_true = g["force_ifm_N"]
    # the voltage excursion from the operating point (V_in0, or the scheduled contact voltage)
    fig = step_figures(t, f_true, f0, target, g["voltage_cmd_V"] - g["voltage_cmd_V"][0])
    # the same peak without the arms' ~1.8 kHz ringing (the amplifier's noise excites it in any
    # design): the controller's own overshoot
    lowpass = overshoot_pct(lowpass_force(f_true, cfg.loop.rate_Hz), f0, target)
    steady = g[t >= 0.03]
    err_true = steady["force_ifm_N"] - steady["reference_N"]
    est_err = steady["force_est_N"] - steady["force_ifm_N"]
    meas_err = steady["force_meas_N"] - steady["force_ifm_N"]
    reduction = noise_reduction(est_err, meas_err)
    meas_std = float(np.std(meas_err))
    optimum = 1.0 - kalman_optimum_std_N / meas_std
    v_grip = float(np.mean(steady["voltage_cmd_V"]))
    at_grip = expected_std_at(d, imap, v_grip)
    return {
        "reference_N": target,
        "operating_voltage_V": float(g["voltage_cmd_V"][0]),
        "contact_force_N": f0,
        **fig.as_dict(),
        "overshoot_lowpass_pct": lowpass,
        "force_error_mean_N": float(np.mean(err_true)),
        "estimate_error_max_N": float(np.max(np.abs(est_err))),
        "estimate_error_mean_N": float(np.mean(est_err)),
        "estimate_error_std_N": float(np.std(est_err)),
        "measurement_error_std_N": float(np.std(meas_err)),
        "kalman_optimum_std_N": kalman_optimum_std_N,
        "noise_reduction_pct": 100.0 * reduction,
        "noise_reduction_optimum_pct": 100.0 * optimum,
        "grip_voltage_V": v_grip,
        "expected_std_at_grip_N": at_grip,
        "noise_reduction_expected_at_grip_pct": 100.0 * (1.0 - at_grip / meas_std),
        "steady_window_s": float(t[-1] - 0.03),
    }


def format_step(s: dict[str, Any], bounds: tuple[Bound, ...] = SPEC_BOUNDS) -> str:
    """The step's figures beside their bounds (the acceptance table), one line each."""
    b = {x.figure: x for x in bounds}

    def row(name: str, value: str, bound: str) -> str:
        return f"  {name:<14} {value:<18} {bound}"

    return "\n".join([
        f"gripperd simulate step  (seed {s['seed']}, noise {s['noise_profile']})",
        row("reference", f"{s['reference_N'] * 1e6:.2f} uN", f"(contact force F0 "
            f"{s['contact_force_N'] * 1e6:+.3f} uN)"),
        row("t95", f"{s['t95_ms']:.2f} ms", b["t95_ms"].text()),
        row("overshoot", f"{s['overshoot_pct']:.2f} %",
            f"{b['overshoot_pct'].text()} ({s['overshoot_lowpass_pct']:.2f} % below 1 kHz)"),
        row("|dV| peak", f"{s['v_dev_peak_V']:.2f} V", b["v_dev_peak_V"].text()),
        row("mean error", f"{s['force_error_mean_N'] * 1e6:+.4f} uN",
            b["force_error_mean_N"].text()),
        row("est. max err", f"{s['estimate_error_max_N'] * 1e6:.4f} uN",
            b["estimate_error_max_N"].text()),
        row("est. std err", f"{s['estimate_error_std_N'] * 1e6:.4f} uN",
            f"Kalman optimum {s['kalman_optimum_std_N'] * 1e6:.4f} uN"),
        row("noise reduct.", f"{s['noise_reduction_pct']:.1f} %",
            f"{b['noise_reduction_pct'].text()}, optimum {s['noise_reduction_optimum_pct']:.1f} %"
            f" at V_in0, {s['noise_reduction_expected_at_grip_pct']:.1f} % expected at"
            f" {s['grip_voltage_V']:.1f} V"),
    ])


# ----------------------------------------------------------------------------- per reference change

STEADY_S = 0.03
"""The steady-state window of a change starts this long after it (as in ``step_summary``)."""
MIN_STEADY_S = 0.005
"""Less steady-state time than this after a change: no steady-state figures for it."""
MERGE_SAMPLES = 2
"""Reference moves closer than this many samples are one change (a ramp, a smooth profile)."""
SOURCES = {"interferometer": "force_ifm_N", "estimate": "force_est_N"}
SOURCE_TEXT = {"interferometer": "true force: interferometer",
               "estimate": "no interferometer: figures of the Kalman estimate, not of the true "
                           "force"}


@dataclass(frozen=True)
class StepTable:
    """The closed-loop figures of every reference change in a record, one row each, each
    measured against its own reference; ``notes`` say what could not be measured and why."""

    rows: list[dict[str, Any]]
    force_source: str | None  # "interferometer", "estimate", or None (no GRIP)
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"steps": self.rows, "force_source": self.force_source, "notes": self.notes}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def reference_changes(data: np.ndarray) -> list[tuple[int, int, int]]:
    """The reference changes inside GRIP: ``(segment_start, segment_end, run_start)`` indices
    (inclusive) per change.  A segment runs from the last sample at the old reference to the
    sample before the next change's, or to the end of the GRIP run; entering GRIP is a change
    (the reference moves from the contact force F0 to the target on the second GRIP tick)."""
    out: list[tuple[int, int, int]] = []
    for a, b in _runs(data["state"] == State.GRIP):
        r = data["reference_N"][a:b + 1]
        moved = np.flatnonzero(np.diff(r) != 0) + 1 + a
        if moved.size == 0:
            continue
        starts = moved[np.concatenate([[True], np.diff(moved) > MERGE_SAMPLES])]
        for k, s in enumerate(starts):
            end = int(starts[k + 1]) - 2 if k + 1 < len(starts) else int(b)
            out.append((int(s) - 1, end, int(a)))
    return out


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _change_row(cfg: Config, d: Design, imap: InputMap, seg: np.ndarray, v_op: float,
                source: str) -> tuple[dict[str, Any], list[str]]:
    t = seg["t_s"] - seg["t_s"][0]
    f0, target = float(seg["reference_N"][0]), float(seg["reference_N"][-1])
    steady_s = float(t[-1]) - STEADY_S
    notes: list[str] = []
    if source == "interferometer" and steady_s >= MIN_STEADY_S:
        row = step_summary(cfg, d, imap, seg)
        fig = step_figures(t, seg["force_ifm_N"], f0, target, seg["voltage_cmd_V"] - v_op)
        row.update(operating_voltage_V=v_op, v_dev_peak_V=fig.v_dev_peak_V)
    else:
        f = seg[SOURCES[source]]
        fig = step_figures(t, f, f0, target, seg["voltage_cmd_V"] - v_op)
        row = {"reference_N": target, "operating_voltage_V": v_op, "contact_force_N": f0,
               **fig.as_dict(),
               "overshoot_lowpass_pct": overshoot_pct(lowpass_force(f, cfg.loop.rate_Hz), f0,
                                                      target)}
        steady = seg[t >= STEADY_S]
        if steady_s >= MIN_STEADY_S:
            row["force_error_mean_N"] = float(np.mean(steady[SOURCES[source]]
                                                      - steady["reference_N"]))
            row["grip_voltage_V"] = float(np.mean(steady["voltage_cmd_V"]))
            row["steady_window_s"] = steady_s
        else:
            notes.append(f"only {float(t[-1]) * 1e3:.1f} ms until the next change or the end: "
                         "no steady-state figures")
        for key in ("force_error_mean_N", "estimate_error_max_N", "estimate_error_mean_N",
                    "estimate_error_std_N", "measurement_error_std_N", "noise_reduction_pct",
                    "noise_reduction_optimum_pct", "grip_voltage_V", "steady_window_s"):
            row.setdefault(key, None)
        row["kalman_optimum_std_N"] = d.estimate_error_std_N
    if not np.isfinite(row["t95_ms"]):
        notes.append("the force has not settled to 5 % of the step within the window: no t95")
    row = {k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in row.items()}
    return row, notes


def reference_steps(cfg: Config, data: np.ndarray, d: Design | None = None,
                    imap: InputMap | None = None, force: str = "auto") -> StepTable:
    """The figures of every reference change in ``data`` (telemetry rows), each against its
    own reference: t95 and overshoot from the change, |dV| from the operating point (the
    voltage GRIP started at), the steady-state errors from 30 ms after the change to the next.

    ``force``: which force the figures are of, ``"interferometer"`` (the true force),
    ``"estimate"`` (the Kalman estimate: without an interferometer, labelled as such), or
    ``"auto"`` (the interferometer where it has samples in GRIP).  Non-finite figures are None.
    """
    if d is None:
        from gripperd.design import design

        d = design(cfg)
    imap = imap or InputMap(cfg)
    grip = data["state"] == State.GRIP
    if not np.any(grip):
        return StepTable([], None, ["no GRIP phase in the samples: no closed-loop figures"])
    if force == "auto":
        force = "interferometer" if np.any(np.isfinite(data["force_ifm_N"][grip])) \
            else "estimate"
    if force not in SOURCES:
        raise ValueError(f"force must be auto, interferometer or estimate, not {force!r}")
    notes: list[str] = []
    if force == "estimate":
        notes.append("no interferometer force in GRIP: the figures are those of the Kalman "
                     "estimate (force_est_N), not of the true force; no estimate errors")
    if data["state"][0] == State.GRIP:
        notes.append("the samples start inside GRIP: the grip's own step is not in them")
    rows: list[dict[str, Any]] = []
    for n, (s, e, run) in enumerate(reference_changes(data), start=1):
        v_op = float(data["voltage_cmd_V"][run])
        row, row_notes = _change_row(cfg, d, imap, data[s:e + 1], v_op, force)
        rows.append({"change": n, "start_s": float(data["t_s"][s]),
                     "duration_s": float(data["t_s"][e] - data["t_s"][s]),
                     "from_N": float(data["reference_N"][s]), "force_source": force, **row})
        notes += [f"change {n}: {x}" for x in row_notes]
    if not rows:
        notes.append("no reference change in the GRIP samples: no step figures (record from "
                     "before the grip or the setpoint, e.g. start `gripperctl record` first)")
    return StepTable(rows, force, notes)


def format_steps(table: StepTable, bounds: tuple[Bound, ...] = SPEC_BOUNDS) -> str:
    """One line per reference change: its figures, against its own reference."""
    if not table.rows:
        return "no reference change: no closed-loop figures"

    def num(v: Any, fmt: str, scale: float = 1.0) -> str:
        return "-" if v is None else format(v * scale, fmt)

    lines = [f"closed-loop figures per reference change ({SOURCE_TEXT[table.force_source]})",
             f"  {'#':>2} {'at':>9} {'from -> to':>18} {'t95':>8} {'overshoot':>9} "
             f"{'|dV| peak':>9} {'mean err':>10} {'est. max err':>12} {'noise red.':>10}"]
    for r in table.rows:
        lines.append(
            f"  {r['change']:>2} {num(r['start_s'], '.1f', 1e3):>6} ms "
            f"{num(r['from_N'], '.2f', 1e6):>7} -> {num(r['reference_N'], '.2f', 1e6):>5} uN "
            f"{num(r['t95_ms'], '.2f'):>5} ms {num(r['overshoot_pct'], '.2f'):>7} % "
            f"{num(r['v_dev_peak_V'], '.2f'):>7} V {num(r['force_error_mean_N'], '+.4f', 1e6):>7}"
            f" uN {num(r['estimate_error_max_N'], '.4f', 1e6):>9} uN "
            f"{num(r['noise_reduction_pct'], '.1f'):>8} %")
    b = {x.figure: x for x in bounds}
    lines.append("  bounds (a 10 uN grip): " + ", ".join(
        f"{b[k].label} {b[k].text().removeprefix('bound ')}" for k in
        ("t95_ms", "overshoot_pct", "v_dev_peak_V", "force_error_mean_N",
         "estimate_error_max_N", "noise_reduction_pct")))
    return "\n".join(lines)
