"""One value-iteration sweep of the sparse layout against its floors (issue 34, item 3).

The family is bench_scale's (MDPSolver's): S states, A = 5, K = 20 successors drawn uniformly,
exponential weights normalised, standard normal rewards, discount 0.9, here drawn on the
device with ``jax.random`` (the same distribution; drawing 10^9 entries with numpy takes
longer than the whole bench). A sweep is ``new = max_a (R + discount sum_k P V[next])`` and
the stopping statistic ``max |new - V|``, what every value-iteration sweep computes.

Rows, each timed on the same arrays in one process (median of the repeats, after a compile
reported apart):

- ``library``: ``jaxmdp.bellman.optimality_operator`` on ``MDP.from_sparse``, the sweep the
  solvers run, built inside the timed call (so a layout's preparation, the GPU's
  successor-major copy, counts in every call; a solve makes it once), and ``generic``:
  ``bellman.optimality_backup``;
- floors: ``stream`` reads prob and next_state once (a sum of each), ``gathers`` reads
  next_state and gathers ``V[next]`` (their sum), nothing else;
- candidate formulations of the same sweep: the K columns summed elementwise over the
  [S, A, K] arrays; the arrays stored [K, A, S] (states innermost: neighbouring threads read
  neighbouring states) as a column sum or a reduction over the leading axis; the same with
  each pair's successors sorted by index (gathers of neighbouring threads land closer); and
  bfloat16 probabilities on [K, A, S];
- the policy chain (policy evaluation's sweep): ``restrict``'s [S, K] rows, [K, S] columns
  summed, and the library's [K, S] chain of the successor-major copy
  (``SuccessorMajorBackups.restrict``, what a GPU solve of modified policy iteration sweeps;
  built here for the platform "gpu" whatever the device, so the row runs anywhere);
- the sweep a GPU solve of value iteration runs (``SuccessorMajorBackups.optimality_backup``
  over the prepared copy, with the stopping statistic), built for "gpu" likewise;
- the parts of a GPU solve outside its sweeps: the preparation (the successor-major copy,
  ``SparseTransition.solver_backups``) and one greedy step over it (``greedy_backup``,
  what modified policy iteration's improvement and both solvers' final policy run), built
  for "gpu" likewise;
- ``value_iteration`` and ``modified_policy_iteration`` to tol 1e-3, whole solves through the
  library under jit (so on a GPU through its successor-major backups), with their sweep
  counts; ``--profile`` adds each whole solve's device kernels (``jax.profiler``, GPU only:
  per kernel, its launches and device microseconds in one solve), to split what a solve
  spends outside its sweeps.

Every candidate's new values are checked against the library's (max abs difference in the
row). Usage: python bench/bench_sparse_sweep.py [--sizes 1000000 10000000] [--repeats 20]
[--variants WORD ...] [--profile] (only the rows whose name holds a word, the whole solves included:
``modified_policy_iteration``, ``whole solve``; the library's sweep always)
"""

from __future__ import annotations

import argparse
import functools
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (  # noqa: E402
    device_name,
    kernel_profile,
    markdown_table,
    time_compiled,
    write_result,
)

import jaxmdp  # noqa: E402
from jaxmdp import bellman  # noqa: E402

ACTIONS, SUCCESSORS, DISCOUNT = 5, 20, 0.9


def family(num_states: int, key: jax.Array):
    """(next_state [S, A, K] int32, prob [S, A, K] float32, reward [S, A] float32) drawn on
    the default device."""
    shape = (num_states, ACTIONS, SUCCESSORS)
    index_key, weight_key, reward_key = jax.random.split(key, 3)
    next_state = jax.random.randint(index_key, shape, 0, num_states, jnp.int32)
    weights = jax.random.exponential(weight_key, shape, jnp.float32)
    prob = weights / jnp.sum(weights, axis=-1, keepdims=True)
    reward = jax.random.normal(reward_key, shape[:2], jnp.float32)
    return next_state, prob, reward


