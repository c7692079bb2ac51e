"""jaxmdp.pomdp_solvers: bounds, point-based solvers with certified gaps, policies and their
simulation, and the exact pruning oracle."""

import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import enable_x64
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_mdps import tiger

from jaxmdp import pomdp_solvers
from jaxmdp.mdp import MDP
from jaxmdp.pomdp import POMDP, rock_sample, stack
from jaxmdp.pomdp_solvers import (
    blind_policy_bound,
    evaluate_policy,
    exact_value_iteration,
    fast_informed_bound,
    pbvi,
    perseus,
    prune,
    qmdp,
    sawtooth,
    upper_bound,
)
from jaxmdp.solvers import value_iteration

SOLVERS = [pbvi, perseus]


def random_pomdp(seed, num_states=2, num_actions=2, num_observations=2, discount=0.8):
    rng = np.random.default_rng(seed)
    transition = rng.dirichlet(np.ones(num_states), (num_states, num_actions))
    reward = rng.normal(size=(num_states, num_actions))
    observation = rng.dirichlet(np.ones(num_observations), (num_actions, num_states))
    mdp = MDP.from_dense(transition, reward, discount)
    return POMDP.create(mdp, observation, initial_belief=rng.dirichlet(np.ones(num_states)))


@pytest.fixture(scope="module")
def tiger_exact():
    return exact_value_iteration(tiger(), tol=1e-4)


@pytest.fixture(scope="module")
def tiger64_exact():
    """The oracle for float64 Tiger: its probabilities are not float32's (0.85 is not
    0.85f), and V* moves by about 4e-6 between the two."""
    with enable_x64():
        return exact_value_iteration(tiger(), tol=1e-6)


def test_tiger_bounds_match_their_closed_forms():
    # By hand, discount 0.95, uniform belief: QMDP knows the state after one step, so opening
    # the right door always earns 10: V_MDP = 10 / 0.05 = 200 and QMDP(b_0) = -1 + 0.95 * 200.
    # Each bound is moved outward by its rounding (in float32 about 1e-5 of it), never in.
    upper = float(qmdp(tiger()).initial)
    assert 189.0 <= upper <= 189.0 * (1 + 1e-4)
    # The fast informed bound sees the observation: one listen reveals the state in its
    # model, V(b_0) = -1 + 0.95 (10 + 0.95 V(b_0)), V(b_0) = 8.5 / (1 - 0.95^2).
    upper = float(fast_informed_bound(tiger()).initial)
    assert 8.5 / 0.0975 <= upper <= 8.5 / 0.0975 * (1 + 1e-4)
    # The best blind policy listens forever: -1 / (1 - 0.95).
    assert -20.0 * (1 + 1e-4) <= float(blind_policy_bound(tiger()).initial) <= -20.0


def test_a_bound_is_converged_only_where_its_rounding_allows_tol(x64):
    # Tiger's QMDP at b_0 is 189 (above). Its sweeps stop where their change vanishes, but
    # in float32 each is moved outward by its rounding (about 1e-4 here, over 1 - gamma):
    # tol 1e-6 is not certified there (it was, with the value 2e-3 off); float64 certifies
    # it, and a float32 tol above the shift's carry is certified and holds.
    with jax.enable_x64(False):
        float32 = tiger()
        assert not bool(qmdp(float32, tol=1e-6).converged)
        loose = qmdp(float32, tol=1e-2)
    assert bool(loose.converged) and abs(float(loose.initial) - 189.0) <= 1e-2
    tight = qmdp(tiger(), tol=1e-6)
    assert bool(tight.converged) and abs(float(tight.initial) - 189.0) <= 1e-6


def test_exact_oracle_on_tiger_is_a_tight_certified_value(tiger_exact):
    assert tiger_exact.error_bound <= 1e-4
    # It lies between the blind and fast informed bounds and has few vectors.
    assert -20.0 < tiger_exact.initial < 8.5 / 0.0975
    assert len(tiger_exact.alpha) < 50


@pytest.mark.parametrize("solver", SOLVERS)
def test_point_based_bounds_bracket_the_exact_tiger_value_within_5e_3(solver, tiger_exact):
    # float32: its rounding alone accounts for about 1e-3 of Tiger's gap (rewards of 100
    # over 1 - gamma = 0.05), so 5e-3 is certified and 1e-3 is not (the float64 test below
    # certifies 1e-4).
    solution = solver(tiger(), tol=5e-3, max_beliefs=64)
    exact_low = tiger_exact.initial
    exact_high = tiger_exact.initial + tiger_exact.error_bound
    assert float(solution.lower) <= exact_high
    assert float(solution.upper) >= exact_low
    assert abs(float(solution.lower) - exact_low) <= 5e-3
    assert abs(float(solution.upper) - exact_low) <= 5e-3
    assert bool(solution.converged)
    assert float(solution.rounding) < 5e-3
    assert int(solution.backups) > 0 and int(solution.expansions) > 0


