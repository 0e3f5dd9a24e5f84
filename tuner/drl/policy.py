"""Policy files: the trained Q-network and everything needed to run it, saved atomically.

A policy file is ``torch.save`` of a plain dict, read back with ``torch.load(weights_only=True)``
(tensors and plain containers only: loading a file never runs code)::

    {"format": "cathlab-drl-policy", "format_version": 1,
     "state_dict": {name: tensor, ...},          # the online Q-network
     "metadata_json": "{...}"}                   # a JSON string (see below)

The metadata holds the :class:`~tuner.drl.config.DrlConfig`, the
:class:`~tuner.drl.spec.EnvSpec`, the observation layout (``feature_names``, ``n_features``,
``window``), the action set (names and ``(gain, direction)`` table), the package versions
(torch, numpy, gymnasium, cathlab, python), the seed and the training env, the teacher's record
and the loop-delay cap on the actions (``loop_cap``, :mod:`tuner.drl.loopcap`; ``null`` without
one, and absent from files older than it), plus whatever the caller adds (e.g. the training
metrics).

* **Atomic save**: written to a temporary file in the target's folder, flushed and fsynced,
  then ``os.replace``-d over the target (and the folder fsynced), so a crash or a failing write
  leaves any existing file as it was.
* **Validated load**: a missing path raises :class:`PolicyNotFoundError` (a
  ``FileNotFoundError`` and a :class:`PolicyError`); an unreadable, truncated or corrupt file, a
  file that is not a policy, and an incompatible one (format version, observation size or
  feature names, action set, network shapes, non-finite weights, a malformed ``loop_cap``) raise
  :class:`PolicyError` naming the file and what differs.

Example:
    >>> import tempfile, numpy as np
    >>> from pathlib import Path
    >>> from tuner.drl.agent import DqnAgent
    >>> from tuner.drl.config import DrlConfig
    >>> from tuner.drl.spec import EnvSpec
    >>> spec = EnvSpec(1.0, (0.01, 1.0), 1.25, 0.1, 0.005, 0.005, 0.05, 0.8, 2.0, -500.0)
    >>> agent = DqnAgent(DrlConfig(lstm_hidden=8, dense_units=(8, 8, 8)), spec, seed=0)
    >>> path = Path(tempfile.mkdtemp()) / "p.pt"
    >>> save_policy(agent, path, {"note": "doc"}) == path
    True
    >>> pol = load_policy(path)
    >>> s, m = np.zeros((4, 11), np.float32), np.ones(7, bool)
    >>> pol.greedy(s, m) == agent.greedy(s, m), pol.metadata["note"]
    (True, 'doc')
"""

from __future__ import annotations

import dataclasses
import json
import math
import platform
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tuner.actions import ACTION_SETS, action_names
from tuner.drl.agent import DqnAgent, build_network, greedy_action
from tuner.drl.bounding import BoundingActor, PolicyState
from tuner.drl.config import DrlConfig
from tuner.drl.errors import PolicyError, PolicyNotFoundError
from tuner.drl.loopcap import LoopCap
from tuner.drl.spec import EnvSpec
from tuner.features import FEATURE_SETS
from tuner.files import atomic_write

