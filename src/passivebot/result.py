"""The result of one simulation run: recorded arrays, metrics, and saving/loading them.

A :class:`Result` holds every quantity sampled at the recording rate (shapes below use ``T``
samples, ``n`` robots, ``k`` wheels per robot, ``C`` control steps, ``P`` path samples), the
run's metadata, and the metrics computed from the arrays by :func:`compute_metrics`.

On disk a result is a directory with ``arrays.npz`` (every array, no pickles), ``meta.json``
(scenario, package version, seed, controller, metrics) and a ``COMPLETE`` marker holding the
SHA-256 of both files. :meth:`Result.save` writes into a temporary directory next to the
target, fsyncs, and renames it into place, so a half-written result never carries the marker;
:func:`load_result` refuses a directory without it, or whose files do not match it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ARRAY_FIELDS", "FORMAT_VERSION", "Result", "ResultError", "compute_metrics", "load_result"]

FloatArray = NDArray[np.float64]

#: Version of the on-disk layout (bump on an incompatible change).
FORMAT_VERSION = 1

_ARRAYS = "arrays.npz"
_META = "meta.json"
_MARKER = "COMPLETE"


class ResultError(ValueError):
    """A result directory that is missing, partial, corrupt or of an unknown format."""


class _Derived:
    """A :class:`Result` array the simulator does not store: computed from others on each read.

    Constructed without it (the default), the result computes it at every read, as a new
    read-only array; given one (a loaded result, one built by hand), the result keeps and
    returns that array. Only a quantity that is by definition an exact function of stored
    ones, with the same floating-point operations as the controllers use, is derived, so
    the values are those that storing it gave, bit for bit.
    """

    def __init__(self, derive: Callable[[Result], FloatArray]) -> None:
        self._derive = derive
        self._name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self._name = name

    @overload
    def __get__(self, obj: None, owner: Any = None) -> _Derived: ...
    @overload
    def __get__(self, obj: Result, owner: Any = None) -> FloatArray: ...
    def __get__(self, obj: Result | None, owner: Any = None) -> FloatArray | _Derived:
        if obj is None:
            return self
        stored = obj.__dict__.get(self._name)
        if stored is not None:
            return stored
        value = self._derive(obj)
        value.setflags(write=False)  # a write to it would be lost
        return value

    def __set__(self, obj: Result, value: ArrayLike | _Derived | None) -> None:
        # The dataclass default is the descriptor itself: nothing stored, derive on read.
        obj.__dict__[self._name] = None if value is None or value is self else value

    def stored(self, obj: Result) -> bool:
        """Whether ``obj`` holds this array rather than deriving it."""
        return obj.__dict__.get(self._name) is not None


def _assist_from_forces(r: Result) -> FloatArray:
    # F_a = F_v - F_w (eq. 10): what every controller returns as its assist (the reference
    # step, the compiled one, the free and the safe outputs alike), the same subtraction.
    return np.subtract(r.virtual_force, r.brake_force)


@dataclass(eq=False)
class Result:
    """Everything recorded in one run.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times, s.
    object_pose : ndarray, shape (T, 3)
        Object pose ``(x, y, theta_o)`` of the representative point, world frame, m and rad.
    robot_pose : ndarray, shape (T, n, 3)
        Robot centre poses ``(x, y, psi)``, world frame.
    wheel_speeds : ndarray, shape (T, n, k)
        True wheel speeds over the step that ended at the sample (what the brakes acted
        against, so ``brake_torques * wheel_speeds <= 0``), rad/s.
    brake_commands : ndarray, shape (T, n, k)
        Commanded brake magnitudes ``c_i`` in [0, tau_max], N m.
    brake_torques : ndarray, shape (T, n, k)
        Applied (signed) brake torques, N m.
    human_force : ndarray, shape (T, 2)
        Human force at the handle, world frame, N.
    kinetic_energy, human_work, dissipation : ndarray, shape (T,)
        Kinetic energy, cumulative human work and cumulative dissipation (brakes, rolling,
        joints), J.
    desired_pose : ndarray, shape (T, 3)
        Desired pose of the representative point (nearest path point, desired heading).
    progress : ndarray, shape (T,)
        Arc length of the nearest path point, m.
    position_error : ndarray, shape (T,)
        Distance from the representative point to its nearest path point, m.
    lateral_error : ndarray, shape (T,)
        Signed lateral error, positive to the left of the path, m.
    orientation_error : ndarray, shape (T,)
        ``theta_o`` minus the desired heading, wrapped to (-pi, pi], rad.
    virtual_force, brake_force, assist_force : ndarray, shape (T, n, 2)
        Each robot's virtual force, the brake force it realises and the assist it needs
        (eq. 10), world frame, N. ``assist_force`` is ``virtual_force - brake_force`` by
        definition: left out of the constructor (as the simulator does, to save its memory), it
        is computed at each read, as a read-only array; given, it is kept as given.
    feasible : ndarray of bool, shape (T, n)
        Whether each virtual force lay in its feasible polygon.
    control_feasible : ndarray of bool, shape (C, n)
        The same at every control step (the basis of ``infeasible_fraction``).
    path_points : ndarray, shape (P, 2)
        Dense samples of the desired path, world frame, m.
    attachments : ndarray, shape (n, 2)
        Attachment points in the object frame, m.
    max_brake_torque : ndarray, shape (n,)
        ``tau_max`` of each robot, N m.
    controller : str
    scenario : dict
        The scenario as a JSON-safe dict (``Scenario.model_dump(mode="json")``).
    seed : int
    version : str
        Package version that produced the result.
    metrics : dict
        See :func:`compute_metrics`.
    """

    t: FloatArray
    object_pose: FloatArray
    robot_pose: FloatArray
    wheel_speeds: FloatArray
    brake_commands: FloatArray
    brake_torques: FloatArray
    human_force: FloatArray
    kinetic_energy: FloatArray
    human_work: FloatArray
    dissipation: FloatArray
    desired_pose: FloatArray
    progress: FloatArray
    position_error: FloatArray
    lateral_error: FloatArray
    orientation_error: FloatArray
    virtual_force: FloatArray
    brake_force: FloatArray
    # Keyword-only, so that its default (derive it) can sit among fields without one, in its
    # place in fields() and so in ARRAY_FIELDS and arrays.npz.
    assist_force: _Derived = field(default=_Derived(_assist_from_forces), kw_only=True)
    feasible: NDArray[np.bool_]
    control_feasible: NDArray[np.bool_]
    path_points: FloatArray
    attachments: FloatArray
    max_brake_torque: FloatArray
    controller: str
    scenario: dict[str, Any]
    seed: int
    version: str
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def n_robots(self) -> int:
        """Number of robots ``n``."""
        return int(self.attachments.shape[0])

    def arrays(self) -> dict[str, NDArray[Any]]:
        """Every array field by name (what ``arrays.npz`` holds)."""
        return {name: getattr(self, name) for name in ARRAY_FIELDS}

    def save(self, directory: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write the result atomically to ``directory``.

        Parameters
        ----------
        directory : path
            Target directory; it must not exist unless ``overwrite``.
        overwrite : bool
            Replace an existing result there.

        Returns
        -------
        pathlib.Path
            The directory written.

        Raises
        ------
        FileExistsError
            If ``directory`` exists and ``overwrite`` is False.
        """
        target = Path(directory)
        if target.exists() and not overwrite:
            raise FileExistsError(f"{target}: already exists (pass overwrite=True to replace it)")
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.parent / f".{target.name}.tmp-{uuid.uuid4().hex}"
        tmp.mkdir()
        try:
            with open(tmp / _ARRAYS, "wb") as fh:
                np.savez(fh, **self.arrays())  # type: ignore[arg-type]
                _fsync(fh)
            meta = {
                "format": FORMAT_VERSION,
                "version": self.version,
                "controller": self.controller,
                "seed": int(self.seed),
                "scenario": self.scenario,
                "metrics": _json_safe(self.metrics),
            }
            with open(tmp / _META, "w", encoding="utf-8") as fh:
                json.dump(meta, fh, indent=2, allow_nan=False)
                _fsync(fh)
            # The marker is written last: its presence means both files are whole.
            marker = {name: _sha256(tmp / name) for name in (_ARRAYS, _META)}
            with open(tmp / _MARKER, "w", encoding="utf-8") as fh:
                json.dump(marker, fh)
                _fsync(fh)
            _fsync_dir(tmp)
            if target.exists():
                trash = target.parent / f".{target.name}.old-{uuid.uuid4().hex}"
                target.rename(trash)
                tmp.rename(target)
                shutil.rmtree(trash)
            else:
                tmp.rename(target)
            _fsync_dir(target.parent)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return target


