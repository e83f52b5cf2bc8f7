"""The public API rejects wrong shapes, NaN and unknown keyword arguments with a clear error.

The walker visits every function in ``passivebot.__all__`` and in the public subpackages'
``__all__`` (:mod:`passivebot.control`, :mod:`passivebot.plant`). Each must have an entry in
:data:`EXAMPLES`: valid example arguments and which of them are arrays. The walker then checks
that the valid call works, that an unknown keyword raises ``TypeError``, and that every array
argument with a NaN or with a wrong shape raises ``ValueError`` (or ``TypeError``) whose
message names something. A new public function without an entry fails the walker, so new API
cannot slip through untested.

The plant's step kernels (``velocity_step``, ``solve_brake_impulses``, ``brake_levels``,
``regularised_dynamics``, ``quantise``) are the inner loop: they take inputs already validated
by ``Plant.step`` / ``PlantParams`` and do not check them again, for speed. They are listed in
:data:`TRUSTED` with that reason; the walker checks that they are exactly those and that the
validating entry point in front of each one rejects the bad input.
"""

from __future__ import annotations

import importlib
import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

import passivebot as pb
from passivebot.control import make_controller
from passivebot.kinematics import OmniRobot
from passivebot.plant import Plant, PlantParams
from passivebot.scenario import build_plan, build_plant_params, load_scenario

MODULES = ("passivebot", "passivebot.control", "passivebot.plant")

ROBOT = OmniRobot()
PLAN = build_plan(load_scenario("paper"))
_PLANT = Plant(build_plant_params(load_scenario("paper")))
OBS = _PLANT.observe(_PLANT.reset(v0=[0.3, 0.0, 0.0, 0.0, 0.0]))[0]
W = np.array([1.0, -2.0, 0.5])  # wheel speeds, rad/s
R_RE = np.array([[0.0, -0.25], [0.0, 0.25]])
V2 = np.array([[0.3, 0.0], [0.3, 0.01]])
F2 = np.array([[-5.0, 2.0], [3.0, -1.0]])
POLY = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


@dataclass
class Example:
    """Valid arguments of one function; ``arrays`` names the positions that hold arrays."""

    args: tuple[Any, ...]
    kwargs: dict[str, Any] = field(default_factory=dict)
    arrays: tuple[int, ...] = ()


EXAMPLES: dict[str, Example] = {
    "passivebot.allocate_brakes": Example((ROBOT, W, np.array([-3.0, 1.0])), arrays=(1, 2)),
    "passivebot.body_from_world": Example((0.3, np.array([1.0, 2.0])), arrays=(0, 1)),
    "passivebot.cross2": Example((np.array([1.0, 2.0]), np.array([3.0, 4.0])), arrays=(0, 1)),
    "passivebot.feasible_force_polygon": Example((ROBOT, W), arrays=(1,)),
    "passivebot.motion_type": Example((ROBOT, W), arrays=(1,)),
    "passivebot.rot2": Example((0.3,), arrays=(0,)),
    "passivebot.torque_bounds": Example((ROBOT, W), arrays=(1,)),
    "passivebot.world_from_body": Example((0.3, np.array([1.0, 2.0])), arrays=(0, 1)),
    "passivebot.zero_moment_torques": Example((ROBOT, np.array([1.0, 2.0])), arrays=(1,)),
    "passivebot.control.cannot_generate": Example((V2, F2), arrays=(0, 1)),
    "passivebot.control.compensation_components": Example((1.0, R_RE, F2, np.array([True, False])), arrays=(1, 2)),
    "passivebot.control.estimate_object": Example((PLAN, OBS, 0.0)),
    "passivebot.control.fault_compensation": Example((R_RE, V2, F2, [0]), arrays=(0, 1, 2)),
    "passivebot.control.feasibility_angle": Example((V2, F2), arrays=(0, 1)),
    "passivebot.control.final_virtual_force": Example((F2, F2), arrays=(0, 1)),
    "passivebot.control.lever_angle": Example((R_RE,), arrays=(0,)),
    "passivebot.control.make_controller": Example(("capacity", PLAN, 0)),
    "passivebot.control.missing_moment": Example((R_RE, F2), arrays=(0, 1)),
    "passivebot.control.moment_arm": Example((R_RE,), arrays=(0,)),
    "passivebot.control.moment_preserving_projection": Example(
        (POLY, np.array([2.0, 0.5]), np.array([0.0, 1.0])), arrays=(0, 1, 2)
    ),
    "passivebot.control.moment_weighted_projection": Example(
        (POLY, np.array([2.0, 0.5]), np.array([0.0, 1.0]), 10.0), arrays=(0, 1, 2)
    ),
    "passivebot.control.object_frame": Example((0.3, F2), arrays=(0, 1)),
    "passivebot.control.paper_compensation": Example((R_RE, V2, F2), arrays=(0, 1, 2)),
    "passivebot.control.share_magnitude": Example((1.0, R_RE, np.array([True, False])), arrays=(1,)),
    "passivebot.control.signed_compensation": Example((R_RE, V2, F2), arrays=(0, 1, 2)),
    "passivebot.control.unachievable_force": Example((F2, np.array([True, False])), arrays=(0,)),
    "passivebot.control.virtual_force": Example(
        (200.0 * np.eye(2), 80.0 * np.eye(2), F2, F2 + 0.1, V2, V2 + 0.1), arrays=(0, 1, 2, 3, 4, 5)
    ),
    "passivebot.control.world_compensation": Example((0.3, F2), arrays=(0, 1)),
    "passivebot.control.world_frame": Example((0.3, F2), arrays=(0, 1)),
    "passivebot.plant.simulate_regularised": Example((PlantParams(), 0.01), kwargs={"eps": 1e-3}),
}

