"""jaxmdp.pg.linear_gaussian: exact moments, gradients and directions on linear-Gaussian systems.

Independent checks: central finite differences and jax.grad of the forward-only expected
return (for FB and RTS), Monte-Carlo rollouts (for the return and the likelihood-ratio
gradient), long finite horizons (for the stationary fixed point), and scipy's discrete Riccati
and Lyapunov solvers (for the LQR optimum and the Stein equation).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from jax.flatten_util import ravel_pytree

from jaxmdp.pg import linear_gaussian as lg

STATES, ACTIONS = 3, 2
SIZE = STATES + ACTIONS


def spd(rng, n, scale=0.3):
    x = rng.normal(size=(n, n))
    return x @ x.T * scale / n + 0.2 * np.eye(n)


def problem(discount=0.9):
    """A random stable 3-state, 2-action system, a controller and both reward kinds."""
    rng = np.random.default_rng(0)
    system = lg.LinearGaussianSystem(
        initial_mean=jnp.asarray(rng.normal(size=STATES)),
        initial_cov=jnp.asarray(spd(rng, STATES)),
        transition=jnp.asarray(rng.normal(size=(STATES, STATES)) * 0.4),
        control=jnp.asarray(rng.normal(size=(STATES, ACTIONS)) * 0.5),
        noise_cov=jnp.asarray(spd(rng, STATES)),
        discount=discount,
    )
    params = lg.ControllerParams(
        gain=jnp.asarray(rng.normal(size=(ACTIONS, STATES)) * 0.1),
        offset=jnp.asarray(rng.normal(size=ACTIONS) * 0.2),
        std=jnp.asarray(0.7, float),  # not weakly typed, as unravelled w are (shared programs)
    )
    gaussian = lg.GaussianReward(
        target=jnp.asarray(rng.normal(size=2)),
        matrix=jnp.asarray(rng.normal(size=(2, SIZE))),
        cov=jnp.asarray(spd(rng, 2) + np.eye(2)),
    )
    quadratic = lg.QuadraticReward(
        weight=jnp.asarray(np.diag([1.0, 2.0, 1.0, 0.5, 0.5])),
        target=jnp.zeros(SIZE),
        offset=15.0,  # large enough for a positive reward-weighted measure at w_0
    )
    return system, params, {"gaussian": gaussian, "quadratic": quadratic}


def flat(tree):
    return np.asarray(ravel_pytree(tree)[0])


def relative_error(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


# Most of this file's time is XLA compiling, one program per horizon (static) and reward type,
# so the finite horizons the properties do not depend on are all HORIZON, and the references
# below are jitted once and shared between tests.
HORIZON = 10


@functools.partial(jax.jit, static_argnames="horizon")
def occupancy(system, params, horizon):
    """sum_t gamma^t moments of p_t (the Fisher's measure) over ``horizon`` steps."""
    return lg.occupancy_moments(lg.closed_loop(system, params), system.discount, horizon)


weighted_moments = jax.jit(lg.rts_moments, static_argnums=3)  # sum_t q_t by RTS


@jax.jit
def policy_curvature(params, moments):
    """[P, P] -d^2/dw^2 expected_log_policy(w, moments) at ``params`` over every coordinate of
    ravel_pytree(params) (-H2 for the reward-weighted moments, the Fisher G for occupancy)."""
    theta, unravel = ravel_pytree(params)
    return -jax.hessian(lambda w: lg.expected_log_policy(unravel(w), moments))(theta)


@pytest.mark.parametrize("kind", ["gaussian", "quadratic"])
def test_forward_backward_and_rts_gradients_equal_finite_differences(x64, kind):
    system, params, rewards = problem()
    reward, horizon = rewards[kind], HORIZON
    rts = flat(lg.gradient(system, reward, params, horizon, "rts"))
    fb = flat(lg.gradient(system, reward, params, horizon, "forward_backward"))
    theta, unravel = ravel_pytree(params)

    def value(w):
        return float(lg.expected_return(system, reward, unravel(w), horizon))

    step = 1e-5
    central = np.array(
        [
            (value(theta + step * e) - value(theta - step * e)) / (2 * step)
            for e in np.eye(theta.size)
        ]
    )
    assert relative_error(fb, rts) < 1e-10
    assert relative_error(rts, central) < 1e-6


@pytest.mark.parametrize("kind", ["gaussian", "quadratic"])
def test_infinite_horizon_fixed_point_is_the_limit_of_long_discounted_horizons(x64, kind):
    system, params, rewards = problem(discount=0.8)
    reward = rewards[kind]
    stationary_start = jax.jit(lg.stationary_system)(system, params)
    stationary = lg.InfiniteHorizon(start="stationary")
    infinite = flat(lg.gradient(system, reward, params, stationary))
    # gamma^2000 = 1e-194: the truncation is far below rounding (H = 2000: the programs of
    # the test below)
    finite = flat(lg.gradient(stationary_start, reward, params, 2000))
    assert relative_error(finite, infinite) < 1e-10
    np.testing.assert_allclose(
        float(lg.expected_return(stationary_start, reward, params, 2000)),
        float(lg.expected_return(system, reward, params, stationary)),
        rtol=1e-12,
    )


@pytest.mark.parametrize("kind", ["gaussian", "quadratic"])
def test_lectures_infinite_horizon_from_the_start_is_a_long_finite_horizon(x64, kind):
    """horizon=None: the first tau-hat terms from the system's own start, then the stationary
    tail. Reference: the finite RTS recursion over H = 2000 from the same start (gamma^2000 is
    1e-92, so its truncation is far below rounding); gradient, return and the natural
    direction (the occupancy tail; its reference G^-1 g with the Fisher of the occupancy over
    H) agree to 1e-6."""
    system, params, rewards = problem(discount=0.9)
    reward = rewards[kind]
    lecture = None  # InfiniteHorizon(): from the start, tau-hat = 100 (0.9^100 = 3e-5)
    assert lg.InfiniteHorizon() == lg.InfiniteHorizon(start="initial", transient=100)
    long = 2000
    np.testing.assert_allclose(
        float(lg.expected_return(system, reward, params, lecture)),
        float(lg.expected_return(system, reward, params, long)),
        rtol=1e-6,
    )
    # the finite references: the gradient, and the natural direction G^-1 g with the Fisher
    # G of the occupancy over H (the curvature of expected_log_policy, as direction has it)
    gradient = flat(lg.gradient(system, reward, params, long))
    fisher = policy_curvature(params, occupancy(system, params, long))
    finite = {"steepest": gradient, "natural": np.linalg.solve(np.asarray(fisher), gradient)}
    for method in ("steepest", "natural"):  # steepest is the gradient
        infinite = flat(lg.direction(system, reward, params, lecture, method))
        assert relative_error(infinite, finite[method]) < 1e-6, method
    # jax.grad of the scheme's return (through the transient and the stationary tail's
    # dependence on w) is the same gradient
    theta, unravel = ravel_pytree(params)
    through_both = jax.grad(lambda w: lg.expected_return(system, reward, unravel(w), lecture))
    assert relative_error(np.asarray(through_both(theta)), finite["steepest"]) < 1e-6
    # the stationary start is a different objective (0.745 against 0.744 in the check)
    stationary = flat(lg.gradient(system, reward, params, lg.InfiniteHorizon(start="stationary")))
    assert relative_error(stationary, finite["steepest"]) > 1e-3


def lotka_volterra_from_zero_gain(discount):
    from jaxmdp import envs
    from jaxmdp.pg import linearise

    system, reward = linearise.lotka_volterra(envs.make("LotkaVolterra"))
    system = system.replace(discount=jnp.asarray(discount))
    return system, reward, lg.init_controller(system, std=0.3)


def test_lectures_infinite_horizon_runs_from_an_unstable_closed_loop(x64):
    """Lotka-Volterra from K = 0 (rho = 1.08): the stationary start refuses; from the start
    the discounted tail exists while gamma rho^2 < 1 (gamma = 0.8: 0.93), the stationary
    tail is absent and the first tau-hat = 100 terms carry the return (gamma^100 = 2e-10).
    Reference: the finite horizon H = 200 (gamma^200 = 4e-20) and central differences of
    its return. (Much longer finite horizons overflow: the covariance grows like rho^2t.)"""
    system, reward, params = lotka_volterra_from_zero_gain(0.8)
    radius = lg.spectral_radius(system, params)
    assert radius > 1.05 and 0.8 * radius**2 < 1
    with pytest.raises(ValueError, match="stationary start does not exist"):
        lg.gradient(system, reward, params, lg.InfiniteHorizon(start="stationary"))
    lecture = lg.InfiniteHorizon(transient=100)
    # steepest is the gradient (from the one program of every direction, natural's below)
    infinite = flat(lg.direction(system, reward, params, None, "steepest"))
    finite = flat(lg.gradient(system, reward, params, 200))
    assert np.all(np.isfinite(infinite)) and relative_error(infinite, finite) < 1e-8
    theta, unravel = ravel_pytree(params)
    value = jax.jit(lambda w: lg.expected_return(system, reward, unravel(w), 200))
    step = 1e-5
    picked = [0, 7, theta.size - 1]  # K[0, 0], K[1, 1], sigma
    central = np.array(
        [
            (value(theta + step * e) - value(theta - step * e)) / (2 * step)
            for e in np.eye(theta.size)[picked]
        ]
    )
    np.testing.assert_allclose(infinite[picked], central, rtol=1e-5)
    # natural needs the discounted second moment: finite here, and exact in its tail
    assert np.all(np.isfinite(flat(lg.direction(system, reward, params, lecture, "natural"))))
    with pytest.raises(ValueError, match=r"gamma rho\(A \+ B K\)\^2 = 0.9 \* 1.08.* >= 1"):
        lg.gradient(system.replace(discount=jnp.asarray(0.9)), reward, params, None)


def test_stein_and_stationary_covariance_match_scipy_lyapunov(x64):
    system, params, _ = problem()
    rhs = np.eye(SIZE)

    @jax.jit  # one program, not one per operation
    def solutions(system, params, rhs):
        loop = lg.closed_loop(system, params)
        return loop, lg.stationary_distribution(loop)[1], lg.solve_stein(loop.matrix, rhs, 0.7)

    loop, cov, got = solutions(system, params, jnp.asarray(rhs))
    expected = scipy.linalg.solve_discrete_lyapunov(np.asarray(loop.matrix), loop.noise_cov)
    np.testing.assert_allclose(np.asarray(cov), expected, atol=1e-12)
    expected = scipy.linalg.solve_discrete_lyapunov(np.sqrt(0.7) * np.asarray(loop.matrix), rhs)
    np.testing.assert_allclose(np.asarray(got), expected, atol=1e-12)


def test_monte_carlo_return_and_gradient_agree_within_their_standard_errors(x64):
    system, params, rewards = problem()
    reward, horizon, count = rewards["gaussian"], HORIZON, 8_000
    returns, gradients = lg.sample_returns(
        system, reward, params, jax.random.key(3), horizon=horizon, num_trajectories=count
    )
    exact = float(lg.expected_return(system, reward, params, horizon))
    error = np.std(np.asarray(returns)) / np.sqrt(count)
    assert abs(np.mean(returns) - exact) < 4 * error, (np.mean(returns), exact, error)
    samples = jax.vmap(lambda tree: ravel_pytree(tree)[0])(gradients)
    mean, sem = np.mean(samples, axis=0), np.std(samples, axis=0) / np.sqrt(count)
    exact_gradient = flat(lg.gradient(system, reward, params, horizon))
    assert np.all(np.abs(mean - exact_gradient) < 4.5 * sem), (mean, exact_gradient, sem)


def scipy_lqr_gain(system, reward):
    """Discounted LQR: the DARE of (sqrt(gamma) A, sqrt(gamma) B, Q, R) (Bertsekas, Dynamic
    Programming and Optimal Control, Vol. 1, Sec. 4.1, with the discount folded into A, B)."""
    gamma = float(system.discount)
    a, b = np.asarray(system.transition), np.asarray(system.control)
    weight = np.asarray(reward.weight)
    q, r = weight[:STATES, :STATES], weight[STATES:, STATES:]
    riccati = scipy.linalg.solve_discrete_are(np.sqrt(gamma) * a, np.sqrt(gamma) * b, q, r)
    return -np.linalg.solve(r + gamma * b.T @ riccati @ b, gamma * b.T @ riccati @ a)


def test_em_reaches_the_discounted_lqr_optimum(x64):
    system, params, rewards = problem()
    reward = rewards["quadratic"]
    optimum = scipy_lqr_gain(system, reward)
    np.testing.assert_allclose(lg.lqr_gain(system, reward), optimum, atol=1e-10)
    at_optimum = params.replace(gain=jnp.asarray(optimum), offset=jnp.zeros(ACTIONS))
    # steepest is the gradient (the program of the lectures' test, quadratic reward)
    gradient = lg.direction(system, reward, at_optimum, None, "steepest")
    assert np.max(np.abs(np.asarray(gradient.gain))) < 1e-9
    em = lg.train(
        system, reward, params, method="em", num_iterations=2000, horizon=None, learn_std=False
    )
    # EM with a reward shift converges linearly and slowly (the shift dilutes the M-step)
    np.testing.assert_allclose(np.asarray(em.params.gain), optimum, atol=1e-6)
    np.testing.assert_allclose(np.asarray(em.params.offset), 0.0, atol=1e-6)
    assert float(em.params.std) == 0.7
    assert np.all(np.diff(np.asarray(em.returns)) > -1e-9)  # EM never decreases U


def test_train_runs_equals_one_train_per_run(x64):
    """train_runs (one vmapped program) gives each run what train gives it alone, with mixed
    methods (every direction evaluated, lax.switch as a select) and with one method (only that
    direction compiled)."""
    system, params, rewards = problem()
    reward, horizon = rewards["quadratic"], HORIZON
    # run order em, natural; groups in LG_METHODS order, natural first: the runs are reordered
    for methods, rates in ((["em", "natural"], [0.5, 0.2]), ("steepest", [0.01, 0.003])):
        runs = lg.train_runs(
            system,
            reward,
            params,
            methods=methods,
            learning_rates=rates,
            num_iterations=5,
            horizon=horizon,
        )
        names = [methods] * len(rates) if isinstance(methods, str) else methods
        for run, (method, rate) in enumerate(zip(names, rates, strict=True)):
            alone = lg.train(
                system,
                reward,
                params,
                method=method,
                learning_rate=rate,
                num_iterations=5,
                horizon=horizon,
            )
            np.testing.assert_allclose(runs.returns[run], alone.returns, rtol=1e-10)
            np.testing.assert_allclose(
                flat(jax.tree_util.tree_map(lambda leaf, run=run: leaf[run], runs.params)),
                flat(alone.params),
                rtol=1e-10,
                atol=1e-12,
            )


def test_newton_equals_em_for_fixed_std_and_natural_solves_the_fisher(x64):
    system, params, rewards = problem()
    reward, horizon = rewards["gaussian"], HORIZON
    newton = lg.direction(system, reward, params, horizon, "newton", learn_std=False)
    em = lg.direction(system, reward, params, horizon, "em", learn_std=False)
    np.testing.assert_allclose(flat(newton), flat(em), rtol=1e-8, atol=1e-12)
    # natural: G d = g on (K, m), with the Fisher of the Gaussian policy
    # G = sum_t gamma^t E_{p_t}[psi psi^T] / sigma^2 (x) I (Kakade 2001; psi = [s; 1])
    natural = lg.direction(system, reward, params, horizon, "natural", learn_std=False)
    measure = occupancy(system, params, horizon)
    gram = np.block(
        [
            [
                np.asarray(measure.second)[:STATES, :STATES],
                np.asarray(measure.first)[:STATES, None],
            ],
            [np.asarray(measure.first)[None, :STATES], np.asarray(measure.mass)[None, None]],
        ]
    )
    grad = lg.gradient(system, reward, params, horizon)
    grad_matrix = np.concatenate([np.asarray(grad.gain), np.asarray(grad.offset)[:, None]], 1)
    expected = grad_matrix @ np.linalg.inv(gram) * float(params.std) ** 2
    np.testing.assert_allclose(np.asarray(natural.gain), expected[:, :STATES], rtol=1e-8)
    np.testing.assert_allclose(np.asarray(natural.offset), expected[:, STATES], rtol=1e-8)
    assert float(natural.std) == 0.0


def test_natural_and_steepest_carry_the_reward_scale_newton_and_em_do_not(x64):
    """Issue 36: the natural direction G^-1 g scales with the reward (g is linear in R, the
    Fisher G does not see R), while -H2 scales with R too, so Newton and EM are unchanged. An
    absolute step size therefore cannot suit natural on every problem (the arms' rewards are
    tiny at the start): :func:`lg.step_units` gives each a step of the reward's scale."""
    system, params, rewards = problem()
    reward, horizon, scale = rewards["quadratic"], HORIZON, 1e-3
    # R = offset - (z - z*)^T W (z - z*): scaling offset and W scales R
    scaled = lg.QuadraticReward(
        weight=reward.weight * scale, target=reward.target, offset=reward.offset * scale
    )
    for method, power in (("steepest", 1), ("natural", 1), ("newton", 0), ("em", 0)):
        original = flat(lg.direction(system, reward, params, horizon, method))
        rescaled = flat(lg.direction(system, scaled, params, horizon, method))
        np.testing.assert_allclose(rescaled, original * scale**power, rtol=1e-8, atol=1e-14)


def test_step_units_undo_the_reward_scale(x64):
    """A step of c times :func:`lg.step_units` moves w by the same amount whatever the
    reward's scale; the units are 1 / lambda_max(-H2) and Z_occ / Z_Q, recomputed here from
    the Hessian of expected_log_policy and the two measures' masses."""
    system, params, rewards = problem()
    reward, horizon, scale = rewards["quadratic"], HORIZON, 1e-3
    scaled = lg.QuadraticReward(
        weight=reward.weight * scale, target=reward.target, offset=reward.offset * scale
    )
    units = lg.step_units(system, reward, params, horizon)
    scaled_units = lg.step_units(system, scaled, params, horizon)
    for method in ("steepest", "natural"):
        np.testing.assert_allclose(scaled_units[method], units[method] / scale, rtol=1e-8)
        step = flat(lg.direction(system, reward, params, horizon, method)) * units[method]
        scaled_step = flat(lg.direction(system, scaled, params, horizon, method))
        np.testing.assert_allclose(scaled_step * scaled_units[method], step, rtol=1e-7)
    weighted = weighted_moments(system, reward, params, horizon)
    curvature = policy_curvature(params, weighted)
    np.testing.assert_allclose(
        units["steepest"], 1.0 / np.linalg.eigvalsh(np.asarray(curvature))[-1], rtol=1e-10
    )
    occupancy_mass = occupancy(system, params, horizon).mass
    np.testing.assert_allclose(
        units["natural"], float(occupancy_mass) / float(weighted.mass), rtol=1e-10
    )


def test_the_return_bound_holds_and_is_attained(x64):
    """U <= return_bound for both rewards and horizons; a system held at the Gaussian
    reward's mode (no drift, tiny noise) earns the bound, 1 / sqrt(det(2 pi L)) a step."""
    system, params, rewards = problem()
    for reward in rewards.values():
        for horizon in (HORIZON, None):
            bound = lg.return_bound(reward, system.discount, lg.InfiniteHorizon())
            if horizon is not None:
                bound = lg.return_bound(reward, system.discount, horizon)
            assert float(lg.expected_return(system, reward, params, horizon)) <= float(bound)
    tiny = 1e-10 * jnp.eye(1)
    held = lg.LinearGaussianSystem(
        initial_mean=jnp.zeros(1),
        initial_cov=tiny,
        transition=jnp.zeros((1, 1)),
        control=jnp.zeros((1, 1)),
        noise_cov=tiny,
        discount=0.9,
    )
    mode = lg.GaussianReward(
        target=jnp.zeros(1), matrix=jnp.asarray([[1.0, 0.0]]), cov=0.5 * jnp.eye(1)
    )
    controller = lg.ControllerParams(
        gain=jnp.zeros((1, 1)), offset=jnp.zeros(1), std=jnp.asarray(1.0)
    )
    value = float(lg.expected_return(held, mode, controller, 20))
    expected = (1 - 0.9**20) / (1 - 0.9) / np.sqrt(2 * np.pi * 0.5)  # the mode, each step
    np.testing.assert_allclose(float(lg.return_bound(mode, 0.9, 20)), expected, rtol=1e-12)
    np.testing.assert_allclose(value, expected, rtol=1e-6)


def test_returns_above_the_bound_are_marked_not_reported(x64):
    """A diverging closed loop's moments can round to a finite U far above any the reward
    allows (bench_continuous saw 1e50 against a bound of 5e-11): training marks it NaN."""
    _, _, rewards = problem()
    reward = rewards["gaussian"]
    bound = float(lg.return_bound(reward, 0.9, 10))
    values = jnp.asarray([0.5 * bound, bound, 2.0 * bound, 1e50, -1.0])
    marked = np.asarray(lg.directions._bounded_return(values, reward, 0.9, 10))
    np.testing.assert_array_equal(np.isnan(marked), [False, False, True, True, False])
    np.testing.assert_array_equal(marked[[0, 1, 4]], np.asarray(values)[[0, 1, 4]])


def test_a_direction_at_a_diverged_return_raises(x64, monkeypatch):
    """direction computed from moments whose U is above the reward's bound (a diverging closed
    loop: 1e50 against 5e-11 in bench_continuous) raises instead of returning finite numbers;
    at the same w with an honest U it returns them."""
    system, params, rewards = problem()
    reward = rewards["gaussian"]
    honest = lg.direction(system, reward, params, HORIZON, "natural")
    assert np.all(np.isfinite(flat(honest)))
    computed = lg.directions._direction_jit

    def diverged(*args, **kwargs):
        ascent, analysis = computed(*args, **kwargs)
        return ascent, analysis.replace(expected_return=jnp.asarray(1e50))

    monkeypatch.setattr(lg.directions, "_direction_jit", diverged)
    with pytest.raises(FloatingPointError, match="direction: the expected return is 1e"):
        lg.direction(system, reward, params, HORIZON, "natural")


def test_em_with_std_is_the_weighted_maximum_likelihood(x64):
    """The M-step maximises expected_log_policy(w, moments) over all of (K, m, sigma)."""
    system, params, rewards = problem()
    reward, horizon = rewards["gaussian"], HORIZON
    step = lg.direction(system, reward, params, horizon, "em")
    updated = jax.tree_util.tree_map(jnp.add, params, step)
    moments = weighted_moments(system, reward, params, horizon)
    stationary = flat(jax.jit(jax.grad(lg.expected_log_policy))(updated, moments))
    assert np.max(np.abs(stationary)) < 1e-9 * float(moments.mass)


def test_bad_inputs_raise_clear_errors(x64):
    system, params, rewards = problem()
    reward = rewards["gaussian"]
    with pytest.raises(ValueError, match="noise_cov is not positive definite"):
        lg.gradient(system.replace(noise_cov=-jnp.eye(STATES)), reward, params, 5)
    with pytest.raises(ValueError, match="initial_cov is not symmetric"):
        lg.gradient(system.replace(initial_cov=jnp.triu(jnp.ones((3, 3)))), reward, params, 5)
    with pytest.raises(ValueError, match="reward.cov is not positive definite"):
        lg.gradient(system, reward.replace(cov=jnp.zeros((2, 2))), params, 5)
    unstable = params.replace(gain=jnp.asarray(np.linalg.pinv(system.control) * 3.0))
    assert lg.spectral_radius(system, unstable) >= 1
    with pytest.raises(ValueError, match="unstable .spectral radius"):
        lg.gradient(system, reward, unstable, lg.InfiniteHorizon(start="stationary"))
    with pytest.raises(ValueError, match="QuadraticReward is unbounded"):
        lg.gradient(system.replace(discount=0.01), rewards["quadratic"], unstable, None)
    with pytest.raises(ValueError, match="InfiniteHorizon.start is 'stationry'"):
        lg.gradient(system, reward, params, lg.InfiniteHorizon(start="stationry"))
    # a finite horizon is fine with the same gain
    assert np.all(np.isfinite(flat(lg.gradient(system, reward, unstable, HORIZON))))
    with pytest.raises(ValueError, match="needs system.discount < 1"):
        lg.expected_return(system.replace(discount=1.0), reward, params, None)
    with pytest.raises(ValueError, match="params.std is -0.5"):
        lg.gradient(system, reward, params.replace(std=jnp.asarray(-0.5)), 5)
    with pytest.raises(ValueError, match=r"params.gain has shape \(3, 3\), expected \(2, 3\)"):
        lg.gradient(system, reward, params.replace(gain=jnp.zeros((3, 3))), 5)
    with pytest.raises(ValueError, match="horizon is 0"):
        lg.gradient(system, reward, params, 0)
    with pytest.raises(ValueError, match="inference is 'kalman'"):
        lg.gradient(system, reward, params, 5, inference="kalman")
    # EM with a quadratic reward whose shift leaves a negative reward-weighted measure
    costs = rewards["quadratic"].replace(offset=0.0)
    with pytest.raises(ValueError, match="needs a positive reward-weighted measure"):
        lg.train(
            system, costs, params, method="em", num_iterations=5, horizon=None, learn_std=False
        )


def test_restricted_gain_em_is_each_actions_least_squares_on_its_own_states(x64):
    """gain_mask: the gradient is the full one on the mask and 0 off it; EM's M-step is, per
    action i, the weighted least squares of a_i on [s_j (mask[i, j] = 1); 1] (reference: the
    normal equations solved in NumPy from the RTS moments)."""
    system, params, rewards = problem()
    reward, horizon = rewards["gaussian"], HORIZON
    mask = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    params = params.replace(gain=params.gain * mask)
    full = lg.gradient(system, reward, params, horizon)
    restricted = lg.gradient(system, reward, params, horizon, gain_mask=mask)
    np.testing.assert_allclose(np.asarray(restricted.gain), np.asarray(full.gain) * mask)
    step = lg.direction(system, reward, params, horizon, "em", gain_mask=mask)
    updated = jax.tree_util.tree_map(jnp.add, params, step)
    moments = weighted_moments(system, reward, params, horizon)
    second, first, mass = (
        np.asarray(leaf) for leaf in (moments.second, moments.first, moments.mass)
    )
    for i in range(ACTIONS):
        states = np.flatnonzero(mask[i])
        gram = np.block(
            [
                [second[np.ix_(states, states)], first[states, None]],
                [first[None, states], np.array([[mass]])],
            ]
        )
        cross = np.concatenate([second[STATES + i, states], [first[STATES + i]]])
        solution = np.linalg.solve(gram, cross)
        np.testing.assert_allclose(np.asarray(updated.gain)[i, states], solution[:-1], rtol=1e-9)
        np.testing.assert_allclose(float(updated.offset[i]), solution[-1], rtol=1e-9)
    np.testing.assert_array_equal(np.asarray(updated.gain)[mask == 0], 0.0)
    # sigma: the weighted residual variance of the restricted fit
    residual_map = np.concatenate([-np.asarray(updated.gain), np.eye(ACTIONS)], axis=1)
    offset = np.asarray(updated.offset)
    square = (
        np.trace(residual_map @ second @ residual_map.T)
        - 2 * offset @ residual_map @ first
        + mass * offset @ offset
    )
    np.testing.assert_allclose(float(updated.std) ** 2, square / (ACTIONS * mass), rtol=1e-9)
    with pytest.raises(ValueError, match=r"params.gain\[0, 1\] is .* where gain_mask is 0"):
        lg.gradient(system, reward, params.replace(gain=jnp.ones((2, 3))), 5, gain_mask=mask)


def test_lotka_volterra_restricted_controller_has_thirteen_parameters(x64):
    """The lecture's N = 6 controller: a diagonal gain, an offset and sigma, w in R^13; a few
    EM iterations keep the gain diagonal and raise U."""
    system, reward, params = lotka_volterra_from_zero_gain(1.0)
    mask = np.eye(6)
    free = lg.directions.free_coordinates(params, True, jnp.asarray(mask))
    assert int(np.sum(np.asarray(free))) == 13
    result = lg.train(
        system, reward, params, method="em", num_iterations=3, horizon=20, gain_mask=mask
    )
    gains = np.asarray(result.trajectory.gain)
    assert np.all(gains[:, mask == 0] == 0.0)
    assert float(result.returns[-1]) > float(result.returns[0])
