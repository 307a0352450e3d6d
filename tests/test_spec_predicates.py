"""Compiled predicates: h(x) values and sign convention, exact gradients (checked against
central differences here only), subgradients at kinks, domain clamps, traces, shapes."""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from eventstl.geometry import Disk
from eventstl.spec.ast import Pos, Predicate, StateVar
from eventstl.spec.errors import MissionError
from eventstl.spec.parser import parse_spec
from eventstl.spec.predicates import Separation, compile_predicate

ROBOTS = ("r1", "r2", "r3")


def predicate(text: str) -> Predicate:
    (item,) = parse_spec(f"F[0,1] {text}", robots=ROBOTS).items
    (pred,) = item.formula.phi.preds
    return pred


def compiled(text: str):
    return compile_predicate(predicate(text), ROBOTS)


def state(*poses: tuple[float, float, float]) -> np.ndarray:
    return np.array([value for pose in poses for value in pose], dtype=float)


def central_difference(function, x: np.ndarray, step: float = 1e-6) -> np.ndarray:
    gradient = np.zeros_like(x)
    for index in range(x.size):
        offset = np.zeros_like(x)
        offset[index] = step
        gradient[index] = (function(x + offset) - function(x - offset)) / (2 * step)
    return gradient


AT_ORIGIN = state((0, 0, 0), (3, 4, 1), (-1, 2, -2))


# --- values and the sign convention -------------------------------------------------------


def test_h_is_rhs_minus_lhs_for_less_and_lhs_minus_rhs_for_greater():
    assert compiled("dist(r1, [3, 4]) < 6").value(AT_ORIGIN) == pytest.approx(1.0)
    assert compiled("dist(r1, [3, 4]) <= 6").value(AT_ORIGIN) == pytest.approx(1.0)
    assert compiled("dist(r1, [3, 4]) > 6").value(AT_ORIGIN) == pytest.approx(-1.0)
    assert compiled("dist(r1, [3, 4]) >= 4").value(AT_ORIGIN) == pytest.approx(1.0)
    assert compiled("6 > dist(r1, [3, 4])").value(AT_ORIGIN) == pytest.approx(1.0)
    assert compiled("!(dist(r1, [3, 4]) < 6)").value(AT_ORIGIN) == pytest.approx(-1.0)
    assert compiled("!dist(r1, r2) > 4").value(AT_ORIGIN) == pytest.approx(-1.0)
    assert compiled("!dist(r1, r2) > 6").value(AT_ORIGIN) == pytest.approx(1.0)


def test_every_operator_evaluates_like_the_formula():
    x = state((0.5, -2.0, 0.3), (3.0, 4.0, 1.0), (-1.0, 2.0, -2.0))
    cases = {
        "r1.x + r2.y * 2 - r3.theta / 4 > 0": 0.5 + 8.0 + 0.5,
        "r2.x ^ 2 ^ 0.5 > 0": 3.0 ** (2**0.5),
        "-r2.x ^ 2 > 0": -9.0,
        "abs(r1.y) + sqrt(r2.y) > 0": 4.0,
        "sin(r1.theta) - cos(r3.theta) > 0": math.sin(0.3) - math.cos(-2.0),
        "min(r1.x, r3.x) + max(r1.x, r3.x) > 0": 0.5 - 1.0,
        "dist(r2, r3) + dist([0, 0], r2) > 0": math.hypot(4.0, 2.0) + 5.0,
        "pi * r1.x > 0": math.pi * 0.5,
        "dist([0, 0], [3, 4]) > 0": 5.0,
    }
    for text, expected in cases.items():
        assert compiled(text).value(x) == pytest.approx(expected), text


def test_value_accepts_sequences_and_checks_the_state_size():
    pred = compiled("dist(r1, [3, 4]) < 6")
    assert pred.value(list(AT_ORIGIN)) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="expected 9"):
        pred.value(np.zeros(6))
    with pytest.raises(ValueError, match=r"expected \(T, 9 or 12\)"):
        pred.values(np.zeros((4, 6)))


