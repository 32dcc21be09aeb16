"""Configuration: frozen pydantic models loaded from TOML, SI units in every field name.

A file may start with ``extends = "other.toml"`` (relative to itself): the other file is loaded
first and this one's tables are merged over it, key by key.  Every error names the file and the
dotted path of the field.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from gripperd.drivers.hwconfig import HardwareParams

ENV_CONFIG = "GRIPPERD_CONFIG"
"""Environment variable naming the configuration file used when no ``--config`` is given."""


def _config_dir() -> Path:
    """config/ of a source checkout, else the copy installed with the package (package data
    ``gripperd/configs``), else the service's /etc/gripperd."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "config", here / "configs"):
        if (candidate / "sim.toml").exists():
            return candidate
    return Path("/etc/gripperd")


CONFIG_DIR = _config_dir()
DEFAULT_CONFIG = CONFIG_DIR / "sim.toml"


def default_config() -> Path:
    """The configuration file used when none is named: ``$GRIPPERD_CONFIG``, else sim.toml."""
    env = os.environ.get(ENV_CONFIG)
    return Path(env) if env else DEFAULT_CONFIG


Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class ConfigError(Exception):
    """A configuration file is missing, unreadable or invalid; the message says where."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ActuatorParams(_Frozen):
    """Comb-drive actuator, its clamped-clamped suspension and the actuated arm (Table I, §III)."""

    finger_count: Annotated[int, Field(gt=0)]
    permittivity_F_per_m: Positive
    finger_thickness_m: Positive
    finger_gap_m: Positive
    youngs_modulus_Pa: Positive
    suspension_inertia_m4: Positive
    suspension_half_length_m: Positive
    suspension_thickness_m: Positive
    arm_length_m: Positive
    force_point_m: Positive
    arm_inertia_m4: Positive
    density_kg_per_m3: Positive
    flexure_inertia_m4: Positive
    flexure_length_m: Positive
    u_of_v: Literal["solve", "polynomial"] = "solve"
    polynomial_u: tuple[Finite, ...] = Field(min_length=2)
    # M_a and sigma_a are not published (docs/model.md, "Inconsistency 3"): these
    # are documented assumptions.
    mass_kg: Positive
    damping_N_s_per_m: Positive

    @model_validator(mode="after")
    def _geometry(self) -> ActuatorParams:
        if not self.force_point_m < self.arm_length_m:
            raise ValueError("force_point_m (x_ea) must lie on the arm: x_ea < arm_length_m")
        return self


class SensingParams(_Frozen):
    """Sensing arm, its suspension and the MS3110 readout sensitivity (§IV.B, eq 18)."""

    suspension_point_m: Positive
    suspension_width_m: Positive
    suspension_thickness_m: Positive
    suspension_half_length_m: Positive
    mass_kg: Positive
    damping_N_s_per_m: Positive
    measured_tip_stiffness_N_per_m: Positive
    sensitivity_N_per_V: Positive
    # where S_n comes from: "calibrated <date>: ..." once `gripperctl calibrate` has measured
    # it on this gripper (docs/calibration.md); anything else is named by sensor_warnings
    sensitivity_source: str = ""


class BallParams(_Frozen):
    """The gripped object: a glass ball, modelled as a spring (eq 15)."""

    diameter_m: Positive
    stiffness_N_per_m: Positive


class PublishedModel(_Frozen):
    """The paper's discrete coupled model, eq 17 (modal canonical form)."""

    sample_rate_Hz: Positive
    A: tuple[tuple[Finite, ...], ...]
    B: tuple[Finite, ...]
    C: tuple[Finite, ...]

    @model_validator(mode="after")
    def _shapes(self) -> PublishedModel:
        n = len(self.A)
        if n == 0 or any(len(row) != n for row in self.A):
            raise ValueError("A must be a non-empty square matrix")
        if len(self.B) != n or len(self.C) != n:
            raise ValueError(f"B and C must have {n} elements, like A's rows")
        return self


class NoiseParams(_Frozen):
    """Measured noise figures (§V.B) and the worst-case profile."""

    measurement_variance_V2: NonNegative
    input_variance_V2: NonNegative
    worst_case_peak_to_peak_N: Positive
    # Ratio of the paper's static peak-to-peak figure to its rms: 2.35 uN / sqrt(6.33e-5)*50 uN/V.
    peak_to_peak_per_rms: Positive


