"""The runtime LQG compensator: the tick math as scalar Python, generated once from a Design.

The code is assembled from the line builders of gripperd/tickcode.py (which explains why it is
generated); only the measurement-update gain M is read from a list, so that the offset-free
design's gain stages can switch it.  The state lives in one preallocated list; nothing is
allocated per tick beyond the floats themselves.

Form: the current estimator of the paper (measurement update, then control, then time update
with the voltage actually applied, so the estimator never winds up against a clamp):

    x  = x- + M (y - Cy x-)          y = Vout - tare - F0/S_n   (volts)
    F  = C x
    u  = -Kc x + Lc r                 r, F are deviations from the operating-point force
    x- = A x + B u_applied

(Offset-free designs whose d is a gain error divide u by 1 + theta and carry d along with the
input: ``gain_error_lines``.)  In GRIP the supervisor runs the fused step of gripperd/gripstep.py,
built from the same lines; this class serves the other states and is that step's reference.

``MatrixCompensator`` is the same with numpy, the reference the generated code is tested against.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from gripperd import tickcode
from gripperd.design import GAIN_ERROR_BOUNDS, Design


def gain_error_lines(d: Design, n: int, applied: str, fused: bool) -> tuple[list[str], list[str]]:
    """Code for a disturbance read as a gain error (``Design.gain_error``): d = theta u_last.

    (control, predict): ``control`` follows ``u = -Kc x + Lc r`` (which subtracts d) and, when
    |u_last| >= the stage's ``theta_min_input_V``, divides the nominal input by 1 + theta
    instead, so the plant sees it; ``predict`` precedes the time update and moves d to theta
    times the input ``applied``.  ``g = [u_last, theta, scaled, theta_min_input_V]``; the fused
    step keeps theta in locals.
    """
    if not d.gain_error:
        return [], []
    xd, lo, hi = f"x{n - 1}", *GAIN_ERROR_BOUNDS
    control = [
        "    up = g[0]",
        "    sc = up >= g[3] or up <= -g[3]",
        "    if sc:",
        f"        th = {xd}/up",
        f"        if th > {hi!r}:",
        f"            th = {hi!r}",
        f"        elif th < {lo!r}:",
        f"            th = {lo!r}",
        f"        u = (u + {xd})/(1.0 + th)",
    ]
    if not fused:
        control += ["        g[1] = th", "    g[2] = sc"]
    flag, theta = ("sc", "th") if fused else ("g[2]", "g[1]")
    predict = [f"    if {flag}:", f"        {xd} = {theta}*{applied}", f"    g[0] = {applied}"]
    return control, predict


class LqgCompensator:
    """Scalar LQG tick generated from a design.

    ``update(y, r)`` does the measurement update and returns the control deviation u (volts);
    ``predict(u_applied)`` does the time update.  ``s[:n]`` holds x (posterior after ``update``,
    prior after ``predict``) and ``s[n]`` the force estimate of the last update; ``m`` the
    measurement-update gain in use (``set_gain`` switches it, bumplessly: the state carries over).
    """

    def __init__(self, d: Design, plain: bool = False):
        n = d.model.A.shape[0]
        self.n = n
        self.plain = plain  # the time update as the matrix product (tickcode.time_update)
        self.design = d
        self.s: list[float] = [0.0] * (n + 1)
        # the measurement-update gain, switched in place between the design's gain stages
        self.m: list[float] = [float(v) for v in d.M.ravel()]
        # gain-error disturbance: [input applied last (model coordinate), theta, scaled, the
        # input above which theta is trusted]
        self.g: list[float | bool] = [0.0, 0.0, False, math.inf]
        control, advance = gain_error_lines(d, n, "u", fused=False)
        lines = [
            "def update(y, r, s=s, m=m, g=g):",
            *tickcode.measurement_update(d),
            tickcode.force_estimate(d),
            tickcode.control_law(d),
            *control,
            "    return u",
            "",
            "def predict(u, s=s, g=g):",
            tickcode.load_state(n),
            *advance,
            *tickcode.time_update(d, "u", plain=plain),
        ]
        self.source = "\n".join(lines) + "\n"
        ns = tickcode.compile_tick(self.source, "lqg-tick", {"s": self.s, "m": self.m,
                                                             "g": self.g})
        self.update: Callable[[float, float], float] = ns["update"]  # type: ignore[assignment]
        self.predict: Callable[[float], None] = ns["predict"]  # type: ignore[assignment]
        self._steady_per_volt = [float(v) for v in d.steady_state_per_volt]

    @property
    def force_estimate(self) -> float:
        return self.s[self.n]

    def set_gain(self, M: tuple[float, ...] | list[float],
                 theta_min_input_V: float = math.inf) -> None:
        """Use measurement-update gain ``M`` from the next update on (in place, no allocation),
        and read d as a gain error above ``theta_min_input_V`` (``Design.gain_error``)."""
        if len(M) != self.n:
            raise ValueError(f"gain has {len(M)} entries, the state {self.n}")
        self.m[:] = M
        self.g[3] = theta_min_input_V

    def state(self) -> list[float]:
        return self.s[: self.n]

    def reset(self, du_V: float = 0.0) -> None:
        """Bumpless start: the prior is the steady state of a constant input deviation du."""
        for i, g in enumerate(self._steady_per_volt):
            self.s[i] = g * du_V
        self.s[self.n] = 0.0
        self.g[:3] = (du_V, 0.0, False)


class MatrixCompensator:
    """The same LQG tick in plain numpy matrix form (reference for tests and the bench)."""

    def __init__(self, d: Design):
        self.d = d
        self.x = np.zeros((d.model.A.shape[0], 1))
        self.M = d.M.copy()
        self.force_estimate = 0.0
        self.u_last, self.theta = 0.0, None  # gain-error disturbance (theta None: not scaled)
        self.theta_min_input_V = math.inf

    def set_gain(self, M: tuple[float, ...] | list[float],
                 theta_min_input_V: float = math.inf) -> None:
        self.M = np.asarray(M, dtype=float).reshape(-1, 1)
        self.theta_min_input_V = theta_min_input_V

    def update(self, y: float, r: float) -> float:
        d = self.d
        self.x = self.x + self.M * (y - (d.Cy @ self.x)[0, 0])
        self.force_estimate = (d.model.C @ self.x)[0, 0]
        u = float((-d.Kc @ self.x)[0, 0] + d.Lc * r)
        self.theta = None
        if d.gain_error and abs(self.u_last) >= self.theta_min_input_V:
            dist = float(self.x[-1, 0])
            self.theta = float(np.clip(dist / self.u_last, *GAIN_ERROR_BOUNDS))
            u = (u + dist) / (1.0 + self.theta)
        return u

    def predict(self, u: float) -> None:
        if self.theta is not None:
            self.x[-1, 0] = self.theta * u
        self.u_last = u
        self.x = self.d.model.A @ self.x + self.d.model.B * u