FORMAT = "cathlab-drl-policy"
FORMAT_VERSION = 1
#: Metadata keys written by :func:`save_policy` itself (a caller cannot override them).
RESERVED_KEYS = ("format", "format_version", "config", "env_spec", "observation", "actions",
                 "versions", "seed", "env_kwargs", "teacher", "loop_cap")


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON data: dataclasses become dicts, tuples lists, numpy scalars
    Python numbers, non-finite floats ``None``; anything else its ``repr``.

    Example:
        >>> from slave import Gains
        >>> jsonable({"g": Gains(1.0, 0.5, 0.1), "x": (1, float("nan")), "n": np.float32(2)})
        {'g': {'kp': 1.0, 'ki': 0.5, 'kd': 0.1}, 'x': [1, None], 'n': 2.0}
    """
    if callable(getattr(obj, "to_data", None)) and not isinstance(obj, type):
        return jsonable(obj.to_data())  # a scenario: its TOML form
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


def package_versions() -> dict[str, str]:
    """Versions of the packages a policy depends on, MuJoCo's too: its physics is what the policy
    trained on, and torch's and numpy's versions alone do not pin the weights (a policy retrained
    from the same seed and commit on another machine, with the same torch and numpy, came out
    different)."""
    import gymnasium

    def version(name: str) -> str:
        try:
            return importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            return "unknown"

    return {"torch": torch.__version__, "numpy": np.__version__,
            "gymnasium": gymnasium.__version__, "cathlab": version("cathlab"),
            "mujoco": version("mujoco"), "python": platform.python_version()}


def observation_layout(window: int, features: str = "paper") -> dict[str, Any]:
    names = FEATURE_SETS[features]
    return {"feature_names": list(names), "n_features": len(names), "window": window}


def action_set(actions: str = "paper") -> dict[str, Any]:
    table = ACTION_SETS[actions]
    return {"names": list(action_names(table)), "table": [list(a) for a in table]}


# -- saving ----------------------------------------------------------------------------------------
def _write_payload(payload: dict, fileobj: Any) -> None:
    """Serialise ``payload`` into an open binary file (a seam for failure-injection tests)."""
    torch.save(payload, fileobj)


def save_policy(agent: DqnAgent, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``agent``'s online network and metadata to ``path`` atomically; returns the path.

    ``metadata`` (JSON-able after :func:`jsonable`) is stored next to the reserved keys
    (:data:`RESERVED_KEYS`), which it must not contain.
    """
    if not isinstance(agent, DqnAgent):
        raise TypeError(f"agent = {agent!r}: expected a DqnAgent")
    extra = dict(metadata or {})
    clash = sorted(set(extra) & set(RESERVED_KEYS))
    if clash:
        raise ValueError(f"metadata keys {clash} are written by save_policy itself: rename them")
    meta = {
        **jsonable(extra),
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": agent.config.to_dict(),
        "env_spec": agent.spec.to_dict(),
        "observation": observation_layout(agent.config.window, agent.config.features),
        "actions": action_set(agent.config.actions),
        "versions": package_versions(),
        "seed": agent.seed,
        "env_kwargs": jsonable(agent.env_kwargs),
        # what the teacher did (tuner.drl.teacher), None without one
        "teacher": jsonable(agent.teacher),
        # the loop-delay cap on its actions (tuner.drl.loopcap), None without one
        "loop_cap": None if agent.loop_cap is None else agent.loop_cap.to_dict(),
    }
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "state_dict": {k: v.detach().clone() for k, v in agent.online.state_dict().items()},
        "metadata_json": json.dumps(meta, allow_nan=False, sort_keys=True),
    }
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"cannot save policy {path}: folder {folder} does not exist")
    with atomic_write(path, binary=True) as f:
        _write_payload(payload, f)
    return path


# -- loading ---------------------------------------------------------------------------------------
class Policy:
    """A loaded policy: the greedy Q-network, its config, env spec and metadata.

    Example:
        >>> import numpy as np
        >>> from tuner.drl.agent import DqnAgent
        >>> from tuner.drl.config import DrlConfig
        >>> spec = EnvSpec(1.0, (0.01, 1.0), 1.25, 0.1, 0.005, 0.005, 0.05, 0.8, 2.0, -500.0)
        >>> pol = Policy.from_agent(DqnAgent(DrlConfig(lstm_hidden=8), spec, seed=0))
        >>> pol.greedy(np.zeros((4, 11), np.float32), np.eye(7, dtype=bool)[0])
        0
    """

    def __init__(self, net: torch.nn.Module, config: DrlConfig, spec: EnvSpec,
                 metadata: dict[str, Any], path: Path | None = None) -> None:
        self.net = net.eval()
        self.config = config
        self.spec = spec
        self.metadata = metadata
        self.path = path
        self.bounding = BoundingActor(spec.bounds, spec.discrete_factor, actions=spec.actions)
        #: The loop-delay cap on its actions (:mod:`tuner.drl.loopcap`), or ``None``.
        cap = metadata.get("loop_cap")
        self.loop_cap = None if cap is None else LoopCap.from_dict(cap)

    @classmethod
    def from_agent(cls, agent: DqnAgent) -> Policy:
        """A frozen copy of ``agent``'s current online network."""
        net = build_network(agent.config)
        net.load_state_dict(agent.online.state_dict())
        net.requires_grad_(False)
        pol = cls(net, agent.config, agent.spec, {"seed": agent.seed})
        pol.loop_cap = agent.loop_cap
        return pol

    def new_state(self) -> PolicyState:
        return PolicyState(self.bounding, window=self.config.window,
                           n_features=self.config.n_features, cap=self.loop_cap,
                           features=FEATURE_SETS[self.config.features])

    def greedy(self, stack: np.ndarray, mask: np.ndarray) -> int:
        """The allowed action with the largest Q-value."""
        return greedy_action(self.net, stack, mask)

    def q_values(self, stack: np.ndarray) -> np.ndarray:
        """Q-values of every action for one window ``(W, F)``."""
        with torch.no_grad():
            return self.net(torch.from_numpy(np.asarray(stack, dtype=np.float32))[None])[0].numpy()

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.net.state_dict()

    def to_agent(self, *, seed: int = 0) -> DqnAgent:
        """A learning agent that starts from these weights (for online tuning)."""
        agent = DqnAgent.from_weights(self.config, self.spec, self.net.state_dict(), seed=seed)
        agent.env_kwargs = dict(self.metadata.get("env_kwargs") or {})
        agent.loop_cap = self.loop_cap
        return agent


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = text[0] if text else ""
    if "weights_only" in first or "Weights only load failed" in first:
        # PyTorch's text goes on to advise weights_only=False, which would run code from the
        # file: never repeat that advice for a file we refuse to trust.
        first = "not a plain tensor file (a safe load refuses it)"
    return f"{type(exc).__name__}: {first}".rstrip(": ")


