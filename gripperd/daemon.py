"""`gripperd run`: the 20 kHz loop on the host clock with its ZeroMQ command and telemetry sockets.

One Python thread does everything (docs/architecture.md, "One thread"): the loop runs
``poll_every_ticks`` ticks at a time; between two chunks, inside the same tick's slack, it polls
the ROUTER socket without blocking (``Poller.poll(0)``) and serves requests until
``api.command_budget_s`` of the loop's time is spent (at most ``max_commands_per_poll``; the rest
wait in the socket's queue for the next chunk, in order), publishes the status topic when due
and renders the supervisor's events and its own log lines (queued, never written from a
command handler).

The work between two chunks is a list of steps (``Step``: commands, status topic, log lines,
link and abuse checks, subscriber count, quantile refresh), each timed into its own histogram
(``stats.housekeeping_steps``).  On the host clock a step runs only when the longest of its
recent costs fits before the next tick's deadline (``HostClock.next_deadline_ns`` less
``SLACK_GUARD_NS``); one that does not fit waits for the next boundary, and runs anyway once it
has waited ``max_wait`` boundaries (``forced``: one step per boundary, where it would end within
``FORCE_OVERRUN_NS`` of the slack), so every step keeps its rate.  The work then
ends inside the tick's slack and the clock spins the rest: a boundary delays no tick.  (Without
a host clock, every step runs at every boundary it is due.)  What a client can cost is bounded
(docs/protocol.md, "Limits"): a message above ``api.max_message_bytes`` is dropped by libzmq
before Python sees it (``ZMQ_MAXMSGSIZE``), nesting is refused before the JSON parser, each
client (ROUTER identity) has a token-bucket rate (``rate_limited`` beyond it), status and stats
are O(1) (the histograms' quantiles are refreshed a few bins per chunk boundary, never scanned
for a reply), constant replies (describe, version, limits) are encoded once, and log lines a
client can cause are rate limited.  Telemetry blocks are queued by the engine's hand-off (the
tick only queues) and leave between chunks with a copying, non-blocking single-frame send.
libzmq's own I/O threads are created before the loop thread is made real-time, at their own
policy (``rt.io_priority``).

When the device clock waits for a DAQ that sends nothing, the driver calls back every few
milliseconds (``Rig.on_wait``): the daemon then pings the systemd watchdog and serves commands
from inside the wait, so a stalled device never silences the service (status says
``DAQ_STALLED``, then FAULT once the driver's stall timeout has passed).

SIGTERM, SIGINT and SIGHUP ramp the actuator to 0 V (RELEASE), clean up and exit 0.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import re
import signal
import struct
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import zmq

from gripperd import __version__, log
from gripperd.clocks import QUANTILES, Histogram, HostClock
from gripperd.commands import BY_NAME
from gripperd.config import Config, ConfigError, sensor_warnings
from gripperd.drivers.bench import build_rig
from gripperd.drivers.hal import Rig
from gripperd.endpoints import (
    UnsafePath,
    check_private_dir,
    check_socket_dir,
    check_socket_path,
    default_command_endpoint,
    default_telemetry_endpoint,
    fallback_runtime_dir,
)
from gripperd.engine import LoopEngine
from gripperd.livemodel import Change, LiveModel
from gripperd.messages import (
    MAX_REQUEST_BYTES,
    TOPIC_STATUS,
    ProtocolError,
    _clean,
    encode_telemetry,
    parse_request,
    reply_error,
    reply_ok,
    reply_prefix,
    request_id_of,
)
from gripperd.report import design_report
from gripperd.rt import Hardening, freeze_gc, harden, io_threads
from gripperd.safety import Fault
from gripperd.sdnotify import Notifier
from gripperd.security import KeyError_, LoopAuthenticator, load_secret, make_curve_server
from gripperd.supervisor import CommandError, State, Supervisor
from gripperd.telemetry import BASE_FIELDS, field_names

LOOPBACK = {"127.0.0.1", "localhost", "::1", "[::1]"}
REFRESH_BINS = 128
"""Histogram bins scanned per refresh for the cached quantiles (~6 us)."""
BUSY_CHUNK_TICKS = 2
"""The chunk while clients are active (a request in the last ACTIVE_TICKS) or work is queued:
a boundary, and its slack, every other tick."""
ACTIVE_TICKS = 200
"""Clients count as active this long (10 ms) after the last request."""
REFRESH_TICKS = 10
"""A quantile refresh at most once per this many ticks (a pass over the loop's histograms in
~0.1 s of loop time)."""
CONSTANT_REPLIES = ("describe", "version", "limits")
"""Queries whose payload never changes while the daemon runs: encoded once."""
SLACK_GUARD_NS = 3_000
"""Housekeeping plans to end this long before the next tick's deadline (the clock's own call,
the estimates' error)."""
STEP_HISTORY = 8
"""A step's estimate: the second longest of its last STEP_HISTORY costs (one preemption in a
step does not lock it out of the slack for long)."""
FORCE_OVERRUN_NS = 30_000
"""A forced step may be expected to end this far past the slack (the next tick then starts
late, but well within one period: not a late tick)."""
HARD_WAIT = 8
"""Boundaries (beyond 4 max_wait) after which a forced step runs wherever it would end."""
STEP_RETRY = 0.97
"""Each boundary a step waits, its estimate shrinks by this factor (until it runs and is
measured again): a step that once ran long, cold, is tried again."""
STATUS_MAX_AGE_S = 1e-3
"""A status reply carries the status JSON built at a chunk boundary at most this long ago (of
loop time); any other command (or a refusal) makes the next reply build it afresh."""
_STATUS_REQUEST = re.compile(rb'\{"v": 1, "id": (0|-?[1-9][0-9]{0,17}), "cmd": "status"\}')
"""The status request exactly as the clients write it (gripperd.client, json.dumps): served
without the validator (a test holds the replies equal to the validated path's)."""
UNLIMITED_NS = 1 << 62
"""The end of the slack without a host clock: every due step runs."""
TELEMETRY_QUEUE = 64
"""Telemetry blocks waiting to be sent (0.64 s at 20 kHz and 200 rows); beyond, a block is
dropped and counted."""
LOG_QUEUE = 512
"""Log lines the daemon queues for rendering between ticks; beyond, they are counted as
suppressed."""
STALL_ALARM_S = 0.01
"""The device clock waiting this long for a sample raises the DAQ_STALLED alarm."""
LINK_WINDOW_S = 1.0
"""The DAQ link-health alarm judges the lost samples of this last span."""
MAX_CLIENTS = 1024
"""Per-client rate buckets kept; beyond, the oldest is forgotten."""


