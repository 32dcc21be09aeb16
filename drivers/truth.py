"""The truth plant: a simulated FT-G100 that is *not* the design model (``sim.plant = "truth"``).

The design-model rig (drivers/sim.py, ``plant = "design"``) is eq 17 itself behind the paper's
input map and white noises: every figure measured on it is measured on the model the controller
was designed on.  This plant has what a real bench has and the model does not; each element, its
parameters (``[sim.truth]``, ``gripperd.config.TruthParams``) and where the numbers come from are
in docs/model.md, "The truth plant".  Equation numbers are the paper's; everything is SI.

Mechanics (eqs 1-9, 11-16), in the actuated arm's tip coordinate y_a (eq 12 convention: the
actuator's equation referred to the tip by the lever L/x_ea) and the sensing arm's tip y_b::

    M_a y_a'' + s_a y_a' + g(y_a) = lever c_t V^2 - lever^2 F_c        (nonlinear suspension g)
    m_b y_b'' + s_b y_b' + k_b y_b = F_c,    F_c = k0 max(0, y_a - gap - y_b)   (unilateral)

c_t = kappa * gain * c (eq 1's coefficient; kappa makes the nominal plant's small-signal DC gain
at V_in0 eq 17's, since eq 16's parameters give 18 % less), M_a and s_a from the actuated arm's
own mode at the touch voltage, m_b and s_b from the sensing arm's own mode (nominal: eq 17's two
modes).  Coupled through the stiff ball they give an in-phase mode near 1.8 kHz and a ball
(compression) mode near 18 kHz that eq 17 does not have.  In contact the chain is linearised at
the touch point, g(y) = g0 + K0 (y - gap) + r(y), and discretised exactly (ZOH over a tick, in
complex modal coordinates); the residual r and the V^2 drive enter as the tick's input.  Out of
contact the actuated arm is integrated as in drivers/sim.py (semi-implicit Euler, substeps, the
nonlinear g) and the sensing arm rings down on its own.  Touch and release are resolved at tick
boundaries: contact starts when the jaw has reached the ball (y_a - gap >= y_b), inelastically (the
jaw takes the sensing arm's velocity, the ball starts uncompressed: the ball mode's period, ~57 us,
is about a tick, so an elastic touch resolved per tick would make energy), and ends when the ball
would have to pull (F_c < 0): the jaw is released, never glued.

Sensing chain: the MS3110 output low-pass (1 or 2 poles, corner, Q) on the sensing arm's
displacement, then Vout = offset + k_cal y_f / (S_n (1 + e)) + drift + noise, clipped and
quantised by the ADC (k_cal: the stiffness the calibration assumed, sensing.measured_tip_
stiffness; e: the sensitivity error).  The interferometer sees the true y_b (or y_a), so the
loop engine's interferometer force k_cal y_b differs from the ball force k0 (compression) by
k_cal / k_b statically.

Actuation chain: the amplifier's DAC and slew limit (drivers/sim.py's SimAmplifier), the DAQ's
transport delay (``transport_delay_samples`` ticks), a first-order amplifier bandwidth (the drive
over a tick is the mean of its output over that tick, exact for a held input), then the input
noise at the actuator.

Noise: white at the paper's variances plus 1/f (a bank of first-order processes, half a decade
apart, 0.05 Hz up) and mains with harmonics, on both Vout and Vin; drawn in blocks from seeded
generators, so the per-tick path stays scalar floats.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

from gripperd.config import ActuatorParams, Config
from gripperd.drivers.simhal import (
    FREE_TABLE_SEGMENTS,
    MAX_OMEGA_DT,
    MIN_SUBSTEPS,
    NOISE_BLOCK,
    PHI_STEP_V,
    Y_RANGE_FACTOR,
    InterferometerTarget,
    NoiseProfile,
    SimAmplifier,
    SimClock,
    SimInterferometer,
    SimReadout,
    SimulatedBench,
    _slope_table,
)
from gripperd.physics import (
    Actuator,
    amplifier_lag,
    amplifier_rows,
    contact_static_curve,
    free_static_curve,
    published_model,
    series_stiffness,
)

RESIDUAL_SEGMENTS = 4096
"""Segments of the table of the suspension's residual r(y) = g(y) - g0 - K0 (y - gap)."""
GAIN_HEADROOM = 1.5
"""The free static curve covers the tip at V_max for force coefficients up to 1.5^2 x c."""
FLICKER_LOW_HZ = 0.05
FLICKER_RATIO = math.sqrt(10.0)
"""1/f noise: first-order processes with corners from 0.05 Hz up to fs/2, half a decade apart
(the sum's PSD is 1/f within +-0.3 dB over that band)."""


