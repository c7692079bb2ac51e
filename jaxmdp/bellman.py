"""Bellman operators on one MDP; vmap for batches.

Notation: values [S], q_values [S, A], policy either [S] int actions or [S, A] probabilities.
Terminal states have value 0 and q-value 0 for every action. Masked actions keep their
q-values (the value of taking them, were they available) but are never chosen by
``optimality_backup`` or ``greedy_policy``.

Reference: Puterman, "Markov Decision Processes" (1994), ch. 6; Sutton & Barto (2018), ch. 4.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from jaxmdp.mdp import MDP


def q_values(mdp: MDP, values: jax.Array) -> jax.Array:
    """Q(s, a) = R(s, a) + gamma sum_s' P(s' | s, a) V(s'), with V = 0 on terminal states.

    Args:
      mdp: the MDP.
      values: [S] state values.

    Returns:
      [S, A] q-values; rows of terminal states are 0.
    """
    values = jnp.where(mdp.terminal, 0.0, values)
    q = mdp.reward + mdp.discount * mdp.expect(values)
    return jnp.where(mdp.terminal[:, None], 0.0, q)


# Up to this many actions, row_max is an elementwise maximum of the A columns: XLA then fuses
# it with the values' producer into one pass, where a reduction over a short last axis is a
# separate pass over [..., A] (the same values; faster on the grid layout's sweep and in the
# learners' steps: bench/RESULTS.md).
ELEMENTWISE_MAX_ACTIONS = 8


def row_max(rows: jax.Array) -> jax.Array:
    """[..., A] -> [...]: the maximum over the last axis (exactly ``jnp.max(rows, -1)``; an
    elementwise chain over the columns up to ``ELEMENTWISE_MAX_ACTIONS`` of them)."""
    num_actions = rows.shape[-1]
    if num_actions > ELEMENTWISE_MAX_ACTIONS:
        return jnp.max(rows, axis=-1)
    return functools.reduce(jnp.maximum, [rows[..., a] for a in range(num_actions)])


def masked_max(mdp: MDP, q: jax.Array) -> jax.Array:
    """[S, A] -> [S]: the maximum over available actions."""
    return row_max(jnp.where(mdp.action_mask, q, -jnp.inf))


def masked_argmax(mdp: MDP, q: jax.Array) -> jax.Array:
    """[S, A] -> [S] int32: the first maximising available action."""
    return jnp.argmax(jnp.where(mdp.action_mask, q, -jnp.inf), axis=-1).astype(jnp.int32)


def optimality_backup(mdp: MDP, values: jax.Array) -> jax.Array:
    """(T V)(s) = max over available a of Q(s, a). [S] -> [S]."""
    return masked_max(mdp, q_values(mdp, values))


def optimality_operator(mdp: MDP, platform: str | None = None) -> Callable[[jax.Array], jax.Array]:
    """``backup(values [S]) -> [S]``, the optimality backup of ``mdp`` for a solver's loop:
    build it once, outside the loop, and call it in every sweep. ``platform``: where the
    loop runs (``jax.Device.platform``), when the caller knows it; None: the default backend.

    A layout may provide ``optimality_operator(reward, discount, terminal, action_mask,
    platform)``, which prepares loop-invariant arrays once (the grid layout's [A, R, C]
    rewards, the sparse layout's successor-major copy on a GPU) or returns None; the others,
    and None, get :func:`optimality_backup`. Either way the result equals
    ``optimality_backup(mdp, values)`` within float rounding.
    """
    specialised = getattr(mdp.transition, "optimality_operator", None)
    platform = jax.default_backend() if platform is None else platform
    backup = specialised and specialised(
        mdp.reward, mdp.discount, mdp.terminal, mdp.action_mask, platform
    )
    return backup or functools.partial(optimality_backup, mdp)


@dataclasses.dataclass(frozen=True)
class MDPBackups:
    """The backups of a solve through the MDP's own operations (:func:`solver_backups` where
    the layout prepares none): ``optimality_backup`` is :func:`optimality_operator`'s."""

    mdp: MDP
    optimality_backup: Callable[[jax.Array], jax.Array]  # values [S] -> [S]

    def greedy_backup(self, values: jax.Array) -> tuple[jax.Array, jax.Array]:
        """values [S] -> (T V [S], the greedy policy [S] int32): :func:`masked_max` and
        :func:`masked_argmax` of :func:`q_values`."""
        q = q_values(self.mdp, values)
        return masked_max(self.mdp, q), masked_argmax(self.mdp, q)

    def q_values(self, values: jax.Array) -> jax.Array:
        """values [S] -> [S, A]: :func:`q_values`."""
        return q_values(self.mdp, values)

    def restrict(self, actions: jax.Array) -> Any:
        """actions [S] int -> the layout's chain of one action per state (its ``restrict``,
        with ``expect(values [S]) -> [S, 1]``), or None for a layout without one."""
        restrict = getattr(self.mdp.transition, "restrict", None)
        return None if restrict is None else restrict(actions)


def solver_backups(mdp: MDP, platform: str | None = None) -> Any:
    """The backups a solver's loop sweeps with, prepared once, outside the loop: an object
    with ``optimality_backup(values [S]) -> [S]``, ``greedy_backup(values [S]) -> (T V [S],
    policy [S] int32)``, ``q_values(values [S]) -> [S, A]`` and ``restrict(actions [S]) ->``
    a chain with ``expect(values [S]) -> [S, 1]`` (or None). ``platform`` as in
    :func:`optimality_operator`.

    A layout may provide ``solver_backups(reward, discount, terminal, action_mask,
    platform)`` (the sparse layout's successor-major copy on a GPU,
    :class:`jaxmdp.array_layouts.SuccessorMajorBackups`) or return None; the others, and
    None, get :class:`MDPBackups`. Either way the backups equal :func:`optimality_backup`,
    :func:`masked_max` and :func:`masked_argmax` of :func:`q_values`, and the layout's
    ``restrict`` within float rounding, ties broken alike (the first maximising available
    action).
    """
    prepare = getattr(mdp.transition, "solver_backups", None)
    platform = jax.default_backend() if platform is None else platform
    prepared = prepare and prepare(
        mdp.reward, mdp.discount, mdp.terminal, mdp.action_mask, platform
    )
    return prepared or MDPBackups(mdp, optimality_operator(mdp, platform))


def policy_probabilities(policy: jax.Array, num_actions: int) -> jax.Array:
    """A policy as [S, A] probabilities: one-hot for [S] int actions, unchanged for [S, A]."""
    policy = jnp.asarray(policy)
    if jnp.issubdtype(policy.dtype, jnp.integer):
        return jax.nn.one_hot(policy, num_actions)
    return policy


def policy_backup(mdp: MDP, policy: jax.Array, values: jax.Array) -> jax.Array:
    """(T_pi V)(s) = sum_a pi(a | s) Q(s, a). policy [S] int or [S, A] probabilities."""
    probs = policy_probabilities(policy, mdp.num_actions).astype(values.dtype)
    return jnp.sum(probs * q_values(mdp, values), axis=-1)


def greedy_policy(mdp: MDP, values: jax.Array) -> jax.Array:
    """[S] int32: argmax over available actions of Q(s, a); the lowest index on ties."""
    return masked_argmax(mdp, q_values(mdp, values))


def bellman_residual(mdp: MDP, values: jax.Array) -> jax.Array:
    """||T V - V||_inf over non-terminal states (a scalar)."""
    difference = jnp.where(mdp.terminal, 0.0, optimality_backup(mdp, values) - values)
    return jnp.max(jnp.abs(difference))
