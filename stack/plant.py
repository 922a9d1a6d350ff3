"""MuJoCo plant: the hand of ``urdf/hand4`` (same file as the Pinocchio model), a table,
one free object, fingertip tactile sensing, motors with a first-order lag and the
paper's joint-level PID torque-tracking loop (Sec. 2) running at the physics rate.

One call, :meth:`Plant.step`, applies a torque command, advances one control period
(``control_dt``, several physics steps) and returns an :class:`Observation`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from .config import (FINITE, INDEX, NON_NEGATIVE, POSITIVE, UNIT_OPEN, ConfigError, check_fields,
                     spec_field)
from .messages import Observation, Tactile, TorqueCommand
from .model import DEFAULT_URDF, FINGERS, JOINT_NAMES, TIP_LINKS

#: Fingertip sphere radius [m] (must equal urdf/hand4/generate.py's TIP_RADIUS).
TIP_RADIUS = 0.010
#: Reflected rotor inertia per joint [kg·m²] (motor rotor × gear ratio², e.g. a 2e-8
#: kg·m² rotor behind a 100:1 gear); set on the MuJoCo joints by the plant and mirrored
#: in Pinocchio (``HandModel(armature=...)``). With the earlier 2e-5 the distal joint's
#: inertia (6e-5 kg·m²) made the velocity loop of eq. (9) (K_v = 0.1 N·m·s/rad at 500 Hz,
#: K_v·dt/M = 3.2 > 2) unstable as soon as commands arrived one tick late: every gait
#: aborted and the object fell at 8 s. Measured with 2e-4 (20 s runs): holds with a
#: constant 1-tick delay and with random 0-3-tick delays as a realtime plant applies them,
#: not with a constant 2-tick delay (3e-4 and 5e-4 do, but each dropped one of the six
#: 40 s ellipsoid / r + 20 % runs over the three solvers, 2e-4 none). See the note of #4.
ARMATURE = 2e-4


@dataclass(frozen=True)
class ObjectSpec:
    """The manipulated object (unknown to the controller).

    Attributes:
        shape: ``"cylinder"`` (upright) or ``"ellipsoid"``.
        radius: Cylinder radius [m].
        height: Cylinder height [m].
        semi_axes: Ellipsoid semi-axes (a, b, c), c vertical [m]; c ≤ min(a, b) keeps it
            standing on the table (the default, c = b, is neutrally stable about x and
            puts its equator near the hand's design grasp height).
        mass: Mass [kg].
        friction: Sliding friction coefficient with the fingertips and table [1].
        xy: Initial position on the table [m].
    """

    shape: str = spec_field("cylinder", ("cylinder", "ellipsoid"))
    radius: float = spec_field(0.040, POSITIVE)
    height: float = spec_field(0.100, POSITIVE)
    semi_axes: tuple[float, float, float] = spec_field((0.052, 0.046, 0.046), POSITIVE)
    mass: float = spec_field(0.5, POSITIVE)
    friction: float = spec_field(1.0, POSITIVE)
    xy: tuple[float, float] = spec_field((0.0, 0.0), FINITE)

    def __post_init__(self) -> None:
        check_fields(self)  # ConfigError (a ValueError) naming the field and its range

    @property
    def half_height(self) -> float:
        """Height of the object's centre above the table when standing [m]."""
        return self.height / 2 if self.shape == "cylinder" else self.semi_axes[2]


@dataclass(frozen=True)
class ActuatorSpec:
    """Motor and joint-level torque loop (paper Sec. 2: PID, faster than the controller).

    Motor: first-order lag with back-EMF loss ``T dτ_m/dt = u − τ_m − k_emf q̇`` with
    output clipped to ``±effort`` (the loss is what the integral term rejects).
    PID on the torque-sensor error ``e = τ_cmd − τ_m``: ``u = τ_cmd + kp e + ki ∫e − kd dτ_m/dt``.

    Attributes:
        time_constant: Motor lag T [s].
        kp: Proportional gain [1].
        ki: Integral gain [1/s].
        kd: Derivative gain on the measured torque [s].
        back_emf: Velocity-proportional torque loss k_emf [N·m·s/rad].
        effort: Torque limit [N·m].
    """

    time_constant: float = spec_field(0.010, POSITIVE)
    kp: float = spec_field(5.0, NON_NEGATIVE)
    ki: float = spec_field(50.0, NON_NEGATIVE)
    kd: float = spec_field(0.0, NON_NEGATIVE)
    back_emf: float = spec_field(0.02, NON_NEGATIVE)
    effort: float = spec_field(2.0, POSITIVE)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class ContactSpec:
    """MuJoCo contact settings for fingertip–object contacts (see urdf/hand4/README.md,
    "Scene and contacts"; a scenario file's ``[contact]`` table sets them).

    Attributes:
        condim: Contact dimensionality (MuJoCo: 1, 3, 4 or 6).
        torsional: Torsional friction coefficient [m].
        solref: (time constant [s], damping ratio [1]) of the contact softness, both > 0.
            Default (0.01, 1.0): a compliant fingertip, ≈ 0.2 mm deep at the holders'
            3.3 N. Stiffer, (0.004, 1.0) (used until 2026-12-18, ≈ 0.04 mm), the sliding
            finger of eq. (9) hops: tactile force 0 on 64 % of gait ticks, 46 % with this
            default; MuJoCo's default (0.02, 1.0) (≈ 0.5 mm) gives 31 %, but there the tips
            sink so deep that a wound-up finger's distal link rests on the 20 % larger
            ellipsoid and its tip cannot get back onto the surface (stuck for 50 s in 3
            of 5 90 s runs, 2 dropped, before the controller's stuck-finger return of
            ``GaitConfig.reacquire_stall``). See urdf/hand4/README.md for the measurements.
        solimp: (d_min, d_max, width [m], midpoint, power): d_min, d_max, midpoint in
            (0, 1), width > 0, power ≥ 1.
        cone: Friction cone, ``"elliptic"`` or ``"pyramidal"``.
        impratio: Frictional-to-normal impedance ratio (> 0).
        noslip_iterations: MuJoCo noslip solver iterations (≥ 0).
    """

    condim: int = spec_field(4, (1, 3, 4, 6))
    torsional: float = spec_field(0.005, NON_NEGATIVE)
    solref: tuple[float, float] = spec_field((0.01, 1.0), POSITIVE)
    solimp: tuple[float, float, float, float, float] = spec_field((0.95, 0.99, 0.001, 0.5, 2.0), POSITIVE)
    cone: str = spec_field("elliptic", ("elliptic", "pyramidal"))
    impratio: float = spec_field(10.0, POSITIVE)
    noslip_iterations: int = spec_field(0, INDEX)

    def __post_init__(self) -> None:
        check_fields(self)
        d_min, d_max, _, mid, power = self.solimp
        if not (d_min in UNIT_OPEN and d_max in UNIT_OPEN and mid in UNIT_OPEN and power >= 1):
            raise ConfigError(f"ContactSpec.solimp: need d_min, d_max, midpoint in {UNIT_OPEN} and "
                              f"power >= 1, got {self.solimp!r}")


@dataclass(frozen=True)
class Disturbance:
    """An external force on a body's centre of mass (MuJoCo ``xfrc_applied``: a physical
    push or pull, no kinematic override), active for ``start ≤ t < start + duration``.

    Attributes:
        force: World-frame force [N].
        start: Start time [s].
        duration: Duration [s].
        body: MuJoCo body name: ``"object"`` or a hand link (e.g. a fingertip,
            :data:`stack.model.TIP_LINKS`); only :attr:`PlantConfig.disturbances` may
            name another body than the object.
    """

    force: tuple[float, float, float] = spec_field((0.0, 0.0, 0.0), FINITE)
    start: float = spec_field(0.0, NON_NEGATIVE)
    duration: float = spec_field(0.0, NON_NEGATIVE)
    body: str = spec_field("object")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant needs.

    Attributes:
        physics_dt: MuJoCo time step = torque-loop period [s] (2 kHz default).
        control_dt: Controller period [s] (500 Hz default).
        object: The object.
        actuator: Motors and torque loop.
        contact: Contact settings.
        disturbance: Optional push on the object (the experiment's ``disturbance_n``).
        disturbances: Further external forces, each on a named body (e.g. pulling
            fingertips off the object in fault tests); forces on the same body add up.
        urdf: The hand URDF.
        seed: Seed of the sensor-noise generator.
        torque_noise: Standard deviation of torque-sensor noise [N·m].
        armature: Reflected rotor inertia per joint [kg·m²].
    """

    physics_dt: float = spec_field(0.0005, POSITIVE)
    control_dt: float = spec_field(0.002, POSITIVE)
    object: ObjectSpec = field(default_factory=ObjectSpec)
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec)
    contact: ContactSpec = field(default_factory=ContactSpec)
    disturbance: Disturbance = field(default_factory=Disturbance)
    disturbances: tuple[Disturbance, ...] = ()
    urdf: Path = DEFAULT_URDF
    seed: int = spec_field(0, INDEX)
    torque_noise: float = spec_field(0.0, NON_NEGATIVE)
    armature: float = spec_field(ARMATURE, NON_NEGATIVE)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.disturbance.body != "object":
            raise ConfigError(f"PlantConfig.disturbance.body must be 'object' (use PlantConfig.disturbances "
                              f"for other bodies), got {self.disturbance.body!r}")
        if not all(isinstance(d, Disturbance) for d in self.disturbances):
            raise ConfigError(f"PlantConfig.disturbances: expected a tuple of Disturbance, got {self.disturbances!r}")
        if isinstance(self.disturbances, list):
            object.__setattr__(self, "disturbances", tuple(self.disturbances))

    @property
    def substeps(self) -> int:
        n = round(self.control_dt / self.physics_dt)
        if n < 1 or abs(n * self.physics_dt - self.control_dt) > 1e-12:
            raise ValueError(
                f"control_dt {self.control_dt} must be a multiple of physics_dt {self.physics_dt}"
            )
        return n


def build_scene(config: PlantConfig) -> mujoco.MjModel:
    """Compile hand (from the URDF) + table + object + sensors + motors into an MjModel."""
    spec = mujoco.MjSpec.from_file(str(config.urdf))
    spec.option.timestep = config.physics_dt
    spec.option.cone = (mujoco.mjtCone.mjCONE_ELLIPTIC if config.contact.cone == "elliptic"
                        else mujoco.mjtCone.mjCONE_PYRAMIDAL)
    spec.option.impratio = config.contact.impratio
    spec.option.noslip_iterations = config.contact.noslip_iterations
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    c = config.contact
    obj = config.object
    mu = obj.friction

    world = spec.worldbody
    world.add_light(pos=[0, 0, 1.0], dir=[0, 0, -1])
    table = world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.3, 0.3, 0.01],
                           pos=[0, 0, -0.01], friction=[mu, c.torsional, 1e-4], rgba=[0.6, 0.6, 0.6, 1])
    table.condim = 3
    body = world.add_body(name="object", pos=[obj.xy[0], obj.xy[1], obj.half_height])
    body.add_freejoint(name="object_free")
    if obj.shape == "cylinder":
        geom = body.add_geom(name="object_geom", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                             size=[obj.radius, obj.height / 2, 0])
    else:
        geom = body.add_geom(name="object_geom", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                             size=list(obj.semi_axes))
    geom.mass = obj.mass
    geom.friction = [mu, c.torsional, 1e-4]
    geom.condim = c.condim
    geom.solref = list(c.solref)
    geom.solimp = list(c.solimp)
    geom.rgba = [0.85, 0.45, 0.2, 1]
    body.add_site(name="object_marker", pos=[obj.radius * 0.9 if obj.shape == "cylinder" else
                                              obj.semi_axes[0] * 0.9, 0, 0], size=[0.004, 0, 0])

    for f, tip in zip(FINGERS, TIP_LINKS):
        tb = spec.body(tip)
        g = tb.geoms[0]
        g.name = f"{f}_tip_geom"
        g.friction = [mu, c.torsional, 1e-4]
        g.condim = c.condim
        g.solref = list(c.solref)
        g.solimp = list(c.solimp)
        g.rgba = [0.2, 0.3, 0.8, 1]
        tb.add_site(name=f"{f}_tip_site", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                    size=[TIP_RADIUS * 1.05, 0, 0])
        spec.add_sensor(name=f"{f}_touch", type=mujoco.mjtSensor.mjSENS_TOUCH,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{f}_tip_site")
        spec.add_exclude(bodyname1="palm", bodyname2=f"{f}_proximal")
    a = config.actuator
    for name in JOINT_NAMES:
        j = spec.joint(name)
        j.armature = config.armature
        act = spec.add_actuator(name=f"{name}_motor", target=name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-a.effort, a.effort]
    return spec.compile()


class TorqueLoop:
    """Joint-level PID torque tracking with a first-order motor (paper Sec. 2).

    Runs once per physics step; see :class:`ActuatorSpec` for the equations.
    """

    def __init__(self, spec: ActuatorSpec, n: int = 12) -> None:
        self.spec = spec
        self.n = n
        self.reset()

    def reset(self) -> None:
        self.tau_motor = np.zeros(self.n)
        self.integral = np.zeros(self.n)

    def step(self, tau_cmd: np.ndarray, dt: float, qdot: np.ndarray | float = 0.0) -> np.ndarray:
        """Advance the motor by ``dt`` [s] toward ``tau_cmd`` [N·m] at joint velocity
        ``qdot`` [rad/s]; returns the motor torque [N·m]."""
        s = self.spec
        err = tau_cmd - self.tau_motor
        self.integral += err * dt
        u = tau_cmd + s.kp * err + s.ki * self.integral
        loss = s.back_emf * qdot
        dtau = (u - self.tau_motor - loss) / s.time_constant
        if s.kd:
            u = u - s.kd * dtau
            dtau = (u - self.tau_motor - loss) / s.time_constant
        self.tau_motor = np.clip(self.tau_motor + dt * dtau, -s.effort, s.effort)
        # anti-windup: stop integrating while saturated
        sat = np.abs(self.tau_motor) >= s.effort
        self.integral[sat] -= err[sat] * dt
        return self.tau_motor


class Plant:
    """The simulated hand-object system.

    Args:
        config: Plant configuration.
    """

    def __init__(self, config: PlantConfig | None = None) -> None:
        self.config = config or PlantConfig()
        self.substeps = self.config.substeps
        self.model = build_scene(self.config)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qpos_adr = np.array([m.joint(n).qposadr[0] for n in JOINT_NAMES])
        self.dof_adr = np.array([m.joint(n).dofadr[0] for n in JOINT_NAMES])
        self.act_ids = np.array([m.actuator(f"{n}_motor").id for n in JOINT_NAMES])
        self.tip_geoms = np.array([m.geom(f"{f}_tip_geom").id for f in FINGERS])
        self.tip_bodies = np.array([m.body(t).id for t in TIP_LINKS])
        self.object_body = m.body("object").id
        self.object_geom = m.geom("object_geom").id
        obj_jnt = m.joint("object_free")
        self.obj_qpos = obj_jnt.qposadr[0]
        self.obj_dof = obj_jnt.dofadr[0]
        self.touch_adr = np.array([m.sensor(f"{f}_touch").adr[0] for f in FINGERS])
        self.loop = TorqueLoop(self.config.actuator)
        self.rng = np.random.default_rng(self.config.seed)
        self.tick = 0
        self._force6 = np.zeros(6)
        # further disturbances: (body id, force (3,) [N], start [s], end [s])
        self._pushes: list[tuple[int, np.ndarray, float, float]] = []
        self._push_bodies: list[int] = []
        for dist in self.config.disturbances:
            self.push(dist)

    def push(self, dist: Disturbance) -> None:
        """Add an external force on ``dist.body`` (times are simulation times [s]), on top
        of :attr:`PlantConfig.disturbances` (e.g. pulling a fingertip off the object from
        a test, at a time and in a direction known only while running)."""
        if not isinstance(dist, Disturbance):
            raise TypeError(f"expected a Disturbance, got {type(dist).__name__}")
        m = self.model
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, dist.body)
        if bid < 0:
            names = sorted(m.body(i).name for i in range(1, m.nbody))
            raise ConfigError(f"Disturbance.body: unknown body {dist.body!r}; valid: {names}")
        self._pushes.append((bid, np.array(dist.force, dtype=float), dist.start, dist.start + dist.duration))
        self._push_bodies = sorted({b for b, *_ in self._pushes} - {self.object_body})

    def reset(self, q0: np.ndarray) -> Observation:
        """Put the hand at joint angles ``q0`` (hand order) [rad], the object at rest on the
        table, zero the torque loop; returns the first observation."""
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (12,) or not np.isfinite(q0).all():
            raise ValueError(f"q0 must be 12 finite joint angles, got shape {q0.shape}")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qpos_adr] = q0
        obj = self.config.object
        self.data.qpos[self.obj_qpos : self.obj_qpos + 7] = [obj.xy[0], obj.xy[1], obj.half_height,
                                                            1, 0, 0, 0]
        mujoco.mj_forward(self.model, self.data)
        self.loop.reset()
        self.rng = np.random.default_rng(self.config.seed)
        self.tick = 0
        return self.observe()

    def step(self, command: TorqueCommand) -> Observation:
        """Apply ``command`` for one control period and return the next observation."""
        tau = np.asarray(command.tau, dtype=float)
        if tau.shape != (12,) or not np.isfinite(tau).all():
            raise ValueError("torque command must be 12 finite values [N·m]")
        m, d = self.model, self.data
        dt = self.config.physics_dt
        dist = self.config.disturbance
        for _ in range(self.substeps):
            active = dist.start <= d.time < dist.start + dist.duration
            d.xfrc_applied[self.object_body, :3] = dist.force if active else 0.0
            if self._pushes:
                d.xfrc_applied[self._push_bodies, :3] = 0.0
                for bid, force, t0, t1 in self._pushes:
                    if t0 <= d.time < t1:
                        d.xfrc_applied[bid, :3] += force
            applied = self.loop.step(tau, dt, d.qvel[self.dof_adr])
            d.ctrl[self.act_ids] = applied
            mujoco.mj_step(m, d)
        self.tick += 1
        return self.observe()

    def tactile(self) -> Tactile:
        """Fingertip tactile readings from the contacts of each fingertip geom."""
        m, d = self.model, self.data
        force = np.zeros(4)
        direction = np.zeros((4, 3))
        f6 = self._force6
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = con.geom1, con.geom2
            for k in range(4):
                tg = self.tip_geoms[k]
                if g1 == tg or g2 == tg:
                    mujoco.mj_contactForce(m, d, i, f6)
                    fn = f6[0]
                    if fn <= 0:
                        continue
                    nrm = con.frame[:3]  # from geom1 towards geom2
                    u = nrm if g1 == tg else -nrm  # from the tip towards the other body
                    force[k] += fn
                    direction[k] += fn * u
        location = np.zeros((4, 3))
        in_contact = force > 0
        for k in np.flatnonzero(in_contact):
            u = direction[k] / np.linalg.norm(direction[k])
            R = d.xmat[self.tip_bodies[k]].reshape(3, 3)
            location[k] = R.T @ u
        return Tactile(in_contact, force, location)

    def observe(self) -> Observation:
        """The observation of the current state (no object geometry in it)."""
        d = self.data
        tau = self.loop.tau_motor.copy()
        if self.config.torque_noise:
            tau += self.rng.normal(0.0, self.config.torque_noise, 12)
        qv = d.qvel[self.obj_dof : self.obj_dof + 6]
        # MuJoCo's free joint: linear velocity in world frame, angular in the body frame.
        quat = d.qpos[self.obj_qpos + 3 : self.obj_qpos + 7].copy()
        R = d.xmat[self.object_body].reshape(3, 3)
        return Observation(
            tick=self.tick,
            t=float(d.time),
            q=d.qpos[self.qpos_adr].copy(),
            qdot=d.qvel[self.dof_adr].copy(),
            tau=tau,
            tactile=self.tactile(),
            object_pos=d.qpos[self.obj_qpos : self.obj_qpos + 3].copy(),
            object_quat=quat,
            object_linvel=qv[:3].copy(),
            object_angvel=R @ qv[3:],
        )

    def touch_sensors(self) -> np.ndarray:
        """MuJoCo touch-sensor readings of the fingertip sites [N] (for cross-checks)."""
        return self.data.sensordata[self.touch_adr].copy()
