"""Exploration rules over one row of action values, and hyperparameter schedules.

Each rule has a ``*_probs(q [A], ...) -> [A]`` (the behaviour policy, for expected SARSA and
for checks) and a ``*_action(q [A], ..., uniforms [2]) -> [] int32`` that samples it from
two uniforms ``u = (u0, u1)`` in [0, 1), ``u1`` choosing the action:

- greedy (:func:`greedy_action`): the ``floor(n u1)``-th (0-based, in index order) of the n
  maximisers of the row, so ties are broken uniformly;
- epsilon-greedy (Sutton & Barto 2018, sec. 2.2 and 6.5; :func:`epsilon_greedy_action`):
  explore iff ``u0 < epsilon``; exploring, the action is ``floor(A u1)``; else greedy;
- softmax / Boltzmann with a temperature (Sutton & Barto 2018, sec. 2.8;
  :func:`softmax_action`) and any row of probabilities (:func:`categorical_action`): the
  inverse CDF of the probabilities at ``u1``.

The learners (:mod:`jaxmdp.td`, :mod:`jaxmdp.linear_td`) take their uniforms from their
random stream (:func:`jaxmdp.td.draws.uniforms`: two Threefry words a step); elsewhere
:func:`sample_uniforms` draws them from a key. Optimistic initial values (Sutton & Barto 2018,
sec. 2.6) are the learners' ``initial_q``.

A hyperparameter is a number (a pytree leaf, so a sweep over it is a vmap) or a schedule,
a function ``count -> value`` such as an optax schedule (``optax.linear_schedule`` ...),
evaluated by :func:`value` at a clock: the global step, or a visit count.

A concrete epsilon outside [0, 1], temperature that is not finite and > 0, or row of
probabilities that is not a distribution raises ValueError (:mod:`jaxmdp.arguments`);
traced values pass unchecked.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import chex
import jax
import jax.numpy as jnp

from jaxmdp import arguments
from jaxmdp.bellman import ELEMENTWISE_MAX_ACTIONS, row_max

Schedule = Callable[[jax.Array], jax.Array]
Hyperparameter = Any  # a number, an array leaf, or a Schedule


def value(hyperparameter: Hyperparameter, count: jax.Array) -> jax.Array:
    """The hyperparameter at ``count``: ``hyperparameter(count)`` for a schedule, else itself."""
    if callable(hyperparameter):
        return jnp.asarray(hyperparameter(count))
    return jnp.asarray(hyperparameter)


def sample_uniforms(key: jax.Array, dtype: Any = jnp.float32) -> jax.Array:
    """[2] uniforms in [0, 1) from ``key``: what one action of the rules below reads."""
    return jax.random.uniform(key, (2,), dtype)


def _index(u: jax.Array, count) -> jax.Array:
    """``floor(count u)`` kept below ``count``: an index uniform over ``range(count)``."""
    return jnp.minimum(jnp.floor(u * count).astype(jnp.int32), count - 1)


def greedy_action(q: jax.Array, uniforms: jax.Array) -> jax.Array:
    """[] int32 the ``floor(n u1)``-th of the n maximisers of ``q [A]`` (in index order)."""
    chex.assert_rank([q, uniforms], [1, 1])
    is_best = q >= row_max(q)
    num_actions = q.shape[0]
    if num_actions > ELEMENTWISE_MAX_ACTIONS:
        rank = jnp.cumsum(is_best.astype(jnp.int32))  # 1-based rank among the maximisers
        chosen = _index(uniforms[1], rank[-1])
        return jnp.argmax(is_best & (rank == chosen + 1)).astype(jnp.int32)
    # A few actions: the same choice as elementwise operations over the columns, which XLA
    # fuses with their neighbours (a cumsum and an argmax are passes of their own).
    chosen = _index(uniforms[1], jnp.sum(is_best.astype(jnp.int32)))
    action, before = jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32)
    for a in range(num_actions):  # the maximiser with `chosen` maximisers before it
        action = jnp.where(is_best[a] & (before == chosen), a, action)
        before = before + is_best[a].astype(jnp.int32)
    return action


def greedy_probs(q: jax.Array) -> jax.Array:
    """[A] uniform over the maximisers of ``q``."""
    is_best = (q >= row_max(q)).astype(q.dtype)
    return is_best / jnp.sum(is_best)


def epsilon_greedy_probs(q: jax.Array, epsilon: jax.Array) -> jax.Array:
    """[A] (1 - epsilon) greedy (ties shared) + epsilon uniform."""
    chex.assert_rank([q, epsilon], [1, 0])
    arguments.check_probability("epsilon", epsilon)
    num_actions = q.shape[0]
    return (1.0 - epsilon) * greedy_probs(q) + epsilon / num_actions


def epsilon_greedy_action(q: jax.Array, epsilon: jax.Array, uniforms: jax.Array) -> jax.Array:
    """[] int32 a sample of :func:`epsilon_greedy_probs`: ``floor(A u1)`` when
    ``u0 < epsilon``, else :func:`greedy_action`."""
    chex.assert_rank([q, epsilon, uniforms], [1, 0, 1])
    arguments.check_probability("epsilon", epsilon)
    explore = uniforms[0] < epsilon
    random_action = _index(uniforms[1], q.shape[0])
    return jnp.where(explore, random_action, greedy_action(q, uniforms))


def softmax_probs(q: jax.Array, temperature: jax.Array) -> jax.Array:
    """[A] Boltzmann probabilities exp(q / temperature) / sum."""
    chex.assert_rank([q, temperature], [1, 0])
    arguments.check_positive("temperature", temperature)
    return jax.nn.softmax(q / temperature)


def softmax_action(q: jax.Array, temperature: jax.Array, uniforms: jax.Array) -> jax.Array:
    """[] int32 a sample of :func:`softmax_probs` (:func:`categorical_action`)."""
    return categorical_action(softmax_probs(q, temperature), uniforms)


def categorical_action(probs: jax.Array, uniforms: jax.Array) -> jax.Array:
    """[] int32 a sample of ``probs [A]``: the first action whose CDF exceeds ``u1`` times
    the total."""
    chex.assert_rank([probs, uniforms], [1, 1])
    arguments.check_policy_values(probs, probs.shape[0], "probs")
    cdf = jnp.cumsum(probs)
    action = jnp.sum(cdf <= uniforms[1] * cdf[-1])
    return jnp.minimum(action, probs.shape[0] - 1).astype(jnp.int32)


RULES = ("epsilon_greedy", "softmax", "greedy")


def check_rule(rule: str) -> None:
    if rule not in RULES:
        raise ValueError(f"exploration is {rule!r}, expected one of {RULES}")


def behaviour_probs(rule: str, q: jax.Array, epsilon: jax.Array, temperature: jax.Array):
    """[A] the behaviour policy of ``rule`` at one state."""
    if rule == "epsilon_greedy":
        return epsilon_greedy_probs(q, epsilon)
    if rule == "softmax":
        return softmax_probs(q, temperature)
    return greedy_probs(q)


def behaviour_action(rule: str, q, epsilon, temperature, uniforms) -> jax.Array:
    """[] int32 a sample of the behaviour policy of ``rule`` at one state from
    ``uniforms [2]``."""
    if rule == "epsilon_greedy":
        return epsilon_greedy_action(q, epsilon, uniforms)
    if rule == "softmax":
        return softmax_action(q, temperature, uniforms)
    return greedy_action(q, uniforms)


__all__ = [
    "Hyperparameter",
    "RULES",
    "Schedule",
    "behaviour_action",
    "behaviour_probs",
    "categorical_action",
    "epsilon_greedy_action",
    "epsilon_greedy_probs",
    "greedy_action",
    "greedy_probs",
    "sample_uniforms",
    "softmax_action",
    "softmax_probs",
    "value",
]
