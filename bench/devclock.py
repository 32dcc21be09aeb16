"""The bench path of `make bench`: the device-clock loop through the real DAQ driver code.

* ``ScriptedLink``: an in-process pyserial stand-in, no pty and no second process.  It answers
  the handshake (IDENTIFY, CONFIGURE, SET_LIMITS, START, ARM, ...), hands out DATA frames that
  were COBS-encoded before the run (one per blocking read, or one per OUTPUT/HEARTBEAT the host
  writes, as a device that is just ahead of the host) and swallows the OUTPUT frames.  What is
  measured against it is the driver's own cost: read and decode, the tick, encode and write.
* the lockstep emulator (``gripperd.drivers.emulator.DaqEmulator(cfg, lockstep=True)`` behind
  `gripperd emulate --lockstep`, in its own process, over a pty): the whole bench path.
* the driver before the cheap data path (``BASELINE_REV``, taken from git into a temporary
  package) against the same scripted link: before/after in one run.

Per tick: the time between two successive returns of the clock's ``wait`` is the whole tick
(wait with its refill, read, supervisor tick, write, telemetry row).  The simulated-rig path
without plant (a null rig) is measured with the same instrumentation, the same design and in
the same run: the ratio is the figure that carries across machines.
"""

from __future__ import annotations

import atexit
import contextlib
import gc
import importlib.util
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from gripperd import allocations
from gripperd.config import Config, load_config
from gripperd.drivers import daq_core
from gripperd.drivers import daq_protocol as dp
from gripperd.drivers.daq import CATCH_UP_MAX_S
from gripperd.drivers.daq_protocol import CODE_MAX, Opcode
from gripperd.drivers.daq_protocol import DeviceFlag as Flag
from gripperd.drivers.daq_protocol import FrameType as T
from gripperd.drivers.hal import InterferometerStatus, Rig
from gripperd.drivers.hvamp import AnalogHVAmp, PyAnalogHVAmp
from gripperd.drivers.sios import AbsentInterferometer
from gripperd.harness import LockstepHarness
from gripperd.supervisor import State

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.toml"
BASELINE_REV = "bb8c955"
"""The last commit with the per-sample data path (lists per sample, Python COBS, Frame objects):
the 'before' of the data-path figures."""
US = 1e6
STREAM_FLAGS = int(Flag.ARMED | Flag.STREAMING | Flag.LIMITS_SET | Flag.ECHO_VALID)


_SCRATCH: Path | None = None


def scratch(prefix: str) -> Path:
    """A fresh directory for a bench run's files (configurations, sockets, logs, the baseline
    driver), under one per process that is removed when the process exits
    (``GRIPPERD_BENCH_KEEP=1`` keeps it, to read a failed run's logs)."""
    global _SCRATCH
    if _SCRATCH is None:
        _SCRATCH = Path(tempfile.mkdtemp(prefix="gripperd-bench-"))
        if not os.environ.get("GRIPPERD_BENCH_KEEP"):
            atexit.register(shutil.rmtree, _SCRATCH, ignore_errors=True)
    return Path(tempfile.mkdtemp(prefix=prefix, dir=_SCRATCH))


def unscratched(text: str) -> str:
    """``text`` with this process's scratch directory written as ``<scratch>`` (a report names
    no path of the machine it ran on)."""
    return text if _SCRATCH is None else text.replace(str(_SCRATCH), "<scratch>")


