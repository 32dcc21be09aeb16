"""The DAQ emulator: the DAQ firmware (``firmware/``, the C core a real board runs) on a pty,
behind the simulated rig ``SimRig``.

``DaqEmulator`` opens a pty pair (``os.openpty``); the host opens the slave path (or ``link``,
a symlink kept pointing at the current slave, like a udev ``/dev/serial/by-id`` name) with
pyserial exactly as it would open the real DAQ.  The firmware logic of docs/daq-protocol.md
(framing, commands, playout delay, echo, limits, watchdog, STATUS/HEARTBEAT, fault flags) is
not in this module: it is the C core, built for the host (``firmware/port/host``, loaded with
ctypes; ``firmware_library``) and driven here as a board would drive it.  This module is that
board: its sample timer, its ADC and DAC (the simulated plant, which stays Python), its
HV-enable line (the simulated amplifier), and its USB link (the pty).

Per sample tick j: the plant advances under the DAC code of [j-1, j) (``SimRig``), Vout
(channel 0) and the HV monitor (channel 1) are converted to codes and handed to the core's ISR
(``daq_isr_sample``), which returns, from ``daq_isr_output``, the DAC code for [j, j+1); the
core's main loop (``daq_poll``) runs after every finished block and whenever the host wrote.

Pacing: ``lockstep=False`` runs the sample clock at 20 kHz of real time (monotonic clock): the
ticks due are run, with the core's clock at each tick's own time, when a block completes or the
host wrote (the emulator sleeps until the next block is due, with 1 ns timer slack), then what
the host sent is handed to the core: an output counts from the tick after its arrival, as on
a board.  ``lockstep=True`` is a test mode that runs as fast as the host answers (ID caps
``HOST_PACED``): the output for slot j is chosen only once the host has answered sample j-D
(an OUTPUT tag or a HEARTBEAT index; ``daq_host_answered``), partial blocks are sent while it
waits, so the delay is exact whatever the host's speed.  In both modes the core's clock is
wall time, so its watchdog runs while the sample clock waits.

Fault injection (thread-safe, from the test), on the wire or the board, never in the core:
``drop_frames`` and ``corrupt_frames`` (DATA frames; one bit flipped after the CRC),
``inject_garbage``, ``stall`` (nothing sent; in real time the samples are still taken and
queue in the board's TX FIFO), ``disconnect`` (the pty closes: EIO on the host, the core sees a
link loss; a new pty behind ``link`` after ``reconnect_after_s``), ``saturate`` (Vout code on a
rail), ``trip_watchdog`` (the core's watchdog action now).

``main(argv)`` runs one in the foreground and prints the path to open (for ``gripperd emulate``).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import errno
import gc
import os
import select
import signal
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.cobs import CobsError, cobs_decode
from gripperd.drivers.daq_protocol import CODE_MAX, CODE_MIN
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.daq_protocol import FrameType as T
from gripperd.drivers.sim import SimRig

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
LIBRARY = FIRMWARE_DIR / "build" / "host" / "libdaqfw.so"
LIBRARY_ENV = "GRIPPERD_DAQFW_LIB"
"""Environment variable naming a prebuilt host library (then nothing is built)."""
WIRE_CHUNK = 16 * 1024
"""Bytes taken from the board's TX FIFO at a time for the pty."""
IDLE_POLL_S = 0.01
LOCKSTEP_WAIT_S = 0.005
SPIN_S = 30e-6  # real time: wake this much before a block is due, then spin to it (a wake-up
# from a sleep lands some 10-50 µs late on a virtual machine; the spin costs CPU at SCHED_FIFO)
MAX_CHANNELS = 2
_STREAMING, _ARMED, _TRIPPED, _LIMITS = (int(Flag.STREAMING), int(Flag.ARMED),
                                         int(Flag.WATCHDOG_TRIPPED), int(Flag.LIMITS_SET))
_MASK32 = 0xFFFFFFFF
PR_SET_TIMERSLACK = 29
REALTIME_PRIORITY = 85


