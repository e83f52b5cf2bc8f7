"""Parameter sweeps: grid and Monte-Carlo cases over any scenario field, run in parallel, resumable.

A sweep is a list of :class:`Case` (one scenario with some fields overridden, one controller,
one seed), built by :func:`build_cases` from :class:`ParamSpec` parsed by :func:`parse_param`:

* ``human.speed=0.2:0.5:7`` – 7 evenly spaced values from 0.2 to 0.5 (ends included);
* ``robots[*].mass=10,15,20`` – a list (numbers, ``true``/``false``, or bare strings);
* ``human.speed=uniform(0.2,0.5)`` – random: ``uniform(a,b)``, ``loguniform(a,b)``,
  ``normal(mean,std)`` or ``choice(v1,v2,...)``, drawn ``samples`` times.

Grid parameters form a Cartesian product; every grid point gets the same ``samples`` random
draws (from ``numpy.random.default_rng(sample_seed)``, so a sweep is reproducible); each case is
run for every controller and every seed ``scenario.seed + 0 .. seeds - 1``.

:func:`run_sweep` runs the cases on an executor (a local process pool, or a Dask cluster: both
through the same ``submit`` / completion loop), longest first (``duration / dt``), and writes,
in ``out``:

* ``cases/<case_id>.json`` – one row per finished case, written atomically (a temporary file
  then ``os.replace``) as soon as the case finishes, so an interrupted sweep loses no finished
  case and a re-run skips them (the id is a hash of the scenario, controller, seed and
  overrides, so it does not depend on the order of the cases);
* ``metrics.csv`` and, when pyarrow is installed, ``metrics.parquet`` – every row, in case
  order.

A case that raises is recorded with ``status = "error"`` and its message; the sweep goes on.

The local pool's workers are forked from a fork server that has imported the simulation and
loaded its compiled kernels once (:mod:`passivebot._sweep_worker`), with the BLAS, OpenMP and
numba thread pools pinned to one thread each (the workers already fill the cores).
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import re
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "RANDOM_KINDS",
    "Case",
    "ParamSpec",
    "SweepSummary",
    "build_cases",
    "case_id",
    "has_parquet",
    "parse_param",
    "read_rows",
    "run_case",
    "run_sweep",
    "write_table",
]

#: Random specs accepted by :func:`parse_param`.
RANDOM_KINDS = ("uniform", "loguniform", "normal", "choice")

_RANGE = re.compile(r"^\s*([^:]+):([^:]+):([^:]+)\s*$")
_RANDOM = re.compile(r"^\s*(" + "|".join(RANDOM_KINDS) + r")\s*\((.*)\)\s*$")
# Columns every row has, before the parameter and metric columns.
_BASE_COLUMNS = ("case_id", "index", "controller", "seed", "status", "error", "wall_time_s")


@dataclass(frozen=True)
class ParamSpec:
    """One swept scenario field.

    Attributes
    ----------
    key : str
        Override key path (``Scenario.with_overrides`` syntax, e.g. ``robots[*].mass``).
    values : tuple
        Grid values (empty for a random parameter).
    random : tuple or None
        ``(kind, args)`` for a random parameter, kind in :data:`RANDOM_KINDS`.
    """

    key: str
    values: tuple[Any, ...] = ()
    random: tuple[str, tuple[Any, ...]] | None = None

    def __post_init__(self) -> None:
        if not self.key or any(c.isspace() for c in self.key):
            raise ValueError(f"param: key must be a non-empty key path without spaces, got {self.key!r}")
        if (self.random is None) == (len(self.values) == 0):
            raise ValueError(f"param {self.key!r}: give either grid values or a random spec")

    @property
    def is_random(self) -> bool:
        """True for a Monte-Carlo parameter."""
        return self.random is not None

    def draw(self, rng: np.random.Generator, n: int) -> list[Any]:
        """``n`` draws of a random parameter (plain Python values).

        Raises
        ------
        ValueError
            If the parameter is a grid parameter.
        """
        if self.random is None:
            raise ValueError(f"param {self.key!r}: a grid parameter has no draws")
        kind, args = self.random
        if kind == "uniform":
            return [float(x) for x in rng.uniform(args[0], args[1], n)]
        if kind == "loguniform":
            return [float(x) for x in np.exp(rng.uniform(math.log(args[0]), math.log(args[1]), n))]
        if kind == "normal":
            return [float(x) for x in rng.normal(args[0], args[1], n)]
        return [args[int(i)] for i in rng.integers(0, len(args), n)]  # choice


def _scalar(text: str) -> Any:
    """A spec item: int, float, true/false, or the bare string."""
    t = text.strip()
    if t == "":
        raise ValueError("empty value")
    low = t.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        return t


def _number(key: str, text: str) -> float:
    v = _scalar(text)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"param {key!r}: expected a finite number, got {text.strip()!r}")
    return float(v)


def parse_param(text: str) -> ParamSpec:
    """Parse ``KEY=SPEC`` (module docstring for the spec forms).

    Raises
    ------
    ValueError
        On a missing ``=``, an empty spec, a range with fewer than 1 point, or a random spec
        with wrong arguments (naming the parameter and the bad part).

    Examples
    --------
    >>> parse_param("human.speed=0.2:0.5:4").values
    (0.2, 0.3, 0.4, 0.5)
    >>> parse_param("robots[*].mass=10,15").values
    (10, 15)
    >>> parse_param("human.speed=uniform(0.2,0.5)").random
    ('uniform', (0.2, 0.5))
    """
    if "=" not in text:
        raise ValueError(f"param: expected KEY=SPEC, got {text!r}")
    key, spec = (part.strip() for part in text.split("=", 1))
    if not spec:
        raise ValueError(f"param {key!r}: empty spec")
    m = _RANDOM.match(spec)
    if m:
        kind, inner = m[1], m[2]
        items = [s for s in inner.split(",")]
        if kind == "choice":
            try:
                vals = tuple(_scalar(s) for s in items)
            except ValueError:
                raise ValueError(f"param {key!r}: choice(...) needs non-empty values, got {spec!r}") from None
            return ParamSpec(key, random=(kind, vals))
        if len(items) != 2:
            raise ValueError(f"param {key!r}: {kind}(a,b) takes 2 numbers, got {spec!r}")
        a, b = (_number(key, s) for s in items)
        if kind in ("uniform", "loguniform") and not a < b:
            raise ValueError(f"param {key!r}: {kind}(a,b) needs a < b, got {spec!r}")
        if kind == "loguniform" and a <= 0:
            raise ValueError(f"param {key!r}: loguniform(a,b) needs a > 0, got {spec!r}")
        if kind == "normal" and b < 0:
            raise ValueError(f"param {key!r}: normal(mean,std) needs std >= 0, got {spec!r}")
        return ParamSpec(key, random=(kind, (a, b)))
    m = _RANGE.match(spec)
    if m:
        start, stop = _number(key, m[1]), _number(key, m[2])
        count = _scalar(m[3])
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise ValueError(f"param {key!r}: start:stop:count needs an integer count >= 1, got {m[3]!r}")
        grid: list[float] = [start] if count == 1 else np.linspace(start, stop, count).tolist()
        # Round-off of linspace (0.30000000000000004) is noise in a case name: 15 digits.
        return ParamSpec(key, values=tuple(float(f"{v:.15g}") for v in grid))
    try:
        return ParamSpec(key, values=tuple(_scalar(s) for s in spec.split(",")))
    except ValueError:
        raise ValueError(f"param {key!r}: empty value in the list {spec!r}") from None


@dataclass(frozen=True)
class Case:
    """One run of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (row order of the table).
    controller : str
    seed : int
    overrides : tuple of (key, value)
        Swept values, in parameter order.
    case_id : str
        Stable id (:func:`case_id`).
    """

    index: int
    controller: str
    seed: int
    overrides: tuple[tuple[str, Any], ...]
    case_id: str = field(default="")


def case_id(scenario_data: Mapping[str, Any], controller: str, seed: int, overrides: Iterable[tuple[str, Any]]) -> str:
    """A 16-hex-digit hash of everything that defines a case (the base scenario included).

    Parameters
    ----------
    scenario_data : mapping
        ``Scenario.model_dump(mode="json")`` of the base scenario.
    """
    blob = json.dumps(
        {"scenario": scenario_data, "controller": controller, "seed": seed, "overrides": [list(o) for o in overrides]},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def build_cases(
    scenario_data: Mapping[str, Any],
    params: Sequence[ParamSpec],
    controllers: Sequence[str],
    *,
    seeds: int = 1,
    samples: int | None = None,
    sample_seed: int = 0,
) -> list[Case]:
    """Every case of a sweep: grid product × random samples × controllers × seeds.

    Parameters
    ----------
    scenario_data : mapping
        ``model_dump(mode="json")`` of the base scenario (its ``seed`` is the first seed).
    params : sequence of ParamSpec
    controllers : sequence of str
        At least one controller name.
    seeds : int
        Number of seeds per case, >= 1.
    samples : int, optional
        Random draws per grid point; required (>= 1) when a parameter is random.
    sample_seed : int
        Seed of the draws.

    Raises
    ------
    ValueError
        On no controller, ``seeds < 1``, a duplicate key, or random parameters without
        ``samples`` (or ``samples`` without random parameters).
    """
    if not controllers:
        raise ValueError("controllers: need at least one, got none")
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: must be an integer >= 1, got {seeds!r}")
    keys = [p.key for p in params]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ValueError(f"params: each key once, got {dup[0]!r} twice")
    grid = [p for p in params if not p.is_random]
    rand = [p for p in params if p.is_random]
    if rand and (samples is None or samples < 1):
        raise ValueError(f"samples: random parameters ({rand[0].key}) need samples >= 1, got {samples!r}")
    if samples is not None and not rand:
        raise ValueError(f"samples: only random parameters are sampled, got samples={samples} and none")
    rng = np.random.default_rng(sample_seed)
    n_draw = samples if rand and samples is not None else 1
    draws = [p.draw(rng, n_draw) for p in rand]
    base_seed = int(scenario_data.get("seed", 0))
    cases: list[Case] = []
    for point in itertools.product(*(p.values for p in grid)):
        fixed = dict(zip((p.key for p in grid), point, strict=True))
        for j in range(n_draw):
            values = {**fixed, **{p.key: d[j] for p, d in zip(rand, draws, strict=True)}}
            ov = tuple((k, values[k]) for k in keys)
            for ctrl in controllers:
                for i in range(seeds):
                    seed = base_seed + i
                    cases.append(Case(len(cases), ctrl, seed, ov, case_id(scenario_data, ctrl, seed, ov)))
    return cases


def run_case(scenario_data: Mapping[str, Any], case: Case) -> dict[str, Any]:
    """Run one case (in a worker) and return its row; an exception becomes an error row.

    Returns
    -------
    dict
        ``case_id, index, controller, seed, status ("ok"/"error"), error, wall_time_s``, one
        column per override key, and the run's metrics (:func:`passivebot.result.compute_metrics`).
    """
    # Tiny matrices: a multithreaded BLAS only adds overhead in every worker.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    t0 = time.perf_counter()
    row: dict[str, Any] = {
        "case_id": case.case_id,
        "index": case.index,
        "controller": case.controller,
        "seed": case.seed,
        "status": "ok",
        "error": "",
    }
    row.update({k: v for k, v in case.overrides})
    try:
        from passivebot.scenario import scenario_from_dict
        from passivebot.sim import simulate

        scenario = scenario_from_dict(dict(scenario_data)).with_overrides({**dict(case.overrides), "seed": case.seed})
        result = simulate(scenario, case.controller)
        row.update(result.metrics)
    except Exception as e:  # a failing case is data, not the end of the sweep
        row["status"] = "error"
        last = traceback.extract_tb(e.__traceback__)[-1] if e.__traceback__ else None
        where = f" ({Path(last.filename).name}:{last.lineno})" if last else ""
        row["error"] = f"{type(e).__name__}: {e}{where}"
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def _write_atomic(path: Path, text: str) -> None:
    # A reader (or a re-run after a crash) sees the old file or the whole new one, never half.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_rows(out: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """The finished rows in ``out/cases`` by case id (unreadable files are skipped: not finished)."""
    rows: dict[str, dict[str, Any]] = {}
    d = Path(out) / "cases"
    if not d.is_dir():
        return rows
    for p in d.glob("*.json"):
        try:
            row = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(row, dict) and row.get("case_id") == p.stem:
            rows[p.stem] = row
    return rows


def has_parquet() -> bool:
    """True if pyarrow (the Parquet writer) is importable."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def write_table(
    rows: Sequence[Mapping[str, Any]], out: str | os.PathLike[str], *, parquet: bool | None = None
) -> list[Path]:
    """Write ``metrics.csv`` (always) and ``metrics.parquet`` (if pyarrow is there) in ``out``.

    Columns: the base columns, then every other key in first-seen order; a missing value is
    empty in the CSV and null in Parquet.

    Parameters
    ----------
    parquet : bool, optional
        Force (True: ImportError without pyarrow) or skip (False) Parquet; None: if available.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    columns = [c for c in _BASE_COLUMNS]
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    written = []
    csv_path = out / "metrics.csv"
    with tempfile.NamedTemporaryFile("w", dir=out, delete=False, newline="", suffix=".tmp") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    os.replace(f.name, csv_path)
    written.append(csv_path)
    if parquet is None:
        parquet = has_parquet()
    if parquet:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({c: _column([row.get(c) for row in rows]) for c in columns})
        pq_path = out / "metrics.parquet"
        tmp = out / ".metrics.parquet.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, pq_path)
        written.append(pq_path)
    return written


@dataclass(frozen=True)
class SweepSummary:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    total, ran, skipped, failed : int
        Cases in the sweep, run now, already finished (skipped), and error rows among all.
    rows : list of dict
        Every row, in case order.
    files : list of Path
        Tables written.
    wall_time_s : float
    """

    total: int
    ran: int
    skipped: int
    failed: int
    rows: list[dict[str, Any]]
    files: list[Path]
    wall_time_s: float


