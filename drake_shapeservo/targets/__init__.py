"""Desired shapes: explicit, taught in simulation, or measured over LCM.

``shapes`` resolves a scenario's target against the simulated station (the
rod's arc fitted from rendered depth frames); ``hardware`` measures the same
way from the camera's LCM images with the robot standing still. Both fit
frames through ``shapes.FitRodFrame``, the loop's own perception chain.
"""
