"""`geol1 bench control [--json FILE] [--no-map]`: the onboard 1 kHz tick, and the stability map.

Timings (one core, perf_counter_ns around each call, inputs cycling through a precomputed set of
attitudes so no branch is constant-folded):
  * l1_tick: `l1_fast.tick` = attitude L1 (implicit scheme) + the shared mixer `mix_fast`;
  * pd_tick: `pd.step_fast` + `mix_fast`;
  * numpy_baseline: the same L1 tick written straightforwardly in numpy (`l1.step` on 3x3 arrays,
    the readable reference implementation, + `geol1.vehicle.mix`), measured in the same run.
Stability map: Gamma in {1e2, 1e4, 1e6, 1e8} x tick in {0.1, 0.25, 0.5, 1, 2} ms x scheme in
{euler, semi_implicit (10 sub-steps), implicit, pwc}: a 0.1 s closed-loop attitude run with the
plant (RK4 at the tick, ZOH moment), Case I's uncertainty (m_a = 0.5 kg at [0.2, 0.2, 0.2] m,
theta_t = [0.95, 0.25, -0.5] N m), the true model at 60 deg roll, the reference model started 20 deg
apart. "stable" = everything finite, |Omega| < 50 rad/s and |e_Omega_tilde| < 5 rad/s over the
run, Psi_tilde(end) < Psi_tilde(0), and over the last third of the run the estimate neither
rides the projection bound (|theta_hat| < 0.99 theta_max) nor rings more than in the middle third
(max per-tick change |theta_hat_k - theta_hat_k-1| not growing): the discrete projection keeps
even a divergent explicit update bounded, so boundedness alone would hide an instability, while
the fast mode's own ringing (damping ~0.002, which symplectic sub-stepping preserves and the
implicit scheme damps) must decay, not vanish. A run stops once it has failed.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

GAMMAS = (1e2, 1e4, 1e6, 1e8)
TICKS = (1e-4, 2.5e-4, 5e-4, 1e-3, 2e-3)
SCHEMES = ("euler", "semi_implicit", "implicit", "pwc")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="write the results as JSON")
    parser.add_argument("--no-map", action="store_true", help="skip the stability map")
    parser.add_argument("--n", type=int, default=20000, help="ticks timed per variant")
    parser.add_argument("--map-T", type=float, default=0.1, help="stability map run length (s)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the stability map")


def _stats(ns: list[int]) -> tuple[float, float]:
    ns = sorted(ns)
    med = ns[len(ns) // 2] / 1e3
    p99 = ns[min(len(ns) - 1, int(math.ceil(0.99 * len(ns))) - 1)] / 1e3
    return med, p99


def _inputs(n: int):
    import numpy as np

    from geol1.so3 import exp

    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        R = exp(rng.normal(size=3) * 0.5)
        R_d = exp(rng.normal(size=3) * 0.5)
        out.append((R, rng.normal(size=3), R_d, rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.1))
    return out


def time_ticks(n: int) -> dict:
    import numpy as np

    from geol1.onboard.attitude import l1, l1_fast, pd
    from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef
    from geol1.vehicle import Vehicle, mix

    veh = Vehicle()
    g = l1.L1Gains()
    dt = 1e-3
    c = l1_fast.compile_gains(g, veh.J, dt)
    ins = _inputs(256)
    flat_ins = [tuple(tuple(np.asarray(a).reshape(-1).tolist()) for a in z) for z in ins]
    f = veh.m * veh.g
    pc = time.perf_counter_ns
    # L1 fast tick, interleaved with the numpy baseline (every 10th tick) so that both see the
    # same machine load: the readable l1.step on 3x3 arrays + numpy mixer
    x = l1_fast.state_from(l1.init(ins[0][0]))
    x0 = x
    s = l1.init(ins[0][0])
    s0 = s
    J, J_inv = veh.J, veh.J_inv
    ns, ns_np = [], []
    tick = l1_fast.tick
    for k in range(n):
        R, W, Rd, Wd, dWd = flat_ins[k & 255]
        t0 = pc()
        x, T, M, ok = tick(x, R, W, Rd, Wd, dWd, f, c, veh)
        ns.append(pc() - t0)
        if k % 10 == 0:
            Ra, Wa, Rda, Wda, dWda = ins[k & 255]
            t0 = pc()
            s, Mn, _ = l1.step(s, AttitudeMeas(Ra, Wa), AttitudeRef(Rda, Wda, dWda), g, J, dt, J_inv)
            Tn = mix(f, Mn, veh)
            ns_np.append(pc() - t0)
        if k & 255 == 255:
            x, s = x0, s0  # keep the states bounded on random inputs
    l1_med, l1_p99 = _stats(ns)
    np_med, np_p99 = _stats(ns_np)
    # PD tick
    Jf = c.J
    ns = []
    from geol1.vehicle import mix_fast

    step_fast = pd.step_fast
    kR, kO = pd.PDGains().k_R, pd.PDGains().k_Omega
    for k in range(n):
        R, W, Rd, Wd, dWd = flat_ins[k & 255]
        t0 = pc()
        M, ok = step_fast(R, W, Rd, Wd, dWd, kR, kO, Jf)
        T = mix_fast(f, M[0], M[1], M[2], veh)
        ns.append(pc() - t0)
    pd_med, pd_p99 = _stats(ns)
    return {
        "l1_tick_us_median": l1_med, "l1_tick_us_p99": l1_p99,
        "pd_tick_us_median": pd_med, "pd_tick_us_p99": pd_p99,
        "numpy_baseline_us_median": np_med, "numpy_baseline_us_p99": np_p99,
        "numpy_over_fast_ratio": np_med / l1_med, "ticks_timed": n, "numpy_ticks_timed": len(ns_np),
    }


def stable_run(scheme: str, Gamma: float, dt: float, T_end: float) -> bool:
    """One short closed-loop run of the map (see module docstring)."""
    import numpy as np

    from geol1.onboard.attitude import l1
    from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef
    from geol1.sim_plant.dynamics import PlantParams
    from geol1.sim_plant.integrator import rk4_step
    from geol1.so3 import Psi, euler_zyx_to_R
    from geol1.tools.simulate import attitude_derivative
    from geol1.vehicle import AddedMass, Vehicle

    p = PlantParams(Vehicle(), AddedMass(0.5, np.array([0.2, 0.2, 0.2])))
    theta_t = np.array([0.95, 0.25, -0.5])
    g = l1.L1Gains(Gamma=Gamma, scheme=scheme, substeps=10)
    J, J_inv = p.vehicle.J, p.vehicle.J_inv
    R = euler_zyx_to_R(math.radians(60), 0.0, 0.0)
    Om = np.zeros(3)
    s = l1.init(euler_zyx_to_R(math.radians(40), 0.0, 0.0))
    ref = AttitudeRef.hold(np.eye(3))
    Psi_t0 = float(Psi(s.R_hat, R))
    n = int(round(T_end / dt))
    ring_mid = ring_end = 0.0
    with np.errstate(all="ignore"):
        for k in range(n):
            th_prev = s.theta_hat
            s, M, tel = l1.step(s, AttitudeMeas(R, Om), ref, g, J, dt, J_inv)
            d = float(np.linalg.norm(s.theta_hat - th_prev))
            if 3 * k >= 2 * n:
                ring_end = max(ring_end, d)
                if np.linalg.norm(s.theta_hat) >= 0.99 * g.theta_max:
                    return False
            elif 3 * k >= n:
                ring_mid = max(ring_mid, d)

            def F(t, y, M=M):
                return attitude_derivative(y[0], y[1], M, theta_t, p)

            R, Om = rk4_step(F, 0.0, (R, Om), dt, (0,))
            if not (np.all(np.isfinite(R)) and np.all(np.isfinite(Om)) and np.all(np.isfinite(s.Omega_hat))):
                return False
            if np.linalg.norm(Om) > 50.0 or np.linalg.norm(tel.e_Omega_tilde) > 5.0:
                return False
    return bool(Psi(s.R_hat, R) < Psi_t0 and ring_end <= ring_mid + 1e-9)


def _cell(args):
    return stable_run(*args)


def stability_map(T_end: float, workers: int = 1) -> dict:
    """scheme -> Gamma -> tick -> stable?; the 80 short runs are spread over `workers` processes."""
    cells = [(scheme, G, dt, T_end) for scheme in SCHEMES for G in GAMMAS for dt in TICKS]
    # the slowest cells (many ticks, sub-steps) first, for a balanced pool
    order = sorted(range(len(cells)), key=lambda i: -(cells[i][3] / cells[i][2]) *
                   (10 if cells[i][0] == "semi_implicit" else 1))
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as ex:
            res = dict(zip(order, ex.map(_cell, [cells[i] for i in order])))
    else:
        res = {i: _cell(cells[i]) for i in order}
    out: dict = {}
    for i, (scheme, G, dt, _) in enumerate(cells):
        out.setdefault(scheme, {}).setdefault(f"{G:.0e}", {})[f"{dt * 1e3:g}ms"] = res[i]
    return out


def print_map(m: dict) -> None:
    head = "scheme         Gamma  " + " ".join(f"{dt * 1e3:>7g}ms" for dt in TICKS)
    print(head)
    for scheme, rows in m.items():
        for G, row in rows.items():
            cells = " ".join(f"{'stable' if v else 'UNSTBL':>9}" for v in row.values())
            print(f"{scheme:<14} {G:>6} {cells}")


def run(args: argparse.Namespace) -> int:
    if args.n < 10 or not args.map_T > 0 or args.workers < 1:
        raise ValueError(f"--n must be >= 10, --map-T > 0 s and --workers >= 1, got {args.n}, {args.map_T}, {args.workers}")
    if args.json and not Path(args.json).resolve().parent.is_dir():
        raise ValueError(f"--json {args.json}: no such directory")  # (found only after the whole run)
    res = time_ticks(args.n)
    print(f"onboard L1 tick (attitude L1 + mixer, float fast path): median {res['l1_tick_us_median']:.1f} us, "
          f"p99 {res['l1_tick_us_p99']:.1f} us")
    print(f"geometric PD tick (+ mixer):                          median {res['pd_tick_us_median']:.1f} us, "
          f"p99 {res['pd_tick_us_p99']:.1f} us")
    print(f"numpy baseline of the same L1 tick (l1.step + mix):    median {res['numpy_baseline_us_median']:.1f} us, "
          f"p99 {res['numpy_baseline_us_p99']:.1f} us")
    print(f"ratio numpy / fast: {res['numpy_over_fast_ratio']:.1f}x  (goal: L1 tick median <= 50 us)")
    if not args.no_map:
        t0 = time.perf_counter()
        m = stability_map(args.map_T, args.workers)
        res["stability_map"] = m
        res["stability_map_seconds"] = time.perf_counter() - t0
        print(f"\nstability map ({args.map_T:g} s closed-loop runs, Case I uncertainty; "
              f"{res['stability_map_seconds']:.0f} s):")
        print_map(m)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
        print(f"\nwrote {args.json}")
    return 0
