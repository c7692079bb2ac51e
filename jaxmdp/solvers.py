"""Exact dynamic-programming solvers. Each takes ONE MDP; vmap for batches.

Every solver is jittable and vmappable (also over ``discount`` alone) and compiles once per
shape. Options named in ``static_argnames`` of the inner jitted functions (``num_iterations``,
``horizon``, ``evaluation_sweeps``, ``method``) fix the program; the others may be traced.

Called eagerly on an MDP with discount 1, the discounted solvers first check that every
state can reach a terminal state and raise :class:`jaxmdp.InvalidMDPError` otherwise.

References: Puterman, "Markov Decision Processes" (1994): value iteration (6.3), policy
iteration (6.4), modified policy iteration (6.5), relative value iteration (8.5.5);
Sutton & Barto (2018), ch. 4.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import jax.scipy.linalg
import jax.scipy.sparse.linalg
import numpy as np

from jaxmdp import bellman, implicit, small_kernel
from jaxmdp import progress as progress_module
from jaxmdp.mdp import (
    MDP,
    PROBABILITY_TOLERANCE,
    check_terminal_reachable,
    is_concrete,
    proper_policy,
)
from jaxmdp.placement import check_working_memory
from jaxmdp.pytree import pytree_dataclass


@pytree_dataclass
class Solution:
    """What a solver returns.

    Attributes:
      values: [S] state values (finite horizon: [H + 1, S], values[t] with H - t steps to go).
      q_values: [S, A] (finite horizon: [H, S, A]).
      policy: [S] int32 greedy policy (finite horizon: [H, S]; policy evaluation: the policy
        that was evaluated, as given).
      iterations: [] int32 sweeps or improvement steps done.
      residual: [] sup-norm Bellman residual of the returned values (for the operator solved).
      converged: [] bool, the stopping rule's tolerance was met.
    """

    values: jax.Array
    q_values: jax.Array
    policy: jax.Array
    iterations: jax.Array
    residual: jax.Array
    converged: jax.Array


@pytree_dataclass
class AverageRewardSolution:
    """What :func:`relative_value_iteration` returns.

    Attributes:
      gain: [] optimal average reward per step.
      bias: [S] relative values h, with bias[reference_state] = 0.
      q_values: [S, A] R(s, a) + sum_s' P(s' | s, a) h(s').
      policy: [S] int32 gain-optimal policy.
      iterations: [] int32.
      residual: [] span of T h - h; the gain is within residual / 2 of the optimum.
      converged: [] bool.
    """

    gain: jax.Array
    bias: jax.Array
    q_values: jax.Array
    policy: jax.Array
    iterations: jax.Array
    residual: jax.Array
    converged: jax.Array


def _sup(mdp: MDP, difference: jax.Array) -> jax.Array:
    return jnp.max(jnp.abs(jnp.where(mdp.terminal, 0.0, difference)))


def _stopping_threshold(discount: jax.Array, tol: jax.Array) -> jax.Array:
    """Successive-difference threshold that gives ||V - V*||_inf <= tol.

    From ||T V - V*|| <= gamma ||V - V*|| follows ||T V - V*|| <= gamma / (1 - gamma) ||T V - V||.
    With discount 1 there is no such bound; the threshold is tol itself.
    """
    safe = jnp.maximum(discount, jnp.finfo(jnp.result_type(discount)).tiny)
    return jnp.where(discount < 1.0, tol * (1.0 - discount) / safe, tol)


def _precision_floor(values: jax.Array) -> jax.Array:
    """The smallest successive difference the dtype can resolve for these values."""
    return _floor_at(jnp.max(jnp.abs(values)))


def _floor_at(largest: jax.Array) -> jax.Array:
    """:func:`_precision_floor` of values whose largest magnitude is ``largest``."""
    return 16.0 * jnp.finfo(largest.dtype).eps * jnp.maximum(1.0, largest)


@pytree_dataclass
class _Progress:
    """The stopping statistics of one optimality backup ``new = T values``.

    With D = T V - V (0 on terminal states, which are zero-reward absorbing states) and
    discount < 1, MacQueen's bounds (Puterman 6.6.3) hold for any V:
        T V + gamma / (1 - gamma) min D <= V* <= T V + gamma / (1 - gamma) max D,
    so T V + :meth:`shift` with shift = gamma / (1 - gamma) (max D + min D) / 2 is within
    gamma / (1 - gamma) span(D) / 2 of V*.

    A loop carries only the three reductions of its last backup (max D, min D and max |T V|,
    the scale of the precision floor) and derives span, sup and shift where it tests them: a
    sweep then ends in its reductions, with no scalar arithmetic of its own and no reduction
    in the loop's condition (value iteration on a GPU: 4 kernels per iteration instead of 8;
    bench/bench_solve_latency.py).
    """

    highest: jax.Array
    lowest: jax.Array
    largest: jax.Array

    @classmethod
    def of(cls, mdp: MDP, new: jax.Array, values: jax.Array) -> _Progress:
        difference = jnp.where(mdp.terminal, 0.0, new - values)
        return cls(
            highest=jnp.max(difference),
            lowest=jnp.min(difference),
            largest=jnp.max(jnp.abs(new)),
        )

    @classmethod
    def start(cls, dtype) -> _Progress:
        """Before any backup: span and sup are infinite, so no rule holds."""
        infinity = jnp.asarray(jnp.inf, dtype)
        return cls(highest=infinity, lowest=-infinity, largest=jnp.zeros((), dtype))

    @property
    def span(self) -> jax.Array:
        return self.highest - self.lowest

    @property
    def sup(self) -> jax.Array:
        """max |D|, without a third pass over D."""
        return jnp.maximum(self.highest, -self.lowest)

    def shift(self, discount: jax.Array) -> jax.Array:
        """The MacQueen midpoint's shift (0 with discount 1; read only once the span rule
        holds, so never at :meth:`start`, whose infinite bounds have no midpoint)."""
        discounted = discount < 1.0
        ratio = discount / jnp.where(discounted, 1.0 - discount, 1.0)
        return jnp.where(discounted, ratio * (self.highest + self.lowest) / 2, 0.0)


def _span_met(mdp: MDP, progress: _Progress, tol) -> jax.Array:
    """span(D) <= 2 tol (1 - gamma) / gamma: the midpoint is tol-close to V* (discount < 1)."""
    return (mdp.discount < 1.0) & (progress.span <= 2.0 * _stopping_threshold(mdp.discount, tol))


def _sup_met(mdp: MDP, progress: _Progress, tol, floor=0.0) -> jax.Array:
    """||D|| <= tol (1 - gamma) / gamma (tol with discount 1): T V itself is tol-close."""
    return progress.sup <= jnp.maximum(_stopping_threshold(mdp.discount, tol), floor)


def _keep_going(mdp, progress, tol, iteration, max_iterations) -> jax.Array:
    """Until the span rule or the sup rule holds, the sup rule relaxed to the precision floor
    of the dtype (float32 with gamma near 1 cannot resolve tiny thresholds)."""
    floor = _floor_at(progress.largest)
    done = _span_met(mdp, progress, tol) | _sup_met(mdp, progress, tol, floor)
    return ~done & (iteration < max_iterations)


def _greedy_solution(mdp, backed_up, iterations, progress, tol, midpoint=True) -> Solution:
    """The Solution for the last backup ``backed_up`` = T V: the policy is greedy for it; the
    values are its MacQueen midpoint when the span rule holds (and ``midpoint``), else T V
    itself. ``converged`` is True only when the returned values are within tol of V*: without
    the midpoint shift that takes the sup rule; the span rule alone bounds only the midpoint."""
    span_met = _span_met(mdp, progress, tol) & midpoint
    values = backed_up + jnp.where(span_met, progress.shift(mdp.discount), 0.0)
    values = jnp.where(mdp.terminal, 0.0, values)
    q = bellman.q_values(mdp, values)
    return Solution(
        values=values,
        q_values=q,
        policy=bellman.greedy_policy(mdp, backed_up),
        iterations=jnp.asarray(iterations, jnp.int32),
        residual=_sup(mdp, bellman.masked_max(mdp, q) - values),
        converged=span_met | _sup_met(mdp, progress, tol),
    )


def value_iteration(
    mdp: MDP,
    *,
    tol: float = 1e-6,
    max_iterations: int = 100_000,
    num_iterations: int | None = None,
    initial_values: jax.Array | None = None,
    unroll: int | None = None,
    progress_every: int | None = None,
    check_every: int = 1,
) -> Solution:
    """Value iteration V_{k+1} = T V_k from V_0 = 0 (or ``initial_values``).

    Guarantee (discount < 1): with D_k = V_{k+1} - V_k it stops at the first k with
    span(D_k) = max D_k - min D_k <= 2 tol (1 - gamma) / gamma and returns the midpoint of
    MacQueen's bounds, V_{k+1} + gamma / (1 - gamma) (max D_k + min D_k) / 2, which satisfies
    ||V - V*||_inf <= tol (Puterman 6.6.3); the policy is greedy for V_{k+1} and 2 tol-optimal
    (Puterman Thm 6.6.6). The span rule stops no later than the sup-norm rule
    ||D_k|| <= tol (1 - gamma) / gamma and often far sooner. With discount 1 (stochastic
    shortest path with terminal states) it stops when ||D_k||_inf <= tol and returns V_{k+1},
    with no a-priori bound. It also stops (and returns V_{k+1} itself) when
    ||D_k||_inf <= tol (1 - gamma) / gamma, which bounds ||V_{k+1} - V*|| by tol too.
    ``converged`` is False when ``max_iterations`` ran out, or the dtype cannot resolve the
    thresholds (float32 with gamma near 1): the loop then stops once ||D_k|| reaches 16 ulps of
    max |V| and returns V_{k+1}, within gamma / (1 - gamma) ||D_k|| of V*.

    Args:
      mdp: the MDP.
      tol: target sup-norm distance to V*.
      max_iterations: cap on sweeps.
      num_iterations: if given (static), run exactly this many sweeps with ``fori_loop``
        and return V_k itself (differentiable; for timing); ``converged`` is True only when
        ||V_k - V_(k-1)||_inf <= tol (1 - gamma) / gamma, which bounds ||V_k - V*|| by tol
        (the span rule bounds the midpoint, not V_k, so it does not count here).
      initial_values: [S] V_0.
      unroll: sweeps per loop iteration of the ``num_iterations`` loop (static; the same
        result, less loop overhead on a GPU, a longer compile). None (default): ``UNROLL``
        for the default backend, 8 on a GPU (one H100, open grids of 10^6 and 9 x 10^6
        states: 0.51-0.59x and 0.73-0.74x the time of 1 per sweep), 1 elsewhere (on XLA's CPU
        backend the grid layout's unrolled sweeps ran 4-23x slower than 1; bench/RESULTS.md,
        layouts).
      progress_every: report progress (a tqdm bar, :mod:`jaxmdp.progress`) every this many
        loop iterations (static; ``check_every`` sweeps each); None: no reports.
      check_every: sweeps per iteration of the stopping loop (static). Each sweep still
        computes its stopping statistics, and the sweeps after the one that meets the rule
        leave V unchanged, so the result is the same bitwise for every value. What changes
        is the cost: the loop's own per-iteration cost (on a GPU, a device-to-host copy of
        its predicate) is paid once per ``check_every`` sweeps, against up to
        ``check_every - 1`` sweeps computed and discarded at the end and a compile that
        grows with it; meant for small MDPs on an accelerator, where a sweep costs less
        than the loop (bench/bench_solvers.py measures 1 against 8).

    On an NVIDIA GPU (``SMALL_KERNEL_PLATFORMS``), a dense MDP of at most
    ``small_kernel.MAX_STATES`` states solved to ``tol`` without ``progress_every`` runs the
    whole loop, sweeps and stopping test, in one kernel (:mod:`jaxmdp.small_kernel`; vmapped:
    one program per MDP); ``check_every`` then changes nothing. The rule and the
    guarantee are the ones above; values equal the XLA loop's to float rounding (the order of
    the additions in P V differs).

    Returns:
      A :class:`Solution`.
    """
    check_terminal_reachable(mdp)
    check_working_memory(mdp, "value_iteration")
    if initial_values is None:
        initial_values = jnp.zeros_like(mdp.initial)
    check_every = _check_sweeps_per_check(check_every)
    if unroll is None:
        unroll = UNROLL.get(jax.default_backend(), 1)
    solution = _value_iteration(
        mdp,
        tol,
        max_iterations,
        initial_values,
        num_iterations,
        unroll,
        progress_every,
        check_every,
        tuple(SMALL_KERNEL_PLATFORMS),
    )
    if num_iterations is not None:  # fixed sweeps: differentiable by unrolling the loop
        return solution
    return implicit.attach_solution(mdp, solution)  # gradients through V* = T_greedy V*


#: Sweeps per iteration of value_iteration's ``num_iterations`` loop by default, per backend
#: (``jax.default_backend()``; others: 1). Measured in bench/bench_layouts.py (the grid rows
#: with unroll 1 and 8; bench/RESULTS.md).
UNROLL = {"gpu": 8}


#: The platforms (``jax.lax.platform_dependent`` names) on which value iteration of a dense
#: MDP of at most ``small_kernel.MAX_STATES`` states runs its loop in one kernel
#: (:mod:`jaxmdp.small_kernel`).
SMALL_KERNEL_PLATFORMS = ("cuda",)


def _check_sweeps_per_check(check_every: int) -> int:
    if isinstance(check_every, bool) or not isinstance(check_every, int) or check_every < 1:
        raise ValueError(f"check_every is {check_every!r}, expected a positive int")
    return check_every


@functools.partial(
    jax.jit,
    static_argnames=(
        "num_iterations",
        "unroll",
        "progress_every",
        "check_every",
        "kernel_platforms",
    ),
)
def _value_iteration(
    mdp,
    tol,
    max_iterations,
    initial_values,
    num_iterations,
    unroll,
    progress_every=None,
    check_every=1,
    kernel_platforms=(),
):
    backup = bellman.optimality_operator(mdp)

    def sweep(values):
        new = backup(values)
        return new, _Progress.of(mdp, new, values)

    start = (initial_values, _Progress.start(mdp.reward.dtype))
    if num_iterations is not None:
        values, progress = jax.lax.fori_loop(
            0, num_iterations, lambda _, carry: sweep(carry[0]), start, unroll=unroll
        )
        # V_k itself is returned (no midpoint shift), so only the sup rule guarantees it.
        return _greedy_solution(mdp, values, num_iterations, progress, tol, midpoint=False)

    def keep_going(carry):
        _, progress, iteration = carry
        return _keep_going(mdp, progress, tol, iteration, max_iterations)

    def body(carry):
        values, _, iteration = carry
        return (*sweep(values), iteration + 1)

    def block(carry):
        """``check_every`` sweeps; those after the rule is met keep the carry as it was."""

        def guarded(_, carry):
            return jax.tree_util.tree_map(
                functools.partial(jnp.where, keep_going(carry)), body(carry), carry
            )

        return jax.lax.fori_loop(0, check_every - 1, guarded, body(carry), unroll=True)

    def xla_loop(initial_values):
        return progress_module.while_loop(
            keep_going,
            body if check_every == 1 else block,
            (initial_values, start[1], jnp.asarray(0, jnp.int32)),
            every=progress_every,
            total=-(-max_iterations // check_every),
            desc="value_iteration",
        )

    def kernel_loop(initial_values):
        # The kernel has no derivative rule; gradients of the solve come from
        # implicit.attach_solution, never through its loop (nor through the XLA loop's).
        constant, initial_values = jax.lax.stop_gradient((mdp, initial_values))
        threshold = _stopping_threshold(constant.discount, tol)
        values, statistics, iterations = small_kernel.value_iteration_loop(
            constant, threshold, max_iterations, initial_values
        )
        return values, _Progress(*statistics), iterations

    fits_kernel = small_kernel.supports(mdp) and jnp.result_type(initial_values) == mdp.reward.dtype
    if kernel_platforms and progress_every is None and fits_kernel:
        kernels = dict.fromkeys(kernel_platforms, kernel_loop)
        loop = functools.partial(jax.lax.platform_dependent, default=xla_loop, **kernels)
    else:
        loop = xla_loop
    values, progress, iterations = loop(initial_values)
    return _greedy_solution(mdp, values, iterations, progress, tol)


# Policy evaluation: exact below this many states, matrix-free above (method="auto"). The
# dense solve costs S^2 memory and S^3 / 3 flops: at S = 1024 that is 8 MB and ~0.4 GFLOP
# (tens of ms on a CPU), and its result is exact to rounding; past it the Krylov solve below
# is faster on every layout (each matrix-vector product costs one ``expect``).
AUTO_EXACT_MAX_STATES = 1024
EVALUATION_METHODS = ("exact", "iterative", "auto")
# BiCGSTAB iterations per refinement round (van der Vorst 1992; two products each). Chosen
# over restarted GMRES(20) from jax.scipy.sparse.linalg, whose Arnoldi step cost 5x the
# products on a 2-core CPU (S = 10^5, K = 3) for a similar residual reduction per product.
KRYLOV_ITERATIONS = 10


def _resolve_method(method: str, num_states: int) -> str:
    if method not in EVALUATION_METHODS:
        raise ValueError(f"method is {method!r}, expected one of {EVALUATION_METHODS}")
    if method == "auto":
        return "exact" if num_states <= AUTO_EXACT_MAX_STATES else "iterative"
    return method


@dataclasses.dataclass(frozen=True)
class _Chain:
    """The Markov chain of one policy on a layout: ``expect(values [S]) -> [S]`` =
    sum_s' P_pi(s, s') values(s'), and ``reward [S]`` = R_pi, both 0 on terminal states.

    For a deterministic policy on a layout with ``restrict`` (every layout of the package) the
    chain keeps only the chosen action: the rows of a dense or sparse layout (dense [S, 1, S],
    sparse :class:`jaxmdp.mdp.ChosenRows` [S, K]), so a product reads 1/A of the layout; on a
    grid each cell's action (:class:`jaxmdp.grid.ChosenMoves`), so a product makes no [S, A]
    array; on the structured layout its functions at those actions only
    (:class:`jaxmdp.structured.ChosenActions`, 1/A of the evaluations). For probabilities (or
    layouts without ``restrict``) it mixes ``expect`` over actions.
    """

    mdp: MDP
    restricted: object  # a layout with one action per state, or None
    probs: jax.Array  # [S, A] (unused when restricted)
    reward: jax.Array  # [S]

    @classmethod
    def of(cls, mdp: MDP, policy: jax.Array) -> _Chain:
        dtype = mdp.reward.dtype
        if jnp.issubdtype(policy.dtype, jnp.integer) and hasattr(mdp.transition, "restrict"):
            actions = policy.astype(jnp.int32)
            restricted = mdp.transition.restrict(actions)
            reward = jnp.take_along_axis(mdp.reward, actions[:, None], axis=1)[:, 0]
            probs = jnp.zeros((), dtype)
        else:
            restricted = None
            probs = bellman.policy_probabilities(policy, mdp.num_actions).astype(dtype)
            reward = jnp.sum(probs * mdp.reward, axis=-1)
        return cls(mdp, restricted, probs, jnp.where(mdp.terminal, 0.0, reward))

    def expect(self, values: jax.Array) -> jax.Array:
        values = jnp.where(self.mdp.terminal, 0.0, values)
        if self.restricted is not None:
            expected = self.restricted.expect(values)[:, 0]
        else:
            expected = jnp.sum(self.probs * self.mdp.expect(values), axis=-1)
        return jnp.where(self.mdp.terminal, 0.0, expected)

    def backup(self, values: jax.Array) -> jax.Array:
        """(T_pi V)(s) = R_pi(s) + gamma (P_pi V)(s); 0 on terminal states."""
        return self.reward + self.mdp.discount * self.expect(values)


def _evaluate_exactly(mdp: MDP, policy_probs: jax.Array) -> jax.Array:
    """Solves (I - gamma P_pi) V = R_pi with V = 0 on terminal states. [S, A] -> [S]."""
    dtype = mdp.reward.dtype
    policy_probs = policy_probs.astype(dtype)
    transition = jnp.where(mdp.terminal[:, None], 0.0, mdp.policy_matrix(policy_probs))
    reward = jnp.where(mdp.terminal, 0.0, jnp.sum(policy_probs * mdp.reward, axis=-1))
    system = jnp.eye(mdp.num_states, dtype=dtype) - mdp.discount * transition
    # LU factor + solve: the same result as jnp.linalg.solve, about half the compile time.
    return jax.scipy.linalg.lu_solve(jax.scipy.linalg.lu_factor(system), reward)


def _evaluate_iteratively(chain: _Chain, start, tol, max_products, progress_every=None):
    """V^pi by BiCGSTAB on the matrix-free operator v -> v - gamma P_pi v, refined on its
    TRUE residual r = T_pi V - V until ||r||_inf <= tol (1 - gamma) (tol with discount 1).

    Since (I - gamma P_pi)(V - V^pi) = V - T_pi V, ||V - V^pi||_inf <= ||r||_inf / (1 - gamma):
    the stopping rule gives ||V - V^pi||_inf <= tol. Each round is 10 BiCGSTAB iterations
    (20 products) for the correction from the current V on the current residual (a round where
    BiCGSTAB breaks down or does not lower the residual is replaced by 20 sweeps of T_pi, a
    contraction); rounds stop
    at the tolerance, at the precision floor of the dtype (16 ulps of max |V|), after a round
    that does not lower the residual (rounding of the products), or after ``max_products``
    matrix-vector products.

    Returns ``(values [S], residual [], products [] int32)``.
    """
    discount = chain.mdp.discount
    threshold = jnp.where(discount < 1.0, tol * (1.0 - discount), tol)

    def operator(values):
        return values - discount * chain.expect(values)

    def residual_of(values):
        return _sup(chain.mdp, chain.backup(values) - values)

    def keep_going(carry):
        values, residual, previous, products = carry
        limit = jnp.maximum(threshold, _precision_floor(values))
        # A round that does not lower the residual has hit the rounding of the products
        # (float32: about K ulps of max |V|, above the 16-ulp floor): stop there.
        return (residual > limit) & (residual < previous) & (products < max_products)

    def body(carry):
        values, residual, _, products = carry
        # A relative tolerance of a few ulps stops BiCGSTAB before it breaks down (rho or
        # omega 0 once the residual is at rounding level, which gives NaN); a round that
        # still breaks down contributes nothing and ends the refinement.
        correction, _ = jax.scipy.sparse.linalg.bicgstab(
            operator,
            chain.backup(values) - values,
            tol=8 * jnp.finfo(values.dtype).eps,
            atol=0.0,
            maxiter=KRYLOV_ITERATIONS,
        )
        correction = jnp.where(jnp.isfinite(correction), correction, 0.0)
        improved = jnp.where(chain.mdp.terminal, 0.0, values + correction)
        new_residual = residual_of(improved)

        def successive_approximation():
            # BiCGSTAB broke down or stagnated (it can on non-normal P_pi): the same number of
            # products as sweeps of T_pi, a sup-norm contraction, so the round still gains.
            swept = jax.lax.fori_loop(
                0,
                2 * KRYLOV_ITERATIONS,
                lambda _, v: jnp.where(chain.mdp.terminal, 0.0, chain.backup(v)),
                values,
            )
            return swept, residual_of(swept)

        improved, new_residual = jax.lax.cond(
            new_residual < residual, lambda: (improved, new_residual), successive_approximation
        )
        better = new_residual < residual  # keep the best iterate of a stagnating round
        return (
            jnp.where(better, improved, values),
            jnp.where(better, new_residual, residual),
            residual,
            products + 4 * KRYLOV_ITERATIONS + 2,
        )

    start = jnp.where(chain.mdp.terminal, 0.0, start)
    infinity = jnp.asarray(jnp.inf, start.dtype)
    values, residual, _, products = progress_module.while_loop(
        keep_going,
        body,
        (start, residual_of(start), infinity, jnp.asarray(1, jnp.int32)),
        every=progress_every,
        total=max_products // (2 * KRYLOV_ITERATIONS + 1),
        desc="policy_evaluation",
    )
    return values, residual, products


def policy_evaluation(
    mdp: MDP,
    policy: jax.Array,
    *,
    method: str = "auto",
    tol: float = 1e-6,
    max_iterations: int = 100_000,
    progress_every: int | None = None,
) -> Solution:
    """V^pi for a policy given as [S] int actions or [S, A] probabilities.

    Methods:
      ``"exact"``: solves the dense linear system (I - gamma P_pi) V = R_pi by LU (S^2
        memory, S^3 time; needs ``policy_matrix``); exact to rounding.
      ``"iterative"``: matrix-free BiCGSTAB on v -> v - gamma P_pi v (each product one
        ``expect``), refined until the true residual ||T_pi V - V||_inf <= tol (1 - gamma),
        which guarantees ||V - V^pi||_inf <= tol (discount < 1; with discount 1, terminal
        states and a proper policy: residual <= tol, no a-priori bound). ``converged`` is
        False when ``max_iterations`` products ran out or the dtype cannot resolve the
        threshold (the residual is then reported, and still bounds the error by
        residual / (1 - gamma)).
      ``"auto"`` (default): exact while S <= ``AUTO_EXACT_MAX_STATES`` (1024), else iterative.

    Args:
      progress_every: iterative method: report every this many Krylov rounds (static).

    Returns:
      A :class:`Solution` whose ``policy`` is the given policy, ``residual`` is
      ||T_pi V - V||_inf and ``iterations`` counts matrix-vector products (1 when exact).
    """
    method = _resolve_method(method, mdp.num_states)
    policy = jnp.asarray(policy)
    if is_concrete(policy):
        _check_policy_shape(policy, mdp.num_states, mdp.num_actions)
        _check_policy(policy, mdp.num_actions)
    probs = bellman.policy_probabilities(policy, mdp.num_actions)
    check_terminal_reachable(mdp, probs)
    check_working_memory(
        mdp, f"policy_evaluation(method={method!r})", dense_solve=method == "exact"
    )
    solution = _policy_evaluation(mdp, policy, tol, max_iterations, method, progress_every)
    return implicit.attach_solution(mdp, solution, probs)  # gradients through V = T_pi V


def _check_policy_shape(policy: jax.Array, num_states: int, num_actions: int) -> None:
    integer = jnp.issubdtype(policy.dtype, jnp.integer)
    if policy.shape == (num_states,) and not integer:
        raise ValueError(
            f"policy has shape {policy.shape} and dtype {policy.dtype}: a policy of shape "
            f"[S] = ({num_states},) holds action indices and must have an integer dtype "
            f"(e.g. policy.astype(int)); probabilities have shape [S, A] = "
            f"({num_states}, {num_actions})"
        )
    if (integer and policy.shape != (num_states,)) or (
        not integer and policy.shape != (num_states, num_actions)
    ):
        raise ValueError(
            f"policy has shape {policy.shape} (dtype {policy.dtype}), expected [S] = "
            f"({num_states},) int actions or [S, A] = ({num_states}, {num_actions}) "
            "probabilities"
        )


def _check_policy(policy: jax.Array, num_actions: int) -> None:
    """Concrete policies: [S] actions in [0, A), or [S, A] rows of probabilities summing
    to 1 (an out-of-range action would one-hot to a zero row and be evaluated silently)."""
    values = np.asarray(policy)
    if np.issubdtype(values.dtype, np.integer):
        bad = np.flatnonzero((values < 0) | (values >= num_actions))
        if bad.size:
            raise ValueError(
                f"policy[{bad[0]}] is {values[bad[0]]}, expected an action in [0, {num_actions})"
            )
        return
    bad = np.argwhere(~(np.isfinite(values) & (values >= 0)))
    if bad.size:
        s, a = bad[0]
        raise ValueError(
            f"policy[{s}, {a}] is {values[s, a]:.6g}, expected a finite probability >= 0"
        )
    sums = values.sum(axis=-1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > PROBABILITY_TOLERANCE)
    if bad.size:
        raise ValueError(
            f"policy[{bad[0]}, :] sums to {sums[bad[0]]:.6g}, expected 1 "
            f"(tolerance {PROBABILITY_TOLERANCE:g})"
        )


@functools.partial(jax.jit, static_argnames=("method", "progress_every"))
def _policy_evaluation(mdp, policy, tol, max_iterations, method, progress_every=None) -> Solution:
    if method == "exact":
        probs = bellman.policy_probabilities(policy, mdp.num_actions).astype(mdp.reward.dtype)
        values = _evaluate_exactly(mdp, probs)
        iterations = jnp.asarray(1, jnp.int32)
        chain = _Chain.of(mdp, policy)
        residual = _sup(mdp, chain.backup(values) - values)
        converged = jnp.array(True)
    else:
        chain = _Chain.of(mdp, policy)
        values, residual, iterations = _evaluate_iteratively(
            chain, jnp.zeros_like(mdp.initial), tol, max_iterations, progress_every
        )
        converged = residual <= jnp.where(mdp.discount < 1.0, tol * (1.0 - mdp.discount), tol)
    return Solution(
        values=values,
        q_values=bellman.q_values(mdp, values),
        policy=policy,
        iterations=iterations,
        residual=residual,
        converged=converged,
    )


def policy_iteration(
    mdp: MDP,
    *,
    method: str = "auto",
    tol: float = 1e-6,
    max_iterations: int = 1_000,
    max_evaluation_products: int = 10_000,
    initial_policy: jax.Array | None = None,
    progress_every: int | None = None,
) -> Solution:
    """Howard's policy iteration (Puterman 6.4), exact or matrix-free evaluation.

    Starts from ``initial_policy``, by default the greedy policy for V = 0 (with discount 1:
    a proper policy that reaches a terminal state from everywhere, so the first evaluation is
    well posed); masked actions in ``initial_policy`` are replaced at the first improvement.
    Each iteration evaluates the current policy and improves it; improvement keeps the
    current action unless another is strictly better by more than a slack, so it stops on a
    stable policy. ``iterations`` counts evaluations: with ``max_iterations=k`` the returned
    ``values`` are V of pi_(k-1) (pi_0 = ``initial_policy``). The returned ``policy`` is the
    greedy policy of the final values with the lowest index on ties. ``converged`` is True
    when the policy was stable within ``max_iterations`` (and, iterative, every evaluation
    met its tolerance).

    Evaluation (``method``, see :func:`policy_evaluation`): ``"exact"`` is a dense LU solve;
    ``"iterative"`` is BiCGSTAB on the matrix-free operator, warm-started from the previous
    policy's values, to ||V - V^pi||_inf <= e = tol (1 - gamma) / (2 (1 + gamma)) (at most
    ``max_evaluation_products`` products each); ``"auto"`` (default) is exact while
    S <= 1024. With iterative evaluation the improvement slack also covers the evaluation
    error (2 gamma e) and its rounding part (64 ulps of |q|) is capped at tol (1 - gamma) / 2,
    so a stable policy's values have ||T V - V|| <= tol (1 - gamma) / 2 + 2 gamma e +
    (1 - gamma) e = tol (1 - gamma), hence ||V - V*||_inf <= tol; ``converged`` checks that
    bound on the returned values (residual <= tol (1 - gamma); with discount 1: <= tol), so it
    is False where the dtype cannot resolve it (float32 with a tiny ``tol``).
    """
    method = _resolve_method(method, mdp.num_states)
    check_terminal_reachable(mdp)
    check_working_memory(mdp, f"policy_iteration(method={method!r})", dense_solve=method == "exact")
    if initial_policy is None and is_concrete(mdp.discount):
        # Eager: pick the start in Python, so the main program compiles without the other one.
        discounted = float(mdp.discount) < 1.0
        initial_policy = _greedy_start(mdp) if discounted else proper_policy(mdp)
    solution = _policy_iteration(
        mdp, max_iterations, initial_policy, method, tol, max_evaluation_products, progress_every
    )
    return implicit.attach_solution(mdp, solution)  # gradients through V* = T_greedy V*


@jax.jit
def _greedy_start(mdp: MDP) -> jax.Array:
    return bellman.greedy_policy(mdp, jnp.zeros_like(mdp.initial))


@functools.partial(jax.jit, static_argnames=("method", "progress_every"))
def _policy_iteration(
    mdp,
    max_iterations,
    initial_policy,
    method="exact",
    tol=1e-8,
    max_evaluation_products=10_000,
    progress_every=None,
) -> Solution:
    if initial_policy is None:
        initial_policy = jax.lax.cond(
            mdp.discount < 1.0,
            lambda: bellman.greedy_policy(mdp, jnp.zeros_like(mdp.initial)),
            lambda: proper_policy(mdp),
        )
    initial_policy = jnp.asarray(initial_policy).astype(jnp.int32)
    discounted = mdp.discount < 1.0
    certificate = jnp.where(discounted, tol * (1.0 - mdp.discount), tol)  # on ||T V - V||
    # Iterative, discounted: half the certificate for the evaluation ((1 + gamma) e, see the
    # docstring), half for the improvement's rounding slack.
    evaluation_tol = jnp.where(discounted, certificate / (2.0 * (1.0 + mdp.discount)), tol)
    evaluation_error = 0.0 if method == "exact" else 2.0 * mdp.discount * evaluation_tol
    slack_cap = jnp.where(discounted & (method != "exact"), certificate / 2.0, jnp.inf)

    def improve(policy, values):
        q = bellman.q_values(mdp, values)
        best = bellman.masked_argmax(mdp, q)
        current = jnp.take_along_axis(q, policy[:, None], axis=1)[:, 0]
        available = jnp.take_along_axis(mdp.action_mask, policy[:, None], axis=1)[:, 0]
        current = jnp.where(available, current, -jnp.inf)
        best_q = jnp.take_along_axis(q, best[:, None], axis=1)[:, 0]
        slack = 64.0 * jnp.finfo(q.dtype).eps * jnp.maximum(1.0, jnp.abs(best_q))
        slack = jnp.minimum(slack, slack_cap)
        return jnp.where(best_q - current > slack + evaluation_error, best, policy)

    def evaluate(policy, values):
        if method == "exact":
            return _evaluate_exactly(mdp, jax.nn.one_hot(policy, mdp.num_actions)), jnp.array(True)
        chain = _Chain.of(mdp, policy)
        values, residual, _ = _evaluate_iteratively(
            chain, values, evaluation_tol, max_evaluation_products
        )
        return values, residual <= jnp.where(discounted, evaluation_tol * (1 - mdp.discount), tol)

    def keep_going(carry):
        _, _, changed, _, iteration = carry
        return changed & (iteration < max_iterations)

    def body(carry):
        policy, values, _, evaluated, iteration = carry
        values, met = evaluate(policy, values)
        new_policy = improve(policy, values)
        return new_policy, values, jnp.any(new_policy != policy), evaluated & met, iteration + 1

    start = (
        initial_policy,
        jnp.zeros_like(mdp.initial),
        jnp.array(True),
        jnp.array(True),
        jnp.asarray(0, jnp.int32),
    )
    _, values, changed, evaluated, iterations = progress_module.while_loop(
        keep_going, body, start, every=progress_every, total=max_iterations, desc="policy_iteration"
    )
    q = bellman.q_values(mdp, values)
    residual = _sup(mdp, bellman.masked_max(mdp, q) - values)
    if method != "exact":  # the certificate ||T V - V|| <= tol (1 - gamma), not the flags
        evaluated = residual <= certificate
    return Solution(
        values=values,
        q_values=q,
        policy=bellman.masked_argmax(mdp, q),
        iterations=iterations,
        residual=residual,
        converged=~changed & evaluated,
    )


def modified_policy_iteration(
    mdp: MDP,
    *,
    evaluation_sweeps: int = 100,
    tol: float = 1e-6,
    max_iterations: int = 100_000,
    progress_every: int | None = None,
) -> Solution:
    """Modified policy iteration (Puterman 6.5) as MDPSolver runs it (Andersen & Andersen,
    github.com/areenberg/MDPSolver, ``ModifiedPolicyIteration.cpp``, standard updates).

    Each iteration k: one optimality backup T V_k with its greedy policy pi_k and
    D_k = T V_k - V_k; then partial evaluation W_0 = T V_k, W_(j+1) = T_pi_k W_j for at most
    ``evaluation_sweeps`` sweeps (the partial evaluation limit, MDPSolver's ``parIterLim``,
    default 100 as there), stopped early once span(W_(j+1) - W_j) <= 2 tol (1 - gamma) / gamma;
    V_(k+1) is the last W. ``evaluation_sweeps=0`` is value iteration; a large limit with the
    early stop tends to policy iteration. Each evaluation sweep reads only the policy's row
    of the layout (``restrict``: 1/A of a backup).

    Stopping (span seminorm, as MDPSolver): when span(D_k) <= 2 tol (1 - gamma) / gamma it
    returns the MacQueen midpoint of T V_k (MDPSolver returns the lower bound of 6.6.12 after
    span <= tol (1 - gamma) / gamma; the midpoint is within tol of V* at twice the threshold),
    so ||V - V*||_inf <= tol (discount < 1), with a greedy policy for T V_k that is
    2 tol-optimal (with discount 1: ||T V_k - V_k||_inf <= tol, no shift).
    ``iterations`` counts improvement steps.
    """
    check_terminal_reachable(mdp)
    check_working_memory(mdp, "modified_policy_iteration")
    solution = _modified_policy_iteration(
        mdp, tol, max_iterations, evaluation_sweeps, progress_every
    )
    return implicit.attach_solution(mdp, solution)  # gradients through V* = T_greedy V*


@functools.partial(jax.jit, static_argnames="progress_every")
def _modified_policy_iteration(
    mdp, tol, max_iterations, evaluation_sweeps, progress_every=None
) -> Solution:
    threshold = 2.0 * _stopping_threshold(mdp.discount, tol)

    def backup(values):
        q = bellman.q_values(mdp, values)
        return bellman.masked_max(mdp, q), bellman.masked_argmax(mdp, q)

    def span(difference):
        difference = jnp.where(mdp.terminal, 0.0, difference)
        return jnp.max(difference) - jnp.min(difference)

    def partial_evaluation(policy, backed_up):
        chain = _Chain.of(mdp, policy)

        def keep_evaluating(carry):
            _, change, sweep = carry
            return (change > threshold) & (sweep < evaluation_sweeps)

        def sweep(carry):
            values, _, count = carry
            new = chain.backup(values)
            return new, span(new - values), count + 1

        infinity = jnp.asarray(jnp.inf, backed_up.dtype)
        return jax.lax.while_loop(keep_evaluating, sweep, (backed_up, infinity, 0))[0]

    def keep_going(carry):
        *_, progress, iteration = carry
        return _keep_going(mdp, progress, tol, iteration, max_iterations)

    def body(carry):
        _, backed_up, policy, _, iteration = carry
        evaluated = partial_evaluation(policy, backed_up)
        next_backed_up, next_policy = backup(evaluated)
        progress = _Progress.of(mdp, next_backed_up, evaluated)
        return evaluated, next_backed_up, next_policy, progress, iteration + 1

    values = jnp.zeros_like(mdp.initial)
    backed_up, policy = backup(values)
    start = (
        values,
        backed_up,
        policy,
        _Progress.of(mdp, backed_up, values),
        jnp.asarray(0, jnp.int32),
    )
    _, backed_up, _, progress, iterations = progress_module.while_loop(
        keep_going,
        body,
        start,
        every=progress_every,
        total=max_iterations,
        desc="modified_policy_iteration",
    )
    return _greedy_solution(mdp, backed_up, iterations, progress, tol)


@functools.partial(jax.jit, static_argnames="horizon")
def finite_horizon(mdp: MDP, horizon: int, terminal_values: jax.Array | None = None) -> Solution:
    """Backward induction over ``horizon`` (static) steps with ``lax.scan``.

    V_H = ``terminal_values`` (default 0), V_t = max_a R + gamma P V_{t+1}.

    Returns:
      A :class:`Solution` with values [H + 1, S], q_values [H, S, A], policy [H, S]
      (policy[t] is the decision at step t), iterations = H, residual 0, converged True.
    """
    last = jnp.zeros_like(mdp.initial) if terminal_values is None else terminal_values

    def step(values_next, _):
        q = bellman.q_values(mdp, values_next)
        values = bellman.masked_max(mdp, q)
        return values, (values, q, bellman.masked_argmax(mdp, q))

    _, (values, q, policy) = jax.lax.scan(step, last, None, length=horizon, reverse=True)
    return Solution(
        values=jnp.concatenate([values, last[None]], axis=0),
        q_values=q,
        policy=policy,
        iterations=jnp.asarray(horizon, jnp.int32),
        residual=jnp.zeros((), values.dtype),
        converged=jnp.array(True),
    )


@jax.jit
def relative_value_iteration(
    mdp: MDP,
    *,
    tol: float = 1e-6,
    max_iterations: int = 100_000,
    reference_state: int = 0,
    aperiodicity: float = 0.5,
) -> AverageRewardSolution:
    """Relative value iteration for the average-reward criterion (discount is ignored).

    h_{k+1} = h_k + tau (T h_k - h_k - (T h_k - h_k)(ref)), with (T h)(s) = max_a R + P h and
    tau = ``aperiodicity`` in (0, 1] (the aperiodicity transform, Puterman 8.5.4, so periodic
    chains converge too). For unichain or weakly communicating MDPs, min(T h - h) <= g* <=
    max(T h - h) for every h (Puterman 8.5.5); it stops when the span is <= tol and returns the
    midpoint, so |gain - g*| <= tol / 2 (also when the dtype cannot resolve tol: the loop then
    stops at 16 ulps of max |h| with ``converged`` False and |gain - g*| <= residual / 2).
    Terminal states are zero-reward absorbing states.
    """

    def operator(bias):
        q = mdp.reward + mdp.expect(bias)
        q = jnp.where(mdp.terminal[:, None], bias[:, None], q)
        return q, bellman.masked_max(mdp, q) - bias

    def span(difference):
        return jnp.max(difference) - jnp.min(difference)

    def keep_going(carry):
        bias, difference, iteration = carry
        limit = jnp.maximum(tol, _precision_floor(bias))
        return (span(difference) > limit) & (iteration < max_iterations)

    def body(carry):
        bias, difference, iteration = carry
        bias = bias + aperiodicity * (difference - difference[reference_state])
        return bias, operator(bias)[1], iteration + 1

    bias = jnp.zeros_like(mdp.initial)
    start = (bias, operator(bias)[1], jnp.asarray(0, jnp.int32))
    bias, difference, iterations = jax.lax.while_loop(keep_going, body, start)
    q, difference = operator(bias)
    return AverageRewardSolution(
        gain=(jnp.max(difference) + jnp.min(difference)) / 2,
        bias=bias,
        q_values=q,
        policy=bellman.masked_argmax(mdp, q),
        iterations=iterations,
        residual=span(difference),
        converged=span(difference) <= tol,
    )


__all__ = [
    "AverageRewardSolution",
    "Solution",
    "finite_horizon",
    "modified_policy_iteration",
    "policy_evaluation",
    "policy_iteration",
    "relative_value_iteration",
    "value_iteration",
]