# ------------------------------------------------------------------ the C core (host build)
class DaqIdentity(ctypes.Structure):
    """``daq_identity_t`` (firmware/include/daqfw/daq.h)."""

    _fields_ = [("sample_rate_hz", ctypes.c_uint32), ("serial", ctypes.c_uint32),
                ("max_block", ctypes.c_uint16), ("max_output_delay", ctypes.c_uint16),
                ("min_output_delay", ctypes.c_uint16), ("default_watchdog_ms", ctypes.c_uint16),
                ("caps", ctypes.c_uint16), ("dac_zero_code", ctypes.c_int16),
                ("dac_abs_max_code", ctypes.c_int16), ("n_channels", ctypes.c_uint8),
                ("dac_lo_v", ctypes.c_float), ("dac_hi_v", ctypes.c_float),
                ("ch_lo_v", ctypes.c_float * MAX_CHANNELS),
                ("ch_hi_v", ctypes.c_float * MAX_CHANNELS), ("name", ctypes.c_char * 16)]


class DecoderStats(ctypes.Structure):
    """``daq_decoder_stats_t`` (firmware/include/daqfw/proto.h)."""

    _fields_ = [(n, ctypes.c_uint32) for n in ("frames", "crc_errors", "cobs_errors",
                                                "malformed", "oversize", "resyncs",
                                                "bytes_dropped")]


_SNAPSHOT_U32 = ("counter", "flags")
_SNAPSHOT_I32 = ("dac_code", "limit_code", "zero_code")
_SNAPSHOT_REST = ("block_samples", "watchdog_ms", "output_delay", "channels", "stream_first",
                  "host_progress", "trip_idx", "echo_valid", "applied_tag", "applied_idx",
                  "rx_frames", "rx_errors", "late_outputs", "clamped_outputs", "tx_overruns",
                  "watchdog_trips", "outputs_received", "outputs_applied", "commands",
                  "data_frames", "samples", "faults", "tx_pending")


class DaqSnapshot(ctypes.Structure):
    """``daq_snapshot_t``: the core's counters and state."""

    _fields_ = ([(n, ctypes.c_uint32) for n in _SNAPSHOT_U32]
                + [(n, ctypes.c_int32) for n in _SNAPSHOT_I32]
                + [(n, ctypes.c_uint32) for n in _SNAPSHOT_REST]
                + [("decoder", DecoderStats)])


class HostBoard(ctypes.Structure):
    """``struct host_board`` (firmware/port/host/board_host.c): the emulated board's pins."""

    _fields_ = [("dac_code", ctypes.c_int32), ("hv_on", ctypes.c_int32),
                ("dac_writes", ctypes.c_uint32), ("hv_writes", ctypes.c_uint32),
                ("time_us", ctypes.c_uint32), ("irq_depth", ctypes.c_int32),
                ("irq_max_depth", ctypes.c_int32), ("irq_unbalanced", ctypes.c_int32)]


_LIB: ctypes.PyDLL | None = None
_LIB_LOCK = threading.Lock()


def _build_library() -> None:
    try:
        r = subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR), "host"], capture_output=True,
                           text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise RuntimeError(f"cannot build the DAQ firmware's host library ({exc}); a C "
                           "compiler and make are required") from None
    if r.returncode != 0:
        raise RuntimeError("building the DAQ firmware's host library failed (a C compiler is "
                           f"required):\n{r.stdout}{r.stderr}")


