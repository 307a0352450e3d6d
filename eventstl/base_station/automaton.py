"""The Büchi automaton of the abstract spec (paper Sec. V-A, LTL2Buchi), as plain Python data.

Spot translates the abstraction's LTL into a state-based Büchi automaton. Its edge labels
(BDDs) are compiled once into cubes: a cube is a pair (positive mask, negative mask) over the
bits of `ap_names`, and a valuation (an int with one bit per proposition or event that is
true) satisfies it iff it has every positive bit and no negative bit. A label is the
disjunction of its cubes, an irredundant sum of products (Minato's ISOP, which is how Spot's
HOA printer writes labels; reading them from the HOA text is ~7x faster than walking the BDDs
from Python). Checking one state's out-edges is then a few integer operations per cube.

The planner never builds the one automaton of the whole conjunction: its size is exponential
in the number of independent items (4,120 states and 1.7 million edges at 8 robots). Items share
no proposition, only events, so `build_product` translates each top-level conjunct of each item
(`Abstraction.parts`) on its own into a `Component` and the planner runs the components side by
side: the joint state is the tuple of component states, explored on the fly, and acceptance is
per component (generalised Büchi over the product, which is never enumerated).
`build_automaton` still builds the one-product automaton, for `--monolithic` comparisons and
for small specs in tests.

Each compiled automaton is cached on disk as JSON under its LTL text, the Spot version and the
translation options, so only the first `eventstl check` of an item pays for Spot. A cache entry
that cannot be read or does not match is rebuilt, never fatal.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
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
CACHE_FORMAT = 2

Cube = tuple[int, int]


def set_bits(mask: int) -> list[int]:
    """The positions of the set bits of `mask`, lowest first (cost: one step per set bit)."""
    bits = []
    while mask:
        low = mask & -mask
        bits.append(low.bit_length() - 1)
        mask ^= low
    return bits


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
        return tuple(self.ap_names[bit] for bit in set_bits(mask))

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
        return _dot_graph([(None, self)])

    def dot_body(self, prefix: str) -> list[str]:
        """This automaton's nodes (named `prefix` + state) and edges as Graphviz lines."""
        lines = [f"  {prefix}start [shape=point];", f"  {prefix}start -> {prefix}{self.initial};"]
        for state in range(self.num_states):
            shape = "doublecircle" if state in self.accepting else "circle"
            label = f', label="{state}"' if prefix else ""
            lines.append(f"  {prefix}{state} [shape={shape}{label}];")
        for out in self.edges:
            for edge in out:
                label = edge.label.replace("\\", "\\\\").replace('"', '\\"')
                lines.append(f'  {prefix}{edge.src} -> {prefix}{edge.dst} [label="{label}"];')
        return lines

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


def _dot_graph(parts: list[tuple[str | None, Automaton]]) -> str:
    """One digraph of automata; titled parts become clusters with prefixed node names."""
    lines = [
        "digraph automaton {",
        "  rankdir=LR;",
        '  node [shape=circle, fontname="Helvetica"];',
        '  edge [fontname="Helvetica", fontsize=10];',
    ]
    for number, (title, automaton) in enumerate(parts):
        if title is None:
            lines += automaton.dot_body("")
            continue
        lines.append(f"  subgraph cluster_{number} {{")
        lines.append(f'  label="{title}";')
        lines += automaton.dot_body(f"c{number}_")
        lines.append("  }")
    lines.append("}")
    return "\n".join(lines) + "\n"


def explicit_product(automata: list[Automaton]) -> Automaton:
    """The reachable synchronous product of a few automata over the same bits, as one automaton.

    For the a-priori checks of a pair of conflicting components only, which ask about reachable
    states and their edges, never about acceptance (the planner never enumerates the product).
    A product edge's cubes are the consistent conjunctions of one cube of each factor; a state
    is marked accepting iff every factor's state is.
    """
    first = automata[0]
    initial = tuple(automaton.initial for automaton in automata)
    number = {initial: 0}
    frontier = [initial]
    per_state: list[list[Edge]] = [[]]
    while frontier:
        joint = frontier.pop()
        src = number[joint]
        choices = [automaton.edges_from(state) for automaton, state in zip(automata, joint,
                                                                             strict=True)]
        for edges in itertools.product(*choices):
            cubes = _conjoin([edge.cubes for edge in edges])
            if not cubes:
                continue
            target = tuple(edge.dst for edge in edges)
            if target not in number:
                number[target] = len(per_state)
                per_state.append([])
                frontier.append(target)
            label = " & ".join(f"({edge.label})" for edge in edges)
            per_state[src].append(Edge(src, number[target], cubes, label))
    accepting = frozenset(
        index for joint, index in number.items()
        if all(state in automaton.accepting for automaton, state in zip(automata, joint,
                                                                           strict=True))
    )
    return Automaton(
        ap_names=first.ap_names, ap_bit=first.ap_bit, event_mask=first.event_mask,
        condition_mask=first.condition_mask, controllable_mask=first.controllable_mask,
        num_states=len(per_state), initial=0, accepting=accepting,
        edges=tuple(tuple(out) for out in per_state), spec_hash=first.spec_hash,
        build_time_s=0.0, from_cache=False,
    )


