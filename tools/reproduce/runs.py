"""The four cases of `geol1 reproduce`: run the simulations, measure, draw, check the claims.

All simulation goes through `geol1.tools.simulate` (the control core's two execution semantics);
nothing here integrates a plant or evaluates a control law itself. Independent runs are spread
over worker processes (`parallel`), the sweep's grid is run as batched (N, 3, 3) arrays.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from geol1.config import to_dict
from geol1.tools.reproduce import claims as cl
from geol1.tools.reproduce import metrics as mt
from geol1.tools.reproduce.config import Case
from geol1.tools.reproduce.report import CaseResult
from geol1.tools.reproduce.series import get, has

SWEEP_LAWS = {"geometric_l1": "l1", "euler_l1": "euler_l1"}
HEARTBEAT_S = 20.0  # s between "still going" lines while long runs are in flight


# --- progress and parallel runs ------------------------------------------------------------------


class Progress:
    """One line per finished unit of work on stderr: `[case] i/n what (elapsed s)`."""

    def __init__(self, case: str, total: int, stream=None, quiet: bool = False):
        self.case, self.total, self.done = case, total, 0
        self.t0 = time.perf_counter()
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet

    def heartbeat(self, running: int) -> None:
        if not self.quiet:
            el = time.perf_counter() - self.t0
            print(f"[{self.case}] ... {running} run(s) still going ({el:.0f} s)", file=self.stream, flush=True)

    def tick(self, what: str) -> None:
        self.done += 1
        if not self.quiet:
            el = time.perf_counter() - self.t0
            print(f"[{self.case}] {self.done}/{self.total} {what} ({el:.1f} s)", file=self.stream, flush=True)


def parallel(fn: Callable[[Any], Any], jobs: list[Any], workers: int,
             progress: Progress | None = None, label: Callable[[Any], str] = str) -> list[Any]:
    """[fn(j) for j in jobs], over `workers` forked processes when > 1; order kept."""
    workers = max(1, min(int(workers), len(jobs), os.cpu_count() or 1))
    out: list[Any] = [None] * len(jobs)
    if workers == 1:
        for i, j in enumerate(jobs):
            out[i] = fn(j)
            if progress:
                progress.tick(label(j))
        return out
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    with ctx.Pool(workers) as pool:
        it = pool.imap_unordered(_indexed, [(fn, i, j) for i, j in enumerate(jobs)])
        left = len(jobs)
        while left:
            try:
                i, r = it.next(timeout=HEARTBEAT_S)
            except mp.TimeoutError:
                if progress:
                    progress.heartbeat(left)
                continue
            out[i] = r
            left -= 1
            if progress:
                progress.tick(label(jobs[i]))
    return out


def _indexed(arg):
    fn, i, j = arg
    return i, fn(j)


# --- Case I / II -----------------------------------------------------------------------------------


def circle_job(job: tuple[Case, str, float, bool]) -> Any:
    """One full-loop circle run: (case, controller key, horizon s, quick) -> recorded Series."""
    from geol1.tools import simulate

    case, key, T, quick = job
    s = case.settings.for_horizon(T, quick)
    pc = case.plant_config()
    p = case.plant_params()
    law = "pd" if key == "pd" else "l1"
    semantics = "discrete" if key == "l1_discrete" else "continuous"
    h = s.dt_continuous if semantics == "continuous" else s.tick_discrete
    if key == "pd" and s.dt_continuous_pd > 0:
        h = max(h, s.dt_continuous_pd)
    from geol1.onboard.attitude import l1

    st0 = pc.initial.plant_state()
    # the reference model starts apart from the true model (eq:R_ref, eq:Om_ref), at rest
    s0 = l1.init(_R_from_deg(s.R_hat_attitude_deg), np.zeros(3)) if law == "l1" else None
    return simulate.run_full(
        law,
        case.trajectory(),
        x0=st0.x, v0=st0.v, R0=st0.R, Omega0=st0.Omega,
        s0=s0,
        plant=p,
        pos_gains=case.position_gains(),
        theta_t=pc.disturbance,
        T_end=T,
        semantics=semantics,
        h=h,
        dt_ctrl=s.tick_discrete,
        log_dt=s.log_dt,
    )


def _R_from_deg(deg: Any) -> np.ndarray:
    from geol1.so3 import euler_zyx_to_R

    r, p, y = np.deg2rad(np.asarray(deg, dtype=float))
    return euler_zyx_to_R(r, p, y)


def circle_metrics(tr: Any, s: Any, key: str) -> dict[str, Any]:
    """metrics.json entry of one circle run (see CircleSettings for the windows)."""
    t, x, x_d, Psi = get(tr, "t"), get(tr, "x"), get(tr, "x_d"), get(tr, "Psi")
    rule: mt.DivergenceRule = replace(s.divergence, final_window=s.final_window)
    div, why = rule.verdict(t, x, x_d, Psi)
    m: dict[str, Any] = {"diverged": div, "diverged_reason": why}
    m["psi_final"] = mt.window_mean(t, Psi, s.final_window)
    m["psi_end"] = float(Psi[-1])
    w = mt.window(t, s.rms_window)
    m["psi_max_last_5s"] = float(np.max(Psi[w])) if mt.all_finite(Psi[w]) else None
    m["pos_err_rms_last_5s"] = mt.rms_norm(t, x - x_d, s.rms_window)
    if key != "pd":
        m["psi_tilde_final"] = mt.window_mean(t, get(tr, "Psi_tilde"), s.final_window)
        m["psi_hat_final"] = mt.window_mean(t, get(tr, "Psi_hat"), s.final_window)
        m["e_Omega_tilde_final"] = mt.window_mean(t, get(tr, "e_Omega_tilde_norm"), s.final_window)
        th, th_f = get(tr, "theta"), get(tr, "theta_f")
        m["theta_filtered_err_rms"] = mt.rms_norm(t, th_f - th, s.theta_window)
        m["theta_rms"] = mt.rms_norm(t, th, s.theta_window)
        pt = get(tr, "Psi_tilde")
        m["psi_tilde_below_1e-3_from_s"] = _settled_from(t, pt, 1e-3)
    m["e_Omega_final"] = mt.window_mean(t, get(tr, "e_Omega_norm"), s.final_window)
    return m


def _settled_from(t: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """Time after which y stays below level (None if it ends above)."""
    above = ~(np.asarray(y) <= level)
    if above[-1]:
        return None
    if not np.any(above):
        return float(t[0])
    return float(t[len(t) - int(np.argmax(above[::-1]))])


def circle_jobs(case: Case, quick: bool) -> list[tuple[Case, str, float, bool]]:
    """The case's runs, costliest first (continuous L1, continuous PD, discrete L1)."""
    T = case.duration(quick)
    rank = {"l1": 0, "pd": 1, "l1_discrete": 2}
    return [(case, k, T, quick) for k in sorted(case.settings.controllers, key=lambda k: rank[k])]


