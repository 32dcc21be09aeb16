"""The simulated FT-G100 rig behind the HAL (``drivers/hal.py``), in lockstep with the loop.

Equation numbers are the paper's (Boudaoud, Haddab, Le Gorrec).  Everything is SI.

Timing (matches eq 17, which has no direct feedthrough)
--------------------------------------------------------
At tick ``k`` the loop calls ``clock.wait()``: the plant advances from x(k-1) to x(k) under the
voltage that was at the actuator during [k-1, k) (zero-order hold over one sample); then
``read_vout()`` returns the sample of x(k); then the loop writes the voltage for [k, k+1).  The
first ``wait()`` returns tick 0 and only samples the initial state (rest, 0 V).

Plant
-----
*Free actuator* (eq 11 in the eq 12 convention), state ``y = y_a(L)`` (tip) and ``dy/dt``::

    M_a y'' + sigma_a y' + g(y) = lever F_elec(V),   g(y) = lever F_s(y / lever),

``lever = L/x_ea``, F_elec from eq 1, F_s(y_a(x_ea)) the suspension force of eqs 2 and 6 (``u_of_v =
"solve"``), or the force that the paper's polynomial eq 9 puts in static equilibrium with F_elec
(``"polynomial"``; its tip curve is 0.2 um at 0 V and falls up to ~3.4 V, which no spring can
reproduce, so below the voltage where its tangent stiffness comes within 1.2 x its secant one,
~6.8 V, F_s is the secant line to the origin), or the linear suspension
``K_l y`` (``cfg.sim.approach_mode = "linear"``).  g is tabulated on a uniform grid of y up to
2.5 y(V_max) (linear extrapolation above, odd symmetry below 0) and integrated by semi-implicit
Euler with ``substeps`` (>= 8) steps per sample; its fixed point is exactly the tabulated static
curve, so the static tip displacement reproduces ``Actuator.tip_displacement``.

*Contact* with the ball: the jaw opening is such that the reference ball (``cfg.ball``) is touched
at ``cfg.sim.contact_voltage_V``: ``gap_ref = y_static(V_contact)``; a ball of diameter d gives
``gap = gap_ref + (d_ref - d)``.  Contact begins when y >= gap.  In contact the plant is a
Hammerstein model honouring both authorities of docs/model.md, "Inconsistency 3"::

    x(k+1) = A17 x(k) + B17 w(k),   F(k) = C17 x(k),   w = phi(V) / G17,

(evaluated in eq 17's complex modal coordinates, one complex multiply-add per mode pair: the same
input-output map to rounding, and the cheapest per tick in CPython), with G17 = C17 (I - A17)^-1
B17 the DC gain of eq 17 and phi(V) the quasi-static contact force:
``phi = kappa * gain_factor * F_qs(V)``, where F_qs solves the moment balance of the nonlinear
actuator against ball and sensing arm in series, ``F_elec = F_s(y/lever) + lever F_c``,
``F_c = k_s (y - gap)``, ``k_s = k0 k_ball_factor k_b / (k0 k_ball_factor + k_b)``
(k_b = the measured sensing-arm tip stiffness), F_qs = 0 below the ball's contact voltage.  phi is
tabulated every 0.005 V.  ``kappa`` (``contact_gain_calibration``) makes dphi/dV at the operating
voltage (reference ball, factors 1; right derivative, since there the jaw just touches) equal G17
exactly: at 60 V / 80 um the small-signal DC gain and both modes are eq 17's, the static force
at any voltage follows the nonlinear physics, and gain_factor, ball size and stiffness move the
plant away from the design model.  In contact the tip is reported at ``gap + F / (kappa gf k_s)``.

*Transitions* (never a NaN): free -> contact when y >= gap (checked every substep): the eq-17
state is set to zero, the force at the touch (the arm's velocity is lost: an inelastic touch),
and the force then rises with eq 17's dynamics towards phi(V).  Contact -> free when the
contact force C17 x has fallen to <= 0 while phi(V) == 0 (voltage below the contact voltage):
y = gap, dy/dt = 0, free dynamics from there.  While phi(V) > 0 the force is eq 17's linear
response and may dip below 0 in a violent downward transient; it is reported as it is.

Amplifier: clamp to [0, min(V_max, gain * input_max)] (NaN -> 0), 16-bit DAC on the amplifier
input, slew limit per sample (the output keeps slewing towards the last command in ticks without a
write); disabled -> 0 V from the interval in which ``disable`` was called, the DAC is reset to 0;
writes while disabled are held and reached (slew-limited from 0) after ``enable``.  The actuator
sees the output plus white input noise (variance ``cfg.noise.input_variance_V2``) clipped at 0 V,
only while enabled.

Readout: ``Vout = offset + drift(t)/S_n + F/S_n + n``, n white Gaussian (``"paper"``: variance
``measurement_variance_V2``; ``"worst_case"``: rms ``worst_case_peak_to_peak_N /
peak_to_peak_per_rms`` newtons), then clipped to the ADC range and rounded to the nearest of its
2**bits codes (both rails are codes).  Interferometer: ``"sensing"`` target: the sensing-arm tip
deflection F / k_b, ``"actuated"``: the actuated tip y; plus white noise of std
``interferometer_noise_m``.  Profile ``"none"`` switches off all three noises.

Noise comes from numpy Generators seeded by ``seed`` (three independent streams spawned from one
SeedSequence), drawn in blocks; the per-tick path is pure Python floats.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gripperd.config import Config
from gripperd.drivers.simhal import (  # noqa: F401 - re-exported: the simulated HAL lives in simhal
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
    contact_static_curve,
    free_static_curve,
    published_model,
    series_stiffness,
)


def _modal_form(a: np.ndarray, b: np.ndarray, c: np.ndarray
                ) -> tuple[list[complex], list[complex], np.ndarray]:
    """Diagonalise x+ = A x + B w, F = C x into independent complex modes.

    Returns (lambda_i, beta_i, V_sel) with z_i+ = lambda_i z_i + beta_i w and F = Re(sum z_i),
    x = Re(V_sel z): one mode per complex-conjugate pair or real pole, each scaled by its share
    of the output.  The input-output map is eq 17's to rounding; it costs one complex
    multiply-add per pair.
    """
    lam, vec = np.linalg.eig(a)
    if np.linalg.cond(vec) > 1e8:
        raise ValueError("the contact model (eq 17) must be diagonalisable")
    beta = np.linalg.solve(vec, b.ravel().astype(complex))
    gamma = c.ravel() @ vec
    keep = [i for i in range(len(lam)) if lam[i].imag >= 0.0]
    weight = np.array([2.0 if lam[i].imag > 0.0 else 1.0 for i in keep])
    share = weight * gamma[keep]
    if np.any(share == 0):
        raise ValueError("the contact model (eq 17) has a mode the force does not see")
    return ([complex(v) for v in lam[keep]], [complex(v) for v in share * beta[keep]],
            vec[:, keep] * weight / share)


class SimRig(SimulatedBench):
    """The simulated FT-G100 bench: nonlinear free actuator, Hammerstein eq-17 contact, noises.

    ``SimRig(cfg)`` with ``cfg.sim.plant == "truth"`` gives the truth plant instead
    (``gripperd.drivers.truth.TruthRig``: another ``SimulatedBench``, the same HAL objects)."""

    def __new__(cls, cfg: Config, *args: object, **kwargs: object) -> SimulatedBench:
        if cls is SimRig and cfg.sim.plant == "truth":
            from gripperd.drivers.truth import TruthRig

            return TruthRig(cfg, *args, **kwargs)  # type: ignore[arg-type]
        return super().__new__(cls)

    def __init__(self, cfg: Config, *, seed: int | None = None,
                 noise_profile: str | None = None, ball_present: bool = True,
                 interferometer_target: InterferometerTarget = "sensing") -> None:
        profile = noise_profile if noise_profile is not None else cfg.sim.noise_profile
        if profile not in ("paper", "worst_case", "none"):
            raise ValueError(f"unknown noise profile {profile!r}")
        if interferometer_target not in ("sensing", "actuated"):
            raise ValueError(f"unknown interferometer target {interferometer_target!r}")
        self.cfg = cfg
        self.noise_profile: NoiseProfile = profile  # type: ignore[assignment]
        self.ball_present = ball_present
        self.interferometer_target: InterferometerTarget = interferometer_target
        self.seed = cfg.sim.seed if seed is None else seed
        self.period_s = ts = 1.0 / cfg.loop.rate_Hz
        self.actuator = act = Actuator(cfg.actuator)
        lever, c = act.lever, act.force_coefficient_N_per_V2
        mass, damping = cfg.actuator.mass_kg, cfg.actuator.damping_N_s_per_m
        v_max = cfg.limits.voltage_max_V

        # --- free actuator: static curve, uniform restoring-force table, integrator -----------
        method, approach = cfg.actuator.u_of_v, cfg.sim.approach_mode
        y_top = float(act.tip_displacement(v_max) if approach == "nonlinear"
                      else act.linear_tip_displacement(v_max))
        y_max = Y_RANGE_FACTOR * y_top
        curve_y, curve_g = free_static_curve(act, y_max, method, linear=approach == "linear",
                                             v_max=v_max)
        h = y_max / FREE_TABLE_SEGMENTS
        grid = np.interp(h * np.arange(FREE_TABLE_SEGMENTS + 1), curve_y, curve_g)
        omega_max = math.sqrt(float(np.max(np.diff(grid[: FREE_TABLE_SEGMENTS // 2 + 1])))
                              / h / mass)
        self.substeps = max(MIN_SUBSTEPS, math.ceil(omega_max * ts / MAX_OMEGA_DT))
        dt = ts / self.substeps
        # semi-implicit Euler in the step u = dt * dy/dt:
        #   u <- u (1 - dt sigma/M) + dt^2 (lever F_elec(V) - g(y)) / M,   y <- y + u
        self._g_off, self._g_sl = _slope_table(0.0, h, grid * dt * dt / mass)
        self._inv_h = 1.0 / h
        self._g_last = FREE_TABLE_SEGMENTS - 1
        self._damp = 1.0 - dt * damping / mass
        self._drive = dt * dt * lever * c / mass  # per V^2
        self.substep_s = dt

        def static_tip(v: float) -> float:
            return float(np.interp(lever * c * v * v, curve_g, curve_y))

        # --- contact: gap, series stiffness, quasi-static force, kappa ------------------------
        d_ref = cfg.ball.diameter_m
        d = cfg.sim.ball_diameter_m if cfg.sim.ball_diameter_m is not None else d_ref
        self.gap_ref_m = static_tip(cfg.sim.contact_voltage_V)
        self.gap_m = self.gap_ref_m + (d_ref - d)
        if ball_present and self.gap_m <= 0.0:
            raise ValueError(f"a {d * 1e6:g} um ball is squeezed at 0 V (gap {self.gap_m:g} m)"
                             "; a preloaded ball is not modelled")
        k0, k_b = cfg.ball.stiffness_N_per_m, cfg.sensing.measured_tip_stiffness_N_per_m
        self.sensing_stiffness_N_per_m = k_b
        k_s_ref = series_stiffness(k0, k_b)
        self.contact_stiffness_N_per_m = k_s = series_stiffness(
            k0 * cfg.sim.ball_stiffness_factor, k_b)

        model = published_model(cfg.published_model)
        self.design_dc_gain_N_per_V = g17 = model.dc_gain()
        self._lam, self._beta, self._modal_vectors = _modal_form(model.A, model.B, model.C)

        # kappa: dphi/dV at the operating voltage (reference ball, factors 1) := G17
        ref_v, ref_f = contact_static_curve(act, curve_y, curve_g, self.gap_ref_m, k_s_ref)
        v_cal = max(cfg.design.operating_voltage_V, float(ref_v[0]))
        j = min(int(np.searchsorted(ref_v, v_cal, side="right")) - 1, len(ref_v) - 2)
        self.physical_contact_gain_N_per_V = float(
            (ref_f[j + 1] - ref_f[j]) / (ref_v[j + 1] - ref_v[j]))
        self.contact_gain_calibration = kappa = g17 / self.physical_contact_gain_N_per_V

        cv, cf = contact_static_curve(act, curve_y, curve_g, self.gap_m, k_s)
        self._v_contact = float(cv[0])
        n_v = round(v_max / PHI_STEP_V)
        self._phi_grid_V = PHI_STEP_V * np.arange(n_v + 1)
        phi = kappa * cfg.sim.gain_factor * np.interp(self._phi_grid_V, cv, cf, left=0.0)
        phi[self._phi_grid_V <= self._v_contact] = 0.0
        self._phi = phi
        self._w_off, self._w_sl = _slope_table(0.0, PHI_STEP_V, phi / g17)
        self._inv_dv = 1.0 / PHI_STEP_V
        self._w_last = n_v - 1
        self._tip_per_N = 1.0 / (kappa * cfg.sim.gain_factor * k_s)

        # --- noise streams (measurement in ADC codes, input in V, interferometer in m) --------
        ro = cfg.readout
        s_n = cfg.sensing.sensitivity_N_per_V
        self._adc_codes = codes = 2**ro.adc_bits - 1
        self._adc_lsb = (ro.adc_max_V - ro.adc_min_V) / codes
        per_code = 1.0 / self._adc_lsb
        noisy = profile != "none"
        if profile == "worst_case":
            meas_std_V = (cfg.noise.worst_case_peak_to_peak_N / cfg.noise.peak_to_peak_per_rms
                          / s_n)
        else:
            meas_std_V = math.sqrt(cfg.noise.measurement_variance_V2) if noisy else 0.0
        self.measurement_noise_std_V = meas_std_V
        self._stds = (meas_std_V * per_code,
                      math.sqrt(cfg.noise.input_variance_V2) if noisy else 0.0,
                      cfg.sim.interferometer_noise_m if noisy else 0.0)
        self._gens = [np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(3)]
        self._bufs = ([0.0] * NOISE_BLOCK, [0.0] * NOISE_BLOCK, [0.0] * NOISE_BLOCK)

        # --- readout, in ADC codes + 1/2 (so that int() rounds to the nearest code) -----------
        self._q0 = (ro.offset_V - ro.adc_min_V) * per_code + 0.5
        self._q_per_N = per_code / s_n
        self._q_per_tick = cfg.sim.sensor_offset_drift_N_per_s * ts / s_n * per_code

        # --- state and HAL objects ----------------------------------------------------------
        self._k = -1
        self._y = 0.0
        self._u = 0.0
        self._z: tuple[complex, ...] = (0j,) * len(self._lam)
        self._f = 0.0
        self._va = 0.0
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
        """Gripping force at the current tick (0 out of contact)."""
        return self._f if self.in_contact else 0.0

    @property
    def actuator_tip_m(self) -> float:
        """Actuated-arm tip displacement y_a(L) at the current tick."""
        return self.gap_m + self._f * self._tip_per_N if self.in_contact else self._y

    @property
    def sensing_tip_m(self) -> float:
        """Sensing-arm tip deflection F / k_b at the current tick."""
        return self.true_force_N / self.sensing_stiffness_N_per_m

    @property
    def contact_state(self) -> np.ndarray:
        """The eq-17 state x (paper's coordinates) at the current tick (zeros out of contact)."""
        if not self.in_contact:
            return np.zeros(self._modal_vectors.shape[0])
        return np.real(self._modal_vectors @ np.asarray(self._z))

    # --- internals ----------------------------------------------------------------------------
    def _refill(self) -> None:
        """Draw the next block of every noise stream, in place (the step closure holds them)."""
        for gen, std, buf in zip(self._gens, self._stds, self._bufs, strict=True):
            if std > 0.0:
                buf[:] = (std * gen.standard_normal(NOISE_BLOCK)).tolist()

    def _interferometer_sample(self) -> float:
        if self._ifm_tick != self._k:
            self._ifm_tick = self._k
            truth = self.actuator_tip_m if self.interferometer_target == "actuated" \
                else self.sensing_tip_m
            self._ifm_value = truth + self._bufs[2][max(self._k, 0) % NOISE_BLOCK]
        return self._ifm_value

    def _contact_input(self, va: float) -> float:
        """w = phi(V) / G17, linear interpolation of the table."""
        i = int(va * self._inv_dv)
        if i > self._w_last:
            i = self._w_last
        return self._w_off[i] + self._w_sl[i] * va

    def _modal_update(self, w: float) -> float:
        """z <- lambda z + beta w for any number of modes; returns the force."""
        z = tuple(li * zi + bi * w for li, zi, bi in zip(self._lam, self._z, self._beta,
                                                          strict=True))
        self._z = z
        return sum(z).real

    def _free_update(self, va: float) -> float:
        """Integrate the free actuator over one sample; enter contact if the jaw reaches the
        ball.  Returns the contact force (0 unless contact was just made)."""
        drive = self._drive * va * va
        y, u, damp = self._y, self._u, self._damp
        inv_h, last, g_off, g_sl = self._inv_h, self._g_last, self._g_off, self._g_sl
        gap = self.gap_m if self.ball_present else math.inf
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
            if y >= gap:  # touch: inelastic; the force starts from 0 and follows eq 17
                self._y, self._u = gap, 0.0
                self.in_contact = True
                self._z = (0j,) * len(self._lam)
                self._f = 0.0
                return 0.0
        self._y, self._u = y, u
        return 0.0

    def _build_step(self) -> Callable[[], int]:
        """The per-tick function: a closure over the constants, pure Python scalars."""
        amp, readout = self.amplifier, self.readout
        n_meas, n_in, _ = self._bufs
        refill, free_update, modal_update = self._refill, self._free_update, self._modal_update
        w_off, w_sl, w_last, inv_dv = self._w_off, self._w_sl, self._w_last, self._inv_dv
        two = len(self._lam) == 2
        l1, l2 = self._lam if two else (0j, 0j)
        b1, b2 = self._beta if two else (0j, 0j)
        q0, q_per_N, q_per_tick = self._q0, self._q_per_N, self._q_per_tick
        drifting = q_per_tick != 0.0
        lo, hi, lsb = self.cfg.readout.adc_min_V, self.cfg.readout.adc_max_V, self._adc_lsb
        q_top = self._adc_codes - 0.5
        gap, mask = self.gap_m, NOISE_BLOCK - 1

        def step() -> int:
            k = self._k + 1
            self._k = k
            j = k & mask
            if not j:
                refill()
            if k:
                # the voltage at the actuator over [k-1, k) ...
                level = amp._level
                amp._held = level
                if amp._enabled:
                    va = level + n_in[j]
                    if va < 0.0:
                        va = 0.0
                    # ... and the output keeps slewing towards the command unless rewritten
                    d = amp._target - level
                    if d:
                        s = amp._slew
                        amp._level = level + (s if d > s else -s if d < -s else d)
                else:
                    va = 0.0
                self._va = va
                if self.in_contact:
                    i = int(va * inv_dv)
                    if i > w_last:
                        i = w_last
                    w = w_off[i] + w_sl[i] * va
                    if two:
                        z1, z2 = self._z
                        z1 = l1 * z1 + b1 * w
                        z2 = l2 * z2 + b2 * w
                        self._z = (z1, z2)
                        f = (z1 + z2).real
                    else:
                        f = modal_update(w)
                    if f <= 0.0 and w <= 0.0:  # released: the jaw leaves the ball
                        self.in_contact = False
                        self._y = gap
                        self._u = 0.0
                        f = 0.0
                    self._f = f
                else:
                    f = free_update(va)
            else:
                f = self._f if self.in_contact else 0.0
            # the readout sample of x(k), in ADC codes + 1/2: clip, round to the nearest code
            q = q0 + f * q_per_N + n_meas[j]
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