@pytest.mark.parametrize("solver", SOLVERS)
def test_float32_bounds_carry_their_rounding_and_refuse_a_tol_it_cannot_certify(
    solver, tiger_exact
):
    # Tiger with rewards x 1000 in float32: values near 2e4, where float32's spacing is 2e-3
    # and a sweep's rounding carries over 1 / (1 - gamma) = 20. The bounds still bracket the
    # exact value (1000 times Tiger's: V* is linear in the rewards), with no slack.
    base = tiger()
    pomdp = POMDP.create(
        MDP.from_dense(base.mdp.transition.to_dense(), 1000.0 * base.mdp.reward, 0.95),
        base.observation,
    )
    with pytest.warns(RuntimeWarning, match="float32 rounding cannot certify tol=1 "):
        solution = solver(pomdp, tol=1.0, max_beliefs=64)
    assert float(solution.lower) <= 1000.0 * (tiger_exact.initial + tiger_exact.error_bound)
    assert float(solution.upper) >= 1000.0 * tiger_exact.initial
    # Rounding's allowances at b_0 alone exceed tol, so converged is False however many
    # sweeps run: the solver stops at its first certification, long before max_iterations.
    assert float(solution.rounding) >= 1.0 and not bool(solution.converged)
    assert float(solution.gap) <= 4.0 * float(solution.rounding)
    assert int(solution.iterations) < 1000


def test_gap_driven_trials_close_tiger_s_gap_with_room_for_four_beliefs(tiger64_exact, x64):
    # Trials visit more beliefs than the set holds, so a full set replaces the rows longest
    # off the trials' paths (more rows written than there are rows); the bounds still meet
    # at the exact value, within 1e-4 in float64.
    solution = pbvi(tiger(), tol=1e-4, max_beliefs=4, expansion="gap")
    assert bool(solution.converged) and int(solution.expansions) > 4
    assert float(solution.lower) <= tiger64_exact.initial + tiger64_exact.error_bound
    assert float(solution.upper) >= tiger64_exact.initial
    assert float(solution.gap) <= 1e-3
    # A replaced row holds a belief, as a new one does.
    assert np.all(np.asarray(solution.belief_mask))
    np.testing.assert_allclose(np.asarray(solution.beliefs).sum(1), 1.0, atol=1e-5)
    # Every row's upper value bounds V* at the belief the row holds now (a replaced row's
    # value starts at its new belief, not the old one's); V* is at least the oracle's plans.
    beliefs = np.asarray(solution.beliefs)
    exact = np.max(beliefs @ np.asarray(tiger64_exact.alpha).T, axis=1)
    assert np.all(np.asarray(solution.upper_values) >= exact)


@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_point_based_bounds_bracket_the_exact_value_of_random_pomdps(seed):
    # Tiger's sizes (2 states, 3 actions, 2 observations) and the Tiger tests' capacities and
    # sweep limit: the gap-driven solves run the programs those tests compile.
    pomdp = random_pomdp(seed, num_actions=3)
    exact = exact_value_iteration(pomdp, tol=1e-5)
    runs = [(solver, "gap", 64) for solver in SOLVERS] + [(pbvi, "spread", 64)]
    # Room for 4 beliefs: the trials replace rows, and every bound stays a bound.
    for solver, expansion, capacity in [*runs, (pbvi, "gap", 4)]:
        solution = solver(pomdp, tol=1e-3, max_beliefs=capacity, expansion=expansion)
        assert float(solution.lower) <= exact.initial + exact.error_bound
        assert float(solution.upper) >= exact.initial
    # FSVI's trials take the MDP's actions, so the beliefs only other actions reach stay out
    # of the set and the gap can stay open (a warning): still two bounds.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        solution = pbvi(pomdp, tol=1e-3, max_beliefs=64, max_iterations=60, expansion="mdp")
    assert int(solution.expansions) > 0  # the trials' beliefs joined the set
    assert float(solution.lower) <= exact.initial + exact.error_bound
    assert float(solution.upper) >= exact.initial
    assert float(qmdp(pomdp).initial) >= exact.initial
    assert float(fast_informed_bound(pomdp).initial) >= exact.initial
    assert float(fast_informed_bound(pomdp).initial) <= float(qmdp(pomdp).initial) + 1e-4
    assert float(blind_policy_bound(pomdp).initial) <= exact.initial + exact.error_bound


