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
