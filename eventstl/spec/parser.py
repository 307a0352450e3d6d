"""Spec text -> `Spec`: parse each item with the lark grammar, then sort the tree into layers.

The spec language (README.md, "The spec language"):

    psi   := F[a,b] phi | G[a,b] phi | phi U[a,b] phi | G phi
           | G[a,b] F[c,d] phi | F[a,b] G[c,d] phi
           | G(cond -> psi) | psi & psi | psi | psi | (psi)
    body  := pred | !pred | separated(d) | separated(MEMBER, ..., d) | (conj)
    conj  := body | conj & conj
    phi   := body | (alts)
    alts  := conj | alts | alts | alts & alts | (alts)
    cond  := alpha | alts
    alpha := EVENT | !alpha | alpha & alpha | alpha | alpha | (alpha)
    pred  := expr < expr | expr <= expr | expr > expr | expr >= expr

F, G and U bind tighter than & and |. `F[a,b] (p | q)` becomes `F[a,b] p | F[a,b] q`,
`h U[a,b] (p | q)` becomes `h U[a,b] p | h U[a,b] q` and `G(p | q -> psi)` becomes
`G(p -> psi) & G(q -> psi)` (all exact, robustness included); `G[a,b] (p | q)` is its own node,
`AlwaysEither`, since G does not distribute over |, and the alternatives of what a U holds and
of a nested form's phi are kept in their node (`Until.holds`, `AlwaysEventually.alternatives`,
`EventuallyAlways.alternatives`). Later stages see conjunctions and those alternatives only.

`separated(r1, r2, team_a, 0.3)` stands for `dist(a, b) > 0.3` for every pair a < b of the
listed robots and groups' robots (in that order; every robot of the mission when only the
distance is given), expanded here so every later stage sees exactly those predicates.
`&` and `|` chains are n-ary in the parse tree and balanced binary trees in the AST, so a flat
chain of thousands of terms is a few levels deep for every recursive walk downstream; only
parentheses and arithmetic count towards the nesting limit.

One item per line; `#` starts a comment; blank lines are skipped. `name: formula` names an
item; the k-th item (counting every item, named or not) is called `psik` when it has no
name, so in `reach: ...` / `G(alarm -> ...)` the second item is `psi2`. At most two
implication levels, `G(c1 -> G(c2 -> psi))`, are accepted (any psi, patrols included); F, G
and U inside phi are refused but for the two nested forms (at the top of an item or inside
`G(cond -> ...)`).
Interval bounds are non-negative number literals (seconds) with a <= b; `G phi` without an
interval means [0, inf). `ROBOT.battery` (charge 0-1) may appear only in the condition of
`G(cond -> ...)`: it is observed, never steered.

Every error is a MissionError whose line and column are in the mission file: the spec text's
line k (0-based) is file line `first_line + k` and its column c is file column
`c + first_col - 1` (the YAML block scalar's indentation), or, for a spec that is not one
block in the file (a quoted or folded YAML string), where `char_positions` puts each
character. No user text is ever evaluated.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import pairwise
from typing import TypeVar

from lark import Lark, Token, Tree
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from eventstl.spec.ast import (
    Always,
    AlwaysEither,
    AlwaysEventually,
    And,
    Battery,
    BinOp,
    Call,
    Conj,
    Dist,
    EventAnd,
    EventExpr,
    EventNot,
    EventOr,
    EventRef,
    Eventually,
    EventuallyAlways,
    Expr,
    Implies,
    Item,
    Neg,
    Num,
    Or,
    Point,
    Pos,
    Predicate,
    RobotGroup,
    RobotPos,
    Spec,
    StateVar,
    Temporal,
    Until,
)
from eventstl.spec.errors import MissionError
from eventstl.spec.grammar import GRAMMAR, TEMPORAL_KEYWORDS

STATE_FIELDS = ("x", "y", "theta")
BATTERY_FIELD = "battery"  # ROBOT.battery: observed charge 0-1, only in conditions
UNARY_FUNCTIONS = ("abs", "sqrt", "sin", "cos")
FUNCTIONS = ("abs", "cos", "dist", "max", "min", "sin", "sqrt")
SEPARATED = "separated"  # the every-pair-apart shorthand, a formula rather than a function
RESERVED_NAMES = frozenset(TEMPORAL_KEYWORDS + FUNCTIONS + ("pi", SEPARATED))
MAX_IMPLICATION_DEPTH = 2
MAX_NESTING = 100  # parse-tree levels per item; keeps every later recursion shallow
MAX_ALTERNATIVES = 16  # conjunctions a phi with '|' may expand to (F[a,b] phi, conditions)

IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
# YAML's line breaks (PyYAML turns \r\n, \r and \x85 into \n but keeps \u2028 and \u2029).
_LINE_BREAK = re.compile("\r\n|[\n\r\x85\u2028\u2029]")
_EXAMPLE_COMPARISON = "dist(r1, [0, 0]) < 0.5"
_TEMPORAL_NODES = ("eventually", "always", "always_forever", "until", "implies")
_BARE = ("compare", "not_")  # what a user may have meant to put under the operator
_Joined = TypeVar("_Joined")

_TERMINAL_TEXT = {
    "F": "'F'",
    "G": "'G'",
    "U": "'U'",
    "ARROW": "'->'",
    "RELOP": "a comparison (<, <=, >, >=)",
    "NUMBER": "a number",
    "NAME": "a name",
    "COLON": "':'",
    "VBAR": "'|'",
    "AMPERSAND": "'&'",
    "BANG": "'!'",
    "PLUS": "'+'",
    "MINUS": "'-'",
    "STAR": "'*'",
    "SLASH": "'/'",
    "CIRCUMFLEX": "'^'",
    "COMMA": "','",
    "DOT": "'.'",
    "LPAR": "'('",
    "RPAR": "')'",
    "LSQB": "'['",
    "RSQB": "']'",
    "$END": "the end of the item",
}
_OPERAND_START = frozenset({"NUMBER", "NAME"})  # '-' and '(' also follow a finished operand
_CLOSERS = (("COLON", "':'"), ("COMMA", "','"), ("RPAR", "')'"), ("RSQB", "']'"))
_CHARACTER_HINTS = {
    "=": "compare with <, <=, > or >=",
    "≤": "write <=",
    "≥": "write >=",
    "¬": "write ! for not",
    "∧": "write & for and",
    "∨": "write | for or",
    "→": "write -> for implies",
    "⇒": "write -> for implies",
}
_AFTER_INTERVAL = re.compile(r"[FGU]\s*\[[^\]]*\]\s*\Z")


def split_lines(text: str) -> list[str]:
    """Split text into lines the way YAML counts them, so line numbers agree with PyYAML's."""
    return _LINE_BREAK.split(text)


