"""One robot's agent as it sees the world: messages in, messages out.

These classes wrap the controllers of :mod:`agent.sdmpc` and :mod:`agent.idmpc` with the
bookkeeping of Algorithms 1 and 2 — which plans and iterates have arrived, the last applied
input, the conversion of a solution into a :class:`~contract.messages.Command`. They do no
I/O: the in-process runner and the Zenoh service loop both drive them, which is why the two
produce the same trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.disturbance import ForceObserver
from agent.formation_model import FormationModel
from agent.idmpc import CentralController, IdmpcController
from agent.reference import Reference
from agent.sdmpc import SdmpcController, assumed_positions, obstacle_positions, shift_states
from contract.config.fleet import FleetConfig
from contract.messages import Command, CommandMode, Iterate, Plan, PoseFrame
from contract.model import RobotModel


@dataclass(frozen=True)
class SolveStats:
    status: str
    fallback: bool
    iterations: int
    solve_time_us: float


class SdmpcAgent:
    """Robot ``index`` under Algorithm 1."""

    def __init__(self, index: int, fleet: FleetConfig) -> None:
        self.index, self.n = index, fleet.n
        self.horizon, self.ts_s = fleet.controller.horizon, fleet.controller.ts_s
        self.controller = SdmpcController(index, fleet)
        self.plans: dict[int, Plan] = {}  # latest plan received from each neighbour
        self.u_prev = np.zeros(2)  # force applied last [N]
        self.frame: PoseFrame | None = None
        self.reference: Reference | None = None
        self.plan: Plan | None = None
        # Offset-free option: the estimate of this robot's unmodelled force (None: the paper's (8)).
        of, rc = fleet.controller.offset_free, fleet.robot
        self.observer = ForceObserver(RobotModel(rc.mass_kg, rc.damping_ns_per_m), self.ts_s, of) \
            if of.sdmpc else None
        self.disturbance: np.ndarray | None = None

    def begin_step(self, frame: PoseFrame, reference: Reference) -> None:
        self.frame, self.reference = frame, reference
        if self.observer is not None:  # frame k's state and the force applied since frame k-1
            i = self.index
            x = np.concatenate([frame.positions[i], frame.velocities[i]])
            self.disturbance = self.observer.update(frame.k, x, self.u_prev)

    def receive(self, plan: Plan) -> bool:
        """Keep a neighbour's plan if it is newer than the one we hold."""
        if plan.robot == self.index or not 0 <= plan.robot < self.n:
            return False
        held = self.plans.get(plan.robot)
        if held is not None and held.k > plan.k:
            return False
        self.plans[plan.robot] = plan
        return True

    def solve(self, stale: frozenset[int] = frozenset()) -> tuple[Plan, SolveStats]:
        """Solve (8) with whatever plans have arrived for this step (others are shifted).

        With ``controller.separation`` on, the robot keeps apart from the others' plans of this
        step and the step before, and from where the others stand whose plans are older, or who
        are in ``stale`` (:func:`agent.sdmpc.obstacle_positions`), linearised at its own last
        plan shifted to this step."""
        f, i = self.frame, self.index
        x0 = np.concatenate([f.positions[i], f.velocities[i]])
        assumed = assumed_positions(i, f.k, self.plans, f.positions, self.horizon)
        obstacles = guess = None
        if self.controller.separation is not None:
            obstacles = obstacle_positions(i, f.k, self.plans, f.positions, self.horizon, stale)
            if self.plan is not None and 0 < f.k - self.plan.k <= self.horizon:
                guess = shift_states(self.plan.states, f.k - self.plan.k)[:, 0:2]
            else:  # no plan of our own (a fresh start): where we stand
                guess = np.repeat(f.positions[i][None], self.horizon + 1, axis=0)
        res = self.controller.step(x0, self.u_prev, assumed, self.reference, self.disturbance,
                                   obstacles, guess)
        self.plan = Plan(i, f.k, res.states, res.inputs)
        return self.plan, SolveStats(res.status, res.fallback, res.iterations, res.solve_time_us)

    def predicted_positions(self) -> np.ndarray | None:
        """Everyone's predicted positions (N, H+1, 2) from the plans of the last step, or None
        while some robot's plan of that step is not held."""
        if self.plan is None:
            return None
        plans = {**self.plans, self.index: self.plan}
        if len(plans) < self.n or any(p.k != self.plan.k for p in plans.values()):
            return None
        return np.stack([plans[j].states[:, 0:2] for j in range(self.n)])

    def command(self) -> Command:
        """Apply u*(t|t). For a velocity-driven robot (the Robotino's REST API) the command also
        carries the plan's mean velocity over the *next* period, (q*(t+2) - q*(t+1)) / T_s: the
        robot's own velocity loop reaches a setpoint about one period late, and sending the next
        one is the usual one-step lead (as in OptCon/dmpc_rto). On formation_acquisition driven
        by velocity, this settles to 0.0 mm where the current period's velocity rings (2 cm)."""
        u = self.plan.inputs[0].copy()
        self.u_prev = u
        v = (self.plan.states[2, 0:2] - self.plan.states[1, 0:2]) / self.ts_s
        return Command(self.index, self.plan.k, CommandMode.FORCE, u, v)


