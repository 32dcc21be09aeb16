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

The time update is written where the design's structure allows with fewer terms than the
matrix product (``TimeUpdatePlan``; a term costs a multiply and an add of boxed floats):
exactly-zero coefficients are left out, a coefficient 1.0 is no multiply (the delay line and
the disturbance state are then plain shifts), a pair of columns that every row of a set reads
in the same ratio (the amplifier's mean output over the sample: the plant sees x_amp + rho
x_delay) is summed once, and a row that reads the plant only through the force now and the
force one sample on (the sensor filter's: its input is linear between samples) is written with
``F`` and ``Fn = C x-``.  Each factorisation must reproduce every coefficient it replaces to
``STRUCTURE_TOL`` (relative), else the plain row is kept; the rows then agree with the matrix
product to a few ulps of their terms (a test holds them to 1e-12 of the state's scale over long
runs).  ``plain=True`` gives the matrix-product form (the reference of that test).

``compile_tick`` registers the source with ``linecache`` under a unique file name, so
tracebacks and pdb show the generated lines; ``gripperd design --show-tick`` prints them.
"""

from __future__ import annotations

import itertools
import linecache
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gripperd.design import Design

_serial = itertools.count(1)
STRUCTURE_TOL = 1e-13
"""A factorised time-update row must reproduce each coefficient it replaces this closely
(relative to the coefficient, or to the factors' parts where they cancel)."""


def _term(c: float, name: str) -> str:
    """One product as an exact literal: a coefficient 1.0 is no multiply (x*1.0 == x)."""
    return name if c == 1.0 else f"{c!r}*{name}"


def dot(coeffs: np.ndarray | Sequence[float], names: Sequence[str]) -> str:
    """``c0*n0 + c1*n1 ...`` with the coefficients as exact literals, zero terms left out, a
    coefficient 1.0 written as the name alone (the same float: x*1.0 == x, bit for bit)."""
    terms = [_term(float(c), n) for c, n in zip(coeffs, names, strict=True) if c != 0.0]
    return " + ".join(terms) if terms else "0.0"


def lit(x: float) -> str:
    """An exact float literal."""
    return repr(float(x))


def state_names(n: int) -> list[str]:
    return [f"x{i}" for i in range(n)]


def load_state(n: int) -> str:
    """The state's n floats into locals in one unpacking (``s`` also holds the force)."""
    return f"    {', '.join(state_names(n))}, _f = s"


def store_state(n: int) -> str:
    return "    " + "; ".join(f"s[{i}] = x{i}" for i in range(n))


def measurement_update(d: Design, store: bool = True) -> list[str]:
    """Load the prior, ``x = x- + M (y - Cy x-)``, store the posterior (``store``: the fused
    step keeps it in locals and stores only the prior of the next tick)."""
    n = d.model.A.shape[0]
    x = state_names(n)
    return [
        load_state(n),
        f"    e = y - ({dot(d.Cy.ravel(), x)})",
        f"    {', '.join(f'm{i}' for i in range(n))}, = m",
        *(f"    x{i} += m{i}*e" for i in range(n)),
        *([store_state(n)] if store else []),
    ]


def force_estimate(d: Design, local: str | None = None) -> str:
    """``F = C x`` into ``s[n]`` (and into the local ``local``, for the time update)."""
    n = d.model.A.shape[0]
    f = dot(d.model.C.ravel(), state_names(n))
    return f"    s[{n}] = {f}" if local is None else f"    {local} = {f}; s[{n}] = {local}"


def control_law(d: Design) -> str:
    """``u = -Kc x + Lc r``: the LQG control deviation (volts in the model's input)."""
    n = d.model.A.shape[0]
    return f"    u = -({dot(d.Kc.ravel(), state_names(n))}) + {lit(d.Lc)}*r"


@dataclass
class TimeUpdatePlan:
    """How ``time_update`` writes each row of ``x- = A x + B u`` (see the module docstring).

    ``pairs``: (j, k, rho, rows): ``wj_k = x_j + rho x_k`` once, then ``A[i, j] wj_k`` in each
    of ``rows`` for their two terms.  ``force_rows``: row -> (alpha, beta, coefficients left):
    the row is ``alpha F + beta Fn`` (less ``beta C B u``) plus the coefficients left (of the
    states, then of the input); ``Fn = C x-`` of the rows of ``plant``, which come first."""

    pairs: list[tuple[int, int, float, list[int]]] = field(default_factory=list)
    force_rows: dict[int, tuple[float, float, np.ndarray]] = field(default_factory=dict)
    plant: list[int] = field(default_factory=list)


def _fits(approx: np.ndarray, exact: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return np.abs(approx - exact) <= STRUCTURE_TOL * np.maximum(np.abs(exact), scale)


def plan_time_update(d: Design) -> TimeUpdatePlan:
    """Find the structure of ``A`` the time update can use (``TimeUpdatePlan``), each piece
    verified coefficient by coefficient; an empty plan is the plain matrix product."""
    A, B, C = d.model.A, d.model.B.ravel(), d.model.C.ravel()
    n = A.shape[0]
    plan = TimeUpdatePlan()
    rows: dict[int, np.ndarray] = {i: np.append(A[i], B[i]) for i in range(n)}
    # rows that read the plant only through F = C x and Fn = C x- (= C A x + C B u)
    plant = [int(i) for i in np.flatnonzero(C)]
    cx, cax = np.append(C, 0.0), np.append(C @ A, C @ B)
    cover = (cx != 0.0) | (cax != 0.0)
    basis = np.vstack([cx, cax])[:, cover].T
    found: dict[int, tuple[float, float, np.ndarray]] = {}
    saved = 0
    for i in range(n):
        if i in plant or np.count_nonzero(rows[i][cover]) < 4:
            continue
        (alpha, beta), *_ = np.linalg.lstsq(basis, rows[i][cover], rcond=None)
        approx = alpha * cx + beta * cax
        scale = np.maximum(np.abs(alpha * cx), np.abs(beta * cax))
        left = rows[i] - approx  # what the two forces do not give ...
        left[cover & _fits(approx, rows[i], scale)] = 0.0  # ... beyond rounding
        left[~cover] = rows[i][~cover]
        gain = int(np.count_nonzero(rows[i])) - int(np.count_nonzero(left)) - 2
        if gain > 0:
            found[i] = (float(alpha), float(beta), left)
            saved += gain
    if saved > len(plant):  # Fn costs a term per plant row
        plan.force_rows, plan.plant = found, plant
        for i, (_, _, left) in found.items():
            rows[i] = left
    # pairs of columns that three rows or more read in one ratio
    used: set[int] = set()
    for j in range(n):
        for k in range(j + 1, n):
            if j in used or k in used:
                continue
            groups: list[tuple[float, list[int]]] = []
            for i in rows:
                if rows[i][j] == 0.0 or rows[i][k] == 0.0:
                    continue
                rho = rows[i][k] / rows[i][j]
                for g_rho, members in groups:
                    if _fits(np.array([rows[i][j] * g_rho]), np.array([rows[i][k]]),
                             np.zeros(1))[0]:
                        members.append(i)
                        break
                else:
                    groups.append((float(rho), [i]))
            best = max(groups, key=lambda g: len(g[1]), default=(0.0, []))
            if len(best[1]) >= 3:
                plan.pairs.append((j, k, best[0], best[1]))
                used.update((j, k))
    return plan


def time_update(d: Design, applied: str, plan: TimeUpdatePlan | None = None,
                force: str | None = None, plain: bool = False) -> list[str]:
    """``x- = A x + B applied`` into ``s[:n]`` (the input actually applied: no windup), written
    by ``plan`` (default: ``plan_time_update(d)``; ``plain``: the matrix product).  ``force``:
    the local that holds ``F = C x`` already (otherwise it is computed if the plan needs it)."""
    A, B, C = d.model.A, d.model.B.ravel(), d.model.C.ravel()
    n = A.shape[0]
    names = [*state_names(n), applied]
    if plain:
        return [f"    s[{i}] = {dot(np.append(A[i], B[i]), names)}" for i in range(n)]
    plan = plan if plan is not None else plan_time_update(d)
    out: list[str] = []
    if plan.force_rows and force is None:
        force = "F"
        out.append(f"    F = {dot(C, state_names(n))}")
    pair_of: dict[int, list[tuple[int, int, str]]] = {}
    for j, k, rho, members in plan.pairs:
        out.append(f"    w{j}_{k} = x{j} + {_term(rho, f'x{k}')}")
        for i in members:
            pair_of.setdefault(i, []).append((j, k, f"w{j}_{k}"))

    def row(i: int) -> str:
        terms: list[str] = []
        coeffs = np.append(A[i], B[i])
        if i in plan.force_rows:
            alpha, beta, coeffs = plan.force_rows[i]
            terms += [_term(alpha, str(force)), _term(beta, "Fn")]
            if float(C @ B) != 0.0:
                terms.append(_term(-beta * float(C @ B), applied))
        skip: set[int] = set()
        for j, k, w in pair_of.get(i, []):
            terms.append(_term(float(coeffs[j]), w))
            skip.update((j, k))
        terms += [_term(float(c), nm) for col, (c, nm) in enumerate(zip(coeffs, names,
                                                                            strict=True))
                  if c != 0.0 and col not in skip]
        return " + ".join(terms) if terms else "0.0"

    if not plan.force_rows:
        return out + [f"    s[{i}] = {row(i)}" for i in range(n)]
    first = plan.plant  # the plant's rows first: Fn is the force of their new state
    out += [f"    s[{i}] = p{i} = {row(i)}" for i in first]
    out.append(f"    Fn = {dot(C[first], [f'p{i}' for i in first])}")
    return out + [f"    s[{i}] = {row(i)}" for i in range(n) if i not in first]


def time_update_terms(lines: list[str]) -> int:
    """The multiply-adds of generated lines: the terms of their right-hand sides."""
    return sum(line.split("=", 1)[1].count(" + ") + 1 for line in lines
               if "=" in line and ";" not in line)


def compile_tick(source: str, name: str, namespace: dict[str, object]) -> dict[str, object]:
    """Execute generated ``source`` in ``namespace`` under a file name ``<gripperd-NAME-K>``
    that ``linecache`` knows, so a traceback through it shows the generated line."""
    filename = f"<gripperd-{name}-{next(_serial)}>"
    linecache.cache[filename] = (len(source), None, source.splitlines(keepends=True), filename)
    exec(compile(source, filename, "exec"), namespace)  # noqa: S102 - generated here
    return namespace