def is_identifier(name: str) -> bool:
    return IDENTIFIER.match(name) is not None


@lru_cache(maxsize=1)
def _item_parser() -> Lark:
    return Lark(
        GRAMMAR,
        start="item",
        parser="lalr",
        propagate_positions=True,
        maybe_placeholders=False,
    )


def parse_spec(
    text: str,
    path: str = "<spec>",
    first_line: int = 1,
    first_col: int = 1,
    robots: Sequence[str] = (),
    events: Sequence[str] = (),
    groups: Sequence[RobotGroup] = (),
    char_positions: Sequence[Sequence[tuple[int, int]]] | None = None,
) -> Spec:
    """Parse a spec; `robots`, `events` and `groups` are the names the spec may use (mission
    order). `char_positions`, when given, is for each text line the file (line, col) of each
    of its characters, for a spec whose lines are not one block in the file (a quoted or
    folded YAML string); it replaces `first_line` and `first_col`."""
    names = _Names(tuple(robots), tuple(events), tuple(groups))
    parsed: list[tuple[Item, bool]] = []
    for index, raw_line in enumerate(split_lines(text)):
        content = raw_line.split("#", 1)[0].rstrip()
        if not content.strip():
            continue
        if char_positions is None:
            line = _Line(content, path, first_line + index, first_col)
        else:
            positions = tuple(char_positions[index])
            line = _Line(content, path, positions[0][0], positions[0][1], positions)
        parsed.append(line.parse_item(f"psi{len(parsed) + 1}", names))
    _check_item_names(parsed, names, path)
    return Spec(items=tuple(item for item, _ in parsed))


def _check_item_names(parsed: list[tuple[Item, bool]], names: _Names, path: str) -> None:
    seen: dict[str, Item] = {}
    for item, automatic in parsed:
        where = (path, item.pos.line, item.pos.col)
        if automatic:
            clash = names.kind_of(item.name)
            if clash:
                raise MissionError(
                    f"this item's automatic name '{item.name}' is also {clash}; give the item a "
                    "name, as in 'reach: F[0,10] ...'",
                    *where,
                )
            if item.name in seen:
                raise MissionError(
                    f"this item's automatic name '{item.name}' is already used by the item at "
                    f"line {seen[item.name].pos.line}; give the item a name",
                    *where,
                )
        elif item.name in seen:
            earlier = seen[item.name]
            raise MissionError(
                f"item name '{item.name}' is already used by the item at line {earlier.pos.line}",
                *where,
            )
        seen[item.name] = item


