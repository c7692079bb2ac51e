"""The temporal-difference update rules over ONE transition, in the style of rlax
(``rlax/_src/value_learning.py``): pure functions of the table rows involved, the caller
vmaps or scans them.

Notation (rlax's time indices): ``q_tm1`` [A] the action values at s_{t-1}, ``a_tm1`` [] the
action taken there, ``r_t`` [] and ``discount_t`` [] the reward and discount of the
transition (``discount_t`` = 0 when s_t is terminal), ``q_t`` [A] the action values at s_t;
``v_tm1``, ``v_t`` [] state values.

References: Sutton & Barto, "Reinforcement Learning: An Introduction" (2018): Q-learning
(Watkins 1989; sec. 6.5), SARSA (6.4), expected SARSA (6.6), double Q-learning (van Hasselt
2010; 6.7), TD(0) (6.1), accumulating and replacing traces (12.2; Singh and Sutton 1996).
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from jaxmdp.bellman import row_max

TRACES = ("accumulating", "replacing")


def q_learning_error(q_tm1, a_tm1, r_t, discount_t, q_t) -> jax.Array:
    """Watkins' Q-learning TD error r_t + discount_t max_a q_t[a] - q_tm1[a_tm1].

    Args:
      q_tm1: [A] values at s_{t-1}; a_tm1: [] action taken; r_t: [] reward;
      discount_t: [] gamma, 0 if s_t is terminal; q_t: [A] values at s_t.
    """
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t], [1, 0, 0, 0, 1])
    return r_t + discount_t * row_max(q_t) - q_tm1[a_tm1]


def sarsa_error(q_tm1, a_tm1, r_t, discount_t, q_t, a_t) -> jax.Array:
    """SARSA TD error r_t + discount_t q_t[a_t] - q_tm1[a_tm1] (a_t: the next action)."""
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t, a_t], [1, 0, 0, 0, 1, 0])
    return r_t + discount_t * q_t[a_t] - q_tm1[a_tm1]


def expected_sarsa_error(q_tm1, a_tm1, r_t, discount_t, q_t, probs_t) -> jax.Array:
    """Expected SARSA TD error r_t + discount_t sum_a probs_t[a] q_t[a] - q_tm1[a_tm1]."""
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t, probs_t], [1, 0, 0, 0, 1, 1])
    return r_t + discount_t * jnp.dot(probs_t, q_t) - q_tm1[a_tm1]


def double_q_learning_error(q_tm1, a_tm1, r_t, discount_t, q_t_value, q_t_selector):
    """Double Q-learning TD error r_t + discount_t q_t_value[argmax q_t_selector] -
    q_tm1[a_tm1] (van Hasselt 2010): one table selects, the other evaluates."""
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t_value, q_t_selector], [1, 0, 0, 0, 1, 1])
    return r_t + discount_t * q_t_value[jnp.argmax(q_t_selector)] - q_tm1[a_tm1]


def td0_error(v_tm1, r_t, discount_t, v_t) -> jax.Array:
    """TD(0) error r_t + discount_t v_t - v_tm1 (all scalars)."""
    chex.assert_rank([v_tm1, r_t, discount_t, v_t], 0)
    return r_t + discount_t * v_t - v_tm1


def update_traces(traces, state, decay, kind: str) -> jax.Array:
    """Eligibility traces [S] after visiting ``state``: decay by gamma lambda, then add 1
    (accumulating) or set to 1 (replacing) at ``state`` (Sutton & Barto 2018, 12.2)."""
    chex.assert_rank([traces, state, decay], [1, 0, 0])
    traces = decay * traces
    if kind == "accumulating":
        return traces.at[state].add(1.0)
    if kind == "replacing":
        return traces.at[state].set(1.0)
    raise ValueError(f"traces is {kind!r}, expected one of {TRACES}")


__all__ = [
    "TRACES",
    "double_q_learning_error",
    "expected_sarsa_error",
    "q_learning_error",
    "sarsa_error",
    "td0_error",
    "update_traces",
]
