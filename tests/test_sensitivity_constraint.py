"""Issue 18, item 2: the input-sensitivity peak (mecc_nlp.analysis.sensitivity) and the NLP's
constraint ||S_u||_inf <= gamma at every design point (the strict bounded-real lemma's Riccati
certificate, mecc_nlp.methods.nlp.graph), verified independently after the solve."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from mecc_nlp import Affine, Constraints, DesignSpec, OptionError, Plant, PointSet, Problem, design, uniform_grid
from mecc_nlp.analysis.sensitivity import (
    RTOL,
    brl_certificate,
    guaranteed_margins,
    hinf_peaks,
    loop_matrices,
    sensitivity_peaks,
)
from mecc_nlp.analysis.verify import assess
from mecc_nlp.cli import main
from mecc_nlp.driver import choose_method
from mecc_nlp.errors import ProblemError
from mecc_nlp.report.text import text_report
from mecc_nlp.result import Termination

from .helpers import cli_json, rpv_design, rpv_problem, valid

pytestmark = pytest.mark.filterwarnings("ignore::mecc_nlp.MeccWarning")

KINDS: list[tuple[str, list[str]]] = [
    (
        "a bad sensitivity bound (max_sensitivity <= 1, non-finite, a bool or a string; API and --max-sensitivity)",
        [
            "test_sensitivity_constraint::test_a_bad_sensitivity_bound_is_refused_saying_why",
            "test_sensitivity_constraint::test_a_bad_max_sensitivity_on_the_command_line_exits_2",
        ],
    ),
    (
        "a sensitivity bound given to a method or form that cannot take it (reduced, gradient, discrete time, "
        "a dynamic compensator)",
        ["test_sensitivity_constraint::test_the_sensitivity_bound_is_refused_where_it_cannot_be_imposed"],
    ),
    (
        "the sensitivity peaks of an unstable loop or a discrete-time problem",
        ["test_sensitivity_constraint::test_sensitivity_peaks_refuse_an_unstable_loop_and_discrete_time"],
    ),
    (
        "bad plant parameters W for the sensitivity peaks (wrong width or rank, non-finite, not numbers)",
        ["test_sensitivity_constraint::test_bad_plant_parameters_for_the_peaks_are_refused_naming_w"],
    ),
    (
        "a design whose sensitivity exceeds the bound at a design point (never reported as a success)",
        ["test_sensitivity_constraint::test_a_gain_over_the_bound_fails_the_independent_check"],
    ),
]


# ----------------------------------------------------------------------------- independent references
def reference_peak(A, B, Cc) -> float:
    """||I + Cc (sI - A)^-1 B||_inf by a dense log sweep (direct solves, SVD) refined by a bounded
    scalar search around the sweep's three best frequencies: no eigendecomposition, no Hamiltonian."""
    n, m = B.shape

    def sigma(w):
        S = np.eye(m) + Cc @ np.linalg.solve(1j * w * np.eye(n) - A, B)
        return np.linalg.svd(S, compute_uv=False)[0]

    ws = np.concatenate([[0.0], np.logspace(-4, 4, 4001)])
    vals = np.array([sigma(w) for w in ws])
    best = max(1.0, vals.max())
    for k in np.argsort(vals)[-3:]:
        lo, hi = ws[max(k - 1, 0)], ws[min(k + 1, ws.size - 1)]
        r = minimize_scalar(lambda w: -sigma(w), bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
        best = max(best, -r.fun)
    return float(best)


def design_point_references(problem, C) -> np.ndarray:
    Acl, B, Cc = loop_matrices(problem, C)
    return np.array([reference_peak(Acl[i], B[i], Cc[i]) for i in range(Acl.shape[0])])


def random_stable(n, m, rng, light=False):
    A = rng.standard_normal((n, n))
    A -= (np.linalg.eigvals(A).real.max() + (0.02 if light else 0.5)) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((m, n))


# ----------------------------------------------------------------------------- the peak computation
@pytest.mark.parametrize("m", [1, 2, 3])
def test_sensitivity_peaks_match_an_independent_sweep(m):
    rng = np.random.default_rng(18 + m)
    systems = [random_stable(5, m, rng, light=k % 2 == 1) for k in range(6)]
    A, B, Cc = (np.stack([s[j] for s in systems]) for j in range(3))
    peaks, freqs = hinf_peaks(A, B, Cc)
    for i, (a, b, c) in enumerate(systems):
        ref = reference_peak(a, b, c)
        assert abs(peaks[i] - ref) <= RTOL * ref, (i, peaks[i], ref)
        # the frequency returned is where the value is reached
        if np.isfinite(freqs[i]):
            S = np.eye(m) + c @ np.linalg.solve(1j * freqs[i] * np.eye(5) - a, b)
            assert np.linalg.svd(S, compute_uv=False)[0] == pytest.approx(peaks[i], rel=1e-12)


def test_a_sharp_resonance_between_grid_frequencies_is_found_by_the_hamiltonian_test():
    # a pole pair of damping 1e-5: its peak is far narrower than any grid step; it is found from the
    # pole frequencies and certified by the bounded-real Hamiltonian
    w0, z = 3.0, 1e-5
    A = np.array([[0.0, 1.0], [-(w0**2), -2 * z * w0]])
    B = np.array([[0.0], [1.0]])
    Cc = np.array([[0.0, 1e-3]])
    peak, freq = hinf_peaks(A[None], B[None], Cc[None])
    exact = reference_peak(A, B, Cc)
    assert exact > 10 and peak[0] == pytest.approx(exact, rel=RTOL) and freq[0] == pytest.approx(w0, rel=1e-4)


def test_a_sensitivity_below_one_everywhere_peaks_at_infinite_frequency():
    # L = k / (s + a): S = (s + a) / (s + a + k), |S| < 1 at every finite w, -> 1 at infinity
    A, B, Cc = np.array([[-1.0 - 3.0]]), np.array([[1.0]]), np.array([[-3.0]])
    peak, freq = hinf_peaks(A[None], B[None], Cc[None])
    assert peak[0] == 1.0 and freq[0] == np.inf


def test_sensitivity_peaks_over_many_plants_at_once_agree_with_one_at_a_time():
    p = rpv_problem(25)
    C = rpv_design(25).gain
    lo, hi = np.array([290.0, 20_000.0]), np.array([425.0, 36_000.0])
    coords = lo + (hi - lo) * np.random.default_rng(5).random((400, 2))
    W = p.envelope.parameters(coords)
    peaks, freqs = sensitivity_peaks(p, C, W)
    assert peaks.shape == freqs.shape == (400,) and (peaks >= 1).all()
    for i in (0, 57, 311):
        one, _ = sensitivity_peaks(p, C, W[i : i + 1])
        assert one[0] == pytest.approx(peaks[i], rel=1e-12)
        A, B, H = p.plant.stack(W[i : i + 1])
        assert peaks[i] == pytest.approx(reference_peak(A[0] - B[0] @ C @ H[0], B[0], -C @ H[0]), rel=RTOL)


def test_sensitivity_peaks_refuse_an_unstable_loop_and_discrete_time():
    p = rpv_problem(4)
    with pytest.raises(ProblemError, match=r"unstable at design point \d \(.*kt.*\).*no finite peak there"):
        sensitivity_peaks(p, np.zeros((1, 5)) + np.array([[0, 0, 0, -5.0, 0]]))
    from mecc_nlp.scenarios import rpv_lateral

    with pytest.raises(ProblemError, match="continuous time only"):
        sensitivity_peaks(rpv_lateral.problem(points=4, dt=0.05), rpv_design(4).gain)


def test_the_guaranteed_margins_of_gamma_2():
    m = guaranteed_margins(2.0)
    assert m["gain_upper_db"] == pytest.approx(6.0206, abs=1e-4) and m["gain_lower_db"] == pytest.approx(
        -3.5218, abs=1e-4
    )
    assert m["phase_deg"] == pytest.approx(28.955, abs=1e-3)
    # a disk margin holds for the loop: k L with k in [gamma/(gamma+1), gamma/(gamma-1)] stays stable
    p = rpv_problem(4, "p,phi,delta_a")
    res = design(p, options={"max_sensitivity": 2.0, "grid": 5})
    for k in (m["gain_lower"] * 1.001, m["gain_upper"] * 0.999):
        assert np.linalg.eigvals(p.closed_loop(k * res.gain)).real.max() < 0


def test_the_riccati_certificate_exists_exactly_above_the_augmented_peak():
    rng = np.random.default_rng(3)
    A, B, Cc = random_stable(4, 2, rng)
    eps = 1e-3
    peak = hinf_peaks(A[None], B[None], Cc[None], eps)[0][0]
    assert peak > hinf_peaks(A[None], B[None], Cc[None])[0][0]  # the margin eps only adds
    P = brl_certificate(A, B, Cc, 1.001 * peak, eps)
    res = A.T @ P + P @ A + Cc.T @ Cc + eps * np.eye(4) + (P @ B + Cc.T) @ (B.T @ P + Cc) / ((1.001 * peak) ** 2 - 1)
    assert np.abs(res).max() < 1e-8 * max(1.0, np.abs(P).max()) and np.linalg.eigvalsh(P).min() > 0
    assert brl_certificate(A, B, Cc, 0.999 * peak, eps) is None


# ----------------------------------------------------------------------------- the constraint in the NLP
def _check_design(res, problem, gamma):
    assert res.success and res.method == "nlp", res.message
    ref = design_point_references(problem, res.gain)  # independent of the module under test
    assert ref.max() <= gamma * (1 + 1e-6)
    s = res.checks["sensitivity"]
    assert s["met"] and s["gamma"] == gamma and s["worst_peak"] == pytest.approx(ref.max(), rel=1e-6)
    assert np.allclose(s["peaks"], ref, rtol=1e-6)
    assert "sensitivity" in res.verdict.checked
    return ref


@pytest.mark.slow
def test_rpv_output_feedback_with_gamma_2():
    # p, phi, delta_a fed back (N = 4): the unconstrained design peaks at 2.88 (at 425 kt, 20,000 ft, 30 rad/s)
    p = rpv_problem(4, "p,phi,delta_a")
    free = design(p, options={"grid": 11})
    free_peaks, _ = sensitivity_peaks(p, free.gain)
    assert free_peaks.max() > 2.5
    res = design(p, options={"max_sensitivity": 2.0, "grid": 11})
    ref = _check_design(res, p, 2.0)
    assert ref.max() == pytest.approx(2.0, rel=1e-4)  # active
    assert res.fun >= free.fun  # measured +0.49 %
    steps = res.solver_stats["continuation"]
    origin = 1.01 * free_peaks.max()  # from the free optimum's peak (1 % above: a feasible certificate)
    assert steps[0]["levels"][2] == pytest.approx(origin + 0.01 * (2.0 - origin), rel=1e-4)
    report = text_report(res)
    assert "input sensitivity ||(I + L)^-1||_inf <= 2 (max_sensitivity): met" in report
    assert "gain x0.667 to x2 (-3.5 dB, +6.0 dB), phase +-29.0 deg" in report
    obj = valid(res)
    assert obj["checks"]["sensitivity"]["guaranteed_margins"]["phase_deg"] == pytest.approx(28.955, abs=1e-3)


@pytest.mark.slow
def test_rpv_full_state_with_gamma_below_its_peak():
    # full state (N = 9): the unconstrained peak is 1.0457 (N = 25: 1.0370), below 2, so gamma = 1.02
    p = rpv_problem(9)
    free = rpv_design(9)
    assert sensitivity_peaks(p, free.gain)[0].max() > 1.04
    res = design(p, options={"max_sensitivity": 1.02, "grid": 11})
    _check_design(res, p, 1.02)
    assert res.fun >= free.fun


def test_a_large_gamma_is_inactive_the_same_design():
    p = rpv_problem(4)
    free = rpv_design(4)
    res = design(p, options={"max_sensitivity": 1e3})
    assert res.success and res.checks["sensitivity"]["met"]
    assert np.abs(res.gain - free.gain).max() <= 1e-6 * np.abs(free.gain).max()
    assert res.fun == pytest.approx(free.fun, rel=1e-9)


def test_two_inputs_of_different_scales():
    # R = diag(1, 400): the inputs are scaled differently (tu = 1, 0.05), to which the MIMO sensitivity
    # is not invariant; the certificate must bound the unscaled S_u
    rng = np.random.default_rng(11)
    n, m = 4, 2
    A0 = rng.standard_normal((n, n)) / 2
    A0 -= (np.linalg.eigvals(A0).real.max() + 0.2) * np.eye(n)
    A1 = 0.2 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m)) * np.array([1.0, 10.0])
    pts = PointSet(uniform_grid([(-1.0, 1.0)], [3]))
    p = Problem(Plant(Affine(A0, A1), B), np.eye(n), np.diag([1.0, 400.0]), np.eye(n), pts)
    free = design(p)
    peak = sensitivity_peaks(p, free.gain)[0].max()
    gamma = 1 + 0.6 * (peak - 1)
    res = design(p, options={"max_sensitivity": gamma})
    ref = _check_design(res, p, gamma)
    assert ref.max() == pytest.approx(gamma, rel=1e-4) and res.fun >= free.fun
    # what the certificate bounds: ||[S_u; sqrt(eps) Tx^-1 (sI - Acl)^-1 B kappa]||_inf <= gamma, kappa the
    # inputs' common scale (graph.SENSITIVITY_EPS); a per-input scaling would have bounded another S_u
    from mecc_nlp.lq.scaling import Scaling

    eps = res.solver_stats["sensitivity_eps"]
    sc = Scaling.for_problem(p)
    kappa = np.exp(np.log(sc.tu).mean())
    Acl, B, Cc = loop_matrices(p, res.gain)
    T = np.diag(sc.tx)
    Ti = np.diag(1 / sc.tx)
    certified = hinf_peaks(Ti @ Acl @ T, Ti @ B * kappa, Cc @ T / kappa, eps)[0]
    assert eps == 1e-4 and certified.max() <= gamma * (1 + 1e-6) and (certified >= ref * (1 - 1e-9)).all()
    per_input = hinf_peaks(Ti @ Acl @ T, Ti @ B * sc.tu, (Cc @ T) / sc.tu[:, None])[0]  # Tu^-1 S_u Tu
    assert np.abs(per_input - ref).max() > 1e-3  # not the same: the scaled inputs' S_u is another matrix


