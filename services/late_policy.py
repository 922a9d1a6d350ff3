"""What a realtime plant applies when the command of a tick is late.

* A command that arrives before the tick's acceptance deadline is applied ("fresh").
* Otherwise the newest command received so far (the previous one, or one that arrived
  after its own deadline) is applied again ("held"), as long as it answers an
  observation at most ``max_held_ticks`` ticks old. A controller that answers every tick
  just too late thus gives a one-tick delay, not a safe hold.
* When the newest command is older than that (the controller stopped answering), a
  **safe hold**: τ = τ_last − D·q̇, i.e. the last command's torques (which compensate
  gravity at the last configuration and keep squeezing the object with the last contact
  forces) plus joint damping D that brings the fingers to rest ("safe"). Zero torque or
  gravity compensation alone would open the grasp and drop the object. The safe hold
  ends with the next command that arrives.

Diagnostics are recorded with the torques: a repeated command is recorded with its
diagnostics but its ``gait_event`` cleared (a gait starts once), and the event of a
command that was superseded before being applied is carried over, so gait counting in
the summary stays right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stack.controller import DIAG_FIELDS

_GAIT_EVENT = sum(n for name, n in DIAG_FIELDS[:[f for f, _ in DIAG_FIELDS].index("gait_event")])


@dataclass(frozen=True)
class Applied:
    """What the plant applies this tick.

    Attributes:
        tau: Joint torques (12,) [N·m].
        diag: Diagnostics vector to record with them.
        state: ``"fresh"``, ``"held"`` or ``"safe"``.
    """

    tau: np.ndarray
    diag: np.ndarray
    state: str


class LatePolicy:
    """Fresh / held / safe-hold torques (see the module docstring).

    Args:
        max_held_ticks: Largest age (tick − tick of the newest command) served with the
            previous command [ticks].
        damping: Joint damping D of the safe hold [N·m·s/rad].
    """

    def __init__(self, max_held_ticks: int = 5, damping: float = 0.05) -> None:
        if max_held_ticks < 0:
            raise ValueError(f"max_held_ticks must be >= 0, got {max_held_ticks}")
        if not (np.isfinite(damping) and damping >= 0):
            raise ValueError(f"damping must be finite and >= 0 [N·m·s/rad], got {damping}")
        self.max_held_ticks = max_held_ticks
        self.damping = damping
        self.reset()

    def reset(self) -> None:
        self.tau: np.ndarray | None = None
        self.diag: np.ndarray | None = None
        self.tick = -1
        self.max_age = 0
        self.streak = 0
        self.max_streak = 0
        self.late_ticks = 0
        self.held_ticks = 0
        self.safe_hold_ticks = 0
        self._recorded = True
        self._pending_event = 0.0

    def remember(self, tau: np.ndarray, diag: np.ndarray, tick: int) -> None:
        """The command of ``tick`` arrived (in time or not): it becomes the newest one."""
        if not self._recorded and self.diag is not None and self.diag[_GAIT_EVENT] != 0:
            self._pending_event = self.diag[_GAIT_EVENT]
        self.tau = np.asarray(tau, dtype=float)
        self.diag = np.asarray(diag, dtype=float)
        self.tick = int(tick)
        self._recorded = False

    def fresh(self, tau: np.ndarray, diag: np.ndarray, tick: int) -> Applied:
        """The command of this tick arrived in time."""
        self.remember(tau, diag, tick)
        self.streak = 0
        return Applied(self.tau, self._diag_to_record(), "fresh")

    def late(self, tick: int, qdot: np.ndarray) -> Applied:
        """No command for ``tick`` in time; ``qdot`` joint velocities (12,) [rad/s]."""
        if self.tau is None:
            raise RuntimeError("no command received yet: the first command must be awaited, not replaced")
        self.streak += 1
        self.max_streak = max(self.max_streak, self.streak)
        self.late_ticks += 1
        age = tick - self.tick
        self.max_age = max(self.max_age, age)
        if age <= self.max_held_ticks:
            self.held_ticks += 1
            return Applied(self.tau, self._diag_to_record(), "held")
        self.safe_hold_ticks += 1
        return Applied(self.tau - self.damping * np.asarray(qdot, dtype=float), self._diag_to_record(), "safe")

    def _diag_to_record(self) -> np.ndarray:
        d = self.diag.copy()
        if self._recorded:
            d[_GAIT_EVENT] = 0.0
        elif d[_GAIT_EVENT] == 0 and self._pending_event:
            d[_GAIT_EVENT] = self._pending_event
        self._pending_event = 0.0
        self._recorded = True
        return d
