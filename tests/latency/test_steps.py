"""The per-step figures after the warm-up: which steps are left out, the critical path and the
counters after it, against hand-computed answers; the default run length against the budget."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contract.messages import Telemetry
from palanquin.latency.steps import StepLog, warmup_steps
from palanquin.latency.sweep import DEFAULTS, MAX_RUN_S, STEPS_PER_RUN, default_duration_s


def test_the_warm_up_is_the_first_second_of_steps_and_at_least_two() -> None:
    assert [warmup_steps(ts) for ts in (0.2, 0.1, 0.05, 0.02)] == [5, 10, 20, 50]
    assert warmup_steps(0.7) == 2 and warmup_steps(0.2, warmup_s=0.0) == 0
    with pytest.raises(ValueError):
        warmup_steps(0.0)


def test_slow_start_up_steps_do_not_reach_the_figures_after_the_warm_up() -> None:
    n, k_w = 3, 2
    log = StepLog(n)
    # robot i at step k: latency 300 ms during the warm-up, then 1 ms (i + 1) + 0.1 ms k;
    # robot 0 misses a deadline at k = 1 (warm-up) and at k = 5 (after it); wait 0.5 ms
    for k in range(10):
        for i in range(n):
            if k == 7 and i == 2:
                continue  # an incomplete step: left out of the critical path
            lat = 0.3 if k < k_w else 0.001 * (i + 1) + 0.0001 * k
            log.add(Telemetry(robot=i, k=k, step_latency_s=lat, wait_time_s=0.0005, solve_time_s=0.0002,
                              deadline_misses=(k >= 1) + (k >= 5) if i == 0 else 0, candidates_used=0,
                              cpu_time_s=0.5 + 0.002 * k))
    log.add(Telemetry(robot=7, k=3))  # outside the fleet: counted, ignored
    fig = log.figures(k_w)
    crit = [3.0 + 0.1 * k for k in (2, 3, 4, 5, 6, 8, 9)]  # slowest robot: 3 ms + 0.1 ms k
    assert fig["steps"] == 7 and fig["warmup_steps"] == 2 and fig["steps_incomplete"] == 1
    assert fig["step_time_ms"]["median"] == pytest.approx(np.median(crit))
    assert fig["step_time_ms"]["p99"] == pytest.approx(np.percentile(crit, 99))
    assert fig["step_time_ms"]["max"] == pytest.approx(3.9)
    assert fig["deadline_misses"] == 1  # 2 in all, 1 of them during the warm-up
    assert fig["cpu_ms"] == pytest.approx([2.0] * n)  # 2 ms of CPU per step
    own_0 = [1.0 + 0.1 * k - 0.5 for k in range(k_w, 10)]
    assert fig["own_ms"][0] == pytest.approx(np.median(own_0)) and fig["solve_ms"] == pytest.approx([0.2] * n)
    assert math.isnan(fig["frame_age_ms"]) and log.ignored == 1
    rows = log.rows(k_w)
    assert [r["warmup"] for r in rows] == [k < k_w for k in range(10)]
    assert math.isnan(rows[7]["critical_path_ms"]) and rows[0]["critical_path_ms"] == pytest.approx(300.0)


def test_a_frame_age_is_recorded_once_per_step() -> None:
    log = StepLog(1)
    for k, age in ((0, 0.5), (1, 0.002), (1, 0.009), (2, 0.004)):
        log.frame(k, age)
        log.add(Telemetry(robot=0, k=k, step_latency_s=0.01))
    assert log.figures(1)["frame_age_ms"] == pytest.approx(3.0)  # median of 2 and 4 ms: the first arrival


def test_default_runs_give_200_steps_where_t_s_allows_and_the_default_grid_fits_half_an_hour() -> None:
    for ts in (0.05, 0.02):
        assert round(default_duration_s(ts) / ts) - warmup_steps(ts) >= STEPS_PER_RUN
    assert all(default_duration_s(ts) <= MAX_RUN_S for ts in DEFAULTS["ts_s"])
    # 32 network conditions x schemes, ~5 s of process start-up and shut-down per run on this host
    runs = len(DEFAULTS["schemes"]) * len(DEFAULTS["delays_ms"]) * len(DEFAULTS["jitters_ms"]) * \
        len(DEFAULTS["losses"])
    assert runs * sum(default_duration_s(ts) + 5.0 for ts in DEFAULTS["ts_s"]) <= 32 * 60
