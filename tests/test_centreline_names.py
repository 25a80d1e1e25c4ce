"""The names the centreline controller and the run's log share: the
status attributes the log reads and every reason the controller can give
(closed_loop.run_log, control.centreline)."""

import dataclasses as dc

import pytest

from drake_shapeservo.closed_loop import run_log
from drake_shapeservo.closed_loop.run_log import (
    CENTRELINE_CONTROLLER_REASONS,
    CENTRELINE_STATUS_ATTRIBUTES,
    _CentrelineStatusVector,
)
from drake_shapeservo.common.arc_feature import NUM_TWIST
from drake_shapeservo.control import law
from drake_shapeservo.control.centreline import controller
from drake_shapeservo.control.centreline import law as centreline_law
from drake_shapeservo.control.centreline.controller import (
    CentrelineControllerStatus,
)


def _Reasons(module) -> set[str]:
    return {
        value
        for name, value in vars(module).items()
        if name.startswith("REASON_") and isinstance(value, str)
    }


def test_every_reason_of_the_centreline_controller_is_numbered_in_the_log():
    # The controller's own reasons, those it imports from the arc's
    # controller, and those of the law it passes on (command.reason).
    reasons = _Reasons(controller) | _Reasons(centreline_law) | _Reasons(law)
    assert "exploring" in reasons
    missing = reasons - set(CENTRELINE_CONTROLLER_REASONS)
    assert not missing, f"run_log.CENTRELINE_CONTROLLER_REASONS lacks {missing}"
    assert len(set(CENTRELINE_CONTROLLER_REASONS)) == len(
        CENTRELINE_CONTROLLER_REASONS
    )
    # The arc's codes keep their numbers (old logs read the same).
    n = len(run_log.CONTROLLER_REASONS)
    assert CENTRELINE_CONTROLLER_REASONS[:n] == run_log.CONTROLLER_REASONS


def test_the_controller_status_has_every_attribute_the_log_reads():
    fields = {f.name for f in dc.fields(CentrelineControllerStatus)}
    assert set(CENTRELINE_STATUS_ATTRIBUTES) <= fields


@pytest.mark.parametrize("reason", sorted(_Reasons(controller)))
def test_the_log_reads_a_real_status_with_each_controller_reason(reason):
    sigma = tuple(float(v) for v in range(NUM_TWIST - 1, 0, -1))
    status = CentrelineControllerStatus(
        held=True, saturated=True, reason=reason, singular_values=sigma
    )
    vector = _CentrelineStatusVector(status)
    assert vector[0] == 1.0 and vector[1] == 1.0
    assert CENTRELINE_CONTROLLER_REASONS[int(vector[2])] == reason
    assert vector[3 : 3 + len(sigma)].tolist() == list(sigma)
    assert vector.size == 3 + NUM_TWIST


def test_the_default_status_logs_no_singular_value():
    vector = _CentrelineStatusVector(CentrelineControllerStatus())
    assert CENTRELINE_CONTROLLER_REASONS[int(vector[2])] == "not_started"
    assert vector[3:].size == NUM_TWIST
    assert all(v != v for v in vector[3:])  # NaN-padded
