"""Perception: depth image -> rod points -> shape feature.

The first two boxes of the loop (docs/design.md 1):

- ``cloud_processing``: the pure math from a depth image to the rod's
  points (crop in image space, deprojection, exclusions, outlier removal);
- ``known_geometry``: what is known without looking: where a rod clamped
  at F and held at G can be (the automatic crop) and the robot's own
  shapes at the measured joints (the self filter);
- ``depth_cloud_processor``: that as a LeafSystem (``DepthCloudProcessor``);
- ``arc_fit``: the spatial arc fit, a subpackage of its pieces (circle
  model, closed-form start, geometric refinement with the tube correction,
  robust losses, RANSAC); its API (``FitArc``, ``ArcFit``, ``ArcFitError``)
  is imported from ``drake_shapeservo.perception.arc_fit``;
- ``rod_fit``: one frame's rod points -> arc with every PerceptionConfig
  option applied (``FitRodPoints``), the one shape measurement the loop
  and the targets share;
- ``arc_estimator``: that fit as a LeafSystem with warm start, jump and
  staleness checks (``ArcEstimator``);
- ``cloud_io``: point clouds from and to files.

The systems take the scenario's ``PerceptionConfig``: its values are the
only defaults. Perception never imports control; both read ``scenario`` and
``common``.
"""
