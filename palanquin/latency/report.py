"""Sweep results: results.csv (one row per combination), summary.json, pictures, statements.

The columns are documented in docs/latency.md (a test keeps the two in step). A combination
*met its deadline* when the per-step critical path's p99 is within the step deadline
(``network.slot_fraction`` x T_s) and at most 1 % of robot-steps counted a deadline miss;
:func:`shortest_ts` gives, per scheme and network condition, the shortest T_s that did.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

log = logging.getLogger(__name__)

COLUMNS = (
    "scenario", "scheme", "iterations", "robots", "ts_s", "delay_ms", "jitter_ms", "loss", "status",
    "steps", "warmup_steps", "deadline_ms", "step_median_ms", "step_p99_ms", "step_max_ms", "deadline_misses",
    "deadline_miss_fraction", "met_deadline", "candidates_used", "dropped_messages", "late_commands",
    "solve_median_ms",
    "compute_ms", "cpu_ms", "frame_age_ms", "cores",
    "com_rms_m", "formation_rms_m", "max_slip_m", "delivered", "model_ms", "model_p99_ms",
    "relay_held_chunks", "transport", "burst_len", "outage_s", "outage_k", "outage_excursion_m",
    "outage_formation_max_m", "messages_expected", "messages_late", "messages_lost", "met_losses_covered",
    "out",
)
MET_FRACTION = 0.99  # "met its deadline in at least 99 % of steps"


def met_deadline(step_p99_ms: float, deadline_ms: float, miss_fraction: float) -> bool:
    """p99 of the critical path within the deadline, and <= 1 % of robot-steps missed it."""
    if not (math.isfinite(step_p99_ms) and math.isfinite(miss_fraction)):
        return False
    return step_p99_ms <= deadline_ms and miss_fraction <= 1.0 - MET_FRACTION


Condition = tuple  # (delay_ms, jitter_ms, loss), or with burst_len, outage_s, transport after them


def condition(row: Mapping) -> Condition:
    """A row's network condition: (delay_ms, jitter_ms, loss), and when any of them is not the
    default (0, 0, "tcp"; also for rows written before they existed) also (burst_len, outage_s,
    transport)."""
    base = (float(row["delay_ms"]), float(row["jitter_ms"]), float(row["loss"]))
    extra = (float(row.get("burst_len") or 0.0), float(row.get("outage_s") or 0.0),
             str(row.get("transport") or "tcp"))
    return base if extra == (0.0, 0.0, "tcp") else base + extra


def describe(cond: Condition) -> str:
    """A condition in words: 'delay 50 ms, jitter 10 ms, loss 5 %[ in bursts of 4][, outage 0.3 s][, hot keys
    over UDP]'."""
    d, j, p, b, o, t = (*cond, 0.0, 0.0, "tcp") if len(cond) == 3 else cond
    text = f"delay {d:g} ms, jitter {j:g} ms, loss {100 * p:g} %"
    text += f" in bursts of {b:g}" if b else ""
    text += f", outage {o:g} s" if o else ""
    return text + (f", hot keys over {t.upper()}" if t != "tcp" else "")


def shortest_ts(rows: Iterable[Mapping]) -> dict[tuple[str, Condition], float | None]:
    """Per (scheme, condition): the shortest T_s whose run met its deadline, or None."""
    best: dict[tuple[str, Condition], float | None] = {}
    for r in rows:
        key = (str(r["scheme"]), condition(r))
        best.setdefault(key, None)
        if r["status"] == "ok" and _true(r["met_deadline"]):
            ts = float(r["ts_s"])
            cur = best[key]
            best[key] = ts if cur is None else min(cur, ts)
    return best


def statements(rows: Sequence[Mapping]) -> list[str]:
    """One plain sentence per scheme and network condition."""
    tried: dict[tuple[str, Condition], list[float]] = {}
    for r in rows:
        tried.setdefault((str(r["scheme"]), condition(r)), []).append(float(r["ts_s"]))
    out = []
    for (scheme, key), ts in sorted(shortest_ts(rows).items()):
        cond = describe(key)
        options = ", ".join(f"{t:g}" for t in sorted(set(tried[(scheme, key)]), reverse=True))
        if ts is None:
            out.append(f"{scheme.upper()}, {cond}: none of the T_s tried ({options} s) met its deadline "
                       f"in >= {100 * MET_FRACTION:g} % of steps.")
        else:
            out.append(f"{scheme.upper()}, {cond}: the shortest T_s that met its deadline in >= "
                       f"{100 * MET_FRACTION:g} % of steps is {ts:g} s (tried {options} s).")
    return out


def _true(v: object) -> bool:
    return v is True or str(v).lower() in ("true", "1")


def write_csv(rows: Sequence[Mapping], path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: _fmt(r.get(c)) for c in COLUMNS})


