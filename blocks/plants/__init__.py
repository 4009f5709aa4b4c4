"""The six design-study plants of Beard & McLain as nonlinear continuous blocks.

Arm, Pendulum, Satellite, MassSpringDamper, BallBeam and VTOL share
:class:`blocks.plants.base.Plant`: physical constants as parameters, the book's
parameter uncertainty ``alpha``, initial state ``x0``, physically named ports
and a ``state`` output.
"""
