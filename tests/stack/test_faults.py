"""Issue #8, reliability: forced solver, numeric and contact faults in the closed loop.

Each test forces one fault class on the default task (cylinder, piqp; grasp ≈ 0.24 s,
lift 1 s, rotation from ≈ 1.7 s, first gait at ≈ 4.35 s) and checks the fallback
defined in :mod:`stack.controller` ("Faults"): what the controller outputs, what it
counts in ``counters``, and that the object is still held. Numbers measured with these
exact scenarios are in the comments next to the tolerances.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from stack.config import ControllerConfig
from stack.controller import FAULT_BITS, DualStageController, Mode
from stack.experiment import ExperimentSpec, fault_summary, plant_config, start_configuration
from stack.model import TIP_LINKS, HandModel
from stack.plant import Disturbance, Plant
from stack.solvers import make_lp_solver, make_qp_solver
from stack.solvers.problems import BoxQP, LinearProgram

#: Largest position / orientation error while and after a fault that the grasp survives
#: [m, rad] (nominal after settling: 3.3 mm, 5.7 mrad; Sec. 6.3: 5 mm, 0.02 rad).
HELD_POS = 0.005
HELD_ORI = 0.02
#: Largest drop of the object during a survived fault [m].
HELD_DROP = 0.002
#: Slack of time comparisons against the tick grid [s].
EPS = 1e-9


class Loop:
    """Plant + controller in lockstep with a per-tick hook and a log of what matters."""

    def __init__(self, solver: str = "piqp", config: ControllerConfig | None = None) -> None:
        spec = ExperimentSpec()
        self.plant = Plant(plant_config(spec))
        model = HandModel(self.plant.config.urdf, armature=spec.armature)
        self.ctrl = DualStageController(config or ControllerConfig(solver=solver), model)
        self.obs = self.plant.reset(start_configuration(spec, model))
        self.rows: list[tuple] = []
        self.events: list[tuple[float, str]] = []
        self.statuses: set[tuple[str, str]] = set()
        self.taus: list[np.ndarray] = []

    def run(self, until: float, hook=None) -> None:
        """Step until simulated time ``until`` [s]; ``hook(loop, obs)`` may return a
        replacement observation (fault injection) or None."""
        while self.obs.t < until - 1e-9:
            obs = self.obs
            if hook is not None:
                obs = hook(self, obs) or obs
            cmd, d = self.ctrl.step(obs)
            e = d.pose_error
            self.rows.append((self.obs.t, int(d.mode), float(self.obs.object_pos[2]), d.faults,
                              int(d.in_contact.sum()), float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))))
            self.taus.append(cmd.tau.copy())
            if d.gait_event:
                self.events.append((self.obs.t, d.gait_event))
            self.statuses.add((d.lp_status, d.qp_status))
            self.obs = self.plant.step(cmd)

    def log(self) -> dict[str, np.ndarray]:
        cols = ("t", "mode", "z", "faults", "n_contact", "pos_err", "ori_err")
        out = {k: np.array([r[i] for r in self.rows]) for i, k in enumerate(cols)}
        out["tau"] = np.array(self.taus)
        return out

    def window(self, t0: float, t1: float = math.inf) -> dict[str, np.ndarray]:
        lg = self.log()
        w = (lg["t"] >= t0 - EPS) & (lg["t"] < t1 - EPS)
        return {k: v[w] for k, v in lg.items()}

    def assert_output_safe(self) -> None:
        tau = self.log()["tau"]
        assert np.isfinite(tau).all()
        assert (np.abs(tau) <= self.ctrl.model.effort_max).all()


class _Stop(Exception):
    pass


def _stop():
    raise _Stop


def _to_gait(loop: Loop) -> float:
    try:
        loop.run(5.0, lambda lp, obs: _stop() if lp.ctrl.mode == Mode.GAIT else None)
    except _Stop:
        return loop.obs.t
    raise AssertionError("no gait by 5 s")


def _held(loop: Loop, t0: float, z_before: float) -> dict:
    """Figures of the grasp from ``t0`` on; asserts it was held."""
    w = loop.window(t0)
    figs = {"pos": np.nanmax(w["pos_err"]), "ori": np.nanmax(w["ori_err"]), "drop": z_before - w["z"].min()}
    assert figs["pos"] < HELD_POS and figs["ori"] < HELD_ORI and figs["drop"] < HELD_DROP, figs
    assert w["n_contact"][-1] >= 3 and w["mode"][-1] in (Mode.HOLD, Mode.GAIT)
    return figs


def _swap(loop: Loop, t0: float, t1: float, lp=None, qp=None):
    """A hook that replaces the controller's solvers by ``lp(original)`` /
    ``qp(original)`` for ``t0 ≤ t < t1`` and records the counters around it."""
    state: dict = {}

    def hook(lp_, obs):
        c = lp_.ctrl
        if "saved" not in state and obs.t >= t0 - EPS:
            state["saved"] = (c.lp_solver, c.qp_solver)
            state["before"] = dict(c.counters)
            if lp is not None:
                c.lp_solver = lp(c.lp_solver)
            if qp is not None:
                c.qp_solver = qp(c.qp_solver)
        elif "saved" in state and "after" not in state and obs.t >= t1 - EPS:
            c.lp_solver, c.qp_solver = state["saved"]
            state["after"] = dict(c.counters)

    return hook, state


def _delta(state: dict) -> dict:
    b, a = state["before"], state["after"]
    return {k: a[k] - b[k] for k in a if a[k] != b[k]}


class _Proxy:
    """Wraps a real backend and alters each problem before handing it on."""

    name = "proxy"

    def __init__(self, inner, alter) -> None:
        self.inner, self.alter = inner, alter

    def reset(self) -> None:
        self.inner.reset()

    def solve(self, problem):
        return self.inner.solve(self.alter(problem))


def _plane_off_the_box(p: LinearProgram) -> LinearProgram:
    """(8c) moved beyond the box's reach: an infeasible LP the backend must detect."""
    reach = float(np.abs(p.a_eq) @ np.maximum(np.abs(p.lb), np.abs(p.ub)))
    return LinearProgram(p.c, p.a_eq, reach + 1.0, p.lb, p.ub)


