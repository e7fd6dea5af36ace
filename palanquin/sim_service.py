"""``palanquin sim``: the simulator peer as a service, with what the lab adds to its loop.

:class:`sim.peer.SimNode` speaks the robots' keyspace; this module joins it to the parts the
simulator itself must not know: the rendered overhead camera and its calibration files for
``palanquin localize`` (:mod:`palanquin.inloop`, :mod:`localization.calibration`), the emulated
Robotino REST APIs for ``palanquin drive``, and the run directory (:mod:`palanquin.evidence`).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

import numpy as np

from contract import keys
from contract.bus import Bus
from contract.config.loader import ConfigError
from contract.config.scenario import ScenarioConfig
from contract.messages import PoseFrame
from localization.calibration import Intrinsics, write_floor, write_intrinsics
from palanquin.evidence import LiveEvidence, write_run
from palanquin.inloop import RenderedLocalization
from sim.peer import CAMERA, SimNode, rest_figures, start_rest
from sim.rest import RestEmulation, SimulatedRobotLink

log = logging.getLogger("palanquin.sim")
WORLD_JPEG_QUALITY = 90  # --world: frames as JPEG (~200 kB instead of 2.6 MB; pose error < 0.2 mm)


def camera_area_m(scenario: ScenarioConfig) -> tuple[tuple[float, float], tuple[float, float]]:
    """The floor the overhead camera must cover: the world's ``bounds_m`` if given, else the box
    around the start, the mission and the formation at its end, and the obstacles, grown by one
    robot diameter [m]."""
    b = scenario.world.bounds_m
    if b is not None:
        return (float(b[0]), float(b[1])), (float(b[2]), float(b[3]))
    fleet = scenario.fleet
    mission = np.asarray(scenario.reference.mission_m, dtype=float)
    pts = [np.asarray(scenario.start_m, dtype=float), mission, mission[-1] + fleet.offsets_m]
    pts += [np.asarray(o.polygon_m, dtype=float) for o in scenario.world.obstacles]
    allp = np.vstack(pts)
    d = fleet.robot.diameter_m
    lo, hi = allp.min(axis=0) - d, allp.max(axis=0) + d
    return (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1]))


def rendered_localization(scenario: ScenarioConfig):
    """The simulator's overhead camera of this scenario with its floor calibration
    (:class:`palanquin.inloop.RenderedLocalization`): ``.measure`` is the in-process hook of
    :func:`palanquin.runner.run`, ``.renderer`` what ``palanquin sim --with-localization`` renders."""
    return RenderedLocalization.from_config(scenario.fleet, camera_area_m(scenario))


def write_camera_calibration(loop, directory: Path) -> tuple[Path, Path]:
    """Write the rendered camera's intrinsics and floor calibration for ``palanquin localize
    --intrinsics I --floor F`` (the files ``palanquin calibrate`` writes in the lab)."""
    cam = loop.renderer.camera
    intr = Intrinsics(cam.camera_matrix, cam.dist_coeffs, cam.width_px, cam.height_px)
    directory.mkdir(parents=True, exist_ok=True)
    ipath, fpath = directory / "intrinsics.yaml", directory / "floor.yaml"
    write_intrinsics(ipath, intr)
    write_floor(fpath, loop.floor, intr, loop.localizer.projector.marker_height_m)
    return ipath, fpath


def main(
    scenario: ScenarioConfig,
    bus: Bus,
    *,
    lockstep: bool,
    duration_s: float,
    out: Path,
    start_timeout_s: float = 60.0,
    stop: threading.Event | None = None,
    with_localization: bool = False,
    with_driver: bool = False,
    wait_for: tuple[tuple[str, str], ...] = (),
    world: bool = False,
    rest_hosts: list[str] | None = None,
    rest_port: int = 0,
) -> int:
    """Run the scenario as a peer until done; write the run directory. Returns an exit code.

    ``with_localization``: publish rendered camera images instead of pose frames, write the
    camera's calibration to ``out/localization/{intrinsics,floor}.yaml`` and wait for
    ``palanquin localize`` (its token ``alive/localization/cam0``) at the start.
    ``with_driver`` (real time only): serve each robot's REST API on 127.0.0.1, write the URLs
    to ``out/rest.json``, wait for every driver's token, and drive the robots by what arrives
    over REST. Both files exist before the sim's own token appears. ``wait_for``: more
    (role, id) liveliness tokens the start barrier waits for (``tool/recorder``, say).

    ``world`` (``palanquin rehearse``'s world host): both of the above, and the node publishes no
    mission (the operator gives it) and no pose frame (the camera PC's localization makes them
    from the rendered camera); robot i's REST API is on ``rest_hosts[i]:rest_port`` (one address
    per robot), and every POST is written to ``out/rest_posts.json`` at the end.
    """
    if world:
        with_localization = with_driver = True
        lockstep = False
    if with_driver and lockstep:
        raise ConfigError("command line", "--with-driver", "needs real time (--realtime): the REST "
                          "path carries no step index to wait for")
    stop = stop or threading.Event()
    fleet = scenario.fleet
    render = None
    wanted = {keys.alive(fleet.name, "agent", rid) for rid in fleet.ids}
    wanted |= {keys.alive(fleet.name, role, sid) for role, sid in wait_for}
    out.mkdir(parents=True, exist_ok=True)
    if with_localization:
        loop = rendered_localization(scenario)
        ipath, fpath = write_camera_calibration(loop, out / "localization")
        log.info("rendered camera %dx%d; calibration in %s, %s", loop.renderer.camera.width_px,
                 loop.renderer.camera.height_px, ipath, fpath)

        def render(truth: PoseFrame) -> np.ndarray:
            return loop.renderer.render(truth.positions, truth.yaw, loop.marker_ids)

        wanted.add(keys.alive(fleet.name, "localization", CAMERA))
    links: dict[int, SimulatedRobotLink] = {}
    apis: dict[str, RestEmulation] = {}
    if with_driver:
        links, apis = start_rest(scenario, rest_hosts, rest_port)
        urls = {rid: api.url for rid, api in apis.items()}
        (out / "rest.json").write_text(json.dumps(urls, indent=2) + "\n")
        log.info("REST emulation: %s", ", ".join(f"{r} {u}" for r, u in urls.items()))
        wanted |= {keys.alive(fleet.name, "driver", rid) for rid in fleet.ids}
    try:
        return _serve(scenario, bus, lockstep, duration_s, out, start_timeout_s, stop, wanted, render, links,
                      apis, publish_mission=not world)
    finally:
        if world:  # every POST each robot's API took: [monotonic time s, vx, vy, omega]
            posts = {rid: [list(map(float, c)) for c in api.stats.commands] for rid, api in apis.items()}
            (out / "rest_posts.json").write_text(json.dumps(posts) + "\n")
        for api in apis.values():
            api.close()


def _serve(scenario, bus, lockstep, duration_s, out, start_timeout_s, stop, wanted, render, links,
           apis, publish_mission: bool = True) -> int:
    fleet = scenario.fleet
    # The world's frames cross a network and a router: JPEG (a real camera's go over its cable)
    node = SimNode(scenario, bus, render=render, links=links, realtime=not lockstep,
                   publish_mission=publish_mission,
                   jpeg_quality=None if publish_mission else WORLD_JPEG_QUALITY)
    alive = bus.watch_alive(keys.alive_all(fleet.name))
    deadline = bus.now_s() + start_timeout_s
    while not wanted <= set(alive.alive()):  # the start barrier
        if stop.is_set():
            node.close()
            return 0
        if bus.now_s() >= deadline:
            missing = sorted("/".join(k.rsplit("/", 2)[-2:]) for k in wanted - set(alive.alive()))
            log.error("not present after %.0f s: %s", start_timeout_s, ", ".join(missing))
            node.close()
            return 1
        bus.wait([alive], min(deadline, bus.now_s() + 0.2))
    log.info("all %d agents present; running %s for %.1f s (%s%s%s)", fleet.n, scenario.name, duration_s,
             "lockstep" if lockstep else "real time", ", camera -> localize" if render else "",
             ", REST drivers" if links else "")
    live = LiveEvidence(node.recorder, out)  # trace.csv as it goes, summary.json incomplete till the end
    steps = int(round(duration_s / fleet.controller.ts_s))
    ts = fleet.controller.ts_s
    timeout = fleet.network.lockstep_timeout_s
    t_wall = time.perf_counter()
    if not lockstep or render is not None:  # stamps on the wall clock: agents check pose ages
        node.clock_offset_s = bus.wall_s() - node.sim.t_s
        t0 = bus.now_s()
    for k in range(steps):
        if stop.is_set():
            break
        advanced = False
        if lockstep:
            if render is None:
                node.clock_offset_s = bus.wall_s() - node.sim.t_s  # stamp frames when they are sent
            # With the camera the stamps keep the simulated clock (start + k T_s): the localizer
            # differentiates positions over capture times, which must be T_s apart.
            node.publish_frame()
            step_deadline = bus.now_s() + timeout
            while not node.commands_in() and bus.now_s() < step_deadline and not stop.is_set():
                bus.wait([node.commands], min(step_deadline, bus.now_s() + 0.2))
        else:
            node.publish_frame()
            step_end = t0 + (k + 1) * ts
            # Once every command of step k is in, the state at k+1 is determined (zero-order
            # hold): advance now, so frame k+1 leaves at its instant like a camera's, instead of
            # one physics step late. REST-driven robots move by what their driver sends until
            # the boundary, so they advance at the boundary.
            while bus.now_s() < step_end and not stop.is_set():
                if node.commands_in() and not advanced and not links:
                    node.advance()
                    advanced = True
                bus.wait([node.commands], step_end)
        if not advanced:
            node.advance()
    rest = rest_figures(apis)  # at the end of the last step, before the drivers are stopped
    result = node.result(time.perf_counter() - t_wall)
    live.close()
    summary = write_run(result, out)
    if render is not None or apis:
        summary["in_loop"] = {"localization": render is not None, "driver": bool(apis),
                              "camera_frames": steps if render is not None else 0}
        if apis:
            summary["rest"] = rest
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    node.close()
    alive.close()
    log.info("run written to %s: COM error final %.4f m", out, summary["com_error_final_m"])
    return 0
