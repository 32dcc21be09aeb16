"""`gripperd simulate montecarlo`: the 10 µN grip on N truth plants drawn from stated ranges.

Each draw is one truth plant (drivers/truth.py): the arms' own modes (±12.3 %, the paper's bound
on its resonance frequencies), their damping ratios (×0.5-×2), the plant's gain (±20 %), the ball
stiffness k0 (×0.5-×2: identified from one 10 V step), the sensing arm's true stiffness, the
MS3110 sensitivity error (S_n ±5 %), a drifting offset and the voltage at which the ball is
touched, drawn from ``[sim.montecarlo]`` (docs/model.md, "Monte Carlo").  Every design runs the
``step`` experiment's procedure (tare, approach, 10 µN grip held 0.5 s, release) on the same
plant with the same noise seed: the paper's design (config/paper.toml's ``[design]``, ``[limits]``
and ``[loop]``), the offset-free preset (``studies.offset_free`` of it) and the configuration's
own (the project's default).

**Calibration.** With S_n off by e, the loop holds the *sensed* force at the reference and the
interferometer sees (1 + e) times it: up to 0.5 µN at 10 µN, invisible to any feedback and removed
only by calibrating S_n against the interferometer.  The bounds are judged *as calibrated*: the
interferometer force expressed in the sensor's calibration (divided by 1 + e), i.e. what the loop
would give once S_n is calibrated; the raw figures against the interferometer are computed, counted
and printed beside them.  (The sensing arm's true stiffness makes the ball force differ from the
interferometer's by k_b/6.48; no bench can see that either, and it is listed with each draw.)

``unsafe`` counts the runs (per design) that went unstable (non-finite control, a run that never
reaches GRIP or IDLE), faulted (any FAULT), or hit a limit (the voltage clamped to [0, V_max] or
slew-limited); each kind is also counted on its own.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from gripperd.bounds import SPEC_BOUNDS, misses, pass_counts
from gripperd.config import CONFIG_DIR, Config, load_config
from gripperd.design import Design, design
from gripperd.grip_summary import step_summary
from gripperd.harness import ScenarioResult

PARAMETERS = ("actuation_mode_Hz", "sensing_mode_Hz", "actuation_damping_ratio",
              "sensing_damping_ratio", "gain_factor", "ball_stiffness_factor",
              "sensing_stiffness_N_per_m", "sensitivity_error", "sensor_offset_drift_N_per_s",
              "contact_voltage_V")
"""What a draw sets (TruthParams fields and SimParams fields)."""
_SIM_FIELDS = ("gain_factor", "ball_stiffness_factor", "sensor_offset_drift_N_per_s",
               "contact_voltage_V")


def draw_parameters(cfg: Config, rng: np.random.Generator) -> dict[str, float]:
    """One truth plant from ``cfg.sim.montecarlo``: uniform spreads, log-uniform factors."""
    mc, tp = cfg.sim.montecarlo, cfg.sim.truth

    def uniform(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi))

    def log_uniform(lo: float, hi: float) -> float:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    s, damping = mc.mode_frequency_spread, mc.damping_factor_range
    return {
        "actuation_mode_Hz": tp.actuation_mode_Hz * uniform(1.0 - s, 1.0 + s),
        "sensing_mode_Hz": tp.sensing_mode_Hz * uniform(1.0 - s, 1.0 + s),
        "actuation_damping_ratio": tp.actuation_damping_ratio * log_uniform(*damping),
        "sensing_damping_ratio": tp.sensing_damping_ratio * log_uniform(*damping),
        "gain_factor": uniform(1.0 - mc.gain_spread, 1.0 + mc.gain_spread),
        "ball_stiffness_factor": log_uniform(*mc.ball_stiffness_factor_range),
        "sensing_stiffness_N_per_m": uniform(*mc.sensing_stiffness_range_N_per_m),
        "sensitivity_error": uniform(-mc.sensitivity_error_spread, mc.sensitivity_error_spread),
        "sensor_offset_drift_N_per_s": uniform(-mc.offset_drift_spread_N_per_s,
                                               mc.offset_drift_spread_N_per_s),
        "contact_voltage_V": uniform(*mc.contact_voltage_range_V),
    }


def with_draw(cfg: Config, params: dict[str, float]) -> Config:
    """``cfg`` with its simulated rig set to the truth plant of one draw."""
    sim_kw = {k: params[k] for k in _SIM_FIELDS if k in params}
    truth_kw = {k: v for k, v in params.items() if k not in _SIM_FIELDS}
    sim = cfg.sim.model_copy(update={"plant": "truth", **sim_kw,
                                     "truth": cfg.sim.truth.model_copy(update=truth_kw)})
    return cfg.model_copy(update={"sim": sim})


def design_configs(cfg: Config) -> dict[str, Config]:
    """The three designs compared, each with ``cfg``'s simulated rig."""
    from gripperd.studies import offset_free

    paper_file = load_config(CONFIG_DIR / "paper.toml")
    paper = cfg.model_copy(update={"design": paper_file.design, "limits": paper_file.limits,
                                   "loop": cfg.loop.model_copy(update={
                                       "settle_s": paper_file.loop.settle_s,
                                       "tare_s": paper_file.loop.tare_s})})
    return {"paper": paper, "offset_free": offset_free(paper), "default": cfg}


