"""Typed controller configuration with the paper's defaults (Sec. 6.2).

Every field is documented with its unit. :func:`load_config` reads a TOML file or dict;
an unknown key, a wrong type or an out-of-range value raises :class:`ConfigError` naming
the field and what is allowed. Nothing is silently defaulted.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path


class ConfigError(ValueError):
    """Invalid configuration: the message names the field."""


def _positive(obj, *names: str, allow_zero: bool = False) -> None:
    for name in names:
        v = getattr(obj, name)
        values = v if isinstance(v, tuple) else (v,)
        for x in values:
            if not math.isfinite(x) or (x < 0 if allow_zero else x <= 0):
                rng = "≥ 0" if allow_zero else "> 0"
                raise ConfigError(f"{type(obj).__name__}.{name} must be finite and {rng}, got {v!r}")


@dataclass(frozen=True)
class QualityConfig:
    """Grasp quality and gait trigger (Sec. 3).

    Attributes:
        w1: Weight of the object grasp quality Q_o in Q (eq. 3) [1/m²] (paper: 0.99).
        w2: Weight of the hand manipulability Q_h in Q (eq. 3) [1] (paper: 0.01; ours
            0.06: Q_o scales with the object's size², and with the paper's ratio the
            gaits of our hand around a 4 cm cylinder relocate a finger by only ≈ 13°,
            less than the object turns in a gait cycle, so the joints drift to their
            limits; see the reproduction issue's note).
        delta_q: Gait trigger δ_Q: a gait starts when Q < δ_Q with all fingers holding [1].
            ``None`` (default) uses ``Q_ref − delta_q_drop`` instead.
        delta_q_drop: With ``delta_q = None``: δ_Q = Q_ref − delta_q_drop, where Q_ref is
            Q when manipulation starts (ours: Q_o scales with the object's size², so an
            absolute δ_Q holds for one object only; the drop is driven by Q_h and does not
            depend on size) [1].
        min_hold_time: Minimum time all four fingers hold between two gaits [s] (ours:
            lets the contact forces of the re-placed finger settle).
    """

    w1: float = 0.99
    w2: float = 0.06
    delta_q: float | None = None
    delta_q_drop: float = 0.0004
    min_hold_time: float = 0.3

    def __post_init__(self) -> None:
        _positive(self, "w1", "w2", "min_hold_time", "delta_q_drop")
        if self.delta_q is not None and not math.isfinite(self.delta_q):
            raise ConfigError(f"QualityConfig.delta_q must be finite, got {self.delta_q!r}")


@dataclass(frozen=True)
class GaitConfig:
    """Velocity-level gait planner (eq. 8) and velocity-force controller (eq. 9).

    Attributes:
        qdot_min: Joint velocity lower bound (8b) [rad/s].
        qdot_max: Joint velocity upper bound (8b) [rad/s].
        sigma: Per-tick change bound of the planned velocity (8d) [rad/s].
        delta: Termination threshold on Q̇ (Sec. 4.2) [1/s].
        q_thres_fraction: q_thres = fraction·(q_max − q_min) for the c weights of eq. 7.
        kv: Velocity gain K_v of eq. 9 (diagonal) [N·m·s/rad].
        kf: Force gain K_f of eq. 9 (diagonal) [1].
        f_des: Desired normal force of the sliding finger in eq. 9 [N].
        min_duration: Q̇ < δ ends a gait only after this long (the σ ramp starts from
            rest, so Q̇ is below δ on the first ticks by construction) [s].
        max_duration: A gait is ended after this long in any case [s].
        termination: Which Q̇ is compared with δ: ``"achievable"`` (ours): the
            best Q̇ over (8b)+(8c) without the rate bound (8d), i.e. the quality can no
            longer be improved along the surface (a stationary point of Q, cf. the
            gradient-projection reading of Sec. 4.3); ``"planned"`` (default, the paper): the LP optimum
            cᵀq̇_des with (8d), which with σ-limited velocity can fall below δ while the
            finger is still far from a better place.
    """

    qdot_min: float = -1.0
    qdot_max: float = 1.0
    sigma: float = 0.002
    delta: float = 1e-5
    q_thres_fraction: float = 0.25
    kv: tuple[float, float, float] = (0.1, 0.1, 0.1)
    kf: tuple[float, float, float] = (1.0, 1.0, 1.0)
    f_des: float = 0.3
    min_duration: float = 0.2
    max_duration: float = 3.0
    termination: str = "planned"

    def __post_init__(self) -> None:
        if self.termination not in ("achievable", "planned"):
            raise ConfigError(f"GaitConfig.termination must be 'achievable' or 'planned', got {self.termination!r}")
        if not (self.qdot_min < 0 < self.qdot_max):
            raise ConfigError(f"GaitConfig: need qdot_min < 0 < qdot_max, got {self.qdot_min}, {self.qdot_max}")
        _positive(self, "sigma", "delta", "q_thres_fraction", "kv", "kf", "f_des", "max_duration")
        _positive(self, "min_duration", allow_zero=True)
        if self.q_thres_fraction >= 0.5:
            raise ConfigError("GaitConfig.q_thres_fraction must be < 0.5")


@dataclass(frozen=True)
class ForceConfig:
    """Contact-force QP (eq. 12).

    Attributes:
        alpha1: Weight of ‖f‖² (12a) [1/N²].
        alpha2: Weight of ‖f − f_prev‖² (12a) [1/N²].
        alpha3: Weight of the wrench slack ‖Δ‖² (12a).
        mu: Friction coefficient the controller assumes for its pyramids [1] (a
            conservative guess: the true one is unknown to the controller).
        f_min: Minimum normal force of every holding contact [N] (ours; 0 = paper).
        contact_threshold: Tactile normal force above which a finger counts as in
            contact [N].
    """

    alpha1: float = 0.01
    alpha2: float = 0.01
    alpha3: float = 1000.0
    mu: float = 0.7
    f_min: float = 1.0
    contact_threshold: float = 0.05

    def __post_init__(self) -> None:
        _positive(self, "alpha1", "alpha3", "mu", "contact_threshold")
        _positive(self, "alpha2", "f_min", allow_zero=True)


@dataclass(frozen=True)
class ImpedanceConfig:
    """Impedance with integral term (eq. 11), diagonal over [x, y, z, rx, ry, rz].

    Defaults: Sec. 6.2 (K^d printed with five entries; the 5th rotational entry is read
    as 0.2 by symmetry with B^d and I^d).

    Attributes:
        K: Stiffness [N/m, N·m/rad].
        B: Damping [N·s/m, N·m·s/rad].
        I: Integral gain [N/(m·s), N·m/(rad·s)].
        integral_limit: Anti-windup bound on ∫e per axis [m·s, rad·s].
        mass_estimate: The controller's belief of the object mass [kg] (used for the
            gravity feed-forward of eq. 12b).
    """

    K: tuple[float, ...] = (50.0, 50.0, 50.0, 10.0, 10.0, 2.5)
    B: tuple[float, ...] = (5.0, 5.0, 5.0, 0.1, 0.1, 0.025)
    I: tuple[float, ...] = (50.0, 50.0, 50.0, 1.0, 1.0, 0.25)
    integral_limit: tuple[float, ...] = (0.05, 0.05, 0.05, 0.5, 0.5, 0.5)
    mass_estimate: float = 0.5

    def __post_init__(self) -> None:
        for name in ("K", "B", "I", "integral_limit"):
            if len(getattr(self, name)) != 6:
                raise ConfigError(f"ImpedanceConfig.{name} must have 6 entries")
        _positive(self, "K", "B", "I", allow_zero=True)
        _positive(self, "integral_limit", "mass_estimate")


@dataclass(frozen=True)
class TaskConfig:
    """The desired object motion (Sec. 6.3: lift 11 mm, rotate about z at 0.2 rad/s).

    Attributes:
        lift: Lift height [m].
        lift_time: Duration of the (smooth) lift [s].
        omega: Rotation rate about world z [rad/s].
        rotate_delay: Time after grasp at which the rotation starts [s].
        gaits: Whether finger gaiting is enabled (False: the Fig. 5a baseline).
        resume_delay: A controller that joins a running task
            (:meth:`~stack.controller.DualStageController.join`) holds the object where it
            is for this long before it resumes the rotation [s].
    """

    lift: float = 0.011
    lift_time: float = 1.0
    omega: float = 0.2
    rotate_delay: float = 1.5
    gaits: bool = True
    resume_delay: float = 0.5

    def __post_init__(self) -> None:
        _positive(self, "lift_time", "rotate_delay", "resume_delay")
        _positive(self, "lift", allow_zero=True)
        if not math.isfinite(self.omega):
            raise ConfigError("TaskConfig.omega must be finite")


@dataclass(frozen=True)
class ApproachConfig:
    """Grasp acquisition before the paper's controller takes over (ours).

    Each fingertip is pulled toward the object's vertical axis (from vision) at the
    object's height by a Cartesian spring; the object's surface stops it.

    Attributes:
        stiffness: Cartesian spring [N/m].
        damping: Cartesian damping [N·s/m].
        grasp_force: Normal force at which a finger counts as grasping [N].
        settle_time: Time all four must grasp before manipulation starts [s].
    """

    stiffness: float = 30.0
    damping: float = 0.5
    grasp_force: float = 0.5
    settle_time: float = 0.2

    def __post_init__(self) -> None:
        _positive(self, "stiffness", "damping", "grasp_force", "settle_time")


@dataclass(frozen=True)
class ControllerConfig:
    """The whole dual-stage controller configuration.

    Attributes:
        solver: Backend for both the LP and the QP: ``proxsuite``, ``piqp`` or ``exact``.
            Default ``piqp``: bitwise reproducible across processes, so a lockstep run
            over zenoh equals the in-process run; ProxQP 0.8 is not (two processes differ
            by ≈ 1e-11 N from the first force QP on, then diverge chaotically).
        control_dt: Control period [s].
        tip_radius: Fingertip sphere radius [m] (known hand geometry).
    """

    solver: str = "piqp"
    control_dt: float = 0.002
    tip_radius: float = 0.010
    quality: QualityConfig = field(default_factory=QualityConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    force: ForceConfig = field(default_factory=ForceConfig)
    impedance: ImpedanceConfig = field(default_factory=ImpedanceConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)

    def __post_init__(self) -> None:
        _positive(self, "control_dt", "tip_radius")
        from .solvers import LP_BACKENDS, QP_BACKENDS  # local: avoid import cycle

        valid = sorted(set(LP_BACKENDS) & set(QP_BACKENDS))
        if self.solver not in valid:
            raise ConfigError(f"ControllerConfig.solver: unknown solver {self.solver!r}; valid: {valid}")


def _build(cls, data: dict, path: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{path or 'config'}: unknown key(s) {unknown}; valid: {sorted(names)}")
    kwargs = {}
    for key, value in data.items():
        where = f"{path}.{key}" if path else key
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            kwargs[key] = _build(hint, value, where)
            continue
        args_ = typing.get_args(hint)
        if type(None) in args_ and len(args_) == 2:
            if value is None:
                kwargs[key] = None
                continue
            hint = next(a for a in args_ if a is not type(None))
        origin = typing.get_origin(hint)
        if origin is tuple:
            if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            ):
                raise ConfigError(f"{where}: expected a list of numbers, got {value!r}")
            args = typing.get_args(hint)
            if args and args[-1] is not Ellipsis and len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} numbers, got {len(value)}")
            kwargs[key] = tuple(float(v) for v in value)
        elif hint is bool:
            if not isinstance(value, bool):
                raise ConfigError(f"{where}: expected true/false, got {value!r}")
            kwargs[key] = value
        elif hint is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{where}: expected a number, got {value!r}")
            kwargs[key] = float(value)
        elif hint is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where}: expected an integer, got {value!r}")
            kwargs[key] = value
        elif hint is str:
            if not isinstance(value, str):
                raise ConfigError(f"{where}: expected a string, got {value!r}")
            kwargs[key] = value
        else:  # pragma: no cover - all fields are covered above
            raise ConfigError(f"{where}: unsupported field type {hint}")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{path + ': ' if path else ''}{exc}") from None


def config_from_dict(data: dict, base: ControllerConfig | None = None) -> ControllerConfig:
    """Build a :class:`ControllerConfig` from nested dicts, overriding ``base`` (or the
    defaults) only where keys are given."""
    merged = dataclasses.asdict(base) if base is not None else {}

    def merge(dst: dict, src: dict) -> dict:
        for k, v in src.items():
            if isinstance(v, dict) and isinstance(dst.get(k), dict):
                merge(dst[k], v)
            else:
                dst[k] = v
        return dst

    return _build(ControllerConfig, merge(merged, data), "")


def load_config(path: str | Path) -> ControllerConfig:
    """Read a TOML controller configuration file (see :class:`ControllerConfig`)."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    return config_from_dict(data)
