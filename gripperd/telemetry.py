"""Telemetry samples: one row per tick, float64 columns, in preallocated blocks.

The loop writes each row into a preallocated flat list with two slice assignments (a tuple of the
scalars, then the state estimate: ~0.4 us, a quarter of per-element ``array('d')`` stores); a
finished block is packed once into float64 and handed to a sink as a numpy structured array with
the dtype below (little-endian float64 throughout, ``seq`` an exact integer in float64).
"""

from __future__ import annotations

from array import array
from collections.abc import Callable

import numpy as np

BASE_FIELDS = (
    ("seq", "sample number since start, one per executed tick (exact integer)"),
    ("t_s", "loop time of the tick, s (jumps where late ticks were skipped)"),
    ("state", "supervisor state code (IDLE=0 TARE=1 APPROACH=2 GRIP=3 RELEASE=4 ESTOP=5 FAULT=6)"),
    ("vout_V", "MS3110 output as sampled"),
    ("force_meas_N", "(Vout - tare) S_n"),
    ("force_est_N", "Kalman estimate C x + F0 (nan outside GRIP)"),
    ("force_ifm_N", "interferometer force: sensing tip stiffness x deflection (nan if absent)"),
    ("reference_N", "force reference"),
    ("voltage_cmd_V", "voltage commanded to the actuator"),
)


def field_names(n_states: int) -> tuple[str, ...]:
    return tuple(name for name, _ in BASE_FIELDS) + tuple(f"x{i}" for i in range(n_states))


def block_dtype(n_states: int) -> np.dtype:
    return np.dtype([(name, "<f8") for name in field_names(n_states)])


class TelemetryBuffer:
    """A preallocated block of ``rows`` samples; ``emit`` hands it over when full."""

    def __init__(self, rows: int, n_states: int, sink: Callable[[np.ndarray], None] | None):
        self.rows = rows
        self.width = len(field_names(n_states))
        self.dtype = block_dtype(n_states)
        self.buf: list[float] = [0.0] * (rows * self.width)
        self.fill = 0
        self.sink = sink
        self.blocks = 0

    def emit(self) -> None:
        """Hand the filled part over (a copy) and start a new block."""
        if self.fill and self.sink is not None:
            packed = array("d", self.buf[: self.fill * self.width])
            self.sink(np.frombuffer(packed, dtype=self.dtype))
        self.blocks += 1
        self.fill = 0
