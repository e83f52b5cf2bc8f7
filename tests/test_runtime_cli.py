"""``passivebot runtime``: registered through the CLI hook, exit 2 on bad specs, JSON like compare's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

pytest.importorskip("zenoh")

from passivebot.cli import app
from passivebot.result import load_result
from passivebot.runtime.transport import free_port

runner = CliRunner()
FAST = ["--set", "dt=0.01", "--set", "control_period=0.02", "--set", "record_rate=25", "--duration", "1"]


@pytest.mark.parametrize(
    ("spec", "line"),
    [
        ("loss:2", "error: --fault 'loss:2': loss rate must be a number in [0, 1] (or 0%..100%)"),
        ("kill:1", "error: --fault 'kill:1': expected kill:ROBOT@TIME, e.g. kill:1@5"),
        ("kill:7@1", "error: --fault 'kill:7@1': robot 7 does not exist (the scenario has robots 0..1)"),
        ("boom:1", "error: --fault 'boom:1': unknown fault 'boom'; known: loss, delay, jitter, kill, restart, nan"),
    ],
)
def test_bad_fault_spec_exits_2_with_one_line(spec: str, line: str) -> None:
    res = runner.invoke(app, ["runtime", "paper", "--fault", "loss:0.1", "--fault", spec])
    assert res.exit_code == 2
    assert res.stderr.splitlines() == [line]
    assert res.stdout == ""


def test_bad_mode_and_controller_exit_2() -> None:
    res = runner.invoke(app, ["runtime", "paper", "--mode", "fast"])
    assert res.exit_code == 2 and res.stderr.splitlines() == [
        "error: --mode: must be one of lockstep, free, got 'fast'"
    ]
    res = runner.invoke(app, ["runtime", "paper", "--controller", "nope"])
    assert res.exit_code == 2 and res.stderr.splitlines()[0].startswith("error: unknown controller 'nope'")


def test_json_has_compares_keys_and_values_plus_runtime_ones(tmp_path: Path) -> None:
    sup, plant = free_port(), free_port()
    ports = f"{sup},{plant}"
    res = runner.invoke(
        app, ["runtime", "paper", "--json", "--out", str(tmp_path / "o"), "--ports", ports, "--deadline", "10", *FAST]
    )
    assert res.exit_code == 0, res.stderr
    got = json.loads(res.stdout)
    ref = json.loads(runner.invoke(app, ["compare", "paper", "--json", "--controllers", "distributed", *FAST]).stdout)
    assert set(got) == set(ref) == {"distributed"}
    extra = set(got["distributed"]) - set(ref["distributed"])
    assert all(k.startswith("runtime_") for k in extra) and "runtime_deadline_misses" in extra
    # Lockstep: the same run, so the same numbers (to rounding: compare runs the compiled loop,
    # the runtime the Python one; tests/test_sim_fast.py bounds the difference).
    for key, value in ref["distributed"].items():
        other = got["distributed"][key]
        if isinstance(value, float) and isinstance(other, float):
            assert other == pytest.approx(value, rel=1e-9, abs=1e-12), key
        else:
            assert other == value, key
    assert got["distributed"]["runtime_mode"] == "lockstep" and got["distributed"]["runtime_robot_deaths"] == 0
    out = tmp_path / "o"
    assert json.loads((out / "metrics.json").read_text()) == got
    assert load_result(out / "result").controller == "distributed"
    doc = json.loads((out / "runtime.json").read_text())
    assert doc["stats"]["mode"] == "lockstep" and len(doc["pids"]) == 3
    assert (out / "processes" / "plant.log").is_file()
    cfg = json.loads((out / "processes" / "config.json").read_text())
    assert (cfg["supervisor_endpoint"], cfg["plant_endpoint"]) == (f"tcp/127.0.0.1:{sup}", f"tcp/127.0.0.1:{plant}")


@pytest.mark.parametrize("ports", ["7000", "7000,7000", "7000,x", "0,7001", "7000,70000"])
def test_bad_ports_exit_2(ports: str) -> None:
    res = runner.invoke(app, ["runtime", "paper", "--ports", ports])
    assert res.exit_code == 2
    assert res.stderr.splitlines() == [
        f"error: --ports: expected two different ports SUP,PLANT in 1..65535, got {ports!r}"
    ]


def test_the_runtime_command_is_listed_in_help() -> None:
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0 and "runtime" in res.stdout
    res = runner.invoke(app, ["runtime", "--help"])
    assert "--fault" in res.stdout and "--mcap" in res.stdout