def run_grip(cfg: Config, d: Design, seed: int) -> tuple[np.ndarray, dict[str, Any]]:
    """The ``step`` experiment's procedure on ``cfg``'s rig with a precomputed design:
    (recording, safety record)."""
    from gripperd.drivers.sim import SimRig
    from gripperd.engine import LoopEngine, Recorder
    from gripperd.harness import LockstepHarness
    from gripperd.safety import Fault
    from gripperd.scenarios import GRIP_FORCE_N, HOLD_S
    from gripperd.supervisor import State

    rig = SimRig(cfg, seed=seed)
    rec = Recorder()
    b = LockstepHarness(cfg, rig, LoopEngine(cfg, rig.as_rig(), d=d, sink=rec), rec)
    sup = b.engine.sup
    safety: dict[str, Any] = {"unstable": False, "fault": "", "limit": False}
    try:
        b.run(b.seconds(0.002))
        sup.cmd_tare()
        b.run_until(lambda: sup.state == State.IDLE and sup.tared, 1.0, "tare")
        sup.cmd_grip(GRIP_FORCE_N)
        b.run_until(lambda: sup.state in (State.GRIP, State.FAULT), 1.0, "GRIP")
        if sup.state == State.GRIP:
            b.run(b.seconds(HOLD_S), until=lambda: sup.state != State.GRIP)
        if sup.state == State.GRIP:
            sup.cmd_release()
            b.run_until(lambda: sup.state == State.IDLE, 1.0, "release")
            b.run(b.seconds(0.005))
    except RuntimeError as exc:
        safety["unstable"] = True
        safety["fault"] = str(exc)
    if sup.fault != Fault.NONE:
        safety["fault"] = sup.fault.name
        safety["unstable"] = safety["unstable"] or sup.fault == Fault.NONFINITE
    safety["limit"] = sup.clamped > 0 or sup.slewed > 0
    safety["clamped"], safety["slewed"] = sup.clamped, sup.slewed
    return b.samples(), safety


def _summaries(cfg: Config, d: Design, data: np.ndarray, sensitivity_error: float
               ) -> tuple[dict[str, Any], dict[str, Any]]:
    """(as calibrated, raw): the step's figures with the interferometer force divided by
    1 + e (the sensor's calibration), and against the interferometer as it is."""
    from gripperd.actuation import InputMap

    imap = InputMap(cfg)
    raw = step_summary(cfg, d, imap, data)
    cal_data = data.copy()
    cal_data["force_ifm_N"] = data["force_ifm_N"] / (1.0 + sensitivity_error)
    return step_summary(cfg, d, imap, cal_data), raw


def _worst(values: list[float], kind: str) -> float:
    """The worst of a figure over the draws (a step that never settles: inf)."""
    v = [math.inf if not math.isfinite(x) else x for x in values]
    if not v:
        return math.nan
    if kind == "max":
        return max(v)
    if kind == "min":
        return min(v)
    return max(v, key=abs)


