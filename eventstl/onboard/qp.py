"""The per-robot CBF quadratic program, solved with PIQP.

    minimise   sum_k ((u_k - u_nom_k) / scale_k)^2 + sum_j (penalty_j * s_j + s_j^2)
    subject to rows_j . u + s_j >= lower_j      (one slack s_j >= 0 per CBF row)
               input box and the model's linear input rows (Create 2 wheels)

The slacks make every instance feasible: with a large linear penalty (an exact penalty) they
stay 0 whenever the CBF rows can be met and otherwise give the least-violating command, which
the controller reports as feedback instead of stopping. Penalties are per row so that, when
not everything can hold, safety (HOLD) rows give way last. One PIQP solver is kept per number
of CBF rows and refreshed with `update()`, so a steady plan costs no setup or allocation.
When the nominal command already meets every row and bound it is the answer and PIQP is not
called (most ticks of a robot with no neighbour close).
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import piqp

from eventstl.onboard.models import RobotModel

REACH_SLACK_PENALTY = 1e4
"""Cost per unit of violation (units of db/dt) of a REACH row; far above any row's multiplier."""
HOLD_SLACK_PENALTY = 1e6
"""The same for a HOLD row (a G: separations, keep-in areas), which yields after any REACH row."""

SOLVED = "solved"

MAX_ITERATIONS = 100
"""Bound on PIQP's interior-point iterations (it needs ~15 here): a bounded solve time per tick."""


@dataclass
class QpSolution:
    """The solver's answer; `u` and `slack` may share a buffer with the solver (copy to keep).
    largest_slack: the largest entry of `slack` (0 when the nominal command was the answer)."""

    u: np.ndarray
    slack: np.ndarray
    status: str
    largest_slack: float = 0.0


class _Problem:
    """A PIQP solver and its matrices for a fixed number of CBF rows."""

    def __init__(self, model: RobotModel, cbf_rows: int, max_iterations: int) -> None:
        n_u = model.input_size
        self.input_size = n_u
        self.cbf_rows = cbf_rows
        size = n_u + cbf_rows
        self.weights = 1.0 / np.square(model.input_scale)
        self.hessian = np.zeros((size, size), order="F")
        self.hessian[np.arange(n_u), np.arange(n_u)] = 2.0 * self.weights
        self.hessian[np.arange(n_u, size), np.arange(n_u, size)] = 2.0
        self.linear_cost = np.zeros(size)
        model_rows = model.input_rows.shape[0]
        self.rows = np.zeros((cbf_rows + model_rows, size), order="F")
        self.rows[cbf_rows:, :n_u] = model.input_rows
        self.rows[np.arange(cbf_rows), n_u + np.arange(cbf_rows)] = 1.0
        self.lower = np.concatenate([np.zeros(cbf_rows), model.input_rows_lower])
        self.upper = np.concatenate([np.full(cbf_rows, np.inf), model.input_rows_upper])
        self.lower_bounds = np.concatenate([model.input_lower, np.zeros(cbf_rows)])
        self.upper_bounds = np.concatenate([model.input_upper, np.full(cbf_rows, np.inf)])
        self.solver = piqp.DenseSolver()
        self.solver.settings.verbose = False
        self.solver.settings.max_iter = max_iterations
        self.set_up = False

    def solve(
        self,
        u_nominal: np.ndarray,
        cbf_rows: np.ndarray,
        cbf_lower: np.ndarray,
        penalties: np.ndarray,
        row_bounds: tuple[np.ndarray, np.ndarray],
    ) -> str:
        n_u = self.input_size
        m = self.cbf_rows
        self.linear_cost[:n_u] = -2.0 * self.weights * u_nominal
        self.linear_cost[n_u:] = penalties
        self.rows[:m, :n_u] = cbf_rows
        self.lower[:m] = cbf_lower
        self.lower[m:], self.upper[m:] = row_bounds
        has_rows = self.rows.shape[0] > 0
        if self.set_up and has_rows:
            self.solver.update(c=self.linear_cost, G=self.rows, h_l=self.lower, h_u=self.upper)
        elif self.set_up:
            self.solver.update(c=self.linear_cost)
        else:
            self.solver.setup(
                self.hessian,
                self.linear_cost,
                None,
                None,
                self.rows if has_rows else None,
                self.lower if has_rows else None,
                self.upper if has_rows else None,
                self.lower_bounds,
                self.upper_bounds,
            )
            self.set_up = True
        status = self.solver.solve()
        return SOLVED if status == piqp.PIQP_SOLVED else status.name


