"""Gain tuners behind one interface: fixed, Ziegler-Nichols, offline-optimal (fuzzy, DRL follow)."""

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


def _register_envs() -> None:
    """Register the Gymnasium envs (lazy entry points: tuner.env is imported by gym.make)."""
    import gymnasium

    for env_id, kwargs in (("cathlab/PidTuning-v0", {}),
                           ("cathlab/PidTuningDiscrete-v0", {"discrete": True})):
        if env_id not in gymnasium.registry:  # importing twice (or reloading) must not warn
            gymnasium.register(id=env_id, entry_point="tuner.env:PidTuningEnv", kwargs=kwargs)


_register_envs()

# The DRL tuner: importing it is cheap (torch loads only when a policy file is read).
from tuner.drl.tuner import DrlTuner  # noqa: E402

register(DrlTuner.name, DrlTuner)
