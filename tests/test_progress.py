"""jaxmdp.progress: reports from inside jit / vmap, counted through a Reporter."""

import functools
import inspect
import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmdp
from jaxmdp import envs, progress, solvers, td


class Counter:
    """A Reporter that records every (done, total) it receives."""

    def __init__(self):
        self.calls = []

    def update(self, done, total):
        self.calls.append((done, total))


def _body(carry, x):
    return carry + x, carry


def test_reports_every_n_steps_under_jit():
    counter = Counter()
    run = jax.jit(lambda xs: progress.scan(_body, 0.0, xs, every=10, reporter=counter))
    final, ys = run(jnp.ones(100))
    jax.effects_barrier()
    assert float(final) == 100.0 and ys.shape == (100,)
    assert sorted(counter.calls) == [(d, 100) for d in range(10, 101, 10)]
    assert progress.num_reports(100, 10) == 10


def test_last_partial_block_is_reported():
    counter = Counter()
    progress.scan(_body, 0.0, jnp.ones(95), every=10, reporter=counter)
    jax.effects_barrier()
    assert len(counter.calls) == progress.num_reports(95, 10) == 10
    assert max(counter.calls) == (95, 95)


def test_one_report_stream_for_a_vmapped_batch():
    counter = Counter()

    def member(x0):
        return progress.scan(_body, x0, jnp.ones(50), every=5, reporter=counter)[0]

    finals = jax.jit(jax.vmap(member))(jnp.arange(8.0))
    jax.effects_barrier()
    assert finals.shape == (8,)
    # 8 members, but the counter is unbatched: 10 reports, not 80.
    assert len(counter.calls) == 10


def _count_to(limit):
    """A while loop that counts to ``limit`` (a member's own number of iterations)."""
    return lambda carry: carry < limit, lambda carry: carry + 1


def test_vmapped_while_loop_reports_once_per_step_for_the_batch():
    """Issue 32: under vmap the loop's predicate is batched, so every member's counter is
    batched and a plain reporting cond becomes a select that reports per member at every
    iteration. The batch reports the members' largest count at 5, 10, 15, 20, then once at
    its end (23, 23: the longest member's 23 iterations)."""
    counter = Counter()

    def member(limit):
        cond_fun, body_fun = _count_to(limit)
        return progress.while_loop(cond_fun, body_fun, 0, every=5, total=100, reporter=counter)

    limits = jnp.array([7, 12, 23, 3])
    counts = jax.jit(jax.vmap(member))(limits)
    jax.effects_barrier()
    assert counts.tolist() == [7, 12, 23, 3]
    assert sorted(counter.calls) == [(5, 100), (10, 100), (15, 100), (20, 100), (23, 23)]
    counter.calls.clear()
    nested = jax.jit(jax.vmap(jax.vmap(member)))(limits.reshape(2, 2))
    jax.effects_barrier()
    assert nested.tolist() == [[7, 12], [23, 3]]
    assert sorted(counter.calls) == [(5, 100), (10, 100), (15, 100), (20, 100), (23, 23)]


def test_a_loop_that_stops_at_its_cap_on_a_report_closes_one_bar():
    """Regression: a loop stopping at its cap on a multiple of every reported (10, 10), which
    closes the bar, then (10, 10) again at its end, which opened and closed a second one. A
    loop stopping short of its cap there still closes its bar at its count."""
    counter = Counter()
    cond_fun, body_fun = _count_to(10)
    for cap in (10, 100):
        loop = functools.partial(progress.while_loop, every=5, total=cap, reporter=counter)
        assert int(jax.jit(loop, static_argnums=(0, 1))(cond_fun, body_fun, 0)) == 10
        jax.effects_barrier()
    assert counter.calls == [(5, 10), (10, 10), (5, 100), (10, 100), (10, 10)]


