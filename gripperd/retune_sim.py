"""`gripperd simulate retune`: identify on the simulated plant (gripperd/identification_sim.py),
adopt the proposal as the design model (gripperd/retune.py), and the 10 uN grip with the old and
the new design on the same plant and noise, judged with gripperd/bounds.py as the Monte Carlo
judges (as calibrated).  Simulation only (gripperctl never imports it).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from gripperd.config import Config
from gripperd.identification_sim import identify_in_simulation


def _grip_figures(plant_cfg: Config, d: Any, seed: int) -> dict[str, Any]:
    """The ``step`` procedure (10 uN grip) on ``plant_cfg``'s rig with design ``d``: the
    figures judged as the Monte Carlo judges them (as calibrated), and the bounds missed."""
    from gripperd.bounds import SPEC_BOUNDS, misses
    from gripperd.montecarlo import _summaries, run_grip

    data, safety = run_grip(plant_cfg, d, seed)
    e = plant_cfg.sim.truth.sensitivity_error if plant_cfg.sim.plant == "truth" else 0.0
    try:
        cal, _ = _summaries(plant_cfg, d, data, e)
        figs: dict[str, Any] = {b.figure: cal[b.figure] for b in SPEC_BOUNDS}
    except RuntimeError as exc:
        figs = {"failed": str(exc)}
    if safety["unstable"] or safety["fault"]:
        figs["failed"] = safety["fault"] or "unstable"
    return {"figures": figs, "misses": misses(figs), "safety": safety}


def retune_in_simulation(plant_cfg: Config, seed: int | None = None,
                         noise_seed: int | None = None) -> dict[str, Any]:
    """Identify on ``plant_cfg``'s rig, adopt the proposal as the design model, and grip with
    the old and the new design on the same plant and noise (the plant is kept: adopting a
    model changes the design, never the simulated rig)."""
    from gripperd.bounds import pass_counts
    from gripperd.design import design
    from gripperd.retune import ModelError, adopt_model

    seed = plant_cfg.sim.seed if seed is None else seed
    noise_seed = seed if noise_seed is None else noise_seed
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = identify_in_simulation(plant_cfg, seed)
    out: dict[str, Any] = {"identification": run.summary(), "failed_checks": run.failures()}
    before = _grip_figures(plant_cfg, design(plant_cfg), noise_seed)
    out["before"] = before
    try:
        _, d_new = adopt_model(plant_cfg, run.proposal())
    except ModelError as exc:
        out["after"], out["adopt_error"] = None, str(exc)
        return out
    after = _grip_figures(plant_cfg, d_new, noise_seed)
    out["after"] = after
    out["pass_counts"] = {k: pass_counts([v["figures"]]) for k, v in
                          (("before", before), ("after", after))}
    out["_run"] = run
    return out


def format_retune(r: dict[str, Any]) -> str:
    from gripperd.bounds import SPEC_BOUNDS
    from gripperd.identification_run import format_run

    lines = [format_run(r.pop("_run"))] if "_run" in r else []
    if r["failed_checks"]:
        lines.append("  retune       the identification fails its checks (gripperctl retune "
                     "would refuse); the redesign below is measured anyway")
    if r.get("after") is None:
        lines.append(f"  retune       not adopted: {r.get('adopt_error')}")
        return "\n".join(lines)
    lines.append(f"  {'figure':<14} {'before':>10} {'after':>10}   bound")
    for b in SPEC_BOUNDS:
        row = [r[k]["figures"].get(b.figure) for k in ("before", "after")]
        cells = ["-" if v is None or not math.isfinite(v) else f"{v * b.scale:.3f}" for v in row]
        lines.append(f"  {b.label:<14} {cells[0]:>10} {cells[1]:>10}   {b.text()}")
    for k in ("before", "after"):
        pc = r["pass_counts"][k]
        lines.append(f"  {k:<7} passes {sum(pc['pass'].values())} of {len(SPEC_BOUNDS)} bounds"
                     f" (all: {pc['pass_all']}); misses: {', '.join(r[k]['misses']) or 'none'}")
    return "\n".join(lines)


def simulate_retune(cfg: Config, seed: int | None, plot: Any) -> Any:
    """`gripperd simulate retune`: identify on the configured simulated plant (the truth plant
    by default), adopt the proposal as the design model, grip before and after."""
    from gripperd.harness import ScenarioResult

    r = retune_in_simulation(cfg, seed)
    text = format_retune(r)  # (takes the run out of r)
    summary = {**r, "seed": cfg.sim.seed if seed is None else seed}
    return ScenarioResult(summary, text, samples=np.zeros(0))


def retune_montecarlo_draw(cfg: Config, mc_seed: int, n: int, draw: int) -> dict[str, Any]:
    """Retune on draw ``draw`` of ``gripperd simulate montecarlo --n n --seed mc_seed`` (the
    same truth plant and noise seed as that run's)."""
    from gripperd.montecarlo import draw_parameters, with_draw

    rng = np.random.default_rng(mc_seed)
    draws = [draw_parameters(cfg, rng) for _ in range(n)]
    noise_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=n)]
    plant = with_draw(cfg, draws[draw])
    r = retune_in_simulation(plant, seed=noise_seeds[draw], noise_seed=noise_seeds[draw])
    r["draw"], r["parameters"] = draw, draws[draw]
    return r
