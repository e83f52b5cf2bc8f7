"""Runtime: each robot's controller in its own process over Zenoh, a plant process, a supervisor.

Modules: :mod:`~passivebot.runtime.messages` (the versioned msgpack schema),
:mod:`~passivebot.runtime.transport` (Zenoh on loopback, key expressions),
:mod:`~passivebot.runtime.config` (the run's wiring, handed to every node),
:mod:`~passivebot.runtime.robot_node`, :mod:`~passivebot.runtime.plant_node`,
:mod:`~passivebot.runtime.supervisor` (:func:`run_runtime`),
:mod:`~passivebot.runtime.watchdog` (the plant-side safe state),
:mod:`~passivebot.runtime.faults` (``--fault`` specs), :mod:`~passivebot.runtime.mcap_log` (MCAP logs),
:mod:`~passivebot.runtime.cli` (the ``passivebot runtime`` command).

Zenoh (extra ``runtime``) and mcap/foxglove (extra ``log``) are imported only when used, so this
package imports without them.
"""

from __future__ import annotations
