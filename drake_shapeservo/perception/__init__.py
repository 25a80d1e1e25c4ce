"""Perception: depth image -> rod points -> shape feature.

The first two boxes of the loop (docs/design.md 1):

- ``cloud_processing``: the pure math from a depth image to the rod's
  points (crop in image space, deprojection, exclusions, outlier removal);
- ``depth_cloud_processor``: that as a LeafSystem (``DepthCloudProcessor``);
- ``arc_fit``: the spatial arc fit (closed-form start, geometric refinement,
  tube correction, robust losses, RANSAC);
- ``arc_estimator``: the fit as a LeafSystem with warm start, jump and
  staleness checks (``ArcEstimator``);
- ``cloud_io``: point clouds from and to files.

Perception never imports control; both read ``scenario`` and ``common``.
"""
