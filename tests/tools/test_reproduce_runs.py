"""`geol1 reproduce` runs on short horizons / coarse grids: the paper's qualitative claims at the
metrics level, batched sweep == scalar runs, and report.md from a tiny run."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from geol1.tools.reproduce import claims as cl
from geol1.tools.reproduce.config import load_case, with_duration
from geol1.tools.reproduce.report import write_metrics, write_report
from geol1.tools.reproduce.runs import (
    run_step,
    run_sweep,
    sweep_gains,
    sweep_grid_runs,
    sweep_job,
    sweep_jobs,
    sweep_point,
)


@pytest.fixture(scope="module")
def sweep_case():
    return load_case("sweep")


def _differential(sweep_case, rows, cols, T, m_a):
    for key in ("geometric_l1", "euler_l1"):
        P = sweep_job((sweep_case, key, m_a, rows, cols, T))
        assert P.shape == (len(rows), len(cols))
        for i, a in enumerate(rows):
            for j, b in enumerate(cols):
                p = sweep_point(sweep_case, key, m_a, float(a), float(b), T)
                assert p == pytest.approx(P[i, j], rel=1e-9, abs=1e-12), (key, a, b)


def test_batched_sweep_equals_scalar_runs(sweep_case):
    """Differential: one batched job over a 2 x 2 sample of the grid == four scalar runs."""
    _differential(sweep_case, np.array([0.0, 179.0]), np.array([120.0, 179.0]), 0.2, 0.5)


@pytest.mark.slow
def test_batched_sweep_equals_scalar_runs_long(sweep_case):
    _differential(sweep_case, np.array([0.0, 95.0, 179.0]), np.array([5.0, 120.0, 179.0]), 3.0, 0.25)


def test_all_m_a_in_one_job_equals_one_job_per_m_a(sweep_case):
    """The sweep's layout (every m_a in one PlantBatch state, rows split over workers) == per-m_a jobs."""
    rows, cols, T = np.array([0.0, 90.0, 179.0]), np.array([10.0, 179.0]), 0.1
    for key in ("geometric_l1", "euler_l1"):
        P = sweep_job((sweep_case, key, (0.0, 0.5), rows, cols, T))
        assert P.shape == (2, 3, 2)
        for k, m_a in enumerate((0.0, 0.5)):
            assert np.array_equal(P[k], sweep_job((sweep_case, key, m_a, rows, cols, T))), key
    s = replace(sweep_case.settings, m_a=(0.0, 0.5), min_runs_per_job=1)
    case = replace(sweep_case, settings=s)
    grid = np.array([0.0, 60.0, 179.0])
    jobs = sweep_jobs(case, grid, T, 2)
    assert [j[1] for j in jobs] == ["geometric_l1", "geometric_l1", "euler_l1", "euler_l1"]
    assert sum(len(j[3]) for j in jobs) == 2 * len(grid)
    out = sweep_grid_runs(case, grid, T, 1)
    for key in ("geometric_l1", "euler_l1"):
        assert np.array_equal(out[key], sweep_job((case, key, (0.0, 0.5), grid, grid, T)))
    assert len(sweep_jobs(sweep_case, sweep_case.settings.grid(True), 3.0, 2)) == 2  # --quick: one per controller
    assert len(sweep_jobs(sweep_case, sweep_case.settings.grid(False), 3.0, 2)) == 4


def _euler_runs(case, pairs, m_a, T=3.0, log_dt=0.002):
    """Attitude runs of the sweep's Euler L1 (its gains and reference model) at (phi(0), phi_hat(0)) pairs."""
    from geol1.onboard.attitude import euler_l1
    from geol1.tools import simulate

    from geol1.so3 import euler_zyx_to_R

    ph, phh = (np.deg2rad([p[i] for p in pairs]) for i in (0, 1))
    z = np.zeros(len(pairs))
    g = sweep_gains(case, "euler_l1")
    assert g.reference == case.settings.euler_reference == "so3"
    return simulate.run_attitude("euler_l1", euler_zyx_to_R(ph, z, z), np.eye(3),
                                 euler_l1.init(euler_zyx_to_R(phh, z, z), g=g), gains=g,
                                 plant=case.plant_params(m_a), T_end=T, log_dt=log_dt)


def test_euler_l1_at_the_papers_failing_points_works_and_never_crosses_180(sweep_case):
    """fig:evsg1 greys large off-diagonal errors at m_a = 0.5 for the Euler L1. geol1's (reference
    model on SO(3), the paper's gains) works there, and the reason is measured, not assumed: the
    wrap mechanism needs a model to cross roll = 180 deg, and neither does (the reference model is
    pulled towards the true model, both slide to roll 0 from the same side). Geometric L1 works at
    the same points."""
    from geol1.so3 import R_to_euler_zyx

    pairs = [(0.0, 179.0), (179.0, 0.0), (120.0, 179.0), (179.0, 60.0)]
    tr = _euler_runs(sweep_case, pairs, 0.5)
    fail = sweep_case.settings.psi_fail
    assert np.all(tr.Psi[-1] < fail), tr.Psi[-1]
    for R in (tr.R, tr.R_hat):
        roll = R_to_euler_zyx(R)[..., 0]
        assert not np.any(np.abs(np.diff(roll, axis=0)) > np.pi)  # no wrap between 2 ms samples
    start = np.deg2rad(np.max(pairs, axis=1))
    assert np.all(np.abs(R_to_euler_zyx(tr.R_hat)[..., 0]).max(axis=0) <= start + np.deg2rad(25.0))
    assert np.abs(R_to_euler_zyx(tr.R)[..., 1]).max() < np.deg2rad(60.0)  # far from the pitch singularity
    for a, b in pairs:
        assert sweep_point(sweep_case, "geometric_l1", 0.5, a, b, 3.0) < fail


