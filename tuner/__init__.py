"""Gain tuners behind one interface: fixed, Ziegler-Nichols, offline-optimal, fuzzy and the
paper's DRL agent; the tuner node that runs one behind a bus; the tuning MDP's gain rule and
features (the env itself runs on the lockstep runner, in :mod:`cathlab.env`)."""

from tuner.base import FixedTuner, Tuner, TuningObservation, known_tuners, make_tuner, register
from tuner.fuzzy import FuzzyTuner
from tuner.optimal import OptimalTuner
from tuner.zn import ZieglerNicholsTuner

register(ZieglerNicholsTuner.name, ZieglerNicholsTuner)
register(OptimalTuner.name, OptimalTuner)
register(FuzzyTuner.name, FuzzyTuner)

__all__ = [
    "FixedTuner",
    "FuzzyTuner",
    "OptimalTuner",
    "Tuner",
    "TuningObservation",
    "ZieglerNicholsTuner",
    "known_tuners",
    "make_tuner",
    "register",
]


# The DRL tuner: importing it is cheap (torch loads only when a policy file is read).
from tuner.drl.tuner import DrlTuner  # noqa: E402

register(DrlTuner.name, DrlTuner)
