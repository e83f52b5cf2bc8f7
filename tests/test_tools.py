"""The README's table scripts in tools/: their scenario overrides are valid and their tables are right."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

from passivebot.scenario import load_scenario

TOOLS = Path(__file__).resolve().parent.parent / "tools"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


variants = _load("controller_variants")
fault_table = _load("fault_table")


@pytest.mark.parametrize("label, overrides", variants.VARIANTS)
@pytest.mark.parametrize("scenario", variants.SCENARIOS)
def test_every_variant_is_a_valid_scenario_that_changes_what_it_says(
    scenario: str, label: str, overrides: dict[str, object]
) -> None:
    base = load_scenario(scenario)
    changed = base.with_overrides(overrides) if overrides else base
    if overrides:
        assert changed.model_dump() != base.model_dump(), label
    else:
        assert label == "nominal"


@pytest.mark.parametrize("label, overrides", fault_table.FAULTS)
def test_every_fault_row_is_a_valid_scenario(label: str, overrides: dict[str, object]) -> None:
    base = load_scenario("paper")
    changed = base.with_overrides(overrides) if overrides else base
    assert (changed.model_dump() != base.model_dump()) == bool(overrides), label


def test_every_arrangement_row_is_a_valid_scenario_with_the_fault_it_names() -> None:
    jobs = fault_table.arrangement_jobs(False)
    assert len(jobs) == 2 * len(fault_table.ARRANGEMENTS)
    for label, controller, overrides, _, name in jobs:
        (fault,) = load_scenario(name).with_overrides(overrides).brakes.faults
        assert controller == "capacity" and fault.mode == "stuck_zero" and fault.wheel == 0
        assert fault.diagnosed == label.endswith(", diagnosed"), label


def _metrics(oe: float, work: float) -> dict[str, float]:
    return {"rms_orientation_error_deg": oe, "human_work_J": work}


def test_variant_table_bolds_ours_exactly_where_it_is_better() -> None:
    rows = []
    for scenario in variants.SCENARIOS:
        for label, _ in variants.VARIANTS:
            rows.append((scenario, label, "distributed", _metrics(1.0, 40.0)))
            better = scenario == "paper"  # side by side: ours better on both; inline: worse work
            rows.append((scenario, label, "capacity", _metrics(0.5, 39.0 if better else 41.0)))
    table = variants.table(rows).splitlines()
    assert table[0] == "| variant | side by side | inline |"
    assert len(table) == 2 + len(variants.VARIANTS)
    assert table[2] == "| nominal | 1.00 / 40.00 → **0.50** / **39.00** | 1.00 / 40.00 → **0.50** / 41.00 |"


def test_variant_table_does_not_bold_a_tie() -> None:
    rows = [
        (s, label, c, _metrics(1.0, 40.0))
        for s in variants.SCENARIOS
        for label, _ in variants.VARIANTS
        for c in variants.CONTROLLERS
    ]
    assert "**" not in variants.table(rows)


def test_the_fault_matrix_has_24_cases_each_undiagnosed_gated_and_the_rule_compared() -> None:
    jobs = fault_table.matrix_jobs(False, "integral")
    assert len(jobs) == 24 * 3
    assert [j[4] for j in jobs[:3]] == [None, "gated", "integral"]
    cases = {(name, robot, wheel, mode["mode"]) for name, robot, wheel, mode, _, _, _ in jobs}
    assert len(cases) == 24
    assert all(j[6] == 0.0 for j in jobs) and all(j[6] == 5.0 for j in fault_table.matrix_jobs(False, "x", 5.0))
    for name, robot, wheel, mode, _, _, _ in jobs[::3]:
        fault = {"robot": robot, "wheel": wheel, "at": 0.0, **mode}
        (f,) = load_scenario(name).with_overrides({"brakes.faults": [fault]}).brakes.faults
        assert (f.robot, f.wheel) == (robot, wheel)
    # One row per arrangement and level; the columns by rule, the cells by wheel.
    metrics = [
        {"rms_orientation_error_deg": float(k), "completed": k % 2 == 0} for k in range(len(jobs))
    ]
    rows = fault_table.matrix_table(metrics, "integral").splitlines()
    assert rows[0] == "| case | undiagnosed | gated | integral |" and len(rows) == 2 + 8
    assert rows[2] == "| paper, at 0 | 0.00 / 3.00x / 6.00 | 1.00x / 4.00 / 7.00x | 2.00 / 5.00x / 8.00 |"
