"""Solvers at scale on MDPSolver's random family, every library in the same run (issue 13).

The family (MDPSolver's own benchmark, issue 13): S states, A = 5 actions, K = 20 successors
per pair drawn uniformly, exponential weights normalised to probabilities, standard normal
rewards, discount 0.9, tolerance 1e-3. Sizes S = 10^4, 10^5, 10^6 (``--quick``: 10^4 and
10^5); on a GPU also 10^7 (10^9 nonzeros).

Each (library, size) runs in its own subprocess, so its peak RSS (VmHWM) is its own (for
jaxmdp also the peak of each solve alone: VmHWM reset after the MDP is built, so the input
arrays and their device copy do not count, the runtime, the layout and the solve do; the
solvers before it in the process hand their freed heap back first, ``malloc_trim``; "solve
peak" covers compile and runs, "run peak" the runs of the compiled solver only, after the
compiler's freed heap went back too, with one solution alive at a time); every
subprocess draws the same MDP from the same seeds (in chunks of 10^5 states, float32/int32
straight away, so drawing adds no float64 copy). Rows:

- ``jaxmdp``: ``value_iteration``, ``modified_policy_iteration`` (MDPSolver's algorithm) and
  ``policy_iteration(method="iterative")`` (BiCGSTAB evaluation) in float32 on the sparse
  layout; compile time apart (``jit(...).lower().compile()``), then the median of 3 solves;
  on GPU the host -> device transfer of the layout is timed apart, and device memory read
  from ``memory_stats``. XLA's CPU backend runs the solve on every core the process may use.
- ``jaxmdp (one core)`` (CPU): the same, with the worker pinned to one core
  (``os.sched_setaffinity``) before JAX starts: the row to compare with mdpsolver's one
  thread.
- ``mdpsolver`` (C++, MPI with its defaults: parIterLim 100, span criterion), one thread
  (``parallel=False``) and all cores (``parallel=True``); the Python-list model build apart.
- QuantEcon ``DiscreteDP`` in its sparse state-action-pair form (scipy CSR Q [S A, S]): VI and
  MPI (numba, compiled on a small problem first); its PI (a sparse direct solve of I - beta
  Q_sigma) is not run: it took 62 s at S = 2000 on the 2-core CPU (fill-in).
- pymdptoolbox 4.0b3 with scipy-sparse matrices: ValueIteration and PolicyIterationModified.
- mdpax 0.2.2 ``ValueIteration`` on the same MDP written as an mdpax ``Problem`` (states are
  indices, the K successor slots are its random events).
- jaxdp 0.4 takes only dense [A, S, S] transitions (4 GB at S = 10^4 in float32): not run.

Accuracy: ||V - V*||_inf against a float64 reference (jaxmdp policy iteration, exact to its
BiCGSTAB tolerance 1e-10, certified by its Bellman residual), for every library.

``--rounds N`` runs the libraries N times in turn (a fresh subprocess each): on a shared CPU whose
speed drifts over tens of seconds, compare libraries within one round.

Usage: python bench/bench_scale.py [--quick] [--sizes 10000 100000] [--libraries ...] [--rounds N]
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ACTIONS, SUCCESSORS, DISCOUNT, TOL = 5, 20, 0.9, 1e-3
CHUNK = 100_000
LIBRARIES = ("jaxmdp", "jaxmdp-one-core", "mdpsolver", "quantecon", "pymdptoolbox", "mdpax")


def family(num_states: int, seed: int = 0):
    """(next_state [S, A, K] int32, prob [S, A, K] float32, reward [S, A] float32)."""
    next_state = np.empty((num_states, ACTIONS, SUCCESSORS), np.int32)
    prob = np.empty((num_states, ACTIONS, SUCCESSORS), np.float32)
    reward = np.empty((num_states, ACTIONS), np.float32)
    for chunk, start in enumerate(range(0, num_states, CHUNK)):
        stop = min(start + CHUNK, num_states)
        rng = np.random.default_rng([seed, chunk])
        shape = (stop - start, ACTIONS, SUCCESSORS)
        next_state[start:stop] = rng.integers(0, num_states, shape, dtype=np.int32)
        weights = rng.exponential(size=shape)
        prob[start:stop] = weights / weights.sum(-1, keepdims=True)
        reward[start:stop] = rng.normal(size=shape[:2])
    return next_state, prob, reward


def peak_rss_bytes() -> int:
    """VmHWM of this process (ru_maxrss can carry a parent's RSS across fork + exec)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def reset_peak_rss() -> bool:
    """Resets VmHWM to the current RSS (Linux >= 4.0: ``5`` into /proc/self/clear_refs), so
    the next :func:`peak_rss_bytes` is the peak of what follows; False where unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as clear_refs:
            clear_refs.write("5")
    except OSError:
        return False
    return True


def release_freed_heap() -> None:
    """Hands the heap's free pages back to the OS (glibc ``malloc_trim``), so a solver's RSS
    peak does not include what the solvers before it in this process freed but malloc kept."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def current_rss_bytes() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def error_to(values, reference_path: str | None) -> float | None:
    if not reference_path or not os.path.exists(reference_path):
        return None
    reference = np.load(reference_path)
    return float(np.max(np.abs(np.asarray(values, np.float64) - reference)))


# -- workers (one per subprocess) ----------------------------------------------------------
def worker_reference(num_states: int, out: str) -> list[dict]:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jaxmdp
    from jaxmdp import bellman

    mdp = jaxmdp.MDP.from_sparse(*family(num_states), DISCOUNT)
    start = time.perf_counter()
    solution = jaxmdp.policy_iteration(mdp, method="iterative", tol=1e-10)
    np.save(out, np.asarray(solution.values))
    residual = float(bellman.bellman_residual(mdp, solution.values))
    return [
        {
            "library": "reference (jaxmdp PI float64)",
            "solver": "policy_iteration(iterative, tol=1e-10)",
            "seconds": time.perf_counter() - start,
            "bellman_residual": residual,
            "error_bound": residual / (1 - DISCOUNT),
            "converged": bool(solution.converged),
        }
    ]


def worker_jaxmdp(num_states: int, reference: str | None, one_core: bool = False) -> list[dict]:
    if one_core:  # before JAX starts its thread pools
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import jax

    sys.path.insert(0, str(HERE))
    from common import block

    import jaxmdp
    from jaxmdp import placement

    baseline = current_rss_bytes()
    arrays = family(num_states)
    start = time.perf_counter()
    on_device = block(jax.device_put(arrays))
    transfer_s = time.perf_counter() - start
    del arrays
    start = time.perf_counter()
    mdp = jaxmdp.MDP.from_sparse(*on_device, DISCOUNT)  # validates (reads the arrays back)
    block(mdp)
    build_s = time.perf_counter() - start
    del on_device
    layout = placement.layout_bytes(mdp)
    process_peak = peak_rss_bytes()  # the input arrays, their device copy, the validation
    solvers = {
        "value_iteration": lambda m: jaxmdp.value_iteration(m, tol=TOL),
        "modified_policy_iteration": lambda m: jaxmdp.modified_policy_iteration(m, tol=TOL),
        "modified_policy_iteration(evaluation_sweeps=5)": lambda m: (
            jaxmdp.modified_policy_iteration(m, tol=TOL, evaluation_sweeps=5)
        ),
        "policy_iteration(iterative)": lambda m: jaxmdp.policy_iteration(
            m, method="iterative", tol=TOL
        ),
    }
    rows = []
    for name, solve in solvers.items():
        gc.collect()
        release_freed_heap()
        solve_peak_known = reset_peak_rss()
        start = time.perf_counter()
        compiled = jax.jit(solve).lower(mdp).compile()
        compile_s = time.perf_counter() - start
        compile_peak = peak_rss_bytes()
        gc.collect()
        release_freed_heap()  # what the compiler freed is not the solve's
        reset_peak_rss()
        solution = block(compiled(mdp))
        times = []
        for _ in range(3):
            solution = None  # one solution alive at a time, as in a single solve
            start = time.perf_counter()
            solution = block(compiled(mdp))
            times.append(time.perf_counter() - start)
        device = jax.devices()[0]
        stats = device.memory_stats() if device.platform != "cpu" else None
        rows.append(
            {
                "library": "jaxmdp (one core)" if one_core else "jaxmdp",
                "solver": name,
                "dtype": str(mdp.reward.dtype),
                "seconds": float(np.median(times)),
                "min_s": float(min(times)),
                "compile_s": compile_s,
                "transfer_s": transfer_s if device.platform != "cpu" else None,
                "build_validate_s": build_s,
                "iterations": int(solution.iterations),
                "converged": bool(solution.converged),
                "error": error_to(solution.values, reference),
                "layout_bytes": layout,
                "baseline_rss_bytes": baseline,
                "peak_rss_bytes": max(process_peak, peak_rss_bytes()),
                "solve_peak_rss_bytes": (
                    max(compile_peak, peak_rss_bytes()) if solve_peak_known else None
                ),
                "run_peak_rss_bytes": peak_rss_bytes() if solve_peak_known else None,
                "device_peak_bytes": (stats or {}).get("peak_bytes_in_use"),
            }
        )
    return rows


def worker_mdpsolver(num_states: int, reference: str | None) -> list[dict]:
    import mdpsolver

    next_state, prob, reward = family(num_states)
    start = time.perf_counter()
    model = mdpsolver.model()
    model.mdp(
        discount=DISCOUNT,
        rewards=reward.astype(np.float64).tolist(),
        tranMatProbs=prob.astype(np.float64).tolist(),
        tranMatColumns=next_state.tolist(),
    )
    build_s = time.perf_counter() - start
    del next_state, prob, reward
    rows = []
    for parallel in (False, True):
        times, runtimes = [], []
        for _ in range(3):
            start = time.perf_counter()
            model.solve(algorithm="mpi", tolerance=TOL, parallel=parallel)
            times.append(time.perf_counter() - start)
            runtimes.append(model.getRuntime() / 1e3)
        rows.append(
            {
                "library": "mdpsolver",
                "solver": f"mpi ({'all cores' if parallel else 'one thread'})",
                "dtype": "float64",
                "seconds": float(np.median(times)),
                "min_s": float(min(times)),
                "solver_reported_s": float(np.median(runtimes)),
                "build_s": build_s,
                "error": error_to(model.getValueVector(), reference),
                "peak_rss_bytes": peak_rss_bytes(),
            }
        )
    return rows


def worker_quantecon(num_states: int, reference: str | None) -> list[dict]:
    import quantecon as qe
    import scipy.sparse

    def discrete_dp(num):
        next_state, prob, reward = family(num)
        pairs = num * ACTIONS
        rows = np.repeat(np.arange(pairs), SUCCESSORS)
        transition = scipy.sparse.csr_matrix(
            (prob.reshape(-1).astype(np.float64), (rows, next_state.reshape(-1))),
            shape=(pairs, num),
        )
        states = np.repeat(np.arange(num), ACTIONS)
        actions = np.tile(np.arange(ACTIONS), num)
        return qe.markov.DiscreteDP(
            reward.reshape(-1).astype(np.float64), transition, DISCOUNT, states, actions
        )

    methods = ["value_iteration", "modified_policy_iteration"]
    small = discrete_dp(200)
    for method in methods:  # numba compiles here, not in the timed solves
        small.solve(method=method, epsilon=TOL)
    start = time.perf_counter()
    ddp = discrete_dp(num_states)
    build_s = time.perf_counter() - start
    rows = []
    for method in methods:
        times = []
        for _ in range(3 if num_states <= 100_000 else 1):
            start = time.perf_counter()
            result = ddp.solve(method=method, epsilon=TOL)
            times.append(time.perf_counter() - start)
        rows.append(
            {
                "library": "quantecon",
                "solver": method,
                "dtype": "float64",
                "seconds": float(np.median(times)),
                "min_s": float(min(times)),
                "build_s": build_s,
                "iterations": int(result.num_iter),
                "error": error_to(result.v, reference),
                "peak_rss_bytes": peak_rss_bytes(),
            }
        )
    return rows


def worker_pymdptoolbox(num_states: int, reference: str | None) -> list[dict]:
    import mdptoolbox.mdp
    import scipy.sparse

    next_state, prob, reward = family(num_states)
    # Its stochasticity check (10 ulps of float64) rejects float32 rows: renormalise in float64.
    prob = prob.astype(np.float64)
    prob /= prob.sum(-1, keepdims=True)
    rows_index = np.repeat(np.arange(num_states), SUCCESSORS)
    transitions = [
        scipy.sparse.csr_matrix(
            (
                prob[:, a].reshape(-1),
                (rows_index, next_state[:, a].reshape(-1)),
            ),
            shape=(num_states, num_states),
        )
        for a in range(ACTIONS)
    ]
    reward = reward.astype(np.float64)
    rows = []
    for name, make in (
        (
            "ValueIteration",
            lambda: mdptoolbox.mdp.ValueIteration(transitions, reward, DISCOUNT, TOL),
        ),
        (
            "PolicyIterationModified",
            lambda: mdptoolbox.mdp.PolicyIterationModified(transitions, reward, DISCOUNT, TOL),
        ),
    ):
        start = time.perf_counter()
        solver = make()
        solver.run()
        seconds = time.perf_counter() - start
        rows.append(
            {
                "library": "pymdptoolbox",
                "solver": name,
                "dtype": "float64",
                "seconds": seconds,
                "iterations": int(solver.iter),
                "error": error_to(solver.V, reference),
                "peak_rss_bytes": peak_rss_bytes(),
            }
        )
    return rows


def worker_mdpax(num_states: int, reference: str | None) -> list[dict]:
    import jax.numpy as jnp
    from mdpax.core.problem import Problem
    from mdpax.solvers.value_iteration import ValueIteration

    next_state, prob, reward = (jnp.asarray(a) for a in family(num_states))

    class SparseFamily(Problem):
        """The sparse MDP as an mdpax Problem: state = [index], event = [successor slot]."""

        def __init__(self):
            super().__init__()

        @property
        def name(self) -> str:
            return "mdpsolver_family"

        def _construct_state_space(self):
            return jnp.arange(num_states, dtype=jnp.int32).reshape(-1, 1)

        def state_to_index(self, state):
            return state[0]

        def _construct_action_space(self):
            return jnp.arange(ACTIONS, dtype=jnp.int32).reshape(-1, 1)

        def _construct_random_event_space(self):
            return jnp.arange(SUCCESSORS, dtype=jnp.int32).reshape(-1, 1)

        def random_event_probability(self, state, action, random_event):
            return prob[state[0], action[0], random_event[0]]

        def transition(self, state, action, random_event):
            successor = next_state[state[0], action[0], random_event[0]]
            return successor.reshape(1), reward[state[0], action[0]]

    start = time.perf_counter()
    solver = ValueIteration(SparseFamily(), gamma=DISCOUNT, epsilon=TOL, verbose=0)
    setup_s = time.perf_counter() - start
    start = time.perf_counter()
    state = solver.solve(max_iterations=1000)
    seconds = time.perf_counter() - start
    return [
        {
            "library": "mdpax",
            "solver": "ValueIteration",
            "dtype": "float32",
            "seconds": seconds,
            "build_s": setup_s,
            "iterations": int(state.info.iteration),
            "error": error_to(state.values, reference),
            "peak_rss_bytes": peak_rss_bytes(),
            "note": "includes its compile (mdpax compiles inside solve); values are those of "
            "its span stop, without a shift towards V*",
        }
    ]


WORKERS = {
    "jaxmdp": worker_jaxmdp,
    "jaxmdp-one-core": lambda num_states, reference: worker_jaxmdp(num_states, reference, True),
    "mdpsolver": worker_mdpsolver,
    "quantecon": worker_quantecon,
    "pymdptoolbox": worker_pymdptoolbox,
    "mdpax": worker_mdpax,
}


# -- orchestration ---------------------------------------------------------------------------
def run_worker(library: str, num_states: int, reference: str, timeout: float) -> list[dict]:
    command = [sys.executable, __file__, "--worker", library, str(num_states), reference]
    start = time.perf_counter()
    try:
        completed = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return [{"library": library, "skipped": f"over the {timeout:.0f} s limit"}]
    if completed.returncode != 0:
        return [{"library": library, "failed": completed.stderr.strip()[-600:]}]
    rows = json.loads(completed.stdout.strip().splitlines()[-1])
    for row in rows:
        row["process_s"] = time.perf_counter() - start
    return rows


def markdown(rows: list[dict]) -> str:
    sys.path.insert(0, str(HERE))
    from common import markdown_table

    table = []
    for row in rows:
        if "seconds" not in row:
            status = row.get("skipped") or row.get("failed", "")[:80]
            row_start = [row["states"], row.get("round", 1), row["library"]]
            table.append(row_start + ["-"] * 5 + [status, "-", "-"])
            continue
        error = row.get("error")
        table.append(
            [
                row["states"],
                row.get("round", 1),
                row["library"],
                row["solver"],
                row["seconds"],
                row.get("compile_s", row.get("build_s", "-")),
                "-" if error is None else f"{error:.2e}",
                "-" if "peak_rss_bytes" not in row else f"{row['peak_rss_bytes'] / 2**20:.0f}",
                "-" if "layout_bytes" not in row else f"{row['layout_bytes'] / 2**20:.0f}",
                *(
                    "-" if row.get(key) is None else f"{row[key] / 2**20:.0f}"
                    for key in ("solve_peak_rss_bytes", "run_peak_rss_bytes")
                ),
            ]
        )
    header = [
        "S",
        "round",
        "library",
        "solver",
        "solve s",
        "compile / build s",
        "‖V − V*‖∞",
        "peak RSS MiB",
        "layout MiB",
        "solve peak RSS MiB",
        "run peak RSS MiB",
    ]
    return markdown_table(header, table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="S = 10^4 and 10^5 only")
    parser.add_argument("--sizes", type=int, nargs="*")
    parser.add_argument("--libraries", nargs="*", default=list(LIBRARIES))
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per worker")
    parser.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="run the libraries this many times in turn, each in a fresh subprocess (a speed "
        "ratio on a noisy machine is read within a round)",
    )
    parser.add_argument("--worker", nargs=3, metavar=("LIBRARY", "S", "REFERENCE"))
    args = parser.parse_args()
    if args.worker:
        library, num_states, reference = args.worker
        if library == "reference":
            rows = worker_reference(int(num_states), reference)
        else:
            rows = WORKERS[library](int(num_states), reference)
        print(json.dumps(rows, default=float))
        return

    sys.path.insert(0, str(HERE))
    import jax
    from common import device_name, write_result

    on_gpu = jax.devices()[0].platform == "gpu"
    sizes = args.sizes or ([10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000])
    if on_gpu and not args.sizes and not args.quick:
        sizes.append(10_000_000)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for num_states in sizes:
            reference = os.path.join(scratch, f"reference-{num_states}.npy")
            libraries = args.libraries if not on_gpu else ["jaxmdp"]  # peers and one core: CPU rows
            if on_gpu and num_states >= 10_000_000:
                reference = ""  # the float64 reference does not fit next to the float32 solve
            else:
                for row in run_worker("reference", num_states, reference, args.timeout):
                    rows.append({"states": num_states, **row})
            for round_ in range(1, args.rounds + 1):
                for library in libraries:
                    for row in run_worker(library, num_states, reference, args.timeout):
                        rows.append({"states": num_states, "round": round_, **row})
                        print(json.dumps(rows[-1], default=float), flush=True)
    table = markdown(rows)
    print(table)
    suite = "scale-quick" if args.quick else "scale"
    extra = {
        "family": {
            "actions": ACTIONS,
            "successors": SUCCESSORS,
            "discount": DISCOUNT,
            "tol": TOL,
            "probabilities": "exponential weights normalised",
            "rewards": "standard normal",
        },
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "device": device_name(),
    }
    print(write_result(suite, rows, table, extra))


if __name__ == "__main__":
    main()
