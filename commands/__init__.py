"""The top floor: the ``fleet`` command line and what only a command does.

``cli`` (the entry point; a subcommand's module is imported only when it runs), ``up`` (``fleet up``: the
fleet as processes, then its results), ``faults`` (``fleet faults``), ``replay`` (``fleet replay`` of a
logged survey), ``alog`` (MOOS alog files) and ``pictures`` (the PNGs of a mission).
"""