#: Thread pools of the numeric libraries, pinned to one thread in the sweep's workers.
_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _local_submit(workers: int) -> tuple[Any, Callable[..., Any], Callable[[Iterable[Any]], Iterable[Any]]]:
    # A case is a chain of tiny matrix operations and the workers already fill the cores: a
    # multithreaded BLAS (or OpenMP, or numba's pool) in each worker only oversubscribes them.
    # The thread counts are read when the libraries load, so they are set here, before the fork
    # server (and through it every worker) starts; this process may have loaded them already.
    for key in _THREAD_ENV:
        os.environ.setdefault(key, "1")
    ctx = multiprocessing.get_context("forkserver")
    # The fork server (one per process, reused by every later pool) imports the simulation and
    # loads the compiled kernels once (passivebot._sweep_worker); workers are forked warm.
    ctx.set_forkserver_preload(["passivebot._sweep_worker"])
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    return ex, ex.submit, as_completed


def _longest_first(scenario_data: Mapping[str, Any], cases: Sequence[Case]) -> list[Case]:
    """The cases by decreasing simulated steps (``duration / dt``, overridden or not), stable.

    Handing the longest cases out first keeps a long one from running alone at the end while
    the other workers idle (a run that completes early is shorter than this estimate).
    """

    def steps(case: Case) -> float:
        ov = dict(case.overrides)
        try:
            return float(ov.get("duration", scenario_data.get("duration", 0.0))) / float(
                ov.get("dt", scenario_data.get("dt", 1.0))
            )
        except (TypeError, ValueError, ZeroDivisionError):  # a bad value: the case will say so
            return 0.0

    return sorted(cases, key=steps, reverse=True)


