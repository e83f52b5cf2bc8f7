"""Closed-loop cost: one step against MuJoCo, scaling with n, the paper run end to end, memory.

* ``step_ratio_vs_mujoco``: one closed-loop step (the human's force, every robot's controller,
  the plant step, a record every 10th step) at n = 2 over ``mujoco.mj_step`` on a MuJoCo model
  with the same degrees of freedom (object x, y, yaw and one free yaw joint per robot) and
  joint friction losses (``frictionloss``), both in CPU time per step. The closed loop is the
  one ``simulate`` runs: the compiled loop of :mod:`passivebot.sim_fast` when numba is
  enabled (the Python loop otherwise). Its step cost is the difference of two ``simulate``
  runs of different lengths over the difference of their steps, so the set-up and the metrics
  (fixed costs) cancel. ``closed_loop_step_us_python_n2`` is the Python loop's step for
  comparison (``Plant.step`` and each controller's ``step`` called from Python). The figure is
  the median over five rounds of (loop, ``mj_step``) measured back to back.
* ``scaling_exponent``: slope of log(closed-loop step cost) against log(n), n = 2 … 64 (powers
  of two), of the same closed loop; ``closed_loop_step_us_n6`` and ``_n12`` are reported beside
  them, not fitted.
* ``realtime_factor_paper``: simulated seconds per wall second of ``simulate(paper)``,
  recording at 100 Hz (its built-in rate), end to end (set-up and metrics included), the best
  of ten calls after an untimed one.
* ``peak_rss_mb_1h``: peak resident memory of a real one-hour run recorded at 100 Hz (360 000
  samples; the paper scenario on a 400 m x 300 m loop, which the human does not finish in an
  hour), in a fresh process, recording into files mapped from a directory
  (``simulate(..., record_dir=...)``, the README's way to record a long run:
  :mod:`passivebot.record_store`): the run itself then grows by nothing, and what grows is
  the metrics' pass at the end, which reads its columns back in (released after it).
  Reported with it: ``rss_baseline_mb`` (after the imports and numba's kernels, which a run
  does not grow), ``rss_bytes_per_sample`` (the growth over the samples), and the same hour
  with the recording in memory (``simulate``'s default): ``peak_rss_mb_1h_in_memory``,
  ``rss_bytes_per_sample_in_memory``. About 20 s of CPU each (:func:`peak_rss`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from common import best_time, child_json, scenario_with_robots

_MJ_XML = """
<mujoco>
  <option timestep="{dt}" gravity="0 0 0" integrator="implicitfast"/>
  <worldbody>
    <body name="object">
      <joint name="x" type="slide" axis="1 0 0" frictionloss="0.5" damping="0.1"/>
      <joint name="y" type="slide" axis="0 1 0" frictionloss="0.5" damping="0.1"/>
      <joint name="yaw" type="hinge" axis="0 0 1" frictionloss="0.2" damping="0.05"/>
      <geom type="box" size="0.6 0.3 0.05" mass="20" contype="0" conaffinity="0"/>
      {robots}
    </body>
  </worldbody>
