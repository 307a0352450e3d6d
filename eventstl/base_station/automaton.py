"""The Büchi automaton of the abstract spec (paper Sec. V-A, LTL2Buchi), as plain Python data.

Spot translates the abstraction's LTL into a state-based Büchi automaton. Its edge labels
(BDDs) are compiled once into cubes: a cube is a pair (positive mask, negative mask) over the
bits of `ap_names`, and a valuation (an int with one bit per proposition or event that is
true) satisfies it iff it has every positive bit and no negative bit. A label is the
disjunction of its cubes, an irredundant sum of products (Minato's ISOP, which is how Spot's
HOA printer writes labels; reading them from the HOA text is ~7x faster than walking the BDDs
from Python). Checking one state's out-edges is then a few integer operations per cube.

The compiled automaton is cached on disk as JSON under the abstraction's spec hash, the Spot
version and the translation options, so only the first `eventstl check` of a spec pays for
Spot. A cache entry that cannot be read or does not match is rebuilt, never fatal.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import spot

from eventstl.spec.abstraction import COND, Abstraction

# spot.translate(ltl, 'Buchi', 'state-based', 'small') without the simulation-based
# reductions: they take ~70% of the translation of the four-robot spec (0.55 s of 0.75 s) and
# removed no state or edge on any spec of this language we tried (the paper's three, untils,
# nested and predicate triggers, disjunctions). Part of the cache key.
TRANSLATE_OPTIONS = ("Buchi", "state-based", "small")
TRANSLATE_XARGS = "simul=0,ba-simul=0"
CACHE_FORMAT = 1

Cube = tuple[int, int]


@dataclass(frozen=True)
class Edge:
    """A transition src -> dst, taken when the valuation satisfies one of `cubes`.

    `label` is the same condition as text over the proposition and event names.
    """

    src: int
    dst: int
    cubes: tuple[Cube, ...]
    label: str


@dataclass(frozen=True)
class Automaton:
    """A state-based Büchi automaton over the abstraction's propositions and events.

    Bit `ap_bit[name]` of a valuation is proposition or event `name`; `ap_names` lists the
    abstraction's propositions in order, then its events. `event_mask`, `condition_mask` and
    `controllable_mask` select the events, the COND propositions and the REACH/HOLD ones.
    `build_time_s` is the time Spot and the label compilation took, or the cache load time
    when `from_cache`.
    """

    ap_names: tuple[str, ...]
    ap_bit: dict[str, int]
    event_mask: int
    condition_mask: int
    controllable_mask: int
    num_states: int
    initial: int
    accepting: frozenset[int]
    edges: tuple[tuple[Edge, ...], ...]
    spec_hash: str
    build_time_s: float
    from_cache: bool

    @property
    def num_edges(self) -> int:
        return sum(len(out) for out in self.edges)

    def edges_from(self, state: int) -> tuple[Edge, ...]:
        return self.edges[state]

    def edge_allows(self, edge: Edge, valuation_mask: int) -> bool:
        """Whether the valuation (bit set = true) satisfies the edge's label."""
        return any(
            valuation_mask & positive == positive and not valuation_mask & negative
            for positive, negative in edge.cubes
        )

    def mask(self, true_names: Iterable[str]) -> int:
        """The valuation in which exactly `true_names` hold."""
        valuation = 0
        for name in true_names:
            valuation |= 1 << self.ap_bit[name]
        return valuation

    def names(self, mask: int) -> tuple[str, ...]:
        """The names whose bits are set in `mask`, in `ap_names` order."""
        return tuple(name for bit, name in enumerate(self.ap_names) if mask >> bit & 1)

    def reachable_states(self, usable: Callable[[Edge], bool] | None = None) -> frozenset[int]:
        """States reachable from the initial state over the (usable) edges."""
        seen = {self.initial}
        frontier = [self.initial]
        while frontier:
            state = frontier.pop()
            for edge in self.edges[state]:
                if edge.dst not in seen and (usable is None or usable(edge)):
                    seen.add(edge.dst)
                    frontier.append(edge.dst)
        return frozenset(seen)

    def accepting_cycle_states(
        self, usable: Callable[[Edge], bool] | None = None
    ) -> frozenset[int]:
        """Accepting states on a cycle of (usable) edges: those a run can visit infinitely often.

        A run is accepted iff it reaches one of these and cycles through it, so they are the
        targets of the planner's prefix search. A state is on a cycle iff it has a self-loop or
        shares a strongly connected component with another state.
        """
        components = self._components(usable)
        size: dict[int, int] = {}
        for component in components:
            size[component] = size.get(component, 0) + 1
        on_cycle = set()
        for state in self.accepting:
            if size[components[state]] > 1 or any(
                edge.dst == state and (usable is None or usable(edge)) for edge in self.edges[state]
            ):
                on_cycle.add(state)
        return frozenset(on_cycle)

    def distance_to_accepting_cycle(
        self, usable: Callable[[Edge], bool] | None = None
    ) -> tuple[int | None, ...]:
        """Per state, the fewest (usable) edges to an accepting state on a cycle; None if none.

        A breadth-first search backwards from `accepting_cycle_states`: 0 at those states.
        """
        predecessors: list[list[int]] = [[] for _ in range(self.num_states)]
        for out in self.edges:
            for edge in out:
                if usable is None or usable(edge):
                    predecessors[edge.dst].append(edge.src)
        distance = [-1] * self.num_states
        queue: deque[int] = deque()
        for state in self.accepting_cycle_states(usable):
            distance[state] = 0
            queue.append(state)
        while queue:
            state = queue.popleft()
            for source in predecessors[state]:
                if distance[source] < 0:
                    distance[source] = distance[state] + 1
                    queue.append(source)
        return tuple(None if steps < 0 else steps for steps in distance)

    def to_dot(self) -> str:
        """Graphviz text: accepting states double circles, edges labelled with their condition."""
        lines = [
            "digraph automaton {",
            "  rankdir=LR;",
            '  node [shape=circle, fontname="Helvetica"];',
            '  edge [fontname="Helvetica", fontsize=10];',
            "  start [shape=point];",
            f"  start -> {self.initial};",
        ]
        for state in range(self.num_states):
            shape = "doublecircle" if state in self.accepting else "circle"
            lines.append(f"  {state} [shape={shape}];")
        for out in self.edges:
            for edge in out:
                label = edge.label.replace("\\", "\\\\").replace('"', '\\"')
                lines.append(f'  {edge.src} -> {edge.dst} [label="{label}"];')
        lines.append("}")
        return "\n".join(lines) + "\n"

    def _components(self, usable: Callable[[Edge], bool] | None) -> list[int]:
        """Strongly connected component id per state (iterative Tarjan)."""
        index = [-1] * self.num_states
        lowlink = [0] * self.num_states
        component = [-1] * self.num_states
        on_stack = [False] * self.num_states
        stack: list[int] = []
        counter = 0
        components = 0
        for root in range(self.num_states):
            if index[root] >= 0:
                continue
            work = [(root, 0)]
            while work:
                state, position = work.pop()
                if position == 0:
                    index[state] = lowlink[state] = counter
                    counter += 1
                    stack.append(state)
                    on_stack[state] = True
                out = self.edges[state]
                while position < len(out):
                    edge = out[position]
                    position += 1
                    if usable is not None and not usable(edge):
                        continue
                    if index[edge.dst] < 0:
                        work.append((state, position))
                        work.append((edge.dst, 0))
                        break
                    if on_stack[edge.dst]:
                        lowlink[state] = min(lowlink[state], index[edge.dst])
                else:
                    if lowlink[state] == index[state]:
                        while True:
                            member = stack.pop()
                            on_stack[member] = False
                            component[member] = components
                            if member == state:
                                break
                        components += 1
                    if work:
                        parent = work[-1][0]
                        lowlink[parent] = min(lowlink[parent], lowlink[state])
        return component


