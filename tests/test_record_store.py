"""Recording into files mapped from a directory (``record_dir``): the same result, flat memory."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from passivebot import record_store
from passivebot.cli import app
from passivebot.record_store import RecordSpaceError, RecordStore
from passivebot.result import ARRAY_FIELDS, Result, load_result
from passivebot.scenario import load_scenario
from passivebot.sim import _Column, simulate

LOOP = {"path": {"kind": "loop"}}


def _assert_identical(a: Result, b: Result) -> None:
    for name in ARRAY_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_mapped_recording_is_the_in_memory_one_bit_for_bit(tmp_path: Path, compiled: bool) -> None:
    # Long enough (compiled: 12 001 samples at 1 kHz) that the columns are released several
    # times in mid-run (every 4 096 records) and the compiled loop runs in chunks.
    duration = 12.0 if compiled else 1.5
    sc = load_scenario("paper").with_overrides({**LOOP, "duration": duration, "record_rate": 1000.0})
    ref = simulate(sc, compiled=compiled)
    got = simulate(sc, compiled=compiled, record_dir=tmp_path)
    _assert_identical(ref, got)
    assert list(tmp_path.iterdir()) == []  # the files are unlinked at once
    got.save(tmp_path / "r")
    _assert_identical(ref, load_result(tmp_path / "r"))


def test_a_mapped_column_grows_past_its_capacity(tmp_path: Path) -> None:
    col = _Column(3, RecordStore(tmp_path))
    rows = [np.array([i, -i], dtype=float) for i in range(10_000)]  # past RELEASE_ROWS (4 096) and 3 doublings
    for r in rows:
        col.append(r)
    assert np.array_equal(col.array(), np.array(rows))


def test_without_posix_fallocate_the_blocks_are_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(record_store.os, "posix_fallocate")  # e.g. macOS
    a = RecordStore(tmp_path).empty((3 << 18, 2))  # 12 MiB: more than one written chunk
    assert a.shape == (3 << 18, 2) and not a.any()
    a[-1] = 1.0
    assert a[-1].tolist() == [1.0, 1.0]


def test_released_rows_read_back_unchanged(tmp_path: Path) -> None:
    store = RecordStore(tmp_path)
    a = store.empty((100_000, 3))
    a[:] = np.arange(300_000, dtype=float).reshape(-1, 3)
    store.release(a, 99_999)
    store.release_all(a[10:])  # a view: its own offset in the mapping
    assert np.array_equal(a, np.arange(300_000, dtype=float).reshape(-1, 3))
    memory = RecordStore()
    assert not memory.mapped and memory.empty((2, 2)).shape == (2, 2)
    memory.release(memory.empty((4,)), 4)  # nothing to release in memory: a no-op


_RSS_CHILD = """
import json, os, sys, tempfile
from passivebot.scenario import load_scenario
from passivebot.sim import simulate

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

def peak_mb():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmHWM:"))

sc = load_scenario("paper").with_overrides({"path": {"kind": "loop"}})
simulate(sc.with_overrides({"duration": 0.02}))
base = rss_mb()
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")  # VmHWM from here
with tempfile.TemporaryDirectory(dir=sys.argv[2]) as d:
    res = simulate(sc.with_overrides({"duration": 30.0, "record_rate": 1000.0}),
                   record_dir=d if sys.argv[1] == "1" else None)
    print(json.dumps({"after_mb": rss_mb() - base, "peak_mb": peak_mb() - base,
                      "bytes": sum(getattr(res, k).nbytes for k in vars(res) if hasattr(getattr(res, k), "nbytes"))}))
"""


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="reads Linux's /proc")
def test_a_mapped_recording_leaves_nothing_resident(tmp_path: Path) -> None:
    """30 s at 1 kHz: 11.6 MB of samples. Held in memory they are all resident after the run;
    mapped, the run released them as it wrote them and the metrics' pass as it read them, so
    after the run at most a few pages a column are, and at its peak the run held at least
    three quarters of the recording less than in memory (the margins)."""

    def grown(mapped: bool) -> tuple[float, float, float]:
        out = subprocess.run([sys.executable, "-c", _RSS_CHILD, str(int(mapped)), str(tmp_path)],
                             capture_output=True, text=True, check=True,
                             env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
        d = json.loads(out.stdout.strip().splitlines()[-1])
        return float(d["after_mb"]), float(d["peak_mb"]), float(d["bytes"]) / 2**20

    memory, memory_peak, size = grown(False)
    mapped, mapped_peak, _ = grown(True)
    assert size > 10.0
    assert memory > 0.9 * size  # the in-memory recording is resident, as measured
    assert mapped < 0.25 * size, (mapped, memory, size)
    assert memory_peak - mapped_peak > 0.75 * size, (mapped_peak, memory_peak, size)


def test_record_dir_errors_name_the_field(tmp_path: Path) -> None:
    sc = load_scenario("paper").with_overrides({"duration": 0.01})
    missing = tmp_path / "nope"
    with pytest.raises(ValueError, match=r"^record_dir: '.*nope' is not an existing directory$"):
        simulate(sc, record_dir=missing)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match=r"^record_dir: '.*file' is not an existing directory$"):
        simulate(sc, record_dir=tmp_path / "file")
    with pytest.raises(TypeError, match=r"^record_dir: must be a path, got int 3$"):
        simulate(sc, record_dir=3)  # type: ignore[arg-type]


def test_a_full_record_dir_fails_before_the_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def full(fd: int, offset: int, size: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(record_store.os, "posix_fallocate", full)
    sc = load_scenario("paper").with_overrides({"duration": 0.01})
    with pytest.raises(RecordSpaceError, match=r"^\[Errno 28\] record_dir: '.*' has no space for \d+ bytes "):
        simulate(sc, record_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []
    res = CliRunner().invoke(app, ["run", "paper", "--duration", "0.01", "--record-dir", str(tmp_path)])
    assert res.exit_code == 2
    assert res.stderr.startswith(f"error: record_dir: '{tmp_path}' has no space for ")
    assert "Traceback" not in res.output


def test_cli_record_dir(tmp_path: Path) -> None:
    ok = CliRunner().invoke(app, ["run", "paper", "--duration", "0.05", "--record-dir", str(tmp_path), "-o",
                                  str(tmp_path / "out")])
    assert ok.exit_code == 0, ok.output
    ref = simulate(load_scenario("paper").with_overrides({"duration": 0.05}))
    assert load_result(tmp_path / "out" / "result").metrics == ref.metrics
    bad = CliRunner().invoke(app, ["run", "paper", "--duration", "0.05", "--record-dir", str(tmp_path / "nope")])
    assert bad.exit_code == 2
    assert bad.stderr.strip() == f"error: --record-dir: '{tmp_path / 'nope'}' is not an existing directory"
