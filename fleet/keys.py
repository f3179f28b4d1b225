"""Every Zenoh key expression of the fleet, built in one place (house style 3).

Layout, under a fleet id (``fleet/<fleet>``)::

    vehicle/<name>/acoustic/tx          acoustic transmissions, agent -> channel emulator
    vehicle/<name>/acoustic/rx          arrivals, channel emulator -> agent (at the arrival time)
    vehicle/<name>/telemetry/<topic>    telemetry for shoreside (map, graph, plan, status)
    vehicle/<name>/state/<topic>        queryable latest state (a restarted dashboard catches up)
    vehicle/<name>/setpoint             guidance setpoints, agent -> simulator (sim-driven vehicles)
    sim/truth/<name>                    simulator truth (sim only)
    sim/frames/<name>                   sensor keyframes, simulator -> agent
    sim/history/<name>/<first>          queryable: the keyframes from index <first> on (a late agent catches up)
    emulator/clock                      queryable: the mission clock (epoch and time scale)
    emulator/events                     per-packet fates
    emulator/faults/set                 operator fault settings
    emulator/faults/applied             what the emulator applies
    alive/<role>/<name>                 liveliness tokens (role: agent, emulator, sim, dashboard, recorder)
"""

from __future__ import annotations

import re
from typing import Final, Literal

__all__ = [
    "ROLES",
    "TELEMETRY_TOPICS",
    "FleetKeys",
    "validate_name",
]

TelemetryTopic = Literal["map", "graph", "plan", "status"]
Role = Literal["agent", "emulator", "sim", "dashboard", "recorder"]
TELEMETRY_TOPICS: Final[tuple[str, ...]] = ("map", "graph", "plan", "status")
ROLES: Final[tuple[str, ...]] = ("agent", "emulator", "sim", "dashboard", "recorder")
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def validate_name(name: str, what: str = "name") -> str:
    """A key chunk: letters, digits, ``_`` and ``-`` only (no ``/``, ``*``, ``$``, ``?``, ``#``)."""
    if not _NAME.match(name):
        raise ValueError(f"{what} {name!r} must be 1-64 letters, digits, '_' or '-'")
    return name


class FleetKeys:
    """Key expressions of one fleet."""

    def __init__(self, fleet: str = "default") -> None:
        self.root = f"fleet/{validate_name(fleet, 'fleet id')}"

    def _vehicle(self, name: str) -> str:
        return f"{self.root}/vehicle/{validate_name(name, 'vehicle name')}"

    def acoustic_tx(self, name: str) -> str:
        return f"{self._vehicle(name)}/acoustic/tx"

    def acoustic_rx(self, name: str) -> str:
        return f"{self._vehicle(name)}/acoustic/rx"

    @property
    def all_acoustic_tx(self) -> str:
        return f"{self.root}/vehicle/*/acoustic/tx"

    def telemetry(self, name: str, topic: TelemetryTopic) -> str:
        if topic not in TELEMETRY_TOPICS:
            raise ValueError(f"telemetry topic {topic!r} must be one of {TELEMETRY_TOPICS}")
        return f"{self._vehicle(name)}/telemetry/{topic}"

    @property
    def all_telemetry(self) -> str:
        return f"{self.root}/vehicle/*/telemetry/*"

    def vehicle_telemetry(self, name: str) -> str:
        """Every telemetry topic of one vehicle."""
        return f"{self._vehicle(name)}/telemetry/*"

    def state(self, name: str, topic: TelemetryTopic) -> str:
        if topic not in TELEMETRY_TOPICS:
            raise ValueError(f"state topic {topic!r} must be one of {TELEMETRY_TOPICS}")
        return f"{self._vehicle(name)}/state/{topic}"

    @property
    def all_state(self) -> str:
        return f"{self.root}/vehicle/*/state/*"

    def vehicle_state(self, name: str) -> str:
        """Every latest-state topic of one vehicle."""
        return f"{self._vehicle(name)}/state/*"

    def setpoint(self, name: str) -> str:
        return f"{self._vehicle(name)}/setpoint"

    @property
    def all_setpoints(self) -> str:
        return f"{self.root}/vehicle/*/setpoint"

    @property
    def all_status(self) -> str:
        return f"{self.root}/vehicle/*/telemetry/status"

    def sim_frames(self, name: str) -> str:
        return f"{self.root}/sim/frames/{validate_name(name, 'vehicle name')}"

    @property
    def all_sim_frames(self) -> str:
        return f"{self.root}/sim/frames/*"

    @property
    def all_sim_history(self) -> str:
        return f"{self.root}/sim/history/*/*"

    def sim_history(self, name: str, first_index: int) -> str:
        if isinstance(first_index, bool) or not isinstance(first_index, int) or first_index < 0:
            raise ValueError(f"history index must be an integer >= 0, got {first_index!r}")
        return f"{self.root}/sim/history/{validate_name(name, 'vehicle name')}/{first_index}"

    def sim_history_expr(self, name: str) -> str:
        return f"{self.root}/sim/history/{validate_name(name, 'vehicle name')}/*"

    def parse_history_index(self, key: str) -> tuple[str, int] | None:
        """``(vehicle, first_index)`` of a ``sim/history/<name>/<first>`` key of this fleet, or None."""
        prefix = f"{self.root}/sim/history/"
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix) :].split("/")
        if len(parts) != 2 or not _NAME.match(parts[0]) or not parts[1].isdigit() or len(parts[1]) > 12:
            return None
        return parts[0], int(parts[1])

    @property
    def clock(self) -> str:
        return f"{self.root}/emulator/clock"

    def truth(self, name: str) -> str:
        return f"{self.root}/sim/truth/{validate_name(name, 'vehicle name')}"

    @property
    def all_truth(self) -> str:
        return f"{self.root}/sim/truth/*"

    @property
    def emulator_events(self) -> str:
        return f"{self.root}/emulator/events"

    @property
    def faults_set(self) -> str:
        return f"{self.root}/emulator/faults/set"

    @property
    def faults_applied(self) -> str:
        return f"{self.root}/emulator/faults/applied"

    def alive(self, role: Role, name: str) -> str:
        if role not in ROLES:
            raise ValueError(f"role {role!r} must be one of {ROLES}")
        return f"{self.root}/alive/{role}/{validate_name(name)}"

    @property
    def all_alive(self) -> str:
        return f"{self.root}/alive/**"

    def alive_expr(self, role: Role) -> str:
        """Every liveliness token of one role."""
        if role not in ROLES:
            raise ValueError(f"role {role!r} must be one of {ROLES}")
        return f"{self.root}/alive/{role}/*"

    @property
    def everything(self) -> str:
        """Every key of this fleet."""
        return f"{self.root}/**"

    def parse_vehicle(self, key: str) -> str | None:
        """The vehicle name in a ``.../vehicle/<name>/...`` key of this fleet, or None."""
        prefix = f"{self.root}/vehicle/"
        if not key.startswith(prefix):
            return None
        name = key[len(prefix) :].split("/", 1)[0]
        return name if _NAME.match(name) else None
