"""Plate transport through lossy links against the loss-free run (issue 16).

For each scheme two real-time runs of ``plate_transport`` with every agent on the hot path
(its own UdpRelay in front of the simulator's mixed-reliability endpoint, both directions
impaired, :func:`palanquin.latency.sweep.run_lossy`): one with the impairment, one through the
same relays without it. The runs go one after the other, never side by side, so that they do
not take each other's CPU. Written to ``out``: every run's directory, ``summary.json`` (one
row per run, the figures of docs/results.md "Lossy links") and ``formation.png`` (the shape
error over time, loss-free against lossy, one panel per scheme).

The shape error of step k is the largest distance of a robot from the best-scaled formation
around the robots' centroid c (the navigator scales the formation in narrow passages, so the
commanded scale is not the reference here)::

    s* = max(0, sum_i (p_i - c) . r_i / sum_i |r_i|^2)       (least squares over s)
    e(k) = max_i |p_i - c - s* r_i|

Run it as ``python -m palanquin.latency.plate --out DIR``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from palanquin.latency.relay import Impairment
from palanquin.latency.sweep import run_lossy

log = logging.getLogger(__name__)

SCENARIO = "plate_transport"


def shape_error_m(positions_m: np.ndarray, offsets_m: np.ndarray) -> np.ndarray:
    """Largest distance of a robot from the best-scaled formation, per step.

    Parameters
    ----------
    positions_m : (K, N, 2) array
        Robot positions [m].
    offsets_m : (N, 2) array
        The formation's offsets r_i from its centre at scale 1 [m] (mean zero).

    Returns
    -------
    (K,) array [m].
    """
    p = np.asarray(positions_m, dtype=float)
    r = np.asarray(offsets_m, dtype=float)
    if p.ndim != 3 or p.shape[1:] != r.shape or r.shape[1] != 2:
        raise ValueError(f"positions_m (K, N, 2) and offsets_m (N, 2) expected, got {p.shape}, {r.shape}")
    rel = p - p.mean(axis=1, keepdims=True)
    # s* = sum_i (p_i - c) . r_i / sum_i |r_i|^2, at least 0
    scale = np.maximum(np.einsum("kni,ni->k", rel, r) / max(float(np.sum(r * r)), 1e-12), 0.0)
    return np.linalg.norm(rel - scale[:, None, None] * r[None], axis=2).max(axis=1)


def read_trace(path: str | Path, ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """``trace.csv`` of a run -> times (K,) [s] and positions (K, N, 2) [m], robots in the order of
    ``ids`` (steps with a row for every robot)."""
    rows: dict[int, dict[str, tuple[float, float, float]]] = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            rows.setdefault(int(row["k"]), {})[row["robot"]] = (
                float(row["t"]), float(row["x"]), float(row["y"]))
    ks = [k for k in sorted(rows) if all(i in rows[k] for i in ids)]
    t = np.array([rows[k][ids[0]][0] for k in ks])
    pos = np.array([[rows[k][i][1:] for i in ids] for k in ks]).reshape(len(ks), len(ids), 2)
    return t, pos


def _load() -> float:
    return os.getloadavg()[0]


def run_row(scheme: str, imp: Impairment, out: Path, *, duration_s: float | None, iterations: int | None,
            seed: int, offsets_m: np.ndarray, ids: Sequence[str]) -> dict:
    """One run and its row of figures (see the module docstring); a run whose ``lossy.json`` is
    there already is not run again (a comparison interrupted goes on where it stopped)."""
    load_before, t0 = _load(), time.time()
    done = out / "lossy.json"
    if done.is_file():
        s = json.loads(done.read_text())
    else:
        s = run_lossy(SCENARIO, scheme=scheme, imp=imp, out=out, duration_s=duration_s, iterations=iterations,
                      seed=seed)
        done.write_text(json.dumps(s, indent=2, default=str) + "\n")
    wall = time.time() - t0
    plate = s.get("plate") or {}
    lost = sum(r[d]["lost"] for r in s["relays"] for d in ("up", "down"))
    sent = sum(r[d]["chunks"] for r in s["relays"] for d in ("up", "down"))
    row = {
        "scheme": scheme, "loss": imp.loss, "burst_s": imp.burst_s, "out": str(out),
        "complete": bool(s.get("complete")), "outcome": s.get("outcome"),
        "delivered": bool(s.get("outcome") == "reached" and not plate.get("dropped", True)),
        "goal_error_final_m": s.get("goal_error_final_m"), "time_to_goal_s": s.get("time_to_goal_s"),
        "formation_error_rms_m": s.get("formation_error_rms_m"),
        "plate_dropped": plate.get("dropped"), "max_slip_m": plate.get("max_slip_m"),
        "min_active_contacts": plate.get("min_active_contacts"),
        "collisions": (s.get("collisions") or {}).get("total"),
        "late_commands": s.get("late_commands"), "candidates_used": s.get("candidates_used"),
        "deadline_misses": s.get("deadline_misses"),
        "step_time_ms": s.get("step_time_ms"), "stopped_steps": s.get("stopped_steps"),
        "datagrams_lost": lost, "datagrams": sent,
        "per_robot": {rid: {key: v.get(key) for key in ("solve_time_ms", "wait_time_ms", "step_latency_ms",
                                                        "deadline_misses", "candidates_used", "restarts",
                                                        "stale_poses", "stopped_steps", "first_stopped_k")}
                      for rid, v in ((s.get("telemetry") or {}).get("per_robot") or {}).items()},
        "wall_s": wall, "load_1min": [load_before, _load()],
    }
    trace = out / "trace.csv"
    if trace.is_file():
        t, pos = read_trace(trace, ids)
        e = shape_error_m(pos, offsets_m)
        row["shape_error_max_m"] = float(e.max(initial=0.0))
        row["shape_error_rms_m"] = float(np.sqrt(np.mean(e**2))) if e.size else None
        np.savez_compressed(out / "shape_error.npz", t=t, e=e)
    return row


def plot(rows: Sequence[dict], path: Path) -> None:
    """The shape error over time, loss-free against lossy, one panel per scheme."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    schemes = list(dict.fromkeys(r["scheme"] for r in rows))
    fig, axes = plt.subplots(len(schemes), 1, figsize=(10, 3.3 * len(schemes)), squeeze=False, sharex=True)
    for ax, scheme in zip(axes[:, 0], schemes, strict=True):
        for r in (r for r in rows if r["scheme"] == scheme):
            f = Path(r["out"]) / "shape_error.npz"
            if not f.is_file():
                continue
            d = np.load(f)
            lossy = r["loss"] > 0
            cond = f"{100 * r['loss']:g} % loss in {1000 * r['burst_s']:g} ms fades, every link" if lossy \
                else "no loss"
            label = f"{cond}: max {100 * r['shape_error_max_m']:.1f} cm, delivered {r['delivered']}"
            ax.plot(d["t"], 100 * d["e"], "--" if lossy else "-", label=label)
        ax.set_title(f"{scheme.upper()}, {SCENARIO}, real time, UDP hot path")
        ax.set_ylabel("largest robot distance from the\nbest-scaled formation [cm]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def compare(out: str | Path, *, schemes: Sequence[str] = ("sdmpc", "idmpc"), imp: Impairment | None = None,
            duration_s: float | None = None, idmpc_iterations: int = 2, seed: int = 0) -> list[dict]:
    """Loss-free and lossy run per scheme, one after the other; writes summary.json, formation.png."""
    from contract.config.scenario import load_scenario

    imp = imp or Impairment(loss=0.05, burst_s=0.05)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fleet = load_scenario(SCENARIO).fleet
    offsets = np.asarray(fleet.offsets_m, dtype=float)
    rows: list[dict] = []
    for scheme in schemes:
        for name, cond in (("no-loss", Impairment()), ("loss", imp)):
            log.info("%s %s: load %.1f", scheme, name, _load())
            rows.append(run_row(scheme, cond, out / f"{scheme}-{name}", duration_s=duration_s,
                                iterations=idmpc_iterations if scheme == "idmpc" else None, seed=seed,
                                offsets_m=offsets, ids=list(fleet.ids)))
            summary = {"scenario": SCENARIO, "rows": rows}
            (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot(rows, out / "formation.png")
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m palanquin.latency.plate", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--scheme", default="sdmpc,idmpc")
    ap.add_argument("--loss", type=float, default=0.05)
    ap.add_argument("--burst-s", type=float, default=0.05, help="mean fade length [s]")
    ap.add_argument("--duration", type=float, default=None, help="simulated [s] (default: the scenario's)")
    ap.add_argument("--iterations", type=int, default=2, help="IDMPC n_max")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    try:
        imp = Impairment(loss=a.loss, burst_s=a.burst_s)
    except ValueError as exc:
        ap.error(str(exc))
    compare(a.out, schemes=tuple(a.scheme.split(",")), imp=imp, duration_s=a.duration,
            idmpc_iterations=a.iterations, seed=a.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