def test_euler_l1_on_the_diagonal_without_added_mass_has_nothing_to_adapt(sweep_case):
    """fig:evsg1 (iv): with m_a = 0 and phi(0) = phi_hat(0) the true and reference models start equal
    with no uncertainty; only the 1 kHz tick's zero-order hold differs from the reference model
    (measured: |sigma_hat| <= 0.23 N m in the first ticks, against ~2.4 N m when the models start
    179 deg apart), so the models stay together and the attitude recovers."""
    tr = _euler_runs(sweep_case, [(90.0, 90.0), (179.0, 179.0)], 0.0)
    assert np.max(np.abs(tr.theta_hat)) < 0.5
    assert np.max(tr.Psi_tilde) < 1e-4
    assert np.all(tr.Psi[0] >= 1.0 - 1e-12) and np.all(tr.Psi[-1] < 1e-3)
    apart = _euler_runs(sweep_case, [(179.0, 0.0)], 0.0, T=0.5, log_dt=0.01)
    assert np.max(np.linalg.norm(apart.theta_hat, axis=-1)) > 2.0


def test_geometric_l1_recovers_from_near_inverted_starts(sweep_case):
    """fig:evsg1 (i) on the grid's corners, full 3 s: geometric L1 never fails, even at 179 deg."""
    grid = np.array([0.0, 179.0])
    P = sweep_job((sweep_case, "geometric_l1", 0.5, grid, grid, 3.0))
    rule_fail = sweep_case.settings.psi_fail
    assert np.all(np.isfinite(P)) and np.all(P < rule_fail), P


def test_sweep_case_writes_figure_and_metrics(tmp_path, sweep_case):
    s = replace(sweep_case.settings, m_a=(0.0, 0.5),
                quick=replace(sweep_case.settings.quick, roll_deg_step=179.0, roll_deg_stop=0.0))
    case = with_duration(replace(sweep_case, settings=s), 0.2)
    res = run_sweep(case, tmp_path, quick=True, workers=1, quiet=True)
    m = res.metrics
    assert m["runs_per_controller"] == 2 * 2 * 2
    assert set(m["geometric_l1"]) >= {"failures", "psi_3s_max", "failures_by_m_a", "failure_rule"}
    assert (tmp_path / "evsg1.png").stat().st_size > 10_000
    assert len(res.claims) == 5


def test_step_pd_is_worst_and_report(tmp_path):
    """fig:step_responses on a 1 s horizon: PD has the largest steady-state error; report.md."""
    case = load_case("step")
    case = replace(with_duration(case, 1.0),
                   settings=replace(case.settings, quick_k_I_grid=(4.0,), ss_window=0.4, log_dt=0.01))
    res = run_step(case, tmp_path / "step", quick=True, workers=1, quiet=True)
    m = res.metrics
    for sat in ("nosat", "sat"):
        ss = {k: m[sat][k]["psi_ss"] for k in ("l1", "pd", "pid")}
        assert ss["pd"] > ss["l1"], ss
        for k in ("l1", "pd", "pid"):
            assert set(m[sat][k]) >= {"rise_time", "overshoot_pct", "settling_time", "psi_ss"}
    assert m["pid_k_I_choice"].startswith("without saturation k_I = ")
    write_metrics(res, tmp_path / "step")
    doc = json.loads((tmp_path / "step" / "metrics.json").read_text())
    assert doc["claims"] and {"claim", "paper_says", "measured", "passed"} <= set(doc["claims"][0])
    rep = write_report([res], tmp_path, {"command": "test"}).read_text()
    assert "![step_responses](step/step_responses.png)" in rep
    assert (tmp_path / "step" / "step_responses.png").exists()
    assert any(c.claim == "PD is the worst" for c in cl.step_claims(m))


def test_case1_true_model_converges_to_reference_model():
    """fig:circ_case_b_errors (a): started 178 deg apart, Psi_tilde falls to ~0 (discrete 1 kHz L1, 3.5 s)."""
    from geol1.tools.reproduce.runs import circle_job

    case = load_case("case1")
    tr = circle_job((case, "l1_discrete", 3.5, False))
    assert tr.Psi_tilde[0] > 1.99  # 178 deg apart: Psi_tilde = 1 - cos(178 deg)
    assert tr.Psi_tilde[-1] < 1e-3
    assert np.all(np.isfinite(tr.x)) and np.all(np.isfinite(tr.theta_f))


def test_circle_case_metrics_figures_and_claims(tmp_path):
    """The case1 pipeline end to end on a 0.05 s horizon (coarser continuous step): keys, files."""
    from geol1.tools.reproduce.runs import run_circle

    case = load_case("case1")
    case = replace(with_duration(case, 0.05), settings=replace(case.settings, dt_continuous=2e-4, log_dt=0.01))
    res = run_circle(case, tmp_path, workers=1, quiet=True)
    m = res.metrics
    for k in ("l1", "l1_discrete", "pd"):
        assert {"diverged", "psi_final", "pos_err_rms_last_5s"} <= set(m[k])
        assert isinstance(m[k]["diverged"], bool)
    for k in ("l1", "l1_discrete"):
        assert {"psi_tilde_final", "theta_filtered_err_rms"} <= set(m[k])
    assert "theta_filtered_err_rms" not in m["pd"]
    assert "diverged = any state non-finite" in m["divergence_rule"]
    names = sorted(p.name for p in res.figures)
    assert names == ["circ_case_b_errors.png", "circ_case_b_theta.png", "circ_case_b_traj.png"]
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)
    assert len(res.claims) >= 6
