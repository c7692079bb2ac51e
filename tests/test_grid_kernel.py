"""jaxmdp.grid_kernel: several open-grid sweeps in one Pallas kernel, and value_iteration's
``sweeps_per_pass``. CI has no GPU: the kernel runs through the Pallas interpreter, the same
kernel body the Triton compiler takes on a GPU (bench/bench_layouts.py times it there)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmdp
from jaxmdp import bellman, envs, grid_kernel, solvers
from jaxmdp.grid import GridTransition, grid_transition


def _random_open_grid_mdp(shape, absorbing: bool, seed: int = 0) -> jaxmdp.MDP:
    """An open grid (compass moves and staying put) with random move probabilities, rewards
    and an unavailable action here and there; a few absorbing terminal cells."""
    rng = np.random.default_rng(seed)
    move_prob = rng.dirichlet(np.ones(5), size=4)
    terminal_grid = np.zeros(shape, bool)
    if absorbing:
        terminal_grid[rng.integers(0, shape[0], 6), rng.integers(0, shape[1], 6)] = True
    num_states = shape[0] * shape[1]
    mask = rng.random((num_states, 4)) > 0.1
    mask[:, 0] = True  # every state keeps an action
    return jaxmdp.MDP.from_grid(
        shape,
        move_prob,
        rng.normal(size=(num_states, 4)),
        0.95,
        absorbing=jnp.asarray(terminal_grid) if absorbing else None,
        terminal=terminal_grid.reshape(-1),
        action_mask=mask,
    )


def _xla_sweeps(mdp: jaxmdp.MDP, values: jax.Array, sweeps: int):
    backup = bellman.optimality_operator(mdp)
    for _ in range(sweeps):
        values, previous = backup(values), values
    difference = jnp.where(mdp.terminal, 0.0, values - previous)
    return values, (difference.max(), difference.min(), jnp.abs(values).max())


@pytest.mark.parametrize("absorbing", [False, True])
def test_the_kernel_equals_that_many_xla_sweeps(absorbing, x64):
    """Values and stopping statistics equal k XLA sweeps, float32 and float64, on a grid whose
    sides are not multiples of the windows' interiors (clamped edge windows, masked stores)."""
    mdp = _random_open_grid_mdp((70, 300), absorbing)
    layout = mdp.transition
    for dtype, tolerance in ((jnp.float64, 1e-12), (jnp.float32, 2e-5)):
        typed = jax.tree_util.tree_map(
            lambda x, dtype=dtype: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x,
            mdp,
        )
        values = jnp.asarray(np.random.default_rng(1).normal(size=mdp.num_states), dtype)
        for sweeps in (1, 3):
            assert grid_kernel.supports(layout, sweeps, dtype)
            run = typed.transition.fused_optimality_sweeps(
                typed.reward, typed.discount, typed.terminal, typed.action_mask, sweeps, True
            )
            new, statistics = jax.jit(run)(values)
            want, want_statistics = _xla_sweeps(typed, values, sweeps)
            assert new.dtype == dtype
            np.testing.assert_allclose(new, want, rtol=0, atol=tolerance)
            np.testing.assert_allclose(statistics, want_statistics, rtol=0, atol=tolerance)


def test_supports_only_open_unit_move_grids_of_a_window_or_more():
    move_prob = np.full((4, 5), 0.2)
    open_grid = grid_transition((64, 256), move_prob)
    assert grid_kernel.supports(open_grid, 4, jnp.float32)
    walls = np.zeros((64, 256), bool)
    walls[3, 3] = True
    assert not grid_kernel.supports(grid_transition(walls, move_prob), 4, jnp.float32)
    knight = grid_transition((64, 256), np.full((1, 2), 0.5), moves=((2, 1), (0, 0)))
    assert not grid_kernel.supports(knight, 4, jnp.float32)
    small = grid_transition((16, 256), move_prob)  # fewer rows than a window
    assert not grid_kernel.supports(small, 1, jnp.float32)
    assert not grid_kernel.supports(open_grid, 16, jnp.float32)  # no interior left
    assert not grid_kernel.supports(open_grid, 4, jnp.bfloat16)
    mdp = jaxmdp.MDP.from_grid((16, 256), move_prob, np.zeros((16 * 256, 4)), 0.9)
    layout = mdp.transition
    assert layout.fused_optimality_sweeps(mdp.reward, 0.9, mdp.terminal, mdp.action_mask, 2) is None


