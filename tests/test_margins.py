"""Loop margins at the plant input (issue 18, item 1, first part): closed forms, python-control
where the open loop is stable, and an independent eigenvalue scan everywhere."""

from __future__ import annotations

import numpy as np
import pytest

from mecc_nlp import ProblemError, design
from mecc_nlp.analysis.margins import loop_margins, siso_margins

from .helpers import rpv_problem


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


def test_margins_are_refused_for_several_inputs_or_an_unstable_nominal_loop():
    with pytest.raises(ProblemError, match="stable nominal closed loop"):
        siso_margins(np.array([[1.0]]), np.array([1.0]), np.array([0.5]))
    p = rpv_problem(4)
    with pytest.raises(ProblemError, match="continuous time"):
        loop_margins(p.derive(dt=0.05), np.zeros((1, 5)))


def test_the_worst_margins_over_the_envelope_are_those_of_their_grid_points():
    from mecc_nlp.analysis.margins import envelope_margins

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
