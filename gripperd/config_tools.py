"""`gripperd config check|show`: validate a configuration file, print the merged configuration.

``check`` loads a file with its whole ``extends`` chain and validates it: the errors, one line
each (file and dotted field), or nothing.  ``show`` prints the merged and validated
configuration, every default filled in, as TOML (loadable again: ``gripperd run --config`` on
its output runs the same rig) or as JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from gripperd.config import Config, ConfigError, load_config


def check(path: str | Path) -> list[str]:
    """The errors of a configuration file, one line each; empty when it is valid."""
    try:
        load_config(path)
    except ConfigError as exc:
        return [line for line in str(exc).splitlines() if line.strip()] or [str(exc)]
    return []


def as_dict(cfg: Config) -> dict[str, Any]:
    """The validated configuration as plain data (what ``describe`` sends as config_json)."""
    return cfg.model_dump(mode="json")


# ----------------------------------------------------------------------------- TOML


def _key(k: str) -> str:
    bare = k and all(c.isalnum() or c in "-_" for c in k)
    return k if bare else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string is a JSON string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()
                               if x is not None) + "}"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def to_toml(data: dict[str, Any]) -> str:
    """Tables as ``[a.b]`` sections, scalars and arrays inline; a None value (not set) is a
    comment, since TOML has no null."""
    lines: list[str] = []

    def table(prefix: tuple[str, ...], d: dict[str, Any]) -> None:
        scalars = [(k, v) for k, v in d.items() if not isinstance(v, dict)]
        tables = [(k, v) for k, v in d.items() if isinstance(v, dict)]
        if prefix and (scalars or not tables):
            if lines:
                lines.append("")
            lines.append(f"[{'.'.join(_key(p) for p in prefix)}]")
        for k, v in scalars:
            lines.append(f"# {_key(k)}: not set" if v is None else f"{_key(k)} = {_value(v)}")
        for k, v in tables:
            table((*prefix, k), v)

    table((), data)
    return "\n".join(lines) + "\n"


def show(path: str | Path | None, as_json: bool) -> str:
    """The merged, validated configuration as TOML or JSON text (raises ConfigError)."""
    data = as_dict(load_config(path))
    if as_json:
        return json.dumps(data, indent=2, allow_nan=False) + "\n"
    return to_toml(data)
