"""The channel emulator as a process: the fleet's Zenoh router with the acoustic channel model inside.

``router`` (the channel model on Zenoh: transmissions in, arrivals out at their time) and
``emulator_process`` (``fleet emulator``).
"""
