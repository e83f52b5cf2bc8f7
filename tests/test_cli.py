"""The ``passivebot`` command line: exit codes, exact error lines, clean stdout, round trips.

Runs that simulate use a copy of a built-in scenario cut to a short duration (written to
``tmp_path``), so the whole file stays fast.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from passivebot import cli
from passivebot.cli import CliError, app, metrics_json, metrics_markdown, parse_controllers
from passivebot.control import CONTROLLERS
from passivebot.result import ResultError, load_result
from passivebot.scenario import ScenarioError, builtin_scenarios, load_scenario, scenario_to_yaml

runner = CliRunner()
VALID = ", ".join(sorted(CONTROLLERS))
COMMANDS = ["run", "compare", "plot", "animate", "validate", "scenarios", "show"]


def invoke(*args: str, **kw: Any) -> Any:
    return runner.invoke(app, list(args), **kw)


def err_lines(res: Any) -> list[str]:
    return res.stderr.splitlines()


@pytest.fixture(scope="module")
def short_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper scenario, 0.4 s long, as a YAML file."""
    data = yaml.safe_load(scenario_to_yaml(load_scenario("paper")))
    data["duration"] = 0.4
    data["name"] = "paper-short"
    path = tmp_path_factory.mktemp("scen") / "short.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- help and listing


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_every_command_has_help(command: str | None) -> None:
    res = invoke(*([command] if command else []), "--help")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("Usage: ")
    if command is None:
        assert all(c in res.stdout for c in COMMANDS)


def test_scenarios_lists_every_builtin_with_its_description() -> None:
    res = invoke("scenarios")
    assert res.exit_code == 0
    lines = res.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == builtin_scenarios()
    for ln in lines:
        name = ln.split()[0]
        assert ln[len(name) :].strip() == load_scenario(name).description.splitlines()[0]


def test_show_prints_yaml_that_loads_back_as_the_same_scenario(tmp_path: Path) -> None:
    res = invoke("show", "paper")
    assert res.exit_code == 0 and res.stderr == ""
    f = tmp_path / "mine.yaml"
    f.write_text(res.stdout, encoding="utf-8")
    assert load_scenario(f) == load_scenario("paper")


# --------------------------------------------------------------------------- validate


def test_validate_good_file(tmp_path: Path) -> None:
    f = tmp_path / "good.yaml"
    f.write_text(scenario_to_yaml(load_scenario("paper-inline")), encoding="utf-8")
    res = invoke("validate", str(f))
    assert (res.exit_code, res.stdout, res.stderr) == (0, "OK\n", "")


def test_validate_bad_file_prints_every_problem_and_exits_2(tmp_path: Path) -> None:
    data = yaml.safe_load(scenario_to_yaml(load_scenario("paper")))
    data["robots"][1]["mass"] = -3
    data["colour"] = "red"
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(data), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert len(info.value.problems) >= 2
    res = invoke("validate", str(f))
    assert res.exit_code == 2
    assert res.stdout == ""
    assert err_lines(res) == [f"error: {p}" for p in info.value.problems]
    assert any(ln.startswith("error: robots[1].mass: ") for ln in err_lines(res))
    assert "Traceback" not in res.output


# --------------------------------------------------------------------------- bad input


def test_unknown_scenario_is_one_clear_line() -> None:
    res = invoke("run", "nosuch")
    assert res.exit_code == 2
    assert err_lines(res) == [
        f"error: 'nosuch': no such file and no such built-in scenario (built-ins: {', '.join(builtin_scenarios())})"
    ]


def test_unknown_controller_lists_the_valid_ones() -> None:
    res = invoke("compare", "paper", "--controllers", "free,foo,bar", "--json")
    assert res.exit_code == 2
    assert res.stdout == ""
    assert err_lines(res) == [
        f"error: unknown controller 'foo'; valid: {VALID}",
        f"error: unknown controller 'bar'; valid: {VALID}",
    ]
    res = invoke("run", "paper", "--controller", "nope")
    assert (res.exit_code, err_lines(res)) == (2, [f"error: unknown controller 'nope'; valid: {VALID}"])


def test_missing_result_dir(tmp_path: Path) -> None:
    missing = tmp_path / "nothing"
    res = invoke("plot", str(missing))
    assert (res.exit_code, err_lines(res)) == (2, [f"error: {missing}: no such result directory"])


def test_corrupt_result_dir(tmp_path: Path) -> None:
    d = tmp_path / "broken"
    d.mkdir()
    (d / "arrays.npz").write_bytes(b"not a zip")
    with pytest.raises(ResultError) as info:
        load_result(d)
    res = invoke("plot", str(d))
    assert (res.exit_code, err_lines(res)) == (2, [f"error: {info.value}"])


