"""The registry of `gripperd simulate` experiments: name, where it lives, its help, its options.

The command line builds its choices and help from this table (nothing is imported until an
experiment runs), so adding an experiment is one entry here and its function, whose signature is
``f(cfg, seed, plot, **options) -> harness.ScenarioResult``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Experiment:
    name: str
    module: str
    function: str
    help: str
    plot: bool = True  # --plot FILE.png is supported (refused otherwise)
    options: tuple[str, ...] = ()  # extra keyword options it takes (e.g. "n")

    def load(self) -> Callable[..., Any]:
        return getattr(importlib.import_module(self.module), self.function)


EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment("step", "gripperd.scenarios", "scenario_step",
               "tare, approach, 10 uN grip, hold, release: the closed-loop table (Figs 14/15)"),
    Experiment("noise", "gripperd.scenarios", "scenario_noise",
               "raw against Kalman-filtered force, static and across a 10 V step (Fig 11)"),
    Experiment("static", "gripperd.scenarios", "scenario_static",
               "free actuated-arm tip displacement against voltage, 0-200 V (Fig 4)"),
    Experiment("identify", "gripperd.scenarios", "scenario_identify",
               "in-situ identification: open-loop steps while gripping, output-error fit",
               plot=False),
    Experiment("robustness", "gripperd.studies", "study_robustness",
               "mismatch table: the paper's and the offset-free design under plant errors"),
    Experiment("sweep", "gripperd.studies", "study_sweep",
               "balls of 60-95 um, fixed V_in0 against gain scheduling", plot=False),
    Experiment("montecarlo", "gripperd.montecarlo", "study_montecarlo",
               "N truth plants from the stated ranges: paper, offset-free and default design "
               "(--oracle: and the LQG on each draw's exact plant)",
               options=("n", "oracle")),
    Experiment("calibrate", "gripperd.calibration_sim", "simulate_calibrate",
               "S_n against the interferometer on a truth plant whose sensitivity is off: true "
               "and calibrated S_n, the 10 uN grip before and after", plot=False),
    Experiment("retune", "gripperd.retune_sim", "simulate_retune",
               "identify on the simulated plant, adopt the proposal as the design model, the "
               "10 uN grip before and after, judged against the bounds", plot=False),
)

BY_NAME: dict[str, Experiment] = {e.name: e for e in EXPERIMENTS}


def help_text() -> str:
    """One line per experiment, for ``gripperd simulate --help``."""
    width = max(len(e.name) for e in EXPERIMENTS)
    return "\n".join(f"  {e.name:<{width}}  {e.help}" for e in EXPERIMENTS)