@lru_cache(maxsize=8)
def _free_curve(p: ActuatorParams, y_max: float, linear: bool, v_max: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y, g, dg/dy) of the free static curve (cached: it does not depend on the force
    coefficient, only on the suspension)."""
    y, g = free_static_curve(Actuator(p), y_max, p.u_of_v, linear=linear, v_max=v_max)
    return y, g, np.gradient(g, y)


def _tip_at(y: np.ndarray, g: np.ndarray, lever_c: float, volts: float) -> float:
    """Static free tip displacement at ``volts`` for drive coefficient lever * c."""
    return float(np.interp(lever_c * volts * volts, g, y))


def _y_range(cfg: Config, factor: float) -> float:
    """The tip range the tables cover: Y_RANGE_FACTOR x the static tip at V_max for a force
    coefficient ``factor`` x eq 1's."""
    act = Actuator(cfg.actuator)
    c = act.force_coefficient_N_per_V2 * factor * GAIN_HEADROOM
    v = cfg.limits.voltage_max_V
    if cfg.sim.approach_mode == "linear":
        return Y_RANGE_FACTOR * act.lever * c * v * v / act.linear_stiffness_N_per_m
    scaled = cfg.actuator.model_copy(update={
        "permittivity_F_per_m": cfg.actuator.permittivity_F_per_m * factor * GAIN_HEADROOM})
    return Y_RANGE_FACTOR * float(Actuator(scaled).tip_displacement(v))


@lru_cache(maxsize=8)
def _force_calibration(p: ActuatorParams, v0: float, k0: float, k_b: float, g17: float,
                       linear: bool, v_max: float, y_max_unit: float) -> float:
    """kappa: the force-coefficient factor that gives the linearised contact at v0 (touch at
    v0, the identified k0 and k_b) eq 17's DC gain g17."""
    act = Actuator(p)
    lever, c = act.lever, act.force_coefficient_N_per_V2
    y, g, dg = _free_curve(p, y_max_unit, linear, v_max)
    k_s = series_stiffness(k0, k_b)
    kappa = 1.0
    for _ in range(30):
        gap = _tip_at(y, g, lever * c * kappa, v0)
        k_tan = float(np.interp(gap, y, dg))
        gain = k_s * 2.0 * lever * c * kappa * v0 / (k_tan + lever**2 * k_s)
        step = g17 / gain
        kappa *= step
        if abs(step - 1.0) < 1e-12:
            break
    return kappa