def test_fsvi_trials_follow_the_mdp_s_best_action_from_a_hidden_state_to_the_terminal():
    # A chain 0 -> 1 -> 2 -> 3 (terminal) under action 0, staying put under action 1, the
    # reward on reaching 3; the observation is the state, so each belief is the hidden
    # state's corner. From b_0 uniform on {0, 1, 2}, a trial steps right to 3 and stops.
    num_states = 4
    transition = np.zeros((num_states, 2, num_states))
    for state in range(num_states):
        transition[state, 0, min(state + 1, 3)] = 1.0
        transition[state, 1, state] = 1.0
    reward = np.zeros((num_states, 2))
    reward[2, 0] = 1.0
    terminal = np.arange(num_states) == 3
    mdp = MDP.from_dense(transition, reward, 0.9, terminal=terminal)
    observation = np.broadcast_to(np.eye(num_states), (2, num_states, num_states))
    pomdp = POMDP.create(mdp, observation, initial_belief=[1 / 3, 1 / 3, 1 / 3, 0.0])
    chains = pomdp_solvers._chains(pomdp)
    q_values = qmdp(pomdp).alpha
    path, visited = pomdp_solvers._simulate(
        pomdp, chains, q_values, pomdp.initial_belief, jax.random.PRNGKey(3), 8, 6, 1e-6
    )
    path, visited = np.asarray(path), np.asarray(visited)
    starts = set()
    for trial in range(8):
        steps = int(visited[:, trial].sum())
        assert not visited[steps:, trial].any()  # a trial stops once, for good
        reached = np.argmax(path[:steps, trial], axis=1)
        np.testing.assert_allclose(path[:steps, trial], np.eye(num_states)[reached])
        assert reached[-1] == 3 and np.all(np.diff(reached) == 1)
        starts.add(int(reached[0]) - 1)
    assert starts == {0, 1, 2}  # each trial's hidden state drawn from b_0


@jax.jit
def bounds_at_the_corners(solution) -> tuple[jax.Array, jax.Array]:
    """([S], [S]) the certified lower bound (the policy's value) and the upper bound of a
    point-based ``solution`` at each corner of the belief simplex (the state known)."""
    corners = jnp.eye(solution.beliefs.shape[-1], dtype=solution.beliefs.dtype)
    lower = jax.vmap(solution.policy.values)(corners)
    upper = jax.vmap(functools.partial(upper_bound, solution))(corners)
    return lower, upper


def test_an_identity_observation_model_gives_the_mdp_s_values_through_every_solver():
    rng = np.random.default_rng(3)
    num_states, num_actions = 2, 3
    mdp = MDP.from_dense(
        rng.dirichlet(np.ones(num_states), (num_states, num_actions)),
        rng.normal(size=(num_states, num_actions)),
        0.9,
    )
    observation = np.broadcast_to(np.eye(num_states), (num_actions, num_states, num_states))
    pomdp = POMDP.create(mdp, observation)
    optimal = np.asarray(value_iteration(mdp, tol=1e-7).values)
    tolerance = 2e-4
    for bound in (qmdp, fast_informed_bound):
        np.testing.assert_allclose(np.max(bound(pomdp).alpha, axis=0), optimal, atol=tolerance)
    for solver in SOLVERS:
        # Tiger's sizes and the Tiger tests' capacity: the programs those tests compile.
        solution = solver(pomdp, tol=1e-5, max_beliefs=64)
        lower, upper = bounds_at_the_corners(solution)
        np.testing.assert_allclose(lower, optimal, atol=tolerance, err_msg=solver.__name__)
        np.testing.assert_allclose(upper, optimal, atol=tolerance, err_msg=solver.__name__)
    exact = exact_value_iteration(pomdp, tol=1e-6)
    np.testing.assert_allclose(np.max(exact.alpha, axis=0), optimal, atol=tolerance)


def test_simulated_value_of_the_tiger_policy_lies_within_its_bounds():
    solution = pbvi(tiger(), tol=1e-3, max_beliefs=64)
    evaluation = evaluate_policy(
        tiger(), solution.policy, jax.random.PRNGKey(0), num_episodes=20_000
    )
    # The policy's value is within [lower, lower + error_bound] and at most V* <= upper.
    margin = 3 * float(evaluation.standard_error) + float(evaluation.truncation)
    assert float(evaluation.mean) >= float(solution.lower) - margin
    assert float(evaluation.mean) <= float(solution.lower + solution.policy.error_bound) + margin
    assert float(evaluation.low) <= float(solution.upper)
    assert float(evaluation.standard_error) > 0 and int(evaluation.episodes) == 20_000
    # Always listening (the blind policy of action 0) earns exactly -20 in every episode.
    listen = blind_policy_bound(tiger()).policy.replace(mask=jnp.array([True, False, False]))
    blind = evaluate_policy(tiger(), listen, jax.random.PRNGKey(1), num_episodes=100)
    np.testing.assert_allclose(blind.mean, -20.0, atol=float(blind.truncation) + 1e-3)


def controller_values_by_linear_solve(pomdp: POMDP, controller) -> np.ndarray:
    """[N, S] float64 the exact values of a finite-state controller, independently of the
    solver: one dense solve of (I - gamma M) v = r over (node, state) pairs, M[(n, s), (m, t)]
    = P(t | s, a_n) sum_o O(o | t, a_n) [succ(n, o) = m], terminal states worth 0."""
    prob = np.asarray(pomdp.mdp.transition.to_dense(), np.float64)  # [S, A, S']
    reward = np.asarray(pomdp.mdp.reward, np.float64)
    observation = np.asarray(pomdp.observation, np.float64)
    live = ~np.asarray(pomdp.mdp.terminal)
    action, successor = np.asarray(controller.action), np.asarray(controller.successor)
    num_nodes, num_states = len(action), prob.shape[0]
    chain = np.zeros((num_nodes, num_states, num_nodes, num_states))
    rewards = np.zeros((num_nodes, num_states))
    for node in np.flatnonzero(np.asarray(controller.mask)):
        a = action[node]
        rewards[node] = np.where(live, reward[:, a], 0.0)
        for o in range(observation.shape[2]):
            moved = prob[:, a] * (observation[a, :, o] * live)[None]  # [S, S']
            chain[node, :, successor[node, o]] += moved * live[:, None]
    size = num_nodes * num_states
    matrix = np.eye(size) - float(pomdp.mdp.discount) * chain.reshape(size, size)
    return np.linalg.solve(matrix, rewards.reshape(size)).reshape(num_nodes, num_states)


