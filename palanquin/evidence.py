"""What a run leaves behind: summary.json, trace.csv and pictures a person can look at.

The metrics are computed here from the run's arrays, never inside the controllers:
COM tracking error ||mean_i q_i - r_rc||, formation error ||q_i - mean q - r_i^Δ||, and the
largest amount by which any applied force, force change over one T_s or robot velocity
went beyond its bound (0 when nothing was violated).
"""

from __future__ import annotations

import csv
import json
import logging
import os
from pathlib import Path

import numpy as np

from sim.record import RunResult
from sim.world import CollisionEvent

log = logging.getLogger(__name__)


def com_error(result: RunResult) -> np.ndarray:
    """(K+1,) distance of the formation's COM from its reference [m]."""
    return np.linalg.norm(result.positions.mean(axis=1) - result.com_ref, axis=1)


def formation_error(result: RunResult) -> np.ndarray:
    """(K+1, N) distance of each robot from its place in the formation [m]."""
    rel = result.positions - result.positions.mean(axis=1, keepdims=True)
    return np.linalg.norm(rel - result.offsets_ref, axis=2)


def constraint_violation(result: RunResult) -> dict[str, float]:
    """Largest excess over |u| <= u_max, |u(t) - u(t - T_s)| <= Δu_max, |v| <= v_max."""
    rc = result.fleet.robot
    forces = result.forces.reshape(-1, *result.forces.shape[2:])  # (K n_sub, N, 2)
    n_sub = result.forces.shape[1]
    history = np.concatenate([np.zeros((n_sub, *forces.shape[1:])), forces])  # at rest before t=0
    rate = np.abs(history[n_sub:] - history[:-n_sub]).max(initial=0.0)
    return {
        "input": max(0.0, float(np.abs(forces).max(initial=0.0) - rc.u_max_n)),
        "rate": max(0.0, float(rate - rc.du_max_n)),
        "velocity": max(0.0, float(np.abs(result.sub_velocities).max(initial=0.0) - rc.v_max_m_s)),
    }


def summarize(result: RunResult) -> dict:
    fleet, ctrl = result.fleet, result.fleet.controller
    times = result.solve_time_s[np.isfinite(result.solve_time_s)] * 1e6
    e_com = com_error(result)
    e_form = formation_error(result)
    return {
        "scenario": result.scenario.name,
        "scheme": ctrl.scheme,
        "robots": list(fleet.ids),
        "steps": result.steps,
        "ts_s": ctrl.ts_s,
        "horizon": ctrl.horizon,
        "iterations": ctrl.idmpc.iterations if ctrl.scheme == "idmpc" else None,
        "com_error_final_m": float(e_com[-1]),
        "com_error_rms_m": float(np.sqrt(np.mean(e_com**2))),
        "formation_error_rms_m": float(np.sqrt(np.mean(e_form**2))),
        "constraint_violation": constraint_violation(result),
        "solve_time_us": _percentiles(times),
        "fallbacks": int(result.fallback.sum()),
        "late_commands": int(result.late_commands),
        "watchdog_stops": int(result.watchdog_stops),
        "rejected": {"sim": dict(result.rejected)},
        "complete": True,
        "wall_time_s": result.wall_time_s,
        "sim_time_s": result.steps * ctrl.ts_s,
        "collisions": collisions(result),
        "collision_events": collision_events(result),
        "clearance_m": clearance_figures(result),
        "plate": result.plate,
        **navigation_figures(result),
        **motion_figures(result),
        **outcome(result),
    }