def test_bad_animation_suffix_fails_before_simulating(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(cli, "run_controllers", lambda *a, **k: pytest.fail("simulated despite a bad suffix"))
    res = invoke("animate", "paper", "--out", str(tmp_path / "x.avi"))
    assert (res.exit_code, err_lines(res)) == (2, ["error: --out: suffix must be one of .mp4, .gif, got '.avi'"])


def test_bad_formats() -> None:
    res = invoke("run", "paper", "--formats", "png,jpg,bmp")
    assert res.exit_code == 2
    assert err_lines(res) == [
        "error: --formats: unsupported format 'jpg'; choose from png, svg, pdf",
        "error: --formats: unsupported format 'bmp'; choose from png, svg, pdf",
    ]


def test_bad_set_override() -> None:
    res = invoke("run", "paper", "--set", "duration")
    assert (res.exit_code, err_lines(res)) == (2, ["error: --set: expected KEY=VALUE, got 'duration'"])
    res = invoke("validate", "paper")  # a built-in name validates too
    assert res.stdout == "OK\n"


def test_set_override_is_validated_by_the_schema() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper").with_overrides({"human.speed": -1})
    res = invoke("run", "paper", "--set", "human.speed=-1")
    assert (res.exit_code, err_lines(res)) == (2, [f"error: {p}" for p in info.value.problems])


def test_internal_error_is_one_line_and_exit_1(monkeypatch: pytest.MonkeyPatch) -> None:
    import passivebot.scenario as scenario_mod

    def boom(_: Any) -> str:
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(scenario_mod, "scenario_to_yaml", boom)
    res = invoke("show", "paper", env={"PASSIVEBOT_DEBUG": None})
    assert res.exit_code == 1
    assert err_lines(res) == [
        "error: internal error: RuntimeError: boom; second line "
        "(run with --debug or PASSIVEBOT_DEBUG=1 for the traceback)"
    ]
    # --debug and the environment variable let the exception (and its traceback) through.
    res = invoke("--debug", "show", "paper")
    assert res.exit_code == 1 and isinstance(res.exception, RuntimeError)
    res = invoke("show", "paper", env={"PASSIVEBOT_DEBUG": "1"})
    assert res.exit_code == 1 and isinstance(res.exception, RuntimeError)


# --------------------------------------------------------------------------- helpers


def test_parse_controllers_defaults_to_all_and_drops_duplicates() -> None:
    assert parse_controllers(None) == list(CONTROLLERS)
    assert parse_controllers(None)[:3] == ["free", "nondistributed", "distributed"]
    assert parse_controllers(" distributed , free,distributed,") == ["distributed", "free"]
    with pytest.raises(CliError) as info:
        parse_controllers("x")
    assert info.value.problems == [f"unknown controller 'x'; valid: {VALID}"]


def test_metrics_markdown_and_json() -> None:
    metrics = {"a": {"rms": 0.012345, "completed": True, "t": None}, "b": {"rms": math.nan, "completed": False}}
    assert metrics_markdown(metrics) == (
        "| metric | a | b |\n| --- | ---: | ---: |\n| rms | 0.01235 | — |\n| completed | yes | no |\n| t | — | — |\n"
    )
    assert json.loads(metrics_json(metrics)) == {
        "a": {"rms": 0.012345, "completed": True, "t": None},
        "b": {"rms": None, "completed": False},
    }


# --------------------------------------------------------------------------- real runs (short)


def test_compare_json_prints_only_json_keyed_by_controller(short_yaml: Path, tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    res = invoke("compare", str(short_yaml), "--controllers", "nondistributed,distributed", "--json", "--out", str(out))
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)  # stdout holds the JSON and nothing else
    assert list(data) == ["nondistributed", "distributed"]
    for m in data.values():
        assert m["duration_s"] == pytest.approx(0.4, abs=0.02)
        assert {"rms_orientation_error_deg", "human_work_J", "infeasible_fraction"} <= set(m)
    assert json.loads((out / "metrics.json").read_text()) == data
    md = (out / "metrics.md").read_text().splitlines()
    assert md[0] == "| metric | nondistributed | distributed |"
    for name in ("fig10_paths", "fig11_orientation", "fig12_orientation_error"):
        assert (out / f"{name}.png").stat().st_size > 0 and (out / f"{name}.svg").exists()
    for c in data:
        assert load_result(out / c).metrics == pytest.approx(data[c], nan_ok=True)
    # The comparison directory is not a result itself; the error names the ones inside.
    res = invoke("plot", str(out))
    assert (res.exit_code, err_lines(res)) == (
        2,
        [
            f"error: {out}: not a result directory itself; it holds the results {out / 'distributed'}, "
            f"{out / 'nondistributed'}"
        ],
    )


def test_run_then_plot_then_animate(short_yaml: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = invoke("run", str(short_yaml), "--controller", "distributed", "--out", str(out), "--formats", "png")
    assert res.exit_code == 0, res.output
    assert "rms_orientation_error_deg" in res.stdout
    result = load_result(out / "result")
    assert result.controller == "distributed"
    assert (out / "feasible_polygons.png").exists() and (out / "brake_torques.png").exists()
    assert not (out / "forces.svg").exists()
    assert json.loads((out / "metrics.json").read_text()) == {"distributed": pytest.approx(result.metrics)}
    # Re-running into the same directory replaces the result.
    res = invoke("run", str(short_yaml), "--controller", "free", "--out", str(out), "--formats", "png")
    assert res.exit_code == 0, res.output
    assert load_result(out / "result").controller == "free"

    figs = tmp_path / "figs"
    res = invoke("plot", str(out / "result"), "--out", str(figs), "--formats", "svg")
    assert res.exit_code == 0, res.output
    assert {p.name for p in figs.iterdir()} == {
        f"{n}.svg"
        for n in (
            "fig10_paths",
            "fig11_orientation",
            "fig12_orientation_error",
            "forces",
            "brake_torques",
            "feasible_polygons",
        )
    }

    gif = tmp_path / "anim.gif"
    res = invoke("animate", str(out / "result"), "--out", str(gif), "--frames", "5", "--fps", "10")
    assert res.exit_code == 0, res.output
    assert iio.imread(gif, index=None).shape[0] == 5


def test_run_refuses_to_replace_a_directory_that_is_not_a_result(short_yaml: Path, tmp_path: Path) -> None:
    precious = tmp_path / "out" / "result"
    precious.mkdir(parents=True)
    (precious / "notes.txt").write_text("mine")
    res = invoke("run", str(short_yaml), "--out", str(tmp_path / "out"))
    assert res.exit_code == 2
    assert err_lines(res) == [f"error: --out: {precious} exists and is not a passivebot result; refusing to replace it"]
    assert (precious / "notes.txt").read_text() == "mine"


def test_importing_the_cli_is_light() -> None:
    import subprocess
    import sys

    code = "import sys, passivebot.cli; print(sorted(m for m in ('matplotlib', 'passivebot.sim') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_parallel_runs_equal_sequential_runs(short_yaml: Path) -> None:
    from passivebot.cli import run_batch

    scen = load_scenario(short_yaml).with_overrides({"duration": 0.2})
    runs = [(scen, "distributed"), (scen, "nondistributed")]
    seq = run_batch(runs, jobs=1, show_progress=False)
    par = run_batch(runs, jobs=2, show_progress=False)
    for a, b in zip(seq, par, strict=True):
        assert a.controller == b.controller
        for name, arr in a.arrays().items():
            np.testing.assert_array_equal(arr, b.arrays()[name], err_msg=name)
    assert [r.controller for r in par] == ["distributed", "nondistributed"]


def test_demo_writes_both_arrangements_the_atlas_and_the_animation(tmp_path: Path) -> None:
    from passivebot.demo import SCENARIOS, main

    out = tmp_path / "results"
    argv = ["--out", str(out), "--duration", "0.2", "--controllers", "nondistributed,distributed"]
    assert main([*argv, "--jobs", "1", "--frames", "3", "--formats", "png"]) == 0
    text = (out / "metrics.md").read_text()
    assert [ln for ln in text.splitlines() if ln.startswith("## ")] == [f"## {s}" for s in SCENARIOS]
    assert text.count("| metric | nondistributed | distributed |") == 2
    for s in SCENARIOS:
        assert set(json.loads((out / s / "metrics.json").read_text())) == {"nondistributed", "distributed"}
        assert (out / s / "fig12_orientation_error.png").exists()
        assert load_result(out / s / "distributed").controller == "distributed"
    assert (out / "polygon_atlas.png").exists() and not (out / "polygon_atlas.svg").exists()
    video = (
        out / "paper" / "animation.mp4"
        if (out / "paper" / "animation.mp4").exists()
        else out / "paper" / "animation.gif"
    )
    assert iio.imread(video, index=None).shape[0] == 3
    assert main(["--out", str(out), "--controllers", "bogus"]) == 2


class _RecordingBar:
    """Stands in for the rich progress bar: records every update per task."""

    def __init__(self) -> None:
        self.updates: dict[int, list[float]] = {}

    def add_task(self, description: str, total: float | None = None) -> int:
        self.updates[len(self.updates)] = []
        return len(self.updates) - 1

    def update(self, task: int, completed: float) -> None:
        self.updates[task].append(completed)


@pytest.mark.parametrize("jobs", [1, 2])
def test_progress_is_reported_during_each_run(short_yaml: Path, monkeypatch: pytest.MonkeyPatch, jobs: int) -> None:
    from contextlib import contextmanager

    from passivebot.cli import run_batch

    bar = _RecordingBar()

    @contextmanager
    def fake_progress(enabled: bool = True) -> Any:
        yield bar

    monkeypatch.setattr(cli, "_progress", fake_progress)
    scen = load_scenario(short_yaml).with_overrides({"duration": 0.2})
    run_batch([(scen, "free"), (scen, "distributed")], jobs=jobs)
    for fractions in bar.updates.values():
        assert fractions[-1] == 1.0
        assert len({f for f in fractions if 0.0 < f < 1.0}) >= 3  # intermediate progress, not just the end
        assert fractions == sorted(fractions)
