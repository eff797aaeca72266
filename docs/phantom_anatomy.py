"""Where the one-step (40 ms) error on the phantom record comes from: the figures behind
the README's "Anatomy of the phantom's error" (section *Real heart motion*).

    .venv/bin/python docs/phantom_anatomy.py            # about 20 s
    .venv/bin/python docs/phantom_anatomy.py --gated    # also the cycle-gated prototypes, ~3 min
    .venv/bin/python docs/phantom_anatomy.py --frontier # also accuracy against cost, ~10 s
    .venv/bin/python docs/phantom_anatomy.py --surface  # also rls-surface's choices, ~5 s

numpy only, deterministic (no random source). It re-implements, outside armc, what it
measures: a VARX over the four points as an exponentially weighted ridge regression
solved exactly at every sample (the batch equivalent of `rls-varx`, which it matches
to 1 um), then splits that predictor's error by how fast the heart moves and by where
in the cycle it is, and bounds the depth noise from both sides.
"""

import argparse
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
RATE = 25.0  # Hz
WARMUP = int(5 * RATE)  # samples left out of the scores, as `armc predict`
LAMBDA = np.exp(-1 / (20.0 * RATE))  # memory 20 s, as armc's default


def load():
    d = np.genfromtxt(ROOT / "models" / "phantom_25hz.csv", delimiter=",", names=True)
    return np.array([d[n] for n in d.dtype.names[1:]]).T  # 750 x 12, mm


def regressors(x, lags, chans):
    n = len(x)
    cols = [np.roll(x[:, c], l) for l in lags for c in chans]
    return np.column_stack(cols + [np.ones(n)])


def varx_online(x, taps=33, ridge=1.0):
    """One-step errors of the weighted ridge VARX, on line (NaN before the warm-up)."""
    a = regressors(x, range(1, taps + 1), range(x.shape[1]))
    n = a.shape[1]
    r, q = np.zeros((n, n)), np.zeros((n, 3))
    e = np.full((len(x), 3), np.nan)
    for k in range(taps, len(x)):
        if k >= WARMUP:
            w = np.linalg.solve(r + ridge * np.eye(n), q)
            e[k] = x[k, :3] - a[k] @ w
        r = LAMBDA * r + np.outer(a[k], a[k])
        q = LAMBDA * q + np.outer(a[k], x[k, :3])
    return e


def rms(v):
    return float(np.sqrt(np.mean(v * v)))


def depth_noise_bound(x, reach=2, fit=0.7):
    """z of the POI from the three other points at k - reach .. k + reach (two-sided,
    so not a forecast): fitted on the first `fit`, scored on the rest. The residual
    holds the POI's own depth noise and whatever the neighbours do not explain, so it
    bounds the noise from above."""
    n = len(x)
    a = regressors(x, range(-reach, reach + 1), range(3, x.shape[1]))
    s = int(fit * n)
    lo, hi = reach, n - reach
    w = np.linalg.solve(a[lo:s].T @ a[lo:s] + 1e-2 * np.eye(a.shape[1]), a[lo:s].T @ x[lo:s, 2])
    return rms(x[s:hi, 2] - a[s:hi] @ w)


