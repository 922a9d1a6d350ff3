"""Typed controller configuration with the paper's defaults (Sec. 6.2).

Every field is documented with its unit and declares its valid range (or valid names)
in its dataclass metadata (:func:`spec_field`); :func:`check_fields` validates a
dataclass against them on construction, so a direct ``GaitConfig(sigma=-1)`` fails like
a TOML file does. :func:`load_config` reads a TOML file or dict; an unknown key, a wrong
type, a non-finite or out-of-range value raises :class:`ConfigError` naming the field
and the valid range / valid names. Nothing is silently defaulted. The plant and
experiment specs (:mod:`stack.plant`, :mod:`stack.experiment`) use the same checks.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path


class ConfigError(ValueError):
    """Invalid configuration: the message names the field and what is allowed."""


@dataclass(frozen=True)
class Range:
    """A numeric interval; ``str`` gives it in interval notation, e.g. ``(0, inf)``."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_closed: bool = False
    hi_closed: bool = False

    def __contains__(self, x: float) -> bool:
        lo_ok = x >= self.lo if self.lo_closed else x > self.lo
        hi_ok = x <= self.hi if self.hi_closed else x < self.hi
        return lo_ok and hi_ok

    def __str__(self) -> str:
        return (f"{'[' if self.lo_closed else '('}{self.lo:g}, {self.hi:g}"
                f"{']' if self.hi_closed else ')'}")


#: Common ranges.
POSITIVE = Range(0.0)
NON_NEGATIVE = Range(0.0, lo_closed=True)
NEGATIVE = Range(hi=0.0)
FINITE = Range()
UNIT_OPEN = Range(0.0, 1.0)
COUNT = Range(1, lo_closed=True)  # integers ≥ 1
INDEX = Range(0, lo_closed=True)  # integers ≥ 0


def spec_field(default=dataclasses.MISSING, valid: Range | tuple | None = None, *, length: int | None = None,
               default_factory=dataclasses.MISSING):
    """A dataclass field with its valid range (:class:`Range`, numbers) or valid values
    (a tuple, or a function returning them, for strings/integers) and, for
    variable-length tuples, the required length."""
    meta = {"valid": valid, "length": length}
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _allowed(hint, valid) -> str:
    """Human text of what a field accepts."""
    if callable(valid):
        valid = tuple(valid())
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if isinstance(valid, tuple):
        return f"one of {list(valid)}"
    rng = f" in {valid}" if valid is not None else ""
    if origin is tuple:
        n = "" if args[-1] is Ellipsis else f"{len(args)} "
        return f"a list of {n}finite numbers, each{rng or ' finite'}"
    if hint is bool:
        return "true or false"
    if hint is int:
        return f"an integer{rng}"
    if hint is str:
        return "a string"
    if type(None) in args:
        return f"null or a finite number{rng}"
    return f"a finite number{rng}"


_HINTS: dict[type, dict] = {}