#: Names of the array fields of :class:`Result`, in declaration order.
ARRAY_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(Result) if f.name not in ("controller", "scenario", "seed", "version", "metrics")
)


def _fsync(fh: Any) -> None:
    fh.flush()
    os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _json_safe(value: Any) -> Any:
    """Metrics as plain JSON: numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def load_result(directory: str | os.PathLike[str]) -> Result:
    """Read a result written by :meth:`Result.save`.

    Raises
    ------
    ResultError
        If the directory is missing, has no ``COMPLETE`` marker (a partial write), a file
        does not match its checksum (truncated or corrupt), or content is missing.
    """
    d = Path(directory)
    if not d.is_dir():
        raise ResultError(f"{d}: no such result directory")
    marker_path = d / _MARKER
    if not marker_path.is_file():
        raise ResultError(f"{d}: not a complete result (no {_MARKER} marker): the write was interrupted")
    try:
        marker = json.loads(marker_path.read_text(encoding="utf-8"))
        if not isinstance(marker, dict):
            raise ValueError("not a mapping")
    except (ValueError, UnicodeDecodeError) as exc:
        raise ResultError(f"{d / _MARKER}: corrupt marker ({exc})") from None
    for name in (_ARRAYS, _META):
        p = d / name
        if not p.is_file():
            raise ResultError(f"{p}: missing")
        if marker.get(name) != _sha256(p):
            raise ResultError(f"{p}: corrupt or truncated (checksum does not match {_MARKER})")
    try:
        meta = json.loads((d / _META).read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ResultError(f"{d / _META}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION:
        got = meta.get("format") if isinstance(meta, dict) else meta
        raise ResultError(f"{d / _META}: format must be {FORMAT_VERSION}, got {got!r}")
    try:
        with np.load(d / _ARRAYS, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except Exception as exc:  # zipfile, zlib, EOF and format errors alike: all mean "unreadable"
        raise ResultError(f"{d / _ARRAYS}: unreadable ({type(exc).__name__}: {_first_line(exc)})") from None
    missing = [name for name in ARRAY_FIELDS if name not in arrays]
    if missing:
        raise ResultError(f"{d / _ARRAYS}: missing arrays {', '.join(missing)}")
    _check_arrays(d / _ARRAYS, arrays)
    for key, kind in (("version", str), ("controller", str), ("seed", int), ("scenario", dict), ("metrics", dict)):
        if key not in meta:
            raise ResultError(f"{d / _META}: missing key {key!r}")
        if not isinstance(meta[key], kind) or isinstance(meta[key], bool):
            raise ResultError(f"{d / _META}: {key} must be a {kind.__name__}, got {meta[key]!r}")
    return Result(
        **{name: arrays[name] for name in ARRAY_FIELDS},
        controller=str(meta["controller"]),
        scenario=meta["scenario"],
        seed=int(meta["seed"]),
        version=str(meta["version"]),
        metrics=meta["metrics"],
    )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else "no details"


def _expected_shapes(t: int, n: int, k: int, c: int, p: int) -> dict[str, tuple[int, ...]]:
    """The shape of every array field for ``t`` samples, ``n`` robots, ``k`` wheels,
    ``c`` control steps and ``p`` path samples (the table of the :class:`Result` docstring)."""
    return {
        "t": (t,),
        "object_pose": (t, 3),
        "robot_pose": (t, n, 3),
        "wheel_speeds": (t, n, k),
        "brake_commands": (t, n, k),
        "brake_torques": (t, n, k),
        "human_force": (t, 2),
        "kinetic_energy": (t,),
        "human_work": (t,),
        "dissipation": (t,),
        "desired_pose": (t, 3),
        "progress": (t,),
        "position_error": (t,),
        "lateral_error": (t,),
        "orientation_error": (t,),
        "virtual_force": (t, n, 2),
        "brake_force": (t, n, 2),
        "assist_force": (t, n, 2),
        "feasible": (t, n),
        "control_feasible": (c, n),
        "path_points": (p, 2),
        "attachments": (n, 2),
        "max_brake_torque": (n,),
    }


def _check_arrays(where: Path, arrays: dict[str, NDArray[Any]]) -> None:
    """Refuse arrays that do not belong together (a spliced or hand-edited file): every shape
    must match the one table, floats must be float64 and the flags bool."""
    for name in ARRAY_FIELDS:
        a = arrays[name]
        want = np.bool_ if name in ("feasible", "control_feasible") else np.float64
        if a.dtype != want:
            raise ResultError(f"{where}: {name} must have dtype {np.dtype(want)}, got {a.dtype}")
    att, ws, cf, pp = arrays["attachments"], arrays["wheel_speeds"], arrays["control_feasible"], arrays["path_points"]
    if arrays["t"].ndim != 1 or att.ndim != 2 or ws.ndim != 3 or cf.ndim != 2 or pp.ndim != 2:
        raise ResultError(f"{where}: t, attachments, wheel_speeds, control_feasible or path_points has the wrong rank")
    if arrays["t"].shape[0] == 0:
        raise ResultError(f"{where}: t is empty (no samples)")
    expected = _expected_shapes(arrays["t"].shape[0], att.shape[0], ws.shape[2], cf.shape[0], pp.shape[0])
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise ResultError(f"{where}: {name} must have shape {shape}, got {arrays[name].shape}")


def compute_metrics(
    *,
    t: ArrayLike,
    position_error: ArrayLike,
    orientation_error: ArrayLike,
    human_force: ArrayLike,
    kinetic_energy: ArrayLike,
    human_work: ArrayLike,
    dissipation: ArrayLike,
    brake_torques: ArrayLike,
    wheel_speeds: ArrayLike,
    control_feasible: ArrayLike,
    completed: bool,
    finish_time: float | None,
    assist_force: ArrayLike | None = None,
    virtual_force: ArrayLike | None = None,
    brake_force: ArrayLike | None = None,
    moving_mass: float | None = None,
    on_block: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Summary numbers of a run, from the recorded arrays.

    Every sample counts equally (the recording is uniform in time).

    Parameters
    ----------
    t : array-like, shape (T,)
        Sample times, s (``duration_s`` is ``t[-1] - t[0]``).
    position_error : array-like, shape (T,)
        m.
    orientation_error : array-like, shape (T,)
        rad.
    human_force : array-like, shape (T, 2)
        N.
    kinetic_energy, human_work, dissipation : array-like, shape (T,)
        J (the last two cumulative).
    brake_torques, wheel_speeds : array-like, shape (T, n, k)
        Applied torque (N m) and wheel speed (rad/s).
    control_feasible : array-like of bool, shape (C, n)
        Feasibility of each robot's virtual force at each control step.
    completed : bool
        Whether the object reached the path end.
    finish_time : float or None
        When it did, s.
    assist_force : array-like, shape (T, n, 2), optional
        N. Without it, ``virtual_force - brake_force`` (eq. 10), which both must then be given.
    virtual_force : array-like, shape (T, n, 2), optional
        Each robot's virtual force, world frame, N.
    brake_force : array-like, shape (T, n, 2), optional
        Each robot's brake force (what its allocation realises), world frame, N.
    moving_mass : float, optional
        Mass the brakes decelerate (object and robots), kg.
    on_block : callable, optional
        Called with ``j`` each time a pass over the samples has read every array up to sample
        ``j`` (exclusive), a block at a time: a recording in files mapped from a directory
        releases what has been read (:mod:`passivebot.record_store`), so the pass leaves no
        more than a block resident. The metrics do not depend on it.

    Returns
    -------
    dict
        ``rms_position_error_m`` = sqrt(mean e²); ``max_position_error_m`` = max e;
        ``rms_orientation_error_deg``, ``max_orientation_error_deg`` the same of
        ``|orientation_error|`` in degrees; ``completed``; ``time_to_finish_s`` = finish time,
        or None if not completed (JSON null); ``duration_s``; ``human_work_J`` = last
        ``human_work``; ``mean_human_force_N``, ``peak_human_force_N`` = mean and max of
        ``|human_force|``; ``mean_assist_force_N`` = time mean of ``sum_k |assist_force_k|``;
        ``infeasible_fraction`` = share of control steps where some robot's virtual force
        was infeasible; ``energy_balance_error_J`` = max ``|KE - KE[0] + dissipation -
        human_work|``; ``max_brake_power_W`` = max over samples, robots and wheels of
        ``tau * phi_dot`` (never positive for a brake, up to rounding);
        ``peak_brake_deceleration_mps2`` = max over samples of ``|sum_k brake_force_k| /
        moving_mass`` (None without both).

    Raises
    ------
    ValueError
        If neither ``assist_force`` nor both ``virtual_force`` and ``brake_force`` are given.

    Notes
    -----
    Of a one-hour run every full-length temporary is ~3 MB a value per sample, so none is
    made but one (T,) buffer, filled a block of samples at a time and reused for each mean in
    turn: a value per sample comes from the same operations on its own sample whatever the
    block, a maximum does not depend on the order, and each mean is numpy's over a whole
    contiguous (T,) array as before, so every metric is the whole-array expression's bit for
    bit (``tests/test_memory.py`` checks it against them).
    """
    if assist_force is None and (virtual_force is None or brake_force is None):
        raise ValueError("compute_metrics: give assist_force, or virtual_force and brake_force")
    tt = np.asarray(t, dtype=float)
    e = np.asarray(position_error, dtype=float)
    oe = np.asarray(orientation_error, dtype=float)
    hf = np.asarray(human_force, dtype=float)
    ke = np.asarray(kinetic_energy, dtype=float)
    work = np.asarray(human_work, dtype=float)
    diss = np.asarray(dissipation, dtype=float)
    bt = np.asarray(brake_torques, dtype=float)
    ws = np.asarray(wheel_speeds, dtype=float)
    vf = None if virtual_force is None else np.asarray(virtual_force, dtype=float)
    bf = None if brake_force is None else np.asarray(brake_force, dtype=float)
    fa = None if assist_force is None else np.asarray(assist_force, dtype=float)
    n_samples = e.shape[0]
    buf = np.empty(n_samples)
    done = on_block if on_block is not None else _ignore

    # Fill buf with one value per sample from (start, stop) -> block values, a block at a time.
    def fill(values: Callable[[int, int], FloatArray]) -> FloatArray:
        for i in range(0, n_samples, _BLOCK):
            j = min(i + _BLOCK, n_samples)
            buf[i:j] = values(i, j)
            done(j)
        return buf

    def block_max(values: Callable[[int, int], FloatArray], size: int) -> float:
        best: float | None = None  # max() over the blocks' maxima, as before (a NaN included)
        for i in range(0, size, _BLOCK):
            j = min(i + _BLOCK, size)
            value = float(np.max(values(i, j)))
            best = value if best is None else max(best, value)
            done(j)
        if best is None:
            raise ValueError("block_max: no samples")
        return best

    max_power = block_max(lambda i, j: bt[i:j] * ws[i:j], bt.shape[0]) if bt.size else 0.0
    ke0 = ke[0]
    energy_error = block_max(lambda i, j: np.abs(ke[i:j] - ke0 + diss[i:j] - work[i:j]), ke.shape[0])
    peak_decel: float | None = None
    if bf is not None and moving_mass is not None:
        b = bf  # |sum_k brake_force_k| per sample, all robots together
        peak_decel = block_max(lambda i, j: _total_force(b[i:j]), b.shape[0]) / float(moving_mass) if b.size else 0.0
    cf = np.asarray(control_feasible, dtype=bool)
    infeasible = float(np.mean(~_all_rows(cf))) if cf.shape[0] > 0 else 0.0

    max_e = float(np.max(e))
    rms_e = float(np.sqrt(np.mean(np.square(e, out=buf))))  # e**2
    done(n_samples)
    eo = fill(lambda i, j: np.degrees(np.abs(oe[i:j])))
    max_eo = float(np.max(eo))
    rms_eo = float(np.sqrt(np.mean(np.square(eo, out=buf))))
    fh = fill(lambda i, j: _norm2(hf[i:j]))
    mean_fh, peak_fh = float(np.mean(fh)), float(np.max(fh))
    if fa is not None:
        a = fa
        fa_sum = fill(lambda i, j: _force_sum(a[i:j]))  # sum_k |F_a,k| per sample
    else:
        assert vf is not None and bf is not None
        v, b = vf, bf
        fa_sum = fill(lambda i, j: _force_sum(v[i:j] - b[i:j]))
    mean_fa = float(np.mean(fa_sum))
    return {
        "rms_position_error_m": rms_e,
        "max_position_error_m": max_e,
        "rms_orientation_error_deg": rms_eo,
        "max_orientation_error_deg": max_eo,
        "completed": bool(completed),
        "time_to_finish_s": float(finish_time) if completed and finish_time is not None else None,
        "duration_s": float(tt[-1] - tt[0]),
        "human_work_J": float(work[-1]),
        "mean_human_force_N": mean_fh,
        "peak_human_force_N": peak_fh,
        "mean_assist_force_N": mean_fa,
        "infeasible_fraction": infeasible,
        "energy_balance_error_J": energy_error,
        "max_brake_power_W": max_power,
        "peak_brake_deceleration_mps2": peak_decel,
    }