class DesignParams(_Frozen):
    """Controller design choices (§V, §VI)."""

    model: Literal["published", "physical"] = "published"
    operating_voltage_V: Positive
    state_bounds: tuple[Positive, ...]
    voltage_bound_V: Positive
    weighting: Literal["paper", "bryson"] = "paper"
    kalman: Literal["dare", "paper"] = "dare"
    paper_kalman_gain: tuple[Finite, ...]
    transport_delay_samples: Annotated[int, Field(ge=0, le=8)] = 0
    # How the model input u becomes a voltage (gripperd/actuation.py): "static" inverts the
    # nonlinear static contact model, "quadratic" only eq 1, "none" is V = V0 + u (the paper's).
    input_linearisation: Literal["static", "quadratic", "none"] = "static"
    # "disturbance_observer": the estimator also estimates a constant input disturbance and the
    # control law cancels it (offset-free, beyond the paper); "none": the paper's LQG
    offset_free: Literal["none", "disturbance_observer"] = "none"
    # d is modelled as a random walk.  After each reference change the estimator learns it fast
    # (variance per sample disturbance_acquire_variance_V2 while the reference moves and for
    # disturbance_acquire_s more), then each following stage lasts twice as long with the
    # variance divided by disturbance_stage_ratio; disturbance_learn_s after the move it keeps
    # disturbance_variance_V2 for good (the long memory of the hold)
    disturbance_variance_V2: Positive = 1e-10
    disturbance_acquire_variance_V2: Positive = 0.01
    disturbance_acquire_s: Positive = 1e-3
    disturbance_stage_ratio: Annotated[float, Field(gt=1.0, le=1e3)] = 8.0
    disturbance_learn_s: Positive = 0.06
    # "gain": d is read as an error of the plant's gain, d = theta u, so when the input moves d
    # moves with it (the plant sees u (1 + theta); see docs/model.md); "additive": d is a
    # constant input offset, changed only by the filter
    disturbance_model: Literal["gain", "additive"] = "gain"
    # true: TARE measures the readout noise and the Kalman gain of the nearest precomputed
    # measurement variance (0.25x to 32x the configured one) is used; false: the configured one
    noise_adaptive: bool = False
    # "contact": approach until the ball is felt, and grip at that voltage with the input map of
    # the nonlinear model for that operating point (gain scheduling); "none": grip at V_in0
    schedule: Literal["none", "contact"] = "none"
    schedule_range_V: tuple[Positive, Positive] = (20.0, 130.0)  # maps every 1 V in between
    # What the design model knows beyond eq 17 (gripperd/design.py, augmented states): the
    # MS3110 output low-pass on the measurement (0: none), and the amplifier's bandwidth on the
    # input (first order; 0: infinite).  transport_delay_samples above is the third.
    sensor_filter_Hz: NonNegative = 0.0
    sensor_filter_poles: Literal[1, 2] = 2
    sensor_filter_q: Positive = 0.7071  # 2 poles: quality factor (0.7071 = Butterworth)
    amplifier_bandwidth_Hz: NonNegative = 0.0
    # the Kalman gains are computed for this many times the input-noise variance (a robustness
    # margin against the plant's modes differing from the model's; 1: the paper's covariances)
    process_noise_factor: Annotated[float, Field(ge=1.0, le=1e3)] = 1.0


class LimitParams(_Frozen):
    """Hard limits, checked at load and enforced by the safety chain."""

    voltage_max_V: Annotated[float, Field(gt=0.0, le=200.0, allow_inf_nan=False)]
    slew_V_per_s: Positive
    force_max_N: Annotated[float, Field(gt=0.0, le=120e-6, allow_inf_nan=False)]
    approach_slew_V_per_s: Positive
    force_ramp_N_per_s: NonNegative  # 0: the reference steps (the paper's experiment)
    # the shape of a reference change at force_ramp_N_per_s: "linear" ramps at that rate;
    # "smooth" moves along the minimum-jerk curve over the same time (no corner at either end,
    # so a model gain error shows as a lag or lead during the move instead of an overshoot)
    force_profile: Literal["linear", "smooth"] = "linear"
    contact_threshold_N: Positive = 1e-6  # scheduled approach: the ball is felt (filtered)
    detect_slew_V_per_s: Positive = 500.0  # scheduled approach: slower, so the touch is gentle


class ReadoutParams(_Frozen):
    """The DAQ channel that samples the MS3110 output."""

    adc_min_V: Finite
    adc_max_V: Finite
    adc_bits: Annotated[int, Field(ge=8, le=24)]
    saturation_margin_V: NonNegative
    offset_V: Finite

    @model_validator(mode="after")
    def _range(self) -> ReadoutParams:
        if not self.adc_min_V < self.offset_V < self.adc_max_V:
            raise ValueError("need adc_min_V < offset_V < adc_max_V")
        return self


