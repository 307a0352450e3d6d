"""Predicates compiled to h(x) with exact gradients, for CBF-QPs and monitors.

`compile_predicate` turns a `Predicate` into closures once; a control step then evaluates
value and gradient with plain float arithmetic (forward-mode automatic differentiation over
the expression tree, restricted to the few state variables the predicate reads), and a
monitor evaluates whole traces with numpy. h(x) >= 0 iff the predicate holds (see
`eventstl.spec.ast.Predicate` for the sign convention).

The state x is the stacked state of every robot, shape (3N,), robot i at x[3i:3i+3] =
(x m, y m, theta rad); it must be finite. A predicate that reads a battery (`reads_battery`,
only ever a condition) is evaluated on the observed vector `observed_state(x, battery)`, shape
(4N,): x, then each robot's charge (fraction 0-1, NaN while unknown, which makes h NaN: the
condition is then false, as `h >= 0` is). Every predicate accepts the observed vector, so a
caller that has the batteries passes it to all of them.

Where h is not differentiable a valid subgradient is returned, never NaN or inf:
abs'(0) = 0, sqrt'(0) = 0, the gradient of dist at coincident points is 0, and at a tie
min/max take the gradient of their first argument. Outside an operation's domain the
operation is clamped so that every value stays finite (and `values` agrees with `value`):

  sqrt(u), u < 0         -> sqrt(0) = 0, gradient 0
  u / v, |v| < 1e-12     -> u / (+-1e-12), the sign of v (+ for 0)
  b ^ e, e an integer constant with |e| <= 1024: any b; b = 0 with e < 0 is taken as 1e-12
  b ^ e, any other e     -> b < 0 is taken as b = 0 (0 for e > 0, 1 for e = 0, 1e300 for e < 0)
  any * / ^ result       -> clipped to +-1e300
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from eventstl.geometry import Disk
from eventstl.spec.ast import (
    Battery,
    BinOp,
    Call,
    Dist,
    Expr,
    Neg,
    Num,
    Point,
    Predicate,
    RobotPos,
    StateVar,
)
from eventstl.spec.errors import MissionError

LARGEST_VALUE = 1e300
SMALLEST_DIVISOR = 1e-12
MAX_INTEGER_EXPONENT = 1024
_FIELD_OFFSET = {"x": 0, "y": 1, "theta": 2}

# A scalar compiled node: stacked state as a list of floats -> (value, gradient over the
# predicate's local variables). Gradient lists are shared between calls and never mutated.
DualFn = Callable[[list], tuple]
# A vectorised compiled node: trace (T, 3N) -> values (T,).
TraceFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Separation:
    """`dist(a, b) > distance` (m); robots in mission order."""

    robots: tuple[str, str]
    distance: float


def observed_state(x: np.ndarray, battery: np.ndarray) -> np.ndarray:
    """x (3N,) or a trace (T, 3N) with the robots' charges (N,) or (T, N) appended (last axis),
    fraction 0-1, NaN where unknown: what every predicate, battery ones too, is evaluated on."""
    return np.concatenate([np.asarray(x, dtype=float), np.asarray(battery, dtype=float)],
                          axis=-1)


class CompiledPredicate:
    """h(x) of one predicate: value, exact gradient, and values over a trace."""

    def __init__(self, predicate: Predicate, robot_names: Sequence[str]) -> None:
        self.predicate = predicate
        robot_names = tuple(robot_names)
        self.state_dim = 3 * len(robot_names)
        indices = sorted(_state_indices(predicate, robot_names))
        self.state_indices: tuple[int, ...] = tuple(indices)
        self.reads_battery = bool(indices) and indices[-1] >= self.state_dim
        self._accepted_dims = ((4 * len(robot_names),) if self.reads_battery
                               else (self.state_dim, 4 * len(robot_names)))
        used = {index // 3 if index < self.state_dim else index - self.state_dim
                for index in indices}
        self.robots: tuple[str, ...] = tuple(
            name for number, name in enumerate(robot_names) if number in used
        )
        self.shape: Disk | Separation | None = _shape(predicate, robot_names)
        compiler = _Compiler({index: slot for slot, index in enumerate(indices)}, robot_names)
        sign = -1.0 if predicate.op in ("<", "<=") else 1.0
        if predicate.negated:
            sign = -sign
        # h = sign * (lhs - rhs)
        difference = compiler.compile(BinOp("-", predicate.lhs, predicate.rhs))
        self._dual = _scale_dual(difference.dual, sign)
        self._trace = difference.trace
        self._sign = sign
        self._index_array = np.asarray(indices, dtype=np.intp)

    def _state_list(self, x: np.ndarray) -> list:
        state = x.tolist() if isinstance(x, np.ndarray) else [float(value) for value in x]
        if len(state) not in self._accepted_dims:
            raise ValueError(f"state has {len(state)} entries, expected "
                             f"{' or '.join(map(str, self._accepted_dims))}")
        return state

    def value(self, x: np.ndarray) -> float:
        return self._dual(self._state_list(x))[0]

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        state = self._state_list(x)
        value, local = self._dual(state)
        return value, self.full_gradient(local, len(state))

    def value_and_local_gradient(self, state: list[float]) -> tuple[float, list[float]]:
        """(h, gradient over `state_indices` only) at a stacked state given as plain floats
        (3N or 4N entries, not checked): a controller evaluating its few predicates every tick
        converts the team's state once and widens a gradient only when it needs all of it.
        The list is shared between calls: read it, never change it."""
        return self._dual(state)

    def full_gradient(self, local: Sequence[float], size: int) -> np.ndarray:
        """A gradient over `state_indices` widened to the whole stacked state (size entries)."""
        gradient = np.zeros(size)
        gradient[self._index_array] = local
        return gradient

    def values(self, trace: np.ndarray) -> np.ndarray:
        """h at every row of a (T, 3N) trace, or of a (T, 4N) observed one."""
        trace = np.asarray(trace, dtype=float)
        if trace.ndim != 2 or trace.shape[1] not in self._accepted_dims:
            raise ValueError(f"trace has shape {trace.shape}, expected (T, "
                             f"{' or '.join(map(str, self._accepted_dims))})")
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            result = self._sign * np.broadcast_to(self._trace(trace), (trace.shape[0],))
        return np.clip(result, -LARGEST_VALUE, LARGEST_VALUE)

    def __repr__(self) -> str:
        return f"CompiledPredicate({self.predicate.text!r})"


def compile_predicate(pred: Predicate, robot_names: Sequence[str]) -> CompiledPredicate:
    return CompiledPredicate(pred, robot_names)


class PredicateValues:
    """h of many predicates at one state, as one array.

    Disks and separations, the bulk of a team mission (a 32-robot team keeps 496 pairs apart),
    are evaluated together with numpy; any other predicate by its own compiled h.
    """

    def __init__(self, compiled: Sequence[CompiledPredicate]) -> None:
        self._compiled = tuple(compiled)
        disks, separations, others = [], [], []
        for index, predicate in enumerate(self._compiled):
            if isinstance(predicate.shape, Disk):
                disks.append(index)
            elif isinstance(predicate.shape, Separation):
                separations.append(index)
            else:
                others.append(index)
        self._disks = np.asarray(disks, dtype=np.intp)
        self._separations = np.asarray(separations, dtype=np.intp)
        self._others = others
        disk_shapes = [self._compiled[i].shape for i in disks]
        self._disk_xy = np.asarray([[p.state_indices[0], p.state_indices[1]]
                                    for p in (self._compiled[i] for i in disks)],
                                   dtype=np.intp).reshape(-1, 2)
        self._disk_center = np.asarray([shape.center for shape in disk_shapes],
                                       dtype=float).reshape(-1, 2)
        self._disk_radius = np.asarray([shape.radius for shape in disk_shapes], dtype=float)
        self._disk_sign = np.asarray([1.0 if shape.inside else -1.0 for shape in disk_shapes])
        pair_indices = [self._compiled[i].state_indices for i in separations]
        self._first_xy = np.asarray([[ix[0], ix[1]] for ix in pair_indices],
                                    dtype=np.intp).reshape(-1, 2)
        self._second_xy = np.asarray([[ix[2], ix[3]] for ix in pair_indices],
                                     dtype=np.intp).reshape(-1, 2)
        self._distance = np.asarray([self._compiled[i].shape.distance for i in separations],
                                    dtype=float)

    def __len__(self) -> int:
        return len(self._compiled)

    def values(self, x: np.ndarray) -> np.ndarray:
        """h of every predicate, in order, at the stacked state x; the observed vector
        (`observed_state`) when any predicate reads a battery."""
        x = np.asarray(x, dtype=float)
        h = np.empty(len(self._compiled))
        if len(self._disks):
            gap = np.hypot(*(x[self._disk_xy] - self._disk_center).T)
            h[self._disks] = self._disk_sign * (self._disk_radius - gap)
        if len(self._separations):
            apart = np.hypot(*(x[self._first_xy] - x[self._second_xy]).T)
            h[self._separations] = apart - self._distance
        for index in self._others:
            h[index] = self._compiled[index].value(x)
        return np.clip(h, -LARGEST_VALUE, LARGEST_VALUE)


# --- which state variables a predicate reads, and its geometric shape ----------------------


def _robot_index(robot: str, robot_names: tuple[str, ...], predicate: Predicate) -> int:
    if robot not in robot_names:
        raise MissionError(
            f"predicate '{predicate.text}' uses unknown robot '{robot}'",
            None,
            predicate.pos.line,
            predicate.pos.col,
        )
    return robot_names.index(robot)


def _battery_index(node: Battery, robot_names: tuple[str, ...], predicate: Predicate) -> int:
    """Where robot's charge is in the observed vector (after the 3N pose entries)."""
    return 3 * len(robot_names) + _robot_index(node.robot, robot_names, predicate)