class IdmpcAgent:
    """Robot ``index`` under Algorithm 2."""

    def __init__(self, index: int, fleet: FleetConfig, model: FormationModel | None = None) -> None:
        self.index = index
        self.controller = IdmpcController(index, fleet, model)
        self.k = 0

    def begin_step(self, frame: PoseFrame, reference: Reference, stale: frozenset[int] = frozenset()) -> None:
        """Start step k; with ``controller.separation`` on, the robot keeps apart from the others'
        iterates, and from where those stand that sent none since step k-1 or are in ``stale``."""
        self.k = frame.k
        self.controller.begin_step(frame.k, frame.positions, reference, stale, frame.velocities)

    def solve_round(self) -> tuple[Iterate, SolveStats]:
        r = self.controller.solve_round()
        return r.iterate, SolveStats(r.status, r.fallback, r.iterations, r.solve_time_us)

    def receive(self, it: Iterate) -> bool:
        return self.controller.receive(it)

    def command(self) -> Command:
        v = self.controller.velocity_command()
        return Command(self.index, self.k, CommandMode.VELOCITY, np.zeros(2), v)

    def predicted_positions(self) -> np.ndarray | None:
        c = self.controller
        if c.k is None:
            return None
        return integrate_velocities(c._positions, c.v_prev, c.u, c.model.ts_s)


class CentralAgent:
    """The centralized MPC, run by one process for the whole fleet (the reference scheme)."""

    def __init__(self, fleet: FleetConfig, model: FormationModel | None = None) -> None:
        self.controller = CentralController(fleet, model)
        self._positions: np.ndarray | None = None
        self.separate = fleet.controller.separation.enabled

    def predicted_positions(self) -> np.ndarray | None:
        if self._positions is None:
            return None
        c = self.controller
        return integrate_velocities(self._positions, c.v_prev, c.u, c.model.ts_s)

    def step(self, frame: PoseFrame, reference: Reference) -> tuple[list[Command], SolveStats]:
        self._positions = np.array(frame.positions)
        r = self.controller.step(frame.positions, reference, self.separate, frame.velocities)
        cmds = [
            Command(i, frame.k, CommandMode.VELOCITY, np.zeros(2), r.velocities[i])
            for i in range(r.velocities.shape[0])
        ]
        return cmds, SolveStats(r.status, r.fallback, r.iterations, r.solve_time_us)


def integrate_velocities(
    positions: np.ndarray, v_prev: np.ndarray, du: np.ndarray, ts_s: float
) -> np.ndarray:
    """Positions (N, H+1, 2) of single integrators from (N, 2) under ū = v_prev + cumsum(Δū)."""
    v = v_prev[:, None, :] + np.cumsum(du, axis=1)  # (N, H, 2)
    steps = np.concatenate([np.zeros_like(v[:, :1]), np.cumsum(v, axis=1) * ts_s], axis=1)
    return positions[:, None, :] + steps
