"""Several optimality sweeps of an open grid in one GPU kernel (temporal blocking, Pallas).

A sweep of :meth:`jaxmdp.GridTransition.optimality_operator` reads every cell's values and
rewards from device memory and writes its new value: on a GPU each sweep is one pass over
HBM plus a kernel launch. :func:`optimality_sweeps` does ``sweeps`` sweeps per pass: each
program loads a window of ``WINDOW`` cells (values and rewards), sweeps it ``sweeps`` times
in place, and writes only the cells at least ``sweeps`` cells inside the window (its
interior; a cell's value after k sweeps depends only on cells within k moves of it), so
neighbouring windows overlap by ``2 sweeps`` cells. Between sweeps a window lives in a
per-program scratch buffer (global memory that stays in the SM's cache) read back at the
move offsets after a block barrier.

Scope: grids without walls whose moves are unit compass moves or staying put (the open
GridWorld layouts), with or without absorbing cells, float32 or float64, at least one
window in each direction; :func:`supports` says which. Other layouts keep the XLA sweeps.
The Triton kernel runs on NVIDIA GPUs; ``interpret=True`` runs the same kernel through the
Pallas interpreter on any backend (the CPU tests).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

#: Cells per program window, (rows, columns): powers of two (Triton's block shapes).
WINDOW = (32, 128)
#: Warps per program.
NUM_WARPS = 4
# The moves the kernel takes: unit compass moves and staying put.
_UNIT_MOVES = frozenset({(-1, 0), (1, 0), (0, -1), (0, 1), (0, 0)})


def supports(layout: Any, sweeps: int, dtype: Any) -> bool:
    """Whether :func:`optimality_sweeps` takes this grid layout, pass length and dtype."""
    num_rows, num_cols = layout.shape
    window_rows, window_cols = WINDOW
    return (
        layout.wall is None
        and set(layout.moves) <= _UNIT_MOVES
        and jnp.dtype(dtype) in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64))
        and sweeps >= 1
        and 2 * sweeps < min(window_rows, window_cols)
        and num_rows >= window_rows
        and num_cols >= window_cols
    )


def optimality_sweeps(
    layout: Any,
    reward_grid: jax.Array,
    terminal_grid: jax.Array,
    discount: jax.Array,
    values_grid: jax.Array,
    sweeps: int,
    *,
    interpret: bool = False,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """``sweeps`` optimality sweeps of an open grid in one kernel launch.

    Args:
      layout: a :class:`jaxmdp.GridTransition` that :func:`supports` accepts.
      reward_grid: [A, R, C] rewards, -inf at unavailable actions.
      terminal_grid: [R, C] bool (values 0 there).
      discount: [].
      values_grid: [R, C] V_0.
      sweeps: static, the number of sweeps k.
      interpret: run the kernel through the Pallas interpreter (any backend).

    Returns:
      ``(V_k [R, C], highest, lowest, largest)``: with D = V_k - V_(k-1) (0 on terminal cells),
      max D, min D and max |V_k|, the stopping statistics of the last sweep.
    """
    from jax.experimental import pallas as pl

    num_rows, num_cols = layout.shape
    window_rows, window_cols = WINDOW
    inner_rows, inner_cols = window_rows - 2 * sweeps, window_cols - 2 * sweeps
    grid = (pl.cdiv(num_rows, inner_rows), pl.cdiv(num_cols, inner_cols))
    dtype = values_grid.dtype
    num_actions = layout.num_actions
    absorbing = layout.absorbing
    kernel = functools.partial(
        _kernel,
        shape=(num_rows, num_cols),
        sweeps=sweeps,
        moves=layout.moves,
        support=tuple(layout._moves_of(a) for a in range(num_actions)),
        has_absorbing=absorbing is not None,
        programs_per_row=grid[1],
        barrier=not interpret,  # the interpreter runs a program's operations in order
    )
    flags = jnp.stack(
        [
            terminal_grid,
            jnp.zeros_like(terminal_grid) if absorbing is None else absorbing,
        ]
    ).astype(jnp.int8)
    out_shape = (
        jax.ShapeDtypeStruct((num_rows, num_cols), dtype),
        jax.ShapeDtypeStruct((grid[0] * grid[1], window_rows + 2, window_cols + 2), dtype),
        jax.ShapeDtypeStruct((3, *grid), dtype),
    )
    compiler_params = None
    if not interpret:
        from jax.experimental.pallas import triton as pallas_triton

        compiler_params = pallas_triton.CompilerParams(num_warps=NUM_WARPS)
    new, _, stats = pl.pallas_call(
        kernel,
        out_shape=out_shape,
        grid=grid,
        interpret=interpret,
        compiler_params=compiler_params,
        name="grid_optimality_sweeps",
    )(
        layout.move_prob.astype(dtype),
        jnp.reshape(discount, (1,)).astype(dtype),
        values_grid,
        reward_grid.astype(dtype),
        flags,
    )
    return new, jnp.max(stats[0]), jnp.min(stats[1]), jnp.max(stats[2])


def _kernel(
    move_prob_ref,
    discount_ref,
    values_ref,
    reward_ref,
    flags_ref,
    out_ref,
    scratch_ref,
    stats_ref,
    *,
    shape,
    sweeps,
    moves,
    support,
    has_absorbing,
    programs_per_row,
    barrier,
):
    """One program: the window of cells that program (i, j) sweeps (see the module)."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pallas_triton

    num_rows, num_cols = shape
    window_rows, window_cols = WINDOW
    inner_rows, inner_cols = window_rows - 2 * sweeps, window_cols - 2 * sweeps
    i, j = pl.program_id(0), pl.program_id(1)
    # The window, kept inside the grid: at the grid's edges no halo is needed (moves off the
    # grid stay put), elsewhere the interior lies at least ``sweeps`` cells inside it.
    row0 = jnp.clip(i * inner_rows - sweeps, 0, num_rows - window_rows)
    col0 = jnp.clip(j * inner_cols - sweeps, 0, num_cols - window_cols)
    window_rows_at, window_cols_at = pl.ds(row0, window_rows), pl.ds(col0, window_cols)
    rows = row0 + jax.lax.broadcasted_iota(jnp.int32, (window_rows, window_cols), 0)
    cols = col0 + jax.lax.broadcasted_iota(jnp.int32, (window_rows, window_cols), 1)
    program = i * programs_per_row + j

    def flag(index):  # reloaded where used (cached): fewer live blocks, no register spills
        return flags_ref[index, window_rows_at, window_cols_at] != 0

    def stays(move):  # the move leaves the grid: it stays put
        return (
            (rows + move[0] < 0)
            | (rows + move[0] >= num_rows)
            | (cols + move[1] < 0)
            | (cols + move[1] >= num_cols)
        )

    discount = discount_ref[0]
    values = jnp.where(flag(0), 0.0, values_ref[window_rows_at, window_cols_at])
    previous = values
    for sweep in range(sweeps):
        # The window in the scratch buffer, one cell of margin on each side, so the shifted
        # reads stay in bounds (the margin is never initialised; only cells whose move
        # stays put or that lie in the halo read it).
        scratch_ref[program, pl.ds(1, window_rows), pl.ds(1, window_cols)] = values
        if barrier:
            pallas_triton.debug_barrier()
        landed = []
        for move in moves:
            if move == (0, 0):
                landed.append(values)
                continue
            shifted = scratch_ref[
                program, pl.ds(1 + move[0], window_rows), pl.ds(1 + move[1], window_cols)
            ]
            landed.append(jnp.where(stays(move), values, shifted))
        if barrier and sweep < sweeps - 1:
            pallas_triton.debug_barrier()  # every read done before the next sweep's write
        best = None
        for action, action_moves in enumerate(support):
            first, *rest = action_moves
            mixed = move_prob_ref[action, first] * landed[first]
            for move in rest:
                mixed = mixed + move_prob_ref[action, move] * landed[move]
            if has_absorbing:
                mixed = jnp.where(flag(1), values, mixed)
            q = reward_ref[action, window_rows_at, window_cols_at] + discount * mixed
            best = q if best is None else jnp.maximum(best, q)
        previous, values = values, jnp.where(flag(0), 0.0, best)
    interior = (
        (rows >= i * inner_rows)
        & (rows < (i + 1) * inner_rows)
        & (cols >= j * inner_cols)
        & (cols < (j + 1) * inner_cols)
    )
    pallas_triton.store(out_ref.at[window_rows_at, window_cols_at], values, mask=interior)
    difference = jnp.where(flag(0), 0.0, values - previous)
    # One axis at a time: Triton reduces a block along one axis.
    stats_ref[0, i, j] = jnp.max(jnp.max(jnp.where(interior, difference, -jnp.inf), axis=1))
    stats_ref[1, i, j] = jnp.min(jnp.min(jnp.where(interior, difference, jnp.inf), axis=1))
    stats_ref[2, i, j] = jnp.max(jnp.max(jnp.where(interior, jnp.abs(values), 0.0), axis=1))


__all__ = ["NUM_WARPS", "WINDOW", "optimality_sweeps", "supports"]
