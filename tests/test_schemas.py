"""The JSON Schemas in docs/ are the ones the models generate, every command has a reply model,
and the daemon's real replies (through `gripperctl send`) validate against those models."""

from __future__ import annotations

import json
import subprocess
import sys

from gripperd import schemas
from gripperd.commands import TABLE
from tests.conftest import ROOT
from tests.test_daemon import daemon  # noqa: F401  (the fixture)


def test_committed_schemas_are_current():
    stale = schemas.stale()
    assert stale == [], f"stale: {[str(p.relative_to(ROOT)) for p in stale]}: gripperd schemas"
    r = subprocess.run([sys.executable, "-m", "gripperd.cli", "schemas", "--check"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_every_command_has_its_request_and_reply_schema():
    names = {p.name for p in (ROOT / "docs" / "schemas").glob("*.json")}
    for c in TABLE:
        assert c.name in schemas.REPLIES
        assert {f"request.{c.name}.schema.json", f"reply.{c.name}.schema.json"} <= names
    grip = json.loads((ROOT / "docs" / "schemas" / "request.grip.schema.json").read_text())
    assert grip["required"] == ["v", "cmd", "force_N"] and grip["additionalProperties"] is False
    config = json.loads((ROOT / "docs" / "config.schema.json").read_text())
    assert "required" not in json.dumps(config) and "extends" in config["properties"]
    assert config["$defs"]["LimitParams"]["properties"]["voltage_max_V"]["maximum"] == 200.0


def _send(endpoint: str, request: str) -> tuple[int, dict]:
    r = subprocess.run([sys.executable, "-m", "gripperd.ctl", "--endpoint", endpoint,
                        "--timeout", "5", "send", request], capture_output=True, text=True,
                       timeout=60)
    return r.returncode, json.loads(r.stdout)


def test_real_replies_validate(daemon):  # noqa: F811
    _, _, tmp = daemon
    endpoint = f"ipc://{tmp}/cmd.sock"
    for c in TABLE:
        if not c.query:
            continue
        code, reply = _send(endpoint, json.dumps({"cmd": c.name}))
        assert code == 0, reply
        schemas.REPLIES[c.name].model_validate(reply)
    code, reply = _send(endpoint, '{"cmd": "grip", "force_N": 1e-05}')
    assert code == 0 and schemas.REPLIES["grip"].model_validate(reply).state in ("TARE",
                                                                                 "APPROACH")
    code, reply = _send(endpoint, '{"cmd": "grip", "force_N": "1e-5"}')  # strict types
    assert code == 3
    assert schemas.ErrorReply.model_validate({**reply, "id": None}).error.code == "bad_request"
    code, reply = _send(endpoint, '{"cmd": "move", "voltage_V": 500}')
    assert code == 3 and reply["error"]["code"] in ("out_of_range", "bad_state")
