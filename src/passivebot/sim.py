"""Simulation runs: a scenario in, a :class:`passivebot.result.Result` out.

The loop is thin; the physics lives in :mod:`passivebot.plant`, the decisions in
:mod:`passivebot.control`:

* the plant advances at ``dt``;
* every ``control_period`` each robot's controller gets only its own observation
  (``plant.observe``) and returns its brake magnitudes, held (zero-order hold) until the next
  control step;
* the human model gives its force at the handle from the true object state, at every plant step;
* samples are recorded at ``record_rate``;
* the run stops when the representative point's progress along the path reaches
  ``length - 0.02 m`` (``completed``; checked at every control step) or at ``duration``.

Errors recorded (and summarised by :func:`passivebot.result.compute_metrics`): position error =
distance from the representative point to its nearest path point (nearest point tracked from the
previous one, so a path that comes back near itself does not jump), signed lateral error
(positive to the left), orientation error = ``theta_o`` minus the desired heading, wrapped to
(-pi, pi].

Randomness: one ``numpy.random.SeedSequence(seed)`` spawns independent streams for the plant's
sensors and for the human, so the same seed gives identical arrays.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from passivebot.control import CONTROLLERS, ControlOutput, make_controller
from passivebot.kinematics import _cross2
from passivebot.observation import RobotObservation
from passivebot.plant import Plant, PlantState
from passivebot.record_store import RELEASE_ROWS, RecordStore
from passivebot.result import Result, compute_metrics
from passivebot.scenario import (
    Scenario,
    build_human,
    build_path,
    build_plan,
    build_plant_params,
    initial_object_pose,
)

__all__ = ["FINISH_TOLERANCE", "Simulation", "path_errors", "simulate", "wrap_angle"]

FloatArray = NDArray[np.float64]

#: The run is complete when the progress is within this distance of the path end, m.
FINISH_TOLERANCE = 0.02

# Spacing of the dense path samples kept for plotting, m.
_PATH_SAMPLE_SPACING = 0.01


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to (-pi, pi], rad."""
    a = math.remainder(angle, 2.0 * math.pi)  # in [-pi, pi]
    return math.pi if a == -math.pi else a


def path_errors(path: Any, position: FloatArray, s_hint: float | None) -> tuple[float, float, float]:
    """Nearest path point and the errors of ``position`` relative to it.

    Parameters
    ----------
    path : passivebot.path.Path
    position : ndarray, shape (2,)
        Representative point, world frame, m.
    s_hint : float or None
        Previous arc length (the nearest local minimum to it is taken).

    Returns
    -------
    s : float
        Arc length of the nearest point, m.
    distance : float
        ``|p - path.point(s)|``, m.
    lateral : float
        ``cross2(t(s), p - path.point(s))``: signed, positive to the left of the path, m.
    """
    s = float(path.nearest(position, s_hint))
    d = np.asarray(position, dtype=float) - np.asarray(path.point(s), dtype=float)
    lateral = float(_cross2(np.asarray(path.tangent(s), dtype=float), d))
    return s, float(math.hypot(d[0], d[1])), lateral


def _check_controller(scenario: Scenario, controller: str | None) -> str:
    name = scenario.controller.name if controller is None else controller
    if name not in CONTROLLERS:
        raise ValueError(f"controller: must be one of {', '.join(sorted(CONTROLLERS))}, got {name!r}")
    return name