def test_auto_chooses_the_nlp_and_the_command_line_takes_the_bound(capsys):
    assert choose_method(DesignSpec(constraints=Constraints(max_sensitivity=2.0))) == "nlp"
    code = main(["design", "rpv_lateral", "--points", "4", "--max-sensitivity", "1.015", "--grid", "5", "--json"])
    obj = cli_json(capsys.readouterr().out)
    assert code == 0 and obj["success"] and obj["method"] == "nlp"
    assert obj["checks"]["sensitivity"]["worst_peak"] <= 1.015 * (1 + 1e-6)
    assert "sensitivity" in obj["choice"]


def test_continuation_is_needed_from_the_unconstrained_optimum(monkeypatch):
    # one solve at the target from the unconstrained optimum (its certificate infeasible there) diverges
    # for r, phi fed back (unconstrained peak 4.04, gamma = 2); the continuation's steps reach it
    import mecc_nlp.methods.nlp.continuation as cont

    p = rpv_problem(4, "r,phi")
    res = design(p, options={"max_sensitivity": 2.0, "grid": 5})
    _check_design(res, p, 2.0)
    monkeypatch.setattr(cont, "FIRST_STEP", 1.0)
    monkeypatch.setattr(cont, "FIRST_STEP_MAX_ITER", 300)
    direct = design(p, options={"max_sensitivity": 2.0, "grid": 5})
    first = direct.solver_stats["continuation"][0]
    assert first["levels"][2] == 2.0 and first["status"] != "Solve_Succeeded"


