"""Exact solvers against pymdptoolbox, batched solves, and dense-sweep bandwidth.

Three sections, all measured in one run (one process), on the device JAX picks:

1. ``vs_toolbox``: on pymdptoolbox's own ``rand(S, 4)`` (S = 100, 1000, 2000) and
   ``forest(S)`` (S = 1000, 10000) problems, value iteration per sweep (a fixed number of
   sweeps in one jitted ``fori_loop``: per-sweep = total / sweeps) and to a tolerance, and
   policy iteration per iteration and to convergence, against pymdptoolbox 4.0b3 on the same
   arrays. pymdptoolbox runs in float64 with numpy; ours in float32 (the library default) and,
   for the per-sweep row, also float64 (x64). Forest runs pymdptoolbox with its scipy-sparse
   matrices (its fastest form) and ours with both the dense and the sparse layout.
2. ``batch``: 256 ``rand`` MDPs solved by one vmapped call against a loop of pymdptoolbox.
3. ``sweep_bandwidth``: dense optimality sweeps V <- max_a R + gamma P V at S = 4000 .. 20000
   (A = 4) on GPU (smaller on CPU), for several formulations of the dense expectation; the
   achieved bandwidth counts the transition bytes read per sweep (S A S x 4 bytes) and is
   compared with the card's spec (H100 3.35 TB/s, H200 4.8 TB/s) when it is known.

Compile time is reported apart from steady-state time (bench/common.py). Each timed function
returns the final values (and everything else it carries), so no sweep can be skipped.

Usage: python bench/bench_solvers.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import mdptoolbox.example
import mdptoolbox.mdp
import numpy as np
import scipy.sparse

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (  # noqa: E402
    device_name,
    markdown_table,
    small_kernel,
    time_compiled,
    write_result,
)

import jaxmdp  # noqa: E402
from jaxmdp import bellman  # noqa: E402

warnings.filterwarnings("ignore", category=scipy.sparse.SparseEfficiencyWarning)

SPEC_BANDWIDTH = {"h100": 3.35e12, "h200": 4.8e12}  # bytes / s, vendor spec sheets
DISCOUNT = 0.9
TOL = 1e-4


def enable_x64():
    """float64 for a block (jax.enable_x64 where it exists)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64 as legacy

    return legacy()


def spec_bandwidth() -> float | None:
    kind = jax.devices()[0].device_kind.lower()
    return next((value for card, value in SPEC_BANDWIDTH.items() if card in kind), None)


def on_gpu() -> bool:
    return jax.devices()[0].platform == "gpu"


def toolbox_problem(name: str, num_states: int, seed: int = 0):
    """pymdptoolbox arrays (rand: dense; forest: scipy-sparse), numpy's global seed restored."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        if name == "rand":
            return mdptoolbox.example.rand(num_states, 4)
        return mdptoolbox.example.forest(S=num_states, is_sparse=True)
    finally:
        np.random.set_state(state)


def sparse_layout(transitions, rewards, discount) -> jaxmdp.MDP:
    """Our sparse layout from pymdptoolbox's list of A scipy matrices and R (S, A)."""
    matrices = [scipy.sparse.csr_matrix(p) for p in transitions]
    num_states = matrices[0].shape[0]
    width = max(int(np.diff(m.indptr).max()) for m in matrices)
    next_state = np.zeros((num_states, len(matrices), width), np.int32)
    prob = np.zeros((num_states, len(matrices), width))
    for action, matrix in enumerate(matrices):
        for state in range(num_states):
            start, stop = matrix.indptr[state], matrix.indptr[state + 1]
            next_state[state, action, : stop - start] = matrix.indices[start:stop]
            prob[state, action, : stop - start] = matrix.data[start:stop]
    return jaxmdp.MDP.from_sparse(next_state, prob, np.asarray(rewards), discount)


def time_toolbox(make, repeats: int):
    """Median seconds of ``make().run()`` (construction untimed) and the last solver."""
    times = []
    for _ in range(repeats):
        solver = make()
        start = time.perf_counter()
        solver.run()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2], solver


def toolbox_sweeps(transitions, rewards, sweeps: int):
    """pymdptoolbox ValueIteration forced to run exactly ``sweeps`` sweeps."""
    solver = mdptoolbox.mdp.ValueIteration(transitions, rewards, DISCOUNT, epsilon=TOL)
    solver.max_iter, solver.thresh = sweeps, -1.0
    return solver


