"""The ``passivebot`` command line: run, compare, plot, animate, validate, list and show scenarios.

Output discipline: what a command is asked for (tables, JSON, YAML, ``OK``) goes to stdout;
progress bars, notes and errors go to stderr, so ``passivebot compare paper --json | jq`` works.
Errors the user can fix (an unknown scenario or controller, a bad file, a bad output suffix)
exit with status 2 and one ``error: ...`` line per problem, without a traceback. Anything else
is a bug: exit status 1 and a one-line message; ``--debug`` (or ``PASSIVEBOT_DEBUG=1``) shows
the traceback instead.

The heavy modules (simulator, matplotlib) are imported inside the commands, so ``--help`` is
instant.
"""

from __future__ import annotations

import functools
import json
import math
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress, TaskID

    from passivebot.result import Result
    from passivebot.scenario import Scenario

__all__ = [
    "CliError",
    "app",
    "load_with_overrides",
    "main",
    "metrics_json",
    "metrics_markdown",
    "metrics_table",
    "parse_controllers",
    "parse_formats",
    "run_batch",
    "run_controllers",
    "stdout_console",
    "write_outputs",
]

F = TypeVar("F", bound=Callable[..., Any])

#: Environment variable that turns on tracebacks, like ``--debug``.
DEBUG_ENV = "PASSIVEBOT_DEBUG"


class CliError(Exception):
    """An error the user can fix; each line of ``problems`` is printed as ``error: <line>``.

    Parameters
    ----------
    problems : sequence of str or str
    """

    def __init__(self, problems: Sequence[str] | str) -> None:
        self.problems: list[str] = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("\n".join(self.problems))


app = typer.Typer(
    name="passivebot",
    help="Passive, brake-controlled mobile robots: simulate scenarios, compare controllers, draw figures.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

_state: dict[str, bool] = {"debug": False}


def _debug() -> bool:
    return _state["debug"] or os.environ.get(DEBUG_ENV, "") not in ("", "0")


def stdout_console() -> Console:
    from rich.console import Console

    # Looked up at call time so a redirected sys.stdout (tests, pipes) is honoured; a wide
    # width when not a terminal so tables are not squeezed in logs and files.
    return Console(file=sys.stdout, width=None if sys.stdout.isatty() else 120, highlight=False)


def _stderr() -> Console:
    from rich.console import Console

    return Console(file=sys.stderr, stderr=True, highlight=False)


def _note(message: str) -> None:
    """An informational line on stderr (never on stdout, which may carry JSON)."""
    sys.stderr.write(message + "\n")


def _one_line(text: str) -> str:
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def _user_problems(exc: BaseException) -> list[str] | None:
    """The lines to print for an error the user can fix, or None for an internal error."""
    from passivebot.result import ResultError
    from passivebot.scenario import ScenarioError

    if isinstance(exc, CliError):
        return exc.problems
    if isinstance(exc, ScenarioError):
        return exc.problems
    if isinstance(exc, ResultError):
        return [_one_line(str(exc))]
    from passivebot.record_store import RecordSpaceError

    if isinstance(exc, RecordSpaceError):
        return [_one_line(exc.strerror or str(exc))]
    return None


def _handle_errors(fn: F) -> F:
    """Turn exceptions into the exit codes and one-line messages documented above."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort):
            raise
        except KeyboardInterrupt:
            _note("error: interrupted")
            raise typer.Exit(130) from None
        except Exception as exc:
            problems = _user_problems(exc)
            if problems is not None:
                for line in problems:
                    _note(f"error: {line}")
                raise typer.Exit(2) from None
            if _debug():
                raise
            _note(
                f"error: internal error: {type(exc).__name__}: {_one_line(str(exc))} "
                f"(run with --debug or {DEBUG_ENV}=1 for the traceback)"
            )
            raise typer.Exit(1) from None

    return wrapper  # type: ignore[return-value]


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show the traceback of internal errors.")] = False,
) -> None:
    """Passive, brake-controlled mobile robots: simulate, compare, plot."""
    _state["debug"] = debug


# --------------------------------------------------------------------------- shared pieces


def _controller_names() -> list[str]:
    """Registered controllers in registry order (free, nondistributed, distributed, ...)."""
    from passivebot.control import CONTROLLERS

    return list(CONTROLLERS)


def parse_controllers(text: str | None) -> list[str]:
    """Controller names from ``"a,b,c"`` (None or empty: every registered one, registry order).

    Duplicates are dropped, order kept.

    Raises
    ------
    CliError
        Naming each unknown controller and listing the valid ones.
    """
    valid = _controller_names()
    if text is None or not text.strip():
        return valid
    names = list(dict.fromkeys(part.strip() for part in text.split(",") if part.strip()))
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise CliError([f"unknown controller {n!r}; valid: {', '.join(sorted(valid))}" for n in unknown])
    return names


def _parse_sets(items: Sequence[str] | None) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise CliError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise CliError(f"--set: cannot read the value of {key.strip()!r}: {raw!r}") from None
    return out


def load_with_overrides(
    name_or_path: str, duration: float | None = None, sets: Sequence[str] | None = None
) -> Scenario:
    """Load a scenario and apply ``--duration`` and ``--set`` overrides (re-validated)."""
    from passivebot.scenario import load_scenario

    scenario = load_scenario(name_or_path)
    overrides = _parse_sets(sets)
    if duration is not None:
        overrides["duration"] = duration
    return scenario.with_overrides(overrides) if overrides else scenario


@contextmanager
def _progress(enabled: bool = True) -> Iterator[Progress]:
    """A rich progress display on stderr (drawn only when stderr is a terminal)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = _stderr()
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not (enabled and console.is_terminal),
    ) as bar:
        yield bar


