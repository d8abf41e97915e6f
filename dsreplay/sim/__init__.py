"""Simulators that make interaction logs with a known truth.

:mod:`dsreplay.sim.kinematic` is exact and fast (Eq. 8 integrated directly);
:mod:`dsreplay.sim.physics` runs robosuite/MuJoCo with an impedance-controlled arm.
"""