def circle_traces(cases: list[Case], quick: bool, workers: int, quiet: bool = False) -> dict[tuple[str, str], Any]:
    """Run the circle jobs of several cases in one process pool: (case name, key) -> Series."""
    jobs = [j for c in cases for j in circle_jobs(c, quick)]
    jobs.sort(key=lambda j: {"l1": 0, "pd": 1, "l1_discrete": 2}[j[1]])
    if not quiet:
        print(f"[{'+'.join(c.name for c in cases)}] {len(jobs)} full-loop runs of "
              f"{', '.join(sorted({f'{j[2]:g} s' for j in jobs}))} on {workers} processes", file=sys.stderr, flush=True)
    prog = Progress("+".join(c.name for c in cases), len(jobs), quiet=quiet)
    res = parallel(circle_job, jobs, workers, prog, label=lambda j: f"{j[0].name} {j[1]}")
    return {(j[0].name, j[1]): r for j, r in zip(jobs, res)}


def run_circle(case: Case, out_dir: Path, *, quick: bool = False, seed: int = 0,
               workers: int = 2, quiet: bool = False, traces: dict | None = None) -> CaseResult:
    """Case I (`case1`) or Case II (`case2`): L1 (continuous, discrete 1 kHz) vs PD, full loop.

    `traces`: runs already made by `circle_traces` (then only metrics, figures and claims here).
    """
    from geol1.tools.reproduce.figures import circle_figures

    t0 = time.perf_counter()
    T = case.duration(quick)
    s = case.settings.for_horizon(T, quick)
    keys = list(s.controllers)
    if traces is None or not all((case.name, k) in traces for k in keys):
        traces = circle_traces([case], quick, workers, quiet)
    tr = {k: traces[(case.name, k)] for k in keys}
    m: dict[str, Any] = {
        "description": case.scenario.description,
        "duration_s": T,
        "quick": quick,
        "seed": seed,
        "divergence_rule": replace(s.divergence, final_window=s.final_window).describe(),
        "windows": {"psi_final": f"mean over the last {s.final_window:g} s",
                    "pos_err_rms_last_5s": f"RMS of |x - x_d| over the last {s.rms_window:g} s",
                    "theta_filtered_err_rms": f"RMS of |C(s)theta_hat - theta| over the last {s.theta_window:g} s"},
        "semantics": {"l1": f"continuous, joint RK4 at h = {s.dt_continuous:g} s",
                      "l1_discrete": f"discrete, {1 / s.tick_discrete:g} Hz tick, zero-order hold, plant RK4 at the tick",
                      "pd": f"continuous, RK4 at h = {max(s.dt_continuous, s.dt_continuous_pd):g} s"},
        "position_law": to_dict(case.position_gains()),
    }
    if case.name == "case2":
        m["disturbance_reading"] = (
            "eq:time_varying_theta read as theta_t(t) = 1/2 (cos t + 0.5 cos(3t + 0.23) + 0.5 cos(5t - 0.4) "
            "+ 0.5 cos(7t + 2.09)) * [1, 1, 1] N m: the unbalanced parenthesis closed at the end (1/2 scales all "
            "four terms) and the scalar applied equally on every body axis (sim_plant.disturbances.TimeVarying)")
    for k in keys:
        m[k] = circle_metrics(tr[k], s, k)
    tag = "b" if case.name == "case1" else "c"
    label = "Case I (constant disturbance)" if case.name == "case1" else "Case II (time-varying disturbance)"
    figs = circle_figures(tr, out_dir, tag, label)
    res = CaseResult(case.name, m, figs, cl.circle_claims(m, case.name), time.perf_counter() - t0)
    return res


