"""The actuator's input map: from the design model's input u (volts around V_in0, small-signal)
to the voltage commanded, and back from the voltage applied to the u the estimator is fed.

The design model (eq 17) is linear in u = dV, but the plant is not: the comb drive's force is
~V^2 (eq 1) and the suspension stiffens with deflection (eqs 7-9).  Over a 10 uN grip (+8 V)
that is a 7 % gain error, which the paper's controller, having no integral action, turns into a
~0.7 uN steady-state error.  The map removes the known static nonlinearity, using the same
nonlinear static model as the rest of the project, so that u is force-linear:

- ``none``:      V = V0 + u                            (the paper's small-signal form)
- ``quadratic``: V = sqrt(V0^2 + 2 V0 u)               (eq 1 exact: F_elec linear in u)
- ``static``:    for u >= 0, V solves psi(V) = u, psi = F_qs(V) / F_qs'(V0), the quasi-static
                 contact force of the nonlinear model with the ball touched at V0 (the paper's
                 procedure), normalised to unit slope at V0; for u < 0 the quadratic map.

At the design point all maps have dV/du = 1 at u = 0, so the small-signal design is unchanged;
built for another contact voltage they schedule the gain (see ``InputMap``).  Tables are uniform
grids evaluated with pure-Python linear interpolation (one ``int`` and a multiply-add per call).
"""

from __future__ import annotations

import math

import numpy as np

from gripperd.config import Config
from gripperd.physics import (
    Actuator,
    contact_static_curve,
    free_static_curve,
    series_stiffness,
)

TABLE_POINTS = 20_001


class StaticCurves:
    """The nonlinear model's static curves, computed once and shared by the maps of several
    operating points (gain scheduling)."""

    def __init__(self, cfg: Config):
        self.act = act = Actuator(cfg.actuator)
        self.v_max = v_max = cfg.limits.voltage_max_V
        self.y, self.g = free_static_curve(act, 2.5 * float(act.tip_displacement(v_max)),
                                           v_max=v_max)
        self.k_s = series_stiffness(cfg.ball.stiffness_N_per_m,
                                    cfg.sensing.measured_tip_stiffness_N_per_m)
        self.v_ref = cfg.design.operating_voltage_V
        vg, fg = self.contact_force(self.v_ref)
        self.slope_ref = float((fg[1] - fg[0]) / (vg[1] - vg[0]))  # F_qs'(V_ref), touch at V_ref

    def contact_force(self, v_contact: float, points: int = TABLE_POINTS
                      ) -> tuple[np.ndarray, np.ndarray]:
        """F_qs on a uniform grid from the touch at ``v_contact`` up to V_max."""
        act = self.act
        gap = float(np.interp(act.lever * act.electrostatic_force(v_contact), self.g, self.y))
        cv, cf = contact_static_curve(act, self.y, self.g, gap, self.k_s)
        vg = np.linspace(v_contact, self.v_max, points)
        return vg, np.interp(vg, cv, cf)


class InputMap:
    """u <-> V for one operating point; ``voltage(u)`` and ``equivalent(v)`` are hot-path.

    ``contact_voltage_V`` (default: the design's V_in0) is where the ball is touched; the map
    is normalised to the design point's slope, so at another operating point the small-signal
    gain du/dV = ``slope0`` carries the nonlinear model's gain change (gain scheduling).
    """

    def __init__(self, cfg: Config, contact_voltage_V: float | None = None,
                 curves: StaticCurves | None = None, points: int = TABLE_POINTS):
        self.kind = cfg.design.input_linearisation
        v_ref = cfg.design.operating_voltage_V
        self.v0 = v0 = v_ref if contact_voltage_V is None else float(contact_voltage_V)
        self._u_step = self._v_step = 1.0
        self._u_tab: list[float] = []
        self._v_tab: list[float] = []
        self.slope0 = v0 / v_ref if self.kind == "quadratic" else 1.0
        if self.kind == "static":
            curves = curves or StaticCurves(cfg)
            vg, fg = curves.contact_force(v0, points)
            psi = (fg - fg[0]) / curves.slope_ref
            self.slope0 = float((psi[1] - psi[0]) / (vg[1] - vg[0]))
            self._v_step = float(vg[1] - vg[0])
            self._u_tab = psi.tolist()
            # inverse on a uniform u grid (psi is strictly increasing)
            ug = np.linspace(0.0, float(psi[-1]), points)
            self._u_step = float(ug[1] - ug[0])
            self._v_tab = np.interp(ug, psi, vg).tolist()
        # below the touch (and for "quadratic"): u = q (V^2 - V0^2), slope0 at V0
        self.q = self.slope0 / (2.0 * v0)

    def voltage(self, u: float) -> float:
        """The voltage that makes the (modelled) static force linear in u; nan stays nan."""
        v0 = self.v0
        kind = self.kind
        if kind == "none" or u != u:
            return v0 + u
        if kind == "static" and u >= 0.0:
            x = u / self._u_step
            i = int(x)
            tab = self._v_tab
            if i >= len(tab) - 1:
                return tab[-1] + (x - (len(tab) - 1)) * self._u_step  # beyond V_max: clamped later
            return tab[i] + (x - i) * (tab[i + 1] - tab[i])
        r2 = v0 * v0 + u / self.q
        return math.sqrt(r2) if r2 > 0.0 else 0.0

    def slope(self, v: float, dv: float = 1e-3) -> float:
        """du/dV at v: how much model input one volt of (noise) is worth there."""
        return (self.equivalent(v + dv) - self.equivalent(v - dv)) / (2.0 * dv)

    def equivalent(self, v: float) -> float:
        """The model input u that voltage v corresponds to (what the estimator is fed)."""
        v0 = self.v0
        kind = self.kind
        if kind == "none":
            return v - v0
        if kind == "static" and v >= v0:
            x = (v - v0) / self._v_step
            i = int(x)
            tab = self._u_tab
            if i >= len(tab) - 1:
                return tab[-1]
            return tab[i] + (x - i) * (tab[i + 1] - tab[i])
        return (v * v - v0 * v0) * self.q