def default_cache_dir() -> Path:
    """`$EVENTSTL_CACHE_DIR`, else `~/.cache/eventstl`."""
    configured = os.environ.get("EVENTSTL_CACHE_DIR")
    return Path(configured) if configured else Path.home() / ".cache" / "eventstl"


def build_automaton(
    abstraction: Abstraction, cache_dir: str | Path | None = None, use_cache: bool = True
) -> Automaton:
    """The abstraction's Büchi automaton with compiled labels, from the cache when possible.

    `cache_dir` defaults to `default_cache_dir()`; `use_cache=False` neither reads nor writes.
    """
    ap_names = tuple(p.name for p in abstraction.propositions) + abstraction.events
    key = _cache_key(abstraction)
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = directory / f"automaton-{key[:40]}.json"
    if use_cache:
        start = time.perf_counter()
        cached = _load(path, key, ap_names)
        if cached is not None:
            return _assemble(abstraction, ap_names, cached, time.perf_counter() - start, True)
    start = time.perf_counter()
    translated = spot.translate(abstraction.ltl, *TRANSLATE_OPTIONS, xargs=TRANSLATE_XARGS)
    compiled = _parse_hoa(translated.to_str("hoa", "s"), ap_names)
    automaton = _assemble(abstraction, ap_names, compiled, time.perf_counter() - start, False)
    if use_cache:
        _store(path, key, ap_names, compiled)
    return automaton


