"""Random arc states and a fed arc controller, shared by the arc tests.

The draws are those the tests made each in their own copy, in the same
order from the same seed, so every test sees the data it saw before.
"""

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix

from drake_shapeservo.common.arc_feature import NUM_ARC_FEATURES
from drake_shapeservo.common.fit_status import FitStatus, FitStatusCode
from drake_shapeservo.control.jacobian import ArcShapeModel


def RandomCircle(rng: np.random.Generator):
    """(r [m], p_C (3,) [m], n (3,), u (3,)): a random circle, its unit
    normal n and a unit in-plane direction u (F = p_C + r u)."""
    r = rng.uniform(0.05, 0.5)
    p_C = rng.normal(size=3) * 0.3
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    u = np.cross(n, rng.normal(size=3))
    u /= np.linalg.norm(u)
    return r, p_C, n, u


def RandomArcModel(seed: int, sweep: float, s: int):
    """(model, y, rng): an ArcShapeModel with F on a RandomCircle, arc
    length r sweep in direction s and a random grasp offset R_BE; the
    feature y = [r, p_C, n]; the generator, to draw on from."""
    rng = np.random.default_rng(seed)
    r, p_C, n, u = RandomCircle(rng)
    q = rng.normal(size=4)
    R_BE = RotationMatrix(Quaternion(q / np.linalg.norm(q)))
    model = ArcShapeModel(
        p_WF=p_C + r * u, arc_length=r * sweep, direction=s, R_BE=R_BE
    )
    return model, np.concatenate([[r], p_C, n]), rng


def FeedArcController(dut, context, *, y, y_d, X_WE) -> None:
    """Fixes a ShapeServoController's inputs: a valid fit of y (60 points,
    at t = 0), no rod points, the target y_d at rest, the grasp at X_WE."""
    dut.get_shape_feature_input_port().FixValue(context, y)
    dut.get_fit_status_input_port().FixValue(
        context,
        FitStatus(
            valid=True,
            code=FitStatusCode.OK,
            message="",
            time=0.0,
            last_valid_time=0.0,
            num_points=60,
        ),
    )
    dut.get_rod_points_input_port().FixValue(context, np.zeros((0, 3)))
    dut.get_shape_feature_desired_input_port().FixValue(context, y_d)
    dut.get_shape_feature_rate_desired_input_port().FixValue(
        context, np.zeros(NUM_ARC_FEATURES)
    )
    dut.get_X_WE_measured_input_port().FixValue(context, X_WE)
