"""Closed loop on formation_acquisition (paper Section 4.1, Figure 2)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from palanquin.evidence import com_error, constraint_violation
from palanquin.runner import run


@pytest.fixture(scope="module")
def runs():
    from contract.config.scenario import load_scenario

    base = load_scenario("formation_acquisition")
    out = {}
    for scheme in ("sdmpc", "idmpc", "central"):
        out[scheme] = run(dataclasses.replace(base, fleet=base.fleet.with_scheme(scheme)))
    return out


def settle_step(err: np.ndarray, tol: float) -> int | None:
    """First step from which the error stays below tol, or None."""
    above = np.nonzero(err >= tol)[0]
    if above.size == 0:
        return 0
    return None if above[-1] == err.size - 1 else int(above[-1] + 1)


@pytest.mark.parametrize("scheme", ["sdmpc", "idmpc", "central"])
def test_com_error_falls_below_one_centimetre_and_stays(runs, scheme):
    err = com_error(runs[scheme])
    assert err[0] > 2.0  # it starts far away
    step = settle_step(err, 0.01)
    assert step is not None, f"{scheme}: COM error never settles below 1 cm (final {err[-1]:.4f} m)"
    assert step * runs[scheme].fleet.controller.ts_s < 25.0


@pytest.mark.parametrize("scheme", ["sdmpc", "idmpc", "central"])
def test_no_constraint_is_violated(runs, scheme):
    violation = constraint_violation(runs[scheme])
    assert max(violation.values()) <= 1e-6, violation
    assert runs[scheme].fallback.sum() == 0 and runs[scheme].late_commands == 0


def test_formation_is_acquired(runs):
    for result in runs.values():
        rel = result.positions[-1] - result.positions[-1].mean(axis=0)
        np.testing.assert_allclose(rel, result.offsets_ref[-1], atol=0.01)


def test_both_schemes_settle_alike(runs):
    """The paper found the two schemes' COM error curves practically the same. Here the
    settling times agree within 3 s; the curves' largest gap (IDMPC with n_max = 1 lags
    while the 1/N convex combination builds up speed) is bounded and recorded in
    docs/results.md."""
    e_sd, e_id = com_error(runs["sdmpc"]), com_error(runs["idmpc"])
    ts = runs["sdmpc"].fleet.controller.ts_s
    assert abs(settle_step(e_sd, 0.01) - settle_step(e_id, 0.01)) * ts <= 3.0
    assert np.abs(e_sd - e_id).max() < 0.3
    # After the transient both are within a few centimetres of each other.
    late = slice(int(14.0 / ts), None)
    assert np.abs(e_sd[late] - e_id[late]).max() < 0.05


def test_lost_plans_leave_the_others_on_candidates_and_the_run_still_converges():
    """20 % of robot r2's plans are lost: the robots after it use its shifted previous plan
    (counted in telemetry), and the formation still reaches its setpoint."""
    from contract.bus import Fault
    from contract.config.scenario import load_scenario

    base = load_scenario("formation_acquisition")
    faulty = run(base, faults=[Fault("palanquin/four/robot/r2/plan", loss=0.2)], seed=3)
    assert com_error(faulty)[-1] < 0.01
    used = sum(t.candidates_used for t in faulty.telemetry.values())
    assert used > 0
    clean = run(base, duration_s=2.0)
    np.testing.assert_array_equal(clean.positions[:3], run(base, duration_s=2.0).positions[:3])
