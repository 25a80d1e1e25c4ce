"""Building a closed loop: initial shape, target, Diagram and loggers.

:func:`BuildClosedLoop` measures the initial shape, resolves the target and
builds the root Diagram (the loop Diagram of ``diagram`` plus the run's
loggers, ``run_log``), and returns a :class:`ClosedLoop` handle that
``SimulateClosedLoop`` runs. Over hardware the initial shape and the target
come from the camera over LCM with the arm standing still (see the package
docstring).
"""

import dataclasses as dc

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder

from drake_shapeservo.closed_loop.errors import ClosedLoopArgumentError
from drake_shapeservo.closed_loop.replay import DrawReplayScene
from drake_shapeservo.closed_loop.run_log import AddRunLoggers, RunLoggers
from drake_shapeservo.diagram import (
    BuildShapeServoDiagram,
    ShapeServoSystems,
    WithScenarioFaults,
)
from drake_shapeservo.hardware.lcm_connection import MakeDrakeLcm
from drake_shapeservo.scenario import Scenario
from drake_shapeservo.sim.station import MakeSimulatedStation
from drake_shapeservo.targets.centreline import (
    MeasureCentreline,
    ResolveCentrelineTargets,
)
from drake_shapeservo.targets.hardware import (
    MeasureShapeOverLcm,
    ResolveHardwareTarget,
)
from drake_shapeservo.targets.shapes import (
    MeasuredShape,
    MeasureShape,
    ResolveTarget,
)


@dc.dataclass(frozen=True)
class ClosedLoop:
    """A closed loop built for one scenario and target, ready to simulate.

    Attributes:
      scenario: the set-up.
      diagram: the root Diagram (``closed_loop``): the loop Diagram and the
        run's loggers.
      shape_servo: the loop Diagram (``shape_servo``) inside it.
      systems: handles to the loop's systems.
      loggers: the run's VectorLogSinks.
      initial: the shape measured at the start (robot at scenario.robot.q0
        in simulation, standing still over hardware): the arc's
        MeasuredShape, or a centreline run's MeasuredCentreline.
      y_desired: the target feature in W: the arc's (7,) [r, p_C, n], or a
        centreline run's desired points (3 M,), point-major, m (a
        sequence's last shape).
      hardware: True if the station is the LCM hardware station.
      link_lost_timeout: over hardware, the robot-status age that ends the
        run, s; None in simulation.
      meshcat: where the simulated scene is drawn, or None.
      target_centerline: the target's true rest shape (N+1, 3) in W, m,
        when known (a taught centreline target, or a sequence ending on a
        taught shape, in simulation), else None.
    """

    scenario: Scenario
    diagram: Diagram
    shape_servo: Diagram
    systems: ShapeServoSystems
    loggers: RunLoggers
    initial: MeasuredShape
    y_desired: np.ndarray
    hardware: bool
    link_lost_timeout: float | None
    meshcat: Meshcat | None
    target_centerline: np.ndarray | None = None

    @property
    def is_centreline(self) -> bool:
        """Whether the loop servoes the centreline (controller.feature)."""
        return self.scenario.controller.feature == "centerline"


def BuildClosedLoop(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    y_desired: np.ndarray | None = None,
    hardware: bool = False,
    link_lost_timeout: float | None = None,
) -> ClosedLoop:
    """Measures the initial shape, resolves the target and builds the loop.

    Args:
      scenario: the set-up.
      meshcat: draw the simulated scene there (not over hardware), framed
        on the rod, with the target arc (closed_loop.replay).
      y_desired: override the scenario's target (over hardware: required
        for a taught target).
      hardware: build against the LCM hardware station; the initial shape
        and the target are measured over LCM (MeasureShapeOverLcm).
      link_lost_timeout: over hardware, end the run when the robot status
        is older than this, s (> hardware.status_timeout); default
        ``hardware.link_lost_timeout``.

    Raises:
      ClosedLoopArgumentError: link_lost_timeout not above
        hardware.status_timeout.
      HardwareTimeoutError: over hardware, no status or image at the start.
      TargetError: the target cannot be measured or is infeasible.
      StationBuildError: the scenario cannot work (reach, grasp, camera).
    """
    if hardware and scenario.controller.feature == "centerline":
        raise ClosedLoopArgumentError(
            "controller.feature centerline runs in simulation only so far: "
            "its target cannot yet be measured over LCM. Over hardware use "
            "the arc feature (controller.feature arc)."
        )
    if hardware:
        link_lost_timeout = _LinkLostTimeout(scenario, link_lost_timeout)
        initial, y_desired, loop, systems = _BuildOverHardware(
            scenario, y_desired
        )
    elif scenario.controller.feature == "centerline":
        if y_desired is not None:
            raise ClosedLoopArgumentError(
                "y_desired (--y-desired) is an arc's target; with "
                "controller.feature centerline the target is the scenario's "
                "(target.kind taught, centreline_file or sequence)."
            )
        return _BuildCentrelineLoop(scenario, meshcat)
    else:
        link_lost_timeout = None
        station, initial = _StationAndStart(scenario, meshcat, MeasureShape)
        if y_desired is None:
            y_desired = ResolveTarget(scenario, initial=initial)
        loop, systems = BuildShapeServoDiagram(
            scenario,
            np.asarray(y_desired, dtype=float),
            meshcat=meshcat,
            station=station,
        )
        if meshcat is not None:
            DrawReplayScene(meshcat, scenario, initial, y_desired)
    return _WithLoggers(
        scenario,
        loop,
        systems,
        initial=initial,
        y_desired=y_desired,
        hardware=hardware,
        link_lost_timeout=link_lost_timeout,
        meshcat=meshcat,
    )


