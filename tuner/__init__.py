"""Gain tuners behind one interface (fixed now; Ziegler-Nichols, fuzzy, optimal and DRL follow)."""

from tuner.base import FixedTuner, Tuner, TuningObservation, known_tuners, make_tuner

__all__ = ["FixedTuner", "Tuner", "TuningObservation", "known_tuners", "make_tuner"]