def firmware_library() -> ctypes.PyDLL:
    """The firmware core's host build, built first (``make -C firmware host``, a no-op when it
    is up to date) unless ``$GRIPPERD_DAQFW_LIB`` names one.  Loaded as a ``PyDLL``: the calls
    are a few microseconds and keep the GIL, so one emulator's core is never entered by two
    threads at once."""
    global _LIB
    with _LIB_LOCK:
        if _LIB is not None:
            return _LIB
        path = os.environ.get(LIBRARY_ENV)
        if not path:
            _build_library()
            path = str(LIBRARY)
        lib = ctypes.PyDLL(path)
        vp, u32, i = ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int
        size = ctypes.c_size_t
        sigs = {
            "host_size": ([], size), "host_identity_size": ([], size),
            "host_snapshot_size": ([], size), "host_decoder_size": ([], size),
            "host_init": ([vp, ctypes.POINTER(DaqIdentity), u32], None),
            "host_sample": ([vp, i, i], i), "host_output": ([vp], i),
            "host_flush_block": ([vp], None),
            "host_poll": ([vp], None), "host_poll_due_us": ([vp], u32),
            "host_answered": ([vp, ctypes.POINTER(u32)], i), "host_flags": ([vp], u32),
            "host_block_remaining": ([vp], u32), "host_link_down": ([vp], None),
            "host_watchdog_trip": ([vp], None),
            "host_snapshot": ([vp, ctypes.POINTER(DaqSnapshot)], None),
            "host_link_put": ([vp, ctypes.c_char_p, size], size),
            "host_link_peek": ([vp, ctypes.c_char_p, size], size),
            "host_link_drop": ([vp, size], None), "host_link_clear": ([vp], None),
        }
        for name, (args, res) in sigs.items():
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = args, res
        for name, struct in (("host_identity_size", DaqIdentity),
                             ("host_snapshot_size", DaqSnapshot)):
            if getattr(lib, name)() != ctypes.sizeof(struct):
                raise RuntimeError(f"{path}: {struct.__name__} does not match the C layout")
        _LIB = lib
        return lib


class FirmwareCore:
    """One DAQ firmware core on the host port: its board's pins (``board``), its link FIFOs,
    its ISR halves and main loop.  ``time_s`` sets the board's microsecond clock."""

    def __init__(self, identity: DaqIdentity, time_s: float) -> None:
        lib = firmware_library()
        self.lib = lib
        self._mem = ctypes.create_string_buffer(lib.host_size())
        self.h = ctypes.cast(self._mem, ctypes.c_void_p)
        self.board = HostBoard.from_buffer(self._mem)
        lib.host_init(self.h, ctypes.byref(identity), _us(time_s))
        self._peek = ctypes.create_string_buffer(WIRE_CHUNK)
        self._need = ctypes.c_uint32()

    def set_time(self, t_s: float) -> None:
        self.board.time_us = _us(t_s)

    def snapshot(self) -> DaqSnapshot:
        s = DaqSnapshot()
        self.lib.host_snapshot(self.h, ctypes.byref(s))
        return s

    def flags(self) -> int:
        return self.lib.host_flags(self.h)

    def poll(self) -> None:
        self.lib.host_poll(self.h)

    def poll_due_s(self) -> float:
        return self.lib.host_poll_due_us(self.h) * 1e-6

    def answered(self) -> tuple[bool, int]:
        ok = self.lib.host_answered(self.h, ctypes.byref(self._need))
        return bool(ok), self._need.value

    def put(self, data: bytes) -> None:
        """Hand bytes from the host to the link, running the main loop while its FIFO is full."""
        view = memoryview(data)
        while view:
            k = self.lib.host_link_put(self.h, bytes(view[:65536]), min(len(view), 65536))
            view = view[k:]
            self.poll()

    def take(self) -> bytes:
        """Up to WIRE_CHUNK bytes for the host, cut after the last complete frame (the whole
        chunk if it holds no delimiter), removed from the link's FIFO."""
        n = self.lib.host_link_peek(self.h, self._peek, WIRE_CHUNK)
        if not n:
            return b""
        data = ctypes.string_at(self._peek, n)
        end = data.rfind(b"\x00") + 1
        if end == 0 and n < WIRE_CHUNK:
            return b""  # half a frame: the core is still writing it
        data = data[:end] if end else data
        self.lib.host_link_drop(self.h, len(data))
        return data


def _us(t_s: float) -> int:
    return int(t_s * 1e6) & _MASK32