def _advance(bar: Progress, task: TaskID, fraction: float) -> None:
    bar.update(task, completed=fraction)


def _simulate_reporting(scenario: Scenario, controller: str, index: int, queue: Any) -> Result:
    """Worker: one run, its progress fractions sent to the parent as ``(index, fraction)``."""
    from passivebot.sim import simulate

    return simulate(scenario, controller, progress=lambda f: queue.put((index, f)))


def run_batch(runs: Sequence[tuple[Scenario, str]], *, jobs: int = 1, show_progress: bool = True,
              record_dir: Path | None = None) -> list[Result]:
    """Simulate each ``(scenario, controller)`` pair; results in the order of ``runs``.

    Parameters
    ----------
    runs : sequence of (Scenario, str)
        Scenarios and registered controller names.
    jobs : int
        Worker processes; 1 runs in this process, more run the pairs in parallel (the workers
        report their progress through a queue). Every run is seeded by its scenario, so the
        results do not depend on ``jobs``.
    show_progress : bool
        Draw a progress bar on stderr (when it is a terminal).
    record_dir : Path, optional
        Record into files mapped from this directory (``simulate``'s ``record_dir``); runs in
        this process only.
    """
    from passivebot.sim import simulate

    if jobs < 1:
        raise CliError(f"--jobs: must be >= 1, got {jobs}")
    results: dict[int, Result] = {}
    with _progress(show_progress) as bar:
        tasks = [bar.add_task(f"{scen.name}: {c}", total=1.0) for scen, c in runs]
        if record_dir is not None and jobs > 1 and len(runs) > 1:
            raise CliError("--record-dir: runs in this process only; use it with --jobs 1")
        if jobs == 1 or len(runs) == 1:
            for i, (scen, c) in enumerate(runs):
                results[i] = simulate(scen, c, progress=functools.partial(_advance, bar, tasks[i]),
                                      record_dir=record_dir)
        else:
            # forkserver, not fork: the progress bar's refresh thread must not be forked.
            ctx = multiprocessing.get_context("forkserver")
            with (
                ctx.Manager() as manager,
                ProcessPoolExecutor(max_workers=min(jobs, len(runs)), mp_context=ctx) as pool,
            ):
                queue = manager.Queue()
                futures = {pool.submit(_simulate_reporting, scen, c, i, queue): i for i, (scen, c) in enumerate(runs)}
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                    while not queue.empty():
                        i, fraction = queue.get()
                        bar.update(tasks[i], completed=fraction)
                    for fut in done:
                        results[futures[fut]] = fut.result()
                        bar.update(tasks[futures[fut]], completed=1.0)
    return [results[i] for i in range(len(runs))]


