"""Generated formations are valid for every N in 3 ... 20 and every shape: offsets centred on
the COM, robots apart by the spacing (a grid's centred robots by spacing / sqrt 2), the COM carried by at
least three non-aligned robots (contract/support.py), the solve order walking neighbours; and
the scenarios built from them (``--robots N``) place a plate that rests on the formation,
stays supported down to the navigation's smallest scale, and start robots apart."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.config.fleet import load_fleet
from contract.config.formation import SHAPES, FormationSpec, formation_offsets_m
from contract.config.loader import ConfigError
from contract.config.scenario import load_scenario, with_robots
from contract.support import minimum_supported_scale, supports_hold

N_RANGE = range(3, 21)


@settings(max_examples=300, deadline=None)
@given(shape=st.sampled_from(SHAPES), n=st.integers(3, 20), spacing=st.floats(0.4, 3.0))
def test_generated_offsets_are_centred_apart_and_carry_the_com(shape, n, spacing):
    r = formation_offsets_m(FormationSpec(shape, n, spacing))
    assert r.shape == (n, 2)
    np.testing.assert_allclose(r.mean(axis=0), 0.0, atol=1e-12)
    gaps = np.linalg.norm(r[:, None] - r[None], axis=2)[np.triu_indices(n, 1)]
    # neighbours in a row or around the ring are `spacing` apart; a grid's centred robots
    # spacing / sqrt(2) from their cell's corners
    closest = spacing / np.sqrt(2.0) if shape == "grid" else spacing
    assert gaps.min() >= closest * (1 - 1e-9)
    ok, reason = supports_hold(r, np.zeros(2))  # >= 3 non-aligned robots, the COM inside their hull
    assert ok, reason


@pytest.mark.parametrize("shape", SHAPES)
def test_the_solve_order_walks_from_neighbour_to_neighbour(shape):
    d = 1.0
    for n in N_RANGE:
        r = formation_offsets_m(FormationSpec(shape, n, d))
        step = np.linalg.norm(np.diff(r, axis=0), axis=1)
        if shape == "grid":  # the full rectangle first, then the robots at cell centres
            walked = n - sum(1 for p in r if not np.allclose(np.round(p - r[0], 9) % d, 0.0, atol=1e-9))
            step = step[: walked - 1]
        assert step.max() <= np.hypot(d, 0.5 * d) + 1e-9, (shape, n, step.max())


def _plate_corners(size):
    a, b = 0.5 * np.asarray(size)
    return np.array([[a, b], [-a, b], [-a, -b], [a, -b]])


@pytest.mark.parametrize("shape", ["grid", "two_rows"])
def test_plate_transport_for_every_n_rests_its_plate_on_the_formation_down_to_the_smallest_scale(shape):
    base = load_scenario("plate_transport")
    for n in N_RANGE:
        sc = with_robots(base, n, shape)  # raises if the plate does not rest (the scenario's own checks)
        fleet, plate = sc.fleet, sc.plate
        assert fleet.n == n and len(set(fleet.ids)) == n and len({r.marker for r in fleet.robots}) == n
        rel = sc.start_m - sc.start_m.mean(axis=0)
        np.testing.assert_allclose(rel, fleet.offsets_m, atol=1e-9)  # starts in formation
        half = 0.5 * np.asarray(plate.size_m)
        assert np.all(np.abs(rel) < half)  # every robot under the plate
        gaps = np.linalg.norm(rel[:, None] - rel[None], axis=2)[np.triu_indices(n, 1)]
        assert gaps.min() > fleet.robot.diameter_m  # and none overlapping
        nav = fleet.navigation
        assert nav.plate_size_m == plate.size_m
        for s in (1.0, nav.scaling.min_scale):
            ok, reason = supports_hold(s * fleet.offsets_m, np.zeros(2))
            assert ok, (n, s, reason)
        smallest = minimum_supported_scale(fleet.offsets_m, half, support_margin_m=nav.support_margin_m,
                                           max_overhang_m=nav.max_overhang_m)
        assert nav.scaling.min_scale >= smallest - 1e-12
        mapper = fleet.offsets_m[fleet.index(nav.mapper)]
        assert mapper[0] == pytest.approx(fleet.offsets_m[:, 0].max())  # the front robot maps
        density = base.plate.mass_kg / np.prod(base.plate.size_m)  # [kg/m^2], the same panel
        assert plate.mass_kg / np.prod(plate.size_m) == pytest.approx(density, rel=1e-12)


def test_a_ring_that_cannot_carry_a_rectangular_plate_is_refused_naming_the_flag():
    base = load_scenario("plate_transport")
    with pytest.raises(ConfigError, match="--robots.*ring cannot carry a rectangular plate"):
        with_robots(base, 20, "ring")


@pytest.mark.parametrize("shape", SHAPES)
def test_formation_acquisition_for_every_n_starts_scattered_and_apart(shape):
    base = load_scenario("formation_acquisition")
    for n in N_RANGE:
        sc = with_robots(base, n, shape)
        d = np.linalg.norm(sc.start_m[:, None] - sc.start_m[None], axis=2)[np.triu_indices(n, 1)]
        assert d.min() > sc.fleet.robot.diameter_m
        np.testing.assert_allclose(sc.start_m.mean(axis=0), base.start_m.mean(axis=0), atol=1e-9)
        rel = sc.start_m - sc.start_m.mean(axis=0)
        assert np.abs(rel - sc.fleet.offsets_m).max() > 0.3  # not already in formation


def test_a_fleet_variant_generates_its_robots_and_refuses_a_spacing_at_which_they_touch(tmp_path):
    path = tmp_path / "ten.yaml"
    path.write_text("extends: five_plate\nfleet: ten\nformation: {shape: ring, robots: 10, spacing_m: 0.8}\n")
    fleet = load_fleet(path)  # the generated formation replaces five_plate's list of robots
    assert fleet.ids == tuple(f"r{i}" for i in range(1, 11))
    np.testing.assert_allclose(fleet.offsets_m, formation_offsets_m(FormationSpec("ring", 10, 0.8)))
    path.write_text("extends: five_plate\nfleet: ten\nformation: {shape: grid, robots: 5, spacing_m: 0.5}\n")
    with pytest.raises(ConfigError, match="formation.spacing_m.*would touch"):
        load_fleet(path)  # the centred robot is 0.35 m from the corners, the robots 0.37 m wide
