"""pyserial stand-ins for driver tests: a strict scripted exchange and an in-process DAQ firmware.

No threads and no real time: reads that find nothing advance a fake clock by the port timeout,
so stall deadlines and reconnect backoff are deterministic.
"""

from __future__ import annotations

import serial

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq_protocol import CODE_MAX, CODE_MIN, NO_INDEX, Opcode, Result
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.daq_protocol import FrameType as T


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s


class ScriptedSerial:
    """Every write must equal the next scripted request (``None``: anything); its reply then
    becomes readable.  ``read_until`` returns what is there (a timeout when the terminator is
    missing), like pyserial."""

    def __init__(self, script: list[tuple[bytes | None, bytes]], *, clock: FakeClock | None = None,
                 timeout: float = 0.005, initial: bytes = b"", **_: object) -> None:
        self.script = list(script)
        self.clock = clock or FakeClock()
        self.timeout = timeout
        self.rx = bytearray(initial)
        self.writes: list[bytes] = []
        self.is_open = True
        self.resets = 0

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def write(self, data: bytes) -> int:
        if not self.script:
            raise AssertionError(f"unexpected write {bytes(data)!r}")
        expected, reply = self.script.pop(0)
        if expected is not None and bytes(data) != expected:
            raise AssertionError(f"wrote {bytes(data)!r}, script expects {expected!r}")
        self.writes.append(bytes(data))
        self.rx += reply
        return len(data)

    def read(self, size: int = 1) -> bytes:
        if not self.rx:
            self.clock.t += self.timeout
            return b""
        out = bytes(self.rx[:size])
        del self.rx[:size]
        return out

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        i = self.rx.find(expected)
        n = len(self.rx) if i < 0 else i + len(expected)
        if i < 0:
            self.clock.t += self.timeout
        return self.read(n) if n else b""

    def reset_input_buffer(self) -> None:
        self.resets += 1
        self.rx.clear()

    def close(self) -> None:
        self.is_open = False