def test_sweeps_per_pass_keeps_the_guarantee_and_counts_whole_passes(x64):
    """The stopping rule on the last sweep of each pass: iterations are a multiple of the pass
    length, at most a pass past the one-sweep stop, and the values stay within tol of V*."""
    mdp = envs.make("GridWorld-Open-10").to_mdp(envs.make("GridWorld-Open-10").default_params)
    exact = jaxmdp.policy_iteration(mdp, method="exact")
    tol = 1e-6
    one = jaxmdp.value_iteration(mdp, tol=tol)
    for per_pass in (2, 3, 5):
        solution = jaxmdp.value_iteration(mdp, tol=tol, sweeps_per_pass=per_pass)
        assert solution.converged
        assert int(solution.iterations) % per_pass == 0
        assert int(one.iterations) <= int(solution.iterations) < int(one.iterations) + per_pass
        assert np.max(np.abs(solution.values - exact.values)) <= tol
        # 2 tol-optimal (Puterman Thm 6.6.6; the grid has ties, so not always exact's policy)
        achieved = jaxmdp.policy_evaluation(mdp, solution.policy, method="exact").values
        assert np.min(achieved - exact.values) >= -2 * tol
        fixed = jaxmdp.value_iteration(mdp, num_iterations=17, sweeps_per_pass=per_pass)
        np.testing.assert_array_equal(
            fixed.values, jaxmdp.value_iteration(mdp, num_iterations=17).values
        )
    with pytest.raises(ValueError, match="sweeps_per_pass is 0, expected a positive int"):
        jaxmdp.value_iteration(mdp, sweeps_per_pass=0)


def test_value_iteration_takes_the_kernel_where_its_platform_runs(monkeypatch, x64):
    """With the CPU made a kernel platform (and the kernel interpreted), value_iteration's
    passes on an open grid go through grid_kernel and give the XLA passes' solution."""
    mdp = _random_open_grid_mdp((40, 130), absorbing=True, seed=2)
    ordinary = jaxmdp.value_iteration(mdp, tol=1e-8, sweeps_per_pass=4)
    calls = []
    original = GridTransition.fused_optimality_sweeps

    def interpreted(self, *args):
        calls.append(args[-1])
        return original(self, *args, interpret=True)

    monkeypatch.setattr(GridTransition, "fused_optimality_sweeps", interpreted)
    monkeypatch.setattr(solvers, "FUSED_GRID_PLATFORMS", ("cpu",))
    solvers._value_iteration.clear_cache()  # read at trace time
    try:
        fused = jaxmdp.value_iteration(mdp, tol=1e-8, sweeps_per_pass=4)
    finally:
        solvers._value_iteration.clear_cache()
    assert calls == [4]
    assert int(fused.iterations) == int(ordinary.iterations)
    np.testing.assert_allclose(fused.values, ordinary.values, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(fused.policy, ordinary.policy)


def test_the_gpu_program_lowers_to_the_triton_kernel():
    """The CUDA lowering (built here, on the CPU: no GPU needed to build Triton IR) of
    value_iteration with passes on an open grid calls the kernel; with one sweep per pass, or
    on a grid with walls, it does not."""
    env = envs.make("GridWorld-Open-200")
    mdp = env.to_mdp(env.default_params)

    def cuda_text(mdp, per_pass):
        solve = jax.jit(lambda m: jaxmdp.value_iteration(m, tol=1e-6, sweeps_per_pass=per_pass))
        return solve.trace(mdp).lower(lowering_platforms=("cuda",)).as_text()

    assert "grid_optimality_sweeps" in cuda_text(mdp, 4)
    assert "grid_optimality_sweeps" not in cuda_text(mdp, 1)
    walls = np.zeros((64, 256), bool)
    walls[10, 10:20] = True
    walled = jaxmdp.MDP.from_grid(walls, np.full((4, 5), 0.2), np.zeros((walls.size - 10, 4)), 0.9)
    assert "grid_optimality_sweeps" not in cuda_text(walled, 4)
