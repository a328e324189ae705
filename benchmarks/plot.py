"""Throughput against batch size from closed-loop JSON files, in one plot.

    python -m benchmarks.plot results/bench/*/closed_loop_mjx.json --out mjx.png

Rows of the same plant, device and horizon form one line (for a sweep whose
batch sizes were timed in separate runs); a batch timed twice keeps the
later file's row.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from benchmarks import common


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("json", nargs="+", type=Path, help="closed_loop_*.json files")
    p.add_argument("--out", type=Path, default=Path("results/bench/throughput.png"))
    a = p.parse_args(argv)
    series = common.throughput_series([json.loads(f.read_text()) for f in a.json])
    if not series:
        raise SystemExit("no closed-loop rows (steps_per_s) in the given files")
    common.plot_throughput(a.out, series, "controlled steps / s")
    for name, (x, y) in series.items():
        print(name + ": " + ", ".join(f"{b}: {v:.3g}" for b, v in zip(x, y, strict=True)))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
