"""jaxmdp.exploration: sampled actions follow the stated probabilities."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxmdp import exploration

NUM_DRAWS = 20_000


def _frequencies(sample, num_actions):
    keys = jax.random.split(jax.random.key(0), NUM_DRAWS)
    uniforms = jax.vmap(exploration.sample_uniforms)(keys)
    actions = jax.jit(jax.vmap(sample))(uniforms)
    return np.bincount(np.asarray(actions), minlength=num_actions) / NUM_DRAWS


# 4 standard errors of a frequency near 1/2 over NUM_DRAWS draws.
TOLERANCE = 4 * 0.5 / np.sqrt(NUM_DRAWS)


def test_epsilon_greedy_matches_its_probabilities_with_ties_shared():
    q = jnp.array([1.0, 3.0, 3.0, -2.0])
    epsilon = jnp.asarray(0.2)
    probs = exploration.epsilon_greedy_probs(q, epsilon)
    np.testing.assert_allclose(probs, [0.05, 0.45, 0.45, 0.05], atol=1e-6)
    freq = _frequencies(lambda u: exploration.epsilon_greedy_action(q, epsilon, u), 4)
    np.testing.assert_allclose(freq, probs, atol=TOLERANCE)


def test_softmax_matches_boltzmann_probabilities():
    q = jnp.array([0.0, 1.0, 2.0])
    temperature = jnp.asarray(0.7)
    probs = exploration.softmax_probs(q, temperature)
    expected = np.exp(np.array([0.0, 1.0, 2.0]) / 0.7)
    np.testing.assert_allclose(probs, expected / expected.sum(), rtol=1e-5)
    freq = _frequencies(lambda u: exploration.softmax_action(q, temperature, u), 3)
    np.testing.assert_allclose(freq, probs, atol=TOLERANCE)


def test_categorical_action_inverts_the_cdf_and_skips_zero_mass():
    probs = jnp.array([0.0, 0.25, 0.0, 0.75])
    freq = _frequencies(lambda u: exploration.categorical_action(probs, u), 4)
    assert freq[0] == 0.0 and freq[2] == 0.0
    np.testing.assert_allclose(freq, probs, atol=TOLERANCE)


def test_greedy_breaks_ties_uniformly():
    q = jnp.array([5.0, 5.0, 1.0])
    freq = _frequencies(lambda u: exploration.greedy_action(q, u), 3)
    np.testing.assert_allclose(freq, [0.5, 0.5, 0.0], atol=TOLERANCE)


def test_values_accept_numbers_and_optax_schedules():
    assert float(exploration.value(0.3, jnp.asarray(10))) == pytest.approx(0.3)
    schedule = optax.linear_schedule(1.0, 0.0, transition_steps=100)
    assert float(exploration.value(schedule, jnp.asarray(25))) == pytest.approx(0.75)
    assert float(exploration.value(lambda n: 1 / (n + 1), jnp.asarray(3.0))) == 0.25


def test_unknown_rule_is_rejected():
    with pytest.raises(ValueError, match="exploration is 'boltzman'"):
        exploration.check_rule("boltzman")


def test_actions_follow_the_documented_rule_on_a_grid_of_uniforms():
    """The module doc's rules, by hand: greedy takes the floor(n u1)-th of the n maximisers;
    epsilon-greedy explores iff u0 < epsilon (then floor(A u1)); a categorical sample is the
    first action whose CDF exceeds u1."""
    q = jnp.array([5.0, 1.0, 5.0, 5.0])  # maximisers 0, 2, 3: n = 3
    grid = (np.arange(12) + 0.5) / 12  # u1 in each twelfth of [0, 1)

    def actions(rule, u0):
        u = jnp.stack([jnp.full(12, u0), jnp.asarray(grid, jnp.float32)], axis=1)
        return np.asarray(jax.vmap(rule)(u))

    greedy = [0] * 4 + [2] * 4 + [3] * 4  # thirds of [0, 1) -> the 1st, 2nd, 3rd maximiser
    np.testing.assert_array_equal(actions(lambda u: exploration.greedy_action(q, u), 0.0), greedy)
    epsilon = jnp.asarray(0.25)
    exploit = actions(lambda u: exploration.epsilon_greedy_action(q, epsilon, u), 0.25)
    np.testing.assert_array_equal(exploit, greedy)  # u0 = epsilon does not explore
    explore = actions(lambda u: exploration.epsilon_greedy_action(q, epsilon, u), 0.2)
    np.testing.assert_array_equal(explore, np.repeat(np.arange(4), 3))  # floor(4 u1)
    probs = jnp.array([0.5, 0.0, 0.25, 0.25])  # CDF 0.5, 0.5, 0.75, 1
    sampled = actions(lambda u: exploration.categorical_action(probs, u), 0.0)
    np.testing.assert_array_equal(sampled, [0] * 6 + [2] * 3 + [3] * 3)


@pytest.mark.parametrize("num_actions", [4, 11])  # the elementwise form (A <= 8) and the scan
def test_greedy_takes_the_documented_maximiser_for_every_tie_pattern(num_actions):
    """greedy_action against the rule by hand (the floor(n u1)-th of the n maximisers, in
    index order) for random tie patterns of A actions, at u1 in each of 24 cells of [0, 1)."""
    rng = np.random.default_rng(num_actions)
    grid = (np.arange(24) + 0.5) / 24
    uniforms = jnp.stack([jnp.zeros(24), jnp.asarray(grid, jnp.float32)], axis=1)
    for _ in range(40):
        q = rng.integers(0, 3, num_actions).astype(np.float32)  # many ties
        best = np.flatnonzero(q >= q.max())
        want = [best[min(int(np.floor(u * best.size)), best.size - 1)] for u in grid]
        row = jnp.asarray(q)
        got = jax.vmap(lambda u, row=row: exploration.greedy_action(row, u))(uniforms)
        np.testing.assert_array_equal(np.asarray(got), want)