def _four_chain_mdps():
    """Four two-state chains (0 <-> 1, reward 1 in state 0) whose discounts make value
    iteration stop after different sweep counts."""
    prob = np.zeros((2, 1, 2), np.float32)
    prob[0, 0, 1] = prob[1, 0, 0] = 1.0
    reward = np.array([[1.0], [0.0]], np.float32)
    return jaxmdp.stack([jaxmdp.MDP.from_dense(prob, reward, d) for d in (0.5, 0.9, 0.95, 0.99)])


def _vmapped_solve(batch):
    """The batch's sweep counts, solved with progress_every=100 by a fresh trace: the solver
    makes its reporter when traced, so a cached trace would report to an earlier test's."""
    jax.clear_caches()
    solve = jax.jit(jax.vmap(lambda m: solvers.value_iteration(m, tol=1e-6, progress_every=100)))
    sweeps = solve(batch).iterations.tolist()
    jax.effects_barrier()
    return sweeps


def test_vmapped_value_iteration_reports_once_per_step_for_the_batch(monkeypatch):
    """Issue 32: vmap(value_iteration(m, tol=1e-6, progress_every=100)) over 4 MDPs
    reported per member, several times per reporting step. The batch reports every 100
    sweeps of its longest solve, then once at that solve's end."""
    counter = Counter()
    monkeypatch.setattr(progress, "TqdmReporter", lambda **kwargs: counter)
    sweeps = _vmapped_solve(_four_chain_mdps())
    longest = max(sweeps)
    assert len(set(sweeps)) > 1 and longest > 200, sweeps
    cap = inspect.signature(solvers.value_iteration).parameters["max_iterations"].default
    expected = [(done, cap) for done in range(100, longest + 1, 100)] + [(longest, longest)]
    assert sorted(counter.calls) == sorted(expected)


def test_vmapped_value_iteration_prints_one_bar(monkeypatch):
    """Issue 32, as printed: the batch draws ONE tqdm bar (one closed line) that ends at the
    longest solve's sweep count, not a bar or a line per member."""
    stream = io.StringIO()
    tqdm_reporter = progress.TqdmReporter
    monkeypatch.setattr(
        progress, "TqdmReporter", lambda **kwargs: tqdm_reporter(file=stream, **kwargs)
    )
    longest = max(_vmapped_solve(_four_chain_mdps()))
    printed = stream.getvalue()
    assert printed.count("\n") == 1 and printed.endswith("\n"), printed
    last = printed.rstrip("\n").split("\r")[-1]
    assert last.startswith("value_iteration") and f"{longest}/{longest}" in last, last


def test_off_by_default_matches_plain_scan():
    counter = Counter()
    xs = jnp.arange(7.0)
    got = progress.scan(_body, 1.0, xs, every=None, reporter=counter)
    want = jax.lax.scan(_body, 1.0, xs)
    jax.effects_barrier()
    assert counter.calls == []
    assert jnp.array_equal(got[0], want[0]) and jnp.array_equal(got[1], want[1])


def test_bad_every_is_rejected():
    with pytest.raises(ValueError, match="every is 0"):
        progress.scan(_body, 0.0, jnp.ones(3), every=0)


def test_tqdm_bar_closes_and_reopens():
    stream = io.StringIO()
    reporter = progress.TqdmReporter(file=stream, desc="unit")
    run = jax.jit(lambda xs: progress.scan(_body, 0.0, xs, every=4, reporter=reporter))
    run(jnp.ones(8))
    jax.effects_barrier()
    assert reporter.bar is None and "8/8" in stream.getvalue()
    run(jnp.ones(8))  # a second call draws a second, fresh bar
    jax.effects_barrier()
    assert stream.getvalue().count("unit") >= 2


def test_learner_progress_reports_once_per_block(monkeypatch):
    counter = Counter()
    monkeypatch.setattr(progress, "TqdmReporter", lambda **kwargs: counter)
    env = envs.make("GridWorld-SB4x4")
    keys = jax.random.split(jax.random.key(0), 4)

    def member(key):
        result = td.q_learning(
            env, None, key, num_steps=200, learning_rate=0.5, log_every=20, progress_every=40
        )
        return result.q_values

    run = jax.jit(jax.vmap(member))
    jax.block_until_ready(run(keys))
    jax.effects_barrier()
    # 10 blocks of 20 steps, a report every 2 blocks: 5 reports for all 4 agents.
    assert sorted(counter.calls) == [(d, 10) for d in (2, 4, 6, 8, 10)]


