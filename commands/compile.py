"""``fleet compile CONFIG``: compile the vehicle's kernels for a mission before its clock starts.

A vehicle agent calls some 45 numba kernels; on a machine whose cache is cold the first calls compile them
(about a minute of one core per agent on a 2-core machine). ``fleet compile`` does that work ahead of
time: it runs the mission in process for its first few minutes of mission time (:func:`simulation.warmup.compile_kernels`) and numba
keeps the machine code in its cache (beside the installed modules, or in ``NUMBA_CACHE_DIR``), where every
later agent on this machine loads it in well under a second. Run it once on a vehicle computer after
installing or upgrading, and in a container image's build; ``fleet up`` runs it by itself before it fixes
the mission epoch. A MAVLink vehicle's agent calls the same kernels as a simulated one, so the warm-up
simulates every vehicle.

Prints one line: how many signatures of how many kernels are ready, how many came from the cache and how
many were compiled, and where the cache is. Exit status 0, or 2 with a one-line error for a bad config.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from fleet import process_kit
from fleet.config import load_config
from fleet.errors import ConfigError

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    from simulation.warmup import WARMUP_MISSION_S

    p = argparse.ArgumentParser(prog="fleet compile",
                                description="compile the vehicle's kernels for a mission (before its clock starts)")
    p.add_argument("config", help="the mission config (TOML)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value (repeatable)")
    p.add_argument("--mission-s", type=float, default=WARMUP_MISSION_S,
                   help=f"mission time to run for (s, default {WARMUP_MISSION_S:g})")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    process_kit.setup_logging(args.verbose)
    if not 1.0 <= args.mission_s <= 86_400.0:
        raise ConfigError(f"--mission-s must be in [1, 86400] s, got {args.mission_s:g}")
    cfg = load_config(args.config, list(args.set or []))
    from simulation.warmup import compile_kernels  # the in-process runner simulates every vehicle

    process_kit.say(compile_kernels(cfg, args.mission_s).line())
    return 0
