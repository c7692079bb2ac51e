"""POMDP solvers: value bounds, point-based value iteration with a certified gap, policies
and their Monte Carlo evaluation, and exact value iteration for tiny problems.

A value function over beliefs is held as alpha vectors: V(b) = max_k b . alpha[k], each
vector tagged with the action that starts the plan it values. Every function is jittable
and vmaps over stacked POMDPs (and so over discounts) except :func:`exact_value_iteration`,
a numpy and scipy oracle.

- Bounds on V*: :func:`qmdp` and :func:`fast_informed_bound` (upper; Hauskrecht 2000,
  "Value-function approximations for partially observable Markov decision processes",
  JAIR 13) and :func:`blind_policy_bound` (lower: always the same action).
- :func:`pbvi` (Pineau, Gordon & Thrun 2003, "Point-based value iteration: an anytime
  algorithm for POMDPs", IJCAI) and :func:`perseus` (Spaan & Vlassis 2005, "Perseus:
  randomized point-based value iteration for POMDPs", JAIR 24): point-based backups at a
  belief set of fixed capacity (arrays with masks), from the blind lower bound, beside a
  sawtooth upper bound (Hauskrecht 2000) from the fast informed bound's corner values,
  improved by backups at the same beliefs. The set grows by gap-driven trials from b_0
  (``expansion="gap"``, the default: HSVI, Smith & Simmons 2004, "Heuristic search value
  iteration for POMDPs", UAI, and 2005, "Point-based POMDP algorithms: improved analysis
  and implementation", UAI; SARSOP, Kurniawati, Hsu & Lee 2008, "SARSOP: efficient
  point-based POMDP planning by approximating optimally reachable belief spaces", RSS), by
  trials that follow a hidden state under the MDP's actions (``expansion="mdp"``: FSVI,
  Shani, Brafman & Shimony 2007, "Forward search value iteration for POMDPs", IJCAI) or by
  PBVI's expansion (``expansion="spread"``). The result's ``lower`` and ``upper``
  bracket V*(b_0), and ``lower`` is certified by the policy returned: a
  :class:`FiniteStateController` whose nodes are the vectors the last vectors' plans go
  through (each backup's successors recorded), plus a node repeating each action,
  evaluated exactly. Acting greedily on vectors that a sweep replaced can earn less than
  the vectors' value, so the vectors alone certify no policy.
- :class:`FiniteStateController` and :class:`AlphaVectorPolicy` (greedy on vectors);
  :func:`evaluate_policy`: a policy's discounted return from b_0 over many simulated
  episodes, with a confidence interval.

Notation: S states, A actions, O observations; P[s, a, s'], R[s, a], O[a, s', o], gamma;
beliefs b [S]; an alpha set alpha [K, S] with action [K] and mask [K] (empty slots False);
a controller's N nodes.
Terminal states are absorbing with value 0 (the MDP's rule); the POMDP solvers need every
action available in every state, since the agent does not see the state.

Rounding: every bound holds in the dtype's arithmetic, not only in exact arithmetic. A
computed sum of n nonzero products is within n u sum |terms| of the exact one in any order
of the additions (u = eps / 2; Higham, "Accuracy and Stability of Numerical Algorithms",
2002, 3.1), so each computed upper backup is raised, and each lower one lowered, by a bound
of that form on its rounding (:func:`_slack`, :func:`_sawtooth_parts`), with n the nonzero
terms it can add (a row's successors, a belief's support, the observations). The bounds'
fixed points move by such a slack over 1 - gamma, which in float32 can exceed a small
``tol``; :attr:`POMDPSolution.rounding` says how much of the gap at b_0 that accounts for.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmdp import arguments, progress, solvers
from jaxmdp.mdp import is_concrete
from jaxmdp.pomdp import POMDP, belief_update
from jaxmdp.pytree import pytree_dataclass

HIGHEST = jax.lax.Precision.HIGHEST
#: The most entries of an intermediate array a batch of point-based backups makes at once
#: (the solvers' ``chunk`` default and the sawtooth's batches follow it).
BATCH_ENTRIES = 2**24


# -- results -----------------------------------------------------------------------------
@pytree_dataclass
class AlphaVectorPolicy:
    """A policy over beliefs: the action of the best alpha vector.

    Attributes:
      alpha: [K, S] alpha vectors.
      action: [K] int32 the action each vector starts with.
      mask: [K] bool, True for the slots in use.
    """

    alpha: jax.Array
    action: jax.Array
    mask: jax.Array

    def values(self, belief: jax.Array) -> jax.Array:
        """[] max over used k of belief . alpha[k] (belief [S])."""
        scores = jnp.matmul(self.alpha, belief, precision=HIGHEST)
        return jnp.max(jnp.where(self.mask, scores, -jnp.inf))

    def act(self, belief: jax.Array) -> jax.Array:
        """[] int32 the action of the best vector at ``belief [S]``."""
        scores = jnp.matmul(self.alpha, belief, precision=HIGHEST)
        return self.action[jnp.argmax(jnp.where(self.mask, scores, -jnp.inf))].astype(jnp.int32)


@pytree_dataclass
class FiniteStateController:
    """A policy with memory (a finite-state controller): node n does ``action[n]``, then moves
    to ``successor[n, o]`` on observing o; it starts at the node best for the initial belief.
    It needs no belief update to act.

    Attributes:
      node_values: [N, S] certified lower bounds on the node values: starting at node n in
        state s, the expected discounted return is in [node_values[n, s],
        node_values[n, s] + error_bound].
      action: [N] int32 the action of each node.
      successor: [N, O] int32 the next node after each observation (always a node in use).
      mask: [N] bool, the nodes in use.
      error_bound: [] the width of the bracket around the node values.
      rounding: [N] the part of node n's bracket that float rounding accounts for, each
        way (the evaluation's rounding, carried along the node's links).
      iterations: [] int32 sweeps of the evaluation.
    """

    node_values: jax.Array
    action: jax.Array
    successor: jax.Array
    mask: jax.Array
    error_bound: jax.Array
    rounding: jax.Array
    iterations: jax.Array

    def values(self, belief: jax.Array) -> jax.Array:
        """[] max over used n of belief . node_values[n] (belief [S]), lowered by the
        products' rounding: a lower bound on the value of running the controller from its
        best node for ``belief`` (and so on V*)."""
        scores = jnp.matmul(self.node_values, belief, precision=HIGHEST)
        best = jnp.max(jnp.where(self.mask, scores, -jnp.inf))
        return best - _dot_slack(belief, self.node_values, self.mask)

    def start(self, belief: jax.Array) -> jax.Array:
        """[] int32 the node to start at from ``belief [S]``: the one whose value is highest."""
        scores = jnp.matmul(self.node_values, belief, precision=HIGHEST)
        return jnp.argmax(jnp.where(self.mask, scores, -jnp.inf)).astype(jnp.int32)

    def act(self, node: jax.Array) -> jax.Array:
        """[] int32 the action of ``node``."""
        return self.action[node]

    def advance(self, node: jax.Array, observation: jax.Array) -> jax.Array:
        """[] int32 the node after ``node`` when ``observation`` is seen."""
        return self.successor[node, observation]


@pytree_dataclass
class Bound:
    """What :func:`qmdp`, :func:`fast_informed_bound` and :func:`blind_policy_bound` return:
    one alpha vector per action (upper bounds: the q-values' columns; lower: the values of
    repeating the action).

    Attributes:
      alpha: [A, S]; the bound at belief b is max_a b . alpha[a].
      action: [A] int32, 0 .. A - 1.
      mask: [A] bool, all True.
      initial: [] the bound at the initial belief.
      discount, tol: [] as given.
      iterations: [] int32 sweeps done.
      residual: [] sup-norm change of the last sweep.
      converged: [] bool, the vectors are within tol of the exact operator's fixed point
        (for QMDP the MDP's Q*), float rounding included: (gamma residual + 2 shift) /
        (1 - gamma) <= tol, shift the last sweep's outward move. Every sweep's vectors are
        a valid bound, converged or not, float rounding included (each computed sweep is
        moved outward by a bound on its rounding), and so is ``initial``.
    """

    alpha: jax.Array
    action: jax.Array
    mask: jax.Array
    initial: jax.Array
    discount: jax.Array
    tol: jax.Array
    iterations: jax.Array
    residual: jax.Array
    converged: jax.Array

    @property
    def policy(self) -> AlphaVectorPolicy:
        return AlphaVectorPolicy(self.alpha, self.action, self.mask)


@pytree_dataclass
class POMDPSolution:
    """What :func:`pbvi` and :func:`perseus` return.

    Attributes:
      alpha: [K, S] the last sweep's alpha vectors (K = ``max_beliefs``), each the value of
        a plan that starts with its action and goes on with the previous sweep's vectors.
      action: [K] int32 the first action of each vector's plan.
      mask: [K] bool, the slots in use.
      points: [K] int32 the row of ``beliefs`` each vector was backed up at (with
        ``expansion="gap"`` the row may hold another belief since: a full set replaces rows).
      controller: the :class:`FiniteStateController` built from the vectors and the
        vectors their plans go through (a node per vector, following its plan: on o, the
        vector its backup chose; see :func:`pbvi`), with one more node per action that
        repeats it (the blind policies), evaluated exactly: :attr:`policy`.
      beliefs: [K, S] the belief set (row 0 the initial belief).
      belief_mask: [K] bool.
      upper_values: [K] upper bounds on V* at the beliefs.
      corner_values: [S] upper bounds on V* at the corners (the states known).
      lower: [] ``controller.values(b_0)``: a certified lower bound on the value, from
        b_0, of the returned policy, so also on V*(b_0); simulating :attr:`policy` agrees
        with it within the simulation's interval.
      upper: [] the sawtooth upper bound at b_0, >= V*(b_0).
      discount, tol: [] as given.
      converged: [] bool, ``upper - lower <= tol``.
      rounding: [] the part of ``upper - lower`` that float rounding's allowances at b_0
        itself account for (the controller's evaluation along its start node's links, the
        sawtooth's and one upper backup's; the raises of the beliefs those read add more). A
        ``tol`` at or below it cannot be certified in this dtype: the solver stops there.
      backups: [] int32 point-based backups of the lower bound (one per belief per sweep).
      expansions: [] int32 sweeps whose expansion wrote a row of the set (a new belief, or
        with ``expansion="gap"`` one replacing an old belief in a full set).
      iterations: [] int32 sweeps done.
    """

    alpha: jax.Array
    action: jax.Array
    mask: jax.Array
    points: jax.Array
    controller: FiniteStateController
    beliefs: jax.Array
    belief_mask: jax.Array
    upper_values: jax.Array
    corner_values: jax.Array
    lower: jax.Array
    upper: jax.Array
    discount: jax.Array
    tol: jax.Array
    converged: jax.Array
    rounding: jax.Array
    backups: jax.Array
    expansions: jax.Array
    iterations: jax.Array

    @property
    def policy(self) -> FiniteStateController:
        """The policy whose value ``lower`` certifies: :attr:`controller`."""
        return self.controller

    @property
    def vectors(self) -> AlphaVectorPolicy:
        """The alpha vectors as a greedy belief policy. Acting greedily on vectors that a
        sweep replaced can earn less than ``max_k b_0 . alpha[k]``; ``lower`` is not about
        this policy."""
        return AlphaVectorPolicy(self.alpha, self.action, self.mask)

    @property
    def gap(self) -> jax.Array:
        """[] upper - lower at the initial belief."""
        return self.upper - self.lower


# -- checks ------------------------------------------------------------------------------
def _check_pomdp(pomdp: POMDP, tol: Any = None) -> None:
    """The solvers' rules on concrete inputs: a POMDP, discount in [0, 1), every action
    available, tol > 0."""
    if not isinstance(pomdp, POMDP):
        raise TypeError(f"pomdp is a {type(pomdp).__name__}, expected a jaxmdp.POMDP")
    mdp = pomdp.mdp
    if is_concrete(mdp.discount):
        discount = np.asarray(mdp.discount)
        bad = np.flatnonzero(~((discount >= 0) & (discount < 1)))
        if bad.size:
            raise ValueError(
                f"pomdp.mdp.discount is {discount.flat[bad[0]]:g} (flat index {bad[0]}), "
                "expected 0 <= discount < 1 (the bounds are discounted sums)"
            )
    if is_concrete(mdp.action_mask):
        masked = np.argwhere(~np.asarray(mdp.action_mask))
        if masked.size:
            where = ", ".join(map(str, masked[0]))
            raise ValueError(
                f"pomdp.mdp.action_mask[{where}] is False, expected every action available in "
                "every state (a POMDP agent does not see the state)"
            )
    if tol is not None and is_concrete(tol) and not float(tol) > 0:
        raise ValueError(f"tol is {float(tol):g}, expected > 0")


# -- rounding ----------------------------------------------------------------------------
def _unit(dtype) -> jax.Array:
    """[] u = eps / 2, the unit roundoff of ``dtype``."""
    return jnp.asarray(jnp.finfo(dtype).eps / 2, dtype)


def _nonzeros(array: jax.Array, axis=-1) -> jax.Array:
    """The nonzero entries of ``array`` along ``axis``, counted in its dtype."""
    return jnp.sum(array != 0, axis=axis).astype(array.dtype)


def _slack(pomdp: POMDP, terms, largest: jax.Array, reward=None) -> jax.Array:
    """A bound on the rounding of one computed backup R(s, a) + gamma sum_s' P(s' | s, a)
    f(s'), where f(s') is itself a sum of ``terms`` products of probabilities and values at
    most ``largest`` in magnitude (0 for a plain expectation): (n + terms + 4) u (|R| +
    gamma largest), n the nonzero successors of a row (``terms_per_row``), |R| ``reward``
    (any shape; default max |R|). Each sum of m products is within m u of its terms'
    magnitudes; the 4 counts the discount's product, the reward's addition, the raise's own
    addition and one u for the second-order terms."""
    mdp = pomdp.mdp
    dtype = mdp.reward.dtype
    row_terms = solvers._terms_per_row(mdp).astype(dtype) + jnp.asarray(terms, dtype)
    reward = jnp.max(jnp.abs(mdp.reward)) if reward is None else reward
    return (row_terms + 4) * _unit(dtype) * (reward + mdp.discount * largest)


def _dot_slack(weights: jax.Array, vectors: jax.Array, mask: jax.Array) -> jax.Array:
    """[] a bound on the rounding of the computed ``weights [S] . vectors[k]`` (``vectors
    [K, S]``, ``mask [K]`` the rows in use): (nonzero weights + 4) u |w|_1 max |vectors|."""
    largest = jnp.max(jnp.where(mask[:, None], jnp.abs(vectors), 0.0))
    total = jnp.sum(jnp.abs(weights))
    return (_nonzeros(weights) + 4) * _unit(weights.dtype) * total * largest


# -- the model through the layout's operations -------------------------------------------
def _chains(pomdp: POMDP) -> Any:
    """The layout restricted to each action, stacked: a chain pytree with a leading [A]
    axis whose ``expect(values [S']) -> [S, 1]``."""
    mdp = pomdp.mdp
    num_states, num_actions = mdp.num_states, mdp.num_actions
    return jax.vmap(lambda a: mdp.transition.restrict(jnp.full((num_states,), a, jnp.int32)))(
        jnp.arange(num_actions)
    )


def _expect(chain: Any, values: jax.Array) -> jax.Array:
    """[S] sum_s' P(s' | s, a) values(s') for the action of ``chain`` (values [S'])."""
    return chain.expect(values)[:, 0]


def _predict(chain: Any, belief: jax.Array) -> jax.Array:
    """[S'] sum_s b(s) P(s' | s, a) for the action of ``chain``: the transpose of
    :func:`_expect`."""
    _, transpose = jax.vjp(lambda values: _expect(chain, values), jnp.zeros_like(belief))
    return transpose(belief)[0]


def _start_values(pomdp: POMDP, upper: bool) -> jax.Array:
    """[] a constant bound on V*: max R / (1 - gamma) (upper) or min R / (1 - gamma) (lower),
    widened to include 0 when a terminal state (value 0) exists, and outward by its
    rounding."""
    mdp = pomdp.mdp
    extreme = jnp.max(mdp.reward) if upper else jnp.min(mdp.reward)
    with_terminal = jnp.maximum(extreme, 0.0) if upper else jnp.minimum(extreme, 0.0)
    extreme = jnp.where(jnp.any(mdp.terminal), with_terminal, extreme)
    start = extreme / (1.0 - mdp.discount)
    outward = 4.0 * _unit(start.dtype) * jnp.abs(start)  # the division's rounding and 1 - gamma's
    return start + outward if upper else start - outward


def _iterate(sweep, start, discount, tol, max_iterations):
    """Runs ``sweep`` (``values -> (new, shift)``: a backup moved outward by ``shift``, a
    bound on its rounding) from ``start`` until gamma / (1 - gamma) ||change|| <= tol or
    ``max_iterations``: (values, iterations, residual, converged).

    The computed sweep is within 2 |shift| of the exact operator H (the shift plus the
    rounding it bounds), so ||V - V*|| <= (gamma ||change|| + 2 max |shift|) / (1 - gamma)
    for H's fixed point V*; ``converged`` says that is at most tol (4 u more for the
    computed change and this arithmetic)."""
    threshold = tol * (1.0 - discount) / jnp.maximum(discount, 1e-30)

    def keep_going(carry):
        _, iteration, residual, _ = carry
        return (residual > threshold) & (iteration < max_iterations)

    def body(carry):
        values, iteration, _, _ = carry
        new, shift = sweep(values)
        return new, iteration + 1, jnp.max(jnp.abs(new - values)), jnp.max(jnp.abs(shift))

    inf = jnp.asarray(jnp.inf, start.dtype)
    first = (start, jnp.zeros((), jnp.int32), inf, jnp.zeros((), start.dtype))
    values, iterations, residual, shift = jax.lax.while_loop(keep_going, body, first)
    error = (discount * residual + 2.0 * shift) / (1.0 - discount)
    return values, iterations, residual, error * (1.0 + 4.0 * _unit(start.dtype)) <= tol


def _bound(pomdp, alpha, iterations, residual, converged, tol, upper: bool) -> Bound:
    num_actions = pomdp.num_actions
    mask = jnp.ones((num_actions,), bool)
    initial = jnp.max(jnp.matmul(alpha, pomdp.initial_belief, precision=HIGHEST))
    slack = _dot_slack(pomdp.initial_belief, alpha, mask)
    return Bound(
        alpha=alpha,
        action=jnp.arange(num_actions, dtype=jnp.int32),
        mask=mask,
        initial=initial + slack if upper else initial - slack,
        discount=pomdp.mdp.discount,
        tol=jnp.asarray(tol, alpha.dtype),
        iterations=iterations,
        residual=residual,
        converged=converged,
    )


def _q_value_bound(pomdp, sweep, tol, max_iterations) -> Bound:
    """The upper :class:`Bound` of ``sweep`` (``q_values [S, A] -> [S, A]``, 0 at terminal
    states) iterated from the constant upper bound: ``alpha [A, S]`` its q-values' columns."""
    mdp = pomdp.mdp
    start = jnp.where(mdp.terminal[:, None], 0.0, _start_values(pomdp, upper=True))
    start = jnp.broadcast_to(start, mdp.reward.shape).astype(mdp.reward.dtype)
    q_values, *rest = _iterate(sweep, start, mdp.discount, tol, max_iterations)
    return _bound(pomdp, q_values.T, *rest, tol, upper=True)


# -- bounds ------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("max_iterations",))
def _qmdp(pomdp: POMDP, tol, max_iterations: int) -> Bound:
    mdp = pomdp.mdp

    def sweep(q_values):  # [S, A]
        values = jnp.where(mdp.terminal, 0.0, jnp.max(q_values, axis=1))
        backed_up = mdp.reward + mdp.discount * mdp.expect(values)
        shift = _slack(pomdp, 0, jnp.max(jnp.abs(values)), jnp.abs(mdp.reward))
        shift = jnp.where(mdp.terminal[:, None], 0.0, shift)
        return jnp.where(mdp.terminal[:, None], 0.0, backed_up + shift), shift

    return _q_value_bound(pomdp, sweep, tol, max_iterations)


def qmdp(pomdp: POMDP, *, tol: float = 1e-6, max_iterations: int = 100_000) -> Bound:
    """The QMDP upper bound (Littman, Cassandra & Kaelbling 1995): the MDP's q-values,
    V(b) <= max_a b . Q*(., a), as if the state became known after one step.

    Value iteration on Q from the constant upper bound max R / (1 - gamma): every sweep is an
    upper bound (the operator is monotone and the start dominates its image).

    Args:
      pomdp: the POMDP (discount < 1).
      tol: stop when gamma / (1 - gamma) times the last change is at most tol
        (``converged``: within tol of the fixed point, rounding included).
      max_iterations: the most sweeps.

    Returns:
      a :class:`Bound` with ``alpha [A, S]`` the q-values' columns.
    """
    _check_pomdp(pomdp, tol)
    return _qmdp(pomdp, tol, max_iterations)


@functools.partial(jax.jit, static_argnames=("max_iterations",))
def _fast_informed_bound(pomdp: POMDP, tol, max_iterations: int) -> Bound:
    mdp = pomdp.mdp
    chains = _chains(pomdp)
    observation = pomdp.observation  # [A, S', O]

    def per_action(chain, observation_a, reward_a, q_values):
        # values[o, a', s'] = O(o | s', a) Q(s', a'), pushed back through P(. | s, a).
        values = observation_a.T[:, None, :] * q_values.T[None]  # [O, A', S']
        flat = values.reshape(-1, values.shape[-1])
        expected = jax.vmap(lambda v: _expect(chain, v))(flat).reshape(values.shape)
        return reward_a + mdp.discount * jnp.sum(jnp.max(expected, axis=1), axis=0)  # [S]

    def sweep(q_values):  # [S, A]
        live = jnp.where(mdp.terminal[:, None], 0.0, q_values)
        backed_up = jax.vmap(per_action, in_axes=(0, 0, 1, None), out_axes=1)(
            chains, observation, mdp.reward, live
        )
        largest = jnp.max(jnp.abs(live))
        shift = _slack(pomdp, pomdp.num_observations, largest, jnp.abs(mdp.reward))
        shift = jnp.where(mdp.terminal[:, None], 0.0, shift)
        return jnp.where(mdp.terminal[:, None], 0.0, backed_up + shift), shift

    return _q_value_bound(pomdp, sweep, tol, max_iterations)


def fast_informed_bound(pomdp: POMDP, *, tol: float = 1e-6, max_iterations: int = 100_000) -> Bound:
    """The fast informed bound (Hauskrecht 2000): the fixed point of

        Q(s, a) = R(s, a) + gamma sum_o max_a' sum_s' P(s' | s, a) O(o | s', a) Q(s', a'),

    an upper bound on V* at least as tight as :func:`qmdp` (it lets the agent see the next
    observation, not the next state). Iterated from max R / (1 - gamma), every sweep is an
    upper bound.

    Returns:
      a :class:`Bound` with ``alpha [A, S]``.
    """
    _check_pomdp(pomdp, tol)
    return _fast_informed_bound(pomdp, tol, max_iterations)


@functools.partial(jax.jit, static_argnames=("max_iterations",))
def _blind_policy_bound(pomdp: POMDP, tol, max_iterations: int) -> Bound:
    mdp = pomdp.mdp
    chains = _chains(pomdp)

    def sweep(alpha):  # [A, S]
        live = jnp.where(mdp.terminal[None], 0.0, alpha)
        expected = jax.vmap(_expect)(chains, live)
        # Each action's own rewards and values: repeating a reaches only alpha[a].
        reward = jnp.max(jnp.abs(mdp.reward.T), axis=1, keepdims=True)
        largest = jnp.max(jnp.abs(live), axis=1, keepdims=True)
        shift = jnp.where(mdp.terminal[None], 0.0, _slack(pomdp, 0, largest, reward))
        backed_up = mdp.reward.T + mdp.discount * expected - shift
        return jnp.where(mdp.terminal[None], 0.0, backed_up), shift

    start = jnp.where(mdp.terminal[None], 0.0, _start_values(pomdp, upper=False))
    start = jnp.broadcast_to(start, mdp.reward.T.shape).astype(mdp.reward.dtype)
    alpha, *rest = _iterate(sweep, start, mdp.discount, tol, max_iterations)
    return _bound(pomdp, alpha, *rest, tol, upper=False)


def blind_policy_bound(pomdp: POMDP, *, tol: float = 1e-6, max_iterations: int = 100_000) -> Bound:
    """The blind-policy lower bound (Hauskrecht 2000): alpha[a] = R(., a) + gamma P_a
    alpha[a], the value of repeating action a whatever is observed. Iterated up from
    min R / (1 - gamma), every sweep is a lower bound, and the set satisfies V <= H V (a
    backup never lowers it), so point-based backups started from it stay lower bounds.

    Returns:
      a :class:`Bound` with ``alpha [A, S]``.
    """
    _check_pomdp(pomdp, tol)
    return _blind_policy_bound(pomdp, tol, max_iterations)


# -- point-based backups -----------------------------------------------------------------
def _successor_joints(pomdp: POMDP, chains: Any, belief: jax.Array) -> jax.Array:
    """[A, O, S'] P(s', o | b, a) = O(o | s', a) sum_s b(s) P(s' | s, a), the unnormalised
    successor beliefs (mass on terminal states dropped: their value is 0)."""
    live = jnp.where(pomdp.mdp.terminal, 0.0, belief)
    predicted = jax.vmap(_predict, in_axes=(0, None))(chains, live)  # [A, S']
    return jnp.swapaxes(predicted[:, :, None] * pomdp.observation, 1, 2)


def point_backup(
    pomdp: POMDP, policy: AlphaVectorPolicy, belief: jax.Array, chains: Any = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The point-based backup of an alpha set at one belief (Pineau et al. 2003):

        alpha_{b, a} = R(., a) + gamma sum_o sum_s' P(s' | ., a) O(o | s', a) alpha_k(s'),
        k = argmax_k sum_s' P(s', o | b, a) alpha_k(s'),

    and the action a maximising b . alpha_{b, a}.

    Args:
      pomdp: the POMDP.
      policy: the alpha set (vectors, actions, mask); at least one slot in use.
      belief: [S] b.
      chains: the layout restricted to each action (computed when None).

    Returns:
      (alpha [S], action [] int32, value [] b . alpha).
    """
    return _backup_with_successors(pomdp, policy, belief, chains)[:3]


def _backup_with_successors(
    pomdp: POMDP, policy: AlphaVectorPolicy, belief: jax.Array, chains: Any = None
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """:func:`point_backup` and the plan it values: (alpha [S], action [] int32, value [],
    successor [O] int32), where alpha = R(., a) + gamma sum_o sum_s' P O
    policy.alpha[successor[o]] exactly: the value of doing ``action``, then on o going on
    with the plan of vector ``successor[o]``."""
    mdp = pomdp.mdp
    chains = _chains(pomdp) if chains is None else chains
    joints = _successor_joints(pomdp, chains, belief)  # [A, O, S']
    scores = jnp.einsum("aot,kt->aok", joints, policy.alpha, precision=HIGHEST)
    best = jnp.argmax(jnp.where(policy.mask, scores, -jnp.inf), axis=-1)  # [A, O]
    chosen = policy.alpha[best]  # [A, O, S']
    combined = jnp.einsum("ato,aot->at", pomdp.observation, chosen, precision=HIGHEST)
    expected = jax.vmap(_expect)(chains, combined)  # [A, S]
    alphas = mdp.reward.T + mdp.discount * expected
    alphas = jnp.where(mdp.terminal[None], 0.0, alphas)
    values = jnp.matmul(alphas, belief, precision=HIGHEST)  # [A]
    action = jnp.argmax(values).astype(jnp.int32)
    return alphas[action], action, values[action], best[action].astype(jnp.int32)


def sawtooth(
    weights: jax.Array, beliefs: jax.Array, values: jax.Array, mask: jax.Array, corners
) -> jax.Array:
    """The sawtooth upper bound (Hauskrecht 2000) at ``weights [S]`` (a belief, or any
    non-negative vector: the bound is positively homogeneous):

        U(w) = w . c + min(0, min_i phi_i (v_i - b_i . c)),
        phi_i = min over s with b_i(s) > 0 of w(s) / b_i(s),

    from upper bounds ``corners [S]`` c at the corners and ``values [N]`` v at ``beliefs
    [N, S]`` (``mask [N]`` the points in use), raised by a bound on its rounding
    (:func:`_sawtooth_parts`)."""
    computed, slack, _ = _sawtooth_parts(weights, beliefs, values, mask, corners)
    return computed + slack


def _sawtooth_parts(weights, beliefs, values, mask, corners):
    """(U [], slack [], lipschitz []): the computed sawtooth value at ``weights`` (as in
    :func:`sawtooth`), a bound on its rounding, and L with |U(w') - U(w)| <= eta L for any
    w' within relative eta of w entrywise.

    With u = eps / 2 and n(x) the nonzero entries of x: w . c is within n(w) u (w . |c|),
    b_i . c within n(b_i) u (b_i . |c|), and phi_i, the difference d_i = v_i - b_i . c and
    the product round once each, so a drop phi_i d_i is within phi_i u (n(b_i) (b_i . |c|)
    + 3 |d_i|); the minimum is within the largest of those, the sum within u |U|. The +1s
    and the spare |d_i| and |U| cover the second-order terms and the raise's own rounding.
    Moving w by relative eta moves w . c by at most eta (w . |c|) and each phi_i by eta
    phi_i, hence L = w . |c| + max_i phi_i (|d_i| + b_i . |c|)."""
    magnitudes = jnp.abs(corners)
    base = jnp.dot(weights, corners, precision=HIGHEST)
    base_size = jnp.dot(weights, magnitudes, precision=HIGHEST)
    support = beliefs > 0
    ratios = jnp.where(support, weights[None] / jnp.where(support, beliefs, 1.0), jnp.inf)
    phi = jnp.min(ratios, axis=-1)  # [N]
    differences = values - jnp.matmul(beliefs, corners, precision=HIGHEST)
    point_sizes = jnp.matmul(beliefs, magnitudes, precision=HIGHEST)  # [N] b_i . |c|
    valid = mask & jnp.isfinite(phi)
    drops = jnp.where(valid, phi * differences, 0.0)
    computed = base + jnp.minimum(0.0, jnp.min(drops))
    point_terms = _nonzeros(beliefs) + 1
    drop_error = phi * (point_terms * point_sizes + 4.0 * jnp.abs(differences))
    drop_error = jnp.max(jnp.where(valid, drop_error, 0.0))
    unit = _unit(weights.dtype)
    slack = unit * ((_nonzeros(weights) + 1) * base_size + drop_error + 2.0 * jnp.abs(computed))
    reach = jnp.where(valid, phi * (jnp.abs(differences) + point_sizes), 0.0)
    return computed, slack, base_size + jnp.max(reach)


def _at_corners(beliefs: jax.Array, corners: jax.Array) -> jax.Array:
    """[K] upper bounds beliefs[k] . c from upper bounds ``corners [S]`` c on V* at the
    corners (``beliefs [K, S]``), raised by the products' rounding, (n(b) + 2) u (b . |c|)."""
    values = jnp.matmul(beliefs, corners, precision=HIGHEST)
    sizes = jnp.matmul(beliefs, jnp.abs(corners), precision=HIGHEST)
    return values + (_nonzeros(beliefs) + 2) * _unit(values.dtype) * sizes


def _upper_backup(pomdp, chains, beliefs, values, mask, corners, belief) -> jax.Array:
    """[] max_a R(b, a) + gamma sum_o U(P(., o | b, a)): the backup of the sawtooth bound
    at ``belief [S]``, itself an upper bound on V*(b), raised by its rounding
    (:func:`_upper_q_values`)."""
    return jnp.max(_upper_q_values(pomdp, chains, beliefs, values, mask, corners, belief)[0])


def _upper_q_values(pomdp, chains, beliefs, values, mask, corners, belief):
    """(q [A], slack [A]): R(b, a) + gamma sum_o U(P(., o | b, a)) each raised by a bound
    on its rounding, ``slack``: upper bounds on the Q-values of ``belief [S]``.

    The weights w_{a, o} = O(o | ., a) sum_s b(s) P(. | s, a) each add at most n(b) nonzero
    products, so they are within relative eta = (n(b) + 2) u of the exact ones, and U moves
    by at most eta L_{a, o} (:func:`_sawtooth_parts`); the sawtooth values are raised for
    their own rounding. b . R(., a) is within n(b) u (b . |R(., a)|); the sum over o adds O
    terms, and the discount and the addition round once each."""
    mdp = pomdp.mdp
    joints = _successor_joints(pomdp, chains, belief)  # [A, O, S']
    flat = joints.reshape(-1, joints.shape[-1])
    parts = jax.vmap(lambda w: _sawtooth_parts(w, beliefs, values, mask, corners))(flat)
    computed, raises, lipschitz = (part.reshape(joints.shape[:2]) for part in parts)  # [A, O]
    future = computed + raises
    live = jnp.where(mdp.terminal, 0.0, belief)
    q_values = jnp.matmul(live, mdp.reward, precision=HIGHEST) + mdp.discount * future.sum(1)
    unit = _unit(q_values.dtype)
    support = _nonzeros(live)
    rewards = jnp.matmul(jnp.abs(live), jnp.abs(mdp.reward), precision=HIGHEST)  # [A]
    weights = (support + 2) * unit * mdp.discount * lipschitz.sum(1)
    sums = (pomdp.num_observations + 1) * unit * mdp.discount * jnp.abs(future).sum(1)
    slack = weights + (support + 1) * unit * rewards + sums + 2.0 * unit * jnp.abs(q_values)
    return q_values + slack, slack


# -- the belief set ----------------------------------------------------------------------
def _insert(beliefs, mask, candidates, valid, threshold, seen=None, now=None):
    """Adds each valid row of ``candidates [M, S]`` (``valid [M]``), in turn, to the belief
    set ``beliefs [K, S]`` (``mask [K]``) when it is farther (L1) than ``threshold`` from
    every belief already in the set, into the first empty slot. With ``seen [K]`` int32 (the
    sweep each row was last on a trial's path) and ``now`` (this sweep), a candidate that
    finds no empty slot replaces the row seen longest ago, unless that row was seen now (the
    rows of this sweep's candidates, matched or added, are kept); row 0 (b_0) is never
    replaced.

    Returns:
      (beliefs, mask, rows [M] int32, seen): the row that holds each candidate (its own, or
      the nearest belief within ``threshold``), or K where it is held by none (not valid, or
      no room); ``seen`` with those rows marked ``now`` (None without ``seen``).
    """
    capacity = beliefs.shape[0]

    def add(index, carry):
        beliefs, mask, rows, seen = carry
        candidate = candidates[index]
        distances = jnp.where(mask, jnp.abs(beliefs - candidate[None]).sum(-1), jnp.inf)
        nearest = jnp.argmin(distances)
        far = distances[nearest] > threshold
        free = jnp.argmin(mask)  # the first empty slot
        room = ~mask[free]
        if seen is not None:
            ages = seen.at[0].set(now)  # b_0 stays
            oldest = jnp.argmin(ages)
            free = jnp.where(room, free, oldest)
            room = room | (ages[oldest] < now)
        take = valid[index] & room & far
        beliefs = beliefs.at[free].set(jnp.where(take, candidate, beliefs[free]))
        row = jnp.where(take, free, jnp.where(valid[index] & ~far, nearest, capacity))
        row = row.astype(jnp.int32)
        if seen is not None:
            seen = seen.at[row].set(now, mode="drop")
        return beliefs, mask.at[free].set(mask[free] | take), rows.at[index].set(row), seen

    rows = jnp.full((candidates.shape[0],), capacity, jnp.int32)
    return jax.lax.fori_loop(0, candidates.shape[0], add, (beliefs, mask, rows, seen))


def _expand(pomdp, chains, beliefs, mask, threshold):
    """PBVI's expansion (Pineau et al. 2003), deterministic: for each belief in the set, of
    its successors b_{a, o} (P(o | b, a) > 0) the one farthest (L1) from the set; each is
    added in turn when it is farther than ``threshold`` from every belief already in the set,
    while room is left. Returns (beliefs, mask)."""

    def farthest_successor(belief):
        joints = _successor_joints(pomdp, chains, belief)  # [A, O, S']
        totals = joints.sum(-1, keepdims=True)
        successors = (joints / jnp.where(totals > 0, totals, 1.0)).reshape(-1, belief.shape[0])
        distances = jnp.abs(successors[:, None] - beliefs[None]).sum(-1)  # [A O, N]
        nearest = jnp.min(jnp.where(mask[None], distances, jnp.inf), axis=1)
        nearest = jnp.where(totals.reshape(-1) > 0, nearest, -jnp.inf)
        return successors[jnp.argmax(nearest)]

    candidates = jax.vmap(farthest_successor)(beliefs)  # [N, S]
    # Only the beliefs held before this expansion have candidates.
    beliefs, mask, *_ = _insert(beliefs, mask, candidates, mask, threshold)
    return beliefs, mask


# -- trials: gap-driven (HSVI, SARSOP) and along a hidden state (FSVI) ----------------
# The point-based solvers' ways to grow the belief set, and the sweeps between two growths.
EXPANSIONS = ("gap", "mdp", "spread")
SWEEPS_PER_EXPANSION = {"gap": 1, "mdp": 1, "spread": 5}
# Trials per exploration (the first greedy, HSVI's), their most steps, and each trial's target
# width at b_0 as a fraction of the gap there (SARSOP's epsilon).
DESCENTS = 1
MAX_DEPTH = 64
TARGET_FRACTION = 0.5


def _descent_step(pomdp, chains, policy, upper_set, belief, width, key, greedy):
    """One step of an HSVI trial (Smith & Simmons 2004) at ``belief [S]``, whose target width
    is ``width`` (the trial's target at b_0 times gamma^-t at depth t): IE-MAX's action (the
    best upper-bound Q), then the observation of the largest weighted excess

        P(o | b, a) (U(b_{a, o}) - L(b_{a, o})) - P(o | b, a) width / gamma

    (``greedy``) or one drawn in proportion to its positive part; U is the sawtooth of
    ``upper_set`` (beliefs, values, mask, corners), L the alpha vectors of ``policy``.

    Returns:
      (next belief [S], go on [] bool): False where b's own excess U(b) - L(b) - width is not
      positive, or no observation's is.
    """
    mdp = pomdp.mdp
    joints = _successor_joints(pomdp, chains, belief)  # [A, O, S']
    num_actions, num_observations, num_states = joints.shape
    # U and L are positively homogeneous: P(o | b, a) U(b_{a, o}) = U(P(., o | b, a)).
    upper = jax.vmap(lambda weights: sawtooth(weights, *upper_set))
    future = upper(joints.reshape(-1, num_states)).reshape(num_actions, num_observations)
    live = jnp.where(mdp.terminal, 0.0, belief)
    q_upper = jnp.matmul(live, mdp.reward, precision=HIGHEST) + mdp.discount * future.sum(1)
    action = jnp.argmax(q_upper)
    here = jnp.minimum(sawtooth(belief, *upper_set), q_upper[action]) - policy.values(belief)
    chosen = joints[action]  # [O, S']
    prob = chosen.sum(-1)  # [O]
    scores = jnp.matmul(chosen, policy.alpha.T, precision=HIGHEST)  # [O, K]
    lower = jnp.max(jnp.where(policy.mask[None], scores, -jnp.inf), axis=1)
    excess = future[action] - lower - prob * (width / mdp.discount)
    excess = jnp.where(prob > 0, excess, -jnp.inf)
    drawn = jax.random.categorical(key, jnp.log(jnp.maximum(excess, 0.0)))
    observed = jnp.where(greedy, jnp.argmax(excess), drawn)
    go = (here > width) & (excess[observed] > 0)
    mass = prob[observed]
    return chosen[observed] / jnp.where(mass > 0, mass, 1.0), go


def _trials(step, initial, extra, key, descents, max_depth):
    """``descents`` (D) trials from ``initial [S]`` (b_0) at once, at most ``max_depth``
    steps each: ``step(beliefs [D, S], extra, keys [D]) -> (next beliefs, extra, go [D]
    bool)`` while any trial goes on (``extra``: a pytree the step carries); a trial that
    stops stays stopped.

    Returns:
      (path [max_depth, D, S] the belief each trial reached at depth t + 1, visited
      [max_depth, D] bool).
    """
    num_states = initial.shape[0]

    def keep_going(carry):
        depth, _, _, alive, *_ = carry
        return (depth < max_depth) & jnp.any(alive)

    def body(carry):
        depth, current, extra, alive, path, visited = carry
        keys = jax.random.split(jax.random.fold_in(key, depth), descents)
        after, extra, go = step(current, extra, keys)
        go = go & alive
        path = path.at[depth].set(after)
        visited = visited.at[depth].set(go)
        current = jnp.where(go[:, None], after, current)
        return depth + 1, current, extra, go, path, visited

    start = (
        jnp.zeros((), jnp.int32),
        jnp.broadcast_to(initial, (descents, num_states)),
        extra,
        jnp.ones((descents,), bool),
        jnp.zeros((max_depth, descents, num_states), initial.dtype),
        jnp.zeros((max_depth, descents), bool),
    )
    *_, path, visited = jax.lax.while_loop(keep_going, body, start)
    return path, visited


def _descend(pomdp, chains, policy, upper_set, initial, target, key, descents, max_depth):
    """``descents`` HSVI trials from ``initial [S]`` (b_0) at once (:func:`_trials`), each
    step :func:`_descent_step` with target width ``target`` at b_0: the first greedy in the
    observation (HSVI's), the others drawing it. Returns (path, visited) as
    :func:`_trials`."""
    greedy = jnp.arange(descents) == 0
    step = jax.vmap(
        lambda belief, width, key, greedy: _descent_step(
            pomdp, chains, policy, upper_set, belief, width, key, greedy
        ),
        in_axes=(0, None, 0, 0),
    )

    def deeper(current, width, keys):
        after, go = step(current, width, keys, greedy)
        return after, width / pomdp.mdp.discount, go

    target = jnp.asarray(target, initial.dtype)
    return _trials(deeper, initial, target, key, descents, max_depth)


def _simulated_step(pomdp, chains, q_values, belief, state, key, threshold):
    """One step of an FSVI trial (Shani, Brafman & Shimony 2007) at ``belief [S]`` with the
    hidden state ``state``: the action best for that state under the MDP's ``q_values
    [A, S]``, the state's successor and its observation drawn from the model, the belief
    updated by the two.

    Returns:
      (next belief [S], next state [] int32, go on [] bool): False where the state was
      terminal or the belief stays within ``threshold`` (L1) of where it was.
    """
    terminal = pomdp.mdp.terminal
    action = jnp.argmax(q_values[:, state])
    chain = jax.tree.map(lambda leaf: leaf[action], chains)
    state_key, observation_key = jax.random.split(key)
    moved = _predict(chain, jax.nn.one_hot(state, belief.shape[0], dtype=belief.dtype))
    next_state = jax.random.categorical(state_key, jnp.log(moved)).astype(jnp.int32)
    sensed = pomdp.observation[action, next_state]  # [O]
    observation = jax.random.categorical(observation_key, jnp.log(sensed))
    joint = _predict(chain, jnp.where(terminal, 0.0, belief))
    joint = joint * pomdp.observation[action, :, observation]
    mass = joint.sum()
    after = joint / jnp.where(mass > 0, mass, 1.0)
    go = ~terminal[state] & (mass > 0) & (jnp.abs(after - belief).sum() > threshold)
    return after, next_state, go


def _simulate(pomdp, chains, q_values, initial, key, descents, max_depth, threshold):
    """``descents`` FSVI trials from ``initial [S]`` (b_0) at once (:func:`_trials`), each
    from its own hidden state drawn from b_0, each step :func:`_simulated_step`. Returns
    (path, visited) as :func:`_trials`."""
    start_key, key = jax.random.split(key)
    states = jax.random.categorical(start_key, jnp.log(initial), shape=(descents,))
    step = jax.vmap(
        lambda belief, state, key: _simulated_step(
            pomdp, chains, q_values, belief, state, key, threshold
        )
    )
    return _trials(step, initial, states.astype(jnp.int32), key, descents, max_depth)


def _back_up_along(pomdp, chains, beliefs, values, mask, corners, rows):
    """[K] ``values`` after backing up the sawtooth bound at the rows ``rows [H, D]`` of the
    belief set (K: none), the deepest first (HSVI's update on a trial's way back), then at
    row 0 (b_0); each backup is kept where it lowers the value, an upper bound on V* at the
    row's belief while the values and ``corners`` are."""
    capacity = beliefs.shape[0]
    used = jnp.any(rows < capacity, axis=1)  # [H]
    depth = jnp.max(jnp.where(used, jnp.arange(rows.shape[0]) + 1, 0))

    def back_up(values, at):
        backup = functools.partial(_upper_backup, pomdp, chains, beliefs, values, mask, corners)
        new = jax.vmap(backup)(beliefs[jnp.minimum(at, capacity - 1)])
        return values.at[at].min(new, mode="drop")

    values = jax.lax.fori_loop(0, depth, lambda i, v: back_up(v, rows[depth - 1 - i]), values)
    return back_up(values, jnp.zeros((1,), jnp.int32))


# -- finite-state controllers ------------------------------------------------------------
# The vectors the solvers keep for the controller, in multiples of max_beliefs.
PLAN_MEMORY = 16
# Sweeps without a narrower bracket after which a controller's evaluation stops.
STALLED_SWEEPS = 32
# The bound on the evaluation's rounding per node: the most sweeps, and the relative change
# under which they stop (each sweep's bound holds).
NODE_ROUNDING_SWEEPS = 10_000
NODE_ROUNDING_CHANGE = 1e-3
# The stamp of a link to a blind node (always in the controller).
BLIND_STAMP = -2


@pytree_dataclass
class _Origin:
    """Where one sweep's K vectors come from: vector k is a fresh backup, doing its action
    and then, on o, going on with the previous sweep's vector ``previous[k, o]``; or a copy of
    the previous sweep's vector ``copied[k]`` (the backup did not beat it there).

    Attributes:
      fresh: [K] bool.
      previous: [K, O] int32 (for a fresh vector).
      copied: [K] int32 (for a copy).
    """

    fresh: jax.Array
    previous: jax.Array
    copied: jax.Array


@pytree_dataclass
class _Pool:
    """The M vectors that the plans of the solver's vectors go through, each with its plan:
    node m does ``action[m]``, then on o goes on with node ``successor[m, o]`` (a node of
    the pool, or M + a: the node repeating action a), so alpha[m] is exactly its plan's value
    while its links hold. A link holds while its node is the one it was: ``stamp[m, o]`` is
    the ``created`` of that slot when the link was made (``BLIND_STAMP`` for a blind node);
    a slot reused for a newer vector breaks the links to it.

    Attributes:
      alpha: [M, S]; action, points: [M] int32 (points: the belief, a row of the belief
        set, the vector was backed up at).
      successor, stamp: [M, O] int32.
      created: [M] int32 the sweep each slot's vector was made in (-1: empty).
    """

    alpha: jax.Array
    action: jax.Array
    points: jax.Array
    successor: jax.Array
    stamp: jax.Array
    created: jax.Array


def _initial_pool(policy: AlphaVectorPolicy, size: int, num_observations: int) -> _Pool:
    """The pool of ``size`` slots holding the start vectors (``policy``: the blind vectors,
    vector k repeating ``policy.action[k]``, in the slot k), made in sweep 0 at belief 0."""
    capacity = policy.alpha.shape[0]
    blind = jnp.broadcast_to((size + policy.action)[:, None], (capacity, num_observations))

    def slots(values, fill):
        empty = jnp.full((size, *values.shape[1:]), fill, values.dtype)
        return empty.at[:capacity].set(values)

    return _Pool(
        alpha=slots(policy.alpha, 0),
        action=slots(policy.action, 0),
        points=jnp.zeros((size,), jnp.int32),
        successor=slots(blind.astype(jnp.int32), 0),
        stamp=jnp.full((size, num_observations), BLIND_STAMP, jnp.int32),
        created=slots(jnp.where(policy.mask, 0, -1).astype(jnp.int32), -1),
    )


def _holding(pool: _Pool) -> jax.Array:
    """[M, O] bool, the links of the pool that still hold."""
    size = pool.created.shape[0]
    inside = pool.successor < size
    made = jnp.where(inside, pool.created[jnp.where(inside, pool.successor, 0)], BLIND_STAMP)
    return made == pool.stamp


def _reachable(pool: _Pool, roots: jax.Array) -> jax.Array:
    """[M] bool, the nodes that ``roots [M]`` lead to through links that hold (roots
    included)."""
    size = roots.shape[0]
    links = _holding(pool) & (pool.successor < size)

    def spread(state):
        reached, _ = state
        targets = jnp.where(links & reached[:, None], pool.successor, size).reshape(-1)
        grown = reached.at[targets].set(True, mode="drop")
        return grown, jnp.any(grown != reached)

    reached, _ = jax.lax.while_loop(lambda state: state[1], spread, (roots, jnp.ones((), bool)))
    return reached


def _record(pool, current, previous_mask, policy, points, origin, sweep):
    """The pool after sweep ``sweep`` made ``policy`` (its vectors' ``points`` and
    ``origin``) from the previous vectors, held in the nodes ``current [K]``
    (``previous_mask [K]`` those in use). A fresh vector takes a slot that no plan of the
    previous vectors goes through, else the oldest slot that is not a previous vector (room
    is left: M >= 2 K); its links go to the previous vectors' nodes. A copy is its original's
    node. Returns (pool, current [K]: the nodes of the new vectors)."""
    size = pool.created.shape[0]
    roots = jnp.zeros((size,), bool).at[current].max(previous_mask)
    needed = _reachable(pool, roots)
    order = jnp.lexsort((pool.created, needed.astype(jnp.int32) + roots.astype(jnp.int32)))
    fresh = origin.fresh & policy.mask
    slot = jnp.where(fresh, order[jnp.cumsum(fresh) - 1], size)  # size: not written
    successor = current[origin.previous]  # [K, O]
    pool = _Pool(
        alpha=pool.alpha.at[slot].set(policy.alpha, mode="drop"),
        action=pool.action.at[slot].set(policy.action, mode="drop"),
        points=pool.points.at[slot].set(points, mode="drop"),
        successor=pool.successor.at[slot].set(successor, mode="drop"),
        stamp=pool.stamp.at[slot].set(pool.created[successor], mode="drop"),
        created=pool.created.at[slot].set(sweep, mode="drop"),
    )
    return pool, jnp.where(fresh, slot, current[origin.copied]).astype(jnp.int32)


def _successor_table(pomdp, chains, beliefs, scores, mask, chunk) -> jax.Array:
    """[K, A, O] int32: for a node doing a that was backed up at ``beliefs[i]`` (``beliefs
    [K, S]``), on o, the candidate c (``scores [C, S]``, ``mask [C]`` the candidates in use)
    maximising scores[c] . P(., o | b_i, a) (the point-based backup's choice), or
    scores[c] . P(. | b_i, a) where o has probability 0 under (b_i, a)."""

    def per_belief(belief):
        joints = _successor_joints(pomdp, chains, belief)  # [A, O, S']
        predicted = jnp.sum(joints, axis=1, keepdims=True)
        seen = jnp.sum(joints, axis=2, keepdims=True) > 0
        weights = jnp.where(seen, joints, predicted)
        values = jnp.einsum("aot,ct->aoc", weights, scores, precision=HIGHEST)
        return jnp.argmax(jnp.where(mask, values, -jnp.inf), axis=-1).astype(jnp.int32)

    return jax.lax.map(per_belief, beliefs, batch_size=chunk)


def _evaluate_nodes(pomdp, chains, start, action, successor, mask, tol, max_iterations):
    """The values of a finite-state controller, by iterating its exact evaluation operator

        v_n(s) <- R(s, a_n) + gamma sum_s' P(s' | s, a_n) sum_o O(o | s', a_n) v_succ(n, o)(s')

    (0 on terminal states and unused nodes) from ``start [N, S]`` until the bracket below is
    at most ``tol`` wide, or has not narrowed for ``STALLED_SWEEPS`` sweeps (in exact
    arithmetic it narrows by gamma every sweep: a stall is rounding's floor, wider than
    ``tol`` in float32 for large values), or ``max_iterations`` (at least one sweep).

    With T the operator and v* its fixed point (the controller's values), v* - v_m =
    (I - gamma M)^-1 (gamma M (v_m - v_(m-1)) - e) for the computed v_m = T v_(m-1) + e,
    where M is the controller's (node, state) transition matrix and |e| <= delta the
    sweep's rounding (:func:`_slack`); (I - gamma M)^-1 gamma M is non-negative with row sums
    gamma / (1 - gamma), so v_m + c min(0, min d) - r <= v* <= v_m + c max(0, max d) + r
    entrywise, with d = v_m - v_(m-1), c = gamma / (1 - gamma) and r = delta / (1 - gamma)
    at most (per node: :func:`_node_rounding`).

    Returns:
      (lower [N, S] = v_m + c min(0, min d) - r, width [] = c (max(0, max d) -
      min(0, min d)) + 2 max r, r [N] (:func:`_node_rounding`), sweeps [] int32).
    """
    mdp = pomdp.mdp
    discount = mdp.discount
    observation = jnp.swapaxes(pomdp.observation, 1, 2)  # [A, O, S']
    reward = mdp.reward.T[action]  # [N, S]
    rows = jnp.arange(action.shape[0])
    live = mask[:, None] & ~mdp.terminal[None]
    scale = discount / (1.0 - discount)

    def sweep(values):  # [N, S]
        # A product and a sum over O, which XLA fuses with the gathers of the successors'
        # rows and of each node's observation rows (from the small [A, O, S'] table, not an
        # [N, O, S'] copy); as a dot it would be N S dots of length O.
        combined = jnp.sum(observation[action] * values[successor], axis=1)  # [N, S']
        per_action = jax.vmap(lambda chain: jax.vmap(lambda c: _expect(chain, c))(combined))
        expected = per_action(chains)[action, rows]  # [N, S]
        return jnp.where(live, reward + discount * expected, 0.0)

    def keep_going(carry):
        _, iteration, rise, fall, _, stalled = carry
        wide = scale * (rise - fall) > tol
        going = wide & (iteration < max_iterations) & (stalled < STALLED_SWEEPS)
        return (iteration == 0) | going

    def body(carry):
        values, iteration, _, _, narrowest, stalled = carry
        new = sweep(values)
        change = new - values
        rise = jnp.maximum(jnp.max(change), 0.0)
        fall = jnp.minimum(jnp.min(change), 0.0)
        width = rise - fall
        stalled = jnp.where(width < narrowest, 0, stalled + 1)
        return new, iteration + 1, rise, fall, jnp.minimum(width, narrowest), stalled

    zero = jnp.zeros((), start.dtype)
    start = jnp.where(live, start, 0.0)
    first = (start, jnp.zeros((), jnp.int32), zero, zero, jnp.asarray(jnp.inf, start.dtype))
    values, iterations, rise, fall, _, _ = jax.lax.while_loop(
        keep_going, body, (*first, jnp.zeros((), jnp.int32))
    )
    rounding = _node_rounding(pomdp, reward, values, rise - fall, successor, mask)
    # 4 u more for d's rounding and the bracket's own arithmetic.
    largest = jnp.max(jnp.abs(values), axis=1) + rise - fall
    rounding = rounding + 4.0 * _unit(values.dtype) * (largest + scale * (rise - fall))
    rounding = jnp.where(mask, rounding, 0.0)
    lower = values + scale * fall - rounding[:, None]
    return lower, scale * (rise - fall) + 2.0 * jnp.max(rounding), rounding, iterations


def _node_rounding(pomdp, reward, values, change, successor, mask) -> jax.Array:
    """[N] r(n): how far the rounding of the evaluation's sweeps can move the bracket of
    node n's values (:func:`_evaluate_nodes`), each way.

    A computed sweep is within delta(n) (:func:`_slack`, with node n's rewards and the
    largest |value| of its successors) of the exact one at node n, and (I - gamma M)^-1
    carries delta along the controller's links: r = delta + gamma max_o r(successor(n, o))
    bounds it. Iterated from the constant max delta / (1 - gamma) (above the fixed point,
    and the map is monotone), every iterate is a bound; the loop stops once one changes
    r by at most ``NODE_ROUNDING_CHANGE`` of its largest entry. Nodes whose plans stay among
    small values keep a small r where a blind node's large values would not."""
    discount = pomdp.mdp.discount
    magnitude = jnp.max(jnp.abs(values), axis=1) + change  # [N], v_(m-1)'s too
    successors = jnp.max(magnitude[successor], axis=1)
    node_reward = jnp.max(jnp.abs(reward), axis=1)
    delta = jnp.where(mask, _slack(pomdp, pomdp.num_observations, successors, node_reward), 0)

    def keep_going(carry):
        _, moved, iteration = carry
        return moved & (iteration < NODE_ROUNDING_SWEEPS)

    def body(carry):
        bound, _, iteration = carry
        new = delta + discount * jnp.max(bound[successor], axis=1)
        moved = jnp.max(bound - new) > NODE_ROUNDING_CHANGE * jnp.max(new)
        return jnp.minimum(bound, new), moved, iteration + 1

    start = jnp.full_like(delta, jnp.max(delta) / (1.0 - discount))
    bound, *_ = jax.lax.while_loop(keep_going, body, (start, jnp.ones((), bool), 0))
    return bound


def _embed(controller: FiniteStateController, ids, num_nodes: int, filler) -> FiniteStateController:
    """``controller`` with its used node n renumbered ``ids[n]`` among ``num_nodes`` nodes
    (nodes sharing an id are the same node); the others unused (value 0, action 0,
    successors the node ``filler``)."""
    ids = jnp.where(controller.mask, ids, num_nodes)  # unused nodes: not written

    def scatter(values, fill):
        empty = jnp.full((num_nodes, *values.shape[1:]), fill, values.dtype)
        return empty.at[ids].set(values, mode="drop")

    return controller.replace(
        node_values=scatter(controller.node_values, 0),
        rounding=scatter(controller.rounding, 0),
        action=scatter(controller.action, 0),
        successor=scatter(ids[controller.successor], filler),
        mask=scatter(controller.mask, False),
    )


# Jitted: the loop traces it twice (its result's shapes, then the call), and both solvers of
# the same sizes build the same controller, so they share one trace.
@functools.partial(jax.jit, static_argnames=("max_iterations", "chunk"))
def _controller(pomdp, chains, pool, current, policy, beliefs, blind, tol, max_iterations, chunk):
    """The finite-state controller of the solver's vectors (``policy``, held in the pool's
    nodes ``current [K]``), the best at b_0 of four, each evaluated (:func:`_evaluate_nodes`):

    - the pool's: a node per vector of the pool and, after them, one per action repeating it
      (``blind``'s vectors, node M + a). A node follows its plan's links that hold, so a
      vector whose plan is held whole is worth exactly its value; on an observation whose
      link broke, it goes to the node, among the current vectors and the blind ones, best
      at the successor of the belief it was backed up at (:func:`_successor_table`, scored
      by the vectors);
    - the same with those choices made again by the first's node values (one step of
      policy improvement at the beliefs);
    - the current vectors and the blind nodes alone, every successor chosen at the
      successor beliefs (by the vectors, then again by that controller's values),
      renumbered into the pool's nodes."""
    size, num_actions = pool.created.shape[0], pomdp.num_actions
    num_nodes = size + num_actions
    blind_ids = size + jnp.arange(num_actions, dtype=jnp.int32)
    capacity = current.shape[0]
    # The candidates for a chosen successor: the current vectors, then the blind nodes.
    ids = jnp.concatenate([current, blind_ids])
    blind_alpha = blind.alpha.astype(policy.alpha.dtype)
    blind_action = jnp.arange(num_actions, dtype=jnp.int32)
    blind_mask = jnp.ones((num_actions,), bool)
    compact_alpha = jnp.concatenate([policy.alpha, blind_alpha])
    compact_action = jnp.concatenate([policy.action, blind_action])
    compact_mask = jnp.concatenate([policy.mask, blind_mask])
    node_alpha = jnp.concatenate([pool.alpha, blind_alpha])
    node_action = jnp.concatenate([pool.action, blind_action])
    node_mask = jnp.concatenate([pool.created >= 0, blind_mask])
    holding = _holding(pool)

    def table(scores):  # [K, A, O] candidate indices, chosen by scores [K + A, S]
        return _successor_table(pomdp, chains, beliefs, scores, compact_mask, chunk)

    def evaluate(start, action, successor, mask):
        values, width, rounding, iterations = _evaluate_nodes(
            pomdp, chains, start, action, successor, mask, tol, max_iterations
        )
        return FiniteStateController(values, action, successor, mask, width, rounding, iterations)

    def alone(chosen):  # the current vectors and the blind nodes, successors from chosen
        repeat = capacity + blind_action
        successor = jnp.concatenate(
            [
                chosen[current_points, policy.action],
                jnp.broadcast_to(repeat[:, None], (num_actions, chosen.shape[-1])),
            ]
        )
        return evaluate(compact_alpha, compact_action, successor, compact_mask)

    def pooled(chosen):  # the pool's vectors, along their links where they hold
        chosen = ids[chosen[pool.points, pool.action]]
        successor = jnp.where(holding, pool.successor, chosen)
        repeat = jnp.broadcast_to(blind_ids[:, None], (num_actions, successor.shape[-1]))
        return evaluate(node_alpha, node_action, jnp.concatenate([successor, repeat]), node_mask)

    current_points = pool.points[current]
    by_vectors = table(compact_alpha)
    first = pooled(by_vectors)
    improved = pooled(table(first.node_values[ids]))
    small = alone(by_vectors)
    small_improved = alone(table(small.node_values))
    options = [
        first,
        improved,
        *(_embed(c, ids, num_nodes, blind_ids[0]) for c in (small, small_improved)),
    ]
    best = options[0]
    for option in options[1:]:
        better = option.values(pomdp.initial_belief) > best.values(pomdp.initial_belief)
        best = jax.tree.map(lambda a, b, better=better: jnp.where(better, a, b), option, best)
    return best


# -- the point-based solvers -------------------------------------------------------------
_EPOCH = time.monotonic()


def _milliseconds(after: jax.Array) -> jax.Array:
    """uint32 milliseconds on the host's monotonic clock, modulo 2^32, in the shape of
    ``after``: a time limit's clock (the uint32 difference of two readings is the time
    between them, wrapping included, up to 49 days). A host callback of ``after`` (a loop's
    count): it reads the clock once that is computed, and inside a loop at every iteration,
    where a callback of nothing could be hoisted out; a pure callback, so it runs in vmapped
    loops, where effects are not allowed."""

    def read(after):
        now = int((time.monotonic() - _EPOCH) * 1000) % 2**32
        return np.full(np.shape(after), now, np.uint32)

    shape = jax.ShapeDtypeStruct(jnp.shape(after), jnp.uint32)
    return jax.pure_callback(read, shape, after, vmap_method="broadcast_all")


def _sweep_pbvi(pomdp, chains, policy, points, beliefs, belief_mask, key, chunk):
    """PBVI's sweep: one backup per belief, kept where it beats the old set there. Returns
    (policy, points [K]: the belief each vector was backed up at, :class:`_Origin`)."""
    del key
    backed = jax.lax.map(
        lambda b: _backup_with_successors(pomdp, policy, b, chains), beliefs, batch_size=chunk
    )
    alpha, action, value, successor = backed
    old_scores = jnp.matmul(beliefs, policy.alpha.T, precision=HIGHEST)  # [N, K]
    old_scores = jnp.where(policy.mask[None], old_scores, -jnp.inf)
    old_best = jnp.argmax(old_scores, axis=1)
    keep_old = jnp.max(old_scores, axis=1) > value
    alpha = jnp.where(keep_old[:, None], policy.alpha[old_best], alpha)
    action = jnp.where(keep_old, policy.action[old_best], action)
    points = jnp.where(keep_old, points[old_best], jnp.arange(beliefs.shape[0], dtype=jnp.int32))
    origin = _Origin(fresh=~keep_old, previous=successor, copied=old_best.astype(jnp.int32))
    return AlphaVectorPolicy(alpha, action.astype(jnp.int32), belief_mask), points, origin


def _sweep_perseus(pomdp, chains, policy, points, beliefs, belief_mask, key, chunk):
    """Perseus's sweep (Spaan & Vlassis 2005): back up beliefs in random order, each not yet
    improved by an earlier one, until every belief's value is at least its old value.
    Returns (policy, points [K], origin), as :func:`_sweep_pbvi`."""
    backed_alpha, backed_action, backed_value, backed_successor = jax.lax.map(
        lambda b: _backup_with_successors(pomdp, policy, b, chains), beliefs, batch_size=chunk
    )
    old_scores = jnp.matmul(beliefs, policy.alpha.T, precision=HIGHEST)
    old_scores = jnp.where(policy.mask[None], old_scores, -jnp.inf)
    old_values = jnp.max(old_scores, axis=1)
    old_best = jnp.argmax(old_scores, axis=1)
    priority = jax.random.uniform(key, belief_mask.shape)
    capacity = beliefs.shape[0]

    def pending(carry):
        *_, improved, count = carry
        return jnp.any(belief_mask & ~improved) & (count < capacity)

    def pick(carry):
        alpha, action, mask, new_points, origin, improved, count = carry
        chosen = jnp.argmin(jnp.where(belief_mask & ~improved, priority, jnp.inf))
        better = backed_value[chosen] >= old_values[chosen]
        vector = jnp.where(better, backed_alpha[chosen], policy.alpha[old_best[chosen]])
        first = jnp.where(better, backed_action[chosen], policy.action[old_best[chosen]])
        point = jnp.where(better, chosen, points[old_best[chosen]])
        new_values = jnp.matmul(beliefs, vector, precision=HIGHEST)
        improved = improved | (new_values >= old_values)
        improved = improved.at[chosen].set(True)
        origin = _Origin(
            fresh=origin.fresh.at[count].set(better),
            previous=origin.previous.at[count].set(backed_successor[chosen]),
            copied=origin.copied.at[count].set(old_best[chosen].astype(jnp.int32)),
        )
        return (
            alpha.at[count].set(vector),
            action.at[count].set(first.astype(jnp.int32)),
            mask.at[count].set(True),
            new_points.at[count].set(point.astype(new_points.dtype)),
            origin,
            improved,
            count + 1,
        )

    empty = (
        jnp.zeros_like(policy.alpha),
        jnp.zeros_like(policy.action),
        jnp.zeros_like(policy.mask),
        jnp.zeros_like(points),
        _Origin(
            fresh=jnp.zeros_like(policy.mask),
            previous=jnp.zeros_like(backed_successor),
            copied=jnp.zeros_like(policy.action),
        ),
        ~belief_mask,
        jnp.zeros((), jnp.int32),
    )
    alpha, action, mask, points, origin, _, _ = jax.lax.while_loop(pending, pick, empty)
    return AlphaVectorPolicy(alpha, action, mask), points, origin


_SWEEPS = {"pbvi": _sweep_pbvi, "perseus": _sweep_perseus}


def _every(period: int, sweep, update, current):
    """``update()`` on the sweeps that are multiples of ``period`` (static; 0: never), else
    ``current``: a period of 1 runs it without a conditional."""
    if period == 0:
        return current
    if period == 1:
        return update()
    return jax.lax.cond(sweep % period == 0, update, lambda: current)


@functools.partial(
    jax.jit,
    static_argnames=(
        "method",
        "expansion",
        "max_beliefs",
        "max_iterations",
        "sweeps_per_expansion",
        "corner_every",
        "upper_every",
        "chunk",
        "bound_iterations",
        "plan_memory",
        "descents",
        "max_depth",
        "progress_every",
        "timed",
    ),
)
def _point_based(
    pomdp,
    key,
    tol,
    target_fraction,
    time_limit,
    *,
    method: str,
    expansion: str,
    max_beliefs: int,
    max_iterations: int,
    sweeps_per_expansion: int,
    corner_every: int,
    upper_every: int,
    chunk: int,
    bound_iterations: int,
    plan_memory: int,
    descents: int,
    max_depth: int,
    progress_every: int | None,
    timed: bool,
):
    mdp = pomdp.mdp
    num_states = mdp.num_states
    chains = _chains(pomdp)
    blind = _blind_policy_bound(pomdp, tol, bound_iterations)
    informed = _fast_informed_bound(pomdp, tol, bound_iterations)
    corners = jnp.max(informed.alpha, axis=0)  # [S]
    if expansion == "mdp":  # the underlying MDP's q-values, whose actions FSVI's trials take
        q_mdp = _qmdp(pomdp, tol, bound_iterations).alpha  # [A, S]
    initial = pomdp.initial_belief
    beliefs = jnp.zeros((max_beliefs, num_states), initial.dtype).at[0].set(initial)
    belief_mask = jnp.zeros((max_beliefs,), bool).at[0].set(True)
    slots = jnp.arange(max_beliefs) < blind.alpha.shape[0]
    alpha = jnp.zeros((max_beliefs, num_states), initial.dtype)
    alpha = alpha.at[: min(max_beliefs, blind.alpha.shape[0])].set(blind.alpha[:max_beliefs])
    action = jnp.where(slots, jnp.arange(max_beliefs) % mdp.num_actions, 0).astype(jnp.int32)
    policy = AlphaVectorPolicy(alpha, action, slots)
    pool = _initial_pool(policy, plan_memory * max_beliefs, pomdp.num_observations)
    current = jnp.arange(max_beliefs, dtype=jnp.int32)  # the pool's nodes of the vectors
    upper_values = _at_corners(beliefs, corners)
    identity = jnp.eye(num_states, dtype=initial.dtype)
    sweep_lower = _SWEEPS[method]

    def bounds_at_start(policy, beliefs, belief_mask, upper_values, corners):
        lower = policy.values(initial)
        upper = sawtooth(initial, beliefs, upper_values, belief_mask, corners)
        return lower, upper

    def spread(beliefs, belief_mask, upper_values, seen, corners, policy, key, now):
        del policy, key, now
        grown, grown_mask = _expand(pomdp, chains, beliefs, belief_mask, 1e-6)
        added = grown_mask & ~belief_mask
        new_upper = _at_corners(grown, corners)
        upper_values = jnp.where(added, new_upper, upper_values)
        return grown, grown_mask, upper_values, seen, jnp.any(added)

    def descend(beliefs, belief_mask, upper_values, seen, corners, policy, key, now):
        upper_set = (beliefs, upper_values, belief_mask, corners)
        if expansion == "mdp":
            path, visited = _simulate(pomdp, chains, q_mdp, initial, key, descents, max_depth, 1e-6)
        else:
            gap = sawtooth(initial, *upper_set) - policy.values(initial)
            target = jnp.maximum(tol, target_fraction * gap)
            path, visited = _descend(
                pomdp, chains, policy, upper_set, initial, target, key, descents, max_depth
            )
        candidates, valid = path.reshape(-1, num_states), visited.reshape(-1)
        grown, grown_mask, rows, seen = _insert(
            beliefs, belief_mask, candidates, valid, 1e-6, seen, now
        )
        written = jnp.any(grown != beliefs, axis=-1)  # new rows and replaced ones
        # A written row starts at the sawtooth of the set before, at the candidate it now
        # holds: an upper bound on V* there. Only the candidates' values are computed.
        held = jnp.minimum(rows, max_beliefs - 1)
        wrote = written[held] & jnp.all(grown[held] == candidates, axis=-1) & (rows < max_beliefs)
        start = jax.lax.map(
            lambda b: sawtooth(b, *upper_set), candidates, batch_size=sawtooth_chunk
        )
        upper_values = upper_values.at[jnp.where(wrote, rows, max_beliefs)].set(start, mode="drop")
        upper_values = _back_up_along(
            pomdp, chains, grown, upper_values, grown_mask, corners, rows.reshape(visited.shape)
        )
        return grown, grown_mask, upper_values, seen, jnp.any(written)

    grow = spread if expansion == "spread" else descend
    # The sawtooth's intermediates are K times larger than a lower backup's: [A O, K, S] per
    # upper backup, [K, S] per sawtooth value. Batches of them stay near BATCH_ENTRIES.
    successors = pomdp.num_actions * pomdp.num_observations
    capacity_entries = max_beliefs * num_states
    upper_chunk = max(1, min(chunk, BATCH_ENTRIES // (successors * capacity_entries)))
    sawtooth_chunk = max(1, min(max_beliefs, BATCH_ENTRIES // capacity_entries))

    def body(carry):
        policy, points, beliefs, belief_mask, upper_values, corners, key = carry[:7]
        iteration, backups, expansions, pool, current, seen = carry[9:]
        key, sweep_key = jax.random.split(key)
        explore_key = jax.random.fold_in(sweep_key, 1)
        previous_mask = policy.mask
        policy, points, origin = sweep_lower(
            pomdp, chains, policy, points, beliefs, belief_mask, sweep_key, chunk
        )
        pool, current = _record(pool, current, previous_mask, policy, points, origin, iteration + 1)
        backup_upper = functools.partial(
            _upper_backup, pomdp, chains, beliefs, upper_values, belief_mask, corners
        )
        upper_values = _every(
            upper_every,
            iteration + 1,
            lambda: jnp.where(
                belief_mask,
                jnp.minimum(
                    upper_values, jax.lax.map(backup_upper, beliefs, batch_size=upper_chunk)
                ),
                upper_values,
            ),
            upper_values,
        )
        corners = _every(
            corner_every,
            iteration + 1,
            lambda: jnp.minimum(
                corners, jax.lax.map(backup_upper, identity, batch_size=upper_chunk)
            ),
            corners,
        )
        backups = backups + jnp.sum(belief_mask).astype(jnp.int32)
        due = (iteration + 1) % sweeps_per_expansion == 0
        if expansion == "spread":  # trials go on in a full set (they replace rows)
            due = due & ~jnp.all(belief_mask)
        beliefs, belief_mask, upper_values, seen, added = jax.lax.cond(
            due,
            grow,
            lambda *args: (*args[:4], jnp.zeros((), bool)),
            beliefs,
            belief_mask,
            upper_values,
            seen,
            corners,
            policy,
            explore_key,
            iteration + 1,
        )
        expansions = expansions + added.astype(jnp.int32)
        lower, upper = bounds_at_start(policy, beliefs, belief_mask, upper_values, corners)
        if progress_every is not None:
            report(iteration + 1, max_iterations)
        state = (policy, points, beliefs, belief_mask, upper_values, corners, key, lower, upper)
        return (*state, iteration + 1, backups, expansions, pool, current, seen)

    def certify(carry):
        policy, beliefs, pool, current = carry[0], carry[2], carry[12], carry[13]
        return _controller(
            pomdp, chains, pool, current, policy, beliefs, blind, tol / 4, bound_iterations, chunk
        )

    def sweeps_then_certify(outer):
        # Sweep until the vectors' gap at b_0 is within tol (after at least
        # sweeps_per_expansion more sweeps on a second pass: the vectors' gap already was),
        # then build and evaluate the controller; again while its gap is wider than tol.
        carry, _, first, _ = outer
        least = jnp.where(first, 0, carry[9] + sweeps_per_expansion)

        def keep_going(carry):
            lower, upper, iteration = carry[7:10]
            going = ((upper - lower > tol) | (iteration < least)) & (iteration < max_iterations)
            return going & in_time(iteration)

        carry = jax.lax.while_loop(keep_going, body, carry)
        controller = certify(carry)
        return carry, controller, jnp.zeros((), bool), rounding_at_start(carry, controller)

    def rounding_at_start(carry, controller):
        # The allowances at b_0 itself: the controller's evaluation's rounding along the
        # start node's links and its products' (lower), the sawtooth's and one upper
        # backup's (upper; the raises of the beliefs it reads come on top).
        beliefs, belief_mask, upper_values, corners = carry[2:6]
        upper_set = (beliefs, upper_values, belief_mask, corners)
        lower = controller.rounding[controller.start(initial)]
        lower = lower + _dot_slack(initial, controller.node_values, controller.mask)
        q_values, slack = _upper_q_values(pomdp, chains, *upper_set, initial)
        upper = slack[jnp.argmax(q_values)] + _sawtooth_parts(initial, *upper_set)[1]
        return lower + upper

    def not_certified(outer):
        carry, controller, first, rounding = outer
        gap = carry[8] - controller.values(initial)
        # The certified gap is the computed one plus these allowances: where they reach tol
        # alone, more sweeps cannot certify it.
        going = (gap > tol) & (carry[9] < max_iterations) & (rounding < tol)
        return first | (going & in_time(carry[9]))

    def in_time(iteration):  # [] bool: within time_limit seconds of the start (untimed: True)
        if not timed:
            return jnp.ones((), bool)
        return (_milliseconds(iteration) - started).astype(jnp.float32) < 1000.0 * time_limit

    if progress_every is not None:  # sweeps, counted across the certification passes
        report, finish = progress.counter(progress_every, desc=method)
    lower, upper = bounds_at_start(policy, beliefs, belief_mask, upper_values, corners)
    started = _milliseconds(lower) if timed else None  # the clock at the start's bounds
    zero = jnp.zeros((), jnp.int32)
    points = jnp.zeros((max_beliefs,), jnp.int32)
    carry = (policy, points, beliefs, belief_mask, upper_values, corners, key, lower, upper)
    seen = jnp.zeros((max_beliefs,), jnp.int32)  # the sweep each row was last on a trial path
    carry = (*carry, zero, zero, zero, pool, current, seen)
    placeholder = jax.tree.map(jnp.zeros_like, jax.eval_shape(certify, carry))
    start = (carry, placeholder, jnp.ones((), bool), jnp.zeros((), initial.dtype))
    carry, controller, _, rounding = jax.lax.while_loop(not_certified, sweeps_then_certify, start)
    policy, points, beliefs, belief_mask, upper_values, corners, _, _, upper = carry[:9]
    iterations, backups, expansions = carry[9:12]
    if progress_every is not None:
        finish(iterations, max_iterations)
    lower = controller.values(initial)
    return POMDPSolution(
        rounding=rounding,
        alpha=policy.alpha,
        action=policy.action,
        mask=policy.mask,
        points=points,
        controller=controller,
        beliefs=beliefs,
        belief_mask=belief_mask,
        upper_values=upper_values,
        corner_values=corners,
        lower=lower,
        upper=upper,
        discount=mdp.discount,
        tol=jnp.asarray(tol, initial.dtype),
        # The computed difference is within u of the exact one.
        converged=(upper - lower) * (1.0 + 4.0 * _unit(initial.dtype)) <= tol,
        backups=backups,
        expansions=expansions,
        iterations=iterations,
    )


def _check_period(name: str, value: Any) -> int:
    """A sweep period: 0 (never) or a positive integer (not a bool, not a float)."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value == 0:
        return 0
    try:
        return arguments.check_positive_int(name, value)
    except ValueError:
        raise ValueError(f"{name} is {value!r}, expected 0 (never) or a positive integer") from None


def _point_based_solver(method: str):
    def solve(
        pomdp: POMDP,
        *,
        tol: float = 1e-3,
        max_beliefs: int = 256,
        max_iterations: int = 1000,
        expansion: str = "gap",
        sweeps_per_expansion: int | None = None,
        descents: int = DESCENTS,
        max_depth: int = MAX_DEPTH,
        target_fraction: float = TARGET_FRACTION,
        corner_every: int = 1,
        upper_every: int = 1,
        chunk: int | None = None,
        key: jax.Array | None = None,
        bound_iterations: int = 10_000,
        plan_memory: int = PLAN_MEMORY,
        progress_every: int | None = None,
        time_limit: float | None = None,
    ) -> POMDPSolution:
        _check_pomdp(pomdp, tol)
        arguments.check_optional_positive_int("progress_every", progress_every)
        _check_time_limit(time_limit)
        if expansion not in EXPANSIONS:
            raise ValueError(f"expansion is {expansion!r}, expected one of {EXPANSIONS}")
        if sweeps_per_expansion is None:
            sweeps_per_expansion = SWEEPS_PER_EXPANSION[expansion]
        arguments.check_positive_ints(
            max_beliefs=max_beliefs,
            max_iterations=max_iterations,
            sweeps_per_expansion=sweeps_per_expansion,
            descents=descents,
            max_depth=max_depth,
            plan_memory=plan_memory,
        )
        if is_concrete(target_fraction) and not 0 < float(target_fraction) < 1:
            raise ValueError(f"target_fraction is {target_fraction:g}, expected 0 < it < 1")
        if int(plan_memory) < 2:
            raise ValueError(
                f"plan_memory is {plan_memory}, expected an integer >= 2 (the controller's "
                "pool holds the vectors and the next sweep's: 2 max_beliefs at least)"
            )
        corner_every = _check_period("corner_every", corner_every)
        upper_every = _check_period("upper_every", upper_every)
        if chunk is None:
            # Beliefs backed up at once: about BATCH_ENTRIES [A, O, S'] successor weights.
            per_belief = pomdp.num_actions * pomdp.num_observations * pomdp.num_states
            chunk = max(1, min(int(max_beliefs), BATCH_ENTRIES // max(per_belief, 1)))
        key = jax.random.PRNGKey(0) if key is None else key
        solution = _point_based(
            pomdp,
            key,
            tol,
            target_fraction,
            jnp.inf if time_limit is None else time_limit,
            method=method,
            expansion=expansion,
            max_beliefs=int(max_beliefs),
            max_iterations=int(max_iterations),
            sweeps_per_expansion=int(sweeps_per_expansion),
            corner_every=corner_every,
            upper_every=upper_every,
            chunk=int(chunk),
            bound_iterations=int(bound_iterations),
            plan_memory=int(plan_memory),
            descents=int(descents),
            max_depth=int(max_depth),
            progress_every=None if progress_every is None else int(progress_every),
            timed=time_limit is not None,
        )
        _warn_if_uncertified(method, solution, int(max_iterations), time_limit)
        return solution

    return solve


def _check_time_limit(time_limit: Any) -> None:
    """None or a concrete positive number of seconds (a traced one is taken as it is)."""
    if time_limit is None or not is_concrete(time_limit):
        return
    value = np.asarray(time_limit)
    if isinstance(time_limit, bool) or value.dtype.kind not in "iuf" or value.ndim or not value > 0:
        raise ValueError(
            f"time_limit is {time_limit!r}, expected a positive number of seconds or None"
        )


def _warn_if_uncertified(
    name: str, solution: POMDPSolution, max_iterations: int, time_limit: Any = None
) -> None:
    """Eager calls (nothing traced): one warning line when ``converged`` is False, saying
    why and naming the fix. Under jit or vmap the flag is a tracer and nothing is said."""
    fields = (solution.converged, solution.gap, solution.rounding, solution.tol)
    if not is_concrete(*fields) or any(jnp.ndim(field) for field in fields):
        return
    if bool(solution.converged):
        return
    tol, gap, rounding = float(solution.tol), float(solution.gap), float(solution.rounding)
    dtype = jnp.dtype(solution.tol.dtype).name
    if rounding >= tol:
        wider = "" if dtype == "float64" else " or jax.config.update('jax_enable_x64', True)"
        message = (
            f"{name}: {dtype} rounding cannot certify tol={tol:g} here (the gap at b_0 is "
            f"{gap:.2g}, about {rounding:.2g} of it rounding's): pass "
            f"tol={solvers._round_up(gap)}{wider}"
        )
    elif time_limit is not None and int(solution.iterations) < max_iterations:
        message = (
            f"{name} reached time_limit={float(time_limit):g} s after "
            f"{int(solution.iterations)} sweeps, before certifying tol={tol:g} (the gap at "
            f"b_0 is {gap:.2g}): raise time_limit"
        )
    else:
        message = (
            f"{name} ran out of max_iterations={max_iterations} before certifying tol={tol:g} "
            f"(the gap at b_0 is {gap:.2g}): raise max_iterations or max_beliefs"
        )
    warnings.warn(message, RuntimeWarning, stacklevel=3)


_ARGS_DOC = """
    Args:
      pomdp: the POMDP (discount < 1, every action available).
      tol: stop when upper - lower <= tol at the initial belief (``converged``).
      max_beliefs: the capacity K of the belief set and of the alpha set.
      max_iterations: the most sweeps.
      expansion: how the belief set grows. ``"gap"`` (HSVI's and SARSOP's way): trials from
        b_0, each step taking the action whose upper-bound Q is largest (IE-MAX) and the
        observation whose weighted excess gap P(o | b, a) (U - L - width gamma^-(t+1)) at
        the successor is largest (width: the trial's target at b_0); the visited beliefs
        join the set, the upper bound is backed up at them deepest first (each backup kept
        where it lowers the bound), and the next sweep backs up the vectors there. A full
        set replaces the row longest off every trial's path (never b_0's). ``"mdp"``
        (FSVI's, Shani, Brafman & Shimony 2007): trials that draw a hidden state from b_0
        and follow it, each step taking the action the MDP's q-values (:func:`qmdp`) give
        that state, drawing its successor and observation and updating the belief; a trial
        ends at a terminal state, or where the belief stops moving. Its beliefs join the set
        as ``"gap"``'s do. The MDP's actions never act to learn, so beliefs that only an
        information-gathering action reaches stay out of the set (the lower bound can stall
        where those matter, as in Tiger); where the MDP's actions are the right ones to
        visit (Tag), its trials reach the beliefs a good policy meets. ``"spread"``: PBVI's
        expansion, each belief's successor farthest (L1) from the set, until full.
      sweeps_per_expansion: the set grows after every this many sweeps (default: 1 for
        ``"gap"``, 5 for ``"spread"``).
      descents: the trials per expansion, run at once (vmapped): ``"gap"``'s first greedy
        in the observation (HSVI's), the others drawing it in proportion to its weighted
        excess; ``"mdp"``'s each from its own hidden state.
      max_depth: the most steps of a trial (a static size: the path is a ``[max_depth,
        descents, S]`` array).
      target_fraction: a trial's target width at b_0 is this fraction of the current gap
        there (SARSOP's epsilon), at least ``tol``; a trial ends where U - L is at most the
        target times gamma^-t at depth t (HSVI's rule), or no observation's excess is
        positive. In (0, 1).
      corner_every: back up the upper bound at the S corners too, every this many sweeps
        (0: never; each costs S more upper backups).
      upper_every: back up the upper bound at every belief of the set, every this many
        sweeps (0: never, as in HSVI, where only the trials' paths are backed up). Each
        costs ``max_beliefs`` upper backups, elementwise sawtooth minimums that can cost more
        than the sweep's lower backups. The bounds hold whatever the period.
      chunk: beliefs backed up in one vectorised batch (default: about ``BATCH_ENTRIES``
        successor weights at once); the sawtooth's backups, whose intermediates are K times
        larger ([A O, K, S] a belief), take at most ``BATCH_ENTRIES / (A O K S)`` at once.
      key: PRNG key (Perseus's order of backups, the drawn observations of the trials).
      bound_iterations: the most sweeps of the initial blind and fast informed bounds, and
        of each evaluation of the controller.
      plan_memory: the controller's pool holds ``plan_memory * max_beliefs`` vectors (at
        least 2: the vectors and the next sweep's), ``plan_memory * max_beliefs * S`` floats,
        and its evaluation sweeps that many nodes.
      progress_every: report the sweeps (a tqdm bar, :mod:`jaxmdp.progress`) every this
        many (static); None (default): no reports. The bar counts up to ``max_iterations``
        and closes at the sweep the solve stopped at.
      time_limit: seconds of solving (SARSOP's ``--timeout``; compiling is not counted),
        after which no sweep starts: the solver certifies what it has (one more evaluation
        of the controller) and stops, ``converged`` False where the gap is wider than
        ``tol``. The bounds hold as at any stop. A host clock, read by a callback before
        each sweep, so the sweeps done (and the result) depend on the machine's speed. None
        (default): no limit, no callbacks.

    Returns:
      a :class:`POMDPSolution`; ``lower <= V*(b_0) <= upper``, and ``lower`` is at most the
      value from b_0 of ``solution.policy`` (a :class:`FiniteStateController`).
"""

pbvi = _point_based_solver("pbvi")
pbvi.__name__ = pbvi.__qualname__ = "pbvi"
pbvi.__doc__ = (
    """Point-based value iteration (Pineau, Gordon & Thrun 2003): each sweep backs up every
    belief of the set (:func:`point_backup`) and keeps one vector per belief, and backs up
    a sawtooth upper bound at the same beliefs; the set grows by HSVI's gap-driven trials
    (``expansion="gap"``, the default; Smith & Simmons 2004, 2005; SARSOP, Kurniawati, Hsu &
    Lee 2008), by FSVI's trials (``expansion="mdp"``; Shani, Brafman & Shimony 2007) or by
    PBVI's expansion (``expansion="spread"``).

    A trial descends from b_0 where the bounds are furthest apart: at belief b, depth t, it
    takes a* = argmax_a R(b, a) + gamma sum_o U(P(., o | b, a)) and o* = argmax_o
    P(o | b, a*) (U(b') - L(b') - eps gamma^-(t+1)) (b' the successor), and stops where
    U(b) - L(b) <= eps gamma^-t; eps is ``target_fraction`` times the gap at b_0 (at least
    ``tol``), U the sawtooth bound, L the vectors. Its beliefs join the set, and on the way
    back the upper bound is backed up at each, the deepest first, then at b_0, so a trial
    carries what it learnt to b_0 at once; the vectors are backed up there by the next
    sweep. Every upper value is the minimum of backups of the sawtooth bound (an upper bound
    on V* at its belief while the values it reads are) and of its start, the sawtooth of
    the set, so ``upper`` stays an upper bound on V*(b_0). A full set replaces the row
    longest off every trial's path (its upper point, and next sweep its vector, go; b_0's
    row stays): with SARSOP's pruning in mind, the set follows the beliefs the current
    bounds say matter.

    Each backup's vector values a plan: do its action, then on o go on with the vector of
    the previous sweep that the backup chose. The solver records that choice and keeps, in
    a pool of ``plan_memory * max_beliefs`` vectors, those the plans of the current vectors
    go through (a vector a sweep kept is its original's node; a new vector takes a slot no
    plan goes through, else the oldest one that is not a current vector, which breaks the
    links to it). When the vectors' gap at b_0 is within ``tol`` (or the sweeps run out),
    the pool becomes a finite-state controller: node m acts as vector m and follows its
    plan, so a vector whose plan the pool holds whole is worth exactly its value; on a
    broken link it goes to the vector, among the current ones and the blind ones, best at
    the successor of the belief it was backed up at. That controller, the same with those
    choices made again by its values, and the controller of the current vectors alone (all
    successors chosen that way, twice likewise) are evaluated to within ``tol / 4`` (at most
    ``bound_iterations`` evaluation sweeps, and no more once float rounding stops the bracket
    narrowing; what is left is subtracted), and the best at
    b_0 is returned; ``lower`` is its certified value at b_0. While the controller's gap is
    wider than ``tol`` and sweeps remain, the solver sweeps ``sweeps_per_expansion`` more
    times, then builds and evaluates a controller again.
"""
    + _ARGS_DOC
)
perseus = _point_based_solver("perseus")
perseus.__name__ = perseus.__qualname__ = "perseus"
perseus.__doc__ = (
    """Perseus (Spaan & Vlassis 2005): each sweep backs up beliefs in random order, skipping
    those an earlier backup of the sweep already improved, so the alpha set stays small; the
    belief set, the sawtooth upper bound and the certifying controller are as in
    :func:`pbvi`.
"""
    + _ARGS_DOC
)


def upper_bound(solution: POMDPSolution, belief: jax.Array) -> jax.Array:
    """[] the solution's sawtooth upper bound on V* at ``belief [S]``."""
    return sawtooth(
        belief,
        solution.beliefs,
        solution.upper_values,
        solution.belief_mask,
        solution.corner_values,
    )


# -- simulation --------------------------------------------------------------------------
@pytree_dataclass
class PolicyEvaluation:
    """What :func:`evaluate_policy` returns.

    Attributes:
      mean: [] the mean discounted return of the episodes (from the initial belief).
      standard_error: [] the sample standard deviation / sqrt(episodes).
      low, high: [] mean -+ z standard_error -+ truncation: the confidence interval, widened
        by the most the returns after ``horizon`` steps could add.
      truncation: [] max |R| gamma^horizon / (1 - gamma).
      episodes: [] int32.
    """

    mean: jax.Array
    standard_error: jax.Array
    low: jax.Array
    high: jax.Array
    truncation: jax.Array
    episodes: jax.Array


def _episode_return(pomdp: POMDP, policy, key: jax.Array, horizon: int) -> jax.Array:
    """[] the discounted return of one episode of ``horizon`` steps from s_0 ~ b_0. A belief
    policy acts on the tracked belief; a controller (:func:`_has_memory`) is started at
    ``policy.start(b_0)`` and moved by the observations, with no belief tracked."""
    mdp = pomdp.mdp
    if _has_memory(policy):
        memory = policy.start(mdp.initial)

        def advance(node, action, observed):
            return policy.advance(node, observed)
    else:
        memory = mdp.initial

        def advance(belief, action, observed):
            return belief_update(pomdp, belief, action, observed)

    key, start_key = jax.random.split(key)
    state = jax.random.categorical(start_key, jnp.log(mdp.initial)).astype(jnp.int32)

    def step(carry, step_key):
        state, memory, done, total, scale = carry
        action = policy.act(memory)
        transition_key, observation_key = jax.random.split(step_key)
        next_state = mdp.sample_next_state(transition_key, state, action)
        observed = jax.random.categorical(
            observation_key, jnp.log(pomdp.observation[action, next_state])
        )
        total = total + jnp.where(done, 0.0, scale * mdp.reward[state, action])
        memory = advance(memory, action, observed)
        done = done | mdp.terminal[next_state]
        return (next_state, memory, done, total, scale * mdp.discount), None

    dtype = mdp.reward.dtype
    start = (state, memory, mdp.terminal[state], jnp.zeros((), dtype), jnp.ones((), dtype))
    (_, _, _, total, _), _ = jax.lax.scan(step, start, jax.random.split(key, horizon))
    return total


def _has_memory(policy: Any) -> bool:
    """Whether ``policy`` is a controller (``start``, ``act(node)``, ``advance``) rather than
    a belief policy (``act(belief)``)."""
    return hasattr(policy, "start") and hasattr(policy, "advance")


@functools.partial(jax.jit, static_argnames=("num_episodes", "horizon", "chunk"))
def _evaluate_policy(pomdp, policy, key, confidence_z, num_episodes, horizon, chunk):
    keys = jax.random.split(key, num_episodes)
    returns = jax.lax.map(
        lambda k: _episode_return(pomdp, policy, k, horizon), keys, batch_size=chunk
    )
    mean = jnp.mean(returns)
    standard_error = jnp.std(returns, ddof=1) / jnp.sqrt(num_episodes)
    discount = pomdp.mdp.discount
    truncation = jnp.max(jnp.abs(pomdp.mdp.reward)) * discount**horizon / (1.0 - discount)
    margin = confidence_z * standard_error + truncation
    return PolicyEvaluation(
        mean=mean,
        standard_error=standard_error,
        low=mean - margin,
        high=mean + margin,
        truncation=truncation,
        episodes=jnp.asarray(num_episodes, jnp.int32),
    )


def evaluate_policy(
    pomdp: POMDP,
    policy: Any,
    key: jax.Array,
    *,
    num_episodes: int = 100_000,
    horizon: int | None = None,
    confidence_z: float = 1.96,
    chunk: int | None = None,
) -> PolicyEvaluation:
    """Monte Carlo estimate of a policy's value at the initial belief: ``num_episodes``
    vmapped episodes, each s_0 ~ b_0, then ``horizon`` steps of a = policy.act(b),
    s' ~ P, o ~ O, b <- Bayes' rule (for a controller: n_0 = policy.start(b_0),
    a = policy.act(n), n <- policy.advance(n, o)); the discounted return (0 after a terminal
    state).

    Args:
      pomdp: the POMDP (discount < 1).
      policy: a controller, with ``start(belief [S]) -> node``, ``act(node) -> [] int`` and
        ``advance(node, observation) -> node`` (a :class:`FiniteStateController`,
        ``solution.policy``), or anything with ``act(belief [S]) -> [] int`` (an
        :class:`AlphaVectorPolicy`, ``solution.vectors``).
      key: PRNG key.
      num_episodes: episodes (at least 2).
      horizon: steps per episode; default: the first with max |R| gamma^h / (1 - gamma) below
        1e-3 (the truncation is added to the interval either way).
      confidence_z: the interval's half-width in standard errors (1.96: 95 %).
      chunk: episodes simulated at once (default: about 2^24 belief entries at once).

    Returns:
      a :class:`PolicyEvaluation`.
    """
    _check_pomdp(pomdp)
    if int(num_episodes) < 2:
        raise ValueError(f"num_episodes is {num_episodes}, expected an integer >= 2")
    if horizon is None:
        discount = float(np.max(np.asarray(pomdp.mdp.discount)))
        largest = float(np.max(np.abs(np.asarray(pomdp.mdp.reward))))
        scale = largest / (1.0 - discount)
        horizon = (
            1
            if scale <= 1e-3 or discount == 0
            else math.ceil(math.log(1e-3 / scale) / math.log(discount))
        )
    if int(horizon) < 1:
        raise ValueError(f"horizon is {horizon}, expected an integer >= 1")
    if chunk is None:
        chunk = max(1, min(int(num_episodes), 2**24 // max(pomdp.num_states, 1)))
    return _evaluate_policy(
        pomdp, policy, key, confidence_z, int(num_episodes), int(horizon), int(chunk)
    )


# -- exact value iteration (the oracle) ----------------------------------------------------
def _dominated_pointwise(vectors: np.ndarray, tolerance: float) -> np.ndarray:
    """[K] bool: vectors[k] <= some other vector everywhere (ties: the later copy)."""
    count = len(vectors)
    below = np.all(vectors[:, None] <= vectors[None] + tolerance, axis=-1)  # [K, K]
    np.fill_diagonal(below, False)
    equal = np.all(np.abs(vectors[:, None] - vectors[None]) <= tolerance, axis=-1)
    earlier = np.tril(np.ones((count, count), bool), -1)
    strictly = below & ~equal
    return np.any(strictly, axis=1) | np.any(equal & earlier, axis=1)


def _witness(vector: np.ndarray, others: np.ndarray, tolerance: float) -> bool:
    """Whether some belief b has b . vector > b . other + tolerance for every other: the LP
    max d s.t. b . (vector - other) >= d, b in the simplex (scipy's HiGHS)."""
    from scipy.optimize import linprog

    if len(others) == 0:
        return True
    num_states = len(vector)
    # variables (b [S], d); minimise -d
    objective = np.zeros(num_states + 1)
    objective[-1] = -1.0
    constraints = np.hstack([others - vector[None], np.ones((len(others), 1))])
    result = linprog(
        objective,
        A_ub=constraints,
        b_ub=np.zeros(len(others)),
        A_eq=np.hstack([np.ones((1, num_states)), np.zeros((1, 1))]),
        b_eq=[1.0],
        bounds=[(0, None)] * num_states + [(None, None)],
        method="highs",
    )
    return bool(result.status == 0 and -result.fun > tolerance)


def _pieces_on_a_segment(vectors: np.ndarray) -> tuple[list[int], list[float], list[float]]:
    """The upper envelope of the lines p -> v_0 + p (v_1 - v_0) of ``vectors [K, 2]`` over
    the real line (two states: the simplex is the segment p in [0, 1]), by the monotone hull
    of the lines sorted by slope (Andrew's chain, O(K log K)): (hull, starts, ends), line
    ``hull[i]`` the maximum for p in [starts[i], ends[i]] (-inf and inf at the two ends)."""
    left, slope = vectors[:, 0], vectors[:, 1] - vectors[:, 0]
    order = np.lexsort((-left, slope)).tolist()  # by slope, the highest first among equal
    left, slope = left.tolist(), slope.tolist()  # Python floats: the loop reads them often
    hull: list[int] = []

    def crossing(a: int, b: int) -> float:
        return (left[a] - left[b]) / (slope[b] - slope[a])

    for index in order:
        if hull and slope[hull[-1]] == slope[index]:
            continue  # parallel and not higher
        while len(hull) >= 2 and crossing(hull[-2], index) <= crossing(hull[-2], hull[-1]):
            hull.pop()
        hull.append(index)
    # hull[i] is the maximum between its crossings with hull[i - 1] and hull[i + 1].
    starts = [-np.inf] + [crossing(a, b) for a, b in zip(hull, hull[1:], strict=False)]
    ends = starts[1:] + [np.inf]
    return hull, starts, ends


def _envelope_on_a_segment(vectors: np.ndarray) -> np.ndarray:
    """The indices of ``vectors [K, 2]`` on the upper envelope of their lines over [0, 1]:
    those whose piece (:func:`_pieces_on_a_segment`) overlaps (0, 1)."""
    hull, starts, ends = _pieces_on_a_segment(vectors)
    kept = [line for line, lo, hi in zip(hull, starts, ends, strict=True) if lo < 1 and hi > 0]
    return np.asarray(sorted(kept), dtype=np.int64)


# How far apart (in p) two pieces may lie and still be paired by _cross_sum: room for the
# rounding of their end points, so that no sum on the envelope is left out.
PIECE_MARGIN = 1e-9


def _cross_sum(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """[M, S] sums first[i] + second[j] (``first [K, S]``, ``second [L, S]``), in the order
    of (i, j), that include every sum on the upper envelope of all K L of them (all K L
    unless there are two states).

    Two states: max_(i, j) (first[i] + second[j])(p) = max_i first[i](p) + max_j second[j](p)
    at every p, so a sum is the maximum at p only if each of its terms is its own set's
    maximum there: the pairs whose pieces on [0, 1] meet (:func:`_pieces_on_a_segment`,
    within PIECE_MARGIN), about K + L pairs instead of K L."""
    if first.shape[1] != 2:
        return (first[:, None] + second[None]).reshape(-1, first.shape[1])

    def pieces_meeting_the_segment(vectors):
        lines, starts, ends = (np.asarray(part) for part in _pieces_on_a_segment(vectors))
        inside = (starts <= 1 + PIECE_MARGIN) & (ends >= -PIECE_MARGIN)
        return lines[inside], np.maximum(starts[inside], 0.0), np.minimum(ends[inside], 1.0)

    first_lines, first_starts, first_ends = pieces_meeting_the_segment(first)
    second_lines, second_starts, second_ends = pieces_meeting_the_segment(second)
    meet_from = np.maximum(first_starts[:, None], second_starts[None])
    meet_to = np.minimum(first_ends[:, None], second_ends[None])
    rows, columns = np.nonzero(meet_from <= meet_to + PIECE_MARGIN)
    pairs = np.sort(first_lines[rows] * len(second) + second_lines[columns])
    return first[pairs // len(second)] + second[pairs % len(second)]


def prune(vectors: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """The indices of ``vectors [K, S]`` that are the maximum somewhere on the simplex (by
    more than ``tolerance``: pointwise dominance first, then one LP per remaining vector; two
    states: the exact envelope of lines, no LP)."""
    vectors = np.asarray(vectors, np.float64)
    if vectors.shape[1] == 2:
        return _envelope_on_a_segment(vectors)
    candidates = np.flatnonzero(~_dominated_pointwise(vectors, tolerance))
    kept = []
    for position, index in enumerate(candidates):
        others = candidates[np.arange(len(candidates)) != position]
        if _witness(vectors[index], vectors[others], tolerance):
            kept.append(index)
    return np.asarray(kept, dtype=np.int64)


@pytree_dataclass
class ExactSolution:
    """What :func:`exact_value_iteration` returns (numpy arrays).

    Attributes:
      alpha: [K, S] the pruned alpha set of the last sweep.
      action: [K] int the first action of each vector.
      initial: the value at the initial belief (a lower bound, the value of the plans).
      error_bound: a bound on V*(b) - V(b) for every b (the values rise monotonically from
        the blind bound): gamma / (1 - gamma) times a bound on the last sweep's change.
      iterations: sweeps done.
    """

    alpha: Any
    action: Any
    initial: Any
    error_bound: Any
    iterations: Any


def _blind_values(prob, reward, terminal, discount) -> np.ndarray:
    """[A, S] float64: alpha[a] = R(., a) + gamma P_a alpha[a], 0 on terminal states, by one
    linear solve per action (the blind policies' exact values)."""
    num_states, num_actions, _ = prob.shape
    live = ~terminal
    alpha = np.zeros((num_actions, num_states))
    for a in range(num_actions):
        system = np.eye(num_states) - discount * prob[:, a] * live[None, :]
        alpha[a] = np.linalg.solve(system, np.where(live, reward[:, a], 0.0))
        alpha[a] = np.where(live, alpha[a], 0.0)
    return alpha


def exact_value_iteration(
    pomdp: POMDP, *, tol: float = 1e-6, max_iterations: int = 2000, tolerance: float = 1e-9
) -> ExactSolution:
    """Exact value iteration with incremental pruning (Cassandra, Littman & Zhang 1997,
    "Incremental pruning: a simple, fast, exact method for partially observable Markov
    decision processes", UAI), in float64 numpy with scipy's HiGHS LPs: the test oracle
    for tiny POMDPs (the alpha sets can grow exponentially).

    Starts from the blind policies' values (:func:`blind_policy_bound`), so every sweep is a
    lower bound and values rise; stops when ``error_bound <= tol``.
    """
    _check_pomdp(pomdp, tol)
    pomdp = jax.device_get(pomdp)
    mdp = pomdp.mdp
    prob = np.asarray(mdp.transition.to_dense(), np.float64)  # [S, A, S']
    reward = np.asarray(mdp.reward, np.float64)
    observation = np.asarray(pomdp.observation, np.float64)  # [A, S', O]
    terminal = np.asarray(mdp.terminal)
    discount = float(mdp.discount)
    num_states, num_actions, _ = prob.shape
    num_observations = observation.shape[-1]
    alpha = _blind_values(prob, reward, terminal, discount)
    action = np.arange(num_actions)
    kept = prune(alpha, tolerance)
    alpha, action = alpha[kept], action[kept]
    error_bound = math.inf
    iterations = 0
    while iterations < max_iterations:
        live = np.where(terminal[None], 0.0, alpha)
        new_alpha, new_action = [], []
        for a in range(num_actions):
            # projections[o][k](s) = R(s, a) / O + gamma sum_s' P O alpha_k(s')
            projected = [
                reward[:, a][None] / num_observations
                + discount * (prob[:, a] @ (observation[a, :, o][:, None] * live.T)).T
                for o in range(num_observations)
            ]
            summed = projected[0][prune(projected[0], tolerance)]
            for o in range(1, num_observations):
                crossed = _cross_sum(summed, projected[o])
                summed = crossed[prune(crossed, tolerance)]
            new_alpha.append(np.where(terminal[None], 0.0, summed))
            new_action.append(np.full(len(summed), a))
        candidates = np.concatenate(new_alpha)
        actions = np.concatenate(new_action)
        kept = prune(candidates, tolerance)
        candidates, actions = candidates[kept], actions[kept]
        # sup_b V_new(b) - V_old(b) <= max_new min_old max_s (new - old)
        change = np.max(np.min(np.max(candidates[:, None] - alpha[None], axis=-1), axis=1))
        alpha, action = candidates, actions
        iterations += 1
        error_bound = discount / (1.0 - discount) * max(change, 0.0)
        if error_bound <= tol:
            break
    initial = float(np.max(alpha @ np.asarray(mdp.initial, np.float64)))
    return ExactSolution(alpha, action, initial, error_bound, iterations)


__all__ = [
    "AlphaVectorPolicy",
    "Bound",
    "ExactSolution",
    "FiniteStateController",
    "POMDPSolution",
    "PolicyEvaluation",
    "blind_policy_bound",
    "evaluate_policy",
    "exact_value_iteration",
    "fast_informed_bound",
    "pbvi",
    "perseus",
    "point_backup",
    "prune",
    "qmdp",
    "sawtooth",
    "upper_bound",
]
