"""The two array layouts of P, and what the matrix-free layouts reuse from them.

Notation: S states, A actions, K successors per pair in the sparse layout. Each layout is a
pytree implementing the operations :mod:`jaxmdp.mdp` lists (``expect``, ``push``,
``policy_matrix``, ``restrict``, ``sample``, ``sample_all``, ``self_loops``, ``to_dense``,
``validate``):

- :class:`DenseTransition`: ``prob [S, A, S]``;
- :class:`SparseTransition`: ``next_state [S, A, K]`` and ``prob [S, A, K]``, whose
  ``restrict`` gives :class:`ChosenRows`, the chain of one action per state, and whose
  ``solver_backups`` gives, on a GPU, :class:`SuccessorMajorBackups`: a solve's backups over
  a ``[K, A, S]`` copy, with policy chains of ``[K, S]`` columns
  (:class:`SuccessorMajorChain`).

Shared with the grid and structured layouts: :func:`inverse_cdf` (successor draws),
:class:`OneActionChain` (their ``restrict`` results) and :func:`probabilities_by_expect`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmdp.gathers import gathered_sums
from jaxmdp.pytree import pytree_dataclass
from jaxmdp.validation import (
    InvalidMDPError,
    check_probabilities,
    check_shape,
    first_index,
    format_index,
    row_sum_tolerance,
)


def inverse_cdf(key: jax.Array, prob: jax.Array) -> jax.Array:
    """prob [..., K] rows -> [...] int32 indices drawn by inverse CDF from one uniform per row.

    A zero-probability entry is never drawn: index i is chosen iff cdf[i-1] <= u < cdf[i].
    """
    cdf = jnp.cumsum(prob, axis=-1)
    uniform = jax.random.uniform(key, prob.shape[:-1] + (1,), prob.dtype) * cdf[..., -1:]
    return jnp.sum(cdf <= uniform, axis=-1).astype(jnp.int32)


class PairRows:
    """What the array layouts share: a ``prob`` array whose leading axes are ``[S, A, ...]``
    (a batch of MDPs adds axes in front)."""

    @property
    def num_states(self) -> int:
        return self.prob.shape[-3]

    @property
    def num_actions(self) -> int:
        return self.prob.shape[-2]


@pytree_dataclass
class DenseTransition(PairRows):
    """P as a dense array ``prob [S, A, S]``."""

    prob: jax.Array

    def expect(self, values: jax.Array) -> jax.Array:
        """values [S] -> [S, A]: E[values(s') | s, a]."""
        num_states, num_actions, _ = self.prob.shape
        flat = self.prob.reshape(num_states * num_actions, num_states)
        # One [S*A, S] @ [S] GEMV; HIGHEST keeps float32 exact on GPUs (no TF32).
        expected = jnp.matmul(flat, values, precision=jax.lax.Precision.HIGHEST)
        return expected.reshape(num_states, num_actions)

    def push(self, weights: jax.Array) -> jax.Array:
        """weights [S, A] -> [S]: sum over (s, a) of weights(s, a) P(s' | s, a)."""
        return jnp.einsum("sa,sat->t", weights, self.prob, precision=jax.lax.Precision.HIGHEST)

    def policy_matrix(self, policy_probs: jax.Array) -> jax.Array:
        """policy_probs [S, A] -> P_pi [S, S]."""
        return jnp.einsum(
            "sa,sat->st", policy_probs, self.prob, precision=jax.lax.Precision.HIGHEST
        )

    def restrict(self, actions: jax.Array) -> DenseTransition:
        """actions [S] int -> the layout of the chain under them, ``prob [S, 1, S]``."""
        return DenseTransition(jnp.take_along_axis(self.prob, actions[:, None, None], axis=1))

    def to_dense(self) -> jax.Array:
        return self.prob

    def terms_per_row(self) -> jax.Array:
        """[] the most nonzero products one E[V(s') | s, a] adds up (a row's nonzeros)."""
        return jnp.max(jnp.sum(self.prob != 0, axis=-1))

    def probabilities(
        self, states: jax.Array, actions: jax.Array, next_states: jax.Array
    ) -> jax.Array:
        """[N] P(next_states[n] | states[n], actions[n]) for [N] int index arrays."""
        return self.prob[states, actions, next_states]

    def sample(self, key: jax.Array, state: jax.Array, action: jax.Array) -> jax.Array:
        """[] int32: s' ~ P(. | state, action)."""
        return inverse_cdf(key, self.prob[state, action])

    def sample_all(self, key: jax.Array) -> jax.Array:
        """[S, A] int32: one independent s' ~ P(. | s, a) for every pair."""
        return inverse_cdf(key, self.prob)

    def self_loops(self, states: jax.Array) -> DenseTransition:
        """The layout with every action of ``states [S] bool`` returning to its state."""
        num_states = self.num_states
        loop = jnp.broadcast_to(
            jnp.eye(num_states, dtype=self.prob.dtype)[:, None], self.prob.shape
        )
        return DenseTransition(jnp.where(states[:, None, None], loop, self.prob))

    def validate(self) -> None:
        prob = np.asarray(self.prob)
        if prob.ndim != 3 or prob.shape[0] != prob.shape[2]:
            raise InvalidMDPError(
                f"transition has shape {prob.shape}, expected [S, A, S] (state, action, next state)"
            )
        check_probabilities("transition", prob)


#: The platforms (``jax.Device.platform``) on which the sparse layout's solver backups (value
#: iteration's sweeps, modified policy iteration's greedy steps and evaluation sweeps) read a
#: successor-major copy (:meth:`SparseTransition.solver_backups`);
#: bench/bench_sparse_sweep.py times both forms.
SUCCESSOR_MAJOR_BACKENDS = frozenset({"gpu"})


@pytree_dataclass
class SparseTransition(PairRows):
    """P as K successors per pair: ``next_state [S, A, K]`` int32 and ``prob [S, A, K]``.

    Duplicate successors are allowed (their probabilities add up); padding entries carry
    probability 0 and any in-range index.

    Memory layout: [S, A, K] with K innermost (one contiguous row per pair) is the order
    ``expect`` reads fastest (a gather, a multiply and a row sum; on CPU a sum of K gathered
    columns, :mod:`jaxmdp.gathers`), ahead of [S, K, A] and [K, S, A]; indices are int32
    (half the bytes of int64). ``push`` is a segment sum over the flattened successors, which
    beat ``.at[].add`` on the [S, A, K] array and sorting the successors for
    ``indices_are_sorted``. The layouts' times are in bench/RESULTS.md ("scale").

    Reduced-precision storage: ``prob`` may be bfloat16 or float16 (see
    :meth:`with_probability_dtype`); every operation then converts it to the dtype of its
    other operand (float32 or float64) before multiplying, so sums accumulate at that
    precision. The error this costs on values is bounded in :func:`stored_probability_error`.
    """

    next_state: jax.Array
    prob: jax.Array

    def _prob(self, like: jax.Array) -> jax.Array:
        """prob in the accumulation dtype: that of ``like`` when prob is stored narrower."""
        return self.prob.astype(jnp.promote_types(self.prob.dtype, like.dtype))

    def expect(self, values: jax.Array) -> jax.Array:
        """values [S] -> [S, A]: sum_k prob[s, a, k] values[next_state[s, a, k]]."""
        prob, next_state = self.prob, self.next_state
        one_action = prob.shape[-2] == 1
        if one_action:
            # One action per state: XLA's CPU gather is slower per entry with the unit axis
            # than on the squeezed [S, K] arrays.
            prob, next_state = prob[..., 0, :], next_state[..., 0, :]
        expected = gathered_sums(prob, next_state, values)
        return expected[..., None] if one_action else expected

    def push(self, weights: jax.Array) -> jax.Array:
        """weights [S, A] -> [S]: sum over (s, a, k) landing on s' of weights(s, a) prob."""
        mass = weights[..., None] * self._prob(weights)
        return jax.ops.segment_sum(
            mass.reshape(-1), self.next_state.reshape(-1), num_segments=self.num_states
        )

    def policy_matrix(self, policy_probs: jax.Array) -> jax.Array:
        num_states = self.num_states
        mass = (policy_probs[..., None] * self._prob(policy_probs)).reshape(num_states, -1)
        rows = jnp.broadcast_to(jnp.arange(num_states)[:, None], mass.shape)
        columns = self.next_state.reshape(num_states, -1)
        return jnp.zeros((num_states, num_states), mass.dtype).at[rows, columns].add(mass)

    def restrict(self, actions: jax.Array) -> ChosenRows:
        """actions [S] int -> the layout of the chain under them: each state's chosen row,
        [S, K]; its ``expect`` reads S K entries instead of S A K."""
        states = jnp.arange(self.num_states)

        def chosen(x: jax.Array) -> jax.Array:
            # In range by construction (greedy actions, or a policy checked where concrete):
            # the default fill mode would add a masked copy of the rows.
            return x.at[states, actions].get(mode="promise_in_bounds")

        return ChosenRows(next_state=chosen(self.next_state), prob=chosen(self.prob))

    def solver_backups(
        self,
        reward: jax.Array,
        discount: jax.Array,
        terminal: jax.Array,
        action_mask: jax.Array,
        platform: str,
    ) -> SuccessorMajorBackups | None:
        """The Bellman backups a solve on ``platform`` sweeps with, prepared once, outside its
        loop (:func:`jaxmdp.bellman.solver_backups`).

        On a GPU (``platform`` in ``SUCCESSOR_MAJOR_BACKENDS``) the successors are copied
        here, once, into ``[K, A, S]`` (states innermost): :class:`SuccessorMajorBackups`,
        whose backups sum the K gathered terms over the leading axis, where neighbouring
        threads read neighbouring states, and whose policy chains read ``[K, S]`` columns
        (bench/bench_sparse_sweep.py times these forms against the row sums over [S, A, K];
        bench/RESULTS.md). The copy doubles the layout's memory for the solve
        (:meth:`optimality_operator_bytes`). Elsewhere (the CPU gathers column by column,
        :mod:`jaxmdp.gathers`) and for one action per state: None, the MDP's own operations
        serve.

        Args:
          reward: [S, A]; discount: []; terminal: [S] bool; action_mask: [S, A] bool;
          platform: where the loop runs (``jax.Device.platform``).

        Returns:
          :class:`SuccessorMajorBackups`, equal to the generic backups within float rounding
          (the K terms are added in another order), or None.
        """
        if platform not in SUCCESSOR_MAJOR_BACKENDS or self.num_actions == 1:
            return None
        return SuccessorMajorBackups(
            next_state=jnp.transpose(self.next_state, (2, 1, 0)),
            prob=jnp.transpose(self.prob, (2, 1, 0)),
            reward=reward.T,
            available_reward=jnp.where(
                action_mask, jnp.where(terminal[:, None], 0.0, reward), -jnp.inf
            ).T,
            terminal=terminal,
            discount=discount,
        )

    def optimality_operator(
        self,
        reward: jax.Array,
        discount: jax.Array,
        terminal: jax.Array,
        action_mask: jax.Array,
        platform: str,
    ) -> Callable[[jax.Array], jax.Array] | None:
        """The optimality backup V -> max over available a of R(s, a) + gamma E[V(s') | s, a]
        (0 on terminal states), as :func:`jaxmdp.bellman.optimality_backup` computes it: on a
        GPU that of :meth:`solver_backups` (the successor-major copy, made here once), else
        None, the generic backup.

        Args:
          reward: [S, A]; discount: []; terminal: [S] bool; action_mask: [S, A] bool;
          platform: where the loop runs (``jax.Device.platform``).

        Returns:
          ``backup(values [S]) -> [S]``, equal to the generic backup within float rounding
          (the K terms are added in another order); None where the generic backup serves.
        """
        backups = self.solver_backups(reward, discount, terminal, action_mask, platform)
        return None if backups is None else backups.optimality_backup

    def optimality_operator_bytes(self, platform: str) -> int:
        """Bytes :meth:`solver_backups` (and so :meth:`optimality_operator`) prepares on
        ``platform``: a copy of the successor arrays on a GPU, none elsewhere."""
        if platform not in SUCCESSOR_MAJOR_BACKENDS or self.num_actions == 1:
            return 0
        return int(self.prob.nbytes + self.next_state.nbytes)

    def with_probability_dtype(self, dtype: Any) -> SparseTransition:
        """The same layout with ``prob`` stored as ``dtype`` (e.g. ``jnp.bfloat16``: half the
        bytes of float32; values then move by at most :func:`stored_probability_error`)."""
        return SparseTransition(self.next_state, self.prob.astype(dtype))

    def to_dense(self) -> jax.Array:
        num_states, num_actions, _ = self.prob.shape
        dense = jnp.zeros((num_states, num_actions, num_states), self.prob.dtype)
        states = jnp.arange(num_states)[:, None, None]
        actions = jnp.arange(num_actions)[None, :, None]
        return dense.at[states, actions, self.next_state].add(self.prob)

    def sample(self, key: jax.Array, state: jax.Array, action: jax.Array) -> jax.Array:
        """[] int32: s' ~ P(. | state, action)."""
        slot = inverse_cdf(key, self.prob[state, action])
        return self.next_state[state, action, slot].astype(jnp.int32)

    def sample_all(self, key: jax.Array) -> jax.Array:
        """[S, A] int32: one independent s' ~ P(. | s, a) for every pair."""
        slot = inverse_cdf(key, self.prob)
        return jnp.take_along_axis(self.next_state, slot[..., None], axis=-1)[..., 0]

    def terms_per_row(self) -> jax.Array:
        """[] the most products one E[V(s') | s, a] adds up: K."""
        return jnp.asarray(self.prob.shape[-1])

    def probabilities(
        self, states: jax.Array, actions: jax.Array, next_states: jax.Array
    ) -> jax.Array:
        """[N] P(next_states[n] | states[n], actions[n]): the sum over matching slots."""
        hits = self.next_state[states, actions] == next_states[:, None]
        return jnp.sum(jnp.where(hits, self.prob[states, actions], 0.0), axis=-1)

    def self_loops(self, states: jax.Array) -> SparseTransition:
        """The layout with every action of ``states [S] bool`` returning to its state."""
        here = jnp.arange(self.num_states, dtype=self.next_state.dtype)[:, None, None]
        loop_prob = jnp.zeros_like(self.prob).at[..., 0].set(1.0)
        chosen = states[:, None, None]
        return SparseTransition(
            next_state=jnp.where(
                chosen, jnp.broadcast_to(here, self.next_state.shape), self.next_state
            ),
            prob=jnp.where(chosen, loop_prob, self.prob),
        )

    def validate(self) -> None:
        next_state, prob = np.asarray(self.next_state), np.asarray(self.prob)
        if prob.ndim != 3:
            raise InvalidMDPError(
                f"prob has shape {prob.shape}, expected [S, A, K] (state, action, successor)"
            )
        check_shape("next_state", next_state, prob.shape, "the shape of prob")
        if not np.issubdtype(next_state.dtype, np.integer):
            raise InvalidMDPError(f"next_state has dtype {next_state.dtype}, expected integers")
        num_states = prob.shape[0]
        in_range = next_state.size and next_state.min() >= 0 and next_state.max() < num_states
        bad = None if in_range else first_index((next_state < 0) | (next_state >= num_states))
        if bad is not None:
            raise InvalidMDPError(
                f"next_state[{format_index(bad, next_state.shape)}] is {next_state.flat[bad]}, "
                f"expected a state index in [0, {num_states})"
            )
        tolerance = row_sum_tolerance(self.prob.dtype, prob.shape[-1])
        if jnp.dtype(self.prob.dtype).itemsize < 4:
            prob = prob.astype(np.float32)  # numpy reduces bfloat16 / float16 via float32
        check_probabilities("prob", prob, tolerance)


def probabilities_by_expect(
    layout: Any, states: jax.Array, actions: jax.Array, next_states: jax.Array, dtype: Any
) -> jax.Array:
    """[N] P(next_states[n] | states[n], actions[n]) of any layout: one ``expect`` of the
    indicator of each next state (the grid and structured layouts' ``probabilities``)."""

    def one(state, action, next_state):
        indicator = jax.nn.one_hot(next_state, layout.num_states, dtype=dtype)
        return layout.expect(indicator)[state, action]

    return jax.vmap(one)(states, actions, next_states)


class OneActionChain:
    """What the chains of the grid and structured layouts share (``restrict``'s results,
    dataclasses with a ``layout`` field): one action per state, the layout's states."""

    @property
    def num_states(self) -> int:
        return self.layout.num_states

    @property
    def num_actions(self) -> int:
        return 1


@pytree_dataclass
class ChosenRows:
    """The chain of a :class:`SparseTransition` under one action per state
    (:meth:`SparseTransition.restrict`): ``next_state [S, K]`` and ``prob [S, K]``, the chosen
    rows, with ``expect(values [S]) -> [S, 1]``.

    Two-dimensional, so that every loop of a policy evaluation reads the same buffer: with
    [S, 1, K] rows XLA carried an [S, K] view next to them into policy iteration's loops and
    copied it.
    """

    next_state: jax.Array
    prob: jax.Array

    @property
    def num_states(self) -> int:
        return self.prob.shape[-2]

    @property
    def num_actions(self) -> int:
        return 1

    def expect(self, values: jax.Array) -> jax.Array:
        """values [S] -> [S, 1]: sum_k prob[s, k] values[next_state[s, k]]."""
        return gathered_sums(self.prob, self.next_state, values)[..., None]

    def policy_matrix(self, policy_probs: jax.Array) -> jax.Array:
        """policy_probs [S, 1] -> P_pi [S, S], scattered from the [S, K] rows."""
        num_states = self.num_states
        dtype = jnp.promote_types(self.prob.dtype, policy_probs.dtype)
        weights = self.prob.astype(dtype) * policy_probs.astype(dtype)
        rows = jnp.broadcast_to(jnp.arange(num_states)[:, None], self.next_state.shape)
        return jnp.zeros((num_states, num_states), dtype).at[rows, self.next_state].add(weights)


@pytree_dataclass
class SuccessorMajorBackups:
    """The Bellman backups of a sparse MDP over a successor-major copy of its layout, made
    once per solve on a GPU (:meth:`SparseTransition.solver_backups`): ``next_state`` and
    ``prob`` ``[K, A, S]``, states innermost, so that neighbouring threads read neighbouring
    states. The backups sum the K gathered terms over the leading axis and take the maximum
    over A elementwise over [S] rows; each equals its generic counterpart in
    :mod:`jaxmdp.bellman` within float rounding (the K terms are added in another order).
    Ties between actions break as :func:`jaxmdp.bellman.masked_argmax` breaks them (the first
    maximising available action), and an unavailable action is never chosen.
    """

    next_state: jax.Array  # [K, A, S] int32
    prob: jax.Array  # [K, A, S]
    reward: jax.Array  # [A, S]: R(s, a)
    available_reward: jax.Array  # [A, S]: R(s, a) (0 on terminal states), -inf if unavailable
    terminal: jax.Array  # [S] bool
    discount: jax.Array  # []

    @property
    def num_states(self) -> int:
        return self.prob.shape[-1]

    @property
    def num_actions(self) -> int:
        return self.prob.shape[-2]

    def expect_per_action(self, values: jax.Array) -> jax.Array:
        """values [S] -> [A, S]: sum_k prob[k, a, s] values[next_state[k, a, s]], action-major
        (the transpose of :meth:`SparseTransition.expect`)."""
        gathered = values.at[self.next_state].get(mode="promise_in_bounds")  # validated
        dtype = jnp.promote_types(self.prob.dtype, values.dtype)
        return jnp.sum(self.prob.astype(dtype) * gathered, axis=0)

    def _available_q_rows(self, values: jax.Array) -> jax.Array:
        """values [S] -> [A, S]: Q(s, a) where a is available (0 on terminal states), -inf
        where it is not: the input of :func:`jaxmdp.bellman.masked_max`, action-major.

        The rows are materialised (an optimisation barrier) before the maximum over actions
        reads them: without it XLA fuses the gathers of several actions into one kernel of
        sliced outputs, which on a GPU runs slower per sweep than the gathers of one
        [A, S] fusion (bench/bench_sparse_sweep.py's prepared-sweep row). The values are the same.
        """
        expected = self.expect_per_action(jnp.where(self.terminal, 0.0, values))
        q = self.available_reward + self.discount * jnp.where(self.terminal, 0.0, expected)
        return jax.lax.optimization_barrier(q)

    def q_values(self, values: jax.Array) -> jax.Array:
        """values [S] -> [S, A]: Q(s, a) = R(s, a) + gamma E[V(s') | s, a] with V = 0 on
        terminal states, whose rows are 0 (:func:`jaxmdp.bellman.q_values`; unavailable
        actions keep their q-values)."""
        expected = self.expect_per_action(jnp.where(self.terminal, 0.0, values))
        q = (self.reward + self.discount * expected).T
        return jnp.where(self.terminal[:, None], 0.0, q)

    def optimality_backup(self, values: jax.Array) -> jax.Array:
        """values [S] -> [S]: (T V)(s), the maximum of Q(s, a) over available actions."""
        q = self._available_q_rows(values)
        return functools.reduce(jnp.maximum, [q[a] for a in range(q.shape[0])])

    def greedy_backup(self, values: jax.Array) -> tuple[jax.Array, jax.Array]:
        """values [S] -> (T V [S], the greedy policy [S] int32): the maximum of Q(s, a) over
        available actions and the first available action attaining it."""
        q = self._available_q_rows(values)
        best = functools.reduce(jnp.maximum, [q[a] for a in range(q.shape[0])])
        return best, jnp.argmax(q, axis=0).astype(jnp.int32)

    def restrict(self, actions: jax.Array) -> SuccessorMajorChain:
        """actions [S] int -> the chain under them, read from the copy: ``[K, S]`` columns."""
        states = jnp.arange(self.num_states)

        def chosen(x: jax.Array) -> jax.Array:
            # In range by construction (greedy actions): see SparseTransition.restrict.
            return x.at[:, actions, states].get(mode="promise_in_bounds")

        return SuccessorMajorChain(next_state=chosen(self.next_state), prob=chosen(self.prob))


@pytree_dataclass
class SuccessorMajorChain:
    """The chain of a sparse MDP under one action per state, successor-major
    (:meth:`SuccessorMajorBackups.restrict`): ``next_state [K, S]`` and ``prob [K, S]``, with
    ``expect(values [S]) -> [S, 1]`` summing the K gathered terms over the leading axis. It
    equals :class:`ChosenRows` of the same actions within float rounding."""

    next_state: jax.Array
    prob: jax.Array

    @property
    def num_states(self) -> int:
        return self.prob.shape[-1]

    @property
    def num_actions(self) -> int:
        return 1

    def expect(self, values: jax.Array) -> jax.Array:
        """values [S] -> [S, 1]: sum_k prob[k, s] values[next_state[k, s]]."""
        gathered = values.at[self.next_state].get(mode="promise_in_bounds")  # validated
        dtype = jnp.promote_types(self.prob.dtype, values.dtype)
        return jnp.sum(self.prob.astype(dtype) * gathered, axis=0)[:, None]
