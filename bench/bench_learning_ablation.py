"""Where td.q_learning's time goes against the plain loop (issue 15): one change at a time.

Q-learning on ``GridWorld-Open-10`` (learning rate 0.1, epsilon 0.1), 500 steps, 65536
agents on a GPU (512 on CPU), scan unroll 1 and 8. Each row is a vmapped loop, timed in the
same process (compile apart), with its agent-steps per second and its count of device
kernels per step (``fusion`` computations in the compiled HLO's loop body, a proxy for
launches):

- ``plain``: bench_learning.plain_learner, the ten lines a user would write (keys split
  once per step from a pre-split [T] array, epsilon-greedy by ``randint`` and ``uniform``).
- ``plain + scatter hints``: the same with the library's ``.at[].add`` hints.
- ``library stream, plain loop``: a plain scan that reproduces td.q_learning's randomness
  (``jaxmdp.td.draws``: step t's env key ``fold_in(run_key, t)`` and two exploration words,
  one Threefry call) and its update; its Q tables are checked bitwise against
  td.q_learning's.
- ``library stream, next row from the rows before the scatter``: the same bits, with the
  next action's row computed from the row read before the update (``where(next_obs == obs,
  row.at[action].add(increment), row)``) instead of read back from the updated table: one
  read of the table per step instead of two.
- ``library stream, keys drawn per block``: the same with the block's draws computed before
  the scan (the same bits).
- ``library stream, flat [S * A] table``: the same with the table flattened.
- ``library stream, first-index greedy``: the same draws, but the greedy action is the first
  maximiser (no tie-breaking), as in the plain loop.
- ``previous stream (A + 2 uniforms)``: the stream td used before (``split(fold_in(run_key,
  t))`` into env and noise keys, ``A + 2`` uniforms: A break the greedy ties, the next one
  decides whether to explore): what the draws the library replaced cost.
- ``td.q_learning (metrics=none)`` and ``(metrics=full)``, with the backend's default
  ``driver.DRAW_AHEAD_STEPS`` (GPU: 128 steps ahead; CPU: every step draws its own).
- ``td.q_learning (metrics=none), drawn N ahead``: the same with the keys and noise of N steps
  drawn in one vmapped call before those steps' scan (N = 1: every step draws its own).

``--profile WORD ...`` also records, for the rows whose method contains a word, the device
time of each kernel of the loop per step (``jax.profiler``; GPU only), and ``--hlo FILE``
writes their compiled programs' text.

Usage: python bench/bench_learning_ablation.py [--quick] [--agents N] [--steps T]
  [--unrolls U ...] [--cases WORD ...] [--profile WORD ...] [--hlo FILE]
"""

from __future__ import annotations

import argparse
import os
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_learning import (  # noqa: E402
    EPSILON,
    LEARNING_RATE,
    NUM_STEPS,
    SCATTER_HINTS,
    library_learner,
    plain_learner,
)
from common import kernel_profile, markdown_table, time_compiled, write_result  # noqa: E402

from jaxmdp import envs  # noqa: E402
from jaxmdp.td import draws, driver  # noqa: E402

GPU = jax.devices()[0].platform == "gpu"