def _num(x: float) -> float | None:
    """JSON has no NaN: a non-finite figure is reported as null."""
    return x if x == x and x not in (float("inf"), float("-inf")) else None


def _json(obj: dict[str, Any]) -> bytes:
    try:
        return json.dumps(obj, allow_nan=False).encode()
    except ValueError:
        return json.dumps(_clean(obj)).encode()


_MONITOR_EVENT = struct.Struct("=H")
_BOOL = ("false", "true")
_STATE_NAMES = tuple(st.name for st in sorted(State))
_P50, _P99 = QUANTILES.index(0.5), QUANTILES.index(0.99)
_STATUS_HEAD = (
    '{"state": "%s", "fault": "%s", "tared": %s, "tare_noise_N": %s, '
    '"estimator_noise_factor": %r, "tick": %d, "t_s": %r, "reference_N": %r, "target_N": %r, '
    '"force_meas_N": %s, "force_est_N": %s, "voltage_V": %r, "amplifier_enabled": %s, '
    '"loop": {"rate_Hz": %r, "clock": "%s", "ticks": %d, "late_ticks": %d, '
    '"missed_deadlines": %d, "consecutive_late": %d, "lateness_p99_s": %s, '
    '"lateness_max_s": %s, "compute_p50_s": %s, "compute_p99_s": %s, "compute_max_s": %r, '
    '"stalled_s": %r, "degraded": %s}, "alarms": %s, "warnings": ')
"""The status object's JSON up to its constant parts (``Daemon._status_json``): the keys and
their order of ``Daemon.status``."""


def _jnum(x: float) -> str:
    """A figure that may be NaN as the status JSON writes it (null when not finite)."""
    return repr(x) if x - x == 0.0 else "null"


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
    rate_limited: int = 0
    deferred: int = 0  # chunk boundaries that left requests queued (the budget was spent)
    telemetry_blocks: int = 0
    # blocks the PUB socket refused: libzmq drops at a subscriber's high-water mark silently,
    # so this counts only what the daemon can see (docs/protocol.md, "Telemetry")
    telemetry_dropped: int = 0
    telemetry_subscribers: int = 0  # connected now (the PUB socket's monitor events)
    status_sent: int = 0
    log_lines_suppressed: int = 0
    boundaries: int = 0  # chunk boundaries: the work between chunks of ticks, so many times
    # chunk boundaries whose work ended after the next tick's deadline (that tick was delayed)
    housekeeping_overruns: int = 0
    # of them, those whose work made the next tick late (more than a period past its deadline)
    housekeeping_late_ticks: int = 0


class Step:
    """One piece of the work between two chunks of ticks: the histogram of its cost when it ran
    and the estimate the scheduler fits into the slack (``est_ns``: the second longest of its
    last ``STEP_HISTORY`` costs, less ``STEP_RETRY`` for each boundary it has waited since).
    ``deferred``: boundaries it waited for lack of slack; ``forced``: runs without the slack,
    after ``max_wait`` boundaries of waiting."""

    __slots__ = ("name", "cost", "recent", "_i", "est_ns", "_base_ns", "_retry", "max_wait",
                 "waiting", "deferred", "forced")

    def __init__(self, name: str, max_wait: int, est_ns: int = 10_000):
        self.name = name
        self.cost = Histogram(bin_ns=1000, bins=2000)  # 1 us bins to 2 ms: few ints kept
        self.recent = [est_ns] * STEP_HISTORY
        self._i = 0
        self.est_ns = self._base_ns = est_ns
        self._retry = 1.0
        self.max_wait = max_wait
        self.waiting = 0
        self.deferred = 0
        self.forced = 0

    def record(self, ns: int) -> None:
        self.cost.add(ns)
        r = self.recent
        if self.cost.n == 1:  # the first cost seen replaces the initial guess
            r[:] = [ns] * STEP_HISTORY
        r[self._i] = ns
        self._i = (self._i + 1) % STEP_HISTORY
        self.est_ns = self._base_ns = sorted(r)[-2]
        self._retry = 1.0

    def wait(self) -> None:
        """One more boundary without the slack for it."""
        self.waiting += 1
        self.deferred += 1
        self._retry *= STEP_RETRY
        self.est_ns = int(self._base_ns * self._retry)

    def summary(self) -> dict[str, float | int]:
        return self.cost.cached_summary() | {"deferred": self.deferred, "forced": self.forced,
                                             "estimate_s": self.est_ns * 1e-9}

    def reset(self) -> None:
        self.cost.reset()
        self.deferred = self.forced = 0