def finish(q: jax.Array, values: jax.Array):
    """q [S, A] -> (new values [S], max |new - values|), max over A elementwise."""
    new = functools.reduce(jnp.maximum, [q[:, a] for a in range(q.shape[1])])
    return new, jnp.max(jnp.abs(new - values))


def columns_last(prob, next_state, reward, values):
    """[S, A, K]: the K gathered columns summed elementwise."""
    expected = sum(
        prob[..., k] * values.at[next_state[..., k]].get(mode="promise_in_bounds")
        for k in range(prob.shape[-1])
    )
    return finish(reward + DISCOUNT * expected, values)


def columns_first(prob, next_state, reward_t, values):
    """[K, A, S] arrays, reward [A, S]: the K gathered rows summed elementwise."""
    expected = sum(
        prob[k].astype(values.dtype) * values.at[next_state[k]].get(mode="promise_in_bounds")
        for k in range(prob.shape[0])
    )
    return finish((reward_t + DISCOUNT * expected).T, values)


def reduced_first(prob, next_state, reward_t, values):
    """[K, A, S] arrays: a reduction over the leading axis."""
    gathered = values.at[next_state].get(mode="promise_in_bounds")
    expected = jnp.sum(prob.astype(values.dtype) * gathered, axis=0)
    return finish((reward_t + DISCOUNT * expected).T, values)


def sorted_successors(next_state, prob):
    """Each pair's successors in increasing index order (the same distribution)."""
    order = jnp.argsort(next_state, axis=-1)
    return (
        jnp.take_along_axis(next_state, order, axis=-1),
        jnp.take_along_axis(prob, order, axis=-1),
    )


