"""`eventstl bench`: run the benchmarks of `eventstl.bench`.

Benchmarks are timing measurements, not tests: each `eventstl/bench/bench_*.py` has
`run(json: bool) -> dict` returning named results; one with `ONLY_WHEN_ASKED = True` (the
hour-long soak) runs only when named with --only. They are part of the package, so an
installed eventstl (deploy/install.sh) runs them as a checkout does; the example missions
they use ship with it too.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys

from eventstl.signals import EXIT_INTERRUPTED
from eventstl.spec.errors import MissionError

PACKAGE = "eventstl.bench"


def benchmark_names() -> list[str]:
    """NAME of every `eventstl/bench/bench_NAME.py`, sorted."""
    package = importlib.import_module(PACKAGE)
    return sorted(module.name.removeprefix("bench_")
                  for module in pkgutil.iter_modules(package.__path__)
                  if module.name.startswith("bench_"))


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="run the benchmarks (automaton prep, control step, QP, drivers, event latency, "
        "faults of the robot computer)",
        description="Run eventstl's benchmarks (eventstl/bench/) and print their results "
        "(median/p95 times). Not tests: numbers depend on the machine.",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--only", metavar="NAME", action="append", default=[],
        help="run only eventstl/bench/bench_NAME.py (repeatable), e.g. --only control",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    names = benchmark_names()
    if not names:
        raise MissionError(f"no benchmarks found in {PACKAGE}")
    unknown = sorted(set(args.only) - set(names))
    if unknown:
        raise MissionError(f"unknown benchmark {unknown[0]!r} (known: {', '.join(names)})")
    results = {}
    interrupted = None  # the benchmark Ctrl-C stopped, if one did
    for name in names:
        if args.only and name not in args.only:
            continue
        module = importlib.import_module(f"{PACKAGE}.bench_{name}")
        if not args.only and getattr(module, "ONLY_WHEN_ASKED", False):
            continue  # an hour-long soak runs only by name
        if not args.json:
            sys.stdout.write(f"== {name}\n")
            sys.stdout.flush()
        try:
            results[name] = module.run(json=args.json)
        except KeyboardInterrupt:  # Ctrl-C: keep what the finished benchmarks measured
            interrupted = name
            break
    if interrupted is not None:
        sys.stderr.write(f"interrupted during {interrupted}; results of "
                         f"{', '.join(results) or 'no benchmark'} kept\n")
    if args.json:
        document = {**results, **({} if interrupted is None else {"interrupted": interrupted})}
        sys.stdout.write(json.dumps(document, indent=2, sort_keys=True) + "\n")
    return 0 if interrupted is None else EXIT_INTERRUPTED
