"""The DAQ emulator: the firmware side of docs/daq-protocol.md on a pty, backed by SimRig.

``DaqEmulator`` opens a pty pair (``os.openpty``); the host opens the slave path (or ``link``,
a symlink kept pointing at the current slave, like a udev ``/dev/serial/by-id`` name) with
pyserial exactly as it would open the real DAQ.  The emulated firmware, per sample tick j:
apply the output due for slot j-1 (the newest received with tag + D <= j-1, D = max(configured
transport delay, the host's requested playout delay); later than its slot -> OUTPUT_LATE),
clamped to the limits frame, to the simulated amplifier input; step the plant (``SimRig``);
sample Vout (channel 0) and the HV monitor (channel 1); send a DATA frame every N samples with
the echo of the last applied output (tag, applied slot).  Transport delay measured by the host
= applied slot - tag = D.

Pacing: ``lockstep=False`` streams at 20 kHz of real time (monotonic clock).  ``lockstep=True``
is a test mode that runs as fast as the host answers: sample j is generated only once the host
has answered sample j-1-D (an OUTPUT tag or a HEARTBEAT index), partial frames are sent while it
waits, so the emulated delay is exact whatever the host's speed.

Firmware watchdog: while armed, no valid host frame for ``watchdog_ms`` -> DAC to the 0 V code,
HV disarmed, WATCHDOG_TRIPPED latched until ARM, a STATUS frame at once.

Fault injection (thread-safe, from the test): ``drop_frames``, ``corrupt_frames`` (one bit
flipped after the CRC), ``inject_garbage``, ``stall`` (nothing sent; in real-time mode samples
keep being taken and arrive late), ``disconnect`` (the pty closes: EIO on the host; a new pty
behind ``link`` after ``reconnect_after_s``), ``saturate`` (Vout code on a rail), ``trip_watchdog``.

``main(argv)`` runs one in the foreground and prints the path to open (for ``gripperd emulate``).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import select
import signal
import sys
import threading
import time
import tty
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from drivers import daq_protocol as dp
from drivers.daq_protocol import CODE_MAX, CODE_MIN, NO_INDEX, Opcode, Result
from drivers.daq_protocol import DeviceFlag as Flag
from drivers.daq_protocol import FrameType as T
from drivers.sim import SimRig

TX_LIMIT = 256 * 1024
"""Bytes queued for the host beyond which DATA frames are dropped (TX overrun)."""
STATUS_PERIOD_S = 0.25
HEARTBEAT_PERIOD_S = 0.1
REALTIME_POLL_S = 0.0005
_HALF, _FULL = 1 << 31, 1 << 32


def _unwrap(idx32: int, ref: int) -> int:
    return ref + ((idx32 - ref + _HALF) % _FULL) - _HALF


@dataclass
class EmulatorStats:
    samples: int = 0
    data_frames: int = 0
    frames_dropped: int = 0
    samples_dropped: int = 0
    frames_corrupted: int = 0
    samples_corrupted: int = 0
    tx_overruns: int = 0
    rx_frames: int = 0
    rx_errors: int = 0
    outputs_received: int = 0
    outputs_applied: int = 0
    late_outputs: int = 0
    clamped_outputs: int = 0
    watchdog_trips: int = 0
    lockstep_timeouts: int = 0
    disconnects: int = 0
    commands: int = 0


class DaqEmulator:
    """The emulated DAQ firmware on a pty (see the module docstring)."""

    def __init__(self, cfg, *, delay_samples: int = 0, lockstep: bool = False,
                 link: str | Path | None = None, seed: int | None = None,
                 noise_profile: str | None = None, monitor_V_per_V: float | None = None,
                 max_block: int = 100, max_output_delay: int = 64,
                 default_watchdog_ms: int = 50, lockstep_timeout_s: float = 1.0,
                 monitor_range_V: tuple[float, float] = (0.0, 10.0),
                 dac_abs_max_code: int = CODE_MAX,
                 name: str = "gripperd-emu", serial_number: int = 1) -> None:
        if delay_samples < 0:
            raise ValueError("delay_samples must be >= 0")
        self.cfg = cfg
        self.rig = SimRig(cfg, seed=seed, noise_profile=noise_profile)
        self.period_s = 1.0 / cfg.loop.rate_Hz
        self.delay_samples = delay_samples
        self.lockstep = lockstep
        self.link = Path(link) if link is not None else None
        self.lockstep_timeout_s = lockstep_timeout_s
        self.gain = cfg.amplifier.gain_V_per_V
        self.adc_range = (cfg.readout.adc_min_V, cfg.readout.adc_max_V)
        self.mon_range = monitor_range_V
        self.mon_ratio = monitor_V_per_V if monitor_V_per_V is not None else 1.0 / self.gain
        self.dac_range = (0.0, cfg.amplifier.input_max_V)
        self.zero_code = CODE_MIN
        self.identity = dp.Identity(
            n_channels=2, fw_version=(1, 0), sample_rate_Hz=round(cfg.loop.rate_Hz),
            max_block=max_block, max_output_delay=max_output_delay, serial=serial_number,
            dac_range_V=self.dac_range, dac_abs_max_code=dac_abs_max_code, name=name,
            adc_ranges_V=(self.adc_range, self.mon_range),
            caps=dp.CAP_HOST_PACED if lockstep else 0)
        self.stats = EmulatorStats()
        self.decoder = dp.Decoder()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = False
        self.error: BaseException | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        # firmware state
        self.streaming = False
        self.armed = False
        self.tripped = False
        self.limit_code: int | None = None
        self.block = 20
        self.watchdog_ms = default_watchdog_ms
        self.requested_delay = 0
        self.channels = 2
        self.k = 0  # the free-running sample counter: index of the next sample
        self.dac_code = self.zero_code
        self.applied_tag = -1
        self.applied_slot = -1
        self.applied_log: deque[tuple[int, int, int]] = deque(maxlen=100_000)
        self.trip_sample = -1
        self._echo = False
        self._late_flag = self._clamp_flag = self._overrun_flag = False
        self._outq: deque[tuple[int, int]] = deque()
        self._host_progress = -1
        self._stream_first = 0
        self._undelivered: list[tuple[int, int]] = []
        self._pend: list[int] = []
        self._pend_first = 0
        self._pend_sat = False
        self._blocked_since: float | None = None
        self._rt_t0 = 0.0
        self._rt_k0 = 0
        self._rt_last = 0.0
        self._tx = bytearray()
        self._tx_seq = 0
        self._last_rx = time.monotonic()
        self._next_status = 0.0
        self._next_heartbeat = 0.0
        # injected faults
        self._drop = 0
        self._corrupt = 0
        self._garbage = bytearray()
        self._saturate = 0
        self._saturate_code = CODE_MAX
        self._stall_until = 0.0
        self._disconnect_req: float | None = None
        self._reopen_at: float | None = None
        self._trip_req = False
        self._master: int | None = None
        self._slave: int | None = None
        self.slave_name = ""
        self._open_pty()

    # ------------------------------------------------------------------ pty
    @property
    def port(self) -> str:
        """What the host opens: the link if there is one, else the pty's slave path."""
        return str(self.link) if self.link is not None else self.slave_name

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline, before the host opens it
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.slave_name = os.ttyname(slave)
        self.decoder.reset()
        self._tx.clear()
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self.slave_name, tmp)
            os.replace(tmp, self.link)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> DaqEmulator:
        """Run the firmware in a daemon thread."""
        self._stop = False
        self._thread = threading.Thread(target=self.run, name="daq-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop = True
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.link is not None:
            with contextlib.suppress(OSError):
                self.link.unlink()

    def __enter__(self) -> DaqEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    # ------------------------------------------------------------------ fault injection
    def drop_frames(self, count: int) -> None:
        """Do not send the next ``count`` DATA frames (their samples are taken and lost)."""
        with self._lock:
            self._drop += count

    def corrupt_frames(self, count: int) -> None:
        """Flip one bit in each of the next ``count`` DATA frames after the CRC."""
        with self._lock:
            self._corrupt += count

    def inject_garbage(self, data: bytes) -> None:
        """Send these bytes between two frames."""
        with self._lock:
            self._garbage += data
        self._wake()

    def stall(self, seconds: float) -> None:
        """Send nothing for ``seconds`` (real time: the samples are still taken, then sent)."""
        with self._lock:
            self._stall_until = time.monotonic() + seconds
        self._wake()

    def disconnect(self, reconnect_after_s: float | None = 0.1) -> None:
        """Close the pty (the host sees EIO); a new one appears after ``reconnect_after_s``."""
        with self._lock:
            self._disconnect_req = reconnect_after_s if reconnect_after_s is not None else -1.0
        self._wake()

    def saturate(self, samples: int, rail: str = "high") -> None:
        """Report the next ``samples`` Vout samples on the ADC rail."""
        with self._lock:
            self._saturate += samples
            self._saturate_code = CODE_MAX if rail == "high" else CODE_MIN
        self._wake()

    def trip_watchdog(self) -> None:
        with self._lock:
            self._trip_req = True
        self._wake()

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        """The firmware loop (blocks until ``stop``); an unexpected error ends it, kept in
        ``error`` (the host then sees a stall)."""
        try:
            self._loop()
        except BaseException as exc:  # keep it for the test or main() to report
            self.error = exc
            raise

    def _loop(self) -> None:
        while not self._stop:
            now = time.monotonic()
            timeout = self._timeout(now)
            master = self._master
            rlist = [self._wake_r] if master is None else [self._wake_r, master]
            wlist = [master] if master is not None and self._tx and not self._stalled(now) \
                else []
            try:
                r, _, _ = select.select(rlist, wlist, [], timeout)
            except (OSError, ValueError):
                r = []
            if self._wake_r in r:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
            if master is not None and master in r:
                self._receive()
            self._service(time.monotonic())
            if self._master is not None and self._tx and not self._stalled(time.monotonic()):
                self._transmit()

    def _stalled(self, now: float) -> bool:
        return now < self._stall_until

    def _timeout(self, now: float) -> float:
        if self._master is None:
            return 0.01
        if self.streaming:
            if not self.lockstep:
                return REALTIME_POLL_S
            if self._stalled(now):
                return max(0.0, self._stall_until - now)
            if self._gate_open():
                return 0.0
            return 0.005
        return 0.01

    def _receive(self) -> None:
        try:
            data = os.read(self._master, 65536)  # type: ignore[arg-type]
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no process holds the slave open: nothing to read
                return
            raise
        errs = self.decoder.stats
        before = errs.crc_errors + errs.cobs_errors + errs.malformed
        for f in self.decoder.feed(data):
            self._last_rx = time.monotonic()
            self.stats.rx_frames += 1
            try:
                self._handle(f)
            except dp.ProtocolError:
                self.stats.rx_errors += 1
        self.stats.rx_errors += errs.crc_errors + errs.cobs_errors + errs.malformed - before

    def _transmit(self) -> None:
        try:
            n = os.write(self._master, self._tx)  # type: ignore[arg-type]
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:
                return
            raise
        del self._tx[:n]

    # ------------------------------------------------------------------ host frames
    def _handle(self, f: dp.Frame) -> None:
        if f.type == T.OUTPUT:
            codes = dp.parse_output(f)
            tag = _unwrap(f.idx, self.k)
            self.stats.outputs_received += len(codes)
            q = self._outq
            for i, c in enumerate(codes):
                if tag + i <= self.applied_tag:
                    self.stats.late_outputs += 1
                    self._late_flag = True
                else:
                    q.append((tag + i, c))
            if codes and tag + len(codes) - 1 > self._host_progress:
                self._host_progress = tag + len(codes) - 1
        elif f.type == T.HEARTBEAT:
            if f.idx != NO_INDEX:
                self._host_progress = max(self._host_progress, _unwrap(f.idx, self.k))
        elif f.type == T.CMD:
            self._command(dp.parse_cmd(f))
        else:
            self.stats.rx_errors += 1

    def _command(self, c: dp.Command) -> None:
        self.stats.commands += 1
        op, res = c.opcode, Result.OK
        if op == Opcode.IDENTIFY:
            self._send(T.ID, self.k, 0, self.identity.pack())
        elif op == Opcode.CONFIGURE:
            try:
                cfg = dp.Configure.unpack(c.args)
            except dp.ProtocolError:
                res = Result.BAD_ARGS
            else:
                if self.streaming:
                    res = Result.BAD_STATE
                elif not (1 <= cfg.block_samples <= self.identity.max_block
                          and 1 <= cfg.watchdog_ms <= 10_000
                          and cfg.output_delay_samples <= self.identity.max_output_delay
                          and 1 <= cfg.channels <= self.identity.n_channels):
                    res = Result.BAD_ARGS
                else:
                    self.block, self.watchdog_ms = cfg.block_samples, cfg.watchdog_ms
                    self.requested_delay, self.channels = cfg.output_delay_samples, cfg.channels
        elif op == Opcode.SET_LIMITS:
            try:
                lim = dp.Limits.unpack(c.args)
            except dp.ProtocolError:
                res = Result.BAD_ARGS
            else:
                if lim.dac_max_code > self.identity.dac_abs_max_code:
                    res = Result.ABOVE_LIMIT
                elif lim.dac_max_code < self.zero_code:
                    res = Result.BAD_ARGS
                else:
                    self.limit_code = lim.dac_max_code
                    if self.dac_code > lim.dac_max_code:
                        self._set_dac(lim.dac_max_code)
        elif op == Opcode.ARM:
            if self.limit_code is None:
                res = Result.BAD_STATE
            else:
                self.tripped = False
                if not self.armed:
                    self.armed = True
                    self.rig.amplifier.enable()
        elif op == Opcode.DISARM:
            self._disarm()
        elif op == Opcode.START:
            if not self.streaming:
                self._start_stream()
        elif op == Opcode.STOP:
            self.streaming = False
            self._pend.clear()
        elif op == Opcode.GET_STATUS:
            self._send_status()
        else:
            res = Result.UNKNOWN_OPCODE
        self._send(T.ACK, self.k, 0, dp.ack_payload(c.req_id, op, res))
        if op in (Opcode.ARM, Opcode.DISARM) and res == Result.OK:
            self._send_status()

    def _start_stream(self) -> None:
        now = time.monotonic()
        if not self.lockstep and self._rt_t0:
            self.k += int((now - self._rt_last) / self.period_s)  # the counter ran meanwhile
        self.streaming = True
        self._stream_first = self.k
        self._host_progress = self.k - 1
        self._undelivered.clear()
        self._outq.clear()
        self._echo = False
        self._pend.clear()
        self._rt_t0, self._rt_k0, self._rt_last = now, self.k, now
        self._blocked_since = None

    # ------------------------------------------------------------------ the firmware tick
    @property
    def effective_delay(self) -> int:
        return max(self.delay_samples, self.requested_delay)

    def _gate_open(self) -> bool:
        need = self.k - 1 - self.effective_delay
        if need < self._stream_first or need <= self._host_progress:
            return True
        return any(a <= need <= b for a, b in self._undelivered)

    def _set_dac(self, code: int) -> None:
        self.dac_code = code
        lo, hi = self.dac_range
        self.rig.amplifier.write_voltage(self.gain * dp.code_to_volts(code, lo, hi))

    def _disarm(self) -> None:
        self.armed = False
        self.rig.amplifier.disable()
        self.dac_code = self.zero_code

    def _apply_slot(self, s: int) -> None:
        """Put on the DAC, for [s, s+1), the newest output due by slot s."""
        d = self.effective_delay
        q = self._outq
        cand = None
        while q and q[0][0] + d <= s:
            item = q.popleft()
            if cand is not None:
                self.stats.late_outputs += 1  # superseded without being applied
                self._late_flag = True
            cand = item
        if cand is None:
            return
        tag, code = cand
        if tag + d < s:
            self.stats.late_outputs += 1
            self._late_flag = True
        limit = self.limit_code if self.limit_code is not None else self.zero_code
        if code > limit:
            code = limit
            self.stats.clamped_outputs += 1
            self._clamp_flag = True
        elif code < self.zero_code:
            code = self.zero_code
        if self.armed:
            self._set_dac(code)
        self.applied_tag, self.applied_slot, self._echo = tag, s, True
        self.stats.outputs_applied += 1
        self.applied_log.append((tag, s, self.dac_code))

    def _tick(self) -> None:
        j = self.k
        if j > self._stream_first:
            self._apply_slot(j - 1)
        rig = self.rig
        rig.clock.wait()
        lo, hi = self.adc_range
        c0 = dp.volts_to_code(rig.readout.read_vout(), lo, hi)
        if self._saturate:
            with self._lock:
                if self._saturate:
                    self._saturate -= 1
                    c0 = self._saturate_code
        mlo, mhi = self.mon_range
        c1 = dp.volts_to_code(rig.applied_voltage_V * self.mon_ratio, mlo, mhi)
        if not self._pend:
            self._pend_first = j
        if self.channels > 1:
            self._pend += (c0, c1)
        else:
            self._pend.append(c0)
        if c0 in (CODE_MAX, CODE_MIN):
            self._pend_sat = True
        self.k = j + 1
        self.stats.samples += 1

    def _state_flags(self) -> int:
        f = Flag.NONE
        if self.armed:
            f |= Flag.ARMED
        if self.streaming:
            f |= Flag.STREAMING
        if self.tripped:
            f |= Flag.WATCHDOG_TRIPPED
        if self.limit_code is not None:
            f |= Flag.LIMITS_SET
        return int(f)

    def _send(self, ftype: int, idx: int, n: int, payload: bytes, flags: int | None = None
              ) -> None:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        f = self._state_flags() if flags is None else flags
        self._tx += dp.encode_frame(ftype, seq, idx, n, f, payload)

    def _send_status(self) -> None:
        st = self.stats
        body = dp.Status(st.watchdog_trips, st.rx_frames, st.rx_errors, st.late_outputs,
                         st.clamped_outputs, st.tx_overruns, self.dac_code,
                         self.limit_code if self.limit_code is not None else self.zero_code,
                         self.watchdog_ms, self.effective_delay)
        self._send(T.STATUS, self.k, 0, body.pack())
        self._next_status = time.monotonic() + STATUS_PERIOD_S

    def _emit_data(self) -> None:
        codes, first = self._pend, self._pend_first
        n = len(codes) // self.channels
        self._pend = []
        flags = self._state_flags()
        if self._echo:
            flags |= Flag.ECHO_VALID
        if self._late_flag:
            flags |= Flag.OUTPUT_LATE
        if self._clamp_flag:
            flags |= Flag.OUTPUT_CLAMPED
        if self._pend_sat:
            flags |= Flag.ADC_SATURATED
        if self._overrun_flag:
            flags |= Flag.TX_OVERRUN
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        payload = dp.data_payload(self.channels, self.applied_tag if self._echo else 0,
                                  self.applied_slot if self._echo else 0, self.dac_code, codes)
        raw = bytearray(dp.build_raw(T.DATA, seq, first, n, flags, payload))
        with self._lock:
            drop = self._drop > 0
            corrupt = not drop and self._corrupt > 0
            if drop:
                self._drop -= 1
            elif corrupt:
                self._corrupt -= 1
        if drop or corrupt:
            self._undelivered.append((first, first + n - 1))
        if drop:
            self.stats.frames_dropped += 1
            self.stats.samples_dropped += n
            return
        if corrupt:
            raw[dp.HEADER.size + 3] ^= 0x01  # a bit of out_tag: CRC fails, nothing else
            self.stats.frames_corrupted += 1
            self.stats.samples_corrupted += n
        if len(self._tx) > TX_LIMIT:
            self.stats.tx_overruns += 1
            self._overrun_flag = True
            return
        self._late_flag = self._clamp_flag = self._pend_sat = self._overrun_flag = False
        self._tx += dp.wrap(bytes(raw))
        self.stats.data_frames += 1

    def _service(self, now: float) -> None:
        with self._lock:
            disconnect, self._disconnect_req = self._disconnect_req, None
            trip, self._trip_req = self._trip_req, False
            garbage, self._garbage = bytes(self._garbage), bytearray()
        if disconnect is not None:
            self._do_disconnect(now, disconnect)
        if self._master is None:
            if self._reopen_at is not None and now >= self._reopen_at:
                self._reopen_at = None
                self._open_pty()
                self._last_rx = now
            return
        if garbage:
            self._tx += garbage
        if self.streaming:
            self._generate(now)
        if trip or (self.armed and now - self._last_rx > self.watchdog_ms * 1e-3):
            self._trip()
        if not self.streaming and now >= self._next_heartbeat:
            self._send(T.HEARTBEAT, self.k, 0, b"")
            self._next_heartbeat = now + HEARTBEAT_PERIOD_S
        if now >= self._next_status and self.streaming:
            self._send_status()

    def _trip(self) -> None:
        self._disarm()
        self.tripped = True
        self.trip_sample = self.k
        self.stats.watchdog_trips += 1
        self._send_status()

    def _generate(self, now: float) -> None:
        stalled = self._stalled(now)
        if self.lockstep:
            if stalled:
                return
            for _ in range(4 * self.block):
                if not self._gate_open():
                    if self._blocked_since is None:
                        self._blocked_since = now
                    if now - self._blocked_since < self.lockstep_timeout_s:
                        break
                    self.stats.lockstep_timeouts += 1
                self._blocked_since = None
                self._tick()
                if len(self._pend) >= self.block * self.channels:
                    self._emit_data()
            if self._pend and not self._gate_open():
                self._emit_data()
            return
        due = self._rt_k0 + int((now - self._rt_t0) / self.period_s)
        self._rt_last = now
        while self.k < due:
            self._tick()
            if len(self._pend) >= self.block * self.channels:
                self._emit_data()

    def _do_disconnect(self, now: float, reconnect_after_s: float) -> None:
        self.stats.disconnects += 1
        self._disarm()  # the cable is gone: HV off at once
        self.streaming = False
        self._pend.clear()
        self._close_pty()
        self._reopen_at = now + reconnect_after_s if reconnect_after_s >= 0.0 else None


def main(argv: Sequence[str] | None = None) -> int:
    """``gripperd emulate``: run the DAQ emulator on a pty and print the path to open."""
    from gripperd.config import CONFIG_DIR, ConfigError, load_config

    ap = argparse.ArgumentParser(
        prog="gripperd emulate",
        description="emulate the bench DAQ on a pty (docs/daq-protocol.md)")
    ap.add_argument("--config", type=Path, default=CONFIG_DIR / "rig.toml")
    ap.add_argument("--link", type=Path, default=None,
                    help="keep this symlink pointing at the pty (e.g. /tmp/gripperd-daq)")
    ap.add_argument("--delay", type=int, default=0, help="transport delay in samples")
    ap.add_argument("--lockstep", action="store_true",
                    help="run as fast as the host answers instead of 20 kHz real time")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--noise", choices=("paper", "worst_case", "none"), default=None)
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"gripperd emulate: error: {'; '.join(str(exc).splitlines())}", file=sys.stderr)
        return 2
    emu = DaqEmulator(cfg, delay_samples=args.delay, lockstep=args.lockstep, link=args.link,
                      seed=args.seed, noise_profile=args.noise)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    print(emu.port, flush=True)
    emu.start()
    try:
        while not done.wait(0.5) and emu.error is None:
            pass
    finally:
        emu.stop()
    if emu.error is not None:
        print(f"gripperd emulate: error: {emu.error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

