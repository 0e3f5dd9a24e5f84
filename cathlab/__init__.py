"""The product's face: the ``cathlab`` CLI, scenario loading and the lockstep runner."""

__version__ = "0.1.0"