class AmplifierParams(_Frozen):
    """High-voltage amplifier path: DAQ output times a fixed gain."""

    gain_V_per_V: Positive
    input_max_V: Positive
    slew_V_per_s: Positive


class TruthParams(_Frozen):
    """The truth plant (drivers/truth.py), one draw of it: what a real FT-G100 bench has that
    the design model does not.  Every value and its source: docs/model.md, "The truth plant"."""

    # mechanics: each arm's own mode (the actuated arm free at the contact voltage, the sensing
    # arm free), coupled through the ball; nominal: eq 17's two modes
    actuation_mode_Hz: Positive = 1775.5
    actuation_damping_ratio: Positive = 0.0324
    sensing_mode_Hz: Positive = 1807.7
    sensing_damping_ratio: Positive = 0.0174
    sensing_stiffness_N_per_m: Positive = 6.48  # the sensing arm's true tip stiffness
    # sensing chain: MS3110 output low-pass (0 Hz or 0 poles: none), sensitivity error
    # (true S = S_n (1 + e)); the offset drift is sim.sensor_offset_drift_N_per_s
    sensor_filter_Hz: NonNegative = 4000.0
    sensor_filter_poles: Literal[0, 1, 2] = 2
    sensor_filter_q: Positive = 0.7071
    sensitivity_error: Annotated[float, Field(gt=-0.5, lt=0.5)] = 0.0
    # actuation chain: first-order amplifier bandwidth (0: infinite; the slew limit is
    # amplifier.slew_V_per_s), the DAQ's transport delay
    amplifier_bandwidth_Hz: NonNegative = 10000.0
    transport_delay_samples: Annotated[int, Field(ge=0, le=8)] = 2
    # noise beyond the white of [noise]: 1/f (corner: where its PSD equals the white one) and
    # mains with harmonics (amplitudes of 1x, 2x, 3x ... mains_Hz)
    mains_Hz: Positive = 50.0
    measurement_mains_V: tuple[NonNegative, ...] = (4e-4, 2e-4, 1.3e-4)
    input_mains_V: tuple[NonNegative, ...] = (5e-3, 2.5e-3, 1.7e-3)
    measurement_flicker_corner_Hz: NonNegative = 1.0
    input_flicker_corner_Hz: NonNegative = 1.0


class MonteCarloParams(_Frozen):
    """The ranges ``gripperd simulate montecarlo`` draws truth plants from (uniform; factor
    ranges log-uniform).  Sources: docs/model.md, "Monte Carlo"."""

    mode_frequency_spread: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.123
    damping_factor_range: tuple[Positive, Positive] = (0.5, 2.0)
    gain_spread: Annotated[float, Field(ge=0.0, lt=1.0)] = 0.2
    ball_stiffness_factor_range: tuple[Positive, Positive] = (0.5, 2.0)
    sensing_stiffness_range_N_per_m: tuple[Positive, Positive] = (6.44, 6.52)
    sensitivity_error_spread: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.05
    offset_drift_spread_N_per_s: NonNegative = 1e-7
    contact_voltage_range_V: tuple[Positive, Positive] = (58.0, 60.0)


class SimParams(_Frozen):
    """The simulated rig: the plant may differ from the design model (mismatch studies).

    ``plant``: ``"design"`` is the design model itself (eq 17 in contact, drivers/sim.py), which
    reproduces the paper's figures; ``"truth"`` the truth plant of drivers/truth.py."""

    plant: Literal["design", "truth"] = "design"
    truth: TruthParams = TruthParams()
    montecarlo: MonteCarloParams = MonteCarloParams()
    seed: int = 0
    noise_profile: Literal["paper", "worst_case", "none"] = "paper"
    contact_voltage_V: Positive
    ball_diameter_m: Positive | None = None
    gain_factor: Positive = 1.0
    ball_stiffness_factor: Positive = 1.0
    sensor_offset_drift_N_per_s: Finite = 0.0
    interferometer_noise_m: NonNegative
    approach_mode: Literal["nonlinear", "linear"] = "nonlinear"


