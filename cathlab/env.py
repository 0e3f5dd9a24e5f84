"""The Gymnasium environment of the paper's DRL-PID, on the lockstep runner: one step is one
tuning period, and the agent sits in the tuner's slot.

``PidTuningEnv`` builds a scenario's stack (:func:`cathlab.stack.build_stack`: master, tuner,
slave and probe nodes over a bus, with the scenario's channels and topology) and steps it on
:class:`cathlab.lockstep.Lockstep`. The agent's gains go out as the tuner node's Gains messages
through the ``tuner_to_slave`` channel; it observes what the tuner node receives through
``slave_to_tuner``. So training sees the same slave node, safety supervisor, channel models and
wire encoding as a deployed tuner. Registered on ``import cathlab`` as ``cathlab/PidTuning-v0``
(continuous) and ``cathlab/PidTuningDiscrete-v0`` (``discrete=True``).

The MDP (our reading of Omisore et al.; docs/ENV.md gives every choice and why):

* **Episode**: ``episode_steps`` tuning periods of ``period_s``; setpoints ~ N(mean, std) mm,
  one per period, the first ``zero_first`` at 0. ``truncated`` at the last step.
* **Actions**: :class:`tuner.actions.GainRule` (log-scale steps clipped into ``bounds``):
  ``Box(-1, 1, (3,))``, or ``Discrete(7)`` (keep, one gain up/down by ``discrete_factor``;
  ``actions="coarse"`` adds steps of three factors: ``Discrete(13)``).
* **Observation**: :func:`tuner.features.features_from_observation` of the tuner node's window
  (the states of the period, at the slave's ``network.state_hz``; ``samples_per_step`` of
  them): the paper's 11 features, or ``features="adaptive"``'s 15 (settling, oscillation, the
  link's latency and loss). A period in which no state reached the tuner repeats the last
  observation.
* **Reward**: :class:`tuner.features.RewardParams` (Eq. 8-9; ``reward="log"`` adds a log-error
  term) of the operator's error over the period, measured by the stack's probe (undelayed: the
  designer's signal, not a message).
* **Shield** (``shield=True``): :mod:`tuner.shield` backs the gains off between decisions
  when the loop diverges; the next action steps from the backed-off gains.
* **Termination**: ``|error| > error_limit_mm`` or a non-finite error ends the episode with
  ``unstable_reward`` (default ``-5 * episode_steps``).
* **Domain randomisation**: with a ``[train]`` table (:mod:`cathlab.scenario.train`) each
  episode draws its plant, setpoint amplitude and network (``randomize=False`` turns it off,
  for evaluation); ``env.last_draw`` says what was drawn.
* **Impairments**: the scenario's ``[network]`` tables, per direction and topology. Two
  shorthands add whole tuning periods of delay: ``action_delay_steps = k`` on the gains
  (``tuner_to_slave``), ``obs_delay_steps = k`` on the tuner's state feed (``slave_to_tuner``).
* **Reset options**: ``reset(options={"draw": d})`` runs the episode on a given
  :class:`~cathlab.scenario.train.Draw` instead of drawing one (the same plant and link for
  another episode: the DQN's teacher probes gain sets on it); ``{"zero_first": k}`` holds the
  setpoint at 0 for ``k`` turns in this episode only. Any other key raises ``ValueError``.
* **Seeds**: ``reset(seed=s)`` runs the episode exactly as ``cathlab run`` runs the scenario
  with seed ``s`` (setpoints, sensor noise, channels); ``reset()`` draws a new episode seed.
  ``trace=True`` keeps the per-tick carriage position (:meth:`PidTuningEnv.trajectory`).

Example:
    >>> env = PidTuningEnv(period_s=0.2, episode_steps=3, zero_first=0, base_gains="paper")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space, env.samples_per_step
    ((11,), Box(-1.0, 1.0, (3,), float32), 20)
    >>> obs, r, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
    >>> sorted(info)[:3], terminated
    (['commanded_gains', 'errors_mm', 'fast_conv'], False)
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cathlab.lockstep import Lockstep, Trace
from cathlab.scenario import Scenario, apply_draw, load_scenario_data
from cathlab.scenario.train import Draw
from cathlab.stack import Stack, build_stack
from net import Impairments
from sim import PlantParams
from slave import BASE_GAINS, ControllerConfig, GainBounds, Gains
from tuner.actions import GainRule
from tuner.base import Tuner, TuningObservation
from tuner.features import (
    CLIP,
    FEATURE_SETS,
    MIN_STEP_MM,
    SCALE_MM,
    RewardParams,
    features_from_observation,
)
from tuner.shield import Shield, ShieldConfig

BASE_GAIN_CHOICES = ("random", "log-uniform", "paper", "mixed")


def _positive(name: str, value: Any, *, unit: str = "", integer: bool = False,
              allow_zero: bool = False) -> Any:
    ok_type = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float))
    ok = (ok_type and not isinstance(value, bool) and math.isfinite(value)
          and (value >= 0 if allow_zero else value > 0))
    if not ok:
        kind = "an integer" if integer else "a finite number"
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} = {value!r}: expected {kind} {rel} {unit}".rstrip())
    return value


class AgentSlot(Tuner):
    """The tuner the env puts in the tuner node: it hands over the gains the agent chose."""

    name = "agent"

    def __init__(self, period_s: float, shield: Shield | None = None,
                 on_shield: Any = None) -> None:
        self.period_s = period_s
        self.pending: Gains | None = None
        #: The env's stability shield (``shield=True``), run by the tuner node as it runs a
        #: deployed tuner's; ``on_shield(gains)`` tells the env where a trip left the gains.
        self.shield = shield
        self._on_shield = on_shield

    def shielded(self, gains: Gains) -> None:
        if self._on_shield is not None:
            self._on_shield(gains)

    def reset(self, gains: dict[str, Gains], *, seed: int | None = None) -> dict[str, Gains]:
        return {**gains, "axial": self.pending or gains["axial"]}

    def update(self, obs: TuningObservation) -> dict[str, Gains] | None:
        return None if self.pending is None else {"axial": self.pending}


def default_scenario() -> Scenario:
    """The env's scenario when none is given: the built-in defaults (rigid plant, the paper's
    controller and tuning bounds, gaussian setpoints, no impairment)."""
    return load_scenario_data({"name": "env"})


def _reset_options(options: dict | None) -> dict:
    """The validated ``reset`` options (see the module docstring)."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"reset(options={options!r}): expected a dict or None")
    unknown = sorted(set(options) - {"draw", "zero_first"})
    if unknown:
        raise ValueError(f"reset options {unknown}: expected some of ['draw', 'zero_first']")
    if "draw" in options and not isinstance(options["draw"], Draw):
        raise ValueError(f"reset option draw = {options['draw']!r}: expected a "
                         "cathlab.scenario.train.Draw (env.last_draw of an earlier episode)")
    if "zero_first" in options:
        _positive("zero_first", options["zero_first"], integer=True, allow_zero=True)
    return options


