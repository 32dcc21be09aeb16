"""Telemetry samples: one row per tick, float64 columns, in preallocated blocks.

The loop packs each row straight into a preallocated bytearray with one precompiled
``struct.pack_into`` (~0.9 us, no per-block packing: turning a 2600-float list into float64 at
the end of a block costs 25-75 us, enough to make that tick miss its deadline); a finished
block is handed to a sink as a numpy structured array with the dtype below (little-endian
float64 throughout, ``seq`` an exact integer in float64).
"""

from __future__ import annotations

import struct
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


def row_packer(pack_into: Callable[..., None], n_states: int) -> Callable[..., None]:
    """``pack(buf, offset, seq, t, state, vout, f_meas, f_est, f_ifm, reference, v, s)``: one
    row packed with ``pack_into``, the state read as ``s[0] .. s[n_states - 1]`` from the list
    ``s`` itself (generated once: no slice of ``s`` and no argument tuple a tick, each an
    allocation)."""
    state = "".join(f", s[{i}]" for i in range(n_states))
    src = (f"def pack(buf, off, seq, t, st, vout, fm, fe, fi, ref, v, s):\n"
           f"    pack_into(buf, off, seq, t, st, vout, fm, fe, fi, ref, v{state})\n")
    ns: dict[str, object] = {"pack_into": pack_into}
    exec(compile(src, f"<telemetry row of {n_states} states>", "exec"), ns)  # noqa: S102
    return ns["pack"]  # type: ignore[return-value]


def block_dtype(n_states: int) -> np.dtype:
    return np.dtype([(name, "<f8") for name in field_names(n_states)])


class TelemetryBuffer:
    """A preallocated block of ``rows`` samples; ``emit`` hands it over when full."""

    def __init__(self, rows: int, n_states: int, sink: Callable[[np.ndarray], None] | None):
        self.rows = rows
        self.width = len(field_names(n_states))
        self.dtype = block_dtype(n_states)
        self.row = struct.Struct(f"<{self.width}d")
        self.buf = bytearray(self.row.size * rows)
        self.offsets = [i * self.row.size for i in range(rows)]  # of each row in buf
        self.pack = row_packer(self.row.pack_into, n_states)
        self.fill = 0
        self.sink = sink

    def emit(self) -> None:
        """Hand the filled part over (a copy) and start a new block."""
        if self.fill and self.sink is not None:
            self.sink(np.frombuffer(bytes(self.buf[: self.fill * self.row.size]),
                                    dtype=self.dtype))
        self.fill = 0