# -- 1. against pymdptoolbox ----------------------------------------------------------------
def compare_with_toolbox(name: str, num_states: int, sweeps: int, repeats: int) -> list[dict]:
    transitions, rewards = toolbox_problem(name, num_states)
    layouts = {"dense": jaxmdp.MDP.from_pymdptoolbox(transitions, rewards, DISCOUNT)}
    if name == "forest":
        layouts["sparse"] = sparse_layout(transitions, rewards, DISCOUNT)
    toolbox_sweep_s, solver = time_toolbox(
        lambda: toolbox_sweeps(transitions, rewards, sweeps), repeats
    )
    toolbox_sweep_s /= solver.iter
    toolbox_vi_s, vi = time_toolbox(
        lambda: mdptoolbox.mdp.ValueIteration(transitions, rewards, DISCOUNT, epsilon=TOL), repeats
    )
    toolbox_pi_s, pi = time_toolbox(
        lambda: mdptoolbox.mdp.PolicyIteration(transitions, rewards, DISCOUNT), max(1, repeats // 2)
    )
    rows = []
    for layout, mdp in layouts.items():
        fixed = time_compiled(
            lambda m: jaxmdp.value_iteration(m, num_iterations=sweeps), mdp, repeats=repeats
        )
        solve = time_compiled(lambda m: jaxmdp.value_iteration(m, tol=TOL), mdp, repeats=repeats)
        # The same solve testing its stopping rule every 8 sweeps (bitwise the same result).
        solve_blocked = time_compiled(
            lambda m: jaxmdp.value_iteration(m, tol=TOL, check_every=8), mdp, repeats=repeats
        )
        vi_ours = jaxmdp.value_iteration(mdp, tol=TOL)
        policy = time_compiled(jaxmdp.policy_iteration, mdp, repeats=max(1, repeats // 2))
        pi_ours = jaxmdp.policy_iteration(mdp)
        row = {
            "section": "vs_toolbox",
            "problem": f"{name} S={num_states} A={mdp.num_actions}",
            "layout": layout,
            "sweeps": sweeps,
            "vi_sweep_s": fixed["seconds"] / sweeps,
            "toolbox_vi_sweep_s": toolbox_sweep_s,
            "vi_sweep_speedup": toolbox_sweep_s / (fixed["seconds"] / sweeps),
            "vi_solve_s": solve["seconds"],
            "vi_iterations": int(vi_ours.iterations),
            "vi_solve_check_every_8_s": solve_blocked["seconds"],
            # A solve's time over its sweeps' time at the fixed-sweep rate (1: no loop cost).
            "vi_solve_over_sweeps": solve["seconds"]
            / (int(vi_ours.iterations) * fixed["seconds"] / sweeps),
            "toolbox_vi_solve_s": toolbox_vi_s,
            "toolbox_vi_iterations": vi.iter,
            "vi_solve_speedup": toolbox_vi_s / solve["seconds"],
            "pi_solve_s": policy["seconds"],
            "pi_iterations": int(pi_ours.iterations),
            "pi_iteration_s": policy["seconds"] / max(1, int(pi_ours.iterations)),
            "toolbox_pi_solve_s": toolbox_pi_s,
            "toolbox_pi_iterations": pi.iter,
            "toolbox_pi_iteration_s": toolbox_pi_s / pi.iter,
            "pi_iteration_speedup": (toolbox_pi_s / pi.iter)
            / (policy["seconds"] / max(1, int(pi_ours.iterations))),
            "pi_policy_matches_toolbox": bool(np.array_equal(pi_ours.policy, pi.policy)),
            "compile_s": {
                "vi_fixed": fixed["compile_s"],
                "vi": solve["compile_s"],
                "pi": policy["compile_s"],
            },
            "dtype": str(mdp.reward.dtype),
        }
        if layout == "dense":
            with enable_x64():
                exact = jaxmdp.MDP.from_pymdptoolbox(transitions, rewards, DISCOUNT)
                fixed64 = time_compiled(
                    lambda m: jaxmdp.value_iteration(m, num_iterations=sweeps),
                    exact,
                    repeats=repeats,
                )
            row["vi_sweep_f64_s"] = fixed64["seconds"] / sweeps
            row["vi_sweep_f64_speedup"] = toolbox_sweep_s / row["vi_sweep_f64_s"]
        rows.append(row)
        print(
            f"  {row['problem']} {layout}: sweep x{row['vi_sweep_speedup']:.3g}, "
            f"VI solve x{row['vi_solve_speedup']:.3g}, PI/iter x{row['pi_iteration_speedup']:.3g}",
            flush=True,
        )
    return rows


# -- 2. a batch of MDPs ---------------------------------------------------------------------
def xla_loop(solve):
    """``solve`` traced with value iteration's one-kernel loop off (the XLA while loop)."""

    def traced_without_kernel(*args):
        with small_kernel(False):
            return solve(*args)

    return traced_without_kernel


def batch_of_mdps(count: int, num_states: int) -> list[dict]:
    problems = [toolbox_problem("rand", num_states, seed) for seed in range(count)]
    batch = jaxmdp.stack([jaxmdp.MDP.from_pymdptoolbox(p, r, DISCOUNT) for p, r in problems])
    rows = []
    for method, ours, theirs in (
        (
            "value_iteration",
            lambda b: jax.vmap(lambda m: jaxmdp.value_iteration(m, tol=TOL))(b),
            lambda p, r: mdptoolbox.mdp.ValueIteration(p, r, DISCOUNT, epsilon=TOL),
        ),
        (
            "value_iteration, XLA loop",
            xla_loop(lambda b: jax.vmap(lambda m: jaxmdp.value_iteration(m, tol=TOL))(b)),
            lambda p, r: mdptoolbox.mdp.ValueIteration(p, r, DISCOUNT, epsilon=TOL),
        ),
        (
            "value_iteration, XLA loop, check_every=8",
            xla_loop(
                lambda b: jax.vmap(lambda m: jaxmdp.value_iteration(m, tol=TOL, check_every=8))(b)
            ),
            lambda p, r: mdptoolbox.mdp.ValueIteration(p, r, DISCOUNT, epsilon=TOL),
        ),
        (
            "policy_iteration",
            lambda b: jax.vmap(jaxmdp.policy_iteration)(b),
            lambda p, r: mdptoolbox.mdp.PolicyIteration(p, r, DISCOUNT),
        ),
    ):
        timing = time_compiled(ours, batch, repeats=3)
        toolbox_solvers = [theirs(p, r) for p, r in problems]
        start = time.perf_counter()
        for solver in toolbox_solvers:
            solver.run()
        loop_s = time.perf_counter() - start
        policies = np.asarray(ours(batch).policy)
        agree = float(
            np.mean([np.array_equal(policies[i], s.policy) for i, s in enumerate(toolbox_solvers)])
        )
        rows.append(
            {
                "section": "batch",
                "method": method,
                "batch": count,
                "problem": f"rand S={num_states} A=4",
                "vmapped_s": timing["seconds"],
                "compile_s": timing["compile_s"],
                "toolbox_loop_s": loop_s,
                "speedup": loop_s / timing["seconds"],
                "policy_agreement": agree,
            }
        )
        print(
            f"  batch {method}: x{rows[-1]['speedup']:.3g} (policies agree {agree:.0%})", flush=True
        )
    return rows


# -- 3. dense sweep bandwidth ---------------------------------------------------------------
HIGHEST = jax.lax.Precision.HIGHEST


def _expect_variants():
    """Formulations of E[V(s') | s, a] for prob [S, A, S] (or [A, S, S] action-major)."""

    def reshape_matmul(prob, values, precision=HIGHEST):
        num_states, num_actions, _ = prob.shape
        flat = prob.reshape(num_states * num_actions, num_states)
        return jnp.matmul(flat, values, precision=precision).reshape(num_states, num_actions)

    return {
        "library (mdp.expect)": None,
        "library value_iteration(num_iterations, unroll=8)": ("library", None),
        "reshape-matmul HIGHEST, unroll 4": ("unroll", reshape_matmul),
        "reshape-matmul DEFAULT precision": (
            "dense",
            lambda p, v: reshape_matmul(p, v, jax.lax.Precision.DEFAULT),
        ),
        "einsum sat,t->sa HIGHEST": (
            "dense",
            lambda p, v: jnp.einsum("sat,t->sa", p, v, precision=HIGHEST),
        ),
        "multiply + sum (fused reduce)": ("dense", lambda p, v: jnp.sum(p * v, axis=-1)),
        "action-major [A,S,S] matmul": (
            "action_major",
            lambda p, v: jnp.matmul(p, v, precision=HIGHEST).T,
        ),
    }


def random_dense_mdp(key, num_states: int, num_actions: int) -> jaxmdp.MDP:
    """Built under jit (traced: no Python validation of the multi-GB array)."""
    prob_key, reward_key = jax.random.split(key)
    prob = jax.random.uniform(prob_key, (num_states, num_actions, num_states))
    prob = prob / jnp.sum(prob, axis=-1, keepdims=True)
    reward = jax.random.normal(reward_key, (num_states, num_actions))
    return jaxmdp.MDP.from_dense(prob, reward, DISCOUNT)


def sweep_bandwidth(sizes, num_actions: int, target_bytes: float) -> list[dict]:
    spec = spec_bandwidth()
    rows = []
    for num_states in sizes:
        mdp = jax.jit(random_dense_mdp, static_argnums=(1, 2))(
            jax.random.key(num_states), num_states, num_actions
        )
        transition_bytes = num_states * num_actions * num_states * mdp.transition.prob.itemsize
        sweeps = int(np.clip(round(target_bytes / transition_bytes), 10, 2000))
        reference = None
        for label, variant in _expect_variants().items():
            if variant is None:

                def run(m, sweeps=sweeps):
                    body = lambda _, v: bellman.optimality_backup(m, v)
                    return jax.lax.fori_loop(0, sweeps, body, jnp.zeros_like(m.initial))

                args = (mdp,)
            elif variant[0] == "library":

                def run(m, sweeps=sweeps):
                    return jaxmdp.value_iteration(m, num_iterations=sweeps, unroll=8).values

                args = (mdp,)
            else:
                kind, expect = variant
                prob = mdp.transition.prob
                if kind == "action_major":
                    prob = jnp.transpose(prob, (1, 0, 2))

                def run(prob, reward, expect=expect, kind=kind, sweeps=sweeps):
                    def body(_, values):
                        return jnp.max(reward + DISCOUNT * expect(prob, values), axis=-1)

                    return jax.lax.fori_loop(
                        0,
                        sweeps,
                        body,
                        jnp.zeros(reward.shape[0], reward.dtype),
                        unroll=4 if kind == "unroll" else 1,
                    )

                args = (prob, mdp.reward)
            timing = time_compiled(run, *args, repeats=5)
            final = jax.jit(run)(*args)
            if reference is None:
                reference = final
            bandwidth = transition_bytes * sweeps / timing["seconds"]
            rows.append(
                {
                    "section": "sweep_bandwidth",
                    "variant": label,
                    "num_states": num_states,
                    "num_actions": num_actions,
                    "sweeps": sweeps,
                    "sweep_s": timing["seconds"] / sweeps,
                    "compile_s": timing["compile_s"],
                    "transition_bytes": transition_bytes,
                    "bandwidth_bytes_per_s": bandwidth,
                    "fraction_of_spec": None if spec is None else bandwidth / spec,
                    "max_abs_diff_vs_library": float(jnp.max(jnp.abs(final - reference))),
                }
            )
            fraction = "" if spec is None else f" ({bandwidth / spec:.0%} of spec)"
            print(
                f"  S={num_states} {label}: {timing['seconds'] / sweeps * 1e6:.1f} us/sweep, "
                f"{bandwidth / 1e9:.1f} GB/s{fraction}",
                flush=True,
            )
            del args, final
        del mdp, reference
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (CPU, < 2 minutes)")
    args = parser.parse_args()
    print(f"device: {device_name()}", flush=True)
    if args.quick:
        problems = [("rand", 50, 200), ("rand", 200, 100), ("forest", 200, 200)]
        batch, batch_states = 256, 10
        sizes, target = [300, 600], 2e8
    else:
        problems = [
            ("rand", 100, 500),
            ("rand", 1000, 100),
            ("rand", 2000, 50),
            ("forest", 1000, 100),
            ("forest", 10000, 20),
        ]
        batch, batch_states = 256, 50
        sizes = [4000, 8000, 12000, 16000, 20000] if on_gpu() else [1000, 2000, 4000]
        target = 2e11 if on_gpu() else 4e9
    rows = []
    print("1. against pymdptoolbox", flush=True)
    for name, num_states, sweeps in problems:
        rows += compare_with_toolbox(
            name, num_states, sweeps, repeats=5 if num_states < 5000 else 1
        )
    print(f"2. {batch} MDPs in one vmapped call", flush=True)
    rows += batch_of_mdps(batch, batch_states)
    print("3. dense sweep bandwidth", flush=True)
    rows += sweep_bandwidth(sizes, 4, target)
    write_result(
        "solvers",
        rows,
        render(rows),
        extra={"quick": args.quick, "spec_bandwidth": spec_bandwidth()},
    )
    print(render(rows))


def render(rows: list[dict]) -> str:
    versus = [r for r in rows if r["section"] == "vs_toolbox"]
    batch = [r for r in rows if r["section"] == "batch"]
    sweep = [r for r in rows if r["section"] == "sweep_bandwidth"]
    parts = [
        "Against pymdptoolbox 4.0b3 (float64 numpy; forest with its scipy-sparse matrices), same "
        f"arrays, same process; ours float32 unless noted; discount {DISCOUNT}, tol {TOL}.",
        "",
        markdown_table(
            [
                "problem",
                "layout",
                "VI ms/sweep",
                "toolbox ms/sweep",
                "x",
                "x (ours f64)",
                "VI solve ms (iters)",
                "solve / sweeps",
                "check_every=8 ms",
                "toolbox (iters)",
                "PI ms/iter",
                "toolbox ms/iter",
                "x",
                "same PI policy",
            ],
            [
                [
                    r["problem"],
                    r["layout"],
                    r["vi_sweep_s"] * 1e3,
                    r["toolbox_vi_sweep_s"] * 1e3,
                    r["vi_sweep_speedup"],
                    r.get("vi_sweep_f64_speedup", "-"),
                    f"{r['vi_solve_s'] * 1e3:.4g} ({r['vi_iterations']})",
                    r.get("vi_solve_over_sweeps", "-"),
                    r["vi_solve_check_every_8_s"] * 1e3 if "vi_solve_check_every_8_s" in r else "-",
                    f"{r['toolbox_vi_solve_s'] * 1e3:.4g} ({r['toolbox_vi_iterations']})",
                    r["pi_iteration_s"] * 1e3,
                    r["toolbox_pi_iteration_s"] * 1e3,
                    r["pi_iteration_speedup"],
                    r["pi_policy_matches_toolbox"],
                ]
                for r in versus
            ],
        ),
        "",
        "Time to solve uses each library's own stopping rule: both stop on the span seminorm "
        "of V_k+1 - V_k; ours returns MacQueen's midpoint, which guarantees ||V - V*|| <= tol, "
        "pymdptoolbox returns V_k+1 (an epsilon-optimal policy, but V can be far from V*; "
        "REFERENCE.md). Solve / sweeps: the solve's time over its sweep count times the "
        "fixed-sweep time per sweep (the loop's own cost); the next column checks the "
        "stopping rule every 8 sweeps instead of every sweep (the same result). On an NVIDIA "
        "GPU a dense MDP of at most 128 states (rand S=100) solves in one kernel "
        "(jaxmdp.small_kernel), where check_every changes nothing: both columns time it. "
        "In the batch table, XLA loop rows turn that kernel off.",
        "",
        markdown_table(
            ["batch", "method", "vmapped s", "compile s", "toolbox loop s", "x", "same policy"],
            [
                [
                    f"{r['batch']} x {r['problem']}",
                    r["method"],
                    r["vmapped_s"],
                    r["compile_s"],
                    r["toolbox_loop_s"],
                    r["speedup"],
                    f"{r['policy_agreement']:.0%}",
                ]
                for r in batch
            ],
        ),
        "",
        "Dense optimality sweeps (A = 4), bandwidth on the transition bytes:",
        "",
        markdown_table(
            ["S", "variant", "sweeps", "us/sweep", "GB/s", "of spec", "max |dV| vs library"],
            [
                [
                    r["num_states"],
                    r["variant"],
                    r["sweeps"],
                    r["sweep_s"] * 1e6,
                    r["bandwidth_bytes_per_s"] / 1e9,
                    "-" if r["fraction_of_spec"] is None else f"{r['fraction_of_spec']:.0%}",
                    r["max_abs_diff_vs_library"],
                ]
                for r in sweep
            ],
        ),
    ]
    return "\n".join(parts)


if __name__ == "__main__":
    main()