def _contradictory(p: BoxQP) -> BoxQP:
    """ub < lb on one pyramid coefficient (BoxQP refuses it at construction)."""
    ub = p.ub.copy()
    ub[0] = -1.0
    object.__setattr__(p, "ub", ub)
    return p


def _nan_in(field: str):
    def alter(p):
        getattr(p, field).flat[0] = np.nan
        return p
    return alter


# ------------------------------------------------------------------ solver faults
def test_infeasible_lp_aborts_the_gait_and_contradictory_qp_holds():
    loop = Loop()
    t_gait = _to_gait(loop)
    z0 = loop.obs.object_pos[2]
    # (a) LP (8) infeasible for 0.1 s during the gait: previous q̇ for 10 ticks, then abort
    hook, lp_state = _swap(loop, t_gait + 0.05, t_gait + 0.15, lp=lambda s: _Proxy(s, _plane_off_the_box))
    loop.run(t_gait + 0.3, hook)
    assert ("infeasible", "solved") in loop.statuses
    cfg = loop.ctrl.config.fault
    assert _delta(lp_state) == {"lp_fail": cfg.lp_fail_abort_ticks, "lp_fail_aborts": 1, "gait_aborts": 1}
    assert [e for _, e in loop.events] == ["start", "abort"]
    assert loop.events[1][0] == pytest.approx(t_gait + 0.05 + (cfg.lp_fail_abort_ticks - 1) * 0.002, abs=1e-9)
    # (b) QP (12) with contradictory bounds for 0.1 s in HOLD: previous forces, then
    # FALLBACK HOLD (closed-form forces) from the 10th failed tick on
    t1 = loop.obs.t + 0.05
    hook, qp_state = _swap(loop, t1, t1 + 0.1, qp=lambda s: _Proxy(s, _contradictory))
    loop.run(t1 + 0.6, hook)
    assert ("", "infeasible") in loop.statuses
    n = 50  # ticks of the window
    w = loop.window(t1, t1 + 0.1)
    d = _delta(qp_state)
    # a gait due in the window before FALLBACK HOLD is taken back (its QP is not solved)
    # on the tick it would start; a QP failure counts once on such a tick too
    deferred = d.pop("gait_deferrals", 0)
    assert deferred == ((w["faults"] & FAULT_BITS["gait_deferred"]) != 0).sum()
    assert d == {"qp_fail": n, "fallback_holds": 1, "fallback_hold_ticks": n - cfg.qp_fail_hold_ticks + 1}
    assert (w["faults"] & FAULT_BITS["qp_fail"]).all()
    assert ((w["faults"] & FAULT_BITS["fallback_hold"]) != 0).sum() == n - cfg.qp_fail_hold_ticks + 1
    assert not loop.ctrl.fallback_hold  # ended by the first solved QP
    loop.assert_output_safe()
    _held(loop, t_gait, z0)  # measured: 2.6 mm, 5.7 mrad, no drop
    assert loop.ctrl.counters["lost_episodes"] == 0


def test_max_iter_of_real_backends_escalates_and_recovers():
    """PIQP with max_iter = 1 for LP and QP from 50 ms into a gait, for 1 s (500 ticks)."""
    loop = Loop("piqp")
    t_gait = _to_gait(loop)
    z0 = loop.obs.object_pos[2]
    t0, n = t_gait + 0.05, 500
    hook, state = _swap(loop, t0, t0 + n * 0.002, lp=lambda s: make_lp_solver("piqp", max_iter=1),
                        qp=lambda s: make_qp_solver("piqp", max_iter=1))
    loop.run(t0 + 1.9, hook)
    assert {("max_iter", "max_iter"), ("", "max_iter")} <= loop.statuses
    d = _delta(state)
    cfg = loop.ctrl.config.fault
    assert d["lp_fail"] == cfg.lp_fail_abort_ticks and d["lp_fail_aborts"] == 1 and d["gait_aborts"] == 1
    assert d["qp_fail"] == n and d["fallback_holds"] == 1
    assert d["fallback_hold_ticks"] == n - cfg.qp_fail_hold_ticks + 1
    # no gait starts while the fallback holds; gaits resume after it
    starts = [t for t, e in loop.events if e == "start"]
    assert not any(t0 < t < t0 + n * 0.002 for t in starts) and any(t > t0 + n * 0.002 for t in starts)
    loop.assert_output_safe()
    figs = _held(loop, t_gait, z0)  # measured: ≤ 2.8 mm, 5.6 mrad (2 s of failures too)
    assert loop.ctrl.counters["lost_episodes"] == 0, figs