def _discretise(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation (matrix exponential of the augmented matrix)."""
    n = A.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n], m[:n, n:] = A * ts, B * ts
    e = scipy.linalg.expm(m)
    return e[:n, :n], e[:n, n:]


def _modal(Phi: np.ndarray, Gamma: np.ndarray
           ) -> tuple[list[complex], list[complex], np.ndarray, np.ndarray]:
    """Complex modal form keeping one eigenvalue of each conjugate pair: (lambda, beta,
    V (n x m, weighted so that x = Re(V z)), W (m x n, z = W x))."""
    lam, vec = np.linalg.eig(Phi)
    keep = [i for i in range(len(lam)) if lam[i].imag > 1e-14 or abs(lam[i].imag) <= 1e-14]
    inv = np.linalg.inv(vec)
    if np.linalg.cond(vec) > 1e10:
        raise ValueError("truth plant: the contact model has (nearly) repeated modes")
    weight = np.array([2.0 if lam[i].imag > 1e-14 else 1.0 for i in keep])
    W = inv[keep]
    beta = (W @ Gamma).ravel()
    return ([complex(v) for v in lam[keep]], [complex(v) for v in beta],
            vec[:, keep] * weight, W)


def _filter_block(w: float, q: float, poles: int) -> tuple[np.ndarray, np.ndarray]:
    """(A_f, B_f) of the sensor low-pass (unity DC gain, output the first state)."""
    if poles == 1:
        return np.array([[-w]]), np.array([[w]])
    return np.array([[0.0, 1.0], [-w * w, -w / q]]), np.array([[0.0], [w * w]])


def _linear_update(lam: list[complex], beta: list[complex] | None, out: np.ndarray,
                   name: str) -> tuple[Callable[..., tuple[float, ...]], list[complex]]:
    """A generated per-tick update of a modal state list ``z`` (in place) returning the real
    outputs ``Re(out @ z)``, with the coefficients as literals (no look-ups in the tick)."""
    m = len(lam)
    z: list[complex] = [0j] * m
    names = [f"z{i}" for i in range(m)]
    arg = "u, " if beta is not None else ""
    lines = [f"def {name}({arg}z=z):", f"    {', '.join(names)}, = z"]
    for i in range(m):
        drive = f" + {beta[i]!r}*u" if beta is not None else ""
        lines.append(f"    z{i} = {lam[i]!r}*z{i}{drive}")
    lines.append("    " + "; ".join(f"z[{i}] = z{i}" for i in range(m)))
    outs = []
    for r, row in enumerate(out):
        terms = " + ".join(f"{complex(c)!r}*z{i}" for i, c in enumerate(row))
        lines.append(f"    o{r} = ({terms}).real")
        outs.append(f"o{r}")
    lines.append(f"    return {', '.join(outs)}")
    ns: dict[str, object] = {"z": z}
    exec(compile("\n".join(lines) + "\n", f"<truth-{name}>", "exec"), ns)  # noqa: S102
    return ns[name], z  # type: ignore[return-value]


class FlickerNoise:
    """1/f noise whose PSD equals ``white_std``'s (one-sided, at ``fs``) at ``corner_Hz``,
    drawn in blocks (the filters' state carries over)."""

    def __init__(self, white_std: float, corner_Hz: float, fs: float,
                 rng: np.random.Generator) -> None:
        self.rng = rng
        s_white = 2.0 * white_std**2 / fs
        k = 2.0 * s_white * corner_Hz * math.log(FLICKER_RATIO) / math.pi
        freqs = []
        f = FLICKER_LOW_HZ
        while f < fs / 2:
            freqs.append(f)
            f *= FLICKER_RATIO
        self.a = [math.exp(-2.0 * math.pi * fi / fs) for fi in freqs]
        self.b = [(1.0 - a) * math.sqrt(k / fi * fs / 2.0) for a, fi in zip(self.a, freqs,
                                                                            strict=True)]
        # start in the stationary distribution of each process
        self.state = [rng.standard_normal() * b / math.sqrt(1.0 - a * a)
                      for a, b in zip(self.a, self.b, strict=True)]

    def block(self, n: int) -> np.ndarray:
        """The next ``n`` samples."""
        pieces = self.pieces(n)
        while True:
            try:
                next(pieces)
            except StopIteration as done:
                return done.value

    def pieces(self, n: int) -> Generator[None, None, np.ndarray]:
        """The next ``n`` samples, one process per step (``yield from`` returns them)."""
        out = np.zeros(n)
        for i, (a, b) in enumerate(zip(self.a, self.b, strict=True)):
            y, zf = scipy.signal.lfilter([b], [1.0, -a], self.rng.standard_normal(n),
                                         zi=[a * self.state[i]])
            self.state[i] = float(y[-1])
            out += y
            yield
        return out


@dataclass(frozen=True)
class TruthLinearisation:
    """The truth plant's tick map linearised at a held grip (``TruthRig.linearisation``):
    x+ = A x + B u + G w,  F = C x,  Vout = Cm x + v  (deviations from the grip point).

    u is the commanded voltage's deviation (V) and w the amplifier's input noise (V, at the
    actuator, after the delay and the bandwidth); F is the sensing arm's force as the sensor's
    calibration reads it (k_cal y_b / (1 + e): the interferometer force "as calibrated", what the
    acceptance figures judge), Vout the MS3110 output (V).  States: the contact chain [y_a - gap,
    dy_a/dt, y_b, dy_b/dt, sensor filter...], the amplifier's bandwidth state, the delay line
    (``states`` names them; the first ``n_mechanical`` are the arms').  The variances are the
    white parts of the noise: the paper's plus the DAC's and the ADC's quantisation (1/f and
    mains are not white and not in them)."""

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    C: np.ndarray
    Cm: np.ndarray
    dt: float
    input_noise_variance_V2: float
    measurement_noise_variance_V2: float
    states: tuple[str, ...]
    n_mechanical: int
    operating_voltage_V: float
    grip_voltage_V: float
    contact_force_N: float
    grip_force_N: float

    def dc_gain(self) -> float:
        """Static force per volt of command (N/V)."""
        n = self.A.shape[0]
        return float((self.C @ np.linalg.solve(np.eye(n) - self.A, self.B))[0, 0])

    def modes(self) -> list[tuple[float, float]]:
        """(Hz, damping ratio) of the mechanical part's discrete poles (as continuous ones)."""
        m = self.n_mechanical
        s = np.log(np.linalg.eigvals(self.A[:m, :m]).astype(complex)) / self.dt
        return sorted((abs(p) / 2 / math.pi, -p.real / abs(p)) for p in s if p.imag > 0)


class TruthRig(SimulatedBench):
    """The simulated bench with the truth plant (``gripperd.drivers.sim.SimRig(cfg)`` returns one
    when ``cfg.sim.plant == "truth"``): the same HAL objects, another plant."""

    def __init__(self, cfg: Config, *, seed: int | None = None,
                 noise_profile: str | None = None, ball_present: bool = True,
                 interferometer_target: InterferometerTarget = "sensing") -> None:
        profile = noise_profile if noise_profile is not None else cfg.sim.noise_profile
        if profile not in ("paper", "worst_case", "none"):
            raise ValueError(f"unknown noise profile {profile!r}")
        if interferometer_target not in ("sensing", "actuated"):
            raise ValueError(f"unknown interferometer target {interferometer_target!r}")
        self.cfg = cfg
        tp = cfg.sim.truth
        self.truth = tp
        self.noise_profile: NoiseProfile = profile  # type: ignore[assignment]
        self.ball_present = ball_present
        self.interferometer_target: InterferometerTarget = interferometer_target
        self.seed = cfg.sim.seed if seed is None else seed
        self.period_s = ts = 1.0 / cfg.loop.rate_Hz
        act = Actuator(cfg.actuator)
        lever = act.lever
        v_max = cfg.limits.voltage_max_V
        linear = cfg.sim.approach_mode == "linear"

        # --- the force coefficient: kappa (nominal plant = eq 17's DC gain) times the gain ----
        g17 = published_model(cfg.published_model).dc_gain()
        self.design_dc_gain_N_per_V = g17
        k_cal = cfg.sensing.measured_tip_stiffness_N_per_m
        y_max = _y_range(cfg, GAIN_HEADROOM)
        kappa0 = _force_calibration(cfg.actuator, cfg.design.operating_voltage_V,
                                    cfg.ball.stiffness_N_per_m, k_cal, g17, linear, v_max,
                                    y_max)
        self.force_calibration = kappa0
        curve_y, curve_g, curve_k = _free_curve(cfg.actuator, y_max, linear, v_max)
        c_t = act.force_coefficient_N_per_V2 * kappa0 * cfg.sim.gain_factor
        self.force_coefficient_N_per_V2 = c_t
        lever_c = lever * c_t

        # --- geometry: the reference ball is touched at contact_voltage_V ---------------------
        d_ref = cfg.ball.diameter_m
        d = cfg.sim.ball_diameter_m if cfg.sim.ball_diameter_m is not None else d_ref
        self.gap_ref_m = _tip_at(curve_y, curve_g, lever_c, cfg.sim.contact_voltage_V)
        self.gap_m = gap = self.gap_ref_m + (d_ref - d)
        if ball_present and gap <= 0.0:
            raise ValueError(f"a {d * 1e6:g} um ball is squeezed at 0 V (gap {gap:g} m)"
                             "; a preloaded ball is not modelled")
        k_tan = float(np.interp(gap, curve_y, curve_k))
        g0 = float(np.interp(gap, curve_y, curve_g))
        self._v_contact = math.sqrt(g0 / lever_c)

        # --- masses and dampings from each arm's own mode ------------------------------------
        w_a = 2.0 * math.pi * tp.actuation_mode_Hz
        w_b = 2.0 * math.pi * tp.sensing_mode_Hz
        m_a = k_tan / w_a**2
        s_a = 2.0 * tp.actuation_damping_ratio * math.sqrt(k_tan * m_a)
        k_b = tp.sensing_stiffness_N_per_m
        m_b = k_b / w_b**2
        s_b = 2.0 * tp.sensing_damping_ratio * math.sqrt(k_b * m_b)
        k0 = cfg.ball.stiffness_N_per_m * cfg.sim.ball_stiffness_factor
        self.actuation_mass_kg, self.actuation_damping_N_s_per_m = m_a, s_a
        self.sensing_mass_kg, self.sensing_damping_N_s_per_m = m_b, s_b
        self.ball_stiffness_N_per_m, self.sensing_stiffness_N_per_m = k0, k_b
        self.contact_stiffness_N_per_m = series_stiffness(k0, k_b)

        # --- linear parts: contact chain [y_a - gap, v_a, y_b, v_b, filter], free sensing ----
        poles = tp.sensor_filter_poles if tp.sensor_filter_Hz > 0.0 else 0
        self.filter_poles = poles
        r2 = lever * lever
        A = np.zeros((4 + poles, 4 + poles))
        A[0, 1] = A[2, 3] = 1.0
        A[1, :4] = [-(k_tan + r2 * k0) / m_a, -s_a / m_a, r2 * k0 / m_a, 0.0]
        A[3, :4] = [k0 / m_b, 0.0, -(k_b + k0) / m_b, -s_b / m_b]
        B = np.zeros((4 + poles, 1))
        B[1, 0] = 1.0 / m_a
        if poles:
            af, bf = _filter_block(2.0 * math.pi * tp.sensor_filter_Hz, tp.sensor_filter_q, poles)
            A[4:, 4:] = af
            A[4:, 2:3] = bf
        f_row = 4 if poles else 2
        self.contact_continuous = (A, B)
        Phi, Gam = _discretise(A, B, ts)
        self.contact_discrete = (Phi, Gam)
        self._f_row = f_row
        self._k_tan = k_tan
        lam_c, beta_c, V_c, W_c = _modal(Phi, Gam)
        self._V_c, self._W_c = V_c, W_c
        self._contact, self._z_c = _linear_update(lam_c, beta_c, V_c[[0, 2, f_row]], "contact")
        As = A[2:, 2:].copy()
        As[1, :2] = [-k_b / m_b, -s_b / m_b]
        Phi_s = scipy.linalg.expm(As * ts)
        lam_s, _, V_s, W_s = _modal(Phi_s, np.zeros((As.shape[0], 1)))
        self._V_s, self._W_s = V_s, W_s
        self._sensing, self._z_s = _linear_update(lam_s, None, V_s[[0, f_row - 2]], "sensing")

        # --- the suspension's residual about the touch point, tabulated ----------------------
        r_lo, r_hi = -gap, y_max - gap
        h_r = (r_hi - r_lo) / RESIDUAL_SEGMENTS
        grid = r_lo + h_r * np.arange(RESIDUAL_SEGMENTS + 1)
        resid = np.interp(gap + grid, curve_y, curve_g) - g0 - k_tan * grid
        self._r_off, self._r_sl = _slope_table(r_lo, h_r, resid)
        self._r_lo, self._inv_hr = r_lo, 1.0 / h_r
        self._r_hi = r_hi
        self._g0 = g0
        self._drive_c = lever_c

        # --- free actuated arm (as drivers/sim.py, with this plant's M_a, s_a, c_t) ----------
        h = y_max / FREE_TABLE_SEGMENTS
        table = np.interp(h * np.arange(FREE_TABLE_SEGMENTS + 1), curve_y, curve_g)
        omega_max = math.sqrt(float(np.max(np.diff(table[: FREE_TABLE_SEGMENTS // 2 + 1])))
                              / h / m_a)
        self.substeps = max(MIN_SUBSTEPS, math.ceil(omega_max * ts / MAX_OMEGA_DT))
        dt = ts / self.substeps
        self.substep_s = dt
        self._g_off, self._g_sl = _slope_table(0.0, h, table * dt * dt / m_a)
        self._inv_h = 1.0 / h
        self._g_last = FREE_TABLE_SEGMENTS - 1
        self._damp = 1.0 - dt * s_a / m_a
        self._drive = dt * dt * lever_c / m_a

        # --- quasi-static contact force (identification, reports) ----------------------------
        scaled = Actuator(cfg.actuator.model_copy(update={
            "permittivity_F_per_m": cfg.actuator.permittivity_F_per_m * kappa0
            * cfg.sim.gain_factor}))
        cv, cf = contact_static_curve(scaled, curve_y, curve_g, gap, self.contact_stiffness_N_per_m)
        n_v = round(v_max / PHI_STEP_V)
        self._phi_grid_V = PHI_STEP_V * np.arange(n_v + 1)
        phi = np.interp(self._phi_grid_V, cv, cf, left=0.0)
        phi[self._phi_grid_V <= float(cv[0])] = 0.0
        self._phi = phi

        # --- actuation chain after the amplifier: delay line, bandwidth ----------------------
        self._ring = [0.0] * tp.transport_delay_samples
        if tp.amplifier_bandwidth_Hz > 0.0:
            self._a_amp, self._b_amp = amplifier_lag(ts, tp.amplifier_bandwidth_Hz)
        else:
            self._a_amp = self._b_amp = 0.0

        # --- noise --------------------------------------------------------------------------
        ro = cfg.readout
        s_n = cfg.sensing.sensitivity_N_per_V
        self._adc_codes = 2**ro.adc_bits - 1
        self._adc_lsb = (ro.adc_max_V - ro.adc_min_V) / self._adc_codes
        per_code = 1.0 / self._adc_lsb
        noisy = profile != "none"
        if profile == "worst_case":
            meas_std_V = (cfg.noise.worst_case_peak_to_peak_N / cfg.noise.peak_to_peak_per_rms
                          / s_n)
        else:
            meas_std_V = math.sqrt(cfg.noise.measurement_variance_V2) if noisy else 0.0
        self.measurement_noise_std_V = meas_std_V
        in_std = math.sqrt(cfg.noise.input_variance_V2) if noisy else 0.0
        self._per_code = per_code
        self._stds = (meas_std_V * per_code, in_std,
                      cfg.sim.interferometer_noise_m if noisy else 0.0)
        gens = [np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(6)]
        self._gens = gens[:3]
        fs = cfg.loop.rate_Hz
        paper_meas = math.sqrt(cfg.noise.measurement_variance_V2)
        self._flicker = (
            FlickerNoise(paper_meas, tp.measurement_flicker_corner_Hz, fs, gens[3])
            if noisy and tp.measurement_flicker_corner_Hz > 0 else None,
            FlickerNoise(in_std, tp.input_flicker_corner_Hz, fs, gens[4])
            if noisy and tp.input_flicker_corner_Hz > 0 else None)
        phases = gens[5].uniform(0.0, 2.0 * math.pi, 2 * 16)
        self._mains = tuple(
            [(a, 2.0 * math.pi * (h + 1) * tp.mains_Hz / fs, float(phases[16 * s + h]))
             for h, a in enumerate(amps) if a > 0.0 and noisy]
            for s, amps in enumerate((tp.measurement_mains_V, tp.input_mains_V)))
        self._bufs = ([0.0] * NOISE_BLOCK, [0.0] * NOISE_BLOCK, [0.0] * NOISE_BLOCK)
        self._ready: list[list[float] | None] = []
        self._noise_ready = False
        self._pieces = self._noise_blocks()
        while not self._noise_ready:  # block 0 now: the first tick only swaps it in
            self._noise_piece()

        # --- readout: Vout = offset + k_cal y_f / (S_n (1 + e)) + drift, in ADC codes + 1/2 --
        self.true_sensitivity_N_per_V = s_n * (1.0 + tp.sensitivity_error)
        self._q0 = (ro.offset_V - ro.adc_min_V) * per_code + 0.5
        self._q_per_m = per_code * k_cal / self.true_sensitivity_N_per_V
        self._q_per_tick = cfg.sim.sensor_offset_drift_N_per_s * ts / s_n * per_code

        # --- state and HAL objects ----------------------------------------------------------
        self._k = -1
        self._y = 0.0  # free actuated tip (absolute)
        self._u = 0.0  # its velocity times the substep
        self._ya = 0.0  # in contact: y_a - gap
        self._yb = 0.0
        self._yf = 0.0
        self._va = 0.0
        self._vs = 0.0  # the amplifier's output at the start of the tick (bandwidth state)
        self.in_contact = False
        self._ifm_tick = -2
        self._ifm_value = 0.0
        self.readout = SimReadout(self)
        self.amplifier = SimAmplifier(self)
        self.interferometer = SimInterferometer(self)
        self.clock = SimClock(self, self._build_step())

    # --- public -------------------------------------------------------------------------------
    @property
    def true_force_N(self) -> float:
        """The ball's force on the jaws at the current tick (0 out of contact)."""
        return self.ball_stiffness_N_per_m * (self._ya - self._yb) if self.in_contact else 0.0

    @property
    def actuator_tip_m(self) -> float:
        return self.gap_m + self._ya if self.in_contact else self._y

    @property
    def sensing_tip_m(self) -> float:
        return self._yb

    @property
    def contact_state(self) -> np.ndarray:
        """The physical state [y_a - gap, dy_a/dt, y_b, dy_b/dt, filter...] (zeros out of
        contact)."""
        if not self.in_contact:
            return np.zeros(self._V_c.shape[0])
        return np.real(self._V_c @ np.asarray(self._z_c))

    @property
    def parameters(self) -> dict[str, float]:
        """The derived physical parameters of this plant (reports, tests)."""
        return {"force_calibration": self.force_calibration,
                "force_coefficient_N_per_V2": self.force_coefficient_N_per_V2,
                "actuation_mass_kg": self.actuation_mass_kg,
                "sensing_mass_kg": self.sensing_mass_kg,
                "ball_stiffness_N_per_m": self.ball_stiffness_N_per_m,
                "sensing_stiffness_N_per_m": self.sensing_stiffness_N_per_m,
                "contact_voltage_V": self._v_contact}

    def contact_modes(self) -> list[tuple[float, float]]:
        """(Hz, damping ratio) of the linearised contact chain's mechanical modes."""
        A = self.contact_continuous[0][:4, :4]
        poles = [p for p in np.linalg.eigvals(A) if p.imag > 0]
        return sorted((abs(p) / 2 / math.pi, -p.real / abs(p)) for p in poles)

    def linearisation(self, force_N: float, operating_voltage_V: float | None = None
                      ) -> TruthLinearisation:
        """This plant's exact tick map linearised where the loop holds it: at rest with the
        sensed force at ``force_N`` (the grip's reference; the loop holds the *sensed* force,
        so the sensing arm sits at (1 + e) force_N / k_cal).  ``operating_voltage_V`` (default:
        the design's V_in0) is where the grip starts (its contact force is reported).  The
        contact chain's ZOH step is this plant's own, the suspension's residual enters from the
        tick's start as in the tick (its slope at the grip point), the drive c_t V^2 is
        linearised at the grip voltage; the delay line and the amplifier's bandwidth are the
        tick's; see ``TruthLinearisation``."""
        cfg, tp = self.cfg, self.truth
        v0 = cfg.design.operating_voltage_V if operating_voltage_V is None \
            else float(operating_voltage_V)
        k_cal = cfg.sensing.measured_tip_stiffness_N_per_m
        e = tp.sensitivity_error
        k0, k_b = self.ball_stiffness_N_per_m, self.sensing_stiffness_N_per_m
        k_s = self.contact_stiffness_N_per_m
        r2 = Actuator(cfg.actuator).lever ** 2
        stiff = self._k_tan + r2 * k_s  # static: stiff * ya + r(ya) = c_t lever V^2 - g0
        r_last = RESIDUAL_SEGMENTS - 1

        def seg(ya: float) -> int:
            return min(max(int((ya - self._r_lo) * self._inv_hr), 0), r_last)

        def residual(ya: float) -> float:
            i = seg(ya)
            return self._r_off[i] + self._r_sl[i] * ya

        def static_ya(volts: float) -> float:
            f = self._drive_c * volts * volts - self._g0
            h = lambda ya: stiff * ya + residual(ya) - f  # noqa: E731
            if h(0.0) >= 0.0:  # not in contact at this voltage: at the touch point
                return 0.0
            return float(scipy.optimize.brentq(h, 0.0, self._r_hi, xtol=1e-18))

        ya0 = static_ya(v0)
        yb0 = ya0 * k0 / (k0 + k_b)
        yb = (1.0 + e) * force_N / k_cal
        ya = yb * (k0 + k_b) / k0
        v_grip = math.sqrt((self._g0 + stiff * ya + residual(ya)) / self._drive_c)

        Phi, Gam = self.contact_discrete
        nc = Phi.shape[0]
        a_c = Phi - self._r_sl[seg(ya)] * (Gam @ np.eye(1, nc, 0))  # r'(ya) y_a, held
        g_v = Gam * (2.0 * self._drive_c * v_grip)  # contact states per volt at the actuator
        amp = 1 if tp.amplifier_bandwidth_Hz > 0.0 else 0
        nd = tp.transport_delay_samples
        n = nc + amp + nd
        i_amp, i_del = nc, nc + amp
        A, B, G = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((n, 1))
        # the command reaching the amplifier: u_d = ed x + fd u (the delay line's oldest)
        ed, fd = np.zeros((1, n)), 1.0
        if nd:
            ed[0, i_del], fd = 1.0, 0.0
            for j in range(nd - 1):
                A[i_del + j, i_del + j + 1] = 1.0
            B[i_del + nd - 1, 0] = 1.0
        # the actuator's voltage over the tick: va = ea x + fa u (+ the input noise)
        ea, fa = ed, fd
        if amp:
            ea, fa = amplifier_rows(A, B, i_amp, ed, fd, self._a_amp, self._b_amp)
        A[:nc, :nc] = a_c
        A[:nc] += g_v @ ea
        B[:nc] += g_v * fa
        G[:nc] = g_v
        C, Cm = np.zeros((1, n)), np.zeros((1, n))
        C[0, 2] = k_cal / (1.0 + e)
        Cm[0, self._f_row] = k_cal / (cfg.sensing.sensitivity_N_per_V * (1.0 + e))
        names = ["y_a - gap", "dy_a/dt", "y_b", "dy_b/dt"]
        names += [f"filter {j}" for j in range(nc - 4)]
        names += ["amplifier"] * amp + [f"delay {j}" for j in range(nd)]
        dac_lsb = self.amplifier._lsb
        return TruthLinearisation(
            A=A, B=B, G=G, C=C, Cm=Cm, dt=self.period_s,
            input_noise_variance_V2=self._stds[1] ** 2 + dac_lsb**2 / 12.0,
            measurement_noise_variance_V2=self.measurement_noise_std_V**2
            + self._adc_lsb**2 / 12.0,
            states=tuple(names), n_mechanical=4, operating_voltage_V=v0,
            grip_voltage_V=v_grip, contact_force_N=k_cal * yb0 / (1.0 + e),
            grip_force_N=k_cal * yb / (1.0 + e))

    def remove_ball(self) -> None:
        """The ball falls out (or is taken away): the jaw is released and closes freely."""
        if self.in_contact:
            self._release()
        self.ball_present = False

    # --- internals ----------------------------------------------------------------------------
    def _noise_blocks(self) -> Iterator[bool]:
        """The noise blocks in turn (block b: ticks b NOISE_BLOCK on), each computed in pieces
        (a draw, one flicker process, one mains harmonic, a conversion: ~12 us at most): each
        ``next`` does one piece and gives False; a complete block is left in ``_ready`` and
        gives True, and the next ``next`` starts the following block."""
        n = NOISE_BLOCK
        for b in itertools.count():
            ready: list[list[float] | None] = []
            for i, (gen, std) in enumerate(zip(self._gens, self._stds, strict=True)):
                if i == 2:
                    ready.append((std * gen.standard_normal(n)).tolist() if std > 0.0 else None)
                    yield False
                    continue
                x = std * gen.standard_normal(n) if std > 0.0 else np.zeros(n)
                yield False
                flick = self._flicker[i]
                extra = (yield from flick.pieces(n)) if flick is not None else 0.0
                if self._mains[i]:
                    t = b * n + np.arange(n)
                    hum: float | np.ndarray = 0  # summed as sum() would: 0 + h1 + h2 + ...
                    for a, w, ph in self._mains[i]:
                        hum = hum + a * np.sin(w * t + ph)
                        yield False
                    extra = extra + hum
                x = x + np.asarray(extra) * (self._per_code if i == 0 else 1.0)  # Vout in codes
                ready.append(np.asarray(x, dtype=float).tolist())
                yield False
            self._ready = ready
            yield True

    def _noise_piece(self) -> None:
        """One piece of the next noise block (the ticks of a block prepare the next one, so no
        tick carries a whole block's ~0.4 ms of filtering)."""
        if next(self._pieces):
            self._noise_ready = True

    def _refill(self) -> None:
        """At a block's first tick: the block prepared during the last one (what is left of it
        done now) replaces the buffers in place (the step closure holds them)."""
        while not self._noise_ready:
            self._noise_piece()
        for buf, new in zip(self._bufs, self._ready, strict=True):
            if new is not None:
                buf[:] = new
        self._noise_ready = False

    def _interferometer_sample(self) -> float:
        if self._ifm_tick != self._k:
            self._ifm_tick = self._k
            truth = self.actuator_tip_m if self.interferometer_target == "actuated" \
                else self._yb
            self._ifm_value = truth + self._bufs[2][max(self._k, 0) % NOISE_BLOCK]
        return self._ifm_value

    def _release(self) -> None:
        """The ball would pull: the jaw leaves it; the arms go on from the contact state."""
        x = np.real(self._V_c @ np.asarray(self._z_c))
        self.in_contact = False
        self._y = self.gap_m + float(x[0])
        self._u = float(x[1]) * self.substep_s
        self._z_s[:] = (self._W_s @ x[2:]).tolist()

    def _touch(self) -> None:
        """The jaw has reached the ball: the contact chain starts from the arms' state, with
        the ball uncompressed and the jaw moving with the sensing arm (an inelastic touch: the
        approach's relative velocity is absorbed, and no energy is made by resolving the touch
        at a tick boundary)."""
        xs = np.real(self._V_s @ np.asarray(self._z_s))
        x = np.concatenate([[xs[0], xs[1]], xs])
        self._z_c[:] = (self._W_c @ x).tolist()
        self._ya = float(x[0])
        self.in_contact = True

    def _free_update(self, va: float) -> None:
        """One tick out of contact: the actuated arm (nonlinear, substeps), the sensing arm."""
        drive = self._drive * va * va
        y, u, damp = self._y, self._u, self._damp
        inv_h, last, g_off, g_sl = self._inv_h, self._g_last, self._g_off, self._g_sl
        for _ in range(self.substeps):
            if y >= 0.0:
                i = int(y * inv_h)
                if i > last:
                    i = last
                u = u * damp + drive - (g_off[i] + g_sl[i] * y)
            else:  # odd restoring force
                i = int(-y * inv_h)
                if i > last:
                    i = last
                u = u * damp + drive + (g_off[i] - g_sl[i] * y)
            y += u
        self._y, self._u = y, u
        self._yb, self._yf = self._sensing()
        if self.ball_present and y - self.gap_m >= self._yb:
            self._touch()

    def _build_step(self) -> Callable[[], int]:
        amp, readout = self.amplifier, self.readout
        n_meas, n_in, _ = self._bufs
        refill, free_update, contact = self._refill, self._free_update, self._contact
        noise_piece = self._noise_piece
        release = self._release
        ring = self._ring
        nd = len(ring)
        a_amp, b_amp = self._a_amp, self._b_amp
        drive_c, g0 = self._drive_c, self._g0
        r_off, r_sl, r_lo, inv_hr = self._r_off, self._r_sl, self._r_lo, self._inv_hr
        r_last = RESIDUAL_SEGMENTS - 1
        q0, q_per_m, q_per_tick = self._q0, self._q_per_m, self._q_per_tick
        drifting = q_per_tick != 0.0
        lo, lsb = self.cfg.readout.adc_min_V, self._adc_lsb
        hi = self.cfg.readout.adc_max_V
        q_top = self._adc_codes - 0.5
        mask = NOISE_BLOCK - 1
        idle = [True]  # the delay line and the bandwidth state are at 0 V

        def step() -> int:
            k = self._k + 1
            self._k = k
            j = k & mask
            if not j:
                refill()
            elif not self._noise_ready:
                noise_piece()
            if k:
                level = amp._level
                amp._held = level
                if amp._enabled:
                    d = amp._target - level
                    if d:
                        s = amp._slew
                        amp._level = level + (s if d > s else -s if d < -s else d)
                    if nd:
                        i = k % nd
                        out = ring[i]
                        ring[i] = level
                        level = out
                    vs = self._vs
                    va = level + (vs - level) * b_amp + n_in[j]
                    self._vs = level + (vs - level) * a_amp
                    if va < 0.0:
                        va = 0.0
                    idle[0] = False
                else:
                    va = 0.0
                    if not idle[0]:
                        ring[:] = [0.0] * nd
                        self._vs = 0.0
                        idle[0] = True
                self._va = va
                if self.in_contact:
                    ya = self._ya
                    i = int((ya - r_lo) * inv_hr)
                    if i > r_last:
                        i = r_last
                    elif i < 0:
                        i = 0
                    ya, yb, yf = contact(drive_c * va * va - g0 - (r_off[i] + r_sl[i] * ya))
                    self._ya, self._yb, self._yf = ya, yb, yf
                    if ya < yb:
                        release()
                else:
                    free_update(va)
            q = q0 + self._yf * q_per_m + n_meas[j]
            if drifting:
                q += k * q_per_tick
            if q >= q_top:
                readout._vout = hi
            elif q < 1.0:
                readout._vout = lo
            else:
                readout._vout = lo + int(q) * lsb
            return k

        return step
