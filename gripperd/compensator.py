"""The runtime LQG compensator: the tick math as scalar Python, generated once from a Design.

At 4x4 a numpy matrix product costs ~10x the same arithmetic written out on Python floats, so the
matrices are unrolled into straight-line code with the gains as literals (``repr`` round-trips
floats exactly).  The state lives in one preallocated list; nothing is allocated per tick beyond
the floats themselves.

Form: the current estimator of the paper (measurement update, then control, then time update
with the voltage actually applied, so the estimator never winds up against a clamp):

    x  = x- + M (y - Cy x-)          y = Vout - tare - F0/S_n   (volts)
    F  = C x
    u  = -Kc x + Lc r                 r, F are deviations from the operating-point force
    x- = A x + B u_applied

``MatrixCompensator`` is the same with numpy, the reference the generated code is tested against.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gripperd.design import Design


def _dot(coeffs: np.ndarray, names: list[str]) -> str:
    terms = [f"{float(c)!r}*{n}" for c, n in zip(coeffs, names, strict=True) if c != 0.0]
    return " + ".join(terms) if terms else "0.0"


class LqgCompensator:
    """Scalar LQG tick generated from a design.

    ``update(y, r)`` does the measurement update and returns the control deviation u (volts);
    ``predict(u_applied)`` does the time update.  ``s[:n]`` holds x (posterior after ``update``,
    prior after ``predict``) and ``s[n]`` the force estimate of the last update; ``m`` the
    measurement-update gain in use (``set_gain`` switches it, bumplessly: the state carries over).
    """

    def __init__(self, d: Design):
        A, B, C = d.model.A, d.model.B.ravel(), d.model.C.ravel()
        Cy, Kc = d.Cy.ravel(), d.Kc.ravel()
        n = A.shape[0]
        self.n = n
        self.design = d
        self.s: list[float] = [0.0] * (n + 1)
        # the measurement-update gain, switched in place between the design's gain stages
        self.m: list[float] = [float(v) for v in d.M.ravel()]
        x = [f"x{i}" for i in range(n)]
        load = "; ".join(f"x{i} = s[{i}]" for i in range(n))
        store = "; ".join(f"s[{i}] = x{i}" for i in range(n))
        lines = [
            "def update(y, r, s=s, m=m):",
            f"    {load}",
            f"    e = y - ({_dot(Cy, x)})",
            f"    {', '.join(f'm{i}' for i in range(n))}, = m",
            *(f"    x{i} += m{i}*e" for i in range(n)),
            f"    {store}",
            f"    s[{n}] = {_dot(C, x)}",
            f"    return -({_dot(Kc, x)}) + {float(d.Lc)!r}*r",
            "",
            "def predict(u, s=s):",
            f"    {load}",
            *(f"    s[{i}] = {_dot(np.append(A[i], B[i]), [*x, 'u'])}" for i in range(n)),
        ]
        self.source = "\n".join(lines) + "\n"
        namespace: dict[str, object] = {"s": self.s, "m": self.m}
        exec(compile(self.source, "<lqg-tick>", "exec"), namespace)  # noqa: S102 - generated here
        self.update: Callable[[float, float], float] = namespace["update"]  # type: ignore[assignment]
        self.predict: Callable[[float], None] = namespace["predict"]  # type: ignore[assignment]
        self._steady_per_volt = [float(v) for v in d.steady_state_per_volt]

    @property
    def force_estimate(self) -> float:
        return self.s[self.n]

    def set_gain(self, M: tuple[float, ...] | list[float]) -> None:
        """Use measurement-update gain ``M`` from the next update on (in place, no allocation)."""
        if len(M) != self.n:
            raise ValueError(f"gain has {len(M)} entries, the state {self.n}")
        self.m[:] = M

    def state(self) -> list[float]:
        return self.s[: self.n]

    def reset(self, du_V: float = 0.0) -> None:
        """Bumpless start: the prior is the steady state of a constant input deviation du."""
        for i, g in enumerate(self._steady_per_volt):
            self.s[i] = g * du_V
        self.s[self.n] = 0.0


class MatrixCompensator:
    """The same LQG tick in plain numpy matrix form (reference for tests and the bench)."""

    def __init__(self, d: Design):
        self.d = d
        self.x = np.zeros((d.model.A.shape[0], 1))
        self.M = d.M.copy()
        self.force_estimate = 0.0

    def set_gain(self, M: tuple[float, ...] | list[float]) -> None:
        self.M = np.asarray(M, dtype=float).reshape(-1, 1)

    def update(self, y: float, r: float) -> float:
        d = self.d
        self.x = self.x + self.M * (y - (d.Cy @ self.x)[0, 0])
        self.force_estimate = (d.model.C @ self.x)[0, 0]
        return float((-d.Kc @ self.x)[0, 0] + d.Lc * r)

    def predict(self, u: float) -> None:
        self.x = self.d.model.A @ self.x + self.d.model.B * u
