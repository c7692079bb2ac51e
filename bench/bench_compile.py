"""How long a user waits for the first answer (issue 34 item 2): the import, the first solve
of a small and of a 1000-state MDP, the first and second eager ``td.q_learning`` call, and
the ``jaxmdp`` command's 11-state solve with its compilation cache cold and warm.

Each row runs in a fresh Python subprocess (nothing compiled or imported before it), on the
default backend, ``--rounds`` times (default 3; the table gives the fastest round, the JSON
every round), timed there with ``time.perf_counter`` (wall) and ``time.process_time`` (the
process's CPU time, which another process on the same cores does not inflate) around the one
call, the result blocked on:

- ``import jaxmdp (with jax)``: ``import jax`` then ``import jaxmdp``, timed apart and the
  row's seconds their sum (what ``import jaxmdp`` costs in a fresh process; ``jaxmdp after
  jax`` is the package alone). The package imports its modules when first used;
  ``modules`` is the import of ``jaxmdp.solvers``, ``jaxmdp.td`` and ``jaxmdp.envs`` after
  it, which the first solve or learner pays.
- ``first value_iteration, S = 3`` / ``S = 1000``: ``jaxmdp.value_iteration(mdp)`` on a
  random dense MDP (numpy seed 0, 2 actions, discount 0.9, the default tolerance) built
  before the timed call. Its anchor, in its own fresh process, is the loop a user would
  write: ``jax.jit`` of a ``lax.while_loop`` of ``max_a R + gamma P V`` until the sup-norm
  change is below 1e-6, with no certificate. Columns: the programs compiled, JAX's own
  trace / lowering / XLA compile durations (``jax.monitoring`` events, summed over the
  programs) and the HLO instructions of the solver's optimized program.
- ``first td.q_learning, 16 states``: ``td.q_learning(env, None, key, num_steps=1000,
  learning_rate=0.1)`` on ``GridWorld-SB4x4``, then the same call with a new key and
  learning rate in the same process (``second eager call``: the same static configuration
  compiles nothing, so it is the run alone).
- ``jaxmdp solve GridWorld-RN4x3``: the command in a fresh process (bench/bench_cli.py's
  runner), its persistent compilation cache cold (an empty folder) and warm (the folder the
  cold run filled); programs counted as bench_cli counts them.

The load average (1 min) is recorded before and after: on a shared machine compare the CPU
columns. Each row lists its target and whether its fastest wall time met it.

Usage: python bench/bench_compile.py [--rounds N] [--quick]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent

PRELUDE = """
import json, time
start = time.perf_counter()
import jax
jax_import_s = time.perf_counter() - start
start = time.perf_counter()
import jaxmdp
jaxmdp_import_s = time.perf_counter() - start
import numpy as np
import jax.monitoring

EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "compile_s",
}
durations = dict.fromkeys(EVENTS.values(), 0.0)
durations["programs"] = 0


def listen(event, duration, **_):
    if event in EVENTS:
        durations[EVENTS[event]] += duration
        durations["programs"] += event.endswith("backend_compile_duration")


jax.monitoring.register_event_duration_secs_listener(listen)


def random_arrays(num_states, num_actions=2, seed=0):
    rng = np.random.default_rng(seed)
    prob = rng.uniform(size=(num_states, num_actions, num_states)).astype(np.float32)
    prob /= prob.sum(-1, keepdims=True)
    reward = rng.uniform(size=(num_states, num_actions)).astype(np.float32)
    return prob, reward


def timed(fn):
    for key in durations:
        durations[key] = 0
    start, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(fn())
    return {"seconds": time.perf_counter() - start, "cpu_s": time.process_time() - cpu,
            **durations}
"""

ROWS = {
    "import": """
start = time.perf_counter()
import jaxmdp.envs, jaxmdp.solvers, jaxmdp.td
modules_s = time.perf_counter() - start
out = {'seconds': jaxmdp_import_s, 'jax_import_s': jax_import_s, 'modules_s': modules_s}
""",
    "value_iteration": """
import warnings
from jaxmdp import solvers
warnings.simplefilter("ignore")  # the float32 default tol's warning at S = 1000
prob, reward = random_arrays(NUM_STATES)
mdp = jaxmdp.MDP.from_dense(prob, reward, 0.9)
out = timed(lambda: jaxmdp.value_iteration(mdp).values)
# After the timing: the size of the program that call compiled.
program = solvers._value_iteration
program = program.small if solvers._uses_small_options(mdp) else program.default
target_tol, certified_tol = solvers._tolerances(mdp, None)
text = program.lower(
    mdp, target_tol, 100_000, None, None, 1, progress_every=None, check_every=1,
    kernel_platforms=solvers._kernel_platforms(mdp, traced=False), episodic=False,
    certified_tol=certified_tol,
).compile().as_text()
out['hlo_instructions'] = sum(' = ' in line for line in text.splitlines())
out['fusions'] = text.count(' fusion(')
""",
    "hand_written_loop": """
import jax.numpy as jnp
prob, reward = random_arrays(NUM_STATES)
prob, reward = jnp.asarray(prob), jnp.asarray(reward)

@jax.jit
def solve(prob, reward):
    def body(carry):
        values, _, sweeps = carry
        new = jnp.max(reward + 0.9 * jnp.einsum('sat,t->sa', prob, values), axis=1)
        return new, jnp.max(jnp.abs(new - values)), sweeps + 1
    start = (jnp.zeros(prob.shape[0]), jnp.asarray(jnp.inf), 0)
    return jax.lax.while_loop(lambda c: c[1] > 1e-6, body, start)[0]

