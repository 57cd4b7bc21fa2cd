"""Scenario files: one TOML per flight, each role reads its own section.

A scenario names a vehicle (a file in `geol1/vehicles/` or an inline `[vehicle]` table) and holds
sections that belong to the roles: `[plant]` (added mass, disturbance, initial state, sensors),
`[ground]` (trajectory, position gains), `[onboard]` (attitude controller and gains), `[link]`
(emulated WiFi profile). The shared core cannot import the roles, so it parses only the common
part; each role builds its frozen config with `geol1.config.from_dict(Cls, s.section("plant"),
"plant")`, and errors name the dotted field.

Lookup: `load_scenario("hover")` reads `geol1/scenarios/hover.toml`; a path to a file works too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from geol1.config import ConfigError, from_dict, load_toml, positive
from geol1.vehicle import Vehicle

SCENARIO_DIR = Path(__file__).parent / "scenarios"
VEHICLE_DIR = Path(__file__).parent / "vehicles"
SECTIONS = ("plant", "ground", "onboard", "link", "reproduce")


def load_vehicle(name_or_path: str | Path) -> Vehicle:
    """Vehicle from `geol1/vehicles/<name>.toml` or a file path."""
    p = Path(name_or_path)
    if not p.suffix:
        p = VEHICLE_DIR / f"{name_or_path}.toml"
        if not p.exists():
            known = ", ".join(sorted(q.stem for q in VEHICLE_DIR.glob("*.toml")))
            raise ConfigError(f"vehicle: unknown vehicle {name_or_path!r} (known: {known})")
    try:
        data = load_toml(p)
    except ConfigError as exc:  # name the field that pointed at the file
        raise ConfigError(f"vehicle: {exc}") from None
    data.pop("description", None)
    return from_dict(Vehicle, data, "vehicle")


@dataclass(frozen=True)
class Scenario:
    """The common part of a scenario; role sections stay raw dicts until the role parses them."""

    name: str
    vehicle: Vehicle
    duration: float = 20.0
    description: str = ""
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        positive(self.duration, "duration")

    def section(self, name: str) -> dict[str, Any]:
        """A role's raw section (empty when absent)."""
        return dict(self.sections.get(name, {}))


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    p = SCENARIO_DIR / f"{name_or_path}.toml"
    if not p.exists():
        raise ConfigError(
            f"scenario: unknown scenario {str(name_or_path)!r} (known: {', '.join(scenario_names())})"
        )
    return p


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate the common part of a scenario file."""
    p = scenario_path(name_or_path)
    data = load_toml(p)
    known = {"name", "description", "duration", "vehicle", *SECTIONS}
    for k in data:
        if k not in known:
            raise ConfigError(f"{k}: unknown top-level key in {p.name} (known: {', '.join(sorted(known))})")
    veh = data.get("vehicle", "paper-sim")
    if isinstance(veh, str):
        vehicle = load_vehicle(veh)
    elif isinstance(veh, dict):
        base = veh.pop("base", None)
        if base is not None:
            from geol1.config import to_dict

            merged = to_dict(load_vehicle(base))
            merged.update(veh)
            veh = merged
        vehicle = from_dict(Vehicle, veh, "vehicle")
    else:
        raise ConfigError(f"vehicle: expected a vehicle name or table, got {veh!r}")
    duration = data.get("duration", 20.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)):
        raise ConfigError(f"duration: expected a number of seconds, got {duration!r}")
    sections = {}
    for s in SECTIONS:
        if s in data:
            if not isinstance(data[s], dict):
                raise ConfigError(f"{s}: expected a table")
            sections[s] = data[s]
    return Scenario(
        name=str(data.get("name", p.stem)),
        vehicle=vehicle,
        duration=float(duration),
        description=str(data.get("description", "")),
        sections=sections,
        source=str(p),
    )
