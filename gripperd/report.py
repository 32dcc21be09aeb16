"""The design report: what `gripperd design` prints, as a dict (for --json) and as text."""

from __future__ import annotations

from typing import Any

import numpy as np

from gripperd.bounds import BY_FIGURE, NOISE_FREE_BOUNDS
from gripperd.config import Config
from gripperd.design import Design
from gripperd.physics import FTG100


def _mat(a: np.ndarray) -> list:
    return np.asarray(a, dtype=float).tolist()


def design_report(cfg: Config, d: Design) -> dict[str, Any]:
    """Model, gains, closed-loop and estimator figures, with the physics behind them."""
    g = FTG100.from_config(cfg)
    act = g.actuator
    v0 = d.operating_voltage_V
    k_poly, s_poly = act.tangent_terms(v0, "polynomial")
    k_solve, s_solve = act.tangent_terms(v0, "solve")
    modes = d.plant_model.modes()
    return {
        "model_source": d.model_source,
        "operating_voltage_V": v0,
        "sample_rate_Hz": 1.0 / d.model.dt,
        "A": _mat(d.model.A),
        "B": _mat(d.model.B.ravel()),
        "C": _mat(d.model.C.ravel()),
        "dc_gain_N_per_V": d.plant_model.dc_gain(),
        "modes": [{"frequency_Hz": f, "damping_ratio": z} for f, z in modes],
        "Q_diag": _mat(np.diag(d.Q)),
        "R": float(d.R[0, 0]),
        "Kc": _mat(d.Kc.ravel()),
        "Lc": d.Lc,
        "controller_pole_radius_max": float(np.max(np.abs(d.controller_poles()))),
        "kalman_source": d.kalman_source,
        "kalman_gain": _mat(d.M.ravel()),
        "kalman_predictor_gain": _mat(d.predictor_gain.ravel()),
        "estimator_pole_radius_max": float(np.max(np.abs(d.estimator_poles()))),
        # the gains stage by stage from a reference change, for the configured noise variance
        "gain_stages": [{"duration_s": st.ticks * d.model.dt, "kalman_gain": list(st.M)}
                        for st in d.gain_schedules[d.nominal_schedule].stages]
        if d.gain_schedules else [],
        "noise_levels": [g.measurement_variance_V2 / d.Rv for g in d.gain_schedules],
        "closed_loop": d.closed_loop.as_dict(),
        "estimate_error_std_N": d.estimate_error_std_N,
        "measurement_std_N": d.measurement_std_N,
        "noise_reduction_optimum_pct": 100.0 * (1.0 - d.estimate_error_std_N / d.measurement_std_N),
        "physics": {
            "u_of_v": cfg.actuator.u_of_v,
            "force_coefficient_N_per_V2": act.force_coefficient_N_per_V2,
            "linear_stiffness_N_per_m": act.linear_stiffness_N_per_m,
            "knl_solve_N_per_m": float(k_solve),
            "dknl_dy_y_solve_N_per_m": float(s_solve),
            "knl_polynomial_N_per_m": float(k_poly),
            "dknl_dy_y_polynomial_N_per_m": float(s_poly),
            "tip_displacement_solve_m": float(act.tip_displacement(v0, "solve")),
            "tip_displacement_polynomial_m": float(act.tip_displacement(v0, "polynomial")),
            "flexure_stiffness_N_per_m": act.flexure_stiffness_N_per_m,
            "sensing_tip_stiffness_N_per_m":
                g.sensing.tip_stiffness(cfg.actuator.youngs_modulus_Pa),
            "sensing_tip_stiffness_measured_N_per_m": cfg.sensing.measured_tip_stiffness_N_per_m,
        },
    }


def _vec(values: list[float], fmt: str = "{:+.4f}") -> str:
    return "[" + ", ".join(fmt.format(v) for v in values) + "]"