# --- sweep -------------------------------------------------------------------------------------------


def sweep_job(job: tuple[Case, str, Any, np.ndarray, np.ndarray, float]) -> np.ndarray:
    """Batched runs of one controller: Psi(T) over m_a x phi(0) (rows) x phi_hat(0) (cols).

    job = (case, controller key, m_a, roll_true_deg (n,), roll_ref_deg (m,), T). m_a is one value
    (returns (n, m)) or a sequence of k values run in one batched state of shape (k, n, m) through
    `simulate.PlantBatch` (returns (k, n, m)).
    """
    from geol1.so3 import euler_zyx_to_R
    from geol1.tools import simulate

    case, key, m_a, roll_true, roll_ref, T = job
    law = SWEEP_LAWS[key]
    many = np.ndim(m_a) > 0
    m_as = [float(v) for v in np.atleast_1d(m_a)]
    PH, PHH = np.meshgrid(np.deg2rad(roll_true), np.deg2rad(roll_ref), indexing="ij")
    z = np.zeros_like(PH)
    shape = (len(m_as),) + PH.shape
    R0 = np.broadcast_to(euler_zyx_to_R(PH, z, z), shape + (3, 3)).copy()  # true model: roll phi(0)
    R_hat0 = np.broadcast_to(euler_zyx_to_R(PHH, z, z), shape + (3, 3))  # reference: phi_hat(0), at rest
    plant = simulate.PlantBatch(tuple(case.plant_params(v) for v in m_as))
    P = _sweep_run(case, law, R0, R_hat0, plant, T)
    return P if many else P[0]


def _sweep_run(case: Case, law: str, R0: np.ndarray, R_hat0: np.ndarray, plant: Any, T: float) -> np.ndarray:
    """Psi(T) of the sweep's attitude runs (desired roll = pitch = yaw = 0), NaN where non-finite."""
    from geol1.onboard.attitude import euler_l1, l1
    from geol1.tools import simulate

    s = case.settings
    gains = sweep_gains(case, law)
    s0 = l1.init(R_hat0) if law == "l1" else euler_l1.init(R_hat0, g=gains)
    ser = simulate.run_attitude(
        law, R0, np.eye(3), s0, gains=gains, plant=plant,
        theta_t=case.plant_config().disturbance,
        T_end=T, semantics=s.semantics, h=s.dt, dt_ctrl=s.dt, log_dt=T,
    )
    P = np.asarray(ser.Psi[-1], dtype=float)
    finite = np.isfinite(ser.R[-1]).all(axis=(-2, -1)) & np.isfinite(ser.Omega[-1]).all(axis=-1)
    return np.where(finite, P, np.nan)


