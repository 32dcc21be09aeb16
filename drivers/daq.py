"""The bench DAQ over USB serial (pyserial): the loop's clock, its force readout, its HV output.

A USB-serial DAQ cannot give a per-sample round trip inside 50 us, so (docs/devices.md, "DAQ
(USB serial)"):

* the DAQ streams hardware-timed samples in DATA frames of a few samples and **paces the loop**:
  ``DeviceClock.wait`` returns when sample k has arrived, reading a whole block (one ``read`` of
  everything waiting, never a syscall per sample) when its buffer is empty;
* every output the loop writes is tagged with the sample index it answers; the firmware applies
  it a fixed number of samples later and echoes, in each DATA frame, the tag of the last output
  it applied and the sample at which it did.  ``SerialDaq.measure_delay`` reads that echo at
  start: **transport delay** d = applied index - tag, in samples (0 = the ideal lockstep: the
  output written at tick k drives [k, k+1)).  The design must model exactly d delay states;
* the firmware owns a **watchdog**: no host frame for ``watchdog_ms`` -> amplifier input 0 V,
  HV disarmed, STATUS frame.  The host writes one OUTPUT frame per block (all the block's
  outputs) before it blocks for the next one, and heartbeats when it has nothing else to send.

Lost samples are gaps in the free-running sample counter (``first_idx`` of DATA frames); the
clock's index jumps over them (like a skipped host-clock tick).  ``lateness_s`` is how late the
current sample is handled: now minus its due time, the earliest observed arrival of its frame
(a leaky minimum of arrival time - sample index x period, so clock drift is followed) plus one
period per sample before it in the frame.  0 while the host keeps up; a stall, a USB hiccup or
a backlog in the OS buffer all show as lateness.  A tick is late past the playout slack
(``DeviceClock.late_after_s``: the delay less the block in flight), where its output would
miss its slot at the device.  No sample for ``stall_timeout_s`` raises
``DriverError``.  (Against the emulator's host-paced lockstep mode, flagged in its ID frame, the
clock reports ``lockstep`` and only the backlog.)  A disconnect (``SerialException``/EIO) raises
``DriverError`` with HV forced off on the host side (the firmware disarms by its watchdog); the
following ``wait`` calls reconnect with exponential backoff, re-identify, re-configure, re-send
the limits, restart the stream and re-measure the delay (a different delay is fatal: the design
no longer matches).  Everything runs in the caller's thread: no reader thread.

What runs per sample and per frame (``next_sample``, ``lateness_s``, ``queue_output``, a DATA
frame's bookkeeping, the OUTPUT frame's bytes) is the core's, drivers/daq_core.py: C where the
extension is built (``SerialDaq``), the same in Python (``PySerialDaq``, the reference).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import serial

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq_core import Core, PyCore
from gripperd.drivers.daq_protocol import CODE_MAX, CODE_MIN, CODE_SPAN, NO_INDEX, Opcode
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.daq_protocol import FrameType as T
from gripperd.drivers.hal import DriverError
from gripperd.drivers.hwconfig import DaqParams

SerialFactory = Callable[..., Any]
POLL_S = 0.005
"""Longest single blocking read; the stall deadline and heartbeats are checked between reads."""
WAIT_SLICE_S = 0.005
"""While no sample arrives, ``wait_hook`` is called this often (the stall deadline still
holds)."""
WRITE_TIMEOUT_S = 0.2
RECONNECT_POLL_S = 0.01
"""While disconnected, ``wait`` sleeps at most this long before raising again."""
CATCH_UP_MAX_S = 0.5  # the longest the first refill drains a backlog (``_catch_up``)
_HALF, _FULL = 1 << 31, 1 << 32
# plain ints for the per-frame path (IntFlag/IntEnum operators are slow)
_ARMED, _TRIPPED, _FAULT = int(Flag.ARMED), int(Flag.WATCHDOG_TRIPPED), int(Flag.FAULT)
_T_DATA, _T_ACK, _T_STATUS, _T_ID, _T_HB = (int(T.DATA), int(T.ACK), int(T.STATUS), int(T.ID),
                                            int(T.HEARTBEAT))


_Block = tuple[int, int, int, Any, Any]
"""A received DATA frame: first index, samples, channels, and its codes as the core keeps them."""
_DATA_MIN = dp.DATA_RAW_MIN


def _port_fd_of(ser: Any) -> int:
    """The file descriptor of ``ser`` when it is pyserial's POSIX port with pyserial's own read,
    write and in_waiting (so that reading and writing the descriptor is what those would do);
    -1 otherwise."""
    try:
        from serial.serialposix import Serial as PosixSerial
    except ImportError:  # not a POSIX system
        return -1
    cls = type(ser)
    same = all(getattr(cls, name, None) is getattr(PosixSerial, name)
               for name in ("read", "write", "in_waiting"))
    fd = getattr(ser, "fd", None)
    return fd if same and isinstance(fd, int) and fd >= 0 else -1


def _unwrap(idx32: int, ref: int) -> int:
    """The full sample index nearest ``ref`` whose low 32 bits are ``idx32``."""
    return ref + ((idx32 - ref + _HALF) % _FULL) - _HALF


@dataclass
class DaqStats:
    """Link counters (cumulative over reconnects); ``as_dict`` includes the decoder's."""

    decoder: dp.DecoderStats = field(default_factory=dp.DecoderStats)
    lost_samples: int = 0  # gaps in the sample counter
    lost_spans: int = 0
    out_of_order: int = 0
    seq_gaps: int = 0  # device frames missing by sequence number (any type)
    skipped_samples: int = 0  # backlog dropped on purpose at (re)start
    saturated_samples: int = 0  # Vout codes on a rail
    unknown_frames: int = 0
    reads: int = 0
    writes: int = 0
    output_frames: int = 0
    outputs_sent: int = 0
    heartbeats_sent: int = 0
    late_output_frames: int = 0  # DATA frames flagged OUTPUT_LATE
    clamped_output_frames: int = 0  # DATA frames flagged OUTPUT_CLAMPED (limits frame at work)
    tx_overrun_frames: int = 0
    watchdog_trips: int = 0
    stalls: int = 0
    disconnects: int = 0
    reconnects: int = 0
    reconnect_failures: int = 0
    delay_samples: int = -1
    delay_min_samples: int = -1
    delay_max_samples: int = -1
    delay_mismatch_frames: int = 0  # echoes showing another delay than the measured one
    max_backlog_samples: int = 0
    late_arrival_frames: int = 0  # arrived > a block period after the earliest-arrival schedule

    @property
    def crc_errors(self) -> int:
        return self.decoder.crc_errors

    @property
    def cobs_errors(self) -> int:
        return self.decoder.cobs_errors

    @property
    def resyncs(self) -> int:
        return self.decoder.resyncs

    @property
    def bytes_dropped(self) -> int:
        return self.decoder.bytes_dropped

    def as_dict(self) -> dict[str, int]:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "decoder"}
        out.update({f"decoder_{f.name}": getattr(self.decoder, f.name)
                    for f in fields(self.decoder)})
        return out