def library_stream(
    env,
    num_steps: int,
    unroll: int,
    keys_per_block: bool,
    flat: bool = False,
    exploration_draws: str = "library",
    next_row_before_scatter: bool = False,
):
    """td.q_learning's randomness and update (metrics="none") as a plain scan; ``flat``
    keeps the table as [S * A] (rows read with dynamic_slice, the update at s A + a);
    ``exploration_draws`` "first_index" (greedy without tie-breaking) or "previous" (the
    A + 2 uniforms of the stream td used before) change the exploration (then the bits
    differ); ``next_row_before_scatter`` computes the next action's row from the row
    before the update (the same bits)."""
    params = env.default_params
    num_states = env.observation_space(params).n
    num_actions = env.action_space(params).n
    discount = jnp.asarray(env.to_mdp(params).discount)
    dtype = jnp.zeros(()).dtype
    epsilon = jnp.asarray(EPSILON)

    def act(q_row, words):
        if exploration_draws == "library":
            return draws.epsilon_greedy_action(q_row, epsilon, words)
        if exploration_draws == "previous":  # A uniforms break ties, the next decides
            explore = words[num_actions] < epsilon
            competes = explore | (q_row >= q_row.max())
            return jnp.argmax(jnp.where(competes, words[:num_actions], -1.0)).astype(jnp.int32)
        explore = draws.uniform(words[0], dtype) < epsilon
        random_action = jnp.minimum(
            jnp.floor(draws.uniform(words[1], dtype) * num_actions), num_actions - 1
        )
        return jnp.where(explore, random_action, jnp.argmax(q_row)).astype(jnp.int32)

    def first_words(key):
        if exploration_draws == "previous":
            return jax.random.uniform(key, (num_actions + 2,), dtype)
        return draws.initial_words(key)

    def step_draws(key_run, t):
        if exploration_draws == "previous":
            key_env, key_noise = jax.random.split(jax.random.fold_in(key_run, t))
            return key_env, jax.random.uniform(key_noise, (num_actions + 2,), dtype)
        return draws.step_draws(key_run, t)

    def agent(key):
        key_init, key_run = jax.random.split(key)
        key_reset, key_agent = jax.random.split(key_init)
        obs, env_state = env.reset(key_reset, params)
        obs = jnp.asarray(obs, jnp.int32)
        q = jnp.zeros((num_states * num_actions,) if flat else (num_states, num_actions), dtype)

        def row(q, state):
            if flat:
                return jax.lax.dynamic_slice(q, (state * num_actions,), (num_actions,))
            return q[state]

        def added(q, state, action, value):
            if flat:
                return q.at[state * num_actions + action].add(value, **SCATTER_HINTS)
            return q.at[state, action].add(value, **SCATTER_HINTS)

        action = act(row(q, obs), first_words(key_agent))

        def step(carry, drawn):
            q, obs, action, env_state = carry
            key_env, words = drawn
            next_obs, env_state, reward, terminated, _, info = env.step(
                key_env, env_state, action, params
            )
            reached = jnp.asarray(info["final_observation"], jnp.int32)
            discount_t = jnp.where(terminated, 0.0, discount).astype(dtype)
            here = row(q, obs)[action]
            td_error = jnp.asarray(reward, dtype) + discount_t * jnp.max(row(q, reached)) - here
            increment = jnp.asarray(LEARNING_RATE, dtype) * td_error
            next_obs = jnp.asarray(next_obs, jnp.int32)
            if next_row_before_scatter:  # the row after the update, from the row before it
                before = row(q, next_obs)
                next_row = jnp.where(next_obs == obs, before.at[action].add(increment), before)
                q = added(q, obs, action, increment)
            else:
                q = added(q, obs, action, increment)
                next_row = row(q, next_obs)
            return (q, next_obs, act(next_row, words), env_state), None

        times = jnp.arange(num_steps, dtype=jnp.int32)
        if keys_per_block:
            xs = jax.vmap(step_draws, (None, 0))(key_run, times)
            body = step
        else:
            xs = times

            def body(carry, t):
                return step(carry, step_draws(key_run, t))

        (q, *_), _ = jax.lax.scan(body, (q, obs, action, env_state), xs, unroll=unroll)
        return q.reshape(num_states, num_actions)

    return jax.vmap(agent)


def drawn_ahead(fn, steps: int):
    """``fn`` traced with ``steps`` steps' randomness drawn ahead (driver.DRAW_AHEAD_STEPS)."""
    backend = jax.default_backend()

    def traced(keys):
        saved = driver.DRAW_AHEAD_STEPS.get(backend)
        driver.DRAW_AHEAD_STEPS[backend] = steps
        try:
            return fn(keys)
        finally:
            if saved is None:
                del driver.DRAW_AHEAD_STEPS[backend]
            else:
                driver.DRAW_AHEAD_STEPS[backend] = saved

    return traced


def kernels_per_step(text: str, unroll: int) -> int | None:
    """Fusion computations called in the while-loop body of compiled HLO ``text``, divided by
    the unroll."""
    bodies = re.findall(r"body=(%?[\w.\-]+)", text)
    if not bodies:
        return None
    counts = []
    for body in set(bodies):
        name = body.lstrip("%")
        match = re.search(rf"^%?{re.escape(name)} .*?\n}}", text, re.S | re.M)
        if match:
            counts.append(len(re.findall(r"\bfusion\(|kind=k\w+", match.group(0))))
    return max(counts) // unroll if counts else None