def motion_figures(result: RunResult) -> dict:
    """Formation error peak (whole run, and RMS / peak while the formation is scaled below 1),
    acceleration and jerk RMS (whole run and until the goal).

    a_i(k) = (v_i(k+1) - v_i(k)) / T_s from the sampled velocities, jerk the same on a;
    RMS = sqrt(mean_{k,i} ||.||^2). "Scaled": from the first step with scale < 1 to the last
    (the shrink, the passage and the regrowth); None for runs that never shrink.
    """
    ts = result.fleet.controller.ts_s
    e_form = formation_error(result)
    acc = np.diff(result.velocities, axis=0) / ts  # (K, N, 2)
    jerk = np.diff(acc, axis=0) / ts

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(x**2, axis=-1)))) if x.size else 0.0

    arrived = navigation_figures(result)["time_to_goal_s"]
    k_goal = result.steps if arrived is None else max(2, int(round(arrived / ts)))
    scaled = {"rms_m": None, "peak_m": None, "from_s": None, "to_s": None}
    if result.scales is not None and (result.scales < 1.0 - 1e-9).any():
        idx = np.flatnonzero(result.scales < 1.0 - 1e-9)
        window = e_form[idx[0]: idx[-1] + 1]
        scaled = {"rms_m": float(np.sqrt(np.mean(window**2))), "peak_m": float(window.max()),
                  "from_s": float(idx[0] * ts), "to_s": float(idx[-1] * ts)}
    return {
        "formation_error_peak_m": float(e_form.max(initial=0.0)),
        "formation_error_scaled": scaled,
        "acceleration_rms_m_s2": {"run": rms(acc), "until_goal": rms(acc[:k_goal])},
        "jerk_rms_m_s3": {"run": rms(jerk), "until_goal": rms(jerk[: k_goal - 1])},
    }


def navigation_figures(result: RunResult, goal_tol_m: float = 0.05) -> dict:
    """path_length_m (how far the COM travelled), replans (paths after the first),
    min_formation_scale, time_to_goal_s (from when on the COM stays within goal_tol_m of the
    mission's goal; None if it never does)."""
    com = result.positions.mean(axis=1)
    near = np.linalg.norm(com - result.scenario.reference.com_m, axis=1) <= goal_tol_m
    far = np.nonzero(~near)[0]
    arrive = 0 if far.size == 0 else (None if far[-1] == near.size - 1 else int(far[-1] + 1))
    ts = result.fleet.controller.ts_s
    return {
        "path_length_m": float(np.linalg.norm(np.diff(com, axis=0), axis=1).sum()),
        "replans": max(len(result.paths) - 1, 0),
        "goal_error_final_m": float(np.linalg.norm(com[-1] - result.scenario.reference.com_m)),
        "navigator": result.navigation,
        "min_formation_scale": float(result.scales.min()) if result.scales is not None else 1.0,
        "time_to_goal_s": None if arrive is None else arrive * ts,
    }


def collisions(result: RunResult) -> dict[str, int]:
    """Onsets of robot-robot and robot-obstacle overlaps (detected, never resolved)."""
    kinds = [e.kind for e in result.events if isinstance(e, CollisionEvent)]
    rr, ro = kinds.count("robot_robot"), kinds.count("robot_obstacle")
    return {"robot_robot": rr, "robot_obstacle": ro, "total": rr + ro}


STUCK_DISTANCE_M = 0.1  # a formation that moved less than this over stuck_s made no progress


