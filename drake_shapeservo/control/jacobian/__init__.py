"""Implicit shape models and the exact pose-shape Jacobian.

See docs/design.md 2.2 (branch and arc length) and 2.3 (pose-shape
Jacobian). ``ImplicitShapeModel`` is the general layer (state ``h(y, x)``
once; autodiff gives ``J1 = dh/dy``, ``J2 = dh/dx`` and
``J_S = -pinv(J2) J1``); ``ArcShapeModel`` is the circular-arc rod model.
"""

from drake_shapeservo.control.jacobian.arc_model import (
    ArcShapeModel,
    BodyRotation,
    InfeasibleShapeError,
    ShapeFeatureError,
    SingularBranchError,
)
from drake_shapeservo.control.jacobian.branch import (
    BranchDetectionError,
    DetectDirection,
    PaperBranchCase,
    PaperBranchCounts,
    PaperCaseFromDirection,
    PaperTableArcLength,
    PaperTableTheta,
    SignedSweptAngle,
    SweepAngle,
    WrapToPi,
)
from drake_shapeservo.control.jacobian.implicit import (
    ZYZ_SINGULAR_SIN,
    ZYZ_WARN_SIN,
    DampedPseudoInverse,
    EulerSingularityError,
    EulerSingularityWarning,
    EvalWithGradients,
    ImplicitModelError,
    ImplicitShapeModel,
    RotationMatrixFromZyz,
    SingularJacobianError,
    SolvePoseShapeJacobian,
    ZyzFromRotationMatrix,
    ZyzRateMatrix,
)

__all__ = [
    "ZYZ_SINGULAR_SIN",
    "ZYZ_WARN_SIN",
    "ArcShapeModel",
    "BodyRotation",
    "BranchDetectionError",
    "DampedPseudoInverse",
    "DetectDirection",
    "EulerSingularityError",
    "EulerSingularityWarning",
    "EvalWithGradients",
    "ImplicitModelError",
    "ImplicitShapeModel",
    "InfeasibleShapeError",
    "PaperBranchCase",
    "PaperBranchCounts",
    "PaperCaseFromDirection",
    "PaperTableArcLength",
    "PaperTableTheta",
    "RotationMatrixFromZyz",
    "ShapeFeatureError",
    "SignedSweptAngle",
    "SingularBranchError",
    "SingularJacobianError",
    "SolvePoseShapeJacobian",
    "SweepAngle",
    "WrapToPi",
    "ZyzFromRotationMatrix",
    "ZyzRateMatrix",
]
