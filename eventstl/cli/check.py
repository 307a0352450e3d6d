"""`eventstl check MISSION [--json] [--dot FILE]`: parse, abstract, build the automaton, and
print its size, build time and the a-priori feedback.

Warnings are information for the user, not failures: a valid mission exits 0 whatever the
feedback says; bad input is a MissionError (exit 2, from the dispatcher).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from eventstl.cli.interruptible import run_in_child
from eventstl.feedback import Feedback, FeedbackKind, Severity
from eventstl.spec.abstraction import COND, Abstraction, Proposition, abstract, condition_text
from eventstl.spec.ast import Mission
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import load_mission

if TYPE_CHECKING:
    from rich.console import Console

    from eventstl.base_station.automaton import ProductAutomaton

PROPOSITION_COLUMNS = ("name", "item", "kind", "window s", "trigger", "robots", "predicate")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "check",
        help="parse a mission, build its automaton, print its size and the a-priori feedback",
        description="Parse MISSION, abstract its spec to LTL, build the Büchi automaton (cached "
        "by spec hash in $EVENTSTL_CACHE_DIR or ~/.cache/eventstl) and print the propositions, "
        "the automaton's size and build time, and the a-priori feedback: possibly conflicting "
        "CBFs, inadmissible event combinations, realizability, goals out of reach in time. "
        "Exit 0 for any valid mission (feedback is advice), 2 for bad input.",
    )
    parser.add_argument("mission", metavar="MISSION", help="mission file (YAML)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")
    parser.add_argument("--dot", metavar="FILE",
                        help="write the automata as Graphviz to FILE (one cluster per item)")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 when the a-priori feedback has a warning (for CI)")
    parser.add_argument("--monolithic", action="store_true",
                        help="build the paper's one automaton of the whole spec instead of one "
                        "per item (exponential in the items: for comparisons)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    abstraction = abstract(mission)
    # Spot is imported here, not at the top (the CLI must load on robot computers without
    # it), and before the child is forked, which then has it already.
    import eventstl.base_station.apriori  # noqa: F401
    # Spot holds the GIL while it works: in a child process, so Ctrl-C ends `check` at once.
    report, dot, warned = run_in_child(analyse, mission, abstraction, args.monolithic,
                                       args.dot is not None)
    if args.dot:
        try:
            Path(args.dot).write_text(dot)
        except OSError as failure:
            reason = failure.strerror or str(failure)
            raise MissionError(f"cannot write --dot file: {reason}", args.dot) from None
    if args.json:
        sys.stdout.write(json.dumps(report, indent=2) + "\n")
    elif sys.stdout.isatty():
        from rich.console import Console  # rich for a terminal only: --json and pipes skip it

        print_rich(report, Console())
    else:
        sys.stdout.write(plain_text(report))
    return 1 if args.strict and warned else 0


def analyse(mission: Mission, abstraction: Abstraction, monolithic: bool, dot: bool
            ) -> tuple[dict[str, Any], str | None, bool]:
    """Build the automata and the a-priori feedback: the report, the Graphviz text (if `dot`)
    and whether the feedback has a warning."""
    from eventstl.base_station.apriori import apriori_feedback
    from eventstl.base_station.automaton import build_product

    automaton = build_product(abstraction, monolithic=monolithic)
    start = time.perf_counter()
    feedback = apriori_feedback(mission, abstraction, automaton)
    feedback_time_s = time.perf_counter() - start
    report = check_report(mission, abstraction, automaton, feedback, feedback_time_s)
    warned = any(entry.severity == Severity.WARNING for entry in feedback)
    return report, automaton.to_dot() if dot else None, warned


def check_report(
    mission: Mission,
    abstraction: Abstraction,
    automaton: ProductAutomaton,
    feedback: list[Feedback],
    feedback_time_s: float,
) -> dict[str, Any]:
    """Everything `check` shows, as JSON-ready data (the `--json` output)."""
    realizable = next(
        (entry.data["realizable"] for entry in feedback
         if entry.kind == FeedbackKind.REALIZABILITY), None
    )
    return {
        "mission": {
            "name": mission.name,
            "path": mission.source_path,
            "robots": list(mission.robot_names),
            "events": list(mission.events),
        },
        "ltl": abstraction.ltl,
        "items": len(mission.spec.items),
        "parts": len(abstraction.parts),
        "spec_hash": abstraction.spec_hash,
        "propositions": [_proposition_data(abstraction, prop) for prop in abstraction.propositions],
        "predicates": len(abstraction.predicates),
        "cbfs": sum(len(p.robots) for p in abstraction.propositions if p.kind != COND),
        "automaton": {
            "components": len(automaton.components),
            "states": automaton.num_states,
            "edges": automaton.num_edges,
            "accepting": sum(len(c.automaton.accepting) for c in automaton.components),
            "product_states_bound": automaton.product_states_bound,
            "build_time_s": automaton.build_time_s,
            "cached": automaton.from_cache,
        },
        "feedback": [entry.to_dict() for entry in feedback],
        "feedback_time_s": feedback_time_s,
        "realizable": realizable,
    }


def _proposition_data(abstraction: Abstraction, prop: Proposition) -> dict[str, Any]:
    return {
        "name": prop.name,
        "item": prop.item,
        "kind": prop.kind,
        "a": prop.a,
        "b": None if math.isinf(prop.b) else prop.b,  # JSON has no infinity: null = forever
        "trigger": None if prop.trigger is None else condition_text(prop.trigger),
        "robots": list(prop.robots),
        "predicate": abstraction.predicate_text(prop),
    }


def _proposition_row(prop: dict[str, Any]) -> tuple[str, ...]:
    end = "inf" if prop["b"] is None else f"{prop['b']:g}"
    window = "-" if prop["kind"] == COND else f"[{prop['a']:g}, {end}]"
    return (
        prop["name"],
        prop["item"],
        prop["kind"],
        window,
        prop["trigger"] or "-",
        " ".join(prop["robots"]) or "-",
        prop["predicate"],
    )


def _headline(report: dict[str, Any]) -> list[str]:
    mission = report["mission"]
    automaton = report["automaton"]
    events = ", ".join(mission["events"]) or "none"
    if automaton["cached"]:
        how = f"loaded from cache in {automaton['build_time_s']:.3f} s"
    else:
        how = f"built in {automaton['build_time_s']:.3f} s"
    return [
        f"mission {mission['name']} ({mission['path']}): "
        f"{_count(len(mission['robots']), 'robot')} {', '.join(mission['robots'])}; "
        f"events: {events}",
        f"LTL: {report['ltl']}",
        f"{_count(len(report['propositions']), 'proposition')} over "
        f"{_count(report['predicates'], 'predicate')}, "
        f"{_count(report['cbfs'], 'CBF')} (proposition, robot)",
        f"automata: {_count(automaton['components'], 'component')} "
        f"({_per(automaton['components'], report['items'], report['parts'])}), "
        f"{_count(automaton['states'], 'state')}, {_count(automaton['edges'], 'edge')}, "
        f"{automaton['accepting']} accepting, never multiplied out "
        f"(one automaton could need up to {_bound(automaton['product_states_bound'])} states); "
        f"{how}",
    ]


def _bound(states: int) -> str:
    return f"{states:,}" if states < 10**9 else f"{float(states):.1e}"


def _per(components: int, items: int, parts: int) -> str:
    """What each automaton stands for: an item, a part (top-level conjunct) of one, or all."""
    if components == items == parts:
        return "one per item"
    return "one per top-level conjunct of an item" if components == parts else "whole spec"


def _count(number: int, noun: str) -> str:
    return f"{number} {noun}" if number == 1 else f"{number} {noun}s"


def plain_text(report: dict[str, Any]) -> str:
    """The report as aligned plain text (for pipes, logs and files)."""
    lines = _headline(report)[:2] + [""]
    rows = [PROPOSITION_COLUMNS] + [_proposition_row(p) for p in report["propositions"]]
    widths = [max(len(row[column]) for row in rows) for column in range(len(PROPOSITION_COLUMNS))]
    for row in rows:
        cells = [cell.ljust(width) for cell, width in zip(row, widths, strict=True)]
        lines.append("  " + "  ".join(cells).rstrip())
    lines += [""] + _headline(report)[2:]
    lines.append(f"a-priori feedback ({report['feedback_time_s']:.2f} s):")
    for entry in report["feedback"]:
        lines.append(f"  {entry['severity']}: {entry['message']}")
    return "\n".join(lines) + "\n"


def print_rich(report: dict[str, Any], console: Console) -> None:
    """The report with a table and colours, for a terminal."""
    from rich.table import Table
    from rich.text import Text

    headline = _headline(report)
    console.print(headline[0], highlight=False, markup=False)
    console.print(headline[1], highlight=False, markup=False)
    table = Table(title="propositions")
    for column in PROPOSITION_COLUMNS:
        table.add_column(column, overflow="fold")
    for prop in report["propositions"]:
        table.add_row(*_proposition_row(prop))
    console.print(table)
    for line in headline[2:]:
        console.print(line, highlight=False, markup=False)
    console.print(f"a-priori feedback ({report['feedback_time_s']:.2f} s):", highlight=False)
    for entry in report["feedback"]:
        style = "bold yellow" if entry["severity"] == "warning" else "green"
        console.print(Text.assemble("  ", (entry["severity"], style), ": ", entry["message"]))