def _state_indices(predicate: Predicate, robot_names: tuple[str, ...]) -> set[int]:
    found: set[int] = set()
    stack: list[object] = [predicate.lhs, predicate.rhs]
    while stack:
        node = stack.pop()
        if isinstance(node, StateVar):
            base = 3 * _robot_index(node.robot, robot_names, predicate)
            found.add(base + _FIELD_OFFSET[node.field])
        elif isinstance(node, Battery):
            found.add(_battery_index(node, robot_names, predicate))
        elif isinstance(node, RobotPos):
            base = 3 * _robot_index(node.robot, robot_names, predicate)
            found.update((base, base + 1))
        elif isinstance(node, Dist):
            stack.extend((node.a, node.b))
        elif isinstance(node, Call):
            stack.extend(node.args)
        elif isinstance(node, BinOp):
            stack.extend((node.left, node.right))
        elif isinstance(node, Neg):
            stack.append(node.operand)
    return found


def _shape(predicate: Predicate, robot_names: tuple[str, ...]) -> Disk | Separation | None:
    """Recognise `dist(R, [c]) < r`, `dist(R, [c]) > r`, `dist(Ri, Rj) > d` and their
    mirrored (`r > dist(...)`) and negated forms; anything else is None."""
    if isinstance(predicate.lhs, Dist) and isinstance(predicate.rhs, Num):
        dist, bound, less = predicate.lhs, predicate.rhs.value, predicate.op in ("<", "<=")
    elif isinstance(predicate.rhs, Dist) and isinstance(predicate.lhs, Num):
        dist, bound, less = predicate.rhs, predicate.lhs.value, predicate.op in (">", ">=")
    else:
        return None
    if predicate.negated:
        less = not less
    if bound <= 0:
        return None
    ends = (dist.a, dist.b)
    robots = [end.robot for end in ends if isinstance(end, RobotPos)]
    points = [end for end in ends if isinstance(end, Point)]
    if len(robots) == 1 and len(points) == 1:
        return Disk(robots[0], (points[0].x, points[0].y), bound, inside=less)
    if len(robots) == 2 and robots[0] != robots[1] and not less:
        first, second = sorted(robots, key=robot_names.index)
        return Separation((first, second), bound)
    return None


