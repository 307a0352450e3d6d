"""eventstl's benchmarks: timing measurements, not tests (`eventstl bench`).

Each `bench_NAME.py` has `run(json: bool) -> dict` returning named results; `eventstl bench
--only NAME` runs one. They are part of the package so an installed eventstl runs them; the
example missions they use are package data (`eventstl/examples`, the checkout's examples/).
"""