@dataclass(frozen=True)
class _Compiled:
    """The automaton as the cache stores it: distinct labels once, edges refer to them."""

    num_states: int
    initial: int
    accepting: frozenset[int]
    labels: list[tuple[tuple[Cube, ...], str]]
    edges: list[tuple[int, int, int]]  # (src, dst, index into labels)


def _cache_key(abstraction: Abstraction) -> str:
    """Spec hash + Spot version + options: a new Spot or new options never reuse old entries."""
    options = "-".join(TRANSLATE_OPTIONS) + "-" + TRANSLATE_XARGS
    tag = f"{CACHE_FORMAT}|{spot.version()}|{options}|{abstraction.spec_hash}"
    return hashlib.sha256(tag.encode()).hexdigest()


def _parse_hoa(text: str, ap_names: tuple[str, ...]) -> _Compiled:
    """States, initial state, accepting states and edges of Spot's HOA output (state-based).

    Spot writes one `[label] dst` line per edge, labels as ISOP cubes over AP indices
    (`0&!3 | 2`, `t` for true); HOA indices are mapped to bits of `ap_names`.
    """
    header, _, body = text.partition("--BODY--")
    fields: dict[str, str] = {}
    for line in header.splitlines():
        name, _, value = line.partition(":")
        fields[name.strip()] = value.strip()
    if fields.get("Acceptance") not in ("1 Inf(0)", "0 t"):
        raise RuntimeError(f"Spot returned a non-Büchi automaton: {fields.get('Acceptance')}")
    num_states = int(fields["States"])
    accepting = set(range(num_states)) if fields["Acceptance"] == "0 t" else set()
    literals: dict[str, tuple[int, int, str]] = {}  # HOA literal -> (positive, negative, text)
    for index, quoted in enumerate(fields.get("AP", "0").split()[1:]):
        name = quoted.strip('"')
        value = 1 << ap_names.index(name)
        literals[str(index)] = (value, 0, name)
        literals[f"!{index}"] = (0, value, f"!{name}")
    label_index: dict[str, int] = {}
    labels: list[tuple[tuple[Cube, ...], str]] = []
    edges: list[tuple[int, int, int]] = []
    state = -1
    for line in body.splitlines():
        if line.startswith("State:"):
            state = int(line.split()[1])
            if "{" in line:
                accepting.add(state)
        elif line.startswith("["):
            label, _, destination = line[1:].rpartition("] ")
            index = label_index.get(label)
            if index is None:
                index = label_index[label] = len(labels)
                labels.append(_compile_label(label, literals))
            edges.append((state, int(destination), index))
    return _Compiled(num_states, int(fields["Start"]), frozenset(accepting), labels, edges)


