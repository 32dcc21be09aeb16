"""Identify, redesign, verify: adopt an identification's ``[published_model]`` proposal as the
design model (docs/model.md, "Identify, redesign, verify").

``adopt_model`` merges a proposal over a configuration as an ``extends`` chain would (a file that
``extends`` yours and holds the proposal gives the same configuration), validating the model
strictly: finite, the shapes of a 4-state single-input single-output model, a stable A, and a
design that computes.  ``compare`` puts the old and the new design's figures side by side.  No
simulation here: ``gripperctl`` imports this module (the simulated loop is in
gripperd/identification_sim.py, ``simulate_retune``).

The running daemon adopts a model the same way (``load_model``, gripperd/daemon.py): the request
carries the proposal's ``[published_model]`` table as a JSON object; ``model_summary`` is what
``status`` and ``describe`` then say of the model in use, ``model_toml`` the text appended to the
configuration's in ``describe`` (so that ``config_toml`` and ``config_json`` still agree), and
``verify`` the noise-free figures a new design must keep (``gripperctl retune``).
"""

from __future__ import annotations

import math
import tomllib
from typing import Any

import numpy as np

from gripperd.config import Config, merge_tables
from gripperd.design import Design, design


class ModelError(ValueError):
    """A model proposal that cannot be adopted (malformed, unstable, or no design)."""


def check_model(A: Any, B: Any, C: Any, sample_rate_Hz: Any, rate_Hz: float) -> None:
    """Strict validation of a proposed design model; ModelError naming what is wrong."""
    try:
        a = np.asarray(A, dtype=float)
        b = np.asarray(B, dtype=float)
        c = np.asarray(C, dtype=float)
        fs = float(sample_rate_Hz)
    except (TypeError, ValueError):
        raise ModelError("A, B, C and sample_rate_Hz must be numbers (A a square matrix, B and "
                         "C one row each)") from None
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
        raise ModelError(f"A must be square, not of shape {a.shape}")
    n = a.shape[0]
    if b.shape != (n,) or c.shape != (n,):
        raise ModelError(f"B and C must hold {n} values each (shapes {b.shape}, {c.shape})")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(c))
            and math.isfinite(fs)):
        raise ModelError("the model holds non-finite values")
    if fs != rate_Hz:
        raise ModelError(f"the model is sampled at {fs:g} Hz, the loop runs at {rate_Hz:g} Hz")
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    if not rho < 1.0:
        raise ModelError(f"A is not stable (spectral radius {rho:.6f})")
    if not abs(float(c @ np.linalg.solve(np.eye(n) - a, b))) > 0.0:
        raise ModelError("the model has no DC gain")


def check_proposal(cfg: Config, pm: dict[str, Any]) -> None:
    """The cheap part of ``adopt_model``'s validation (no design computed): ``check_model`` at
    the loop's rate, and one state per ``[design] state_bounds`` entry; ModelError."""
    check_model(pm.get("A"), pm.get("B"), pm.get("C"), pm.get("sample_rate_Hz"),
                cfg.loop.rate_Hz)
    if len(pm["A"]) != len(cfg.design.state_bounds):
        raise ModelError(f"the model has {len(pm['A'])} states, [design] state_bounds "
                         f"{len(cfg.design.state_bounds)}")


def adopt_model(cfg: Config, proposal: str | dict[str, Any]) -> tuple[Config, Design]:
    """``cfg`` with the proposal's ``[published_model]`` as its design model (``design.model =
    "published"``), and the design computed on it; ModelError when it cannot be adopted."""
    try:
        table = tomllib.loads(proposal) if isinstance(proposal, str) else dict(proposal)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"the proposal is not TOML: {exc}") from None
    pm = table.get("published_model")
    if not isinstance(pm, dict):
        raise ModelError("the proposal holds no [published_model] table")
    check_proposal(cfg, pm)
    data = merge_tables(cfg.model_dump(mode="json"),
                        {"published_model": pm, "design": {"model": "published"}})
    try:
        new = Config.model_validate({**data, "source_text": cfg.source_text})
    except ValueError as exc:
        raise ModelError(f"the adopted configuration does not validate: "
                         f"{str(exc).splitlines()[0]}") from None
    try:
        d = design(new)
    except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:
        raise ModelError(f"no design on the proposed model: {exc}") from None
    if not (np.all(np.isfinite(d.Kc)) and np.all(np.isfinite(d.M)) and math.isfinite(d.Lc)):
        raise ModelError("the design on the proposed model is not finite")
    return new, d


def compare(old: Design, new: Design) -> dict[str, Any]:
    """The two designs' model figures and noise-free closed-loop figures (design model)."""
    def figures(d: Design) -> dict[str, Any]:
        m = d.plant_model
        cl = d.closed_loop
        return {"modes": [list(x) for x in _modes(m)], "dc_gain": float(m.dc_gain()),
                "closed_loop": cl.as_dict() if hasattr(cl, "as_dict") else dict(cl)}
    return {"old": figures(old), "new": figures(new)}


def verify(old: Design, new: Design) -> list[str]:
    """The noise-free closed-loop bounds (gripperd/bounds.py, as the design report judges them)
    that the new design misses and the old one meets: a redesign must not lose any."""
    from gripperd.bounds import NOISE_FREE_BOUNDS, SPEC_BOUNDS, misses

    figures = compare(old, new)
    bounds = tuple(NOISE_FREE_BOUNDS.get(b.figure, b) for b in SPEC_BOUNDS)
    before = set(misses(figures["old"]["closed_loop"], bounds))
    return [m for m in misses(figures["new"]["closed_loop"], bounds) if m not in before]


def model_summary(cfg: Config, source: str) -> dict[str, Any]:
    """What ``status`` and ``describe`` say of the design model in use: where it comes from
    (``configured``: the daemon's configuration; ``loaded``: ``load_model``), its modes
    ((frequency Hz, damping ratio), as ``gripperd design`` reports them) and its DC gain."""
    from gripperd.physics import design_model

    base, _ = design_model(cfg)
    return {"source": source,
            "modes": [[float(f), float(z)] for f, z in _modes(base)],
            "dc_gain_N_per_V": float(base.dc_gain())}


def model_toml(pm: dict[str, Any]) -> str:
    """A ``[published_model]`` table (and ``design.model = "published"``) as TOML text, every
    number exact (``repr``)."""
    def row(values: Any) -> str:
        return "[" + ", ".join(repr(float(v)) for v in values) + "]"

    return "\n".join([
        "[published_model]",
        f"sample_rate_Hz = {float(pm['sample_rate_Hz'])!r}",
        "A = [" + ",\n     ".join(row(r) for r in pm["A"]) + "]",
        f"B = {row(pm['B'])}",
        f"C = {row(pm['C'])}",
        "",
        "[design]",
        'model = "published"',
        "",
    ])


def _modes(m: Any) -> list[tuple[float, float]]:
    try:
        return list(m.modes())
    except (AttributeError, ValueError):
        return []
