"""Controller design: Bryson weights, dlqr (eq 20), prefilter (eq 22), steady-state Kalman gain.

All Riccati equations are solved by python-control / scipy.  The design model's input is the
voltage deviation from V_in0 and its output the force deviation, in newtons; the measurement is
Vout in volts, ``y = C x / S_n + v`` (eq 18).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg

from gripperd.config import Config
from gripperd.metrics import StepFigures, step_figures
from gripperd.physics import StateSpace, amplifier_lag, amplifier_rows, design_model


def with_input_delay(model: StateSpace, samples: int) -> StateSpace:
    """Augment a discrete model with a ``samples``-long transport delay on its input.

    The extra states hold the last inputs: x+ = A x + B u[k-d], so the delay becomes part of the
    design and the estimator is fed the input that really reaches the plant.
    """
    if samples == 0:
        return model
    n, d = model.A.shape[0], samples
    A = np.zeros((n + d, n + d))
    A[:n, :n] = model.A
    A[:n, n:n + 1] = model.B
    A[n:n + d - 1, n + 1:n + d] = np.eye(d - 1)
    B = np.zeros((n + d, 1))
    B[n + d - 1, 0] = 1.0
    C = np.hstack([model.C, np.zeros((1, d))])
    return StateSpace(A, B, C, model.dt)


def _foh_filter(wc: float, q: float, poles: int, ts: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sensor low-pass (unity DC gain) discretised for an input that is linear between
    samples: x+ = Phi x + G0 F(k) + G1 (F(k+1) - F(k)) (van Loan's matrix exponential)."""
    if poles == 1:
        Af, Bf = np.array([[-wc]]), np.array([[wc]])
    else:
        Af, Bf = np.array([[0.0, 1.0], [-wc * wc, -wc / q]]), np.array([[0.0], [wc * wc]])
    m = Af.shape[0]
    big = np.zeros((m + 2, m + 2))
    big[:m, :m], big[:m, m:m + 1], big[m, m + 1] = Af * ts, Bf * ts, 1.0
    e = scipy.linalg.expm(big)
    return e[:m, :m], e[:m, m:m + 1], e[:m, m + 1:m + 2]


def augmented_plant(cfg: Config, base: StateSpace
                    ) -> tuple[StateSpace, np.ndarray, np.ndarray, list[str]]:
    """The design model with what the configuration knows of the chain around eq 17.

    Input side: the transport delay (``design.transport_delay_samples`` states holding the
    last inputs), then the amplifier's first-order bandwidth (``amplifier_bandwidth_Hz``: one
    state, the plant sees its mean output over each sample).  Output side: the MS3110 low-pass
    on the measurement (``sensor_filter_Hz``, 1 or 2 states, its input the force, linear
    between samples).  States: [eq 17, amplifier, delay line, filter].

    Returns (plant with C = the force, the process-noise column G (the input noise enters at the
    actuator, after the amplifier), the measurement row Cm in newtons (Vout = Cm x / S_n + v),
    a description of each addition).
    """
    p = cfg.design
    A0, B0, C0 = base.A, base.B, base.C
    n0, ts = A0.shape[0], base.dt
    d = p.transport_delay_samples
    amp = 1 if p.amplifier_bandwidth_Hz > 0.0 else 0
    nf = p.sensor_filter_poles if p.sensor_filter_Hz > 0.0 else 0
    n = n0 + amp + d + nf
    i_amp, i_del, i_f = n0, n0 + amp, n0 + amp + d
    A, Bu, G = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((n, 1))
    notes = []
    # the delayed command u_d = ed x + fd u
    ed, fd = np.zeros((1, n)), 0.0
    if d:
        ed[0, i_del] = 1.0
        for j in range(d - 1):
            A[i_del + j, i_del + j + 1] = 1.0
        Bu[i_del + d - 1, 0] = 1.0
        notes.append(f"{d}-sample transport delay")
    else:
        fd = 1.0
    # the amplifier's output over the sample u_p = ep x + fp u
    ep, fp = ed, fd
    if amp:
        a, beta = amplifier_lag(ts, p.amplifier_bandwidth_Hz)
        ep, fp = amplifier_rows(A, Bu, i_amp, ed, fd, a, beta)
        notes.append(f"amplifier bandwidth {p.amplifier_bandwidth_Hz:g} Hz")
    A[:n0, :n0] = A0
    A[:n0] += B0 @ ep
    Bu[:n0] = B0 * fp
    G[:n0] = B0
    cx = np.zeros((1, n))
    cx[:, :n0] = C0
    Cm = cx
    if nf:
        Phi, G0, G1 = _foh_filter(2.0 * math.pi * p.sensor_filter_Hz, p.sensor_filter_q, nf, ts)
        # F(k+1) = C0 (plant rows of A) x + C0 B0 fp u + C0 B0 v
        A[i_f:] = (G0 - G1) @ cx + G1 @ (C0 @ A[:n0])
        A[i_f:, i_f:] += Phi
        Bu[i_f:] = G1 @ (C0 @ Bu[:n0])
        G[i_f:] = G1 @ (C0 @ B0)
        Cm = np.zeros((1, n))
        Cm[0, i_f] = 1.0
        notes.append(f"{nf}-pole sensor low-pass at {p.sensor_filter_Hz:g} Hz")
    return StateSpace(A, Bu, cx, ts), G, Cm, notes


