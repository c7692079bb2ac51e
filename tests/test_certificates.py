"""Certificates that hold: ``converged`` True implies ||V - V*||_inf <= tol, float rounding
included, and ``error_bound`` bounds the error whether or not it converged (issue 32).
V* (V^pi, the gain, V_tau) is computed in float64 numpy from the very arrays the solver got.

The campaign (:func:`run_campaign`) draws random MDPs with hypothesis and solves them in
vmapped batches, one compiled program per solver, layout and dtype; the CI-sized version is
here, the full one is bench/bench_certificates.py.
"""

from __future__ import annotations

import dataclasses
import functools
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import enable_x64
from helpers_solvers import fresh_solver_programs
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxmdp
from jaxmdp import soft, solvers

# -- float64 references -----------------------------------------------------------------------


def dense_arrays(mdp: jaxmdp.MDP):
    """(prob [S, A, S], reward [S, A], discount, terminal [S], mask [S, A]) in float64 numpy,
    from the solver's own (possibly float32) arrays."""
    return (
        np.asarray(mdp.transition.to_dense(), np.float64),
        np.asarray(mdp.reward, np.float64),
        float(mdp.discount),
        np.asarray(mdp.terminal),
        np.asarray(mdp.action_mask),
    )


def _evaluate(prob, reward, discount, terminal, policy_probs):
    """V^pi [S] in float64: (I - gamma N P_pi) V = N R_pi, N = diag(1 - terminal)."""
    live = ~terminal
    transition = np.einsum("sa,sat->st", policy_probs, prob) * live[:, None] * live[None, :]
    rewards = np.sum(policy_probs * reward, axis=1) * live
    return np.linalg.solve(np.eye(len(live)) - discount * transition, rewards)


def reference_values(mdp: jaxmdp.MDP, policy=None) -> np.ndarray:
    """V* (or V^policy, [S] actions or [S, A] probabilities) by float64 policy iteration,
    started from ``start_policy`` (a proper one for discount 1)."""
    prob, reward, discount, terminal, mask = dense_arrays(mdp)
    num_states, num_actions = reward.shape
    if policy is not None:
        policy = np.asarray(policy)
        probs = np.eye(num_actions)[policy] if policy.ndim == 1 else policy
        return _evaluate(prob, reward, discount, terminal, probs)
    # The first available action (proper in the campaign's draws by construction), or with
    # discount 1 a policy that reaches a terminal state from everywhere.
    current = np.argmax(mask, axis=1)
    if discount >= 1.0:
        current = np.asarray(jaxmdp.mdp.proper_policy(mdp))
    for _ in range(200):
        values = _evaluate(prob, reward, discount, terminal, np.eye(num_actions)[current])
        q = np.where(mask, reward + discount * prob @ values, -np.inf)
        chosen = q[np.arange(num_states), current]
        scale = 1e-12 * max(1.0, np.max(np.abs(values)))
        better = np.where(q.max(1) > chosen + scale, q.argmax(1), current)
        if np.array_equal(better, current):
            return values
        current = better
    raise AssertionError("reference policy iteration did not stabilise")


def reference_soft_values(mdp: jaxmdp.MDP, temperature: float) -> np.ndarray:
    """V_tau by float64 soft value iteration to a change below 1e-14 of max |V|."""
    prob, reward, discount, terminal, mask = dense_arrays(mdp)
    values = np.zeros(reward.shape[0])
    for _ in range(200_000):
        q = np.where(mask, (reward + discount * prob @ values) / temperature, -np.inf)
        top = q.max(1, keepdims=True)
        new = temperature * (top[:, 0] + np.log(np.exp(q - top).sum(1)))
        new = np.where(terminal, 0.0, new)
        if np.max(np.abs(new - values)) <= 1e-14 * max(1.0, np.max(np.abs(new))):
            return new
        values = new
    raise AssertionError("reference soft value iteration did not converge")


