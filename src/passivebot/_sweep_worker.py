"""Warm-up of the sweep's worker processes: imported once by the pool's fork server.

:func:`passivebot.sweep.run_sweep` names this module in ``set_forkserver_preload``, so the fork
server (started once per process) imports it before it forks any worker. Importing it imports
the simulation and runs one very short case, which loads numba's compiled kernels (from the
on-disk cache, or compiles them) and every lazy import of a run. Each worker is then forked with
all of that in memory (shared copy-on-write) instead of paying it on its first case, once per
worker and per sweep. A failure here only costs the warm-up: the workers then do it themselves.
"""

from __future__ import annotations


def warm_up() -> None:
    """Run a 20 ms paper case (about half a second, most of it loading the compiled kernels)."""
    try:
        from passivebot.scenario import load_scenario
        from passivebot.sim import simulate

        simulate(load_scenario("paper").with_overrides({"duration": 0.02}))
    except Exception:  # an optimisation only: never take the fork server down
        pass


warm_up()