</mujoco>
"""
_MJ_ROBOT = """<body pos="{x} {y} 0"><joint type="hinge" axis="0 0 1" frictionloss="0.1" damping="0.02"/>
        <geom type="cylinder" size="0.2 0.05" mass="10" contype="0" conaffinity="0"/></body>"""


def mujoco_step_seconds(n: int, steps: int, repeat: int, dt: float = 1e-3) -> float:
    """CPU seconds of one ``mj_step`` on the n-robot model (a pushed object, free robot yaws)."""
    import mujoco

    robots = "\n      ".join(
        _MJ_ROBOT.format(x=0.5 * math.cos(2 * math.pi * i / n), y=0.25 * math.sin(2 * math.pi * i / n))
        for i in range(n)
    )
    model = mujoco.MjModel.from_xml_string(_MJ_XML.format(dt=dt, robots=robots))
    if model.nv != n + 3:
        raise RuntimeError(f"MuJoCo model has {model.nv} DOF, expected {n + 3}")
    data = mujoco.MjData(model)
    body = model.body("object").id

    def run() -> None:
        mujoco.mj_resetData(model, data)
        for i in range(steps):
            data.xfrc_applied[body, 0] = 30.0 * (1.0 + math.sin(2e-3 * i))  # a pushing human
            mujoco.mj_step(model, data)

    return best_time(run, repeat, clock=time.process_time) / steps


def loop_step_seconds(n: int, steps: int, repeat: int, controller: str = "distributed") -> float:
    """CPU seconds of one closed-loop step: human force, every controller, plant step."""
    from passivebot.control import make_controller
    from passivebot.sim import Simulation

    sim = Simulation(scenario_with_robots(n, duration=60.0), controller)
    plant, human = sim.plant, sim.human
    state0 = sim.state

    def run() -> None:
        ctrls = [make_controller(controller, sim.plan, j) for j in range(n)]
        for c in ctrls:
            c.reset()
        human.reset(np.random.default_rng(0))  # each repetition starts the same run again
        state = state0
        for _ in range(steps):
            outs = [c.step(o) for c, o in zip(ctrls, plant.observe(state), strict=True)]
            cmd = np.array([o.commands for o in outs])
            force = human.force(state.t, state.q[:3], state.v[:3])
            state = plant.step(state, cmd, np.asarray(force, dtype=float).reshape(1, 2))

    return best_time(run, repeat, clock=time.process_time) / steps


def simulate_step_seconds(n: int, steps: int, repeat: int, controller: str = "distributed") -> float:
    """CPU seconds of one closed-loop step of ``simulate`` (module docstring: a difference of two runs)."""
    from passivebot.sim import simulate

    # A loop of 196 m (780 s a lap) does not finish within any of these runs, so each takes
    # exactly duration / dt steps (the default 3 x 2 m loop ends after one lap, 39 s).
    base = scenario_with_robots(n, path={"kind": "loop", "width": 60.0, "height": 40.0})
    dt = base.dt
    simulate(base.with_overrides({"duration": 10 * dt}), controller)  # compile / load the kernels untimed
    # The difference must stand out of the fixed cost's jitter (a few 0.1 ms): while the steps
    # add less than half the short run's time, measure again with twice as many.
    for _ in range(8):
        short, long = (base.with_overrides({"duration": d * dt}) for d in (steps // 10, steps + steps // 10))
        t_short = best_time(lambda sc=short: simulate(sc, controller), repeat, clock=time.process_time)
        t_long = best_time(lambda sc=long: simulate(sc, controller), repeat, clock=time.process_time)
        if t_long - t_short > 0.5 * t_short:
            break
        steps *= 2
    if t_long <= t_short:
        raise RuntimeError(f"closed-loop step at n = {n}: {steps} steps took no measurable time")
    return (t_long - t_short) / steps


def realtime_factor(duration: float | None, repeat: int = 10) -> float:
    """Simulated seconds per wall second of ``simulate(paper)`` (full duration unless given),
    the best of ``repeat`` whole calls. One call is about 35 ms; on these VMs a disturbance
    slows such calls by up to 1.7x for seconds at a time (a pure arithmetic kernel timed beside
    them barely moves, so it is the caches, shared with the neighbours), and three calls often
    fell inside one; ten cost a third of a second."""
    from passivebot.scenario import load_scenario
    from passivebot.sim import simulate

    sc = load_scenario("paper")
    if duration is not None:
        sc = sc.with_overrides({"duration": duration})
    simulated = float(np.ptp(simulate(sc).t))
    return simulated / best_time(lambda: simulate(sc), repeat)


_RSS_CHILD = """
import json, os, resource, sys, tempfile
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

def reset_peak():
    # Linux: writing 5 resets VmHWM, so the peak of numba compiling its kernels (a cold cache,
    # as in a fresh clone) is not taken for the run's; without it, the lifetime peak.
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False

def peak_mb(reset):
    if reset:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

from passivebot.scenario import load_scenario
from passivebot.sim import simulate
sc = load_scenario("paper").with_overrides({"path": {"kind": "loop", "width": 400.0, "height": 300.0}})
simulate(sc.with_overrides({"duration": 0.02}))  # imports, numba's cache loaded: the baseline
base = rss_mb()
reset = reset_peak()
with tempfile.TemporaryDirectory() as record_dir:  # the system's temporary directory (on disk here)
    res = simulate(sc.with_overrides({"duration": float(sys.argv[1])}),
                   record_dir=record_dir if sys.argv[2] == "1" else None)
    peak = peak_mb(reset)