def read_csv(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _fmt(v: object) -> object:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def write_results(rows: Sequence[Mapping], out: Path, *, meta: Mapping | None = None) -> dict:
    """Write results.csv, summary.json and the pictures into ``out``; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "results.csv")
    best = shortest_ts(rows)
    summary = {
        **(meta or {}),
        "combinations": len(rows),
        "failed": sum(1 for r in rows if r["status"] != "ok"),
        "criterion": f"p99 step critical path <= slot_fraction x T_s and <= "
                     f"{100 * (1 - MET_FRACTION):g} % of robot-steps with a deadline miss",
        "shortest_ts_s": [
            {"scheme": s, **dict(zip(("delay_ms", "jitter_ms", "loss", "burst_len", "outage_s", "transport"),
                                     c, strict=False)), "ts_s": ts}
            for (s, c), ts in sorted(best.items())
        ],
        "statements": statements(rows),
        "rows": [{c: r.get(c) for c in COLUMNS} for r in rows],
    }
    summary["pictures"] = write_pictures(rows, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _num(v: object) -> float:
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def write_pictures(rows: Sequence[Mapping], out: Path) -> list[str]:
    """step_latency.png (critical path vs T_s per scheme, with the deadline line) and
    quality.png (COM tracking RMS vs delay, one line per T_s and scheme)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("matplotlib is not installed: no pictures written")
        return []
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return []
    schemes = sorted({str(r["scheme"]) for r in ok})
    written = []
    delays = sorted({float(r["delay_ms"]) for r in ok})
    extras = sorted({condition(r)[1:] for r in ok})
    cmap = plt.get_cmap("viridis")
    colour = {d: cmap(0.85 * i / max(1, len(delays) - 1)) for i, d in enumerate(delays)}
    markers = {e: "osD^vP*X"[i % 8] for i, e in enumerate(extras)}
    dashes = {e: ("-", "--", "-.", ":")[i % 4] for i, e in enumerate(extras)}
    ts_all = sorted({float(r["ts_s"]) for r in ok})

    def ts_axis(ax) -> None:
        ax.set_xscale("log")
        ax.set_xticks(ts_all, [f"{t:g}" for t in ts_all])
        ax.minorticks_off()

    # step latency: colour = added delay, marker = jitter/loss; median solid, p99 dotted
    fig, axes = plt.subplots(1, len(schemes), figsize=(6.0 * len(schemes), 4.8), squeeze=False, sharey=True)
    for ax, scheme in zip(axes[0], schemes, strict=True):
        mine = [r for r in ok if r["scheme"] == scheme]
        for cond in sorted({condition(r) for r in mine}):
            pts = sorted((float(r["ts_s"]), _num(r["step_median_ms"]), _num(r["step_p99_ms"]))
                         for r in mine if condition(r) == cond)
            ts, med, p99 = (list(v) for v in zip(*pts, strict=True))
            c, m = colour[cond[0]], markers[cond[1:]]
            ax.plot(ts, med, marker=m, ls="-", color=c, ms=5, label=describe(cond).replace("delay ", ""))
            ax.plot(ts, p99, marker=m, ls=":", color=c, ms=3, alpha=0.6)
        by_ts = {float(r["ts_s"]): float(r["deadline_ms"]) for r in mine}
        ax.plot(sorted(by_ts), [by_ts[t] for t in sorted(by_ts)], "r--", lw=1.5,
                label="deadline (slot_fraction x T_s)")
        ax.set(yscale="log", xlabel="T_s [s]", ylabel="step critical path [ms]",
               title=f"{scheme.upper()}: median (solid) and p99 (dotted)")
        ts_axis(ax)
        ax.grid(True, which="both", alpha=0.3)
    axes[0][-1].legend(fontsize=6.5, ncol=2, loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "step_latency.png", dpi=110)
    plt.close(fig)
    written.append("step_latency.png")

    # quality: colour = T_s, line style = jitter/loss
    fig, axes = plt.subplots(1, len(schemes), figsize=(6.0 * len(schemes), 4.8), squeeze=False, sharey=True)
    tcol = {t: plt.get_cmap("plasma")(0.85 * i / max(1, len(ts_all) - 1)) for i, t in enumerate(ts_all)}
    for ax, scheme in zip(axes[0], schemes, strict=True):
        mine = [r for r in ok if r["scheme"] == scheme]
        for ts in sorted({float(r["ts_s"]) for r in mine}, reverse=True):
            for jl in extras:
                pts = sorted((float(r["delay_ms"]), _num(r["com_rms_m"])) for r in mine
                             if float(r["ts_s"]) == ts and condition(r)[1:] == jl)
                if pts:
                    d, e = zip(*pts, strict=True)
                    ax.plot(d, e, marker=markers[jl], ls=dashes[jl], color=tcol[ts], ms=4,
                            label=f"T_s {ts:g} s, " + describe((0.0, *jl)).split(", ", 1)[1])
        ax.set(xlabel="added one-way delay [ms]", ylabel="COM tracking RMS [m]", title=scheme.upper())
        ax.grid(True, alpha=0.3)
    axes[0][-1].legend(fontsize=6.5, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "quality.png", dpi=110)
    plt.close(fig)
    written.append("quality.png")
    return written
