"""jaxmdp.pg.linear_gaussian: exact moments, gradients and directions on linear-Gaussian systems.

Independent checks: central finite differences and jax.grad of the forward-only expected
return (for FB and RTS), Monte-Carlo rollouts (for the return and the likelihood-ratio
gradient), long finite horizons (for the stationary fixed point), and scipy's discrete Riccati
and Lyapunov solvers (for the LQR optimum and the Stein equation).
"""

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
        std=jnp.asarray(0.7),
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


@pytest.mark.parametrize("kind", ["gaussian", "quadratic"])
def test_forward_backward_and_rts_gradients_equal_finite_differences(x64, kind):
    system, params, rewards = problem()
    reward, horizon = rewards[kind], 6
    rts = flat(lg.gradient(system, reward, params, horizon, "rts"))
    fb = flat(lg.gradient(system, reward, params, horizon, "forward_backward"))
    theta, unravel = ravel_pytree(params)
    value = jax.jit(lambda w: lg.expected_return(system, reward, unravel(w), horizon))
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
    stationary_start = lg.stationary_system(system, params)
    infinite = flat(lg.gradient(system, reward, params, None))
    # gamma^300 = 1e-29: the truncation is far below rounding
    finite = flat(lg.gradient(stationary_start, reward, params, 300))
    assert relative_error(finite, infinite) < 1e-10
    np.testing.assert_allclose(
        float(lg.expected_return(stationary_start, reward, params, 300)),
        float(lg.expected_return(system, reward, params, None)),
        rtol=1e-12,
    )


def test_stein_and_stationary_covariance_match_scipy_lyapunov(x64):
    system, params, _ = problem()
    loop = lg.closed_loop(system, params)
    _, cov = lg.stationary_distribution(loop)
    expected = scipy.linalg.solve_discrete_lyapunov(np.asarray(loop.matrix), loop.noise_cov)
    np.testing.assert_allclose(np.asarray(cov), expected, atol=1e-12)
    rhs = np.eye(SIZE)
    got = lg.solve_stein(loop.matrix, jnp.asarray(rhs), 0.7)
    expected = scipy.linalg.solve_discrete_lyapunov(np.sqrt(0.7) * np.asarray(loop.matrix), rhs)
    np.testing.assert_allclose(np.asarray(got), expected, atol=1e-12)


def test_monte_carlo_return_and_gradient_agree_within_their_standard_errors(x64):
    system, params, rewards = problem()
    reward, horizon, count = rewards["gaussian"], 6, 8_000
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
    gradient = lg.gradient(system, reward, at_optimum, None)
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
    reward, horizon = rewards["quadratic"], 8
    for methods, rates in ((["steepest", "em", "natural"], [0.01, 0.5, 0.2]), ("em", [1.0, 0.3])):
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
    reward, horizon = rewards["gaussian"], 10
    newton = lg.direction(system, reward, params, horizon, "newton", learn_std=False)
    em = lg.direction(system, reward, params, horizon, "em", learn_std=False)
    np.testing.assert_allclose(flat(newton), flat(em), rtol=1e-8, atol=1e-12)
    # natural: G d = g on (K, m), with the Fisher of the Gaussian policy
    # G = sum_t gamma^t E_{p_t}[psi psi^T] / sigma^2 (x) I (Kakade 2001; psi = [s; 1])
    natural = lg.direction(system, reward, params, horizon, "natural", learn_std=False)
    occupancy = jax.jit(
        lambda s, w: lg.occupancy_moments(lg.closed_loop(s, w), s.discount, horizon)
    )(system, params)
    gram = np.block(
        [
            [
                np.asarray(occupancy.second)[:STATES, :STATES],
                np.asarray(occupancy.first)[:STATES, None],
            ],
            [np.asarray(occupancy.first)[None, :STATES], np.asarray(occupancy.mass)[None, None]],
        ]
    )
    grad = lg.gradient(system, reward, params, horizon)
    grad_matrix = np.concatenate([np.asarray(grad.gain), np.asarray(grad.offset)[:, None]], 1)
    expected = grad_matrix @ np.linalg.inv(gram) * float(params.std) ** 2
    np.testing.assert_allclose(np.asarray(natural.gain), expected[:, :STATES], rtol=1e-8)
    np.testing.assert_allclose(np.asarray(natural.offset), expected[:, STATES], rtol=1e-8)
    assert float(natural.std) == 0.0


def test_em_with_std_is_the_weighted_maximum_likelihood(x64):
    """The M-step maximises expected_log_policy(w, moments) over all of (K, m, sigma)."""
    system, params, rewards = problem()
    reward, horizon = rewards["gaussian"], 10
    step = lg.direction(system, reward, params, horizon, "em")
    updated = jax.tree_util.tree_map(jnp.add, params, step)
    moments = jax.jit(lg.rts_moments, static_argnums=3)(system, reward, params, horizon)
    stationary = flat(jax.grad(lg.expected_log_policy)(updated, moments))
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
        lg.gradient(system, reward, unstable, None)
    # a finite horizon is fine with the same gain
    assert np.all(np.isfinite(flat(lg.gradient(system, reward, unstable, 4))))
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
