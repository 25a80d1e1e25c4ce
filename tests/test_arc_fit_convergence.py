"""FitArc's iteration cap refuses only fits that do not settle.

tests/data/arc_fit_slow_frame_{a,b}.npy hold two depth frames' rod points of
random-100's task 33 at its start (a 4.3 mm rod, points within the spec's
old crop box, some of them the gripper's): Levenberg-Marquardt converges
on them linearly, in 150 to 190 steps, surely. The old cap of 100 refused
both ("did not converge"), and with them the task.
"""

from pathlib import Path

import numpy as np
import pytest

from drake_shapeservo.perception.arc_fit import ArcFitError, FitArc
from drake_shapeservo.perception.arc_fit.fit import DEFAULT_MAX_ITERATIONS

_DATA = Path(__file__).resolve().parent / "data"
_TUBE_RADIUS = 0.004340578490078359
"""Task 33's rod radius, m."""


@pytest.fixture(scope="module")
def frames():
    clouds = [np.load(_DATA / f"arc_fit_slow_frame_{k}.npy") for k in "ab"]
    return clouds, _TUBE_RADIUS


def test_a_slow_but_sure_fit_is_not_refused(frames):
    clouds, tube = frames
    assert DEFAULT_MAX_ITERATIONS >= 300
    for points in clouds:
        fit = FitArc(points, tube_radius=tube)
        # More steps than the old cap of 100, but far from the new one.
        assert 100 < fit.iterations < DEFAULT_MAX_ITERATIONS / 2
        with pytest.raises(ArcFitError, match="did not converge in 100 "):
            FitArc(points, tube_radius=tube, max_iterations=100)
        # It is the minimum: more iterations allowed change nothing.
        again = FitArc(points, tube_radius=tube, max_iterations=5000)
        assert again.iterations == fit.iterations
        np.testing.assert_array_equal(again.y, fit.y)


def test_a_cap_below_the_steps_needed_still_refuses_naming_itself(frames):
    # The cap stays the safety net against a refinement that never settles.
    clouds, tube = frames
    for points in clouds:
        fit = FitArc(points, tube_radius=tube)
        for cap in (130, 160):
            if cap >= fit.iterations:
                continue
            with pytest.raises(ArcFitError, match=f"in {cap} iterations"):
                FitArc(points, tube_radius=tube, max_iterations=cap)
        # The fit itself is sound: 2.5 mm RMS, about 17 cm radius.
        assert 0.0015 < fit.rms_distance < 0.0035
        assert 0.16 < fit.radius < 0.18


def test_a_warm_start_from_the_minimum_stays_there(frames):
    clouds, tube = frames
    for points in clouds:
        fit = FitArc(points, tube_radius=tube)
        warm = FitArc(points, tube_radius=tube, initial=fit)
        assert warm.iterations <= 3
        # The valley is flat along one direction: micrometres, 1e-5 rad.
        np.testing.assert_allclose(warm.y, fit.y, atol=1e-5)
