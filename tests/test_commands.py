"""The command table: one entry per command, used by the daemon, gripperctl and the docs."""

import json
import re
from pathlib import Path

import pytest

from gripperd.commands import COMMANDS, TABLE
from gripperd.ctl import build_parser
from gripperd.messages import ProtocolError, parse_request

DOCS = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def _subcommands() -> set[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return set(action.choices)


def test_every_command_has_a_gripperctl_subcommand_and_a_docs_entry():
    docs = DOCS.read_text()
    table = docs[docs.index("| cmd | arguments | effect |"):]
    table = table[:table.index("\n\n")]
    rows = set(re.findall(r"^\| `([a-z_]+)` \|", table, flags=re.M))
    subs = _subcommands()
    for c in TABLE:
        assert c.name.replace("_", "-") in subs, c.name
        assert c.name in rows, f"docs/protocol.md has no table row for {c.name}"
    assert rows <= set(COMMANDS), rows - set(COMMANDS)


EXAMPLES = {"model": {"sample_rate_Hz": 20000.0, "A": [[0.5]], "B": [1.0], "C": [1.0]}}
"""A valid value of each required argument that is not a number."""


def test_request_models_come_from_the_table():
    for c in TABLE:
        args = {f: EXAMPLES.get(f, 1e-6 if t is not bool else True)
                for f, t, d in c.fields if d is ...}
        req = parse_request(json.dumps({"v": 1, "cmd": c.name, **args}).encode())
        assert req.cmd == c.name and type(req) is c.model


@pytest.mark.parametrize("request_, code", [
    ({"v": 1, "cmd": "hold_voltage", "dv_V": False}, "bad_request"),
    ({"v": 1, "cmd": "grip", "force_N": "1e-5"}, "bad_request"),
    ({"v": 1, "cmd": "stats", "reset": "yes"}, "bad_request"),
    ({"v": 1, "cmd": "grip", "force_N": None}, "bad_request"),
    ({"v": True, "cmd": "status"}, "bad_version"),
    ({"v": 1, "cmd": "grip"}, "bad_request"),
    ({"v": 1, "cmd": "grip", "force_N": 1e-5, "extra": 1}, "bad_request"),
    ({"v": 1, "cmd": "nope"}, "unknown_command"),
])
def test_types_are_checked_not_coerced(request_, code):
    with pytest.raises(ProtocolError) as exc:
        parse_request(json.dumps(request_).encode())
    assert exc.value.code == code


def test_an_integer_is_a_number():
    assert parse_request(b'{"v": 1, "cmd": "move", "voltage_V": 30}').voltage_V == 30.0


@pytest.mark.parametrize("raw", [b"[" * 1000 + b"]" * 1000, b'{"a":' * 500 + b"1" + b"}" * 500,
                                 b"[" * 100000])
def test_deep_nesting_is_refused_before_the_parser(raw):
    with pytest.raises(ProtocolError) as exc:
        parse_request(raw[:4096])
    assert exc.value.code in ("bad_request", "too_large")


def test_brackets_inside_strings_do_not_count():
    req = parse_request(b'{"v": 1, "id": "[[[[[[[[[[[[", "cmd": "status"}')
    assert req.id == "[[[[[[[[[[[["


def test_bad_id_is_not_echoed():
    with pytest.raises(ProtocolError) as exc:
        parse_request(b'{"v": 1, "id": true, "cmd": "nope"}')
    assert exc.value.request_id is None


def test_limits_command_reports_the_configured_limits(sim_cfg):
    from gripperd.compensator import LqgCompensator
    from gripperd.design import design
    from gripperd.supervisor import Supervisor

    class Amp:
        max_voltage_V = 200.0
        enabled = False

        def write_voltage(self, v):
            pass

        def disable(self):
            pass

        def enable(self):
            pass

    sup = Supervisor(sim_cfg, LqgCompensator(design(sim_cfg)), Amp())

    class Host:
        pass

    host = Host()
    host.sup = sup
    req = parse_request(b'{"v": 1, "cmd": "limits"}')
    got = next(c for c in TABLE if c.name == "limits").run(host, req)
    assert got["voltage_max_V"] == sim_cfg.limits.voltage_max_V
    assert got["force_max_N"] == sim_cfg.limits.force_max_N
    assert got["slew_V_per_s"] == pytest.approx(sim_cfg.limits.slew_V_per_s)
