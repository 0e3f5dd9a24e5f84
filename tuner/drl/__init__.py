"""The paper's DRL-PID agent: a DQN with an LSTM over recent tuning windows and a bounding actor.

Modules: :mod:`~tuner.drl.config` (every hyper-parameter, paper defaults), :mod:`~tuner.drl.bounding`
(the bounding actor: the env's gain update rule and the action mask), :mod:`~tuner.drl.networks`
(LSTM + four dense layers), :mod:`~tuner.drl.replay` (bounded replay ring),
:mod:`~tuner.drl.agent` (DQN: source/target networks, epsilon-greedy, TD learning),
:mod:`~tuner.drl.train` (training loop, evaluation, Fig. 4 curves), :mod:`~tuner.drl.policy`
(atomic, validated policy files), :mod:`~tuner.drl.tuner` (``DrlTuner``, the live tuner),
:mod:`~tuner.drl.teacher` (optional demonstrations of the best held grid set per training
draw, DQfD-style, with optional DAgger-style aggregation; not in the paper).

What the paper leaves open (Omisore et al., Sec. II-B, III-B/C/D), and the reading taken:

* **"Double source network (actors) and single target network (learner)"; "four dense layers
  per network"; Adam in the predicting actor and learner but not in the bounding actor.** The
  predicting actor is the online Q-network (LSTM then four dense layers, Adam); the learner is
  its target copy, synced every ``tau`` = ``target_sync_every`` env steps (default 100: one
  paper episode; the paper gives no value). The bounding actor has no optimiser in the paper, so
  it is not trained here either: it is the fixed map of :mod:`~tuner.drl.bounding` (a hard tanh
  of the log-gains into [kmin, kmax] plus a mask that stops growth towards a reached bound).
  Giving it dense layers with fixed weights would add nothing that the exact bound does not.
* **What an action is.** The paper's actions are the gains themselves. A DQN needs a finite
  action set, so the agent acts on ``cathlab/PidTuningDiscrete-v0``: keep, or one gain up/down by
  the env's factor (1.25), the rule shared with the env to the bit (checked every training step).
* **"Exploration rate 0.005, with linearly piecewise decaying factor 1 to 0.01".** Read as the
  per-step decrement of a linear epsilon schedule from 1 to 0.01: (1 - 0.01) / 0.005 = 198 steps
  (``epsilon_decay_steps``), about two of the paper's 20 x 100-step episodes. (The other reading,
  a learning rate of 0.005, leaves the epsilon schedule's length unspecified; the learning rate
  is Keras' Adam default, 1e-3, since the paper names none.)
* **The LSTM** reads the last ``window`` (4) observations of :mod:`tuner.features`; at an
  episode start the window is the reset observation repeated. One layer, 64 units.
* **Replay "bounded to only store most recent transitions".** A ring of ``replay_capacity``
  transitions, sampled uniformly, minibatch 32, one gradient step per env step after
  ``learning_starts`` (64). The paper gives no size; 10 000 (100 paper episodes) is the default
  because a ring of 1 000 (ten episodes) forgot the early, exploratory transitions: measured
  with 5 seeds at 10 000 steps, one greedy policy then drove the loop unstable (mean error
  1.7 mm), while with 10 000 all five stayed at 0.002-0.007 mm. Within the paper's 2 000-step
  budget the bound never evicts.
* **Loss.** Eq. 5 is the squared-TD-error gradient; the default is DQN's Huber loss (a clipped
  TD error), because an unstable episode's reward (-5 x steps) would otherwise dominate every
  gradient; ``loss="mse"`` is Eq. 5 literally. Gradient norm clipped at 10.
* **Episode termination "based on Eq. 9".** The env's: an episode ends early only when the loop
  goes unstable (the error leaves 2 mm); otherwise after ``steps`` (truncation, bootstrapped).
* **Gamma 0.85, minibatch 32, 20 episodes x 100 steps, bounds [1e-2, 1.0], uniform random base
  gains, setpoint 0 for the first 10 turns**: as the paper says (the last three are the env's).
* **Metrics "mean of last ten final errors"**: the mean |final error| of an episode's last ten
  windows (Fig. 4e's "mean of last ten error values per step").

Example:
    >>> from tuner.drl import DrlConfig
    >>> DrlConfig().epsilon_decay_steps
    198
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from tuner.drl.bounding import ACTION_NAMES, BoundingActor, PolicyState
from tuner.drl.config import DrlConfig
from tuner.drl.errors import PolicyError, PolicyNotFoundError
from tuner.drl.tuner import DrlTuner, FallbackTuner

# torch-heavy names load on first use, so `import tuner` stays fast
_LAZY = {
    "DqnAgent": "tuner.drl.agent",
    "QNetwork": "tuner.drl.networks",
    "ReplayBuffer": "tuner.drl.replay",
    "EnvSpec": "tuner.drl.spec",
    "Policy": "tuner.drl.policy",
    "load_policy": "tuner.drl.policy",
    "save_policy": "tuner.drl.policy",
    "train": "tuner.drl.train",
    "evaluate": "tuner.drl.train",
    "save_curves": "tuner.drl.train",
    "EvalResult": "tuner.drl.train",
}

__all__ = ["ACTION_NAMES", "BoundingActor", "DrlConfig", "DrlTuner", "FallbackTuner",
           "PolicyError", "PolicyNotFoundError", "PolicyState", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'tuner.drl' has no attribute {name!r}")
