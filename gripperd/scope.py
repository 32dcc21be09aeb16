"""`gripperctl scope`: a live plot of the force and the voltage while the gripper works.

Measured, estimated (Kalman), interferometer (where there is one) and reference force in µN, and
the commanded voltage in V, over a rolling window of loop time; state changes are marked with a
line and the new state's name.  The window keeps every sample; what is drawn is decimated to a
min/max envelope of ``max_points`` points per trace (so the noise band stays visible), for
display only.  Keys: space or ``p`` pauses and resumes the display, ``s`` saves the frame as a
PNG.  The scope is a telemetry subscriber like any other: the daemon never waits for it (a scope
that falls behind loses whole blocks at the socket's high-water mark, counted in its title).

Headless (the Agg backend, e.g. no display, or ``MPLBACKEND=Agg``) it runs for ``--seconds`` of
loop time and saves the last frame (``--save``): the path the tests take.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

from gripperd.client import SequenceTracker, TelemetrySubscriber
from gripperd.messages import ProtocolError

STATES = ("IDLE", "TARE", "APPROACH", "GRIP", "RELEASE", "ESTOP", "FAULT")
STATE_COLOURS = ("0.5", "tab:cyan", "tab:olive", "tab:green", "tab:purple", "tab:red",
                 "darkred")
TRACES = (  # column, colour, width, style, label
    ("force_meas_N", "0.6", 0.6, "-", "measured (sensor)"),
    ("force_ifm_N", "tab:green", 0.8, "-", "interferometer"),
    ("force_est_N", "tab:blue", 1.3, "-", "estimated (Kalman)"),
    ("reference_N", "k", 1.1, "--", "reference"),
)
HEADLESS = ("agg", "pdf", "ps", "svg", "pgf", "cairo", "template")
FRAME_S = 0.05
"""Redraw interval (wall clock) on a display."""
TELEMETRY_WAIT_S = 2.0


def decimate(t: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """A min/max envelope of ``y`` in at most ``max_points`` points (NaN bins stay NaN)."""
    n = t.size
    if n <= max_points:
        return t, y
    bins = max(1, max_points // 2)
    k = n // bins
    m = bins * k
    tt = t[n - m:].reshape(bins, k)
    yy = y[n - m:].reshape(bins, k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN bins (no estimate yet)
        lo, hi = np.nanmin(yy, axis=1), np.nanmax(yy, axis=1)
    tc = tt.mean(axis=1)
    return np.repeat(tc, 2), np.column_stack([lo, hi]).ravel()


class Ring:
    """The last ``capacity`` samples of the scope's columns (preallocated, no growth)."""

    COLUMNS = ("t_s", "state", "voltage_cmd_V", *(c for c, *_ in TRACES))

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.data = {c: np.full(capacity, np.nan) for c in self.COLUMNS}
        self.n = 0  # samples written in total

    def add(self, block: np.ndarray) -> None:
        rows = block[-self.capacity:]
        i = np.arange(self.n, self.n + rows.size) % self.capacity
        for c in self.COLUMNS:
            self.data[c][i] = rows[c]
        self.n += block.size

    def column(self, name: str) -> np.ndarray:
        """The column in time order (oldest first)."""
        d = self.data[name]
        if self.n <= self.capacity:
            return d[:self.n]
        k = self.n % self.capacity
        return np.concatenate([d[k:], d[:k]])


@dataclass
class ScopeResult:
    frames: int
    samples: int
    lost: int
    saved: list[str]
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "samples": self.samples, "lost_samples": self.lost,
                "saved": self.saved, "loop_seconds": self.seconds}


