"""The ``passivebot sweep`` and ``passivebot bench`` commands (registered by :mod:`passivebot.cli`).

``sweep`` runs :mod:`passivebot.sweep` with a progress bar and an ETA on stderr and prints a
one-line summary; ``bench`` runs the benchmark suite of the source tree's ``bench/`` directory
(the same figures as ``python -m bench``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register"]


def _bench_module() -> Any:
    """The ``bench`` package: importable, or next to ``src/`` in a source checkout."""
    import importlib

    try:
        return importlib.import_module("bench.__main__")
    except ModuleNotFoundError:
        root = Path(__file__).resolve().parents[2]
        if not (root / "bench" / "__main__.py").is_file():
            from passivebot.cli import CliError

            raise CliError(
                "the benchmark suite lives in the source tree's bench/ directory; run from a checkout"
            ) from None
        sys.path.insert(0, str(root))
        return importlib.import_module("bench.__main__")


def register(app: typer.Typer) -> None:
    """Add ``sweep`` and ``bench`` to the ``passivebot`` app."""
    from passivebot.cli import CliError, _handle_errors, _note, parse_controllers

    @app.command()
    @_handle_errors
    def sweep(
        scenario: Annotated[str, typer.Argument(metavar="SCENARIO", help="Built-in name or YAML file.")],
        param: Annotated[
            list[str] | None,
            typer.Option(
                "--param",
                "-p",
                metavar="KEY=SPEC",
                help="Swept field: a:b:n, v1,v2,..., or uniform(a,b) / loguniform(a,b) / normal(m,s) / choice(...).",
            ),
        ] = None,
        controllers: Annotated[
            str | None,
            typer.Option("--controllers", "-c", metavar="A,B", help="Controllers (default: the scenario's)."),
        ] = None,
        seeds: Annotated[int, typer.Option("--seeds", min=1, help="Seeds per case (scenario seed + 0..N-1).")] = 1,
        samples: Annotated[
            int | None, typer.Option("--samples", min=1, help="Random draws per grid point (random specs).")
        ] = None,
        sample_seed: Annotated[int, typer.Option("--sample-seed", help="Seed of the random draws.")] = 0,
        out: Annotated[Path, typer.Option("--out", "-o", metavar="DIR", help="Output directory.")] = Path("sweep"),
        workers: Annotated[
            int | None, typer.Option("--workers", "-j", min=0, help="Local processes (default: CPU count; 0: inline).")
        ] = None,
        dask: Annotated[
            str | None, typer.Option("--dask", metavar="ADDRESS", help="Run on this Dask scheduler.")
        ] = None,
        retry_failed: Annotated[bool, typer.Option("--retry-failed", help="Re-run cases that failed before.")] = False,
    ) -> None:
        """Grid / Monte-Carlo sweep: one metrics row per case (metrics.csv, metrics.parquet), resumable."""
        from passivebot.scenario import load_scenario
        from passivebot.sweep import build_cases, parse_param, run_sweep

        try:
            specs = [parse_param(p) for p in param or ()]
        except ValueError as e:
            raise CliError(str(e)) from None
        base = load_scenario(scenario)
        names = parse_controllers(controllers) if controllers else [base.controller.name]
        data = base.model_dump(mode="json")
        try:
            cases = build_cases(data, specs, names, seeds=seeds, samples=samples, sample_seed=sample_seed)
        except ValueError as e:
            raise CliError(str(e)) from None
        if cases:  # a misspelt key fails here, once, instead of in every case
            base.with_overrides(dict(cases[0].overrides))
        _note(f"sweep: {len(cases)} cases -> {out}")
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

        with Progress(
            "sweep",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            "ETA",
            TimeRemainingColumn(),
            console=Console(file=sys.stderr, stderr=True),
            transient=False,
        ) as bar:
            task = bar.add_task("sweep", total=len(cases))

            def report(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            summary = run_sweep(data, cases, out, workers=workers, dask_address=dask, retry_failed=retry_failed,
                                progress=report)
        files = ", ".join(str(f) for f in summary.files)
        print(f"{summary.total} cases: {summary.ran} run, {summary.skipped} already done, "
              f"{summary.failed} failed; wrote {files}")

    @app.command()
    @_handle_errors
    def bench(
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
        tiny: Annotated[bool, typer.Option("--tiny", help="Tiny sizes (a smoke run, figures not meaningful).")] = False,
    ) -> None:
        """Run the benchmark suite: every figure against its target, machine and versions."""
        mod = _bench_module()
        report = mod.collect(tiny=tiny)
        if as_json:
            print(json.dumps(report["figures"]))
        else:
            print(mod.format_report(report))
