"""`gripperd run`: the 20 kHz loop on the host clock with its ZeroMQ command and telemetry sockets.

One Python thread does everything (docs/architecture.md, "One thread"): the loop runs
``poll_every_ticks`` ticks at a time; between two chunks, inside the same tick's slack, it polls
the ROUTER socket without blocking (``Poller.poll(0)``, at most ``max_commands_per_poll``
requests), publishes the status topic when due, and renders the supervisor's events as log
lines.  Telemetry blocks leave from the engine's hand-off with a copying, non-blocking
single-frame send.  libzmq's own I/O threads are created before the loop thread is made
real-time, so they keep the normal policy.

SIGTERM and SIGINT ramp the actuator to 0 V (RELEASE) and exit 0.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import zmq

from drivers.bench import build_rig
from drivers.hal import Rig
from gripperd import __version__, log
from gripperd.clocks import Histogram, HostClock
from gripperd.commands import BY_NAME
from gripperd.config import Config, ConfigError
from gripperd.endpoints import default_command_endpoint, default_telemetry_endpoint
from gripperd.engine import LoopEngine
from gripperd.messages import (
    ProtocolError,
    encode_status,
    encode_telemetry,
    parse_request,
    reply_error,
    reply_ok,
)
from gripperd.report import design_report
from gripperd.rt import Hardening, freeze_gc, harden
from gripperd.sdnotify import Notifier
from gripperd.security import KeyError_, LoopAuthenticator, load_secret, make_curve_server
from gripperd.supervisor import CommandError, State, Supervisor
from gripperd.telemetry import BASE_FIELDS, field_names

LOOPBACK = {"127.0.0.1", "localhost", "::1", "[::1]"}


def _num(x: float) -> float | None:
    """JSON has no NaN: a non-finite figure is reported as null."""
    return x if x == x and x not in (float("inf"), float("-inf")) else None


def _endpoint_path(endpoint: str) -> Path | None:
    return Path(endpoint[len("ipc://"):]) if endpoint.startswith("ipc://") else None


def check_endpoint(endpoint: str, curve: bool) -> None:
    """Refuse a tcp endpoint reachable from the network unless CURVE keys are configured."""
    if endpoint.startswith("tcp://") and not curve:
        host = urlsplit(endpoint).hostname or ""
        if host not in LOOPBACK:
            raise ConfigError(
                f"endpoint {endpoint}: tcp on a non-loopback address needs CURVE keys "
                "(api.curve_secret_key_file, api.curve_clients_dir; `gripperd keygen`); "
                "use ipc:// or tcp://127.0.0.1:PORT")


@dataclass
class Counters:
    commands: int = 0
    refused: int = 0
    bad_requests: int = 0
    telemetry_blocks: int = 0
    telemetry_dropped: int = 0
    status_sent: int = 0


class Daemon:
    """The loop process: engine, sockets, supervisor commands, status and logs."""

    def __init__(self, cfg: Config, rig: Rig | None = None, clock: HostClock | None = None,
                 notifier: Notifier | None = None):
        self.cfg = cfg
        self.log = log.get()
        self.notifier = notifier if notifier is not None else Notifier.from_env(unset=True)
        if rig is None:  # the simulated rig (the bench rig is built by the caller: cli run)
            built = build_rig(cfg)
            rig, clock = built.rig, built.host_clock
        self.rig = rig
        self.clock = clock
        self.counters = Counters()
        self.engine = LoopEngine(cfg, rig, sink=self._publish_block)
        self.sup: Supervisor = self.engine.sup
        self.compute = Histogram(bin_ns=250, bins=4000)
        self.housekeeping = Histogram(bin_ns=250, bins=4000)
        self.started_at = dt.datetime.now(dt.UTC).isoformat()
        self._describe = self._build_describe()
        self.stop_requested = False
        self.hardening = Hardening()
        self._hardening_json: bytes | None = None
        self._hardening_src: dict[str, str] = {}
        self.cmd_endpoint = cfg.api.command_endpoint or default_command_endpoint()
        self.tlm_endpoint = cfg.api.telemetry_endpoint or default_telemetry_endpoint()
        api = cfg.api
        curve = api.curve_secret_key_file is not None
        if curve != (api.curve_clients_dir is not None):
            raise ConfigError("api.curve_secret_key_file and api.curve_clients_dir go together")
        for ep in (self.cmd_endpoint, self.tlm_endpoint):
            check_endpoint(ep, curve)
        self.ctx = zmq.Context()
        self.auth: LoopAuthenticator | None = None
        self.router = self.ctx.socket(zmq.ROUTER)
        self.pub = self.ctx.socket(zmq.PUB)
        if curve:
            try:
                public, secret = load_secret(api.curve_secret_key_file)
                self.auth = LoopAuthenticator(self.ctx, api.curve_clients_dir)
            except KeyError_ as exc:
                self.ctx.destroy(0)
                raise ConfigError(str(exc)) from None
            self.auth.start()
            for sock in (self.router, self.pub):
                make_curve_server(sock, public, secret)
        for sock in (self.router, self.pub):
            sock.setsockopt(zmq.LINGER, 0)
        self.router.setsockopt(zmq.ROUTER_MANDATORY, 0)
        self.router.setsockopt(zmq.RCVHWM, 100)
        self.pub.setsockopt(zmq.SNDHWM, cfg.api.telemetry_hwm)
        self._refuse_if_running(self.cmd_endpoint)
        self._bind(self.router, self.cmd_endpoint)
        self._bind(self.pub, self.tlm_endpoint)
        self.poller = zmq.Poller()
        self.poller.register(self.router, zmq.POLLIN)
        if self.auth is not None:
            self.poller.register(self.auth.zap_socket, zmq.POLLIN)

    # ------------------------------------------------------------------ sockets
    def _refuse_if_running(self, endpoint: str) -> None:
        """A socket file left by a dead daemon is replaced; one a live daemon answers on is not
        (two loops on one rig must never both command it)."""
        path = _endpoint_path(endpoint)
        if path is None or not path.exists():
            return
        probe = self.ctx.socket(zmq.DEALER)
        probe.setsockopt(zmq.LINGER, 0)
        try:
            probe.connect(endpoint)
            probe.send(b'{"v": 1, "cmd": "status"}')
            alive = bool(probe.poll(300))
        finally:
            probe.close(0)
        if alive:
            self.ctx.destroy(0)
            raise ConfigError(f"another gripperd is already serving {endpoint}")

    def _bind(self, sock: zmq.Socket, endpoint: str) -> None:
        path = _endpoint_path(endpoint)
        if path is not None:
            path.parent.mkdir(mode=0o750, parents=True, exist_ok=True)
            if path.exists():
                path.unlink()  # a stale socket of a dead daemon
        try:
            sock.bind(endpoint)
        except zmq.ZMQError as exc:
            raise ConfigError(f"cannot bind {endpoint}: {exc}") from None
        if path is not None:
            os.chmod(path, self.cfg.api.ipc_mode)

    def _publish_block(self, block: np.ndarray) -> None:
        try:
            self.pub.send(encode_telemetry(block), zmq.NOBLOCK, copy=True)
            self.counters.telemetry_blocks += 1
        except zmq.Again:
            self.counters.telemetry_dropped += 1

    def _poll_commands(self) -> None:
        ready = self.poller.poll(0)
        if not ready:
            return
        auth = self.auth
        if auth is not None and any(sock is auth.zap_socket for sock, _ in ready):
            auth.handle_ready()
            while auth.denials:
                self.log.warning("CURVE handshake refused", reason=auth.denials.pop())
        for _ in range(self.cfg.api.max_commands_per_poll):
            try:
                frames = self.router.recv_multipart(zmq.NOBLOCK, copy=True)
            except zmq.Again:
                return
            reply = self._handle(frames[-1])
            envelope = frames[:-1]
            with contextlib.suppress(zmq.ZMQError):
                self.router.send_multipart([*envelope, reply], zmq.NOBLOCK)

    def _handle(self, raw: bytes) -> bytes:
        self.counters.commands += 1
        try:
            req = parse_request(raw)
        except ProtocolError as exc:
            self.counters.bad_requests += 1
            return reply_error(exc.request_id, exc.code, str(exc))
        command = BY_NAME[req.cmd]
        try:
            payload = command.run(self, req)
        except CommandError as exc:
            self.counters.refused += 1
            self.log.warning("command refused", cmd=req.cmd, code=exc.code, message=str(exc))
            return reply_error(req.id, exc.code, str(exc))
        if payload is not None:
            return reply_ok(req.id, **payload)
        self.log.info("command", cmd=req.cmd, id=req.id, **{
            k: v for k, v in req.model_dump().items() if k not in ("v", "id", "cmd")})
        return reply_ok(req.id, state=State(self.sup.state).name)

    # ------------------------------------------------------------------ reports
    def describe(self) -> dict[str, Any]:
        """The ``describe`` reply (computed once at start)."""
        return self._describe

    def stats_reply(self, reset: bool) -> dict[str, Any]:
        """The ``stats`` reply; with ``reset``, the histograms and counters start afresh."""
        reply = self.stats()
        if reset:
            self.reset_stats()
        return reply

    def _build_describe(self) -> dict[str, Any]:
        rep = design_report(self.cfg, self.engine.design)
        keys = ("A", "B", "C", "Kc", "Lc", "kalman_gain", "kalman_predictor_gain",
                "model_source", "kalman_source", "operating_voltage_V", "closed_loop",
                "estimate_error_std_N")
        return {
            "version": __version__,
            "rate_Hz": self.cfg.loop.rate_Hz,
            "n_states": self.engine.comp.n,
            "columns": list(field_names(self.engine.comp.n)),
            "column_descriptions": dict(BASE_FIELDS),
            "config_toml": self.cfg.source_text,
            "config_json": self.cfg.model_dump(mode="json"),
            "design": {k: rep[k] for k in keys},
            "started_at": self.started_at,
            "rig": self.rig.name,
        }

    def loop_health(self) -> dict[str, Any]:
        lat = self.clock.lateness if self.clock is not None else None
        late = self.engine.late_ticks
        return {
            "rate_Hz": self.cfg.loop.rate_Hz,
            "clock": "host" if self.clock is not None else self.cfg.loop.clock,
            "ticks": self.engine.ticks,
            "late_ticks": late,
            "missed_deadlines": self.clock.missed if self.clock is not None else 0,
            "consecutive_late": self.engine.consecutive_late,
            "lateness_p99_s": _num(lat.quantile_s(0.99)) if lat else None,
            "lateness_max_s": lat.max_ns * 1e-9 if lat else None,
            "compute_p50_s": _num(self.compute.quantile_s(0.5)),
            "compute_p99_s": _num(self.compute.quantile_s(0.99)),
            "compute_max_s": self.compute.max_ns * 1e-9,
            "degraded": self.hardening.degraded,
        }

    def status(self, loop: dict[str, Any] | None = None) -> dict[str, Any]:
        sup = self.sup
        return {
            "state": State(sup.state).name,
            "fault": sup.fault.name,
            "tared": sup.tared,
            # the readout noise the last TARE measured (force rms) and the estimator's variance
            # in use, as a multiple of the configured one (noise-adaptive designs select it)
            "tare_noise_N": _num(sup.tare_noise_V * sup.s_n),
            "estimator_noise_factor": sup.noise_factor,
            "tick": self.engine.ticks,
            "t_s": self.engine.ticks * self.engine.period_s,
            "reference_N": sup.reference,
            "target_N": sup.target,
            "force_meas_N": _num(sup.force_meas),
            "force_est_N": _num(sup.force_est),
            "voltage_V": sup.v_cmd,
            "amplifier_enabled": self.rig.amplifier.enabled,
            "loop": loop if loop is not None else self.loop_health(),
            "hardening": self.hardening.results,
            "version": __version__,
        }

    def stats(self) -> dict[str, Any]:
        lat = self.clock.lateness.summary() if self.clock is not None else {}
        return {
            "lateness": lat,
            "compute": self.compute.summary(),
            "housekeeping": self.housekeeping.summary(),
            "counters": vars(self.counters) | {
                "driver_errors": self.engine.driver_errors,
                "curve_accepted": self.auth.accepted if self.auth else 0,
                "curve_denied": self.auth.denied if self.auth else 0,
                "safety_clamped": self.sup.clamped,
                "safety_slewed": self.sup.slewed,
            },
            "loop": self.loop_health(),
            # the bench DAQ's link: CRC errors, resyncs, lost samples, delay (device clock)
            "daq": self.rig.link_stats(),
        }

    def _encode_status_fast(self, status: dict[str, Any]) -> bytes:
        """The status frame with the hardening report's JSON cached (it changes only at start):
        the JSON of the rest is what one chunk boundary can afford (~15 us)."""
        hard = status.pop("hardening")
        if self._hardening_json is None or self._hardening_src != hard:
            self._hardening_src = dict(hard)
            self._hardening_json = json.dumps(hard).encode()
        frame = encode_status(status)
        return frame[:-1] + b', "hardening": ' + self._hardening_json + b"}"

    def _notify_status(self) -> str:
        """The one-line STATUS= for systemd: state and loop health."""
        sup = self.sup
        rt = "DEGRADED" if self.hardening.degraded else "ok"
        return (f"{State(sup.state).name} F_ref={sup.reference * 1e6:.2f}uN "
                f"V={sup.v_cmd:.2f}V late={self.engine.late_ticks} rt={rt}")

    def reset_stats(self) -> None:
        """Start the loop-health histograms and late-tick counts afresh (benchmarks)."""
        for h in (self.compute, self.housekeeping):
            h.reset()
        if self.clock is not None:
            self.clock.lateness.reset()
            self.clock.missed = 0
        self.engine.late_ticks = 0

    def _drain_events(self, limit: int = 1) -> None:
        """Render up to ``limit`` supervisor events as log lines (~50 us each: one per chunk
        boundary in the loop, all at shutdown)."""
        ev = self.sup.events
        for _ in range(limit):
            if not ev:
                return
            tick, state, why = ev.popleft()
            if state in ("FAULT", "ESTOP"):
                self.log.error("state", state=state, reason=why, tick=tick,
                               fault=self.sup.fault.name)
            else:
                self.log.info("state", state=state, reason=why, tick=tick)

    # ------------------------------------------------------------------ the loop
    def request_stop(self, signum: int = 0, _frame: object = None) -> None:
        self.stop_requested = True

    def serve(self, max_seconds: float | None = None) -> int:
        """Run until SIGTERM/SIGINT (or ``max_seconds``); returns the exit status."""
        cfg = self.cfg
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        self.hardening = harden(cfg.rt.enabled, cfg.rt.priority, cfg.rt.cpu, cfg.rt.lock_memory,
                                cfg.rt.dma_latency)
        self.log.info("start", version=__version__, rig=self.rig.name,
                      command=self.cmd_endpoint, telemetry=self.tlm_endpoint,
                      rate_Hz=cfg.loop.rate_Hz, **self.hardening.results)
        if self.hardening.degraded:
            self.log.warning("DEGRADED real time: some hardening failed or was skipped; "
                             "expect late ticks (expected on a kernel without PREEMPT_RT or "
                             "without the service's capabilities: docs/bench-setup.md)",
                             **{k: v for k, v in self.hardening.results.items()
                                if not v.startswith("ok")})
        engine, chunk = self.engine, cfg.api.poll_every_ticks
        status_every = max(1, round(cfg.loop.rate_Hz / cfg.api.status_rate_Hz / chunk))
        deadline = None if max_seconds is None else time.monotonic() + max_seconds
        now = time.monotonic_ns
        chunks = 0
        notifier = self.notifier
        pending: dict[str, Any] | None = None
        health: dict[str, Any] | None = None
        stopping_since: float | None = None
        # everything is allocated by now: freeze it and stop the collector, so that no collection
        # pause ever lands in the loop (a full collection here takes ~50 ms)
        freeze_gc(self.hardening)
        self.log.info("gc", gc_freeze=self.hardening.results["gc_freeze"])
        if self.clock is not None:
            self.clock.start()
        try:
            while True:
                engine.run(chunk, compute=self.compute)
                t0 = now()
                chunks += 1
                if chunks == 1:  # the loop runs: READY=1, before the first watchdog ping
                    notifier.ready(self._notify_status())
                # the watchdog is pinged by the loop itself: a stalled loop stops the pings
                notifier.watchdog_if_due(t0)
                self._poll_commands()
                # the status topic costs ~60 us in all: loop health, the object and its JSON
                # are made at three successive chunk boundaries, so no tick carries it all
                phase = chunks % status_every
                if phase == 0:
                    health = self.loop_health()
                elif phase == 1 and health is not None:
                    pending = self.status(health)
                    health = None
                elif phase == 2 and pending is not None:
                    with contextlib.suppress(zmq.Again):
                        self.pub.send(self._encode_status_fast(pending), zmq.NOBLOCK)
                        self.counters.status_sent += 1
                    pending = None
                if self.sup.events:
                    self._drain_events()
                    notifier.status(self._notify_status())
                if deadline is not None and time.monotonic() >= deadline:
                    self.stop_requested = True
                if self.stop_requested:
                    if stopping_since is None:
                        stopping_since = time.monotonic()
                        self.log.info("stopping: ramping the actuator to 0 V")
                        notifier.stopping("ramping the actuator to 0 V")
                        if self.sup.state not in (State.IDLE, State.ESTOP, State.FAULT):
                            self.sup.cmd_release()
                    idle = self.sup.state in (State.IDLE, State.ESTOP, State.FAULT)
                    if idle or time.monotonic() - stopping_since > cfg.loop.shutdown_timeout_s:
                        break
                self.housekeeping.add(now() - t0)
        finally:
            self.shutdown()
        return 0

    def shutdown(self) -> None:
        """0 V, amplifier off, last telemetry out, sockets closed."""
        with contextlib.suppress(Exception):
            self.rig.amplifier.write_voltage(0.0)
        with contextlib.suppress(Exception):
            self.rig.close()
        with contextlib.suppress(Exception):
            self.engine.flush()
        self._drain_events(limit=len(self.sup.events))
        self.log.info("stopped", **self.loop_health())
        self.hardening.close()
        self.notifier.close()
        for ep in (self.cmd_endpoint, self.tlm_endpoint):
            path = _endpoint_path(ep)
            if path is not None:
                with contextlib.suppress(OSError):
                    path.unlink()
        if self.auth is not None:
            self.auth.stop()
        self.router.close(0)
        self.pub.close(0)
        self.ctx.term()