def test_an_unreachable_bound_is_reported_as_such():
    # r, phi, delta_a fed back: the smallest worst-point peak this structure reaches near its optimum is about
    # 19.7 (a Nelder-Mead search on the peak itself finds 19.72): gamma = 2 cannot be certified
    p = rpv_problem(4, "r,phi,delta_a")
    res = design(p, options={"max_sensitivity": 2.0, "grid": 5})
    assert not res.success and res.status == "iteration_limit"
    assert "continuation's last feasible gain (levels [None, None, 19.7" in res.message
    assert res.checks["sensitivity"]["met"] is False
    assert "input sensitivity ||(I + L)^-1||_inf <= 2 (max_sensitivity): NOT met" in text_report(res)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "value, why",
    [
        (1.0, "its peak is at least 1"),
        (0.5, "its peak is at least 1"),
        (-2, "its peak is at least 1"),
        (float("nan"), "got nan"),
        (float("inf"), "got inf"),
        (True, "got True"),
        ("2", "got '2'"),
        (1e101, "at most 1e"),
    ],
)
def test_a_bad_sensitivity_bound_is_refused_saying_why(value, why):
    with pytest.raises(OptionError, match="max_sensitivity must be a finite number greater than 1") as e:
        Constraints(max_sensitivity=value)
    assert why in str(e.value)
    with pytest.raises(OptionError, match="max_sensitivity must be"):
        design(rpv_problem(4), options={"max_sensitivity": value})