class LoopParams(_Frozen):
    """The fixed-rate loop."""

    rate_Hz: Positive
    clock: Literal["sim", "host", "device"] = "sim"
    tare_s: Positive
    settle_s: Positive  # hold at V_in0 after the approach, averaging the contact force F0
    late_ticks_fault: Annotated[int, Field(gt=0)]  # this many consecutive late ticks -> FAULT
    spin_margin_s: Annotated[float, Field(ge=0.0, le=0.01)] = 15e-6  # host clock: sleep, then spin
    shutdown_timeout_s: Annotated[float, Field(gt=0.0, le=30.0)] = 2.0  # SIGTERM ramp-down limit
    telemetry_block: Annotated[int, Field(gt=0, le=65536)] = 200


class RtParams(_Frozen):
    """Real-time hardening of the loop thread (gripperd/rt.py); each step is reported."""

    enabled: bool = True
    priority: Annotated[int, Field(ge=1, le=90)] = 80  # the unit allows LimitRTPRIO=90
    cpu: Annotated[int, Field(ge=0)] | None = None
    lock_memory: bool = True
    dma_latency: bool = True
    # libzmq's I/O threads (requests, replies, telemetry): SCHED_FIFO at this priority, below
    # the loop's, on the CPUs other than rt.cpu; None: the normal policy (gripperd/rt.py)
    io_priority: Annotated[int, Field(ge=1, le=89)] | None = 10

    @model_validator(mode="after")
    def _io_below_loop(self) -> RtParams:
        if self.io_priority is not None and self.io_priority >= self.priority:
            raise ValueError(f"rt.io_priority ({self.io_priority}) must be below rt.priority "
                             f"({self.priority}): the loop preempts libzmq's threads")
        return self


class ApiParams(_Frozen):
    """The ZeroMQ interface (docs/protocol.md)."""

    command_endpoint: str | None = None  # None: ipc:// in the runtime directory
    telemetry_endpoint: str | None = None
    status_rate_Hz: Annotated[float, Field(ge=5.0, le=100.0)] = 10.0
    poll_every_ticks: Annotated[int, Field(ge=1, le=200)] = 10
    max_commands_per_poll: Annotated[int, Field(ge=1, le=100)] = 4
    telemetry_hwm: Annotated[int, Field(ge=10)] = 2000
    ipc_mode: Annotated[int, Field(ge=0, le=0o777)] = 0o660
    # what clients may cost the loop (docs/protocol.md, "Limits"): the time the loop spends on
    # requests at one chunk boundary (more wait for the next, answered in order), the largest
    # message the command socket accepts at all (ZMQ_MAXMSGSIZE: a bigger one drops its peer),
    # each client's rate (per ROUTER identity: token bucket of client_burst requests refilled
    # at client_rate_Hz; beyond it 'rate_limited')
    command_budget_s: Annotated[float, Field(gt=0.0, le=0.01)] = 25e-6
    max_message_bytes: Annotated[int, Field(ge=4096, le=1 << 20)] = 65536
    client_rate_Hz: Annotated[float, Field(gt=0.0, le=10000.0)] = 200.0
    client_burst: Annotated[int, Field(ge=1, le=10000)] = 50
    # a client over its rate for command_abuse_s on end latches FAULT COMMAND_ABUSE (0 V) when
    # command_abuse_fault is true; otherwise it is only refused and shown as an alarm
    command_abuse_fault: bool = False
    command_abuse_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0
    # `stats reset=true` wipes the loop-health record: refused unless this is true
    allow_stats_reset: bool = False
    # the DAQ link-health alarm: lost samples (frames lost or corrupted) above this fraction of
    # the samples of the last second
    link_loss_alarm: Annotated[float, Field(gt=0.0, le=1.0)] = 0.01
    # CURVE for tcp endpoints (required off loopback): the server's .key_secret file and the
    # directory of the authorised clients' public .key files (`gripperd keygen`)
    curve_secret_key_file: str | None = None
    curve_clients_dir: str | None = None

    @field_validator("ipc_mode")
    @classmethod
    def _not_world_writable(cls, v: int) -> int:
        if v & 0o002:
            raise ValueError(f"ipc_mode {v:#o} lets any local user connect to the sockets: "
                             "drop the world-write bit (e.g. 0o660)")
        return v

    @field_validator("command_endpoint", "telemetry_endpoint")
    @classmethod
    def _endpoint(cls, v: str | None) -> str | None:
        if v is None:
            return v
        if not v.startswith(("ipc://", "tcp://")):
            raise ValueError("endpoint must be ipc://PATH or tcp://HOST:PORT")
        return v


