"""``fleet run``: a mission in one process, deterministic and as fast as the CPU allows, then its files."""

from __future__ import annotations

from pathlib import Path

from commands.pictures import write_vehicle_pictures
from fleet.config import Config
from fleet.results import MissionResult
from simulation.runner import run_fleet

__all__ = ["run_and_write"]


def run_and_write(cfg: Config, out: Path, *, progress: bool = False) -> MissionResult:
    """Run the mission in process; write ``out/result.json`` and each vehicle's pictures into ``out``."""
    fleet = run_fleet(cfg, progress=progress)
    result = fleet.result()
    result.write(out / "result.json")
    for run in fleet.runs:
        write_vehicle_pictures(out, run.maps())
    return result