def run_controllers(
    scenario: Scenario, controllers: Sequence[str], *, jobs: int = 1, show_progress: bool = True
) -> dict[str, Result]:
    """Simulate ``scenario`` once per controller: ``{controller: result}`` (see :func:`run_batch`)."""
    done = run_batch([(scenario, c) for c in controllers], jobs=jobs, show_progress=show_progress)
    return dict(zip(controllers, done, strict=True))


def _json_safe(value: Any) -> Any:
    """JSON-encodable copy: non-finite floats become null, numpy scalars plain numbers."""
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def metrics_json(metrics: Mapping[str, Mapping[str, Any]]) -> str:
    """``{controller: metrics}`` as strict JSON (no NaN), indented."""
    return json.dumps(_json_safe(metrics), indent=2, allow_nan=False)


def _fmt_metric(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "—" if not math.isfinite(value) else f"{value:.4g}"
    return str(value)


def _metric_rows(metrics: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Metric names in first-seen order over all controllers."""
    return list(dict.fromkeys(k for m in metrics.values() for k in m))


def metrics_markdown(metrics: Mapping[str, Mapping[str, Any]]) -> str:
    """A Markdown table: one row per metric, one column per controller."""
    cols = list(metrics)
    lines = [
        "| metric | " + " | ".join(cols) + " |",
        "| --- | " + " | ".join("---:" for _ in cols) + " |",
    ]
    for key in _metric_rows(metrics):
        lines.append(f"| {key} | " + " | ".join(_fmt_metric(metrics[c].get(key)) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def metrics_table(metrics: Mapping[str, Mapping[str, Any]], title: str | None = None) -> Any:
    """A rich Table: one row per metric, one column per controller."""
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric", style="bold")
    for c in metrics:
        table.add_column(c, justify="right")
    for key in _metric_rows(metrics):
        table.add_row(key, *(_fmt_metric(metrics[c].get(key)) for c in metrics))
    return table


def _write_text(path: Path, text: str) -> None:
    """Write a small text file atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _save_result(result: Result, directory: Path) -> None:
    """Save, replacing an earlier result there but never a directory that is not one."""
    if directory.exists() and not (directory / "COMPLETE").exists():
        raise CliError(f"--out: {directory} exists and is not a passivebot result; refusing to replace it")
    result.save(directory, overwrite=True)


def parse_formats(text: str) -> list[str]:
    """Figure formats from ``"png,svg"``.

    Raises
    ------
    CliError
        On an empty list or an unsupported format.
    """
    from passivebot.plotting import FIGURE_FORMATS

    fmts = list(dict.fromkeys(part.strip().lower() for part in text.split(",") if part.strip()))
    if not fmts:
        raise CliError(f"--formats: need at least one of {', '.join(FIGURE_FORMATS)}, got {text!r}")
    bad = [f for f in fmts if f not in FIGURE_FORMATS]
    if bad:
        raise CliError([f"--formats: unsupported format {f!r}; choose from {', '.join(FIGURE_FORMATS)}" for f in bad])
    return fmts


def _check_out_dir(out: Path | None) -> None:
    if out is not None and out.exists() and not out.is_dir():
        raise CliError(f"--out: {out} exists and is not a directory")


def write_outputs(
    results: Mapping[str, Result], out: Path, *, single: bool, formats: Sequence[str] = ("png", "svg")
) -> list[Path]:
    """Write the results, figures and metrics files of a run or a comparison under ``out``.

    Layout: one result (``single``) goes to ``out/result/`` with all its figures in ``out``;
    a comparison puts each result in ``out/<controller>/`` and Figs. 10–12 of all of them in
    ``out``. Both write ``metrics.json`` (``{controller: metrics}``) and ``metrics.md``.
    Returns the paths written.
    """
    from passivebot.plotting import plot_comparison, plot_result

    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    with _progress() as bar:
        task = bar.add_task("writing results and figures", total=len(results) + 1)
        for name, res in results.items():
            target = out / "result" if single else out / name
            _save_result(res, target)
            written.append(target)
            if single:
                written += plot_result(res, out, formats)
            bar.advance(task)
        if not single:
            written += plot_comparison(results, out, formats)
        bar.advance(task)
    metrics = {name: res.metrics for name, res in results.items()}
    _write_text(out / "metrics.json", metrics_json(metrics) + "\n")
    _write_text(out / "metrics.md", metrics_markdown(metrics))
    return [*written, out / "metrics.json", out / "metrics.md"]


# --------------------------------------------------------------------------- commands

ScenarioArg = Annotated[
    str,
    typer.Argument(metavar="SCENARIO", help="A built-in scenario name (see `passivebot scenarios`) or a YAML file."),
]
DurationOpt = Annotated[
    float | None, typer.Option("--duration", metavar="SECONDS", help="Override the scenario's duration, s.", min=0.0)
]
FormatsOpt = Annotated[
    str, typer.Option("--formats", metavar="FMT,...", help="Figure formats, comma-separated: png, svg, pdf.")
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="KEY=VALUE",
        help="Override a scenario value, KEY=VALUE (YAML value), e.g. human.speed=0.4. Repeatable.",
    ),
]


@app.command()
@_handle_errors
def run(
    scenario: ScenarioArg,
    controller: Annotated[
        str | None,
        typer.Option("--controller", "-c", metavar="NAME", help="Controller name (default: the scenario's)."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", metavar="DIR", help="Directory for the result, figures and metrics.")
    ] = None,
    duration: DurationOpt = None,
    set_: SetOpt = None,
    formats: FormatsOpt = "png,svg",
    mcap: Annotated[
        Path | None, typer.Option("--mcap", metavar="FILE", help="Also write the run as an MCAP log (extra 'log').")
    ] = None,
    record_dir: Annotated[
        Path | None,
        typer.Option("--record-dir", metavar="DIR",
                     help="Record into files mapped from this existing directory, not memory (long runs)."),
    ] = None,
) -> None:
    """Simulate one scenario with one controller and print its metrics."""
    fmts = parse_formats(formats)
    if controller is not None:
        parse_controllers(controller)
    _check_out_dir(out)
    if record_dir is not None:
        from passivebot.record_store import RecordStore

        try:
            RecordStore(record_dir)
        except ValueError as exc:
            raise CliError(f"--record-dir: {str(exc).removeprefix('record_dir: ')}") from None
    scen = load_with_overrides(scenario, duration, set_)
    name = controller or scen.controller.name
    result = run_batch([(scen, name)], record_dir=record_dir)[0]
    stdout_console().print(metrics_table({name: result.metrics}, title=f"{scen.name} — {name}"))
    if out is not None:
        write_outputs({name: result}, out, single=True, formats=fmts)
        _note(f"wrote {out}")
    if mcap is not None:
        from passivebot.runtime.mcap_log import write_mcap

        _note(f"wrote {write_mcap(mcap, result)}")


@app.command()
@_handle_errors
def compare(
    scenario: ScenarioArg,
    controllers: Annotated[
        str | None,
        typer.Option("--controllers", metavar="A,B,...", help="Comma-separated controller names (default: all)."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", metavar="DIR", help="Directory for results, comparison figures, metrics.md/json."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print only {controller: metrics} as JSON on stdout.")
    ] = False,
    jobs: Annotated[
        int, typer.Option("--jobs", "-j", metavar="N", help="Simulations run in parallel (processes).")
    ] = 1,
    duration: DurationOpt = None,
    set_: SetOpt = None,
    formats: FormatsOpt = "png,svg",
) -> None:
    """Run a scenario with several controllers and compare their metrics."""
    fmts = parse_formats(formats)
    names = parse_controllers(controllers)
    _check_out_dir(out)
    scen = load_with_overrides(scenario, duration, set_)
    results = run_controllers(scen, names, jobs=jobs)
    metrics = {c: r.metrics for c, r in results.items()}
    if as_json:
        sys.stdout.write(metrics_json(metrics) + "\n")
    else:
        stdout_console().print(metrics_table(metrics, title=f"{scen.name}: controllers compared"))
    if out is not None:
        write_outputs(results, out, single=False, formats=fmts)
        _note(f"wrote {out}")


def _load_result_dir(path: Path) -> Result:
    from passivebot.result import load_result

    if not path.exists():
        raise CliError(f"{path}: no such result directory")
    if not path.is_dir():
        raise CliError(f"{path}: not a directory (expected a result directory written by run/compare)")
    if not (path / "COMPLETE").exists():
        # A run/compare output directory holds its results one level down: say which.
        inner = sorted(str(p) for p in path.iterdir() if (p / "COMPLETE").is_file())
        if inner:
            raise CliError(f"{path}: not a result directory itself; it holds the results {', '.join(inner)}")
    return load_result(path)


@app.command()
@_handle_errors
def plot(
    result_dir: Annotated[
        Path, typer.Argument(metavar="RESULT_DIR", help="A result directory (from run --out or compare --out).")
    ],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", metavar="DIR", help="Where to write (default: RESULT_DIR).")
    ] = None,
    formats: FormatsOpt = "png,svg",
) -> None:
    """Draw every figure of a saved result."""
    from passivebot.plotting import plot_result

    fmts = parse_formats(formats)
    result = _load_result_dir(result_dir)
    target = out or result_dir
    _check_out_dir(target)
    with _progress() as bar:
        bar.add_task("drawing figures", total=None)
        written = plot_result(result, target, fmts)
    for p in written:
        _note(f"wrote {p}")


@app.command()
@_handle_errors
def animate(
    source: Annotated[
        str,
        typer.Argument(
            metavar="RESULT_DIR|SCENARIO", help="A result directory, or a scenario (name or YAML) to simulate."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", metavar="FILE", help="Output file, .mp4 or .gif.")],
    controller: Annotated[
        str | None, typer.Option("--controller", "-c", metavar="NAME", help="Controller when simulating a scenario.")
    ] = None,
    frames: Annotated[int, typer.Option("--frames", metavar="N", help="Number of frames.", min=1)] = 120,
    fps: Annotated[float, typer.Option("--fps", metavar="FPS", help="Frames per second.", min=0.1)] = 20.0,
    duration: DurationOpt = None,
    set_: SetOpt = None,
) -> None:
    """Animate a saved result, or simulate a scenario and animate it."""
    import warnings

    from passivebot.plotting import ANIMATION_SUFFIXES
    from passivebot.plotting import animate as write_animation

    if out.suffix.lower() not in ANIMATION_SUFFIXES:
        raise CliError(f"--out: suffix must be one of {', '.join(ANIMATION_SUFFIXES)}, got {out.suffix or '(none)'!r}")
    path = Path(source)
    if path.is_dir():
        if controller is not None or duration is not None or set_:
            raise CliError("--controller, --duration and --set apply to a scenario, not to a saved result")
        result = _load_result_dir(path)
    else:
        if controller is not None:
            parse_controllers(controller)
        scen = load_with_overrides(source, duration, set_)
        name = controller or scen.controller.name
        result = run_controllers(scen, [name])[name]
    with _progress() as bar:
        bar.add_task(f"rendering {frames} frames", total=None)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            written = write_animation(result, out, frames=frames, fps=fps)
    for w in caught:
        _note(f"warning: {w.message}")
    _note(f"wrote {written}")


@app.command()
@_handle_errors
def validate(
    file: Annotated[str, typer.Argument(metavar="FILE", help="A scenario YAML file (or a built-in name).")],
) -> None:
    """Check a scenario file: print OK, or every problem (exit status 2)."""
    load_with_overrides(file)
    sys.stdout.write("OK\n")


@app.command()
@_handle_errors
def scenarios() -> None:
    """List the built-in scenarios with a one-line description."""
    from passivebot.scenario import builtin_scenarios, load_scenario

    names = builtin_scenarios()
    width = max((len(n) for n in names), default=0)
    for n in names:
        desc = load_scenario(n).description.strip().splitlines()
        sys.stdout.write(f"{n:<{width}}  {desc[0] if desc else ''}\n")


@app.command()
@_handle_errors
def show(
    name: Annotated[str, typer.Argument(metavar="NAME", help="A built-in scenario name (or a YAML file).")],
) -> None:
    """Print a scenario as YAML: a starting point for one's own."""
    from passivebot.scenario import scenario_to_yaml

    sys.stdout.write(scenario_to_yaml(load_with_overrides(name)))


#: Modules that add commands to the app with ``register(app)``: the parts with optional
#: dependencies (runtime, sweeps, benchmarks). A module whose extra is missing is skipped.
COMMAND_MODULES: tuple[str, ...] = ("passivebot.runtime.cli", "passivebot.sweep_cli")


def _register_optional_commands() -> None:
    import importlib

    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        module.register(app)


_register_optional_commands()


def main() -> None:
    """Entry point of the ``passivebot`` console script."""
    app(prog_name="passivebot")
