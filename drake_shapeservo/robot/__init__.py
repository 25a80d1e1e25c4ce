"""The UR3: its DH parameters, limits, gains, frames and model loading.

Shared by the simulated plant (``sim``), the controller's own kinematics
plant (``control``) and the hardware interface's joint limits
(``hardware``), so it sits below all three.
"""
