"""The FT-G100 physics: electrostatic actuator (eqs 1-9), sensing arm (eqs 13-14), coupled model.

Equation numbers are the paper's.  Everything is SI.  The nonlinear suspension is written in terms
of the axial-load parameter ``u`` (eq 4); the expressions of eqs 2, 3 and 7 cancel
catastrophically for small ``u`` (``u - tanh u`` ~ u**3/3, the bracket of eq 3 ~ 2 u**4/15), so
both are evaluated from their Taylor series below ``SERIES_BELOW`` and directly above it.  All
functions accept real or complex arrays, which makes exact complex-step derivatives available.

Conventions (the paper's eq 12/16): the actuated-arm state is the tip displacement ``y_a(L)``; the
suspension deflects by ``y_a(x_ea) = (x_ea/L) y_a(L)`` (eq 5) and the electrostatic and ball
forces are referred to the tip by the lever ratio, so that the tangent tip stiffness is
``K_la = K_nl + dK_nl/dy * y`` (eq 12).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.signal

from gripperd.config import ActuatorParams, BallParams, Config, PublishedModel, SensingParams

SERIES_BELOW = 0.1
"""Below this |u| the series forms are used (truncation error < 1e-14 relative there)."""

# u - tanh(u) = sum c_k u**k, k = 3, 5, ..., 13 (from the Bernoulli-number series of tanh)
_UMT = ((3, 1 / 3), (5, -2 / 15), (7, 17 / 315), (9, -62 / 2835), (11, 1382 / 155925),
        (13, -21844 / 6081075))
# 3/2 - tanh(u)**2/2 - 3 tanh(u)/(2u) = sum d_k u**k, k = 4, 6, ..., 12
_GQ = ((4, 2 / 15), (6, -34 / 315), (8, 62 / 945), (10, -5528 / 155925), (12, 109220 / 6081075))

UMethod = Literal["solve", "polynomial"]


def _reduced(u: np.ndarray, terms: tuple[tuple[int, float], ...]) -> np.ndarray:
    """Horner evaluation of sum c u**(k - k0) over terms whose powers k step by 2."""
    u2 = u * u
    acc = np.zeros_like(u2)
    for _, c in reversed(terms):
        acc = acc * u2 + c
    return acc


def _umt_over_u3(u: np.ndarray) -> np.ndarray:
    """(u - tanh u) / u^3, finite at u = 0 (1/3)."""
    u = np.asarray(u)
    small = np.abs(u) < SERIES_BELOW
    safe = np.where(small, 1.0, u)
    return np.where(small, _reduced(u, _UMT),
                    (safe - np.tanh(safe)) / safe**3)


def _q_over_u4(u: np.ndarray) -> np.ndarray:
    """The bracket of eq 3 divided by u^4, finite at u = 0 (2/15)."""
    u = np.asarray(u)
    small = np.abs(u) < SERIES_BELOW
    safe = np.where(small, 1.0, u)
    t = np.tanh(safe)
    return np.where(small, _reduced(u, _GQ), (1.5 - 0.5 * t * t - 1.5 * t / safe) / safe**4)


def u_minus_tanh(u: np.ndarray) -> np.ndarray:
    """``u - tanh(u)`` without cancellation."""
    return _umt_over_u3(u) * np.asarray(u) ** 3


def q_bracket(u: np.ndarray) -> np.ndarray:
    """The bracket of eq 3, ``3/2 - tanh(u)^2/2 - 3 tanh(u)/(2u)``, without cancellation."""
    return _q_over_u4(u) * np.asarray(u) ** 4


def complex_step(f, x: np.ndarray, h: float = 1e-30) -> np.ndarray:
    """Derivative of an analytic real function by the complex step (exact to rounding)."""
    x = np.asarray(x, dtype=float)
    return np.imag(f(x + 1j * h * np.maximum(1.0, np.abs(x)))) / (h * np.maximum(1.0, np.abs(x)))


@dataclass(frozen=True)
class Actuator:
    """Electrostatic comb drive with a nonlinear clamped-clamped suspension (eqs 1-9, App. A)."""

    p: ActuatorParams

    @property
    def force_coefficient_N_per_V2(self) -> float:
        """eq 1: F_elec = c V^2 with c = Na eps hz / (2 g)."""
        p = self.p
        return p.finger_count * p.permittivity_F_per_m * p.finger_thickness_m / (2 * p.finger_gap_m)

    @property
    def k16_N_per_m(self) -> float:
        """16 E Is / Ls^3, the factor of eqs 6 and 7."""
        p = self.p
        return 16 * p.youngs_modulus_Pa * p.suspension_inertia_m4 / p.suspension_half_length_m**3

    @property
    def linear_stiffness_N_per_m(self) -> float:
        """K_l = 48 E Is / Ls^3."""
        return 3.0 * self.k16_N_per_m

    @property
    def lever(self) -> float:
        """L / x_ea (eq 5)."""
        return self.p.arm_length_m / self.p.force_point_m

    @property
    def flexure_stiffness_N_per_m(self) -> float:
        """K_pr = E I_pr / (l_pr x_ea L), Appendix A eq 26."""
        p = self.p
        return p.youngs_modulus_Pa * p.flexure_inertia_m4 / (
            p.flexure_length_m * p.force_point_m * p.arm_length_m
        )

    def electrostatic_force(self, v):
        """eq 1, newtons."""
        return self.force_coefficient_N_per_V2 * np.asarray(v) ** 2

    # --- the suspension as functions of u -------------------------------------------------
    def suspension_deflection(self, u):
        """eq 2: y_a(x_ea) in metres."""
        es = self.p.suspension_thickness_m
        return es * np.sqrt(2 / 3) * np.asarray(u) * _umt_over_u3(u) / np.sqrt(_q_over_u4(u))

    def suspension_force(self, u):
        """eq 6: the force at the suspension's middle that produces the load parameter u."""
        es = self.p.suspension_thickness_m
        return self.k16_N_per_m * es * np.sqrt(2 / 3) * np.asarray(u) / np.sqrt(_q_over_u4(u))

    def stiffness_of_u(self, u):
        """eq 7: K_nl(u) = F / y_a(x_ea)."""
        return self.k16_N_per_m / _umt_over_u3(u)

    # --- u(V) -------------------------------------------------------------------------------
    def u_of_voltage(self, v, method: UMethod | None = None) -> np.ndarray:
        """u(V_in): eq 8 solved numerically (``solve``) or the paper's eq 9 (``polynomial``)."""
        method = method or self.p.u_of_v
        v = np.abs(np.asarray(v, dtype=float))
        if method == "polynomial":
            return np.polyval(np.asarray(self.p.polynomial_u), v)
        return self._solve_u(self.electrostatic_force(v))

    def _solve_u(self, force) -> np.ndarray:
        """Invert eq 6 (monotone in u) by vectorised bisection, then polish with Newton."""
        shape = np.shape(force)
        force = np.atleast_1d(np.asarray(force, dtype=float))
        lo = np.zeros_like(force)
        hi = np.ones_like(force)
        for _ in range(64):
            grow = self.suspension_force(hi) < force
            if not grow.any():
                break
            hi = np.where(grow, hi * 2.0, hi)
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            below = self.suspension_force(mid) < force
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
            if np.all(hi - lo <= 4e-16 * np.maximum(hi, 1e-300)):
                break
        u = 0.5 * (lo + hi)
        for _ in range(2):
            pos = u > 0
            d = complex_step(self.suspension_force, np.where(pos, u, 1.0))
            u = np.where(pos, u - (self.suspension_force(np.where(pos, u, 1.0)) - force) / d, u)
        return np.where(force > 0, u, 0.0).reshape(shape)

    # --- characteristics in terms of the voltage -------------------------------------------
    def stiffness(self, v, method: UMethod | None = None):
        """K_nl(V_in), eq 7 with u(V)."""
        return self.stiffness_of_u(self.u_of_voltage(v, method))

    def tip_displacement(self, v, method: UMethod | None = None):
        """y_a(L) by the nonlinear theory, eqs 2 and 5, metres."""
        return self.lever * self.suspension_deflection(self.u_of_voltage(v, method))

    def linear_tip_displacement(self, v):
        """y_a(L) by the linear theory: (L/x_ea) F_elec / K_l."""
        return self.lever * self.electrostatic_force(v) / self.linear_stiffness_N_per_m

    def tangent_terms(self, v, method: UMethod | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(K_nl(y0), dK_nl/dy * y0) at V_in, the two terms of K_la in eq 12."""
        u = self.u_of_voltage(v, method)
        pos = u > 0
        us = np.where(pos, u, 1.0)
        dk_du = complex_step(self.stiffness_of_u, us)
        dy_du = complex_step(self.suspension_deflection, us)
        slope = np.where(pos, dk_du / dy_du * self.suspension_deflection(us), 0.0)
        return self.stiffness_of_u(u), slope

    def tangent_stiffness(self, v, method: UMethod | None = None):
        """K_la = K_nl(y0) + dK_nl/dy * y0 (eq 12) = dF/dy_a(x_ea)."""
        k, s = self.tangent_terms(v, method)
        return k + s


STATIC_CURVE_POINTS = 100_001
"""Points of the dense static curves (free actuator, contact) built from the model."""
POLY_JOIN_RATIO = 1.2
"""eq 9's static curve is used from where its tangent stiffness is below 1.2 x its secant one."""


def series_stiffness(k1: float, k2: float) -> float:
    """Two springs in series."""
    return k1 * k2 / (k1 + k2)


def free_static_curve(act: Actuator, y_max: float, method: UMethod | None = None,
                      linear: bool = False, v_max: float = 200.0,
                      points: int = STATIC_CURVE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Dense monotone samples (y, g) of the free actuator's static curve, up to tip y_max.

    g(y) = lever F_elec(V) at the equilibrium tip displacement y, i.e. the suspension's
    restoring force referred to the tip (eq 12 convention).  ``linear``: K_l y.  With the
    polynomial eq 9, the static pairs (y(V), lever F_elec(V)) where they make a spring; below
    the join the secant line to the origin (eq 9's tip curve dips between 0 and ~3.4 V and its
    stiffness is unbounded at the dip's bottom); above the last point the end slope.
    """
    method = method or act.p.u_of_v
    lever = act.lever
    if linear:
        y = np.linspace(0.0, y_max, 3)
        return y, act.linear_stiffness_N_per_m * y
    if method == "solve":
        u_top = 1.0
        while lever * float(act.suspension_deflection(u_top)) < y_max:
            u_top *= 1.5
        u = np.linspace(0.0, u_top, points)
        return lever * act.suspension_deflection(u), lever * act.suspension_force(u)
    v = np.linspace(0.0, v_max, points)
    y = np.asarray(act.tip_displacement(v, "polynomial"), dtype=float)
    g = lever * act.electrostatic_force(v)
    start = int(np.argmin(y))
    y, g = y[start:], g[start:]
    keep = np.concatenate([[True], np.diff(y) > 0])
    y, g = y[keep], g[keep]
    tangent = np.gradient(g, y)
    sane = np.nonzero((tangent <= POLY_JOIN_RATIO * g / np.maximum(y, 1e-300)) & (g > 0))[0]
    join = int(sane[0]) if len(sane) else 0
    y, g = np.concatenate([[0.0], y[join:]]), np.concatenate([[0.0], g[join:]])
    if y[-1] < y_max:
        slope = (g[-1] - g[-2]) / (y[-1] - y[-2])
        y, g = np.append(y, y_max), np.append(g, g[-1] + slope * (y_max - y[-1]))
    return y, g


def contact_static_curve(act: Actuator, y: np.ndarray, g: np.ndarray, gap_m: float,
                         k_series: float) -> tuple[np.ndarray, np.ndarray]:
    """(V, F_c) of quasi-static gripping along a free static curve (y, g).

    Moment balance about the flexure, F_elec x_ea = F_s x_ea + F_c L, in tip terms:
    lever c V^2 = g(y) + lever^2 k_s (y - gap), F_c = k_s (y - gap), for y >= gap; k_s is the
    ball and the sensing arm in series.  Parametric in y, so exact on the curve's samples.
    """
    lever, c = act.lever, act.force_coefficient_N_per_V2
    g_gap = float(np.interp(gap_m, y, g))
    beyond = y > gap_m
    yc = np.concatenate([[gap_m], y[beyond]])
    gc = np.concatenate([[g_gap], g[beyond]])
    volts = np.sqrt((gc + lever**2 * k_series * (yc - gap_m)) / (lever * c))
    return volts, k_series * (yc - gap_m)


@dataclass(frozen=True)
class SensingArm:
    """The sensing arm and its suspension (§IV.B)."""

    p: SensingParams
    arm_length_m: float

    def suspension_stiffness(self, youngs_modulus_Pa: float) -> float:
        """K_lb = 48 E I_sb / L_sb^3 with I_sb = l_sb e_sb^3 / 12."""
        p = self.p
        i_sb = p.suspension_width_m * p.suspension_thickness_m**3 / 12
        return 48 * youngs_modulus_Pa * i_sb / p.suspension_half_length_m**3

    def tip_stiffness(self, youngs_modulus_Pa: float) -> float:
        """(x_eb/L)^2 K_lb: the stiffness seen at the sensing-arm tip, from the formulas."""
        return (self.p.suspension_point_m / self.arm_length_m) ** 2 * self.suspension_stiffness(
            youngs_modulus_Pa
        )


@dataclass(frozen=True)
class StateSpace:
    """A single-input single-output state-space model; ``dt`` is None for continuous time."""

    A: np.ndarray
    B: np.ndarray  # (n, 1)
    C: np.ndarray  # (1, n)
    dt: float | None

    def dc_gain(self) -> float:
        n = self.A.shape[0]
        if self.dt is None:
            return float(-(self.C @ np.linalg.solve(self.A, self.B))[0, 0])
        return float((self.C @ np.linalg.solve(np.eye(n) - self.A, self.B))[0, 0])

    def modes(self) -> list[tuple[float, float]]:
        """(natural frequency in Hz, damping ratio) of each complex pair or real pole."""
        poles = np.linalg.eigvals(self.A)
        if self.dt:  # pure delays (poles at z = 0) have no frequency: left out
            poles = poles[np.abs(poles) > 1e-12]
        s = np.log(poles.astype(complex)) / self.dt if self.dt else poles.astype(complex)
        out = []
        for p in sorted(s, key=lambda z: (abs(z), z.imag)):
            if p.imag < 0:
                continue
            wn = abs(p)
            out.append((wn / (2 * np.pi), -p.real / wn if wn > 0 else 1.0))
        return out

    def discretise(self, rate_Hz: float) -> StateSpace:
        """Zero-order-hold discretisation at ``rate_Hz``."""
        if self.dt is not None:
            raise ValueError("already discrete")
        a, b, c, _, dt = scipy.signal.cont2discrete(
            (self.A, self.B, self.C, np.zeros((1, 1))), 1.0 / rate_Hz, method="zoh"
        )
        return StateSpace(np.asarray(a), np.asarray(b), np.asarray(c), float(dt))


def published_model(p: PublishedModel) -> StateSpace:
    """eq 17: the paper's discrete coupled model (states in the paper's units, force in N)."""
    A = np.array(p.A, dtype=float)
    return StateSpace(A, np.array(p.B, dtype=float).reshape(-1, 1),
                      np.array(p.C, dtype=float).reshape(1, -1), 1.0 / p.sample_rate_Hz)


@dataclass(frozen=True)
class FTG100:
    """The whole gripper at one operating point: actuator, sensing arm, ball."""

    actuator: Actuator
    sensing: SensingArm
    ball: BallParams

    @classmethod
    def from_config(cls, cfg: Config) -> FTG100:
        return cls(Actuator(cfg.actuator), SensingArm(cfg.sensing, cfg.actuator.arm_length_m),
                   cfg.ball)

    def actuator_linearised(self, v0: float) -> StateSpace:
        """eq 12: the actuation system linearised at V_in0, states (y_a(L), dy_a(L)/dt)."""
        p = self.actuator.p
        k_la = float(self.actuator.tangent_stiffness(v0))
        ma, sa = p.mass_kg, p.damping_N_s_per_m
        gain = self.actuator.lever * 2 * self.actuator.force_coefficient_N_per_V2 * v0 / ma
        A = np.array([[0.0, 1.0], [-k_la / ma, -sa / ma]])
        return StateSpace(A, np.array([[0.0], [gain]]), np.array([[1.0, 0.0]]), None)

    def coupled(self, v0: float) -> StateSpace:
        """eq 16: actuation and sensing systems coupled by the ball (F_c = k0 (y_a - y_b))."""
        a = self.actuator
        p, s = a.p, self.sensing.p
        k_la = float(a.tangent_stiffness(v0))
        k_lb = self.sensing.suspension_stiffness(p.youngs_modulus_Pa)
        k0 = self.ball.stiffness_N_per_m
        ra = (p.arm_length_m / p.force_point_m) ** 2
        rb = (p.arm_length_m / s.suspension_point_m) ** 2
        ma, sa, mb, sb = p.mass_kg, p.damping_N_s_per_m, s.mass_kg, s.damping_N_s_per_m
        A = np.array([
            [0.0, 1.0, 0.0, 0.0],
            [-(k_la + ra * k0) / ma, -sa / ma, ra * k0 / ma, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [rb * k0 / mb, 0.0, -(k_lb + rb * k0) / mb, -sb / mb],
        ])
        B = np.array([[0.0], [a.lever * 2 * a.force_coefficient_N_per_V2 * v0 / ma], [0.0], [0.0]])
        C = np.array([[k0, 0.0, -k0, 0.0]])
        return StateSpace(A, B, C, None)


def amplifier_lag(ts: float, bandwidth_Hz: float) -> tuple[float, float]:
    """The HV amplifier as a first-order lag of ``bandwidth_Hz`` sampled at ``ts``: its state's
    decay over one sample ``a = exp(-ts/tau)`` and the mean of its output over the sample, as a
    weight on the new state, ``beta = tau/ts (1 - a)``."""
    tau = 1.0 / (2.0 * math.pi * bandwidth_Hz)
    a = math.exp(-ts / tau)
    return a, tau / ts * (1.0 - a)


def amplifier_rows(A: np.ndarray, B: np.ndarray, i_amp: int, ed: np.ndarray, fd: float,
                   a: float, beta: float) -> tuple[np.ndarray, float]:
    """The amplifier state's row ``i_amp`` of ``A`` and ``B[:, 0]``, its input the delayed command
    ``ed x + fd u`` (``amplifier_lag``'s ``a``), written in place; returns the actuator's mean
    voltage over the sample as ``(ep, fp)``: ``ep x + fp u``."""
    A[i_amp] = (1.0 - a) * ed[0]
    A[i_amp, i_amp] += a
    B[i_amp, 0] = (1.0 - a) * fd
    ep = (1.0 - beta) * ed
    ep[0, i_amp] += beta
    return ep, (1.0 - beta) * fd


def design_model(cfg: Config) -> tuple[StateSpace, str]:
    """The discrete model the controller is designed on, and where it comes from."""
    if cfg.design.model == "published":
        return published_model(cfg.published_model), "published eq 17 (paper)"
    plant = FTG100.from_config(cfg)
    cont = plant.coupled(cfg.design.operating_voltage_V)
    return cont.discretise(cfg.loop.rate_Hz), (
        f"physical eq 16 at {cfg.design.operating_voltage_V:g} V, ZOH at {cfg.loop.rate_Hz:g} Hz"
    )