# --- compiling expressions to closures ----------------------------------------------------


def _clip(value: float) -> float:
    if value > LARGEST_VALUE:
        return LARGEST_VALUE
    if value < -LARGEST_VALUE:
        return -LARGEST_VALUE
    return value


def _safe_divisor(value: float) -> float:
    if abs(value) >= SMALLEST_DIVISOR:
        return value
    return -SMALLEST_DIVISOR if math.copysign(1.0, value) < 0 else SMALLEST_DIVISOR


def _integer_power(base: float, power: int) -> float:
    try:
        return _clip(base**power)
    except OverflowError:
        return -LARGEST_VALUE if base < 0 and power % 2 else LARGEST_VALUE


def _power(base: float, exponent: float) -> tuple[float, float, float]:
    """b ^ e for an exponent that is not a small integer constant: (value, d/db, d/de)."""
    if base <= 0.0:
        value = 0.0 if exponent > 0 else (1.0 if exponent == 0 else LARGEST_VALUE)
        return value, 0.0, 0.0
    try:
        value = _clip(math.exp(exponent * math.log(base)))
    except OverflowError:
        value = LARGEST_VALUE
    return value, _clip(exponent * value / base), _clip(value * math.log(base))


@dataclass(frozen=True)
class _Node:
    """A compiled expression: a constant, or closures for value+gradient and for traces."""

    constant: float | None
    dual: DualFn
    trace: TraceFn


