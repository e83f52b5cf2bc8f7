"""Smoke test of the benchmark suite at tiny sizes: every JSON key, finite positive ratios."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from passivebot.cli import app

ROOT = Path(__file__).resolve().parents[1]
KEYS = {
    "allocation_speedup_vs_daqp",
    "allocation_batch_speedup_vs_daqp",
    "allocation_max_error",
    "control_step_fraction_of_period",
    "control_step_fraction_of_period_n16",
    "step_ratio_vs_mujoco",
    "realtime_factor_paper",
    "scaling_exponent",
    "sweep_parallel_efficiency",
    "peak_rss_mb_1h",
}


@pytest.fixture(scope="module")
def figures() -> dict[str, float]:
    pytest.importorskip("daqp")
    pytest.importorskip("mujoco")
    res = CliRunner().invoke(app, ["bench", "--json", "--tiny"])
    assert res.exit_code == 0, res.output
    out: dict[str, float] = json.loads(res.stdout)
    return out


def test_every_figure_of_the_issue_is_reported(figures: dict[str, float]) -> None:
    assert KEYS <= set(figures)


def test_figures_are_positive_and_finite(figures: dict[str, float]) -> None:
    for key in KEYS - {"allocation_max_error", "scaling_exponent"}:
        assert math.isfinite(figures[key]) and figures[key] > 0, key
    assert math.isfinite(figures["scaling_exponent"])  # a slope; its sign is not fixed at tiny sizes


def test_the_sweep_reports_the_machines_own_ceiling(figures: dict[str, float]) -> None:
    # Efficiencies of two plain processes side by side (no sweep code): above 0, and not far
    # above 1 (a process alone cannot be much slower than each of two).
    for key in ("sweep_machine_efficiency_simulate", "sweep_machine_efficiency_python",
                "sweep_efficiency_at_one_worker_speed"):
        assert 0.0 < figures[key] < 1.5, (key, figures[key])


def test_allocation_agrees_with_daqp(figures: dict[str, float]) -> None:
    assert 0.0 <= figures["allocation_max_error"] <= 1e-9


def test_report_table_marks_targets() -> None:
    sys.path.insert(0, str(ROOT))
    from bench.__main__ import format_report, met

    assert met("realtime_factor_paper", 1000.0) is True and met("realtime_factor_paper", 999.0) is False
    assert met("peak_rss_mb_1h", 300.0) is True and met("peak_rss_mb_1h", 301.0) is False
    assert met("mujoco_step_us_n2", 1.0) is None
    report = {"machine": {"cpu": "cpu X", "cores": 2, "platform": "p", "versions": {"numpy": "1"}}, "tiny": False,
              "figures": {"scaling_exponent": 1.5, "extra": 2.0}}
    lines = format_report(report).splitlines()
    assert lines[0] == "machine: cpu X, 2 cores, p" and lines[1] == "versions: numpy 1"
    assert lines[3].split() == ["scaling_exponent", "1.5", "<=", "1.2", "NO"]
    assert lines[4].split() == ["extra", "2"]


def test_the_sweep_figure_takes_each_sides_best_round(monkeypatch: pytest.MonkeyPatch) -> None:
    # Rounds of (1 worker, 2 workers): the efficiency is the best 1-worker wall over twice the
    # best 2-worker wall, which may come from different rounds; the worst round is reported too.
    monkeypatch.syspath_prepend(str(ROOT / "bench"))
    import bench_sweep

    walls = iter([10.0, 6.0, 12.0, 5.5])  # round 1: 10 / 6, round 2: 12 / 5.5
    order: list[int] = []

    def fake_sweep(workers: int, speeds: str, durations: str) -> dict[str, float]:
        order.append(workers)
        return {"wall": next(walls), "case_sum": 8.0, "case_mean": 0.1}

    monkeypatch.setattr(bench_sweep, "sweep_run", fake_sweep)
    monkeypatch.setattr(bench_sweep, "machine_efficiency", lambda kind, reps: 1.0)
    out = bench_sweep.run(rounds=2)
    assert order == [1, 2, 1, 2]  # interleaved: a disturbance of a few seconds falls on one side of one round
    assert out["sweep_rounds"] == 2.0
    assert out["sweep_1_worker_s"] == 10.0 and out["sweep_2_workers_s"] == 5.5
    assert out["sweep_parallel_efficiency"] == pytest.approx(10.0 / 11.0)
    assert out["sweep_parallel_efficiency_worst_round"] == pytest.approx(min(10.0 / 12.0, 12.0 / 11.0))