# Random POMDPs (random_pomdp(seed, 3, 3, 2, discount=0.9), 8 beliefs, 6 sweeps) where the
# greedy policy on the last sweep's vectors earns far less than max_k b_0 . alpha[k], the
# value the solvers reported as ``lower`` before it was the controller's: found by
# simulating seeds 0 .. 59 (seed 32: 8.07 reported, about 1.0 simulated; seed 36: 9.00
# reported, 3.11 simulated, the value of repeating action 2), with PBVI's expansion.
GREEDY_FALLS_SHORT = [32, 36]
# Both seeds' evaluations run this many steps, past their default horizons (98 and 89 steps,
# where the truncation falls below 1e-3), so the four evaluations compile two programs.
GREEDY_FALLS_SHORT_HORIZON = 100


@pytest.mark.parametrize("seed", GREEDY_FALLS_SHORT)
@pytest.mark.parametrize("solver", SOLVERS)
def test_lower_is_earned_by_the_returned_policy_where_greedy_on_the_vectors_is_not(solver, seed):
    pomdp = random_pomdp(seed, 3, 3, 2, discount=0.9)
    solution = solver(pomdp, tol=1e-3, max_beliefs=8, max_iterations=6, expansion="spread")
    vectors_value = float(solution.vectors.values(pomdp.initial_belief))
    simulate = functools.partial(
        evaluate_policy, num_episodes=4000, horizon=GREEDY_FALLS_SHORT_HORIZON
    )
    greedy = simulate(pomdp, solution.vectors, jax.random.PRNGKey(0))
    # The regression case is real: greedy on the vectors falls short of their value.
    assert float(greedy.high) < vectors_value
    evaluation = simulate(pomdp, solution.policy, jax.random.PRNGKey(0))
    margin = 3 * float(evaluation.standard_error) + float(evaluation.truncation)
    assert float(evaluation.mean) >= float(solution.lower) - margin
    assert float(solution.lower) <= float(solution.upper)


def successors_are_in_use(controller) -> bool:
    """Whether every successor of every node of ``controller`` is a node in use (numpy: a
    successor out of range raises)."""
    return bool(np.all(np.asarray(controller.mask)[np.asarray(controller.successor)]))


@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_lower_is_the_exact_value_of_the_controller_at_b0(seed):
    pomdp = random_pomdp(seed, 3, 3, 2, discount=0.9)
    # Both expansions (Perseus's run shares its program with the regression test above).
    for solver, expansion in [(pbvi, "gap"), (perseus, "spread")]:
        solution = solver(pomdp, tol=1e-3, max_beliefs=8, max_iterations=6, expansion=expansion)
        controller = solution.policy
        assert successors_are_in_use(controller)
        exact = controller_values_by_linear_solve(pomdp, controller)
        start = int(controller.start(pomdp.initial_belief))
        value = float(exact[start] @ np.asarray(pomdp.initial_belief, np.float64))
        width = float(controller.error_bound)
        # The bracket carries its own rounding: no slack.
        assert float(solution.lower) <= value
        assert value <= float(solution.lower) + width
        # Every node's values are bracketed the same way.
        used = np.asarray(controller.mask)
        node_values = np.asarray(controller.node_values, np.float64)[used]
        assert np.all(node_values <= exact[used])
        assert np.all(exact[used] <= node_values + width)
        # The controller holds a node repeating each action (the blind policies), so it is
        # worth at least the best of them (but for the rounding of b_0's products).
        blind = float(blind_policy_bound(pomdp).initial)
        assert float(solution.lower) >= blind - width - 1e-5


