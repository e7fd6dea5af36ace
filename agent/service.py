"""``palanquin agent``: one robot's agent as a service on Zenoh.

A thin loop around :class:`agent.node.AgentNode`: wait for the next pose frame, run the
node's step generator with real waits (until each wait's deadline in real time, until the
lockstep timeout in lockstep), ping the systemd watchdog from the loop itself, send the
step's telemetry and (the mapping robot) compute the next step's reference when its time
budget is over, and hold the robot at zero velocity when no
pose has arrived for ``network.pose_max_age_s``, and at once when the operator pauses or stops
the formation (``palanquin/<fleet>/operator/mode``).

A stall of the process itself (SIGSTOP and SIGCONT, a long GC pause, a swapped-out process)
is noticed as a gap in the loop. The others have meanwhile seen our link lease expire; Zenoh
reconnects and re-sends the declarations (our liveliness token, subscriptions) on its own, so
the agent waits for that rather than taking the simulator's absent token for the end of the
run, and rejoins on the next fresh pose frame (the frame gate lets the step index jump by
the time that passed; the controllers restart from the measured state after the stop).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Generator

import numpy as np

from agent.node import AgentNode, Wait
from contract import keys
from contract.bus import Bus
from contract.config.fleet import FleetConfig
from contract.messages import Command, CommandMode
from contract.sdnotify import Notifier

log = logging.getLogger("palanquin.agent")

STALL_S = 1.0  # a loop iteration this much longer than its longest wait is a stall of the process [s]
REJOIN_S = 2.0  # after a stall, allow the link lease plus this for the links to come back [s]


def drive(gen: Generator[Wait, None, Command], bus: Bus, *, lockstep_timeout_s: float,
          notifier: Notifier, stop: threading.Event) -> Command | None:
    """Run one step generator, blocking on the bus for each of its waits."""
    try:
        wait = next(gen)
        while True:
            deadline = wait.deadline_s if wait.deadline_s is not None else bus.now_s() + lockstep_timeout_s
            while not wait.ready() and bus.now_s() < deadline and not stop.is_set():
                bus.wait(wait.wake_on(), min(deadline, bus.now_s() + 0.25))
                notifier.watchdog()
            wait = next(gen)
    except StopIteration as done:
        return done.value


def main(
    fleet: FleetConfig,
    robot_id: str,
    bus: Bus,
    *,
    lockstep: bool,
    stop: threading.Event,
    exit_with_sim: bool = False,
    notifier: Notifier | None = None,
    stall: threading.Event | None = None,
) -> int:
    """Serve robot ``robot_id`` until ``stop`` is set (or the simulator leaves, if asked).

    ``stall`` is the watchdog drill (SIGUSR1 under ``palanquin agent``): once set, the loop stops
    stepping and pinging, as a hung loop would, so systemd's watchdog must kill and restart it.
    """
    from contract.probe import ProbeResponder

    notifier = notifier or Notifier()
    node = AgentNode(fleet, robot_id, bus, lockstep=lockstep)
    responder = ProbeResponder(bus, robot_id)  # `palanquin latency probe` and `doctor` ping us
    sim = bus.watch_alive(keys.alive(fleet.name, "sim", "*"))
    notifier.ready(f"robot {robot_id} ({fleet.controller.scheme}): waiting for pose frames")
    log.info("agent %s of fleet %s up (%s, %s)", robot_id, fleet.name, fleet.controller.scheme,
             "lockstep" if lockstep else "real time")
    last_k, last_frame_s, sim_seen, was_held = -1, bus.now_s(), False, None
    max_age = fleet.network.pose_max_age_s
    longest_s = 0.25 + (0.0 if lockstep else fleet.controller.ts_s)  # one wait, one step
    t_loop, rejoin_until = bus.now_s(), -1.0

    def stalled_since(t_s: float) -> None:
        """Note a stall if more time passed since ``t_s`` than one iteration can take."""
        nonlocal rejoin_until
        gap = bus.now_s() - t_s
        if not lockstep and gap > longest_s + STALL_S:
            rejoin_until = bus.now_s() + fleet.network.lease_s + REJOIN_S
            log.warning("agent %s stalled for %.1f s: rejoining (links, then fresh pose frames)",
                        robot_id, gap)

    try:
        while not stop.is_set():
            if stall is not None and stall.is_set():
                log.warning("robot %s: loop stalled on purpose (watchdog drill); no pings", robot_id)
                notifier.status("watchdog drill: loop stalled on purpose (SIGUSR1), no pings")
                stop.wait()
                break
            stalled_since(t_loop)  # during the last step
            t_loop = bus.now_s()
            notifier.watchdog()
            responder.poll()
            due = (bus.now_s() + 0.25, node.telemetry_due_s, node.navigation_due_s)
            bus.wait([node.poses, sim, responder.subscription, node.operator],
                     min(t for t in due if t is not None))
            if node.take_operator():  # the operator paused or stopped the formation: zero at once
                node.hold_command(last_k)
                log.warning("robot %s: %s by the operator", robot_id, node.run_state.name.lower())
            node.flush_telemetry(bus.now_s())
            node.navigate_ahead_if_due(bus.now_s())  # the mapping robot's Reference(k+1)
            responder.poll()
            stalled_since(t_loop)  # during the wait
            present = bool(sim.alive())
            sim_seen |= present
            if exit_with_sim and sim_seen and not present and bus.now_s() >= rejoin_until:
                log.info("simulator gone: stopping")
                break
            epochs = node.counters.epochs
            frame = node.next_frame()
            if frame is not None:
                node.flush_telemetry()  # the previous step's, if its budget has not run out yet
                node.navigate_ahead_if_due()  # likewise this step's reference, if not done yet
                if node.counters.epochs != epochs:
                    log.warning("pose source restarted or jumped: k=%d (was %d); controllers restarted",
                                frame.k, last_k)
                last_k, last_frame_s = frame.k, bus.now_s()
                drive(node.step(frame), bus, lockstep_timeout_s=fleet.network.lockstep_timeout_s,
                      notifier=notifier, stop=stop)
                if frame.k % 25 == 0 or node._stopped != was_held:
                    c = node.counters
                    held = f"; holding the robot: {node.stop_reason}" if node._stopped else ""
                    notifier.status(f"step {frame.k}: {c.deadline_misses} deadline misses, "
                                    f"{c.candidates_used} candidates, {c.stopped_steps} stopped steps{held}")
                    was_held = node._stopped
            elif not lockstep and last_k >= 0 and bus.now_s() - last_frame_s > max_age:
                # No pose for too long: hold the robot (the driver's deadman would too, later).
                bus.publish(node.key_cmd, Command(node.index, last_k, CommandMode.VELOCITY,
                                                  np.zeros(2), np.zeros(2)))
                last_frame_s = bus.now_s() - max_age + 0.1  # repeat every 0.1 s while it lasts
    finally:
        notifier.stopping(f"robot {robot_id}: stopping")
        node.close()
        sim.close()
    return 0
