"""The rod's mechanics as pure functions: kinematics, statics, Jacobians.

The discretized beam of docs/design.md 3 (N segments, a z-x-y joint triple
at every node, springs K, gravity) without a MultibodyPlant: forward
kinematics of the centreline from the joint angles (`rod_kinematics`), the
static equilibrium with the grasp end held (`rod_statics`), and the
implicit-function-theorem Jacobian of the rest shape with respect to the
grasp pose (`shape_jacobian`). Numpy, scipy and pydrake's math types only,
so that a controller (control/, one layer up) can use the rod's model; the
simulated plant (sim/rod.py) builds the same rod in a MultibodyPlant and is
checked against these functions.
"""