class ClientLimits:
    """Per-client token buckets (one per ROUTER identity): ``burst`` requests, refilled at
    ``rate_Hz``.  A client whose refused requests within one ``abuse_s`` window reach
    ``rate_Hz * abuse_s`` (it kept sending at twice its rate or more) is *abusive*.  At most
    ``max_clients`` buckets are kept (insertion order: the oldest is forgotten first)."""

    def __init__(self, rate_Hz: float, burst: int, abuse_s: float,
                 max_clients: int = MAX_CLIENTS):
        self.rate = rate_Hz
        self.burst = float(burst)
        self.abuse_s = abuse_s
        self.abuse_count = rate_Hz * abuse_s
        self.max_clients = max_clients
        # identity -> [tokens, at, window start, refused in window]
        self._b: dict[bytes, list[float]] = {}
        self.last_refusal = -1e18
        self.alarm_raised = False  # the last refusal raised the COMMAND_ABUSE alarm
        self.abusive = 0  # windows judged abusive, all clients

    def allow(self, ident: bytes, now: float) -> bool:
        b = self._b.get(ident)
        if b is None:
            if len(self._b) >= self.max_clients:
                del self._b[next(iter(self._b))]
            b = self._b[ident] = [self.burst, now, now, 0.0]
        tokens = b[0] + (now - b[1]) * self.rate
        b[0] = tokens if tokens < self.burst else self.burst
        b[1] = now
        if now - b[2] >= self.abuse_s:
            b[2], b[3] = now, 0.0
        if b[0] >= 1.0:
            b[0] -= 1.0
            return True
        b[3] += 1.0
        # the COMMAND_ABUSE alarm comes on with this refusal (none within the last abuse_s)
        self.alarm_raised = now - self.last_refusal >= self.abuse_s
        self.last_refusal = now
        if b[3] >= self.abuse_count:
            b[3] = -1e18  # once per window
            self.abusive += 1
        return False

    def limiting(self, now: float) -> bool:
        """A client was refused within the last ``abuse_s``."""
        return now - self.last_refusal < self.abuse_s

    def __len__(self) -> int:
        return len(self._b)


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
        # how far past the next deadline the work of the boundaries that overran it went
        self.overrun = Histogram(bin_ns=1000, bins=2000)
        # the time source of the slack (the host clock's: a test's simulated time)
        self._now = clock._now if clock is not None else time.monotonic_ns
        self._status_cache: tuple[int, bytes] | None = None  # (tick, status JSON)
        self._held: list[bytes] | None = None  # a request received that did not fit the slack
        self._forced = False  # a step ran without the slack at this boundary
        self._log_queue: deque[tuple[str, str, dict[str, Any]]] = deque()
        self._tlm_queue: deque[np.ndarray] = deque()
        self._tlm_frame: bytes | None = None  # framed, to be sent
        self.steps: dict[str, Step] = {s.name: s for s in (
            Step("telemetry_frame", max_wait=4), Step("telemetry_send", max_wait=4),
            Step("commands", max_wait=3),
            Step("status", max_wait=1 << 30),
            Step("status_topic", max_wait=20),
            Step("log", max_wait=20), Step("checks", max_wait=200),
            Step("subscribers", max_wait=200), Step("quantiles", max_wait=2000))}
        self.started_at = dt.datetime.now(dt.UTC).isoformat()
        self.warnings = sensor_warnings(cfg)  # placeholder/uncalibrated sensor values
        # the design model in use (load_model, revert_model: gripperd/livemodel.py)
        self.models = LiveModel(cfg, self.engine, on_swap=self._model_swapped)
        self._describe = self._build_describe()
        self._constant: dict[str, bytes] = {}  # cmd -> its payload's JSON, encoded once
        api0 = cfg.api
        self.limits = ClientLimits(api0.client_rate_Hz, api0.client_burst, api0.command_abuse_s)
        self._abuse_seen = 0
        self._rate_limited_message = (f"more than {api0.client_rate_Hz:g} requests/s from this "
                                      f"client (burst {api0.client_burst}): slow down")
        # the refusal's reply after its id, as reply_error writes it
        self._rate_limited_tail = reply_error(0, "rate_limited", self._rate_limited_message)[
            len(b'{"v": 1, "id": 0'):]
        self._budget_ns = round(api0.command_budget_s * 1e9)
        self.log_throttle = log.Throttle(per_s=5.0, burst=20)
        self._next_log_summary = 0.0
        self._hists: list[Histogram] = [self.compute, self.housekeeping]
        if clock is not None:
            self._hists.append(clock.lateness)
        self._loop_hists = len(self._hists)  # the loop's own: refreshed every other time
        self._hists += [st.cost for st in self.steps.values()] + [self.overrun]
        if clock is not None:
            self._hists.append(clock.work_before_late)
        self._refresh_i = 0
        self._refresh_j = self._loop_hists
        self._refresh_turn = False
        self.stalled_s = 0.0  # how long the device clock has been waiting for a sample
        self._link_prev: tuple[float, int, int] | None = None  # (t, ticks, lost samples)
        self.link_loss = 0.0  # lost fraction of the last LINK_WINDOW_S
        self.stop_requested = False
        self.hardening = Hardening()
        self._hardening_json: bytes | None = None
        self._hardening_src: dict[str, str] = {}
        self._status_tail: bytes | None = None  # version and hardening, encoded once
        self._tail_src: tuple[str, dict[str, str]] | None = None
        self._warnings_src: list[str] | None = None
        self._warnings_json = "[]"
        self._clock_name = "host" if clock is not None else cfg.loop.clock
        self._status_max_age = int(STATUS_MAX_AGE_S * cfg.loop.rate_Hz)  # in ticks
        self.cmd_endpoint = cfg.api.command_endpoint or default_command_endpoint()
        self.tlm_endpoint = cfg.api.telemetry_endpoint or default_telemetry_endpoint()
        api = cfg.api
        curve = api.curve_secret_key_file is not None
        if curve != (api.curve_clients_dir is not None):
            raise ConfigError("api.curve_secret_key_file and api.curve_clients_dir go together")
        for ep in (self.cmd_endpoint, self.tlm_endpoint):
            check_endpoint(ep, curve)
        self.ctx = zmq.Context()
        # libzmq's I/O threads start with the first socket: their policy and CPUs are set now
        self._io_threads = (io_threads(self.ctx, cfg.rt.io_priority, cfg.rt.cpu)
                            if cfg.rt.enabled else "skipped: rt.enabled = false")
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
        # a bigger message drops its peer inside libzmq: never received, copied or parsed here
        self.router.setsockopt(zmq.MAXMSGSIZE, max(api.max_message_bytes, MAX_REQUEST_BYTES))
        self.pub.setsockopt(zmq.SNDHWM, cfg.api.telemetry_hwm)
        self._refuse_if_running(self.cmd_endpoint)
        self._bind(self.router, self.cmd_endpoint)
        self._bind(self.pub, self.tlm_endpoint)
        # what can be known of the subscribers: their connections (libzmq's monitor, an inproc
        # socket read between ticks, no thread); their losses are seen only by themselves
        self._pub_monitor = self.pub.get_monitor_socket(zmq.EVENT_ACCEPTED
                                                        | zmq.EVENT_DISCONNECTED)
        self.poller = zmq.Poller()
        self.poller.register(self.router, zmq.POLLIN)
        self.poller.register(self._pub_monitor, zmq.POLLIN)
        if self.auth is not None:
            self.poller.register(self.auth.zap_socket, zmq.POLLIN)

    # ------------------------------------------------------------------ sockets
    def _check_ipc(self, endpoint: str) -> bool:
        """The directory of an ipc endpoint is safe to bind in (created 0700 when it is the
        fallback runtime directory in /tmp); returns whether a socket of ours is already there.
        ConfigError (one line) otherwise."""
        path = _endpoint_path(endpoint)
        if path is None:
            return False
        try:
            if path.parent == fallback_runtime_dir():
                check_private_dir(path.parent, create=True)
            else:
                check_socket_dir(path.parent)
            return check_socket_path(path)
        except UnsafePath as exc:
            self.ctx.destroy(0)
            raise ConfigError(str(exc)) from None

    def _refuse_if_running(self, endpoint: str) -> None:
        """A socket file left by a dead daemon is replaced; one a live daemon answers on is not
        (two loops on one rig must never both command it)."""
        self._check_ipc(self.tlm_endpoint)
        if not self._check_ipc(endpoint):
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
            if self._check_ipc(endpoint):
                path.unlink()  # a stale socket of a dead daemon (ours: checked)
        try:
            sock.bind(endpoint)
        except zmq.ZMQError as exc:
            raise ConfigError(f"cannot bind {endpoint}: {exc}") from None
        if path is not None:
            os.chmod(path, self.cfg.api.ipc_mode)

    def _publish_block(self, block: np.ndarray) -> None:
        """The engine's telemetry sink, called inside a tick: the block (a copy already) is
        only queued; ``_send_telemetry`` encodes and sends it between chunks, in the slack."""
        if len(self._tlm_queue) >= TELEMETRY_QUEUE:
            self.counters.telemetry_dropped += 1
            return
        self._tlm_queue.append(block)

    def _frame_telemetry(self) -> None:
        """The oldest queued block into its frame (the first of two pieces of work)."""
        self._tlm_frame = encode_telemetry(self._tlm_queue.popleft())

    def _send_telemetry(self) -> None:
        """The frame out (the second piece): a copying, non-blocking single-frame send."""
        frame, self._tlm_frame = self._tlm_frame, None
        try:
            self.pub.send(frame, zmq.NOBLOCK, copy=True)
            self.counters.telemetry_blocks += 1
        except zmq.Again:
            self.counters.telemetry_dropped += 1

    def _poll(self) -> tuple[bool, bool]:
        """One ``Poller.poll(0)``; CURVE handshakes are served here.  Returns (requests are
        waiting, the telemetry socket's monitor has connection events)."""
        ready = self.poller.poll(0)
        commands, monitor = self._held is not None, False
        auth = self.auth
        for sock, _ in ready:
            if sock is self.router:
                commands = True
            elif sock is self._pub_monitor:
                monitor = True
            elif auth is not None and sock is auth.zap_socket:
                auth.handle_ready()
                while auth.denials:
                    reason = auth.denials.pop()
                    if self._log_ok("curve_denied"):
                        self._log_later("warning", "CURVE handshake refused", reason=reason)
        return commands, monitor

    def _poll_commands(self, end_ns: int = UNLIMITED_NS) -> None:
        """Poll, then serve what is waiting (``_serve_commands``)."""
        if self._poll()[0]:
            self._serve_commands(end_ns)

    def _serve_commands(self, end_ns: int = UNLIMITED_NS) -> None:
        """Serve requests until the budget of this chunk boundary is spent, or until the next
        would not fit before ``end_ns`` (the slack); the rest stay queued (ROUTER fair-queues
        its clients, each client's requests stay in order; a request received that did not fit
        is held and served first at the next boundary)."""
        step = self.steps["commands"]
        now = self._now
        t_end = now() + self._budget_ns
        router = self.router
        for _ in range(self.cfg.api.max_commands_per_poll):
            frames = self._held
            if frames is None:
                try:
                    frames = router.recv_multipart(zmq.NOBLOCK, copy=True)
                except zmq.Again:
                    return
            if not self._fits(step, end_ns):
                self._held = frames
                break
            self._held = None
            t = now()
            reply = self._handle(frames[-1], frames[0])
            with contextlib.suppress(zmq.ZMQError):
                for f in frames[:-1]:  # the envelope (identity, REQ's empty frame)
                    router.send(f, zmq.SNDMORE | zmq.NOBLOCK)
                router.send(reply, zmq.NOBLOCK)
            t1 = now()
            step.record(t1 - t)
            if t1 >= t_end:
                break
        if self._held is not None or router.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            self.counters.deferred += 1

    def _slack_end(self) -> int:
        """When the work between two chunks must be done: the next tick's deadline less
        ``SLACK_GUARD_NS`` on the host clock; without one, no limit."""
        clock = self.clock
        return clock.next_deadline_ns() - SLACK_GUARD_NS if clock is not None else UNLIMITED_NS

    def _fits(self, step: Step, end_ns: int, must: bool = False) -> bool:
        """Whether ``step`` runs now: its estimate fits before ``end_ns``, or it has waited
        ``max_wait`` boundaries already or ``must`` run (then it runs anyway: ``forced``, one
        step per boundary: the others wait on, so no two overrun one tick together)."""
        over = self._now() + step.est_ns - end_ns  # how far past the slack it would end
        if over <= 0:
            step.waiting = 0
            return True
        due = must or step.waiting >= step.max_wait
        # forced: not where it would make the next tick late (a boundary that began late),
        # unless it has waited long past its limit
        if due and not self._forced and (over <= FORCE_OVERRUN_NS or step.waiting
                                         >= HARD_WAIT + (0 if must else 4 * step.max_wait)):
            self._forced = True
            step.waiting = 0
            step.forced += 1
            return True
        step.wait()
        return False

    def _log_later(self, level: str, event: str, **kw: Any) -> None:
        """Queue a log line: it is rendered between ticks, in the slack (``_render_log``)."""
        if len(self._log_queue) >= LOG_QUEUE:
            self.counters.log_lines_suppressed += 1
            return
        self._log_queue.append((level, event, kw))

    def _log_ok(self, kind: str) -> bool:
        if self.log_throttle.allow(kind, time.monotonic()):
            return True
        self.counters.log_lines_suppressed += 1
        return False

    def _handle(self, raw: bytes, ident: bytes = b"") -> bytes:
        self.counters.commands += 1
        m = _STATUS_REQUEST.fullmatch(raw)  # the most frequent request, in its usual form
        if not self.limits.allow(ident, time.monotonic()):
            self.counters.rate_limited += 1
            if self.limits.alarm_raised:  # status must show COMMAND_ABUSE from now on (a
                self._status_cache = None  # refusal that changes no alarm keeps the cache)
            if m is not None:  # a flood's usual request: its reply without a parse
                return b'{"v": 1, "id": ' + m[1] + self._rate_limited_tail
            return reply_error(request_id_of(raw), "rate_limited", self._rate_limited_message)
        if m is not None:
            return b'{"v": 1, "id": ' + m[1] + b', "ok": true, ' + self._status_body()[1:]
        try:
            req = parse_request(raw)
        except ProtocolError as exc:
            self.counters.bad_requests += 1
            return reply_error(exc.request_id, exc.code, str(exc))
        name = req.cmd
        if name == "status":
            return reply_prefix(req.id) + self._status_body()[1:]
        self._status_cache = None  # any other command may change what status says
        body = self._constant.get(name)
        if body is not None:
            return reply_prefix(req.id) + body[1:]
        command = BY_NAME[name]
        try:
            payload = command.run(self, req)
        except CommandError as exc:
            self.counters.refused += 1
            if self._log_ok("refused"):
                self._log_later("warning", "command refused", cmd=name, code=exc.code,
                                message=str(exc))
            return reply_error(req.id, exc.code, str(exc))
        if payload is not None:
            if name in CONSTANT_REPLIES:
                self._constant[name] = body = _json(payload)
                return reply_prefix(req.id) + body[1:]
            return reply_ok(req.id, **payload)
        if self._log_ok("command"):
            self._log_later("info", "command", cmd=name, id=req.id, **{
                k: v for k, v in req.model_dump().items() if k not in ("v", "id", "cmd")})
        return reply_ok(req.id, state=State(self.sup.state).name)

    # ------------------------------------------------------------------ the design model
    def load_model(self, model: dict[str, Any]) -> dict[str, Any]:
        """``load_model``: in IDLE, ``model`` as the design model, its design computed here in
        the loop's thread (gripperd/livemodel.py); describe and the log follow."""
        return self._model_logged(self.models.load(model, self.stalled_s))

    def revert_model(self) -> dict[str, Any]:
        """``revert_model``: in IDLE, back to the configured design."""
        return self._model_logged(self.models.revert(self.stalled_s))

    def _model_swapped(self) -> None:
        """After a swap: describe says the design in use (encoded afresh when next asked)."""
        self._describe = self._build_describe()
        self._constant.pop("describe", None)

    def _model_logged(self, change: Change) -> dict[str, Any]:
        if change.log is not None:
            self.log.info("design model", **change.log)
        self.notifier.watchdog_if_due(time.monotonic_ns())
        return change.reply

    def _housekeep_logs(self) -> None:
        """Once a second: one line for the log lines suppressed by the throttle."""
        t = time.monotonic()
        if t < self._next_log_summary:
            return
        self._next_log_summary = t + 1.0
        gone = self.log_throttle.take_suppressed()
        if gone:
            self._log_later("warning", "log lines suppressed (rate limit)", **gone)

    # ------------------------------------------------------------------ reports
    def describe(self) -> dict[str, Any]:
        """The ``describe`` reply (computed once at start)."""
        return self._describe

    def stats_reply(self, reset: bool) -> dict[str, Any]:
        """The ``stats`` reply; with ``reset``, the histograms and counters start afresh (only
        when ``api.allow_stats_reset``: the loop-health record is evidence, not any client's to
        wipe)."""
        if reset and not self.cfg.api.allow_stats_reset:
            raise CommandError("not_allowed", "stats reset=true is disabled on this daemon "
                               "(api.allow_stats_reset = false)")
        reply = self.stats()
        if reset:
            self.reset_stats()
        return reply

    def _build_describe(self) -> dict[str, Any]:
        cfg = self.engine.cfg  # the configuration of the design in use (load_model)
        rep = design_report(cfg, self.engine.design)
        keys = ("A", "B", "C", "Kc", "Lc", "kalman_gain", "kalman_predictor_gain",
                "model_source", "kalman_source", "operating_voltage_V", "closed_loop",
                "estimate_error_std_N")
        return {
            "version": __version__,
            "rate_Hz": self.cfg.loop.rate_Hz,
            "n_states": self.engine.comp.n,
            "columns": list(field_names(self.engine.comp.n)),
            "column_descriptions": dict(BASE_FIELDS),
            "config_toml": cfg.source_text,
            "config_json": cfg.model_dump(mode="json"),
            "design": {k: rep[k] for k in keys},
            "model": self.models.info,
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
            "consecutive_late": max(0, self.engine.consecutive_late),  # < 0: excused
            "lateness_p99_s": _num(lat.cached_s(0.99)) if lat else None,
            "lateness_max_s": lat.max_ns * 1e-9 if lat else None,
            "compute_p50_s": _num(self.compute.cached_s(0.5)),
            "compute_p99_s": _num(self.compute.cached_s(0.99)),
            "compute_max_s": self.compute.max_ns * 1e-9,
            "stalled_s": self.stalled_s,
            "degraded": self.hardening.degraded,
        }

    def alarms(self) -> list[str]:
        """Conditions an operator should see that are not (yet) a FAULT."""
        out = []
        if self.stalled_s >= STALL_ALARM_S:
            out.append("DAQ_STALLED")
        if self.link_loss > self.cfg.api.link_loss_alarm:
            out.append("DAQ_LINK")
        if self.limits.limiting(time.monotonic()):
            out.append("COMMAND_ABUSE")
        return out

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
            "alarms": self.alarms(),
            "warnings": self.warnings,
            "link_loss": self.link_loss,
            "hardening": self.hardening.results,
            "version": __version__,
            "model": self.models.info["source"],  # the design model: configured or loaded
        }

    def stats(self) -> dict[str, Any]:
        lat = self.clock.lateness.cached_summary() if self.clock is not None else {}
        return {
            "lateness": lat,
            "compute": self.compute.cached_summary(),
            "housekeeping": self.housekeeping.cached_summary(),
            "counters": vars(self.counters) | {
                "driver_errors": self.engine.driver_errors,
                "curve_accepted": self.auth.accepted if self.auth else 0,
                "curve_denied": self.auth.denied if self.auth else 0,
                "safety_clamped": self.sup.clamped,
                "safety_slewed": self.sup.slewed,
                "clients": len(self.limits),
                "abusive_windows": self.limits.abusive,
            },
            "loop": self.loop_health(),
            # the bench DAQ's link: CRC errors, resyncs, lost samples, delay (device clock)
            "daq": self.rig.link_stats(),
            # each step of the work between chunks: its cost when it ran, the boundaries it
            # waited for the slack, the runs it was forced into
            "housekeeping_steps": {name: st.summary() for name, st in self.steps.items()},
            "housekeeping_overrun": self.overrun.cached_summary(),
            # the host clock's late ticks by cause: the work before ran long, a late tick
            # carried over, the sleep woke late, the spin was held (clocks.HostClock)
            "late_causes": self.clock.late_causes(cached=True) if self.clock is not None else None,
        }

    def _status_json_exact(self, status: dict[str, Any]) -> bytes:
        """The status object's JSON through ``json`` (non-finite figures as null), the hardening
        report's JSON cached (it changes only at start)."""
        hard = status.pop("hardening")
        return _json(status)[:-1] + b', "hardening": ' + self._hardening_bytes(hard) + b"}"

    def _hardening_bytes(self, hard: dict[str, str]) -> bytes:
        if self._hardening_json is None or self._hardening_src != hard:
            self._hardening_src = dict(hard)
            self._hardening_json = json.dumps(hard).encode()
        return self._hardening_json

    def _status_json(self) -> bytes:
        """The status object's JSON, as ``_status_json_exact(self.status())`` writes it (a test
        holds the two equal) from one format string: ~4 us instead of ~12 us, for the loop's
        most frequent work (the status reply and topic).  A figure whose text JSON cannot carry
        (NaN, infinite, not a plain float) sends it the exact way."""
        sup, eng, clock, comp = self.sup, self.engine, self.clock, self.compute
        if clock is not None:
            lat = clock.lateness
            late_p99, late_max, missed = _jnum(lat.cached[_P99]), repr(lat.max_ns * 1e-9), \
                clock.missed
        else:
            late_p99, late_max, missed = "null", "null", 0
        alarms = self.alarms()
        ticks = eng.ticks
        head = _STATUS_HEAD % (
            _STATE_NAMES[sup.state], sup.fault.name, _BOOL[sup.tared],
            _jnum(sup.tare_noise_V * sup.s_n), sup.noise_factor, ticks, ticks * eng.period_s,
            sup.reference, sup.target, _jnum(sup.force_meas), _jnum(sup.force_est), sup.v_cmd,
            _BOOL[self.rig.amplifier.enabled], self.cfg.loop.rate_Hz, self._clock_name, ticks,
            eng.late_ticks, missed, eng.consecutive_late, late_p99, late_max,
            _jnum(comp.cached[_P50]), _jnum(comp.cached[_P99]), comp.max_ns * 1e-9,
            self.stalled_s, _BOOL[self.hardening.degraded],
            json.dumps(alarms) if alarms else "[]")
        link = repr(self.link_loss)
        if "nan" in head or "inf" in head or "(" in head or not link[-1].isdigit():
            return self._status_json_exact(self.status())
        tail = self._status_tail
        model = self.models.info["source"]
        if tail is None or self._tail_src != (model, self.hardening.results):
            self._tail_src = (model, dict(self.hardening.results))
            self._status_tail = tail = (
                b', "version": ' + json.dumps(__version__).encode() + b', "model": '
                + json.dumps(model).encode() + b', "hardening": '
                + json.dumps(self._tail_src[1]).encode() + b"}")
        if self._warnings_src != self.warnings:
            self._warnings_src = list(self.warnings)
            self._warnings_json = json.dumps(self.warnings)
        return (head + self._warnings_json + ', "link_loss": ' + link).encode() + tail

    def _status_age(self) -> int:
        """Ticks since the status JSON was built (a large number: none valid)."""
        cached = self._status_cache
        return 1 << 30 if cached is None else self.engine.ticks - cached[0]

    def _status_body(self) -> bytes:
        """The status JSON a reply carries: the one built at most ``STATUS_MAX_AGE_S`` ago
        (at a chunk boundary) unless a command was served since, else built now."""
        cached = self._status_cache
        if cached is None or self.engine.ticks - cached[0] > self._status_max_age:
            return self._build_status()
        return cached[1]

    def _build_status(self) -> bytes:
        body = self._status_json()
        self._status_cache = (self.engine.ticks, body)
        return body

    def _encode_status_fast(self) -> bytes:
        """The STS frame of the telemetry socket: the status JSON of the replies."""
        return TOPIC_STATUS + self._status_body()

    def _notify_status(self) -> str:
        """The one-line STATUS= for systemd: state and loop health."""
        sup = self.sup
        rt = "DEGRADED" if self.hardening.degraded else "ok"
        return (f"{State(sup.state).name} F_ref={sup.reference * 1e6:.2f}uN "
                f"V={sup.v_cmd:.2f}V late={self.engine.late_ticks} rt={rt}")

    def reset_stats(self) -> None:
        """Start the loop-health histograms and late-tick counts afresh (benchmarks)."""
        for h in self._hists:
            h.reset()
        for st in self.steps.values():
            st.reset()
        c = self.counters
        c.boundaries = c.housekeeping_overruns = c.housekeeping_late_ticks = 0
        if self.clock is not None:
            self.clock.reset_late()
        self.engine.late_ticks = 0

    def _refresh_quantiles(self) -> None:
        """A few bins of one histogram's quantile scan (round robin): bounded work.  The loop's
        histograms (compute, housekeeping, lateness: status reports them) take every other
        turn, the steps' the others."""
        hists, k = self._hists, self._loop_hists
        self._refresh_turn = turn = not self._refresh_turn
        if turn or len(hists) == k:
            if hists[self._refresh_i].refresh(REFRESH_BINS):
                self._refresh_i = (self._refresh_i + 1) % k
        elif hists[self._refresh_j].refresh(REFRESH_BINS):
            self._refresh_j = k + (self._refresh_j + 1 - k) % (len(hists) - k)

    def _check_link(self) -> None:
        """The DAQ link's lost-sample fraction over the last LINK_WINDOW_S (the DAQ_LINK
        alarm); nothing for a rig without a link."""
        t = time.monotonic()
        prev = self._link_prev
        if prev is not None and t - prev[0] < LINK_WINDOW_S:
            return
        st = self.rig.link_stats()
        if st is None:
            self._link_prev = (t, 0, 0)
            return
        lost = int(st.get("lost_samples", 0))
        ticks = self.engine.ticks
        if prev is not None:
            d_lost, d_ticks = lost - prev[2], ticks - prev[1]
            self.link_loss = d_lost / (d_lost + d_ticks) if d_lost + d_ticks > 0 else 0.0
        self._link_prev = (t, ticks, lost)

    def _count_subscribers(self, limit: int = 64) -> None:
        """Read up to ``limit`` connection events of the telemetry socket's monitor."""
        mon, c = self._pub_monitor, self.counters
        for _ in range(limit):
            try:
                # frame 0: the event (uint16) and its value (uint32), native order
                event = _MONITOR_EVENT.unpack_from(mon.recv_multipart(zmq.NOBLOCK)[0])[0]
            except zmq.Again:
                return
            if event == zmq.EVENT_ACCEPTED:
                c.telemetry_subscribers += 1
            elif event == zmq.EVENT_DISCONNECTED:
                c.telemetry_subscribers = max(0, c.telemetry_subscribers - 1)

    def _check_abuse(self) -> None:
        if self.limits.abusive == self._abuse_seen:
            return
        self._abuse_seen = self.limits.abusive
        if self._log_ok("abuse"):
            self._log_later("warning", "a client keeps sending above its rate limit",
                            rate_Hz=self.cfg.api.client_rate_Hz,
                            fault=self.cfg.api.command_abuse_fault)
        if self.cfg.api.command_abuse_fault:
            self.sup.fail(Fault.COMMAND_ABUSE)

    def _while_waiting(self, waited_s: float) -> None:
        """Called by the device clock every few ms while it waits for a sample that does not
        come (a stalled DAQ): the watchdog and the command socket are served from here."""
        self.stalled_s = waited_s
        self._status_cache = None  # what status says moves on while the clock waits
        self.notifier.watchdog_if_due(time.monotonic_ns())
        self._poll_commands()
        self._render_log()

    def _render_log(self, limit: int = 1) -> bool:
        """Render up to ``limit`` log lines (~15-50 us each: one per chunk boundary in the
        loop, all at shutdown): the daemon's queued lines first, then the supervisor's events
        (each also updates systemd's STATUS=).  Returns whether any was rendered."""
        q, ev = self._log_queue, self.sup.events
        done = 0
        while done < limit:
            if q:
                level, event, kw = q.popleft()
                getattr(self.log, level)(event, **kw)
            elif ev:
                tick, state, why = ev.popleft()
                if state in ("FAULT", "ESTOP"):
                    detail = (self.engine.last_driver_error
                              if self.sup.fault.name == "DRIVER" else None)
                    self.log.error("state", state=state, reason=why, tick=tick,
                                   fault=self.sup.fault.name,
                                   **({"detail": detail} if detail else {}))
                else:
                    self.log.info("state", state=state, reason=why, tick=tick)
                self.notifier.status(self._notify_status())
            else:
                break
            done += 1
        return done > 0

    # ------------------------------------------------------------------ the loop
    def request_stop(self, signum: int = 0, _frame: object = None) -> None:
        self.stop_requested = True

    def serve(self, max_seconds: float | None = None) -> int:
        """Run until SIGTERM/SIGINT/SIGHUP (or ``max_seconds``); returns the exit status."""
        cfg = self.cfg
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, self.request_stop)
        self.hardening = harden(cfg.rt.enabled, cfg.rt.priority, cfg.rt.cpu, cfg.rt.lock_memory,
                                cfg.rt.dma_latency)
        self.hardening.results["io_threads"] = self._io_threads
        self.log.info("start", version=__version__, rig=self.rig.name,
                      command=self.cmd_endpoint, telemetry=self.tlm_endpoint,
                      rate_Hz=cfg.loop.rate_Hz, **self.hardening.results)
        if self.hardening.degraded:
            self.log.warning("DEGRADED real time: some hardening failed or was skipped; "
                             "expect late ticks (expected on a kernel without PREEMPT_RT or "
                             "without the service's capabilities: docs/bench-setup.md)",
                             **{k: v for k, v in self.hardening.results.items()
                                if not v.startswith("ok")})
        for warning in self.warnings:
            self.log.warning("sensor not calibrated", detail=warning)
        engine, idle_chunk = self.engine, cfg.api.poll_every_ticks
        busy_chunk = min(idle_chunk, BUSY_CHUNK_TICKS)
        chunk = idle_chunk
        status_every = max(1, round(cfg.loop.rate_Hz / cfg.api.status_rate_Hz))  # ticks
        deadline = None if max_seconds is None else time.monotonic() + max_seconds
        now = self._now
        clock = self.clock
        chunks = 0
        notifier = self.notifier
        steps = self.steps
        s_status, s_log, s_checks = steps["status_topic"], steps["log"], steps["checks"]
        s_subs, s_quant, s_build = steps["subscribers"], steps["quantiles"], steps["status"]
        s_tlm, s_tlm_send = steps["telemetry_frame"], steps["telemetry_send"]
        status_due = checks_due = quant_due = 0  # the tick each periodic step is due at
        active_until = 0  # the tick until which clients count as active (BUSY_CHUNK_TICKS)
        stopping_since: float | None = None
        # everything is allocated by now: freeze it and stop the collector, so that no collection
        # pause ever lands in the loop (a full collection here takes ~50 ms)
        freeze_gc(self.hardening)
        self.log.info("gc", gc_freeze=self.hardening.results["gc_freeze"])
        if clock is not None:
            clock.start()
        self.rig.on_wait(self._while_waiting)
        try:
            while True:
                engine.run(chunk, compute=self.compute)
                t0 = now()
                # the work below must end before the next tick is due (the host clock knows
                # when); each step runs when its estimate fits (Step, _fits)
                end = self._slack_end()
                self.stalled_s = 0.0
                chunks += 1
                self.counters.boundaries += 1
                self._forced = False
                tick = engine.ticks
                if chunks == 1:  # the loop runs: READY=1, before the first watchdog ping
                    notifier.ready(self._notify_status())
                # the watchdog is pinged by the loop itself: a stalled loop stops the pings
                notifier.watchdog_if_due(t0)
                commands, monitor = self._poll()
                topic_due = tick >= status_due
                # the status JSON of the replies and the topic, a step of its own: renewed in
                # the slack once half its age is up, built regardless once it is too old
                need = commands or topic_due
                if need and self._status_age() > self._status_max_age and self._fits(
                        s_build, end, must=True):
                    t = now()
                    self._build_status()
                    s_build.record(now() - t)
                if commands and self._status_age() <= self._status_max_age:
                    self._serve_commands(end)  # (else they wait: a reply would build it here)
                # telemetry (buffered by the subscribers: after the requests), in two pieces:
                # the frame, then the send
                if self._tlm_frame is not None:
                    if self._fits(s_tlm_send, end):
                        t = now()
                        self._send_telemetry()
                        s_tlm_send.record(now() - t)
                elif self._tlm_queue and self._fits(s_tlm, end):
                    t = now()
                    self._frame_telemetry()
                    s_tlm.record(now() - t)
                # the status topic: status_rate_Hz, each one as soon as the slack allows
                if (topic_due and self._status_age() <= self._status_max_age
                        and self._fits(s_status, end)):
                    t = now()
                    with contextlib.suppress(zmq.Again):
                        self.pub.send(self._encode_status_fast(), zmq.NOBLOCK)
                        self.counters.status_sent += 1
                    s_status.record(now() - t)
                    status_due += status_every
                    if status_due <= tick:  # far behind (a stall): no burst to catch up
                        status_due = tick + 1
                if (need and self._status_age() >= self._status_max_age // 2
                        and self._fits(s_build, end)):
                    t = now()
                    self._build_status()
                    s_build.record(now() - t)
                if (self._log_queue or self.sup.events) and self._fits(s_log, end):
                    t = now()
                    self._render_log()
                    s_log.record(now() - t)
                if tick >= checks_due and self._fits(s_checks, end):
                    t = now()
                    self._check_link()
                    self._check_abuse()
                    self._housekeep_logs()
                    s_checks.record(now() - t)
                    checks_due = tick + status_every
                if monitor and self._fits(s_subs, end):
                    t = now()
                    self._count_subscribers(limit=1)
                    s_subs.record(now() - t)
                # what slack is left: the quantiles, a few bins per REFRESH_TICKS of loop time
                if tick >= quant_due and self._fits(s_quant, end):
                    t = now()
                    self._refresh_quantiles()
                    s_quant.record(now() - t)
                    quant_due = tick + REFRESH_TICKS
                # the next chunk: short while clients are active or work waits, so requests
                # get many boundaries' slack; poll_every_ticks when all is quiet
                if commands:
                    active_until = tick + ACTIVE_TICKS
                busy = (tick < active_until or self._held is not None or bool(self._tlm_queue)
                        or self._tlm_frame is not None or bool(self._log_queue)
                        or bool(self.sup.events))
                chunk = busy_chunk if busy else idle_chunk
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
                t1 = now()
                self.housekeeping.add(t1 - t0)
                if clock is not None and t1 > clock.next_deadline_ns():
                    # the part of the next tick's lateness this work added (a tick that ended
                    # late already brought the rest)
                    due = clock.next_deadline_ns()
                    self.counters.housekeeping_overruns += 1
                    self.overrun.add(t1 - max(t0, due))
                    if t1 - due > clock.period_ns >= t0 - due:  # made the next tick late
                        self.counters.housekeeping_late_ticks += 1
        finally:
            self.shutdown()
        return 0

    def shutdown(self) -> None:
        """0 V, amplifier off, last telemetry out, sockets closed."""
        self.rig.on_wait(None)
        with contextlib.suppress(Exception):
            self.rig.amplifier.write_voltage(0.0)
        with contextlib.suppress(Exception):
            self.rig.close()
        with contextlib.suppress(Exception):
            self.engine.flush()
        while self._tlm_frame is not None or self._tlm_queue:  # the last blocks out
            if self._tlm_frame is None:
                self._frame_telemetry()
            self._send_telemetry()
        self._render_log(limit=len(self.sup.events) + len(self._log_queue))
        self._next_log_summary = 0.0
        self._housekeep_logs()
        for h in self._hists:  # exact figures for the last line
            while not h.refresh(len(h.counts)):
                pass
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
        with contextlib.suppress(zmq.ZMQError):
            self.pub.disable_monitor()
        self._pub_monitor.close(0)
        self.pub.close(0)
        self.ctx.term()
