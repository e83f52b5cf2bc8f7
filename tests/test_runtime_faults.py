"""``--fault`` specs: the grammar, one clear line per bad spec, reproducible loss and delay draws."""

from __future__ import annotations

import numpy as np
import pytest

from passivebot.runtime.faults import (
    LINK_COMMAND,
    LINK_OBSERVATION,
    FaultEvent,
    FaultSpecError,
    delay_draw,
    drop_draw,
    parse_faults,
)


def test_specs_parse_to_a_plan_with_events_sorted_by_time() -> None:
    plan = parse_faults(["loss:0.2", "delay:5ms", "jitter:200us", "restart:1@7.5", "kill:1@5", "nan:0@2s"])
    assert plan.loss == 0.2
    assert plan.delay == pytest.approx(0.005) and plan.jitter == pytest.approx(0.0002)
    assert plan.events == (FaultEvent("nan", 0, 2.0), FaultEvent("kill", 1, 5.0), FaultEvent("restart", 1, 7.5))
    assert plan.events_for(1, "kill") == (FaultEvent("kill", 1, 5.0),)
    assert parse_faults(["loss:20%"]).loss == pytest.approx(0.2)
    assert parse_faults(["delay:0.5"]).delay == 0.5  # bare numbers are seconds
    assert parse_faults([]) == parse_faults(())


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("loss", "--fault 'loss': expected KIND:ARG with KIND one of loss, delay, jitter, kill, restart, nan"),
        ("loss:1.5", "--fault 'loss:1.5': loss rate must be a number in [0, 1] (or 0%..100%)"),
        ("loss:abc", "--fault 'loss:abc': loss rate must be a number in [0, 1] (or 0%..100%)"),
        (
            "delay:5 parsecs",
            "--fault 'delay:5 parsecs': expected a duration such as 5ms, 0.5s or 200us, got '5 parsecs'",
        ),
        ("jitter:-2ms", "--fault 'jitter:-2ms': expected a duration such as 5ms, 0.5s or 200us, got '-2ms'"),
        ("kill:1", "--fault 'kill:1': expected kill:ROBOT@TIME, e.g. kill:1@5"),
        ("nan:x@2", "--fault 'nan:x@2': expected nan:ROBOT@TIME, e.g. nan:1@5"),
        ("crash:1@2", "--fault 'crash:1@2': unknown fault 'crash'; known: loss, delay, jitter, kill, restart, nan"),
    ],
)
def test_a_bad_spec_gives_one_line_naming_it(spec: str, message: str) -> None:
    with pytest.raises(FaultSpecError) as e:
        parse_faults(["loss:0.1", spec])
    assert str(e.value) == message
    assert "\n" not in str(e.value)


def test_an_event_for_a_missing_robot_is_refused() -> None:
    plan = parse_faults(["kill:2@1"])
    plan.check_robots(3)
    with pytest.raises(FaultSpecError) as e:
        plan.check_robots(2)
    assert str(e.value) == "--fault 'kill:2@1': robot 2 does not exist (the scenario has robots 0..1)"


def test_draws_depend_only_on_their_key() -> None:
    a = [drop_draw(7, LINK_OBSERVATION, 1, i) for i in range(200)]
    assert a == [drop_draw(7, LINK_OBSERVATION, 1, i) for i in reversed(range(200))][::-1]
    assert a != [drop_draw(8, LINK_OBSERVATION, 1, i) for i in range(200)]
    assert a != [drop_draw(7, LINK_COMMAND, 1, i) for i in range(200)]
    assert a != [drop_draw(7, LINK_OBSERVATION, 0, i) for i in range(200)]


def test_drop_rate_and_delay_distribution() -> None:
    u = np.array([drop_draw(0, LINK_COMMAND, 0, i) for i in range(4000)])
    # Uniform on [0, 1): a 20 % loss drops 20 % +- 4 sigma of the messages.
    assert abs(np.mean(u < 0.2) - 0.2) < 4 * np.sqrt(0.2 * 0.8 / 4000)
    d = np.array([delay_draw(0, LINK_COMMAND, 0, i, 0.005, 0.002) for i in range(4000)])
    assert d.min() >= 0.005 and d.max() < 0.007
    assert abs(d.mean() - 0.006) < 4 * 0.002 / np.sqrt(12 * 4000)
    # The delay uses a different draw than the drop decision (independent of it).
    assert abs(np.corrcoef(u, d)[0, 1]) < 0.1
