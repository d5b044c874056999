"""What starts perp again as processes (design §6.4, §8): ``perp sweep`` (``sweep``: the grid's
plan; ``lanes``: the executors and the cores each lane gets), ``perp study`` (``study``, and
``headroom`` for a study's driver cells) and ``perp artifacts reproduce`` (``reproduce/``).

Each builds nothing itself: it plans ``perp`` commands from the pipeline's graph and runs
them, so every artifact is made the way a user's own command would make it."""
