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

**The oracle** (``oracle=True``, `--oracle`): a fourth design per draw, the LQG computed on that
draw's exact linearised truth plant (``oracle_plant``: drivers/truth.py's tick map at the held
grip, with its sensor filter, amplifier bandwidth, transport delay and white-noise variances),
through the configuration's own procedure (``design.design_on``: disturbance observer, staged
gains).  Its LQR weight is ``design.force_rate_weight``, matched once to the configured design's
speed (``design.matched_force_rate_weight``): the paper's Q weights eq 17's modal coordinates,
which the truth plant (one in-phase mode, a ball mode) does not have.  It runs the same grip on
the same plant with the same noise; each miss of the default is ``unreachable`` when the oracle
misses that bound too, ``reachable`` otherwise (``bounds.classify_misses``).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gripperd.bounds import (
    SPEC_BOUNDS,
    classify_misses,
    misses,
    pass_counts,
    reachability_counts,
)
from gripperd.config import CONFIG_DIR, Config, load_config
from gripperd.design import (
    Design,
    PlantModel,
    design,
    design_on,
    force_rate_weight,
    matched_force_rate_weight,
)
from gripperd.grip_summary import step_summary
from gripperd.harness import ScenarioResult
from gripperd.physics import StateSpace

if TYPE_CHECKING:
    from gripperd.drivers.truth import TruthLinearisation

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


def oracle_config(cfg: Config) -> Config:
    """The configuration the oracle runs with: ``cfg`` with one set of Kalman gains, for the
    plant's own white variances: no margin for model error (``process_noise_factor`` 1: the
    oracle's model is exact), ``noise_adaptive`` off (with the paper's noise TARE selects the
    nominal gains anyway, and 15 sets of gain stages per draw would cost ~1.7 s)."""
    return cfg.model_copy(update={"design": cfg.design.model_copy(
        update={"noise_adaptive": False, "process_noise_factor": 1.0})})


def oracle_plant(cfg: Config, rate_weight: float) -> tuple[PlantModel, TruthLinearisation]:
    """The exact linearised truth plant of ``cfg``'s simulated rig at the held 10 uN grip, as a
    design model: the input referred to the configured input map at the grip voltage (du/dV
    there), the force as the sensor's calibration reads it, the white noises' variances, and
    the LQR weight ``force_rate_weight(rate_weight)`` (states rescaled for the Riccati
    equations: ``PlantModel.balanced``); and the linearisation itself."""
    from gripperd.actuation import InputMap
    from gripperd.drivers.truth import TruthRig
    from gripperd.scenarios import GRIP_FORCE_N

    lin = TruthRig(cfg, seed=0).linearisation(GRIP_FORCE_N)
    slope = InputMap(cfg).slope(lin.grip_voltage_V)
    n = lin.A.shape[0]
    plant = StateSpace(lin.A, lin.B / slope, lin.C, lin.dt)
    modes = ", ".join(f"{f:.0f} Hz (zeta {z:.4f})" for f, z in lin.modes())
    pm = PlantModel(plant, lin.G, lin.Cm * cfg.sensing.sensitivity_N_per_V, np.zeros((n, n)),
                    lin.input_noise_variance_V2, lin.measurement_noise_variance_V2,
                    f"the draw's exact truth plant at the grip ({lin.grip_voltage_V:.2f} V; "
                    f"sampled modes {modes}), with its chain", n).balanced()
    return PlantModel(pm.plant, pm.G, pm.Cm, force_rate_weight(pm.plant, rate_weight),
                      pm.input_variance_V2, pm.measurement_variance_V2, pm.source,
                      pm.base_states), lin


def oracle_design(cfg: Config, rate_weight: float) -> tuple[Design, dict[str, float]]:
    """The oracle's design for the draw ``cfg`` (``oracle_config`` of it): ``design_on`` the
    exact plant (``oracle_plant``); and the draw's floors that need no grip: the voltage
    excursion the 10 uN grip needs at rest (``static_dV_V``) and the exact plant's Kalman
    error std (``kalman_std_N``, the white noises only: no causal linear estimator does
    better), beside the std of the force the input noise excites without feedback
    (``ringing_std_N``: what an estimator that resolves none of it is off by)."""
    import scipy.linalg

    pm, lin = oracle_plant(cfg, rate_weight)
    d = design_on(oracle_config(cfg), pm)
    p = pm.plant
    ringing = scipy.linalg.solve_discrete_lyapunov(p.A, pm.G @ pm.G.T * pm.input_variance_V2)
    return d, {"static_dV_V": lin.grip_voltage_V - lin.operating_voltage_V,
               "kalman_std_N": d.estimate_error_std_N,
               "ringing_std_N": float(np.sqrt((p.C @ ringing @ p.C.T)[0, 0]))}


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


