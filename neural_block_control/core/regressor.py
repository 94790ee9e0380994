"""High-order regressor terms of the RHONN, model (3) of the paper.

Each block's prediction is linear in its adjustable weights, x_j(k+1) = w_j . z_j(chi(k))
plus the fixed-weight term, and z_j is a list of high-order terms: products of powers of
S(chi1), S(chi2). Written as strings so they live in YAML:

    "S(chi1)"              the paper's (18) term
    "S(chi1)^2*S(chi2)"    a high-order term
    "1"                    a bias (the empty product)

Block 1 may only use chi1, block 2 chi1 and chi2: the nonlinear block-controllable form (1)
that the block control law inverts needs that triangular structure.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import partial
from typing import Callable, Sequence

_FACTOR = re.compile(r"^S\(chi([12])\)(?:\^([1-9]))?$")

#: eq. (18): x1 uses [S(chi1)], x2 uses [S(chi1), S(chi2)]
PAPER_BLOCK1 = ("S(chi1)",)
PAPER_BLOCK2 = ("S(chi1)", "S(chi2)")


@dataclass(frozen=True)
class Term:
    """One regressor entry: prod over (state index, power) of S(chi_index)^power."""

    text: str
    factors: tuple[tuple[int, int], ...]

    def __call__(self, s: Sequence[float]) -> float:
        value = 1.0
        for index, power in self.factors:
            value *= s[index] ** power if power != 1 else s[index]
        return value


def _first(s: Sequence[float]) -> list[float]:
    return [s[0]]


def _both(s: Sequence[float]) -> list[float]:
    return [s[0], s[1]]


def _picked(picks: tuple[int, ...], s: Sequence[float]) -> list[float]:
    return [s[i] for i in picks]


def _products(terms: tuple[Term, ...], s: Sequence[float]) -> list[float]:
    return [term(s) for term in terms]


def _evaluator(terms: tuple[Term, ...], picks: tuple[int, ...] | None) -> Callable[[Sequence[float]], list[float]]:
    """z(s) for these terms; the paper's (18) regressors, [S(chi1)] and [S(chi1), S(chi2)]
    picked from s = (S(chi1), S(chi2)), as literals: the loop evaluates three regressors a
    joint a sample. Module-level functions, so a Regressor pickles."""
    if picks == (0,):
        return _first
    if picks == (0, 1):
        return _both
    if picks is not None:
        return partial(_picked, picks)
    return partial(_products, terms)


def parse_term(text: str, block: int) -> Term:
    """Parse one term for `block` (1 or 2); the error names the term and what is allowed."""
    cleaned = text.replace(" ", "")
    if cleaned == "1":
        return Term(text=cleaned, factors=())
    factors: list[tuple[int, int]] = []
    for part in cleaned.split("*"):
        match = _FACTOR.match(part)
        if match is None:
            raise ValueError(
                f"regressor term {text!r}: each factor must be S(chi1) or S(chi2), "
                "optionally ^1..^9, joined by '*', or the bias '1'"
            )
        state = int(match.group(1))
        if state > block:
            raise ValueError(
                f"regressor term {text!r} of block {block} uses chi{state}: block {block} "
                f"may only use chi1..chi{block} (block-controllable form)"
            )
        factors.append((state - 1, int(match.group(2) or 1)))
    return Term(text=cleaned, factors=tuple(factors))


@dataclass(frozen=True)
class Regressor:
    """The regressor z_j of one block: evaluates every term on the activations s."""

    terms: tuple[Term, ...]

    def __post_init__(self) -> None:
        # first-order terms only (the paper's (18)): pick the activations, no products
        simple = all(len(t.factors) == 1 and t.factors[0][1] == 1 for t in self.terms)
        picks = tuple(t.factors[0][0] for t in self.terms) if simple else None
        object.__setattr__(self, "evaluate", _evaluator(self.terms, picks))

    @classmethod
    def parse(cls, texts: Sequence[str], block: int) -> "Regressor":
        if len(texts) == 0:
            raise ValueError(f"regressor of block {block}: needs at least one term")
        terms = tuple(parse_term(t, block) for t in texts)
        seen = [t.text for t in terms]
        if len(set(seen)) != len(seen):
            raise ValueError(f"regressor of block {block}: repeated term in {list(texts)}")
        return cls(terms)

    def __len__(self) -> int:
        return len(self.terms)

    #: z(s) as a plain function (set by __post_init__): what the loop calls every sample
    evaluate: Callable[[Sequence[float]], list[float]] = field(init=False, repr=False, compare=False)

    def __call__(self, s: Sequence[float]) -> list[float]:
        return self.evaluate(s)

    @property
    def names(self) -> list[str]:
        return [t.text for t in self.terms]