def test_a_taken_back_gait_start_counts_one_qp_failure_and_not_its_lp():
    """A gait start taken back (start_torque_fraction 0.05: every start is) on a tick whose
    force QP and gait LP both fail: the tick counts one QP failure (its second solve, with
    four holders), and the LP of the gait that did not start counts nothing. Before, both
    QP solves counted (the FALLBACK HOLD could come a tick early) and the LP's failure
    stayed counted while the diagnostics said "no LP"."""
    cfg = dataclasses.replace(ControllerConfig(solver="piqp"),
                              gait=dataclasses.replace(ControllerConfig().gait, start_torque_fraction=0.05))
    probe = Loop(config=cfg)
    t_first = None
    try:
        probe.run(5.0, lambda lp, obs: _stop() if lp.ctrl.counters["gait_deferrals"] else None)
    except _Stop:
        t_first = probe.rows[-1][0]  # the tick that took its start back
    assert t_first is not None, "no gait start by 5 s"
    loop = Loop(config=cfg)
    seen: list[tuple] = []

    def hook(lp_, obs):
        c = lp_.ctrl
        if obs.t >= t_first - 3 * 0.002 - EPS and not isinstance(c.qp_solver, _Proxy):
            c.qp_solver = _Proxy(c.qp_solver, _contradictory)
            c.lp_solver = _Proxy(c.lp_solver, _plane_off_the_box)
        seen.append((obs.t, dict(c.counters), c._qp_fail_run))

    stopped = False
    try:
        loop.run(t_first + 1.0, lambda lp, obs: _stop() if lp.ctrl.counters["gait_deferrals"] else hook(lp, obs))
    except _Stop:
        stopped = True
    assert stopped, "no gait start taken back with the failing QP"
    # the last row is the tick that took its start back; seen[-1] the counters before it
    t, before, run_before = seen[-1]
    after = loop.ctrl.counters
    faults = int(loop.rows[-1][3])
    assert faults & FAULT_BITS["gait_deferred"] and faults & FAULT_BITS["qp_fail"]
    assert not faults & FAULT_BITS["lp_fail"]
    assert after["gait_deferrals"] == 1 and after["gaits"] == 0
    assert after["qp_fail"] - before["qp_fail"] == 1
    assert loop.ctrl._qp_fail_run == run_before + 1 >= 2  # the QP failed on the ticks before too
    assert after["lp_fail"] == before["lp_fail"] and after["lp_repaired"] == before["lp_repaired"]
    assert loop.ctrl._lp_fail_run == 0


def test_nan_problem_data_is_refused_by_the_backends():
    loop = Loop("piqp")
    t_gait = _to_gait(loop)
    z0 = loop.obs.object_pos[2]
    t0 = t_gait + 0.05
    hook, state = _swap(loop, t0, t0 + 0.04, lp=lambda s: _Proxy(s, _nan_in("c")),
                        qp=lambda s: _Proxy(s, _nan_in("H")))
    loop.run(t0 + 0.5, hook)
    assert ("invalid", "invalid") in loop.statuses
    d = _delta(state)
    assert d["qp_fail"] == 20 and d["lp_fail"] == 10 and d["lp_fail_aborts"] == 1 and d["fallback_holds"] == 1
    loop.assert_output_safe()
    _held(loop, t_gait, z0)


# ----------------------------------------------------------------- numeric faults
def _nan_jacobian(loop: Loop, finger: int, t0: float, t1: float, what: str = "jacobian"):
    """A model fault: finger's tip Jacobian (``what="jacobian"``) or its tip placement
    (``"placement"``: position and rotation) NaN for t0 ≤ t < t1; the gravity torque N(q)
    of every faulty call is kept in ``loop.gravity_seen``."""
    model = loop.ctrl.model
    kin = model.kinematics
    loop.gravity_seen = []

    def broken(q, **kw):
        k = kin(q, **kw)
        loop.gravity_seen.append(k.gravity.copy())
        if what == "jacobian":
            J = k.tip_jacobians.copy()
            J[finger] = np.nan
            return dataclasses.replace(k, tip_jacobians=J)
        p, R = k.tip_positions.copy(), k.tip_rotations.copy()
        p[finger], R[finger] = np.nan, np.nan
        return dataclasses.replace(k, tip_positions=p, tip_rotations=R)

    def hook(lp, obs):
        if t0 - EPS <= obs.t < t1 - EPS:
            model.kinematics = broken
        elif "kinematics" in vars(model):
            del model.kinematics

    return hook


@pytest.mark.parametrize("what", ["jacobian", "placement"])
@pytest.mark.parametrize("which", ["breaking", "holder"])
def test_nan_jacobian_finger_goes_limp(which, what):
    loop = Loop("piqp")
    t_gait = _to_gait(loop)
    z0 = loop.obs.object_pos[2]
    b = loop.ctrl.breaking
    finger = b if which == "breaking" else (b + 2) % 4
    t0 = t_gait + 0.05
    loop.run(t0 + 0.5, _nan_jacobian(loop, finger, t0, t0 + 0.2, what))
    c = loop.ctrl.counters
    assert c["kinematics_faults"] == 100
    assert c["math_faults"] == 0  # the quality and the force QP went on without that finger
    assert c["tactile_faults"] == 0  # a model fault, not a tactile one
    assert c["gait_aborts"] == 1 and loop.events[1] == (pytest.approx(t0, abs=1e-9), "abort")
    w = loop.window(t0, t0 + 0.2)
    assert (w["faults"] & FAULT_BITS["kinematics_fault"]).all()
    assert (w["n_contact"] <= 3).all()  # the limp finger is not used
    sl = slice(3 * finger, 3 * finger + 3)
    loop.assert_output_safe()
    # the limp finger gets its gravity torque N(q) only, on every faulty tick (one
    # kinematics call per tick)
    gravity = np.array(loop.gravity_seen)
    assert gravity.shape == (len(w["tau"]), 12)
    np.testing.assert_allclose(w["tau"][:, sl], gravity[:, sl], rtol=0, atol=1e-12)
    _held(loop, t_gait, z0)  # measured (0.1 s and 1 s): ≤ 2.3 mm, ≤ 5.5 mrad
    # a limp holder during the aborted gait can leave 2 contacts for a moment (measured
    # with armature 5e-4: one LOST episode, re-grasped); every LOST episode must end in a re-grasp
    assert c["lost_episodes"] <= 1 and c["regrasps"] == c["lost_episodes"]