def reference_gain(mdp: jaxmdp.MDP) -> float:
    """g* of a unichain MDP by float64 average-reward policy iteration (Puterman 8.6):
    g + h = R_pi + P_pi h with h(0) = 0."""
    prob, reward, _, _, mask = dense_arrays(mdp)
    num_states, num_actions = reward.shape
    current = np.argmax(mask, axis=1)
    for _ in range(200):
        transition = prob[np.arange(num_states), current]
        system = np.eye(num_states) - transition
        system[:, 0] = 1.0  # the unknowns (g, h(1), ..., h(S-1)); h(0) = 0
        solution = np.linalg.solve(system, reward[np.arange(num_states), current])
        gain, bias = solution[0], np.concatenate([[0.0], solution[1:]])
        q = np.where(mask, reward + prob @ bias, -np.inf)
        chosen = q[np.arange(num_states), current]
        better = np.where(q.max(1) > chosen + 1e-12 * max(1.0, abs(gain)), q.argmax(1), current)
        if np.array_equal(better, current):
            return float(gain)
        current = better
    raise AssertionError("reference average-reward policy iteration did not stabilise")


# -- random MDPs ------------------------------------------------------------------------------

LAYOUTS = ("dense", "sparse", "grid", "structured")
NUM_STATES, NUM_ACTIONS = 6, 3
GRID_SHAPE = (2, 3)  # six free cells
DISCOUNTS = (0.5, 0.9, 0.95, 0.99, 1.0)
TOLERANCES = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-9)


@dataclasses.dataclass(frozen=True)
class Draw:
    """One random MDP and tolerance, as hypothesis draws it."""

    seed: int
    discount: float
    tol: float
    reward_scale: float
    with_terminal: bool


draws = st.builds(
    Draw,
    seed=st.integers(0, 2**31 - 1),
    discount=st.sampled_from(DISCOUNTS),
    tol=st.sampled_from(TOLERANCES),
    reward_scale=st.sampled_from((0.1, 1.0, 10.0, 1000.0)),
    with_terminal=st.booleans(),
)


def random_tables(draw: Draw, support: int):
    """(next_state [S, A, K], prob [S, A, K], reward [S, A], terminal [S]) with S =
    NUM_STATES. Discount 1: the last state is terminal and every pair reaches it with
    probability >= 0.05 (every policy terminates)."""
    rng = np.random.default_rng(draw.seed)
    shape = (NUM_STATES, NUM_ACTIONS, support)
    next_state = np.stack(
        [rng.permutation(NUM_STATES)[:support] for _ in range(NUM_STATES * NUM_ACTIONS)]
    ).reshape(shape)
    prob = rng.random(shape) ** 3 + 1e-3
    prob[rng.random(shape) < 0.3] = 0.0
    prob[..., 0] += 1e-2
    terminal = np.zeros(NUM_STATES, bool)
    if draw.with_terminal or draw.discount == 1.0:
        terminal[-1] = True
        next_state[..., 0] = NUM_STATES - 1
        prob /= prob.sum(-1, keepdims=True)
        prob[..., 0] += 0.05
    prob /= prob.sum(-1, keepdims=True)
    reward = rng.normal(size=shape[:2]) * draw.reward_scale
    return next_state, prob, reward, terminal


def random_mdp(draw: Draw, layout: str, dtype) -> jaxmdp.MDP:
    """A random MDP of S = NUM_STATES states and A = NUM_ACTIONS actions on ``layout``."""
    if layout == "grid":
        return _random_grid(draw, dtype)
    next_state, prob, reward, terminal = random_tables(draw, support=4)
    if layout == "structured":
        return _structured(next_state, prob, reward, terminal, draw.discount, dtype)
    cast = functools_cast(dtype)
    if layout == "sparse":
        return jaxmdp.MDP.from_sparse(
            next_state, cast(prob), cast(reward), cast(draw.discount), terminal=terminal
        )
    dense = np.zeros((NUM_STATES, NUM_ACTIONS, NUM_STATES))
    states, actions = np.indices(dense.shape[:2])
    for k in range(next_state.shape[-1]):
        np.add.at(dense, (states, actions, next_state[..., k]), prob[..., k])
    return jaxmdp.MDP.from_dense(cast(dense), cast(reward), cast(draw.discount), terminal=terminal)


