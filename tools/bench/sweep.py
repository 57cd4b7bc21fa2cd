"""`geol1 bench sweep [--json FILE] [--quick] [--sample K] [--seed N] [--workers W]`.

Times the Euler-vs-geometric sweep (fig:evsg1; 2 x 4,107 runs of 3 s) as `geol1 reproduce sweep`
runs it (batched arrays through `tools.simulate.run_attitude`: per controller every m_a in one
state via `simulate.PlantBatch`, the grid's rows split into one chunk per worker process), then, in the same process, runs K grid points per
controller one at a time through the same code with unbatched (3, 3) inputs — "the scalar code
in a loop" — and extrapolates that loop to the whole grid. The speed-up is extrapolated loop time
/ batched wall time. The same K points double as a differential check: batched Psi(3 s) must
equal the scalar Psi(3 s) (reported as the largest absolute difference).
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    p.add_argument("--quick", action="store_true", help="the coarse --quick grid instead of 37 x 37 x 3")
    p.add_argument("--sample", type=int, default=3, help="grid points per controller run one at a time")
    p.add_argument("--seed", type=int, default=0, help="picks the sampled grid points")
    p.add_argument("--workers", type=int, default=None, help="processes for the batched sweep")


def run(args: argparse.Namespace) -> int:
    import json
    import os
    import time

    import numpy as np

    from geol1.tools.reproduce.config import load_case
    from geol1.tools.reproduce.runs import Progress, sweep_grid_runs, sweep_point

    case = load_case("sweep")
    s = case.settings
    grid = s.grid(args.quick)
    T = case.scenario.duration
    workers = s.workers if args.workers is None else args.workers
    n = len(s.m_a) * grid.size**2
    print(f"batched: {len(s.controllers)} x {n} runs of {T:g} s ({s.semantics}, step {s.dt:g} s) "
          f"on {workers} processes ...", flush=True)
    t0 = time.perf_counter()
    psi = sweep_grid_runs(case, grid, T, workers, Progress("bench sweep", len(s.m_a) * len(s.controllers)))
    wall = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    loop_s: list[float] = []
    diffs: list[float] = []
    points = []
    for key in s.controllers:
        for _ in range(max(1, args.sample)):
            a = int(rng.integers(len(s.m_a)))
            i, j = (int(v) for v in rng.integers(grid.size, size=2))
            t1 = time.perf_counter()
            p = sweep_point(case, key, s.m_a[a], float(grid[i]), float(grid[j]), T)
            loop_s.append(time.perf_counter() - t1)
            b = float(psi[key][a, i, j])
            d = abs(p - b) if (np.isfinite(p) and np.isfinite(b)) else (0.0 if np.isnan(p) == np.isnan(b) else float("inf"))
            diffs.append(d)
            points.append({"controller": key, "m_a": s.m_a[a], "phi_deg": float(grid[i]),
                           "phi_hat_deg": float(grid[j]), "psi_scalar": p, "psi_batched": b})
    per_run = float(np.mean(loop_s))
    loop_total = per_run * n * len(s.controllers)
    out = {
        "runs_per_controller": n,
        "controllers": list(s.controllers),
        "semantics": s.semantics,
        "step_s": s.dt,
        "workers": workers,
        "cpu_count": os.cpu_count(),
        "batched_wall_s": round(wall, 2),
        "scalar_run_s_mean": round(per_run, 3),
        "scalar_loop_extrapolated_s": round(loop_total, 1),
        "speedup": round(loop_total / wall, 1),
        "differential_max_abs_diff": max(diffs),
        "differential_points": points,
        "target_wall_s": 60.0,
    }
    print(f"batched sweep: {wall:.1f} s wall for {len(s.controllers)} x {n} runs "
          f"(target <= 60 s for the full grid)")
    print(f"scalar loop:   {per_run:.2f} s per run on {len(loop_s)} sampled runs -> "
          f"{loop_total:.0f} s extrapolated to {len(s.controllers) * n} runs")
    print(f"speed-up:      {loop_total / wall:.0f}x")
    print(f"batched == scalar on the sample: max |Psi_b - Psi_s| = {max(diffs):.3g}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0
