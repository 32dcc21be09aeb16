"""Reading and showing physical quantities on the command line; SI floats everywhere inside.

``parse_force("10uN") == parse_force("10µN") == parse_force("10e-6") == 1e-5`` (newtons);
``parse_voltage("500mV") == 0.5`` (volts).  A bare number is taken in SI base units; a unit, if
given, may carry one SI prefix (p n u µ m k).  Both micro signs (U+00B5 and U+03BC) are accepted.
"""

from __future__ import annotations

import math
import re
from decimal import Decimal

# power of ten of each prefix; micro: ASCII 'u', MICRO SIGN U+00B5, GREEK SMALL LETTER MU U+03BC
PREFIXES: dict[str, int] = {
    "p": -12, "n": -9, "u": -6, "\u00b5": -6, "\u03bc": -6, "m": -3, "": 0, "k": 3,
}
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_QUANTITY = re.compile(rf"^\s*(?P<num>{_NUMBER})\s*(?P<unit>\S*)\s*$")
_PREFIX_PATTERN = "|".join(re.escape(p) for p in PREFIXES if p)


def _parse(text: str, kind: str, unit: str, example: str) -> float:
    """``text`` as a finite number of ``unit`` (SI base), with an optional prefixed unit."""
    if not isinstance(text, str):
        raise TypeError(f"{kind} must be given as text, not {type(text).__name__}")
    hint = f"use e.g. {example}"
    if not text.strip():
        raise ValueError(f"empty {kind}: {hint}")
    match = _QUANTITY.match(text)
    if match is None:
        if text.strip().lower().lstrip("+-") in ("nan", "inf", "infinity"):
            raise ValueError(f"cannot read {text!r} as a {kind}: not a finite number")
        raise ValueError(f"cannot read {text!r} as a {kind}: {hint}")
    suffix = match["unit"]
    exponent = 0
    if suffix:
        unit_match = re.fullmatch(rf"(?P<prefix>{_PREFIX_PATTERN})?{re.escape(unit)}", suffix)
        if unit_match is None:
            raise ValueError(f"cannot read {text!r} as a {kind}: {hint} (unit {suffix!r} is "
                             f"not {unit} with an optional prefix p n u \u00b5 m k)")
        exponent = PREFIXES[unit_match["prefix"] or ""]
    # exact decimal arithmetic, one rounding: "10uN", "0.01mN" and "10e-6" give the same float
    try:
        value = float(Decimal(match["num"]).scaleb(exponent))
    except ArithmeticError:
        value = math.inf
    if not math.isfinite(value):
        raise ValueError(f"cannot read {text!r} as a {kind}: too large")
    return value


def parse_force(text: str) -> float:
    """A force in newtons from ``10e-6``, ``10uN``, ``10 µN``, ``0.01mN``, ``500nN``, ``1e-5N``."""
    return _parse(text, "force", "N", "10uN or 10e-6")


def parse_voltage(text: str) -> float:
    """A voltage in volts from ``30``, ``30V``, ``30 V``, ``500mV``."""
    return _parse(text, "voltage", "V", "30V or 500mV")


def _finite(value: object) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def format_force(force_N: float | None, digits: int = 2) -> str:
    """``1e-5`` -> ``"10.00 µN"``; always micronewtons, so columns line up; ``"-"`` if unknown."""
    value = _finite(force_N)
    return "-" if value is None else f"{value * 1e6:.{digits}f} \u00b5N"


def format_voltage(voltage_V: float | None, digits: int = 3) -> str:
    """``30`` -> ``"30.000 V"``; ``"-"`` if unknown."""
    value = _finite(voltage_V)
    return "-" if value is None else f"{value:.{digits}f} V"


def format_duration(seconds: float | None) -> str:
    """A short time with a readable prefix: ``1.23e-5`` -> ``"12.3 µs"``; ``"-"`` if unknown."""
    value = _finite(seconds)
    if value is None:
        return "-"
    mag = abs(value)
    if mag == 0.0 or mag >= 1.0:
        return f"{value:.6g} s"
    if mag >= 1e-3:
        return f"{value * 1e3:.3g} ms"
    if mag >= 1e-6:
        return f"{value * 1e6:.3g} \u00b5s"
    return f"{value * 1e9:.3g} ns"