class Simulation:
    """The one simulation loop, driven from outside: shared by :func:`simulate` and the runtime.

    The caller alternates, until :attr:`done`::

        if sim.control_due:
            outputs = [controller_j.step(o) for j, o in enumerate(sim.observations())]
            sim.apply(outputs)
        sim.advance()
        ...
        result = sim.finish()

    In-process, the controllers are objects of this process (:func:`simulate`); in the runtime
    the plant process publishes :meth:`observations` and applies the commands that came back
    over the network (or the watchdog's safe ones), so both runs share every line of physics,
    recording and metrics.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    controller : str, optional
        A key of ``passivebot.control.CONTROLLERS``; None takes the scenario's own. It only
        builds the plan (the orientation mode, gains) and names the result; the controllers
        themselves run wherever the caller runs them.
    record_dir : path, optional
        Keep the recording in files mapped from this directory instead of in memory
        (:mod:`passivebot.record_store`): the same values, with resident memory that does not
        grow with the run. None (default): in memory.

    Raises
    ------
    ValueError
        If ``controller`` is not a registered name, or ``record_dir`` not an existing,
        writable directory.
    """

    def __init__(self, scenario: Scenario, controller: str | None = None, *,
                 record_dir: str | os.PathLike[str] | None = None) -> None:
        self.scenario = scenario
        self.controller = _check_controller(scenario, controller)
        #: Where the recorded columns live (memory, or files mapped from ``record_dir``).
        self.store = RecordStore(record_dir)
        self.path = build_path(scenario)
        self.plan = build_plan(scenario, self.controller, path=self.path)
        self.params = build_plant_params(scenario)
        plant_seq, human_seq = np.random.SeedSequence(scenario.seed).spawn(2)
        self.plant = Plant(self.params, rng=np.random.default_rng(plant_seq))
        self.human = build_human(scenario, self.path)
        self.human.reset(np.random.default_rng(human_seq))

        pose0 = initial_object_pose(scenario, self.path)
        yaws0 = pose0[2] + np.radians([r.initial_yaw_deg for r in scenario.robots])
        self.state = self.plant.reset(q0=np.concatenate([pose0, yaws0]))

        n, k = self.params.n_robots, self.params.n_wheels
        dt = scenario.dt
        self.control_every = max(1, round(scenario.control_period / dt))
        self.record_every = max(1, round(1.0 / (scenario.record_rate * dt)))
        self.n_steps = math.ceil(scenario.duration / dt - 1e-9)
        self._finish_s = self.path.length - FINISH_TOLERANCE

        # Samples at every record_every-th step, and the last one (completion or the end).
        n_records = self.n_steps // self.record_every + 2
        self._rec: dict[str, _Column] = {key: _Column(n_records, self.store) for key in _RECORDED}
        self._control_feasible = _Column(self.n_steps // self.control_every + 2, self.store)
        self.commands: FloatArray = np.zeros((n, k))
        zero2 = np.zeros(2)
        self._outputs: list[ControlOutput] = [ControlOutput(np.zeros(k), zero2, zero2, zero2, False) for _ in range(n)]
        self._s_hint: float | None = None
        # The path errors of the current state. Step 0 is a control step and advance() refuses
        # to run before its observations(), which computes them (with no hint: the global
        # search), so nothing reads these NaNs; computing them here too cost 0.3 ms a run.
        self._s_now, self._dist, self._lateral = math.nan, math.nan, math.nan
        self.completed = False
        self.finish_time: float | None = None
        #: Index of the current plant step (0 .. n_steps).
        self.step_index = 0
        self.done = False
        self._observed = False

    @property
    def n_robots(self) -> int:
        """Number of robots ``n``."""
        return self.params.n_robots

    @property
    def t(self) -> float:
        """Simulated time of the current state, s."""
        return float(self.state.t)

    @property
    def control_step(self) -> int:
        """Index of the current (or last) control step: ``step_index // control_every``."""
        return self.step_index // self.control_every

    @property
    def control_due(self) -> bool:
        """True when the controllers must be stepped before :meth:`advance`."""
        return not self.done and self.step_index % self.control_every == 0

    def observations(self) -> tuple[RobotObservation, ...]:
        """Each robot's own observation at this control step (draws the sensor noise).

        Call once per control step, before :meth:`apply`.

        Raises
        ------
        RuntimeError
            If no control step is due.
        """
        if not self.control_due:
            raise RuntimeError(f"observations: no control step is due at plant step {self.step_index}")
        self._s_now, self._dist, self._lateral = path_errors(self.path, self.state.q[:2], self._s_hint)
        self._s_hint = self._s_now
        self._observed = True
        return self.plant.observe(self.state)

    def apply(self, outputs: Sequence[ControlOutput]) -> None:
        """Hold these brake decisions (one per robot, in index order) until the next control step.

        Raises
        ------
        RuntimeError
            If :meth:`observations` was not called for this control step.
        ValueError
            If there is not one output per robot.
        """
        if not self._observed:
            raise RuntimeError("apply: call observations() first at this control step")
        if len(outputs) != self.n_robots:
            raise ValueError(f"outputs: must hold one ControlOutput per robot ({self.n_robots}), got {len(outputs)}")
        self._outputs = list(outputs)
        self.commands = np.array([o.commands for o in outputs], dtype=float)
        self._control_feasible.append(np.array([o.feasible for o in outputs], dtype=bool))
        self._observed = False
        if self._s_now >= self._finish_s:
            self.completed, self.finish_time = True, self.t

    def advance(self) -> None:
        """The human's force, a record if one is due, then one plant step (or the end of the run).

        Raises
        ------
        RuntimeError
            If a control step is due and :meth:`apply` has not been called, or the run is done.
        """
        if self.done:
            raise RuntimeError("advance: the run is done")
        control = self.step_index % self.control_every == 0
        if control and (self._observed or len(self._control_feasible) <= self.control_step):
            raise RuntimeError("advance: a control step is due; call observations() and apply() first")
        i, state = self.step_index, self.state
        force = np.asarray(self.human.force(state.t, state.q[:3], state.v[:3]), dtype=float)
        if i % self.record_every == 0 or self.completed or i == self.n_steps:
            if not control:  # errors of this very instant, not of the last control step
                self._s_now, self._dist, self._lateral = path_errors(self.path, state.q[:2], self._s_hint)
            self._record(force)
        if self.completed or i == self.n_steps:
            self.done = True
            return
        self.state = self.plant.step(state, self.commands, force.reshape(1, 2))
        self.step_index = i + 1

    def _record(self, force: FloatArray) -> None:
        rec, state, plant = self._rec, self.state, self.plant
        q = state.q
        heading_d = self.plan.desired_heading(self._s_now)[0]
        outputs = self._outputs
        rec["t"].append(state.t)
        rec["object_pose"].append(q[:3].copy())
        rec["robot_pose"].append(plant.robot_poses(state))
        rec["wheel_speeds"].append(np.asarray(state.wheel_speeds, dtype=float).copy())
        rec["brake_commands"].append(self.commands.copy())
        rec["brake_torques"].append(np.asarray(state.torques, dtype=float).copy())
        rec["human_force"].append(np.asarray(force, dtype=float).reshape(2))
        rec["kinetic_energy"].append(plant.kinetic_energy(state))
        rec["human_work"].append(state.human_work)
        rec["dissipation"].append(state.dissipation)
        rec["desired_pose"].append(np.array([*np.asarray(self.path.point(self._s_now), dtype=float), heading_d]))
        rec["progress"].append(self._s_now)
        rec["position_error"].append(self._dist)
        rec["lateral_error"].append(self._lateral)
        rec["orientation_error"].append(wrap_angle(float(q[2]) - heading_d))
        rec["virtual_force"].append(np.array([o.virtual_force for o in outputs]))
        rec["brake_force"].append(np.array([o.brake_force for o in outputs]))
        rec["feasible"].append(np.array([o.feasible for o in outputs], dtype=bool))

    def _adopt_records(self, columns: dict[str, NDArray[Any]], control_feasible: NDArray[Any], records: int,
                       controls: int) -> None:
        """Take a whole run's recorded columns (:mod:`passivebot.sim_fast`), one buffer per key
        of which the first ``records`` rows (``controls`` for the control steps' flags) are written."""
        for key in _RECORDED:
            self._rec[key] = _Column.of(columns[key], self.store, records)
        self._control_feasible = _Column.of(control_feasible, self.store, controls)

    def _end_compiled(
        self, steps: int, completed: bool, finish_time: float | None, s_now: float, dist: float, lateral: float,
        s_hint: float, q: FloatArray, v: FloatArray, levels: FloatArray, torques: FloatArray, angles: FloatArray,
        speeds: FloatArray, odometry: FloatArray, energy: FloatArray,
    ) -> None:
        """Leave the simulation done at plant step ``steps`` with this final state (:mod:`passivebot.sim_fast`)."""
        frozen = []
        for a in (q, v, levels, torques, angles, speeds, odometry):
            a.setflags(write=False)
            frozen.append(a)
        self.state = PlantState(
            t=self.params.dt * steps, q=frozen[0], v=frozen[1], brake_levels=frozen[2], torques=frozen[3],
            wheel_angles=frozen[4], wheel_speeds=frozen[5], odometry=frozen[6], human_work=float(energy[0]),
            brake_dissipation=float(energy[1]), rolling_dissipation=float(energy[2]),
            joint_dissipation=float(energy[3]), step_count=steps,
        )
        self.step_index, self.done, self._observed = steps, True, False
        self.completed, self.finish_time = completed, finish_time
        self._s_now, self._dist, self._lateral = s_now, dist, lateral
        self._s_hint = None if math.isnan(s_hint) else s_hint

    def _releaser(self, columns: list[NDArray[Any]]) -> Callable[[int], None] | None:
        """compute_metrics' ``on_block`` for a mapped recording: once a pass has read every
        column up to a sample, the process drops their pages (None in memory)."""
        if not self.store.mapped:
            return None
        store = self.store

        def release(stop: int) -> None:
            for a in columns:
                store.release(a, stop)

        return release

    def finish(self) -> Result:
        """The recorded arrays and their metrics.

        Raises
        ------
        RuntimeError
            If the run is not done.
        """
        if not self.done:
            raise RuntimeError("finish: the run is not done; keep calling advance()")
        scenario, n = self.scenario, self.n_robots
        arrays = {key: val.array() for key, val in self._rec.items()}
        arrays["feasible"] = arrays["feasible"].astype(bool, copy=False)
        cf = self._control_feasible.array().astype(bool, copy=False).reshape(-1, n)
        length = self.path.length
        n_points = max(200, math.ceil(length / _PATH_SAMPLE_SPACING) + 1)
        path_points = self.path.sample_points(n_points)
        metrics = compute_metrics(
            t=arrays["t"],
            position_error=arrays["position_error"],
            orientation_error=arrays["orientation_error"],
            human_force=arrays["human_force"],
            virtual_force=arrays["virtual_force"],
            kinetic_energy=arrays["kinetic_energy"],
            human_work=arrays["human_work"],
            dissipation=arrays["dissipation"],
            brake_torques=arrays["brake_torques"],
            wheel_speeds=arrays["wheel_speeds"],
            control_feasible=cf,
            completed=self.completed,
            finish_time=self.finish_time,
            brake_force=arrays["brake_force"],
            moving_mass=scenario.object.mass + sum(r.mass for r in scenario.robots),
            on_block=self._releaser(list(arrays.values())),
        )
        self.store.release_all(cf)
        from passivebot import __version__

        return Result(
            **arrays,
            control_feasible=cf,
            path_points=path_points,
            attachments=np.array([r.attachment for r in scenario.robots], dtype=float),
            max_brake_torque=np.array([r.layout.max_brake_torque for r in scenario.robots], dtype=float),
            controller=self.controller,
            scenario=scenario.model_dump(mode="json"),
            seed=scenario.seed,
            version=__version__,
            metrics=metrics,
        )


def simulate(
    scenario: Scenario,
    controller: str | None = None,
    *,
    progress: Callable[[float], None] | None = None,
    compiled: bool = True,
    record_dir: str | os.PathLike[str] | None = None,
) -> Result:
    """Run one scenario in this process: every robot's controller is an object here.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (see :func:`passivebot.scenario.load_scenario`).
    controller : str, optional
        A key of ``passivebot.control.CONTROLLERS``; None runs the scenario's own.
    progress : callable, optional
        Called with the fraction of the run done (0..1), about every 1 % and at the end.
    compiled : bool
        True (default): run the whole closed loop compiled (:mod:`passivebot.sim_fast`) when
        numba is enabled and the scenario is covered, which agrees with the Python loop to
        rounding; False: always the Python loop over :class:`Simulation`, the reference, which
        the runtime's lockstep mode equals bit for bit.
    record_dir : path, optional
        Record into files mapped from this existing directory instead of memory, for long
        runs: the result's arrays are the same values, but the run's resident memory stays
        flat (:mod:`passivebot.record_store`; the files are unlinked at once and vanish with
        the arrays). None (default): in memory.

    Returns
    -------
    Result
        Arrays sampled at ``scenario.record_rate`` plus metrics.

    Raises
    ------
    ValueError
        If ``controller`` is not a registered name, or ``record_dir`` not an existing,
        writable directory.
    TypeError
        If ``compiled`` is not a bool.
    passivebot.record_store.RecordSpaceError
        If ``record_dir`` has no space for the recording (an ``OSError``, before the run).
    """
    if not isinstance(compiled, bool):
        raise TypeError(f"compiled: must be a bool, got {compiled!r}")
    sim = Simulation(scenario, controller, record_dir=record_dir)
    controllers = [make_controller(sim.controller, sim.plan, j) for j in range(sim.n_robots)]
    for c in controllers:
        c.reset()
    if compiled:
        from passivebot.sim_fast import run_compiled

        if run_compiled(sim, controllers, progress):
            return sim.finish()
    report_every = max(1, sim.n_steps // 100)
    while True:
        if sim.control_due:
            # Each controller sees its own observation only (the distribution is real).
            sim.apply([c.step(o) for c, o in zip(controllers, sim.observations(), strict=True)])
        i = sim.step_index
        sim.advance()
        if sim.done:
            break
        if progress is not None and i % report_every == 0:
            progress(i / sim.n_steps)
    if progress is not None:
        progress(1.0)
    return sim.finish()


class _Column:
    """A growing array of equal-shaped samples in one buffer sized up front for the whole run.

    The number of samples is known when the run starts (``duration``, ``record_rate``), so
    the buffer is allocated once, on the first sample, with room for all of them: its pages
    become resident only as they are written, and :meth:`array` hands the buffer itself back
    (the unwritten tail of a run that ended early is released, in place). An earlier recorder
    kept chunks and concatenated them at the end, which held every sample twice at the peak;
    a list of small numpy arrays cost ~100 bytes of object overhead per sample and field. The
    values (and so every result) are those of ``np.asarray(list_of_samples)``.

    With a mapped :class:`~passivebot.record_store.RecordStore`, the buffer is a file, and
    every :data:`~passivebot.record_store.RELEASE_ROWS` samples the written ones are released
    from the process.

    Parameters
    ----------
    capacity : int
        Expected number of samples; more still fit (the buffer grows), at the cost of a
        reallocation.
    store : RecordStore, optional
        Where the buffer lives (default: memory).
    """

    #: Preallocate at most this many samples (4 Mi: 11.6 h at 100 Hz), then grow.
    _MAX_PREALLOC = 1 << 22

    def __init__(self, capacity: int, store: RecordStore | None = None) -> None:
        self._capacity = min(max(1, int(capacity)), self._MAX_PREALLOC)
        self._store = store if store is not None else RecordStore()
        self._buf: NDArray[Any] | None = None
        self._len = 0

    @classmethod
    def of(cls, samples: NDArray[Any], store: RecordStore | None = None, length: int | None = None) -> _Column:
        """A column holding ``samples`` (first axis: samples) as its buffer, without a copy; its
        first ``length`` rows (default: all) are the samples, the rest is trimmed by :meth:`array`."""
        col = cls(max(1, samples.shape[0]), store)
        col._buf, col._len = samples, samples.shape[0] if length is None else length
        return col

    def __len__(self) -> int:
        return self._len

    def append(self, value: Any) -> None:
        v = np.asarray(value)
        if self._buf is None:
            self._buf = self._store.empty((self._capacity, *v.shape), v.dtype)
        elif self._len == self._buf.shape[0]:
            self._resize(2 * self._len)
        self._buf[self._len] = v
        self._len += 1
        if self._store.mapped and self._len % RELEASE_ROWS == 0:
            self._store.release(self._buf, self._len)

    def _resize(self, rows: int) -> None:
        assert self._buf is not None
        if self._store.mapped:
            # A mapping does not grow in place: a new file, the samples copied (a shorter
            # length is a view: the file keeps its size until the arrays are gone).
            if rows <= self._buf.shape[0]:
                self._buf = self._buf[:rows]
                return
            new = self._store.empty((rows, *self._buf.shape[1:]), self._buf.dtype)
            new[: self._len] = self._buf[: self._len]
            self._store.release(new, self._len)
            self._buf = new
            return
        # In place (realloc, i.e. mremap for a large buffer: no copy of the samples). No view
        # of the buffer is ever handed out before the run ends, so refcheck is not needed.
        self._buf.resize((rows, *self._buf.shape[1:]), refcheck=False)

    def array(self) -> NDArray[Any]:
        """All samples, shape (len, *sample_shape); (0,) float when empty, like ``np.asarray([])``.

        The buffer itself, not a copy: call once, when the recording is over.
        """
        if self._buf is None:
            return np.asarray([])
        if self._len < self._buf.shape[0]:
            self._resize(self._len)
        return self._buf


_RECORDED = (
    "t",
    "object_pose",
    "robot_pose",
    "wheel_speeds",
    "brake_commands",
    "brake_torques",
    "human_force",
    "kinetic_energy",
    "human_work",
    "dissipation",
    "desired_pose",
    "progress",
    "position_error",
    "lateral_error",
    "orientation_error",
    "virtual_force",
    "brake_force",
    "feasible",
)
# Not recorded: the assist ``F_a = F_v - F_w`` (eq. 10), which the result derives from the
# virtual and brake forces bit for bit (32 bytes a sample for two robots).
