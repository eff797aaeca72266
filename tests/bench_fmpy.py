"""Simulated seconds per wall second of the plant FMU under FMPy (simulate_fmu, 2 kHz).

    .venv/bin/python tests/bench_fmpy.py [duration_s] [repeats]

A bench, not a test: prints figures, asserts nothing about speed."""

import sys
import time
from pathlib import Path

from fmpy import simulate_fmu

FMU = Path(__file__).resolve().parents[1] / "target" / "fmu" / "phantom_plant.fmu"


def main():
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate_fmu(str(FMU), stop_time=duration, step_size=0.0005, output_interval=0.0005)
        walls.append(time.perf_counter() - t0)
    best = min(walls)
    print(f"FMPy simulate_fmu, phantom_plant, {duration:g} s at 2 kHz, {repeats} runs")
    print(f"wall s: best {best:.3f}, all {', '.join(f'{w:.3f}' for w in walls)}")
    print(f"simulated s per wall s: {duration / best:.1f} (best run)")


if __name__ == "__main__":
    main()
