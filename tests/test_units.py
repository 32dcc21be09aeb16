"""Reading forces and voltages from the command line, and showing them."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gripperd.units import (
    format_duration,
    format_force,
    format_voltage,
    parse_force,
    parse_voltage,
)

MICRO_SIGN, GREEK_MU = "\u00b5", "\u03bc"


@pytest.mark.parametrize(("text", "newtons"), [
    ("10e-6", 1e-5),
    ("10uN", 1e-5),
    (f"10{MICRO_SIGN}N", 1e-5),
    (f"10{GREEK_MU}N", 1e-5),
    ("10 uN", 1e-5),
    (" 10uN ", 1e-5),
    ("0.01mN", 1e-5),
    ("500nN", 5e-7),
    ("1e-5N", 1e-5),
    ("1e-5 N", 1e-5),
    ("1.5e3nN", 1.5e-6),
    ("+.5uN", 5e-7),
    ("250pN", 2.5e-10),
    ("0", 0.0),
    ("-2uN", -2e-6),
])
def test_parse_force_table(text: str, newtons: float) -> None:
    # exact equality: the prefix is applied in decimal, so every spelling rounds the same way
    assert parse_force(text) == newtons


@pytest.mark.parametrize(("text", "volts"), [
    ("30", 30.0), ("30V", 30.0), ("30 V", 30.0), ("500mV", 0.5), ("12.5V", 12.5), ("0", 0.0),
    ("1kV", 1000.0),
])
def test_parse_voltage_table(text: str, volts: float) -> None:
    assert parse_voltage(text) == volts


@pytest.mark.parametrize(("text", "fragment"), [
    ("10 kg", "cannot read '10 kg' as a force: use e.g. 10uN or 10e-6"),
    ("10V", "unit 'V' is not N"),
    ("10u", "unit 'u' is not N"),
    ("10un", "unit 'un' is not N"),
    ("10MN", "unit 'MN' is not N"),
    ("nan", "not a finite number"),
    ("NaN", "not a finite number"),
    ("inf", "not a finite number"),
    ("-inf", "not a finite number"),
    ("1e400", "too large"),
    ("1e999999999uN", "too large"),
    ("", "empty force"),
    ("   ", "empty force"),
    ("abc", "cannot read 'abc' as a force"),
    ("0x10", "cannot read '0x10' as a force"),
    ("10_000", "cannot read '10_000' as a force"),
    ("10 N N", "cannot read '10 N N' as a force"),
    ("1,5uN", "cannot read '1,5uN' as a force"),
])
def test_parse_force_rejects(text: str, fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_force(text)
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("text", ["30 N", "nan", "", "30v", "V", "30 volts"])
def test_parse_voltage_rejects(text: str) -> None:
    with pytest.raises(ValueError, match="voltage"):
        parse_voltage(text)


def test_parse_rejects_non_text() -> None:
    with pytest.raises(TypeError):
        parse_force(1e-5)  # type: ignore[arg-type]


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_plain_si_number_round_trips(x: float) -> None:
    assert parse_force(repr(x)) == x
    assert parse_voltage(repr(x)) == x


@given(st.integers(min_value=-10**12, max_value=10**12),
       st.sampled_from([("pN", -12), ("nN", -9), ("uN", -6), (f"{MICRO_SIGN}N", -6),
                        (f"{GREEK_MU}N", -6), ("mN", -3), ("N", 0), ("kN", 3)]),
       st.sampled_from(["", " "]))
def test_prefixed_equals_scientific(n: int, unit: tuple[str, int], space: str) -> None:
    suffix, exponent = unit
    assert parse_force(f"{n}{space}{suffix}") == float(f"{n}e{exponent}")


def test_format_force() -> None:
    assert format_force(1e-5) == f"10.00 {MICRO_SIGN}N"
    assert format_force(2.5e-7, digits=3) == f"0.250 {MICRO_SIGN}N"
    assert format_force(-1e-6) == f"-1.00 {MICRO_SIGN}N"
    assert format_force(None) == "-"
    assert format_force(math.nan) == "-"
    assert parse_force(format_force(1.234e-5)) == 1.234e-5  # display text reads back


def test_format_voltage_and_duration() -> None:
    assert format_voltage(30) == "30.000 V"
    assert format_voltage(None) == "-"
    assert format_duration(1.23e-5) == f"12.3 {MICRO_SIGN}s"
    assert format_duration(2.5e-3) == "2.5 ms"
    assert format_duration(4e-8) == "40 ns"
    assert format_duration(1234.5) == "1234.5 s"
    assert format_duration(0.0) == "0 s"
    assert format_duration(math.inf) == "-"
    assert format_duration(True) == "-"
