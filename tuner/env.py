"""The Gymnasium environment of the paper's DRL-PID: one step is one tuning period.

``PidTuningEnv`` wraps a :class:`~slave.SlaveCore` (MuJoCo plant + PIDs). Each step applies
the agent's gains to the axial PID (bumpless), runs the control ticks of one tuning period,
and observes the window of axial errors. Registered on ``import tuner`` as
``cathlab/PidTuning-v0`` (continuous) and ``cathlab/PidTuningDiscrete-v0`` (``discrete=True``).

The MDP (Omisore et al., Sec. II-B-iii and III-B/C/D):

* **Episode.** ``episode_steps`` (100, the paper's "100 step units") tuning periods of
  ``period_s`` (1 s = one setpoint hold). Setpoints come from :mod:`master.setpoints`'s
  ``gaussian`` source: one ~ N(0.1, 0.05) mm per step, the first ``zero_first`` (10) held at 0
  ("setpoint 0.0 in the first 10 tuning turns"; capped at ``episode_steps``). ``truncated`` at
  the last step. The rotation axis holds 0 with its gains fixed (the paper tunes axial motion).
* **Base gains** at reset: ``"random"`` (the paper: uniform, in linear scale, within the tuning
  bounds), ``"paper"`` ((1.2, 1.0, 0.01) clipped into the bounds: with the paper's bounds
  [1e-2, 1.0] its kp = 1.2 lies outside them, so the env starts from (1.0, 1.0, 0.01); the
  lockstep runner, whose PID accepts gains up to 10, still runs 1.2), or a :class:`Gains`
  (must lie within the bounds).
* **Actions**, normalised. Continuous, ``Box(-1, 1, (3,))``: ``ln g_j += a_j * max_log_step``
  (default ``ln 2``: at most a doubling or halving per period), clipped to ``[lo, hi]`` (the
  paper's "stopping growth of the action in a direction that is reaching the boundary").
  Discrete, ``Discrete(7)``: 0 keep, 1/2 kp up/down, 3/4 ki up/down, 5/6 kd up/down by
  ``discrete_factor`` (default 1.25: the bounds' factor 100 is crossed in 21 steps, well within
  the 90 steps after the zero setpoints, and 25 % is fine enough near the optimum). The paper's
  DQN picks gain *values*; an increment action space keeps the action small and bounded and is
  what its bounding actor amounts to.
* **Observation**: :func:`tuner.features.window_features` of the window (layout there): error
  features, the window's setpoint and the gains in effect during the window. At reset the plant
  is at rest at the origin with setpoint 0, so the reset observation is that of an all-zero
  window with the base gains.
* **Reward**: :class:`tuner.features.RewardParams` (Eq. 9's kernel plus Eq. 8's unit-peak
  Gaussian of the final |error|; the reading and defaults are documented in
  :mod:`tuner.features`). Always computed from the window just run, even when the observation
  is delayed (the designer's training signal, not a message).
* **Termination**: ``|error| > error_limit_mm`` (2 mm, 20 times the mean setpoint) or a
  non-finite error anywhere in the window ends the episode with ``unstable_reward``, default
  ``-5 * episode_steps``: no worse than the kernel's minimum for every step, so crashing never
  pays better than finishing at the worst per-step reward.
* **Error signal**: ``setpoint - carriage position`` (true position, mm), after each tick, as the
  lockstep runner feeds its tuners.
* **Impairments** (simple, deterministic): ``action_delay_steps = k`` applies the gains chosen at
  step t in the window of step t + k (the base gains fill the first k windows); actions act on
  the *commanded* gains (what the tuner last sent, as a tuner process would), the observation
  shows the gains in effect. ``obs_delay_steps = k`` returns the window of step t - k (the reset
  observation for the first k steps). Per-message network impairments (loss, jitter, reorder,
  outages) come through :mod:`net.channel` in the distributed runner, not here.
* **Seeds**: ``reset(seed=s)`` seeds ``np_random``, from which the setpoint seed, the sensor
  noise seed (``Plant.seed``) and the random base gains are drawn, so the same seed gives the
  same trajectory; ``reset()`` without a seed continues the stream (a new episode).

Speed: the plant and PIDs are built once and reset in place; the tick loop only stores the
carriage position into a preallocated array; features are computed once per window.

Example:
    >>> env = PidTuningEnv(period_s=0.2, episode_steps=3, zero_first=0, base_gains="paper")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space
    ((11,), Box(-1.0, 1.0, (3,), float32))
    >>> obs, r, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
    >>> sorted(info)[:3], terminated
    (['commanded_gains', 'errors_mm', 'fast_conv'], False)
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from master.setpoints import make_source
from sim import PlantParams
from slave import BASE_GAINS, ControllerConfig, GainBounds, Gains, SlaveCore
from tuner.base import TuningObservation
from tuner.features import CLIP, MIN_STEP_MM, N_FEATURES, SCALE_MM, RewardParams, window_features

MM = 1e-3

#: Discrete actions: (gain index, direction); 0 keeps the gains.
DISCRETE_ACTIONS: tuple[tuple[int, int], ...] = ((0, 0), (0, 1), (0, -1), (1, 1), (1, -1),
                                                 (2, 1), (2, -1))
BASE_GAIN_CHOICES = ("random", "paper")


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


class PidTuningEnv(gym.Env):
    """Tune the axial PID of the simulated slave, one tuning period per step.

    Example:
        >>> import gymnasium as gym
        >>> import tuner  # registers the envs
        >>> env = gym.make("cathlab/PidTuningDiscrete-v0", period_s=0.2, episode_steps=2)
        >>> env.action_space
        Discrete(7)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        *,
        plant_params: PlantParams | str = "rigid",
        controller: ControllerConfig | None = None,
        bounds: GainBounds | None = None,
        discrete: bool = False,
        period_s: float = 1.0,
        episode_steps: int = 100,
        setpoint_mean_mm: float = 0.1,
        setpoint_std_mm: float = 0.05,
        zero_first: int = 10,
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
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}: this env has no render modes")
        self.render_mode = None
        plant = PlantParams.for_variant(plant_params) if isinstance(plant_params, str) else plant_params
        if not isinstance(plant, PlantParams):
            raise TypeError(f"plant_params = {plant_params!r}: expected PlantParams or a variant name")
        cfg = controller or ControllerConfig()
        self.bounds = bounds or GainBounds(0.01, 1.0)
        b, pb = self.bounds, cfg.gain_bounds
        if not b.lo > 0.0:
            raise ValueError(f"bounds = [{b.lo!r}, {b.hi!r}]: expected lo > 0 (actions act in log scale)")
        if not (pb.lo <= b.lo and b.hi <= pb.hi):
            raise ValueError(
                f"tuning bounds [{b.lo:g}, {b.hi:g}] are not inside the PID's gain limits "
                f"[{pb.lo:g}, {pb.hi:g}]: widen controller.gain_bounds or narrow bounds"
            )
        self.period_s = float(_positive("period_s", period_s, unit="s"))
        ticks = self.period_s * cfg.rate_hz
        self.ticks_per_step = round(ticks)
        if abs(ticks - self.ticks_per_step) > 1e-9 * max(1.0, ticks) or self.ticks_per_step < 10:
            raise ValueError(
                f"period_s * rate_hz = {period_s!r} * {cfg.rate_hz!r} = {ticks:.6g}: expected an "
                "integer number (>= 10) of control ticks per tuning period"
            )
        self.episode_steps = int(_positive("episode_steps", episode_steps, integer=True))
        _positive("zero_first", zero_first, integer=True, allow_zero=True)
        _positive("setpoint_std_mm", setpoint_std_mm, unit="mm", allow_zero=True)
        self._setpoint_cfg = {
            "kind": "gaussian", "mean_mm": setpoint_mean_mm, "std_mm": setpoint_std_mm,
            "count": self.episode_steps, "hold_s": self.period_s,
            "zero_first": min(int(zero_first), self.episode_steps),
        }
        make_source(self._setpoint_cfg, seed=0)  # validate now, not at the first reset
        if isinstance(base_gains, Gains):
            self.bounds.check(base_gains)
        elif base_gains not in BASE_GAIN_CHOICES:
            raise ValueError(f"base_gains = {base_gains!r}: expected one of "
                             f"{', '.join(BASE_GAIN_CHOICES)} or a Gains")
        self.base_gains = base_gains
        self.discrete = bool(discrete)
        self.max_log_step = float(_positive("max_log_step", max_log_step))
        if not (isinstance(discrete_factor, (int, float)) and math.isfinite(discrete_factor)
                and discrete_factor > 1.0):
            raise ValueError(f"discrete_factor = {discrete_factor!r}: expected a finite factor > 1")
        self._log_factor = math.log(discrete_factor)
        self.error_scale_mm = float(_positive("error_scale_mm", error_scale_mm, unit="mm"))
        self.reward_params = RewardParams(epsilon_mm, sigma_mm, fast_conv_fraction)
        self.error_limit_mm = float(_positive("error_limit_mm", error_limit_mm, unit="mm"))
        self.unstable_reward = -5.0 * self.episode_steps if unstable_reward is None else float(
            unstable_reward)
        if not math.isfinite(self.unstable_reward):
            raise ValueError(f"unstable_reward = {unstable_reward!r}: expected a finite reward")
        self.action_delay_steps = int(_positive("action_delay_steps", action_delay_steps,
                                                integer=True, allow_zero=True))
        self.obs_delay_steps = int(_positive("obs_delay_steps", obs_delay_steps, integer=True,
                                             allow_zero=True))

        self.action_space = (spaces.Discrete(len(DISCRETE_ACTIONS)) if self.discrete
                             else spaces.Box(-1.0, 1.0, (3,), dtype=np.float32))
        self.observation_space = spaces.Box(-CLIP, CLIP, (N_FEATURES,), dtype=np.float32)

        self.core = SlaveCore.build(plant, cfg, seed=0)
        self.plant_params = plant
        self.controller = cfg
        self._log_lo = math.log(b.lo)
        self._log_hi = math.log(b.hi)
        n = self.ticks_per_step
        self._pos = np.empty(n)
        self._err = np.empty(n)
        self._source = None
        self._step = 0
        self._commanded = np.zeros(3)  # ln gains the tuner last sent
        self._applied = self.bounds.clip(BASE_GAINS)
        self._gain_fifo: deque[Gains] = deque()
        self._obs_fifo: deque[np.ndarray] = deque()
        self._last: TuningObservation | None = None

    # -- construction from a scenario ----------------------------------------------------------
    @classmethod
    def from_scenario(cls, scenario: Any, **overrides: Any) -> PidTuningEnv:
        """An env from a cathlab ``Scenario`` (duck-typed: ``.plant``, ``.controller``,
        ``.setpoints``, ``.tuner.bounds``, ``.tuner.period_s``), with keyword overrides.

        A ``gaussian`` setpoint table gives mean, std, ``count`` (-> ``episode_steps``) and
        ``zero_first`` (the env's 10 if absent); its ``hold_s`` is replaced by the tuning period
        (one setpoint per step) and ``clip_mm``/``rotation_deg`` are not used. The controller's
        axial gains are not used either: ``base_gains`` decides (pass
        ``base_gains=scenario.controller.axial`` to start from them if they lie in the bounds).

        Example:
            >>> from types import SimpleNamespace
            >>> from sim import PlantParams
            >>> s = SimpleNamespace(plant=PlantParams(), controller=None, setpoints={"count": 5},
            ...                     tuner=SimpleNamespace(bounds=GainBounds(0.01, 1.0), period_s=0.5))
            >>> PidTuningEnv.from_scenario(s).episode_steps
            5
        """
        sp = dict(getattr(scenario, "setpoints", None) or {})
        kind = sp.get("kind", "gaussian")
        kw: dict[str, Any] = {
            "plant_params": scenario.plant,
            "controller": scenario.controller,
            "bounds": scenario.tuner.bounds,
            "period_s": scenario.tuner.period_s,
        }
        if kind == "gaussian":
            for key, arg in (("mean_mm", "setpoint_mean_mm"), ("std_mm", "setpoint_std_mm"),
                             ("count", "episode_steps"), ("zero_first", "zero_first")):
                if key in sp:
                    kw[arg] = sp[key]
        elif not {"setpoint_mean_mm", "setpoint_std_mm"} <= set(overrides):
            raise ValueError(
                f"scenario setpoints.kind = {kind!r}: the env draws gaussian setpoints; use a "
                "gaussian scenario or pass setpoint_mean_mm and setpoint_std_mm"
            )
        kw.update(overrides)
        return cls(**kw)

    # -- gains -------------------------------------------------------------------------------
    def _gains_from_log(self, lg: np.ndarray) -> Gains:
        b = self.bounds
        # exp(ln lo) can differ from lo in the last bit: clip in linear scale too
        return Gains(*(min(max(math.exp(v), b.lo), b.hi) for v in lg))

    def _start_gains(self) -> Gains:
        if isinstance(self.base_gains, Gains):
            return self.base_gains
        if self.base_gains == "paper":
            return self.bounds.clip(BASE_GAINS)
        b = self.bounds
        return Gains(*(float(v) for v in self.np_random.uniform(b.lo, b.hi, 3)))

    def _command(self, action: Any) -> None:
        lg = self._commanded
        if self.discrete:
            if not self.action_space.contains(action):
                raise ValueError(f"action = {action!r}: expected an integer in [0, "
                                 f"{len(DISCRETE_ACTIONS) - 1}]")
            j, d = DISCRETE_ACTIONS[int(action)]
            if d:
                lg[j] += d * self._log_factor
        else:
            a = np.asarray(action, dtype=np.float64)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"action = {action!r}: expected 3 finite values in [-1, 1]")
            lg += np.clip(a, -1.0, 1.0) * self.max_log_step
        np.clip(lg, self._log_lo, self._log_hi, out=lg)

    # -- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None,
              ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        sp_seed, sensor_seed = (int(v) for v in self.np_random.integers(0, 2**63 - 1, 2))
        self._source = make_source(self._setpoint_cfg, seed=sp_seed)
        core = self.core
        core.reset()
        core.plant.seed(sensor_seed)
        start = self._start_gains()
        core.set_gains("axial", start)
        core.set_gains("rotation", self.controller.rotation)
        core.set_setpoint(0.0, 0.0)
        self._applied = start
        self._commanded = np.log(np.array(start.as_tuple(), dtype=np.float64))
        self._gain_fifo = deque([start] * self.action_delay_steps)
        self._step = 0
        self._err.fill(0.0)
        self._last = TuningObservation(t=0.0, setpoint_mm=0.0, errors_mm=self._err.copy(),
                                       gains={"axial": start, "rotation": self.controller.rotation})
        obs = self._features(self._err, 0.0, start)
        self._obs_fifo = deque([obs] * self.obs_delay_steps)
        return obs.copy(), {"gains": start, "setpoint_mm": 0.0}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._source is None:
            raise RuntimeError("step() before reset(): call env.reset(seed=...) first")
        if self._step >= self.episode_steps:
            raise RuntimeError("step() after the episode ended: call env.reset() first")
        self._command(action)
        commanded = self._gains_from_log(self._commanded)
        if self.action_delay_steps:
            self._gain_fifo.append(commanded)
            gains = self._gain_fifo.popleft()
        else:
            gains = commanded
        core = self.core
        core.set_gains("axial", gains)
        self._applied = gains
        sp_m = self._source.value(self._step * self.period_s)[0]
        core.sp_axial = sp_m
        core.sp_rotation = 0.0

        # the hot loop: ~1000 ticks, no allocation
        tick = core.tick
        carriage = core.plant.carriage_position
        pos = self._pos
        for i in range(self.ticks_per_step):
            tick()
            pos[i] = carriage()
        err = self._err
        np.subtract(sp_m, pos, out=err)
        err *= 1.0 / MM

        self._step += 1
        sp_mm = sp_m / MM
        final = float(err[-1])
        unstable = not (math.isfinite(final) and bool(np.all(np.abs(err) <= self.error_limit_mm)))
        if unstable:
            reward, kernel, fast = self.unstable_reward, -5.0, False
        else:
            reward, kernel, fast = self.reward_params.reward(err)
        self._last = TuningObservation(t=self._step * self.period_s, setpoint_mm=sp_mm,
                                       errors_mm=err.copy(),
                                       gains={"axial": gains, "rotation": self.controller.rotation})
        obs = self._features(err, sp_mm, gains)
        if self.obs_delay_steps:
            self._obs_fifo.append(obs)
            obs = self._obs_fifo.popleft()
        truncated = not unstable and self._step >= self.episode_steps
        if unstable:
            self._step = self.episode_steps  # the episode is over
        info = {
            "final_error_mm": abs(final),
            "gains": gains,
            "commanded_gains": commanded,
            "fast_conv": fast,
            "kernel": kernel,
            "setpoint_mm": sp_mm,
            "errors_mm": self._last.errors_mm,
            "unstable": unstable,
        }
        return obs.copy(), float(reward), unstable, truncated, info

    # -- helpers for callers -----------------------------------------------------------------
    def _features(self, err: np.ndarray, sp_mm: float, gains: Gains) -> np.ndarray:
        return window_features(err, sp_mm, gains, self.bounds, scale_mm=self.error_scale_mm,
                               min_step_mm=MIN_STEP_MM)

    def last_window(self) -> TuningObservation:
        """The last window as a live tuner would receive it (undelayed; errors copied)."""
        if self._last is None:
            raise RuntimeError("no window yet: call env.reset(seed=...) first")
        return self._last

    @property
    def gains(self) -> Gains:
        """The axial gains in effect during the last window."""
        return self._applied
