"""The simulated plant: UR3, discretized-beam rod, depth camera, faults.

- ``station``: the simulated station Diagram (``MakeSimulatedStation``), the
  same controller-facing ports as ``hardware.station``;
- ``rod``: the discretized beam and its static equilibrium;
- ``elastica``: the planar Kirchhoff rod as a boundary-value problem, the
  independent reference the rod model is tested against;
- ``camera``, ``depth_noise``: the D415-like depth camera and its noise;
- ``faults``: injected depth-image faults (occlusion, NaN pixels) and a
  real cell's (camera and clamp pose errors, image latency, dropped frames).

Nothing here talks LCM; ``hardware.sim_driver`` serves this station over LCM.
"""