def sweep_gains(case: Case, law: str) -> Any:
    """The sweep's gains: the paper's (L1Gains defaults) for both laws; the Euler law's reference
    model where the case file says (`[reproduce] euler_reference`)."""
    from geol1.onboard.attitude import euler_l1, l1

    if law == "l1":
        return l1.L1Gains()
    return euler_l1.EulerL1Gains(reference=case.settings.euler_reference)


def sweep_point(case: Case, key: str, m_a: float, roll_true: float, roll_ref: float, T: float) -> float:
    """The same run for a single grid point, through the scalar (unbatched) path: Psi(T)."""
    from geol1.so3 import euler_zyx_to_R

    R0 = euler_zyx_to_R(math.radians(roll_true), 0.0, 0.0)
    R_hat0 = euler_zyx_to_R(math.radians(roll_ref), 0.0, 0.0)
    return float(_sweep_run(case, SWEEP_LAWS[key], R0, R_hat0, case.plant_params(m_a), T))


def sweep_jobs(case: Case, grid: np.ndarray, T: float, workers: int) -> list[tuple]:
    """The sweep's batched jobs: per controller, every m_a in one state (`simulate.PlantBatch`),
    the phi(0) rows split into up to `workers` near-equal chunks of at least `min_runs_per_job`
    runs (below that a job's cost is numpy's per-call overhead, not its size), so each worker gets
    one chunk of each controller; the geometric law's chunks are handed out first."""
    s = case.settings
    order = sorted(s.controllers, key=lambda k: k != "geometric_l1")
    runs = len(s.m_a) * len(grid) ** 2
    n = max(1, min(int(workers), len(grid), runs // s.min_runs_per_job))
    chunks = [c for c in np.array_split(grid, n) if c.size]
    return [(case, k, tuple(float(v) for v in s.m_a), rows, grid, T) for k in order for rows in chunks]


def sweep_grid_runs(case: Case, grid: np.ndarray, T: float, workers: int,
                    progress: Progress | None = None) -> dict[str, np.ndarray]:
    """Psi(T) for every controller: key -> (n_m_a, n, n), from `sweep_jobs`."""
    s = case.settings
    jobs = sweep_jobs(case, grid, T, workers)
    res = parallel(sweep_job, jobs, workers, progress,
                   label=lambda j: f"{j[1]} phi(0) {j[3][0]:g}..{j[3][-1]:g} deg, all m_a "
                                   f"({len(j[2]) * len(j[3]) * len(j[4])} runs)")
    out = {k: np.zeros((len(s.m_a), len(grid), len(grid))) for k in s.controllers}
    for j, r in zip(jobs, res):
        i0 = int(np.searchsorted(grid, j[3][0]))
        out[j[1]][:, i0:i0 + len(j[3])] = r
    return out


def sweep_metrics(psi: dict[str, np.ndarray], grid: np.ndarray, m_a: Iterable[float],
                  rule: mt.FailureRule, sensitivity: Iterable[float], T: float) -> dict[str, Any]:
    """metrics.json of the sweep from Psi(T) arrays (n_m_a, n, n) per controller."""
    m_a = list(m_a)
    n = len(grid)
    m: dict[str, Any] = {"runs_per_controller": int(len(m_a) * n * n), "grid_deg": grid.tolist(),
                         "m_a": m_a, "failure_rule": rule.describe(T), "horizon_s": T}
    big = np.maximum.outer(grid, grid)  # max(phi(0), phi_hat(0)) per cell (deg)
    both_small = big < 45.0
    for k, P in psi.items():
        f = rule.failed(P)
        e: dict[str, Any] = {"failures": int(f.sum()), "failure_rule": rule.describe(T)}
        ok = ~f
        e["psi_3s_max"] = float(np.max(P[ok])) if np.any(ok) else None
        e["psi_3s_max_all"] = float(np.nanmax(P)) if np.any(np.isfinite(P)) else None
        e["nonfinite"] = int((~np.isfinite(P)).sum())
        e["failures_by_m_a"] = [int(f[i].sum()) for i in range(len(m_a))]
        e["failures_by_m_a_table"] = {f"{ma:g}": int(f[i].sum()) for i, ma in enumerate(m_a)}
        e["psi_3s_median_by_m_a"] = [float(np.median(P[i][ok[i]])) if np.any(ok[i]) else None
                                     for i in range(len(m_a))]
        e["psi_3s_max_by_m_a"] = [float(np.max(P[i][ok[i]])) if np.any(ok[i]) else None for i in range(len(m_a))]
        e["failures_both_below_45deg"] = int(np.sum(f & both_small[None]))
        fb = np.broadcast_to(big, f.shape)[f]
        e["failure_min_max_roll_deg"] = float(fb.min()) if fb.size else None
        e["diagonal_failures_m_a_0"] = int(np.trace(f[m_a.index(0.0)])) if 0.0 in m_a else None
        e["failures_at_threshold"] = {f"{th:g}": int(mt.FailureRule(th).failed(P).sum()) for th in sensitivity}
        m[k] = e
    return m


def run_sweep(case: Case, out_dir: Path, *, quick: bool = False, seed: int = 0,
              workers: int | None = None, quiet: bool = False) -> CaseResult:
    """fig:evsg1: Euler L1 vs geometric L1 over the initial-roll grid and m_a."""
    from geol1.tools.reproduce.figures import sweep_figure

    t0 = time.perf_counter()
    s = case.settings
    grid = s.grid(quick)
    T = case.scenario.duration
    workers = s.workers if workers is None else workers
    n_jobs = len(sweep_jobs(case, grid, T, workers))
    if not quiet:
        print(f"[sweep] {len(s.controllers)} controllers x {len(s.m_a) * len(grid) ** 2} runs of {T:g} s, "
              f"{s.semantics} semantics, {n_jobs} batched jobs on {workers} processes", file=sys.stderr, flush=True)
    psi = sweep_grid_runs(case, grid, T, workers, Progress("sweep", n_jobs, quiet=quiet))
    sim_s = time.perf_counter() - t0
    rule = mt.FailureRule(s.psi_fail)
    m = {"description": case.scenario.description, "quick": quick, "seed": seed,
         "semantics": f"{s.semantics}, step {s.dt:g} s", "workers": workers,
         "euler_l1_reference": s.euler_reference,
         **sweep_metrics(psi, grid, s.m_a, rule, s.psi_fail_sensitivity, T),
         "simulation_wall_s": round(sim_s, 2)}
    fig = sweep_figure(psi, {k: rule.failed(v) for k, v in psi.items()}, grid, list(s.m_a),
                       Path(out_dir) / "evsg1.png", s.psi_fail)
    np.savez_compressed(Path(out_dir) / "psi_3s.npz", grid_deg=grid, m_a=np.array(s.m_a),
                        **{k: v for k, v in psi.items()})
    return CaseResult("sweep", m, [fig], cl.sweep_claims(m), time.perf_counter() - t0)


# --- step ----------------------------------------------------------------------------------------------


def step_job(job: tuple[Case, str, float | None, float | None, float]) -> Any:
    """One attitude-only step run: (case, law, k_I (PID) or None, M_max or None, T) -> Series."""
    from geol1.onboard.attitude import pid
    from geol1.tools import simulate

    case, law, k_I, M_max, T = job
    s = case.settings
    gains = pid.PIDGains(k_I=float(k_I)) if law == "pid" else None
    return simulate.run_attitude(
        law, np.eye(3), _R_from_deg(s.target_deg), None, gains=gains,
        plant=case.plant_params(), theta_t=case.plant_config().disturbance,
        T_end=T, semantics=s.semantics, h=s.dt, dt_ctrl=s.dt, log_dt=s.log_dt, M_max=M_max,
    )


def step_response_metrics(tr: Any, s: Any) -> dict[str, Any]:
    from geol1.so3 import R_to_euler_zyx, angle

    R, R_d = get(tr, "R"), get(tr, "R_d")
    err = angle(np.swapaxes(R_d, -1, -2) @ R)
    m = mt.step_metrics(get(tr, "t"), err, R_to_euler_zyx(R), np.deg2rad(s.target_deg), get(tr, "Psi"),
                        settle_band=s.settle_band, ss_window=s.ss_window)
    M = get(tr, "M")
    m["M_abs_max"] = float(np.nanmax(np.abs(M))) if np.any(np.isfinite(M)) else None
    m["psi_integral"] = mt.integral(get(tr, "t"), get(tr, "Psi"))
    return m


def run_step(case: Case, out_dir: Path, *, quick: bool = False, seed: int = 0,
             workers: int | None = None, quiet: bool = False) -> CaseResult:
    """fig:step_responses: L1 vs PD vs PID, with and without the moment saturation."""
    from geol1.tools.reproduce.figures import step_figure

    t0 = time.perf_counter()
    s = case.settings
    T = case.duration(quick)
    workers = s.workers if workers is None else workers
    grid = list(s.quick_k_I_grid if quick else s.k_I_grid)
    sat = s.saturation
    # stage 1: L1 and PD with and without saturation, PID over the k_I grid without saturation
    jobs = [(case, law, None, M, T) for M in (None, sat) for law in ("l1", "pd")]
    jobs += [(case, "pid", k, None, T) for k in grid]
    prog = Progress("step", len(jobs) + 1, quiet=quiet)
    if not quiet:
        print(f"[step] {len(jobs) + 1} runs of {T:g} s ({s.semantics}); PID k_I grid {grid}", file=sys.stderr, flush=True)
    res = parallel(step_job, jobs, workers, prog,
                   label=lambda j: f"{j[1]}{'' if j[2] is None else f' k_I={j[2]:g}'}{' saturated' if j[3] else ''}")
    pid_runs = {j[2]: (r, step_response_metrics(r, s)) for j, r in zip(jobs, res) if j[1] == "pid"}
    # PID k_I, the paper's rule: best performance without saturation (smallest integral of Psi
    # among finite runs); with saturation the largest k_I whose unsaturated |M_i| stays below it
    ok = {k: v for k, v in pid_runs.items() if v[1]["finite"]}
    k_best = min(ok, key=lambda k: ok[k][1]["psi_integral"]) if ok else grid[0]
    below = [k for k, v in ok.items() if v[1]["M_abs_max"] is not None and v[1]["M_abs_max"] < sat]
    k_sat = max(below) if below else min(grid)
    pid_sat = step_job((case, "pid", k_sat, sat, T))
    prog.tick(f"pid k_I={k_sat:g} saturated")
    traces: dict[tuple[str, str], Any] = {}
    for j, r in zip(jobs, res):
        if j[1] in ("l1", "pd"):
            traces[("sat" if j[3] else "nosat", j[1])] = r
    traces[("nosat", "pid")] = pid_runs[k_best][0]
    traces[("sat", "pid")] = pid_sat
    m: dict[str, Any] = {"description": case.scenario.description, "quick": quick, "seed": seed,
                         "duration_s": T, "semantics": f"{s.semantics}, step {s.dt:g} s",
                         "saturation_N_m": sat,
                         "metric_definitions": (
                             "rise_time: 90 % -> 10 % of the initial geodesic attitude error; overshoot_pct: "
                             "largest excursion of an Euler angle past its target in % of its step; "
                             f"settling_time: error stays within {100 * s.settle_band:g} % of its initial value "
                             f"(null: never within the run); psi_ss: mean Psi over the last {s.ss_window:g} s")}
    m["pid_k_I_choice"] = (
        f"without saturation k_I = {k_best:g} (smallest integral of Psi over the grid {grid}); with "
        f"saturation k_I = {k_sat:g} (largest of the grid whose unsaturated run keeps max |M_i| < {sat:g} N m"
        + ("" if below else "; none did, so the smallest") + ")")
    m["pid_k_I_grid"] = {f"{k:g}": {"psi_integral": v[1]["psi_integral"], "M_abs_max": v[1]["M_abs_max"],
                                    "psi_ss": v[1]["psi_ss"]} for k, v in pid_runs.items()}
    for satkey in ("nosat", "sat"):
        m[satkey] = {law: step_response_metrics(traces[(satkey, law)], s) for law in ("l1", "pd", "pid")}
        m[satkey]["pid"]["k_I"] = k_best if satkey == "nosat" else k_sat
    fig = step_figure(traces, s.target_deg, Path(out_dir) / "step_responses.png", sat)
    return CaseResult("step", m, [fig], cl.step_claims(m), time.perf_counter() - t0)


RUNNERS = {"case1": run_circle, "case2": run_circle, "sweep": run_sweep, "step": run_step}