class _SerialDaqLink:
    """The DAQ link: handshake, stream, outputs, faults; the per-sample and per-frame path is
    the core's (drivers/daq_core.py).  One instance per port: ``SerialDaq``."""

    def __init__(self, params: DaqParams, *, hv_max_V: float, gain_V_per_V: float,
                 adc_range_V: tuple[float, float] | None = None,
                 serial_factory: SerialFactory | None = None,
                 now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if hv_max_V <= 0.0 or gain_V_per_V <= 0.0:
            raise ValueError("hv_max_V and gain_V_per_V must be positive")
        self.params = params
        self.period_s = 1.0 / params.sample_rate_Hz
        self.hv_max_V = hv_max_V
        self.gain_V_per_V = gain_V_per_V
        self.expected_adc_range_V = adc_range_V
        self._factory = serial_factory if serial_factory is not None else serial.Serial
        self._now = now
        self._sleep = sleep
        self.decoder = dp.Decoder()
        self.stats = DaqStats(decoder=self.decoder.stats)
        self.info: dp.Identity | None = None
        self.status: dp.Status | None = None
        self.device_flags = 0
        self.delay_samples = -1
        self.dac_range_V = (0.0, 1.0)
        self.zero_code = CODE_MIN
        self.limit_code = CODE_MIN
        self.connected = False
        self.armed = False  # the host's intention; forced False by a disconnect or watchdog
        self._ser: Any = None
        self._tx_seq = 0
        self._req = 0
        self._acks: dict[int, dp.Ack] = {}
        self._pending: dict[int, tuple[int, float]] = {}
        self._arm_confirmed = False
        self._fault: DriverError | None = None
        self._fatal: DriverError | None = None
        self._id_frame: dp.Identity | None = None
        self._delay_at_start: int | None = None
        self._backoff = params.reconnect_backoff_initial_s
        self._next_attempt = 0.0
        self._last_tx = -math.inf
        self._scale = [(0.0, 1.0)] * params.channels  # (lo, lsb): V = lo + (code + 32768) lsb
        self._lo0, self._lsb0 = 0.0, 1.0
        self._measuring = False
        self._echoes: list[tuple[int, int]] = []
        self._next_k = 0
        self._reconnecting = False
        self._host_paced = False
        self.wait_hook: Callable[[float], None] | None = None
        """Called as ``hook(waited_s)`` every WAIT_SLICE_S while ``wait`` gets no sample (a
        stall): the caller serves its commands and watchdog from there (one thread)."""
        self._reset_stream()

    # ------------------------------------------------------------------ stream state
    def _reset_stream(self) -> None:
        self._expect_idx: int | None = None
        self._rx_seq: int | None = None
        # DATA frames received and not handed to the loop yet: (first, n, channels, codes, c0),
        # the codes kept as the core keeps them (C: the frame's int16 payload as bytes, c0 None;
        # Python: the frame's one unpack, and channel 0 of it); only the core reads them (_c0:
        # the Python core's alone)
        self._in_frames: list[_Block] = []
        self._frames: list[_Block] = []  # the frames of the last refill; _fi: the current one
        self._fi = 0
        self._f0 = 0  # the current frame: first index, samples, channels, codes, channel 0
        self._fn = 0
        self._ch = 1
        self._codes: tuple[int, ...] = ()
        self._c0: tuple[int, ...] = ()
        self._j = 0  # the current sample's place in its frame
        self._last = 0  # the newest sample index of the last refill
        self._blate = 0.0  # backlog of the current frame, s
        self._ref = math.inf  # arrival reference of the last refill: due(u) = ref + u period
        self._t_ref: float | None = None
        self._t_read = 0.0
        self.vout = math.nan
        self.cur_id = -1
        self._k_off: int | None = None
        self._skip_backlog = False
        self._progress_pending = False
        # outputs: the current run's codes are packed straight into the OUTPUT frame buffer
        self._q_first = -1
        self._q_n = 0
        self._q_runs: list[tuple[int, int, bytes]] = []  # closed runs: first, n, payload
        self._obuf = bytearray(dp.MAX_FRAME)

    # ------------------------------------------------------------------ port
    def open(self) -> None:
        """Open the port (exclusive), after checking VID:PID when configured."""
        p = self.params
        if p.vid_pid is not None:
            self._check_vid_pid(p.port, p.vid_pid)
        try:
            self._ser = self._factory(port=p.port, baudrate=p.baud, timeout=POLL_S,
                                      write_timeout=WRITE_TIMEOUT_S, rtscts=p.rtscts,
                                      exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverError(f"cannot open the DAQ port {p.port}: {exc}") from None
        self._use_port_fd(self._ser)
        self.connected = True
        self.armed = False
        self._arm_confirmed = False
        self._acks.clear()
        self._pending.clear()
        self.decoder.reset()
        self._reset_stream()

    @staticmethod
    def _check_vid_pid(port: str, vid_pid: str) -> None:
        from serial.tools import list_ports

        real = os.path.realpath(port)
        for info in list_ports.comports():
            if os.path.realpath(info.device) == real:
                got = (f"{info.vid:04x}:{info.pid:04x}" if info.vid is not None
                       and info.pid is not None else "none")
                if got != vid_pid.lower():
                    raise DriverError(f"{port} is USB {got}, expected {vid_pid.lower()}: "
                                      "wrong device on this port")
                return
        raise DriverError(f"{port} is not a USB serial port known to the system")

    def _use_port_fd(self, ser: Any) -> None:
        """The C core's steady refill reads and writes pyserial's own POSIX port through its file
        descriptor, with the same system calls as pyserial and without the bytes objects its read
        and write make (``_port_fd``; -1: through the port's methods, always so for any other
        port object, e.g. a test's stand-in, and on the Python core, which ignores it)."""
        fd = _port_fd_of(ser)
        timeouts = (ser.timeout, ser.write_timeout) if fd >= 0 else (None, None)
        self._port_timeout_s, self._port_write_timeout_s = (
            -1.0 if t is None else float(t) for t in timeouts)
        self._port_fd = fd

    def _close_port(self) -> None:
        self._port_fd = -1
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None
        self.connected = False

    def _lost(self, exc: BaseException) -> None:
        """The link broke: HV forced off on this side, schedule a reconnect, raise."""
        if not self._reconnecting:
            self.stats.disconnects += 1
            if self.cur_id >= 0 and self._k_off is not None:
                self._next_k = self.cur_id + self._k_off + 1
            self._backoff = self.params.reconnect_backoff_initial_s
            self._next_attempt = self._now() + self._backoff
        self._close_port()
        self.armed = False
        self._arm_confirmed = False
        self._pending.clear()
        self._reset_stream()
        raise DriverError(f"DAQ link lost ({exc}); HV forced off, reconnecting") from None

    def _port_error(self, exc: BaseException, writing: bool) -> None:
        """The port's error ``exc`` raised as the driver's (a write that timed out; anything
        else of the port's: the link is lost, ``_lost``); returns when it is not the port's
        (the caller raises it on)."""
        if writing and isinstance(exc, serial.SerialTimeoutException):
            raise DriverError("DAQ write timed out (the device does not read)") from None
        if isinstance(exc, (serial.SerialException, OSError)):
            self._lost(exc)

    def _write(self, data: bytes) -> None:
        if self._ser is None:
            raise DriverError("DAQ is not connected")
        try:
            self._ser.write(data)
        except Exception as exc:
            self._port_error(exc, True)
            raise
        self._last_tx = self._now()
        self.stats.writes += 1

    def _read(self, block: bool) -> bytes:
        if self._ser is None:
            raise DriverError("DAQ is not connected")
        ser = self._ser
        try:
            n = ser.in_waiting
            if n:
                data = ser.read(n)
            elif not block:
                return b""
            else:  # wait for the first byte, then take what came with it in the same read
                data = ser.read(1)
                n = ser.in_waiting
                if n:
                    data += ser.read(n)
        except Exception as exc:
            self._port_error(exc, False)
            raise
        self.stats.reads += 1
        if data:
            self._t_read = self._now()
        return data

    def _frame(self, ftype: int, idx: int, n: int = 0, payload: bytes = b"") -> bytes:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        return dp.encode_frame(ftype, seq, idx, n, 0, payload)

    def _consumed(self) -> int:
        return self.cur_id if self.cur_id >= 0 else NO_INDEX

    # ------------------------------------------------------------------ receiving
    def _pump(self, block: bool) -> None:
        data = self._read(block)
        if not data:
            return
        try:
            if self._take(data):  # the usual read: one whole DATA frame, the core's
                return
        except dp.ProtocolError:
            self.decoder.stats.malformed += 1
            return
        self._feed(data)

    def _feed(self, data: bytes) -> None:
        """A read that is not one whole DATA frame, through the decoder."""
        for raw in self.decoder.feed_raw(data):
            try:
                if raw[1] == _T_DATA and len(raw) >= _DATA_MIN:
                    self._on_data(raw)
                else:
                    self._dispatch(dp.frame_of(raw))
            except dp.ProtocolError:
                self.decoder.stats.malformed += 1

    def _device_state(self, seq: int, flags: int) -> None:
        """What every device frame says: its sequence number and the device flags."""
        if self._rx_seq is not None:
            gap = (seq - self._rx_seq - 1) & 0xFFFF
            if gap:
                self.stats.seq_gaps += gap
        self._rx_seq = seq
        self.device_flags = flags
        if self.armed and flags & _TRIPPED:
            self.armed = self._arm_confirmed = False
            self._drop_outputs()
            self.stats.watchdog_trips += 1
            self._fault = DriverError("DAQ watchdog tripped: the firmware disarmed HV (the host "
                                      "was silent too long)")
        elif self._arm_confirmed and not flags & _ARMED:
            self.armed = self._arm_confirmed = False
            self._fault = DriverError("DAQ reports HV disarmed while the host had it armed"
                                      + (" (firmware fault)" if flags & _FAULT else ""))

    def _dispatch(self, f: dp.Frame) -> None:
        self._device_state(f.seq, f.flags)
        t = f.type
        if t == _T_DATA:  # only a DATA frame too short for its head comes here (_pump)
            dp.parse_data(f)  # raises ProtocolError
        elif t == _T_ACK:
            ack = dp.parse_ack(f)
            pending = self._pending.pop(ack.req_id, None)
            if pending is None:
                self._acks[ack.req_id] = ack
            elif ack.result != dp.Result.OK:
                self._fault = DriverError(f"DAQ refused {_op_name(ack.opcode)}: "
                                          f"{_result_name(ack.result)}")
                if ack.opcode == Opcode.ARM:
                    self.armed = False
            elif ack.opcode == Opcode.ARM:
                self._arm_confirmed = self.armed
        elif t == _T_STATUS:
            self.status = dp.Status.unpack(f.payload)
        elif t == _T_ID:
            self._id_frame = dp.Identity.unpack(f.payload)
        elif t != _T_HB:
            self.stats.unknown_frames += 1

    # ------------------------------------------------------------------ commands
    def _cmd_frame(self, opcode: int, args: bytes = b"") -> tuple[int, bytes]:
        self._req = (self._req % 0xFFFF) + 1
        return self._req, self._frame(T.CMD, self._consumed(), 0,
                                      dp.cmd_payload(self._req, opcode, args))

    def command(self, opcode: int, args: bytes = b"") -> dp.Ack:
        """Send a command and wait for its ACK (handshake only: this blocks)."""
        req, data = self._cmd_frame(opcode, args)
        self._write(data)
        deadline = self._now() + self.params.command_timeout_s
        while req not in self._acks:
            if self._now() > deadline:
                raise DriverError(f"DAQ did not acknowledge {_op_name(opcode)} within "
                                  f"{self.params.command_timeout_s:g} s")
            self._pump(block=True)
        ack = self._acks.pop(req)
        if ack.result != dp.Result.OK:
            raise DriverError(f"DAQ refused {_op_name(opcode)}: {_result_name(ack.result)}")
        return ack

    def _command_async(self, opcode: int) -> None:
        req, data = self._cmd_frame(opcode)
        self._pending[req] = (opcode, self._now() + self.params.command_timeout_s)
        self._write(data)

    def identify(self) -> dp.Identity:
        """Flush whatever the port holds (banner, stale frames), ask for the ID frame and check
        it against the configuration.  Retries twice."""
        with contextlib.suppress(serial.SerialException, OSError, AttributeError):
            self._ser.reset_input_buffer()
        self.decoder.reset()
        last: DriverError | None = None
        for _ in range(3):
            self._id_frame = None
            try:
                self.command(Opcode.IDENTIFY)
            except DriverError as exc:
                if not self.connected:
                    raise
                last = exc
                continue
            if self._id_frame is not None:
                break
            last = DriverError("the DAQ acknowledged IDENTIFY without an ID frame")
        else:
            raise DriverError(f"no DAQ identity on {self.params.port}: {last}")
        info = self._id_frame
        self._check_identity(info)
        self.info = info
        self._host_paced = bool(info.caps & dp.CAP_HOST_PACED)
        lo, hi = info.dac_range_V
        self.dac_range_V = (lo, hi)
        self.zero_code = dp.volts_to_code(0.0, lo, hi) if lo <= 0.0 else CODE_MIN
        top = min(CODE_MAX, info.dac_abs_max_code)
        v_in = self.hv_max_V / self.gain_V_per_V
        code = math.floor((v_in - lo) * CODE_SPAN / (hi - lo) + 1e-9) + CODE_MIN
        self.limit_code = max(self.zero_code, min(top, code))
        self._scale = [(a, (b - a) / CODE_SPAN) for a, b in info.adc_ranges_V]
        self._lo0, self._lsb0 = self._scale[0] if self._scale else (math.nan, math.nan)
        return info

    def _check_identity(self, info: dp.Identity) -> None:
        p = self.params
        bad = []
        if not math.isclose(info.sample_rate_Hz, p.sample_rate_Hz):
            bad.append(f"sample rate {info.sample_rate_Hz} Hz, configured {p.sample_rate_Hz:g}")
        if info.n_channels < p.channels:
            bad.append(f"{info.n_channels} channels, configured {p.channels}")
        if info.max_block < p.block_samples:
            bad.append(f"blocks of at most {info.max_block} samples, configured "
                       f"{p.block_samples}")
        if info.max_output_delay < p.output_delay_samples:
            bad.append(f"output delay of at most {info.max_output_delay}, configured "
                       f"{p.output_delay_samples}")
        exp = self.expected_adc_range_V
        if exp is not None and info.n_channels and not all(
                math.isclose(a, b, abs_tol=1e-6) for a, b in zip(info.adc_ranges_V[0], exp,
                                                                  strict=True)):
            bad.append(f"Vout channel spans {info.adc_ranges_V[0]} V, the readout config "
                       f"{exp} V")
        if info.dac_range_V[1] <= info.dac_range_V[0]:
            bad.append("empty DAC range")
        if bad:
            raise DriverError(f"DAQ '{info.name}' on {p.port} does not match the configuration: "
                              + "; ".join(bad))

    def configure(self) -> None:
        p = self.params
        self.command(Opcode.CONFIGURE, dp.Configure(p.block_samples, p.watchdog_ms,
                                                    p.output_delay_samples, p.channels).pack())

    def set_limits(self) -> None:
        """The limits frame: the firmware clamps every output to ``limit_code``."""
        self.command(Opcode.SET_LIMITS,
                     dp.Limits(self.limit_code, self.hv_max_V, self.gain_V_per_V).pack())

    def start_stream(self) -> None:
        self._reset_stream()
        self.command(Opcode.START)
        self._skip_backlog = True

    def measure_delay(self) -> int:
        """Answer ``delay_measure_samples`` samples with 0 V outputs tagged with their index
        and read the echo: the transport delay d in samples (applied index - tag)."""
        n = self.params.delay_measure_samples
        self._discard_buffer()
        self._measuring = True
        self._echoes = []
        first = -1
        try:
            for _ in range(n):
                self.next_sample()
                if first < 0:
                    first = self.cur_id
                self.queue_output(self.zero_code)
            self.flush()
        finally:
            self._measuring = False
        ds = [d for t, d in self._echoes if t >= first]
        if len(ds) < 2:
            raise DriverError(f"the DAQ echoed no applied output in {n} samples: its firmware "
                              "does not report applied outputs, or outputs do not reach it")
        steady = ds[len(ds) // 2:]
        # the firmware applies an output on time exactly d samples after its tag; one that
        # arrived after its slot was applied later (a host or link that stalled for a moment):
        # the delay is what most outputs saw, and most must have seen it
        d = max(set(steady), key=lambda v: (steady.count(v), -v))
        st = self.stats
        st.delay_min_samples, st.delay_max_samples = min(steady), max(steady)
        if 2 * steady.count(d) <= len(steady):
            raise DriverError(f"most outputs reached the DAQ late while the transport delay was "
                              f"measured (applied {min(steady)}-{max(steady)} samples after "
                              f"their tags, {steady.count(d)} of {len(steady)} at {d}): the "
                              "host did not keep up with the stream (load, or no real-time "
                              "hardening)")
        st.delay_samples = d
        self.delay_samples = d
        self._discard_buffer()
        self._k_off = None
        return d

    def _discard_buffer(self) -> None:
        """Drop samples received but not consumed; tell the device how far we got."""
        rest = [(self._f0 + self._j + 1, self._fn - self._j - 1)] if self._fn else []
        rest += [(b[0], b[1]) for b in self._frames[self._fi + 1:] + self._in_frames]
        rest = [(first, n) for first, n in rest if n > 0]
        if rest:
            self.stats.skipped_samples += sum(n for _, n in rest)
            self.cur_id = rest[-1][0] + rest[-1][1] - 1
            self._progress_pending = True
        self._in_frames = []
        self._frames = []
        self._fi = 0
        self._fn = 0
        self._j = 0
        self._skip_backlog = True

    def connect(self) -> int:
        """Open, identify, bring the device to a known state (``reset_device``), configure, send
        the limits, start the stream, measure the delay."""
        try:
            self.open()
            self.identify()
            self.reset_device()
            self.configure()
            self.set_limits()
            self.start_stream()
            d = self.measure_delay()
        except DriverError:
            self._close_port()
            raise
        if self._delay_at_start is None:
            self._delay_at_start = d
        return d

    def reset_device(self) -> None:
        """HV disarmed, stream stopped: the state CONFIGURE needs, whatever the device was left
        in (a host killed mid-grip, a crash or a watchdog abort leaves it streaming, maybe armed
        or tripped; CONFIGURE is refused while streaming).  Both commands are harmless when the
        device is already so; the WATCHDOG_TRIPPED latch clears at the next ARM."""
        self.armed = False
        self._arm_confirmed = False
        self.command(Opcode.DISARM)
        self.command(Opcode.STOP)

    def arm(self) -> None:
        """Ask the firmware to switch the HV-enable line on (non-blocking; a refusal or a
        missing ACK raises at the next ``wait``)."""
        if not self.connected:
            self._fault = DriverError("cannot enable the amplifier: DAQ disconnected")
            return
        if self.armed:
            return
        self.armed = True
        self._arm_confirmed = False
        try:
            self._command_async(Opcode.ARM)
        except DriverError as exc:
            self.armed = False
            self._fault = exc

    def disarm(self) -> None:
        """HV off: drop queued outputs, send DISARM now.  Never raises."""
        self.armed = False
        self._arm_confirmed = False
        self._drop_outputs()
        if self.connected:
            with contextlib.suppress(DriverError):
                self._command_async(Opcode.DISARM)

    def close(self) -> None:
        """Disarm, stop the stream, close the port (best effort)."""
        if self.connected:
            with contextlib.suppress(DriverError):
                self.armed = False
                self.command(Opcode.DISARM)
                self.command(Opcode.STOP)
        self._close_port()

    # ------------------------------------------------------------------ outputs
    def _drop_outputs(self) -> None:
        self._q_n = 0
        self._q_runs = []

    def flush(self) -> None:
        """Send the queued outputs (one write), or a heartbeat when due."""
        if not self.connected:
            self._drop_outputs()
            return
        n = self._q_n
        if n and not self._q_runs:  # the steady state: one run, one frame
            seq = self._tx_seq
            self._tx_seq = (seq + 1) & 0xFFFF
            data = self._output_frame(seq, self._q_first, n)
            st = self.stats
            st.output_frames += 1
            st.outputs_sent += n
            self._q_n = 0
            self._progress_pending = False
            self._write(data)
        elif n or self._q_runs:
            buf = bytearray()
            for first, k, payload in self._q_runs:
                buf += self._frame(T.OUTPUT, first, k, payload)
                self.stats.output_frames += 1
                self.stats.outputs_sent += k
            if n:
                seq = self._tx_seq
                self._tx_seq = (seq + 1) & 0xFFFF
                buf += self._output_frame(seq, self._q_first, n)
                self.stats.output_frames += 1
                self.stats.outputs_sent += n
            self._drop_outputs()
            self._progress_pending = False
            self._write(bytes(buf))
        elif (self._progress_pending
              or self._now() - self._last_tx >= self.params.heartbeat_ms * 1e-3):
            self._progress_pending = False
            self.heartbeat()

    def heartbeat(self) -> None:
        self._write(self._frame(T.HEARTBEAT, self._consumed()))
        self.stats.heartbeats_sent += 1

    # ------------------------------------------------------------------ the clock's side
    @property
    def _i(self) -> int:
        """The current sample's place in the samples of the last refill (diagnostics, tests)."""
        return sum(b[1] for b in self._frames[:self._fi]) + self._j if self._fn else 0

    @property
    def _len(self) -> int:
        """The samples of the last refill (0 after a discard)."""
        return sum(b[1] for b in self._frames) if self._fn else 0

    @property
    def host_paced(self) -> bool:
        """The device waits for the host (emulator lockstep mode): real-time lateness is
        meaningless, only the backlog counts."""
        return self._host_paced

    @property
    def identified(self) -> bool:
        """The device's ID frame was read: DAC range, codes and limits are the device's."""
        return self.info is not None

    def _refill(self) -> None:
        """The next DATA frames into ``_frames`` (blocking until one has come), the queued
        outputs sent first.  The core may do the steady state at once (``_refill_steady``: the
        C core's is this method's steady path in one call; the Python core has none)."""
        if self._refill_steady():
            return
        if self._fatal is not None:
            raise self._fatal
        if not self.connected:
            self._reconnect_step()
        now = self._now()
        for req, (op, deadline) in list(self._pending.items()) if self._pending else ():
            if now > deadline:
                del self._pending[req]
                if op == Opcode.ARM:
                    self.armed = False
                self._fault = DriverError(f"DAQ did not acknowledge {_op_name(op)}")
        if self._fault is not None:
            fault, self._fault = self._fault, None
            raise fault
        self.flush()
        if self._in_frames:  # read already (by the catch-up): take what else came
            self._pump(block=False)
        else:  # all the link holds in one read, or the first byte and what came with it
            self._pump(block=True)
            if not self._in_frames:
                self._await_frames(now)
        self._use_frames()

    def _use_frames(self) -> None:
        """The frames the refill read become the ones the next samples come from."""
        frames = self._in_frames
        self._in_frames = []
        if self._skip_backlog:
            self._skip_backlog = False
            if not self._host_paced:
                frames = self._catch_up(frames)
            if len(frames) > 1:  # keep the newest frame only
                self.stats.skipped_samples += sum(b[1] for b in frames[:-1])
                self.cur_id = frames[-2][0] + frames[-2][1] - 1
                self._progress_pending = True
                frames = frames[-1:]
        newest = frames[-1]
        last = newest[0] + newest[1] - 1
        backlog = last - frames[0][0] - frames[0][1] + 1
        if backlog > self.stats.max_backlog_samples:
            self.stats.max_backlog_samples = backlog
        self._ref = self._t_ref if self._t_ref is not None else self._now()
        self._last = last
        self._frames = frames
        if self._k_off is None:
            self._k_off = self._next_k - frames[0][0]
        if self._progress_pending:
            self.flush()

    def _await_frames(self, t0: float) -> None:
        """Read until a DATA frame has come (the refill's first read gave none): the caller's
        housekeeping (``wait_hook``) every WAIT_SLICE_S meanwhile, ``DriverError`` after
        ``stall_timeout_s`` since ``t0``."""
        deadline = t0 + self.params.stall_timeout_s
        hook, next_call = self.wait_hook, t0 + WAIT_SLICE_S
        while not self._in_frames:
            t = self._now()
            if t > deadline:
                self.stats.stalls += 1
                raise DriverError(f"DAQ stream stalled: no sample for "
                                  f"{self.params.stall_timeout_s:g} s")
            if hook is not None and t >= next_call:  # the caller's housekeeping, then on
                next_call = t + WAIT_SLICE_S
                hook(t - t0)
            self._pump(block=True)

    def _catch_up(self, frames: list[_Block]) -> list[_Block]:
        """The first refill after a (re)start or a discard: read what the link still holds
        until it delivers at the device's own pace, so the loop starts on the newest sample.

        Between the stream's start and the loop's first tick (the delay measurement, the
        daemon's hardening, a command handshake) the device keeps sampling and its frames
        queue in the link; the tty layer hands them over a few kB per read, so one read does
        not show how deep the queue is.  The queue is drained when, the link read empty, two
        frames in a row come at least half a block period apart (a queue delivers them back
        to back).  At most ``CATCH_UP_MAX_S`` of time and of samples (a link that always has
        the next frame ready, a simulated one, ends there); the loop then starts on what it has
        (its late ticks say so)."""
        block = frames[-1][1] if frames else 1
        pace_s = 0.5 * block * self.period_s
        t_end = self._now() + CATCH_UP_MAX_S
        last_idx = frames[-1][0] + CATCH_UP_MAX_S / self.period_s if frames else math.inf
        t_last: float | None = None  # arrival of the last frame that came to an empty link
        while self._now() < t_end and (not frames or frames[-1][0] < last_idx):
            self._pump(block=False)
            if self._in_frames:  # more was queued: take it all, start over
                frames += self._in_frames
                self._in_frames = []
                t_last = None
                continue
            self.flush()  # progress to the device (its watchdog) while it drains
            self._pump(block=True)  # the next bytes, when they come
            t = self._t_read
            self._pump(block=False)  # and the rest of what came with them
            got = self._in_frames
            self._in_frames = []
            if not got:
                continue
            frames += got
            if len(got) > 1:  # back to back: still a queue
                t_last = None
            elif t_last is not None and t - t_last >= pace_s:
                break
            else:
                t_last = t
        return frames

    def _reconnect_step(self) -> None:
        remaining = self._next_attempt - self._now()
        if remaining > 0.0:
            self._sleep(min(remaining, RECONNECT_POLL_S))
            if self._now() < self._next_attempt:
                raise DriverError("DAQ disconnected; HV off; reconnecting")
        self._reconnecting = True
        try:
            d = self.connect()
        except DriverError as exc:
            self.stats.reconnect_failures += 1
            self._backoff = min(2.0 * self._backoff, self.params.reconnect_backoff_max_s)
            self._next_attempt = self._now() + self._backoff
            raise DriverError(f"DAQ reconnect failed ({exc}); next attempt in "
                              f"{self._backoff:g} s") from None
        finally:
            self._reconnecting = False
        self.stats.reconnects += 1
        if d != self._delay_at_start:
            self._fatal = DriverError(f"after reconnecting, the transport delay is {d} samples, "
                                      f"not {self._delay_at_start}: the design no longer "
                                      "matches; restart with the new delay")
            raise self._fatal


class SerialDaq(_SerialDaqLink, Core):
    """The DAQ link over a serial port, on the fastest core built (``daq_core.CORE``)."""


class PySerialDaq(_SerialDaqLink, PyCore):
    """The same on the pure-Python core: the reference the C core is held to (tests)."""


def _op_name(op: int) -> str:
    try:
        return Opcode(op).name
    except ValueError:
        return f"opcode {op}"


def _result_name(r: int) -> str:
    try:
        return dp.Result(r).name
    except ValueError:
        return f"result {r}"


class DeviceClock:
    """``hal.Clock`` paced by the DAQ's samples: ``wait`` returns when sample k has arrived."""

    def __init__(self, daq: SerialDaq) -> None:
        self.period_s = daq.period_s
        self.daq = daq
        self.lockstep = daq.host_paced  # the engine then does not judge lateness
        self.wait: Callable[[], int] = daq.next_sample
        self.lateness_s: Callable[[], float] = (daq.backlog_s if self.lockstep
                                                else daq.lateness_s)
        # a sample handled later than this after it was due has an output that misses its
        # playout slot (docs/daq-protocol.md, "Late"): the delay less the block still in flight
        block = daq.params.block_samples
        self.late_after_s = max(1, daq.delay_samples - block) * self.period_s


class DaqReadout:
    """``hal.ForceReadout``: the MS3110 Vout channel (0) of the DAQ, volts."""

    def __init__(self, daq: SerialDaq) -> None:
        if daq.info is None:
            raise DriverError("the DAQ must be identified before its readout is used")
        self._daq = daq
        self.adc_min_V, self.adc_max_V = (float(v) for v in daq.info.adc_ranges_V[0])
        self.read_vout: Callable[[], float] = daq.read_vout