def weights(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """(Q, R) from sup(X), sup(V).

    ``bryson``: Q = diag(1/sup(x_i)^2), R = 1/sup(V)^2.  ``paper``: the paper's normalisation,
    Q = diag(sup(x_1)^2/sup(x_i)^2) and R = 1 (which drops sup(V); §VI gives R = 1,
    Q = diag(1, 10, 1, 1000)).
    """
    sup = np.asarray(cfg.design.state_bounds, dtype=float)
    if cfg.design.weighting == "bryson":
        return np.diag(1.0 / sup**2), np.array([[1.0 / cfg.design.voltage_bound_V**2]])
    return np.diag(sup[0] ** 2 / sup**2), np.array([[1.0]])


def prefilter(model: StateSpace, Kc: np.ndarray) -> float:
    """eq 22: Lc = [C (I - (A - B Kc))^-1 B]^-1, unity static gain from reference to force."""
    n = model.A.shape[0]
    g = model.C @ np.linalg.solve(np.eye(n) - (model.A - model.B @ Kc), model.B)
    return float(1.0 / g[0, 0])


def estimator_covariances(A: np.ndarray, Cy: np.ndarray, M: np.ndarray, Qw: np.ndarray,
                          Rv: float) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state (prior, posterior) error covariances of the filter with update gain M.

    Valid for any stabilising M (optimal or not), from the discrete Lyapunov equation of the
    prior error e- (k+1) = A (I - M Cy) e- + A M v + w, and the Joseph form for the posterior.
    """
    n = A.shape[0]
    I_MC = np.eye(n) - M @ Cy
    F = A @ I_MC
    prior = scipy.linalg.solve_discrete_lyapunov(F, A @ M @ M.T @ A.T * Rv + Qw)
    post = I_MC @ prior @ I_MC.T + M @ M.T * Rv
    return prior, post


GAIN_ERROR_BOUNDS = (-0.5, 1.0)
"""theta, the plant's gain over the model's minus one, is believed between 0.5x and 2x."""
GAIN_ERROR_THETA_STD = 0.1
GAIN_ERROR_MIN_INPUT_V = 1.0
"""d = theta u is read as a gain error only where the input is large enough for theta = d/u to
be known to GAIN_ERROR_THETA_STD (|u| >= std(d)/0.1, std(d) the stage's own) and at least
GAIN_ERROR_MIN_INPUT_V (model coordinate); below, d is kept as is (an input offset)."""

NOISE_LEVELS = tuple(2.0 ** (k / 2) for k in range(-4, 11))
"""Measurement variances (times the configured one, 0.25 to 32 in steps of sqrt 2) a
noise-adaptive design has gains for: the one used is within 19 % of the variance measured."""


@dataclass(frozen=True)
class GainStage:
    """One stage of the estimator's gain schedule: ``M`` for ``ticks`` ticks (0: for good);
    ``theta_min_input_V``: where d may be read as a gain error in this stage."""

    ticks: int
    M: tuple[float, ...]
    theta_min_input_V: float = math.inf


@dataclass(frozen=True)
class GainSchedule:
    """The measurement-update gains for one measurement noise variance, stage by stage from a
    reference change (one stage, for good, unless the design is offset-free)."""

    measurement_variance_V2: float
    stages: tuple[GainStage, ...]


@dataclass(frozen=True)
class Design:
    """Everything the runtime compensator and the reports need, computed once."""

    model: StateSpace  # the estimator's model: the plant, plus d when offset-free
    model_source: str
    operating_voltage_V: float
    sensitivity_N_per_V: float
    Q: np.ndarray
    R: np.ndarray
    Kc: np.ndarray  # (1, n)
    Lc: float
    Cy: np.ndarray  # (1, n) volts of Vout per state unit (through the sensor filter if modelled)
    M: np.ndarray  # (n, 1) measurement-update gain
    kalman_source: str
    P_prior: np.ndarray
    P_post: np.ndarray
    optimal_M: np.ndarray
    Rv: float  # measurement noise variance, V^2
    Qw: np.ndarray  # process noise covariance (B B^T var(v_input), + the disturbance's)
    steady_state_per_volt: np.ndarray  # x at rest under a constant input of 1 V (d = 0)
    closed_loop: StepFigures = field(compare=False)
    # one schedule per measurement variance the runtime may select (index nominal_schedule:
    # the configured one, whose last stage is M)
    gain_schedules: tuple[GainSchedule, ...] = field(default=(), compare=False)
    nominal_schedule: int = 0
    plant: StateSpace | None = field(default=None, compare=False)  # model without d
    # offset-free with disturbance_model = "gain": the last state d scales with the input
    gain_error: bool = False

    @property
    def plant_model(self) -> StateSpace:
        """The controlled plant (with any delay line, without the disturbance state)."""
        return self.plant if self.plant is not None else self.model

    def schedule_for(self, measurement_variance_V2: float) -> int:
        """Index of the gain schedule nearest (in log) to a measured variance."""
        rv = max(measurement_variance_V2, 1e-300)
        return int(np.argmin([abs(np.log(g.measurement_variance_V2 / rv))
                              for g in self.gain_schedules]))

    @property
    def predictor_gain(self) -> np.ndarray:
        """A M: the gain of the one-step predictor form."""
        return self.model.A @ self.M

    @property
    def estimate_error_std_N(self) -> float:
        """sqrt(C P C^T): steady-state std of the force estimate's error (posterior)."""
        return float(np.sqrt((self.model.C @ self.P_post @ self.model.C.T)[0, 0]))

    @property
    def measurement_std_N(self) -> float:
        """Std of the raw force measurement's error: sqrt(Rv) S_n."""
        return float(np.sqrt(self.Rv) * self.sensitivity_N_per_V)

    def estimator_poles(self) -> np.ndarray:
        """Poles of the estimator's error dynamics (predictor form)."""
        A = self.model.A
        return np.linalg.eigvals(A - A @ self.M @ self.Cy)

    def controller_poles(self) -> np.ndarray:
        """Poles of the state feedback on the design model."""
        return np.linalg.eigvals(self.model.A - self.model.B @ self.Kc)


def closed_loop_step(model: StateSpace, Kc: np.ndarray, Lc: float, reference_N: float,
                     ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free closed loop on the design model: (t, force, voltage deviation)."""
    n = model.A.shape[0]
    x = np.zeros((n, 1))
    force = np.empty(ticks)
    volts = np.empty(ticks)
    for k in range(ticks):
        u = float((-Kc @ x)[0, 0] + Lc * reference_N)
        force[k] = (model.C @ x)[0, 0]
        volts[k] = u
        x = model.A @ x + model.B * u
    return np.arange(ticks) * model.dt, force, volts


def with_input_disturbance(model: StateSpace) -> StateSpace:
    """Augment with a constant input disturbance d (one integrating state): x+ = A x + B (u + d).

    The estimator then estimates d and the control law subtracts it: offset-free tracking of
    the measured force for any constant input-referred error (plant gain, ball, offsets).
    """
    n = model.A.shape[0]
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = model.A
    A[:n, n:] = model.B
    A[n, n] = 1.0
    B = np.vstack([model.B, [[0.0]]])
    C = np.hstack([model.C, [[0.0]]])
    return StateSpace(A, B, C, model.dt)


@dataclass(frozen=True)
class PlantModel:
    """What a design is computed on: the controlled plant with its chain, where its noises enter,
    its LQR state weight and its white-noise variances.

    ``plant``: x+ = A x + B u, F = C x (u the model input, V; F the force deviation, N); ``G``
    (n, 1): the column the input noise (variance ``input_variance_V2``) enters by; ``Cm`` (1, n):
    the measurement in newtons, Vout = Cm x / S_n + v (variance ``measurement_variance_V2``);
    ``Q``: the LQR weight on x (R comes from ``weights``); ``base_states``: the states of the
    model before any chain was added (the paper's printed Kalman gain has that many)."""

    plant: StateSpace
    G: np.ndarray
    Cm: np.ndarray
    Q: np.ndarray
    input_variance_V2: float
    measurement_variance_V2: float
    source: str
    base_states: int

    def balanced(self) -> PlantModel:
        """The same model in diagonally rescaled states (``scipy.linalg.matrix_balance`` of
        [[A, B, G], [C, 0, 0], [Cm, 0, 0]], powers of 2): for a model in SI states (metres
        beside metres per second), whose Riccati equations are otherwise badly conditioned."""
        p = self.plant
        n = p.A.shape[0]
        big = np.zeros((n + 2, n + 2))
        big[:n, :n], big[:n, n:n + 1], big[:n, n + 1:] = p.A, p.B, self.G
        big[n:n + 1, :n], big[n + 1:, :n] = p.C, self.Cm
        _, (s, _) = scipy.linalg.matrix_balance(big, permute=False, separate=True)
        s = s[:n]
        Q = self.Q * s[:, None] * s[None, :]
        return PlantModel(StateSpace(p.A * s[None, :] / s[:, None], p.B / s[:, None],
                                     p.C * s[None, :], p.dt),
                          self.G / s[:, None], self.Cm * s[None, :], (Q + Q.T) / 2.0,
                          self.input_variance_V2, self.measurement_variance_V2, self.source,
                          self.base_states)


def nominal_plant(cfg: Config) -> PlantModel:
    """The configured design model (``design.model``) with the chain ``[design]`` knows
    (``augmented_plant``), weighted by ``weights`` on the base model's states only, and the
    configured noise variances."""
    base, source = design_model(cfg)
    plant, G, Cm, notes = augmented_plant(cfg, base)
    if notes:
        source += ", with " + ", ".join(notes)
    n_p, n0 = plant.A.shape[0], base.A.shape[0]
    Q0, _ = weights(cfg)
    Q = np.zeros((n_p, n_p))
    Q[:n0, :n0] = Q0
    return PlantModel(plant, G, Cm, Q, cfg.noise.input_variance_V2,
                      cfg.noise.measurement_variance_V2, source, n0)


FORCE_RATE_PER_S = 2.0 * math.pi * 1800.0
"""The force rate of ``force_rate_weight`` is measured per this angular frequency (about the
arms' in-phase mode), so that its weight is that of a force amplitude at that frequency."""


def force_rate_weight(plant: StateSpace, weight: float) -> np.ndarray:
    """A coordinate-free LQR state weight: ``weight`` x (dF/dt / FORCE_RATE_PER_S)^2 in uN^2,
    the force rate of the free response over the next sample, dF/dt = C (A - I) x / dt.  It
    means the same on any model with a force output, whatever its states."""
    n = plant.A.shape[0]
    rate = plant.C @ (plant.A - np.eye(n)) / (plant.dt * FORCE_RATE_PER_S * 1e-6)
    Q = weight * rate.T @ rate
    return (Q + Q.T) / 2.0


def step_delay_s(model: StateSpace, Kc: np.ndarray, Lc: float, seconds: float = 0.02) -> float:
    """The integral of the absolute error of the noise-free closed-loop unit step, sum of
    |1 - F/r| dt: a continuous measure of speed and ringing (t95 moves in whole ticks)."""
    ticks = int(round(seconds / model.dt))
    _, force, _ = closed_loop_step(model, Kc, Lc, 1.0, ticks)
    return float(np.sum(np.abs(1.0 - force)) * model.dt)


def matched_force_rate_weight(cfg: Config) -> float:
    """The ``force_rate_weight`` whose LQR is as fast as the configured weights' on the
    configured design model: equal ``step_delay_s``, found on the well-damped branch (weights
    above the one with the least ``step_delay_s``; below it the lightly damped modes ring), by
    bisection in log.  The configured design's speed, expressed as a weight that another
    plant's model can take: the paper's Q weights eq 17's modal coordinates, which a model of
    another structure does not have.  ValueError when no weight on that branch is that slow
    (a design model without delay: the heavy-weight limit is a finite-time response)."""
    pm = nominal_plant(cfg)
    _, R = weights(cfg)
    p = pm.plant

    def delay(log_w: float | None) -> float:
        Q = pm.Q if log_w is None else force_rate_weight(p, 10.0**log_w)
        Kc = np.asarray(control.dlqr(p.A, p.B, Q, R)[0]).reshape(1, -1)
        return step_delay_s(p, Kc, prefilter(p, Kc))

    target = delay(None)
    grid = np.arange(-6.0, 8.01, 0.5)
    values = [delay(g) for g in grid]
    i = int(np.argmin(values))
    above = [j for j in range(i, len(grid)) if values[j] >= target]
    if values[i] >= target or not above:
        raise ValueError("no force-rate weight gives the configured design's speed on its model "
                         f"(step_delay_s {target * 1e3:.3f} ms; the well-damped branch spans "
                         f"{values[i] * 1e3:.3f}-{max(values[i:]) * 1e3:.3f} ms)")
    lo, hi = float(grid[above[0] - 1]), float(grid[above[0]])
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if delay(mid) < target:
            lo = mid
        else:
            hi = mid
    return 10.0 ** (0.5 * (lo + hi))


def design(cfg: Config, reference_N: float = 10e-6) -> Design:
    """The LQG design from a configuration: the paper's, with an optional transport delay and
    an optional disturbance observer (``design.offset_free``)."""
    return design_on(cfg, nominal_plant(cfg), reference_N)


def design_on(cfg: Config, pm: PlantModel, reference_N: float = 10e-6) -> Design:
    """The LQG design of ``cfg``'s ``[design]`` procedure (LQR, prefilter, Kalman gains, the
    disturbance observer and its stages, noise-adaptive gains) on the plant model ``pm``
    (``nominal_plant(cfg)``: the configured design; another, e.g. a truth plant's exact
    linearisation: the same procedure on that model)."""
    plant, G, Cm, Q, source = pm.plant, pm.G, pm.Cm, pm.Q, pm.source
    n_p, n0 = plant.A.shape[0], pm.base_states
    _, R = weights(cfg)
    Kc, _, _ = control.dlqr(plant.A, plant.B, Q, R)
    Kc = np.asarray(Kc).reshape(1, n_p)
    Lc = prefilter(plant, Kc)
    steady = np.linalg.solve(np.eye(n_p) - plant.A, plant.B).ravel()

    # the gains are computed for process_noise_factor x the input noise (a margin for model
    # error); the covariances reported are those of the configured noise
    noise_var = [pm.input_variance_V2]
    gain_var = [pm.input_variance_V2 * cfg.design.process_noise_factor]
    model = plant
    offset_free = cfg.design.offset_free == "disturbance_observer"
    if offset_free:
        model = with_input_disturbance(plant)
        Cm = np.hstack([Cm, [[0.0]]])
        G = np.block([[G, np.zeros((n_p, 1))], [np.zeros((1, 1)), np.ones((1, 1))]])
        noise_var.append(cfg.design.disturbance_variance_V2)
        gain_var.append(cfg.design.disturbance_variance_V2)
        Kc = np.hstack([Kc, [[1.0]]])  # u = -Kc x - d + Lc r
        steady = np.append(steady, 0.0)
        source += ", with an input-disturbance observer (offset-free)"
    n = model.A.shape[0]

    S_n = cfg.sensing.sensitivity_N_per_V
    Cy = Cm / S_n
    Rv = pm.measurement_variance_V2
    Qw = G @ np.diag(noise_var) @ G.T
    QN = np.diag(gain_var)
    M_opt = measurement_update_gain(model, G, Cy, QN, Rv)
    if cfg.design.kalman == "paper":
        if n != n0 or cfg.design.noise_adaptive:
            raise ValueError("the paper's printed Kalman gain is for one noise level and has no "
                             "delay or disturbance states; use kalman = 'dare'")
        M = np.asarray(cfg.design.paper_kalman_gain, dtype=float).reshape(n, 1)
        source_k = "paper's printed Ke (preset)"
        schedules = (GainSchedule(Rv, (GainStage(0, tuple(M.ravel().tolist())),)),)
        nominal = 0
    else:
        M = M_opt
        source_k = "steady-state DARE from the noise covariances"
        levels = NOISE_LEVELS if cfg.design.noise_adaptive else (1.0,)
        schedules = tuple(GainSchedule(Rv * f, _stages(cfg, model, G, Cy, QN, Rv * f,
                                                       offset_free))
                          for f in levels)
        nominal = levels.index(1.0)
        if offset_free:
            source_k += ", staged after each reference change"
        if cfg.design.noise_adaptive:
            source_k += ", for the variance measured at TARE"
    P_prior, P_post = estimator_covariances(model.A, Cy, M, Qw, Rv)

    ticks = int(round(0.02 / model.dt))
    t, force, volts = closed_loop_step(model, Kc, Lc, reference_N, ticks)
    figures = step_figures(t, force, 0.0, reference_N, volts)
    return Design(model=model, model_source=source,
                  operating_voltage_V=cfg.design.operating_voltage_V, sensitivity_N_per_V=S_n,
                  Q=Q, R=R, Kc=Kc, Lc=Lc, Cy=Cy, M=M,
                  kalman_source=source_k, P_prior=P_prior, P_post=P_post, optimal_M=M_opt,
                  closed_loop=figures, Rv=Rv, Qw=Qw, steady_state_per_volt=steady,
                  gain_schedules=schedules, nominal_schedule=nominal, plant=plant,
                  gain_error=offset_free and cfg.design.disturbance_model == "gain")


def measurement_update_gain(model: StateSpace, G: np.ndarray, Cy: np.ndarray, QN: np.ndarray,
                            Rv: float) -> np.ndarray:
    """The steady-state Kalman filter's measurement-update gain M = P- Cy^T (Cy P- Cy^T + Rv)^-1
    (``control.dlqe`` solves the Riccati equation for the prior covariance P-)."""
    try:
        _, P, _ = control.dlqe(model.A, G, Cy, QN, np.array([[Rv]]))
    except ValueError:
        # scipy's generalised-Schur reordering refuses a few well-posed pencils (seen on truth
        # plants' exact models, delay line and disturbance state, at one stage variance in ~100):
        # the same solver without its balancing step
        P = scipy.linalg.solve_discrete_are(model.A.T, Cy.T, G @ QN @ G.T, np.array([[Rv]]),
                                            balanced=False)
    P = np.asarray(P)
    return P @ Cy.T / float((Cy @ P @ Cy.T)[0, 0] + Rv)


def _stages(cfg: Config, model: StateSpace, G: np.ndarray, Cy: np.ndarray, QN: np.ndarray,
            Rv: float, offset_free: bool) -> tuple[GainStage, ...]:
    """The gain stages for one measurement variance.

    Offset-free: the disturbance d is learnt fast after a reference change and then with an
    ever longer memory, a stepwise approximation of the time-varying filter of a constant d
    (each stage a steady-state gain; the state carries over, so a switch is bumpless).
    """
    if not offset_free:
        M = measurement_update_gain(model, G, Cy, QN, Rv)
        return (GainStage(0, tuple(M.ravel().tolist())),)

    def stage(ticks: int, q_d: float) -> GainStage:
        qn = QN.copy()
        qn[-1, -1] = q_d
        M = measurement_update_gain(model, G, Cy, qn, Rv)
        _, post = estimator_covariances(model.A, Cy, M, G @ qn @ G.T, Rv)
        d_std = math.sqrt(post[-1, -1])
        return GainStage(ticks, tuple(M.ravel().tolist()),
                         max(GAIN_ERROR_MIN_INPUT_V, d_std / GAIN_ERROR_THETA_STD))

    p = cfg.design
    stages = []
    q, ticks = p.disturbance_acquire_variance_V2, max(1, round(p.disturbance_acquire_s / model.dt))
    left = max(1, round(p.disturbance_learn_s / model.dt))
    while q > p.disturbance_variance_V2 and left > 0:
        ticks = min(ticks, left)
        stages.append(stage(ticks, q))
        left -= ticks
        q, ticks = q / p.disturbance_stage_ratio, 2 * ticks
    stages.append(stage(0, p.disturbance_variance_V2))
    return tuple(stages)
