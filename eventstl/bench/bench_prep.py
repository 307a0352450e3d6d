"""Preparation benchmark: examples/paper_multi.yaml from file to automata with compiled labels.

The paper took 75 s for its one automaton (280 states, 21,120 edges), the reference code
26 min; the target is well under 1 s cold. eventstl builds one small automaton per item (the
planner's components); the one-product automaton is timed beside it (`monolithic`). Each run
loads and parses the mission file, abstracts the spec and builds the automata:

- cold: an empty cache directory, so Spot translates and the labels are compiled (and the
  entry is written);
- warm: the entry written by a cold run is loaded.

Medians of a few runs in this process, plus one cold run as the first translation of a fresh
process (Spot keeps no state between processes; imports are excluded, as they are paid once
per command anyway). The a-priori feedback on the same automaton is timed too.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from eventstl.base_station.apriori import apriori_feedback
from eventstl.base_station.automaton import build_product
from eventstl.spec.abstraction import abstract
from eventstl.spec.mission import load_mission

MISSION = Path(__file__).resolve().parents[1] / "examples" / "paper_multi.yaml"
RUNS = 5

FRESH_PROCESS = """
import sys, tempfile, time
from eventstl.base_station.automaton import build_product
from eventstl.spec.abstraction import abstract
from eventstl.spec.mission import load_mission
start = time.perf_counter()
automaton = build_product(abstract(load_mission(sys.argv[1])), tempfile.mkdtemp())
print(time.perf_counter() - start)
"""


def prepare(cache_dir: str, monolithic: bool = False) -> tuple[float, object]:
    """Seconds from the mission file to the automata, and the automata."""
    start = time.perf_counter()
    automaton = build_product(abstract(load_mission(MISSION)), cache_dir, monolithic=monolithic)
    return time.perf_counter() - start, automaton


def run(json: bool = False) -> dict:
    cold, warm, apriori, monolithic = [], [], [], []
    for _ in range(RUNS):
        with tempfile.TemporaryDirectory() as cache_dir:
            seconds, one_product = prepare(cache_dir, monolithic=True)
            monolithic.append(seconds)
        with tempfile.TemporaryDirectory() as cache_dir:
            seconds, automaton = prepare(cache_dir)
            if automaton.from_cache:
                raise RuntimeError("a cold run found a cache entry")
            cold.append(seconds)
            seconds, automaton = prepare(cache_dir)
            if not automaton.from_cache:
                raise RuntimeError("a warm run missed the cache")
            warm.append(seconds)
            mission = load_mission(MISSION)
            abstraction = abstract(mission)
            start = time.perf_counter()
            apriori_feedback(mission, abstraction, automaton)
            apriori.append(time.perf_counter() - start)
    fresh = subprocess.run(
        [sys.executable, "-c", FRESH_PROCESS, str(MISSION)],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    results = {
        "mission": MISSION.name,
        "components": len(automaton.components),
        "states": automaton.num_states,
        "edges": automaton.num_edges,
        "monolithic_states": one_product.num_states,
        "monolithic_edges": one_product.num_edges,
        "monolithic_cold_median_s": statistics.median(monolithic),
        "cold_median_s": statistics.median(cold),
        "cold_fresh_process_s": float(fresh.stdout.strip()),
        "warm_median_s": statistics.median(warm),
        "apriori_feedback_median_s": statistics.median(apriori),
        "runs": RUNS,
    }
    if not json:
        print(
            f"{results['mission']} -> {results['components']} automata, {results['states']} "
            f"states, {results['edges']} edges: "
            f"cold median {results['cold_median_s']:.3f} s (fresh process "
            f"{results['cold_fresh_process_s']:.3f} s), warm median "
            f"{results['warm_median_s']:.3f} s; a-priori feedback median "
            f"{results['apriori_feedback_median_s']:.3f} s ({RUNS} runs); one automaton of "
            f"{results['monolithic_states']} states, {results['monolithic_edges']} edges: cold "
            f"median {results['monolithic_cold_median_s']:.3f} s (paper 75 s, reference code "
            "26 min)"
        )
    return results


if __name__ == "__main__":
    run()
