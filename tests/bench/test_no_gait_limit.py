"""bench/no_gait_limit.py: the followed configurations really put the fingertips on the
turned grasp within the joint bounds, and the limits it reports are where that stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import no_gait_limit as ngl
from stack.experiment import ExperimentSpec, plant_config
from stack.model import HandModel
from stack.plant import ObjectSpec


@pytest.fixture(scope="module")
def result():
    return ngl.sweep(ExperimentSpec(), step_deg=5.0)


def test_followed_configurations_reach_the_turned_grasp(result):
    model = HandModel(plant_config(ExperimentSpec()).urdf)
    checked = 0
    for i, phi in enumerate(result.phi):
        alive = phi < result.kinematic_limit
        if not alive.any():
            break
        q = result.q[i].copy()
        assert np.isfinite(q.reshape(4, 3)[alive]).all() and np.isnan(q.reshape(4, 3)[~alive]).all()
        q.reshape(4, 3)[~alive] = 0.0
        tips = model.kinematics(q).tip_positions
        np.testing.assert_allclose(tips[alive], result.targets[i][alive], atol=ngl.REACH_TOL)
        ok = q.reshape(4, 3)[alive]
        assert (ok >= model.q_min.reshape(4, 3)[alive] - 1e-12).all()
        assert (ok <= model.q_max.reshape(4, 3)[alive] + 1e-12).all()
        checked += int(alive.sum())
    assert checked >= 4 * 10


def test_targets_are_the_turned_grasp_on_the_surface():
    spec = ExperimentSpec()
    t0, t1 = ngl.grasp_targets(spec, 0.0), ngl.grasp_targets(spec, math.pi / 2)
    np.testing.assert_allclose(np.hypot(t0[:, 0], t0[:, 1]), spec.object.radius + ngl.TIP_RADIUS, rtol=1e-12)
    np.testing.assert_allclose(t1, np.roll(t0, -1, axis=0), atol=1e-12)  # finger k moves to k+1's place
    assert t0[:, 2] == pytest.approx(spec.object.half_height + spec.controller.task.lift)


def test_limits_are_where_reach_or_clearance_ends(result):
    # the grasp itself is reachable and collision-free
    assert (result.residual[0] <= ngl.REACH_TOL).all() and (result.link_distance[0] > 0).all()
    for k in range(4):
        lim = result.kinematic_limit[k]
        assert np.isfinite(lim), "the sweep goes to 180°: every finger must stop somewhere"
        i = int(np.flatnonzero(np.isclose(result.phi, lim))[0])
        assert result.residual[i, k] > ngl.REACH_TOL >= np.nanmax(result.residual[:i, k])
        assert result.binding_joint[k]
        c = result.collision_limit[k]
        j = int(np.flatnonzero(np.isclose(result.phi, c))[0])
        assert result.link_distance[j, k] <= 0 < np.nanmin(result.link_distance[:j, k])


def test_other_shapes_and_bad_steps_are_refused():
    with pytest.raises(ValueError, match="cylinder"):
        ngl.grasp_targets(ExperimentSpec(object=ObjectSpec(shape="ellipsoid")), 0.0)
    with pytest.raises(ValueError, match="step_deg"):
        ngl.sweep(ExperimentSpec(), step_deg=0.0)