def _stages_text(r: dict[str, Any]) -> list[str]:
    """The offset-free gain stages and the noise levels, when there is more than one gain."""
    lines = []
    stages = r.get("gain_stages", [])
    if len(stages) > 1:
        parts = [f"{st['kalman_gain'][-1]:.3g}"
                 + (f" for {st['duration_s'] * 1e3:g} ms" if st["duration_s"] else " then")
                 for st in stages]
        lines.append(f"  d gain stages    {', '.join(parts)}  (first: + the reference move)")
    levels = r.get("noise_levels", [])
    if len(levels) > 1:
        lines.append(f"  noise-adaptive   gains for {levels[0]:g}x to {levels[-1]:g}x the variance"
                     f" ({len(levels)} levels), chosen by TARE")
    return lines


def _bound(figure: str) -> str:
    """The bound of a noise-free figure (gripperd/bounds.py), and the table's with noise when
    that one differs."""
    table = BY_FIGURE[figure]
    free = NOISE_FREE_BOUNDS.get(figure)
    if free is None:
        return table.text()
    return f"noise-free {free.text()}; with the paper's noise {table.text()}"


def format_design(r: dict[str, Any]) -> str:
    """The human-readable report."""
    p, cl = r["physics"], r["closed_loop"]
    modes = ", ".join(f"{m['frequency_Hz']:.1f} Hz (zeta {m['damping_ratio']:.4f})"
                      for m in r["modes"])
    lines = [
        "gripperd design",
        f"  model            {r['model_source']}, {r['sample_rate_Hz']:.0f} Hz,"
        f" V_in0 = {r['operating_voltage_V']:g} V",
        f"  DC gain          {r['dc_gain_N_per_V'] * 1e6:.4f} uN/V"
        f"  (10 V step -> {r['dc_gain_N_per_V'] * 1e7:.2f} uN)",
        f"  modes            {modes}",
        "physics (eqs 1-9, App. A)",
        f"  F_elec/V^2       {p['force_coefficient_N_per_V2']:.4e} N/V^2",
        f"  K_l              {p['linear_stiffness_N_per_m']:.3f} N/m",
        f"  K_nl(V0)         solve {p['knl_solve_N_per_m']:.2f} N/m"
        f" (+{p['dknl_dy_y_solve_N_per_m']:.2f}),  polynomial {p['knl_polynomial_N_per_m']:.2f} N/m"
        f" (+{p['dknl_dy_y_polynomial_N_per_m']:.2f});  default: {p['u_of_v']}",
        f"  y_a(L) at V0     solve {p['tip_displacement_solve_m'] * 1e6:.2f} um,"
        f"  polynomial {p['tip_displacement_polynomial_m'] * 1e6:.2f} um",
        f"  K_pr             {p['flexure_stiffness_N_per_m']:.3f} N/m",
        f"  sensing tip      {p['sensing_tip_stiffness_N_per_m']:.3f} N/m (formulas),"
        f" {p['sensing_tip_stiffness_measured_N_per_m']:.2f} N/m (measured)",
        "LQR (eqs 19-22)",
        f"  Q diag, R        {_vec(r['Q_diag'], '{:.4g}')}, {r['R']:.4g}",
        f"  Kc               {_vec(r['Kc'])}",
        f"  Lc               {r['Lc']:.6g} V/N",
        f"  max |pole|       {r['controller_pole_radius_max']:.5f}",
        "Kalman filter (eq 18)",
        f"  source           {r['kalman_source']}",
        f"  M (update)       {_vec(r['kalman_gain'])}",
        f"  A M (predictor)  {_vec(r['kalman_predictor_gain'])}",
        f"  max |pole|       {r['estimator_pole_radius_max']:.5f}",
        *_stages_text(r),
        f"  estimate std     {r['estimate_error_std_N'] * 1e6:.4f} uN"
        f"  (raw {r['measurement_std_N'] * 1e6:.4f} uN: optimum noise reduction"
        f" {r['noise_reduction_optimum_pct']:.1f} %)",
        "closed loop, 10 uN step on the design model (noise-free)",
        f"  t95              {cl['t95_ms']:.2f} ms   ({_bound('t95_ms')})",
        f"  overshoot        {cl['overshoot_pct']:.4f} %   ({_bound('overshoot_pct')})",
        f"  peak |dV|        {cl['v_dev_peak_V']:.2f} V   ({_bound('v_dev_peak_V')})",
    ]
    return "\n".join(lines)
