"""One robot's agent on a bus: the exchange of Algorithms 1 and 2 with deadlines.

:meth:`AgentNode.step` is a generator. It does the work of one step k and yields a
:class:`Wait` whenever it needs data from other robots (SDMPC: the plans of this step from
the robots before it in the order; IDMPC: the others' iterates of each round). Whoever
drives it decides how to wait:

- the Zenoh service (:mod:`agent.service`) blocks on the bus until the data is there or the
  wait's deadline passes (real time), or until a long timeout (lockstep);
- the in-process runner resumes every robot's generator in turn as soon as its data is
  there, and when nobody can go on, resumes the first waiting one anyway (the data is late).

Either way the generator, once resumed, uses what has arrived and replaces what has not by
the shifted previous plan (the candidate of both algorithms), and counts it. The same code
thus runs in one process and across processes, which is why their trajectories agree.

With navigation, the mapping robot computes Reference(k+1) from frame k once its command k
is out (``navigation.reference_ahead``; in real time at the end of step k's time budget, when
the formation's solves are over): the others find it waiting when frame k+1 arrives, so no
robot waits for the navigation. The one difference: the poses and scans behind Reference(k+1)
are those of step k, one T_s older than the frame it is used with. Without a reference made
ahead (the first step, after a stop, or ``reference_ahead: false``) it is computed from the
frame itself before anyone solves.

Safety: the robot is held at zero velocity while the newest pose is older than
``network.pose_max_age_s`` (real time only), while a neighbour's liveliness token is absent,
while a present neighbour's agent has answered none of its steps of the last
``network.neighbour_silence_s`` (real time only: a stalled agent keeps its token for the link
lease, seconds in which its robot is stopped by its drive watchdog while its last plan says it
moves on), while the fleet is driven by ``palanquin drive`` and a robot's driver token is absent
(once any driver's token has been seen, every robot's is needed: a robot without its driver
does not move), while no mission has arrived, and while the operator has paused or stopped the
formation.

The operator's mission and run state (``palanquin/<fleet>/operator/mission|mode``) are latched:
the node holds them (:meth:`contract.bus.Bus.latch`) and answers queries for them, and asks for
them when it starts and at every step while it has no mission, so an agent that (re)starts
mid-mission learns both within one step, from the router or any other service that holds them.
"""

from __future__ import annotations

import os
import resource
import time
from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass

import numpy as np

from agent.core import CentralAgent, IdmpcAgent, SdmpcAgent
from agent.formation_model import FormationModel
from agent.inputs import FrameGate, in_window
from agent.navigator import Navigator, closest_range_m
from agent.reference import Reference
from contract import keys
from contract.bus import Bus, Subscription
from contract.config.fleet import FleetConfig
from contract.messages import (
    Command,
    CommandMode,
    Iterate,
    Map,
    Message,
    Mission,
    Mode,
    Path,
    Plan,
    PoseFrame,
    RunState,
    Scan,
    Telemetry,
)
from contract.messages import Reference as ReferenceMsg
from contract.wire import Reason


@dataclass
class Wait:
    """What a step waits for: ``ready()`` takes what has arrived and says whether it is all
    there; ``deadline_s`` is on the bus clock (None: no deadline, lockstep).

    ``subscriptions`` are what a blocking driver sleeps on until ``ready()``: a tuple, or a
    function asked before each sleep, so a step can sleep on just the one source it expects
    last (the others' samples are queued without waking it).
    """

    ready: Callable[[], bool]
    deadline_s: float | None
    subscriptions: tuple[Subscription, ...] | Callable[[], tuple[Subscription, ...]]

    def wake_on(self) -> tuple[Subscription, ...]:
        """The subscriptions to sleep on now."""
        subs = self.subscriptions
        return subs() if callable(subs) else subs


@dataclass
class Counters:
    steps: int = 0
    deadline_misses: int = 0
    candidates_used: int = 0
    stale_poses: int = 0
    stopped_steps: int = 0
    fallbacks: int = 0
    epochs: int = 0  # pose-source restarts (or jumps) followed
    unsafe_commands: int = 0  # commands replaced by a stop: not finite
    saturated_commands: int = 0  # commands saturated at the force / velocity limits