def test_a_zero_tactile_location_keeps_the_last_normal_and_the_grasp():
    """A holder's tactile sensor reports contact at location 0 (no direction) for 0.2 s
    during a gait: its last normal stands, it keeps holding, the fault is flagged."""
    loop = Loop("piqp")
    t_gait = _to_gait(loop)
    z0 = loop.obs.object_pos[2]
    finger = (loop.ctrl.breaking + 2) % 4
    t0 = t_gait + 0.05
    normals = []

    def hook(lp, obs):
        if t0 - EPS <= obs.t < t0 + 0.2 + EPS:  # before each faulty tick and after the last
            normals.append(lp.ctrl.last_normals[finger].copy())
        if t0 - EPS <= obs.t < t0 + 0.2 - EPS:
            loc = np.array(obs.tactile.location, dtype=float)
            loc[finger] = 0.0
            return dataclasses.replace(obs, tactile=dataclasses.replace(obs.tactile, location=loc))
        return None

    loop.run(t0 + 0.5, hook)
    c = loop.ctrl.counters
    w = loop.window(t0, t0 + 0.2)
    flagged = (w["faults"] & FAULT_BITS["tactile_fault"]) != 0
    assert c["tactile_faults"] == int(flagged.sum()) >= 90  # it stays pressed: flagged on (almost) every tick
    assert c["math_faults"] == 0 and c["nonfinite_guards"] == 0
    assert len(normals) == 101
    np.testing.assert_array_equal(normals[-1], normals[0])  # the normal did not move in the 100 faulty ticks
    assert np.isfinite(normals[0]).all()
    loop.assert_output_safe()
    _held(loop, t_gait, z0)


def test_the_gait_end_tick_holds_without_the_sliding_torque():
    """On the tick a gait ends the finger is a holder again: its torque is N(q) + J_bᵀ f*_b
    of that tick's force QP, without eq. (9)'s torque on top."""
    loop = Loop("piqp")
    seen = {}

    def hook(lp, obs):
        if lp.events and lp.events[-1][1] == "end":
            raise _Stop
        seen["b"], seen["obs"] = lp.ctrl.breaking, obs
        return None

    with pytest.raises(_Stop):
        loop.run(10.0, hook)
    b, obs = seen["b"], seen["obs"]
    assert b >= 0
    tau = loop.taus[-1]
    ctrl = loop.ctrl
    kin = ctrl.model.kinematics(obs.q)
    R = kin.tip_rotations[b]
    u = R @ np.asarray(obs.tactile.location[b], dtype=float)
    n = -u / np.linalg.norm(u)
    J = kin.point_jacobian(b, kin.tip_positions[b] - ctrl.config.tip_radius * n)
    sl = slice(3 * b, 3 * b + 3)
    np.testing.assert_allclose(tau[sl], kin.gravity[sl] + J.T @ ctrl.f_prev[sl], rtol=0, atol=1e-9)


def test_nonfinite_observation_gets_the_last_command():
    loop = Loop("piqp")
    loop.run(3.0)
    z0 = loop.obs.object_pos[2]
    held = []

    def hook(lp, obs):
        if 3.0 <= obs.t < 3.02:  # vision dropout: NaN object position, 20 ms
            held.append(lp.taus[-1] if not held else held[-1])
            return dataclasses.replace(obs, object_pos=np.full(3, np.nan))
        if 3.02 <= obs.t < 3.03:  # encoders: one NaN joint angle, 10 ms
            q = obs.q.copy()
            q[4] = np.inf
            return dataclasses.replace(obs, q=q)

    loop.run(3.5, hook)
    c = loop.ctrl.counters
    assert c["nonfinite_obs"] == 15 and c["math_faults"] == 0
    w = loop.window(3.0, 3.03)
    assert (w["faults"] == FAULT_BITS["nonfinite_obs"]).all()
    np.testing.assert_array_equal(w["tau"], np.repeat(held[:1], 15, axis=0))  # the last finite command
    assert np.isfinite(loop.ctrl.impedance.desired_wrench(np.zeros(6), np.zeros(6), 0.0, 0.5, np.zeros(3))).all()
    loop.assert_output_safe()
    _held(loop, 3.0, z0)  # measured: 1.6 mm, 4.8 mrad


def test_nonfinite_first_observation_and_zero_quaternion():
    loop = Loop("exact")
    bad = dataclasses.replace(loop.obs, t=float("nan"))
    cmd, d = loop.ctrl.step(bad)
    np.testing.assert_array_equal(cmd.tau, np.zeros(12))  # no command yet: zero torque
    assert d.faults == FAULT_BITS["nonfinite_obs"] and d.mode == Mode.APPROACH
    assert 0.0 < d.times["cpu"] < 1.0 and 0.0 < d.times["total"] < 1.0  # the held tick is timed too
    loop.run(1.0)
    assert loop.ctrl.mode == Mode.HOLD
    last = loop.taus[-1]
    cmd, d = loop.ctrl.step(dataclasses.replace(loop.obs, object_quat=np.zeros(4)))  # finite, invalid
    assert d.faults == FAULT_BITS["math_fault"] and loop.ctrl.counters["math_faults"] == 1
    assert "zero quaternion" in loop.ctrl.last_fault
    assert d.times["cpu"] > 0.0 and d.to_vector()[45] == d.times["cpu"]  # tick_cpu_s
    np.testing.assert_array_equal(cmd.tau, last)


def test_output_guard_saturates_to_the_effort_limit():
    loop = Loop("exact")
    loop.run(1.0)

    class Huge:
        name = "huge"

        def reset(self):
            pass

        def solve(self, problem):
            from stack.solvers.problems import Solution
            return Solution(x=np.full(problem.n, 1e3), status="solved", solver=self.name)

    loop.ctrl.qp_solver = Huge()
    cmd, d = loop.ctrl.step(loop.obs)
    assert d.faults & FAULT_BITS["torque_clip"] and loop.ctrl.counters["torque_clips"] == 1
    assert np.isfinite(cmd.tau).all() and (np.abs(cmd.tau) <= loop.ctrl.model.effort_max).all()
    assert (np.abs(cmd.tau) == loop.ctrl.model.effort_max).any()