def test_a_bad_max_sensitivity_on_the_command_line_exits_2(capsys):
    assert main(["design", "rpv_lateral", "--points", "4", "--max-sensitivity", "0.9"]) == 2
    err = capsys.readouterr().err
    assert "mecc-nlp: error: max_sensitivity must be a finite number greater than 1" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as stop:  # argparse's own refusal: usage and the flag named, exit 2
        main(["design", "rpv_lateral", "--points", "4", "--max-sensitivity", "big"])
    assert stop.value.code == 2 and "argument --max-sensitivity: invalid float value: 'big'" in capsys.readouterr().err


def test_the_sensitivity_bound_is_refused_where_it_cannot_be_imposed():
    p = rpv_problem(4)
    for method in ("reduced", "gradient"):
        with pytest.raises(
            OptionError, match=rf"sensitivity constraints .* need the full-space NLP \(method='nlp'\), not the {method}"
        ):
            design(p, method=method, options={"max_sensitivity": 2.0})
    from mecc_nlp.scenarios import rpv_lateral

    with pytest.raises(OptionError, match="continuous-time only for now"):
        design(rpv_lateral.problem(points=4, dt=0.05), options={"max_sensitivity": 2.0})
    from mecc_nlp.forms.compensator import design_compensator

    with pytest.raises(OptionError, match="not implemented for dynamic compensators"):
        design_compensator(p, 1, options={"max_sensitivity": 2.0})