def _conjoin(labels: list[tuple[Cube, ...]]) -> tuple[Cube, ...]:
    """The consistent cubes of the conjunction of several labels."""
    cubes: list[Cube] = [(0, 0)]
    for label in labels:
        cubes = [(positive | other_positive, negative | other_negative)
                 for positive, negative in cubes for other_positive, other_negative in label
                 if not (positive | other_positive) & (negative | other_negative)]
    return tuple(dict.fromkeys(cubes))


def default_cache_dir() -> Path:
    """`$EVENTSTL_CACHE_DIR`, else `~/.cache/eventstl`."""
    configured = os.environ.get("EVENTSTL_CACHE_DIR")
    return Path(configured) if configured else Path.home() / ".cache" / "eventstl"


@dataclass(frozen=True)
class Component:
    """One part's automaton (a top-level conjunct of an item; with `monolithic`, the whole
    spec's), run beside the others; `propositions` are its own (`Part.propositions`)."""

    items: tuple[str, ...]
    ltl: str
    automaton: Automaton
    propositions: frozenset[str]


@dataclass(frozen=True)
class ProductAutomaton:
    """The synchronous product of the components, kept as its factors (never enumerated).

    Every component's labels use the same bits (`ap_bit`), so one valuation serves them all;
    the bits and masks are the components' own. A run of the product is accepted iff every
    component's run is (generalised Büchi).
    """

    components: tuple[Component, ...]
    spec_hash: str
    build_time_s: float
    from_cache: bool

    @property
    def ap_names(self) -> tuple[str, ...]:
        return self.components[0].automaton.ap_names

    @property
    def ap_bit(self) -> dict[str, int]:
        return self.components[0].automaton.ap_bit

    @property
    def event_mask(self) -> int:
        return self.components[0].automaton.event_mask

    @property
    def condition_mask(self) -> int:
        return self.components[0].automaton.condition_mask

    @property
    def controllable_mask(self) -> int:
        return self.components[0].automaton.controllable_mask

    @property
    def initial(self) -> tuple[int, ...]:
        return tuple(component.automaton.initial for component in self.components)

    @property
    def num_states(self) -> int:
        """States of all components together (what is stored, not the product's size)."""
        return sum(component.automaton.num_states for component in self.components)

    @property
    def num_edges(self) -> int:
        return sum(component.automaton.num_edges for component in self.components)

    @property
    def product_states_bound(self) -> int:
        """An upper bound on the product's states: what one automaton could have needed."""
        return math.prod(component.automaton.num_states for component in self.components)

    def to_dot(self) -> str:
        """Graphviz text with one cluster per component, titled with its items."""
        return _dot_graph([(", ".join(c.items), c.automaton) for c in self.components])

    def mask(self, true_names: Iterable[str]) -> int:
        return self.components[0].automaton.mask(true_names)

    def names(self, mask: int) -> tuple[str, ...]:
        return self.components[0].automaton.names(mask)


def build_product(
    abstraction: Abstraction,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
    monolithic: bool = False,
) -> ProductAutomaton:
    """One component per part, a top-level conjunct of an item (each translated by Spot on its
    own), or with `monolithic` one component for the whole spec: the paper's single automaton,
    exponential in the items."""
    start = time.perf_counter()
    if monolithic:
        parts = [(tuple(dict.fromkeys(part.item for part in abstraction.parts)), abstraction.ltl,
                  frozenset(prop.name for prop in abstraction.propositions))]
    else:
        parts = [((part.item,), part.ltl, frozenset(part.propositions))
                 for part in abstraction.parts]
    components = tuple(
        Component(items, ltl, _automaton_of(abstraction, ltl, cache_dir, use_cache), names)
        for items, ltl, names in parts
    )
    return ProductAutomaton(
        components=components,
        spec_hash=abstraction.spec_hash,
        build_time_s=time.perf_counter() - start,
        from_cache=all(component.automaton.from_cache for component in components),
    )