def old_construction_value(pomdp: POMDP, solution, blind) -> float:
    """The value at b_0 of the controller the solvers certified before they kept the vectors'
    plans, rebuilt here in float64: a node per vector (its action; on o, the node best at the
    successor of the belief it was backed up at, scored by the vectors) and one repeating
    each action (``blind``'s vectors); then the same with the successors chosen again by that
    controller's exact values; the better of the two at b_0, each solved exactly."""
    prob = np.asarray(pomdp.mdp.transition.to_dense(), np.float64)  # [S, A, S']
    observation = np.asarray(pomdp.observation, np.float64)  # [A, S', O]
    live = ~np.asarray(pomdp.mdp.terminal)
    initial = np.asarray(pomdp.initial_belief, np.float64)
    used = np.flatnonzero(np.asarray(solution.mask))
    num_vectors, num_actions = len(used), pomdp.num_actions
    actions = np.concatenate([np.asarray(solution.action)[used], np.arange(num_actions)])
    beliefs = np.asarray(solution.beliefs, np.float64)[np.asarray(solution.points)[used]]
    repeat = np.repeat(num_vectors + np.arange(num_actions)[:, None], observation.shape[2], 1)

    def successors(scores):  # [N, S] -> [N, O]
        chosen = []
        for belief, a in zip(beliefs, actions[:num_vectors], strict=True):
            predicted = (belief * live) @ prob[:, a]  # [S']
            joints = predicted[None] * observation[a].T  # [O, S']
            seen = joints.sum(1, keepdims=True) > 0
            chosen.append(np.argmax(np.where(seen, joints, predicted[None]) @ scores.T, axis=1))
        return np.concatenate([np.array(chosen), repeat])

    mask = np.ones(len(actions), bool)
    start = np.concatenate([np.asarray(solution.alpha, np.float64)[used], blind])
    first = controller_values_by_linear_solve(
        pomdp, FiniteStateControllerLike(actions, successors(start), mask)
    )
    improved = controller_values_by_linear_solve(
        pomdp, FiniteStateControllerLike(actions, successors(first), mask)
    )
    return max(float(np.max(first @ initial)), float(np.max(improved @ initial)))


@dataclasses.dataclass
class FiniteStateControllerLike:
    action: np.ndarray
    successor: np.ndarray
    mask: np.ndarray


# RockSample(3, 2) with the rocks drawn from seed 0, 32 beliefs, PBVI's expansion every
# sweep: after 20 (PBVI) or 30 (Perseus) sweeps the old construction certified 9.03 (the
# value of walking to the exit) against the vectors' 14.74 (PBVI) and 14.36 (Perseus), found
# by comparing it at 10, 15, 20 and 30 sweeps.
SMALL_ROCK_SAMPLE = {"tol": 1e-3, "max_beliefs": 32, "sweeps_per_expansion": 1}


@pytest.fixture(scope="module")
def small_rock_sample():
    """(RockSample(3, 2) of seed 0, solve): ``solve(solver, sweeps, expansion)`` solves it in
    the setting above, each setting once for the module (two tests read PBVI's 20 sweeps)."""
    pomdp = rock_sample(3, 2, layout="random", seed=0)
    solutions = {}

    def solve(solver, sweeps, expansion):
        setting = (solver.__name__, sweeps, expansion)
        if setting not in solutions:
            solutions[setting] = solver(
                pomdp, **SMALL_ROCK_SAMPLE, max_iterations=sweeps, expansion=expansion
            )
        return solutions[setting]

    return pomdp, solve


@pytest.mark.parametrize(("solver", "sweeps"), [(pbvi, 20), (perseus, 30)])
def test_the_controller_realises_the_vectors_value_where_the_old_construction_did_not(
    solver, sweeps, small_rock_sample
):
    pomdp, solve = small_rock_sample
    tol = SMALL_ROCK_SAMPLE["tol"]
    solution = solve(solver, sweeps, "spread")
    vectors_value = float(solution.vectors.values(pomdp.initial_belief))
    blind = np.asarray(blind_policy_bound(pomdp, tol=tol).alpha, np.float64)
    old = old_construction_value(pomdp, solution, blind)
    # The old gap is real: its controller is worth far less than the vectors claim.
    assert vectors_value - old > 1.0
    slack = 1e-4  # float32 rounding of values near 15
    # The old construction is one of the controllers compared; each certified value is
    # within its evaluation's bracket (tol / 4) below the controller's exact value.
    assert float(solution.lower) >= old - tol / 4 - slack
    # The vectors' plans are kept whole, so the controller is worth the vectors' value but
    # for its evaluation's bracket (tol / 4) and rounding.
    assert float(solution.lower) >= vectors_value - tol
    assert float(solution.lower) <= float(solution.upper)
    assert successors_are_in_use(solution.policy)
    evaluation = evaluate_policy(pomdp, solution.policy, jax.random.PRNGKey(0), num_episodes=2000)
    margin = 3 * float(evaluation.standard_error) + float(evaluation.truncation)
    assert float(evaluation.mean) >= float(solution.lower) - margin


def test_gap_driven_trials_tighten_the_upper_bound_where_pbvi_s_expansion_left_it_loose(
    small_rock_sample,
):
    # The setting above, 20 sweeps: PBVI's expansion spreads the 32 beliefs for the lower
    # bound and the upper bound stays near the fast informed bound's 15.70 (gap 0.96); the
    # trials put them where the bounds are apart (gap 0.55, upper 15.29, same lower).
    _, solve = small_rock_sample
    spread, gap = (solve(pbvi, 20, expansion) for expansion in ("spread", "gap"))
    assert float(gap.gap) < 0.75 * float(spread.gap)
    assert float(gap.upper) < float(spread.upper) - 0.2
    # Both are bounds on the same V*(b_0).
    assert max(float(spread.lower), float(gap.lower)) <= min(float(spread.upper), float(gap.upper))