# Samples per block of :func:`compute_metrics` and :func:`_per_sample`.
_BLOCK = 1 << 12


def _ignore(stop: int) -> None:
    """The default ``on_block`` of :func:`compute_metrics`: nothing to release."""


def _per_sample(fn: Callable[[FloatArray], FloatArray], a: FloatArray) -> FloatArray:
    """``fn(a)`` for an ``fn`` that maps (T, n, 2) to one value per sample (T,), a block of
    samples at a time: each value comes from the same operations on its own sample whatever
    the block, so the result is that of ``fn(a)`` bit for bit, without its (T, n, 2)
    temporaries (tens of MB for an hour at 100 Hz). Other shapes: ``fn(a)`` itself."""
    if a.ndim != 3:
        return np.asarray(fn(a), dtype=float)
    out = np.empty(a.shape[0])
    for i in range(0, a.shape[0], _BLOCK):
        out[i : i + _BLOCK] = fn(a[i : i + _BLOCK])
    return out


# numpy reduces along an axis of two or a few entries about ten times slower than it adds two
# columns (a call of its inner loop per sample: 0.45 of the paper run's 0.67 ms of metrics).
# The column forms below are its very sums: ``norm`` over a last axis of two is ``sqrt(x0 x0 +
# x1 x1)``, and a sum over one or two robots is ``a0`` or ``a0 + a1`` (a reduction starting at
# 0 differs only in the sign of a zero, which the norm squares away); more robots keep numpy's
# own (pairwise) order. ``tests/test_recorder.py`` compares the bytes.