class Config(_Frozen):
    """The whole configuration of one rig."""

    actuator: ActuatorParams
    sensing: SensingParams
    ball: BallParams
    published_model: PublishedModel
    noise: NoiseParams
    design: DesignParams
    limits: LimitParams
    readout: ReadoutParams
    amplifier: AmplifierParams
    sim: SimParams
    loop: LoopParams
    api: ApiParams = ApiParams()
    rt: RtParams = RtParams()
    hardware: HardwareParams | None = None
    source_text: str = Field(default="", exclude=True, repr=False)

    @model_validator(mode="after")
    def _consistency(self) -> Config:
        n = len(self.published_model.A)
        if len(self.design.state_bounds) != n:
            raise ValueError(f"design.state_bounds needs {n} values, one per model state")
        if len(self.design.paper_kalman_gain) != n:
            raise ValueError(f"design.paper_kalman_gain needs {n} values")
        if not math.isclose(self.loop.rate_Hz, self.published_model.sample_rate_Hz):
            raise ValueError("loop.rate_Hz must equal published_model.sample_rate_Hz")
        amp_max = self.amplifier.gain_V_per_V * self.amplifier.input_max_V
        if self.limits.voltage_max_V > amp_max:
            raise ValueError(
                f"limits.voltage_max_V {self.limits.voltage_max_V} exceeds what the amplifier "
                f"can give ({amp_max} V)"
            )
        if self.design.operating_voltage_V >= self.limits.voltage_max_V:
            raise ValueError("design.operating_voltage_V must be below limits.voltage_max_V")
        return self


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into ``base`` key by key (tables recursively): how ``extends`` works."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def _read_toml(path: Path, chain: tuple[Path, ...] = ()) -> tuple[dict[str, Any], str]:
    path = path.resolve()
    if path in chain:
        raise ConfigError(f"{path}: 'extends' loops back to itself")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read configuration ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}: "
                          f"{exc.object[exc.start:exc.start + 1]!r})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: invalid TOML: arrays or tables nested too deeply") from None
    parent = data.pop("extends", None)
    if parent is None:
        return data, text
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: 'extends' must be a file name")
    base, base_text = _read_toml(path.parent / parent, (*chain, path))
    return merge_tables(base, data), f"{base_text}\n# ---- {path.name}\n{text}"


def load_config(path: str | Path | None = None) -> Config:
    """Load and validate a configuration file; raises ConfigError naming file and field."""
    path = Path(path) if path is not None else default_config()
    try:
        data, text = _read_toml(path)
        return Config.model_validate({**data, "source_text": text})
    except RecursionError:  # tables nested thousands deep (merged or validated recursively)
        raise ConfigError(f"{path}: tables or arrays nested too deeply") from None
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err["loc"]) or "(top level)"
            lines.append(f"{path}: field '{where}': {err['msg']}")
        raise ConfigError("\n".join(lines)) from None


CALIBRATED = "calibrated"
"""A sensor value's ``source`` that starts with this word was measured on this gripper (what
``gripperctl calibrate`` writes); any other source is a placeholder or someone else's number."""


def _calibrated(source: str) -> bool:
    return source.strip().lower().startswith(CALIBRATED)


def sensor_warnings(cfg: Config) -> list[str]:
    """The sensor values still placeholders or not calibrated for this gripper, one line each
    naming the field (the daemon logs them at start and lists them in its status).

    Checked where a sensor stands behind the numbers that may differ from them: a rig with
    ``[hardware]``, or the simulated truth plant with a sensitivity error (its simulated sensor
    is off by ``sim.truth.sensitivity_error``); otherwise the simulated sensor is the
    configuration itself."""
    off = cfg.sim.plant == "truth" and cfg.sim.truth.sensitivity_error != 0.0
    if cfg.hardware is None and not off:
        return []
    s = cfg.sensing
    fields = ["sensing.sensitivity_N_per_V"] if not _calibrated(s.sensitivity_source) else []
    sources = [s.sensitivity_source] if fields else []
    out: list[str] = []
    if cfg.hardware is not None:
        ms = cfg.hardware.ms3110
        if "placeholder" in ms.config.source.lower():
            out.append(f"hardware.ms3110.config is a placeholder (source {ms.config.source!r}): "
                       "record how the bench's MS3110 was programmed")
        if not _calibrated(ms.calibration.source):
            fields.append("hardware.ms3110.calibration.sensitivity_N_per_V")
            sources.append(ms.calibration.source)
    if fields:
        said = "; ".join(repr(x) if x else "none given" for x in dict.fromkeys(sources))
        out.insert(0, f"{' and '.join(fields)} = {s.sensitivity_N_per_V:g} N/V is not "
                   f"calibrated for this gripper (source: {said}): every force is off by its "
                   "error; run `gripperctl calibrate` (docs/calibration.md)")
    return out
