"""The DAQ driver's per-sample and per-frame path: ``Core``, the base class of ``SerialDaq``, and
``AmpCore``, the base of ``AnalogHVAmp`` (drivers/hvamp.py).

What runs every tick (the next sample, its reading and lateness, the amplifier's write and the
output queue) and every DATA or OUTPUT frame (a DATA frame's bookkeeping, the OUTPUT frame's
bytes) is here, apart from the drivers' control flow (drivers/daq.py, drivers/hvamp.py), in two
implementations of the same code:

* ``drivers/_daqcore.c`` (the extension ``gripperd.drivers._daqcore``, built by
  ``pip install`` with the package): the OUTPUT frame is encoded by the firmware's own codec
  (firmware/src/proto.c), so host and device share one;
* ``PyCore`` and ``PyAmpCore`` below, line for line the same in Python: the reference, and the
  fallback where no C compiler built the extension.

``tests/test_daq_core.py`` runs the same exchanges through both and compares every tick's
index, reading and lateness, every counter and every byte written.  ``CORE`` says which ones
``Core`` and ``AmpCore`` are; ``GRIPPERD_DAQ_CORE=python`` in the environment selects Python.
The state both share with drivers/daq.py lives under the same attribute names (``_j``, ``_f0``,
``cur_id``, ``vout``, ...; in C as members of the object).
"""

from __future__ import annotations

import math
import os
from typing import Any

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.cobs import COBS_ERRORS, cobs_decode_fast, crc16_mcrf4xx_ok
from gripperd.drivers.daq_protocol import CODE_MAX, CODE_MIN
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.extension import load_extension

MAX_OUTPUTS_PER_FRAME = 200
DRIFT_ALLOWANCE = 1e-3
"""How fast (s/s) the arrival reference may rise: device and host clocks drift apart."""
_HALF, _FULL = 1 << 31, 1 << 32
# plain ints for the per-frame path (IntFlag operators are slow)
_ARMED, _TRIPPED = int(Flag.ARMED), int(Flag.WATCHDOG_TRIPPED)
_LATE, _CLAMPED, _OVERRUN = int(Flag.OUTPUT_LATE), int(Flag.OUTPUT_CLAMPED), int(Flag.TX_OVERRUN)
_ECHO = int(Flag.ECHO_VALID)
_T_DATA = int(dp.FrameType.DATA)
_unpack_data_full = dp.DATA_FULL.unpack_from
_DATA_MIN = dp.DATA_RAW_MIN
_CODES, _CODES_AT = dp.CODES, dp.DATA_CODES_AT
_pack_code, _OUT_AT, _output_frame_into = dp.PACK_CODE, dp.OUTPUT_CODES_AT, dp.output_frame_into


