"""pid_fast.step (plain floats, the onboard's 1 kHz path) equals the readable pid.step."""

import math

import numpy as np
import pytest
from geol1.onboard.attitude import pid, pid_fast
from geol1.onboard.attitude.types import AttitudeMeas, AttitudeRef
from hypothesis import given, settings
from hypothesis import strategies as st

from geol1 import so3

J = np.array([[0.0113, 0.0002, -0.0001], [0.0002, 0.0133, 0.0003], [-0.0001, 0.0003, 0.0187]])
J9 = tuple(J.reshape(-1).tolist())
vec = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3)


def flat(A):
    return tuple(float(v) for v in np.asarray(A).reshape(-1))


@settings(max_examples=300, deadline=None)
@given(vec, vec, vec, vec, vec, st.lists(st.floats(-1.2, 1.2), min_size=3, max_size=3),
       st.sampled_from([0.0, 0.01, 0.5]), st.sampled_from([0.0, 1.0]))
def test_pid_fast_equals_readable(a, b, w, wd, dwd, e_I, M_max, c2):
    g = pid.PIDGains(M_max=M_max, c2=c2, e_I_max=1.0)
    R, R_d = so3.exp(np.array(a)), so3.exp(np.array(b))
    s = pid.PIDState(np.clip(np.array(e_I), -1.0, 1.0))
    s1, M, _ = pid.step(s, AttitudeMeas(R, np.array(w)), AttitudeRef(R_d, np.array(wd), np.array(dwd)), g, J, 1e-3)
    eI, Mf, ok = pid_fast.step(flat(s.e_I), flat(R), tuple(w), flat(R_d), tuple(wd), tuple(dwd), g, J9, 1e-3)
    assert ok
    np.testing.assert_allclose(Mf, M, atol=1e-12)
    np.testing.assert_allclose(eI, s1.e_I, atol=1e-15)


def test_pid_fast_closed_loop_sequence_equals_readable():
    """A long sequence: the integral state of both forms stays equal (clamp reached on the way)."""
    g = pid.PIDGains(k_I=5.0, e_I_max=0.05)
    rng = np.random.default_rng(1)
    s, eI = pid.init(), (0.0, 0.0, 0.0)
    R_d = so3.exp(np.array([0.3, -0.2, 0.5]))
    peak = 0.0
    for _ in range(2000):
        R = so3.exp(rng.normal(0, 0.2, 3))
        w = rng.normal(0, 0.5, 3)
        s, M, _ = pid.step(s, AttitudeMeas(R, w), AttitudeRef.hold(R_d), g, J, 1e-3)
        eI, Mf, ok = pid_fast.step(eI, flat(R), tuple(w), flat(R_d), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), g, J9, 1e-3)
        assert ok
        np.testing.assert_allclose(Mf, M, atol=1e-12)
        np.testing.assert_allclose(eI, s.e_I, atol=1e-13)
        peak = max(peak, float(np.max(np.abs(s.e_I))))
    assert peak == pytest.approx(0.05)  # the clamp was active


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_pid_fast_bad_input_keeps_state_and_flags(bad):
    g = pid.PIDGains()
    eI0 = (0.1, -0.2, 0.3)
    R = list(flat(np.eye(3)))
    R[4] = bad
    eI, M, ok = pid_fast.step(eI0, tuple(R), (0.0, 0.0, 0.0), flat(np.eye(3)), (0.0,) * 3, (0.0,) * 3, g, J9, 1e-3)
    assert not ok and eI == eI0 and M == (0.0, 0.0, 0.0)
