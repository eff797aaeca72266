"""Evaluate armc's predictors on your own heart-motion record from Python: write (or
point at) a CSV, run `armc predict --json`, and read which predictor wins at each lead
and how much better than holding the last sample it is.

    .venv/bin/python examples/predict_your_record.py                 # a made-up 30 Hz log
    .venv/bin/python examples/predict_your_record.py --data my.csv   # your own file

Any delimiter, time column (t, time, time_ms, ...) and POI names (x,y,z; px,py,pz)
that docs/records.md lists are read as they are.
"""

import argparse
import json
import math
import random
import subprocess
import tempfile
from pathlib import Path

ARMC = Path(__file__).resolve().parents[1] / "target" / "release" / "armc"


def made_up_record(path, rate=30.0, seconds=40.0, seed=1):
    """A camera log as a user might have one: tab-separated, stamps in whole ms, a
    1.2 Hz beat with harmonics, 0.25 Hz breathing, 0.1 mm noise (seeded)."""
    rng = random.Random(seed)
    with open(path, "w") as out:
        out.write("time_ms\tx\ty\tz\n")
        for k in range(int(rate * seconds)):
            t = k / rate
            beat = sum(math.sin(2 * math.pi * 1.2 * h * t + h) / h for h in range(1, 5))
            breath = math.sin(2 * math.pi * 0.25 * t)
            x, y, z = 2.0 * beat + 1.0 * breath, 1.0 * beat, 4.0 * breath + 0.5 * beat
            out.write(f"{round(t * 1000)}\t" + "\t".join(
                f"{v + rng.gauss(0, 0.1):.4f}" for v in (x, y, z)) + "\n")


def evaluate(data, leads="40,80,120"):
    """`armc predict --json` on `data`: the record's case (its rows by predictor)."""
    out = subprocess.run([str(ARMC), "predict", "--data", str(data), "--lead-ms", leads,
                          "--json"], check=True, capture_output=True, text=True).stdout
    return json.loads(out)["cases"][0]


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", help="your record (default: a made-up 30 Hz log)")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        data = a.data
        if data is None:
            data = Path(scratch) / "camera.tsv"
            made_up_record(data)
        case = evaluate(data)
    rows = {r["predictor"]: r for r in case["predictors"]}
    hold = rows["last-value"]["rms_mm"]
    print(f"{data}: {case['sample_rate_hz']:.1f} Hz, noise floor {case['floor_mm']:.3f} mm")
    for i, lead in enumerate(case["lead_ms"]):
        best = min(rows, key=lambda n: rows[n]["rms_mm"][i])
        e = rows[best]["rms_mm"][i]
        print(f"  {lead:6.1f} ms: best {best} {e:.3f} mm ({e / hold[i]:.2f} of holding), "
              f"default {case['predictors'][0]['predictor']} {case['predictors'][0]['rms_mm'][i]:.3f} mm")