@pytest.mark.parametrize("upper_every", [0, 3])
def test_the_bounds_hold_whatever_the_upper_sweeps_period(upper_every, tiger_exact):
    solution = pbvi(tiger(), tol=1e-4, max_beliefs=64, upper_every=upper_every)
    assert float(solution.lower) <= tiger_exact.initial + tiger_exact.error_bound
    assert float(solution.upper) >= tiger_exact.initial


def test_progress_reports_the_sweeps_and_closes_where_the_solve_stopped(monkeypatch):
    # The sweeps are counted across the solver's nested loops (sweeps, then certification):
    # a report every 10, then one at the sweep it stopped at; the same solve as without.
    from jaxmdp import progress

    class Counter:
        def __init__(self):
            self.calls = []

        def update(self, done, total):
            self.calls.append((done, total))

    counter = Counter()
    monkeypatch.setattr(progress, "TqdmReporter", lambda **kwargs: counter)
    options = dict(tol=1e-2, max_beliefs=16, max_iterations=500)
    reported = pbvi(tiger(), progress_every=10, **options)
    sweeps = int(reported.iterations)
    assert 10 < sweeps < 500
    expected = [(done, 500) for done in range(10, sweeps + 1, 10)] + [(sweeps, sweeps)]
    assert counter.calls == expected
    plain = pbvi(tiger(), **options)
    assert int(plain.iterations) == sweeps
    np.testing.assert_allclose(
        [float(reported.lower), float(reported.upper)],
        [float(plain.lower), float(plain.upper)],
        rtol=1e-6,
    )
    with pytest.raises(ValueError, match="progress_every is 0"):
        pbvi(tiger(), progress_every=0)


def test_a_time_limit_stops_the_sweeps_and_the_bounds_still_hold(tiger_exact):
    # A limit of 1 us: the sweeps stop once the host clock (milliseconds) has moved, and the
    # solver certifies what it has; a limit never reached gives the solve without one.
    options = dict(tol=5e-3, max_beliefs=64)
    with pytest.warns(RuntimeWarning, match=r"pbvi reached time_limit=1e-06 s after \d+ sweeps"):
        short = pbvi(tiger(), time_limit=1e-6, **options)
    plain = pbvi(tiger(), **options)
    assert int(short.iterations) < min(20, int(plain.iterations)) and not bool(short.converged)
    assert float(short.lower) <= tiger_exact.initial + tiger_exact.error_bound
    assert float(short.upper) >= tiger_exact.initial
    never = pbvi(tiger(), time_limit=1e6, **options)
    assert int(never.iterations) == int(plain.iterations) and bool(never.converged)
    np.testing.assert_allclose(
        [float(never.lower), float(never.upper)],
        [float(plain.lower), float(plain.upper)],
        rtol=1e-6,
    )


def test_a_controller_s_evaluation_stops_when_its_bracket_stops_narrowing():
    # A three-node controller of Tiger (listen; on each observation open a door, then
    # listen again) with rewards x 1000, evaluated towards a width no sweep reaches (-1): in
    # exact arithmetic the bracket narrows by gamma every sweep, so once float32 rounding
    # holds it still the evaluation stops (STALLED_SWEEPS sweeps later), not after
    # max_iterations, and the bracket still holds the exact values (numpy, float64).
    base = tiger()
    pomdp = POMDP.create(
        MDP.from_dense(base.mdp.transition.to_dense(), 1000.0 * base.mdp.reward, 0.95),
        base.observation,
    )
    action = jnp.array([0, 2, 1], jnp.int32)  # listen, open-right, open-left
    successor = jnp.array([[1, 2], [0, 0], [0, 0]], jnp.int32)
    start = jnp.zeros((3, 2), jnp.float32)
    lower, width, rounding, iterations = pomdp_solvers._evaluate_nodes(
        pomdp,
        pomdp_solvers._chains(pomdp),
        start,
        action,
        successor,
        jnp.ones(3, bool),
        -1.0,
        10_000,
    )
    assert pomdp_solvers.STALLED_SWEEPS <= int(iterations) < 10_000
    # The exact values: v = r + gamma M v over (node, state) pairs.
    transition = np.asarray(base.mdp.transition.to_dense(), np.float64)  # [S, A, S']
    observation = np.asarray(base.observation, np.float64)  # [A, S', O]
    reward = 1000.0 * np.asarray(base.mdp.reward, np.float64)
    matrix, rewards = np.zeros((6, 6)), np.zeros(6)
    for node, node_action in enumerate(np.asarray(action)):
        for state in range(2):
            rewards[2 * node + state] = reward[state, node_action]
            for after in range(2):
                for seen, next_node in enumerate(np.asarray(successor)[node]):
                    weight = transition[state, node_action, after]
                    weight *= observation[node_action, after, seen]
                    matrix[2 * node + state, 2 * next_node + after] += weight
    exact = np.linalg.solve(np.eye(6) - 0.95 * matrix, rewards).reshape(3, 2)
    # The bracket carries its float32 rounding (without it the lower end was 0.067 above
    # the exact value at node 0), and stays within 1e-4 of the values relatively.
    assert np.all(np.asarray(lower) <= exact)
    assert np.all(np.asarray(lower) + float(width) >= exact)
    assert float(width) <= 1e-4 * np.abs(exact).max()
    assert np.all(np.asarray(rounding) > 0)


