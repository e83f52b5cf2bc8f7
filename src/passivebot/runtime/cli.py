"""``passivebot runtime``: run a scenario with one process per robot (registered by the CLI hook).

Output discipline is that of :mod:`passivebot.cli`: the metrics table (or ``--json``) on stdout,
supervisor events and notes on stderr; a bad ``--fault`` spec, scenario or controller exits
with status 2 and one ``error:`` line.
"""

# No ``from __future__ import annotations``: typer reads these annotations at registration.

import json
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["register", "runtime_command"]


def runtime_command(
    scenario: Annotated[str, typer.Argument(metavar="SCENARIO", help="A built-in scenario name or a YAML file.")],
    controller: Annotated[
        str | None,
        typer.Option("--controller", "-c", metavar="NAME", help="Controller name (default: the scenario's)."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", metavar="DIR", help="Write result/, metrics.json, runtime.json and the node logs here."
        ),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print only {controller: metrics} as JSON (compare's keys + runtime_*).")
    ] = False,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            "--fault",
            metavar="SPEC",
            help="Inject a fault: loss:0.2, delay:5ms, jitter:2ms, kill:R@T, restart:R@T, nan:R@T. Repeatable.",
        ),
    ] = None,
    mode: Annotated[
        str, typer.Option("--mode", metavar="MODE", help="lockstep (default; equals 'run') or free (wall clock).")
    ] = "lockstep",
    mcap: Annotated[
        Path | None, typer.Option("--mcap", metavar="FILE", help="The plant also writes an MCAP log (extra 'log').")
    ] = None,
    deadline: Annotated[
        float, typer.Option("--deadline", metavar="S", help="Lockstep: longest wait for one step's commands, s.")
    ] = 1.0,
    ports: Annotated[
        str | None,
        typer.Option("--ports", metavar="SUP,PLANT", help="TCP ports on 127.0.0.1 (default: free ones)."),
    ] = None,
    duration: Annotated[
        float | None,
        typer.Option("--duration", metavar="SECONDS", help="Override the scenario's duration, s.", min=0.0),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", metavar="KEY=VALUE", help="Override a scenario value (YAML value). Repeatable."),
    ] = None,
) -> None:
    """Run a scenario with each robot's controller in its own process (Zenoh on 127.0.0.1)."""
    from passivebot import cli as core
    from passivebot.runtime.config import MODES, Mode
    from passivebot.runtime.faults import FaultSpecError, parse_faults

    specs = list(fault or [])
    try:
        plan = parse_faults(specs)
    except FaultSpecError as exc:
        raise core.CliError(str(exc)) from None
    if mode not in MODES:
        raise core.CliError(f"--mode: must be one of {', '.join(MODES)}, got {mode!r}")
    if controller is not None:
        core.parse_controllers(controller)
    if out is not None and out.exists() and not out.is_dir():
        raise core.CliError(f"--out: {out} exists and is not a directory")
    port_pair = _parse_ports(ports, core.CliError)
    scen = core.load_with_overrides(scenario, duration, set_)
    try:
        plan.check_robots(len(scen.robots))
    except FaultSpecError as exc:
        raise core.CliError(str(exc)) from None
    try:  # checked here for a clear message
        import msgpack  # noqa: F401
        import zenoh  # noqa: F401
    except ImportError:
        raise core.CliError("runtime: needs eclipse-zenoh and msgpack (pip install 'passivebot[runtime]')") from None

    from passivebot.runtime.supervisor import SupervisorEvent, run_runtime, runtime_metrics

    def report(e: SupervisorEvent) -> None:
        if e.kind in ("died", "killed", "restarted"):
            sys.stderr.write(f"runtime: {e.process} {e.kind} (pid {e.pid}) {e.detail}\n")

    def interrupt(*_: Any) -> None:
        raise KeyboardInterrupt  # SIGTERM ends the nodes as Ctrl-C does

    name = controller or scen.controller.name
    mode_: Mode = "free" if mode == "free" else "lockstep"
    workdir = None if out is None else out / "processes"
    previous = (
        signal.signal(signal.SIGTERM, interrupt) if threading.current_thread() is threading.main_thread() else None
    )
    try:
        run = run_runtime(
            scen,
            name,
            mode=mode_,
            faults=specs,
            workdir=workdir,
            mcap=mcap,
            deadline=deadline,
            on_event=report,
            ports=port_pair,
        )
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    metrics = {name: runtime_metrics(run)}
    if as_json:
        sys.stdout.write(core.metrics_json(metrics) + "\n")
    else:
        core.stdout_console().print(core.metrics_table(metrics, title=f"{scen.name} — {name} (runtime, {mode})"))
    if out is not None:
        run.result.save(out / "result", overwrite=(out / "result" / "COMPLETE").exists())
        (out / "metrics.json").write_text(core.metrics_json(metrics) + "\n", encoding="utf-8")
        report_doc: dict[str, Any] = {
            "stats": run.stats,
            "events": [e.__dict__ for e in run.events],
            "pids": run.pids,
            "statuses": {str(pid): {**st.__dict__} for pid, st in run.statuses.items()},
        }
        (out / "runtime.json").write_text(json.dumps(report_doc, indent=1, default=list), encoding="utf-8")
        sys.stderr.write(f"wrote {out}\n")
    if mcap is not None:
        sys.stderr.write(f"wrote {mcap}\n")


def _parse_ports(text: str | None, error: type[Exception]) -> tuple[int, int] | None:
    if text is None:
        return None
    parts = text.split(",")
    try:
        pair = tuple(int(p) for p in parts)
    except ValueError:
        pair = ()
    if len(pair) != 2 or not all(0 < p < 65536 for p in pair) or pair[0] == pair[1]:
        raise error(f"--ports: expected two different ports SUP,PLANT in 1..65535, got {text!r}")
    return pair[0], pair[1]


def register(app: typer.Typer) -> None:
    """Add the ``runtime`` command to the ``passivebot`` app (called by the CLI's hook)."""
    from passivebot.cli import _handle_errors

    app.command("runtime")(_handle_errors(runtime_command))