#: Inner-loop kernels behind a validating entry point: (function, entry point that validates).
TRUSTED: dict[str, str] = {
    "passivebot.plant.velocity_step": "Plant.step",
    "passivebot.plant.solve_brake_impulses": "Plant.step",
    "passivebot.plant.brake_levels": "Plant.step",
    "passivebot.plant.regularised_dynamics": "simulate_regularised",
    "passivebot.plant.quantise": "SensorParams",
}


def public_functions() -> dict[str, Callable[..., Any]]:
    out: dict[str, Callable[..., Any]] = {}
    for name in MODULES:
        module = importlib.import_module(name)
        for attr in module.__all__:
            obj = getattr(module, attr)
            if inspect.isfunction(obj):
                out[f"{name}.{attr}"] = obj
    return out


FUNCTIONS = public_functions()


def test_every_public_function_has_an_entry() -> None:
    missing = sorted(set(FUNCTIONS) - set(EXAMPLES) - set(TRUSTED))
    assert not missing, f"public functions without an entry in EXAMPLES (or TRUSTED): {missing}"
    stale = sorted((set(EXAMPLES) | set(TRUSTED)) - set(FUNCTIONS))
    assert not stale, f"entries for functions that are no longer public: {stale}"


def _nan_like(value: Any) -> Any:
    a = np.array(value, dtype=float)
    a.flat[0] = math.nan
    return a if a.ndim else float(a)


def _wrong_shape(value: Any) -> Any:
    a = np.asarray(value, dtype=float)
    return np.zeros((*a.shape[:-1], a.shape[-1] + 1)) if a.ndim else np.zeros((2, 3, 4))


def _call(name: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    return FUNCTIONS[name](*args, **kwargs)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_valid_call_works(name: str) -> None:
    ex = EXAMPLES[name]
    _call(name, ex.args, ex.kwargs)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_unknown_keyword_is_a_type_error(name: str) -> None:
    ex = EXAMPLES[name]
    with pytest.raises(TypeError, match="unexpected keyword argument 'no_such_option'"):
        _call(name, ex.args, {**ex.kwargs, "no_such_option": 1})


CASES = [(name, i) for name in sorted(EXAMPLES) for i in EXAMPLES[name].arrays]


def _rejects(call: Callable[[], Any], *, nan: bool) -> str | None:
    """None if ``call`` raises the clear error the walker wants, else what happened instead."""
    try:
        call()
    except ValueError as exc:
        text = str(exc)
        if ": " not in text:
            return f"ValueError without a named argument: {text!r}"
        if nan and not ("nan" in text.lower() or "finite" in text.lower()):
            return f"ValueError that does not say NaN/finite: {text!r}"
        return None
    except TypeError as exc:
        return None if not nan else f"TypeError for a NaN: {exc}"
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"
    return "accepted silently"


@pytest.mark.parametrize(("name", "position"), CASES)
def test_nan_is_a_value_error(name: str, position: int) -> None:
    ex = EXAMPLES[name]
    args = list(ex.args)
    args[position] = _nan_like(args[position])
    problem = _rejects(lambda: _call(name, tuple(args), ex.kwargs), nan=True)
    assert problem is None, f"{name} argument {position}: {problem}"


@pytest.mark.parametrize(("name", "position"), CASES)
def test_wrong_shape_is_a_clear_error(name: str, position: int) -> None:
    ex = EXAMPLES[name]
    args = list(ex.args)
    args[position] = _wrong_shape(args[position])
    problem = _rejects(lambda: _call(name, tuple(args), ex.kwargs), nan=False)
    assert problem is None, f"{name} argument {position}: {problem}"


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_non_array_arguments_of_the_wrong_type(name: str) -> None:
    # An object where a robot, plan or observation belongs: a clear error, not an AttributeError.
    ex = EXAMPLES[name]
    problems = []
    for i, a in enumerate(ex.args):
        if isinstance(a, OmniRobot | type(PLAN) | type(OBS) | PlantParams):
            args = list(ex.args)
            args[i] = object()
            p = _rejects(lambda args=args: _call(name, tuple(args), ex.kwargs), nan=False)
            if p is not None:
                problems.append(f"argument {i}: {p}")
    assert not problems, f"{name}: {'; '.join(problems)}"


def test_trusted_kernels_sit_behind_validating_entry_points() -> None:
    plant = Plant(PlantParams())
    s = plant.reset()
    with pytest.raises(ValueError, match="brake_commands"):
        plant.step(s, np.full((2, 3), math.nan))
    with pytest.raises(ValueError, match=r"brake_commands: must have shape \(2, 3\)"):
        plant.step(s, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="human_forces"):
        plant.step(s, np.zeros((2, 3)), np.array([[math.nan, 0.0]]))
    with pytest.raises(TypeError):
        plant.step(s, np.zeros((2, 3)), no_such_option=1)  # type: ignore[call-arg]
    with pytest.raises(ValueError, match="encoder_counts"):
        pb.plant.SensorParams(encoder_counts=-1) if hasattr(pb, "plant") else _sensor_params(-1)


def _sensor_params(counts: int) -> Any:
    from passivebot.plant import SensorParams

    return SensorParams(encoder_counts=counts)


def test_controller_step_rejects_foreign_input() -> None:
    c = make_controller("capacity", PLAN, 0)
    with pytest.raises(TypeError, match="obs: must be a RobotObservation"):
        c.step(object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"obs.index: this controller runs on robot 0, got 1"):
        c.step(_PLANT.observe(_PLANT.reset())[1])