def test_without_upper_sweeps_or_trials_the_upper_bound_stays_at_the_corners():
    # PBVI's expansion runs no trials, so with upper_every=0 (and no corner backups) nothing
    # backs the upper bound up: it stays the corners' interpolation b_0 . c. The set-wide
    # sweep (upper_every=1) tightens it.
    options = dict(tol=1e-4, max_beliefs=16, max_iterations=20, expansion="spread")
    never = pbvi(tiger(), upper_every=0, corner_every=0, **options)
    corners = float(jnp.dot(tiger().initial_belief, never.corner_values))
    assert corners <= float(never.upper) <= corners * (1 + 1e-5)  # raised by its rounding
    every = pbvi(tiger(), upper_every=1, corner_every=0, **options)
    assert float(every.upper) < corners - 1.0


def test_every_belief_of_the_set_is_a_distribution(small_rock_sample):
    # Seed 36 once grew a zero row: the expansion took a candidate for a slot filled during
    # the same expansion, the successor of an empty (all-zero) belief. Any expansion into a
    # set with empty slots can do that (the old code did in the first, at sweep 5), so seed
    # 36 runs the regression tests' 6 sweeps (their programs); RockSample's sets above fill
    # their 32 rows by an expansion a sweep.
    pomdp = random_pomdp(36, 3, 3, 2, discount=0.9)
    _, solve_rock_sample = small_rock_sample
    solutions = [
        solver(pomdp, tol=1e-3, max_beliefs=8, max_iterations=6, expansion="spread")
        for solver in SOLVERS
    ]
    solutions += [solve_rock_sample(pbvi, 20, "spread"), solve_rock_sample(perseus, 30, "spread")]
    for solution in solutions:
        used = np.asarray(solution.belief_mask)
        assert used.sum() > 1
        np.testing.assert_allclose(np.asarray(solution.beliefs)[used].sum(1), 1.0, atol=1e-5)


def test_solvers_vmap_over_discounts_and_stacked_pomdps():
    pomdps = stack([tiger(0.9), tiger(0.95)])
    batched = jax.vmap(lambda p: fast_informed_bound(p).initial)(pomdps)
    np.testing.assert_allclose(batched[0], fast_informed_bound(tiger(0.9)).initial, rtol=1e-5)
    np.testing.assert_allclose(batched[1], fast_informed_bound(tiger(0.95)).initial, rtol=1e-5)
    # The capacity of the Tiger tests: the single solve runs the program they compile.
    solutions = jax.vmap(lambda p: pbvi(p, tol=1e-2, max_beliefs=64))(pomdps)
    single = pbvi(tiger(0.9), tol=1e-2, max_beliefs=64)
    np.testing.assert_allclose(solutions.lower[0], single.lower, rtol=1e-4)
    np.testing.assert_allclose(solutions.upper[0], single.upper, rtol=1e-4)
    assert np.all(np.asarray(solutions.lower) <= np.asarray(solutions.upper))


def test_sawtooth_interpolates_between_the_corners_and_the_points():
    corners = jnp.array([10.0, 10.0])
    points = jnp.array([[0.5, 0.5], [0.0, 0.0]])
    values = jnp.array([4.0, 0.0])
    mask = jnp.array([True, False])
    # At the point itself the bound is its value; halfway to a corner (b = (0.75, 0.25)):
    # phi = min(0.75 / 0.5, 0.25 / 0.5) = 0.5, U = 10 + 0.5 (4 - 10) = 7.
    bound = jax.jit(sawtooth)  # one program for the three beliefs
    # Each is raised by its rounding: at most (nonzero weights + support + 8) u (|w|_1
    # (2 max |c| + max |v|) + |U|), under 1e-4 here in float32.
    for belief, value in (([0.5, 0.5], 4), ([0.75, 0.25], 7), ([1.0, 0.0], 10)):
        computed = float(bound(jnp.array(belief), points, values, mask, corners))
        assert value <= computed <= value + 1e-4


def test_prune_keeps_exactly_the_vectors_that_are_best_somewhere():
    rng = np.random.default_rng(0)
    for num_states in (2, 3):
        vectors = rng.normal(size=(25, num_states))
        kept = set(prune(vectors).tolist())
        beliefs = rng.dirichlet(np.ones(num_states), 20_000)
        best_somewhere = set(np.argmax(beliefs @ vectors.T, axis=1).tolist())
        assert best_somewhere <= kept
        # A vector below another everywhere is never kept.
        dominated = np.vstack([vectors, vectors[0] - 1.0])
        assert len(vectors) not in set(prune(dominated).tolist())


