"""`eventstl bench`: run the benchmarks in the checkout's bench/ folder.

Benchmarks are timing measurements, not tests: each `bench/bench_*.py` has
`run(json: bool) -> dict` returning named results; one with `ONLY_WHEN_ASKED = True` (the
hour-long soak) runs only when named with --only. They live beside the package (not in it)
so they can import test-only tools; this command finds them from the source checkout.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

from eventstl.spec.errors import MissionError


def bench_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "bench"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="run the benchmarks (automaton prep, control step, QP, drivers, event latency, "
        "faults of the robot computer)",
        description="Run eventstl's benchmarks from the source checkout's bench/ folder and "
        "print their results (median/p95 times). Not tests: numbers depend on the machine.",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--only", metavar="NAME", action="append", default=[],
        help="run only bench/bench_NAME.py (repeatable), e.g. --only control",
    )
    parser.set_defaults(run=run)


def _load(path: Path):
    """Import a bench file as a module (registered, so dataclasses in it work)."""
    name = f"eventstl_bench_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def run(args: argparse.Namespace) -> int:
    folder = bench_dir()
    paths = sorted(folder.glob("bench_*.py")) if folder.is_dir() else []
    if not paths:
        raise MissionError(f"no benchmarks found in {folder} (they ship with the source checkout)")
    if args.only:
        wanted = {f"bench_{name}" for name in args.only}
        unknown = wanted - {path.stem for path in paths}
        if unknown:
            known = ", ".join(path.stem.removeprefix("bench_") for path in paths)
            name = sorted(unknown)[0].removeprefix("bench_")
            raise MissionError(f"unknown benchmark {name!r} (known: {known})")
        paths = [path for path in paths if path.stem in wanted]
    results = {}
    for path in paths:
        name = path.stem.removeprefix("bench_")
        module = _load(path)
        if not args.only and getattr(module, "ONLY_WHEN_ASKED", False):
            continue  # an hour-long soak runs only by name
        if not args.json:
            sys.stdout.write(f"== {name}\n")
            sys.stdout.flush()
        results[name] = module.run(json=args.json)
    if args.json:
        sys.stdout.write(json.dumps(results, indent=2, sort_keys=True) + "\n")
    return 0