@dataclass(frozen=True)
class _Names:
    robots: tuple[str, ...]
    events: tuple[str, ...]
    groups: tuple[RobotGroup, ...]

    def kind_of(self, name: str) -> str:
        if name in self.robots:
            return "a robot"
        if name in self.events:
            return "an event"
        if self.group(name) is not None:
            return "a robot group"
        return ""

    def group(self, name: str) -> RobotGroup | None:
        return next((group for group in self.groups if group.name == name), None)

    def robot_list(self) -> str:
        return f"robots: {', '.join(self.robots)}" if self.robots else "the mission has no robots"

    def event_list(self) -> str:
        return f"events: {', '.join(self.events)}" if self.events else "the mission has no events"

    def member_list(self) -> str:
        """What separated(...) accepts before its distance."""
        groups = [group.name for group in self.groups]
        return self.robot_list() + (f"; groups: {', '.join(groups)}" if groups else "")


@dataclass(frozen=True)
class _Line:
    """One item's line: parses it and maps its positions into the mission file."""

    content: str
    path: str
    line: int
    first_col: int
    positions: tuple[tuple[int, int], ...] | None = None  # file (line, col) of each character

    # --- positions and errors --------------------------------------------------------------

    def file_pos(self, column: int) -> Pos:
        """The file position of the line's 1-based `column` (one past its end: after it)."""
        if self.positions is None:
            return Pos(self.line, column + self.first_col - 1)
        if column <= len(self.positions):
            return Pos(*self.positions[column - 1])
        line, col = self.positions[-1]
        return Pos(line, col + column - len(self.positions))

    def pos(self, node: Tree | Token) -> Pos:
        return self.file_pos(node.column if isinstance(node, Token) else node.meta.column)

    def source(self, node: Tree | Token) -> str:
        if isinstance(node, Token):
            return str(node)
        return self.content[node.meta.start_pos : node.meta.end_pos]

    def error(self, node: Tree | Token, message: str) -> MissionError:
        pos = self.pos(node)
        return MissionError(message, self.path, pos.line, pos.col)

    def error_at_column(self, column: int, message: str) -> MissionError:
        pos = self.file_pos(column)
        return MissionError(message, self.path, pos.line, pos.col)

    # --- the item ---------------------------------------------------------------------------

    def parse_item(self, automatic_name: str, names: _Names) -> tuple[Item, bool]:
        try:
            tree = _item_parser().parse(self.content)
        except UnexpectedInput as failure:
            raise self.syntax_error(failure) from None
        if _tree_depth(tree) > MAX_NESTING:
            raise self.error(tree, f"this item is nested more than {MAX_NESTING} levels deep")
        builder = _Builder(self, names)
        if len(tree.children) == 2:
            name_token, formula_node = tree.children
            name = str(name_token)
            clash = names.kind_of(name)
            if clash:
                raise self.error(
                    name_token,
                    f"item name '{name}' is also {clash}; item names must differ from robot "
                    "and event names",
                )
            automatic = False
        else:
            (formula_node,) = tree.children
            name, automatic = automatic_name, True
        formula = builder.temporal(formula_node, implication_depth=0)
        item = Item(name=name, formula=formula, text=self.content.strip(), pos=self.pos(tree))
        return item, automatic

    def syntax_error(self, failure: UnexpectedInput) -> MissionError:
        column = failure.column if isinstance(failure.column, int) and failure.column > 0 else 1
        if isinstance(failure, UnexpectedToken) and failure.token.type == "$END":
            column = len(self.content) + 1
        before = self.content[: column - 1].strip()
        if isinstance(failure, UnexpectedCharacters):
            char = self.content[column - 1] if column <= len(self.content) else ""
            message = f"unexpected character '{char}'"
            if char in _CHARACTER_HINTS:
                message += f"; {_CHARACTER_HINTS[char]}"
            elif char.isalpha():
                message += "; names use ASCII letters, digits and _"
            return self.error_at_column(column, message)
        if isinstance(failure, UnexpectedToken):
            found = failure.token
            expected = set(failure.accepts or failure.expected)
            found_text = "end of the item" if found.type == "$END" else f"'{found}'"
        else:
            expected, found_text = set(), "input"
        message = f"unexpected {found_text}"
        if before:
            message += f" after '{_shorten(before)}'"
        hint = _expected_phrase(expected, before)
        doubled = {"'&'": "write a single & for and", "'|'": "write a single | for or"}
        if found_text in doubled and before.endswith(found_text[1]):
            hint = doubled[found_text]
        if hint:
            message += f"; {hint}"
        return self.error_at_column(column, message)