def build_automaton(
    abstraction: Abstraction, cache_dir: str | Path | None = None, use_cache: bool = True
) -> Automaton:
    """The one automaton of the whole spec with compiled labels, from the cache when possible.

    `cache_dir` defaults to `default_cache_dir()`; `use_cache=False` neither reads nor writes.
    """
    return _automaton_of(abstraction, abstraction.ltl, cache_dir, use_cache)


def _automaton_of(
    abstraction: Abstraction, ltl: str, cache_dir: str | Path | None, use_cache: bool
) -> Automaton:
    """The automaton of `ltl` (over the abstraction's names), from the cache when possible."""
    ap_names = tuple(p.name for p in abstraction.propositions) + abstraction.events
    key = _cache_key(ltl)
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = directory / f"automaton-{key[:40]}.json"
    if use_cache:
        start = time.perf_counter()
        cached = _load(path, key, ap_names)
        if cached is not None:
            return _assemble(abstraction, ap_names, cached, time.perf_counter() - start, True)
    start = time.perf_counter()
    translated = spot.translate(ltl, *TRANSLATE_OPTIONS, xargs=TRANSLATE_XARGS)
    compiled = _parse_hoa(translated.to_str("hoa", "s"))
    automaton = _assemble(abstraction, ap_names, compiled, time.perf_counter() - start, False)
    if use_cache:
        _store(path, key, compiled)
    return automaton


@dataclass(frozen=True)
class _Compiled:
    """The automaton as the cache stores it: distinct labels once, edges refer to them.

    Cubes are over bits of `names`, the formula's own propositions in Spot's order; they are
    moved to the mission's bits when assembled, so one entry serves every mission that has
    the same item."""

    names: tuple[str, ...]
    num_states: int
    initial: int
    accepting: frozenset[int]
    labels: list[tuple[tuple[Cube, ...], str]]
    edges: list[tuple[int, int, int]]  # (src, dst, index into labels)


def _cache_key(ltl: str) -> str:
    """LTL text + Spot version + options: a new Spot or new options never reuse old entries."""
    options = "-".join(TRANSLATE_OPTIONS) + "-" + TRANSLATE_XARGS
    tag = f"{CACHE_FORMAT}|{spot.version()}|{options}|{ltl}"
    return hashlib.sha256(tag.encode()).hexdigest()


def _parse_hoa(text: str) -> _Compiled:
    """States, initial state, accepting states and edges of Spot's HOA output (state-based).

    Spot writes one `[label] dst` line per edge, labels as ISOP cubes over AP indices
    (`0&!3 | 2`, `t` for true); HOA index i is bit i of the result's `names`.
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
    names = tuple(quoted.strip('"') for quoted in fields.get("AP", "0").split()[1:])
    literals: dict[str, tuple[int, int, str]] = {}  # HOA literal -> (positive, negative, text)
    for index, name in enumerate(names):
        literals[str(index)] = (1 << index, 0, name)
        literals[f"!{index}"] = (0, 1 << index, f"!{name}")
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
    return _Compiled(names, num_states, int(fields["Start"]), frozenset(accepting), labels, edges)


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

    moved = [1 << ap_bit[name] for name in compiled.names]

    def move(local: int) -> int:
        return sum(moved[bit] for bit in set_bits(local))

    labels = [
        (tuple((move(positive), move(negative)) for positive, negative in cubes), text)
        for cubes, text in compiled.labels
    ]
    per_state: list[list[Edge]] = [[] for _ in range(compiled.num_states)]
    for src, dst, index in compiled.edges:
        cubes, label = labels[index]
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


def _store(path: Path, key: str, compiled: _Compiled) -> None:
    """Write the cache entry atomically; a cache that cannot be written is skipped."""
    entry = {
        "format": CACHE_FORMAT,
        "key": key,
        "ap_names": list(compiled.names),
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
    """The cache entry at `path` if it is a well-formed entry for `key` over names of
    `ap_names`, else None."""
    try:
        entry = json.loads(path.read_text())
        if entry["format"] != CACHE_FORMAT or entry["key"] != key:
            return None
        names = entry["ap_names"]
        if not (isinstance(names, list) and all(name in ap_names for name in names)):
            return None
        if len(set(names)) != len(names):
            return None
        num_states = entry["num_states"]
        initial = entry["initial"]
        accepting = frozenset(entry["accepting"])
        if not _is_index(num_states, num_states + 1) or not _is_index(initial, num_states):
            return None
        if not all(_is_index(state, num_states) for state in accepting):
            return None
        full = 1 << len(names)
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
        return _Compiled(tuple(names), num_states, initial, accepting, labels, edges)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _is_index(value: object, size: int) -> bool:
    """An int (not a bool, not a float) in range(size): what the cache's numbers must be."""
    return type(value) is int and 0 <= value < size