def gated_online(x, groups, bins, delta, gate):
    """The correlated RLS split by where in the cycle the newest sample is: one filter
    per phase bin, each sample updating the two bins around its phase with weights
    (1 - f, f). `groups` are (channels, lags) pairs: the regressor holds each group's
    channels at its lags, and a bias. `gate` is "oracle" (t / 16.786 samples, the period
    that folds the whole record most smoothly: not causal) or "plane" (the angle of the
    dominant axis in its position-velocity plane, normalized by running spreads: causal,
    no period). One bin is the ungated RLS."""
    span = max(max(lags) for _, lags in groups)
    n = sum(len(lags) * len(chans) for chans, lags in groups) + 1
    ps = [np.eye(n) / delta for _ in range(bins)]
    ws = [np.zeros((n, 3)) for _ in range(bins)]
    # 20 s in each bin's own updates (a bin sees about 2 / bins of the samples)
    lam = LAMBDA if bins == 1 else np.exp(-1 / (20.0 * RATE * 2.0 / bins))
    mean, cov, ss, vs = x[0, :3].copy(), np.eye(3) * 1e-6, 1e-6, 1e-6
    e = np.full((len(x), 3), np.nan)
    for k in range(span, len(x)):
        y = x[k - 1, :3]
        mean += (y - mean) / (0.7 * RATE)
        cov += (np.outer(y - mean, y - mean) - cov) / (0.5 * RATE)
        if gate == "oracle":
            phase = (k / 16.786) % 1.0
        else:
            d = np.linalg.eigh(cov)[1][:, -1]
            s, v = d @ (y - mean), d @ (y - x[k - 2, :3])
            ss += (s * s - ss) / (0.5 * RATE)
            vs += (v * v - vs) / (0.5 * RATE)
            phase = np.arctan2(v / np.sqrt(vs), s / np.sqrt(ss)) / (2 * np.pi) % 1.0
        u = phase * bins
        b0, f = int(u) % bins, u - int(u)
        pair = [(b0, 1 - f), ((b0 + 1) % bins, f)] if bins > 1 else [(0, 1.0)]
        a = np.concatenate([x[k - l, list(ch)] for ch, lags in groups for l in lags] + [[1.0]])
        if k >= WARMUP:
            e[k] = x[k, :3] - sum(wb * (a @ ws[b]) for b, wb in pair)
        for b, wb in pair:
            if wb < 1e-9:
                continue
            aa, yy = a * np.sqrt(wb), x[k, :3] * np.sqrt(wb)
            pa = ps[b] @ aa
            g = pa / (lam + aa @ pa)
            ws[b] += np.outer(g, yy - aa @ ws[b])
            ps[b] = (ps[b] - np.outer(g, pa)) / lam
    return e