print(json.dumps({"samples": len(res.t), "base_mb": base, "peak_mb": peak, "completed": res.metrics["completed"]}))
"""

#: Simulated seconds of the memory figure: one hour.
HOUR = 3600.0


def rss_run(duration: float, mapped: bool) -> dict[str, float]:
    """Peak resident memory of one run, measured in a fresh process.

    The paper scenario on a 400 m x 300 m looping path (about 1 400 m: the human, at 0.3 m/s,
    covers 1 080 m in an hour, so the run is never cut short), ``duration`` simulated
    seconds at its own recording rate (100 Hz), recording into files mapped from a temporary
    directory (``mapped``) or in memory. Returns the sample count, the RSS before the run
    (MB: the imports and numba's kernels, loaded by a 20 ms warm-up run; a run does not grow
    them) and the run's peak RSS (MB; the warm-up's, e.g. numba compiling a cold cache, is
    not counted: VmHWM is reset after it).
    """
    d = child_json(_RSS_CHILD, duration, int(mapped))
    if d["completed"]:
        raise RuntimeError("rss bench: the run reached the end of its path; the figure would be of a shorter run")
    return {k: float(d[k]) for k in ("samples", "base_mb", "peak_mb")}


def peak_rss(duration: float) -> dict[str, float]:
    """``peak_rss_mb_1h`` and its companions, from a real run of ``duration`` s (an hour in
    the full bench: 360 000 samples, about 20 s of CPU) in each mode."""
    mapped, memory = rss_run(duration, True), rss_run(duration, False)
    return {
        "rss_baseline_mb": mapped["base_mb"],
        "peak_rss_mb_1h": mapped["peak_mb"],
        "rss_bytes_per_sample": (mapped["peak_mb"] - mapped["base_mb"]) * 2**20 / mapped["samples"],
        "peak_rss_mb_1h_in_memory": memory["peak_mb"],
        "rss_bytes_per_sample_in_memory": (memory["peak_mb"] - memory["base_mb"]) * 2**20 / memory["samples"],
    }


def run(tiny: bool = False) -> dict[str, float]:
    steps, repeat = (20, 3) if tiny else (1000, 3)
    out: dict[str, float] = {}
    sim_steps = 200 if tiny else 20_000
    # Rounds of the loop and MuJoCo back to back: the ratio of each round is taken under the
    # same load, and the median of the rounds is reported (one disturbed round moves it little).
    rounds = 1 if tiny else 5
    pairs = [(simulate_step_seconds(2, sim_steps, repeat), mujoco_step_seconds(2, 20 * steps, repeat))
             for _ in range(rounds)]
    t_loop = float(np.median([a for a, _ in pairs]))
    t_mj = float(np.median([b for _, b in pairs]))
    out["closed_loop_step_us_n2"] = t_loop * 1e6
    out["closed_loop_step_us_python_n2"] = loop_step_seconds(2, steps // 5 if tiny else steps // 2, repeat) * 1e6
    out["mujoco_step_us_n2"] = t_mj * 1e6
    out["step_ratio_vs_mujoco"] = float(np.median([a / b for a, b in pairs]))
    ns = (2, 4, 8) if tiny else (2, 4, 8, 16, 32, 64)
    costs = [simulate_step_seconds(n, max(200, sim_steps // n), repeat) for n in ns]
    for n, c in zip(ns, costs, strict=True):
        out[f"closed_loop_step_us_n{n}"] = c * 1e6
    out["scaling_exponent"] = float(np.polyfit(np.log(ns), np.log(costs), 1)[0])
    if not tiny:
        # Off the fitted powers of two, where the arrow kernel's QP leaves the most steps to the
        # dense one (README, "The plant step in O(n)"): a regression there shows here.
        for n in (6, 12):
            out[f"closed_loop_step_us_n{n}"] = simulate_step_seconds(n, max(200, sim_steps // n), repeat) * 1e6
    out["realtime_factor_paper"] = realtime_factor(0.2 if tiny else None)
    out.update(peak_rss(2.0 if tiny else HOUR))
    return out
