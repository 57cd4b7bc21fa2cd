"""GEOL1_PLANT_TRUTH: the plant logs the moment disturbance theta_e the attitude L1 estimates
(QA: the dashboard's theta vs theta_hat plot looked for a message no process sent, so a real log
only ever showed theta_hat). 100 Hz, after the tick's HIL_SENSOR; theta_e = theta_t + m_a g
(r_a x R^T e3) (eq:theta_e_sim), which in a level hover with the experiment's 0.2 kg at
[0.1, 0.1, 0.1] m is (0.196, -0.196, 0) N m; the dashboard plots it beside theta_hat."""

from __future__ import annotations

import json

import numpy as np

from geol1.frames import G
from geol1.protocols.mcap_log import iter_records
from geol1.tools.dashboard import source
from geol1.tools.sil import run_inproc


def test_plant_logs_theta_and_the_dashboard_plots_it_beside_theta_hat(tmp_path):
    run_inproc("hover", out=tmp_path, duration=2.0, link="ideal", seed=3)
    rows = [json.loads(r.data) for r in iter_records(tmp_path / "flight.mcap")
            if r.topic.endswith("/plant/GEOL1_PLANT_TRUTH")]
    ts = np.array([m["time_usec"] for m in rows]) * 1e-6
    assert len(rows) == 201 and ts[0] == 0.0
    np.testing.assert_allclose(np.diff(ts), 0.01, atol=1e-9)  # 100 Hz, on the ticks
    late = np.array([m["theta_e"] for m in rows if m["time_usec"] > 1_000_000])
    np.testing.assert_allclose(late.mean(axis=0), 0.2 * G * np.array([0.1, -0.1, 0.0]), atol=0.01)
    assert all(m["theta_t"] == [0.0, 0.0, 0.0] for m in rows)  # hover: no scenario disturbance
    loader = source.LogLoader(tmp_path / "flight.mcap")
    loader.run()
    fd = loader.flight()
    assert fd.theta is not None and fd.theta_hat is not None
    assert abs(float(fd.theta.y[-1, 0]) - 0.196) < 0.01