def clearances_m(result: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """Signed gaps at every sampling instant [m]: (K+1, N, P) robot rim to obstacle j (< 0:
    overlapping, by the penetration depth) and (K+1,) the smallest rim-to-rim gap between two
    robots (inf for one robot)."""
    from sim.world import Obstacles

    r = 0.5 * result.fleet.robot.diameter_m
    pos = result.positions
    k1, n = pos.shape[:2]
    flat = pos.reshape(-1, 2)
    world = result.scenario.world.obstacles
    obs = np.zeros((k1, n, len(world)))
    for j, o in enumerate(world):
        one = Obstacles([o.polygon_m], [o.name])
        d = one.distance_to_edges(flat).min(axis=1)
        d = np.where(one.inside(flat)[:, 0], -d, d)
        obs[:, :, j] = (d - r).reshape(k1, n)
    if n > 1:
        diff = pos[:, :, None, :] - pos[:, None, :, :]
        dist = np.linalg.norm(diff, axis=3) + np.where(np.eye(n, dtype=bool), np.inf, 0.0)
        pair = dist.min(axis=(1, 2)) - 2.0 * r
    else:
        pair = np.full(k1, np.inf)
    return obs, pair


def clearance_figures(result: RunResult) -> dict:
    """The smallest clearance of the run: robot rim to obstacle and rim to rim, with when and who."""
    obs, pair = clearances_m(result)
    ts = result.fleet.controller.ts_s
    out: dict = {"robot_obstacle": None, "robot_robot": None}
    if obs.size:
        k, i, j = np.unravel_index(int(np.argmin(obs)), obs.shape)
        out["robot_obstacle"] = {"min_m": float(obs[k, i, j]), "t_s": k * ts, "robot": result.fleet.ids[i],
                                 "obstacle": result.scenario.world.obstacles[j].name}
    if np.isfinite(pair).any():
        k = int(np.argmin(pair))
        out["robot_robot"] = {"min_m": float(pair[k]), "t_s": k * ts}
    return out


def collision_events(result: RunResult) -> list[dict]:
    """Each collision: time, robot, what it hit and how deep (the largest overlap measured at the
    sampling instants of that contact; a contact shorter than a period is measured at its ends)."""
    obs, _ = clearances_m(result)
    ts, ids, r = result.fleet.controller.ts_s, result.fleet.ids, 0.5 * result.fleet.robot.diameter_m
    out = []
    for e in result.events:
        if not isinstance(e, CollisionEvent):
            continue
        k0 = int(np.floor(e.t_s / ts + 1e-9))
        if e.kind == "robot_obstacle":
            gap = obs[:, e.robot, e.other]
        else:
            gap = np.linalg.norm(result.positions[:, e.robot] - result.positions[:, e.other], axis=1) - 2 * r
        k1 = k0 + 1
        while k1 < len(gap) and gap[k1] < 0.0:
            k1 += 1
        depth = max(0.0, -float(gap[max(k0, 0):min(k1 + 1, len(gap))].min()))
        item = {"t_s": float(e.t_s), "kind": e.kind, "robot": ids[e.robot], "penetration_m": depth}
        item["obstacle" if e.kind == "robot_obstacle" else "other_robot"] = (
            e.name if e.kind == "robot_obstacle" else ids[e.other])
        out.append(item)
    return out


def outcome(result: RunResult) -> dict:
    """How the mission ended: "reached", "unreachable" (the goal is inside an obstacle, the
    smallest formation cannot stand there, or the navigator found no path), "stuck" (short of the
    goal and no progress for the fleet's stuck_s) or "not_reached" (still under way at the end)."""
    from sim.world import Obstacles

    sc, fleet = result.scenario, result.fleet
    goal = sc.reference.com_m
    ts = fleet.controller.ts_s
    nav = fleet.navigation
    reason = ""
    if navigation_figures(result)["time_to_goal_s"] is not None:
        return {"outcome": "reached",
                "outcome_reason": f"the COM is within 0.05 m of the goal {goal.tolist()}"}
    obstacles = Obstacles([o.polygon_m for o in sc.world.obstacles], [o.name for o in sc.world.obstacles])
    inside = obstacles.inside(goal[None])[0] if len(obstacles) else np.zeros(0, bool)
    if inside.any():
        name = obstacles.names[int(np.argmax(inside))]
        return {"outcome": "unreachable",
                "outcome_reason": f"the goal {goal.tolist()} is inside obstacle {name!r}"}
    if nav is not None and sc.reference.kind == "goal" and len(obstacles):
        robots = goal + nav.scaling.min_scale * fleet.offsets_m
        hit = obstacles.disc_overlaps(robots, 0.5 * fleet.robot.diameter_m).any(axis=0)
        if hit.any():
            name = obstacles.names[int(np.argmax(hit))]
            return {"outcome": "unreachable", "outcome_reason": (
                f"at the goal {goal.tolist()} even the smallest formation (scale {nav.scaling.min_scale}) "
                f"overlaps obstacle {name!r}")}
    report = result.navigation or {}
    if report.get("no_path"):
        return {"outcome": "unreachable", "outcome_reason": (
            f"the navigator found no path to the goal {goal.tolist()} on its map "
            f"({report.get('planner_failures', 0)} plans failed)")}
    stuck_s = nav.stuck_s if nav is not None else 30.0
    window = int(round(stuck_s / ts))
    com = result.positions.mean(axis=1)
    if result.steps >= window:
        moved = float(np.linalg.norm(com[-window - 1:] - com[-window - 1], axis=1).max())
        if moved < STUCK_DISTANCE_M:
            left = float(np.linalg.norm(com[-1] - goal))
            return {"outcome": "stuck", "outcome_reason": (
                f"{left:.2f} m short of the goal, the formation moved {moved:.3f} m "
                f"in the last {stuck_s:g} s")}
    reason = f"{float(np.linalg.norm(com[-1] - goal)):.2f} m short of the goal at the end of the run"
    return {"outcome": "not_reached", "outcome_reason": reason}


def _percentiles(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"median": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "median": float(np.median(values)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
    }


TRACE_COLUMNS = ["k", "t", "robot", "x", "y", "vx", "vy", "ux", "uy", "com_x", "com_y", "ref_x", "ref_y"]


def write_trace(result: RunResult, path: Path) -> None:
    """One row per robot per step: k, t, robot, x, y, vx, vy, ux, uy, com_x, com_y, ref_x, ref_y."""
    mean_force = result.forces.mean(axis=1)  # (K, N, 2) mean force over each period
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACE_COLUMNS)
        for k in range(result.steps + 1):
            u = mean_force[k] if k < result.steps else np.full((result.fleet.n, 2), np.nan)
            w.writerows(_trace_rows(result.fleet, k, result.positions[k], result.velocities[k], u,
                                    result.com_ref[k]))


def _trace_rows(fleet, k: int, positions: np.ndarray, velocities: np.ndarray, forces: np.ndarray,
                com_ref: np.ndarray) -> list[list]:
    """Step k's rows of trace.csv: positions, velocities (N, 2) at k, the mean force (N, 2) over
    period k (NaN after the last step), the COM reference (2,) at k."""
    t = f"{k * fleet.controller.ts_s:.6f}"
    com = _fmt(positions.mean(axis=0))
    ref = _fmt(com_ref)
    return [[k, t, rid, *_fmt(positions[i]), *_fmt(velocities[i]), *_fmt(forces[i]), *com, *ref]
            for i, rid in enumerate(fleet.ids)]


class LiveEvidence:
    """The run directory while the run goes, so that a crash leaves what was recorded.

    ``trace.csv`` is written row by row as the simulator advances (flushed every step; the
    same rows :func:`write_trace` writes at the end) and ``summary.json`` says
    ``"complete": false`` with the steps so far (rewritten atomically every
    ``summary_every`` steps). :func:`write_run` at the end replaces both. A run directory
    whose summary says incomplete was cut short: its trace is readable up to the crash.

    Parameters
    ----------
    recorder : sim.record.Recorder
        The simulator's recorder; its ``on_step`` hook is set to this writer.
    out : Path
        The run directory.
    """

    def __init__(self, recorder, out: Path, *, summary_every: int = 5) -> None:
        self.recorder, self.out, self.summary_every = recorder, Path(out), summary_every
        self.out.mkdir(parents=True, exist_ok=True)
        self._fh = (self.out / "trace.csv").open("w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(TRACE_COLUMNS)
        self._fh.flush()
        self._summary(0)
        recorder.on_step = self.step

    def step(self, k: int) -> None:
        """Append step k's rows (called by the recorder once step k is integrated)."""
        rec = self.recorder
        ref = rec.com_ref[min(k, len(rec.com_ref) - 1)]
        self._csv.writerows(_trace_rows(rec.fleet, k, rec.positions[k], rec.velocities[k],
                                        rec.forces[k].mean(axis=0), ref))
        self._fh.flush()
        if (k + 1) % self.summary_every == 0:
            self._summary(k + 1)

    def _summary(self, steps: int) -> None:
        rec = self.recorder
        fleet = rec.fleet
        partial = {"scenario": rec.scenario.name, "scheme": fleet.controller.scheme,
                   "robots": list(fleet.ids), "ts_s": fleet.controller.ts_s, "steps": steps,
                   "complete": False, "trace": "trace.csv", "late_commands": rec.late_commands}
        tmp = self.out / "summary.json.part"
        tmp.write_text(json.dumps(partial, indent=2) + "\n")
        os.replace(tmp, self.out / "summary.json")

    def close(self) -> None:
        """Stop writing (before :func:`write_run` replaces the files)."""
        self.recorder.on_step = None
        self._fh.close()


def _fmt(values) -> list[str]:
    return [repr(float(x)) for x in values]  # shortest round-trip form: exact


def write_run(result: RunResult, out: Path) -> dict:
    """Write summary.json, trace.csv and the pictures into ``out``; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result)
    write_trace(result, out / "trace.csv")
    if result.plate_traces:
        write_plate_trace(result, out / "plate.csv")
    summary["pictures"] = write_pictures(result, out) + write_topdown(result, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def write_plate_trace(result: RunResult, path: Path) -> None:
    """One row per robot per step: the plate pose and that robot's contact (end of the step)."""
    ts = result.fleet.controller.ts_s
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["k", "t", "plate_x", "plate_y", "plate_yaw", "robot", "normal_force_n", "slip_x",
                    "slip_y", "slip_distance_m", "active", "dropped"])
        for k, tr in enumerate(result.plate_traces):
            pose = tr.pose[-1]
            for i, rid in enumerate(result.fleet.ids):
                w.writerow([k + 1, f"{(k + 1) * ts:.6f}", *_fmt(pose), rid, *_fmt([tr.normal_force_n[-1, i]]),
                            *_fmt(tr.slip_m_s[-1, i]), *_fmt([tr.slip_distance_m[-1, i]]),
                            int(tr.active[-1, i]), int(tr.dropped[-1])])


def write_topdown(result: RunResult, out: Path, snapshots: int = 4) -> list[str]:
    """Top-down views (paper Figures 3-4): snapshots in one PNG and an MP4 of the whole run."""
    import cv2

    from sim.render import Mp4Writer, Overlay, TopDownView, save_png

    sc = result.scenario
    obstacles = [o.polygon_m for o in sc.world.obstacles]
    bounds = sc.world.bounds_m
    if bounds is None:
        pts = [result.positions.reshape(-1, 2), result.com_ref, *obstacles]
        bounds = TopDownView.fit_bounds(np.vstack(pts), margin_m=0.8)
    size = tuple(sc.plate.size_m) if sc.plate is not None else None
    px_per_m = min(100.0, 900.0 / max(bounds[2] - bounds[0], bounds[3] - bounds[1]))
    view = TopDownView(bounds, px_per_m, obstacles, result.fleet.robot.diameter_m, size)
    ts = result.fleet.controller.ts_s
    plate_poses = [None if not result.plate_traces else result.plate_traces[0].pose[0]]
    plate_poses += [tr.pose[-1] for tr in result.plate_traces]

    expanded = _expander(result)
    hits = [(int(np.floor(e.t_s / ts + 1e-9)), e.robot)
            for e in result.events if isinstance(e, CollisionEvent)]

    def frame(k: int) -> np.ndarray:
        mapped = _map_at(result, k)
        polygons = [(p, (0, 0, 220)) for p in expanded(mapped)] + [(p, (0, 0, 120)) for p in mapped]
        overlay = Overlay(com_m=result.positions[k].mean(axis=0), path_m=_path_at(result, k),
                          polygons=polygons)
        pose = plate_poses[k] if k < len(plate_poses) else None
        img = view.draw(result.positions[k], pose, overlay, text=f"{sc.name}  t = {k * ts:5.1f} s")
        return _draw_traces_and_collisions(img, view, result, k, hits)

    written = []
    arrived = navigation_figures(result)["time_to_goal_s"]
    last = result.steps if arrived is None else min(result.steps, int(round(arrived / ts)))
    picks = np.linspace(0, last, snapshots).round().astype(int)
    tiles = [cv2.rectangle(frame(int(k)), (0, 0), (view.width_px - 1, view.height_px - 1), (160, 160, 160), 2)
             for k in picks]
    grid = np.vstack([np.hstack(tiles[i:i + 2]) for i in range(0, len(tiles) - 1, 2)])
    save_png(out / "topdown.png", grid)
    written.append("topdown.png")
    try:
        with Mp4Writer(out / "run.mp4", 1.0 / ts, (view.width_px, view.height_px)) as mp4:
            for k in range(result.steps + 1):
                mp4.write(frame(k))
        written.append("run.mp4")
    except (OSError, cv2.error) as exc:
        log.warning("no video: %s", exc)
    return written


def _draw_traces_and_collisions(img: np.ndarray, view, result: RunResult, k: int,
                                hits: list[tuple[int, int]]) -> np.ndarray:
    """Each robot's driven trace up to step k in its colour; a red ring and cross where a
    robot was at the onset of each collision up to step k."""
    import cv2

    from sim.render import ROBOT_BGR

    for i in range(result.fleet.n):
        pts = view.to_px(result.positions[: k + 1, i])
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, ROBOT_BGR[i % len(ROBOT_BGR)], 1, cv2.LINE_AA)
    r = view.robot_radius_px + 4
    for kk, i in hits:
        if kk <= k:
            c = tuple(int(v) for v in view.to_px(result.positions[min(kk + 1, k), i][None])[0])
            cv2.circle(img, c, r, (0, 0, 255), 2, cv2.LINE_AA)
            cv2.drawMarker(img, c, (0, 0, 255), cv2.MARKER_TILTED_CROSS, 2 * r, 2, cv2.LINE_AA)
    return img


