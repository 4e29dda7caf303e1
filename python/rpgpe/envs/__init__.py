"""Example environments for the Python SDK.

* ``lq``: a port of the C++ lq environment that computes the same bits
  (``rpgpe.envs.lq.Lq``), and ``LqNumpyExp``, which differs in the last bit.
* ``pendulum``: pendulum swing-up (Gymnasium's Pendulum-v1 dynamics).
* ``cartpole``: a port of the C++ example plugin (examples/plugins/cartpole)
  that computes the same bits (the plugin's fingerprint).
* ``mountain_car_continuous``: a faithful stand-in for Gymnasium's
  MountainCarContinuous-v0 (Gymnasium is not installable here).
"""

from rpgpe.envs.cartpole import CARTPOLE, CartPole
from rpgpe.envs.lq import LQ, LQ_NUMPY_EXP, Lq, LqNumpyExp
from rpgpe.envs.mountain_car_continuous import MountainCarContinuous
from rpgpe.envs.pendulum import PENDULUM, Pendulum

__all__ = ["CartPole", "CARTPOLE", "Lq", "LqNumpyExp", "LQ", "LQ_NUMPY_EXP",
           "MountainCarContinuous", "Pendulum", "PENDULUM"]
