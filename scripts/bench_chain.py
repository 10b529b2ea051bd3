"""Speed of the vectorized closed-chain solve (``LoaderModel.solve_batch``) against the
per-sample loop of the position detector.

On a smooth trajectory of the boom and tool carrier (``-n`` samples, default 4000, covering most
of the J1/J2 ranges) it times

- the per-sample loop: ``solve(φ_BM, φ_4, check_limits=False)``, ``strokes(…, q=q)`` and
  ``function_levers(q)`` per sample, as ``PositionDetector.update`` calls them;
- the batch: ``solve_batch`` + ``strokes_batch`` + ``function_levers_batch``;
- the one-off build of the warm-start table (on a fresh model, first batch call),

and prints samples/s, the speed-up and the largest deviation of the batch from the loop.

Run ``python scripts/bench_chain.py`` (``--machine urdf/wheel_loader_zbar.urdf`` for the
second machine).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dynweisys.model import LoaderModel


def trajectory(lm: LoaderModel, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Lift, tilt and lower: a smooth (φ_BM, φ_4) trajectory over most of the joint ranges [rad]."""
    (lo1, hi1), (lo2, hi2) = lm.limits[lm.spec.j1], lm.limits[lm.spec.j2]
    t = np.linspace(0.0, 1.0, n)
    pb = lo1 + (hi1 - lo1) * (0.5 - 0.45 * np.cos(2 * np.pi * t))
    p4 = lo2 + (hi2 - lo2) * (0.5 + 0.4 * np.sin(3 * np.pi * t))
    return pb, p4


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--machine", default=None, help="machine URDF (default: the bundled reference loader)")
    ap.add_argument("-n", type=int, default=4000, help="samples of the trajectory (default 4000)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs (default 3)")
    args = ap.parse_args(argv)

    builds = []
    for _ in range(args.repeat):
        fresh = LoaderModel(args.machine)
        t0 = time.perf_counter()
        fresh._warm_table()
        builds.append(time.perf_counter() - t0)
    ga, gb, table = fresh._table
    lm = LoaderModel(args.machine)
    pb, p4 = trajectory(lm, args.n)
    lm.solve_batch(pb[:2], p4[:2])  # builds the table (timed above)

    def loop():
        qs, st, lev = [], [], []
        for a, b in zip(pb, p4, strict=True):
            q = lm.solve(float(a), float(b), check_limits=False)
            s = lm.strokes(float(a), float(b), q=q)
            qs.append(q)
            st.append([s[f] for f in lm.functions])
            lev.append(lm.function_levers(q))
        return np.array(qs), np.array(st), np.array(lev)

    def batch():
        q, ok = lm.solve_batch(pb, p4)
        s = lm.strokes_batch(q)
        return q, ok, np.column_stack([s[f] for f in lm.functions]), lm.function_levers_batch(q)

    def solve_only():
        return lm.solve_batch(pb, p4)

    t_loop, (q_l, s_l, lev_l) = best_of(loop, args.repeat)
    t_batch, (q_b, ok, s_b, lev_b) = best_of(batch, args.repeat)
    t_solve, _ = best_of(solve_only, args.repeat)
    n = args.n
    print(f"machine {lm.spec.name}: {n} samples of a smooth trajectory, best of {args.repeat}")
    print(f"  warm-start table: {ga.size} x {gb.size} nodes "
          f"({np.isnan(table[..., 0]).sum()} do not assemble), build {min(builds) * 1e3:.0f} ms "
          f"(max {max(builds) * 1e3:.0f} ms)")
    print(f"  per-sample loop (solve + strokes + function_levers): {n / t_loop:10.0f} samples/s "
          f"({t_loop / n * 1e3:.3f} ms/sample)")
    print(f"  solve_batch + strokes_batch + levers_batch:         {n / t_batch:10.0f} samples/s "
          f"({t_batch * 1e3:.1f} ms in all)  speed-up {t_loop / t_batch:.0f}x")
    print(f"  solve_batch alone:                                  {n / t_solve:10.0f} samples/s")
    print(f"  rows assembled {ok.sum()}/{n}; max |batch - loop|: q {np.max(np.abs(q_b - q_l)):.2e}, "
          f"strokes {np.max(np.abs(s_b - s_l)):.2e} m, levers {np.max(np.abs(lev_b - lev_l)):.2e} m/rad")


if __name__ == "__main__":
    main()