def write_rows(rows: list[dict], quick: bool) -> None:
    """Writes the JSON and prints the table (after each unroll, so a run cut short keeps
    what it measured)."""
    table = markdown_table(
        ["method", "unroll", "agents", "agent-steps/s", "x plain", "kernels/step", "Q = td's"],
        [
            [
                r["method"],
                r["unroll"],
                r["agents"],
                f"{r['agent_steps_per_s']:.3g}",
                f"{r['x_plain']:.3g}",
                r["kernels_per_step"],
                r["q_equals_td_q_learning"],
            ]
            for r in rows
        ],
    )
    print(table)
    write_result("learning_ablation" + ("-quick" if quick else ""), rows, table)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--agents", type=int, default=65536 if GPU else 512)
    parser.add_argument("--steps", type=int, default=NUM_STEPS)
    parser.add_argument("--unrolls", type=int, nargs="*", default=[1, 8])
    parser.add_argument(
        "--cases", nargs="*", default=None, help="only the methods containing one of these"
    )
    parser.add_argument(
        "--profile", nargs="*", default=[], help="profile the methods containing one of these (GPU)"
    )
    parser.add_argument("--hlo", default=None, help="write the profiled programs' HLO here")
    args = parser.parse_args()
    num_agents = 256 if args.quick else args.agents
    num_steps = 200 if args.quick else args.steps
    env = envs.make("GridWorld-Open-10")
    keys = jax.random.split(jax.random.key(0), num_agents)
    rows = []
    for unroll in args.unrolls:
        cases = [
            ("plain", plain_learner("q_learning", env, num_steps, unroll)),
            ("plain + scatter hints", plain_learner("q_learning", env, num_steps, unroll, True)),
            ("library stream, plain loop", library_stream(env, num_steps, unroll, False)),
            (
                "library stream, next row from the rows before the scatter",
                library_stream(env, num_steps, unroll, False, next_row_before_scatter=True),
            ),
            ("library stream, keys drawn per block", library_stream(env, num_steps, unroll, True)),
            (
                "library stream, flat [S * A] table",
                library_stream(env, num_steps, unroll, False, flat=True),
            ),
            (
                "library stream, first-index greedy",
                library_stream(env, num_steps, unroll, False, exploration_draws="first_index"),
            ),
            (
                "previous stream (A + 2 uniforms)",
                library_stream(env, num_steps, unroll, False, exploration_draws="previous"),
            ),
            (
                "td.q_learning (metrics=none)",
                library_learner("q_learning", env, num_steps, unroll, "none"),
            ),
            (
                "td.q_learning (metrics=full)",
                library_learner("q_learning", env, num_steps, unroll, "full"),
            ),
            *[
                (
                    f"td.q_learning (metrics=none), drawn {ahead} ahead",
                    drawn_ahead(
                        library_learner("q_learning", env, num_steps, unroll, "none"), ahead
                    ),
                )
                for ahead in (1, 8, 32, 128)
            ],
        ]
        if args.cases:
            cases = [
                case
                for case in cases
                if case[0] == "plain" or any(word in case[0] for word in args.cases)
            ]
        plain_rate = None
        tables = {}
        start = len(rows)
        for method, fn in cases:
            timing = time_compiled(fn, keys, repeats=5)
            rate = num_agents * num_steps / timing["seconds"]
            plain_rate = plain_rate or rate
            compiled = jax.jit(fn).lower(keys).compile()  # its output and its HLO, one compile
            out = compiled(keys)
            tables[method] = np.asarray(out[0] if isinstance(out, tuple) else out)
            rows.append(
                {
                    "method": method,
                    "unroll": unroll,
                    "agents": num_agents,
                    "steps": num_steps,
                    "agent_steps_per_s": rate,
                    "x_plain": rate / plain_rate,
                    "kernels_per_step": kernels_per_step(compiled.as_text(), unroll),
                    **timing,
                }
            )
            if GPU and any(word in method for word in args.profile):
                try:
                    rows[-1]["kernels"] = kernel_profile(compiled, keys, per=num_steps)
                except Exception as error:  # a trace the machine cannot take: say so, go on
                    rows[-1]["kernels"] = f"no profile: {type(error).__name__}: {error}"
                if args.hlo:
                    with open(args.hlo, "a") as hlo:
                        hlo.write(f"==== {method} (unroll {unroll})\n{compiled.as_text()}\n")
            print(rows[-1], flush=True)
        library_q = tables["td.q_learning (metrics=none)"]
        for row in rows[start:]:
            row["q_equals_td_q_learning"] = bool(np.array_equal(tables[row["method"]], library_q))
        write_rows(rows, args.quick)


if __name__ == "__main__":
    main()
