"""In-situ identification of the gripped ball's small-signal dynamics.

Input: the voltage deviation commanded to the actuator, u(k) = V_cmd(k) - V_base, and the force
measured at the same ticks, y(k) (20 kHz; the sensor's white noise is ~0.4 uN rms, the input
carries a voltage noise the fitter does not see).  Output: a discrete 4th-order model in the
modal canonical form of eq 17 (two 2x2 rotation blocks), its DC gain in N/V, its modes (Hz,
damping ratio) with their standard errors, and figures of the fit's quality.

Method, and why
---------------
The model is an **output-error (OE)** model, y(k) = offset + G(q) u(k) + v(k), with G the sum of
two strictly proper second-order sections (the parallel/modal form of eq 17, which has no direct
feedthrough: the voltage written at tick k first shows in the force read at tick k+1)::

    G_i(q) = (n1_i q^-1 + n2_i q^-2) / (1 - 2 r_i cos(th_i) q^-1 + r_i^2 q^-2),
    r_i e^{j th_i} = exp(s_i / fs),   s_i = 2 pi f_i (-zeta_i + j sqrt(1 - zeta_i^2)).

The parameters are (f_1, zeta_1, f_2, zeta_2, n1_1, n2_1, n1_2, n2_2, offset, drift), the
last a linear trend of the measurement (the MS3110's offset drift; without it, on the simulated
rig, 1 uN/s of drift biases the DC gain by -0.2 % and 10 uN/s by -2.6 %), fitted by
``scipy.optimize.least_squares`` on the simulation error y - y_hat (a prediction-error method
with the OE predictor).  The choices:

- **OE, not ARX.**  The noise is (almost) white *output* noise.  ARX minimises the equation error
  A(q) y - B(q) u, which with output noise is A(q) v: coloured and correlated with the
  regressors, so ARX is biased, and badly so here: per sample the noise (0.4 uN) is a third of
  the ringing a 10 V step excites, and the poles sit close to the unit circle.  On the
  simulated rig's record (seed 0, 10 x 10 V) ARX(4, 4) finds a single mode at 1817 Hz
  (zeta 0.040) and a spurious one at 7.7 kHz, where the OE fit finds 1777.4 and 1808.1 Hz.
  The OE estimate is consistent whatever the noise's colour, as long as the input is
  independent of it: the identification runs open loop (``hold_voltage``), so it is; with white
  Gaussian output noise it is the maximum-likelihood estimate.  The input noise (a voltage
  noise through G, ~0.03 uN rms of force) only adds a little coloured output noise.
- **The modal parametrisation** rather than the polynomial B/A: the two modes are lightly damped
  (zeta 0.032 and 0.017) and only 32 Hz apart, so the denominator's coefficients are nearly
  collinear (a 4th-order polynomial with two nearly equal root pairs is ill-conditioned), while
  (f, zeta) per mode are well scaled, keep every iterate stable (log f and logit zeta are the
  free parameters, so 0 < zeta < 1 always), and are the figures reported, with their standard
  errors straight from the Jacobian.
- **The start** comes from the data alone (never from the configured model): ARX(4, 4) by linear
  least squares, then Steiglitz-McBride iterations (ARX on u and y prefiltered by 1/A of the
  previous iterate), which remove part of ARX's bias; its poles and residues give the sections'
  starting values.  On the simulated rig it usually finds the two close modes as one (~1804 Hz),
  and the OE cost has local minima where the two modes merge or swap their share of the
  response: the fit is therefore also started from the dominant mode split in two (+-1.5 % and
  +-5 %), and the lowest cost wins.  (Seeds 0-2: three splits reach the same minimum, the +5 %
  one falls into the merged-mode minimum at ~1818 Hz, with a higher cost.)
- **The experiment** (``gripperd/identification_run.py``): repeated up/down steps between two
  held voltages.  A static nonlinearity (the rig is a Hammerstein model) of a two-level input is
  exactly affine in it, so the fitted G is exact for that nonlinearity: its DC gain is the secant
  (phi(V + dV) - phi(V)) / dV of the static force curve over the step, the modes are the linear
  dynamics'.  Repeating steps averages the noise (the standard errors fall as 1/sqrt(steps)).

Fit quality: the residual's std against the sensor noise's (they agree when the model explains
all but the noise), the variance accounted for (VAF) of the measurement and, with the noise's
variance known, of its noise-free part (estimated; exact against the true force in simulation),
the residual's whiteness (autocorrelation at lags 1..25 against the 99 % band, Ljung-Box), its
cross-correlation with the input (an OE model must leave none), and the parameters' standard
errors.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal
import scipy.stats

from gripperd.config import Config
from gripperd.physics import StateSpace

ORDER = 4
"""Model order: two modes."""
SM_ITERATIONS = 20
"""Steiglitz-McBride iterations of the starting estimate."""
SPLITS = (0.015, 0.05)
"""Relative splits (+-) of the dominant mode for the further starts of the OE fit."""
MAX_NFEV = 200
"""Model simulations allowed per start (a converging start needs 10-40)."""
WHITENESS_LAGS = 25
"""Lags of the residual's autocorrelation test (1.25 ms at 20 kHz, ~2 periods of the modes)."""
Z99 = 2.5758
"""Two-sided 99 % quantile of the standard normal (the whiteness band is Z99 / sqrt(N))."""
SCALE = 1e6
"""The fit works in uN (the parameters are then O(1))."""


