"""Plate transport through relays that lose 5 % of the datagrams in bursts on every link (issue 16).

A shortened real-time run of `plate_transport` (five agents, the simulator with the plate, the
navigator's references, paths and maps) per scheme: every agent reaches the simulator only
through its own UdpRelay in front of the simulator's mixed-reliability endpoint, both directions
losing 5 % in Gilbert-Elliott bursts (fades of 50 ms on average). The full run and its formation
error against the loss-free run are in docs/results.md ("Lossy links").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from palanquin.latency.relay import Impairment
from palanquin.latency.sweep import run_lossy

DURATION_S = 4.0  # simulated: the formation sets off with the plate; the full run is 130 s
BURSTS = Impairment(loss=0.05, burst_s=0.05)  # 50 ms fades on average (continuous-time Gilbert-Elliott)


@pytest.fixture(scope="module", params=["sdmpc", "idmpc"])
def run(request, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp(f"plate-{request.param}")
    return run_lossy("plate_transport", scheme=request.param, imp=BURSTS, out=Path(out) / "run",
                     duration_s=DURATION_S, iterations=2 if request.param == "idmpc" else None)


def test_the_plate_rides_on_through_burst_loss_on_every_link(run):
    plate = run["plate"]
    assert plate["dropped"] is False
    assert plate["min_active_contacts"] == 5  # no robot lost its contact under the plate
    assert run["collisions"]["total"] == 0


def test_the_links_lost_datagrams_and_the_candidates_stood_in(run):
    relays = run["relays"]
    assert len(relays) == 5 and all(r["transport"] == "udp" for r in relays)
    for r in relays:  # no relay overflowed: what was lost, the emulated fades took
        assert r["up"]["overflow"] == 0 and r["down"]["overflow"] == 0
    # a short run sees few 50 ms fades per link (about one a second), so the loss is judged over
    # all ten link directions: near its stationary 5 %
    lost = sum(r[d]["lost"] for r in relays for d in ("up", "down"))
    sent = sum(r[d]["chunks"] for r in relays for d in ("up", "down"))
    assert 0.01 < lost / sent < 0.15
    assert run["candidates_used"] > 0  # what was lost, the shifted candidates stood in for


def test_shape_error_is_the_brute_force_best_scale_distance():
    """The plate figure's shape error (palanquin/latency/plate.py) against a grid search over the
    scale: the least-squares scale's largest distance is never worse than the grid's by more than
    the grid's step could explain, and a formation moved and scaled exactly has none."""
    import numpy as np

    from palanquin.latency.plate import shape_error_m

    rng = np.random.default_rng(5)
    offsets = rng.normal(size=(5, 2))
    offsets -= offsets.mean(axis=0)
    scale = rng.uniform(0.3, 1.5, size=20)
    exact = rng.normal(size=(20, 1, 2)) + scale[:, None, None] * offsets[None]
    assert np.allclose(shape_error_m(exact, offsets), 0.0, atol=1e-12)
    noisy = exact + rng.normal(scale=0.05, size=exact.shape)
    got = shape_error_m(noisy, offsets)
    rel = noisy - noisy.mean(axis=1, keepdims=True)
    grid = np.linspace(0.0, 2.0, 2001)
    # least squares minimises the sum of squares, the grid here the same sum: same scale, same max
    ss = ((rel[:, None] - grid[None, :, None, None] * offsets[None, None]) ** 2).sum(axis=(2, 3))
    best = grid[np.argmin(ss, axis=1)]
    brute = np.linalg.norm(rel - best[:, None, None] * offsets[None], axis=2).max(axis=1)
    assert np.allclose(got, brute, atol=2e-3 * np.abs(offsets).max())
