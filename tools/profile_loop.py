"""Where the compiled closed loop spends its time: each kernel's share of CPU samples.

A child process compiles the kernels afresh (a temporary numba cache: cached machine code
keeps no names), writes the start address of every function of the closed loop's library,
then runs ``simulate`` on the scenario over and over; ``perf record -e cpu-clock`` (a software
clock, so it works where the machine has no hardware counters, as on these VMs) samples it at
20 kHz, and each sample is put down to the last function starting at or below its address
(samples with a symbol of their own, such as libm's ``__sincos_fma``, keep it). Functions that
LLVM inlined count as their caller.

Why by hand: no profiler knows numba's JIT code (it writes no perf map), and timing a kernel
alone misses what the loop around it costs.

Usage (needs Linux ``perf``, Debian's linux-perf)::

    python tools/profile_loop.py                   # the paper scenario, 8 s of samples
    python tools/profile_loop.py single --seconds 4 --top 15
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterable, Mapping

_CHILD = r"""
import json, os, re, sys, time
from passivebot.scenario import load_scenario
from passivebot.sim import Simulation, simulate
import passivebot._fast.loop_kernels as lk
sc = load_scenario(sys.argv[1])
simulate(sc)
p = Simulation(sc).params
loop = lk.loop_for(p.n_robots, p.n_wheels)  # the one simulate ran (closed_loop_2x3 for two robots)
lib = next(iter(loop.overloads.values())).library
names = re.findall(r"\ndefine [^@]*@([\w.$]+)\(", lib.get_llvm_str())
addrs = {}
for name in names:
    a = lib.get_pointer_to_function(name)
    if a:
        addrs[name] = a
with open(sys.argv[2] + ".tmp", "w") as f:
    json.dump(addrs, f)
os.replace(sys.argv[2] + ".tmp", sys.argv[2])
end = time.time() + float(sys.argv[3])
while time.time() < end:
    simulate(sc)
"""


def demangle(name: str) -> str:
    """``module.function`` of a numba symbol (``_ZN10passivebot5_fast12loop_kernels...``); other names unchanged."""
    if not name.startswith("_ZN"):
        return name
    parts, i = [], 3
    while i < len(name) and name[i].isdigit():
        j = i
        while name[j].isdigit():
            j += 1
        size = int(name[i:j])
        parts.append(name[j : j + size])
        i = j + size
    return ".".join(parts[-2:]) if parts else name


def attribute(samples: Iterable[tuple[int, str]], starts: Mapping[str, int]) -> Counter[str]:
    """Samples ``(address, symbol)`` per function: a symbol other than ``[unknown]`` is its own
    name (``lib:`` and the symbol), else the function with the highest start at or below the
    address (``?`` below every start)."""
    table = sorted((a, demangle(n)) for n, a in starts.items())
    keys = [a for a, _ in table]
    out: Counter[str] = Counter()
    for ip, sym in samples:
        if sym and sym != "[unknown]":
            out["lib:" + sym] += 1
            continue
        i = bisect.bisect_right(keys, ip) - 1
        out[table[i][1] if i >= 0 else "?"] += 1
    return out


def parse_script(text: str) -> list[tuple[int, str]]:
    """``perf script -F ip,sym`` lines as ``(address, symbol)``."""
    rows = []
    for line in text.splitlines():
        parts = line.split(None, 1)
        if parts:
            rows.append((int(parts[0], 16), parts[1].strip() if len(parts) > 1 else ""))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario", nargs="?", default="paper")
    ap.add_argument("--seconds", type=float, default=8.0, help="how long to sample (default 8)")
    ap.add_argument("--top", type=int, default=25, help="rows to print (default 25)")
    args = ap.parse_args(argv)
    perf = shutil.which("perf")
    if perf is None:
        print("profile_loop: needs Linux perf (Debian: apt-get install linux-perf)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        addr_file = os.path.join(tmp, "addresses.json")
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba"), "OPENBLAS_NUM_THREADS": "1"}
        child = subprocess.Popen([sys.executable, "-c", _CHILD, args.scenario, addr_file, str(args.seconds + 5.0)],
                                 env=env)
        try:
            while not os.path.exists(addr_file):
                if child.poll() is not None:
                    print(f"profile_loop: the child failed (exit {child.returncode})", file=sys.stderr)
                    return 2
                time.sleep(0.2)
            data = os.path.join(tmp, "perf.data")
            subprocess.run([perf, "record", "-q", "-e", "cpu-clock", "-F", "20000", "-p", str(child.pid), "-o", data,
                            "--", "sleep", str(args.seconds)], check=True, capture_output=True)
            script = subprocess.run([perf, "script", "-i", data, "-F", "ip,sym"], check=True, capture_output=True,
                                    text=True).stdout
        finally:
            child.kill()
            child.wait()
        with open(addr_file) as f:
            starts = json.load(f)
    counts = attribute(parse_script(script), starts)
    total = sum(counts.values())
    print(f"{total} samples of simulate({args.scenario!r}) (the Python around the loop included)")
    for name, c in counts.most_common(args.top):
        print(f"{100.0 * c / total:6.1f} %  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