def _norm2(f: FloatArray) -> FloatArray:
    """``np.linalg.norm(f, axis=-1)``, bit for bit (any other last axis: numpy's)."""
    if f.shape[-1] != 2:
        return np.asarray(np.linalg.norm(f, axis=-1))
    x, y = f[..., 0], f[..., 1]
    return np.sqrt(x * x + y * y)


def _force_sum(f: FloatArray) -> FloatArray:
    """``np.linalg.norm(f, axis=-1).sum(axis=-1)`` of (T, n, 2) forces, bit for bit."""
    norms = _norm2(f)
    if f.shape[-2] == 1:
        return np.asarray(norms[..., 0])
    if f.shape[-2] == 2:
        return np.asarray(norms[..., 0] + norms[..., 1])
    return np.asarray(norms.sum(axis=-1))


def _total_force(f: FloatArray) -> FloatArray:
    """``np.linalg.norm(f.sum(axis=-2), axis=-1)``: all robots together, bit for bit."""
    if f.shape[-2] == 1:
        return _norm2(f[..., 0, :])
    if f.shape[-2] == 2:
        return _norm2(f[..., 0, :] + f[..., 1, :])
    return _norm2(f.sum(axis=-2))


def _all_rows(flags: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``np.all(flags, axis=-1)`` of a (C, n) array, column by column (exact: logic)."""
    if flags.ndim != 2 or flags.shape[1] == 0:
        return np.asarray(np.all(flags, axis=-1))
    out = flags[:, 0].copy()
    for j in range(1, flags.shape[1]):
        out &= flags[:, j]
    return out
