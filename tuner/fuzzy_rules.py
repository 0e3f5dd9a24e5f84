"""The fuzzy PID's 49-rule tables (ΔKp, ΔKi, ΔKd over e x de; shared/fuzzy_pid_rules.md):
the seven linguistic terms, the universe, and the parsed read-only tables that
:mod:`tuner.fuzzy` infers over.

Example:
    >>> int(DKP_RULES[0, 0]), int(DKI_RULES[0, 0]), int(DKD_RULES[3, 3])   # PB, NB, NS
    (3, -3, -1)
"""

from __future__ import annotations

import numpy as np

#: Linguistic terms, in universe order; term ``TERMS[i]`` is centred at ``i - 3``.
TERMS: tuple[str, ...] = ("NB", "NM", "NS", "ZO", "PS", "PM", "PB")
_TERM_VALUE = {name: i - 3 for i, name in enumerate(TERMS)}

#: Half-width of the universe [-UNIVERSE, UNIVERSE] of inputs and outputs.
UNIVERSE = 3.0

# Rows are e = NB..PB, columns de = NB..PB: the standard table (shared/fuzzy_pid_rules.md).
_DKP_TEXT = """
PB PB PM PM PS ZO ZO
PB PB PM PS PS ZO NS
PM PM PM PS ZO NS NS
PM PM PS ZO NS NM NM
PS PS ZO NS NS NM NM
PS ZO NS NM NM NM NB
ZO ZO NM NM NM NB NB
"""
_DKI_TEXT = """
NB NB NM NM NS ZO ZO
NB NB NM NS NS ZO ZO
NB NM NS NS ZO PS PS
NM NM NS ZO PS PM PM
NM NS ZO PS PS PM PB
ZO ZO PS PS PM PB PB
ZO ZO PS PM PM PB PB
"""
_DKD_TEXT = """
PS NS NB NB NB NM PS
PS NS NB NM NM NS ZO
ZO NS NM NM NS NS ZO
ZO NS NS NS NS NS ZO
ZO ZO ZO ZO ZO ZO ZO
PB NS PS PS PS PS PB
PB PM PM PM PS PS PB
"""


def parse_rule_table(text: str) -> np.ndarray:
    """Parse a 7x7 table of term names (rows e = NB..PB, columns de = NB..PB) to ints -3..3."""
    rows = [line.split() for line in text.strip().splitlines()]
    if len(rows) != 7 or any(len(r) != 7 for r in rows):
        raise ValueError(
            f"rule table: expected 7 rows of 7 terms, got rows of {[len(r) for r in rows]}"
        )
    try:
        table = np.array([[_TERM_VALUE[t] for t in r] for r in rows], dtype=np.int64)
    except KeyError as exc:
        raise ValueError(
            f"rule table: unknown term {exc.args[0]!r}, expected one of {TERMS}"
        ) from None
    table.setflags(write=False)
    return table


#: ΔKp, ΔKi, ΔKd rule tables: ``TABLE[i_e, i_de]`` is the output term (-3..3) of the rule
#: "if e is TERMS[i_e] and de is TERMS[i_de]". Read-only.
DKP_RULES: np.ndarray = parse_rule_table(_DKP_TEXT)
DKI_RULES: np.ndarray = parse_rule_table(_DKI_TEXT)
DKD_RULES: np.ndarray = parse_rule_table(_DKD_TEXT)
RULE_TABLES: tuple[np.ndarray, np.ndarray, np.ndarray] = (DKP_RULES, DKI_RULES, DKD_RULES)


__all__ = ["DKD_RULES", "DKI_RULES", "DKP_RULES", "RULE_TABLES", "TERMS", "UNIVERSE",
           "parse_rule_table"]