def _compile_label(
    label: str, literals: dict[str, tuple[int, int, str]]
) -> tuple[tuple[Cube, ...], str]:
    """An HOA label as cubes and as text over names (`a & !b | c` style)."""
    cubes = []
    terms = []
    for cube in label.split(" | "):
        positive = negative = 0
        names = []
        if cube != "t":
            for literal in cube.split("&"):
                plus, minus, text = literals[literal]
                positive |= plus
                negative |= minus
                names.append(text)
        cubes.append((positive, negative))
        terms.append(" & ".join(names) if names else "true")
    if len(terms) > 1:
        terms = [f"({term})" if " & " in term else term for term in terms]
    return tuple(cubes), " | ".join(terms)


def _assemble(
    abstraction: Abstraction,
    ap_names: tuple[str, ...],
    compiled: _Compiled,
    build_time_s: float,
    from_cache: bool,
) -> Automaton:
    ap_bit = {name: bit for bit, name in enumerate(ap_names)}
    conditions = [p.name for p in abstraction.propositions if p.kind == COND]

    def mask_of(names: Iterable[str]) -> int:
        return sum(1 << ap_bit[name] for name in names)

    per_state: list[list[Edge]] = [[] for _ in range(compiled.num_states)]
    for src, dst, index in compiled.edges:
        cubes, label = compiled.labels[index]
        per_state[src].append(Edge(src, dst, cubes, label))
    return Automaton(
        ap_names=ap_names,
        ap_bit=ap_bit,
        event_mask=mask_of(abstraction.events),
        condition_mask=mask_of(conditions),
        controllable_mask=mask_of(abstraction.controllable),
        num_states=compiled.num_states,
        initial=compiled.initial,
        accepting=compiled.accepting,
        edges=tuple(tuple(out) for out in per_state),
        spec_hash=abstraction.spec_hash,
        build_time_s=build_time_s,
        from_cache=from_cache,
    )


def _store(path: Path, key: str, ap_names: tuple[str, ...], compiled: _Compiled) -> None:
    """Write the cache entry atomically; a cache that cannot be written is skipped."""
    entry = {
        "format": CACHE_FORMAT,
        "key": key,
        "ap_names": list(ap_names),
        "num_states": compiled.num_states,
        "initial": compiled.initial,
        "accepting": sorted(compiled.accepting),
        "labels": [[[list(cube) for cube in cubes], text] for cubes, text in compiled.labels],
        "edges": compiled.edges,
    }
    text = json.dumps(entry, separators=(",", ":"))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(
            "w", dir=path.parent, prefix=path.name, suffix=".tmp", delete=False
        ) as handle:
            handle.write(text)
        os.replace(handle.name, path)
    except OSError:
        return


def _load(path: Path, key: str, ap_names: tuple[str, ...]) -> _Compiled | None:
    """The cache entry at `path` if it exists and is a well-formed entry for `key`, else None."""
    try:
        entry = json.loads(path.read_text())
        if entry["format"] != CACHE_FORMAT or entry["key"] != key:
            return None
        if entry["ap_names"] != list(ap_names):
            return None
        num_states = entry["num_states"]
        initial = entry["initial"]
        accepting = frozenset(entry["accepting"])
        if not _is_index(num_states, num_states + 1) or not _is_index(initial, num_states):
            return None
        if not all(_is_index(state, num_states) for state in accepting):
            return None
        full = 1 << len(ap_names)
        labels = []
        for cubes, text in entry["labels"]:
            label = tuple((positive, negative) for positive, negative in cubes)
            if not label or not isinstance(text, str):
                return None
            for positive, negative in label:
                if not (_is_index(positive, full) and _is_index(negative, full)):
                    return None
                if positive & negative:
                    return None
            labels.append((label, text))
        edges = []
        for src, dst, index in entry["edges"]:
            if not (_is_index(src, num_states) and _is_index(dst, num_states)):
                return None
            if not _is_index(index, len(labels)):
                return None
            edges.append((src, dst, index))
        return _Compiled(num_states, initial, accepting, labels, edges)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _is_index(value: object, size: int) -> bool:
    """An int (not a bool, not a float) in range(size): what the cache's numbers must be."""
    return type(value) is int and 0 <= value < size
