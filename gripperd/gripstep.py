"""The GRIP tick fused into one generated function: measurement update, control law, input map,
safety chain (clamp, slew), equivalent input, time update.

It is the composition of ``LqgCompensator.update``, ``InputMap.voltage``, ``SafetyChain.apply``,
``InputMap.equivalent`` and ``LqgCompensator.predict``, written out once with every gain, limit
and table step as a literal, so a tick pays one Python call instead of five and no attribute
look-ups.  ``tests/test_gripstep.py`` checks it equal to the composition over random steps.

Signature: ``step(y, r, v_prev) -> v`` with y the Vout deviation (V), r the force-reference
deviation (N) and v_prev the voltage commanded last tick; returns the voltage to command, or nan
when the control law produced a non-finite value (the caller faults and re-initialises the
estimator before any later GRIP).  State: the compensator's list ``s`` (``s[:n]`` the prior for
the next tick, ``s[n]`` the force estimate of this one), its gain list ``m`` (the stage in use)
and ``counts = [clamped, slewed]``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable

import numpy as np

from gripperd import tickcode
from gripperd.actuation import InputMap
from gripperd.compensator import LqgCompensator, gain_error_lines
from gripperd.design import GAIN_ERROR_BOUNDS
from gripperd.drivers.extension import load_extension
from gripperd.safety import SafetyChain
from gripperd.tickcode import lit as _lit

GripStep = Callable[[float, float, float], float]
MAP_KINDS = {"none": 0, "quadratic": 1, "static": 2}
"""The input map's kinds as the C step numbers them."""


_gripcore = load_extension("gripperd._gripcore", "GRIPPERD_GRIP_CORE_LIB")
CORE = "c" if _gripcore is not None and os.environ.get("GRIPPERD_GRIP_CORE") != "python" \
    else "python"
"""Which GRIP step ``build_grip_step`` returns: "c" (gripperd/_gripcore.c, the generated step's
arithmetic in C) when it is built, unless ``GRIPPERD_GRIP_CORE=python``; else the generated
Python step."""


def _steps(table: list[float]) -> list[float]:
    """The differences of neighbouring entries: the interpolation ``t[i] + f (t[i+1] - t[i])``
    reads one precomputed float instead of two entries and a subtraction (the same float)."""
    return [b - a for a, b in zip(table, table[1:], strict=False)]


def map_constants(imap: InputMap) -> list[float]:
    """The input map's constants in the C step's order, the same floats as the generated step's
    literals: v0, v0², 1/q, q, 1/u_step, u_step, the v table's last entry and index, 1/v_step,
    the u table's last entry and index."""
    v0 = imap.v0
    return [v0, v0 * v0, 1.0 / imap.q, imap.q, 1.0 / imap._u_step, imap._u_step,
            float(imap._v_tab[-1]) if imap.kind == "static" else 0.0,
            float(len(imap._v_tab) - 1) if imap.kind == "static" else 0.0,
            1.0 / imap._v_step,
            float(imap._u_tab[-1]) if imap.kind == "static" else 0.0,
            float(len(imap._u_tab) - 1) if imap.kind == "static" else 0.0]


def _f64(x: object) -> bytes:
    return np.ascontiguousarray(x, dtype=np.float64).tobytes()


def build_c_grip_step(comp: LqgCompensator, imap: InputMap, safety: SafetyChain,
                      counts: list[int]) -> GripStep:
    """The fused GRIP tick of gripperd/_gripcore.c over the compensator's own lists: the
    generated step's arithmetic with the time update as the plain matrix product (bit for bit
    the generated step of a ``plain`` compensator)."""
    if _gripcore is None:
        raise RuntimeError("gripperd._gripcore is not built (pip install -e . with a C compiler)")
    d = comp.design
    A, B = d.model.A, d.model.B.ravel()
    static = imap.kind == "static"
    core = _gripcore.GripStep(
        s=comp.s, m=comp.m, g=comp.g, counts=counts, cy=_f64(d.Cy.ravel()),
        cf=_f64(d.model.C.ravel()), kc=_f64(d.Kc.ravel()), ab=_f64(np.column_stack([A, B])),
        lc=float(d.Lc), gain_error=bool(d.gain_error), th_lo=float(GAIN_ERROR_BOUNDS[0]),
        th_hi=float(GAIN_ERROR_BOUNDS[1]), map_kind=MAP_KINDS[imap.kind],
        map_constants=_f64(map_constants(imap)),
        vt=_f64(imap._v_tab if static else []), vd=_f64(_steps(imap._v_tab) if static else []),
        ut=_f64(imap._u_tab if static else []), ud=_f64(_steps(imap._u_tab) if static else []),
        v_max=float(safety.v_max), slew=float(safety.slew_per_tick))
    return core.step  # type: ignore[no-any-return]


