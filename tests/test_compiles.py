"""Every public learner, agent and fitting loop compiles its program once per static
configuration: a second eager call with the same env, shapes, sizes and string options but new
keys, hyperparameters or params compiles nothing (issue 34 item 2).

Compiles are counted with ``jax.monitoring``: XLA reports each backend compile as the event
``/jax/core/compile/backend_compile_duration`` (``jax._src.dispatch.BACKEND_COMPILE_EVENT``).
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmdp
import jaxmdp.envs as envs
from jaxmdp import bayes, checks, inverse, model, pg, solvers, td
from jaxmdp.transitions import Transitions

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


@contextlib.contextmanager
def counting_compiles():
    """Yields a list that holds one entry per XLA compile inside the block: the name of the
    compiled program (its jitted function's)."""
    compiles: list[str] = []

    def listener(event: str, duration: float, **kwargs) -> None:
        if event == COMPILE_EVENT:
            compiles.append(kwargs.get("fun_name", "?"))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield compiles
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def compiled_programs(call) -> list[str]:
    with counting_compiles() as compiles:
        jax.block_until_ready(call())
    return compiles


def compiles_of(call) -> int:
    return len(compiled_programs(call))


GRID = envs.make("GridWorld-SB4x4")
GRID_MDP = GRID.to_mdp(GRID.default_params)
DISCOUNTED = GRID_MDP.replace(discount=0.9)
CHAIN = envs.make("Chain")
POLICY = jnp.zeros(16, jnp.int32)
FEATURES = jnp.broadcast_to(jnp.eye(16)[:, None, :], (16, 4, 16))


def key(i):
    return jax.random.PRNGKey(i)


def transitions(i):
    states = jnp.arange(6) % 3
    return Transitions(
        state=states,
        action=jnp.zeros(6, jnp.int32),
        reward=jnp.arange(6.0) + i,
        next_state=(states + 1) % 3,
        terminated=jnp.array([False, False, True, False, False, True]),
    )


def dirichlet(i):
    return model.DirichletModel.create(5, 2, 0.9, prior=1.0 + i, reward=CHAIN.reward_table())


def chain_beetle():
    """A tiny BEETLE problem on the Chain (tied tying, a few belief points), in float32."""
    tying = bayes.make_tying(**CHAIN.tying_tables("tied"))
    bayes_model = bayes.BayesModel.create(tying, CHAIN.reward_table(), 0.9)
    prior = bayes.prior_counts(tying)
    points = bayes.sample_belief_points(
        key(0), tying, prior, num_rollouts=1, rollout_length=3, points_per_rollout=2
    )
    basis = bayes.make_basis(points.counts[4:], tying.component_mask)
    return bayes_model, prior, points, basis


def fit_make_mdp(logits):
    prob = jax.nn.softmax(logits, axis=-1)
    return jaxmdp.MDP.from_dense(prob, jnp.zeros(prob.shape[:2]), 0.9)


def fit_call(i):
    return inverse.fit_transition_model(
        fit_make_mdp,
        jnp.zeros((3, 1, 3)) + i,
        jnp.array([0, 1, 2]),
        jnp.array([0, 0, 0]),
        jnp.array([1, 2, 0 + i]),
        num_steps=3,
    )


def beetle_agent_call(i):
    bayes_model, prior, points, basis = chain_beetle()
    solution = bayes.beetle_solve(bayes_model, points, basis, num_iterations=2)
    return bayes.beetle_agent(CHAIN, None, key(i), bayes_model, solution, prior, num_steps=5)


def beetle_solve_call(i):
    bayes_model, _, points, basis = chain_beetle()
    return bayes.beetle_solve(
        bayes_model, points.replace(counts=points.counts + i), basis, num_iterations=2
    )


TD_OPTIONS = dict(num_steps=20, log_every=5)

# name -> call(i): i = 0 and 1 are the same static configuration with other values.
CALLS = {
    "q_learning": lambda i: td.q_learning(
        GRID, None, key(i), learning_rate=0.1 + 0.2 * i, epsilon=0.1 + 0.1 * i, **TD_OPTIONS
    ),
    "q_learning on an MDP": lambda i: td.q_learning(
        GRID_MDP.replace(reward=GRID_MDP.reward * (1 + i)),
        None,
        key(i),
        learning_rate=0.5,
        **TD_OPTIONS,
    ),
    "sarsa softmax": lambda i: td.sarsa(
        GRID,
        None,
        key(i),
        learning_rate=0.1,
        temperature=1.0 + i,
        exploration="softmax",
        **TD_OPTIONS,
    ),
    "expected_sarsa": lambda i: td.expected_sarsa(
        GRID, None, key(i), learning_rate=0.1, initial_q=1.0 * i, **TD_OPTIONS
    ),
    "double_q_learning": lambda i: td.double_q_learning(
        GRID, None, key(i), learning_rate=0.1, discount=0.9 - 0.1 * i, **TD_OPTIONS
    ),
    "q_learning with an oracle": lambda i: td.q_learning(
        DISCOUNTED,
        None,
        key(i),
        learning_rate=0.1 + i * 0.1,
        oracle=td.Oracle(mdp=DISCOUNTED, q_values=jnp.full((16, 4), float(i))),
        **TD_OPTIONS,
    ),
    "td0": lambda i: td.td0(GRID, None, key(i), POLICY, learning_rate=0.1 + 0.1 * i, **TD_OPTIONS),
    "td_lambda": lambda i: td.td_lambda(
        GRID, None, key(i), POLICY + i, learning_rate=0.1, lam=0.5 + 0.2 * i, **TD_OPTIONS
    ),
    "synchronous_q_learning": lambda i: td.synchronous_q_learning(
        DISCOUNTED, key(i), num_iterations=4, learning_rate=0.1 + 0.1 * i
    ),
    "td0_from_transitions": lambda i: td.td0_from_transitions(
        jnp.zeros(3) + i, transitions(i), 0.1 + 0.1 * i, 0.9
    ),
    "monte_carlo_evaluation": lambda i: td.monte_carlo_evaluation(transitions(i), 3, 0.9 - 0.1 * i),
    "exploit": lambda i: model.exploit(
        CHAIN, None, key(i), dirichlet(i), num_steps=5, planning_iterations=3
    ),
    "posterior_sampling": lambda i: model.posterior_sampling(
        CHAIN, None, key(i), dirichlet(i), num_steps=5, planning_iterations=3
    ),
    "beetle_solve": beetle_solve_call,
    "beetle_agent": beetle_agent_call,
    "maximum_entropy_irl": lambda i: inverse.maximum_entropy_irl(
        DISCOUNTED, FEATURES, jnp.full(16, 1 / 16 + i), num_steps=2, temperature=1.0 + i
    ),
    "fit_transition_model": fit_call,
    "pg.train": lambda i: pg.train(
        DISCOUNTED,
        pg.TabularSoftmax(),
        jnp.zeros((16, 4)) + i,
        method="natural",
        num_iterations=2,
        damping=1e-3 * (1 + i),
    ),
}


@pytest.mark.parametrize("name", list(CALLS))
def test_a_second_call_with_new_values_compiles_nothing(name):
    call = CALLS[name]
    first = compiles_of(lambda: call(0))
    assert first > 0  # the counter sees compiles (a fresh configuration of this test file)
    assert compiles_of(lambda: call(1)) == 0


def train_sampled_call(env, policy, i):
    return pg.train_sampled(
        env,
        None,
        policy,
        policy.init(),
        key(i),
        method="steepest",
        num_iterations=2,
        num_episodes=2,
        horizon=3,
        learning_rate=0.1 + 0.1 * i,
        discount=0.9,
    )


def test_train_sampled_second_call_compiles_nothing():
    env = envs.make("LotkaVolterra")
    space = env.observation_space(env.default_params), env.action_space(env.default_params)
    policy = pg.LinearGaussian(space[0].shape[0], space[1].shape[0], std=0.5)
    assert compiles_of(lambda: train_sampled_call(env, policy, 0)) > 0
    assert compiles_of(lambda: train_sampled_call(env, policy, 1)) == 0


# -- what a solve does not use costs nothing (issue 34 item 2) --------------------------------
def odd_dense_mdp(seed: int = 0, num_states: int = 13, num_actions: int = 5):
    """A dense MDP of a shape no other test solves (a first solve of it compiles)."""
    rng = np.random.default_rng(seed)
    prob = rng.uniform(size=(num_states, num_actions, num_states)).astype(np.float32)
    reward = rng.uniform(size=(num_states, num_actions)).astype(np.float32)
    return jaxmdp.MDP.from_dense(prob / prob.sum(-1, keepdims=True), reward, 0.9)


def test_an_eager_solve_compiles_its_solver_program_alone():
    """Concrete arrays, no transformation: no derivative can reach the result, so the
    implicit-gradient wrapper (its one-hot policy and custom_root program) is not built; a
    solve of new values of the same shape compiles nothing. Arrays numpy cannot read in
    place (on a GPU) are validated by one device program of the rules
    (:func:`jaxmdp.checks.broken_mdp_rule`), compiled once per shape as well."""
    mdp = odd_dense_mdp()
    programs = compiled_programs(lambda: jaxmdp.value_iteration(mdp, tol=1e-4))
    expected = ["jit(_value_iteration)"]
    if not checks.on_host(mdp):
        expected.append("jit(_failed_rules)")
    assert sorted(programs) == sorted(expected)
    other = mdp.replace(reward=mdp.reward + 1.0)
    assert compiles_of(lambda: jaxmdp.value_iteration(other, tol=1e-4)) == 0


def test_gradients_still_reach_a_solve_under_grad():
    """Under grad the wrapper is attached: d sum(V*) / dR equals that of V^pi for the returned
    greedy policy pi (the implicit rule; exact where pi is the unique optimum)."""
    mdp = odd_dense_mdp(seed=1, num_states=4, num_actions=2)
    policy = jaxmdp.value_iteration(mdp, tol=1e-5).policy

    def optimal(reward):
        return jnp.sum(jaxmdp.value_iteration(mdp.replace(reward=reward), tol=1e-5).values)

    def evaluated(reward):
        return jnp.sum(jaxmdp.policy_values(mdp.replace(reward=reward), policy))

    gradient = jax.grad(optimal)(mdp.reward)
    assert float(jnp.max(jnp.abs(gradient))) > 0
    np.testing.assert_allclose(gradient, jax.grad(evaluated)(mdp.reward), rtol=1e-5, atol=1e-6)


def test_an_eager_cpu_solve_traces_no_gpu_kernel(monkeypatch):
    """The small dense MDP kernel (Pallas Triton) is traced for the platform an eager solve
    runs on, so a CPU solve's program has none; under a transformation (which may lower for
    any platform) it is traced for every platform named."""
    mdp = odd_dense_mdp()
    if solvers._platform_of(mdp) != "cpu":
        pytest.skip("the MDP's arrays are not on a CPU")
    monkeypatch.setattr(solvers, "SMALL_KERNEL_PLATFORMS", ("cuda",))
    assert solvers._kernel_platforms(mdp, traced=False) == ()
    assert solvers._kernel_platforms(mdp, traced=True) == ("cuda",)
    monkeypatch.setattr(solvers, "SMALL_KERNEL_PLATFORMS", ("cpu", "cuda"))  # the kernel tests'
    assert solvers._kernel_platforms(mdp, traced=False) == ("cpu",)


def test_small_cpu_programs_give_the_default_programs_results():
    """SMALL_PROGRAM_OPTIONS change how XLA emits the program, not what it computes: every
    field bitwise equal to the default options' program."""
    if jax.default_backend() != "cpu":
        pytest.skip("the options are for CPU programs")
    rng = np.random.default_rng(4)
    weights = rng.uniform(size=(9, 3, 4)).astype(np.float32)
    sparse = jaxmdp.MDP.from_sparse(
        rng.integers(0, 9, (9, 3, 4)),
        weights / weights.sum(-1, keepdims=True),
        rng.normal(size=(9, 3)).astype(np.float32),
        0.95,
    )
    for mdp in (odd_dense_mdp(seed=2), DISCOUNTED, sparse):
        assert solvers._uses_small_options(mdp)
        arguments = (mdp, 1e-6, 100_000, None, None, 1)
        small = solvers._value_iteration.small(*arguments)
        default = solvers._value_iteration.default(*arguments)
        for ours, theirs in zip(jax.tree.leaves(small), jax.tree.leaves(default), strict=True):
            np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize(
    "solve",
    [
        lambda mdp: jaxmdp.policy_iteration(mdp, method="iterative", tol=1e-5),
        lambda mdp: jaxmdp.modified_policy_iteration(mdp, tol=1e-5),
        lambda mdp: jaxmdp.relative_value_iteration(mdp, tol=1e-5),
        lambda mdp: jaxmdp.policy_evaluation(mdp, jnp.zeros(mdp.num_states, jnp.int32)),
    ],
    ids=["policy_iteration", "modified_policy_iteration", "relative_value_iteration", "evaluation"],
)
def test_small_cpu_options_keep_every_solvers_results(solve, monkeypatch):
    """The other solvers' programs too: the same results with and without the options."""
    mdp = odd_dense_mdp(seed=3)
    if not solvers._uses_small_options(mdp):
        pytest.skip("the options are for CPU programs")
    small = solve(mdp)
    monkeypatch.setattr(solvers, "_small_options_supported", False)  # the default program
    default = solve(mdp)
    for ours, theirs in zip(jax.tree.leaves(small), jax.tree.leaves(default), strict=True):
        np.testing.assert_array_equal(ours, theirs)


def test_reductions_together_equal_their_separate_reductions():
    rng = np.random.default_rng(3)
    values = jnp.asarray(rng.normal(size=(40, 3)).astype(np.float32))
    with_nan = values.at[5, 1].set(jnp.nan)
    for array in (values, with_nan):
        highest, lowest, largest = solvers._reduce_together(
            (jnp.maximum, array), (jnp.minimum, array), (jnp.maximum, jnp.abs(array))
        )
        np.testing.assert_array_equal(highest, jnp.max(array))
        np.testing.assert_array_equal(lowest, jnp.min(array))
        np.testing.assert_array_equal(largest, jnp.max(jnp.abs(array)))