# ------------------------------------------------------------------ contact faults
def _radial(loop: Loop, finger: int) -> np.ndarray:
    """Horizontal unit vector from the object's axis to ``finger``'s tip (world)."""
    d = loop.plant.data.xpos[loop.plant.tip_bodies[finger]] - loop.obs.object_pos
    d[2] = 0.0
    return d / np.linalg.norm(d)


def _pull(loop: Loop, fingers, force: float, duration: float) -> float:
    """Pull ``fingers`` radially off the object from the next tick on (xfrc_applied on
    the fingertip bodies); returns the start time [s]."""
    t0 = loop.obs.t
    for k in fingers:
        loop.plant.push(Disturbance(force=tuple(force * _radial(loop, k)), start=t0, duration=duration,
                                    body=TIP_LINKS[k]))
    return t0


def test_holding_finger_pulled_off_mid_gait_aborts_and_the_object_stays_held():
    loop = Loop("piqp")
    t_gait = _to_gait(loop)
    z0 = loop.obs.object_pos[2]
    loop.run(t_gait + 0.1)
    holder = (loop.ctrl.breaking + 2) % 4
    t0 = _pull(loop, [holder], 3.0, 0.03)  # 3 N for 30 ms
    loop.run(t0 + 1.0)
    c = loop.ctrl.counters
    assert c["gait_aborts"] == 1 and loop.ctrl.gait_log[0]["kind"] == "abort"
    t_abort = loop.events[1][0]
    assert loop.events[1][1] == "abort" and 0 <= t_abort - t0 < 0.01  # measured: 2 ms
    w = loop.window(t0, t0 + 0.2)
    # the pulled holder and the gaiting finger can both be off for a moment (measured with
    # armature 2e-4: 2 ticks with 2 contacts, one LOST episode); it must be re-grasped at once
    assert (w["n_contact"] < 3).sum() <= 5 and w["n_contact"][-1] >= 3
    assert c["regrasps"] == c["lost_episodes"] <= 1
    loop.assert_output_safe()
    _held(loop, t0, z0)  # measured: 2.8 mm, 5.5 mrad, no drop


#: Re-grasp bound after two fingers are pulled off [s] (measured 0.20 s / 0.08 s).
REGRASP_S = 0.5


@pytest.mark.parametrize("pair", [(0, 2), (0, 1)], ids=["opposite", "adjacent"])
def test_two_fingers_pulled_off_lost_then_regrasped(pair):
    """3 N on two fingertips for 30 ms at t = 3 s (rotating, all four holding)."""
    loop = Loop("piqp")
    loop.run(3.0)
    z0 = loop.obs.object_pos[2]
    t0 = _pull(loop, pair, 3.0, 0.03)
    loop.run(t0 + 1.5)
    lg = loop.log()
    w = loop.window(t0)
    lost = np.flatnonzero(w["mode"] == Mode.LOST)
    # LOST on the first tick with fewer than 3 contacts; the pull takes them off within
    # 20 ms (measured 8 ms for both pairs on the default contact, solref 0.01; 12 ms with
    # 0.02, 4 / 2 ms with 0.004: a pressed fingertip pad must unload first)
    few = np.flatnonzero(w["n_contact"] < 3)
    assert lost.size and few.size and lost[0] == few[0]
    assert w["t"][lost[0]] - t0 < 0.02
    t_back = w["t"][lost[-1] + 1]
    assert t_back - t0 < REGRASP_S and w["mode"][lost[-1] + 1] == Mode.HOLD
    # all four touch again after the re-grasp; at the end it holds or gaits (a gaiting
    # finger may be off the surface for a tick: eq. (9)'s "short-range jumps")
    assert (w["n_contact"][lost[-1] + 1:] == 4).any()
    assert w["n_contact"][-1] >= 3 and w["mode"][-1] in (Mode.HOLD, Mode.GAIT)
    c = loop.ctrl.counters
    assert c["lost_episodes"] >= 1 and c["regrasps"] == c["lost_episodes"]
    assert c["lost_ticks"] == lost.size
    series = {"mode": lg["mode"], "faults": lg["faults"]}
    figs = fault_summary(series, loop.ctrl.config.control_dt)
    assert figs["lost_episodes"] == c["lost_episodes"] and figs["regrasps"] == c["regrasps"]
    assert figs["torque_clips"] == c["torque_clips"]
    loop.assert_output_safe()
    if pair == (0, 2):  # the two others pinch it: held
        assert c["lost_episodes"] == 1  # measured: 1 episode, 0.20 s, 0.9 mm drop, 1.4 mm
        assert z0 - w["z"].min() < HELD_DROP and w["pos_err"].max() < HELD_POS
    else:  # it slips until re-grasped: ≈ 7 mm down, 0.15 rad off, then recovered
        assert z0 - w["z"].min() < 0.01 and abs(w["z"][-1] - z0) < HELD_DROP
        assert w["ori_err"].max() < 0.2 and w["ori_err"][-1] < HELD_ORI


def test_fault_summary_counts_episodes():
    L, H, G = int(Mode.LOST), int(Mode.HOLD), int(Mode.GAIT)
    mode = np.array([0, H, H, L, L, H, G, L, L, L])
    hold = FAULT_BITS["fallback_hold"]
    re, ret = FAULT_BITS["reacquire"], FAULT_BITS["reacquire_return"]
    faults = np.array([0, hold, hold | re, 0, FAULT_BITS["nonfinite_obs"], hold | re, re | ret,
                       FAULT_BITS["torque_clip"] | FAULT_BITS["off_track"], FAULT_BITS["gait_deferred"],
                       FAULT_BITS["nonfinite_guard"] | FAULT_BITS["math_fault"] | FAULT_BITS["off_track"]
                       | FAULT_BITS["wound"] | FAULT_BITS["tactile_fault"]])
    s = fault_summary({"mode": mode, "faults": faults}, 0.002)
    assert s == {"lost_episodes": 2, "regrasps": 1, "lost_s_max": pytest.approx(0.006), "fallback_holds": 2,
                 "fallback_hold_s": pytest.approx(0.006), "nonfinite_obs": 1, "math_faults": 1,
                 "nonfinite_guards": 1, "torque_clips": 1, "kinematics_faults": 0, "tactile_faults": 1, "reacquire_ticks": 3,
                 "reacquire_s_max": pytest.approx(0.004), "reacquire_returns": 1, "reacquire_return_ticks": 1,
                 "gait_deferrals": 1, "off_track_ticks": 2,
                 "off_track_s": pytest.approx(0.004), "wound_ticks": 1, "wound_s": pytest.approx(0.002)}