# ----------------------------------------------------------------------------- the scripted link
class ScriptedLink:
    """A DAQ as a pyserial port, in-process: commands answered, DATA frames pre-encoded."""

    def __init__(self, *, block: int, frames: int, delay: int = 8, vout_code: int = 0,
                 mon_code: int = -20000, start_idx: int = 1000, rate_Hz: int = 20000,
                 adc0: tuple[float, float] = (0.0, 5.0), dac: tuple[float, float] = (0.0, 10.0),
                 host_paced: bool = False) -> None:
        self.block, self.n_frames, self.delay = block, frames, delay
        self.vout_code, self.mon_code = vout_code, mon_code
        self.k = start_idx
        self.identity = dp.Identity(2, (1, 0), rate_Hz, 121, 64, 1, dac, CODE_MAX, "scripted",
                                    (adc0, (0.0, 10.0)),
                                    dp.CAP_HOST_PACED if host_paced else 0)
        self.seq = 0
        self.rx = b""
        self.decoder = dp.Decoder()
        self.stream: list[bytes] = []
        self.pos = 0
        self.streaming = False
        self.is_open = True
        self.outputs_swallowed = 0

    def __call__(self, **_: Any) -> ScriptedLink:  # the serial factory: 'open' the port
        return self

    def _send(self, t: int, payload: bytes) -> None:
        self.rx += dp.encode_frame(t, self.seq, self.k, 0, STREAM_FLAGS & ~int(Flag.ECHO_VALID),
                                   payload)
        self.seq = (self.seq + 1) & 0xFFFF

    def _encode_stream(self) -> None:
        """Every DATA frame of the run, encoded before it starts (samples from index k)."""
        b, d = self.block, self.delay
        codes = [self.vout_code, self.mon_code] * b
        out = []
        k, seq = self.k, self.seq
        for _ in range(self.n_frames):
            payload = dp.data_payload(2, k - d, k, -20000, codes)
            out.append(dp.encode_frame(T.DATA, seq, k, b, STREAM_FLAGS, payload))
            k += b
            seq = (seq + 1) & 0xFFFF
        self.stream, self.pos = out, 0

    def _release(self) -> None:
        if self.streaming and not self.rx and self.pos < len(self.stream):
            self.rx = self.stream[self.pos]
            self.pos += 1

    # ---- pyserial surface
    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def read(self, size: int = 1) -> bytes:
        if not self.rx:
            self._release()  # the host blocks: the next block arrives
        out, self.rx = self.rx[:size], self.rx[size:]
        return out

    def write(self, data: bytes) -> int:
        t = data[2]  # COBS keeps ver and type as the first two data bytes (neither is 0)
        if (t == 0x02 or t == 0x06) and data.count(0) == 1:  # one OUTPUT or HEARTBEAT frame
            self.outputs_swallowed += 1
            self._release()
            return len(data)
        for f in self.decoder.feed(data):
            if f.type == T.CMD:
                c = dp.parse_cmd(f)
                if c.opcode == Opcode.IDENTIFY:
                    self._send(T.ID, self.identity.pack())
                elif c.opcode == Opcode.START:
                    self.streaming = True
                    self._encode_stream()
                elif c.opcode == Opcode.STOP:
                    self.streaming = False
                self._send(T.ACK, dp.ack_payload(c.req_id, c.opcode, 0))
            elif f.type in (T.OUTPUT, T.HEARTBEAT):
                self._release()
        return len(data)

    def reset_input_buffer(self) -> None:
        self.rx = b""

    def close(self) -> None:
        self.is_open = False


# ----------------------------------------------------------------------------- rigs
def rig_config(block: int, port: str = "scripted") -> Config:
    """config/rig.toml with ``block``-sample DATA frames on ``port``."""
    tmp = scratch("bench-")
    path = tmp / f"rig-{block}.toml"
    path.write_text(f'extends = "{RIG}"\n[hardware.daq]\nport = "{port}"\n'
                    f"block_samples = {block}\n[hardware.interferometer]\n"
                    'library_path = "absent.so"\n[rt]\nenabled = false\n'
                    # the scripted link runs faster than real time: its lateness is not a
                    # figure, and a preempted bench process must not end the grip
                    "[loop]\nlate_ticks_fault = 1000000000\n")
    return load_config(path)


