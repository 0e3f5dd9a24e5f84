"""Training and evaluating the DQN tuner on a discrete tuning env, and its curves.

The env is given (:mod:`cathlab.training` builds ``cathlab/PidTuningDiscrete-v0`` from a
scenario and a :class:`~tuner.drl.config.DrlConfig`); this module only needs its Gymnasium API
and its public attributes (``discrete``, ``episode_steps``, ``bounds``, ``zero_first``, the
ones :class:`~tuner.drl.spec.EnvSpec` reads).

:func:`train` runs the paper's episodic loop (base gains drawn uniformly within the bounds at
every reset, setpoint 0 for the first ``zero_first`` turns, Eq. 8-9 reward: all the env's) with
a tqdm bar, and returns the agent and one metrics dict per episode:

=================================  ===========================================================
key                                meaning
=================================  ===========================================================
``episode``                        index (0-based)
``steps``                          tuning steps taken (fewer than ``steps`` if it went unstable
                                   or the ``env_steps`` budget ran out)
``env_steps``                      cumulative env steps after this episode
``total_reward``, ``mean_reward``  sum and mean of the step rewards
``final_error_mm``                 \\|error\\| at the end of the episode's last window
``mean_last10_final_error_mm``     mean \\|final error\\| of the episode's last ten windows
``epsilon``                        exploration probability at the end of the episode
``loss``                           mean TD loss of its gradient steps (``None`` before learning)
``terminated``                     the episode ended unstable
``gains``                          the gains commanded last, ``[kp, ki, kd]``
=================================  ===========================================================

Everything is seeded (network init, exploration, replay sampling, env resets), training runs on
``config.torch_threads`` CPU threads (restored afterwards), and no wall-clock value enters the
metrics: the same seed gives identical weights and metrics.

:func:`evaluate` measures a policy on held-out setpoints (another env seed): the mean
\\|final error\\| of every tracking window (the zero-setpoint turns excluded), greedy actions,
starting from the paper's base gains by default. An episode that goes unstable counts its
remaining windows at ``error_limit_mm``.

Example:
    >>> from cathlab.training import make_env
    >>> cfg = DrlConfig(lstm_hidden=8, dense_units=(8, 8, 8), zero_first=1, episodes=2, steps=3)
    >>> agent, metrics = train(cfg, make_env(cfg, {"period_s": 0.1}), seed=0, progress=False)
    >>> [m["steps"] for m in metrics], metrics[-1]["env_steps"]
    ([3, 3], 6)
    >>> from dataclasses import replace
    >>> _, m = train(replace(cfg, env_steps=5), make_env(cfg, {"period_s": 0.1}), seed=0,
    ...              progress=False)                # a budget in env steps: 3 + 2
    >>> [r["steps"] for r in m], m[-1]["env_steps"]
    ([3, 2], 5)
    >>> r = evaluate(agent, make_env(cfg, {"period_s": 0.1}, base_gains="paper"), seed=1, episodes=1)
    >>> r.n_windows
    2
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from tqdm.auto import tqdm

from slave import GainBounds
from tuner.drl.agent import DqnAgent
from tuner.drl.config import DrlConfig
from tuner.drl.policy import Policy
from tuner.drl.spec import EnvSpec
from tuner.drl.teacher import max_env_steps, teach

#: ``callback(episode_index, episode_metrics, agent)``; returning ``False`` stops training.
Callback = Callable[[int, dict, DqnAgent], "bool | None"]


def check_env(config: DrlConfig, env: Any, *, evaluation: bool = False) -> None:
    """Refuse an env that does not match ``config``: discrete actions, the config's gain bounds,
    ``steps`` tuning turns and ``zero_first`` (and, for training, its base-gain draw)."""
    want = {"discrete": True, "episode_steps": config.steps,
            "bounds": GainBounds(*config.gain_bounds), "zero_first": config.zero_first,
            "features": config.features, "actions": config.actions, "reward": config.reward}
    if not evaluation:
        want["base_gains"] = config.base_gains
    got_of = {"actions": lambda: env.rule.actions, "reward": lambda: env.reward_params.kind}
    for key, value in want.items():
        got = got_of[key]() if key in got_of else getattr(env, key, None)
        if got != value:
            raise ValueError(f"env.{key} = {got!r} disagrees with the DRL config ({value!r}): "
                             "build the env from the config (cathlab.training.make_env)")


def train(
    config: DrlConfig,
    env: Any,
    *,
    seed: int,
    progress: bool = True,
    callback: Callback | None = None,
    agent: DqnAgent | None = None,
) -> tuple[DqnAgent, list[dict[str, Any]]]:
    """Train a DQN tuner for ``config.episodes`` episodes on ``env`` (built for ``config``:
    :func:`check_env`), or until it has taken ``config.env_steps`` env steps when that is set
    (the last episode cut at the budget, like a truncated one). ``agent`` continues a given
    agent (its replay, schedule and weights: fine-tuning) instead of a new one; its budget
    counts from where it stands. A new agent whose config has ``teacher_draws`` is taught
    first (:func:`tuner.drl.teacher.teach`: demonstrations and pre-training, their env steps
    in ``agent.teacher``, not in the budget); a given agent never is. Returns ``(agent,
    per-episode metrics)``."""
    check_env(config, env)
    spec = EnvSpec.from_env(env)
    teacher = agent is None and config.teacher_draws > 0
    if agent is None:
        agent = DqnAgent(config, spec, seed=seed)
    elif agent.spec.acting_diff(spec):
        raise ValueError(f"env differs from the agent's (env, agent): {spec.acting_diff(agent.spec)}")
    state = agent.new_state()
    metrics: list[dict[str, Any]] = []
    threads = torch.get_num_threads()
    torch.set_num_threads(config.torch_threads)
    budget = config.env_steps or math.inf  # env steps this run may take
    start = agent.steps
    bar = tqdm(total=min(config.episodes * config.steps, budget), disable=not progress,
               desc="train drl", unit="step", leave=False, dynamic_ncols=True)
    try:
        if teacher:  # a new agent with a teacher: demonstrations and pre-training first
            with tqdm(total=max_env_steps(config), disable=not progress,
                      desc="teacher", unit="step", leave=False, dynamic_ncols=True) as tbar:
                teach(agent, env, seed=seed, progress=tbar)
        for ep in range(config.episodes):
            if agent.steps - start >= budget:
                break
            obs, info = env.reset(seed=seed if ep == 0 else None)
            state.begin(obs, info["gains"])
            rewards: list[float] = []
            finals: list[float] = []
            losses: list[float] = []
            terminated = False
            for _ in range(config.steps):
                s, m = state.stack(), state.mask()
                a = agent.act(s, m, epsilon=agent.epsilon)
                obs, r, terminated, truncated, info = env.step(a)
                state.observe(a, obs)
                loss = agent.observe(s, a, r, state.stack(), terminated, state.mask())
                if loss is not None:
                    losses.append(loss)
                rewards.append(float(r))
                finals.append(float(info["final_error_mm"]))
                if terminated or truncated or agent.steps - start >= budget:
                    break
            agent.end_episode()  # a truncated episode's pending n-step transitions
            bar.update(len(rewards))
            row = {
                "episode": ep,
                "steps": len(rewards),
                "env_steps": agent.steps,
                "total_reward": float(sum(rewards)),
                "mean_reward": float(np.mean(rewards)),
                "final_error_mm": finals[-1],
                "mean_last10_final_error_mm": float(np.mean(finals[-10:])),
                "epsilon": agent.epsilon,
                "loss": float(np.mean(losses)) if losses else None,
                "terminated": bool(terminated),
                "gains": list(state.gains.as_tuple()),
            }
            metrics.append(row)
            bar.set_postfix(reward=f"{row['total_reward']:.1f}",
                            err=f"{row['mean_last10_final_error_mm']:.4f}mm", refresh=False)
            if callback is not None and callback(ep, row, agent) is False:
                break
    finally:
        bar.close()
        torch.set_num_threads(threads)
    return agent, metrics


# -- evaluation ------------------------------------------------------------------------------------
class Chooser(Protocol):
    """Picks actions during an evaluation rollout."""

    def begin(self, obs: np.ndarray, info: dict) -> None: ...

    def act(self, obs: np.ndarray) -> Any: ...

    def after(self, action: Any, obs: np.ndarray) -> None: ...


class GreedyChooser:
    """Greedy actions of one of our policies (window + bounding actor as in training)."""

    def __init__(self, policy: Policy | DqnAgent) -> None:
        self.policy = policy
        self.state = policy.new_state()

    def begin(self, obs: np.ndarray, info: dict) -> None:
        self.state.begin(obs, info["gains"])

    def act(self, obs: np.ndarray) -> int:
        return self.policy.greedy(self.state.stack(), self.state.mask())

    def after(self, action: Any, obs: np.ndarray) -> None:
        self.state.observe(int(action), obs)


class FunctionChooser:
    """Actions of a stateless function of the observation (e.g. an SB3 model's ``predict``);
    ``None`` keeps the gains (discrete action 0, or zeros for a continuous env)."""

    def __init__(self, fn: Callable[[np.ndarray], Any] | None, *, discrete: bool = True) -> None:
        self.fn = fn
        self.keep = 0 if discrete else np.zeros(3, dtype=np.float32)

    def begin(self, obs: np.ndarray, info: dict) -> None:
        pass

    def act(self, obs: np.ndarray) -> Any:
        return self.keep if self.fn is None else self.fn(obs)

    def after(self, action: Any, obs: np.ndarray) -> None:
        pass


@dataclass
class EvalResult:
    """Final errors of the tracking windows of an evaluation (mm)."""

    errors_mm: np.ndarray = field(repr=False)
    episode_means_mm: list[float]
    unstable_episodes: int
    final_gains: list[tuple[float, float, float]]

    @property
    def mean_mm(self) -> float:
        return float(np.mean(self.errors_mm))

    @property
    def std_mm(self) -> float:
        return float(np.std(self.errors_mm))

    @property
    def n_windows(self) -> int:
        return int(self.errors_mm.size)


def rollout_final_errors(env: Any, chooser: Chooser, *, seed: int, episodes: int,
                         skip: int) -> EvalResult:
    """Run ``episodes`` episodes (the first reset with ``seed``) and collect the final errors of
    the windows after the first ``skip`` (the zero-setpoint turns)."""
    errors: list[float] = []
    means: list[float] = []
    gains: list[tuple[float, float, float]] = []
    unstable = 0
    zero_first = min(int(skip), env.episode_steps)
    for ep in range(episodes):
        obs, info = env.reset(seed=seed if ep == 0 else None)
        chooser.begin(obs, info)
        ep_err: list[float] = []
        for t in range(env.episode_steps):
            a = chooser.act(obs)
            obs, _, terminated, truncated, info = env.step(a)
            chooser.after(a, obs)
            if t >= zero_first:
                ep_err.append(float(info["final_error_mm"]))
            if terminated:
                unstable += 1
                ep_err += [env.error_limit_mm] * (env.episode_steps - max(t + 1, zero_first))
                break
            if truncated:
                break
        errors += ep_err
        means.append(float(np.mean(ep_err)) if ep_err else math.nan)
        gains.append(env.gains.as_tuple())
    return EvalResult(np.asarray(errors, dtype=np.float64), means, unstable, gains)


def evaluate(policy: Policy | DqnAgent | None, env: Any, *, seed: int, episodes: int = 3,
             config: DrlConfig | None = None) -> EvalResult:
    """Greedy rollouts of ``policy`` (``None``: keep the start gains) on ``env``, held-out
    setpoints by ``seed``; the env must be built for the policy's config (its start gains may
    differ: evaluation usually starts from the paper's base gains) and match its spec.

    Example:
        >>> from cathlab.training import make_env
        >>> cfg = DrlConfig(zero_first=2, steps=4)
        >>> r = evaluate(None, make_env(cfg, {"period_s": 0.1}, base_gains="paper"), seed=5,
        ...              episodes=1, config=cfg)
        >>> r.n_windows, [round(g, 9) for g in r.final_gains[0]]
        (2, [1.0, 1.0, 0.01])
    """
    if policy is not None:
        config = policy.config
    config = config or DrlConfig()
    check_env(replace(config, steps=env.episode_steps), env, evaluation=True)
    if policy is None:
        chooser: Chooser = FunctionChooser(None)
    else:
        diff = EnvSpec.from_env(env).acting_diff(policy.spec)
        if diff:
            raise ValueError(f"evaluation env differs from the policy's (env, policy): {diff}")
        chooser = GreedyChooser(policy)
    return rollout_final_errors(env, chooser, seed=seed, episodes=episodes, skip=config.zero_first)


# -- curves ----------------------------------------------------------------------------------------
def save_curves(metrics: list[dict[str, Any]], path_png: str | Path, *, title: str | None = None,
                ) -> Path:
    """Fig. 4 analogues as one PNG: steps, total reward and mean step reward per episode, and the
    final error per episode with the mean of its last ten windows (log scale).

    Example:
        >>> import tempfile, pathlib
        >>> m = [{"steps": 3, "total_reward": -1.0, "mean_reward": -0.3, "final_error_mm": 0.01,
        ...       "mean_last10_final_error_mm": 0.02, "epsilon": 0.5}]
        >>> save_curves(m, pathlib.Path(tempfile.mkdtemp()) / "c.png").stat().st_size > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    if not metrics:
        raise ValueError("save_curves([]): no episodes to draw")
    ep = np.arange(1, len(metrics) + 1)
    col = {k: np.array([np.nan if m.get(k) is None else m[k] for m in metrics], dtype=float)
           for k in ("steps", "total_reward", "mean_reward", "final_error_mm",
                     "mean_last10_final_error_mm", "epsilon")}
    fig = Figure(figsize=(11, 7), layout="constrained")
    ax = fig.subplots(2, 2)
    ax[0, 0].bar(ep, col["steps"], color="tab:gray")
    ax[0, 0].set(title="(a) steps per episode", xlabel="episode", ylabel="steps")
    ax[0, 1].plot(ep, col["total_reward"], "o-", color="tab:blue")
    ax[0, 1].set(title="(b) total reward per episode", xlabel="episode", ylabel="total reward")
    ax[1, 0].plot(ep, col["mean_reward"], "o-", color="tab:green", label="mean step reward")
    twin = ax[1, 0].twinx()
    twin.plot(ep, col["epsilon"], "--", color="tab:orange", label="epsilon")
    twin.set_ylabel("epsilon")
    twin.set_ylim(0, 1.05)
    ax[1, 0].set(title="(c) mean reward per step", xlabel="episode", ylabel="mean reward")
    ax[1, 0].legend(loc="lower right")
    floor = 1e-5  # an exact zero cannot be drawn on a log axis
    ax[1, 1].semilogy(ep, np.maximum(col["final_error_mm"], floor), "o-", label="final error")
    ax[1, 1].semilogy(ep, np.maximum(col["mean_last10_final_error_mm"], floor), "s-",
                      label="mean of last ten windows")
    ax[1, 1].set(title="(d) final error per episode", xlabel="episode", ylabel="|error| (mm)")
    ax[1, 1].legend()
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    for a in ax.flat:
        a.grid(alpha=0.3)
        # Episodes are whole numbers: integer ticks only, never an offset like "+1e3".
        a.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
        a.set_xlim(0.5, len(metrics) + 0.5)
    for a in (ax[0, 0], ax[0, 1], ax[1, 0], twin):
        fmt = ScalarFormatter(useOffset=False)
        fmt.set_scientific(False)
        a.yaxis.set_major_formatter(fmt)
    ax[0, 0].yaxis.set_major_locator(MaxNLocator(integer=True))  # steps are counts too
    if title:
        fig.suptitle(title)
    path = Path(path_png)
    fig.savefig(path, dpi=110)
    return path
