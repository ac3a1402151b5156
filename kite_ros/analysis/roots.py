"""Every root of a scalar function on an interval, for many problems at once.

The model finds the roots of eq. 23 for one (δ, W0) by bracketing them on a grid and refining each
bracket with Brent's method. The analysis needs the same for tens of thousands of parameter cells,
so here the grid is evaluated for all cells in one broadcast call and the brackets are refined
together by bisection. As in the model, a sign change that does not close on a small residual is a
jump of the function (the stall discontinuity of C_N), not a root, and is dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["bracketed_roots"]

_BISECTIONS = 60
_RESIDUAL_TOL = 1e-9
_BLOCK_ELEMENTS = 1 << 20


def bracketed_roots(
    function: Callable[..., Any],
    grid: np.ndarray,
    cells: tuple[Any, ...],
    max_roots: int | None = None,
) -> np.ndarray:
    """Roots of ``function(s, *cells)`` in s, bracketed on ``grid``, for every cell.

    Parameters
    ----------
    function
        Elementwise function ``f(s, *cells)`` that broadcasts over numpy arrays.
    grid
        Increasing 1-D array of s values that brackets the roots (a root is found when f changes
        sign between two neighbours; two roots closer than a grid step can be missed).
    cells
        Arrays (or numbers) broadcastable to one common shape S: the parameters of each problem.
    max_roots
        Columns of the result; ``None`` keeps as many as the cell with most roots has.

    Returns
    -------
    numpy.ndarray
        Shape S + (K,): the roots of each cell in increasing order, padded with NaN.

    """
    grid = np.asarray(grid, dtype=float)
    arrays = [np.asarray(c, dtype=float) for c in cells]
    shape = np.broadcast_shapes(*[a.shape for a in arrays])
    n_cells = math.prod(shape)
    # Evaluate with the cells in their own shapes: a function that separates its arguments (as
    # eq. 23 does, with the aerodynamics depending on θ alone) then does most of its work on the
    # small factors, and only the final combination runs over grid × cells.
    flat = [np.broadcast_to(a, shape).reshape(-1) for a in arrays]
    # The grid is walked in blocks small enough to stay in cache; each block overlaps the next by
    # one point so that no bracket is lost between blocks.
    block = max(2, _BLOCK_ELEMENTS // max(n_cells, 1))
    steps, found, f_left, f_right = [], [], [], []
    for start in range(0, grid.size - 1, block - 1):
        part = grid[start : start + block]
        column = part.reshape((-1,) + (1,) * len(shape))
        values = np.broadcast_to(function(column, *arrays), (part.size, *shape))
        values = values.reshape(part.size, n_cells)
        positive, zero = values > 0.0, values == 0.0
        # A zero on a grid point is the left end of one bracket and the right end of the
        # previous: keep it once, as the left end.
        crossing = ((positive[:-1] != positive[1:]) | zero[:-1]) & ~zero[1:]
        step, cell = np.nonzero(crossing)
        steps.append(step + start)
        found.append(cell)
        f_left.append(values[step, cell])
        f_right.append(values[step + 1, cell])
    step, cell = np.concatenate(steps), np.concatenate(found)
    f_lo, f_hi = np.concatenate(f_left), np.concatenate(f_right)
    scale = np.maximum(1.0, np.maximum(np.abs(f_lo), np.abs(f_hi)))
    lo, hi = grid[step], grid[step + 1]
    params = [a[cell] for a in flat]
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        f_mid = function(mid, *params)
        left = np.sign(f_mid) * np.sign(f_lo) <= 0
        hi = np.where(left, mid, hi)
        lo = np.where(left, lo, mid)
        f_lo = np.where(left, f_lo, f_mid)
    root = 0.5 * (lo + hi)  # a zero on the left end stays there: f_lo = 0 always goes left
    keep = np.abs(function(root, *params)) < _RESIDUAL_TOL * scale
    cell, root = cell[keep], root[keep]
    # np.nonzero walks the grid before the cells, so sort by cell keeping the grid order.
    order = np.argsort(cell, kind="stable")
    cell, root = cell[order], root[order]
    counts = np.bincount(cell, minlength=n_cells)
    width = int(counts.max(initial=0)) if max_roots is None else max_roots
    out = np.full((n_cells, max(width, 0)), np.nan)
    rank = np.arange(cell.size) - np.repeat(np.cumsum(counts) - counts, counts)
    fits = rank < width
    out[cell[fits], rank[fits]] = root[fits]
    return out.reshape((*shape, out.shape[1]))