def _path_at(result: RunResult, k: int) -> np.ndarray | None:
    """The path in force at step k (navigation runs), else the straight line to the setpoint."""
    if result.paths:
        known = [p for kk, p in result.paths if kk <= k]
        if known:
            return known[-1]
    return np.vstack([result.positions[k].mean(axis=0), result.com_ref[k]])


def _expander(result: RunResult):
    """Polygons -> the regions the COM must not enter (Figure 5): each map polygon grown by the
    shrunken formation's footprint, as the planner sees them. Cached per map revision."""
    nav = result.fleet.navigation
    if nav is None or not result.maps:
        return lambda polys: []
    from agent.formation import footprint_m
    from agent.planning import expand_all

    foot = footprint_m(result.fleet.offsets_m, nav.scaling.min_scale, 0.5 * result.fleet.robot.diameter_m,
                       nav.margin_m)
    cache: dict[int, list[np.ndarray]] = {}

    def expanded(polys: list[np.ndarray]) -> list[np.ndarray]:
        key = id(polys)
        if key not in cache:
            cache[key] = expand_all(polys, foot) if polys else []
        return cache[key]

    return expanded


def _map_at(result: RunResult, k: int) -> list[np.ndarray]:
    if result.maps:
        known = [m for kk, m in result.maps if kk <= k]
        if known:
            return known[-1]
    return []