# --- exact gradients -------------------------------------------------------------------------

SMOOTH = [
    "dist(r1, [3, 1]) < 0.5",
    "dist(r1, r2) > 0.3",
    "!(dist([1, 2], r3) > 1)",
    "abs(abs(r2.theta) - pi) < 0.1",
    "r1.x ^ 2 + r1.y ^ 3 - r2.x ^ -2 > 1",
    "(r1.x ^ 2 + 1) ^ 0.5 < r3.y",
    "(2 + sin(r1.x)) ^ r2.y > 1",
    "sin(r1.x * r2.y) + cos(r3.theta) / (2 + r1.y ^ 2) < 0",
    "sqrt(r1.x ^ 2 + r1.y ^ 2 + 1) * max(r2.x, r3.x) > min(r2.theta, -r3.y)",
    "-(r1.x - r2.x) / (r3.y ^ 2 + 0.5) >= 2 * r1.theta",
]


@pytest.mark.parametrize("text", SMOOTH)
def test_gradient_matches_central_differences_at_random_points(text: str):
    pred = compiled(text)
    rng = np.random.default_rng(zlib.crc32(text.encode()))
    for _ in range(25):
        x = rng.uniform(-3.0, 3.0, size=9)
        value, gradient = pred.value_and_gradient(x)
        assert value == pred.value(x)
        assert gradient.shape == (9,)
        expected = central_difference(pred.value, x)
        np.testing.assert_allclose(gradient, expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(pred.gradient(x), gradient)


def test_gradient_is_zero_outside_the_state_the_predicate_reads():
    pred = compiled("dist(r2, [3, 1]) + r3.theta < 0.5")
    assert pred.state_indices == (3, 4, 8)
    assert pred.robots == ("r2", "r3")
    gradient = pred.gradient(np.arange(9, dtype=float))
    assert np.count_nonzero(gradient[[0, 1, 2, 5, 6, 7]]) == 0
    assert gradient[8] == -1.0


def test_robots_are_in_mission_order():
    assert compiled("dist(r3, r1) > 1").robots == ("r1", "r3")
    assert compiled("1 > 0").robots == ()
    assert compiled("1 > 0").gradient(AT_ORIGIN).tolist() == [0.0] * 9


# --- kinks and domains: finite values, valid subgradients -----------------------------------


def test_subgradients_at_non_differentiable_points_are_finite_and_valid():
    zero = np.zeros(9)
    for text in (
        "abs(r1.x) < 1",
        "sqrt(r1.x) < 1",
        "dist(r1, [0, 0]) < 1",
        "dist(r1, r2) > 1",
    ):
        value, gradient = compiled(text).value_and_gradient(zero)
        assert np.isfinite(value) and np.all(np.isfinite(gradient)), text
        np.testing.assert_array_equal(gradient, np.zeros(9), err_msg=text)
    # at a tie min/max follow their first argument, an element of the Clarke gradient
    tie = state((1, 1, 0), (0, 0, 0), (0, 0, 0))
    assert compiled("min(r1.x, r1.y) > 0").gradient(tie)[:2].tolist() == [1.0, 0.0]
    assert compiled("max(r1.y, r1.x) > 0").gradient(tie)[:2].tolist() == [0.0, 1.0]


def test_domain_errors_are_clamped_to_finite_values():
    x = state((-4.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    sqrt_negative = compiled("sqrt(r1.x) > 0")
    assert sqrt_negative.value_and_gradient(x)[0] == 0.0
    assert not sqrt_negative.gradient(x).any()
    near_zero = compiled("1 / r1.y > 0")
    assert near_zero.value(x) == pytest.approx(1e12)
    assert compiled("1 / (r1.y - 1e-13) > 0").value(x) == pytest.approx(-1e12)
    assert compiled("r1.y ^ -1 > 0").value(x) == pytest.approx(1e12)
    assert compiled("r1.x ^ 0.5 > 0").value(x) == 0.0  # negative base, fractional exponent
    huge = compiled("(r1.x - 6) ^ 999 < 0")
    value, gradient = huge.value_and_gradient(x)
    assert value == 1e300 and np.all(np.isfinite(gradient))
    product = compiled("(10 ^ 200) * (10 ^ 200) * r1.x > 0")
    assert product.value(x) == -1e300
    assert np.all(np.isfinite(product.gradient(x)))


# --- traces ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    SMOOTH
    + [
        "sqrt(r1.x) + abs(r2.y) / r3.x > 0",
        "r1.x ^ 0.5 + (r2.y - 1) ^ -3 > 0",
        "(r1.x * 1e200) * (r2.x * 1e200) < 1",
        "1 < 2",
    ],
)
def test_values_over_a_trace_equal_pointwise_values(text: str):
    pred = compiled(text)
    rng = np.random.default_rng(7)
    trace = rng.uniform(-3.0, 3.0, size=(50, 9))
    trace[0] = 0.0
    trace[1, [0, 4, 6]] = -0.0
    values = pred.values(trace)
    assert values.shape == (50,)
    np.testing.assert_allclose(values, [pred.value(row) for row in trace], rtol=1e-12, atol=1e-12)


# --- shapes ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("dist(r1, [3, 1]) < 0.5", Disk("r1", (3.0, 1.0), 0.5, inside=True)),
        ("dist(r1, [3, 1]) <= 0.5", Disk("r1", (3.0, 1.0), 0.5, inside=True)),
        ("dist([3, -1], r2) > 2", Disk("r2", (3.0, -1.0), 2.0, inside=False)),
        ("0.5 > dist(r1, [3, 1])", Disk("r1", (3.0, 1.0), 0.5, inside=True)),
        ("0.5 <= dist(r1, [3, 1])", Disk("r1", (3.0, 1.0), 0.5, inside=False)),
        ("!(dist(r1, [3, 1]) < 0.5)", Disk("r1", (3.0, 1.0), 0.5, inside=False)),
        ("!(0.5 < dist(r1, [0, 0]))", Disk("r1", (0.0, 0.0), 0.5, inside=True)),
        ("dist(r1, r2) > 0.3", Separation(("r1", "r2"), 0.3)),
        ("dist(r3, r1) >= 0.3", Separation(("r1", "r3"), 0.3)),
        ("0.3 < dist(r2, r1)", Separation(("r1", "r2"), 0.3)),
        ("!(dist(r1, r2) < 0.3)", Separation(("r1", "r2"), 0.3)),
        ("dist(r1, r2) < 0.3", None),
        ("dist(r1, r1) > 0.3", None),
        ("dist(r1, [0, 0]) < -1", None),
        ("dist(r1, [0, 0]) < 0.5 + 0", None),
        ("dist(r1, [0, 0]) - 0.5 < 0", None),
        ("2 * dist(r1, [0, 0]) < 1", None),
        ("dist([0, 0], [1, 1]) < 2", None),
        ("r1.x < 1", None),
    ],
)
def test_shape_recognition(text: str, expected):
    assert compiled(text).shape == expected


def test_disk_h_is_the_signed_distance_to_the_circle():
    pred = compiled("dist(r1, [3, 4]) < 2")
    assert pred.value(AT_ORIGIN) == pytest.approx(2.0 - 5.0)
    np.testing.assert_allclose(pred.gradient(AT_ORIGIN)[:2], [0.6, 0.8])


def test_unknown_robot_is_a_mission_error_at_the_predicate():
    pred = Predicate(StateVar("r9", "x"), "<", StateVar("r1", "x"), False, "r9.x < r1.x", Pos(4, 7))
    with pytest.raises(MissionError) as caught:
        compile_predicate(pred, ROBOTS)
    assert (caught.value.line, caught.value.col) == (4, 7)
    assert "unknown robot 'r9'" in caught.value.message
