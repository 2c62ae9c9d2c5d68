"""Loop margins at the plant input (issue 18, item 1): closed forms, python-control where the open
loop is stable, an independent eigenvalue scan everywhere; disk margins and the input sensitivity
against dense frequency sweeps; the margin requirements of the post-check, the API and the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from mecc_nlp import OptionError, ProblemError, Spec, design, postcheck
from mecc_nlp.analysis.margins import (
    disk_field,
    disk_gains,
    loop_margins,
    margins_at,
    siso_margins,
    siso_margins_batch,
)
from mecc_nlp.analysis.sensitivity import guaranteed_margins
from mecc_nlp.cli import EXIT_FAILED, EXIT_INPUT, EXIT_OK, main, parse_margins

from .helpers import cli_json, random_plant_problem, rpv_design, rpv_problem


@pytest.mark.parametrize("K, a", [(3.0, 1.0), (10.0, 2.0), (0.5, 1.0)])
def test_a_first_order_loop_has_its_closed_form_margins(K, a):
    # L = K / (s + a): no finite upper gain margin, a pole at 0 for k = -a / K, and for K > a the
    # crossover w = sqrt(K^2 - a^2) with phase margin pi - atan(w / a)
    m = siso_margins(np.array([[-a]]), np.array([1.0]), np.array([K]))
    assert m.gain_upper is None and m.gain_lower == pytest.approx(-a / K)
    if K > a:
        w = np.sqrt(K**2 - a**2)
        assert m.w_phase == pytest.approx(w) and m.phase == pytest.approx(np.pi - np.arctan(w / a))
        assert m.delay == pytest.approx(m.phase / w)
    else:
        assert m.phase is None and m.delay is None  # |L| < 1 everywhere: no rotation destabilizes


def test_a_double_integrator_with_lead_matches_python_control():
    control = pytest.importorskip("control")
    G = control.tf([1], [1, 0, 0]) * control.tf([10, 10], [1, 10])
    ss = control.ss(G)
    m = siso_margins(ss.A, ss.B[:, 0], ss.C[0])
    gm, pm, _, _, wpm, _ = control.stability_margins(G)
    assert m.phase == pytest.approx(np.deg2rad(pm), rel=1e-9) and m.w_phase == pytest.approx(wpm, rel=1e-9)
    assert m.gain_upper is None and np.isinf(gm)
    assert m.gain_lower == pytest.approx(0.0, abs=1e-9)  # the gain cut to zero leaves the poles at 0


def _scan(A, b, c, k):
    """The largest closed-loop real part at gain factor k (an independent eigenvalue scan)."""
    return np.linalg.eigvals(A - k * np.outer(b, c)).real.max()


def test_rpv_margins_match_python_control_where_stable_and_an_eigenvalue_scan_everywhere():
    control = pytest.importorskip("control")
    p = rpv_problem(25)
    res = design(p, method="reduced")
    W = p.envelope.parameters(np.array([[290.0, 36_000.0], [425.0, 20_000.0], [357.5, 28_000.0], [300.0, 21_000.0]]))
    A, B, H = p.plant.stack(W)
    margins = loop_margins(p, res.gain, W)
    stable_seen = 0
    for i, m in enumerate(margins):
        b, c = B[i][:, 0], (res.gain @ H[i])[0]
        assert _scan(A[i], b, c, 1.0) < 0
        if m.gain_upper is not None:  # just below the factor stable, just above a pole past the axis
            assert _scan(A[i], b, c, m.gain_upper * (1 - 1e-6)) < 0 < _scan(A[i], b, c, m.gain_upper * (1 + 1e-3))
        if m.gain_lower is not None and m.gain_lower > 0:
            assert _scan(A[i], b, c, m.gain_lower * (1 + 1e-6)) < 0 < _scan(A[i], b, c, m.gain_lower * (1 - 1e-3))
        if m.phase is not None:  # the rotation exp(-j phi) puts a pole on the axis
            ev = np.linalg.eigvals(A[i] - np.exp(-1j * np.sign(m.phase) * m.phase) * np.outer(b, c))
            rot = [np.linalg.eigvals(A[i] - np.exp(-1j * s * m.phase) * np.outer(b, c)).real.max() for s in (1, -1)]
            assert min(abs(r) for r in rot) < 1e-6 * max(1.0, np.abs(ev).max())
        if np.linalg.eigvals(A[i]).real.max() < 0:  # a stable open loop: python-control's margins agree
            stable_seen += 1
            L = control.ss(A[i], B[i], c[None, :], 0)
            gm, pm, _, wgm, wpm, _ = control.stability_margins(L)
            assert m.phase == pytest.approx(np.deg2rad(abs(pm)), rel=1e-6)
            if np.isfinite(gm) and gm > 1:
                assert m.gain_upper == pytest.approx(gm, rel=1e-6) and m.w_gain_upper == pytest.approx(wgm, rel=1e-6)
    assert stable_seen >= 1


def test_margins_are_refused_for_an_unstable_nominal_loop_or_discrete_time():
    with pytest.raises(ProblemError, match="stable nominal closed loop"):
        siso_margins(np.array([[1.0]]), np.array([1.0]), np.array([0.5]))
    p = rpv_problem(4)
    with pytest.raises(ProblemError, match="continuous time"):
        loop_margins(p.derive(dt=0.05), np.zeros((1, 5)))


def test_the_worst_margins_over_the_envelope_are_those_of_their_grid_points():
    from mecc_nlp.analysis.postcheck import envelope_margins

    p = rpv_problem(25)
    res = design(p, method="reduced")
    em = envelope_margins(p, res.gain, grid=9)  # 9 x 9: every point of the 5 x 5 design grid among them
    assert em.n_points == 81 and em.phase is not None
    at = np.array([em.phase_at])
    again = loop_margins(p, res.gain, p.envelope.parameters(at))[0]
    assert again.phase == pytest.approx(em.phase, rel=1e-12)
    design_points = loop_margins(p, res.gain)
    assert em.phase <= min(m.phase for m in design_points if m.phase is not None) + 1e-12
    if em.gain_lower is not None:
        at = np.array([em.gain_lower_at])
        assert loop_margins(p, res.gain, p.envelope.parameters(at))[0].gain_lower == pytest.approx(em.gain_lower)
    with pytest.raises(ProblemError, match="unstable on"):
        envelope_margins(p, np.zeros((1, 5)), grid=5)  # the open loop is unstable on part of the envelope


def test_a_factor_where_the_poles_only_approach_the_loop_zeros_is_no_gain_margin():
    # at 310 kt / 30,560 ft the pencil has a real root near 3.8e13 where the loop's poles sit on
    # its zeros in rounding: no crossing, so no (finite) upper gain margin
    p = rpv_problem(25)
    res = design(p, method="reduced")
    m = loop_margins(p, res.gain, p.envelope.parameters(np.array([[310.25, 30_560.0]])))[0]
    assert m.gain_upper is None


# ---- disk margins and the input sensitivity ------------------------------------------------


def _sweep(Acl, B, CH, w):
    """S(jw) = I - C H (jw I - Acl)^{-1} B on a frequency array (F x m x m), by linear solves."""
    n = Acl.shape[0]
    G = np.array([CH @ np.linalg.solve(1j * x * np.eye(n) - Acl, B) for x in w])
    return np.eye(B.shape[1]) - G


def _random_loops(n, m, count, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        A = rng.standard_normal((n, n))
        B = rng.standard_normal((n, m))
        K = rng.standard_normal((m, n))
        if np.linalg.eigvals(A - B @ K).real.max() < -0.05:
            out.append((A, B, K))
    return out


def _sweep_peak(fun, w):
    """The peak of fun(w) (a function of one frequency) by a dense sweep refined by scipy's bounded
    scalar search between the largest sample's neighbours: independent of the package's search."""
    from scipy.optimize import minimize_scalar

    vals = np.array([fun(x) for x in w])
    k = int(np.argmax(vals))
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    if hi > lo:
        r = minimize_scalar(lambda x: -fun(x), bounds=(lo, hi), method="bounded", options={"xatol": 1e-12 * hi})
        return max(vals[k], -r.fun)
    return vals[k]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_siso_disk_margin_and_sensitivity_peak_equal_a_refined_sweep(seed):
    loops = _random_loops(4, 1, 6, seed)
    Acl = np.array([A - B @ K for A, B, K in loops])
    B = np.array([B for _, B, _ in loops])
    CH = np.array([K for _, _, K in loops])
    f = disk_field(Acl, B, CH)
    w = np.concatenate([[0.0], np.logspace(-3, 3, 6_001)])
    for i in range(len(loops)):

        def s_of(x, i=i):
            return complex(_sweep(Acl[i], B[i], CH[i], [x])[0, 0, 0])

        sens = max(_sweep_peak(lambda x: abs(s_of(x)), w), 1.0)  # 1: the limit at infinite frequency
        disk = max(_sweep_peak(lambda x: abs(s_of(x) - 0.5), w), 0.5)
        assert f.sensitivity_peak[i] == pytest.approx(sens, rel=1e-6)  # hinf_peaks: certified to 1e-6
        assert f.disk_loop[i] == pytest.approx(1 / disk, rel=1e-7)
        assert f.disk_multi[i] == f.disk_loop[i] == f.disk_multi_upper[i]  # one input: one disk margin


def _mu_two(Mx):
    """The structured singular value of a 2 x 2 matrix for two independent complex scalars: exact as
    the smallest largest singular value of D M D^{-1} over D = diag(d, 1) (two blocks: D-scaling is
    exact; the value is quasi-convex in log d)."""
    from scipy.optimize import minimize_scalar

    def s(t):
        d = np.exp(t)
        return np.linalg.norm(np.array([[Mx[0, 0], Mx[0, 1] / d], [Mx[1, 0] * d, Mx[1, 1]]]), 2)

    r = minimize_scalar(s, bounds=(-12.0, 12.0), method="bounded", options={"xatol": 1e-10})
    return min(r.fun, s(0.0))


def test_the_multiloop_disk_margin_is_bracketed_by_the_exact_mu_of_two_inputs():
    loops = _random_loops(4, 2, 3, 7)
    Acl = np.array([A - B @ K for A, B, K in loops])
    B = np.array([B for _, B, _ in loops])
    CH = np.array([K for _, _, K in loops])
    f = disk_field(Acl, B, CH)
    for i in range(len(loops)):
        w = np.logspace(-2, 2, 401)
        Mx = _sweep(Acl[i], B[i], CH[i], w) - 0.5 * np.eye(2)
        k = int(np.argmax([_mu_two(x) for x in Mx]))
        w = np.concatenate([w, np.linspace(w[max(k - 1, 0)], w[min(k + 1, 400)], 201)])  # refined near the peak
        S = _sweep(Acl[i], B[i], CH[i], w)
        Mx = S - 0.5 * np.eye(2)
        mu = max(max(_mu_two(x) for x in Mx), 0.5)  # 0.5: the limit at infinite frequency
        assert f.sensitivity_peak[i] >= np.linalg.norm(S, ord=2, axis=(1, 2)).max() * (1 - 1e-9)
        assert f.sensitivity_peak[i] == pytest.approx(np.linalg.norm(S, ord=2, axis=(1, 2)).max(), rel=1e-3)
        loop = max(np.abs(np.diagonal(Mx, axis1=1, axis2=2)).max(), 0.5)
        assert f.disk_loop[i] == pytest.approx(1 / loop, rel=1e-3)
        # guaranteed <= true <= upper; all loops at once never beats one loop at a time
        assert f.disk_multi[i] <= 1 / mu * (1 + 1e-6)
        assert 1 / mu <= f.disk_multi_upper[i] * (1 + 1e-3)
        assert f.disk_multi[i] <= f.disk_loop[i] * (1 + 1e-9)
        assert f.disk_multi[i] >= 0.9 / mu  # the balanced bound is close (measured within a few per cent)


def test_the_disk_margin_guarantees_lie_within_the_classical_margins_over_the_rpv_envelope():
    p = rpv_problem(25)
    res = rpv_design(25, method="reduced")
    W = p.envelope.parameters(p.envelope.grid([9, 9]))
    f = margins_at(p, res.gain, W)
    lo, hi, ph = (np.array(x) for x in zip(*(disk_gains(a) for a in f.disk.disk_loop)))
    assert np.all(f.gain_upper_db >= 20 * np.log10(hi) - 1e-9)
    assert np.all(f.gain_lower_db >= -20 * np.log10(lo) - 1e-9)
    assert np.all(f.phase_deg >= np.rad2deg(ph) - 1e-9)
    # and the sensitivity peak's guarantee holds too: |1 + L| >= 1 / peak
    for gl, gu, pm, g in zip(f.gain_lower_db, f.gain_upper_db, f.phase_deg, f.disk.sensitivity_peak):
        if g > 1:
            gm = guaranteed_margins(g)
            assert gu >= gm["gain_upper_db"] - 1e-9 and gl >= -gm["gain_lower_db"] - 1e-9
            assert pm >= gm["phase_deg"] - 1e-9


def test_the_batched_margins_are_the_one_loop_margins():
    loops = _random_loops(5, 1, 8, 3)
    A = np.array([A for A, _, _ in loops])
    b = np.array([B[:, 0] for _, B, _ in loops])
    c = np.array([K[0] for _, _, K in loops])
    batch = siso_margins_batch(A, b, c)
    for i in range(len(loops)):
        one = siso_margins(A[i], b[i], c[i])
        for name, v in batch.items():
            got = getattr(one, name)
            assert (got is None and np.isnan(v[i])) or got == pytest.approx(v[i], rel=1e-12)
        if one.gain_upper is not None:  # checked by an eigenvalue scan, loop by loop
            assert (
                _scan(A[i], b[i], c[i], one.gain_upper * (1 - 1e-6))
                < 0
                < _scan(A[i], b[i], c[i], one.gain_upper * 1.001)
            )


def test_two_inputs_are_broken_loop_at_a_time():
    p = random_plant_problem(4, m=2, points=4, seed=2)
    res = design(p, method="reduced")
    A, B, H = p.plant.stack(p.points.w)
    for k in (0, 1):
        ms = loop_margins(p, res.gain, channel=k)
        other = 1 - k
        for i, m in enumerate(ms):
            CH = res.gain @ H[i]
            Ak = A[i] - np.outer(B[i][:, other], CH[other])  # the other loop closed
            if m.gain_upper is not None:
                assert (
                    _scan(Ak, B[i][:, k], CH[k], m.gain_upper * (1 - 1e-6))
                    < 0
                    < _scan(Ak, B[i][:, k], CH[k], m.gain_upper * 1.001)
                )
            if m.gain_lower is not None and m.gain_lower > 0:
                assert (
                    _scan(Ak, B[i][:, k], CH[k], m.gain_lower * (1 + 1e-6))
                    < 0
                    < _scan(Ak, B[i][:, k], CH[k], m.gain_lower * 0.999)
                )
    with pytest.raises(ProblemError, match="channel 2 is not a plant input"):
        loop_margins(p, res.gain, channel=2)
    f = margins_at(p, res.gain, p.points.w)
    worst_loop = [min(loop_margins(p, res.gain, channel=k)[i].phase or np.inf for k in (0, 1)) for i in range(4)]
    assert np.allclose(f.phase_deg, np.rad2deg(worst_loop))


# ---- the post-check's margin requirements ---------------------------------------------------


def test_the_post_check_meets_or_fails_margin_requirements_and_says_where():
    p = rpv_problem(25)
    res = rpv_design(25, method="reduced")
    ok = postcheck(p, res.gain, grid=11, spec=Spec(gain_margin_db=6, phase_margin_deg=45))
    assert ok.meets_spec and ok.margins is not None and ok.margins.n_points == 121
    lower = ok.margins.worst["gain_lower_db"][0]
    assert 6 < lower < 20
    bad = postcheck(p, res.gain, grid=11, spec=Spec(gain_margin_db=lower + 1))
    assert not bad.meets_spec
    assert f"lower gain margin {lower:.4g} dB < {lower + 1:g} dB at" in bad.verdict()
    d = bad.to_dict()
    assert d["margins"]["gain_lower_db"] == pytest.approx(lower) and d["spec"]["gain_margin_db"] == lower + 1
    assert d["margins"]["gain_upper_db"] is None and "infinite" in d["margins"]["gain_upper_db_note"]
    # no margins asked: none computed
    assert postcheck(p, res.gain, grid=5).margins is None


def test_margins_of_a_gain_unstable_on_part_of_the_envelope_are_over_its_stable_points():
    p = rpv_problem(25)
    from mecc_nlp.studies.baseline import nominal_lqr

    lqr = nominal_lqr(p, grid=21, spec=Spec(phase_margin_deg=45))
    pc = lqr.postcheck
    assert pc.unstable_fraction > 0 and not pc.meets_spec
    assert np.isnan(pc.margins.field.phase_deg[pc.abscissa >= 0]).all()
    assert "unstable on" in pc.verdict() and "phase margin" in pc.verdict()


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"gain_margin_db": -6}, "gain_margin_db must be a gain margin in dB"),
        ({"phase_margin_deg": 270}, "phase margin in degrees, in (0, 180]"),
        ({"disk_margin": 3}, "disk margin alpha in (0, 2]"),
        ({"max_sensitivity": 0.9}, "it is 1 at infinite frequency"),
        ({"delay_margin": float("nan")}, "delay margin in seconds"),
        ({"gain_margin_db": True}, "gain margin in dB"),
    ],
)
def test_a_bad_margin_requirement_is_refused_with_its_name(kw, message):
    with pytest.raises(OptionError, match=message.replace("(", r"\(").replace(")", r"\)").replace("]", r"\]")):
        Spec(**kw)


def test_margins_asked_of_a_discrete_problem_are_refused_before_the_solve():
    p = rpv_problem(4).derive(dt=0.05)
    with pytest.raises(OptionError, match="continuous time"):
        design(p, method="reduced", options={"spec": Spec(gain_margin_db=6)})


@pytest.mark.parametrize(
    "text, fields",
    [
        ("6dB,45deg", {"gain_margin_db": 6.0, "phase_margin_deg": 45.0}),
        ("4.5 dB, 30 degrees, delay=0.05s", {"gain_margin_db": 4.5, "phase_margin_deg": 30.0, "delay_margin": 0.05}),
        ("disk=0.5,sensitivity=2", {"disk_margin": 0.5, "max_sensitivity": 2.0}),
    ],
)
def test_check_margins_items_are_read(text, fields):
    assert parse_margins(text) == fields


@pytest.mark.parametrize(
    "text, message",
    [
        ("6", "item '6' is not understood"),
        ("6dB,7dB", "gives the gain margin db twice"),
        ("", "names no requirement"),
        ("-6dB", "gain_margin_db must be a gain margin in dB"),
        ("sensitivity=1", "a peak input sensitivity > 1"),
    ],
)
def test_a_bad_check_margins_exits_2_naming_the_item(capsys, text, message):
    assert main(["check", "rpv_lateral", "--gain", "lqr", "--grid", "5", f"--check-margins={text}"]) == EXIT_INPUT
    assert message in capsys.readouterr().err


def test_check_margins_on_the_command_line_reports_the_worst_margins_in_text_and_json(capsys):
    res = rpv_design(25, method="reduced")
    gain = ",".join(repr(float(x)) for x in res.gain[0])
    argv = ["check", "rpv_lateral", f"--gain={gain}", "--grid", "11", "--check-margins", "6dB,45deg"]
    assert main(argv) == EXIT_OK
    out = capsys.readouterr().out
    assert "stability margins at the plant input, worst over the 11x11 grid:" in out
    assert "lower gain margin:" in out and "required >= 6 dB: met" in out and "phase margin:" in out
    assert main([*argv, "--json"]) == EXIT_OK
    m = cli_json(capsys.readouterr().out)["postcheck"]["margins"]
    assert m["gain_lower_db"] > 6 and m["phase_deg"] > 45 and set(m["phase_deg_at"]) == {"airspeed", "altitude"}
    assert main([*argv[:-1], "60deg,12dB", "--json"]) == EXIT_FAILED  # more than the gain has: fails its check
    out = cli_json(capsys.readouterr().out)
    assert not out["postcheck"]["meets_spec"] and "lower gain margin" in out["postcheck"]["verdict"]


@pytest.mark.slow
def test_a_compensator_is_broken_at_the_plant_input_with_its_own_states_inside_the_loop():
    from mecc_nlp.forms.compensator import design_compensator

    p = rpv_problem(4, feedback="p,r")
    res = design_compensator(p, 1, method="reduced")
    comp = res.compensator
    W = p.points.w
    f = margins_at(res.problem, res.gain, W)
    A, B, H = p.plant.stack(W)
    w = np.logspace(-2, 2, 40_001)
    for i in range(W.shape[0]):
        # L(jw) = K(jw) H (jw I - A)^{-1} B, K(s) = Dc + Cc (s I - Ac)^{-1} Bc: the crossover |L| = 1
        nc = comp.Ac.shape[0]
        L = np.array(
            [
                (
                    (comp.Dc + comp.Cc @ np.linalg.solve(1j * x * np.eye(nc) - comp.Ac, comp.Bc))
                    @ H[i]
                    @ np.linalg.solve(1j * x * np.eye(5) - A[i], B[i])
                )[0, 0]
                for x in w
            ]
        )
        cross = np.flatnonzero(np.diff(np.sign(np.abs(L) - 1.0)))
        pm = min(180 - abs(np.rad2deg(np.angle(L[k]))) for k in cross) if cross.size else np.inf
        assert f.phase_deg[i] == pytest.approx(pm, abs=0.05)
    assert np.isfinite(f.phase_deg).all()  # a crossover at every point: the comparison above is not inf == inf


def test_the_margin_map_is_drawn_from_the_command_line_and_a_bad_path_is_refused_first(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    png = tmp_path / "maps" / "margins.png"
    argv = ["check", "rpv_lateral", "--gain", "lqr", "--grid", "11", "--margin-map", str(png)]
    assert main(argv) == EXIT_FAILED  # the nominal LQR is unstable in a corner: its check fails, its map is drawn
    assert png.stat().st_size > 10_000 and f"margin map written to {png}" in capsys.readouterr().err
    for bad, message in ((tmp_path / "m.txt", "must name a .png file"), (tmp_path, "must name a .png file")):
        assert main([*argv[:-1], str(bad)]) == EXIT_INPUT
        assert message in capsys.readouterr().err


def test_margins_in_batches_are_the_margins_in_one(monkeypatch):
    import mecc_nlp.analysis.margins as mg

    p = rpv_problem(25)
    res = rpv_design(25, method="reduced")
    W = p.envelope.parameters(p.envelope.grid([15, 15]))
    whole = margins_at(p, res.gain, W)
    monkeypatch.setattr(mg, "MARGIN_CHUNK", 64)
    parts = margins_at(p, res.gain, W)  # 225 points in 4 batches
    for name in ("gain_upper_db", "gain_lower_db", "phase_deg", "delay", "w_phase", "stable"):
        np.testing.assert_array_equal(getattr(parts, name), getattr(whole, name))
    np.testing.assert_array_equal(parts.disk.sensitivity_peak, whole.disk.sensitivity_peak)


def test_refinement_adds_the_point_of_the_worst_margin_first():
    from mecc_nlp.studies.refine import refine

    p = rpv_problem(9, feedback="p,r")
    res = refine(p, method="reduced", options={"spec": Spec(phase_margin_deg=60), "grid": 15}, max_rounds=2, add=2)
    first, second = res.refinement
    assert not first["meets_spec"] and first["margins"]["phase_deg"] < 60
    worst = first["margins"]["phase_deg_at"]
    assert first["added"][0] == pytest.approx(worst)  # the point of the smallest phase margin comes first
    assert second["n_points"] == 11 and second["margins"]["phase_deg"] > first["margins"]["phase_deg"]


def test_several_inputs_report_loop_at_a_time_and_all_loops_at_once(capsys):
    argv = ["design", "compleib", "--set", "model=HE1", "--check-margins", "disk=0.5"]
    assert main(argv) == EXIT_OK
    out = capsys.readouterr().out
    assert "stability margins at the 2 plant inputs (loop at a time), worst over the 1 design point:" in out
    assert "disk margin, all loops at once (guaranteed):" in out and "at the design point" in out
    assert main([*argv, "--json"]) == EXIT_OK
    m = cli_json(capsys.readouterr().out)["postcheck"]["margins"]
    assert m["inputs"] == 2 and m["disk_multi"] <= m["disk_loop"]


def test_a_sensitivity_bound_imposed_at_the_points_is_checked_on_the_grid_too():
    p = rpv_problem(4, feedback="p,phi,delta_a")
    res = design(p, options={"max_sensitivity": 2.0, "grid": 21})
    pc = res.postcheck
    assert pc.spec.max_sensitivity == 2.0 and pc.margins is not None  # the default spec is what was imposed
    grid_peak = pc.margins.worst["sensitivity_peak"][0]
    points_peak = res.checks["sensitivity"]["worst_peak"]
    assert grid_peak >= points_peak * (1 - 1e-6)  # the design points (corners) lie on the grid
    assert res.success == (grid_peak <= 2.0 * (1 + 2e-6))