def run_sweep(
    scenario_data: Mapping[str, Any],
    cases: Sequence[Case],
    out: str | os.PathLike[str],
    *,
    workers: int | None = None,
    dask_address: str | Any | None = None,
    retry_failed: bool = False,
    progress: Callable[[int, int], None] | None = None,
    parquet: bool | None = None,
) -> SweepSummary:
    """Run the unfinished cases in parallel and write the table (module docstring).

    Parameters
    ----------
    scenario_data : mapping
        ``model_dump(mode="json")`` of the base scenario.
    cases : sequence of Case
    out : path
        Output directory (created).
    workers : int, optional
        Local worker processes (default: the CPU count); 0 runs in this process (no pool).
    dask_address : str or distributed.Client, optional
        Run on this Dask scheduler (address or a connected client) instead of the local pool.
    retry_failed : bool
        Re-run cases whose stored row is an error (default: keep it, it is finished).
    progress : callable, optional
        ``progress(done, total)`` after each case (skipped ones count as done at the start).
    parquet : bool, optional
        See :func:`write_table`.

    Raises
    ------
    ValueError
        On a negative ``workers`` or duplicate case ids.
    """
    t0 = time.perf_counter()
    if workers is not None and workers < 0:
        raise ValueError(f"workers: must be >= 0, got {workers!r}")
    ids = [c.case_id for c in cases]
    if len(set(ids)) != len(ids):
        raise ValueError("cases: duplicate case ids (the same case twice)")
    out = Path(out)
    (out / "cases").mkdir(parents=True, exist_ok=True)
    done = read_rows(out)
    todo = [c for c in cases if c.case_id not in done or (retry_failed and done[c.case_id].get("status") != "ok")]
    skipped = len(cases) - len(todo)
    n_done = skipped
    if progress is not None:
        progress(n_done, len(cases))

    def finish(row: dict[str, Any]) -> None:
        nonlocal n_done
        _write_atomic(out / "cases" / f"{row['case_id']}.json", json.dumps(row, default=_json_default))
        done[row["case_id"]] = row
        n_done += 1
        if progress is not None:
            progress(n_done, len(cases))

    data = dict(scenario_data)
    if todo and dask_address is not None:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed

        client = dask_address if isinstance(dask_address, Client) else Client(dask_address)
        try:
            # Same loop as the local pool: submit every case, write each row as it comes back.
            futures = [client.submit(run_case, data, c, pure=False) for c in _longest_first(data, todo)]
            for fut in dask_completed(futures):
                finish(fut.result())
        finally:
            if client is not dask_address:
                client.close()
    elif todo and workers == 0:
        for c in todo:
            finish(run_case(data, c))
    elif todo:
        n = min(len(todo), workers or os.cpu_count() or 1)
        ex, submit, completed = _local_submit(n)
        try:
            futs: list[Future[dict[str, Any]]] = [submit(run_case, data, c) for c in _longest_first(data, todo)]
            for fut in completed(futs):
                finish(fut.result())
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
    rows = [done[c.case_id] for c in cases]
    files = write_table(rows, out, parquet=parquet)
    failed = sum(1 for r in rows if r.get("status") != "ok")
    return SweepSummary(len(cases), len(todo), skipped, failed, rows, files, time.perf_counter() - t0)


def _column(values: list[Any]) -> list[Any]:
    """One Parquet column: numbers stay numbers (ints widen to float beside floats), a column
    of mixed kinds (a swept value that is a number here and a word there) becomes strings."""
    kinds = {type(v) for v in values if v is not None}
    if not kinds or kinds <= {bool} or kinds <= {int} or kinds <= {str}:
        return values
    if kinds <= {int, float}:
        return [None if v is None else float(v) for v in values]
    return [None if v is None else str(v) for v in values]


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