#: A holder thrown off by 4 N for 0.3 s touches again within this [s] (measured 3.3 s;
#: without re-acquiring, pressing along its last sensed normal, 4.12 s).
REACQUIRE_S = 3.8


def _recording(loop: Loop, seen: list, anchors: list | None = None):
    """Wrap the controller's step to keep (observation, diagnostics) of re-acquire ticks
    (and, in ``anchors``, the controller's last-contact anchors and normals then)."""
    step = loop.ctrl.step

    def recording_step(obs):
        cmd, d = step(obs)
        if d.faults & FAULT_BITS["reacquire"]:
            seen.append((obs, d))
            if anchors is not None:
                anchors.append((loop.ctrl._anchor.copy(), loop.ctrl._anchor_n.copy()))
        return cmd, d

    loop.ctrl.step = recording_step


def _check_reacquire_velocity(loop: Loop, seen: list, anchors: list, k: int) -> None:
    """The fingertip velocity asked for has the re-acquire speed (unless (8b) clips it)
    and heads for the funnel target of :meth:`DualStageController._reacquire`: where the
    tip last touched, carried with the object's pose, offset along that contact's normal
    (reacquire_standoff outside off to the side, reacquire_depth inside in front)."""
    from stack.controller import quat_to_matrix

    g = loop.ctrl.config.gait
    for (obs, d), (anchor, anchor_n) in zip(seen, anchors):
        kin = loop.ctrl.model.kinematics(obs.q)
        qd = d.qdot_des
        R = quat_to_matrix(*obs.object_quat)
        a, n = obs.object_pos + R @ anchor[k], R @ anchor_n[k]
        tip = kin.tip_positions[k]
        side = (tip - a) - ((tip - a) @ n) * n
        w = min(1.0, np.linalg.norm(side) / g.reacquire_funnel)
        e = a + (w * g.reacquire_standoff - (1.0 - w) * g.reacquire_depth) * n - tip
        v = kin.tip_jacobians[k] @ qd
        if np.abs(qd).max() < g.qdot_max - 1e-9:
            assert np.linalg.norm(v) == pytest.approx(g.reacquire_speed, rel=0.02)
            assert v @ e / (np.linalg.norm(v) * np.linalg.norm(e)) > 0.99
        else:
            assert v @ e > 0


def test_breaking_finger_pulled_far_off_reacquires_the_surface():
    """1 N radially on the gaiting fingertip for 0.2 s: it is off the surface for longer
    than gait.reacquire_after, stops following the LP, moves back to where it last
    touched the object (along that contact's normal), touches again and ends the gait
    normally; the grasp holds."""
    loop = Loop("piqp")
    g = loop.ctrl.config.gait
    t_gait = _to_gait(loop)
    z0 = loop.obs.object_pos[2]
    loop.run(t_gait + 0.3)
    b = loop.ctrl.breaking
    t0 = _pull(loop, [b], 1.0, 0.2)
    seen: list = []
    anchors: list = []
    _recording(loop, seen, anchors)
    loop.run(t0 + 3.0)
    c = loop.ctrl.counters
    assert c["reacquire_ticks"] == len(seen) > 0
    assert seen[0][0].t - t0 >= g.reacquire_after - EPS
    assert all(not obs.tactile.in_contact[b] for obs, _ in seen)
    _check_reacquire_velocity(loop, seen, anchors, b)
    # it touched again and the gait ended normally, after the last re-acquire tick
    assert [k for _, k in loop.events][:2] == ["start", "end"]
    assert loop.ctrl.gait_log[0]["kind"] == "end" and loop.ctrl.gait_log[0]["end"] > seen[-1][0].t
    assert c["gait_aborts"] == 0 and c["lost_episodes"] == 0
    loop.assert_output_safe()
    _held(loop, t0, z0)


def test_holder_thrown_off_in_hold_reacquires_the_surface():
    """4 N radially on a holding fingertip for 0.3 s while all four hold (t = 3 s) throws
    it ≈ 0.1 m off; after gait.reacquire_after it heads back to where it touched the
    object and touches again; the other three keep the object meanwhile."""
    loop = Loop("piqp")
    g = loop.ctrl.config.gait
    loop.run(3.0)
    assert loop.ctrl.mode == Mode.HOLD
    z0 = loop.obs.object_pos[2]
    t0 = _pull(loop, [0], 4.0, 0.3)
    seen: list = []
    _recording(loop, seen)
    loop.run(t0 + 4.5)
    assert loop.ctrl.counters["reacquire_ticks"] == len(seen) > 0
    assert seen[0][0].t - t0 >= g.reacquire_after - EPS
    # (a holder's q̇_des is not in the diagnostics: its outcome is checked here, the
    # commanded velocity on the breaking finger above, through the same code)
    lg = loop.log()
    w = lg["t"] >= t0 + 0.3 - EPS
    back = lg["t"][w][lg["n_contact"][w] == 4]
    assert back.size and back[0] - t0 < REACQUIRE_S
    assert loop.ctrl.counters["lost_episodes"] == 0
    loop.assert_output_safe()
    _held(loop, t0, z0)


