"""The product's face: the ``cathlab`` CLI, scenario loading, the node stack and its two
runners (lockstep and realtime), and the tuning env that runs on them.

Importing it registers the Gymnasium envs ``cathlab/PidTuning-v0`` (continuous actions) and
``cathlab/PidTuningDiscrete-v0`` (discrete gain steps); ``cathlab.env`` is imported only when
one is made.
"""

__version__ = "0.1.0"


def _register_envs() -> None:
    """Register the Gymnasium envs (lazy entry points: cathlab.env is imported by gym.make)."""
    import gymnasium

    for env_id, kwargs in (("cathlab/PidTuning-v0", {}),
                           ("cathlab/PidTuningDiscrete-v0", {"discrete": True})):
        if env_id not in gymnasium.registry:  # importing twice (or reloading) must not warn
            gymnasium.register(id=env_id, entry_point="cathlab.env:PidTuningEnv", kwargs=kwargs)


_register_envs()
