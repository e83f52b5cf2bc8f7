"""Sweeps: spec parsing, case building, resumable atomic rows, CSV/Parquet, local pool and Dask."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from passivebot.cli import app
from passivebot.scenario import load_scenario
from passivebot.sim import simulate
from passivebot.sweep import (
    Case,
    ParamSpec,
    build_cases,
    case_id,
    has_parquet,
    parse_param,
    read_rows,
    run_case,
    run_sweep,
    write_table,
)

DUR = 0.05  # s: 50 plant steps per case keeps every sweep here well under a second


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    return load_scenario("paper").with_overrides({"duration": DUR}).model_dump(mode="json")


# ------------------------------------------------------------------ parsing
def test_range_spec_is_linspace_with_both_ends() -> None:
    p = parse_param("human.speed=0.2:0.5:7")
    assert p.key == "human.speed" and not p.is_random
    assert p.values == pytest.approx(tuple(np.linspace(0.2, 0.5, 7)), abs=1e-15)
    assert p.values[0] == 0.2 and p.values[-1] == 0.5 and p.values[1] == 0.25


def test_single_point_range_and_list_values_keep_their_types() -> None:
    assert parse_param("x=3:9:1").values == (3.0,)
    assert parse_param("robots[*].mass=10,15.5,true,abc").values == (10, 15.5, True, "abc")


@pytest.mark.parametrize(
    ("text", "random"),
    [
        ("a=uniform(0.2,0.5)", ("uniform", (0.2, 0.5))),
        ("a=loguniform(1, 100)", ("loguniform", (1.0, 100.0))),
        ("a=normal(0,2)", ("normal", (0.0, 2.0))),
        ("a=choice(1,x)", ("choice", (1, "x"))),
    ],
)
def test_random_specs(text: str, random: tuple[str, tuple[Any, ...]]) -> None:
    p = parse_param(text)
    assert p.is_random and p.random == random and p.values == ()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("human.speed", "param: expected KEY=SPEC, got 'human.speed'"),
        ("a=", "param 'a': empty spec"),
        ("a=1:2:0", "param 'a': start:stop:count needs an integer count >= 1, got '0'"),
        ("a=1:2:2.5", "param 'a': start:stop:count needs an integer count >= 1, got '2.5'"),
        ("a=x:2:3", "param 'a': expected a finite number, got 'x'"),
        ("a=uniform(1)", "param 'a': uniform(a,b) takes 2 numbers, got 'uniform(1)'"),
        ("a=uniform(2,1)", "param 'a': uniform(a,b) needs a < b, got 'uniform(2,1)'"),
        ("a=loguniform(0,1)", "param 'a': loguniform(a,b) needs a > 0, got 'loguniform(0,1)'"),
        ("a=normal(0,-1)", "param 'a': normal(mean,std) needs std >= 0, got 'normal(0,-1)'"),
        ("a=1,,2", "param 'a': empty value in the list '1,,2'"),
    ],
)
def test_bad_specs_name_the_parameter(text: str, message: str) -> None:
    with pytest.raises(ValueError) as exc:
        parse_param(text)
    assert str(exc.value) == message


def test_paramspec_needs_exactly_one_kind() -> None:
    with pytest.raises(ValueError, match="give either grid values or a random spec"):
        ParamSpec("a")
    with pytest.raises(ValueError, match="give either grid values or a random spec"):
        ParamSpec("a", values=(1,), random=("uniform", (0.0, 1.0)))


def test_draws_follow_their_distribution() -> None:
    rng = np.random.default_rng(0)
    u = np.array(parse_param("a=uniform(2,3)").draw(rng, 20000))
    assert u.min() >= 2 and u.max() < 3 and abs(u.mean() - 2.5) < 0.01
    lg = np.log10(parse_param("a=loguniform(1,100)").draw(rng, 20000))
    assert abs(lg.mean() - 1.0) < 0.02  # uniform in log10 on [0, 2]
    c = parse_param("a=choice(1,2)").draw(rng, 1000)
    assert set(c) == {1, 2}


# ------------------------------------------------------------------ cases
def test_case_count_is_grid_times_samples_times_controllers_times_seeds(data: dict[str, Any]) -> None:
    params = [parse_param("human.speed=0.2:0.5:3"), parse_param("robots[*].mass=10,15"),
              parse_param("human.gain=uniform(100,200)")]
    cases = build_cases(data, params, ["distributed", "capacity"], seeds=2, samples=4)
    assert len(cases) == 3 * 2 * 4 * 2 * 2
    assert [c.index for c in cases] == list(range(len(cases)))
    assert len({c.case_id for c in cases}) == len(cases)
    assert {c.seed for c in cases} == {data["seed"], data["seed"] + 1}
    # Every grid point gets the same random draws.
    gains = {}
    for c in cases:
        ov = dict(c.overrides)
        gains.setdefault((ov["human.speed"], ov["robots[*].mass"]), set()).add(ov["human.gain"])
    assert len(set(map(frozenset, gains.values()))) == 1 and len(next(iter(gains.values()))) == 4


def test_case_ids_are_stable_and_depend_on_everything(data: dict[str, Any]) -> None:
    a = build_cases(data, [parse_param("human.speed=uniform(0.2,0.5)")], ["distributed"], samples=3, sample_seed=7)
    b = build_cases(data, [parse_param("human.speed=uniform(0.2,0.5)")], ["distributed"], samples=3, sample_seed=7)
    assert [c.case_id for c in a] == [c.case_id for c in b]
    ov = (("human.speed", 0.3),)
    base = case_id(data, "distributed", 0, ov)
    assert base != case_id(data, "capacity", 0, ov)
    assert base != case_id(data, "distributed", 1, ov)
    assert base != case_id(data, "distributed", 0, (("human.speed", 0.31),))
    assert base != case_id({**data, "dt": 0.002}, "distributed", 0, ov)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"controllers": []}, "controllers: need at least one, got none"),
        ({"seeds": 0}, "seeds: must be an integer >= 1, got 0"),
        ({"params": [parse_param("a=1"), parse_param("a=2")]}, "params: each key once, got 'a' twice"),
        ({"params": [parse_param("a=uniform(0,1)")]}, "samples: random parameters (a) need samples >= 1, got None"),
        ({"samples": 3}, "samples: only random parameters are sampled, got samples=3 and none"),
    ],
)
def test_bad_sweeps(data: dict[str, Any], kwargs: dict[str, Any], message: str) -> None:
    args: dict[str, Any] = {"params": [parse_param("a=1")], "controllers": ["distributed"], **kwargs}
    with pytest.raises(ValueError) as exc:
        build_cases(data, args.pop("params"), args.pop("controllers"), **args)
    assert str(exc.value) == message


# ------------------------------------------------------------------ running
def _cases(data: dict[str, Any], spec: str = "human.speed=0.2,0.4") -> list[Case]:
    return build_cases(data, [parse_param(spec)], ["distributed"])


def test_row_holds_the_metrics_of_the_same_run_done_directly(data: dict[str, Any]) -> None:
    case = _cases(data)[1]
    row = run_case(data, case)
    direct = simulate(load_scenario("paper").with_overrides({"duration": DUR, "human.speed": 0.4}), "distributed")
    assert row["status"] == "ok" and row["error"] == "" and row["human.speed"] == 0.4
    for key, value in direct.metrics.items():
        assert row[key] == value, key


def test_failing_case_is_recorded_and_the_sweep_goes_on(tmp_path: Path, data: dict[str, Any]) -> None:
    cases = _cases(data, "robots[*].mass=12,-5")
    s = run_sweep(data, cases, tmp_path, workers=0)
    assert (s.total, s.ran, s.skipped, s.failed) == (2, 2, 0, 1)
    ok, bad = s.rows
    assert ok["status"] == "ok" and math.isfinite(ok["rms_position_error_m"])
    assert bad["status"] == "error" and bad["error"].startswith("ScenarioError: robots[0].mass")
    # A failed case is finished: not re-run unless asked.
    again = run_sweep(data, cases, tmp_path, workers=0)
    assert (again.ran, again.skipped) == (0, 2)
    retry = run_sweep(data, cases, tmp_path, workers=0, retry_failed=True)
    assert (retry.ran, retry.skipped, retry.failed) == (1, 1, 1)


def test_resume_skips_finished_cases_and_an_interruption_loses_none(tmp_path: Path, data: dict[str, Any]) -> None:
    cases = _cases(data, "human.speed=0.2,0.3,0.4")
    calls: list[int] = []

    def interrupt(done: int, total: int) -> None:
        calls.append(done)
        if done == 1:
            raise KeyboardInterrupt  # the user's ^C right after the first case

    with pytest.raises(KeyboardInterrupt):
        run_sweep(data, cases, tmp_path, workers=0, progress=interrupt)
    assert list(read_rows(tmp_path)) == [cases[0].case_id]
    assert not list((tmp_path / "cases").glob("*.tmp"))  # the atomic write left nothing behind
    seen: list[tuple[int, int]] = []
    s = run_sweep(data, cases, tmp_path, workers=0, progress=lambda d, t: seen.append((d, t)))
    assert (s.ran, s.skipped) == (2, 1)
    assert seen == [(1, 3), (2, 3), (3, 3)]
    first = json.loads((tmp_path / "cases" / f"{cases[0].case_id}.json").read_text())
    assert s.rows[0] == first
    # A half-written (corrupt) row counts as unfinished.
    (tmp_path / "cases" / f"{cases[2].case_id}.json").write_text('{"case_id": ')
    assert run_sweep(data, cases, tmp_path, workers=0).ran == 1


def test_process_pool_gives_the_same_rows_as_inline(tmp_path: Path, data: dict[str, Any]) -> None:
    cases = _cases(data)
    inline = run_sweep(data, cases, tmp_path / "a", workers=0).rows
    pooled = run_sweep(data, cases, tmp_path / "b", workers=2).rows
    strip = ("wall_time_s",)
    assert [{k: v for k, v in r.items() if k not in strip} for r in inline] == [
        {k: v for k, v in r.items() if k not in strip} for r in pooled
    ]


def test_dask_cluster_runs_the_same_code_path(tmp_path: Path, data: dict[str, Any]) -> None:
    distributed = pytest.importorskip("dask.distributed")
    cases = _cases(data)
    inline = run_sweep(data, cases, tmp_path / "a", workers=0).rows
    # In-process cluster (inproc:// transport): nothing listens on a network port.
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        with distributed.Client(cl) as client:
            s = run_sweep(data, cases, tmp_path / "b", dask_address=client)
    assert s.ran == 2 and s.failed == 0
    assert [r["rms_position_error_m"] for r in s.rows] == [r["rms_position_error_m"] for r in inline]


def test_negative_workers_and_duplicate_cases_are_refused(tmp_path: Path, data: dict[str, Any]) -> None:
    cases = _cases(data)
    with pytest.raises(ValueError, match=r"workers: must be >= 0, got -1"):
        run_sweep(data, cases, tmp_path, workers=-1)
    with pytest.raises(ValueError, match="duplicate case ids"):
        run_sweep(data, [cases[0], cases[0]], tmp_path, workers=0)


# ------------------------------------------------------------------ tables
ROWS = [
    {"case_id": "a", "index": 0, "controller": "distributed", "seed": 0, "status": "ok", "error": "",
     "wall_time_s": 0.5, "x": 10, "m": 1.5, "done": True, "t": None},
    {"case_id": "b", "index": 1, "controller": "distributed", "seed": 0, "status": "error", "error": "E: bad",
     "wall_time_s": 0.1, "x": "word"},
]


def test_csv_without_parquet(tmp_path: Path) -> None:
    files = write_table(ROWS, tmp_path, parquet=False)
    assert files == [tmp_path / "metrics.csv"] and not (tmp_path / "metrics.parquet").exists()
    with open(files[0], newline="") as f:
        got = list(csv.DictReader(f))
    assert list(got[0]) == ["case_id", "index", "controller", "seed", "status", "error", "wall_time_s",
                            "x", "m", "done", "t"]
    assert got[0]["x"] == "10" and got[0]["m"] == "1.5" and got[0]["t"] == ""
    assert got[1]["x"] == "word" and got[1]["m"] == "" and got[1]["error"] == "E: bad"


def test_parquet_table_matches_the_rows(tmp_path: Path) -> None:
    if not has_parquet():
        with pytest.raises(ImportError):
            write_table(ROWS, tmp_path, parquet=True)
        return
    import pyarrow.parquet as pq

    files = write_table(ROWS, tmp_path)
    assert files == [tmp_path / "metrics.csv", tmp_path / "metrics.parquet"]
    t = pq.read_table(files[1]).to_pydict()
    assert t["x"] == ["10", "word"]  # mixed kinds become strings
    assert t["m"] == [1.5, None] and t["done"] == [True, None] and t["t"] == [None, None]
    assert t["index"] == [0, 1] and t["status"] == ["ok", "error"]


# ------------------------------------------------------------------ CLI
def test_cli_sweep_writes_the_table_and_resumes(tmp_path: Path) -> None:
    runner = CliRunner()
    args = ["sweep", "paper", "-p", f"duration={DUR}", "-p", "human.speed=0.2:0.4:2", "-c", "distributed,capacity",
            "-o", str(tmp_path), "-j", "0"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "4 cases: 4 run, 0 already done, 0 failed" in res.stdout
    with open(tmp_path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["controller"], r["human.speed"]) for r in rows] == [
        ("distributed", "0.2"), ("capacity", "0.2"), ("distributed", "0.4"), ("capacity", "0.4")]
    res = runner.invoke(app, args)
    assert "4 cases: 0 run, 4 already done, 0 failed" in res.stdout


def test_cli_sweep_reports_bad_input_without_running(tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["sweep", "paper", "-p", "human.sped=1", "-o", str(tmp_path)])
    assert res.exit_code == 2
    assert res.stderr.startswith("error: human.sped: unknown key")
    res = runner.invoke(app, ["sweep", "paper", "-p", "human.speed=uniform(0.2,0.5)", "-o", str(tmp_path)])
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: samples: random parameters (human.speed) need samples >= 1, got None"
    assert not (tmp_path / "metrics.csv").exists()