class FakeFirmware:
    """The DAQ firmware in-process, as a serial port: answers commands, and while streaming
    produces ``frames_per_read`` DATA frames of ``block`` samples whenever the host blocks on an
    empty buffer.  Outputs are applied ``delay`` samples after their tag (slot j-1 is served
    when sample j is produced) and echoed.  Knobs: ``skip`` (sample indices never sent: lost),
    ``corrupt_next`` (DATA frames with a flipped bit), ``nak`` (opcode -> result), ``flags_or``
    (extra device flags), ``vout_codes`` (a function of the sample index), ``fail_reads`` (raise
    on read: unplugged), ``silent`` (stream stops: a stall), ``trip_at`` (the watchdog trips at
    the first frame from that sample index on: HV off, WATCHDOG_TRIPPED from that frame)."""

    def __init__(self, *, delay: int = 0, block: int = 1, clock: FakeClock | None = None,
                 start_idx: int = 1000, sample_rate_Hz: int = 20000,
                 adc0: tuple[float, float] = (0.0, 5.0), dac: tuple[float, float] = (0.0, 10.0),
                 echo: bool = True, timeout: float = 0.005, name: str = "fake-daq") -> None:
        self.delay = delay
        self.block = block
        self.clock = clock or FakeClock()
        self.timeout = timeout
        self.k = start_idx
        self.rate = float(sample_rate_Hz)
        self._t_stream, self._k_stream = 0.0, start_idx  # the stream's start: time, index
        self.identity = dp.Identity(2, (1, 0), sample_rate_Hz, 100, 64, 7, dac, CODE_MAX, name,
                                    (adc0, (0.0, 10.0)))
        self.echo = echo
        self.rx = bytearray()
        self.decoder = dp.Decoder()
        self.seq = 0
        self.streaming = False
        self.armed = False
        self.limits: dp.Limits | None = None
        self.config: dp.Configure | None = None
        self.outputs: dict[int, int] = {}
        self.applied = (-1, -1, CODE_MIN)
        self.host_frames: list[dp.Frame] = []
        self.commands: list[int] = []
        self.frames_per_read = 1
        self.skip: set[int] = set()
        self.corrupt_next = 0
        self.nak: dict[int, int] = {}
        self.flags_or = 0
        self.vout_codes = lambda j: 0
        self.output_lag = lambda tag: 0  # samples an output reached the device after its slot
        self.fail_reads = False
        self.silent = False
        self.trip_at: int | None = None
        self.reads = 0
        self.writes = 0
        self.is_open = True
        self.opened_with: dict[str, object] = {}

    # ---- pyserial surface
    def __call__(self, **kwargs: object) -> FakeFirmware:
        """As a serial factory: 'open' this port."""
        self.opened_with = kwargs
        self.is_open = True
        return self

    @property
    def in_waiting(self) -> int:
        if self.fail_reads:
            raise OSError(5, "Input/output error")
        return len(self.rx)

    def read(self, size: int = 1) -> bytes:
        if self.fail_reads:
            raise serial.SerialException("device reports readiness to read but returned no data")
        self.reads += 1
        if not self.rx and self.streaming and not self.silent:
            for _ in range(self.frames_per_read):
                self._produce()
            # a device makes a block in its own time: the host that waits for one waits until
            # its last sample was taken
            done = self._t_stream + (self.k - self._k_stream) / self.rate
            self.clock.t = max(self.clock.t, done)
        if not self.rx:
            self.clock.t += self.timeout
            return b""
        out = bytes(self.rx[:size])
        del self.rx[:size]
        return out

    def write(self, data: bytes) -> int:
        self.writes += 1
        for f in self.decoder.feed(data):
            self.host_frames.append(f)
            self._handle(f)
        return len(data)

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def close(self) -> None:
        self.is_open = False

    # ---- firmware
    def _send(self, t: int, idx: int, n: int, payload: bytes, flags: int | None = None) -> None:
        if flags is None:
            flags = self._flags()
        self.rx += dp.encode_frame(t, self.seq, idx, n, flags, payload)
        self.seq = (self.seq + 1) & 0xFFFF

    def _flags(self) -> int:
        f = self.flags_or
        if self.armed:
            f |= Flag.ARMED
        if self.streaming:
            f |= Flag.STREAMING
        if self.limits is not None:
            f |= Flag.LIMITS_SET
        return int(f)

    def _handle(self, f: dp.Frame) -> None:
        if f.type == T.OUTPUT:
            for i, c in enumerate(dp.parse_output(f)):
                self.outputs[f.idx + i] = c
            return
        if f.type != T.CMD:
            return
        c = dp.parse_cmd(f)
        self.commands.append(c.opcode)
        res = self.nak.get(c.opcode, Result.OK)
        if res == Result.OK:
            if c.opcode == Opcode.IDENTIFY:
                self._send(T.ID, self.k, 0, self.identity.pack())
            elif c.opcode == Opcode.CONFIGURE:
                self.config = dp.Configure.unpack(c.args)
            elif c.opcode == Opcode.SET_LIMITS:
                self.limits = dp.Limits.unpack(c.args)
            elif c.opcode == Opcode.ARM:
                self.armed = True
            elif c.opcode == Opcode.DISARM:
                self.armed = False
            elif c.opcode == Opcode.START:
                self.streaming = True
                self._t_stream, self._k_stream = self.clock.t, self.k
            elif c.opcode == Opcode.STOP:
                self.streaming = False
        self._send(T.ACK, self.k, 0, dp.ack_payload(c.req_id, c.opcode, res))

    def _apply(self, slot: int) -> None:
        due = [t for t in self.outputs
               if t + self.delay + self.output_lag(t) <= slot and t > self.applied[0]]
        if due:
            t = max(due)
            code = self.outputs[t]
            if self.limits is not None:
                code = min(code, self.limits.dac_max_code)
            self.applied = (t, slot, code if self.armed else CODE_MIN)
            for old in [x for x in self.outputs if x <= t]:
                del self.outputs[old]

    def _produce(self) -> None:
        codes = []
        first = self.k
        n = 0
        while n < self.block:
            j = self.k
            self._apply(j - 1)
            self.k += 1
            if j in self.skip:
                if n:
                    break  # a gap ends the frame
                first = self.k
                continue
            codes += (self.vout_codes(j), self.applied[2])
            n += 1
        if self.trip_at is not None and first >= self.trip_at:
            self.trip_at = None
            self.armed = False
            self.flags_or |= int(Flag.WATCHDOG_TRIPPED)
        flags = self._flags()
        tag, slot, code = self.applied
        if self.echo and tag >= 0:
            flags |= Flag.ECHO_VALID
        raw = bytearray(dp.build_raw(T.DATA, self.seq, first, n, flags,
                                     dp.data_payload(2, max(tag, 0), max(slot, 0), code, codes)))
        self.seq = (self.seq + 1) & 0xFFFF
        if self.corrupt_next:
            self.corrupt_next -= 1
            raw[15] ^= 0x04
        self.rx += dp.wrap(bytes(raw))


def frame(t: int, seq: int, idx: int = NO_INDEX, n: int = 0, payload: bytes = b"") -> bytes:
    """A host frame as the driver builds it (flags 0)."""
    return dp.encode_frame(t, seq, idx, n, 0, payload)
