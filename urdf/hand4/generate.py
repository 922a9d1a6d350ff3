"""Generate ``hand4.urdf``: the 4-finger, 12-DOF hand of the paper (Fig. 4).

Run ``python urdf/hand4/generate.py`` to rewrite the URDF; ``tests/urdf`` checks that
the committed file equals what this script produces. All lengths [m], masses [kg],
inertias [kg·m²], angles [rad].
"""

from __future__ import annotations

import math
from pathlib import Path

#: Finger placement: bases on a circle of this radius around the palm's z axis [m].
BASE_RADIUS = 0.0435
#: Height of the finger bases (and of the palm's underside) above the table [m].
BASE_HEIGHT = 0.180
#: Pitch of the J1 frame [rad]: at q = 0 the finger points radially outward,
#: horizontally; positive J1 swings it down, positive J3 curls the distal link inward.
J1_ZERO_PITCH = -0.5 * math.pi
#: Azimuth of each finger base [rad]; finger k's local x axis points radially outward.
FINGER_AZIMUTHS = (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)
#: Proximal (J1 → J3) and distal (J3 → fingertip centre) link lengths [m].
PROXIMAL_LENGTH = 0.100
DISTAL_LENGTH = 0.050
#: Radius of the spherical fingertip [m] and of the link capsules [m].
TIP_RADIUS = 0.010
LINK_RADIUS = 0.006
#: Masses [kg].
ABD_MASS, PROXIMAL_MASS, DISTAL_MASS, TIP_MASS, PALM_MASS = 0.010, 0.040, 0.020, 0.010, 0.300
#: Joint limits from the paper (Fig. 4) [deg]: J1 flexion, J2 abduction, J3 flexion.
LIMITS_DEG = {"j1": (-10.0, 135.0), "j2": (-45.0, 45.0), "j3": (-10.0, 170.0)}
#: Effort [N·m] and velocity [rad/s] limits (velocity ±1 rad/s as in the paper's planner).
EFFORT, VELOCITY = 2.0, 1.0
#: Viscous joint damping [N·m·s/rad] (MuJoCo takes it from the URDF).
DAMPING = 0.005
#: Reflected rotor inertia [kg·m²] (documentation only: the plant sets it, Pinocchio mirrors it).
ARMATURE = 2e-5  # not written into the URDF: see stack/plant.py

HERE = Path(__file__).resolve().parent
OUTPUT = HERE / "hand4.urdf"


def _f(x: float) -> str:
    s = f"{x:.9g}"
    return "0" if s in ("-0", "0") else s


def _inertial(mass: float, com_z: float, ixx: float, izz: float) -> str:
    return (
        f'    <inertial>\n      <origin xyz="0 0 {_f(com_z)}" rpy="0 0 0"/>\n'
        f'      <mass value="{_f(mass)}"/>\n'
        f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(ixx)}" iyz="0" izz="{_f(izz)}"/>\n'
        f"    </inertial>\n"
    )


def _rod(mass: float, length: float, radius: float) -> tuple[float, float]:
    """Principal inertias (transverse, axial) of a solid rod about its centre [kg·m²]."""
    return mass * (3 * radius**2 + length**2) / 12.0, 0.5 * mass * radius**2


def _capsule(length: float) -> str:
    geom = f'<cylinder radius="{_f(LINK_RADIUS)}" length="{_f(length)}"/>'
    origin = f'<origin xyz="0 0 {_f(-length / 2)}" rpy="0 0 0"/>'
    return (
        f"    <visual>\n      {origin}\n      <geometry>{geom}</geometry>\n    </visual>\n"
        f"    <collision>\n      {origin}\n      <geometry>{geom}</geometry>\n    </collision>\n"
    )


def _joint(name: str, parent: str, child: str, xyz, rpy, axis) -> str:
    lo, hi = (math.radians(v) for v in LIMITS_DEG[name.split("_")[-1]])
    return (
        f'  <joint name="{name}" type="revolute">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{" ".join(_f(v) for v in xyz)}" rpy="{" ".join(_f(v) for v in rpy)}"/>\n'
        f'    <axis xyz="{" ".join(_f(v) for v in axis)}"/>\n'
        f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" effort="{_f(EFFORT)}" velocity="{_f(VELOCITY)}"/>\n'
        f'    <dynamics damping="{_f(DAMPING)}" friction="0"/>\n'
        f"  </joint>\n"
    )