class _Compiler:
    def __init__(self, slots: dict[int, int], robot_names: tuple[str, ...]) -> None:
        self.slots = slots
        self.robot_names = robot_names
        self.zero = [0.0] * len(slots)

    def unit(self, index: int) -> list:
        gradient = [0.0] * len(self.slots)
        gradient[self.slots[index]] = 1.0
        return gradient

    def constant(self, value: float) -> _Node:
        zero = self.zero
        return _Node(value, lambda xs: (value, zero), lambda trace: value)

    def compile(self, expr: Expr) -> _Node:
        if isinstance(expr, Num):
            return self.constant(expr.value)
        if isinstance(expr, StateVar):
            index = 3 * self.robot_names.index(expr.robot) + _FIELD_OFFSET[expr.field]
            unit = self.unit(index)
            return _Node(None, lambda xs: (xs[index], unit), lambda trace: trace[:, index])
        if isinstance(expr, Battery):
            index = 3 * len(self.robot_names) + self.robot_names.index(expr.robot)
            unit = self.unit(index)
            return _Node(None, lambda xs: (xs[index], unit), lambda trace: trace[:, index])
        if isinstance(expr, Dist):
            return self.dist(expr)
        if isinstance(expr, Neg):
            return self.negate(self.compile(expr.operand))
        if isinstance(expr, Call):
            args = [self.compile(arg) for arg in expr.args]
            if expr.fn in ("min", "max"):
                return self.min_max(expr.fn, args[0], args[1])
            return self.unary(expr.fn, args[0])
        return self.binary(expr.op, self.compile(expr.left), self.compile(expr.right))

    def fold(self, node: _Node) -> _Node:
        """Constant subexpressions are evaluated once, at compile time."""
        value, _ = node.dual([])
        return self.constant(value)

    # --- dist ---------------------------------------------------------------------------------

    def dist(self, expr: Dist) -> _Node:
        ends = [expr.a, expr.b]
        if all(isinstance(end, Point) for end in ends):
            return self.constant(math.hypot(expr.a.x - expr.b.x, expr.a.y - expr.b.y))
        if isinstance(ends[0], Point):
            ends.reverse()
        first = 3 * self.robot_names.index(ends[0].robot)
        ix, iy = first, first + 1
        jx, jy = self.slots[ix], self.slots[iy]
        width = len(self.slots)
        zero = self.zero
        if isinstance(ends[1], Point):
            cx, cy = ends[1].x, ends[1].y

            def point_dual(xs: list) -> tuple:
                dx = xs[ix] - cx
                dy = xs[iy] - cy
                d = math.hypot(dx, dy)
                if d == 0.0:
                    return 0.0, zero
                gradient = [0.0] * width
                gradient[jx] = dx / d
                gradient[jy] = dy / d
                return d, gradient

            def point_trace(trace: np.ndarray) -> np.ndarray:
                return np.hypot(trace[:, ix] - cx, trace[:, iy] - cy)

            return _Node(None, point_dual, point_trace)
        second = 3 * self.robot_names.index(ends[1].robot)
        if second == first:
            return self.constant(0.0)
        kx, ky = second, second + 1
        lx, ly = self.slots[kx], self.slots[ky]

        def pair_dual(xs: list) -> tuple:
            dx = xs[ix] - xs[kx]
            dy = xs[iy] - xs[ky]
            d = math.hypot(dx, dy)
            if d == 0.0:
                return 0.0, zero
            gradient = [0.0] * width
            gradient[jx] = dx / d
            gradient[jy] = dy / d
            gradient[lx] = -dx / d
            gradient[ly] = -dy / d
            return d, gradient

        def pair_trace(trace: np.ndarray) -> np.ndarray:
            return np.hypot(trace[:, ix] - trace[:, kx], trace[:, iy] - trace[:, ky])

        return _Node(None, pair_dual, pair_trace)

    # --- functions ----------------------------------------------------------------------------

    def negate(self, operand: _Node) -> _Node:
        if operand.constant is not None:
            return self.constant(-operand.constant)
        dual, trace = operand.dual, operand.trace
        return _Node(None, _scale_dual(dual, -1.0), lambda t: -trace(t))

    def unary(self, fn: str, arg: _Node) -> _Node:
        inner, inner_trace = arg.dual, arg.trace
        zero = self.zero
        if fn == "abs":

            def dual(xs: list) -> tuple:
                v, g = inner(xs)
                if v > 0.0:
                    return v, g
                if v < 0.0:
                    return -v, [-gi for gi in g]
                return 0.0, zero

            def trace(t: np.ndarray) -> np.ndarray:
                return np.abs(inner_trace(t))

        elif fn == "sqrt":

            def dual(xs: list) -> tuple:
                v, g = inner(xs)
                if v <= 0.0:
                    return 0.0, zero
                root = math.sqrt(v)
                scale = 0.5 / root
                return root, [gi * scale for gi in g]

            def trace(t: np.ndarray) -> np.ndarray:
                return np.sqrt(np.maximum(inner_trace(t), 0.0))

        elif fn == "sin":

            def dual(xs: list) -> tuple:
                v, g = inner(xs)
                slope = math.cos(v)
                return math.sin(v), [gi * slope for gi in g]

            def trace(t: np.ndarray) -> np.ndarray:
                return np.sin(inner_trace(t))

        else:  # cos: the parser admits no other one-argument function

            def dual(xs: list) -> tuple:
                v, g = inner(xs)
                slope = -math.sin(v)
                return math.cos(v), [gi * slope for gi in g]

            def trace(t: np.ndarray) -> np.ndarray:
                return np.cos(inner_trace(t))

        node = _Node(None, dual, trace)
        return self.fold(node) if arg.constant is not None else node

    def min_max(self, fn: str, left: _Node, right: _Node) -> _Node:
        left_dual, right_dual = left.dual, right.dual
        left_trace, right_trace = left.trace, right.trace
        if fn == "min":

            def dual(xs: list) -> tuple:
                a = left_dual(xs)
                b = right_dual(xs)
                return a if a[0] <= b[0] else b

            def trace(t: np.ndarray) -> np.ndarray:
                return np.minimum(left_trace(t), right_trace(t))

        else:

            def dual(xs: list) -> tuple:
                a = left_dual(xs)
                b = right_dual(xs)
                return a if a[0] >= b[0] else b

            def trace(t: np.ndarray) -> np.ndarray:
                return np.maximum(left_trace(t), right_trace(t))

        node = _Node(None, dual, trace)
        both_constant = left.constant is not None and right.constant is not None
        return self.fold(node) if both_constant else node

    # --- arithmetic ---------------------------------------------------------------------------

    def binary(self, op: str, left: _Node, right: _Node) -> _Node:
        if op == "^":
            node = self.power(left, right)
        elif op in ("+", "-"):
            node = self.add(left, right, 1.0 if op == "+" else -1.0)
        elif op == "*":
            node = self.multiply(left, right)
        else:
            node = self.divide(left, right)
        both_constant = left.constant is not None and right.constant is not None
        return self.fold(node) if both_constant else node

    def add(self, left: _Node, right: _Node, sign: float) -> _Node:
        left_dual, right_dual = left.dual, right.dual
        left_trace, right_trace = left.trace, right.trace
        if right.constant is not None:
            offset = sign * right.constant

            def dual(xs: list) -> tuple:
                v, g = left_dual(xs)
                return v + offset, g

        elif left.constant is not None:
            offset = left.constant
            right_scaled = _scale_dual(right_dual, sign)

            def dual(xs: list) -> tuple:
                v, g = right_scaled(xs)
                return offset + v, g

        else:

            def dual(xs: list) -> tuple:
                va, ga = left_dual(xs)
                vb, gb = right_dual(xs)
                return va + sign * vb, [a + sign * b for a, b in zip(ga, gb, strict=True)]

        return _Node(None, dual, lambda t: left_trace(t) + sign * right_trace(t))

    def multiply(self, left: _Node, right: _Node) -> _Node:
        left_dual, right_dual = left.dual, right.dual
        left_trace, right_trace = left.trace, right.trace

        def dual(xs: list) -> tuple:
            va, ga = left_dual(xs)
            vb, gb = right_dual(xs)
            return _clip(va * vb), [_clip(a * vb + va * b) for a, b in zip(ga, gb, strict=True)]

        def trace(t: np.ndarray) -> np.ndarray:
            return np.clip(left_trace(t) * right_trace(t), -LARGEST_VALUE, LARGEST_VALUE)

        return _Node(None, dual, trace)

    def divide(self, left: _Node, right: _Node) -> _Node:
        left_dual, right_dual = left.dual, right.dual
        left_trace, right_trace = left.trace, right.trace

        def dual(xs: list) -> tuple:
            va, ga = left_dual(xs)
            vb, gb = right_dual(xs)
            divisor = _safe_divisor(vb)
            quotient = va / divisor
            if divisor != vb:  # clamped: the divisor is locally constant
                return _clip(quotient), [_clip(a / divisor) for a in ga]
            return _clip(quotient), [
                _clip((a - quotient * b) / divisor) for a, b in zip(ga, gb, strict=True)
            ]

        def trace(t: np.ndarray) -> np.ndarray:
            divisor = np.asarray(right_trace(t), dtype=float)
            small = np.abs(divisor) < SMALLEST_DIVISOR
            divisor = np.where(small, np.copysign(SMALLEST_DIVISOR, divisor), divisor)
            return np.clip(left_trace(t) / divisor, -LARGEST_VALUE, LARGEST_VALUE)

        return _Node(None, dual, trace)

    def power(self, base: _Node, exponent: _Node) -> _Node:
        base_dual, exponent_dual = base.dual, exponent.dual
        base_trace, exponent_trace = base.trace, exponent.trace
        if (
            exponent.constant is not None
            and float(exponent.constant).is_integer()
            and abs(exponent.constant) <= MAX_INTEGER_EXPONENT
        ):
            return self.integer_power(base, int(exponent.constant))

        def dual(xs: list) -> tuple:
            vb, gb = base_dual(xs)
            ve, ge = exponent_dual(xs)
            value, d_base, d_exponent = _power(vb, ve)
            return value, [_clip(d_base * b + d_exponent * e) for b, e in zip(gb, ge, strict=True)]

        power_values = np.frompyfunc(lambda b, e: _power(float(b), float(e))[0], 2, 1)

        def trace(t: np.ndarray) -> np.ndarray:
            b, e = np.broadcast_arrays(base_trace(t), exponent_trace(t))
            return power_values(b, e).astype(float)

        return _Node(None, dual, trace)

    def integer_power(self, base: _Node, power: int) -> _Node:
        base_dual, base_trace = base.dual, base.trace
        zero = self.zero

        def dual(xs: list) -> tuple:
            vb, gb = base_dual(xs)
            if vb == 0.0 and power < 0:
                vb = SMALLEST_DIVISOR
            if power == 0:
                return 1.0, zero
            slope = _clip(power * _integer_power(vb, power - 1))
            return _integer_power(vb, power), [_clip(slope * b) for b in gb]

        def trace(t: np.ndarray) -> np.ndarray:
            b = np.asarray(base_trace(t), dtype=float)
            if power < 0:
                b = np.where(b == 0.0, SMALLEST_DIVISOR, b)
            return np.clip(np.power(b, power), -LARGEST_VALUE, LARGEST_VALUE)

        return _Node(None, dual, trace)


def _scale_dual(dual: DualFn, factor: float) -> DualFn:
    if factor == 1.0:
        return dual

    def scaled(xs: list) -> tuple:
        v, g = dual(xs)
        return factor * v, [factor * gi for gi in g]

    return scaled
