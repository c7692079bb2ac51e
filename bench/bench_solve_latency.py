"""Where a small solve's time goes on a GPU (issue 15: a single S = 100 solve within 2x of its
sweeps x per-sweep time; the 256 x (S = 50) batch >= 50x pymdptoolbox).

On pymdptoolbox's ``rand(100, 4)`` (seed 0, float32, discount 0.9, tol 1e-4, as
bench_solvers.py), each row is one jitted call timed in the same process (compile apart):

- ``fixed N sweeps``: ``value_iteration(num_iterations=N)``, N = the solve's sweep count: a
  loop whose trip count the compiler knows.
- ``value_iteration(tol), check_every=k``: the solve, k = 1, 2, 4, 8.
- ``while loop, counter only``: ``lax.while_loop`` whose bound N is an argument (so the
  compiler cannot know it) and whose body adds 1: the cost of one loop iteration alone.
- ``while loop, hand-written VI``: ``while ||T V - V|| > threshold: V = T V``, the ten lines a
  user would write (one reduction per sweep, no midpoint or policy).
- ``batch 256 x (S = 50)``: the vmapped solve, check_every 1 and 8.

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


def measure(quick: bool, hlo_path: Path | None) -> list[dict]:
    """Every row under this process's XLA flags."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_solvers import toolbox_problem
    from common import time_compiled

    import jaxmdp
    from jaxmdp import bellman

    num_states, batch_states = (30, 10) if quick else (100, 50)
    transitions, rewards = toolbox_problem("rand", num_states)
    mdp = jaxmdp.MDP.from_pymdptoolbox(transitions, rewards, DISCOUNT)
    solve = jaxmdp.value_iteration(mdp, tol=TOL)
    sweeps = int(solve.iterations)
    rows = []

    def row(name, fn, *args, iterations):
        timing = time_compiled(fn, *args, repeats=20)
        rows.append(
            {
                "variant": name,
                "seconds": timing["seconds"],
                "min_s": timing["min_s"],
                "compile_s": timing["compile_s"],
                "iterations": iterations,
                "per_iteration_s": timing["seconds"] / max(iterations, 1),
            }
        )
        print(f"  {name}: {timing['seconds'] * 1e6:.1f} us", flush=True)

    row(
        f"fixed {sweeps} sweeps",
        lambda m: jaxmdp.value_iteration(m, num_iterations=sweeps),
        mdp,
        iterations=sweeps,
    )
    for check_every in (1, 2, 4, 8):
        row(
            f"value_iteration(tol), check_every={check_every}",
            lambda m, k=check_every: jaxmdp.value_iteration(m, tol=TOL, check_every=k),
            mdp,
            iterations=-(-sweeps // check_every),
        )
    if hlo_path is not None:
        compiled = jax.jit(lambda m: jaxmdp.value_iteration(m, tol=TOL)).lower(mdp).compile()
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

    threshold = TOL * (1 - DISCOUNT) / DISCOUNT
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
    for check_every in (1, 8):
        row(
            f"batch 256 x (S = {batch_states}), check_every={check_every}",
            jax.vmap(lambda m, k=check_every: jaxmdp.value_iteration(m, tol=TOL, check_every=k)),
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
        ["configuration", "variant", "us", "iterations", "us per iteration", "compile s"],
        [
            [
                r["configuration"],
                r["variant"],
                r["seconds"] * 1e6,
                r["iterations"],
                r["per_iteration_s"] * 1e6,
                r["compile_s"],
            ]
            for r in rows
        ],
    )
    write_result("solve_latency", rows, table, extra={"quick": args.quick, "failures": failures})
    print(table)


if __name__ == "__main__":
    main()
