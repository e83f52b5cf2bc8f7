"""tools/profile_loop.py's attribution of perf samples to numba's functions (the parts without perf)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

_PATH = Path(__file__).resolve().parents[1] / "tools" / "profile_loop.py"


def _tool() -> Any:
    spec = importlib.util.spec_from_file_location("profile_loop", _PATH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_numba_symbols_read_as_module_and_function() -> None:
    tool = _tool()
    name = "_ZN10passivebot5_fast13brake_kernels6box_qpB3v20B38c8tJTIeFIjxB2IKSgI4CrvQClUZKEGARTQA_3dE5ArrayIdLi2E1C"
    assert tool.demangle(name) == "brake_kernels.box_qp"
    assert tool.demangle("cfunc._ZN10passivebot") == "cfunc._ZN10passivebot"  # not a numba symbol: as is


def test_each_sample_goes_to_the_last_function_starting_at_or_below_it() -> None:
    tool = _tool()
    starts = {"_ZN1a1fE": 100, "_ZN1a1gE": 200}
    samples = tool.parse_script("      64 [unknown]\n      c8 [unknown]\n     12c [unknown]\n      c8 __sincos_fma\n")
    assert samples == [(100, "[unknown]"), (200, "[unknown]"), (300, "[unknown]"), (200, "__sincos_fma")]
    counts = tool.attribute(samples, starts)
    assert counts == {"a.f": 1, "a.g": 2, "lib:__sincos_fma": 1}
    assert tool.attribute([(99, "[unknown]")], starts) == {"?": 1}
