"""Which decoded messages an agent lets into its step: step windows and pose-source epochs.

A message that decodes can still be unusable where it arrives. One pose frame or plan with
a step index far in the future must not steer the exchange for the rest of the run (every
"newest wins" rule would keep it), and a pose source that restarts counting k from 0 must
not make the agents ignore everything until k passes its old value. Two rules, both pure
bookkeeping (no I/O, no clock of their own: times are the bus clock passed in):

- :class:`FrameGate` — pose frames. Frame k is taken if it lies ahead of the last one taken
  by no more than the clock allows: ``last_k < k <= last_k + (now - then) / T_s + W``, with W
  = ``network.step_window``. A frame outside that (back in time, or too far ahead) is held as
  the start of a new *epoch* of the source; the next frame either confirms it (it follows the
  held one as the same rule says: the source restarted or jumped, so the agent follows, one
  frame late) or not (the held frame was a stray: dropped, counted ``OUT_OF_WINDOW``). A
  single stray frame thus costs nothing; a restarted source costs one frame.
- :func:`in_window` — plans, iterates and references: their k must be within
  ``[k_own - W, k_own + 1]`` of the step the agent is doing (a neighbour can be one frame
  ahead; older data is the candidate's business, further back it is of no use).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from contract.messages import PoseFrame


def in_window(k: int, k_own: int, window: int) -> bool:
    """Whether data of step ``k`` may be used at step ``k_own`` (window W steps back, 1 ahead)."""
    return k_own - window <= k <= k_own + 1


@dataclass
class _Held:
    frame: PoseFrame
    t_s: float  # bus clock when it arrived [s]


class FrameGate:
    """Pose frames in, the frames to step on out (see the module docstring).

    Parameters
    ----------
    ts_s : float
        The sampling time T_s [s].
    window : int
        W [steps], ``network.step_window``.
    """

    def __init__(self, ts_s: float, window: int) -> None:
        if ts_s <= 0.0 or window < 1:
            raise ValueError(f"ts_s must be > 0 and window >= 1, got {ts_s}, {window}")
        self.ts_s, self.window = ts_s, window
        self.last: _Held | None = None  # the last frame taken
        self.held: _Held | None = None  # a frame outside the window: a new epoch, if confirmed
        self.epoch = 0  # how many times the source was seen to restart or jump
        self.rejected = 0  # held frames the next frame did not confirm

    def _follows(self, prev: _Held, frame: PoseFrame, now_s: float) -> bool:
        ahead = max(0.0, now_s - prev.t_s) / self.ts_s
        return prev.frame.k < frame.k <= prev.frame.k + math.ceil(ahead) + self.window

    def admit(self, frame: PoseFrame, now_s: float) -> tuple[PoseFrame | None, bool]:
        """``(frame to step on or None, whether it starts a new epoch)`` for an arriving frame.

        A repeat of the last frame taken gives None and counts nothing.
        """
        last = self.last
        if last is not None and frame.k == last.frame.k:
            return None, False
        if last is None or self._follows(last, frame, now_s):
            if self.held is not None:  # the held frame was a stray: the source went on
                self.rejected += 1
                self.held = None
            self.last = _Held(frame, now_s)
            return frame, False
        held = self.held
        if held is not None and self._follows(held, frame, now_s):
            self.held = None
            self.last = _Held(frame, now_s)
            self.epoch += 1
            return frame, True
        if held is not None:
            self.rejected += 1
        self.held = _Held(frame, now_s)
        return None, False

    def take_rejected(self) -> int:
        """Frames dropped since the last call (for the bus's rejected counts)."""
        n, self.rejected = self.rejected, 0
        return n
