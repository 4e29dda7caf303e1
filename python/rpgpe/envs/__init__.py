"""Example environments for the Python SDK.

* ``lq``: a port of the C++ lq environment that computes the same bits
  (``rpgpe.envs.lq.Lq``), and ``LqNumpyExp``, which differs in the last bit.
* ``pendulum``: pendulum swing-up (Gymnasium's Pendulum-v1 dynamics).
* ``cartpole``: a port of the C++ example plugin (examples/plugins/cartpole)
  that computes the same bits (the plugin's fingerprint); ``CARTPOLE_DISCRETE``,
  Gymnasium CartPole-v1's Discrete(2) actions, the port of cartpole_discrete.so.
* ``mountain_car_continuous``: a faithful stand-in for Gymnasium's
  MountainCarContinuous-v0 (Gymnasium is not installable here), and its descriptor
  ``MOUNTAIN_CAR_CONTINUOUS`` (action bounds declared), one build with the plugin
  examples/plugins/mountain_car_continuous.
"""

from rpgpe.envs.cartpole import CARTPOLE, CARTPOLE_DISCRETE, CartPole, CartPoleDiscrete
from rpgpe.envs.lq import LQ, LQ_NUMPY_EXP, Lq, LqNumpyExp
from rpgpe.envs.mountain_car_continuous import MOUNTAIN_CAR_CONTINUOUS, MountainCarContinuous
from rpgpe.envs.pendulum import PENDULUM, Pendulum

__all__ = ["CartPole", "CARTPOLE", "CartPoleDiscrete", "CARTPOLE_DISCRETE", "Lq", "LqNumpyExp",
           "LQ", "LQ_NUMPY_EXP", "MountainCarContinuous", "MOUNTAIN_CAR_CONTINUOUS", "Pendulum",
           "PENDULUM"]
