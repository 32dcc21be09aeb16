"""The telemetry row (gripperd/telemetry.py): the generated packer writes what one struct call
with the state sliced out of the compensator's list writes, at every row's offset."""

import math
import struct

import numpy as np
import pytest

from gripperd.telemetry import TelemetryBuffer, block_dtype, field_names


@pytest.mark.parametrize("n", [0, 1, 5, 9])
def test_the_row_packer_is_the_struct_call_with_the_state_sliced(n: int) -> None:
    got: list[np.ndarray] = []
    tel = TelemetryBuffer(4, n, got.append)
    row = struct.Struct(f"<{len(field_names(n))}d")
    assert tel.offsets == [i * row.size for i in range(4)]
    s = [float(i) + 0.25 for i in range(n + 3)]  # the compensator's list: longer than the state
    expect = bytearray(row.size * 4)
    for i in range(4):
        head = (1e6 + i, 0.05 * i, 3.0, 1.2, 2e-6, math.nan, -1.0, 4e-6, 61.5)
        tel.pack(tel.buf, tel.offsets[i], *head, s)
        row.pack_into(expect, i * row.size, *head, *s[:n])
        s[0 if n else 2] += 1.0
    assert tel.buf == expect
    tel.fill = 4
    tel.emit()
    block = got[0]
    assert block.dtype == block_dtype(n) and list(block["seq"]) == [1e6, 1e6 + 1, 1e6 + 2, 1e6 + 3]
    if n:
        assert block["x0"][0] == 0.25 and block["x0"][3] == 3.25
