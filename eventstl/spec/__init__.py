"""The mission language: from a mission file to what every later stage consumes.

`mission` loads and checks the YAML file (errors at file:line:col), `grammar` and `parser`
read the spec items (parsed, never evaluated), `ast` holds the result as frozen data,
`predicates` compiles each predicate to h(x) with its exact gradient, `abstraction` turns the
items into propositions (REACH, HOLD, COND) and their LTL, and `monitor` judges a recorded
trace (verdicts and robustness). Depends on nothing but `eventstl.geometry`; the base station,
the robots and the simulators all build on it.
"""
