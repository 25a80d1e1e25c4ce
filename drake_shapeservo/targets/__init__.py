"""Desired shapes: explicit, taught in simulation, or measured over LCM.

``shapes`` resolves a scenario's target against the simulated station (the
rod's arc fitted from rendered depth frames); ``hardware`` measures the same
way from the camera's LCM images with the robot standing still. Both fit
frames through ``shapes.FitRodFrame``, the loop's own perception chain.

For the centreline feature (``controller.feature: centerline``,
docs/design.md 2.5) the targets are M points along the rod: ``centreline``
measures a taught (or the start's) centreline through the loop's
centreline estimator and resolves any centreline target kind
(ResolveCentrelineTargets); ``centreline_sources`` reads a points file and
the shapes of a sequence; ``centreline_sequence.CentrelineTargetSequence``
is the LeafSystem that steps the loop's target through a sequence.
"""
