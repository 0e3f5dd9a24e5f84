"""Training and evaluating the DQN tuner on a scenario: the env built for a DRL config.

:mod:`tuner.drl.train` holds the training loop and the evaluation rollouts for any tuning env;
this module builds that env - ``cathlab/PidTuningDiscrete-v0`` (:class:`cathlab.env.PidTuningEnv`)
on the lockstep runner - from a :class:`~tuner.drl.config.DrlConfig` plus env arguments (a
scenario, plant, period, setpoint distribution, reward widths, network...).

Example:
    >>> cfg = DrlConfig(lstm_hidden=8, dense_units=(8, 8, 8), zero_first=1)
    >>> agent, metrics = train(cfg, {"period_s": 0.1}, seed=0, episodes=2, steps=3, progress=False)
    >>> [m["steps"] for m in metrics], metrics[-1]["env_steps"]
    ([3, 3], 6)
    >>> evaluate(agent, {"period_s": 0.1}, seed=1, episodes=1, steps=3).n_windows
    2
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from cathlab.env import PidTuningEnv
from cathlab.scenario import Scenario
from slave import GainBounds, Gains
from tuner.drl import train as drl_train
from tuner.drl.agent import DqnAgent
from tuner.drl.config import DrlConfig
from tuner.drl.policy import Policy, jsonable

#: Env arguments the DRL config decides (an env argument given too must agree).
_MANAGED = ("discrete", "episode_steps", "bounds", "base_gains", "zero_first", "features",
            "actions", "reward", "shield")


def make_env(config: DrlConfig, env_kwargs: Mapping[str, Any] | None = None, *,
             steps: int | None = None, base_gains: str | Gains | None = None) -> PidTuningEnv:
    """The discrete tuning env for ``config`` (bounds, steps, zero_first, base gains) with
    ``env_kwargs`` (:class:`~cathlab.env.PidTuningEnv` arguments, ``scenario`` among them) for
    everything else.

    Example:
        >>> env = make_env(DrlConfig(), {"period_s": 0.5}, steps=4)
        >>> env.episode_steps, env.action_space
        (4, Discrete(7))
    """
    kw = dict(env_kwargs or {})
    want = {
        "discrete": True,
        "episode_steps": config.steps if steps is None else steps,
        "bounds": GainBounds(*config.gain_bounds),
        "base_gains": config.base_gains if base_gains is None else base_gains,
        "zero_first": config.zero_first,
        "features": config.features,
        "actions": config.actions,
        "reward": config.reward,
        "shield": config.shield,
    }
    for key in _MANAGED:
        if key in kw and kw[key] != want[key] and not (key == "base_gains" and base_gains is not None):
            raise ValueError(f"env_kwargs[{key!r}] = {kw[key]!r} disagrees with the DRL config "
                             f"({want[key]!r}): set it in DrlConfig (or train's steps=) instead")
        kw.pop(key, None)
    return PidTuningEnv(**want, **kw)


def from_scenario(scenario: Scenario, config: DrlConfig | None = None,
                  ) -> tuple[DrlConfig, dict[str, Any]]:
    """``(config, env_kwargs)`` for training on ``scenario``: its plant, controller, network,
    tuning period and bounds; a ``gaussian`` setpoint table's ``count`` (-> steps per episode)
    and ``zero_first``; ``[train] base_gains`` when set. Other config fields come from
    ``config``.

    Example:
        >>> from cathlab.scenario import load_scenario_text
        >>> s = load_scenario_text('[setpoints]\\nkind = "gaussian"\\ncount = 50\\n')
        >>> cfg, kw = from_scenario(s)
        >>> cfg.steps, cfg.gain_bounds, sorted(kw)
        (50, (0.01, 1.0), ['scenario'])
    """
    config = config or DrlConfig()
    env = PidTuningEnv(scenario)  # reads the scenario's tables as training will (no episode yet)
    b = env.bounds
    cfg = replace(config, gain_bounds=(b.lo, b.hi), steps=env.episode_steps,
                  zero_first=env.zero_first)
    if scenario.train is not None and scenario.train.base_gains is not None:
        cfg = replace(cfg, base_gains=scenario.train.base_gains)  # [train] overrides the agent
    return cfg, {"scenario": scenario}


def _check_env_kwargs(env_kwargs: Any) -> dict[str, Any]:
    if not isinstance(env_kwargs, Mapping):
        raise TypeError(f"env_kwargs = {env_kwargs!r}: expected a mapping of PidTuningEnv arguments")
    return dict(env_kwargs)


def train(config: DrlConfig | None = None, env_kwargs: Mapping[str, Any] | None = None, *,
          seed: int, episodes: int | None = None, steps: int | None = None,
          progress: bool = True, callback: drl_train.Callback | None = None,
          agent: DqnAgent | None = None) -> tuple[DqnAgent, list[dict[str, Any]]]:
    """Train a DQN tuner (``episodes``/``steps`` override the config's; the returned agent's
    config records what was run) on the env of ``env_kwargs``; ``agent`` fine-tunes a trained
    one. Returns ``(agent, per-episode metrics)``."""
    config = config or DrlConfig()
    kw = _check_env_kwargs(env_kwargs or {})
    config = replace(config, episodes=config.episodes if episodes is None else episodes,
                     steps=config.steps if steps is None else steps)
    env = make_env(config, kw)
    try:
        agent, metrics = drl_train.train(config, env, seed=seed, progress=progress,
                                         callback=callback, agent=agent)
    finally:
        env.close()
    agent.env_kwargs = jsonable(kw)
    return agent, metrics


def fine_tune_agent(policy: Policy, config: DrlConfig, *, seed: int) -> DqnAgent:
    """An agent that continues ``policy`` (episodic policy transfer): its weights, a fresh
    optimiser and replay, exploration at the config's final rate and learning from the first
    minibatch on. ``config`` (from :func:`from_scenario` with the policy's config) must act as
    the policy does; a different architecture or action set raises ``ValueError``."""
    diff = {k: (getattr(policy.config, k), getattr(config, k))
            for k in ("features", "actions", "window", "lstm_hidden", "dense_units", "dueling",
                      "gain_bounds")
            if getattr(policy.config, k) != getattr(config, k)}
    if diff:
        raise ValueError(f"the scenario changes what the policy acts on (policy, scenario): {diff}")
    agent = policy.to_agent(seed=seed)
    agent.config = replace(agent.config, learning_starts=agent.config.batch_size,
                           episodes=config.episodes, steps=config.steps)
    return agent


def evaluate(policy: Policy | DqnAgent | None, env_kwargs: Mapping[str, Any] | None = None, *,
             seed: int, episodes: int = 3, steps: int | None = None,
             base_gains: str | Gains = "paper", config: DrlConfig | None = None
             ) -> drl_train.EvalResult:
    """Greedy rollouts of ``policy`` (``None``: keep the start gains) on held-out setpoints,
    from ``base_gains`` (default the paper's, clipped into the bounds)."""
    config = policy.config if policy is not None else (config or DrlConfig())
    env = make_env(config, _check_env_kwargs(env_kwargs or {}), steps=steps, base_gains=base_gains)
    try:
        return drl_train.evaluate(policy, env, seed=seed, episodes=episodes, config=config)
    finally:
        env.close()


__all__ = ["evaluate", "fine_tune_agent", "from_scenario", "make_env", "train"]
