"""The generated tick: one set of line builders for the compensator and the fused GRIP step.

At 4x4 a numpy matrix product costs ~10x the same arithmetic written out on Python floats, so
the design's matrices are unrolled into straight-line code with the gains as literals (``repr``
round-trips floats exactly).  Both generated functions, ``LqgCompensator.update``/``predict``
(gripperd/compensator.py) and the fused GRIP ``step`` (gripperd/gripstep.py), are assembled
from the builders here, so each equation is written once:

    x  = x- + M (y - Cy x-)          measurement_update()   (M read from a list: gain stages)
    F  = C x                         force_estimate()
    u  = -Kc x + Lc r                control_law()
    x- = A x + B u_applied           time_update()

``compile_tick`` registers the source with ``linecache`` under a unique file name, so
tracebacks and pdb show the generated lines; ``gripperd design --show-tick`` prints them.
"""

from __future__ import annotations

import itertools
import linecache
from collections.abc import Sequence

import numpy as np

from gripperd.design import Design

_serial = itertools.count(1)


def dot(coeffs: np.ndarray | Sequence[float], names: Sequence[str]) -> str:
    """``c0*n0 + c1*n1 ...`` with the coefficients as exact literals, zero terms left out."""
    terms = [f"{float(c)!r}*{n}" for c, n in zip(coeffs, names, strict=True) if c != 0.0]
    return " + ".join(terms) if terms else "0.0"


def lit(x: float) -> str:
    """An exact float literal."""
    return repr(float(x))


def state_names(n: int) -> list[str]:
    return [f"x{i}" for i in range(n)]


def load_state(n: int) -> str:
    return "    " + "; ".join(f"x{i} = s[{i}]" for i in range(n))


def store_state(n: int) -> str:
    return "    " + "; ".join(f"s[{i}] = x{i}" for i in range(n))


def measurement_update(d: Design) -> list[str]:
    """Load the prior, ``x = x- + M (y - Cy x-)``, store the posterior."""
    n = d.model.A.shape[0]
    x = state_names(n)
    return [
        load_state(n),
        f"    e = y - ({dot(d.Cy.ravel(), x)})",
        f"    {', '.join(f'm{i}' for i in range(n))}, = m",
        *(f"    x{i} += m{i}*e" for i in range(n)),
        store_state(n),
    ]


def force_estimate(d: Design) -> str:
    """``F = C x`` into ``s[n]``."""
    n = d.model.A.shape[0]
    return f"    s[{n}] = {dot(d.model.C.ravel(), state_names(n))}"


def control_law(d: Design) -> str:
    """``u = -Kc x + Lc r``: the LQG control deviation (volts in the model's input)."""
    n = d.model.A.shape[0]
    return f"    u = -({dot(d.Kc.ravel(), state_names(n))}) + {lit(d.Lc)}*r"


def time_update(d: Design, applied: str) -> list[str]:
    """``x- = A x + B applied`` into ``s[:n]`` (the input actually applied: no windup)."""
    A, B = d.model.A, d.model.B.ravel()
    n = A.shape[0]
    names = [*state_names(n), applied]
    return [f"    s[{i}] = {dot(np.append(A[i], B[i]), names)}" for i in range(n)]


def compile_tick(source: str, name: str, namespace: dict[str, object]) -> dict[str, object]:
    """Execute generated ``source`` in ``namespace`` under a file name ``<gripperd-NAME-K>``
    that ``linecache`` knows, so a traceback through it shows the generated line."""
    filename = f"<gripperd-{name}-{next(_serial)}>"
    linecache.cache[filename] = (len(source), None, source.splitlines(keepends=True), filename)
    exec(compile(source, filename, "exec"), namespace)  # noqa: S102 - generated here
    return namespace
