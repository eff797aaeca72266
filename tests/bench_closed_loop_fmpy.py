"""Real-time factor of the whole closed loop (60 s record, 56 s counted) under FMPy,
with the same master as tests/test_closed_loop.py: `.venv/bin/python
tests/bench_closed_loop_fmpy.py [reference ...]`. Prints simulated s per wall s."""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from test_closed_loop import DATA, loop  # noqa: E402


def main():
    refs = sys.argv[1:] or ["rls-correlated", "exact", "none"]
    record = np.genfromtxt(DATA, delimiter=",", skip_header=1)
    seconds = (len(record) - 1) * 0.0005
    print(f"FMPy closed loop, {DATA.name}, {seconds:g} s at 2 kHz")
    for r in refs:
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            rms = loop(r, record, Path(d), seconds=seconds)
            wall = time.perf_counter() - t0
        print(f"{r:<16} RMS {rms:.4f} mm (after 4 s)   {seconds / wall:.1f} simulated s per wall s")


if __name__ == "__main__":
    main()
