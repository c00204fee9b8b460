#!/usr/bin/env python3
"""Per-sample medians of the last criterion run of each benchmark.

criterion's `time:` line gives its slope (or mean) estimate, which one burst of load on a shared
machine drags up; the median of the samples (and their median absolute deviation) is what the
docs report. Reads target/criterion/**/new/estimates.json.

    scripts/bench_medians.py [FILTER]    only benchmarks whose name contains FILTER
"""
import json
import pathlib
import sys

root = pathlib.Path(__file__).resolve().parent.parent / "target" / "criterion"
pattern = sys.argv[1] if len(sys.argv) > 1 else ""
found = False
for est in sorted(root.glob("**/new/estimates.json")):
    name = str(est.parent.parent.relative_to(root))
    if pattern not in name:
        continue
    e = json.loads(est.read_text())
    median, mad = e["median"]["point_estimate"], e["median_abs_dev"]["point_estimate"]
    # criterion stores nanoseconds (also for the thread-CPU measurement).
    print(f"{name:45s} median {median / 1e6:8.3f} ms   MAD {mad / 1e6:6.3f} ms")
    found = True
if not found:
    sys.exit(f"no criterion results matching {pattern!r} under {root}")
