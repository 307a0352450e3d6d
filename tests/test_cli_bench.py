"""`eventstl bench`: finds the benchmarks in the package and reports their results."""

from __future__ import annotations

import json
from pathlib import Path

import eventstl
from eventstl.bench import bench_prep
from eventstl.cli import main
from eventstl.cli.bench import benchmark_names


def test_bench_prep_prints_json_results(capsys, monkeypatch) -> None:
    monkeypatch.setattr(bench_prep, "RUNS", 1)  # what is reported, not how fast: one run
    assert main(["bench", "--only", "prep", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert set(results) == {"prep"}
    prep = results["prep"]
    assert prep["runs"] == 1 and prep["cold_median_s"] > 0.0
    assert (prep["components"], prep["states"], prep["edges"]) == (9, 17, 29)
    assert prep["monolithic_states"] == 280 and prep["monolithic_edges"] == 21120


def test_unknown_benchmark_is_bad_input(capsys) -> None:
    assert main(["bench", "--only", "nosuch"]) == 2
    error = capsys.readouterr().err
    assert "unknown benchmark 'nosuch'" in error and "prep" in error


def test_the_benchmarks_and_their_missions_are_in_the_package() -> None:
    assert {"prep", "control", "scale", "latency"} <= set(benchmark_names())
    examples = Path(eventstl.__file__).parent / "examples"
    assert (examples / "paper_multi.yaml").is_file()
    assert (examples / "paper_physical.yaml").is_file()