def _run_row(c: Config, d: Design, params: dict[str, float], i: int, nseed: int
             ) -> tuple[dict[str, Any], int]:
    """One grip of one design on one draw, judged: (row, ticks)."""
    data, safety = run_grip(c, d, nseed)
    row: dict[str, Any] = {"draw": i, "noise_seed": nseed, **safety}
    try:
        cal, raw = _summaries(c, d, data, params["sensitivity_error"])
        row["calibrated"] = {b.figure: cal[b.figure] for b in SPEC_BOUNDS}
        row["raw"] = {b.figure: raw[b.figure] for b in SPEC_BOUNDS}
    except RuntimeError as exc:  # no GRIP phase
        row["calibrated"] = row["raw"] = {"failed": str(exc)}
    if safety["unstable"] or safety["fault"]:
        row["calibrated"] = {**row["calibrated"], "failed": safety["fault"] or "unstable"}
        row["raw"] = {**row["raw"], "failed": safety["fault"] or "unstable"}
    row["misses"] = misses(row["calibrated"])
    return row, len(data)


def compare_with_oracle(cfg: Config, params: dict[str, float], noise_seed: int,
                        d: Design | None = None) -> dict[str, Any]:
    """One draw (``params``, as ``draw_parameters`` gives) gripped by ``cfg``'s design (``d``:
    precomputed) and by the oracle, same noise: their rows and the default's misses classified
    (``bounds.classify_misses``)."""
    d = design(cfg) if d is None else d
    default, _ = _run_row(with_draw(cfg, params), d, params, 0, noise_seed)
    od, floors = oracle_design(with_draw(cfg, params), matched_force_rate_weight(cfg))
    oracle, _ = _run_row(with_draw(oracle_config(cfg), params), od, params, 0, noise_seed)
    classes = classify_misses([default["calibrated"]], [oracle["calibrated"]])[0]
    return {"default": default, "oracle": oracle, "classes": classes, "oracle_design": od,
            "floors": floors}