def step_lists(step: GripStep) -> tuple[list[float], list[float], list[float | bool]]:
    """The compensator lists (s, m, g) a step built here works on, either core."""
    own = getattr(step, "__self__", None)  # the C step: a method of its GripStep
    if own is not None and hasattr(own, "s"):
        return own.s, own.m, own.g
    names = step.__code__.co_varnames[:step.__code__.co_argcount]  # type: ignore[attr-defined]
    bound = dict(zip(names[-len(step.__defaults__):], step.__defaults__,  # type: ignore
                     strict=True))
    return bound["s"], bound["m"], bound["g"]


def build_grip_step(comp: LqgCompensator, imap: InputMap, safety: SafetyChain,
                    counts: list[int] | None = None, core: str | None = None
                    ) -> tuple[GripStep, list[int], str]:
    """(step, counts, source): the fused GRIP tick for these pieces (``counts``, when given,
    is shared: the steps of several operating points count into one list).  ``source`` is the
    generated Python step, its time update written as the compensator's is (``comp.plain``:
    the matrix product); ``step`` is that function, or with ``core`` "c" (default ``CORE``)
    the C step (``build_c_grip_step``)."""
    d = comp.design
    n = comp.n
    v0 = imap.v0
    control, advance = gain_error_lines(d, n, "ue", fused=True)
    lines = [
        "def step(y, r, v_prev, s=s, m=m, g=g, counts=counts, vt=vt, vd=vd, ut=ut, ud=ud,"
        " sqrt=sqrt, floor=floor):",
        # the posterior stays in locals: s[:n] is written once, with the next tick's prior
        *tickcode.measurement_update(d, store=False),
        tickcode.force_estimate(d, local="F"),
        tickcode.control_law(d),
        *control,
        "    if u != u:",
        "    " + tickcode.store_state(n),  # as the composition leaves it: the posterior
        "        return u",
    ]
    # input map: u -> v
    if imap.kind == "none":
        lines.append(f"    v = {_lit(v0)} + u")
    else:
        quad = [f"    r2 = {_lit(v0 * v0)} + {_lit(1.0 / imap.q)}*u",
                "    v = sqrt(r2) if r2 > 0.0 else 0.0"]
        if imap.kind == "static":
            last = len(imap._v_tab) - 1
            lines += [
                "    if u >= 0.0:",
                f"        q = u*{_lit(1.0 / imap._u_step)}",
                "        i = floor(q)",  # q >= 0: floor is int's truncation (a faster call)
                f"        if i >= {last}:",
                f"            v = {_lit(imap._v_tab[-1])} + (q - {last})*{_lit(imap._u_step)}",
                "        else:",
                "            v = vt[i] + (q - i)*vd[i]",
                "    else:",
                *("    " + q for q in quad),
            ]
        else:
            lines += quad
    # safety chain: clamp, slew (same order and counters as SafetyChain.apply)
    lines += [
        f"    if v > {_lit(safety.v_max)}:",
        f"        v = {_lit(safety.v_max)}",
        "        counts[0] += 1",
        "    elif v < 0.0:",
        "        v = 0.0",
        "        counts[0] += 1",
        f"    if v > v_prev + {_lit(safety.slew_per_tick)}:",
        f"        v = v_prev + {_lit(safety.slew_per_tick)}",
        "        counts[1] += 1",
        f"    elif v < v_prev - {_lit(safety.slew_per_tick)}:",
        f"        v = v_prev - {_lit(safety.slew_per_tick)}",
        "        counts[1] += 1",
    ]
    # equivalent input of the voltage applied
    if imap.kind == "none":
        lines.append(f"    ue = v - {_lit(v0)}")
    else:
        quad_eq = f"ue = (v*v - {_lit(v0 * v0)})*{_lit(imap.q)}"
        if imap.kind == "static":
            last = len(imap._u_tab) - 1
            lines += [
                f"    if v >= {_lit(v0)}:",
                f"        q = (v - {_lit(v0)})*{_lit(1.0 / imap._v_step)}",
                "        i = floor(q)",
                f"        if i >= {last}:",
                f"            ue = {_lit(imap._u_tab[-1])}",
                "        else:",
                "            ue = ut[i] + (q - i)*ud[i]",
                "    else:",
                f"        {quad_eq}",
            ]
        else:
            lines.append(f"    {quad_eq}")
    lines += advance
    lines += tickcode.time_update(d, "ue", force="F", plain=comp.plain)
    lines.append("    return v")
    source = "\n".join(lines) + "\n"
    counts = counts if counts is not None else [0, 0]
    ns: dict[str, object] = {"s": comp.s, "m": comp.m, "g": comp.g, "counts": counts,
                             "vt": imap._v_tab, "vd": _steps(imap._v_tab),
                             "ut": imap._u_tab, "ud": _steps(imap._u_tab), "sqrt": math.sqrt,
                             "floor": math.floor}
    tickcode.compile_tick(source, "grip-step", ns)
    if (core or CORE) == "c":
        return build_c_grip_step(comp, imap, safety, counts), counts, source
    return ns["step"], counts, source  # type: ignore[return-value]