@pytest.mark.parametrize("side_mm, along", [(0.0, True), (30.0, False), (5.0, None)])
def test_reacquire_comes_back_along_the_contact_normal(side_mm, along):
    """The re-acquire target funnels the fingertip back along the last contact's normal n:
    straight in front of the contact it aims reacquire_depth inside (velocity along −n);
    reacquire_funnel or more to the side it aims reacquire_standoff outside; in between
    the target's offset along n is interpolated."""
    from types import SimpleNamespace

    from stack.controller import Diagnostics, _Contacts

    ctrl = DualStageController(ControllerConfig(solver="exact"))
    g = ctrl.config.gait
    spec = ExperimentSpec()
    kin = ctrl.model.kinematics(start_configuration(spec, ctrl.model))
    b = 0
    tip = kin.tip_positions[b]
    n = np.array([1.0, 0.0, 0.0])  # outward normal of the last contact (object frame = world)
    t = np.array([0.0, 1.0, 0.0])
    side = 1e-3 * side_mm
    a = tip - 0.02 * n - side * t  # tip centre at the last contact: the tip is 20 mm out along n
    ctrl._anchor[b], ctrl._anchor_n[b] = a, n
    c = _Contacts(points=kin.tip_positions.copy(), normals=np.tile(n, (4, 1)),
                  jacobians=kin.point_jacobians(kin.tip_positions), in_contact=np.zeros(4, bool),
                  force=np.zeros(4), bad_location=np.zeros(4, bool))
    ctrl._off_since[b] = 0.0
    obs = SimpleNamespace(object_pos=np.zeros(3), t=g.reacquire_after, q=kin.q)
    qdot_des = ctrl._reacquire(obs, kin, c, np.eye(3), b, np.zeros(3), np.zeros(12), Diagnostics())
    v = kin.tip_jacobians[b] @ qdot_des
    w = min(1.0, side / g.reacquire_funnel)
    target = a + (w * g.reacquire_standoff - (1.0 - w) * g.reacquire_depth) * n
    e = target - tip
    assert np.abs(qdot_des).max() < g.qdot_max  # not clipped: the velocity is the asked one
    # 0.1 % of the speed: the damping (1e-6 on J Jᵀ) of the least-squares joint velocity
    tol = 1e-3 * g.reacquire_speed
    np.testing.assert_allclose(v, g.reacquire_speed * e / np.linalg.norm(e), atol=tol)
    if along is True:
        np.testing.assert_allclose(v, -g.reacquire_speed * n, atol=tol)
    elif along is False:  # off to the side: mostly sideways, toward in front of the contact
        assert v @ t < 0 and abs(v @ n) < abs(v @ t)


def _stuck_finger(gait: dict | None = None, offset: float = 0.2):
    """A controller whose finger 0 left the surface at t = 0 with its last contact 20 mm
    in front of the tip (along n = +x), last touched in a posture ``offset`` [rad] away
    from the present one (every joint, alternating sign); the tip does not move (static
    kinematics)."""
    from stack.config import config_from_dict
    from stack.controller import _Contacts

    ctrl = DualStageController(config_from_dict({"solver": "exact", "gait": gait or {}}))
    kin = ctrl.model.kinematics(start_configuration(ExperimentSpec(), ctrl.model))
    n = np.array([1.0, 0.0, 0.0])
    ctrl._anchor[0], ctrl._anchor_n[0] = kin.tip_positions[0] - 0.02 * n, n
    q_touch = kin.q[:3] + offset * np.array([1.0, -1.0, 1.0])
    ctrl._touch_q[0] = q_touch
    ctrl._off_since[0] = 0.0
    c = _Contacts(points=kin.tip_positions.copy(), normals=np.tile(n, (4, 1)),
                  jacobians=kin.point_jacobians(kin.tip_positions), in_contact=np.zeros(4, bool),
                  force=np.zeros(4), bad_location=np.zeros(4, bool))
    return ctrl, kin, c, q_touch


def _reacquire_at(ctrl, kin, c, t: float, object_pos=None, q=None, qdot=None, tip_shift=None):
    """One :meth:`DualStageController._reacquire` of finger 0 at time ``t`` [s], its
    fingertip moved by ``tip_shift`` (3,) [m] if given: (q̇_des, finger 0's torque,
    diagnostics)."""
    from types import SimpleNamespace

    from stack.controller import Diagnostics

    if tip_shift is not None:
        tips = kin.tip_positions.copy()
        tips[0] += tip_shift
        kin = dataclasses.replace(kin, tip_positions=tips)
    obs = SimpleNamespace(object_pos=np.zeros(3) if object_pos is None else object_pos, t=t,
                          q=kin.q if q is None else q)
    tau, d = np.zeros(12), Diagnostics()
    qd = ctrl._reacquire(obs, kin, c, np.eye(3), 0, np.zeros(3) if qdot is None else qdot, tau, d)
    return qd, tau[:3], d