def functools_cast(dtype):
    """Casts an array (or a number) to the campaign's dtype: the solver's own inputs."""
    return lambda array: np.asarray(array).astype(dtype)


def _structured(next_state, prob, reward, terminal, discount, dtype):
    """The tables on the structured layout: each state's row of ``states`` holds its
    successors, probabilities and rewards, so one ``step`` serves every MDP (vmappable)."""
    rows = np.concatenate(
        [
            next_state.reshape(NUM_STATES, -1),
            prob.reshape(NUM_STATES, -1),
            reward.reshape(NUM_STATES, -1),
        ],
        axis=1,
    )
    return jaxmdp.MDP.from_function(
        rows.astype(dtype),
        np.arange(NUM_ACTIONS)[:, None],
        np.arange(next_state.shape[-1])[:, None],
        _table_step,
        _table_prob,
        np.asarray(discount, dtype),
        terminal=terminal,
        batch_size=NUM_STATES,
    )


def _table_step(state, action, event):
    support = (state.shape[0] // NUM_ACTIONS - 1) // 2
    pair = action[0] * support + event[0]
    rewards = state[2 * NUM_ACTIONS * support :]
    return state[pair].astype(jnp.int32), rewards[action[0]]


def _table_prob(state, action, event):
    support = (state.shape[0] // NUM_ACTIONS - 1) // 2
    return state[NUM_ACTIONS * support + action[0] * support + event[0]]


def _random_grid(draw: Draw, dtype):
    """A 2 x 3 open grid, each action a random mix of the five compass moves; discount 1: the
    last cell is terminal and absorbing, and every action stays put with probability <= 0.6,
    so some move leads towards it from every cell."""
    rng = np.random.default_rng(draw.seed)
    move_prob = rng.random((NUM_ACTIONS, 5)) ** 2 + 0.02
    move_prob /= move_prob.sum(-1, keepdims=True)
    terminal = np.zeros(NUM_STATES, bool)
    if draw.with_terminal or draw.discount == 1.0:
        terminal[-1] = True
    reward = rng.normal(size=(NUM_STATES, NUM_ACTIONS)) * draw.reward_scale
    return jaxmdp.MDP.from_grid(
        GRID_SHAPE,
        move_prob.astype(dtype),
        reward.astype(dtype),
        np.asarray(draw.discount, dtype),
        absorbing=terminal.reshape(GRID_SHAPE),
        terminal=terminal,
    )


# -- the campaign -----------------------------------------------------------------------------


def _policy(draw: Draw) -> np.ndarray:
    return np.random.default_rng(draw.seed + 1).integers(0, NUM_ACTIONS, NUM_STATES)


TEMPERATURE = 0.5

#: name -> (solve(mdp, tol, policy) -> a solution, reference(mdp, draw) -> V* (or g*));
#: ``policy`` [S] is the policy that policy evaluation evaluates (ignored by the others).
SOLVERS = {
    "value_iteration": (
        lambda mdp, tol, policy: jaxmdp.value_iteration(mdp, tol=tol),
        lambda mdp, draw: reference_values(mdp),
    ),
    "modified_policy_iteration": (
        lambda mdp, tol, policy: jaxmdp.modified_policy_iteration(mdp, tol=tol),
        lambda mdp, draw: reference_values(mdp),
    ),
    "policy_iteration_exact": (
        lambda mdp, tol, policy: jaxmdp.policy_iteration(mdp, tol=tol, method="exact"),
        lambda mdp, draw: reference_values(mdp),
    ),
    "policy_iteration_iterative": (
        lambda mdp, tol, policy: jaxmdp.policy_iteration(mdp, tol=tol, method="iterative"),
        lambda mdp, draw: reference_values(mdp),
    ),
    "policy_evaluation_exact": (
        lambda mdp, tol, policy: jaxmdp.policy_evaluation(mdp, policy, tol=tol, method="exact"),
        lambda mdp, draw: reference_values(mdp, _policy(draw)),
    ),
    "policy_evaluation_iterative": (
        lambda mdp, tol, policy: jaxmdp.policy_evaluation(mdp, policy, tol=tol, method="iterative"),
        lambda mdp, draw: reference_values(mdp, _policy(draw)),
    ),
    "soft_value_iteration": (
        lambda mdp, tol, policy: jaxmdp.soft_value_iteration(mdp, temperature=TEMPERATURE, tol=tol),
        lambda mdp, draw: reference_soft_values(mdp, TEMPERATURE),
    ),
    "relative_value_iteration": (
        lambda mdp, tol, policy: jaxmdp.relative_value_iteration(mdp, tol=tol),
        lambda mdp, draw: reference_gain(mdp),
    ),
}


@functools.cache
def _batched_solver(name: str):
    """:func:`batched_solver` of ``name``, one per solver for the whole session."""
    return batched_solver(name)


def batched_solver(name: str):
    """A new vmapped, jitted solve of a stacked batch, ``(mdps, tols, policies) -> (values or
    gain, error_bound, converged)``: traced at its first call."""
    solve = SOLVERS[name][0]

    def one(mdp, tol, policy):
        solution = solve(mdp, tol, policy)
        result = solution.gain if name == "relative_value_iteration" else solution.values
        return result, solution.error_bound, solution.converged

    return jax.jit(jax.vmap(one))


@dataclasses.dataclass
class Counts:
    """What a campaign found for one solver, layout and dtype."""

    runs: int = 0
    converged: int = 0
    violations: int = 0  # converged with an error above tol
    bound_violations: int = 0  # an error above error_bound
    worst: list = dataclasses.field(default_factory=list)  # (error / bound, draw) of the worst
    first_call_s: float = 0.0  # the batch's first solve: compile and run
    steady_s: float = 0.0  # a second solve of the same batch (with ``repeat``)


def run_campaign(
    name: str, layout: str, dtype, draws_: list[Draw], repeat=False, solve_batch=None
) -> Counts:
    """Solves every draw (one vmapped batch) and checks the certificate against the float64
    reference: error <= error_bound always, error <= tol where converged. ``repeat``: solve
    the batch a second time, for the steady time. ``solve_batch``: the batched solve (a
    :func:`batched_solver`); None: the session's ``_batched_solver(name)``."""
    solve_batch = _batched_solver(name) if solve_batch is None else solve_batch
    if name == "relative_value_iteration":  # unichain: full support, no terminal state
        draws_ = [dataclasses.replace(d, with_terminal=False, discount=0.9) for d in draws_]
    elif name == "soft_value_iteration":  # V_tau is finite: discount < 1 or all proper
        draws_ = [d for d in draws_ if d.discount < 1.0 or layout != "grid"]
    mdps = [random_mdp(d, layout, dtype) for d in draws_]
    if name == "relative_value_iteration":
        mdps = [_full_support(mdp) for mdp in mdps]
    tols = jnp.asarray([d.tol for d in draws_], dtype)
    policies = jnp.asarray(np.stack([_policy(d) for d in draws_]))
    batch = jaxmdp.stack(mdps)
    counts = Counts()
    start = time.perf_counter()
    results, bounds, converged = jax.device_get(solve_batch(batch, tols, policies))
    counts.first_call_s = time.perf_counter() - start
    if repeat:
        start = time.perf_counter()
        jax.block_until_ready(solve_batch(batch, tols, policies))
        counts.steady_s = time.perf_counter() - start
    for draw, mdp, result, bound, ok in zip(draws_, mdps, results, bounds, converged, strict=True):
        reference = SOLVERS[name][1](mdp, draw)
        error = float(np.max(np.abs(np.asarray(result, np.float64) - reference)))
        counts.runs += 1
        counts.converged += bool(ok)
        counts.violations += bool(ok) and error > draw.tol
        counts.bound_violations += not error <= float(bound)
        counts.worst.append((error / float(bound) if bound > 0 else np.inf, draw))
    counts.worst = sorted(counts.worst, key=lambda item: -item[0])[:3]
    return counts


def _full_support(mdp: jaxmdp.MDP) -> jaxmdp.MDP:
    """The same layout kind with every transition mixed 1 % towards uniform (unichain)."""
    if isinstance(mdp.transition, jaxmdp.mdp.DenseTransition):
        prob = 0.99 * mdp.transition.prob + 0.01 / mdp.num_states
        return mdp.replace(transition=jaxmdp.mdp.DenseTransition(prob.astype(mdp.reward.dtype)))
    return mdp


def collect_draws(count: int, seed: int = 0) -> list[Draw]:
    """``count`` hypothesis draws (derandomized by ``seed``), distinct seeds."""
    found: list[Draw] = []

    @settings(max_examples=count, database=None, derandomize=True, deadline=None)
    @given(draws)
    def record(draw):
        found.append(dataclasses.replace(draw, seed=(draw.seed + seed) % 2**31))

    record()
    return found


# -- the CI-sized campaign --------------------------------------------------------------------

CI_DRAWS = 12
CI_CASES = [
    ("value_iteration", "dense", np.float32),
    ("value_iteration", "structured", np.float32),
    ("modified_policy_iteration", "grid", np.float32),
    ("policy_iteration_exact", "sparse", np.float32),
    ("policy_iteration_iterative", "dense", np.float32),
    ("policy_evaluation_iterative", "structured", np.float32),
    ("soft_value_iteration", "dense", np.float32),
    ("relative_value_iteration", "dense", np.float32),
    ("value_iteration", "sparse", np.float64),
]


@pytest.mark.parametrize(
    ("name", "layout", "dtype"), CI_CASES, ids=lambda v: getattr(v, "__name__", str(v))
)
def test_campaign_certificates_hold(name, layout, dtype):
    draws_ = collect_draws(CI_DRAWS, seed=hash((name, layout)) % 1000)
    if dtype == np.float64:
        with enable_x64():
            counts = run_campaign(name, layout, dtype, draws_)
    else:
        counts = run_campaign(name, layout, dtype, draws_)
    assert counts.runs > 0
    assert counts.bound_violations == 0, counts.worst
    assert counts.violations == 0, counts.worst


# -- the cases, eagerly ---------------------------------------------------------------


def constant_mdp(reward: float = 1.0, discount: float = 0.9) -> jaxmdp.MDP:
    """V* = reward / (1 - discount) everywhere: uniform transitions (the issue's example)."""
    return jaxmdp.MDP.from_dense(np.full((3, 2, 3), 1 / 3), np.full((3, 2), reward), discount)


def test_policy_iteration_rejects_an_out_of_range_initial_policy():
    # Before: V = [2.5, 0, 2.5] with converged=True (action 7 one-hot to a zero row).
    with pytest.raises(ValueError, match=r"initial_policy\[1\] is 7"):
        jaxmdp.policy_iteration(constant_mdp(), initial_policy=np.array([0, 7, 1]))


def test_policy_iteration_rejects_a_masked_initial_action():
    mdp = constant_mdp().replace(action_mask=jnp.array([[True, True], [True, False], [True, True]]))
    with pytest.raises(ValueError, match=r"initial_policy\[1\] is 1.*action_mask\[1, 1\]"):
        jaxmdp.policy_iteration(mdp, initial_policy=np.array([0, 1, 0]))


def test_policy_iteration_rejects_an_initial_policy_of_the_wrong_shape():
    with pytest.raises(ValueError, match=r"initial_policy has shape \(2,\)"):
        jaxmdp.policy_iteration(constant_mdp(), initial_policy=np.array([0, 1]))


def shortest_path(loop_reward: float) -> jaxmdp.MDP:
    """State 0 loops (action 0, reward ``loop_reward``) or terminates (action 1, reward -5)."""
    prob = np.zeros((2, 2, 2))
    prob[0, 0, 0] = prob[0, 1, 1] = 1.0
    prob[1, :, 1] = 1.0
    reward = np.array([[loop_reward, -5.0], [0.0, 0.0]])
    return jaxmdp.MDP.from_dense(prob, reward, 1.0, terminal=np.array([False, True]))


@pytest.mark.parametrize("loop_reward", [-1.0, 1.0])
def test_policy_iteration_improper_start_is_an_error(loop_reward):
    # Before: V = [-inf, 0] (loop reward -1) or [inf, 0] (+1) with converged=True.
    with pytest.raises(jaxmdp.InvalidMDPError, match="state 0 cannot reach a terminal"):
        jaxmdp.policy_iteration(shortest_path(loop_reward), initial_policy=np.array([0, 0]))


def test_policy_iteration_improper_start_under_jit_is_not_converged():
    solve = jax.jit(lambda mdp, start: jaxmdp.policy_iteration(mdp, initial_policy=start))
    solution = solve(shortest_path(-1.0), jnp.array([0, 0]))
    assert not bool(solution.converged)
    assert float(solution.error_bound) == np.inf


def test_a_discount_above_one_never_converges():
    # Before: NaN values with converged=True (policy iteration, discount 1.5). The eager
    # checks reject such an MDP; a traced discount reaches the solver.
    mdp = constant_mdp()
    solve = jax.jit(lambda discount: jaxmdp.policy_iteration(mdp.replace(discount=discount)))
    solution = solve(jnp.asarray(1.5, jnp.float32))
    assert not bool(solution.converged)
    assert float(solution.error_bound) == np.inf


def test_float32_does_not_claim_an_uncertifiable_tol():
    # Before: policy iteration returned converged=True at tol 1e-7 in float32 while its values
    # were up to 460x tol away; 1 ulp of 10 is 9.5e-7, so no float32 result certifies 1e-7.
    mdp = constant_mdp()
    for name in ("value_iteration", "modified_policy_iteration", "policy_iteration_exact"):
        with pytest.warns(RuntimeWarning, match="float32 rounding cannot certify tol=1e-07"):
            solution = SOLVERS[name][0](mdp, 1e-7, None)
        assert not bool(solution.converged)
        error = np.max(np.abs(np.asarray(solution.values, np.float64) - 10.0))
        assert error <= float(solution.error_bound)


def test_discount_one_value_iteration_is_certified_through_expected_steps(x64):
    # Before: converged meant only ||T V - V|| <= tol, which bounds nothing with discount 1.
    solution = jaxmdp.value_iteration(shortest_path(-1.0))
    assert bool(solution.converged)
    np.testing.assert_allclose(solution.values, [-5.0, 0.0], atol=1e-6)
    assert float(solution.error_bound) <= 1e-6


def test_discount_one_soft_value_iteration_is_certified(x64):
    mdp = shortest_path(-1.0)
    solution = jaxmdp.soft_value_iteration(mdp, temperature=0.5, tol=1e-8)
    error = np.max(np.abs(np.asarray(solution.values) - reference_soft_values(mdp, 0.5)))
    assert bool(solution.converged) and error <= 1e-8


def test_the_default_tol_depends_on_the_dtype(x64):
    """tol=None certifies 1e-6 in float64 and 1e-3 in float32 (solvers.DEFAULT_TOL); V* = 10."""
    mdp64 = constant_mdp()
    solution = jaxmdp.value_iteration(mdp64)
    assert bool(solution.converged) and float(solution.error_bound) <= 1e-6
    mdp32 = jax.tree_util.tree_map(
        lambda leaf: leaf.astype(jnp.float32) if leaf.dtype == jnp.float64 else leaf, mdp64
    )
    solution = jaxmdp.value_iteration(mdp32)
    assert solution.values.dtype == jnp.float32 and bool(solution.converged)
    # 1 ulp of 10 in float32 is 9.5e-7, so no float32 bound reaches 1e-6.
    assert 1e-6 < float(solution.error_bound) <= 1e-3
    assert np.max(np.abs(np.asarray(solution.values, np.float64) - 10.0)) <= 1e-3


def test_an_eager_default_call_that_cannot_certify_warns_once():
    # V* = 1e5: one float32 ulp is 0.0078, above the float32 default tol 1e-3.
    with pytest.warns(RuntimeWarning) as record:
        solution = jaxmdp.value_iteration(constant_mdp(reward=1000.0, discount=0.99))
    assert not bool(solution.converged)
    # Every warning the solver gives (each names it first) counts; a backend's own warnings
    # on a first call do not. A failure lists every warning recorded.
    from_solver = [w for w in record if str(w.message).startswith("value_iteration")]
    assert len(from_solver) == 1, [f"{w.category.__name__}: {w.message}" for w in record]
    message = str(from_solver[0].message)
    assert "tol=0.001 (the float32 default)" in message
    assert "jax_enable_x64" in message and "pass tol=" in message
    suggested = float(message.split("pass tol=")[1].split()[0])
    assert suggested >= float(solution.error_bound)


def test_no_warning_under_jit_or_vmap():
    mdp = constant_mdp(reward=1000.0, discount=0.99)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        solution = jax.jit(jaxmdp.value_iteration)(mdp)
        batch = jax.vmap(lambda m: jaxmdp.policy_iteration(m).converged)(jaxmdp.stack([mdp, mdp]))
    assert not bool(solution.converged) and not np.any(batch)


def test_rounding_terms_count_a_dense_rows_nonzeros():
    mdp = constant_mdp()
    assert int(solvers._terms_per_row(mdp)) == 3
    sparse = jaxmdp.MDP.from_sparse(
        np.zeros((3, 2, 1), int), np.ones((3, 2, 1)), np.ones((3, 2)), 0.9
    )
    assert int(solvers._terms_per_row(sparse)) == 1


def test_soft_solution_carries_its_bound():
    solution = soft.soft_value_iteration(constant_mdp(), temperature=1.0, tol=1e-2)
    # V_tau = (1 + log 2) / (1 - 0.9) everywhere (the soft backup of a constant).
    error = abs(float(solution.values[0]) - (1 + np.log(2)) / 0.1)
    assert bool(solution.converged) and error <= float(solution.error_bound) <= 1e-2


# -- loose tolerances, bad options, everyday problems -----------------------------------------


def test_a_huge_tol_is_certified_without_a_warning():
    # Before: plot.optimal_values' value_iteration warned "cannot certify tol=100000". A loose
    # tol stops after a sweep or two; with discount 1 the greedy policy may then still loop
    # (no bound on its steps), and the solver now sweeps on until one holds.
    from jaxmdp import envs

    grid = envs.registry.make("GridWorld-RN4x3")
    cases = [constant_mdp(), shortest_path(-1.0), grid.to_mdp(grid.default_params)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for mdp in cases:
            reference = reference_values(mdp)
            for tol in (1e5, 1e3):
                for solve in (jaxmdp.value_iteration, jaxmdp.modified_policy_iteration):
                    solution = solve(mdp, tol=tol)
                    error = np.max(np.abs(np.asarray(solution.values, np.float64) - reference))
                    assert bool(solution.converged), (solve.__name__, tol)
                    assert error <= float(solution.error_bound) <= tol


@pytest.mark.parametrize("tol", [float("nan"), -1.0, 0.0, float("inf")])
def test_a_bad_tol_is_rejected(tol):
    # Before: tol=nan ran every sweep, tol=-1 was accepted.
    for solve in (jaxmdp.value_iteration, jaxmdp.policy_iteration):
        with pytest.raises(ValueError, match="tol is"):
            solve(constant_mdp(), tol=tol)


def test_a_discount_above_one_is_rejected_eagerly():
    # Before: mdp.replace(discount=1.5) then policy_iteration gave NaN with converged=True.
    with pytest.raises((ValueError, jaxmdp.InvalidMDPError), match="discount"):
        jaxmdp.policy_iteration(constant_mdp().replace(discount=jnp.asarray(1.5)))


def gymnasium_mdp(name: str, **options) -> jaxmdp.MDP:
    gymnasium = pytest.importorskip("gymnasium")
    from jaxmdp.formats import from_gymnasium

    return from_gymnasium(gymnasium.make(name, **options).unwrapped, 0.99)


@pytest.mark.parametrize(
    ("name", "options"),
    [("FrozenLake-v1", {"map_name": "8x8"}), ("CliffWalking-v1", {})],
    ids=["frozen-lake-8x8-slippery", "cliff-walking"],
)
def test_the_default_call_converges_on_gymnasium_toy_text(name, options):
    # Before: value_iteration(mdp) returned converged=False silently (float32, gamma 0.99).
    mdp = gymnasium_mdp(name, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        solution = jaxmdp.value_iteration(mdp)
    error = np.max(np.abs(np.asarray(solution.values, np.float64) - reference_values(mdp)))
    assert bool(solution.converged) and error <= float(solution.error_bound) <= 1e-3


def test_the_default_call_warns_once_where_float32_cannot_certify():
    # Slippery CliffWalking at gamma 0.99: |V*| up to 111, so one float32 ulp amplified by
    # 1 / (1 - gamma) is already 7.6e-4; the worst-case rounding bound is above 1e-3.
    mdp = gymnasium_mdp("CliffWalking-v1", is_slippery=True)
    with pytest.warns(RuntimeWarning) as record:
        solution = jaxmdp.value_iteration(mdp)
    assert len(record) == 1 and "jax_enable_x64" in str(record[0].message)
    error = np.max(np.abs(np.asarray(solution.values, np.float64) - reference_values(mdp)))
    assert not bool(solution.converged) and error <= float(solution.error_bound)


@pytest.mark.parametrize("name", ["value_iteration", "modified_policy_iteration"])
def test_campaign_certificates_hold_through_the_successor_major_backups(monkeypatch, name):
    """The GPU's sparse backups (the [K, A, S] copy, [K, S] policy chains; forced here onto
    the suite's backend) keep every float32 certificate: the same campaign as above."""
    from jaxmdp import array_layouts

    made = []
    prepare = array_layouts.SparseTransition.solver_backups

    def spy(self, *args):
        made.append(prepare(self, *args))
        return made[-1]

    monkeypatch.setattr(array_layouts.SparseTransition, "solver_backups", spy)
    monkeypatch.setattr(array_layouts, "SUCCESSOR_MAJOR_BACKENDS", {jax.default_backend()})
    fresh_solver_programs(monkeypatch)  # the library's were traced with the generic backups
    draws_ = collect_draws(CI_DRAWS, seed=hash((name, "successor-major")) % 1000)
    counts = run_campaign(name, "sparse", np.float32, draws_, solve_batch=batched_solver(name))
    assert any(isinstance(b, array_layouts.SuccessorMajorBackups) for b in made)
    assert counts.runs > 0 and counts.converged > 0
    assert counts.bound_violations == 0, counts.worst
    assert counts.violations == 0, counts.worst