def spread(taps, span):
    """armc's `Lags::spread`: the first quarter of the taps dense, the rest evenly
    spaced back to `span`."""
    if taps >= span:
        return list(range(1, span + 1))
    d = -(-taps // 4)
    v = list(range(1, d + 1))
    for j in range(1, taps - d + 1):
        v.append(max(d + int(np.floor(j * (span - d) / (taps - d) + 0.5)), v[-1] + 1))
    return v


# The accuracy-cost frontier on the phantom: (what, groups, bins). Cost of an update is
# the number of P entries it touches, sectors updated x n^2, against the default
# (rls-correlated: 99 regressors and a bias here, one update) = 1.
POI, FURTHER, DEPTH = range(3), range(3, 12), [5, 8, 11]
CENTROID = range(12, 15)  # the further points' centroid, x / y / z (added by frontier())
FRONTIER = [
    ("POI, 33 taps (rls-correlated)", [(POI, range(1, 34))], 1),
    ("POI and further points, 33 taps (rls-varx)", [(range(12), range(1, 34))], 1),
    ("POI, 25 taps over 40, gated", [(POI, spread(25, 40))], 8),
    ("POI, 33 taps, gated (rls-gated on the POI)", [(POI, range(1, 34))], 8),
    ("POI 33 taps, further points 1 tap, gated", [(POI, range(1, 34)), (FURTHER, [1])], 8),
    ("POI and further points, 6 taps, gated", [(range(12), range(1, 7))], 8),
    ("POI and further points, 12 taps, gated", [(range(12), range(1, 13))], 8),
    ("POI 33 taps, further depths (z) 11 over 33, gated", [(POI, range(1, 34)), (DEPTH, spread(11, 33))], 8),
    ("POI 33 taps, further depths (z) 33 taps, gated", [(POI, range(1, 34)), (DEPTH, range(1, 34))], 8),
    ("POI and further points, 33 taps, gated (rls-gated)", [(range(12), range(1, 34))], 8),
    ("POI 4 taps, further points' centroid 25 taps, gated (rls-surface)",
     [(POI, range(1, 5)), (CENTROID, range(1, 26))], 8),
]


def frontier(x):
    """Each structure's on-line 40 ms error (RLS, P(0) = I, the causal gate) and cost."""
    x = np.column_stack([x] + [x[:, [3 + a, 6 + a, 9 + a]].mean(axis=1) for a in range(3)])
    print("accuracy against cost of an update (RLS, P(0) = I, 8 sectors where gated):")
    print("  structure                                                          n    updates  cost  40 ms, mm")
    for what, groups, bins in FRONTIER:
        n = sum(len(lags) * len(ch) for ch, lags in groups) + 1
        s = 1 if bins == 1 else 2
        e = gated_online(x, groups, bins, 1.0, "plane")
        ok = ~np.isnan(e[:, 0])
        print(f"  {what:66s} {n:3d}  {s}        {s * n * n / 100 ** 2:4.1f}  "
              f"{rms(np.sqrt(np.sum(e[ok] ** 2, axis=1))):.3f}")


def surface(x):
    """`rls-surface`'s choices: the POI's taps, the centroid's taps and the prior, each
    around armc's (4, 25, P(0) = 3.3 I: delta 0.3 here), gated, on line at 40 ms."""
    x = np.column_stack([x] + [x[:, [3 + a, 6 + a, 9 + a]].mean(axis=1) for a in range(3)])
    print("rls-surface's choices (gated, on line, 40 ms, mm):")
    for p, q, delta in [(3, 25, 0.3), (4, 25, 0.3), (5, 25, 0.3), (4, 20, 0.3), (4, 30, 0.3),
                        (4, 25, 1.0), (4, 25, 0.1)]:
        e = gated_online(x, [(POI, range(1, p + 1)), (CENTROID, range(1, q + 1))], 8, delta,
                         "plane")
        ok = ~np.isnan(e[:, 0])
        print(f"  POI {p} taps, centroid {q} taps, P(0) = {1 / delta:4.1f} I: "
              f"{rms(np.sqrt(np.sum(e[ok] ** 2, axis=1))):.4f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--gated", action="store_true", help="also the cycle-gated prototypes")
    ap.add_argument("--frontier", action="store_true",
                    help="also accuracy against cost over structures, ~10 s")
    ap.add_argument("--surface", action="store_true",
                    help="also rls-surface's taps and prior, ~5 s")
    args = ap.parse_args()
    x = load()
    e = varx_online(x)
    ok = ~np.isnan(e[:, 0])
    eu = np.sqrt(np.sum(e[ok] ** 2, axis=1))
    print(f"VARX (33 taps x 12 channels, ridge 1, lambda {LAMBDA:.6f}), on line, 40 ms: "
          f"{rms(eu):.3f} mm (x / y / z {rms(e[ok, 0]):.3f} / {rms(e[ok, 1]):.3f} / {rms(e[ok, 2]):.3f})")
    ez = e[ok, 2]
    dz = np.abs(x[:, 2] - np.roll(x[:, 2], 1))[ok]
    edges = np.quantile(dz, [0, 0.25, 0.5, 0.75, 0.9, 1.0])
    print("its depth (z) error by how far z moves in the 40 ms (quantiles of |dz|):")
    print("  |dz| mm        share of samples  RMS z error  share of the z MSE")
    for lo, hi, q in zip(edges[:-1], edges[1:], [25, 25, 25, 15, 10]):
        s = (dz >= lo) & (dz <= hi)
        print(f"  {lo:4.2f} - {hi:4.2f}    {q:3d}%             {rms(ez[s]):.3f}        "
              f"{np.sum(ez[s] ** 2) / np.sum(ez ** 2):.2f}")
    for reach in (0, 1, 2):
        print(f"depth noise, upper bound (POI z from the others at k-{reach}..k+{reach}, "
              f"fitted on 70%, scored on 30%): {depth_noise_bound(x, reach):.3f} mm")
    if args.gated:
        for chans, taps, bins, delta, gate in [(range(3), 17, 1, 0.1, "plane"),
                                               (range(3), 17, 12, 1.0, "oracle"),
                                               (range(3), 17, 12, 1.0, "plane"),
                                               (range(12), 12, 8, 1.0, "plane")]:
            g = gated_online(x, [(chans, range(1, taps + 1))], bins, delta, gate)
            okg = ~np.isnan(g[:, 0])
            print(f"cycle-gated RLS, {len(chans)} channels x {taps} taps, {bins} bins, gate "
                  f"{gate}: {rms(np.sqrt(np.sum(g[okg] ** 2, axis=1))):.3f} mm")


    if args.frontier:
        frontier(x)
    if args.surface:
        surface(x)


if __name__ == "__main__":
    main()
