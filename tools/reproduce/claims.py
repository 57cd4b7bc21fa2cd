"""The paper's Section V claims, each checked against measured metrics: PASS or an honest FAIL.

A `Claim` pairs what the paper says (quoted or closely paraphrased, with its figure label) with
the criterion geol1 applies and the value it measured. The checks are pure functions of the
`metrics.json` dicts the cases write, so they are tested on small synthetic metrics and re-run
on any saved results. A FAIL carries the cause as far as it is known; the criteria are fixed
here, before looking at a run, and never tuned to make a row pass.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import math

import numpy as np


@dataclass(frozen=True)
class Claim:
    case: str
    claim: str
    paper_says: str
    criterion: str
    measured: str
    passed: bool
    cause: str = ""  # why it fails (or a caveat on a pass)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def verdict(self) -> str:
        return "PASS" if self.passed else "FAIL"


def _f(x: Any, fmt: str = ".3g") -> str:
    return "n/a" if x is None else format(float(x), fmt)


def _le(x: Any, bound: float) -> bool:
    return x is not None and np.isfinite(x) and float(x) <= bound


# --- Case I --------------------------------------------------------------------------------------

PSI_TILDE_ZERO = 1e-4  # "decrease to zero": Psi_tilde below this at the end of the run
E_OMEGA_TILDE_ZERO = 1e-2  # rad/s
PSI_ZERO = 1e-3  # "errors converge to zero" for Psi itself
PSI_BOUND = 0.1  # "a bounded region about zero"
THETA_FOLLOW = 0.25  # RMS |C(s) theta_hat - theta| <= 25 % of RMS |theta|
POS_TRACK = 0.1  # m, RMS |x - x_d| over the last 5 s for "tracks the circle"


def circle_claims(m: dict[str, Any], case: str) -> list[Claim]:
    """Claims of Case I (`case='case1'`) or Case II (`case='case2'`) from its metrics.json."""
    l1, pd, l1d = m.get("l1", {}), m.get("pd", {}), m.get("l1_discrete")
    fig = "fig:circ_case_b_errors" if case == "case1" else "fig:circ_case_c_errors"
    out: list[Claim] = []
    pt = l1.get("psi_tilde_final")
    out.append(Claim(
        case, "true model converges to the reference model (Psi_tilde -> 0)",
        f"{fig}: Psi_tilde and |e_Omega_tilde| decrease to zero"
        + (" even though the models start apart" if case == "case1" else " very quickly"),
        f"L1 Psi_tilde (mean of last second) <= {PSI_TILDE_ZERO:g}",
        f"{_f(pt)}", _le(pt, PSI_TILDE_ZERO)))
    eo = l1.get("e_Omega_tilde_final")
    out.append(Claim(
        case, "|e_Omega_tilde| -> 0", f"{fig}: |e_Omega_tilde| decreases to zero",
        f"L1 |e_Omega_tilde| (mean of last second) <= {E_OMEGA_TILDE_ZERO:g} rad/s",
        f"{_f(eo)} rad/s", _le(eo, E_OMEGA_TILDE_ZERO)))
    pf = l1.get("psi_final")
    th_err, th_rms = l1.get("theta_filtered_err_rms"), l1.get("theta_rms")
    if case == "case1":
        cause = ""
        if not _le(pf, PSI_ZERO):
            cause = (
                "Psi stays bounded, not zero: theta_e holds the added mass's gravity moment "
                "m_a g (r x R^T e3), which turns with the attitude along the circle, and C(s) "
                f"with a = 2 rad/s lags it (measured RMS |C(s)theta_hat - theta| = {_f(th_err)} N m "
                "over the last 5 s). Psi_tilde does converge (row above): the reference model is "
                "tracked, the desired attitude only to a bound. Raising a is no fix (FACTS.md)."
            )
        out.append(Claim(
            case, "L1 configuration error Psi converges to zero",
            f"{fig}: 'only L1 control errors converge to zero'",
            f"L1 Psi (mean of last second) <= {PSI_ZERO:g}", _f(pf), _le(pf, PSI_ZERO), cause))
    pmax = l1.get("psi_max_last_5s")
    out.append(Claim(
        case, "L1 Psi stays in a small bounded region",
        f"{fig}: errors reach a bounded region about zero (input-to-state stability, App. C)"
        if case == "case2" else f"{fig}: L1 errors converge (read: to a small bound)",
        f"L1 not diverged and max Psi over the last 5 s <= {PSI_BOUND:g}",
        f"diverged={l1.get('diverged')}, max Psi={_f(pmax)}",
        l1.get("diverged") is False and _le(pmax, PSI_BOUND),
        "" if (l1.get("diverged") is not False or _le(pmax, PSI_BOUND) or pmax is None) else
        f"bounded, but the bound is larger: Psi oscillates with the circle up to {_f(pmax)} "
        f"({math.degrees(math.acos(max(-1.0, 1.0 - float(pmax)))):.0f} deg) while Psi_tilde stays ~0, i.e. the "
        "reference model itself leaves R_d: its input carries theta_hat - C(s)theta_hat, the part of the "
        f"uncertainty above a = 2 rad/s (RMS |C(s)theta_hat - theta| = {_f(th_err)} N m)"))
    pdd = pd.get("diverged")
    out.append(Claim(
        case, "without L1 (geometric PD) the response is unstable",
        "fig:circ_case_b_traj: 'resulted in an unstable response'" if case == "case1"
        else f"{fig}: 'errors ... without L1 are not-bounded'",
        "PD diverged (rule in metrics.json)", f"diverged={pdd} {pd.get('diverged_reason', '')}".strip(),
        pdd is True,
        "" if pdd is True else "PD stays bounded with this plant and rule: its errors are large "
        "but do not grow without bound over the horizon"))
    if l1:
        th_ok = th_rms is not None and _le(th_err, THETA_FOLLOW * float(th_rms))
        out.append(Claim(
            case, "C(s) theta_hat follows theta (eq:theta_def)",
            "fig:circ_case_b_theta: 'the filtered uncertainty estimate closely follows the actual uncertainty'"
            if case == "case1" else "fig:circ_case_c_theta: uncertainty and its estimation",
            f"RMS |C(s)theta_hat - theta| <= {THETA_FOLLOW:g} x RMS |theta| over the last 5 s",
            f"{_f(th_err)} N m vs {THETA_FOLLOW:g} x {_f(th_rms)} N m",
            th_ok,
            "" if th_ok else
            "C(s) = a/(s+a) with a = 2 rad/s attenuates and delays the parts of theta that vary "
            "faster than ~2 rad/s (the 2 rad/s circle, the 3-7 rad/s terms of eq:time_varying_theta)"))
    lr, pr = l1.get("pos_err_rms_last_5s"), pd.get("pos_err_rms_last_5s")
    if case == "case1":
        out.append(Claim(
            case, "L1 tracks the circle, PD does not",
            "fig:circ_case_b_traj: 'control without L1 fails to track the desired trajectory'",
            f"L1 RMS |x - x_d| over the last 5 s <= {POS_TRACK:g} m and PD diverged",
            f"L1 {_f(lr)} m, PD diverged={pdd}", _le(lr, POS_TRACK) and pdd is True,
            "" if _le(lr, POS_TRACK) or lr is None else
            f"L1 follows the circle only to {_f(lr)} m RMS: the position loop (k_x = 4, k_v = 3.2, ~1.9 rad/s) "
            "tracks a 2 rad/s circle and its position L1 (a = 2 rad/s) lags the added mass's weight, which "
            "this plant carries (m + m_a in eq:dx, not in paper); PD's failure is reproduced"))
    else:
        ratio = None if (lr is None or not pr) else float(lr) / float(pr)
        out.append(Claim(
            case, "L1 tracks the circle better than PD",
            "fig:circ_case_c_traj: 'L1 control performs better at tracking the trajectory'",
            "RMS |x - x_d| over the last 5 s: L1 / PD <= 0.5",
            f"L1 {_f(lr)} m / PD {_f(pr)} m = {_f(ratio)}", _le(ratio, 0.5)))
    reason = str(l1.get("diverged_reason", ""))
    if reason.startswith("non-finite"):
        # every L1 figure is missing: say why instead of a physical cause
        out = [replace(c, cause=f"the continuous L1 run went {reason}") if (not c.passed and not c.claim.startswith("without L1"))
               else c for c in out]
    if l1d is not None:
        def close(a: Any, b: Any, rel: float = 0.1, abs_: float = 1e-3) -> bool:
            return a is not None and b is not None and abs(float(a) - float(b)) <= rel * abs(float(b)) + abs_

        ok = (l1d.get("diverged") is l1.get("diverged") is False
              and _le(l1d.get("psi_tilde_final"), 1e-3)
              and close(l1d.get("psi_final"), l1.get("psi_final"))
              and close(l1d.get("pos_err_rms_last_5s"), l1.get("pos_err_rms_last_5s")))
        out.append(Claim(
            case, "geol1: the discrete 1 kHz L1 (the experiment's semantics) agrees with the continuous one",
            "not in Sec. V (the experiments run the attitude loop at 1 kHz)",
            "both not diverged, discrete Psi_tilde <= 1e-3, psi_final and position RMS within 10 % (+1e-3) of the continuous run",
            f"discrete: Psi_tilde={_f(l1d.get('psi_tilde_final'))}, psi_final={_f(l1d.get('psi_final'))} "
            f"(continuous {_f(pf)}), pos RMS {_f(l1d.get('pos_err_rms_last_5s'))} m (continuous {_f(lr)} m)",
            ok))
    return out


# --- sweep -----------------------------------------------------------------------------------------


def _euler_no_failure_cause(m: dict[str, Any], e: dict[str, Any]) -> str:
    """Why geol1's Euler L1 does not fail on the paper's grid (measured; onboard/attitude/euler_l1.py)."""
    ref = m.get("euler_l1_reference", "so3")
    where = ("on SO(3) (eq:R_ref, eq:Om_ref; its angles measured from R_hat, wrapped like the true "
             "model's)" if ref == "so3" else "in Euler coordinates (unwrapped)")
    return (
        f"no Euler L1 run failed under the stated rule (largest Psi(3 s) = {_f(e.get('psi_3s_max_all'))}), "
        f"with the paper's gains and the reference model {where}. The paper gives no equations for its "
        "Euler L1. The wrap failure (a plain angle difference jumping by 2 pi) needs a model to cross "
        "roll = 180 deg, and from roll-only starts in [0, 179] deg neither does: the roll loop is "
        "overdamped (zeta = 1.06) and the fast adaptation pulls the reference model towards the true "
        "model at first order (~c/J_xx = 5.7 1/s), so both slide to roll 0 from the same side "
        "(tests/tools/test_reproduce_runs.py; 0 crossings in the 300 runs of the --quick grid logged "
        "every 2 ms, pitch <= 48 deg, far from the +-90 deg singularity)")


def sweep_claims(m: dict[str, Any]) -> list[Claim]:
    """Claims (i)-(iv) of the Euler vs geometric comparison (fig:evsg1)."""
    g, e = m.get("geometric_l1", {}), m.get("euler_l1", {})
    out: list[Claim] = []
    n = m.get("runs_per_controller")
    gf = g.get("failures")
    out.append(Claim(
        "sweep", "geometric L1 works for every initial error",
        "fig:evsg1 (i): 'geometric L1 works for all considered configuration errors'",
        "geometric L1 failures == 0 (rule in metrics.json)", f"{gf} of {n}", gf == 0))
    ef = e.get("failures")
    small = e.get("failures_both_below_45deg")
    ok = ef is not None and ef > 0 and small == 0
    out.append(Claim(
        "sweep", "Euler L1 fails at large errors",
        "fig:evsg1 (i): 'Euler L1 fails for larger attitude errors (shown in grey)'",
        "Euler L1 failures > 0, none with both initial roll errors < 45 deg",
        f"{ef} of {n} fail; {small} with both < 45 deg; smallest failing max(phi, phi_hat) = "
        f"{_f(e.get('failure_min_max_roll_deg'))} deg", ok,
        "" if ok else (_euler_no_failure_cause(m, e) if ef == 0 else
                       "Euler L1 also fails at small initial errors")))
    med = g.get("psi_3s_median_by_m_a")
    inc = med is not None and all(np.isfinite(med)) and all(b > a for a, b in zip(med, med[1:]))
    out.append(Claim(
        "sweep", "Psi grows with the added mass",
        "fig:evsg1 (ii): 'Psi increases with increasing model uncertainty'",
        "median Psi(3 s) of geometric L1 strictly increasing in m_a",
        "medians " + ", ".join(_f(v) for v in (med or [])), bool(inc)))
    cnt = e.get("failures_by_m_a")
    mono = cnt is not None and all(b >= a for a, b in zip(cnt, cnt[1:])) and cnt[-1] > cnt[0]
    out.append(Claim(
        "sweep", "Euler L1's working range shrinks as m_a grows",
        "fig:evsg1 (iii): 'the range of errors for which Euler L1 works decreases with increased added mass'",
        "Euler L1 failure counts non-decreasing in m_a and larger at the largest m_a than at m_a = 0",
        "failures by m_a " + ", ".join(str(c) for c in (cnt or [])), bool(mono),
        "" if mono else ("no Euler L1 failures at any m_a (see the row above)" if cnt and not any(cnt) else "")))
    diag = e.get("diagonal_failures_m_a_0")
    out.append(Claim(
        "sweep", "with m_a = 0 Euler L1 works on the diagonal phi(0) = phi_hat(0)",
        "fig:evsg1 (iv): 'Euler L1 works for all initial angles when reference and true model start at the same angle'",
        "Euler L1 failures on the diagonal at m_a = 0 == 0", f"{diag}", diag == 0))
    return out


# --- step ----------------------------------------------------------------------------------------


def _inf(x: Any) -> float:
    return float("inf") if x is None else float(x)


def _sat_cause(m: dict[str, Any]) -> str:
    """A caveat when the saturation never binds (saturated and unsaturated runs then coincide)."""
    sat = m.get("saturation_N_m")
    peaks = [v.get("M_abs_max") for v in m.get("nosat", {}).values() if isinstance(v, dict)]
    peaks = [p for p in peaks if p is not None]
    if sat and peaks and max(peaks) < sat:
        return (f"the {sat:g} N m limit never binds: the largest unsaturated |M_i| of any controller is "
                f"{max(peaks):.2f} N m with the paper's gains, so the saturated runs equal the unsaturated ones")
    return ""


def step_claims(m: dict[str, Any]) -> list[Claim]:
    """Claims of the step-response comparison (fig:step_responses)."""
    out: list[Claim] = []
    satc = _sat_cause(m)
    for sat, name in (("nosat", "without saturation"), ("sat", "with saturation")):
        r = m.get(sat, {})
        l1, pid = r.get("l1", {}), r.get("pid", {})
        ok = (_inf(l1.get("settling_time")) < _inf(pid.get("settling_time"))
              and _inf(l1.get("overshoot_pct")) <= _inf(pid.get("overshoot_pct")) + 1.0)
        cause = ""
        if not ok:
            parts = []
            if l1.get("settling_time") is None:
                parts.append("L1 never settles within the band: the disturbance's components above "
                             "C(s)'s a = 2 rad/s are not cancelled and keep moving the attitude")
            if _inf(l1.get("overshoot_pct")) > _inf(pid.get("overshoot_pct")) + 1.0:
                parts.append(f"L1 overshoots {_f(l1.get('overshoot_pct'))} % against PID's "
                             f"{_f(pid.get('overshoot_pct'))} %")
            if sat == "sat" and satc:
                parts.append(satc)
            cause = "; ".join(parts)
        out.append(Claim(
            "step", f"L1 has a better transient than PID, {name}",
            "fig:step_responses: 'L1 control has better transient performance in both cases'",
            "L1 settling time < PID settling time and L1 overshoot <= PID overshoot + 1 % point",
            f"settling L1 {_f(l1.get('settling_time'))} s vs PID {_f(pid.get('settling_time'))} s; "
            f"overshoot L1 {_f(l1.get('overshoot_pct'))} % vs PID {_f(pid.get('overshoot_pct'))} %", ok, cause))
    ns, s = m.get("nosat", {}), m.get("sat", {})
    a, b = ns.get("pid", {}).get("psi_ss"), ns.get("l1", {}).get("psi_ss")
    ok = a is not None and b is not None and float(a) <= 2.0 * float(b)
    out.append(Claim(
        "step", "without saturation PID reaches L1's steady state",
        "fig:step_responses: 'a similar steady-state performance compared to the geometric PID (without input saturation)'",
        "steady-state Psi: PID <= 2 x L1", f"PID {_f(a)} vs L1 {_f(b)}", ok))
    a, b = s.get("l1", {}).get("psi_ss"), s.get("pid", {}).get("psi_ss")
    ok = a is not None and b is not None and float(a) < float(b)
    out.append(Claim(
        "step", "with saturation L1's steady state beats PID's",
        "fig:step_responses: 'geometric L1 has a better steady-state performance compared to the geometric PID (with input saturation)'",
        "steady-state Psi: L1 < PID", f"L1 {_f(a)} vs PID {_f(b)} (PID k_I = {s.get('pid', {}).get('k_I')})",
        ok, "" if ok else satc))
    worst = []
    for sat in ("nosat", "sat"):
        r = m.get(sat, {})
        v = {k: _inf(r.get(k, {}).get("psi_ss")) for k in ("l1", "pd", "pid")}
        worst.append(max(v, key=v.get) == "pd")
    out.append(Claim(
        "step", "PD is the worst",
        "fig:step_responses: 'the geometric L1 control outperforms the geometric PD'",
        "PD has the largest steady-state Psi, with and without saturation",
        ", ".join(f"{sat}: " + ", ".join(f"{k} {_f(m.get(sat, {}).get(k, {}).get('psi_ss'))}"
                                          for k in ("l1", "pd", "pid")) for sat in ("nosat", "sat")),
        all(worst)))
    return out
