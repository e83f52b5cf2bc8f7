"""Run every benchmark in bench/ and print one table (python -m bench [--json])."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys

BENCHES = ["bench_allocation", "bench_plant"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON only")
    args = parser.parse_args()
    sys.path.insert(0, os.path.dirname(__file__))
    results: dict[str, float] = {}
    for name in BENCHES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError:
            continue
        results.update(mod.run())
    if args.json:
        print(json.dumps(results))
        return
    import numpy as np

    print(f"machine: {platform.machine()} {platform.processor()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    for key, value in results.items():
        print(f"{key:40s} {value:12.4g}" if isinstance(value, float | int) else f"{key:40s} {value}")


if __name__ == "__main__":
    main()