def _StationAndStart(scenario: Scenario, meshcat, measure):
    """The loop's simulated station (built at robot.q0, wrapped in the
    scenario's faults) and the start measured on it with ``measure``
    (MeasureShape or MeasureCentreline): one station build (and rest-shape
    solve) a run serves both (docs/design.md 6, "A task's set-up")."""
    station = MakeSimulatedStation(scenario, meshcat=meshcat)
    initial = measure(scenario, np.asarray(scenario.robot.q0), station=station)
    return WithScenarioFaults(scenario, station[0]), initial


def _WithLoggers(scenario, loop, systems, **fields) -> ClosedLoop:
    """The root Diagram: the loop and the run's loggers."""
    builder = DiagramBuilder()
    builder.AddNamedSystem("shape_servo", loop)
    loggers = AddRunLoggers(builder, loop, 1.0 / scenario.camera.config.fps)
    diagram = builder.Build()
    diagram.set_name("closed_loop")
    fields["y_desired"] = np.asarray(fields["y_desired"], dtype=float)
    return ClosedLoop(
        scenario=scenario,
        diagram=diagram,
        shape_servo=loop,
        systems=systems,
        loggers=loggers,
        **fields,
    )


def _BuildCentrelineLoop(scenario: Scenario, meshcat) -> ClosedLoop:
    """A centreline loop in simulation: the start's centreline and the
    target's shapes (taught, initial, a points file or a sequence)
    measured or read (targets.centreline.ResolveCentrelineTargets), the
    Diagram built with them.

    ``y_desired`` is the shape the run ends on (a sequence's last);
    ``target_centerline`` its true rest shape when it is taught.

    Raises:
      TargetError: a centreline cannot be measured, a file is refused, or
        the target kind gives no centreline.
    """
    station, initial = _StationAndStart(scenario, meshcat, MeasureCentreline)
    targets = ResolveCentrelineTargets(scenario)
    loop, systems = BuildShapeServoDiagram(
        scenario,
        centreline_desired=targets.shapes,
        meshcat=meshcat,
        station=station,
    )
    return _WithLoggers(
        scenario,
        loop,
        systems,
        initial=initial,
        y_desired=targets.last,
        hardware=False,
        link_lost_timeout=None,
        meshcat=meshcat,
        target_centerline=targets.centerline,
    )


def _LinkLostTimeout(scenario: Scenario, link_lost_timeout) -> float:
    if link_lost_timeout is None:
        link_lost_timeout = scenario.hardware.link_lost_timeout
    if not link_lost_timeout > scenario.hardware.status_timeout:
        raise ClosedLoopArgumentError(
            f"link_lost_timeout ({link_lost_timeout} s; "
            "hardware.link_lost_timeout or --link-timeout) must exceed "
            f"hardware.status_timeout ({scenario.hardware.status_timeout}"
            " s), or the run would end before the station holds."
        )
    return float(link_lost_timeout)


def _BuildOverHardware(scenario: Scenario, y_desired):
    # Imported here: the simulated path does not need LCM systems.
    from drake_shapeservo.hardware.station import MakeHardwareStation

    lcm = MakeDrakeLcm(scenario.hardware.lcm)
    initial = MeasureShapeOverLcm(scenario, lcm=lcm)
    y_desired = ResolveHardwareTarget(scenario, initial, y_desired)
    # Until the station's first image (or once images stop) its depth
    # image is no data: the estimator reports TOO_FEW_POINTS and the
    # controller holds. No image at all was reported above, by
    # MeasureShapeOverLcm, naming the channel.
    station = MakeHardwareStation(scenario, lcm=lcm)
    loop, systems = BuildShapeServoDiagram(scenario, y_desired, station=station)
    return initial, y_desired, loop, systems
