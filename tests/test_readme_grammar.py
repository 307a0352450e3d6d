"""The README's grammar of the spec language is the parser's (its module docstring), and the
formulas the README's spec-language section shows parse, or are refused, as it says."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from eventstl.spec import parser
from eventstl.spec.errors import MissionError
from eventstl.spec.parser import parse_spec

README = Path(__file__).resolve().parent.parent / "README.md"
ROBOTS, EVENTS = ("r1", "r2"), ("alarm",)

PLACEHOLDERS = {  # the README's letters, as comparisons the parser takes
    "a": "r1.x > 0", "b": "r1.y > 0", "A": "dist(r1, [1, 0]) < 0.3",
    "B": "dist(r1, [0, 1]) < 0.3", "C": "dist(r1, [0, 0]) < 0.3", "h": "r1.x < 2",
    "mu": "dist(r1, [1.5, 0]) < 0.3",
    "psi": "F[0,5] r2.x > 0", "cond": "alarm",
}
NOT_SPEC_TEXT = {"G F p"}  # LTL, the abstraction's, not the spec language's
REFUSED = {"G[0,40] a & b": "has no temporal operator"}


def section() -> str:
    text = README.read_text()
    return text.split("## The spec language", 1)[1].split("\n## ", 1)[0]


def rules(text: str) -> dict[str, str]:
    """`name := alternatives` rules, continuation lines joined, each line's right-hand note
    (after three or more spaces) dropped, whitespace normalised."""
    found: dict[str, list[str]] = {}
    name = None
    for line in text.splitlines():
        match = re.match(r"\s*(\w+)\s*:=\s*(.*)", line)
        if match:
            name, body = match.groups()
            found[name] = [body]
        elif name and re.match(r"\s+\|", line):
            found[name].append(line.strip())
        else:
            name = None
    return {key: " ".join(" ".join(re.split(r"\s{3,}", part)[0] for part in parts).split())
            for key, parts in found.items()}


def test_the_readme_grammar_is_the_parsers() -> None:
    readme, ours = rules(section().split("```", 2)[1]), rules(parser.__doc__)
    assert len(ours) >= 8 and set(ours) <= set(readme), set(ours) - set(readme)
    for name, rule in ours.items():
        assert readme[name] == rule, name


def readme_formulas() -> list[str]:
    """The code spans after the grammar block that are whole formulas."""
    prose = section().split("```", 2)[2]
    spans = re.findall(r"`([^`]+)`", prose)
    return [span for span in spans if re.match(r"(F\[|G[\[( ]|.* U\[)", span)
            and "..." not in span and span not in NOT_SPEC_TEXT
            and re.search(r"[<>]|\b(?:" + "|".join(PLACEHOLDERS) + r")\b", span)]


def as_spec(span: str) -> str:
    text = span.replace("[a,b]", "[0,9]")
    return re.sub(r"\b(" + "|".join(PLACEHOLDERS) + r")\b",
                  lambda match: PLACEHOLDERS[match.group(1)], text)


def test_the_readme_shows_formulas() -> None:
    assert len(readme_formulas()) >= 12 and set(REFUSED) <= set(readme_formulas())


@pytest.mark.parametrize("span", readme_formulas())
def test_each_formula_the_readme_shows_parses_or_is_refused_as_it_says(span: str) -> None:
    if span in REFUSED:
        with pytest.raises(MissionError, match=REFUSED[span]):
            parse_spec(as_spec(span), robots=ROBOTS, events=EVENTS)
    else:
        assert len(parse_spec(as_spec(span), robots=ROBOTS, events=EVENTS).items) == 1


@pytest.mark.parametrize(("formula", "message"), [
    ("G[0,9] F[0,1] G[0,1] r1.x < 1", "nest at most two deep"),
    ("G(alarm -> G(alarm -> G(alarm -> F[0,1] r1.x < 1)))", "at most 2 nested G"),
    ("G(alarm & r1.x > 1 -> F[0,1] r1.x < 1)", "a condition is either events"),
])
def test_what_the_readme_says_is_refused_is_refused_with_a_hint(formula: str,
                                                                message: str) -> None:
    with pytest.raises(MissionError, match=message):
        parse_spec(formula, robots=ROBOTS, events=EVENTS)