# -- progress where a user waits (issue 33 item 6) ---------------------------------------------
def _counting(monkeypatch):
    """A Counter every progress bar reports to, and fresh traces (a solver makes its
    reporter when traced, so a cached trace would report to an earlier test's)."""
    counter = Counter()
    monkeypatch.setattr(progress, "TqdmReporter", lambda **kwargs: counter)
    jax.clear_caches()
    return counter


def test_pg_train_reports_its_iterations(monkeypatch):
    from jaxmdp import pg

    # Two states, stay (action 0) or switch (action 1), reward 1 for being in state 1: the
    # uniform start policy is improvable.
    prob = np.zeros((2, 2, 2), np.float32)
    prob[0, 0, 0] = prob[1, 0, 1] = prob[0, 1, 1] = prob[1, 1, 0] = 1.0
    reward = np.array([[0.0, 0.0], [1.0, 1.0]], np.float32)
    mdp = jaxmdp.MDP.from_dense(prob, reward, 0.9)
    policy = pg.TabularSoftmax()
    counter = _counting(monkeypatch)
    result = pg.train(
        mdp, policy, policy.init(mdp), method="natural", num_iterations=10, progress_every=4
    )
    jax.effects_barrier()
    assert sorted(counter.calls) == [(4, 10), (8, 10), (10, 10)]
    assert result.returns.shape == (11,) and float(result.returns[-1]) > float(result.returns[0])


def _tiny_beetle():
    """BEETLE on the seed's Chain, tied, uniform prior, with hand-made belief points: the
    prior at every state, then the prior plus one and two observed outcomes at state 0."""
    from jaxmdp import bayes

    env = envs.make("Chain")
    tying = bayes.make_tying(**env.tying_tables("tied"))
    model = bayes.BayesModel.create(tying, env.reward_table(), 0.95)
    prior = bayes.prior_counts(tying)
    seen = prior + jnp.zeros_like(prior).at[0, 0].set(1.0)
    counts = jnp.stack([prior] * 5 + [seen, seen + seen - prior])
    points = bayes.BeliefPoints(state=jnp.array([0, 1, 2, 3, 4, 0, 0]), counts=counts)
    basis = bayes.make_basis(counts[4:], tying.component_mask)
    return env, model, prior, points, basis


def test_beetle_solve_and_agent_report_progress(monkeypatch):
    """The offline solve reports its backups, the online agent its steps (the agents' loop,
    jaxmdp.model.run_agent); the unreported programs are the plain scans
    (test_off_by_default_matches_plain_scan)."""
    from jaxmdp import bayes

    env, model, prior, points, basis = _tiny_beetle()
    counter = _counting(monkeypatch)
    solution = bayes.beetle_solve(model, points, basis, num_iterations=6, progress_every=2)
    jax.effects_barrier()
    assert sorted(counter.calls) == [(2, 6), (4, 6), (6, 6)]
    assert solution.residual.shape == (6,) and bool(jnp.all(jnp.isfinite(solution.values)))
    counter.calls.clear()
    key = jax.random.key(2)
    run = bayes.beetle_agent(env, None, key, model, solution, prior, num_steps=6, progress_every=3)
    jax.effects_barrier()
    assert sorted(counter.calls) == [(3, 6), (6, 6)]
    assert float(jnp.sum(run.belief.counts - prior)) == 6.0  # one count per step


def _member(hyper, key):
    return hyper["x"] * 2.0 + 0.0 * jax.random.uniform(key)