def check_fields(obj) -> None:
    """Validate every field of the dataclass ``obj`` against its type and its
    :func:`spec_field` metadata; raises :class:`ConfigError` naming the field
    (``Class.field``) and what it accepts. Lists given for tuple fields become tuples."""
    cls = type(obj)
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        v = getattr(obj, f.name)
        hint = hints[f.name]
        where = f"{cls.__name__}.{f.name}"
        valid = f.metadata.get("valid")
        if callable(valid):
            valid = tuple(valid())
        if dataclasses.is_dataclass(hint):
            if not isinstance(v, hint):
                raise ConfigError(f"{where}: expected a {hint.__name__}, got {type(v).__name__}")
            continue
        args = typing.get_args(hint)
        if type(None) in args and len(args) == 2:
            if v is None:
                continue
            hint_ = next(a for a in args if a is not type(None))
        else:
            hint_ = hint
        allowed = _allowed(hint, valid)
        origin = typing.get_origin(hint_)
        if origin is tuple and not all(a in (float, int, Ellipsis) for a in typing.get_args(hint_)):
            continue  # a tuple of dataclasses: validated by its owner
        if origin is tuple:
            targs = typing.get_args(hint_)
            n = f.metadata.get("length") or (None if targs[-1] is Ellipsis else len(targs))
            if not isinstance(v, (tuple, list)) or not all(_is_number(x) for x in v):
                raise ConfigError(f"{where}: expected {allowed}, got {v!r}")
            if n is not None and len(v) != n:
                raise ConfigError(f"{where} must have {n} entries ({allowed}), got {len(v)}: {v!r}")
            if not all(math.isfinite(x) and (valid is None or x in valid) for x in v):
                raise ConfigError(f"{where} must be {allowed}, got {v!r}")
            if isinstance(v, list):
                object.__setattr__(obj, f.name, tuple(v))
        elif hint_ is bool:
            if not isinstance(v, bool):
                raise ConfigError(f"{where}: expected {allowed}, got {v!r}")
        elif hint_ is str:
            if not isinstance(v, str):
                raise ConfigError(f"{where}: expected {allowed}, got {v!r}")
            if isinstance(valid, tuple) and v not in valid:
                raise ConfigError(f"{where}: unknown value {v!r}; valid: {list(valid)}")
        elif hint_ is int:
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                raise ConfigError(f"{where}: expected {allowed}, got {v!r}")
            if isinstance(valid, tuple) and v not in valid or isinstance(valid, Range) and v not in valid:
                raise ConfigError(f"{where} must be {allowed}, got {v!r}")
        elif hint_ is float:
            if not _is_number(v):
                raise ConfigError(f"{where}: expected {allowed}, got {v!r}")
            if not math.isfinite(v) or (valid is not None and v not in valid):
                raise ConfigError(f"{where} must be finite and in {valid or FINITE}, got {v!r}")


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

    w1: float = spec_field(0.99, POSITIVE)
    w2: float = spec_field(0.06, POSITIVE)
    delta_q: float | None = spec_field(None, FINITE)
    delta_q_drop: float = spec_field(0.0004, POSITIVE)
    min_hold_time: float = spec_field(0.3, POSITIVE)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class GaitConfig:
    """Velocity-level gait planner (eq. 8) and velocity-force controller (eq. 9).

    Attributes:
        qdot_min: Joint velocity lower bound (8b) [rad/s].
        qdot_max: Joint velocity upper bound (8b) [rad/s].
        sigma: Per-tick change bound of the planned velocity (8d) [rad/s].
        delta: Termination threshold on Q̇ (Sec. 4.2) [1/s].
        q_thres_fraction: q_thres = fraction·(q_max − q_min) for the c weights of eq. 7
            (Sec. 6.2 prints "q̇_thres = 0.25(q̇_max − q̇_min)", with the velocity bounds;
            q_thres is compared with joint angles in eq. 7's weights, so we read it as a
            fraction of the joint range).
        kv: Velocity gain K_v of eq. 9 (diagonal) [N·m·s/rad].
        kf: Force gain K_f of eq. 9 (diagonal) [1].
        f_des: Desired normal force of the sliding finger in eq. 9 [N].
        min_duration: Q̇ < δ ends a gait only after this long (the σ ramp starts from
            rest, so Q̇ is below δ on the first ticks by construction; > 0, so a gait never
            ends on the tick it starts) [s].
        max_duration: A gait is ended after this long in any case, at the first tick the
            breaking finger touches the surface [s].
        reacquire_after: Ours, not in the paper: a finger off the surface this long [s]
            (the breaking finger, or one that should hold) moves back onto the object:
            toward where its fingertip last touched it, carried along with the object's
            pose as vision sees it, ``reacquire_depth`` deeper along that contact's normal,
            at ``reacquire_speed``, pressing along the normal with eq. (9)'s force term,
            until it touches again (a breaking finger stops following the LP, whose Q̇ is
            then that of an imagined contact). Eq. (9)'s force term alone, along the last
            sensed normal, brings a finger back after the short jumps of Sec. 4.2 (≤ 22 ms
            off the surface in the 40 s cylinder and ellipsoid runs, so this never fires
            there), not after a push that moved the object away by centimetres.
        reacquire_speed: Fingertip speed while re-acquiring [m/s]. Measured on the
            ellipsoid row with mass error and push of ``bench/reproduce.py`` (piqp): 0.02
            and 0.05 m/s both hold it (7.61 rad, 9.7 mrad; 2 and 4 one-tick episodes with
            < 3 contacts; measured before ``TaskConfig.pause_off_track``, which now costs
            that row its time off track: 6.94 rad, no contact loss). Before the funnel below and the gait-start check, 0.05 m/s
            dropped it at 28 s (a gait start that overloaded the holders) and, with the
            check, lost tracking at 39.5 s (a distal link on the object, see
            ``reacquire_funnel``).
        reacquire_depth: How far inside the last contact the re-acquiring fingertip aims [m].
        reacquire_standoff, reacquire_funnel: The re-acquiring fingertip comes back along
            the contact's normal: its target stands ``reacquire_standoff`` outside the last
            contact when the tip is ``reacquire_funnel`` or more off to the side of it, and
            moves linearly to ``reacquire_depth`` inside as the tip gets in front of it [m].
            Measured on the pushed ellipsoid with ``reacquire_speed = 0.05``: aiming
            straight at the contact, finger 0's distal link lay on the object (MuJoCo
            contact; the tactile sensors are in the tips only, so the controller cannot
            see it) and pushed its abduction joint with 0.07 N·m against the 0.05 N·m of
            eq. (9): the tip drifted from 5 to 31 mm off its target in 4 s.
        reacquire_stall, reacquire_progress: A re-acquiring fingertip that has not moved
            ``reacquire_progress`` [m] toward its target (its own displacement along the
            direction to the target) for ``reacquire_stall`` [s] is stuck (ours): it returns
            in joint space to the posture it last touched the surface in, pressed
            ``reacquire_depth`` further in (see ``reacquire_return_gain``). Measured (the
            20 % larger ellipsoid, mass 0.49 kg, MuJoCo's default contact ``solref`` 0.02 s,
            exact, 60 s): finger 2's distal link lay on the object when its gait started at
            36.7 s; the tip left the surface, and the Cartesian re-acquire straightened the
            finger (j3 42° → 0°, a singular posture, q̇_des up to 1 rad/s) and pressed the
            link onto the object for the remaining 23 s (the gait never ended; the hand
            stayed wound for 25.7 s, 6.48 rad in 60 s). With the return: touching again
            after 0.8 s (piqp, proxsuite; 1 return) and 3.0 s (exact; 3 returns),
            9.84–10.54 rad, wound 5.3–8.8 s, held with all three (``bench/reproduce.py``, last row,
            before the gait-end fix of 2026-12-18; since then that row needs no re-acquire:
            10.90 rad, wound 3.5 s); in 90 s runs (mass 0.5 / 0.49 kg × the three solvers) 6 of 6 held, 15.01–16.33 rad
            (before: 4 of 6 stuck for their last 55 s, 2 dropped). Returning to the touching
            posture itself (not pressed in) took 4.8–5.1 s (4 returns, j2 blocked 2° short
            by the link), 9.46–9.68 rad; a return gain of 2 /s (0.2 N·m/rad with eq. (9)'s
            K_v) could not push the link off (still stuck). Progress is the tip's own
            motion, not its distance to the target: after a push the target recedes with the
            object, and "1 mm closer" fired a return in 26 of the 54 cells of the push map,
            stretching their re-acquires from 0.5 to 1 s (outcomes unchanged); at
            ``reacquire_speed`` a tip that follows moves 1 mm in 50 ms.
        reacquire_return_gain, reacquire_return_time: The stuck finger's joint-space
            return: q̇_des = gain · (q_touch + Δq_in − q) [1/s], clipped into (8b), with
            Δq_in = J_dls(−reacquire_depth·n) (damped least squares Jᵀ(JJᵀ + 1e-6 I)⁻¹:
            first order, the present Jacobian and the last
            contact's normal n: the touching posture pressed in), tracked by
            eq. (9)'s velocity term without its force term (it would press the tip, and the
            link lying on the object, along the old normal), for at most
            ``reacquire_return_time`` [s] or until the posture is reached (every joint
            within 0.02 rad); then the Cartesian re-acquire starts again from there.
        start_torque_fraction: Ours, not in the paper: a gait starts only if, on its first
            tick, the force QP (eq. 12) without the breaking finger gives every holding
            joint |τ| ≤ this fraction of its effort limit (URDF, 2 N·m); otherwise, or if
            that QP is not solved, the gait is not started (fault bit ``gait_deferred``;
            the tick's force QP is solved again with four holders, and only that solve
            counts toward ``FaultConfig.qp_fail_hold_ticks``) and that finger may not
            start one for ``start_retry_after`` (another may, the next tick). Measured on
            the ellipsoid with mass error and push (``reacquire_speed = 0.05``, piqp):
            18 gaits started at 0.43–0.72 N·m and held; two started at 1.40 and 1.42 N·m
            (holder forces 15–16 N, four times the grasp's), saturated at 2 N·m within
            70 ms, and the second one dropped the object (yaw error 0.11 rad in 0.2 s).
            Hence 0.6 (1.2 N·m), not 0.5: the 0.7 kg ellipsoid 20 % smaller needs 1.1–1.2
            N·m on its fourth finger's start. With 0.5 that start was taken back every
            time and the next-best finger gaited instead, four times in a row; the hand
            wound up and, with friction 1.2, dropped the object at 18 s (piqp and exact).
            With 0.6 it starts at 1.12 N·m and holds (7.61 rad, no start taken back).
        start_retry_after: How long a finger whose gait was not started may not start
            one [s].
        start_check_forces: Which holders' forces the start check of
            ``start_torque_fraction`` judges. ``"first_tick"``: the force QP of the start
            tick (eq. 12) as the controller applies it. ``"converged"`` (default, ours):
            that QP and also the forces it converges to over the next ticks with the same
            contacts and wrench, i.e. eq. 12 without its ``α2‖f − f_prev‖²`` term (whose
            fixed point it is), solved on the start tick by a second solver object of the
            same backend (the controller's own stays on its warm-start sequence); either
            one over the limit takes the start back. The α2 term moves the
            holders' squeeze only part of the way per tick, so the start tick's forces
            understate what the three holders will need: measured on the ellipsoid with
            mass error 25 % and a 4 N downward push at 17 s (piqp), finger 1's start at
            34.93 s needed 1.15 N·m on its start tick (passed the 1.2 N·m limit) and 1.40
            N·m converged; the holders went to 19 N within 20 ms and to the 2 N·m limit
            within 70 ms. The run's other starts up to then: 0.2–1.0 N·m on their start
            tick, at most 0.13 N·m more converged. With ``"converged"`` that start is
            taken back (7.10 rad in 40 s instead of 6.97, no excursion); of the 72 push-map
            cells 69 are the same to the last digit and 3 ablation cells better, and the
            reproduction and corners (piqp, exact) are the same to the last digit
            (``bench/results/FINDINGS.md``; ``bench/configs/first_tick_start_check.toml``
            restores the old rule).
        abort_retry_after: Ours, not in the paper: how long a finger whose gait was
            aborted (off track, a holder lost, a persistent LP failure) may not start one
            [s]; another finger may. Longer than ``track_dwell`` so that the start after
            an off-track abort is not the same one again. Measured (ellipsoid, mass error
            25 %, 4 N downward push at 17 s, piqp): without it finger 1's gait started at
            35 s with its holders (two opposite each other) at 1.15 N·m (passes
            ``start_torque_fraction``), they squeezed 19-23 N into the effort limit within
            80 ms, the object yawed 24 mrad and the gait was aborted off track; the same
            start was made and aborted 8 more times, 0.57 s apart, to the end of the run
            (6.24 rad in 40 s, wound 5.6 s). With 1 s finger 2 gaited next, then finger 1
            started from a different posture and held (6.97 rad, wound 2.0 s, 2 aborts);
            2 s: 6.69 rad, 4 s: 6.49 rad (the hand waits wound longer); 0: as without.
        track_position_error, track_orientation_error, track_velocity_error: Ours, not
            in the paper: gaits run only while the object tracks its trajectory. While
            vision puts it more than ``track_position_error`` [m] or
            ``track_orientation_error`` [rad] off the desired pose (twice the paper's 5 mm;
            2.5× its 0.02 rad) or its velocity more than ``track_velocity_error`` [m/s] off
            the desired one (twice the largest seen in the nominal 40 s runs, 26 mm/s: it
            catches a push within ~20 ms, before the position does), no gait starts and a
            running one is aborted (the breaking finger presses back): the hand rides out
            the push with four fingers (fault bit ``off_track``). Gaits start again once
            the object has been back on track for ``track_dwell`` [s] (after a push it
            swings back past its target: the eq. 11 loop with the paper's gains has a
            damping ratio of 0.47, and the integral wound up in the push). Nominal runs
            never leave the track; with a mass error the object is off while the integral
            term lifts it (≈ 1 s). See ``TaskConfig.pause_off_track`` for why the desired
            motion pauses meanwhile, and ``bench/results/disturbance.md`` for the measured
            effect (push size × time × object). Measured (mass error 25 %, 2 N push for
            0.5 s at 2.5 s, piqp): without the gate gaits started at 23 and 33 mm off, and
            a holder whose normal force had dropped to 1 N slipped off.
        track_dwell: How long the object must be back on track before a gait may start [s].
        clearance_weight, clearance_on: Ours, not in the paper: the gait LP's objective
            also turns the breaking finger's distal link away from the surface while it
            leans into it (:func:`stack.planner.clearance_coefficients`: while
            ``h = d·n < clearance_on`` [1], ``d`` the link's axis from the fingertip toward
            the distal joint, ``n`` the sensed normal (the last one while the tip is off
            the surface); weight [1] (it scales the gradient of ``h``, [1/rad]), against eq. 7's ``c`` whose norm
            is ≈ 0.012 1/rad in gaits; 0: the paper's objective). The tactile sensors are
            in the fingertips only, so a distal link lying on the object is a contact the
            controller cannot see. Measured (20 % larger ellipsoid, 90 s, piqp): without
            the term a distal link lay on the object in 5 % of the ticks, with up to 1.8 N
            (normal 1.6 N; at ``h`` between −0.33 and −0.37), each time for ≈ 0.1–0.9 s
            while that finger held just before its next gait: its gaits had placed it at
            ``h`` ≈ 0–0.2 and the object turning under it took ``h`` down by another
            ≈ 0.35. Finger 0's pushed the object 5.1 mm off at 40.2 s. With the default
            term a link touched it on 28 ticks of the 90 s (0.06 %, normal force ≤ 0.6 N,
            at the start of one gait) and the run stayed within 2.2 mm with every solver.
            Tried on the way (the term using the normal only while the tip touched):
            weight 0.05 or 0.1 with ``clearance_on`` 0, 2.2–2.3 mm; 0.05 with 0.3, 2.1 mm
            and no link contact; 0.2 with 0.3 overrode the quality (6.3 mm).
            The default ellipsoid leans in a little (``h`` ≥ −0.09; the term acts on 5 %
            of its LP ticks in 20 s), the default cylinder not at all. While it acts, the
            gait ends on the LP's own objective (``termination``), and ``qdot_rate`` stays
            eq. 7's Q̇. The threshold 0 leaves the margin that turning takes: placed at
            ``h`` ≥ 0, a finger reaches its next gait before its link comes down to −0.35.
        termination: Which Q̇ is compared with δ: ``"achievable"`` (ours): the
            best Q̇ over (8b)+(8c) without the rate bound (8d), i.e. the quality can no
            longer be improved along the surface (a stationary point of Q, cf. the
            gradient-projection reading of Sec. 4.3); ``"planned"`` (default, the paper): the LP optimum
            cᵀq̇_des with (8d), which with σ-limited velocity can fall below δ while the
            finger is still far from a better place. While the clearance term acts, ``c``
            here is the LP's objective with the term.
    """

    qdot_min: float = spec_field(-1.0, NEGATIVE)
    qdot_max: float = spec_field(1.0, POSITIVE)
    sigma: float = spec_field(0.002, POSITIVE)
    delta: float = spec_field(1e-5, POSITIVE)
    q_thres_fraction: float = spec_field(0.25, Range(0.0, 0.5))
    kv: tuple[float, float, float] = spec_field((0.1, 0.1, 0.1), POSITIVE)
    kf: tuple[float, float, float] = spec_field((1.0, 1.0, 1.0), POSITIVE)
    f_des: float = spec_field(0.3, POSITIVE)
    min_duration: float = spec_field(0.2, POSITIVE)
    max_duration: float = spec_field(3.0, POSITIVE)
    reacquire_after: float = spec_field(0.1, POSITIVE)
    reacquire_speed: float = spec_field(0.02, POSITIVE)
    reacquire_depth: float = spec_field(0.005, POSITIVE)
    reacquire_standoff: float = spec_field(0.01, NON_NEGATIVE)
    reacquire_funnel: float = spec_field(0.01, POSITIVE)
    reacquire_stall: float = spec_field(0.5, POSITIVE)
    reacquire_progress: float = spec_field(0.001, POSITIVE)
    reacquire_return_gain: float = spec_field(10.0, POSITIVE)
    reacquire_return_time: float = spec_field(1.0, POSITIVE)
    start_torque_fraction: float = spec_field(0.6, Range(0.0, 1.0, hi_closed=True))
    start_retry_after: float = spec_field(0.2, NON_NEGATIVE)
    start_check_forces: str = spec_field("converged", ("first_tick", "converged"))
    abort_retry_after: float = spec_field(1.0, NON_NEGATIVE)
    track_position_error: float = spec_field(0.01, POSITIVE)
    track_orientation_error: float = spec_field(0.05, POSITIVE)
    track_velocity_error: float = spec_field(0.05, POSITIVE)
    track_dwell: float = spec_field(0.5, NON_NEGATIVE)
    clearance_weight: float = spec_field(0.1, NON_NEGATIVE)
    clearance_on: float = spec_field(0.0, Range(-1.0, 1.0, lo_closed=True, hi_closed=True))
    termination: str = spec_field("planned", ("achievable", "planned"))

    def __post_init__(self) -> None:
        check_fields(self)
        if self.min_duration > self.max_duration:
            raise ConfigError(f"GaitConfig: need min_duration <= max_duration [s], got "
                              f"{self.min_duration} > {self.max_duration}")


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
        sliding_feedforward: Ours, not in the paper, on by default: during a gait the
            holders' force target is W_des minus the sliding finger's estimated wrench on
            the object. The paper zeroes that finger's grasp-map columns (eq. 12) and
            leaves its push to the impedance error: with the paper's K = 50 N/m a sliding
            push of 0.15 N and its friction drag (μ f_n ≈ 0.1-0.2 N) keep the object
            2-4 mm off during every gait. Its force is the measured normal push −f_n n_b
            (1-D tactile reading along its measured normal) and, with
            ``sliding_feedforward_model = "full"``, the friction it drags the object with,
            ``mu`` f_n along the contact's velocity relative to the object (joint sensors
            and vision), and the moment of both about the object's position; each low-pass
            filtered with time constant ``sliding_feedforward_time`` [s] and reset at the
            gait's start (the finger hops: tactile p50 0.1, p99 0.8 N). Measured
            (2026-12-18, 40 s; the same code without it: ``bench/configs/no_feedforward.toml``,
            ``bench/results/*_no_feedforward.md``): the reproduction holds 63 of 63 either
            way; the cylinder 1.7 mm / 3.7 mrad and the ellipsoid 1.9 mm / 5.3 mrad with
            every solver (without: 3.7 / 4.8 and 4.0 / 5.3), every 40 s row 1.6-3.9 mm
            (2.5-5.0), the stress row 2.0-2.1 mm (5.1-5.6); the corners 48 of 48 within
            5 mm and 0.02 rad, 1.6-3.7 mm (44 of 48, 2.4-5.9 mm). The large ellipsoid's
            90 s run peaks at 5.1 mm (piqp, exact; proxsuite 3.7; without: 4.6-4.7) for
            0.1 s in a gait whose finger left the surface at its start. ``"push"``, the
            normal push only (the option before 2026-12-18, off then), dropped the 0.7 kg
            ellipsoid 20 % smaller at friction 0.7 in the corners.
        sliding_feedforward_model: ``"full"`` (push, drag and their moment) or
            ``"push"`` (the normal push only).
        sliding_feedforward_time: Time constant of that filter [s].
    """

    alpha1: float = spec_field(0.01, POSITIVE)
    alpha2: float = spec_field(0.01, NON_NEGATIVE)
    alpha3: float = spec_field(1000.0, POSITIVE)
    mu: float = spec_field(0.7, POSITIVE)
    f_min: float = spec_field(1.0, NON_NEGATIVE)
    contact_threshold: float = spec_field(0.05, POSITIVE)
    sliding_feedforward: bool = spec_field(True)
    sliding_feedforward_model: str = spec_field("full", ("push", "full"))
    sliding_feedforward_time: float = spec_field(0.05, POSITIVE)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class ImpedanceConfig:
    """Impedance with integral term (eq. 11), diagonal over [x, y, z, rx, ry, rz].

    Defaults: K, B, I from Sec. 6.2 (K^d is printed with five entries, 50·diag(1, 1, 1,
    0.2, 0.05); the missing one, ry, is read as 0.2 by symmetry with rx, as B^d and I^d
    have it); ``integral_limit`` is ours (the paper's eq. 11 has no bound: ``None`` in
    :class:`stack.forces.ImpedanceController`). The clamp caps the integral's force at I ×
    limit = 2.5 N per axis and its torque at 0.5 / 0.125 N·m (rx, ry / rz); a steady
    load beyond that leaves a steady error.

    Attributes:
        K: Stiffness [N/m, N·m/rad].
        B: Damping [N·s/m, N·m·s/rad].
        I: Integral gain [N/(m·s), N·m/(rad·s)].
        integral_limit: Anti-windup bound on ∫e per axis [m·s, rad·s] (ours).
        mass_estimate: The controller's belief of the object mass [kg] (used for the
            gravity feed-forward of eq. 12b and the feed-forward m̂·a_des of the desired
            acceleration, ``stack.forces.ImpedanceController.desired_wrench``).
    """

    K: tuple[float, ...] = spec_field((50.0, 50.0, 50.0, 10.0, 10.0, 2.5), NON_NEGATIVE, length=6)
    B: tuple[float, ...] = spec_field((5.0, 5.0, 5.0, 0.1, 0.1, 0.025), NON_NEGATIVE, length=6)
    I: tuple[float, ...] = spec_field((50.0, 50.0, 50.0, 1.0, 1.0, 0.25), NON_NEGATIVE, length=6)
    integral_limit: tuple[float, ...] = spec_field((0.05, 0.05, 0.05, 0.5, 0.5, 0.5), POSITIVE, length=6)
    mass_estimate: float = spec_field(0.5, POSITIVE)

    def __post_init__(self) -> None:
        check_fields(self)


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
        pause_off_track: Ours: while the object is off track (``GaitConfig.track_*``) the
            desired motion stands still (the trajectory's clock pauses; velocities and
            acceleration zero) and goes on from there once it is back. Without it the
            rotation goes on while gaits are held off, the four fingers wind round with
            the object, Q falls (from 0.0017 to −0.0078 in 2.7 s, ellipsoid, 2 N at 17 s)
            and the first gait after the push lost the object. Push map
            (``bench/results/disturbance.md``, 18 pushes of 2-4 N, mass error 25 %), before
            ``pause_wound`` existed: gate and pause held all 18, the gate without the pause
            11 (the ellipsoid 2 of 9), no gate 15; with ``pause_wound`` all three held all
            18 (fingertip contact solref 0.004). With the compliant contact (0.01, since
            2026-12-18): gate and pause 18 of 18 without a contact loss, without this pause
            18 (6.9-7.6 rad; two cells out of bounds again later, in gaits), without the
            gate 15 (16 with the gait-start check at half the effort limit, before
            2026-12-18). The pause costs the rotation the time off track (6.7-6.9 rad in 40 s
            instead of 7.6 with a push).
        pause_wound: Ours: with gaits on, while the hand's manipulability Q_h (eq. 1,
            dimensionless, whatever the object's size) is below this, the desired motion
            stands still (as for ``pause_off_track``) and gaits start whatever Q (eq. 3)
            until they have raised Q_h above ``pause_wound + pause_wound_hysteresis``
            (fault bit ``wound``). ``None``: never. Why: each gait must re-place its finger
            by as much as the object turned since that finger's last gait; where the gaits
            cannot keep up, the holders wind round with the object and Q_h falls until the
            grasp fails. Measured (90 s runs, default otherwise, stiff fingertip contact
            solref 0.004): without it the default ellipsoid drops at 56 s and the ellipsoid
            20 % larger at 20 s (Q_h −0.2 just before), while the 20 % smaller one settles
            at Q_h ≈ −0.13; with −0.16 all three hold (17.19, 15.20 and 17.60 rad). Raising
            ``QualityConfig.w2`` instead (0.12) held the large one only until 62 s and
            dropped the small one at 20 s: Q_o scales with the object's size², Q_h does not.
            With the compliant default contact (0.01) the default ellipsoid no longer
            reaches the floor in 90 s (17.61 rad); the large one waits 2.9-9.9 s of
            its 90 (15.63-17.02 rad with the three solvers, ``bench/results/reproduction.md``;
            without ``ForceConfig.sliding_feedforward`` 5.9-6.8 s, 16.25-16.43 rad).
        pause_wound_hysteresis: How far above ``pause_wound`` Q_h must rise before the
            motion goes on [1].
    """

    lift: float = spec_field(0.011, NON_NEGATIVE)
    lift_time: float = spec_field(1.0, POSITIVE)
    omega: float = spec_field(0.2, FINITE)
    rotate_delay: float = spec_field(1.5, POSITIVE)
    gaits: bool = spec_field(True)
    resume_delay: float = spec_field(0.5, POSITIVE)
    pause_off_track: bool = spec_field(True)
    pause_wound: float | None = spec_field(-0.16, Range(hi=0.0))
    pause_wound_hysteresis: float = spec_field(0.02, POSITIVE)

    def __post_init__(self) -> None:
        check_fields(self)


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

    stiffness: float = spec_field(30.0, POSITIVE)
    damping: float = spec_field(0.5, POSITIVE)
    grasp_force: float = spec_field(0.5, POSITIVE)
    settle_time: float = spec_field(0.2, POSITIVE)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class FaultConfig:
    """Escalation of persistent solver failures (issue #8; ours, not in the paper). See
    the "Faults" part of :mod:`stack.controller`'s doc.

    Attributes:
        lp_fail_abort_ticks: After this many consecutive ticks without a solved gait LP
            (eq. 8) the gait is aborted and the breaking finger presses back [ticks] (not on
            the gait's first tick: at the earliest on the next).
        qp_fail_hold_ticks: After this many consecutive ticks without a solved force QP
            (eq. 12) the controller enters FALLBACK HOLD (gait aborted; the forces of eq. 12
            without its friction pyramids, in closed form, see :mod:`stack.controller`)
            until a QP is solved again [ticks].
    """

    lp_fail_abort_ticks: int = spec_field(10, COUNT)
    qp_fail_hold_ticks: int = spec_field(10, COUNT)

    def __post_init__(self) -> None:
        check_fields(self)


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
        quality, gait, force, impedance, task, approach, fault: The sections above
            (TOML tables of the same names).
    """

    solver: str = spec_field("piqp", lambda: solver_names())
    control_dt: float = spec_field(0.002, POSITIVE)
    tip_radius: float = spec_field(0.010, POSITIVE)
    quality: QualityConfig = field(default_factory=QualityConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    force: ForceConfig = field(default_factory=ForceConfig)
    impedance: ImpedanceConfig = field(default_factory=ImpedanceConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    fault: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        valid = solver_names()
        if not isinstance(self.solver, str) or self.solver not in valid:
            raise ConfigError(f"ControllerConfig.solver: unknown solver {self.solver!r}; valid: {valid}")
        check_fields(self)


def solver_names() -> list[str]:
    """Backends that solve both the LP and the QP (valid ``ControllerConfig.solver``)."""
    from .solvers import LP_BACKENDS, QP_BACKENDS  # local: avoid import cycle

    return sorted(set(LP_BACKENDS) & set(QP_BACKENDS))


def _build(cls, data: dict, path: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields), key=repr)
    if unknown:
        raise ConfigError(f"{path or 'config'}: unknown key(s) {unknown}; valid: {sorted(fields)}")
    kwargs = {}
    for key, value in data.items():
        where = f"{path}.{key}" if path else key
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            kwargs[key] = _build(hint, value, where)
            continue
        allowed = _allowed(hint, fields[key].metadata.get("valid"))
        args_ = typing.get_args(hint)
        if type(None) in args_ and len(args_) == 2:
            if value is None:
                kwargs[key] = None
                continue
            hint = next(a for a in args_ if a is not type(None))
        origin = typing.get_origin(hint)
        if origin is tuple:
            if not isinstance(value, (list, tuple)) or not all(_is_number(v) for v in value):
                raise ConfigError(f"{where}: expected {allowed}, got {value!r}")
            args = typing.get_args(hint)
            if args and args[-1] is not Ellipsis and len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} numbers, got {len(value)}")
            kwargs[key] = tuple(_float(v, where, allowed) for v in value)
        elif hint is bool:
            if not isinstance(value, bool):
                raise ConfigError(f"{where}: expected {allowed}, got {value!r}")
            kwargs[key] = value
        elif hint is float:
            if not _is_number(value):
                raise ConfigError(f"{where}: expected {allowed}, got {value!r}")
            kwargs[key] = _float(value, where, allowed)
        elif hint is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where}: expected {allowed}, got {value!r}")
            kwargs[key] = value
        elif hint is str:
            if not isinstance(value, str):
                raise ConfigError(f"{where}: expected {allowed}, got {value!r}")
            kwargs[key] = value
        else:  # pragma: no cover - all fields are covered above
            raise ConfigError(f"{where}: unsupported field type {hint}")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{path + ': ' if path else ''}{exc}") from None


def spec_from_table(cls, data: dict, path: str):
    """Build the spec dataclass ``cls`` (e.g. :class:`stack.plant.ContactSpec`) from a TOML
    table, with the same checks and messages as :func:`config_from_dict` (``path`` names
    the table in them); keys not given keep their defaults."""
    return _build(cls, data, path)


def _float(value, where: str, allowed: str) -> float:
    try:
        return float(value)
    except OverflowError:  # an integer literal beyond the float range (TOML allows any size)
        text = str(value) if value.bit_length() < 200 else f"an integer of {len(str(abs(value)))} digits"
        raise ConfigError(f"{where}: {text} is beyond the float range; expected {allowed}") from None


def config_from_dict(data: dict, base: ControllerConfig | None = None) -> ControllerConfig:
    """Build a :class:`ControllerConfig` from nested dicts, overriding ``base`` (or the
    defaults) only where keys are given."""
    if not isinstance(data, dict):
        raise ConfigError(f"config: expected a table, got {type(data).__name__}")
    merged = dataclasses.asdict(base) if base is not None else {}

    def merge(dst: dict, src: dict) -> dict:
        for k, v in src.items():
            if isinstance(v, dict) and isinstance(dst.get(k), dict):
                merge(dst[k], v)
            else:
                dst[k] = v
        return dst

    return _build(ControllerConfig, merge(merged, data), "")


def read_toml(path: str | Path, what: str = "") -> dict:
    """The table of a TOML file; a file that cannot be read or parsed is a
    :class:`ConfigError` naming it (``what``: a prefix, e.g. ``"scenario"``)."""
    name = f"{what} {path}" if what else str(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:  # missing, a directory, not readable
        raise ConfigError(f"{name}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{name}: invalid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays/tables recursively
        raise ConfigError(f"{name}: invalid TOML: nested too deeply") from None


def load_config(path: str | Path) -> ControllerConfig:
    """Read a TOML controller configuration file (see :class:`ControllerConfig`)."""
    return config_from_dict(read_toml(path))