def gripping(cfg: Config) -> LockstepHarness:
    """The simulated rig of ``cfg`` gripping 10 uN (the design and state the ticks run with)."""
    b = LockstepHarness.build(cfg, 0)
    b.engine.sup.cmd_grip(10e-6)
    b.run_until(lambda: b.engine.sup.state == State.GRIP, 2.0, "GRIP")
    b.run(2000)
    return b


def driver_rig(cfg: Config, link: Any, daq_mod: Any = None,
               core: str = "default") -> tuple[Rig, Any]:
    """The bench rig's clock, readout and amplifier on ``link`` (a serial factory), through
    ``daq_mod`` (drivers.daq, or the baseline's), on its default core or ("python") the
    Python one."""
    baseline = daq_mod is not None  # the old driver: with the amplifier's Python write, as then
    if daq_mod is None:
        from gripperd.drivers import daq as daq_mod
    hw = cfg.hardware
    hv_max = min(cfg.limits.voltage_max_V, hw.amplifier.rated_max_V)
    cls = daq_mod.PySerialDaq if core == "python" else daq_mod.SerialDaq
    daq = cls(hw.daq, hv_max_V=hv_max,
                            gain_V_per_V=hw.amplifier.gain_V_per_V,
                            adc_range_V=(cfg.readout.adc_min_V, cfg.readout.adc_max_V),
                            serial_factory=link)
    d = daq.connect()
    if d != cfg.design.transport_delay_samples:
        raise RuntimeError(f"transport delay {d}, design {cfg.design.transport_delay_samples}")
    amp_cls = PyAnalogHVAmp if core == "python" or baseline else AnalogHVAmp
    amp = amp_cls(daq, gain_V_per_V=hw.amplifier.gain_V_per_V,
                  max_voltage_V=min(cfg.limits.voltage_max_V, hw.amplifier.rated_max_V),
                  slew_V_per_s=hw.amplifier.slew_V_per_s,
                  monitor_V_per_V=hw.amplifier.monitor_V_per_V)
    clock = daq_mod.DeviceClock(daq)
    if not hasattr(clock, "late_after_s"):  # the baseline driver predates the HAL's field
        clock.late_after_s = clock.period_s
    return Rig(clock, daq_mod.DaqReadout(daq), amp, AbsentInterferometer(), name="bench"), daq


class _NullClock:
    lockstep = True
    period_s = 5e-5
    late_after_s = 5e-5

    def __init__(self) -> None:
        self.k = -1

    def wait(self) -> int:
        self.k += 1
        return self.k

    def lateness_s(self) -> float:
        return 0.0


class _Const:
    """A readout, amplifier and interferometer that cost nothing: a constant Vout, writes
    dropped, the displacement 0 (the null rig: the tick's own cost, no plant, no driver)."""

    adc_min_V, adc_max_V = 0.0, 5.0
    max_voltage_V = 200.0
    enabled = True

    def __init__(self, v: float) -> None:
        self.v = v

    def read_vout(self) -> float:
        return self.v

    def write_voltage(self, v: float) -> None:
        pass

    def enable(self) -> None:
        pass

    def disable(self) -> None:
        pass

    def read_monitor(self) -> float:
        return math.nan

    def read_displacement(self) -> float:
        return 0.0

    def status(self) -> InterferometerStatus:
        return InterferometerStatus.OK


def null_rig(vout: float) -> Rig:
    """The null rig used by every 'no plant' figure of make bench."""
    c = _Const(vout)
    return Rig(_NullClock(), c, c, c, name="null")  # type: ignore[arg-type]



