"""The shipped scenarios (package data in ``cathlab/scenarios/``, linked as ``scenarios/`` at the
repository root) and how a name on the command line finds a scenario file.

Example:
    >>> resolve_scenario("paper").name
    'paper.toml'
    >>> resolve_scenario("papr")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    cathlab.scenario.configs.ScenarioError: scenario 'papr' not found; did you mean 'paper'? (shipped: ...)
"""

from __future__ import annotations

from pathlib import Path

from cathlab.scenario.configs import ScenarioError

#: Shipped scenarios: a bare name like ``paper`` resolves here (after ``./scenarios``).
SHIPPED = Path(__file__).resolve().parents[1] / "scenarios"
DEFAULT_SCENARIO = "paper"


def shipped_names() -> list[str]:
    """The names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in SHIPPED.glob("*.toml"))


def resolve_scenario(name: str) -> Path:
    """A path as given, else ``scenarios/NAME.toml`` (cwd first, then the shipped folder).

    A bare name that is neither is a :class:`ScenarioError` listing the shipped scenarios,
    with the closest one suggested."""
    p = Path(name)
    if p.suffix == ".toml" or p.exists():
        return p
    for base in (Path.cwd() / "scenarios", SHIPPED):
        cand = base / f"{name}.toml"
        if cand.is_file():
            return cand
    if "/" not in name and not p.suffix:
        from cathlab.edge import did_you_mean

        names = shipped_names()
        raise ScenarioError(f"scenario {name!r} not found{did_you_mean(name, names)} (shipped: "
                            f"{', '.join(names)}; or give a .toml file)")
    return p


__all__ = ["DEFAULT_SCENARIO", "SHIPPED", "resolve_scenario", "shipped_names"]