def test_the_two_state_cross_sum_holds_the_envelope_of_every_sum():
    # exact_value_iteration crosses two-state sets through their envelopes' pieces: the
    # envelope of those sums is the envelope of all K L sums, with duplicate and parallel
    # lines among them.
    rng = np.random.default_rng(1)
    for _ in range(200):
        first, second = (rng.normal(size=(rng.integers(1, 40), 2)) for _ in range(2))
        second = np.concatenate([second, second[: len(second) // 2], second[:1] + 0.3])
        every = (first[:, None] + second[None]).reshape(-1, 2)
        some = pomdp_solvers._cross_sum(first, second)
        np.testing.assert_array_equal(some[prune(some)], every[prune(every)])


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: tiger(1.0), r"discount is 1 \(flat index 0\), expected 0 <= discount < 1"),
        (
            lambda: tiger().replace(
                mdp=tiger().mdp.replace(action_mask=jnp.ones((2, 3), bool).at[1, 2].set(False))
            ),
            r"action_mask\[1, 2\] is False",
        ),
    ],
)
def test_bad_inputs_name_the_argument_and_the_rule(make, message):
    for solver in (qmdp, fast_informed_bound, blind_policy_bound, pbvi, perseus):
        with pytest.raises(ValueError, match=message):
            solver(make())
    with pytest.raises(ValueError, match="tol is 0, expected > 0"):
        pbvi(tiger(), tol=0.0)
    with pytest.raises(ValueError, match="max_beliefs is 0"):
        perseus(tiger(), max_beliefs=0)
    with pytest.raises(ValueError, match="sweeps_per_expansion is 2.5, expected a positive"):
        pbvi(tiger(), sweeps_per_expansion=2.5)  # not truncated to 2
    with pytest.raises(ValueError, match="plan_memory is 1, expected an integer >= 2"):
        perseus(tiger(), plan_memory=1)
    with pytest.raises(
        ValueError, match=r"expansion is 'hsvi', expected one of \('gap', 'mdp', 'spread'\)"
    ):
        pbvi(tiger(), expansion="hsvi")
    with pytest.raises(ValueError, match="target_fraction is 1, expected 0 < it < 1"):
        perseus(tiger(), target_fraction=1.0)
    with pytest.raises(ValueError, match="descents is 0, expected a positive"):
        pbvi(tiger(), descents=0)
    for period in (-1, 2.5, True):
        with pytest.raises(ValueError, match=r"upper_every is .*, expected 0 \(never\) or a"):
            pbvi(tiger(), upper_every=period)
    with pytest.raises(ValueError, match=r"corner_every is -1, expected 0 \(never\) or a"):
        perseus(tiger(), corner_every=-1)
    for limit in (0, -1.0, float("nan"), True, "5"):
        with pytest.raises(ValueError, match="time_limit is .*, expected a positive number"):
            pbvi(tiger(), time_limit=limit)


def lowered_solve(solver, pomdp: POMDP, **options):
    """(lowered, arguments): the program that ``solver(pomdp, **options)`` runs, lowered, and
    the arguments it is called with. Compiling it reuses the executable of an earlier solve
    with the same shapes and static options."""
    recorded = {}
    point_based = pomdp_solvers._point_based

    def lower_instead(*arguments, **static):
        recorded["arguments"] = arguments
        return point_based.lower(*arguments, **static)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(pomdp_solvers, "_point_based", lower_instead)
        patch.setattr(pomdp_solvers, "_warn_if_uncertified", lambda *arguments: None)
        lowered = solver(pomdp, **options)
    return lowered, recorded["arguments"]


def test_the_sawtooth_backups_are_batched_to_the_entry_budget(monkeypatch):
    """The upper backups' [A O, K, S] intermediates follow BATCH_ENTRIES, not the lower
    backups' chunk: with a budget of one belief's entries the compiled solve returns the same
    bounds (to float rounding: a batch sums in its own order) and, on the CPU, holds less
    scratch. XLA's GPU fusions reduce the sawtooth's minimum without materialising [A O, K, S]
    (an H100 and an H200 gave the same scratch within 512 bytes at either budget), so there
    the budget bounds nothing the memory analysis sees. Both solves take the same chunk, so
    only the budget can shrink the scratch. The first is the Tiger tests' program; the second
    has a sweep limit neither reaches, so it is traced anew (under the patched budget). tol
    0.5 stops both while the gap is still wide."""
    pomdp, capacity = tiger(), 64

    def scratch_and_solution(max_iterations):
        lowered, arguments = lowered_solve(
            pbvi, pomdp, max_beliefs=capacity, tol=0.5, max_iterations=max_iterations
        )
        compiled = lowered.compile()
        return compiled.memory_analysis().temp_size_in_bytes, compiled(*arguments)

    default_bytes, default = scratch_and_solution(1000)  # the solvers' default
    successors = pomdp.num_actions * pomdp.num_observations
    monkeypatch.setattr(pomdp_solvers, "BATCH_ENTRIES", successors * capacity * pomdp.num_states)
    small_bytes, small = scratch_and_solution(1001)
    assert default.iterations < 1000  # stopped by tol: the sweep limits change nothing
    if jax.default_backend() == "cpu":
        assert small_bytes < default_bytes
    for field in ("lower", "upper"):
        np.testing.assert_allclose(getattr(small, field), getattr(default, field), rtol=1e-5)
    assert float(default.upper) - float(default.lower) > 1e-3  # the bounds are not trivial