def write_pictures(result: RunResult, out: Path) -> list[str]:
    """Figure-2-style pictures: set-up, x-positions over time, COM error over time."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("matplotlib is not installed (extra 'plots'): no pictures written")
        return []
    ids = result.fleet.ids
    ts = result.fleet.controller.ts_s
    t = np.arange(result.steps + 1) * ts
    colors = plt.cm.tab10(np.arange(len(ids)))
    written = []

    fig, ax = plt.subplots(figsize=(5.5, 5))
    d = result.fleet.robot.diameter_m
    aim = result.com_ref[-1] + result.offsets_ref[-1]
    for i, rid in enumerate(ids):
        start = result.positions[0, i]
        ax.add_patch(plt.Circle(start, d / 2, fill=False, ls=":", lw=1.5, color=colors[i]))
        ax.add_patch(plt.Circle(aim[i], d / 2, color=colors[i], alpha=0.8))
        ax.plot(result.positions[:, i, 0], result.positions[:, i, 1], lw=0.8, color=colors[i])
        ax.annotate(rid, start, textcoords="offset points", xytext=(6, 6), fontsize=8)
    ax.plot(*result.com_ref[-1], "k+", ms=10, label="COM setpoint")
    ax.plot(*result.positions.mean(axis=1).T, "k--", lw=0.8, label="COM")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{result.scenario.name}: start (dotted), aim (solid)")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.legend(loc="lower right", fontsize=8)
    written.append(_save(fig, out / "setup.png"))

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for i, rid in enumerate(ids):
        ax.plot(t, result.positions[:, i, 0], color=colors[i], label=rid)
        ax.axhline(aim[i, 0], color=colors[i], ls=":", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="x [m]", title=f"x-positions ({result.fleet.controller.scheme.upper()})")
    ax.legend(fontsize=8, ncol=len(ids))
    written.append(_save(fig, out / "x_positions.png"))

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for i, rid in enumerate(ids):
        ax.plot(t, result.velocities[:, i, 1], color=colors[i], label=rid, lw=1)
    scheme = result.fleet.controller.scheme.upper()
    ax.set(xlabel="t [s]", ylabel="v_y [m/s]", title=f"y-velocities ({scheme})")
    ax.legend(fontsize=8, ncol=len(ids))
    written.append(_save(fig, out / "y_velocities.png"))

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    ax.semilogy(t, np.maximum(com_error(result), 1e-6), "k")
    ax.axhline(0.01, color="tab:red", ls=":", lw=0.8, label="1 cm")
    ax.set(xlabel="t [s]", ylabel="|COM - setpoint| [m]", title="COM tracking error")
    ax.legend(fontsize=8)
    written.append(_save(fig, out / "com_error.png"))
    plt.close("all")
    return written


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path.name


def write_comparison(results: dict[str, RunResult], path: Path) -> str | None:
    """Figure-2-style comparison of schemes: x-positions per scheme, COM errors together."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    schemes = list(results)
    fig, axes = plt.subplots(len(schemes) + 1, 1, figsize=(7, 2.4 * (len(schemes) + 1)), sharex=True)
    for ax, scheme in zip(axes, schemes, strict=False):
        r = results[scheme]
        t = np.arange(r.steps + 1) * r.fleet.controller.ts_s
        for i, rid in enumerate(r.fleet.ids):
            ax.plot(t, r.positions[:, i, 0], label=rid)
        ax.set(ylabel="x [m]", title=f"x-positions, {scheme.upper()}")
    axes[0].legend(fontsize=8, ncol=len(results[schemes[0]].fleet.ids))
    ax = axes[-1]
    for scheme in schemes:
        r = results[scheme]
        t = np.arange(r.steps + 1) * r.fleet.controller.ts_s
        ax.plot(t, com_error(r), label=scheme.upper())
    ax.set(xlabel="t [s]", ylabel="|COM - setpoint| [m]", title="COM tracking error")
    ax.legend(fontsize=8)
    name = _save(fig, path)
    plt.close(fig)
    return name
