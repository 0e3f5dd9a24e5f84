"""The part of the tuning env a trained policy depends on, recorded with it.

A policy is only meaningful with the observation scale, gain bounds, action step, tuning
period and reward it was trained with. :class:`EnvSpec` reads them from a tuning env (the
public attributes of :class:`cathlab.env.PidTuningEnv`), travels in the policy file, and lets
a live tuner compute the same observation (:func:`tuner.features.features_from_observation`)
and - when it keeps learning online - the same reward (:class:`tuner.features.RewardParams`).

Example:
    >>> from cathlab.env import PidTuningEnv
    >>> env = PidTuningEnv(period_s=0.2, episode_steps=2, discrete=True)
    >>> spec = EnvSpec.from_env(env)
    >>> spec.period_s, spec.gain_bounds, spec.discrete_factor
    (0.2, (0.01, 1.0), 1.25)
    >>> EnvSpec.from_dict(spec.to_dict()) == spec
    True
    >>> import numpy as np
    >>> spec.reward(np.full(10, 3.0))          # |error| > error_limit_mm: unstable
    (-10.0, True)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from slave import GainBounds
from tuner.actions import ACTION_SETS
from tuner.base import TuningObservation
from tuner.features import (
    FEATURE_SETS,
    MIN_STEP_MM,
    REWARD_KINDS,
    RewardParams,
    features_from_observation,
    window_features,
)

#: The spec fields that change what a policy observes or commands.
ACTING_FIELDS = ("period_s", "gain_bounds", "discrete_factor", "error_scale_mm", "min_step_mm",
                 "features", "actions")
#: The spec fields that are names, not numbers.
_TEXT_FIELDS = ("features", "actions", "reward_kind")


@dataclass(frozen=True)
class EnvSpec:
    """What a policy needs to know about the env it was trained in (mm, s)."""

    period_s: float
    gain_bounds: tuple[float, float]
    discrete_factor: float
    error_scale_mm: float
    min_step_mm: float
    epsilon_mm: float
    sigma_mm: float
    fast_conv_fraction: float
    error_limit_mm: float
    unstable_reward: float
    #: The observation layout (:data:`tuner.features.FEATURE_SETS`), the discrete action set
    #: (:data:`tuner.actions.ACTION_SETS`) and the reward kind.
    features: str = "paper"
    actions: str = "paper"
    reward_kind: str = "paper"

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain_bounds", tuple(float(v) for v in self.gain_bounds))
        for name, allowed in (("features", FEATURE_SETS), ("actions", ACTION_SETS),
                              ("reward_kind", REWARD_KINDS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"EnvSpec.{name} = {getattr(self, name)!r}: expected one of "
                                 f"{', '.join(allowed)}")
        for f in fields(self):
            if f.name in _TEXT_FIELDS:
                continue
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                       for x in vals):
                raise ValueError(f"EnvSpec.{f.name} = {v!r}: expected finite numbers")
        GainBounds(*self.gain_bounds)  # validates lo < hi
        if not self.gain_bounds[0] > 0:
            raise ValueError(f"EnvSpec.gain_bounds = {self.gain_bounds!r}: expected lo > 0")
        self.reward_params  # noqa: B018 (validates the reward's parameters)

    @classmethod
    def from_env(cls, env: Any) -> EnvSpec:
        """The spec of a tuning env (its public attributes)."""
        rp = env.reward_params
        return cls(
            period_s=float(env.period_s),
            gain_bounds=(float(env.bounds.lo), float(env.bounds.hi)),
            discrete_factor=float(env.discrete_factor),
            error_scale_mm=float(env.error_scale_mm),
            min_step_mm=float(MIN_STEP_MM),
            epsilon_mm=float(rp.epsilon_mm),
            sigma_mm=float(rp.sigma_mm),
            fast_conv_fraction=float(rp.fast_conv_fraction),
            error_limit_mm=float(env.error_limit_mm),
            unstable_reward=float(env.unstable_reward),
            features=env.features,
            actions=env.rule.actions,
            reward_kind=rp.kind,
        )

    @property
    def bounds(self) -> GainBounds:
        return GainBounds(*self.gain_bounds)

    @property
    def reward_params(self) -> RewardParams:
        return RewardParams(self.epsilon_mm, self.sigma_mm, self.fast_conv_fraction,
                            self.reward_kind)

    @property
    def n_features(self) -> int:
        return len(FEATURE_SETS[self.features])

    @property
    def n_actions(self) -> int:
        return len(ACTION_SETS[self.actions])

    def observe(self, obs: TuningObservation) -> np.ndarray:
        """The observation vector of a live window, as the env computes it."""
        return features_from_observation(obs, self.bounds, scale_mm=self.error_scale_mm,
                                         min_step_mm=self.min_step_mm, features=self.features)

    def start_observation(self, gains: Any, *, loop: bool = False) -> np.ndarray:
        """The observation of the reset: an all-zero window at the start gains (``loop``: the PID
        sits beside the master, for the ``"adaptive-loop"`` set's flag)."""
        return window_features(np.zeros(2), 0.0, gains, self.bounds, scale_mm=self.error_scale_mm,
                               min_step_mm=self.min_step_mm, features=self.features, loop=loop)

    def reward(self, errors_mm: np.ndarray) -> tuple[float, bool]:
        """``(reward, unstable)`` of a window, as the env scores it: the Eq. 8-9 reward, or
        ``unstable_reward`` when the error is non-finite or leaves ``error_limit_mm``."""
        e = np.asarray(errors_mm, dtype=np.float64)
        final = float(e[-1])
        if not (math.isfinite(final) and bool(np.all(np.abs(e) <= self.error_limit_mm))):
            return self.unstable_reward, True
        return self.reward_params.reward(e)[0], False

    def acting_diff(self, other: EnvSpec) -> dict[str, tuple[Any, Any]]:
        """Fields that change how a policy *acts* (observation, action rule, period) and differ
        from ``other``'s, as ``{name: (self's, other's)}``; reward fields only matter to learning.

        Example:
            >>> a = EnvSpec(1.0, (0.01, 1.0), 1.25, 0.1, 0.005, 0.005, 0.05, 0.8, 2.0, -500.0)
            >>> from dataclasses import replace
            >>> a.acting_diff(replace(a, unstable_reward=-1.0)), a.acting_diff(replace(a, period_s=0.5))
            ({}, {'period_s': (1.0, 0.5)})
        """
        return {k: (getattr(self, k), getattr(other, k)) for k in ACTING_FIELDS
                if getattr(self, k) != getattr(other, k)}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["gain_bounds"] = list(self.gain_bounds)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvSpec:
        """The spec of :meth:`to_dict`; missing or unknown keys raise ``ValueError``."""
        if not isinstance(data, dict):
            raise ValueError(f"EnvSpec data = {data!r}: expected a dict")
        names = {f.name for f in fields(cls)}
        data = {**{k: "paper" for k in _TEXT_FIELDS}, **data}  # files written before the sets
        if set(data) != names:
            raise ValueError(f"EnvSpec: missing keys {sorted(names - set(data))}, unknown keys "
                             f"{sorted(set(data) - names)}")
        return cls(**data)