def study_montecarlo(cfg: Config, seed: int | None, plot: Path | None,
                     n: int = 200, oracle: bool = False) -> ScenarioResult:
    """N truth plants, three designs (four with the ``oracle``), the acceptance table's pass
    fractions and worst cases; with the oracle, each of the default's misses classified."""
    seed = cfg.sim.seed if seed is None else seed
    if n < 1:
        raise ValueError("montecarlo needs n >= 1")
    rng = np.random.default_rng(seed)
    draws = [draw_parameters(cfg, rng) for _ in range(n)]
    noise_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=n)]
    cfgs = design_configs(cfg)
    t0 = time.perf_counter()
    designs = {name: design(c) for name, c in cfgs.items()}
    names = [*cfgs, "oracle"] if oracle else list(cfgs)
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in names}
    seconds = {name: 0.0 for name in names}
    rate_weight = matched_force_rate_weight(cfg) if oracle else math.nan
    oracle_cfg = oracle_config(cfg)
    ticks = 0
    for i, (params, nseed) in enumerate(zip(draws, noise_seeds, strict=True)):
        for name in names:
            t1 = time.perf_counter()
            floors: dict[str, float] = {}
            if name == "oracle":
                c = with_draw(oracle_cfg, params)
                d, floors = oracle_design(with_draw(cfg, params), rate_weight)
            else:
                c, d = with_draw(cfgs[name], params), designs[name]
            row, k = _run_row(c, d, params, i, nseed)
            if name == "oracle":
                row["floors"] = floors
                row["design"] = {"source": d.model_source, "closed_loop": d.closed_loop.as_dict()}
            ticks += k
            rows[name].append(row)
            seconds[name] += time.perf_counter() - t1
        if (i + 1) % 10 == 0 or i + 1 == n:
            el = time.perf_counter() - t0
            print(f"montecarlo: {i + 1}/{n} draws, {el:.0f} s", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t0
    summary: dict[str, Any] = {"n": n, "seed": seed, "elapsed_s": elapsed, "ticks": ticks,
                               "elapsed_by_design_s": seconds,
                               "draws": [{"draw": i, **p} for i, p in enumerate(draws)],
                               "designs": {}}
    for name, rs in rows.items():
        summary["designs"][name] = _design_summary(rs, draws)
    if oracle:
        summary["oracle_rate_weight"] = rate_weight
        summary["reachability"] = _reachability(cfg, rows["default"], rows["oracle"],
                                                summary["designs"])
    text = format_montecarlo(summary)
    if plot is not None:
        _plot(rows, plot)
        text += f"\n  plot           {plot}"
    return ScenarioResult(summary, text, samples=np.zeros(0))


def _reachability(cfg: Config, default: list[dict[str, Any]], oracle: list[dict[str, Any]],
                  designs: dict[str, Any]) -> dict[str, Any]:
    """The default's misses classified against the oracle's runs of the same draws; the
    classes are written into the default's failing rows too."""
    classes = classify_misses([r["calibrated"] for r in default],
                              [r["calibrated"] for r in oracle])
    for f in designs["default"]["failing"]:
        f["reachability"] = classes[f["draw"]]
        f["oracle_figures"] = oracle[f["draw"]]["calibrated"]
        f["floors"] = oracle[f["draw"]]["floors"]
    counts = reachability_counts(classes)
    counts["classes"] = [{"draw": i, **c} for i, c in enumerate(classes) if c]
    # the converse: the oracle's misses that the default meets (the oracle is the least-variance
    # estimator, not the least-maximum one)
    converse = reachability_counts(classify_misses([r["calibrated"] for r in oracle],
                                                   [r["calibrated"] for r in default]))
    counts["oracle_misses_default_meets"] = {k: v["reachable"]
                                             for k, v in converse["per_bound"].items()}
    dv = [r["floors"]["static_dV_V"] for r in oracle]
    std = [r["floors"]["kalman_std_N"] for r in oracle]
    resolved = [r["floors"]["kalman_std_N"] / r["floors"]["ringing_std_N"] for r in oracle]
    cl = [r["design"]["closed_loop"] for r in oracle]
    counts["oracle_closed_loop"] = {
        "t95_ms": [min(c["t95_ms"] for c in cl), max(c["t95_ms"] for c in cl)],
        "overshoot_pct_max": max(c["overshoot_pct"] for c in cl),
        "v_dev_peak_V": [min(c["v_dev_peak_V"] for c in cl), max(c["v_dev_peak_V"] for c in cl)]}
    by = {b.figure: b for b in SPEC_BOUNDS}
    # the exact Kalman error over the raw measurement's white std: about the least fraction a
    # causal linear estimator leaves (the measured figure's raw error also holds the MS3110
    # filter's lag; 1/f and mains add to both)
    raw_std = math.sqrt(cfg.noise.measurement_variance_V2) * cfg.sensing.sensitivity_N_per_V
    ceiling = [100.0 * (1.0 - v / raw_std) for v in std]
    counts["floors"] = {
        "static_dV_max_V": max(dv),
        "static_dV_above_bound": [i for i, v in enumerate(dv)
                                  if not by["v_dev_peak_V"].met(v)],
        "kalman_std_min_N": min(std), "kalman_std_max_N": max(std),
        "kalman_over_ringing": [min(resolved), max(resolved)],
        "noise_reduction_ceiling_min_pct": min(ceiling),
        "noise_reduction_ceiling_below_bound": [i for i, v in enumerate(ceiling)
                                                if not by["noise_reduction_pct"].met(v)],
        "static_dV_V": dv, "kalman_std_N": std, "noise_reduction_ceiling_pct": ceiling}
    return counts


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
        "figures": [r["calibrated"] for r in rs],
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
    reach = s.get("reachability")
    if reach is not None:
        lines += _format_reachability(reach, n)
    for nm in names:
        fails = s["designs"][nm]["failing"]
        if not fails:
            continue
        lines.append(f"  {nm}: {len(fails)} draws miss a bound; the first ones:")
        for f in fails[:8]:
            p = f["parameters"]
            cls = f.get("reachability", {})
            missed = ", ".join(m + (f" ({cls[m]})" if m in cls else "") for m in f["misses"])
            lines.append(
                f"    #{f['draw']:<4} {missed}: "
                f"f_a {p['actuation_mode_Hz']:.0f} Hz,"
                f" f_b {p['sensing_mode_Hz']:.0f} Hz, zeta {p['actuation_damping_ratio']:.4f}/"
                f"{p['sensing_damping_ratio']:.4f}, gain {p['gain_factor']:.3f},"
                f" k0 x{p['ball_stiffness_factor']:.2f}, e {p['sensitivity_error'] * 100:+.1f} %,"
                f" drift {p['sensor_offset_drift_N_per_s'] * 1e9:+.0f} nN/s,"
                f" touch {p['contact_voltage_V']:.2f} V")
    by = s.get("elapsed_by_design_s", {})
    lines.append(f"  {n} draws x {len(names)} designs in {s['elapsed_s']:.0f} s"
                 f" ({s['ticks']} ticks; " + ", ".join(f"{k} {v:.0f} s" for k, v in by.items())
                 + ")")
    return "\n".join(lines)


def _format_reachability(r: dict[str, Any], n: int) -> list[str]:
    """The default's misses against the oracle (counts of ``bounds.reachability_counts``)."""
    lines = ["  the default's misses against the oracle (the LQG on each draw's exact plant, same"
             " grip and noise): unreachable = the oracle misses that bound too",
             f"  {'bound':<28}{'missed':>8}{'unreachable':>13}{'reachable':>11}"
             f"{'unmeasured':>12}"]
    for b in SPEC_BOUNDS:
        c = r["per_bound"][b.figure]
        lines.append(f"  {b.label + ' ' + b.text().replace('bound ', ''):<28}{c['missed']:>8}"
                     f"{c['unreachable']:>13}{c['reachable']:>11}{c['unmeasured']:>12}")
    conv = r["oracle_misses_default_meets"]
    lines.append("  the converse, bounds the oracle misses and the default meets: " + ", ".join(
        f"{b.label} {conv[b.figure]}" for b in SPEC_BOUNDS))
    lines.append(f"  draws missing a bound: {r['missed_any']}; every miss unreachable: "
                 f"{r['only_unreachable']}; a reachable miss: {r['some_reachable']}")
    lines.append(f"  all bounds met or out of reach: {r['pass_or_unreachable']}/{n} "
                 f"({100.0 * r['pass_or_unreachable'] / n:.1f} %)")
    f = r["floors"]
    above = f["static_dV_above_bound"]
    lines.append(f"  floors without a grip (linearised truth): |dV| at rest for 10 uN up to "
                 f"{f['static_dV_max_V']:.2f} V, above 10 V on {len(above)} draws"
                 + (f": {', '.join(str(i) for i in above)}" if above else "")
                 + f"; exact Kalman error std {f['kalman_std_min_N'] * 1e6:.4f}-"
                 f"{f['kalman_std_max_N'] * 1e6:.4f} uN")
    k = f["kalman_over_ringing"]
    lines.append(f"  that std over the std of the force the input noise excites (open loop): "
                 f"{k[0]:.3f}-{k[1]:.3f}")
    low = f["noise_reduction_ceiling_below_bound"]
    lines.append(f"  1 - that std / the raw white noise's: down to "
                 f"{f['noise_reduction_ceiling_min_pct']:.2f} %, below 90 % on {len(low)} draws"
                 + (f": {', '.join(str(i) for i in low)}" if low else ""))
    c = r["oracle_closed_loop"]
    lines.append(f"  oracle's noise-free step on its own model: t95 {c['t95_ms'][0]:.2f}-"
                 f"{c['t95_ms'][1]:.2f} ms, overshoot <= {c['overshoot_pct_max']:.3f} %, |u| "
                 f"{c['v_dev_peak_V'][0]:.2f}-{c['v_dev_peak_V'][1]:.2f} V (model input)")
    return lines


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
