"""What a realtime plant applies when the command of a tick is late.

* A command that arrives before the tick's acceptance deadline is applied ("fresh").
* Otherwise the newest command received so far (the previous one, or one that arrived
  after its own deadline) is applied again ("held"), as long as it answers an
  observation at most ``max_held_ticks`` ticks old. A controller that answers every tick
  just too late thus gives a one-tick delay, not a safe hold.
* When the newest command is older than that (the controller stopped answering, hung,
  was frozen or killed), a **safe hold** ("safe"), a joint position hold about the
  joint angles q_hold measured at its first tick::

      τ = τ_last + K·(q_hold − q) − D·q̇

  τ_last (the newest command's torques) compensates gravity at the last configuration
  and keeps squeezing the object with the last contact forces; the joint stiffness K
  [N·m/rad] keeps the fingers where they were, the damping D [N·m·s/rad] brings them to
  rest. Measured in process (cylinder, controller stopped 2.5 s into the run): τ_last −
  D·q̇ alone lets the object spin 2.1 rad and move 27 mm within 1 s; with K = 10 N·m/rad
  it stays within about 1 mm / 3 mrad for 5 s (K = 3: 11 mrad, K = 1: 77 mrad); it
  slips down slowly (≈ 0.2 mm/s). Zero torque or gravity compensation alone would open
  the grasp and drop the object.
* The safe hold is **bounded in time**: after ``hold_time`` [s] of continuous safe hold
  (counted in control periods: ticks · control_dt) the hand is released ("release"):
  the hold torques τ_last + K·(q_hold − q) ramp linearly to zero over ``release_time``
  [s], leaving −D·q̇, which then stays ("released"). An unsupervised hand must not keep
  squeezing forever; the object may then drop.
* Any safe hold, release or repeat ends with the next command that arrives in time
  (or a late one at most ``max_held_ticks`` old); the next safe hold starts a new
  episode with its own q_hold and a fresh ``hold_time``.

Non-finite torques are never returned: if the torques to apply (whatever the state)
hold a NaN/inf (non-finite command, q, q̇ or q_hold), the damping-only torque −D·q̇ is
applied instead (with non-finite entries of q̇ taken as 0) and the tick is counted in
:attr:`LatePolicy.nonfinite_ticks`.

Diagnostics are recorded with the torques: a repeated command is recorded with its
diagnostics but its ``gait_event`` cleared (a gait starts once), and the event of a
command that was superseded before being applied is carried over, so gait counting in
the summary stays right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stack.controller import DIAG_FIELDS

_GAIT_EVENT = sum(n for name, n in DIAG_FIELDS[:[f for f, _ in DIAG_FIELDS].index("gait_event")])

#: States of :class:`Applied` and their codes in the plant's ``command_state`` series.
STATES = {"fresh": 0, "held": 1, "safe": 2, "release": 3, "released": 4}
#: States without a usable command (the safe hold and its release).
SAFE_STATES = frozenset(("safe", "release", "released"))


@dataclass(frozen=True)
class Applied:
    """What the plant applies this tick.

    Attributes:
        tau: Joint torques (12,) [N·m], always finite.
        diag: Diagnostics vector to record with them.
        state: One of :data:`STATES`: ``"fresh"``, ``"held"``, ``"safe"`` (position
            hold), ``"release"`` (ramping the hold down), ``"released"`` (damping only).
        nonfinite: The torques of ``state`` were not finite; damping only was applied.
    """

    tau: np.ndarray
    diag: np.ndarray
    state: str
    nonfinite: bool = False


class LatePolicy:
    """Fresh / held / safe-hold torques (see the module docstring).

    Args:
        max_held_ticks: Largest age (tick − tick of the newest command) served with the
            previous command [ticks].
        damping: Joint damping D of the safe hold [N·m·s/rad].
        stiffness: Joint stiffness K of the safe hold's position hold [N·m/rad].
        hold_time: Longest continuous safe hold before the release [s].
        release_time: Duration of the linear release ramp [s].
        control_dt: Control period [s] (converts ticks to time).

    Counters (since :meth:`reset`): ``late_ticks`` (no command in time) =
    ``held_ticks`` + ``safe_hold_ticks``; ``release_ticks`` (of the safe-hold ticks, in
    release or released), ``safe_hold_episodes``, ``nonfinite_ticks``, ``max_age``
    (largest age of the newest command on a late tick: periods without a command),
    ``max_streak`` (longest run of late ticks).
    """

    def __init__(self, max_held_ticks: int = 5, damping: float = 0.05, stiffness: float = 10.0,
                 hold_time: float = 10.0, release_time: float = 1.0, control_dt: float = 0.002) -> None:
        if max_held_ticks < 0:
            raise ValueError(f"max_held_ticks must be >= 0, got {max_held_ticks}")
        for name, value in (("damping", damping), ("stiffness", stiffness)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        for name, value in (("hold_time", hold_time), ("release_time", release_time), ("control_dt", control_dt)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 [s], got {value}")
        self.max_held_ticks = max_held_ticks
        self.damping = damping
        self.stiffness = stiffness
        self.hold_time = hold_time
        self.release_time = release_time
        self.control_dt = control_dt
        self.reset()

    def reset(self) -> None:
        self.tau: np.ndarray | None = None
        self.diag: np.ndarray | None = None
        self.tick = -1
        self.last_fresh_tick = -1
        self.max_age = 0
        self.streak = 0
        self.max_streak = 0
        self.late_ticks = 0
        self.held_ticks = 0
        self.safe_hold_ticks = 0
        self.release_ticks = 0
        self.safe_hold_episodes = 0
        self.nonfinite_ticks = 0
        #: Safe hold in progress: tick of its first tick (None: none) and q_hold [rad].
        self.hold_start: int | None = None
        self.q_hold: np.ndarray | None = None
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

    def fresh(self, tau: np.ndarray, diag: np.ndarray, tick: int, qdot: np.ndarray) -> Applied:
        """The command of this tick arrived in time; ``qdot`` joint velocities (12,) [rad/s]
        (for the damping-only torque if ``tau`` is not finite)."""
        self.remember(tau, diag, tick)
        self.streak = 0
        self.last_fresh_tick = int(tick)
        self._end_hold()
        return self._checked(self.tau, self._diag_to_record(), "fresh", qdot)

    def late(self, tick: int, q: np.ndarray, qdot: np.ndarray) -> Applied:
        """No command for ``tick`` in time; ``q`` joint angles (12,) [rad], ``qdot`` joint
        velocities (12,) [rad/s]."""
        if self.tau is None:
            raise RuntimeError("no command received yet: the first command must be awaited, not replaced")
        self.streak += 1
        self.max_streak = max(self.max_streak, self.streak)
        self.late_ticks += 1
        age = tick - self.tick
        self.max_age = max(self.max_age, age)
        if age <= self.max_held_ticks:
            self.held_ticks += 1
            self._end_hold()
            return self._checked(self.tau, self._diag_to_record(), "held", qdot)
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        if self.hold_start is None:
            self.hold_start = int(tick)
            self.q_hold = q.copy()
            self.safe_hold_episodes += 1
        self.safe_hold_ticks += 1
        s = self.release_fraction(tick)
        if s == 0.0:
            state, tau = "safe", self.tau + self.stiffness * (self.q_hold - q) - self.damping * qdot
        else:
            self.release_ticks += 1
            state = "release" if s < 1.0 else "released"
            hold = self.tau + self.stiffness * (self.q_hold - q)
            tau = (1.0 - s) * hold - self.damping * qdot
        return self._checked(tau, self._diag_to_record(), state, qdot)

    def release_fraction(self, tick: int) -> float:
        """How far the release of the current safe hold is at ``tick``: 0 (holding) … 1
        (released); 0 when no safe hold is in progress."""
        if self.hold_start is None:
            return 0.0
        elapsed = (tick - self.hold_start) * self.control_dt
        return min(max((elapsed - self.hold_time) / self.release_time, 0.0), 1.0)

    @property
    def in_safe_hold(self) -> bool:
        return self.hold_start is not None

    def damping_only(self, qdot: np.ndarray) -> np.ndarray:
        """−D·q̇ with non-finite entries of q̇ taken as 0 [N·m]."""
        qdot = np.asarray(qdot, dtype=float)
        return -self.damping * np.where(np.isfinite(qdot), qdot, 0.0)

    def _checked(self, tau: np.ndarray, diag: np.ndarray, state: str, qdot: np.ndarray) -> Applied:
        if np.isfinite(tau).all():
            return Applied(tau, diag, state)
        self.nonfinite_ticks += 1
        return Applied(self.damping_only(qdot), diag, state, nonfinite=True)

    def _end_hold(self) -> None:
        self.hold_start = None
        self.q_hold = None

    def _diag_to_record(self) -> np.ndarray:
        d = self.diag.copy()
        if self._recorded:
            d[_GAIT_EVENT] = 0.0
        elif d[_GAIT_EVENT] == 0 and self._pending_event:
            d[_GAIT_EVENT] = self._pending_event
        self._pending_event = 0.0
        self._recorded = True
        return d