class PyCore:
    """The per-sample and per-frame path in Python (drivers/_daqcore.c is the same in C).

    The attributes it uses are set by ``SerialDaq`` (``_reset_stream``, ``__init__``)."""

    _j: int
    _fn: int
    _f0: int
    _ch: int
    _c0: tuple[int, ...]
    _codes: tuple[int, ...]
    _k_off: int | None
    _lo0: float
    _lsb0: float
    _scale: list[tuple[float, float]]
    _ref: float
    _blate: float
    _t_read: float
    _t_ref: float | None
    _rx_seq: int | None
    _expect_idx: int | None
    _in_frames: list[Any]
    _q_first: int
    _q_n: int
    _q_runs: list[tuple[int, int, bytes]]
    _obuf: bytearray
    cur_id: int
    vout: float
    period_s: float
    stats: Any
    decoder: dp.Decoder

    _fi: int
    _frames: list[Any]
    _last: int

    def _refill(self) -> None:  # pragma: no cover - SerialDaq's
        raise NotImplementedError

    def _device_state(self, seq: int, flags: int) -> None:  # pragma: no cover - SerialDaq's
        raise NotImplementedError

    # ------------------------------------------------------------------ the clock's side
    def next_sample(self) -> int:
        """Advance to the next sample (a refill when the frames are used up); returns the
        loop's tick index."""
        j = self._j + 1
        if j >= self._fn:
            self._next_frame()
            j = 0
        self._j = j
        cur = self._f0 + j
        self.cur_id = cur
        self.vout = self._lo0 + (self._c0[j] + 32768) * self._lsb0
        return cur + self._k_off  # type: ignore[operator]

    def _next_frame(self) -> None:
        """The next frame of the last refill, or a refill (blocking for the next block)."""
        fi = self._fi + 1
        if fi >= len(self._frames):
            self._refill()
            fi = 0
        self._fi = fi
        self._f0, self._fn, self._ch, self._codes, self._c0 = self._frames[fi]
        self._blate = (self._last - self._f0 - self._fn + 1) * self.period_s

    def lateness_s(self) -> float:
        """How late the current sample is handled: now minus the time it was due, i.e. the
        earliest observed arrival of its frame plus one period per sample before it in the
        frame (the host may process a block at the sample rate); 0 when early."""
        late = self._now() - (self._ref + (self._f0 + self._fn + self._j) * self.period_s)
        return late if late > 0.0 else 0.0

    def backlog_s(self) -> float:
        """Samples already received beyond the current sample's frame, times the period."""
        return self._blate

    def read_vout(self) -> float:
        """The current sample's channel 0 (the MS3110's Vout), volts at the ADC."""
        return self.vout

    def monitor_V(self) -> float:
        """The monitor channel (1) of the current sample, volts at the ADC (nan without one)."""
        ch = self._ch
        if ch < 2 or len(self._scale) < 2 or not self._codes:
            return math.nan
        lo1, lsb1 = self._scale[1]
        return lo1 + (self._codes[self._j * ch + 1] + 32768) * lsb1

    # ------------------------------------------------------------------ outputs
    def queue_output(self, code: int) -> None:
        """Queue an amplifier-input DAC code for the current sample (the last write in a tick
        wins); sent by ``flush`` as one OUTPUT frame per run of consecutive tags.  The code is
        packed straight into the frame buffer: no per-sample object.  A code outside int16 is
        refused (ValueError) and changes nothing queued, as anything not an int."""
        if type(code) is not int or not CODE_MIN <= code <= CODE_MAX:
            raise ValueError(f"DAC code {code!r} is not an int in {CODE_MIN}..{CODE_MAX}")
        tag = self.cur_id
        n = self._q_n
        if n:
            nxt = self._q_first + n
            if tag == nxt:
                if n < MAX_OUTPUTS_PER_FRAME:
                    _pack_code(self._obuf, _OUT_AT + 2 * n, code)
                    self._q_n = n + 1
                    return
            elif tag == nxt - 1:
                _pack_code(self._obuf, _OUT_AT + 2 * n - 2, code)
                return
            self._q_runs.append((self._q_first, n, bytes(self._obuf[_OUT_AT:_OUT_AT + 2 * n])))
        _pack_code(self._obuf, _OUT_AT, code)
        self._q_first = tag
        self._q_n = 1

    def _refill_steady(self) -> bool:
        """The C core does the refill's steady state in one call; here the refill's Python is
        the whole path (and the reference the C core's is compared with): nothing done."""
        return False

    def _output_frame(self, seq: int, first: int, n: int) -> bytes:
        """The wire bytes of the OUTPUT frame tagged ``first`` of the ``n`` codes queued in
        ``_obuf``."""
        return _output_frame_into(self._obuf, seq, first, n)

    # ------------------------------------------------------------------ a DATA frame
    def _take(self, data: bytes) -> bool:
        """A read that is exactly one whole, valid DATA frame (COBS, length, version, CRC) while
        the decoder holds no partial frame: counted as the decoder's and handed to
        ``_on_data``; True.  Anything else is left to the decoder (False): its counters judge
        it."""
        if type(data) is not bytes or len(data) < 2 or len(data) - 1 > dp.MAX_ENCODED \
                or data[-1] != 0 or data.find(0) != len(data) - 1:
            return False
        try:
            raw = cobs_decode_fast(data[:-1])
        except COBS_ERRORS:
            return False
        if len(raw) < _DATA_MIN or raw[0] != dp.VERSION or raw[1] != _T_DATA \
                or not crc16_mcrf4xx_ok(raw):
            return False
        dec = self.decoder
        if dec._buf or dec._discarding:
            return False
        dec.stats.frames += 1
        self._on_data(raw)
        return True

    def _on_data(self, raw: bytes) -> None:
        """A checked raw DATA frame (``Decoder.feed_raw``): header and head in one unpack, the
        codes in one more; the frame is queued as it is, converted sample by sample as the loop
        consumes it (``next_sample``)."""
        (_, _, seq, idx, n, flags, ch, _, tag, applied, _code) = _unpack_data_full(raw)
        st = self.stats
        # the device state, as _device_state (inlined: this runs once per block); a change of
        # the arming state goes to _device_state itself
        if (self.armed and flags & _TRIPPED) or (self._arm_confirmed and not flags & _ARMED):
            self._device_state(seq, flags)
        else:
            rx = self._rx_seq
            if rx is not None:
                gap = (seq - rx - 1) & 0xFFFF
                if gap:
                    st.seq_gaps += gap
            self._rx_seq = seq
            self.device_flags = flags
        k = n * ch
        if ch == 0 or len(raw) != _DATA_MIN + 2 * k:
            raise dp.ProtocolError(f"DATA of {n} samples x {ch} channels needs "
                                   f"{dp.DATA_HEAD.size + 2 * k} payload bytes, got "
                                   f"{len(raw) - _DATA_MIN + dp.DATA_HEAD.size}")
        exp = self._expect_idx
        if exp is None:
            first = idx
        else:
            first = exp + ((idx - exp + _HALF) % _FULL) - _HALF
            if not self._skip_backlog:
                if first > exp:
                    st.lost_samples += first - exp
                    st.lost_spans += 1
                elif first < exp:
                    st.out_of_order += 1
                    return
        self._expect_idx = first + n
        if n == 0:
            return
        codes = _CODES[k](raw, _CODES_AT)
        c0 = codes[0::ch] if ch > 1 else codes
        self._in_frames.append((first, n, ch, codes, c0))
        p = self.period_s
        obs = self._t_read - (first + n) * p
        ref = self._t_ref
        if ref is None or obs < ref + n * p * DRIFT_ALLOWANCE:
            self._t_ref = obs
        else:
            self._t_ref = ref + n * p * DRIFT_ALLOWANCE
            if obs - ref > n * p:
                st.late_arrival_frames += 1
        if CODE_MAX in c0 or CODE_MIN in c0:
            st.saturated_samples += c0.count(CODE_MAX) + c0.count(CODE_MIN)
        if flags & (_LATE | _CLAMPED | _OVERRUN):
            if flags & _LATE:
                st.late_output_frames += 1
            if flags & _CLAMPED:
                st.clamped_output_frames += 1
            if flags & _OVERRUN:
                st.tx_overrun_frames += 1
        if flags & _ECHO:
            tag = first + ((tag - first + _HALF) % _FULL) - _HALF
            d = first + ((applied - first + _HALF) % _FULL) - _HALF - tag
            if self._measuring:
                self._echoes.append((tag, d))
            elif self.delay_samples >= 0 and d != self.delay_samples:
                st.delay_mismatch_frames += 1