out = timed(lambda: solve(prob, reward))
""",
    "q_learning": """
import jaxmdp.envs as envs
from jaxmdp import td
env = envs.make("GridWorld-SB4x4")
first = timed(lambda: td.q_learning(
    env, None, jax.random.PRNGKey(0), num_steps=1000, learning_rate=0.1).q_values)
second = timed(lambda: td.q_learning(
    env, None, jax.random.PRNGKey(1), num_steps=1000, learning_rate=0.2).q_values)
out = {**first, 'second_s': second['seconds'], 'second_programs': second['programs']}
""",
}


def measure(row: str, **constants) -> dict:
    """Runs ``ROWS[row]`` in a fresh interpreter; returns its ``out`` dict."""
    code = "\n".join(f"{name} = {value!r}" for name, value in constants.items())
    code += textwrap.dedent(PRELUDE) + textwrap.dedent(ROWS[row]) + "\nprint(json.dumps(out))"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, cwd=HERE
    )
    if done.returncode != 0:
        raise RuntimeError(f"row {row} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def cli_round() -> dict[str, dict]:
    """The command's solve with the cache cold, then warm (bench_cli's runner)."""
    from bench_cli import SOLVE, command_environment, run_command

    with tempfile.TemporaryDirectory() as cache_home:
        on = command_environment(cache_home, cache_on=True)
        return {
            "cold": run_command(SOLVE, on, counting=True),
            "warm": run_command(SOLVE, on, counting=True),
        }


def fastest(runs: list[dict]) -> dict:
    """The round with the smallest wall time, with every round's wall and CPU times."""
    best = dict(min(runs, key=lambda run: run["seconds"]))
    best["rounds_s"] = [run["seconds"] for run in runs]
    if "cpu_s" in runs[0]:
        best["rounds_cpu_s"] = [run["cpu_s"] for run in runs]
    return best


NOTE_KEYS = (
    ("cpu_s", "cpu"),
    ("programs", "programs"),
    ("trace_s", "trace"),
    ("lower_s", "lower"),
    ("compile_s", "XLA compile"),
    ("hlo_instructions", "HLO instructions"),
    ("fusions", "fusions"),
    ("jax_import_s", "jax import"),
    ("package_s", "jaxmdp after jax"),
    ("modules_s", "modules"),
    ("anchor_s", "hand-written loop"),
    ("anchor_cpu_s", "its cpu"),
)


def main() -> None:
    sys.path.insert(0, str(HERE))
    from common import device_name, markdown_table, rounds_from_command_line, write_result

    rounds = rounds_from_command_line(__doc__.splitlines()[0], "fresh processes per row")

    load_before = os.getloadavg()[0]

    def runs(row: str, **constants) -> list[dict]:
        return [measure(row, **constants) for _ in range(rounds)]

    imported = fastest(runs("import"))
    solves = {n: fastest(runs("value_iteration", NUM_STATES=n)) for n in (3, 1000)}
    anchors = {n: fastest(runs("hand_written_loop", NUM_STATES=n)) for n in (3, 1000)}
    learning = fastest(runs("q_learning"))
    cli = [cli_round() for _ in range(rounds)]
    load_after = os.getloadavg()[0]

    rows = [
        {
            "name": "import jaxmdp (with jax)",
            **imported,
            "seconds": imported["jax_import_s"] + imported["seconds"],
            "package_s": imported["seconds"],
            "target_s": 1.5,
        }
    ]
    for n in (3, 1000):
        rows.append(
            {
                "name": f"first value_iteration, S = {n}",
                **solves[n],
                "target_s": 0.3 if n == 3 else 0.4,
                "anchor_s": anchors[n]["seconds"],
                "anchor_cpu_s": anchors[n]["cpu_s"],
                "anchor": anchors[n],
            }
        )
    rows.append({"name": "first td.q_learning, 16 states, 1000 steps", **learning, "target_s": 1.5})
    rows.append(
        {
            "name": "second eager td.q_learning call",
            "seconds": learning["second_s"],
            "programs": learning["second_programs"],
            "target_s": None,
        }
    )
    for case in ("cold", "warm"):
        rows.append(
            {
                "name": f"jaxmdp solve GridWorld-RN4x3, cache {case}",
                **fastest([round_[case] for round_ in cli]),
                "target_s": None,
            }
        )
    for row in rows:
        row["met"] = None if row["target_s"] is None else row["seconds"] <= row["target_s"]
    table = markdown_table(
        ["row", "seconds", "target (s)", "met", "notes"],
        [
            [
                row["name"],
                row["seconds"],
                "-" if row["target_s"] is None else row["target_s"],
                "-" if row["met"] is None else ("yes" if row["met"] else "no"),
                ", ".join(
                    f"{label} {row[key]:.3g}" if isinstance(row[key], float) else
                    f"{label} {row[key]}"
                    for key, label in NOTE_KEYS
                    if key in row
                ),
            ]
            for row in rows
        ],
    )  # fmt: skip
    markdown = (
        f"Fresh processes on {device_name()}, fastest of {rounds} rounds per row (wall "
        "seconds; `cpu` is that process's CPU time); load average (1 min) "
        f"{load_before:.1f} before, {load_after:.1f} after. `programs`: XLA compiles in the "
        "timed call; trace / lower / XLA compile: JAX's durations summed over them. "
        "bench/bench_compile.py's docstring says what each row runs.\n\n" + table
    )
    extra = {"load_average_1min": [load_before, load_after], "rounds": rounds}
    path = write_result("compile", rows, markdown, extra=extra)
    print(markdown)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