def test_sweep_bars_with_and_without_chunks(capsys):
    """Chunked: one bar step per chunk (5 members, 2 per chunk: 3/3). Unchunked: a one-step
    bar after a one-line note that says why there is no finer one and what gives one."""
    from jaxmdp import sweep

    values = {"x": jnp.arange(5.0)}
    chunked = sweep.run(_member, values, jax.random.key(0), chunk_size=2, progress=True)
    printed = capsys.readouterr().err
    assert "sweep chunks" in printed and "3/3" in printed, printed
    whole = sweep.run(_member, values, jax.random.key(0), progress=True)
    printed = capsys.readouterr().err
    note, *bar = printed.split("\n", 1)
    assert note.startswith("sweep.run: 5 members run as one vmapped call"), printed
    assert "chunk_size=" in note and "progress_every=" in note
    assert "1/1" in bar[0], printed
    np.testing.assert_array_equal(chunked, whole)
    np.testing.assert_array_equal(whole, 2.0 * np.arange(5.0))
    sweep.run(_member, values, jax.random.key(0))
    assert capsys.readouterr().err == ""  # progress is off by default


# -- compile notes -------------------------------------------------------------------------------
def _slow_to_trace(seconds):
    """A jitted function whose tracing takes ``seconds`` (a sleep at trace time), so it
    compiles for at least that long on any machine."""

    def slowly_traced(x):
        import time

        time.sleep(seconds)
        return x + 1.0

    return jax.jit(slowly_traced)


def test_a_long_first_compile_prints_one_note_naming_the_function():
    stream = io.StringIO()
    function = _slow_to_trace(0.6)
    first_input, second_input = jnp.zeros(3), jnp.ones(3)  # made before: no eager compiles
    with progress.compile_notes(after=0.2, stream=stream):
        assert progress.compile_notes_shown()
        function(first_input)
        first = stream.getvalue()
        function(second_input)  # cached: no compile, no note
        import time

        time.sleep(0.3)
    assert not progress.compile_notes_shown()
    # A loaded machine may note some other compile too; the function's own note is there once.
    assert first.splitlines().count("compiling slowly_traced ...") == 1, first
    assert stream.getvalue() == first


def test_compile_notes_are_off_by_default_and_quiet_for_short_compiles(capsys):
    import time

    assert not progress.compile_notes_shown()
    _slow_to_trace(0.3)(jnp.zeros(2))  # off: nothing, however long
    stream = io.StringIO()
    with progress.compile_notes(after=2.0, stream=stream):
        jax.jit(lambda x: x * 3.0)(jnp.zeros(4))  # compiles well within 2 s
        time.sleep(0.1)
    assert stream.getvalue() == ""
    assert capsys.readouterr().err == ""


def test_compile_notes_nest_and_restore_the_outer_setting():
    progress.show_compile_notes()
    try:
        with progress.compile_notes(after=0.5):
            assert progress.compile_notes_shown()
        assert progress.compile_notes_shown()  # the command's setting stands
    finally:
        progress.hide_compile_notes()
    assert not progress.compile_notes_shown()
    with pytest.raises(ValueError, match="after is -1"):
        progress.show_compile_notes(after=-1)


def test_compiled_name_joins_a_functions_stages():
    # The fun_name JAX gives each stage: tracing, then lowering and compiling.
    assert {progress.compiled_name(n) for n in ("_train", "jit(_train)", "jit__train")} == {"train"}


def test_the_demo_shows_compile_notes(monkeypatch, tmp_path):
    """jaxmdp demo turns the notes on for its sections (library calls leave them off)."""
    from jaxmdp import demo
    from jaxmdp.envs import quiet_mujoco

    seen = []
    monkeypatch.setattr(quiet_mujoco, "import_mjx", lambda: None)
    monkeypatch.setattr(
        demo, "SECTIONS", (lambda out, quick: seen.append(progress.compile_notes_shown()) or {},)
    )
    x64 = jax.config.jax_enable_x64
    try:
        assert demo.run(out=str(tmp_path), quick=True) == 0
    finally:
        jax.config.update("jax_enable_x64", x64)
    assert seen == [True] and not progress.compile_notes_shown()
