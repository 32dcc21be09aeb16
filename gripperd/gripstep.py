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
from collections.abc import Callable

from gripperd import tickcode
from gripperd.actuation import InputMap
from gripperd.compensator import LqgCompensator, gain_error_lines
from gripperd.safety import SafetyChain
from gripperd.tickcode import lit as _lit


def _steps(table: list[float]) -> list[float]:
    """The differences of neighbouring entries: the interpolation ``t[i] + f (t[i+1] - t[i])``
    reads one precomputed float instead of two entries and a subtraction (the same float)."""
    return [b - a for a, b in zip(table, table[1:], strict=False)]


def build_grip_step(comp: LqgCompensator, imap: InputMap, safety: SafetyChain,
                    counts: list[int] | None = None
                    ) -> tuple[Callable[[float, float, float], float], list[int], str]:
    """(step, counts, source): the fused GRIP tick for these pieces (``counts``, when given,
    is shared: the steps of several operating points count into one list).  The time update
    is written as the compensator's is (``comp.plain``: the matrix product)."""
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
    return ns["step"], counts, source  # type: ignore[return-value]