class AgentNode:
    """Robot ``robot_id``'s agent.

    Parameters
    ----------
    fleet : FleetConfig
        The fleet (scheme, weights, network deadlines).
    robot_id : str
        This robot's id in the fleet.
    bus : Bus
        The transport (Zenoh or the in-process lockstep hub).
    lockstep : bool
        No deadlines and no pose-age check: every step waits for its data (simulation).
    """

    def __init__(self, fleet: FleetConfig, robot_id: str, bus: Bus, *, lockstep: bool) -> None:
        self.fleet, self.bus, self.lockstep = fleet, bus, lockstep
        self.robot_id, self.index = robot_id, fleet.index(robot_id)
        self.n, ctrl = fleet.n, fleet.controller
        self.ts_s, self.horizon, self.scheme = ctrl.ts_s, ctrl.horizon, ctrl.scheme
        self.iterations = ctrl.idmpc.iterations
        self.order = fleet.sdmpc_order()
        name = fleet.name
        self.poses = bus.subscribe(keys.pose(name), latest_only=True)
        # The operator's latched state: held here too (any holder answers a restarted service),
        # and asked for at once.
        self.operator_latch = bus.latch(keys.operator_all(name))
        self.operator = bus.subscribe(keys.operator_all(name), depth=16, latched=True)
        self.mode: Mode | None = None
        # One subscription per neighbour, only for what the scheme exchanges: a step sleeps on
        # the neighbour it expects last, not on every sample of every robot.
        others = [(j, rid) for j, rid in enumerate(fleet.ids) if j != self.index]
        self.plans = {j: bus.subscribe(keys.plan(name, rid), depth=8)
                      for j, rid in others} if self.scheme == "sdmpc" else {}
        self.iterates = {j: bus.subscribe(keys.iterate(name, rid), depth=8 * self.iterations)
                         for j, rid in others} if self.scheme == "idmpc" else {}
        self.alive = bus.watch_alive(keys.alive(name, "agent", "*"))
        # Who is stepping (real time): each neighbour's newest command (a present agent that
        # commands nothing has stalled); in a fleet driven by `palanquin drive`, every driver token.
        # A queue, not the latest sample only: forged samples on a key must not hide the real ones;
        # deep enough for a long gap in the pose frames (held agents repeat a zero every 0.1 s).
        self.commands = {} if lockstep else {j: bus.subscribe(keys.cmd(name, rid), depth=256)
                                             for j, rid in others}
        self._agent_key = {j: keys.alive(name, "agent", rid) for j, rid in others}
        self._commanded: dict[int, int | None] = dict.fromkeys(self._agent_key)  # newest k, by robot
        self._done: deque[int] = deque(maxlen=64)  # the steps this agent did, newest last
        self.drivers = bus.watch_alive(keys.alive(name, "driver", "*"))
        self._driver_keys = {keys.alive(name, "driver", rid) for rid in fleet.ids}
        self.driven = False  # a driver's token has been seen: every robot's driver is needed
        self.nav_cfg = fleet.navigation
        self.references = bus.subscribe(keys.reference(name), depth=16)
        self.is_navigator = self.nav_cfg is not None and fleet.index(self.nav_cfg.mapper) == self.index
        self.scans: dict[tuple[int, bool], Subscription] = {}
        if self.is_navigator:
            for j, rid in enumerate(fleet.ids):
                self.scans[(j, True)] = bus.subscribe(keys.laser(name, rid), latest_only=True)
                self.scans[(j, False)] = bus.subscribe(keys.scan(name, rid), latest_only=True)
        self.navigator: Navigator | None = None
        self._refs: dict[int, ReferenceMsg] = {}
        self._last_ref: Reference | None = None
        self._scan_held: dict[tuple[int, bool], Scan] = {}
        self.token = bus.declare_token(keys.alive(name, "agent", robot_id))
        self.key_plan = keys.plan(name, robot_id)
        self.key_iterate = keys.iterate(name, robot_id)
        self.key_cmd = keys.cmd(name, robot_id)
        self.key_telemetry = keys.telemetry(name, robot_id)
        self._peer_keys = {keys.alive(name, "agent", rid) for rid in fleet.ids}
        self.counters = Counters()
        self._telemetry_held: tuple[float | None, Telemetry] | None = None  # (due, message)
        # (due, frame k, its scans): Reference(k+1) still to make
        self._nav_held: tuple[float | None, PoseFrame, dict[tuple[int, bool], Scan]] | None = None
        self._nav_scans: dict[tuple[int, bool], Scan] = {}
        self.path: Mission | None = None  # the mission (highest revision seen)
        self._iterate_buffer: dict[tuple[int, int, int], Iterate] = {}
        self._stopped = True  # until the formation is complete and a mission has arrived
        self.window = fleet.network.step_window
        self.gate = FrameGate(self.ts_s, self.window)
        self._k_now = 0  # the step being done: the reference of the acceptance windows
        self.stop_reason = "starting"  # why the robot is held (when it is)
        self._silent = 0  # present neighbours found silent at the last check
        self._new_core()

    def _new_core(self) -> None:
        """Fresh controllers: robots at rest, no memory of neighbours (start and restart)."""
        if self.scheme == "sdmpc":
            self.core: SdmpcAgent | IdmpcAgent | CentralAgent = SdmpcAgent(self.index, self.fleet)
        elif self.scheme == "idmpc":
            self.core = IdmpcAgent(self.index, self.fleet, FormationModel(self.fleet))
        else:
            self.core = CentralAgent(self.fleet, FormationModel(self.fleet))
        self._iterate_buffer.clear()

    # -- inputs ------------------------------------------------------------------------------
    def latest_pose(self) -> PoseFrame | None:
        got = self.poses.latest()
        if got is None:
            return None
        if not isinstance(got.msg, PoseFrame):  # another message type on the pose key
            self.bus.reject(Reason.BAD_HEADER)
            return None
        return got.msg

    # -- acceptance: which decoded messages may enter a step (agent/inputs.py) ---------------
    def next_frame(self) -> PoseFrame | None:
        """The newest pose frame if this agent should step on it, else None.

        Frames go through the :class:`~agent.inputs.FrameGate`: a frame whose k the clock does
        not explain is held until the next frame confirms a restarted source (then the
        controllers restart from the measured state, as after a stop) or shows it a stray
        (dropped, counted ``OUT_OF_WINDOW``).
        """
        frame = self.latest_pose()
        if frame is None:
            return None
        frame, new_epoch = self.gate.admit(frame, self.bus.now_s())
        for _ in range(self.gate.take_rejected()):
            self.bus.reject(Reason.OUT_OF_WINDOW)
        if new_epoch:
            self.counters.epochs += 1
            self._new_epoch()
        return frame

    def _new_epoch(self) -> None:
        """The pose source restarted: nothing held from before may steer a step."""
        self._new_core()
        self._commanded = dict.fromkeys(self._commanded)  # steps of the old count say nothing now
        self._done.clear()
        self._refs.clear()
        self._last_ref = None
        self._scan_held.clear()
        self._nav_held = None  # a Reference(k+1) still to make from the old epoch's frame

    def _admit(self, msg: Message, kind: type, k: int, robot: int | None = None) -> bool:
        """Whether ``msg`` is a ``kind`` of robot ``robot`` (None: any) for a step within the
        window around this step; if not it is dropped and counted by reason."""
        if not isinstance(msg, kind) or (robot is not None and msg.robot != robot):
            self.bus.reject(Reason.BAD_HEADER)  # another type, or another robot's on robot j's key
            return False
        if not in_window(k, self._k_now, self.window):
            self.bus.reject(Reason.OUT_OF_WINDOW)
            return False
        return True

    def _safe(self, cmd: Command) -> Command:
        """The command as the robot may take it: a non-finite one becomes a stop (and the
        controllers restart from the measured state next step), a finite one is saturated at
        |u|_inf <= u_max and |v|_inf <= v_max (the velocity of a force command, the plan's mean
        over the next period, can exceed v_max by the solver's tolerance or from a measured
        velocity above it). Both are counted."""
        rc = self.fleet.robot
        if not (np.all(np.isfinite(cmd.force)) and np.all(np.isfinite(cmd.velocity))):
            self.counters.unsafe_commands += 1
            self._stopped = True
            self.stop_reason = "unsafe command"
            return Command(self.index, cmd.k, CommandMode.VELOCITY, np.zeros(2), np.zeros(2))
        force = np.clip(cmd.force, -rc.u_max_n, rc.u_max_n)
        velocity = np.clip(cmd.velocity, -rc.v_max_m_s, rc.v_max_m_s)
        if np.array_equal(force, cmd.force) and np.array_equal(velocity, cmd.velocity):
            return cmd
        self.counters.saturated_commands += 1
        return Command(cmd.robot, cmd.k, cmd.mode, force, velocity)

    def take_operator(self) -> bool:
        """Take the operator's mission and run state (the highest revision of each wins, so a
        late answer from a stale holder never undoes a newer command). True if the run state
        changed to paused or stopped now (the service then commands zero at once)."""
        halted = False
        for got in self.operator.take():
            msg = got.msg
            if isinstance(msg, Mission):
                if self.path is None or msg.revision > self.path.revision:
                    if self.path is not None:  # a new mission: the navigator plans afresh
                        self.navigator = None
                    self.path = msg
            elif isinstance(msg, Mode):
                if self.mode is None or msg.revision > self.mode.revision:
                    was = self.run_state
                    self.mode = msg
                    halted |= was is RunState.RUN and msg.state is not RunState.RUN
            else:
                self.bus.reject(Reason.BAD_HEADER)
        return halted

    @property
    def run_state(self) -> RunState:
        """The operator's run state (RUN until the operator has said otherwise)."""
        return RunState.RUN if self.mode is None else self.mode.state

    def _take_path(self) -> bool:
        """The mission is in (the operator's or the scenario's)."""
        self.take_operator()
        return self.path is not None

    def hold_command(self, k: int) -> Command:
        """Publish a zero-velocity command for step k at once (operator's pause or stop)."""
        cmd = Command(self.index, max(k, 0), CommandMode.VELOCITY, np.zeros(2), np.zeros(2))
        self.bus.publish(self.key_cmd, cmd)
        return cmd

    def _take_plans(self) -> None:
        for j, sub in self.plans.items():
            for r in sub.take():
                if self._admit(r.msg, Plan, r.msg.k, j):
                    self.core.receive(r.msg)

    def _take_iterates(self) -> None:
        for j, sub in self.iterates.items():
            for r in sub.take():
                it = r.msg
                if self._admit(it, Iterate, it.k, j):
                    self._iterate_buffer[(it.k, it.iteration, it.robot)] = it

    def formation_complete(self) -> bool:
        """Every robot's agent token is present."""
        return self._peer_keys <= set(self.alive.alive())

    def drivers_present(self) -> bool:
        """Every robot's driver token is present, if the fleet is driven by ``palanquin drive``
        (any driver's token seen so far says it is); True for a fleet without drivers."""
        present = set(self.drivers.alive())
        self.driven |= bool(present & self._driver_keys)
        return not self.driven or self._driver_keys <= present

    def _take_commands(self, k: int) -> None:
        """Note the newest step each neighbour's agent has commanded, as seen at step ``k``.
        Another robot's command on robot j's key is dropped and counted (BAD_HEADER), as the
        simulator and the drivers do, and so is one of a step more than ``network.step_window``
        ahead of k (OUT_OF_WINDOW: no neighbour is that far ahead of a frame we have)."""
        for j, sub in self.commands.items():
            for r in sub.take():
                if not isinstance(r.msg, Command) or r.msg.robot != j:
                    self.bus.reject(Reason.BAD_HEADER)
                elif r.msg.k > k + self.window:
                    self.bus.reject(Reason.OUT_OF_WINDOW)
                else:  # the newest step commanded (commands can arrive out of order)
                    k_j = self._commanded[j]
                    self._commanded[j] = r.msg.k if k_j is None else max(k_j, r.msg.k)

    def silent_neighbours(self, k: int) -> list[int]:
        """The present robots whose agent has answered none of the steps this agent did in the
        last ``network.neighbour_silence_s`` before step ``k`` (real time).

        With k_j the newest step robot j commanded and k_f the first step this agent did after
        k_j (one j has not answered), j is silent when (k - k_f) T_s > neighbour_silence_s. A
        robot that (re)appears (its token) or a new pose epoch counts as having commanded the
        current step. A gap in the pose frames makes nobody silent (nobody had a step to answer),
        nor does a slow link (its answers come, late).
        """
        self._take_commands(k)
        present = set(self.alive.alive())
        limit = self.fleet.network.neighbour_silence_s
        silent = []
        for j, key in self._agent_key.items():
            if key not in present:
                self._commanded[j] = None  # liveliness covers it; when it is back it starts afresh
                continue
            if self._commanded[j] is None:
                self._commanded[j] = k
            k_f = next((d for d in self._done if d > self._commanded[j]), None)
            if k_f is not None and (k - k_f) * self.ts_s > limit + 1e-9:
                silent.append(j)
        return silent

    def step_done(self, k: int) -> None:
        """Note that this agent did step k (held or not): its neighbours are to answer it."""
        self._done.append(k)

    def reference(self) -> Reference:
        """The COM setpoint of the mission (its last waypoint) and the fleet's offsets."""
        return Reference.constant(self.path.waypoints_m[-1], self.fleet.offsets_m, self.horizon)

    # -- navigation (fleets with a navigation section) -------------------------------------
    def _take_references(self) -> None:
        for r in self.references.take():
            if self.is_navigator:  # it makes its own (and hears it back): nobody else's counts
                continue
            if not isinstance(r.msg, ReferenceMsg) or not self.is_navigator_index(r.msg.robot):
                self.bus.reject(Reason.NOT_SOURCE if isinstance(r.msg, ReferenceMsg) else Reason.BAD_HEADER)
            elif self._admit(r.msg, ReferenceMsg, r.msg.k):
                self._refs.setdefault(r.msg.k, r.msg)  # the first for a step stands

    def is_navigator_index(self, robot: int) -> bool:
        """Whether robot index ``robot`` is the fleet's navigator (the mapping robot)."""
        return self.nav_cfg is not None and robot == self.fleet.index(self.nav_cfg.mapper)

    def _take_scans(self) -> None:
        for key, sub in self.scans.items():
            got = sub.latest()
            if got is None:
                continue
            if isinstance(got.msg, Scan) and got.msg.robot == key[0]:  # k: the sensor's own counter
                self._scan_held[key] = got.msg
            else:
                self.bus.reject(Reason.BAD_HEADER)

    def _scans_of(self, frame: PoseFrame) -> Generator[Wait, None, dict[tuple[int, bool], Scan]]:
        """The scans the navigation of frame ``frame.k`` uses: every robot's latest of step
        <= k (taken when the step starts: in lockstep the next step's scans may arrive while
        this robot is still at work). Lockstep waits for the mapping robot's laser scan of
        step k, which the simulator sends before the frame."""
        mapper_laser = (self.index, True)
        if self.lockstep:
            def scan_in() -> bool:
                self._take_scans()
                held = self._scan_held.get(mapper_laser)
                return held is not None and held.k == frame.k

            if not scan_in():
                yield Wait(scan_in, None, (self.scans[mapper_laser],))
        self._take_scans()
        return {key: scan for key, scan in self._scan_held.items() if scan.k <= frame.k}

    def _navigate(self, frame: PoseFrame, scans: dict[tuple[int, bool], Scan], k_ref: int,
                  predicted_m: np.ndarray | None) -> ReferenceMsg:
        """The navigator's work: map, plan, scale and time from frame ``frame.k``, its scans and
        the predicted positions (N, H+1, 2) of the last plans; publish it as Reference(``k_ref``)
        (``frame.k``, or ``frame.k + 1`` when made ahead)."""
        radius = 0.5 * self.fleet.robot.diameter_m
        closest = np.full(self.n, np.inf)
        for (j, laser), scan in scans.items():
            closest[j] = min(closest[j], closest_range_m(scan, radius, laser))
        com = frame.positions.mean(axis=0)
        if self.navigator is None:
            self.navigator = Navigator(self.fleet, com, self.path.waypoints_m)
        e_f, e_t = self._predicted_errors(predicted_m)
        laser_scan = scans.get((self.index, True))
        if laser_scan is not None and laser_scan.k != frame.k and self.lockstep:
            laser_scan = None
        nav = self.navigator.step(com, frame.positions, closest, laser_scan, e_f, e_t)
        msg = ReferenceMsg(self.index, k_ref, nav.com_m, nav.scale)
        self.bus.publish(keys.reference(self.fleet.name), msg)
        if nav.path_m is not None:
            self.bus.publish(keys.path(self.fleet.name), Path(self.index, frame.k, nav.path_m))
        if nav.map_changed:
            polys = tuple(np.asarray(p) for p in self.navigator.map.polygons)
            self.bus.publish(keys.map_(self.fleet.name), Map(self.index, frame.k, polys))
        return msg

    def _predicted_positions(self) -> np.ndarray | None:
        """Everyone's predicted positions (N, H+1, 2) from the controllers' last plans, or None."""
        return self.core.predicted_positions() if hasattr(self.core, "predicted_positions") else None

    def _predicted_errors(self, pred: np.ndarray | None) -> tuple[np.ndarray | float, np.ndarray | float]:
        """The MPC's predicted formation and tracking errors over the horizon, from the last
        step's plans (all robots', ``pred`` (N, H+1, 2)) against the last reference; 0 before
        there is one."""
        ref = self._last_ref
        if pred is None or ref is None:
            return 0.0, 0.0
        idx = np.minimum(np.arange(1, self.horizon + 2), self.horizon)  # step k-1's plan, seen from k
        p = pred[:, idx]  # (N, H+1, 2)
        com = p.mean(axis=0)
        form = np.linalg.norm(p - com[None] - ref.offsets[idx].transpose(1, 0, 2), axis=2).max(axis=0)
        track = np.linalg.norm(com - ref.com[idx], axis=1)
        return form, track

    def _reference_for(self, frame: PoseFrame, t_start: float) -> Generator[Wait, None, Reference]:
        """This step's reference: the mission's setpoint, or the navigator's Reference(k)."""
        if self.nav_cfg is None:
            return self.reference()
        if self.is_navigator:
            scans = yield from self._scans_of(frame)
            if frame.k not in self._refs:
                # Not made ahead (the first step, after a stop, or reference_ahead off): now,
                # from this frame, while the others wait for it.
                self._refs[frame.k] = self._navigate(frame, scans, frame.k, self._predicted_positions())
            self._nav_scans = scans

        def ref_in() -> bool:
            self._take_references()
            return frame.k in self._refs

        if not ref_in():
            yield Wait(ref_in, self._deadline(t_start, 0.25), (self.references,))
        msg = self._refs.pop(frame.k, None)
        self._refs = {k: v for k, v in self._refs.items() if k > frame.k}
        if msg is None:  # late: the previous reference, one step on (the candidate)
            self.counters.deadline_misses += 1
            self.counters.candidates_used += 1
            prev = self._last_ref or self.reference()
            ref = Reference(np.vstack([prev.com[1:], prev.com[-1:]]),
                            np.concatenate([prev.offsets[1:], prev.offsets[-1:]]))
        else:
            offsets = msg.scale[:, None, None] * self.fleet.offsets_m[None]
            ref = Reference(np.array(msg.com_m), offsets)
        self._last_ref = ref
        return ref

    # -- one step ----------------------------------------------------------------------------
    def step(self, frame: PoseFrame) -> Generator[Wait, None, Command]:
        """Do step ``frame.k``; yields waits, publishes plan/iterates, command and telemetry."""
        t_start = self.bus.now_s()
        wall_start = self.bus.wall_s()
        c = self.counters
        c.steps += 1
        self._k_now = frame.k
        if not self._take_path():
            self.operator.refresh()  # no mission yet: ask the holders (answers come on this queue)
            yield Wait(self._take_path, self._deadline(t_start, 0.5), (self.operator,))
        if self.lockstep and not self.formation_complete():
            # Lockstep: the simulator's start barrier can see every token before the agents
            # see each other; wait for the formation rather than stopping the robot.
            yield Wait(self.formation_complete, None, (self.alive,))
        reason = self._stop_reason(frame, wall_start)
        if reason:
            return self._stop(frame, reason, t_start)
        if self._stopped:  # resuming after a stop: the robots are at rest, memories are stale
            self._stopped = False
            self._new_core()
        ref = yield from self._reference_for(frame, t_start)
        solve_s = wait_s = 0.0
        last = None
        self._take_plans()
        self._take_iterates()
        if self.scheme == "sdmpc":
            core: SdmpcAgent = self.core  # type: ignore[assignment]
            core.begin_step(frame, ref)
            pos = self.order.index(self.index)
            before, after = self.order[:pos], self.order[pos + 1:]

            def previous_in() -> bool:
                self._take_plans()
                return all(core.plans.get(j) is not None and core.plans[j].k >= frame.k - 1 for j in after)

            if self.lockstep and frame.k > 0 and after and not previous_in():
                # Lockstep: the later robots' plans of step k-1 come from other processes and
                # may arrive after frame k; Algorithm 1 shifts exactly those, so wait for them.
                yield Wait(previous_in, None, tuple(self.plans[j] for j in after))

            def plans_missing() -> list[int]:
                return [j for j in before if core.plans.get(j) is None or core.plans[j].k != frame.k]

            def plans_in() -> bool:
                self._take_plans()
                return not plans_missing()

            def last_missing() -> tuple[Subscription, ...]:
                # The robots before us publish in order: sleep on the latest one not yet in.
                late = plans_missing()
                return (self.plans[late[-1]],) if late else ()

            if before and not plans_in():
                t_w = self.bus.now_s()
                yield Wait(plans_in, self._deadline(t_start, pos / self.n), last_missing)
                wait_s += self.bus.now_s() - t_w
                late = plans_missing()
                if late:
                    c.deadline_misses += 1
                    c.candidates_used += len(late)
            plan, last = core.solve()
            solve_s += last.solve_time_us * 1e-6
            self.bus.publish(self.key_plan, plan)
            cmd = self._safe(core.command())
        elif self.scheme == "idmpc":
            core_i: IdmpcAgent = self.core  # type: ignore[assignment]
            core_i.begin_step(frame, ref)
            others = [j for j in range(self.n) if j != self.index]
            for n in range(self.iterations):
                it, last = core_i.solve_round()
                solve_s += last.solve_time_us * 1e-6
                self.bus.publish(self.key_iterate, it)
                if n == self.iterations - 1:
                    # Algorithm 2 applies the robot's own final iterate: command now; the others'
                    # final iterates are still awaited below, for the next step's candidates.
                    cmd = self._safe(core_i.command())
                    self.bus.publish(self.key_cmd, cmd)
                    commanded_s = self.bus.wall_s()

                def iterates_in(n: int = n) -> bool:
                    self._take_iterates()
                    return all((frame.k, n + 1, j) in self._iterate_buffer for j in others)

                def one_missing(n: int = n) -> tuple[Subscription, ...]:
                    # Sleep on one robot not yet in; the others' iterates queue meanwhile.
                    late = [j for j in others if (frame.k, n + 1, j) not in self._iterate_buffer]
                    return (self.iterates[late[0]],) if late else ()

                if not iterates_in():
                    t_w = self.bus.now_s()
                    yield Wait(iterates_in, self._deadline(t_start, (n + 1) / self.iterations), one_missing)
                    if n < self.iterations - 1:  # waits before the command; the last is after it
                        wait_s += self.bus.now_s() - t_w
                missing = 0
                for j in others:
                    got = self._iterate_buffer.pop((frame.k, n + 1, j), None)
                    if got is None or not core_i.receive(got):
                        missing += 1
                if missing:
                    c.deadline_misses += 1
                    c.candidates_used += missing
            self._iterate_buffer = {key: v for key, v in self._iterate_buffer.items() if key[0] > frame.k}
        else:
            core_c: CentralAgent = self.core  # type: ignore[assignment]
            cmds, last = core_c.step(frame, ref)
            solve_s += last.solve_time_us * 1e-6
            cmd = self._safe(cmds[self.index])
        if last is not None and last.fallback:
            c.fallbacks += 1
        self.take_operator()
        if self.run_state is not RunState.RUN:  # paused or stopped while solving: zero, not the MPC's
            cmd = Command(self.index, frame.k, CommandMode.VELOCITY, np.zeros(2), np.zeros(2))
            self._stopped = True
            if self.scheme == "idmpc":
                self.bus.publish(self.key_cmd, cmd)
        if self.scheme != "idmpc":
            self.bus.publish(self.key_cmd, cmd)
            commanded_s = self.bus.wall_s()
        self._telemetry(frame, t_start, wall_start, solve_s, wait_s, last, commanded_s)
        if self.is_navigator and self.nav_cfg.reference_ahead:
            self._nav_held = (self._deadline(t_start, 1.0), frame, self._nav_scans)
            if self.lockstep:
                self._navigate_ahead()
        return cmd

    # -- navigation ahead: Reference(k+1) from frame k, after command k ------------------------
    def _navigate_ahead(self) -> None:
        """Reference(k+1) from frame k, its scans and the plans this robot holds at the end of
        its step k — the same plans as at the start of step k+1, so the predicted errors are
        those the reference would be timed with there (no plan is taken in between)."""
        _, frame, scans = self._nav_held
        self._nav_held = None
        if not self.lockstep:  # in real time the simulator sends frame k's scans after the frame
            self._take_scans()
            scans = {key: scan for key, scan in self._scan_held.items() if scan.k <= frame.k}
        self._refs[frame.k + 1] = self._navigate(frame, scans, frame.k + 1, self._predicted_positions())

    @property
    def navigation_due_s(self) -> float | None:
        """When the held navigation runs (bus clock, real time), or None if none is held."""
        return None if self._nav_held is None else self._nav_held[0]

    def navigate_ahead_if_due(self, now_s: float | None = None) -> None:
        """Real time: compute and publish Reference(k+1) if its time has come at ``now_s`` (the
        end of step k's budget, when the formation's solves are over and the CPU is free), or
        at once (None: the next frame is in)."""
        held = self._nav_held
        if held is None or (now_s is not None and held[0] is not None and now_s < held[0]):
            return
        self._navigate_ahead()

    def _deadline(self, t_start: float, fraction: float) -> float | None:
        """End of the given share of this step's time budget (None in lockstep)."""
        if self.lockstep:
            return None
        return t_start + fraction * self.fleet.network.slot_fraction * self.ts_s

    def _stop_reason(self, frame: PoseFrame, wall_now_s: float) -> str:
        self.take_operator()
        silent: list[int] = []
        if not self.lockstep:  # every step, whatever else holds the robot
            silent = self.silent_neighbours(frame.k)
            self.step_done(frame.k)
        self._silent = len(silent)
        if self.run_state is RunState.STOPPED:
            return "stopped by the operator"
        if self.run_state is RunState.PAUSED:
            return "paused by the operator"
        if self.path is None:
            return "no mission path"
        if not self.formation_complete():
            return "formation incomplete"
        if not self.drivers_present():
            return "a robot's driver is gone"
        if silent:
            return "no command from " + ", ".join(self.fleet.ids[j] for j in silent) + " for " \
                f"{self.fleet.network.neighbour_silence_s:g} s"
        if not frame.seen.all():
            return "a robot is not localized"
        if not self.lockstep and wall_now_s - frame.capture_time_s > self.fleet.network.pose_max_age_s:
            self.counters.stale_poses += 1
            return "pose too old"
        return ""

    def _stop(self, frame: PoseFrame, reason: str, t_start: float) -> Command:
        """Hold the robot: zero velocity, no MPC; the controllers restart when it resumes."""
        self._stopped = True
        self.stop_reason = reason
        self.counters.stopped_steps += 1
        cmd = Command(self.index, frame.k, CommandMode.VELOCITY, np.zeros(2), np.zeros(2))
        self.bus.publish(self.key_cmd, cmd)
        self._telemetry(frame, t_start, self.bus.wall_s(), 0.0, 0.0, None)
        return cmd

    def _telemetry(self, frame, t_start, wall_start, solve_s, wait_s, last, commanded_s=None) -> None:
        """This step's Telemetry; the step latency is capture -> command published.

        In lockstep it is published at once; in real time it is held until the end of the
        step's time budget (:meth:`flush_telemetry`), so it never competes with this step's
        plans, iterates and commands for the CPU and the network.
        """
        c = self.counters
        missing = len(self._peer_keys - set(self.alive.alive())) + self._silent
        self._telemetry_held = (
            self._deadline(t_start, 1.0),  # None in lockstep
            Telemetry(
                robot=self.index,
                k=frame.k,
                solve_time_s=solve_s,
                wait_time_s=wait_s,
                step_latency_s=max(0.0, (commanded_s or self.bus.wall_s()) - frame.capture_time_s),
                cpu_time_s=time.process_time(),
                solver_iterations=0 if last is None else last.iterations,
                solver_status=0 if last is None else (1 if not last.fallback else -1),
                deadline_misses=c.deadline_misses,
                candidates_used=c.candidates_used,
                dropped_messages=self.bus.stats.dropped,
                stale_poses=c.stale_poses,
                neighbours_missing=missing,
                rss_bytes=_rss_bytes(),
                stopped=self._stopped,
                rejected=self.bus.stats.by_reason(),
            ),
        )
        if self.lockstep:
            self.flush_telemetry()

    @property
    def telemetry_due_s(self) -> float | None:
        """When the held telemetry goes out (bus clock), or None if nothing is held."""
        return None if self._telemetry_held is None else self._telemetry_held[0]

    def flush_telemetry(self, now_s: float | None = None) -> None:
        """Publish the held telemetry if it is due at ``now_s`` (None: publish it now)."""
        held = self._telemetry_held
        if held is not None and (now_s is None or held[0] is None or now_s >= held[0]):
            self._telemetry_held = None
            self.bus.publish(self.key_telemetry, held[1])

    def close(self) -> None:
        self.flush_telemetry()
        self.token.undeclare()
        self.operator_latch.close()
        for s in (self.poses, self.operator, self.references, *self.plans.values(), *self.iterates.values(),
                  *self.scans.values()):
            s.close()
        self.alive.close()
        for sub in self.commands.values():
            sub.close()
        self.drivers.close()


class _ResidentMemory:
    """Resident memory now, read from /proc/self/statm through a descriptor kept open (opening
    a /proc file costs more than the rest of a step's telemetry); the peak from getrusage
    where there is no /proc."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/self/statm", os.O_RDONLY)
        except OSError:
            self._fd = None
        self._page = os.sysconf("SC_PAGE_SIZE")

    def __call__(self) -> int:
        if self._fd is not None:
            try:
                return int(os.pread(self._fd, 128, 0).split()[1]) * self._page
            except (OSError, ValueError, IndexError):
                pass
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


_rss_bytes = _ResidentMemory()