def _realtime_thread() -> None:
    """Best effort, for the calling thread (Linux): 1 ns timer slack, so that the emulator
    wakes at each block's time and not up to 50 us later, and SCHED_FIFO above the daemon's
    loop (``rt.priority`` 80), as the timer interrupt of a real board is above anything its
    host runs.  Without the privilege the emulator runs as it is."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)
    with contextlib.suppress(OSError, AttributeError, ValueError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))


# ------------------------------------------------------------------ the emulated board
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


_CORE_STATS = ("samples", "data_frames", "tx_overruns", "rx_frames", "rx_errors",
               "outputs_received", "outputs_applied", "late_outputs", "clamped_outputs",
               "watchdog_trips", "commands")


class DaqEmulator:
    """The emulated DAQ on a pty: the firmware core behind SimRig (see the module docstring)."""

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
        self.zero_code = CODE_MIN  # the DAC spans 0..input_max_V: 0 V is its lowest code
        ident = DaqIdentity(
            sample_rate_hz=round(cfg.loop.rate_Hz), serial=serial_number, max_block=max_block,
            max_output_delay=max_output_delay, min_output_delay=delay_samples,
            default_watchdog_ms=default_watchdog_ms,
            caps=dp.CAP_HOST_PACED if lockstep else 0, dac_zero_code=self.zero_code,
            dac_abs_max_code=dac_abs_max_code, n_channels=2, dac_lo_v=self.dac_range[0],
            dac_hi_v=self.dac_range[1], name=name.encode("ascii")[:16])
        for c, (lo, hi) in enumerate((self.adc_range, self.mon_range)):
            ident.ch_lo_v[c], ident.ch_hi_v[c] = lo, hi
        self._t0 = time.monotonic()  # power on: sample 0 is due now
        self.core = FirmwareCore(ident, self._t0)
        self._py = EmulatorStats()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = False
        self.error: BaseException | None = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        # the board
        self.k = 0  # the sample timer: index of the next sample (the core's counter)
        self._hv = False
        self._dac = self.zero_code
        self._output_due = False  # lockstep: sample k-1 is taken, its output not chosen yet
        self._undelivered: list[tuple[int, int]] = []
        self._blocked_since: float | None = None
        self._wire = bytearray()  # frames taken from the TX FIFO, not yet written to the pty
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

    # ------------------------------------------------------------------ the core's state
    def _flags(self) -> int:
        return self.core.flags()

    @property
    def armed(self) -> bool:
        return bool(self._flags() & _ARMED)

    @property
    def tripped(self) -> bool:
        return bool(self._flags() & _TRIPPED)

    @property
    def streaming(self) -> bool:
        return bool(self._flags() & _STREAMING)

    @property
    def dac_code(self) -> int:
        return self.core.snapshot().dac_code

    @property
    def limit_code(self) -> int | None:
        """The limits frame's ceiling, None before one was accepted."""
        s = self.core.snapshot()
        return s.limit_code if s.flags & _LIMITS else None

    @property
    def trip_sample(self) -> int:
        """The sample counter when the watchdog last tripped."""
        return self.core.snapshot().trip_idx

    @property
    def effective_delay(self) -> int:
        """The playout delay the core applies: max(its own, the host's)."""
        return self.core.snapshot().output_delay

    @property
    def stats(self) -> EmulatorStats:
        s = self.core.snapshot()
        with self._lock:
            out = EmulatorStats(**vars(self._py))
        for name in _CORE_STATS:
            setattr(out, name, getattr(s, name))
        return out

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
        """Run the board in a daemon thread."""
        self._stop = False
        self._thread = threading.Thread(target=self.run, name="daq-emulator", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Make ``run`` return soon (safe from a signal handler)."""
        self._stop = True
        self._wake()

    def stop(self) -> None:
        self.request_stop()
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
        """The firmware's watchdog action now (DAC to 0 V, HV off, latched, STATUS)."""
        with self._lock:
            self._trip_req = True
        self._wake()

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        """The board (blocks until ``stop``); an unexpected error ends it, kept in ``error``
        (the host then sees a stall)."""
        if not self.lockstep:
            _realtime_thread()
            # what exists now is never garbage: a full collection then scans only what the
            # board allocates later (a full one over the plant and the libraries takes tens of
            # ms, during which the sample clock would stand still)
            gc.collect()
            gc.freeze()
        try:
            self._loop()
        except BaseException as exc:  # keep it for the test or main() to report
            self.error = exc
            raise

    def _loop(self) -> None:
        core = self.core
        while not self._stop:
            now = time.monotonic()
            if not self.lockstep:
                now = self._spin_to_block(now)
                self._run_due_ticks(now)
                if self._master is not None and not self._stalled(now):
                    self._transmit()  # the block that just ended first: its latency is the host's
            core.set_time(now)
            self._service(now)
            if self._master is not None:
                self._receive()
            core.poll()
            self._sync_amplifier()
            if self.lockstep and not self._stalled(now):
                self._run_lockstep(now)
            if self._master is not None and not self._stalled(now):
                self._transmit()
            timeout = self._timeout(time.monotonic())
            rlist = [self._wake_r] if self._master is None else [self._wake_r, self._master]
            wlist = ([self._master] if self._master is not None and self._wire
                     and not self._stalled(now) else [])
            try:
                r, _, _ = select.select(rlist, wlist, [], timeout)
            except (OSError, ValueError):
                r = []
            if self._wake_r in r:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)

    def _block_due(self) -> float | None:
        """Real time: when the current block's last sample is due (None: not streaming)."""
        left = self.core.lib.host_block_remaining(self.core.h)
        return self._t0 + (self.k + left - 1) * self.period_s if left else None

    def _spin_to_block(self, now: float) -> float:
        """Woken ``SPIN_S`` early (``_timeout``): spin to the block's time, as the board's timer
        would fire on it (a wake-up from a sleep lands tens to hundreds of µs late)."""
        due = self._block_due()
        if due is None or not 0.0 < due - now <= SPIN_S:
            return now
        while now < due:
            now = time.monotonic()
        return now

    def _stalled(self, now: float) -> bool:
        return now < self._stall_until

    def _timeout(self, now: float) -> float:
        """Until the next thing to do: the core's timed work (watchdog, STATUS, HEARTBEAT),
        the next block (real time), the host's answer (lockstep), the end of a stall."""
        t = min(self.core.poll_due_s(), IDLE_POLL_S)
        if self._master is None:
            return t
        if self._stalled(now):
            t = min(t, self._stall_until - now)
        elif self.lockstep:
            if self.core.flags() & _STREAMING:
                t = min(t, 0.0 if self._may_tick() else LOCKSTEP_WAIT_S)
        else:
            due = self._block_due()
            if due is not None:  # wake just before the block's last sample is due
                t = min(t, due - SPIN_S - now)
        return max(0.0, t)

    def _receive(self) -> None:
        try:
            data = os.read(self._master, 65536)  # type: ignore[arg-type]
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no process holds the slave open: nothing to read
                return
            raise
        if data:
            self.core.put(data)

    def _transmit(self) -> None:
        """Move frames from the board's TX FIFO to the pty, through the wire's faults."""
        if len(self._wire) < WIRE_CHUNK:
            with self._lock:
                garbage, self._garbage = bytes(self._garbage), bytearray()
            data = self.core.take()
            if data and (self._drop or self._corrupt):
                data = self._wire_faults(data)
            self._wire += data + garbage
        if not self._wire:
            return
        try:
            n = os.write(self._master, self._wire)  # type: ignore[arg-type]
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:
                return
            raise
        del self._wire[:n]

    def _wire_faults(self, data: bytes) -> bytes:
        """Drop or corrupt the next DATA frames in these bytes (whole frames)."""
        out = bytearray()
        for part in data.split(b"\x00")[:-1]:
            raw = None
            if part and (self._drop or self._corrupt):
                with contextlib.suppress(CobsError):
                    raw = bytearray(cobs_decode(part))
            if raw is None or len(raw) < dp.HEADER.size + 6 or raw[1] != T.DATA:
                out += part + b"\x00"
                continue
            _, _, _, first, n, _ = dp.HEADER.unpack_from(raw)
            with self._lock:
                drop = self._drop > 0
                if drop:
                    self._drop -= 1
                else:
                    self._corrupt -= 1
                self._undelivered.append((first, n))
                if drop:
                    self._py.frames_dropped += 1
                    self._py.samples_dropped += n
                else:
                    self._py.frames_corrupted += 1
                    self._py.samples_corrupted += n
            if not drop:
                raw[dp.HEADER.size + 3] ^= 0x01  # a bit of out_tag: the CRC fails
                out += dp.wrap(bytes(raw))
        return bytes(out)

    # ------------------------------------------------------------------ the sample timer
    def _sync_amplifier(self) -> None:
        """The board's pins to the simulated amplifier: HV-enable line, DAC code."""
        b = self.core.board
        hv = bool(b.hv_on)
        amp = self.rig.amplifier
        if hv != self._hv:
            self._hv = hv
            if hv:
                amp.enable()
            else:
                amp.disable()
        code = b.dac_code
        if code != self._dac:
            self._dac = code
            lo, hi = self.dac_range
            amp.write_voltage(self.gain * dp.code_to_volts(code, lo, hi))

    def _sample(self) -> bool:
        """The plant advances under the DAC of [k-1, k); sample k to the core's ISR."""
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
        self.k += 1
        return bool(self.core.lib.host_sample(self.core.h, c0, c1))

    def _output(self) -> None:
        """The core's ISR chooses the DAC code for [k-1, k); the board writes it."""
        self.core.lib.host_output(self.core.h)
        self._sync_amplifier()

    def _run_due_ticks(self, now: float) -> None:
        """Real time: every tick whose time has come, the core's clock at the tick's time,
        its main loop after each finished block."""
        core, p, t0 = self.core, self.period_s, self._t0
        last = int((now - t0) / p)
        while self.k <= last:
            core.set_time(t0 + self.k * p)
            block = self._sample()
            self._output()
            if block:
                core.poll()
                self._sync_amplifier()

    def _may_tick(self) -> bool:
        """Lockstep: has the host answered what the next output needs (or was it lost)?"""
        if not self._output_due:
            return True
        ok, need = self.core.answered()
        return ok or any((need - a) & _MASK32 < n for a, n in self._undelivered)

    def _run_lockstep(self, now: float) -> None:
        core = self.core
        for _ in range(4 * max(1, core.snapshot().block_samples)):
            if not core.flags() & _STREAMING:
                self._output_due = False
                break
            if self._output_due:
                if not self._may_tick():
                    if self._blocked_since is None:
                        self._blocked_since = now
                    if now - self._blocked_since < self.lockstep_timeout_s:
                        core.lib.host_flush_block(core.h)  # let the host see the sample
                        break
                    with self._lock:
                        self._py.lockstep_timeouts += 1
                self._blocked_since = None
                self._output()
                self._output_due = False
            if self._sample():
                core.poll()
                self._sync_amplifier()
            self._output_due = True
        core.poll()
        self._sync_amplifier()

    # ------------------------------------------------------------------ board events
    def _service(self, now: float) -> None:
        with self._lock:
            disconnect, self._disconnect_req = self._disconnect_req, None
            trip, self._trip_req = self._trip_req, False
        if disconnect is not None:
            self._do_disconnect(now, disconnect)
        if self._master is None and self._reopen_at is not None and now >= self._reopen_at:
            self._reopen_at = None
            self.core.lib.host_link_clear(self.core.h)
            self._open_pty()
        if trip:
            self.core.lib.host_watchdog_trip(self.core.h)
            self._sync_amplifier()

    def _do_disconnect(self, now: float, reconnect_after_s: float) -> None:
        with self._lock:
            self._py.disconnects += 1
        core = self.core
        core.lib.host_link_down(core.h)  # the cable is gone: HV off at once, no stream
        self._sync_amplifier()
        self._output_due = False
        self._close_pty()
        core.lib.host_link_clear(core.h)
        self._wire.clear()
        self._reopen_at = now + reconnect_after_s if reconnect_after_s >= 0.0 else None


def main(argv: Sequence[str] | None = None) -> int:
    """``gripperd emulate``: run the DAQ emulator on a pty and print the path to open."""
    from gripperd.config import CONFIG_DIR, ConfigError, load_config

    ap = argparse.ArgumentParser(
        prog="gripperd emulate",
        description="emulate the bench DAQ on a pty (docs/daq-protocol.md): the DAQ firmware "
                    "(firmware/, host build) behind the simulated rig")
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
    try:
        emu = DaqEmulator(cfg, delay_samples=args.delay, lockstep=args.lockstep,
                          link=args.link, seed=args.seed, noise_profile=args.noise)
    except RuntimeError as exc:  # the firmware's host library could not be built
        print(f"gripperd emulate: error: {exc}", file=sys.stderr)
        return 1
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: emu.request_stop())
    print(emu.port, flush=True)
    # the board runs in this, the only, thread: no other Python thread can hold the GIL when
    # its (real-time priority) timer is due
    with contextlib.suppress(Exception):
        emu.run()
    emu.stop()
    if emu.error is not None:
        print(f"gripperd emulate: error: {emu.error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