class CbfQp:
    """min ||u - u_nom||^2 subject to CBF rows (with slack) and the model's input bounds."""

    def __init__(self, model: RobotModel, max_iterations: int = MAX_ITERATIONS) -> None:
        self.model = model
        self.max_iterations = max_iterations
        self._problems: dict[int, _Problem] = {}
        # The admissibility test runs every tick on two or three numbers: plain floats are
        # several times cheaper there than numpy calls on tiny arrays.
        self._input_box = tuple(zip(model.input_lower.tolist(), model.input_upper.tolist(),
                                    strict=True))
        self._row_box = tuple(zip(model.input_rows_lower.tolist(),
                                  model.input_rows_upper.tolist(), strict=True))
        self._input_rows = model.input_rows.tolist()
        self._no_slack: dict[int, np.ndarray] = {}

    def solve(
        self,
        u_nominal: np.ndarray,
        cbf_rows: Sequence[Sequence[float]],
        cbf_lower: Sequence[float],
        penalties: Sequence[float],
        row_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> QpSolution:
        """Solve for rows `cbf_rows` (m, input_size) . u >= `cbf_lower` (m,).

        penalties (m,) price each row's slack; `row_bounds` (lower, upper) replace the bounds
        of the model's linear input rows for this solve (a Create 2's wheel rate limit).
        The rows are plain floats (the controller's); arrays work too.
        status is "solved" or PIQP's status name; on anything but "solved" u and slack are
        whatever the solver left and must not be used.
        """
        m = len(cbf_lower)
        if self._admissible(u_nominal.tolist(), cbf_rows, cbf_lower, row_bounds):
            # The unconstrained minimiser is feasible with zero slack, so it is the optimum.
            slack = self._no_slack.get(m)
            if slack is None:
                slack = self._no_slack[m] = np.zeros(m)
                slack.flags.writeable = False
            return QpSolution(u=u_nominal, slack=slack, status=SOLVED)
        model = self.model
        if row_bounds is None:
            row_bounds = (model.input_rows_lower, model.input_rows_upper)
        problem = self._problems.get(m)
        if problem is None:
            problem = _Problem(self.model, m, self.max_iterations)
            self._problems[m] = problem
        n_u = model.input_size
        rows = np.array(cbf_rows, dtype=float).reshape(m, n_u)
        lower = np.array(cbf_lower, dtype=float)
        # A row no input moves (all-zero gradient) is met by its slack alone, max(lower, 0),
        # whatever u is: PIQP gets it as met and its slack is set after, the same optimum
        # without the degenerate row (g = 0, lower 3e-9 ran PIQP out of iterations).
        unmovable = ~rows.any(axis=1)
        status = problem.solve(u_nominal, rows, np.where(unmovable, np.minimum(lower, 0.0), lower),
                               np.asarray(penalties, dtype=float), row_bounds)
        solution = problem.solver.result.x
        slack = np.where(unmovable, np.maximum(lower, solution[n_u:]), solution[n_u:])
        return QpSolution(u=solution[:n_u], slack=slack, status=status,
                          largest_slack=float(slack.max()) if m else 0.0)

    def _admissible(self, u: list[float], cbf_rows: Sequence[Sequence[float]],
                    cbf_lower: Sequence[float],
                    row_bounds: tuple[np.ndarray, np.ndarray] | None) -> bool:
        """Whether u meets every CBF row and the input bounds (never for NaN: every
        comparison with NaN is false), in plain floats."""
        for value, (low, high) in zip(u, self._input_box, strict=True):
            if not low <= value <= high:
                return False
        for row, low in zip(cbf_rows, cbf_lower, strict=True):
            if not sum(map(operator.mul, row, u)) >= low:
                return False
        box = self._row_box if row_bounds is None else zip(
            row_bounds[0].tolist(), row_bounds[1].tolist(), strict=True)
        for row, (low, high) in zip(self._input_rows, box, strict=True):
            if not low <= sum(map(operator.mul, row, u)) <= high:
                return False
        return True