def _expect(cond: bool, path: Path, what: str) -> None:
    if not cond:
        raise PolicyError(f"policy file {path} is incompatible: {what}")


def load_policy(path: str | Path) -> Policy:
    """Read and validate a policy file (see the module docstring for the errors raised)."""
    path = Path(path)
    if not path.exists():
        raise PolicyNotFoundError(f"policy file not found: {path}")
    if not path.is_file():
        raise PolicyError(f"policy path {path} is not a file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # zip/pickle/EOF errors differ by damage: report them as one kind
        raise PolicyError(f"policy file {path} is unreadable (truncated or corrupt?): "
                          f"{_first_line(exc)}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise PolicyError(f"{path} is not a cathlab DRL policy file (format {got!r}, expected "
                          f"{FORMAT!r})")
    version = payload.get("format_version")
    _expect(version == FORMAT_VERSION, path,
            f"format version {version!r}, this cathlab reads version {FORMAT_VERSION}")
    state_dict = payload.get("state_dict")
    meta_json = payload.get("metadata_json")
    if not isinstance(state_dict, dict) or not isinstance(meta_json, str):
        raise PolicyError(f"policy file {path} is corrupt: 'state_dict' (dict) or "
                          "'metadata_json' (str) missing")
    try:
        meta = json.loads(meta_json)
    except json.JSONDecodeError as exc:
        raise PolicyError(f"policy file {path} is corrupt: metadata is not JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise PolicyError(f"policy file {path} is corrupt: metadata is not a JSON object")

    try:
        config = DrlConfig.from_dict(meta.get("config"))
        spec = EnvSpec.from_dict(meta.get("env_spec"))
    except (TypeError, ValueError) as exc:
        raise PolicyError(f"policy file {path} is incompatible: {exc}") from exc
    feature_names = list(FEATURE_SETS[config.features])
    table_expected = [list(a) for a in ACTION_SETS[config.actions]]
    obs = meta.get("observation") or {}
    _expect(obs.get("n_features") == len(feature_names), path,
            f"observation size {obs.get('n_features')!r}, this cathlab computes "
            f"{len(feature_names)}")
    names = obs.get("feature_names")
    if names != feature_names:
        if isinstance(names, list):
            pairs = enumerate(zip(names, feature_names, strict=False))
            diff = ", ".join(f"{i}: {a!r} != {b!r}" for i, (a, b) in pairs if a != b) or "length"
        else:
            diff = repr(names)
        _expect(False, path, f"feature names differ ({diff}); expected {feature_names}")
    acts = meta.get("actions") or {}
    table = acts.get("table")
    _expect(isinstance(table, list) and len(table) == len(table_expected), path,
            f"action count {len(table) if isinstance(table, list) else table!r}, this cathlab "
            f"has {len(table_expected)}")
    _expect(table == table_expected, path, f"action set {table!r}, expected {table_expected}")
    _expect((config.features, config.actions, config.reward) ==
            (spec.features, spec.actions, spec.reward_kind), path,
            f"config and env spec disagree on features/actions/reward: "
            f"{(config.features, config.actions, config.reward)} vs "
            f"{(spec.features, spec.actions, spec.reward_kind)}")
    _expect(obs.get("window") == config.window, path,
            f"observation window {obs.get('window')!r} differs from config.window {config.window}")

    net = build_network(config)
    expected = net.state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    _expect(not missing and not unexpected, path,
            f"network weights: missing {missing}, unexpected {unexpected}")
    shapes = [f"{k} {tuple(state_dict[k].shape)} != {tuple(v.shape)}" for k, v in expected.items()
              if not isinstance(state_dict[k], torch.Tensor) or state_dict[k].shape != v.shape]
    _expect(not shapes, path, f"network weight shapes differ: {'; '.join(shapes)}")
    bad = [k for k, v in state_dict.items() if not bool(torch.isfinite(v).all())]
    if bad:
        raise PolicyError(f"policy file {path} is corrupt: non-finite weights in {bad}")
    net.load_state_dict(state_dict)
    net.requires_grad_(False)
    try:
        return Policy(net, config, spec, meta, path=path)
    except (TypeError, ValueError) as exc:  # a malformed loop_cap
        raise PolicyError(f"policy file {path} is incompatible: {exc}") from exc