class IdentificationError(ValueError):
    """Data that cannot be identified (too short, no excitation, no resonance found)."""


@dataclass(frozen=True)
class Mode:
    """One mode of the fitted model, with standard errors (from the Jacobian at the optimum)."""

    frequency_Hz: float
    damping: float
    frequency_std_Hz: float
    damping_std: float
    dc_gain_N_per_V: float
    """This mode's share of the DC gain."""


@dataclass(frozen=True)
class FitQuality:
    residual_std_N: float
    """Std of y - y_hat."""
    noise_std_N: float | None
    """The expected std of the output noise (sensor noise, plus the input noise through the
    fitted model when its std is given); None if not given."""
    residual_to_noise: float | None
    """residual_std_N / noise_std_N: 1 when the model leaves nothing but the noise."""
    vaf_pct: float
    """Variance of the measured force accounted for: 100 (1 - var(res) / var(y))."""
    vaf_noise_free_pct: float | None
    """Estimated VAF of the noise-free response: 100 (1 - (var(res) - noise^2) / var(y_hat))."""
    vaf_true_pct: float | None
    """VAF against the true force, when it is given (simulation)."""
    nrmse_true_pct: float | None
    """rms(y_hat - y_true) / std(y_true), when the true force is given."""
    whiteness_max_rho: float
    """Largest |autocorrelation| of the residual at lags 1..WHITENESS_LAGS."""
    whiteness_band: float
    """The 99 % band of a white residual, Z99 / sqrt(N)."""
    whiteness_outside: int
    """Lags whose |autocorrelation| exceeds the band (~0.25 expected for white noise)."""
    ljung_box_p: float
    """p-value of the Ljung-Box statistic over those lags (small: not white)."""
    input_xcorr_max: float
    """Largest |cross-correlation| of the residual with past inputs, lags 0..WHITENESS_LAGS
    (against the same band: an unbiased OE fit leaves none)."""
    cost_N2: float
    """Mean squared residual, N^2."""


@dataclass(frozen=True)
class IdentificationResult:
    model: StateSpace = field(repr=False)
    """The fitted discrete model, modal form like eq 17 (input: V deviation, output: N)."""
    dc_gain_N_per_V: float
    dc_gain_std_N_per_V: float
    modes: tuple[Mode, ...]
    offset_N: float
    """The measured force at u = 0 (the base voltage) at the record's start."""
    drift_N_per_s: float
    """The sensor offset's drift fitted alongside (a linear trend of the measurement)."""
    drift_std_N_per_s: float
    quality: FitQuality
    samples: int
    sample_rate_Hz: float
    input_range_V: float
    """max(u) - min(u): the step size of a two-level experiment."""
    starts: int
    """OE starts tried."""
    nfev: int
    """Model simulations of the winning start."""
    start_dc_gain_N_per_V: float
    """DC gain of the Steiglitz-McBride starting estimate (for comparison)."""
    start_modes: tuple[tuple[float, float], ...]
    """(Hz, damping) of the Steiglitz-McBride starting estimate."""
    fitted_N: np.ndarray = field(repr=False)
    """The model's force, offset + G u (without the drift), N, one per sample."""
    notes: tuple[str, ...] = ()

    def summary(self) -> dict[str, Any]:
        """The figures as a JSON-able dict (SI units; no arrays but the model's matrices)."""
        return {
            "dc_gain_N_per_V": self.dc_gain_N_per_V,
            "dc_gain_std_N_per_V": self.dc_gain_std_N_per_V,
            "modes": [asdict(m) for m in self.modes],
            "offset_N": self.offset_N,
            "drift_N_per_s": self.drift_N_per_s,
            "drift_std_N_per_s": self.drift_std_N_per_s,
            "quality": asdict(self.quality),
            "samples": self.samples,
            "sample_rate_Hz": self.sample_rate_Hz,
            "input_range_V": self.input_range_V,
            "starts": self.starts,
            "nfev": self.nfev,
            "start_dc_gain_N_per_V": self.start_dc_gain_N_per_V,
            "start_modes": [list(m) for m in self.start_modes],
            "model": {"A": self.model.A.tolist(), "B": self.model.B.ravel().tolist(),
                      "C": self.model.C.ravel().tolist(), "sample_rate_Hz": self.sample_rate_Hz},
            "notes": list(self.notes),
        }


# --------------------------------------------------------------------------- the model


def _poles(f_Hz: float, zeta: float, rate_Hz: float) -> complex:
    w = 2.0 * math.pi * f_Hz
    s = complex(-zeta * w, w * math.sqrt(max(0.0, 1.0 - zeta * zeta)))
    return complex(np.exp(s / rate_Hz))


def _section_den(lam: complex) -> np.ndarray:
    return np.array([1.0, -2.0 * lam.real, abs(lam) ** 2])