# ----------------------------------------------------------------------------- measuring
@contextlib.contextmanager
def frozen_gc():
    """As the daemon before its loop (gripperd.rt.freeze_gc): collect, freeze, collector off."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def run_stamped(engine: Any, n: int, held: list[int] | None = None,
                collect: bool = True) -> np.ndarray:
    """Run ``n`` ticks with a time stamp at every entry of the clock's ``wait``; returns the n
    whole-tick durations in ns (stamp i+1 - stamp i).  The collector is frozen and off, as in
    the daemon (``collect`` False: the caller did that, and the collector's pause would come
    between two ticks of a device that watches the host).  ``held``: gets the memory blocks
    allocated and still held after the run (``sys.getallocatedblocks``: the stamps, the
    telemetry blocks, and whatever the rig kept)."""
    rig = engine.rig
    inner = rig.clock.wait
    stamps = [0] * (n + 1)
    it = iter(range(n + 1))
    now = time.perf_counter_ns

    class Stamped:  # the clock with a stamp at each wait
        lockstep = rig.clock.lockstep
        period_s = rig.clock.period_s
        late_after_s = rig.clock.late_after_s
        lateness_s = rig.clock.lateness_s

        @staticmethod
        def wait() -> int:
            stamps[next(it)] = now()
            return inner()

    engine.rig = Rig(Stamped(), rig.readout, rig.amplifier, rig.interferometer, name=rig.name)
    try:
        with frozen_gc() if collect else contextlib.nullcontext():
            blocks = sys.getallocatedblocks()
            engine.run(n)
            stamps[n] = now()
            if held is not None:
                held.append(sys.getallocatedblocks() - blocks)
    finally:
        engine.rig = rig
    return np.diff(np.array(stamps, dtype=np.int64))


def count_allocations(engine: Any, n: int, link: Any = None) -> float | None:
    """Allocator calls a tick over ``n`` ticks of ``engine`` (gripperd.allocations: this
    thread's, the collector off); with ``link``, its read and write left out (the scripted link
    stands in for the operating system's side of a port).  None without the counter."""
    if allocations.counter() is None:
        return None
    if link is not None:
        link.read, link.write = allocations.uncounted(link.read), allocations.uncounted(link.write)
    try:
        calls = allocations.count(lambda: engine.run(n))
    finally:
        if link is not None:
            del link.read, link.write  # the class's methods again
    return calls / n


def figures(ns: np.ndarray) -> dict[str, float]:
    q = np.percentile(ns, [50, 99, 99.9])
    return {"p50_s": q[0] * 1e-9, "p99_s": q[1] * 1e-9, "p999_s": q[2] * 1e-9,
            "max_s": float(ns.max()) * 1e-9, "mean_s": float(ns.mean()) * 1e-9}


def per_block(ns: np.ndarray, block: int, phase: int) -> np.ndarray:
    """Tick durations summed over each whole block (its refill tick first) / block."""
    ns = ns[phase:]
    m = len(ns) // block
    return ns[:m * block].reshape(m, block).sum(axis=1) / block


def bench_null(cfg: Config, n: int, blocks: tuple[int, ...] = (1, 4, 20)) -> dict[str, Any]:
    """The simulated-rig path without plant, with the bench design, instrumented the same way;
    ``block``: its ticks summed over blocks of each size as the bench path's are (the same
    aggregation on both sides of a ratio)."""
    b = gripping(cfg)
    eng = b.engine
    eng.rig = null_rig(b.rig.readout.read_vout())
    held: list[int] = []
    run_stamped(eng, n // 10)
    ns = run_stamped(eng, n, held)
    run_stamped(eng, n // 10, held)  # held again: the growth of a tenth as many ticks
    out = {"tick": figures(ns), "block": {blk: figures(per_block(ns, blk, 0)) for blk in blocks},
           "held_blocks": held, "allocs_per_tick": count_allocations(eng, n // 2)}
    assert eng.sup.state == State.GRIP
    return out


def bench_scripted(cfg: Config, n: int, block: int, daq_mod: Any = None,
                   core: str = "default") -> dict[str, Any]:
    """The whole tick through the driver against the scripted link (``core`` "python": the
    driver on its Python core, drivers/daq_core.py)."""
    b = gripping(cfg)
    eng = b.engine
    vout = b.rig.readout.read_vout()
    # what the run takes, and what the first refill reads through (the link always has the next
    # frame ready: the driver's catch-up ends on its sample bound, daq.CATCH_UP_MAX_S)
    catch_up = round(CATCH_UP_MAX_S * cfg.loop.rate_Hz)
    frames = (3 * n + 2 * n // 10 + 4000 + catch_up) // block + 100
    link = ScriptedLink(block=block, frames=frames, delay=cfg.design.transport_delay_samples,
                        vout_code=dp.volts_to_code(vout, cfg.readout.adc_min_V,
                                                   cfg.readout.adc_max_V))
    rig, daq = driver_rig(cfg, link, daq_mod, core)
    eng.rig = rig
    eng.sup.amp = rig.amplifier
    rig.amplifier.enable()
    held: list[int] = []
    run_stamped(eng, n // 10)  # warm; the ARM acknowledged
    phase = (block - daq._j - 1) % block if hasattr(daq, "_j") else (block - daq._i - 1) % block
    ns = run_stamped(eng, n, held)
    run_stamped(eng, n // 10, held)  # held again: the growth of a tenth as many ticks
    allocs = count_allocations(eng, n // 2, link)
    st = daq.stats
    assert eng.sup.state == State.GRIP, (State(eng.sup.state).name, eng.sup.fault.name)
    assert eng.driver_errors == 0 and st.lost_samples == 0
    return {"block": block, "tick": figures(ns), "block_tick": figures(per_block(ns, block, phase)),
            "output_frames": st.output_frames, "late_ticks": eng.late_ticks,
            "armed": daq.armed, "crc_errors": st.crc_errors, "held_blocks": held,
            "allocs_per_tick": allocs}


def baseline_daq(rev: str = BASELINE_REV) -> Any | None:
    """drivers/daq.py (with its protocol and codec) as of ``rev``, imported as a separate
    package; None when git or the revision is not available."""
    tmp = scratch("baseline-")
    pkg = tmp / "baseline_drivers"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in ("daq", "daq_protocol", "cobs"):
        try:
            src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:drivers/{name}.py"],
                                 capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
        for mod in ("daq_protocol", "cobs"):
            src = src.replace(f"from drivers.{mod} ", f"from baseline_drivers.{mod} ")
        src = src.replace("from drivers import daq_protocol", "from baseline_drivers import "
                          "daq_protocol")
        (pkg / f"{name}.py").write_text(src)
    sys.path.insert(0, str(tmp))
    try:
        spec = importlib.util.find_spec("baseline_drivers.daq")
        assert spec is not None
        return importlib.import_module("baseline_drivers.daq")
    finally:
        sys.path.remove(str(tmp))


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM (the daemon ramps down and exits), SIGKILL if it has not within ``timeout_s``."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()


# ----------------------------------------------------------------------------- the emulator
@contextlib.contextmanager
def emulator(block: int):
    """`gripperd emulate --lockstep` in its own process; yields the rig config pointing at it."""
    tmp = scratch("emu-")
    link = tmp / "daq"
    proc = subprocess.Popen([sys.executable, "-m", "gripperd.cli", "emulate", "--config",
                             str(RIG), "--link", str(link), "--lockstep"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(400):
            if link.exists() or proc.poll() is not None:
                break
            time.sleep(0.05)
        if not link.exists():
            err = proc.stderr.read() if proc.stderr else ""
            raise RuntimeError(f"the emulator did not start: {err}")
        yield rig_config(block, str(link)), proc
    finally:
        stop_process(proc)


def bench_emulator(n: int, block: int) -> dict[str, Any]:
    """The whole tick through the driver, the pty and the lockstep emulator (a second
    process: its plant, firmware core and pty I/O are in the tick)."""
    with emulator(block) as (cfg, _proc):
        b = gripping(cfg)
        eng = b.engine
        import serial

        rig, daq = driver_rig(cfg, serial.Serial)
        try:
            eng.rig = rig
            eng.sup.amp = rig.amplifier
            with frozen_gc():  # once, before HV is armed: the firmware's watchdog watches the gaps
                rig.amplifier.enable()
                run_stamped(eng, n // 10, collect=False)
                phase = (block - daq._j - 1) % block
                t0 = time.perf_counter()
                ns = run_stamped(eng, n, collect=False)
                wall = time.perf_counter() - t0
                allocs = count_allocations(eng, n // 2)
            st = daq.stats
            return {"block": block, "tick": figures(ns),
                    "block_tick": figures(per_block(ns, block, phase)),
                    "ticks_per_s": n / wall, "lost_samples": st.lost_samples,
                    "crc_errors": st.crc_errors, "driver_errors": eng.driver_errors,
                    "state": State(eng.sup.state).name, "fault": eng.sup.fault.name,
                    "driver_error": eng.last_driver_error, "allocs_per_tick": allocs,
                    "port_fd": daq._port_fd >= 0, "steady_refills": daq._steady_refills,
                    "reads": st.reads}
        finally:
            with contextlib.suppress(Exception):
                daq.close()


def bench_all(n: int, blocks: tuple[int, ...] = (1, 4, 20), emu_n: int | None = None,
              log: Any = print) -> dict[str, Any]:
    """Every bench-path figure of one run (see the module docstring)."""
    out: dict[str, Any] = {"blocks": list(blocks)}
    cfg4 = rig_config(4)
    log("  the simulated-rig path without plant, bench design ...")
    out["null"] = bench_null(cfg4, n, blocks)
    base = baseline_daq()
    out["scripted"], out["python_core"], out["baseline"], out["emulator"] = {}, {}, {}, {}
    for blk in blocks:
        cfg = rig_config(blk)
        log(f"  scripted link, {blk}-sample blocks ...")
        out["scripted"][blk] = bench_scripted(cfg, n, blk)
        if daq_core.CORE == "c":
            log(f"  scripted link, {blk}-sample blocks, the driver's Python core ...")
            out["python_core"][blk] = bench_scripted(cfg, n // 2, blk, core="python")
        if base is not None:
            log(f"  scripted link, {blk}-sample blocks, the driver of {BASELINE_REV} ...")
            out["baseline"][blk] = bench_scripted(cfg, n // 4, blk, base)
    for blk in blocks if emu_n != 0 else ():
        log(f"  lockstep emulator over a pty, {blk}-sample blocks ...")
        try:
            out["emulator"][blk] = bench_emulator(emu_n or n // 4, blk)
        except Exception as exc:  # reported, not fatal: the emulator is someone else's moving part
            out["emulator"][blk] = {"block": blk,
                                     "error": unscratched(f"{type(exc).__name__}: {exc}")}
    out["baseline_rev"] = BASELINE_REV if base is not None else None
    out["core"] = daq_core.CORE
    return out


def _fmt(x: float) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x * US:.2f}"


if __name__ == "__main__":  # a quick look: python bench/devclock.py
    res = bench_all(20000, emu_n=5000, log=lambda s: print(s, file=sys.stderr))
    nt = res["null"]["tick"]
    print(f"null tick p50 {_fmt(nt['p50_s'])} p99 {_fmt(nt['p99_s'])} us")
    for kind in ("scripted", "baseline", "emulator"):
        for blk, r in res[kind].items():
            if "error" in r:
                print(kind, blk, r["error"])
                continue
            t, bt = r["tick"], r["block_tick"]
            print(f"{kind:9s} {blk:3d}: tick p50 {_fmt(t['p50_s'])} p99 {_fmt(t['p99_s'])} "
                  f"p99.9 {_fmt(t['p999_s'])} max {_fmt(t['max_s'])} | per block/n p50 "
                  f"{_fmt(bt['p50_s'])} p99 {_fmt(bt['p99_s'])} | mean {_fmt(t['mean_s'])}")
