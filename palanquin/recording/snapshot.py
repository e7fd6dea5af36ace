"""A picture of what the Foxglove app shows for a recording, drawn from its derived channels.

Where the Foxglove app cannot run (CI, this repository's docs), :func:`snapshot` decodes the
recording's derived channels with the protobuf schemas stored in the file (as a viewer does) and
draws, with matplotlib, the 3D panel seen from above at one instant (robots' footprints and
headings, each robot's plan, the COM reference, the path, the map, the plate) beside the plots
and the log panel of ``deploy/foxglove/palanquin-layout.json``. Needs the ``plots`` extra
(matplotlib, and protobuf through mcap-protobuf-support).

``python -m palanquin.recording.snapshot RUN.mcap OUT.png [--at SECONDS]``
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from palanquin.recording.derive import PREFIX

SCENE = ("map", "path", "reference", "plate", "plans", "robots")
LEVELS = {1: "DEBUG", 2: "INFO", 3: "WARN", 4: "ERROR", 5: "FATAL"}


def _decoder():
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    cache: dict = {}

    def decode(schema, data: bytes):
        cls = cache.get(schema.id)
        if cls is None:
            pool = descriptor_pool.DescriptorPool()
            for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                pool.Add(fd)
            cls = cache[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        return cls.FromString(data)

    return decode


def _rgba(c) -> tuple[float, float, float, float]:
    return (c.r, c.g, c.b, c.a)


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def snapshot(path: Path, out: Path, at_s: float | None = None) -> dict:
    """Draw the recording at ``at_s`` seconds after its first message (default: its last pose
    frame) into ``out``; returns what was drawn (entities per topic, log lines, time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    decode = _decoder()
    scenes: dict[str, list] = defaultdict(list)  # topic -> [(t_ns, SceneUpdate)]
    series: dict[str, list] = defaultdict(list)  # plot name -> [(t_ns, value)]
    logs: list = []
    with Path(path).open("rb") as fh:
        for schema, channel, m in make_reader(fh).iter_messages(log_time_order=True):
            topic = channel.topic
            if topic.startswith(PREFIX) and topic[len(PREFIX) + 1:] in SCENE:
                scenes[topic[len(PREFIX) + 1:]].append((m.log_time, decode(schema, m.data)))
            elif topic == f"{PREFIX}/formation":
                series["scale s(k)"].append((m.log_time, json.loads(m.data)["scale"]))
            elif topic == f"{PREFIX}/telemetry":
                d = json.loads(m.data)
                series[f"latency {d['robot']}"].append((m.log_time, d["step_latency_ms"]))
            elif topic == f"{PREFIX}/log":
                logs.append((m.log_time, decode(schema, m.data)))
    if not scenes["robots"]:
        raise ValueError(f"{path}: no {PREFIX}/robots messages (not a palanquin recording?)")
    t0 = min(t for v in scenes.values() for t, _ in v)
    t_at = scenes["robots"][-1][0] if at_s is None else t0 + int(at_s * 1e9)

    fig = plt.figure(figsize=(13, 7.2))
    grid = fig.add_gridspec(3, 2, width_ratios=(2.0, 1.0), height_ratios=(1, 1, 1.1))
    ax = fig.add_subplot(grid[:, 0])
    drawn: dict[str, int] = {}
    for name in SCENE:
        entities = {}
        for t, update in scenes[name]:  # the newest entity of each id up to the instant
            if t > t_at:
                break
            for e in update.entities:
                entities[e.id] = e
        drawn[name] = len(entities)
        for e in entities.values():
            for line in e.lines:
                xy = np.array([[p.x, p.y] for p in line.points])
                if line.type == 1 and len(xy):  # LINE_LOOP
                    xy = np.vstack([xy, xy[:1]])
                ax.plot(xy[:, 0], xy[:, 1], color=_rgba(line.color), lw=max(1.0, 60 * line.thickness),
                        zorder=2)
            for c in e.cubes:
                yaw = _yaw(c.pose.orientation)
                hx, hy = 0.5 * c.size.x, 0.5 * c.size.y
                corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
                rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
                xy = corners @ rot.T + [c.pose.position.x, c.pose.position.y]
                ax.add_patch(Polygon(xy, closed=True, fc=_rgba(c.color), ec="saddlebrown", zorder=1))
            for c in e.cylinders:
                ax.add_patch(Circle((c.pose.position.x, c.pose.position.y), 0.5 * c.size.x, fc=_rgba(c.color),
                                    ec="black", lw=0.8, zorder=3))
            for a in e.arrows:
                yaw = _yaw(a.pose.orientation)
                ax.arrow(a.pose.position.x, a.pose.position.y, a.shaft_length * math.cos(yaw),
                         a.shaft_length * math.sin(yaw), width=0.5 * a.shaft_diameter,
                         head_width=a.head_diameter, head_length=a.head_length, color=_rgba(a.color),
                         length_includes_head=True, zorder=4)
            for sp in e.spheres:
                ax.plot(sp.pose.position.x, sp.pose.position.y, "*", ms=14, color=_rgba(sp.color), zorder=5)
            for txt in e.texts:
                ax.text(txt.pose.position.x, txt.pose.position.y + 0.3, txt.text, ha="center", fontsize=8,
                        zorder=5)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.grid(True, lw=0.3)
    ax.set_xlabel("x [m] (frame world)")
    ax.set_ylabel("y [m]")
    ax.set_title(f"3D panel from above, t = {(t_at - t0) * 1e-9:.1f} s: robots, plans, COM reference "
                 "(black), path (orange), map (dark red), plate", fontsize=9)
    plots = [("formation scale", [k for k in series if k.startswith("scale")]),
             ("step latency [ms]", sorted(k for k in series if k.startswith("latency")))]
    for row, (title, names) in enumerate(plots):
        pax = fig.add_subplot(grid[row, 1])
        for n in names:
            tv = np.array(series[n], dtype=float)
            pax.plot((tv[:, 0] - t0) * 1e-9, tv[:, 1], lw=1, label=n.replace("latency ", ""))
        pax.axvline((t_at - t0) * 1e-9, color="gray", lw=0.6)
        pax.set_title(title, fontsize=9)
        pax.tick_params(labelsize=7)
        if len(names) > 1:
            pax.legend(fontsize=6, ncol=3)
    lax = fig.add_subplot(grid[2, 1])
    lax.axis("off")
    lax.set_title("log: deadline misses and fallbacks", fontsize=9)
    shown = [f"{(t - t0) * 1e-9:6.1f} s {LEVELS.get(m.level, '?'):5s} {m.message}"
             for t, m in logs if t <= t_at]
    lax.text(0.0, 1.0, "\n".join(shown[-12:]) or "(no deadline misses or fallbacks)", va="top",
             family="monospace", fontsize=7, transform=lax.transAxes)
    fig.suptitle(f"{Path(path).name}: rendered from the recording's derived channels with matplotlib "
                 "(the Foxglove app draws the same channels)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return {"time_s": (t_at - t0) * 1e-9, "entities": drawn, "log_lines": len(shown)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--at", type=float, help="seconds after the first message (default: the last pose frame)")
    args = ap.parse_args()
    print(json.dumps(snapshot(args.file, args.out, args.at)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