def test_stuck_reacquire_returns_to_the_posture_of_the_last_touch():
    """A re-acquiring fingertip that does not move toward its target for reacquire_stall
    returns in joint space toward the posture it last touched in, pressed reacquire_depth
    further in along the last normal: q̇_des = gain·(q_touch + J⁺(−depth·n) − q) clipped
    into (8b), eq. (9)'s velocity term only (no press along the old normal); after
    reacquire_return_time without reaching it, the Cartesian re-acquire again, and the
    next return only after another stall."""
    from stack.controller import _dls

    # 0.02 rad: the return's velocity gain·Δq stays inside (8b), so the law is checked,
    # not only its clipping
    ctrl, kin, c, q_touch = _stuck_finger(offset=0.02)
    g = ctrl.config.gait
    dt = ctrl.config.control_dt
    t0 = g.reacquire_after
    ticks = np.arange(round((g.reacquire_stall + g.reacquire_return_time + g.reacquire_stall) / dt))
    log = [(t0 + i * dt, *_reacquire_at(ctrl, kin, c, t0 + i * dt, qdot=np.full(3, 0.05))) for i in ticks]
    ret = np.array([bool(d.faults & FAULT_BITS["reacquire_return"]) for _, _, _, d in log])
    assert all(d.faults & FAULT_BITS["reacquire"] for _, _, _, d in log)
    t = np.array([x[0] for x in log])
    first = t[ret.argmax()]
    # the stall is detected on the tick reacquire_stall after the first, which returns
    # already; the return runs for reacquire_return_time
    assert first == pytest.approx(t0 + g.reacquire_stall)
    assert t[ret][-1] == pytest.approx(first + g.reacquire_return_time - dt)
    assert ret.sum() == round(g.reacquire_return_time / dt)
    assert ret[ret.argmax():ret.argmax() + ret.sum()].all()  # one stretch
    assert ctrl.counters["reacquire_returns"] == 1
    assert ctrl.counters["reacquire_ticks"] == len(log)
    inward = _dls(kin.tip_jacobians[0], -g.reacquire_depth * c.normals[0])  # J⁺(−depth·n), damped
    dq = q_touch + inward - kin.q[:3]
    want = g.reacquire_return_gain * dq
    assert np.abs(want).max() < g.qdot_max - 0.1 and np.abs(want).min() > 0.01  # unclipped, not ~0
    kv = np.array(g.kv)
    for ti, qd, tau, d in log:
        if d.faults & FAULT_BITS["reacquire_return"]:
            np.testing.assert_allclose(qd, want, rtol=0, atol=1e-12)
            np.testing.assert_allclose(tau, kv * (qd - 0.05), rtol=0, atol=1e-15)
        else:  # the Cartesian re-acquire: toward the target in front (−n), not the posture
            v = kin.tip_jacobians[0] @ qd
            assert v[0] < 0 and abs(v[0]) > np.abs(v[1:]).max()
    # back to the Cartesian re-acquire with a fresh stall timer: no second return yet
    after = t > t[ret][-1]
    assert not ret[after].any() and t[after][-1] - t[after][0] < g.reacquire_stall


@pytest.mark.parametrize("target_speed", [0.0, 0.01])
def test_reacquire_that_makes_progress_does_not_return(target_speed):
    """A fingertip that moves reacquire_progress toward its target within every
    reacquire_stall (here at 5 mm/s along −n) never switches to the joint-space return,
    also when the target recedes faster than that (a pushed object moving away at 10 mm/s:
    the distance grows, the tip still follows)."""
    ctrl, kin, c, _ = _stuck_finger()
    g = ctrl.config.gait
    dt = ctrl.config.control_dt
    speed = 0.005  # [m/s]: 2.5 mm per reacquire_stall
    n = np.array([1.0, 0.0, 0.0])
    for i in range(round(1.5 / dt)):
        t = g.reacquire_after + i * dt
        _, _, d = _reacquire_at(ctrl, kin, c, t, object_pos=-target_speed * i * dt * n,
                                tip_shift=-speed * i * dt * n)
        assert not d.faults & FAULT_BITS["reacquire_return"], t
    assert ctrl.counters["reacquire_returns"] == 0


def test_reacquire_moving_away_from_its_target_returns():
    """A fingertip that moves, but away from its target (the stuck finger of
    GaitConfig.reacquire_stall straightened and slid outward), is stuck as well."""
    ctrl, kin, c, _ = _stuck_finger()
    g = ctrl.config.gait
    dt = ctrl.config.control_dt
    n = np.array([1.0, 0.0, 0.0])
    t, i = g.reacquire_after, 0
    while not ctrl.counters["reacquire_returns"] and i < 1000:
        _reacquire_at(ctrl, kin, c, t, tip_shift=0.005 * i * dt * n)
        t, i = t + dt, i + 1
    assert ctrl.counters["reacquire_returns"] == 1
    assert t - dt - g.reacquire_after == pytest.approx(g.reacquire_stall)


def test_reacquire_return_ends_at_the_posture_and_a_new_episode_starts_fresh():
    """The return stops once every joint is within RETURN_TOLERANCE of its target (the
    touching posture pressed in; the Cartesian re-acquire goes on from there); a finger
    that touched and left
    again starts a new episode: its stall timer from zero, no return pending."""
    from stack.controller import RETURN_TOLERANCE

    ctrl, kin, c, q_touch = _stuck_finger()
    g = ctrl.config.gait
    dt = ctrl.config.control_dt
    t = g.reacquire_after
    while not ctrl.counters["reacquire_returns"] and t < g.reacquire_after + 2 * g.reacquire_stall:
        _reacquire_at(ctrl, kin, c, t)
        t += dt
    assert ctrl.counters["reacquire_returns"] == 1
    q = kin.q.copy()
    _, _, d = _reacquire_at(ctrl, kin, c, t, q=q)
    assert d.faults & FAULT_BITS["reacquire_return"]
    J = kin.tip_jacobians[0]
    q[:3] = q_touch + np.linalg.solve(J, -g.reacquire_depth * c.normals[0]) + 0.5 * RETURN_TOLERANCE
    _, _, d = _reacquire_at(ctrl, kin, c, t + dt, q=q)
    assert not d.faults & FAULT_BITS["reacquire_return"]
    # touched and off again (a new _off_since): no return pending, a fresh stall timer
    ctrl._return_since[0] = t  # as if it were returning when it touched
    ctrl._off_since[0] = t + 1.0
    t1 = t + 1.0 + g.reacquire_after
    for i in range(round(g.reacquire_stall / dt)):
        _, _, d = _reacquire_at(ctrl, kin, c, t1 + i * dt)
        assert not d.faults & FAULT_BITS["reacquire_return"]


def test_reacquire_config_is_validated():
    """The new GaitConfig fields refuse non-positive values with a ConfigError."""
    from stack.config import ConfigError, config_from_dict

    for key in ("reacquire_stall", "reacquire_progress", "reacquire_return_gain", "reacquire_return_time"):
        with pytest.raises(ConfigError, match=key):
            config_from_dict({"gait": {key: 0.0}})
