"""The interface between a vehicle agent and its vehicle: sensor keyframes in, guidance out.

Two implementations make the simulated and the real vehicle interchangeable per vehicle (``driver`` in the
``[vehicles.NAME]`` table):

* ``sim``: the project's simulator, over Zenoh (:mod:`simulation.sim_process`), or in process;
* ``mavlink``: an ArduPilot autopilot (or ``fleet mavsim``) over MAVLink
  (:class:`vehicle_agent.drivers.mavlink.link.MavlinkLink`).

The agent's owner thread calls :meth:`VehicleDriver.poll` for the keyframes measured since the last call,
feeds each to :meth:`vehicle_agent.agent_core.VehicleCore.on_frame`, then hands the core's next
:class:`~vehicle_agent.guidance.GuidanceOutput` to :meth:`VehicleDriver.command`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from vehicle_agent.beliefs import SensorFrame
from vehicle_agent.guidance import GuidanceOutput

__all__ = ["DriverPoll", "VehicleDriver"]


@dataclass(frozen=True, slots=True)
class DriverPoll:
    """What one :meth:`VehicleDriver.poll` returns.

    Attributes:
        frames: keyframes measured since the last poll, oldest first (consecutive: each ``t_s - dt_s`` is
            the previous one's ``t_s``).
        link_up: whether the vehicle is reachable (heartbeats, or the simulator's frames, arrive).
        events: human-readable link events since the last poll (``lost``, ``recovered``, ``reboot``...).
        depth_m: latest measured depth, m (nan when unknown).
        newest_t_s: mission time of the newest measurement the driver knows of, s (the simulator's newest
            keyframe, or the clock): frames well before it are history being caught up on; nan: unknown.
    """

    frames: Sequence[SensorFrame]
    link_up: bool
    events: Sequence[str] = ()
    depth_m: float = float("nan")
    newest_t_s: float = float("nan")


class VehicleDriver(Protocol):
    """A vehicle the agent can read and steer; owned by the agent's owner thread."""

    def start(self) -> None:
        """Open the link (non-blocking; a vehicle not yet there is ``link_up = False``)."""

    def wait_ready(self, timeout_s: float) -> float:
        """Wait (wall s) until the vehicle's first keyframe can be measured; its starting compass heading.

        Returns:
            The compass heading at the start of the first keyframe, rad clockwise from north (the core's
            ``initial_heading_rad``).

        Raises:
            FleetError: Not ready within ``timeout_s`` (the caller waits again).
        """

    def poll(self, timeout_s: float) -> DriverPoll:
        """Keyframes ready since the last call, waiting at most ``timeout_s`` (wall) for the first one."""

    def command(self, out: GuidanceOutput) -> None:
        """Ask the vehicle to follow ``out`` over the next keyframe (not sent while the link is down)."""

    def finish(self) -> None:
        """The survey is over: hold position or surface, as the vehicle type does."""

    def stats(self) -> dict[str, Any]:
        """Counters for ``result.json`` (rejections, link losses, guidance sent/confirmed)."""

    # Resuming from the agent's journal (vehicle_agent.runtime.journaled_core): the core replays its
    # keyframes and the driver follows, without sending anything to the vehicle.

    def follow(self, frame: SensorFrame, out: GuidanceOutput | None) -> None:
        """The core took ``frame`` from its journal and asked for ``out``: carry on from there, as if the
        frame had been measured and ``out`` sent (nothing reaches the vehicle)."""

    def resume_state(self) -> dict[str, Any]:
        """What :meth:`follow` built up, for a checkpoint (plain values)."""

    def restore_state(self, state: Mapping[str, Any]) -> None:
        """Take up :meth:`resume_state` from a checkpoint (an empty mapping: nothing to restore)."""

    def close(self) -> None:
        """Release the link."""