def finger(k: int, azimuth: float) -> str:
    f = f"f{k}"
    x, y = BASE_RADIUS * math.cos(azimuth), BASE_RADIUS * math.sin(azimuth)
    out = []
    # J2 (abduction) first in the chain: axis = finger's radial x axis; swings the finger
    # tangentially (the motion that rotates the object about z).
    out.append(_joint(f"{f}_j2", "palm", f"{f}_abd", (x, y, BASE_HEIGHT), (0, 0, azimuth), (1, 0, 0)))
    out.append(f'  <link name="{f}_abd">\n' + _inertial(ABD_MASS, 0.0, 1e-6, 1e-6) + "  </link>\n")
    # J1 (proximal flexion) at the same point: axis = tangential y; positive curls inward.
    out.append(_joint(f"{f}_j1", f"{f}_abd", f"{f}_proximal", (0, 0, 0), (0, J1_ZERO_PITCH, 0), (0, 1, 0)))
    ixx, izz = _rod(PROXIMAL_MASS, PROXIMAL_LENGTH, LINK_RADIUS)
    out.append(
        f'  <link name="{f}_proximal">\n'
        + _inertial(PROXIMAL_MASS, -PROXIMAL_LENGTH / 2, ixx, izz)
        + _capsule(PROXIMAL_LENGTH)
        + "  </link>\n"
    )
    # J3 (distal flexion) at the end of the proximal link.
    out.append(
        _joint(f"{f}_j3", f"{f}_proximal", f"{f}_distal", (0, 0, -PROXIMAL_LENGTH), (0, 0, 0), (0, 1, 0))
    )
    ixx, izz = _rod(DISTAL_MASS, DISTAL_LENGTH, LINK_RADIUS)
    # The distal capsule stops short of the fingertip sphere so that only the sphere
    # touches the object in normal use.
    length = DISTAL_LENGTH - TIP_RADIUS
    out.append(
        f'  <link name="{f}_distal">\n'
        + _inertial(DISTAL_MASS, -DISTAL_LENGTH / 2, ixx, izz)
        + _capsule(length)
        + "  </link>\n"
    )
    # Spherical fingertip as its own link, fixed at the end of the distal link.
    tip_i = 0.4 * TIP_MASS * TIP_RADIUS**2
    sphere = f'<sphere radius="{_f(TIP_RADIUS)}"/>'
    out.append(
        f'  <joint name="{f}_tip_joint" type="fixed">\n'
        f'    <parent link="{f}_distal"/>\n    <child link="{f}_tip"/>\n'
        f'    <origin xyz="0 0 {_f(-DISTAL_LENGTH)}" rpy="0 0 0"/>\n  </joint>\n'
        f'  <link name="{f}_tip">\n'
        + _inertial(TIP_MASS, 0.0, tip_i, tip_i)
        + f'    <visual>\n      <geometry>{sphere}</geometry>\n    </visual>\n'
        + f'    <collision>\n      <geometry>{sphere}</geometry>\n    </collision>\n'
        + "  </link>\n"
    )
    return "".join(out)


def urdf() -> str:
    palm_thick = 0.010
    palm_geom = f'<cylinder radius="{_f(BASE_RADIUS + 0.02)}" length="{_f(palm_thick)}"/>'
    palm_origin = f'<origin xyz="0 0 {_f(BASE_HEIGHT + 0.012 + palm_thick / 2)}" rpy="0 0 0"/>'
    head = (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by urdf/hand4/generate.py; do not edit by hand. -->\n"
        '<robot name="hand4">\n'
        "  <mujoco>\n"
        '    <compiler angle="radian" fusestatic="false" discardvisual="true" '
        'inertiafromgeom="auto" balanceinertia="false" autolimits="true"/>\n'
        "  </mujoco>\n"
        '  <link name="palm">\n'
        "    <inertial>\n"
        f"      {palm_origin}\n"
        f'      <mass value="{_f(PALM_MASS)}"/>\n'
        '      <inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="2e-3"/>\n'
        "    </inertial>\n"
        f"    <visual>\n      {palm_origin}\n      <geometry>{palm_geom}</geometry>\n    </visual>\n"
        f"    <collision>\n      {palm_origin}\n      <geometry>{palm_geom}</geometry>\n    </collision>\n"
        "  </link>\n"
    )
    body = "".join(finger(k, a) for k, a in enumerate(FINGER_AZIMUTHS))
    return head + body + "</robot>\n"


if __name__ == "__main__":
    OUTPUT.write_text(urdf())
    print(f"wrote {OUTPUT}")