def test_a_gain_over_the_bound_fails_the_independent_check():
    # the unconstrained optimum judged against a bound below its peak: a converged solver's word is not enough
    p = rpv_problem(4, "p,phi,delta_a")
    free = design(p, options={"grid": 5})
    spec = DesignSpec(constraints=Constraints(max_sensitivity=2.0))
    res = assess(p, free.gain, Termination("optimal", "a solver said so", 1), method="nlp", spec=spec)
    assert not res.success and res.status == "verification_failed"
    assert (
        "the input sensitivity peaks at 2.88" in res.message and "> 2 (max_sensitivity) at design point" in res.message
    )


def test_bad_plant_parameters_for_the_peaks_are_refused_naming_w():
    p = rpv_problem(4)
    C = rpv_design(4).gain
    for W, what in (
        (np.zeros((3, 5)), "got shape 3x5"),
        (np.full((2, 2), np.nan), "got non-finite values"),
        ("fast", "got 'fast'"),
        (np.zeros((2, 2, 2)), "got shape 2x2x2"),
    ):
        with pytest.raises(ProblemError, match="W must be plant parameters") as e:
            sensitivity_peaks(p, C, W)
        assert what in str(e.value)
    peaks, freqs = sensitivity_peaks(p, C, np.zeros((0, 2)))  # no plants: nothing to compute
    assert peaks.shape == freqs.shape == (0,)
    with pytest.raises(ProblemError, match="non-finite entry nan"):
        sensitivity_peaks(p, C * np.nan)


def test_a_defective_loop_and_a_peak_at_zero_frequency():
    # a Jordan block (the eigenvectors are not a basis: the response is solved directly) and a peak at w = 0
    A = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, -1.0]])
    B, Cc = np.array([[0.0], [0.0], [1.0]]), np.array([[2.0, -1.0, 0.5]])
    peak, _ = hinf_peaks(A[None], B[None], Cc[None])
    assert peak[0] == pytest.approx(reference_peak(A, B, Cc), rel=RTOL)
    peak, freq = hinf_peaks(np.array([[[-0.01]]]), np.array([[[1.0]]]), np.array([[[0.009]]]))
    assert peak[0] == pytest.approx(1.9, rel=1e-12) and freq[0] == 0.0  # |1 + 0.009 / (jw + 0.01)| at w = 0


def test_a_peak_at_infinite_frequency_is_reported_in_strict_json():
    # x' = a x + u, u = -c x with a < 0 < c: |S_u(jw)| = |jw - a| / |jw - a + c| < 1 at every finite w
    pts = PointSet(uniform_grid([(-1.0, 1.0)], [2]))
    p = Problem(Plant(Affine([[-1.0]], [[0.5]]), [[1.0]]), [[1.0]], [[1.0]], [[1.0]], pts)
    res = design(p, options={"max_sensitivity": 1.5})
    s = res.checks["sensitivity"]
    assert res.success and s["peaks"] == [1.0, 1.0] and s["frequencies"] == [np.inf, np.inf]
    obj = valid(res)
    assert obj["checks"]["sensitivity"]["frequencies"] == [None, None]
    assert obj["non_finite"]["checks.sensitivity.worst_frequency"] == "inf"
    assert "worst design-point peak 1 at point 0 (-1), infinite frequency" in text_report(res)