def measure(
    num_states: int, repeats: int, selected: list[str] | None, profile: bool = False
) -> list[dict]:
    next_state, prob, reward = family(num_states, jax.random.key(0))
    values = jax.random.normal(jax.random.key(1), (num_states,), jnp.float32)
    mdp = jaxmdp.MDP.from_sparse(next_state, prob, reward, DISCOUNT)
    operator = bellman.optimality_operator

    def library(mdp, values):
        new = operator(mdp)(values)
        return new, jnp.max(jnp.abs(new - values))

    def generic(mdp, values):
        new = bellman.optimality_backup(mdp, values)
        return new, jnp.max(jnp.abs(new - values))

    def prepared_sweep(backups, values):
        new = backups.optimality_backup(values)
        return new, jnp.max(jnp.abs(new - values))

    to_first = jax.jit(lambda x: jnp.transpose(x, (2, 1, 0)))  # [S, A, K] -> [K, A, S]
    sorted_next, sorted_prob = jax.jit(sorted_successors)(next_state, prob)
    first = (to_first(prob), to_first(next_state), reward.T)
    first_sorted = (to_first(sorted_prob), to_first(sorted_next), reward.T)
    first_bf16 = (first[0].astype(jnp.bfloat16), first[1], reward.T)
    pairs = num_states * ACTIONS * SUCCESSORS
    variants = {
        "library (jaxmdp.bellman.optimality_operator)": (library, (mdp, values), 8 * pairs),
        "generic backup (jaxmdp.bellman.optimality_backup)": (generic, (mdp, values), 8 * pairs),
        "floor: stream prob and next_state": (
            lambda p, n: (jnp.sum(p), jnp.sum(n)),
            (prob, next_state),
            8 * pairs,
        ),
        "floor: gathers V[next_state] alone": (
            lambda n, v: jnp.sum(v.at[n].get(mode="promise_in_bounds")),
            (next_state, values),
            4 * pairs,
        ),
        "columns summed, [S, A, K]": (columns_last, (prob, next_state, reward, values), 8 * pairs),
        "columns summed, [K, A, S]": (columns_first, (*first, values), 8 * pairs),
        "reduction over K, [K, A, S]": (reduced_first, (*first, values), 8 * pairs),
        "columns summed, [S, A, K], successors sorted": (
            columns_last,
            (sorted_prob, sorted_next, reward, values),
            8 * pairs,
        ),
        "columns summed, [K, A, S], successors sorted": (
            columns_first,
            (*first_sorted, values),
            8 * pairs,
        ),
        "columns summed, [K, A, S], bfloat16 prob": (
            columns_first,
            (*first_bf16, values),
            6 * pairs,
        ),
    }
    actions = jax.random.randint(jax.random.key(2), (num_states,), 0, ACTIONS, jnp.int32)
    chosen = mdp.transition.restrict(actions)  # [S, K] rows, what policy evaluation reads
    chosen_first = (chosen.prob.T, chosen.next_state.T)  # [K, S]

    def successor_major_chain(mdp, actions):
        """[K, S] columns, the chain a GPU solve of MPI sweeps (its [K, A, S] copy dropped)."""
        backups = mdp.transition.solver_backups(
            mdp.reward, mdp.discount, mdp.terminal, mdp.action_mask, "gpu"
        )
        return backups.restrict(actions)

    chosen_columns = jax.jit(successor_major_chain)(mdp, actions)

    def prepared(mdp):
        """The successor-major backups a GPU solve prepares once (the [K, A, S] copy)."""
        return mdp.transition.solver_backups(
            mdp.reward, mdp.discount, mdp.terminal, mdp.action_mask, "gpu"
        )

    backups = jax.jit(prepared)(mdp)
    variants.update(
        {
            "preparation: the successor-major copy (SparseTransition.solver_backups)": (
                prepared,
                (mdp,),
                16 * pairs,  # read once, written once
            ),
            "prepared sweep, [K, A, S] (library SuccessorMajorBackups.optimality_backup)": (
                prepared_sweep,
                (backups, values),
                8 * pairs,
            ),
            "greedy step, [K, A, S] (library SuccessorMajorBackups.greedy_backup)": (
                lambda b, v: b.greedy_backup(v),
                (backups, values),
                8 * pairs,
            ),
            "policy chain, [S, K] rows (library ChosenRows.expect)": (
                lambda rows, v: rows.expect(v)[:, 0],
                (chosen, values),
                8 * num_states * SUCCESSORS,
            ),
            "policy chain, [K, S] columns summed": (
                lambda p, n, v: sum(
                    p[k] * v.at[n[k]].get(mode="promise_in_bounds") for k in range(p.shape[0])
                ),
                (*chosen_first, values),
                8 * num_states * SUCCESSORS,
            ),
            "policy chain, [K, S] (library SuccessorMajorChain.expect)": (
                lambda columns, v: columns.expect(v)[:, 0],
                (chosen_columns, values),
                8 * num_states * SUCCESSORS,
            ),
        }
    )
    if selected:
        variants = {
            name: variant
            for name, variant in variants.items()
            if name.startswith("library") or any(word in name for word in selected)
        }
    reference = np.asarray(jax.jit(library)(mdp, values)[0])
    chain_reference = np.asarray(jax.jit(lambda rows, v: rows.expect(v)[:, 0])(chosen, values))
    rows = []
    for name, (fn, args, bytes_streamed) in variants.items():
        timing = time_compiled(fn, *args, repeats=repeats)
        compiled_text = jax.jit(fn).lower(*args).compile().as_text()
        output = jax.jit(fn)(*args)
        difference = None
        if name.startswith("policy chain"):
            difference = float(np.max(np.abs(np.asarray(output) - chain_reference)))
        elif not name.startswith(("floor", "preparation")):
            difference = float(np.max(np.abs(np.asarray(output[0]) - reference)))
        rows.append(
            {
                "states": num_states,
                "variant": name,
                "median_s": timing["seconds"],
                "min_s": timing["min_s"],
                "compile_s": timing["compile_s"],
                "fusions": compiled_text.count(" fusion("),
                "bytes_streamed": bytes_streamed,
                "GBps": bytes_streamed / timing["seconds"] / 1e9,
                "max_abs_difference": difference,
            }
        )
        print(rows[-1], flush=True)
    rows += solves(mdp, repeats=max(3, repeats // 5), selected=selected, profile=profile)
    return rows


def solves(
    mdp: jaxmdp.MDP, repeats: int, selected: list[str] | None = None, profile: bool = False
) -> list[dict]:
    """The library's solvers on the same MDP: whole solves to tol 1e-3 under jit (the layout's
    preparation, on a GPU the successor-major copy; the sweeps, the stopping statistics and
    the greedy policy) with their sweep counts. ``selected``: only the solves whose name holds
    one of these words (None: all); ``profile``: each solve's device kernels (GPU only)."""
    rows = []
    for name, solve in {
        "value_iteration(tol=1e-3), whole solve": jaxmdp.value_iteration,
        "modified_policy_iteration(tol=1e-3), whole solve": jaxmdp.modified_policy_iteration,
    }.items():
        if selected and not any(word in name for word in selected):
            continue
        timing = time_compiled(lambda m, solve=solve: solve(m, tol=1e-3), mdp, repeats=repeats)
        compiled = jax.jit(lambda m, solve=solve: solve(m, tol=1e-3)).lower(mdp).compile()
        solution = compiled(mdp)
        rows.append(
            {
                "states": mdp.num_states,
                "variant": name,
                "median_s": timing["seconds"],
                "min_s": timing["min_s"],
                "compile_s": timing["compile_s"],
                "fusions": None,
                "bytes_streamed": None,
                "GBps": None,
                "max_abs_difference": None,
                "iterations": int(solution.iterations),
                "converged": bool(solution.converged),
            }
        )
        if profile and jax.devices()[0].platform == "gpu":
            rows[-1]["kernels"] = kernel_profile(compiled, mdp)
        print(rows[-1], flush=True)
    return rows


def markdown(rows: list[dict]) -> str:
    by_size: dict[int, dict[str, float]] = {}
    for row in rows:
        by_size.setdefault(row["states"], {})[row["variant"]] = row["median_s"]
    table = []
    for row in rows:
        gathers = by_size[row["states"]].get("floor: gathers V[next_state] alone")
        table.append(
            [
                row["states"],
                row["variant"],
                row["median_s"] * 1e3,
                row["compile_s"],
                "-" if row["fusions"] is None else row["fusions"],
                "-" if row["GBps"] is None else row["GBps"],
                row["median_s"] / gathers if gathers else "-",
                "-" if row["max_abs_difference"] is None else f"{row['max_abs_difference']:.1e}",
                row.get("iterations", "-"),
            ]
        )
    header = [
        "S",
        "variant",
        "ms",
        "compile s",
        "fusions",
        "GB/s streamed",
        "x gathers",
        "max |diff|",
        "sweeps",
    ]
    return (
        markdown_table(header, table)
        + "\n\nx gathers: this row's time / the gathers floor's (1.3 is issue 34's target for the "
        "library's sweep); max |diff|: new values against the library's. The library row builds "
        "the operator inside the timed call, so a layout's preparation (on a GPU the sparse "
        "layout's successor-major copy) is in every call's time; a solve makes it once and then "
        "sweeps as the row of its form does (on a GPU: reduction over K, [K, A, S])."
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[1_000_000, 10_000_000])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--variants", nargs="*", help="only the rows whose name holds one of these words"
    )
    parser.add_argument("--profile", action="store_true", help="the whole solves' kernels (GPU)")
    args = parser.parse_args()
    print(f"device: {device_name()}", flush=True)
    rows = []
    for num_states in args.sizes:
        rows += measure(num_states, args.repeats, args.variants, args.profile)
    write_result("sparse_sweep", rows, markdown(rows))


if __name__ == "__main__":
    main()