class PyAmpCore:
    """The analog amplifier's per-sample write in Python (drivers/_daqcore.c ``AmpCore`` is the
    same in C): the base of ``drivers.hvamp.AnalogHVAmp``, whose ``__init__`` sets the
    attributes."""

    _daq: Any
    max_voltage_V: float
    _slew: float
    _code_per_V: float
    _code_off: float
    _top: int
    _last: float
    _prev: float
    _tick: int
    clamped: int
    slewed: int

    def write_voltage(self, volts: float) -> None:
        """Command the actuator voltage for the interval that starts at the current sample:
        clamped to [0, max_voltage_V] (NaN -> 0), slew-limited per sample, quantised to the
        DAC code and queued on the DAQ."""
        daq = self._daq
        if not daq.armed:
            self._last = self._prev = 0.0
            daq.queue_output(daq.zero_code)
            return
        if volts > 0.0:  # NaN fails this
            if volts > self.max_voltage_V:
                volts = self.max_voltage_V
                self.clamped += 1
        else:
            volts = 0.0
        t = daq.cur_id
        if t != self._tick:
            self._tick = t
            self._prev = self._last
        prev, s = self._prev, self._slew
        if volts > prev + s:
            volts = prev + s
            self.slewed += 1
        elif volts < prev - s:
            volts = prev - s
            self.slewed += 1
        self._last = volts
        code = int(volts * self._code_per_V + self._code_off) + CODE_MIN
        daq.queue_output(code if code < self._top else self._top)


def _c_core() -> tuple[type, type] | None:
    """The C cores, when they are built and agree with the protocol's layout
    (``GRIPPERD_DAQ_CORE_LIB``: the extension from that file instead, e.g. a sanitizer build)."""
    _daqcore = load_extension("gripperd.drivers._daqcore", "GRIPPERD_DAQ_CORE_LIB")
    if _daqcore is None:
        return None
    layout = (_daqcore.OUTPUT_CODES_AT, _daqcore.DATA_CODES_AT, _daqcore.MAX_FRAME,
              _daqcore.MAX_OUTPUTS_PER_FRAME)
    if layout != (dp.OUTPUT_CODES_AT, dp.DATA_CODES_AT, dp.MAX_FRAME, MAX_OUTPUTS_PER_FRAME):
        raise ImportError(f"gripperd.drivers._daqcore was built for another protocol layout "
                          f"{layout}: rebuild it (pip install -e .)")
    return _daqcore.Core, _daqcore.AmpCore


CCore, CAmpCore = _c_core() or (None, None)
"""The C cores (drivers/_daqcore.c), or None when they are not built."""
CORE = "python" if CCore is None or os.environ.get("GRIPPERD_DAQ_CORE") == "python" else "c"
"""Which implementation ``Core`` and ``AmpCore`` are: "c" or "python"."""
Core: type = PyCore if CORE == "python" else CCore  # type: ignore[assignment]
AmpCore: type = PyAmpCore if CORE == "python" else CAmpCore  # type: ignore[assignment]