def _response(theta: np.ndarray, u: np.ndarray, rate_Hz: float) -> np.ndarray:
    """offset + sum of the sections' responses to u (zero initial state): the force."""
    y = np.full(u.shape, theta[8])
    for i in range(2):
        f, z = theta[2 * i], min(theta[2 * i + 1], 0.999)
        n1, n2 = theta[4 + 2 * i], theta[5 + 2 * i]
        y += scipy.signal.lfilter([0.0, n1, n2], _section_den(_poles(f, z, rate_Hz)), u)
    return y


def _simulate(theta: np.ndarray, u: np.ndarray, rate_Hz: float) -> np.ndarray:
    """The measurement's model: the force plus the sensor offset's linear drift."""
    return _response(theta, u, rate_Hz) + theta[9] * (np.arange(u.size) / rate_Hz)


def chain_filter(chain: tuple[np.ndarray, np.ndarray] | None, u: np.ndarray) -> np.ndarray:
    """The input through the known chain around the identified model (``chain``: (b, a) in
    q^-1, unit DC gain; None: none), from rest at u[0]."""
    if chain is None:
        return u
    b, a = chain
    return u[0] + scipy.signal.lfilter(b, a, u - u[0])


def on_grid(tick: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples taken at the (increasing) ticks ``tick`` spread over the full tick grid, each
    held until the next one (the actuator holds the voltage last written over ticks the loop
    skipped): (the values on the grid, the grid positions of the samples)."""
    pos = np.asarray(tick, dtype=np.int64) - int(tick[0])
    held = np.searchsorted(pos, np.arange(int(pos[-1]) + 1), side="right") - 1
    return np.asarray(values, dtype=float)[held], pos


def _to_free(theta: np.ndarray) -> np.ndarray:
    """The unconstrained parameters: log of the frequencies, logit of the damping ratios (so
    that every iterate is a stable, underdamped pair)."""
    p = np.array(theta, dtype=float)
    f = np.maximum(p[0:4:2], 1e-12)
    z = np.clip(p[1:4:2], 1e-9, 1 - 1e-9)
    p[0:4:2] = np.log(f)
    p[1:4:2] = np.log(z / (1.0 - z))
    return p


def _from_free(p: np.ndarray) -> np.ndarray:
    theta = np.array(p, dtype=float)
    theta[0:4:2] = np.exp(np.minimum(p[0:4:2], 50.0))
    theta[1:4:2] = 1.0 / (1.0 + np.exp(-np.clip(p[1:4:2], -50.0, 50.0)))
    return theta


def _free_derivative(p: np.ndarray) -> np.ndarray:
    """d theta / d p, element by element."""
    theta = _from_free(p)
    d = np.ones_like(p)
    d[0:4:2] = theta[0:4:2]
    d[1:4:2] = theta[1:4:2] * (1.0 - theta[1:4:2])
    return d


def _section_dc(theta: np.ndarray, i: int, rate_Hz: float) -> float:
    den = _section_den(_poles(theta[2 * i], theta[2 * i + 1], rate_Hz))
    return float((theta[4 + 2 * i] + theta[5 + 2 * i]) / np.sum(den))


def _dc(theta: np.ndarray, rate_Hz: float) -> float:
    return _section_dc(theta, 0, rate_Hz) + _section_dc(theta, 1, rate_Hz)


def _block(lam: complex) -> np.ndarray:
    return np.array([[lam.real, lam.imag], [-lam.imag, lam.real]])


def _c_for(lam: complex, n1: float, n2: float, b: np.ndarray) -> np.ndarray:
    """C of the block [[a, w], [-w, a]] with input vector b realising (n1 z + n2)/den.

    C (zI - A)^-1 b = (z c.b + (-a c.b + w (c1 b2 - c2 b1))) / ((z - a)^2 + w^2).
    """
    a, w = lam.real, lam.imag
    m = np.array([[b[0], b[1]], [w * b[1], -w * b[0]]])
    return np.linalg.solve(m, np.array([n1, n2 + a * n1]))


def modal_model(theta: np.ndarray, rate_Hz: float,
                b_blocks: np.ndarray | None = None) -> StateSpace:
    """The modal-form realisation (eq 17's structure) of a parameter vector (gain in uN/V).

    ``b_blocks`` (4 values) fixes B; any nonzero 2-vector per block can be reached by a
    similarity that commutes with the rotation block (a scaled rotation), so C is then unique.
    Default: B = [0, 1, 0, 1].  Modes in increasing frequency.
    """
    order = sorted(range(2), key=lambda i: theta[2 * i])
    b_all = np.array([0.0, 1.0, 0.0, 1.0]) if b_blocks is None else np.asarray(b_blocks, float)
    A = np.zeros((ORDER, ORDER))
    C = np.zeros(ORDER)
    for j, i in enumerate(order):
        lam = _poles(theta[2 * i], theta[2 * i + 1], rate_Hz)
        sl = slice(2 * j, 2 * j + 2)
        A[sl, sl] = _block(lam)
        C[sl] = _c_for(lam, theta[4 + 2 * i], theta[5 + 2 * i], b_all[sl]) / SCALE
    return StateSpace(A, b_all.reshape(-1, 1), C.reshape(1, -1), 1.0 / rate_Hz)


def rerealise(model: StateSpace, b_blocks: np.ndarray) -> StateSpace:
    """The same modal-form model (two rotation blocks) with B set to ``b_blocks``."""
    b_old = model.B.ravel()
    b_new = np.asarray(b_blocks, dtype=float).ravel()
    C = model.C.ravel().copy()
    for j in range(2):
        sl = slice(2 * j, 2 * j + 2)
        # T = scaled rotation with T b_old = b_new; x_new = T x_old, C_new = C_old T^-1
        p, q = complex(*b_old[sl]), complex(*b_new[sl])
        t = q / p  # multiplication by t is the scaled rotation [[Re, -Im], [Im, Re]]
        T = np.array([[t.real, -t.imag], [t.imag, t.real]])
        C[sl] = C[sl] @ np.linalg.inv(T)
    return StateSpace(model.A.copy(), b_new.reshape(-1, 1), C.reshape(1, -1), model.dt)


# --------------------------------------------------------------------------- the start


def _arx(u: np.ndarray, y: np.ndarray, extra: list[np.ndarray],
         n: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear least squares of y(k) = -sum a_i y(k-i) + sum b_i u(k-i) + sum g_j c_j(k)."""
    rows = len(y) - n
    cols = [-y[n - i:len(y) - i] for i in range(1, n + 1)]
    cols += [u[n - i:len(u) - i] for i in range(1, n + 1)]
    cols += [c[n:] for c in extra]
    phi = np.column_stack(cols)
    assert phi.shape[0] == rows
    # normal equations on unit-norm columns (a start only; BLAS-light, unlike lstsq's SVD)
    scale = np.linalg.norm(phi, axis=0)
    scale[scale == 0] = 1.0
    phi /= scale
    theta = np.linalg.lstsq(phi.T @ phi, phi.T @ y[n:], rcond=None)[0] / scale
    return np.concatenate([[1.0], theta[:n]]), np.concatenate([[0.0], theta[n:2 * n]])


def _steiglitz_mcbride(u: np.ndarray, y: np.ndarray, n: int,
                       iterations: int) -> tuple[np.ndarray, np.ndarray]:
    extra = [np.ones_like(u), np.linspace(0.0, 1.0, u.size)]  # offset and drift
    a, b = _arx(u, y, extra, n)
    for _ in range(iterations):
        if np.max(np.abs(np.roots(a))) >= 1.0:  # keep the prefilter stable
            r = np.roots(a)
            r = np.where(np.abs(r) >= 1.0, 0.99 * r / np.abs(r), r)
            a = np.real(np.poly(r))
        uf = scipy.signal.lfilter([1.0], a, u)
        yf = scipy.signal.lfilter([1.0], a, y)
        cf = [scipy.signal.lfilter([1.0], a, c) for c in extra]
        a_new, b = _arx(uf, yf, cf, n)
        if np.allclose(a_new, a, rtol=0, atol=1e-9):
            a = a_new
            break
        a = a_new
    return a, b


def _theta_from_poly(a: np.ndarray, b: np.ndarray, rate_Hz: float,
                     offset: float) -> np.ndarray | None:
    """Parallel sections of b/a (b strictly proper); None unless two complex pairs."""
    r, p, _ = scipy.signal.residuez(b[1:], a)  # b/a = q^-1 (b[1:] / a)
    upper = [i for i in range(len(p)) if p[i].imag > 1e-9]
    if len(upper) != 2:
        return None
    theta = np.zeros(10)
    for j, i in enumerate(sorted(upper, key=lambda i: np.angle(p[i]))):
        lam, res = complex(p[i]), complex(r[i])
        s = np.log(lam) * rate_Hz
        wn = abs(s)
        theta[2 * j] = wn / (2 * math.pi)
        theta[2 * j + 1] = min(max(-s.real / wn, 1e-4), 0.9)
        theta[4 + 2 * j] = 2.0 * res.real
        theta[5 + 2 * j] = -2.0 * (res * lam.conjugate()).real
    theta[8] = offset
    return theta


# --------------------------------------------------------------------------- the fit


def identify(dv_V: np.ndarray, force_N: np.ndarray, rate_Hz: float, *,
             noise_std_N: float | None = None, input_noise_std_V: float | None = None,
             force_true_N: np.ndarray | None = None, tick: np.ndarray | None = None,
             chain: tuple[np.ndarray, np.ndarray] | None = None) -> IdentificationResult:
    """Fit the 4th-order OE model to (u, y) sampled at ``rate_Hz``; see the module docstring.

    The record should start at rest (the fit assumes the steady state of the first level, taken
    as u = 0: start it a few time constants after the voltage was last changed).
    ``noise_std_N`` (the sensor's), ``input_noise_std_V`` and ``force_true_N`` only feed the
    quality figures.

    ``tick``: the tick index of each sample (the telemetry's t_s times the rate), when the loop
    skipped deadlines: the model runs over the full tick grid with each input held until the
    next sample (what the actuator did) and is compared at the ticks present.  ``chain``: the
    known dynamics around the identified model, (b, a) in q^-1 with unit DC gain (the transport
    delay, amplifier and sensor filter the design model adds, ``known_chain``), applied to the
    input; the identified model is then the plant between them, as the design needs it.
    """
    u = np.asarray(dv_V, dtype=float).ravel()
    u = u - u[0] if u.size else u  # the record starts at rest: its first level is u = 0
    y = np.asarray(force_N, dtype=float).ravel() * SCALE
    if u.shape != y.shape:
        raise IdentificationError(f"{u.size} voltage samples but {y.size} force samples")
    if u.size < 200:
        raise IdentificationError(f"{u.size} samples are too few to identify 4 states")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise IdentificationError("the data hold non-finite samples")
    span = float(np.ptp(u))
    if span <= 0.0:
        raise IdentificationError("the input does not change: nothing to identify")
    n_samples = u.size
    u_rec = u
    if tick is not None:
        tick = np.asarray(tick, dtype=np.int64).ravel()
        if tick.shape != u.shape or np.any(np.diff(tick) < 1):
            raise IdentificationError("the tick indices must increase, one per sample")
        u, pos = on_grid(tick, u)
        y_grid = np.interp(np.arange(u.size), pos, y)  # the start's ARX only
    else:
        pos = np.arange(u.size)
        y_grid = y
    u = chain_filter(chain, u)
    # starting estimate: ARX + Steiglitz-McBride, from the data only
    try:
        a, b = _steiglitz_mcbride(u, y_grid, ORDER, SM_ITERATIONS)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise IdentificationError(f"no starting estimate from the data ({exc})") from None
    offset0 = float(np.mean(y[u_rec == u_rec[0]][:50]))
    start = _theta_from_poly(a, b, rate_Hz, offset0)
    starts: list[np.ndarray] = []
    start_modes: tuple[tuple[float, float], ...] = ()
    start_dc = math.nan
    if start is not None:
        starts.append(start)
        start_modes = tuple((float(start[2 * i]), float(start[2 * i + 1])) for i in (0, 1))
        start_dc = _dc(start, rate_Hz) / SCALE
        dom = int(np.argmax([abs(_section_dc(start, i, rate_Hz)) for i in (0, 1)]))
    else:  # one resonance (or none) found: split the best single complex pair
        r = np.roots(a)
        pairs = [z for z in r if z.imag > 1e-9]
        if not pairs:
            raise IdentificationError("no resonance in the starting estimate: too little "
                                      "excitation or too much noise")
        lam = max(pairs, key=lambda z: abs(z))
        s = np.log(lam) * rate_Hz
        f0, z0 = abs(s) / (2 * math.pi), min(max(-s.real / abs(s), 1e-3), 0.5)
        start = np.array([f0, z0, f0, z0, 0.0, 0.0, 0.0, 0.0, offset0, 0.0])
        g = float(np.polyval(b[::-1], 1.0) / np.polyval(a[::-1], 1.0))
        den = _section_den(_poles(f0, z0, rate_Hz))
        start[4] = start[6] = 0.25 * g * np.sum(den)
        start[5] = start[7] = 0.25 * g * np.sum(den)
        start_modes = ((f0, z0),)
        start_dc = g / SCALE
        dom = 0
    base = starts[0] if starts else start
    for split in (sign * size for size in SPLITS for sign in (-1.0, 1.0)):
        t = base.copy()  # the dominant mode split in two
        other = 1 - dom
        t[2 * other] = t[2 * dom] * (1.0 + split)
        t[2 * other + 1] = t[2 * dom + 1]
        for k in (4, 5):
            half = 0.5 * (t[k + 2 * dom] + t[k + 2 * other])
            t[k + 2 * dom] = t[k + 2 * other] = half
        starts.append(t)
    def residual(p: np.ndarray) -> np.ndarray:
        return _simulate(_from_free(p), u, rate_Hz)[pos] - y

    best = None
    best_theta = None

    failures: list[str] = []

    def run(t0: np.ndarray) -> None:
        nonlocal best, best_theta
        try:
            sol = scipy.optimize.least_squares(residual, _to_free(t0), method="lm",
                                               x_scale="jac", xtol=1e-10, ftol=1e-12,
                                               gtol=1e-12, max_nfev=MAX_NFEV)
        except (np.linalg.LinAlgError, ValueError) as exc:
            # a start from which a mode lost its resonance (a real pole pair: the modal form
            # has no C for it) is no fit of this model; the other starts may still be
            failures.append(f"{type(exc).__name__}: {exc}")
            return
        if best is None or sol.cost < best.cost:
            best, best_theta = sol, _from_free(sol.x)

    for t0 in starts:
        run(t0)
    if best is None or best_theta is None:
        raise IdentificationError(
            "no fit of the two-mode model: from every start a mode lost its resonance ("
            + "; ".join(failures) + "): the response is not that of two lightly damped modes")
    theta = best_theta
    jac = best.jac / _free_derivative(best.x)  # d residual / d theta
    res = best.fun
    yhat = _response(theta, u, rate_Hz)[pos] / SCALE
    dof = max(1, n_samples - theta.size)
    s2 = float(res @ res) / dof
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((theta.size, theta.size), np.nan)
    grad = np.zeros(theta.size)
    for k in range(theta.size):  # DC gain's gradient (central differences)
        h = 1e-6 * max(1.0, abs(theta[k]))
        tp, tm = theta.copy(), theta.copy()
        tp[k] += h
        tm[k] -= h
        grad[k] = (_dc(tp, rate_Hz) - _dc(tm, rate_Hz)) / (2 * h)
    dc = _dc(theta, rate_Hz) / SCALE
    dc_var = float(grad @ cov @ grad)
    dc_std = (math.sqrt(max(0.0, dc_var)) if math.isfinite(dc_var) else math.nan) / SCALE
    order = sorted(range(2), key=lambda i: theta[2 * i])
    def se(v: float) -> float:  # a singular Jacobian's NaN stays NaN (max(0, nan) is 0)
        return math.nan if not math.isfinite(v) else math.sqrt(max(0.0, v))

    modes = tuple(Mode(float(theta[2 * i]), float(theta[2 * i + 1]),
                       se(cov[2 * i, 2 * i]), se(cov[2 * i + 1, 2 * i + 1]),
                       _section_dc(theta, i, rate_Hz) / SCALE) for i in order)
    model = modal_model(theta, rate_Hz)
    quality = _quality(u_rec, y / SCALE, (res + y) / SCALE, yhat, res / SCALE, model, noise_std_N,
                       input_noise_std_V, force_true_N)
    notes = []
    if quality.input_xcorr_max > quality.whiteness_band:
        notes.append("the residual is correlated with the input: the model misses part of the "
                     "response (order, nonlinearity, or a changing plant)")
    if quality.residual_to_noise is not None and quality.residual_to_noise > 1.2:
        notes.append("the residual is more than 1.2 x the expected noise")
    return IdentificationResult(
        model=model, dc_gain_N_per_V=dc, dc_gain_std_N_per_V=dc_std, modes=modes,
        offset_N=float(theta[8]) / SCALE, drift_N_per_s=float(theta[9]) / SCALE,
        drift_std_N_per_s=float(math.sqrt(max(0.0, cov[9, 9]))) / SCALE,
        quality=quality, samples=n_samples,
        sample_rate_Hz=float(rate_Hz), input_range_V=span, starts=len(starts),
        nfev=int(best.nfev), start_dc_gain_N_per_V=float(start_dc), start_modes=start_modes,
        fitted_N=yhat, notes=tuple(notes))


def _h2(model: StateSpace) -> float:
    """The model's H2 norm (std of the output for a unit-variance white input)."""
    import scipy.linalg

    p = scipy.linalg.solve_discrete_lyapunov(model.A, model.B @ model.B.T)
    return float(math.sqrt(max(0.0, (model.C @ p @ model.C.T).item())))


def _corr(a: np.ndarray, b: np.ndarray, lags: range) -> np.ndarray:
    """Normalised correlation sum a(k) b(k - lag) / (N std a std b) for each lag (by FFT)."""
    a = a - a.mean()
    b = b - b.mean()
    n = a.size
    norm = n * a.std() * b.std()
    if norm == 0:
        return np.zeros(len(lags))
    size = 1 << (2 * n - 1).bit_length()
    full = np.fft.irfft(np.fft.rfft(a, size) * np.conj(np.fft.rfft(b, size)), size)
    return np.array([full[lag] for lag in lags]) / norm


def _quality(u: np.ndarray, y: np.ndarray, yhat: np.ndarray, force: np.ndarray, res: np.ndarray,
             model: StateSpace, noise_std_N: float | None, input_noise_std_V: float | None,
             force_true_N: np.ndarray | None) -> FitQuality:
    """``yhat``: the measurement's model (force and drift); ``force``: the force alone."""
    n = y.size
    res_std = float(np.std(res))
    noise = None
    if noise_std_N is not None:
        var = noise_std_N**2
        if input_noise_std_V is not None:
            var += (input_noise_std_V * _h2(model)) ** 2
        noise = math.sqrt(var)
    var_y, var_hat = float(np.var(y)), float(np.var(yhat))
    vaf = 100.0 * (1.0 - res_std**2 / var_y) if var_y > 0 else math.nan
    vaf_nf = None
    if noise and var_hat > 0:
        vaf_nf = 100.0 * (1.0 - max(0.0, res_std**2 - noise**2) / var_hat)
    vaf_true = nrmse_true = None
    if force_true_N is not None:
        yt = np.asarray(force_true_N, dtype=float).ravel()
        if yt.shape == y.shape and np.all(np.isfinite(yt)) and np.var(yt) > 0:
            err = force - yt
            vaf_true = 100.0 * (1.0 - float(np.var(err)) / float(np.var(yt)))
            nrmse_true = 100.0 * float(np.sqrt(np.mean(err**2))) / float(np.std(yt))
    lags = range(1, WHITENESS_LAGS + 1)
    rho = _corr(res, res, lags)
    band = Z99 / math.sqrt(n)
    q = n * (n + 2) * float(np.sum(rho**2 / (n - np.array(lags))))
    p = float(scipy.stats.chi2.sf(q, WHITENESS_LAGS))
    xc = _corr(res, u, range(0, WHITENESS_LAGS + 1))
    return FitQuality(
        residual_std_N=res_std, noise_std_N=noise,
        residual_to_noise=res_std / noise if noise else None,
        vaf_pct=vaf, vaf_noise_free_pct=vaf_nf, vaf_true_pct=vaf_true,
        nrmse_true_pct=nrmse_true, whiteness_max_rho=float(np.max(np.abs(rho))),
        whiteness_band=band, whiteness_outside=int(np.sum(np.abs(rho) > band)),
        ljung_box_p=p, input_xcorr_max=float(np.max(np.abs(xc))),
        cost_N2=float(np.mean(res**2)))


# --------------------------------------------------------------------------- the proposal


def _fmt(x: float) -> str:
    """Shortest text that reads back as the same float (the proposal is exact)."""
    return repr(float(x))


def proposal_toml(result: IdentificationResult, cfg: Config,
                  context: dict[str, Any] | None = None, input_scale: float = 1.0) -> str:
    """A ``[published_model]`` TOML fragment holding the fitted model, fit quality as comments.

    When the configured model has eq 17's structure (two rotation blocks), the fitted model is
    re-realised with the configured B, so that the state coordinates (and the Bryson bounds of
    ``[design] state_bounds``) keep their meaning; A and C carry the fit.  The DC gain and the
    modes are those of ``result``.  ``context``: extra ``key = value`` comment lines.
    """
    model = result.model
    pm = cfg.published_model
    b_cfg = np.array(pm.B, dtype=float)
    a_cfg = np.array(pm.A, dtype=float)
    structured = a_cfg.shape == (ORDER, ORDER) and all(
        np.allclose(a_cfg[2 * j:2 * j + 2, 2 * j:2 * j + 2],
                    _block(complex(a_cfg[2 * j, 2 * j], a_cfg[2 * j, 2 * j + 1])))
        for j in range(2)) and np.allclose(a_cfg[:2, 2:], 0) and np.allclose(a_cfg[2:, :2], 0)
    if structured and all(np.hypot(*b_cfg[2 * j:2 * j + 2]) > 0 for j in range(2)):
        model = rerealise(model, b_cfg)
        basis = "B kept from the configuration (state coordinates unchanged)"
    else:
        basis = "B = [0, 1, 0, 1] (the configured model is not in eq 17's form)"
    if input_scale != 1.0:  # referred to the configured input map: the design model itself
        model = StateSpace(model.A, model.B, model.C * input_scale, model.dt)
        basis += f"; C scaled by {input_scale:.6f} (referred to the configured input map)"
    q = result.quality
    cfg_model = StateSpace(a_cfg, b_cfg.reshape(-1, 1), np.array(pm.C).reshape(1, -1),
                           1.0 / pm.sample_rate_Hz)

    def opt(x: float | None, fmt: str) -> str:
        return "-" if x is None or not math.isfinite(x) else format(x, fmt)

    lines = [
        "# gripperd identify: proposed [published_model] (in-situ OE fit, gripperd/identify.py)",
        f"# fitted DC gain {result.dc_gain_N_per_V * 1e6:.4f} +- "
        f"{result.dc_gain_std_N_per_V * 1e6:.4f} uN/V (configured model: "
        f"{cfg_model.dc_gain() * 1e6:.4f} uN/V)",
    ]
    cfg_modes = cfg_model.modes()
    for j, m in enumerate(result.modes):
        ref = (f" (configured: {cfg_modes[j][0]:.1f} Hz, zeta {cfg_modes[j][1]:.4f})"
               if j < len(cfg_modes) else "")
        lines.append(f"# mode {j + 1}: {m.frequency_Hz:.1f} +- {m.frequency_std_Hz:.1f} Hz, "
                     f"zeta {m.damping:.4f} +- {m.damping_std:.4f}{ref}")
    lines += [
        f"# fit: {result.samples} samples at {result.sample_rate_Hz:g} Hz, input range "
        f"{result.input_range_V:g} V; residual std {q.residual_std_N * 1e6:.4f} uN "
        f"(expected noise {opt(None if q.noise_std_N is None else q.noise_std_N * 1e6, '.4f')}"
        f" uN, ratio {opt(q.residual_to_noise, '.3f')})",
        f"# VAF {q.vaf_pct:.2f} % (noise-free part, estimated: "
        f"{opt(q.vaf_noise_free_pct, '.3f')} %); residual autocorrelation max "
        f"{q.whiteness_max_rho:.4f} (99 % band {q.whiteness_band:.4f}, "
        f"{q.whiteness_outside}/{WHITENESS_LAGS} lags outside, Ljung-Box p {q.ljung_box_p:.3g});"
        f" input cross-correlation max {q.input_xcorr_max:.4f}",
        f"# realisation: modal form of eq 17, {basis}",
    ]
    for key, value in (context or {}).items():
        lines.append(f"# {key} = {value}")
    for note in result.notes:
        lines.append(f"# NOTE: {note}")
    rows = ",\n     ".join("[" + ", ".join(_fmt(float(v)) for v in row) + "]" for row in model.A)
    lines += [
        "[published_model]",
        f"sample_rate_Hz = {_fmt(result.sample_rate_Hz)}",
        f"A = [{rows}]",
        "B = [" + ", ".join(_fmt(float(v)) for v in model.B.ravel()) + "]",
        "C = [" + ", ".join(_fmt(float(v)) for v in model.C.ravel()) + "]",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- the known chain


def known_chain(cfg: Config) -> tuple[tuple[np.ndarray, np.ndarray] | None, str]:
    """The dynamics the design model adds around the identified plant (``[design]``
    transport_delay_samples, amplifier_bandwidth_Hz, sensor_filter_Hz; gripperd/design.py's
    ``augmented_plant``) as one SISO filter (b, a) in q^-1 of unit DC gain, and its
    description; (None, "none") when the configuration adds nothing.

    Built as ``augmented_plant`` of a one-tick delay (A = 0, B = C = 1) from the input to the
    measurement row, advanced by that tick: SISO linear blocks in series commute, so filtering
    the input by it and fitting the sections on the result fits the plant the design
    augments."""
    from gripperd.design import augmented_plant

    unit = StateSpace(np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), 1.0 / cfg.loop.rate_Hz)
    plant, _, cm, notes = augmented_plant(cfg, unit)
    if not notes:
        return None, "none"
    num, den = scipy.signal.ss2tf(plant.A, plant.B, cm, np.zeros((1, 1)))
    num = np.real(np.atleast_2d(num)[0])
    b = num[1:]  # H(z) = q^-1 chain(z), proper: num[0] is 0; chain = H one tick ahead
    dc = float(np.sum(b) / np.sum(den))
    return (b / dc, np.asarray(den, dtype=float)), ", ".join(notes)


# --------------------------------------------------------------------------- the checks

MAX_LAGS_OUTSIDE = 3
"""Whiteness: at most 3 of the 25 lags outside the 99 % band (0.25 expected for white noise;
3 or more has a probability below 0.2 %)..."""
MIN_LJUNG_BOX_P = 1e-3
"""... and a Ljung-Box p-value of at least 0.001."""
MAX_RESIDUAL_TO_NOISE = 1.2
"""The residual's std at most 1.2 x the expected noise's."""
MAX_DAMPING = 0.5
"""A fitted mode damped more than this is not one of the lightly damped modes of eq 17."""
MAX_FREQUENCY_SE = 0.005
MAX_DAMPING_SE = 0.1
MAX_GAIN_SE = 0.005
"""Relative standard errors allowed: 0.5 % for each frequency and the DC gain, 10 % for each
damping ratio."""


def failed_checks(result: IdentificationResult) -> list[str]:
    """The fit's own quality checks that fail (empty: the fit is trustworthy): a residual that
    is not white, larger than the noise, or parameters the data do not pin down."""
    q = result.quality
    out = []
    if q.whiteness_outside > MAX_LAGS_OUTSIDE or q.ljung_box_p < MIN_LJUNG_BOX_P:
        out.append(f"the residual is not white ({q.whiteness_outside} of {WHITENESS_LAGS} lags "
                   f"outside the 99 % band, Ljung-Box p {q.ljung_box_p:.2g}): the model does not "
                   "explain the response")
    if q.residual_to_noise is not None and not q.residual_to_noise <= MAX_RESIDUAL_TO_NOISE:
        out.append(f"the residual is {q.residual_to_noise:.2f} x the expected noise (at most "
                   f"{MAX_RESIDUAL_TO_NOISE:g})")
    for j, m in enumerate(result.modes):
        if not m.damping < MAX_DAMPING:
            out.append(f"mode {j + 1} is not a resonance (damping ratio {m.damping:.3f}): the "
                       "data do not show two modes")
        if not m.frequency_std_Hz <= MAX_FREQUENCY_SE * m.frequency_Hz:
            out.append(f"mode {j + 1}'s frequency has a standard error of "
                       f"{100 * m.frequency_std_Hz / m.frequency_Hz:.2g} % (at most "
                       f"{100 * MAX_FREQUENCY_SE:g} %)")
        if not m.damping_std <= MAX_DAMPING_SE * m.damping:
            out.append(f"mode {j + 1}'s damping ratio has a standard error of "
                       f"{100 * m.damping_std / m.damping:.2g} % (at most "
                       f"{100 * MAX_DAMPING_SE:g} %)")
    g = abs(result.dc_gain_N_per_V)
    if not result.dc_gain_std_N_per_V <= MAX_GAIN_SE * g:
        out.append(f"the DC gain has a standard error of "
                   f"{100 * result.dc_gain_std_N_per_V / max(g, 1e-300):.2g} % (at most "
                   f"{100 * MAX_GAIN_SE:g} %)")
    return out
