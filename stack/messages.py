"""Messages exchanged between plant and controller (in-process form).

The observation is what a real hand senses and nothing more: joint encoders, motor torque
sensors, 1-D fingertip tactile sensors and the object's pose and twist from vision. No
object geometry, mass or mesh is part of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class MessageError(ValueError):
    """A message has wrong shapes or non-finite values."""


def _check(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(arr, dtype=float)
    if a.shape != shape:
        raise MessageError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise MessageError(f"{name}: non-finite values")
    return a


@dataclass(frozen=True)
class Tactile:
    """1-D fingertip tactile readings of the four fingers.

    Attributes:
        in_contact: Contact flag per fingertip, shape (4,) bool.
        normal_force: Normal force magnitude per fingertip, shape (4,) [N] (≥ 0).
        location: Contact location on the fingertip sphere as a unit vector from the
            sphere centre to the contact point, in the fingertip link frame, shape (4, 3)
            [1]; zero where not in contact. With the known fingertip radius it gives the
            contact point, and its negative is the object's surface normal.
    """

    in_contact: np.ndarray
    normal_force: np.ndarray
    location: np.ndarray

    @staticmethod
    def are_flags(flags) -> bool:
        """Whether ``flags`` are contact flags: booleans, or numbers that are exactly 0 or 1
        (0.5, 2 or NaN are no flag)."""
        a = np.asarray(flags)
        return a.dtype == np.bool_ or (a.dtype.kind in "iuf" and bool(np.isin(a, (0, 1)).all()))

    def validate(self) -> "Tactile":
        """Raise :class:`MessageError` on wrong shapes, non-finite values, contact flags
        other than booleans or 0/1, and negative forces."""
        flags = np.asarray(self.in_contact)
        if flags.shape != (4,):
            raise MessageError(f"tactile.in_contact: expected shape (4,), got {flags.shape}")
        if not self.are_flags(flags):
            raise MessageError(f"tactile.in_contact: flags must be booleans or 0/1, got {flags.tolist()!r}")
        f = _check("tactile.normal_force", self.normal_force, (4,))
        if (f < 0).any():
            raise MessageError("tactile.normal_force: negative force")
        _check("tactile.location", self.location, (4, 3))
        return self


@dataclass(frozen=True)
class Observation:
    """One tick of sensing (world frame, SI units).

    Attributes:
        tick: Control tick counter.
        t: Time [s].
        q: Joint angles in hand order (12,) [rad].
        qdot: Joint velocities (12,) [rad/s].
        tau: Measured motor torques (12,) [N·m].
        tactile: Fingertip tactile readings.
        object_pos: Object position (3,) [m] (vision).
        object_quat: Object orientation quaternion (w, x, y, z) (4,) (vision).
        object_linvel: Object linear velocity (3,) [m/s] (vision).
        object_angvel: Object angular velocity (3,) [rad/s], world frame (vision).
    """

    tick: int
    t: float
    q: np.ndarray
    qdot: np.ndarray
    tau: np.ndarray
    tactile: Tactile
    object_pos: np.ndarray
    object_quat: np.ndarray
    object_linvel: np.ndarray
    object_angvel: np.ndarray

    def validate(self) -> "Observation":
        """Raise :class:`MessageError` on wrong shapes or non-finite values, and on what
        :meth:`Tactile.validate` refuses."""
        if not np.isfinite(self.t):
            raise MessageError("t: non-finite")
        for name, shape in (("q", (12,)), ("qdot", (12,)), ("tau", (12,)), ("object_pos", (3,)),
                            ("object_quat", (4,)), ("object_linvel", (3,)), ("object_angvel", (3,))):
            _check(name, getattr(self, name), shape)
        self.tactile.validate()
        return self


@dataclass(frozen=True)
class TorqueCommand:
    """Joint torque command of one tick.

    Attributes:
        tick: The observation tick this command answers.
        tau: Desired joint torques in hand order (12,) [N·m].
    """

    tick: int
    tau: np.ndarray

    def validate(self) -> "TorqueCommand":
        _check("tau", self.tau, (12,))
        return self