class PidTuningEnv(gym.Env):
    """Tune the axial PID of the simulated slave, one tuning period per step.

    ``scenario`` (default :func:`default_scenario`) gives plant, controller, tuning bounds and
    period, setpoints and network; keyword arguments override its parts.

    Example:
        >>> import gymnasium as gym
        >>> import cathlab  # registers the envs
        >>> env = gym.make("cathlab/PidTuningDiscrete-v0", period_s=0.2, episode_steps=2)
        >>> env.action_space
        Discrete(7)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        plant_params: PlantParams | str | None = None,
        controller: ControllerConfig | None = None,
        bounds: GainBounds | None = None,
        discrete: bool = False,
        period_s: float | None = None,
        episode_steps: int | None = None,
        setpoint_mean_mm: float | None = None,
        setpoint_std_mm: float | None = None,
        zero_first: int | None = None,
        base_gains: str | Gains = "random",
        max_log_step: float = math.log(2.0),
        discrete_factor: float = 1.25,
        error_scale_mm: float = SCALE_MM,
        epsilon_mm: float = 0.005,
        sigma_mm: float = 0.05,
        fast_conv_fraction: float = 0.8,
        error_limit_mm: float = 2.0,
        unstable_reward: float | None = None,
        action_delay_steps: int = 0,
        obs_delay_steps: int = 0,
        state_hz: float | None = None,
        trace: bool = False,
        randomize: bool = True,
        features: str = "paper",
        actions: str = "paper",
        reward: str = "paper",
        shield: bool = False,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}: this env has no render modes")
        self.render_mode = None
        base = default_scenario() if scenario is None else scenario
        if not isinstance(base, Scenario):
            raise TypeError(f"scenario = {scenario!r}: expected a cathlab Scenario")
        plant = base.plant if plant_params is None else (
            PlantParams.for_variant(plant_params) if isinstance(plant_params, str) else plant_params)
        if not isinstance(plant, PlantParams):
            raise TypeError(f"plant_params = {plant_params!r}: expected PlantParams or a variant name")
        cfg = controller or base.controller
        self.bounds = bounds or base.tuner.bounds
        b, pb = self.bounds, cfg.gain_bounds
        if not b.lo > 0.0:
            raise ValueError(f"bounds = [{b.lo!r}, {b.hi!r}]: expected lo > 0 (actions act in log scale)")
        if not (pb.lo <= b.lo and b.hi <= pb.hi):
            raise ValueError(
                f"tuning bounds [{b.lo:g}, {b.hi:g}] are not inside the PID's gain limits "
                f"[{pb.lo:g}, {pb.hi:g}]: widen controller.gain_bounds or narrow bounds"
            )
        period = base.tuner.period_s if period_s is None else period_s
        self.period_s = float(_positive("period_s", period, unit="s"))
        ticks = self.period_s * cfg.rate_hz
        self.ticks_per_step = round(ticks)
        if abs(ticks - self.ticks_per_step) > 1e-9 * max(1.0, ticks) or self.ticks_per_step < 10:
            raise ValueError(
                f"period_s * rate_hz = {period!r} * {cfg.rate_hz!r} = {ticks:.6g}: expected an "
                "integer number (>= 10) of control ticks per tuning period"
            )
        sp = dict(base.setpoints)
        kind = sp.get("kind", "gaussian")
        if kind != "gaussian" and (setpoint_mean_mm is None or setpoint_std_mm is None):
            raise ValueError(
                f"scenario setpoints.kind = {kind!r}: the env draws gaussian setpoints; use a "
                "gaussian scenario or pass setpoint_mean_mm and setpoint_std_mm")
        if kind != "gaussian":
            sp = {}
        steps = int(sp.get("count", 100)) if episode_steps is None else episode_steps
        self.episode_steps = int(_positive("episode_steps", steps, integer=True))
        zf = int(sp.get("zero_first", 10)) if zero_first is None else zero_first
        _positive("zero_first", zf, integer=True, allow_zero=True)
        mean = sp.get("mean_mm", 0.1) if setpoint_mean_mm is None else setpoint_mean_mm
        std = sp.get("std_mm", 0.05) if setpoint_std_mm is None else setpoint_std_mm
        _positive("setpoint_std_mm", std, unit="mm", allow_zero=True)
        self.zero_first = min(int(zf), self.episode_steps)
        setpoints = {"kind": "gaussian", "mean_mm": mean, "std_mm": std,
                     "count": self.episode_steps, "hold_s": self.period_s,
                     "zero_first": self.zero_first}
        for key in ("clip_mm",):
            if key in sp:
                setpoints[key] = sp[key]
        self.action_delay_steps = int(_positive("action_delay_steps", action_delay_steps,
                                                integer=True, allow_zero=True))
        self.obs_delay_steps = int(_positive("obs_delay_steps", obs_delay_steps, integer=True,
                                             allow_zero=True))
        network = base.network
        if state_hz is not None:
            network = replace(network, state_hz=float(state_hz))
        for direction, k in (("tuner_to_slave", self.action_delay_steps),
                             ("slave_to_tuner", self.obs_delay_steps)):
            if k:
                imp: Impairments = network.impairments(direction)
                network = replace(network, **{direction: replace(
                    imp, delay_s=imp.delay_s + k * self.period_s)})
        self.samples_per_step = int(math.floor(self.period_s * network.state_hz + 1e-9))
        if self.samples_per_step < 2:
            raise ValueError(
                f"period_s * network.state_hz = {self.period_s:g} * {network.state_hz:g}: expected "
                ">= 2 state samples per tuning period (raise state_hz or the period)")
        self.scenario = base.edit(
            plant=plant, controller=cfg, duration_s=None, setpoints=setpoints, network=network,
            tuner=replace(base.tuner, bounds=self.bounds, period_s=self.period_s))
        #: Domain randomisation of each episode (the scenario's ``[train]`` table), if any.
        self.train = self.scenario.train if randomize else None
        self.last_draw: Draw | None = None
        if isinstance(base_gains, Gains):
            self.bounds.check(base_gains)
        elif base_gains not in BASE_GAIN_CHOICES:
            raise ValueError(f"base_gains = {base_gains!r}: expected one of "
                             f"{', '.join(BASE_GAIN_CHOICES)} or a Gains")
        self.base_gains = base_gains
        self.discrete = bool(discrete)
        if not (isinstance(discrete_factor, (int, float)) and math.isfinite(discrete_factor)
                and discrete_factor > 1.0):
            raise ValueError(f"discrete_factor = {discrete_factor!r}: expected a finite factor > 1")
        self.rule = GainRule(self.bounds, discrete_factor,
                             float(_positive("max_log_step", max_log_step)), actions=actions)
        if features not in FEATURE_SETS:
            raise ValueError(f"features = {features!r}: expected one of {', '.join(FEATURE_SETS)}")
        self.features = features
        self.max_log_step = self.rule.max_log_step
        self.discrete_factor = float(discrete_factor)
        self.error_scale_mm = float(_positive("error_scale_mm", error_scale_mm, unit="mm"))
        self.reward_params = RewardParams(epsilon_mm, sigma_mm, fast_conv_fraction, reward)
        self.error_limit_mm = float(_positive("error_limit_mm", error_limit_mm, unit="mm"))
        self.unstable_reward = -5.0 * self.episode_steps if unstable_reward is None else float(
            unstable_reward)
        if not math.isfinite(self.unstable_reward):
            raise ValueError(f"unstable_reward = {unstable_reward!r}: expected a finite reward")
        self.action_space = (spaces.Discrete(self.rule.n_actions) if self.discrete
                             else spaces.Box(-1.0, 1.0, (3,), dtype=np.float32))
        self.observation_space = spaces.Box(-CLIP, CLIP, (len(FEATURE_SETS[features]),),
                                            dtype=np.float32)
        self.plant_params = plant
        self.controller = cfg
        self.stack: Stack | None = None
        self._runner: Lockstep | None = None
        self._trace_on = bool(trace)
        self._trace: Trace | None = None
        self.shield = bool(shield)
        self._slot = AgentSlot(self.period_s, Shield(ShieldConfig(), self.bounds) if shield
                               else None, self._shielded)
        self._step = 0
        self._lg = np.zeros(3)  # ln gains the agent last commanded
        self._obs = np.zeros(len(FEATURE_SETS[features]), np.float32)
        self._last: TuningObservation | None = None

    @classmethod
    def from_scenario(cls, scenario: Scenario, **overrides: Any) -> PidTuningEnv:
        """``PidTuningEnv(scenario, **overrides)`` (the scenario's axial gains are not used:
        ``base_gains`` decides where each episode starts)."""
        return cls(scenario, **overrides)

    # -- gains -------------------------------------------------------------------------------
    def _start_gains(self) -> Gains:
        if isinstance(self.base_gains, Gains):
            return self.base_gains
        if self.base_gains == "paper":
            return self.bounds.clip(BASE_GAINS)
        b = self.bounds
        if self.base_gains == "mixed":  # half the episodes where an evaluation starts
            if self.np_random.random() < 0.5:
                return self.bounds.clip(BASE_GAINS)
            lg = self.np_random.uniform(math.log(b.lo), math.log(b.hi), 3)
            return self.rule.gains(lg)
        if self.base_gains == "log-uniform":
            lg = self.np_random.uniform(math.log(b.lo), math.log(b.hi), 3)
            return self.rule.gains(lg)
        return Gains(*(float(v) for v in self.np_random.uniform(b.lo, b.hi, 3)))

    def _command(self, action: Any) -> Gains:
        if self.discrete:
            if not self.action_space.contains(action):
                raise ValueError(f"action = {action!r}: expected an integer in [0, "
                                 f"{self.rule.n_actions - 1}]")
            self._lg = self.rule.apply(self._lg, int(action))
        else:
            self._lg = self.rule.apply_continuous(self._lg, action)
        return self.rule.gains(self._lg)

    def _shielded(self, gains: Gains) -> None:
        self._lg = self.rule.start(gains)  # the next action steps from where the trip left it

    # -- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None,
              ) -> tuple[np.ndarray, dict]:
        opts = _reset_options(options)  # before anything changes: a refused reset leaves the env
        if "draw" in opts and self.train is None:
            raise ValueError("reset(options={'draw': ...}): this env has no [train] table to draw "
                             "from (randomize=False or none in the scenario)")
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        start = self._start_gains()
        sc = self.scenario
        if self.train is not None:  # this episode's plant, setpoint amplitude and network
            self.last_draw = d = opts["draw"] if "draw" in opts else self.train.draw(self.np_random)
            sc = apply_draw(sc, d)
            sp = dict(sc.setpoints)
            sp.update(mean_mm=sp["mean_mm"] * d.setpoint_scale, std_mm=sp["std_mm"] * d.setpoint_scale)
            sc = replace(sc, setpoints=sp)
        if "zero_first" in opts:
            sc = replace(sc, setpoints={**sc.setpoints,
                                        "zero_first": min(opts["zero_first"], self.episode_steps)})
        sc = replace(sc, seed=episode_seed,
                     controller=replace(sc.controller, axial=start))
        if self.stack is not None:
            self.stack.bus.close()
        self._slot.pending = None
        self.stack = build_stack(sc, tuner=self._slot, seed=episode_seed)
        self._runner = Lockstep(self.stack.nodes, self.stack.dt)
        if self._trace_on:
            self._trace = Trace(self.stack, self.episode_steps * self.ticks_per_step)
        self._lg = self.rule.start(start)
        self._step = 0
        rotation = sc.controller.rotation
        self._last = TuningObservation(t=0.0, setpoint_mm=0.0, errors_mm=np.zeros(2),
                                       gains={"axial": start, "rotation": rotation},
                                       loop=self.stack.tuner.loop)
        self._obs = self._features(self._last)
        return self._obs.copy(), {"gains": start, "setpoint_mm": 0.0}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.stack is None or self._runner is None:
            raise RuntimeError("step() before reset(): call env.reset(seed=...) first")
        if self._step >= self.episode_steps:
            raise RuntimeError("step() after the episode ended: call env.reset() first")
        commanded = self._command(action)
        self._slot.pending = commanded
        t0 = self._step * self.period_s
        t1 = (self._step + 1) * self.period_s
        stack = self.stack
        self._runner.run_until(t1, self._trace)
        self._step += 1
        obs_msg = stack.tuner.observe(t1)
        stack.probe.collect(t1)
        err = stack.probe.errors_mm(stack.source, t0, t1)
        if obs_msg is not None and obs_msg.errors_mm.size >= 2:
            self._last = obs_msg
            self._obs = self._features(obs_msg)
        final = float(err[-1]) if err.size else math.nan
        unstable = not (math.isfinite(final) and bool(np.all(np.abs(err) <= self.error_limit_mm)))
        if unstable:
            reward, kernel, fast = self.unstable_reward, -5.0, False
        else:
            reward, kernel, fast = self.reward_params.reward(err)
        truncated = not unstable and self._step >= self.episode_steps
        if unstable:
            self._step = self.episode_steps  # the episode is over
        info = {
            "final_error_mm": abs(final),
            "gains": stack.slave.core.pid_axial.gains,
            "commanded_gains": commanded,
            "fast_conv": fast,
            "kernel": kernel,
            "setpoint_mm": stack.source.value(t0)[0] * 1e3,
            "errors_mm": err,
            "unstable": unstable,
            "shield_trips": self._slot.shield.trips if self._slot.shield is not None else 0,
        }
        return self._obs.copy(), float(reward), unstable, truncated, info

    # -- helpers for callers -----------------------------------------------------------------
    def _features(self, obs: TuningObservation) -> np.ndarray:
        return features_from_observation(obs, self.bounds, scale_mm=self.error_scale_mm,
                                         min_step_mm=MIN_STEP_MM, features=self.features)

    def trajectory(self) -> np.ndarray:
        """The true carriage position (m) after every tick of the episode so far (an env made
        with ``trace=True``)."""
        if self._trace is None:
            raise RuntimeError("no trace: make the env with trace=True, then reset it")
        return self._trace.carriage[: self._runner.ticks].copy()

    def last_window(self) -> TuningObservation:
        """The last window the tuner node received (what a live tuner is handed)."""
        if self._last is None:
            raise RuntimeError("no window yet: call env.reset(seed=...) first")
        return self._last

    @property
    def core(self):
        """The slave's control core of the current episode."""
        if self.stack is None:
            raise RuntimeError("no episode yet: call env.reset(seed=...) first")
        return self.stack.slave.core

    @property
    def gains(self) -> Gains:
        """The axial gains in effect now (at the end of the last window)."""
        return self.core.pid_axial.gains

    def close(self) -> None:
        if self.stack is not None:
            self.stack.bus.close()
            self.stack = None