def study_montecarlo(cfg: Config, seed: int | None, plot: Path | None,
                     n: int = 200) -> ScenarioResult:
    """N truth plants, three designs, the acceptance table's pass fractions and worst cases."""
    seed = cfg.sim.seed if seed is None else seed
    if n < 1:
        raise ValueError("montecarlo needs n >= 1")
    rng = np.random.default_rng(seed)
    draws = [draw_parameters(cfg, rng) for _ in range(n)]
    noise_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=n)]
    cfgs = design_configs(cfg)
    t0 = time.perf_counter()
    designs = {name: design(c) for name, c in cfgs.items()}
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in cfgs}
    ticks = 0
    for i, (params, nseed) in enumerate(zip(draws, noise_seeds, strict=True)):
        for name, base in cfgs.items():
            c = with_draw(base, params)
            data, safety = run_grip(c, designs[name], nseed)
            ticks += len(data)
            row: dict[str, Any] = {"draw": i, "noise_seed": nseed, **safety}
            try:
                cal, raw = _summaries(c, designs[name], data, params["sensitivity_error"])
                row["calibrated"] = {b.figure: cal[b.figure] for b in SPEC_BOUNDS}
                row["raw"] = {b.figure: raw[b.figure] for b in SPEC_BOUNDS}
            except RuntimeError as exc:  # no GRIP phase
                row["calibrated"] = row["raw"] = {"failed": str(exc)}
            if safety["unstable"] or safety["fault"]:
                row["calibrated"] = {**row["calibrated"], "failed": safety["fault"] or "unstable"}
                row["raw"] = {**row["raw"], "failed": safety["fault"] or "unstable"}
            row["misses"] = misses(row["calibrated"])
            rows[name].append(row)
        if (i + 1) % 10 == 0 or i + 1 == n:
            el = time.perf_counter() - t0
            print(f"montecarlo: {i + 1}/{n} draws, {el:.0f} s", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t0
    summary: dict[str, Any] = {"n": n, "seed": seed, "elapsed_s": elapsed, "ticks": ticks,
                               "draws": [{"draw": i, **p} for i, p in enumerate(draws)],
                               "designs": {}}
    for name, rs in rows.items():
        summary["designs"][name] = _design_summary(rs, draws)
    text = format_montecarlo(summary)
    if plot is not None:
        _plot(rows, plot)
        text += f"\n  plot           {plot}"
    return ScenarioResult(summary, text, samples=np.zeros(0))


def _design_summary(rs: list[dict[str, Any]], draws: list[dict[str, float]]) -> dict[str, Any]:
    n = len(rs)
    cal = pass_counts(r["calibrated"] for r in rs)
    raw = pass_counts(r["raw"] for r in rs)
    ok = [r for r in rs if "failed" not in r["calibrated"]]
    worst = {b.figure: _worst([r["calibrated"][b.figure] for r in ok], b.kind)
             for b in SPEC_BOUNDS}
    worst_raw = {b.figure: _worst([r["raw"][b.figure] for r in ok], b.kind) for b in SPEC_BOUNDS}
    unstable = sum(1 for r in rs if r["unstable"])
    faulted = sum(1 for r in rs if r["fault"])
    limit = sum(1 for r in rs if r["limit"])
    unsafe = sum(1 for r in rs if r["unstable"] or r["fault"] or r["limit"])
    failing = [{"draw": r["draw"], "misses": r["misses"], "noise_seed": r["noise_seed"],
                "figures": r["calibrated"], "parameters": draws[r["draw"]]}
               for r in rs if r["misses"]]
    return {
        "pass_all_fraction": cal["pass_all"] / n,
        "pass_fraction": {f: k / n for f, k in cal["pass"].items()},
        "pass_counts": cal,
        "raw_pass_all_fraction": raw["pass_all"] / n,
        "raw_pass_fraction": {f: k / n for f, k in raw["pass"].items()},
        "raw_pass_counts": raw,
        "worst": worst,
        "worst_raw": worst_raw,
        "unsafe": unsafe,
        "unstable": unstable,
        "faulted": faulted,
        "limit_hits": limit,
        "failing": failing,
    }


def _fmt(figure: str, v: float | None) -> str:
    b = {x.figure: x for x in SPEC_BOUNDS}[figure]
    if v is None or not math.isfinite(v):  # (--json writes a non-finite value as null)
        return "never"
    return f"{v * b.scale:+.3f}" if b.kind == "abs" else f"{v * b.scale:.3f}"


def format_montecarlo(s: dict[str, Any]) -> str:
    """The table: per design, the fraction of draws meeting each bound and all, worst cases."""
    n = s["n"]
    names = list(s["designs"])
    lines = [f"gripperd simulate montecarlo: {n} truth plants (seed {s['seed']}), 10 uN grip;"
             " judged as calibrated (S_n against the interferometer), raw in brackets",
             f"  {'bound':<28}" + "".join(f"{nm:>26}" for nm in names)]
    for b in SPEC_BOUNDS:
        cells = []
        for nm in names:
            d = s["designs"][nm]
            ok, raw = d["pass_counts"]["pass"][b.figure], d["raw_pass_counts"]["pass"][b.figure]
            cells.append(f"{ok:>4}/{n} ({raw:>3}) w {_fmt(b.figure, d['worst'][b.figure]):>8}")
        lines.append(f"  {b.label + ' ' + b.text().replace('bound ', ''):<28}"
                     + "".join(f"{c:>26}" for c in cells))
    lines.append(f"  {'all bounds':<28}" + "".join(
        f"{s['designs'][nm]['pass_counts']['pass_all']:>4}/{n} "
        f"({s['designs'][nm]['raw_pass_counts']['pass_all']:>3}){'':>11}" for nm in names))
    lines.append(f"  {'unsafe (unstable/fault/limit)':<28}" + "".join(
        f"{s['designs'][nm]['unsafe']:>9} ({s['designs'][nm]['unstable']}/"
        f"{s['designs'][nm]['faulted']}/{s['designs'][nm]['limit_hits']}){'':>10}"
        for nm in names))
    for nm in names:
        fails = s["designs"][nm]["failing"]
        if not fails:
            continue
        lines.append(f"  {nm}: {len(fails)} draws miss a bound; the first ones:")
        for f in fails[:8]:
            p = f["parameters"]
            lines.append(
                f"    #{f['draw']:<4} {', '.join(f['misses'])}: "
                f"f_a {p['actuation_mode_Hz']:.0f} Hz,"
                f" f_b {p['sensing_mode_Hz']:.0f} Hz, zeta {p['actuation_damping_ratio']:.4f}/"
                f"{p['sensing_damping_ratio']:.4f}, gain {p['gain_factor']:.3f},"
                f" k0 x{p['ball_stiffness_factor']:.2f}, e {p['sensitivity_error'] * 100:+.1f} %,"
                f" drift {p['sensor_offset_drift_N_per_s'] * 1e9:+.0f} nN/s,"
                f" touch {p['contact_voltage_V']:.2f} V")
    lines.append(f"  {n} draws x {len(names)} designs in {s['elapsed_s']:.0f} s"
                 f" ({s['ticks']} ticks)")
    return "\n".join(lines)


def _plot(rows: dict[str, list[dict[str, Any]]], out: Path) -> None:
    from gripperd.plots import plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    for ax, b in zip(axes.ravel(), SPEC_BOUNDS, strict=True):
        for name, rs in rows.items():
            vals = [r["calibrated"][b.figure] * b.scale for r in rs
                    if "failed" not in r["calibrated"]]
            vals = [v for v in vals if math.isfinite(v)]
            if vals:
                ax.hist(vals, bins=30, alpha=0.5, label=name)
        for lim in ((-b.limit, b.limit) if b.kind == "abs" else (b.limit,)):
            ax.axvline(lim * b.scale, color="k", lw=0.8, ls="--")
        ax.set_xlabel(f"{b.label} [{b.unit}]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("gripperd simulate montecarlo: truth-plant draws, as calibrated")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