def _shorten(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else "..." + text[-limit:]


def _expected_phrase(expected: set[str], before: str) -> str:
    if expected & _OPERAND_START:
        if _AFTER_INTERVAL.search(before):
            return f"expected a comparison like {_EXAMPLE_COMPARISON}"
        if "BANG" in expected:
            return "expected a formula or an expression"
        return "expected an expression"
    if expected == {"LSQB"}:
        return "expected an interval [a, b], as in F[0, 10]"
    if "RELOP" in expected or "PLUS" in expected:
        options = ["an operator"] + [text for name, text in _CLOSERS if name in expected]
        if "$END" in expected:
            options.append("the end of the item")
        return "expected " + (
            " or ".join(options)
            if len(options) < 3
            else ", ".join(options[:-1]) + " or " + options[-1]
        )
    if expected:
        listed = sorted(_TERMINAL_TEXT.get(name, name) for name in expected)
        return "expected " + " or ".join(listed)
    return ""


def _tree_depth(tree: Tree) -> int:
    deepest = 0
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        deepest = max(deepest, depth)
        stack.extend((child, depth + 1) for child in node.children if isinstance(child, Tree))
    return deepest


def _unwrap(node: Tree) -> Tree:
    while node.data == "paren":
        node = node.children[0]
    return node


def _is_separated(node: Tree) -> bool:
    return node.data == "call" and str(node.children[0]) == SEPARATED


def _is_bare(node: Tree) -> bool:
    """A formula without a temporal operator: what a user may have meant to put under one."""
    if node.data == "and_":
        return all(_is_bare(_unwrap(child)) for child in node.children)
    return node.data in _BARE or _is_separated(node)


def _balanced(parts: Sequence[_Joined], join: Callable[[_Joined, _Joined], _Joined]) -> _Joined:
    """`parts` (in order) joined into a binary tree of depth ceil(log2(len(parts))).

    A flat chain of thousands of operands then stays a dozen levels deep for the recursive
    walks over the AST (abstraction, monitor, planner, plot). Two or three operands give the
    left-associative tree the operator's precedence alone would give.
    """
    if len(parts) == 1:
        return parts[0]
    middle = (len(parts) + 1) // 2
    return join(_balanced(parts[:middle], join), _balanced(parts[middle:], join))


@dataclass(frozen=True)
class _Builder:
    """Sorts one item's parse tree into the AST's layers, refusing what a layer cannot hold."""

    line: _Line
    names: _Names

    def fail(self, node: Tree | Token, message: str) -> MissionError:
        return self.line.error(node, message)

    def src(self, node: Tree | Token) -> str:
        return _shorten(self.line.source(node), 60)

    # --- psi ---------------------------------------------------------------------------------

    def temporal(self, node: Tree, implication_depth: int) -> Temporal:
        node = _unwrap(node)
        kind = node.data
        if kind == "or_":
            return _balanced(
                [self.temporal(child, implication_depth) for child in node.children], Or
            )
        if kind == "and_":
            for left, right in pairwise(node.children):
                if _unwrap(left).data in _TEMPORAL_NODES and _is_bare(_unwrap(right)):
                    raise self.fail(
                        right,
                        f"'{self.src(right)}' has no temporal operator: F, G and U bind "
                        "tighter than '&', so put comparisons that belong together in "
                        "parentheses, as in F[0,10] (p & q)",
                    )
            return _balanced(
                [self.temporal(child, implication_depth) for child in node.children], And
            )
        if kind == "eventually":
            keyword, interval, body = node.children
            a, b = self.interval(interval)
            operator = f"{self.src(keyword)}{self.src(interval)}"
            if _unwrap(body).data in ("always", "always_forever"):
                c, d, (phi, *others) = self.inner(_unwrap(body), operator)
                return EventuallyAlways(phi, a, b, c, d, self.line.pos(keyword), tuple(others))
            # F distributes over |: F[a,b] (p | q) is F[a,b] p | F[a,b] q, robustness and all.
            pos = self.line.pos(keyword)
            terms = self.alternatives(body, f"after '{operator}'")
            return _balanced([Eventually(phi, a, b, pos) for phi in terms], Or)
        if kind == "always":
            keyword, interval, body = node.children
            if _unwrap(body).data == "implies":
                raise self.fail(
                    interval,
                    "G(cond -> ...) takes no interval: it holds for all time; write "
                    "G(cond -> ...) and put the interval on the inner formula",
                )
            a, b = self.interval(interval)
            return self.always(keyword, body, a, b, f"{self.src(keyword)}{self.src(interval)}")
        if kind == "always_forever":
            keyword, body = node.children
            inner = _unwrap(body)
            if inner.data == "implies":
                return self.implication(keyword, inner, implication_depth)
            return self.always(keyword, body, 0.0, math.inf, self.src(keyword))
        if kind == "until":
            hold, keyword, interval, goal = node.children
            a, b = self.interval(interval)
            operator = f"{self.src(keyword)}{self.src(interval)}"
            kept, *others = self.alternatives(hold, f"before '{operator}'")
            # hold U (g1 | g2) is (hold U g1) | (hold U g2), robustness and all; a '|' in
            # the hold is kept in the node (U does not distribute over it there).
            pos = self.line.pos(keyword)
            terms = self.alternatives(goal, f"after '{operator}'")
            return _balanced([Until(kept, phi, a, b, pos, tuple(others)) for phi in terms], Or)
        if kind == "implies":
            raise self.fail(
                node.children[1],
                "'->' is only allowed directly inside G( ... ), as in "
                f"G(alarm -> F[0,10] {_EXAMPLE_COMPARISON})",
            )
        if kind == "not_":
            inner = _unwrap(node.children[0])
            if inner.data in _TEMPORAL_NODES or inner.data in ("and_", "or_"):
                raise self.fail(node, "'!' applies to one comparison or event, not to a formula")
        if kind in ("compare", "not_") or _is_separated(node):
            text = self.src(node)
            raise self.fail(
                node,
                f"'{text}' has no temporal operator; write F[a,b] {text}, G[a,b] {text} or "
                "put it under G(cond -> ...)",
            )
        if kind == "name":
            name = str(node.children[0])
            if name in self.names.events:
                raise self.fail(
                    node,
                    f"event '{name}' alone is not a requirement; use it as a condition, as in "
                    f"G({name} -> F[0,10] {_EXAMPLE_COMPARISON})",
                )
        raise self.fail(
            node,
            f"expected a temporal formula such as F[0,10] {_EXAMPLE_COMPARISON}, "
            f"got '{self.src(node)}'",
        )

    def always(
        self,
        keyword: Token,
        body: Tree,
        a: float,
        b: float,
        operator: str,
    ) -> Always | AlwaysEither | AlwaysEventually:
        """`G[a,b] phi`, `G[a,b] (phi1 | phi2)`, or the patrol `G[a,b] F[c,d] phi` when F is
        under the G."""
        inner = _unwrap(body)
        pos = self.line.pos(keyword)
        if inner.data == "eventually":
            c, d, (phi, *others) = self.inner(inner, operator)
            return AlwaysEventually(phi, a, b, c, d, pos, tuple(others))
        terms = self.alternatives(body, f"after '{operator}'")
        if len(terms) > 1:
            return AlwaysEither(tuple(terms), a, b, pos)
        return Always(terms[0], a, b, pos)

    def inner(self, node: Tree, operator: str) -> tuple[float, float, list[Conj]]:
        """The interval (s) and the alternatives of phi of the F or G nested under `operator`:
        G[a,b] F[c,d] phi and F[a,b] G[c,d] phi are planned and monitored, at the top of an
        item and inside G(cond -> ...), phi with '|' too; deeper nesting, G G and F F are
        refused here."""
        if node.data == "always_forever":
            keyword, body = node.children
            c, d = 0.0, math.inf
        else:
            keyword, interval, body = node.children
            c, d = self.interval(interval)
        inner_operator = self.src(keyword) + ("" if node.data == "always_forever"
                                              else self.src(node.children[1]))
        if _unwrap(body).data in _TEMPORAL_NODES:
            raise self.fail(
                body,
                "temporal operators nest at most two deep, as G[a,b] F[c,d] phi (patrol) or "
                f"F[a,b] G[c,d] phi (reach, then stay); put comparisons after "
                f"'{operator} {inner_operator}'",
            )
        return c, d, self.alternatives(body, f"after '{operator} {inner_operator}'")

    def implication(self, keyword: Token, node: Tree, implication_depth: int) -> Temporal:
        """`G(cond -> psi)`; a condition with `|` between comparisons is one implication per
        alternative, joined by `&` (G((p | q) -> psi) is G(p -> psi) & G(q -> psi), exactly)."""
        if implication_depth >= MAX_IMPLICATION_DEPTH:
            raise self.fail(
                keyword,
                f"at most {MAX_IMPLICATION_DEPTH} nested G(cond -> ...) levels are supported",
            )
        condition, _arrow, body = node.children
        psi = self.temporal(body, implication_depth + 1)
        pos = self.line.pos(keyword)
        return _balanced([Implies(cond, psi, pos) for cond in self.condition(condition)], And)

    def interval(self, node: Tree) -> tuple[float, float]:
        pair = node.children[0]
        bounds = []
        for bound in pair.children:
            value = self.literal(bound, "interval bounds must be numbers (s)")
            if value < 0:
                raise self.fail(bound, f"interval bounds must be >= 0 s, got {self.src(bound)}")
            bounds.append(value)
        a, b = bounds
        if a > b:
            raise self.fail(
                node,
                f"interval {self.src(node)} is empty: its start {self.src(pair.children[0])} "
                f"is after its end {self.src(pair.children[1])}",
            )
        return a, b

    def literal(self, node: Tree, message: str) -> float:
        inner = _unwrap(node)
        sign = 1.0
        if inner.data == "neg":
            sign, inner = -1.0, _unwrap(inner.children[0])
        if inner.data != "number":
            raise self.fail(node, f"{message}, got '{self.src(node)}'")
        return sign * self.number(inner)

    def number(self, node: Tree) -> float:
        value = float(node.children[0])
        if not math.isfinite(value):
            raise self.fail(node, f"number {self.src(node)} is too large")
        return value

    # --- cond, alpha, phi ------------------------------------------------------------------

    def condition(self, node: Tree) -> list[EventExpr | Conj]:
        """An event expression, or the alternatives of a condition made of comparisons."""
        if any(sub.data == "compare" or _is_separated(sub) for sub in node.iter_subtrees()):
            return list(self.alternatives(node, "in the condition of G(cond -> ...)",
                                          in_condition=True))
        return [self.events(node)]

    def events(self, node: Tree) -> EventExpr:
        node = _unwrap(node)
        kind = node.data
        if kind == "name":
            name = str(node.children[0])
            if name in self.names.events:
                return EventRef(name)
            if name in self.names.robots:
                raise self.fail(node, f"robot '{name}' used where an event is expected")
            raise self.fail(node, f"unknown event '{name}' ({self.names.event_list()})")
        if kind == "not_":
            return EventNot(self.events(node.children[0]))
        if kind == "and_":
            return _balanced([self.events(child) for child in node.children], EventAnd)
        if kind == "or_":
            return _balanced([self.events(child) for child in node.children], EventOr)
        if kind in _TEMPORAL_NODES:
            raise self.fail(
                node, "a condition cannot contain temporal operators; it is events or comparisons"
            )
        raise self.fail(
            node,
            f"expected an event ({self.names.event_list()}) or a comparison like "
            f"{_EXAMPLE_COMPARISON} in the condition, got '{self.src(node)}'",
        )

    def conj(self, node: Tree, context: str, in_condition: bool = False) -> Conj:
        return Conj(tuple(self.predicates(node, context, in_condition)))

    def alternatives(self, node: Tree, context: str, in_condition: bool = False) -> list[Conj]:
        """phi with `|` as its disjunctive normal form: the conjunctions, one per alternative,
        in the order written ((p | q) & r is p & r, then q & r); at most MAX_ALTERNATIVES."""
        inner = _unwrap(node)
        if inner.data == "or_":
            terms = [term for child in inner.children
                     for term in self.alternatives(child, context, in_condition)]
        elif inner.data == "and_" and any(
            sub.data == "or_" for child in inner.children for sub in child.iter_subtrees()
        ):
            terms = [Conj(())]
            for child in inner.children:
                terms = [Conj(left.preds + right.preds) for left in terms
                         for right in self.alternatives(child, context, in_condition)]
                if len(terms) > MAX_ALTERNATIVES:
                    break
        else:
            return [self.conj(node, context, in_condition)]
        if len(terms) > MAX_ALTERNATIVES:
            raise self.fail(
                node,
                f"'{self.src(node)}' has more than {MAX_ALTERNATIVES} alternatives (each "
                "'|' under '&' multiplies them); write it with fewer",
            )
        return terms

    def predicates(self, node: Tree, context: str, in_condition: bool) -> list[Predicate]:
        outer = node
        node = _unwrap(node)
        kind = node.data
        if kind == "and_":
            return [
                pred
                for child in node.children
                for pred in self.predicates(child, context, in_condition)
            ]
        if kind == "compare":
            return [self.predicate(node, negated=False, text_node=outer, in_condition=in_condition)]
        if _is_separated(node):
            return self.separated(node)
        if kind == "not_":
            inner = _unwrap(node.children[0])
            if inner.data == "compare":
                return [self.predicate(inner, negated=True, text_node=node,
                                       in_condition=in_condition)]
            if inner.data != "name":
                raise self.fail(
                    node,
                    "'!' applies to a single comparison here, as in !(dist(r1, r2) < 0.5)",
                )
            node = inner
            kind = "name"
        if kind == "or_":
            raise self.fail(
                node,
                f"'|' cannot join comparisons {context}: only '&' can here ('|' works under "
                "F[a,b] and G[a,b], around U[a,b] and in the condition of G(cond -> ...)); "
                "write the alternatives as whole formulas joined by '|'",
            )
        if kind in _TEMPORAL_NODES:
            raise self.fail(
                node,
                f"temporal operators cannot be nested {context}: F, G and U apply to "
                "comparisons joined by '&' (the nestings supported are G[a,b] F[c,d] phi and "
                "F[a,b] G[c,d] phi, at the top of an item or inside G(cond -> ...))",
            )
        if kind == "name":
            name = str(node.children[0])
            if name in self.names.events:
                hint = (
                    "; a condition is either events (alarm & !door) or comparisons, not both"
                    if in_condition
                    else ""
                )
                raise self.fail(
                    node, f"event '{name}' used where a comparison is expected {context}{hint}"
                )
        raise self.fail(
            node,
            f"expected a comparison like {_EXAMPLE_COMPARISON} {context}, got '{self.src(node)}'",
        )

    def predicate(self, node: Tree, negated: bool, text_node: Tree,
                  in_condition: bool) -> Predicate:
        lhs, relop, rhs = node.children
        if not in_condition:
            self.refuse_battery(node)
        return Predicate(
            lhs=self.expr(lhs),
            op=str(relop),
            rhs=self.expr(rhs),
            negated=negated,
            text=self.line.source(text_node),
            pos=self.line.pos(text_node),
        )

    def refuse_battery(self, node: Tree) -> None:
        """A battery outside a condition would be a goal no controller can steer toward."""
        for sub in node.iter_subtrees_topdown():
            if sub.data == "field" and str(sub.children[1]) == BATTERY_FIELD:
                robot = str(sub.children[0])
                raise self.fail(
                    sub,
                    f"{robot}.battery cannot be steered, only observed: use it in the condition "
                    f"of G(cond -> ...), as in G({robot}.battery < 0.2 -> F[0,120] "
                    f"dist({robot}, [0, 0]) < 0.2)",
                )

    def separated(self, node: Tree) -> list[Predicate]:
        """`separated([MEMBER, ...,] d)`: `dist(a, b) > d` for every pair, in member order.

        The predicates carry the call's position and the text of the pair they stand for,
        so feedback, CBFs and plots name each pair as if it had been written out.
        """
        _function, *arg_nodes = node.children
        args = [arg.children[0] for arg in arg_nodes]
        usage = "as in separated(0.3) for every robot or separated(team_a, r5, 0.3)"
        if not args:
            raise self.fail(node, f"separated(...) needs a distance (m), {usage}")
        *members, distance_node = args
        distance = self.literal(
            distance_node, f"separated(...) ends with the distance in m, {usage}"
        )
        if distance <= 0:
            raise self.fail(
                distance_node,
                f"the distance of separated(...) must be > 0 m, got {self.src(distance_node)}",
            )
        robots = self.members(members) if members else self.names.robots
        if len(robots) < 2:
            listed = ", ".join(robots) if robots else "none"
            raise self.fail(
                node, f"separated(...) needs at least two robots to keep apart, got {listed}"
            )
        distance_text = self.line.source(distance_node).strip()
        pos = self.line.pos(node)
        return [
            Predicate(
                lhs=Dist(RobotPos(first), RobotPos(second)),
                op=">",
                rhs=Num(distance),
                negated=False,
                text=f"dist({first}, {second}) > {distance_text}",
                pos=pos,
            )
            for index, first in enumerate(robots)
            for second in robots[index + 1 :]
        ]

    def members(self, nodes: list[Tree]) -> tuple[str, ...]:
        """The robots named by separated(...)'s robot and group arguments, each once."""
        robots: list[str] = []
        for node in nodes:
            inner = _unwrap(node)
            if inner.data != "name":
                raise self.fail(
                    node,
                    "separated(...) takes robots and groups, then one distance (m); "
                    f"got '{self.src(node)}' before the distance",
                )
            name = str(inner.children[0])
            group = self.names.group(name)
            if group is not None:
                named = group.robots
            elif name in self.names.robots:
                named = (name,)
            elif name in self.names.events:
                raise self.fail(node, f"event '{name}' used where a robot or group is expected")
            else:
                raise self.fail(
                    node, f"unknown robot or group '{name}' ({self.names.member_list()})"
                )
            for robot in named:
                if robot in robots:
                    via = f" (in group {name})" if group is not None else ""
                    raise self.fail(
                        node, f"robot {robot}{via} is already listed in this separated(...)"
                    )
                robots.append(robot)
        return tuple(robots)

    # --- expr --------------------------------------------------------------------------------

    def expr(self, node: Tree) -> Expr:
        node = _unwrap(node)
        kind = node.data
        if kind == "number":
            return Num(self.number(node))
        if kind == "name":
            return self.name_expr(node)
        if kind == "field":
            robot_token, field_token = node.children
            robot = self.robot(robot_token)
            field = str(field_token)
            if field == BATTERY_FIELD:
                return Battery(robot)
            if field not in STATE_FIELDS:
                fields = ", ".join((*STATE_FIELDS, BATTERY_FIELD))
                raise self.fail(
                    field_token, f"unknown field '{field}' of robot {robot} (fields: {fields})"
                )
            return StateVar(robot, field)
        if _is_separated(node):
            raise self.fail(
                node,
                "separated(...) is a formula (every pair apart), not a number; use it where a "
                "comparison goes, as in G[0,40] separated(0.3)",
            )
        if kind == "call":
            return self.call(node)
        if kind in ("add", "sub", "mul", "div", "pow"):
            left, right = (self.expr(child) for child in node.children)
            if kind == "div" and right == Num(0.0):
                raise self.fail(node.children[1], "division by zero")
            return BinOp(
                {"add": "+", "sub": "-", "mul": "*", "div": "/", "pow": "^"}[kind], left, right
            )
        if kind == "neg":
            operand = self.expr(node.children[0])
            if isinstance(operand, Num):
                return Num(-operand.value)
            return Neg(operand)
        if kind == "compare":
            raise self.fail(node, f"a comparison cannot be used as a number: '{self.src(node)}'")
        raise self.fail(node, f"expected an expression, got the formula '{self.src(node)}'")

    def name_expr(self, node: Tree) -> Expr:
        name = str(node.children[0])
        if name == "pi":
            return Num(math.pi)
        if name in self.names.robots:
            raise self.fail(
                node,
                f"robot '{name}' is not a number; use {name}.x, {name}.y, {name}.theta, "
                f"{name}.battery or dist({name}, ...)",
            )
        if name in self.names.events:
            raise self.fail(node, f"event '{name}' used where a number is expected")
        raise self.fail(
            node,
            f"unknown name '{name}'; numbers come from ROBOT.x, ROBOT.y, ROBOT.theta, "
            f"dist(...) and pi ({self.names.robot_list()})",
        )

    def robot(self, token: Token | Tree) -> str:
        name = str(token if isinstance(token, Token) else token.children[0])
        if name not in self.names.robots:
            if name in self.names.events:
                raise self.fail(token, f"event '{name}' used where a robot is expected")
            if self.names.group(name) is not None:
                raise self.fail(
                    token,
                    f"group '{name}' used where a robot is expected; groups go in "
                    "separated(...)",
                )
            raise self.fail(token, f"unknown robot '{name}' ({self.names.robot_list()})")
        return name

    def call(self, node: Tree) -> Expr:
        function_token, *arg_nodes = node.children
        function = str(function_token)
        args = [arg.children[0] for arg in arg_nodes]
        if function not in FUNCTIONS:
            raise self.fail(
                function_token,
                f"unknown function '{function}' (functions: {', '.join(FUNCTIONS)})",
            )
        arity = 1 if function in UNARY_FUNCTIONS else 2
        if len(args) != arity:
            plural = "argument" if arity == 1 else "arguments"
            raise self.fail(node, f"{function} takes {arity} {plural}, got {len(args)}")
        if function == "dist":
            return Dist(self.point(args[0]), self.point(args[1]))
        for arg in args:
            if arg.data == "pair":
                raise self.fail(arg, "a point [x, y] can only be an argument of dist")
        call = Call(function, tuple(self.expr(arg) for arg in args))
        if function == "sqrt":
            constant = _constant_value(call.args[0])
            if constant is not None and constant < 0:
                raise self.fail(node, f"sqrt of a negative number ({constant:g})")
        return call

    def point(self, node: Tree) -> Point | RobotPos:
        if node.data == "pair":
            x, y = (
                self.literal(child, "point coordinates must be numbers (m)")
                for child in node.children
            )
            return Point(x, y)
        inner = _unwrap(node)
        if inner.data == "name":
            return RobotPos(self.robot(inner))
        raise self.fail(node, f"dist takes robots or points [x, y], got '{self.src(node)}'")


_CONSTANT_FUNCTIONS = {"abs": abs, "sin": math.sin, "cos": math.cos, "min": min, "max": max}
_CONSTANT_OPERATORS = {
    "+": lambda left, right: left + right,
    "-": lambda left, right: left - right,
    "*": lambda left, right: left * right,
}


def _constant_value(expr: Expr) -> float | None:
    """The value of an expression that reads no state, when plain arithmetic gives it; None
    for anything that reads a robot (or needs sqrt, / or ^, checked where they occur)."""
    if isinstance(expr, Num):
        return expr.value
    if isinstance(expr, Neg):
        inner = _constant_value(expr.operand)
        return None if inner is None else -inner
    if isinstance(expr, BinOp) and expr.op in _CONSTANT_OPERATORS:
        left, right = _constant_value(expr.left), _constant_value(expr.right)
        if left is None or right is None:
            return None
        return _CONSTANT_OPERATORS[expr.op](left, right)
    if isinstance(expr, Call) and expr.fn in _CONSTANT_FUNCTIONS:
        values = [_constant_value(arg) for arg in expr.args]
        if any(value is None for value in values):
            return None
        return _CONSTANT_FUNCTIONS[expr.fn](*values)
    return None
