"""The rod's section of a scenario: material, size and discretisation."""

# No `from __future__ import annotations`: yaml_load_typed needs real type
# hints on the dataclasses.
import dataclasses
import math

from drake_shapeservo.common.errors import ShapeServoError


class RodConfigError(ShapeServoError, ValueError):
    """A RodConfig (or its use with a plant) is invalid."""


@dataclasses.dataclass
class RodConfig:
    """Material and discretization of the elastic rod.

    The defaults describe a hard, TPU-like elastomer rod (Shore ~70D grade):
    E = 100 MPa instead of the 10-30 MPa of soft TPU. With E = 100 MPa a
    0.5 m rod of 1 cm radius clamped horizontally sags at its free tip by
    about 7% of its length under gravity (soft TPU at 25 MPa: about 25%,
    which would make the rod hang rather than bend into an arc), while the
    moment to bend it into a half circle, E I pi / L ~ 4.9 N m, stays within
    what a UR3 wrist can apply.

    Attributes:
        length: Rod length L [m].
        radius: Rod (cylinder) radius rho [m].
        youngs_modulus: Young's modulus E [Pa].
        poisson_ratio: Poisson's ratio nu [-]; shear modulus
            G = E / (2 (1 + nu)).
        density: Mass density [kg/m^3].
        num_segments: Number N of rigid segments.
        joint_damping: Damping of the interior bending joints [N m s/rad].
            Every other joint gets the same damping-to-stiffness ratio
            (time constant tau = joint_damping / k_b [s]), which must exceed
            half the plant time step for a stable discrete simulation.
            The default gives tau = 4.8 ms (first bending mode of the
            default cantilever about 5% damped, high modes overdamped).
        diffuse_color: RGBA colour of the visual geometry.
    """

    length: float = 0.5
    radius: float = 0.01
    youngs_modulus: float = 1.0e8
    poisson_ratio: float = 0.45
    density: float = 1200.0
    num_segments: int = 20
    joint_damping: float = 0.15
    diffuse_color: list[float] = dataclasses.field(
        default_factory=lambda: [0.9, 0.45, 0.1, 1.0]
    )

    def Validate(self) -> None:
        """Raises RodConfigError if any field is out of range."""
        positive = {
            "length": self.length,
            "radius": self.radius,
            "youngs_modulus": self.youngs_modulus,
            "density": self.density,
            "joint_damping": self.joint_damping,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise RodConfigError(
                    f"RodConfig.{name} must be a finite number > 0; got "
                    f"{value!r}."
                )
        if not (-1.0 < self.poisson_ratio <= 0.5):
            raise RodConfigError(
                "RodConfig.poisson_ratio must lie in (-1, 0.5]; got "
                f"{self.poisson_ratio!r}."
            )
        if (
            not isinstance(self.num_segments, int)
            or isinstance(self.num_segments, bool)
            or self.num_segments < 2
        ):
            raise RodConfigError(
                "RodConfig.num_segments must be an integer >= 2; got "
                f"{self.num_segments!r}."
            )
        if self.radius >= self.length / 2:
            raise RodConfigError(
                f"RodConfig.radius ({self.radius} m) must be much smaller "
                f"than the length ({self.length} m) for a beam model."
            )
        if len(self.diffuse_color) != 4:
            raise RodConfigError(
                "RodConfig.diffuse_color must be 4 numbers (RGBA); got "
                f"{self.diffuse_color!r}."
            )

    def SegmentLength(self) -> float:
        """l = L / N [m]."""
        return self.length / self.num_segments

    def ShearModulus(self) -> float:
        """G = E / (2 (1 + nu)) [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    def SecondMomentOfArea(self) -> float:
        """I = pi rho^4 / 4 [m^4]."""
        return math.pi * self.radius**4 / 4.0

    def PolarMomentOfArea(self) -> float:
        """J = pi rho^4 / 2 [m^4]."""
        return math.pi * self.radius**4 / 2.0

    def BendingStiffness(self) -> float:
        """Interior bending joint stiffness k_b = E I / l [N m/rad]."""
        return (
            self.youngs_modulus
            * self.SecondMomentOfArea()
            / self.SegmentLength()
        )

    def TwistStiffness(self) -> float:
        """Interior twist joint stiffness k_t = G J / l [N m/rad]."""
        return (
            self.ShearModulus()
            * self.PolarMomentOfArea()
            / self.SegmentLength()
        )

    def MassPerLength(self) -> float:
        """Linear density [kg/m]."""
        return self.density * math.pi * self.radius**2

    def DampingTimeConstant(self) -> float:
        """tau = joint_damping / k_b [s], shared by all joints."""
        return self.joint_damping / self.BendingStiffness()
