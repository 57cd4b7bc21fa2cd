"""The reproduction's case files: `tools/reproduce/cases/<case>.toml`, scenario-format TOML.

Each file is an ordinary geol1 scenario (`geol1.scenario.load_scenario`): the vehicle, `[plant]`
(added mass, disturbance, initial state; parsed by `sim_plant.plant.PlantConfig`), `[ground]`
(trajectory; `ground.trajectories.trajectory_from_dict`), plus a `[reproduce]` section with what
the reproduction itself needs (horizons, steps, windows, the divergence/failure rules). Every
number of Section V lives in these files, none in code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from geol1.config import ConfigError, from_dict, positive, require
from geol1.scenario import Scenario, load_scenario
from geol1.tools.reproduce.metrics import DivergenceRule, FailureRule, roll_grid

CASE_DIR = Path(__file__).parent / "cases"
CASES = ("case1", "case2", "sweep", "step")
SEMANTICS = ("continuous", "discrete")


def _semantics(v: str, where: str) -> None:
    require(v in SEMANTICS, where, f"must be one of {SEMANTICS}, got {v!r}")


@dataclass(frozen=True)
class CircleSettings:
    """`[reproduce]` of case1/case2 (s, deg)."""

    R_hat_attitude_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))
    controllers: tuple[str, ...] = ("l1", "l1_discrete", "pd")
    dt_continuous: float = 1e-4
    tick_discrete: float = 1e-3
    quick_duration: float = 8.0
    rms_window: float = 5.0
    theta_window: float = 5.0
    final_window: float = 1.0
    log_dt: float = 0.01
    quick_dt_continuous: float = 0.0  # s; 0: dt_continuous also with --quick
    dt_continuous_pd: float = 0.0  # s, RK4 step of the (stateless, non-stiff) PD runs; 0: dt_continuous
    divergence: DivergenceRule = field(default_factory=DivergenceRule)

    def __post_init__(self) -> None:
        for k in ("dt_continuous", "tick_discrete", "quick_duration", "rms_window", "theta_window",
                  "final_window", "log_dt"):
            positive(getattr(self, k), k)
        positive(self.quick_dt_continuous, "quick_dt_continuous", allow_zero=True)
        positive(self.dt_continuous_pd, "dt_continuous_pd", allow_zero=True)

    def for_horizon(self, T: float, quick: bool) -> "CircleSettings":
        """Windows no longer than half the run (a --quick horizon), and the --quick step."""
        s = replace(self, rms_window=min(self.rms_window, T / 2), theta_window=min(self.theta_window, T / 2),
                    final_window=min(self.final_window, T / 4),
                    divergence=replace(self.divergence, t_settle=min(self.divergence.t_settle, T / 2)))
        if quick and self.quick_dt_continuous > 0:
            s = replace(s, dt_continuous=self.quick_dt_continuous)
        return s
        for c in self.controllers:
            require(c in ("l1", "l1_discrete", "pd"), "controllers", f"unknown controller key {c!r}")


@dataclass(frozen=True)
class SweepQuick:
    roll_deg_step: float = 20.0
    roll_deg_stop: float = 160.0


@dataclass(frozen=True)
class SweepSettings:
    """`[reproduce]` of sweep.toml."""

    controllers: tuple[str, ...] = ("euler_l1", "geometric_l1")
    m_a: tuple[float, ...] = (0.0, 0.25, 0.5)
    roll_deg_start: float = 0.0
    roll_deg_step: float = 5.0
    roll_deg_stop: float = 175.0
    roll_deg_last: float = 179.0
    semantics: str = "discrete"
    dt: float = 1e-3
    workers: int = 2
    psi_fail: float = 0.1
    psi_fail_sensitivity: tuple[float, ...] = (0.01, 0.5)
    euler_reference: str = "so3"  # EulerL1Gains.reference: where the Euler law's reference model evolves
    min_runs_per_job: int = 1000  # a controller's grid is split over the workers only into chunks this big
    quick: SweepQuick = field(default_factory=SweepQuick)

    def __post_init__(self) -> None:
        _semantics(self.semantics, "semantics")
        require(self.euler_reference in ("so3", "euler"), "euler_reference",
                f"must be 'so3' or 'euler', got {self.euler_reference!r}")
        positive(self.dt, "dt")
        require(self.workers >= 1, "workers", f"must be >= 1, got {self.workers}")
        require(self.min_runs_per_job >= 1, "min_runs_per_job", f"must be >= 1, got {self.min_runs_per_job}")
        for m in self.m_a:
            positive(m, "m_a", allow_zero=True)
        for c in self.controllers:
            require(c in ("euler_l1", "geometric_l1"), "controllers", f"unknown controller key {c!r}")
        FailureRule(self.psi_fail)

    def grid(self, quick: bool) -> np.ndarray:
        """Initial roll errors (deg) of the true and of the reference model."""
        step = self.quick.roll_deg_step if quick else self.roll_deg_step
        stop = self.quick.roll_deg_stop if quick else self.roll_deg_stop
        return roll_grid(self.roll_deg_start, step, stop, self.roll_deg_last)


@dataclass(frozen=True)
class StepSettings:
    """`[reproduce]` of step.toml."""

    controllers: tuple[str, ...] = ("l1", "pd", "pid")
    step_roll_deg: float = 30.0
    step_pitch_deg: float = 30.0
    step_yaw_deg: float = 30.0
    saturation: float = 5.0
    semantics: str = "discrete"
    dt: float = 1e-3
    quick_duration: float = 3.0
    ss_window: float = 2.0
    settle_band: float = 0.05
    log_dt: float = 0.002
    workers: int = 2
    k_I_grid: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 4.0)
    quick_k_I_grid: tuple[float, ...] = (0.0, 1.0, 4.0)

    def __post_init__(self) -> None:
        _semantics(self.semantics, "semantics")
        for k in ("saturation", "dt", "quick_duration", "ss_window", "settle_band", "log_dt"):
            positive(getattr(self, k), k)
        require(len(self.k_I_grid) >= 1, "k_I_grid", "needs at least one value")
        for k in (*self.k_I_grid, *self.quick_k_I_grid):
            positive(k, "k_I_grid", allow_zero=True)

    @property
    def target_deg(self) -> np.ndarray:
        return np.array([self.step_roll_deg, self.step_pitch_deg, self.step_yaw_deg])


SETTINGS = {"case1": CircleSettings, "case2": CircleSettings, "sweep": SweepSettings, "step": StepSettings}


@dataclass(frozen=True)
class Case:
    """A loaded case: the scenario (vehicle + raw role sections) and its reproduce settings."""

    name: str
    scenario: Scenario
    settings: Any

    def duration(self, quick: bool) -> float:
        q = getattr(self.settings, "quick_duration", None)
        return float(min(q, self.scenario.duration)) if (quick and q) else self.scenario.duration

    def plant_config(self):
        from geol1.sim_plant.plant import PlantConfig

        return PlantConfig.from_dict(self.scenario.section("plant"), "plant")

    def plant_params(self, m_a: float | None = None):
        """sim_plant PlantParams: the vehicle plus the case's added mass (m_a overridden if given)."""
        from geol1.sim_plant.dynamics import PlantParams
        from geol1.vehicle import AddedMass

        added = self.plant_config().added_mass
        if m_a is not None:
            added = AddedMass(m_a=float(m_a), r_a=added.r_a)
        return PlantParams(vehicle=self.scenario.vehicle, added=added)

    def position_gains(self):
        """ground.position PositionGains from the case's `[ground.position]` (defaults if absent)."""
        from geol1.ground.position import gains_from_dict

        return gains_from_dict(self.scenario.section("ground").get("position", {}), "ground.position")

    def trajectory(self):
        from geol1.ground.trajectories import trajectory_from_dict

        g = self.scenario.section("ground")
        if "trajectory" not in g:
            raise ConfigError(f"{self.scenario.source}: ground.trajectory: missing")
        return trajectory_from_dict(g["trajectory"], "ground.trajectory")


def load_case(name: str, path: str | Path | None = None) -> Case:
    """Load `cases/<name>.toml` (or `path`); errors name the file and the dotted field."""
    if name not in SETTINGS:
        raise ConfigError(f"reproduce: unknown case {name!r} (known: {', '.join(CASES)})")
    p = Path(path) if path is not None else CASE_DIR / f"{name}.toml"
    sc = load_scenario(p)
    try:
        settings = from_dict(SETTINGS[name], sc.section("reproduce"), "reproduce")
    except ConfigError as exc:
        raise ConfigError(f"{p.name}: {exc}") from None
    return Case(name=name, scenario=sc, settings=settings)


def with_duration(case: Case, duration: float) -> Case:
    """A copy of the case with another horizon (tests use short ones)."""
    require(math.isfinite(duration) and duration > 0, "duration", f"must be > 0, got {duration}")
    return replace(case, scenario=replace(case.scenario, duration=float(duration)))