class Scope:
    """The figure and its data: ``feed`` telemetry blocks, ``render`` a frame, ``save`` it."""

    def __init__(self, window_s: float = 2.0, rate_Hz: float = 20000.0,
                 max_points: int = 2000, title: str = "gripperd scope"):
        import matplotlib.pyplot as plt

        for key, taken in (("keymap.save", "s"), ("keymap.pan", "p")):  # our keys, not theirs
            keys = list(matplotlib.rcParams.get(key, []))
            if taken in keys:
                keys.remove(taken)
                matplotlib.rcParams[key] = keys
        self.plt = plt
        self.window_s = window_s
        self.rate_Hz = rate_Hz
        self.max_points = max_points
        self.title = title
        self.ring = Ring(max(1, round(window_s * rate_Hz)))
        self.tracker = SequenceTracker()
        self.paused = False
        self.save_requests = 0
        self.events: list[tuple[float, int]] = []  # (t_s, new state code)
        self._last_state: int | None = None
        self.fig, (self.ax_f, self.ax_v) = plt.subplots(
            2, 1, sharex=True, figsize=(11, 6.5), height_ratios=[3, 2], layout="constrained")
        self.lines = {}
        for z, (col, colour, lw, ls, label) in enumerate(TRACES):  # later ones on top
            (self.lines[col],) = self.ax_f.plot([], [], color=colour, lw=lw, ls=ls, label=label,
                                                zorder=2 + z)
        (self.lines["voltage_cmd_V"],) = self.ax_v.plot([], [], color="tab:red", lw=1.0,
                                                         label="commanded voltage")
        self.ax_f.set_ylabel("force [\u00b5N]")
        self.ax_v.set_ylabel("voltage [V]")
        self.ax_v.set_xlabel("loop time [s]")
        for ax in (self.ax_f, self.ax_v):
            ax.grid(alpha=0.3)
        self._markers: list[Any] = []
        self.fig.canvas.mpl_connect("key_press_event", self._key)

    # ------------------------------------------------------------------ data
    def feed(self, block: np.ndarray) -> None:
        self.tracker.update(block["seq"])
        if self.paused:
            return
        states = block["state"].astype(np.int64)
        prev = self._last_state if self._last_state is not None else int(states[0])
        change = np.flatnonzero(np.diff(np.concatenate([[prev], states])) != 0)
        self.events += [(float(block["t_s"][i]), int(states[i])) for i in change]
        self._last_state = int(states[-1])
        self.ring.add(block)

    @property
    def loop_time_s(self) -> float:
        t = self.ring.column("t_s")
        return float(t[-1]) if t.size else math.nan

    # ------------------------------------------------------------------ drawing
    def render(self) -> None:
        t = self.ring.column("t_s")
        if t.size == 0:
            self.ax_f.set_title(f"{self.title}: waiting for telemetry ...", fontsize=10)
            return
        t_end = float(t[-1])
        t0 = t_end - self.window_s
        for col, line in self.lines.items():
            y = self.ring.column(col)
            scale = 1e6 if col.endswith("_N") else 1.0
            td, yd = decimate(t, y * scale, self.max_points)
            line.set_data(td, yd)
            line.set_visible(bool(np.any(np.isfinite(yd))))
        for m in self._markers:
            m.remove()
        self._markers = []
        self.events = [e for e in self.events if e[0] >= t0]
        for k, (te, code) in enumerate(self.events):
            colour = STATE_COLOURS[code] if 0 <= code < len(STATES) else "k"
            name = STATES[code] if 0 <= code < len(STATES) else "?"
            for ax in (self.ax_f, self.ax_v):
                self._markers.append(ax.axvline(te, color=colour, lw=1.0, ls=":"))
            self._markers.append(self.ax_f.annotate(
                name, (te, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -12 - 11 * (k % 2)),
                textcoords="offset points", fontsize=8, color=colour))
        self.ax_f.set_xlim(t0, t_end)
        for ax in (self.ax_f, self.ax_v):
            ax.relim(visible_only=True)
            ax.autoscale_view(scalex=False)
        visible = [ln for ln in self.lines.values() if ln.get_visible()]
        handles = [ln for ln in visible if ln.axes is self.ax_f]
        self.ax_f.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0),
                         fontsize=8, frameon=False)
        self.ax_v.legend(handles=[ln for ln in visible if ln.axes is self.ax_v],
                         loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
        state = STATES[self._last_state] if self._last_state is not None and \
            0 <= self._last_state < len(STATES) else "?"
        self.ax_f.set_title(
            f"{self.title}: {state}   window {self.window_s:g} s   received "
            f"{self.tracker.received}, lost {self.tracker.lost}"
            + ("   [PAUSED: space to resume]" if self.paused else ""), fontsize=10)

    def save(self, path: str | Path) -> Path:
        self.render()
        self.fig.savefig(path, dpi=100)
        return Path(path)

    def _key(self, event: Any) -> None:
        if event.key in (" ", "p"):
            self.paused = not self.paused
        elif event.key == "s":
            self.save_requests += 1

    def close(self) -> None:
        self.plt.close(self.fig)


def headless() -> bool:
    """True when matplotlib cannot show a window (a file-only backend)."""
    return matplotlib.get_backend().lower() in HEADLESS


def run(telemetry: str, seconds: float | None = None, save: str | Path | None = None,
        window_s: float = 2.0, rate_Hz: float = 20000.0, max_points: int = 2000,
        curve: tuple[bytes, bytes, bytes] | None = None,
        telemetry_wait_s: float = TELEMETRY_WAIT_S) -> tuple[Scope, ScopeResult]:
    """The scope on the telemetry socket ``telemetry``: until the window is closed, or for
    ``seconds`` of loop time.  ``save``: where the last frame goes (and, on a display, the
    frames saved with ``s``, numbered beside it)."""
    from gripperd.api import next_block

    show = not headless()
    scope = Scope(window_s, rate_Hz, max_points, title=f"gripperd scope {telemetry}")
    saved: list[str] = []
    stem = Path(save) if save is not None else Path("scope.png")
    kw = {"curve": curve} if curve is not None else {}
    frames = 0
    first_t: float | None = None
    try:
        with TelemetrySubscriber(telemetry, topics=(b"TLM\0",), **kw) as sub:
            if show:
                scope.plt.show(block=False)
            block = next_block(sub, telemetry_wait_s)
            first_t, first_seq = float(block["t_s"][0]), int(block["seq"][0])
            scope.feed(block)
            last_rx = last_draw = time.monotonic()
            while not (show and not scope.plt.fignum_exists(scope.fig.number)):
                try:
                    msg = sub.recv(0.005 if show else 0.2)
                except ProtocolError:
                    continue
                now = time.monotonic()
                if msg is not None and msg[0] == "telemetry" and msg[1].size:
                    scope.feed(msg[1])
                    last_rx = now
                elif now - last_rx > telemetry_wait_s:
                    from gripperd.client import DaemonTimeout

                    raise DaemonTimeout(f"telemetry from gripperd at {telemetry} stopped for "
                                        f"{telemetry_wait_s:g} s")
                if seconds is not None and scope.tracker.next_seq is not None and \
                        (scope.tracker.next_seq - first_seq) / rate_Hz >= seconds:
                    break
                if show and now - last_draw >= FRAME_S:
                    if not scope.paused:
                        scope.render()
                        frames += 1
                    scope.fig.canvas.draw_idle()
                    scope.plt.pause(0.001)  # the window's events: keys, resize, close
                    last_draw = time.monotonic()
                    while scope.save_requests:
                        scope.save_requests -= 1
                        path = stem.with_name(f"{stem.stem}-{len(saved) + 1}{stem.suffix}")
                        saved.append(str(scope.save(path)))
        if save is not None:
            saved.append(str(scope.save(save)))
            frames += 1
    finally:
        scope.close()
    t_end = scope.loop_time_s
    result = ScopeResult(frames, scope.tracker.received, scope.tracker.lost, saved,
                         (t_end - first_t) if first_t is not None else 0.0)
    return scope, result
