#!/usr/bin/env python
"""How far the reproduction's numbers move between CPUs, measured on one machine.

numpy's BLAS/LAPACK kernels and glibc's libm variants (sin, cos, exp, pow) are chosen per
CPU, so the same code gives results that differ in the last bits from one CPU to another;
a sign-switching controller (A1 switches at every step) turns such a difference into a
different sign a few steps later, and its steady-state numbers then move in the fourth
digit. This script runs ``fara-gym reproduce`` once per *target*, an environment setting
under which this machine computes as another CPU would:

- ``host``: nothing set;
- ``openblas_sandybridge``: ``OPENBLAS_CORETYPE=Sandybridge`` (numpy's BLAS/LAPACK kernels
  for a CPU without AVX2 or FMA);
- ``libm_generic``: ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2_Usable,-FMA_Usable,-AVX2,-FMA``
  (glibc's generic libm variants);
- ``both``: the two together.

Each run gets a fresh numba cache. The numbers of every run (both plant readings, every
metric of every method, as results.json has them) go into one JSON file (default ``docs/data/cross_cpu.json``);
``tests/fara_app/test_reproduction_claims.py`` holds the docs' numbers against every
target in it, and ``docs/reproduction.md`` shows the spread.

Usage: python scripts/cross_cpu.py [--out docs/data/cross_cpu.json] [--duration 30]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from fara_app.report import SECTIONS

HWCAPS = "glibc.cpu.hwcaps=-AVX2_Usable,-FMA_Usable,-AVX2,-FMA"
TARGETS: dict[str, dict[str, str]] = {
    "host": {},
    "openblas_sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "libm_generic": {"GLIBC_TUNABLES": HWCAPS},
    "both": {"OPENBLAS_CORETYPE": "Sandybridge", "GLIBC_TUNABLES": HWCAPS},
}
PLANTS = ("identified", "as_printed")
ROOT = Path(__file__).resolve().parents[1]


def machine() -> dict[str, str]:
    """The CPU this was measured on (model name and the vector features that matter)."""
    info = {"platform": platform.platform(), "cpus": str(os.cpu_count())}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return info
    for line in text.splitlines():
        if line.startswith("model name"):
            info["cpu"] = line.split(":", 1)[1].strip()
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            info["features"] = " ".join(f for f in ("avx2", "fma", "avx512f") if f in flags)
            break
    return info


def run_target(name: str, plant: str, duration: float, work: Path) -> dict:
    """``fara-gym reproduce`` (no figures, one process) under target ``name``."""
    out = work / f"{name}-{plant}"
    env = {**os.environ, **TARGETS[name], "NUMBA_CACHE_DIR": str(work / f"numba-{name}")}
    cmd = [sys.executable, "-m", "fara_app", "reproduce", "--no-figures", "--jobs", "1",
           "--plant", plant, "--duration", str(duration), "--out", str(out)]
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    return _numbers(json.loads((out / "results.json").read_text()))


def _numbers(results: dict) -> dict:
    """The sections of a results.json, without wall times (not results of the computation)."""
    def drop_wall(value):
        if isinstance(value, dict):
            return {k: drop_wall(v) for k, v in value.items() if "wall" not in k}
        return value
    return {k: drop_wall(results[k]) for k in SECTIONS if k in results}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "data" / "cross_cpu.json")
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args(argv)
    from tqdm.auto import tqdm

    record = {"machine": machine(), "duration_s": args.duration, "targets": TARGETS, "runs": {}}
    jobs = [(t, p) for p in PLANTS for t in TARGETS]
    with tempfile.TemporaryDirectory() as tmp, tqdm(total=len(jobs), unit="run") as bar:
        for target, plant in jobs:
            bar.set_description(f"{plant}/{target}")
            record["runs"].setdefault(plant, {})[target] = run_target(target, plant, args.duration, Path(tmp))
            bar.update()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".tmp")
    tmp_out.write_text(json.dumps(record, indent=1) + "\n")
    tmp_out.replace(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
