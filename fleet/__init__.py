"""Shared runtime: config, messages and codecs, key expressions, clock, simulator, runner and the ``fleet`` CLI.

Modules are imported explicitly (``from fleet.config import load_config``); the package itself is light.
"""
