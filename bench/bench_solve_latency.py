"""Where a small solve's time goes on a GPU (issue 15: a single S = 100 solve within 2x of its
sweeps x per-sweep time; the 256 x (S = 50) batch >= 50x pymdptoolbox).

On pymdptoolbox's ``rand(100, 4)`` (seed 0, float32, discount 0.9, tol 1e-4, as
bench_solvers.py), each row is one jitted call timed in the same process (compile apart):

- ``one call, no loop``: a jitted ``sum(R)`` of the same MDP: the floor of any one call
  (dispatch, launch, waiting for the result) on this host.
- ``fixed N sweeps``: ``value_iteration(num_iterations=N)``, N = the solve's sweep count and
  50 times it: a loop whose trip count the compiler knows; the long one gives the time of a
  sweep.
- ``the kernel's loop alone``: :func:`jaxmdp.small_kernel.value_iteration_loop` (GPU only),
  the solve without the policy and q-values computed after the loop.
- ``value_iteration(tol), default``: the solve as a user calls it; on an NVIDIA GPU its loop
  is one kernel (:mod:`jaxmdp.small_kernel`).
- ``value_iteration(tol), XLA loop, check_every=k``: the solve with that kernel off
  (``bench/common.small_kernel``), XLA's while loop testing every k sweeps, k = 1, 2, 4, 8.
- ``while loop, counter only``: ``lax.while_loop`` whose bound N is an argument (so the
  compiler cannot know it) and whose body adds 1: the cost of one loop iteration alone.
- ``while loop, hand-written VI``: ``while ||T V - V|| > threshold: V = T V``, the ten lines a
  user would write (one reduction per sweep, no midpoint or policy).
- ``batch 256 x (S = 50)``: the vmapped solve, default (one kernel of 256 programs on a GPU)
  and on the XLA loop with check_every 1 and 8.

The whole table is measured once per XLA configuration, each in a fresh subprocess (XLA reads
its flags once per process): ``default``, and ``command buffers with WHILE`` (XLA records the
loop, its condition included, into one CUDA graph, so no iteration waits on the host). The
optimized HLO of the k = 1 solve is written next to the JSON for reading. ``--baseline DIR``
adds the default configuration once more with the jaxmdp package found in DIR (e.g. a
checkout of the commit before a change), for a before/after in the same run.

Usage: python bench/bench_solve_latency.py [--quick] [--baseline DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CONFIGURATIONS = {
    "default": "",
    "command buffers with WHILE": (
        "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,"
        "CONDITIONAL,WHILE --xla_gpu_graph_min_graph_size=1"
    ),
}
DISCOUNT = 0.9
TOL = 1e-4


def agreement(solve, *args) -> dict:
    """How the default solve's result compares with the XLA loop's (bench/common.small_kernel
    off): the largest |V - V_loop|, whether policies are the same, and how many members (of a
    batch) stopped at another sweep, by at most how many sweeps."""
    import numpy as np
    from common import small_kernel

    ours = solve(*args)
    with small_kernel(False):
        loop = solve(*args)
    return {
        "max_abs_dv_vs_xla_loop": float(np.max(np.abs(ours.values - loop.values))),
        "same_policy_as_xla_loop": bool(np.array_equal(ours.policy, loop.policy)),
        "members_with_other_iterations": int(np.sum(ours.iterations != loop.iterations)),
        "most_other_iterations": int(np.max(np.abs(ours.iterations - loop.iterations))),
    }


def measure(quick: bool, hlo_path: Path | None) -> list[dict]:
    """Every row under this process's XLA flags."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_solvers import toolbox_problem
    from common import small_kernel, time_compiled

    import jaxmdp
    from jaxmdp import bellman

    try:
        from jaxmdp import small_kernel as small_kernel_module
    except ImportError:  # a --baseline package from before the kernel
        small_kernel_module = None

    num_states, batch_states = (30, 10) if quick else (100, 50)
    transitions, rewards = toolbox_problem("rand", num_states)
    mdp = jaxmdp.MDP.from_pymdptoolbox(transitions, rewards, DISCOUNT)

    def solve_to_tol(m):
        return jaxmdp.value_iteration(m, tol=TOL)

    sweeps = int(solve_to_tol(mdp).iterations)
    rows = []

    def row(name, fn, *args, iterations, **extra):
        timing = time_compiled(fn, *args, repeats=20)
        rows.append(
            {
                "variant": name,
                "seconds": timing["seconds"],
                "min_s": timing["min_s"],
                "compile_s": timing["compile_s"],
                "iterations": iterations,
                "per_iteration_s": timing["seconds"] / max(iterations, 1),
                **extra,
            }
        )
        print(f"  {name}: {timing['seconds'] * 1e6:.1f} us", flush=True)

    row("one call, no loop: sum(R)", lambda m: jnp.sum(m.reward), mdp, iterations=1)
    for count in (sweeps, 50 * sweeps):
        row(
            f"fixed {count} sweeps",
            lambda m, count=count: jaxmdp.value_iteration(m, num_iterations=count),
            mdp,
            iterations=count,
        )
    threshold = TOL * (1 - DISCOUNT) / DISCOUNT
    if small_kernel_module is not None and jax.default_backend() == "gpu":
        row(
            "the kernel's loop alone (small_kernel.value_iteration_loop)",
            lambda m: small_kernel_module.value_iteration_loop(
                m, threshold, 100_000, jnp.zeros(m.num_states, m.reward.dtype)
            ),
            mdp,
            iterations=sweeps,
        )
    row(
        "value_iteration(tol), default",
        solve_to_tol,
        mdp,
        iterations=sweeps,
        **agreement(solve_to_tol, mdp),
    )
    with small_kernel(False):
        for check_every in (1, 2, 4, 8):
            row(
                f"value_iteration(tol), XLA loop, check_every={check_every}",
                lambda m, k=check_every: jaxmdp.value_iteration(m, tol=TOL, check_every=k),
                mdp,
                iterations=-(-sweeps // check_every),
            )
    if hlo_path is not None:
        compiled = jax.jit(solve_to_tol).lower(mdp).compile()
        hlo_path.write_text(compiled.as_text())

    def counter(bound):
        return jax.lax.while_loop(lambda i: i < bound, lambda i: i + 1, jnp.int32(0))

    for bound in (sweeps, 10 * sweeps):
        row(
            f"while loop, counter only, {bound} iterations",
            counter,
            jnp.int32(bound),
            iterations=bound,
        )

    backup = bellman.optimality_operator

    def hand_written(m):
        """(V, T V, sweeps) at the first ||T V - V|| <= threshold."""

        def keep_going(carry):
            values, new, _ = carry
            return jnp.max(jnp.abs(new - values)) > threshold

        def step(carry):
            _, new, count = carry
            return new, backup(m)(new), count + 1

        start = jnp.zeros(m.num_states, m.reward.dtype)
        return jax.lax.while_loop(keep_going, step, (start, backup(m)(start), jnp.int32(1)))

    hand_sweeps = int(jax.jit(hand_written)(mdp)[2])
    row("while loop, hand-written VI (sup rule)", hand_written, mdp, iterations=hand_sweeps)

    problems = [toolbox_problem("rand", batch_states, seed) for seed in range(256)]
    batch = jaxmdp.stack([jaxmdp.MDP.from_pymdptoolbox(p, r, DISCOUNT) for p, r in problems])
    batch_sweeps = int(
        np.max(jax.vmap(lambda m: jaxmdp.value_iteration(m, tol=TOL))(batch).iterations)
    )
    row(
        f"batch 256 x (S = {batch_states}), default",
        jax.vmap(solve_to_tol),
        batch,
        iterations=batch_sweeps,
        **agreement(jax.vmap(solve_to_tol), batch),
    )
    with small_kernel(False):
        for check_every in (1, 8):
            row(
                f"batch 256 x (S = {batch_states}), XLA loop, check_every={check_every}",
                jax.vmap(
                    lambda m, k=check_every: jaxmdp.value_iteration(m, tol=TOL, check_every=k)
                ),
                batch,
                iterations=-(-batch_sweeps // check_every),
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (CPU, < 1 minute)")
    parser.add_argument("--baseline", help="a directory holding the jaxmdp package to compare")
    parser.add_argument("--worker", help=argparse.SUPPRESS)  # a configuration's subprocess
    args = parser.parse_args()
    if args.worker:
        hlo = os.environ.get("LATENCY_HLO")
        import jaxmdp

        print(f"jaxmdp from {jaxmdp.__file__}", flush=True)
        rows = measure(args.quick, Path(hlo) if hlo else None)
        print("ROWS " + json.dumps(rows), flush=True)
        return

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from common import device_name, markdown_table, write_result

    print(f"device: {device_name()}", flush=True)
    out = Path(os.environ.get("OUT", "/tmp"))
    rows, failures = [], {}
    configurations = {name: (flags, None) for name, flags in CONFIGURATIONS.items()}
    if args.baseline:
        configurations[f"default, jaxmdp from {args.baseline}"] = ("", args.baseline)
    for name, (flags, package_dir) in configurations.items():
        print(f"== {name}", flush=True)
        environment = dict(os.environ)
        environment["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()
        if package_dir:
            path = [os.path.abspath(package_dir), os.environ.get("PYTHONPATH", "")]
            environment["PYTHONPATH"] = os.pathsep.join(filter(None, path))
        if name == "default":
            environment["LATENCY_HLO"] = str(out / "solve_latency_vi_hlo.txt")
        command = [sys.executable, __file__, "--worker", name] + (["--quick"] * args.quick)
        completed = subprocess.run(command, env=environment, capture_output=True, text=True)
        print(completed.stdout[-3000:], completed.stderr[-3000:], flush=True)
        lines = [line for line in completed.stdout.splitlines() if line.startswith("ROWS ")]
        if completed.returncode or not lines:
            failures[name] = f"exit {completed.returncode}: {completed.stderr[-500:]}"
            continue
        rows += [dict(r, configuration=name) for r in json.loads(lines[-1][5:])]
    table = markdown_table(
        [
            "configuration",
            "variant",
            "us",
            "iterations",
            "us per iteration",
            "compile s",
            "max |dV| vs XLA loop",
        ],
        [
            [
                r["configuration"],
                r["variant"],
                r["seconds"] * 1e6,
                r["iterations"],
                r["per_iteration_s"] * 1e6,
                r["compile_s"],
                _agreement_cell(r),
            ]
            for r in rows
        ],
    )
    write_result("solve_latency", rows, table, extra={"quick": args.quick, "failures": failures})
    print(table)


def _agreement_cell(row: dict) -> str:
    if "max_abs_dv_vs_xla_loop" not in row:
        return "-"
    same = ["policy"] if row["same_policy_as_xla_loop"] else []
    others = row["members_with_other_iterations"]
    same += [] if others else ["sweeps"]
    cell = f"{row['max_abs_dv_vs_xla_loop']:.1e}" + (f" (same {', '.join(same)})" if same else "")
    if others:
        cell += f"; {others} stopped at another sweep (at most {row['most_other_iterations']} off)"
    return cell


if __name__ == "__main__":
    main()
