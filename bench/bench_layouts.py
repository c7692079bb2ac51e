"""Layout benchmarks (issue 13): grid value iteration through ``jaxmdp.value_iteration`` on the
grid layout against the grid env's previous operator (inlined below from commit dcbab48 as
the anchor), and mdpax's De Moor perishable-inventory problem solved by mdpax's
ValueIteration, by jaxmdp on the structured layout and by jaxmdp on the sparse layout.

Grid rows: open GridWorld-Open-{n} grids (float32), seconds per sweep of ``num_iterations``
sweeps plus the final greedy extraction, same start values; both results are compared.
``value_iteration`` runs with its default unroll (8 on a GPU, 1 on the CPU) and with unroll 1
and 8. A row times the sweeps
value_iteration made before the grid layout had its own optimality operator
(bellman.optimality_backup on [S, A], no greedy extraction: a lower bound on the old path's
time), and a last one a measured memory floor: ``v = 0.5 v + r`` on [S] arrays (12 bytes a
state; the old operator moves 14, these and two bool masks), unroll 8, an optimization
barrier per iteration (a GPU row: XLA's CPU pipeline drops the barrier and fuses the
iterations into one pass).
mdpax rows (float64): seconds per sweep (steady state, compile apart) and seconds to
convergence (mdpax ``max_diff`` stopping with epsilon = tol, so its V_k is within tol of V*;
jaxmdp's span rule with the MacQueen midpoint, within tol of V*: the iteration counts differ),
and ||V - V_mdpax||_inf of each jaxmdp layout. mdpax per sweep: one ``_iteration_step``
(its jitted, pmapped sweep); jaxmdp per sweep: (T(2k sweeps) - T(k sweeps)) / k.

Usage: python bench/bench_layouts.py [--quick] [--grid-only | --neighbours | --policies]
  [--grid-sizes N ...] [--sweeps N] [--rounds N] [--out DIR]
  --quick: CPU sizes (grids 300 and 1000, 20 sweeps; max_useful_life 2 and 3, discount 0.9);
  full: grids 1000 and 3000 (10^6 and 9 x 10^6 states), 200 sweeps; max_useful_life 2 .. 5,
  discount 0.99. --grid-sizes and --sweeps override the grid rows' sizes and sweep count.
  --neighbours: only the grid rows, run with each of the grid layout's two neighbour
  implementations forced in turn (the CPU's one zero-padded copy, a GPU's shifted copy per
  move), two alternating rounds in one process (suite ``layouts_neighbours``).
  --policies: policy evaluation (iterative, of value iteration's greedy policy), MPI and PI
  (iterative) to tol 1e-3, whole-solve seconds (median of 3) and the first round's
  ``converged``, with a policy's chain through the layout's ``restrict`` against the chain
  that mixes the full expect (the anchor: ``restrict`` removed, what the solvers did before
  it; on grids with the platform's own neighbour implementation), in alternating rounds
  (``--rounds``, default 2; suite ``layouts_policies``): on the open grids, each under both
  neighbour implementations, and on a lost-sales inventory on the structured layout
  (S = 10^6; ``--quick`` 2 x 10^4; A = 8, E = 16).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import device_name, markdown_table, time_compiled, write_result  # noqa: E402

import jaxmdp  # noqa: E402
from jaxmdp import envs  # noqa: E402

#: The library's own row: value_iteration with its default unroll (solvers.UNROLL: 8 on a
#: GPU, 1 on the CPU).
DEFAULT_ROW = "jaxmdp.value_iteration (default unroll), grid layout"
#: GridTransition's neighbour implementations (``--neighbours``): the CPU's, then a GPU's.
NEIGHBOURS = ("_padded_neighbours", "_shifted_neighbours")


# -- the anchor: the grid env's operator before the grid layout (envs/gridworld.py @ dcbab48) --
def _old_shift(grid, direction):
    if direction == 0:
        return jnp.concatenate([grid[..., :1, :], grid[..., :-1, :]], axis=-2)
    if direction == 2:
        return jnp.concatenate([grid[..., 1:, :], grid[..., -1:, :]], axis=-2)
    if direction == 1:
        return jnp.concatenate([grid[..., :, 1:], grid[..., :, -1:]], axis=-1)
    return jnp.concatenate([grid[..., :, :1], grid[..., :, :-1]], axis=-1)


def _old_action_values(model, params, values):
    dtype = values.dtype
    values = jnp.where(model["terminal"] | model["wall"], 0.0, values)
    target = model["entry_reward"].astype(dtype) + params.discount * values
    neighbours = [_old_shift(target, direction) for direction in range(4)]  # open grids
    stay_prob = jnp.maximum(1.0 - params.success_prob - 2.0 * params.slip_prob, 0.0)
    outside = model["terminal"] | model["wall"]
    return [
        jnp.where(
            outside,
            0.0,
            params.living_reward
            + params.success_prob * neighbours[a]
            + params.slip_prob * (neighbours[(a + 3) % 4] + neighbours[(a + 1) % 4])
            + stay_prob * target,
        ).astype(dtype)
        for a in range(4)
    ]


def _old_grid_value_iteration(model, params, initial, num_iterations):
    """The num_iterations path of the old _grid_value_iteration: sweeps, then greedy."""

    def sweep(_, carry):
        values, _ = carry
        new = functools.reduce(jnp.maximum, _old_action_values(model, params, values))
        return new, jnp.max(jnp.abs(new - values))

    values, _ = jax.lax.fori_loop(
        0, num_iterations, sweep, (initial, jnp.asarray(jnp.inf, initial.dtype))
    )
    best, action = None, None
    for a, q in enumerate(_old_action_values(model, params, values)):
        if best is None:
            best, action = q, jnp.zeros(q.shape, jnp.int32)
        else:
            better = q > best
            best, action = jnp.where(better, q, best), jnp.where(better, a, action)
    policy = jnp.where(model["wall"], -1, action).astype(jnp.int32)
    return jnp.where(model["wall"], jnp.nan, values), policy, jnp.max(jnp.abs(best - values))


def bench_grid(sizes, sweeps: int) -> list[dict]:
    rows = []
    for size in sizes:
        env = envs.make(f"GridWorld-Open-{size}")
        params = env.default_params
        kind = np.full(env.shape, -1)
        kind[env.cell_rows, env.cell_cols] = env.terminal_kind
        entry = jnp.concatenate([jnp.asarray(params.terminal_rewards), jnp.zeros(1)])
        model = {
            "wall": jnp.asarray(env.wall),
            "terminal": jnp.asarray(kind >= 0),
            "entry_reward": entry[jnp.asarray(kind)].astype(jnp.float32),
        }
        start = jnp.zeros(env.shape, jnp.float32)

        def old(model, params, start):
            return _old_grid_value_iteration(model, params, start, sweeps)

        old_timing = time_compiled(old, model, params, start, repeats=5)
        old_values = np.asarray(old(model, params, start)[0])
        del model
        mdp = env.to_mdp(params)  # layout="auto": the grid layout at this size
        assert isinstance(mdp.transition, jaxmdp.GridTransition)

        def solve(mdp, start, unroll=None):
            solution = jaxmdp.value_iteration(
                mdp, num_iterations=sweeps, initial_values=start, unroll=unroll
            )
            return solution.values, solution.policy, solution.residual

        def generic(mdp, start):
            """The sweeps value_iteration made before the layout's own operator (e6829cc)."""

            def sweep(_, carry):
                values, _ = carry
                new = jaxmdp.bellman.optimality_backup(mdp, values)
                return new, jnp.max(jnp.abs(new - values))

            return jax.lax.fori_loop(0, sweeps, sweep, (start, jnp.asarray(jnp.inf)))

        def floor(values, addend):
            """A measured floor: 12 bytes a state per sweep (read 2 arrays, write 1)."""
            # The barrier is meant to keep XLA from fusing the unrolled iterations into one pass
            # (on an H100 the 9 x 10^6 row ran at HBM speed; XLA's CPU pipeline removes it).
            return jax.lax.fori_loop(
                0,
                sweeps,
                lambda _, v: jax.lax.optimization_barrier(0.5 * v + addend),
                values,
                unroll=8,
            )

        flat_start = jnp.zeros(env.num_states, jnp.float32)
        variants = [
            (DEFAULT_ROW, solve),
            ("jaxmdp.value_iteration(unroll=1), grid layout", functools.partial(solve, unroll=1)),
            ("jaxmdp.value_iteration(unroll=8), grid layout", functools.partial(solve, unroll=8)),
            ("generic bellman.optimality_backup sweeps, grid layout", generic),
        ]
        timings = {}
        differences = {}
        for name, function in variants:  # each row's own values against the old operator's
            timings[name] = time_compiled(function, mdp, flat_start, repeats=5)
            values = np.asarray(env.grid_values(function(mdp, flat_start)[0]))
            differences[name] = float(np.nanmax(np.abs(values - old_values)))
        addend = jnp.ones(env.num_states, jnp.float32)
        timings["measured floor: v = 0.5 v + r (12 bytes a state), unroll 8"] = time_compiled(
            floor, flat_start, addend, repeats=5
        )
        for operator, timing in (
            ("old grid operator (envs.gridworld @ dcbab48)", old_timing),
            *timings.items(),
        ):
            rows.append(
                {
                    "bench": "grid_vi",
                    "operator": operator,
                    "states": env.num_states,
                    "sweeps": sweeps,
                    "compile_s": timing["compile_s"],
                    "seconds_per_sweep": timing["seconds"] / sweeps,
                    "x_old": timing["seconds"] / old_timing["seconds"],
                    "max_abs_diff_vs_old": differences.get(operator),  # None: the anchors
                }
            )
            print(rows[-1], flush=True)
        del mdp
    return rows


def bench_neighbours(sizes, sweeps: int, rounds: int = 2) -> list[dict]:
    """The grid rows with ``GridTransition._neighbours`` forced to each implementation."""
    default = jaxmdp.GridTransition._neighbours
    rows = []
    try:
        for round_index in range(rounds):
            for name in NEIGHBOURS:
                jaxmdp.GridTransition._neighbours = getattr(jaxmdp.GridTransition, name)
                jax.clear_caches()  # no trace of the other implementation is reused
                rows += [
                    {**row, "neighbours": name, "round": round_index}
                    for row in bench_grid(sizes, sweeps)
                ]
    finally:
        jaxmdp.GridTransition._neighbours = default
        jax.clear_caches()
    return rows


#: The policy solvers of ``--policies``: (row name, solve(mdp, policy) -> Solution).
POLICY_SOLVERS = {
    "policy_evaluation(iterative, tol=1e-3)": lambda mdp, policy: jaxmdp.policy_evaluation(
        mdp, policy, method="iterative", tol=1e-3
    ),
    "modified_policy_iteration(tol=1e-3)": lambda mdp, policy: jaxmdp.modified_policy_iteration(
        mdp, tol=1e-3
    ),
    "policy_iteration(iterative, tol=1e-3)": lambda mdp, policy: jaxmdp.policy_iteration(
        mdp, method="iterative", tol=1e-3
    ),
}


MIXING_CHAIN = "mixing expect (before restrict)"
RESTRICTED_CHAIN = "restrict (one action per state)"


@contextlib.contextmanager
def _without_restrict(layout_class):
    """``layout_class`` as it was before ``restrict``: a policy's chain mixes the full
    ``expect`` [S, A] with one-hot probabilities (the anchor of ``--policies``)."""
    restrict = layout_class.restrict
    del layout_class.restrict
    jax.clear_caches()
    try:
        yield
    finally:
        layout_class.restrict = restrict
        jax.clear_caches()


def _time_policy_solvers(mdp, policy, chain: str, round_index: int, fields: dict) -> list[dict]:
    """One row per POLICY_SOLVERS entry, with ``chain`` (MIXING_CHAIN: restrict removed)."""
    rows = []
    jax.clear_caches()  # no trace of the other chain is reused
    mixing = _without_restrict(type(mdp.transition)) if chain == MIXING_CHAIN else None
    with mixing or contextlib.nullcontext():
        for name, solve in POLICY_SOLVERS.items():
            timing = time_compiled(
                lambda m, p, solve=solve: solve(m, p).values, mdp, policy, repeats=3
            )
            values = converged = None  # checked once, in the first round
            if round_index == 0:
                solution = jax.jit(solve)(mdp, policy)
                values, converged = np.asarray(solution.values), bool(solution.converged)
            rows.append(
                {
                    "bench": "policies",
                    **fields,
                    "solver": name,
                    "chain": chain,
                    "round": round_index,
                    "states": mdp.num_states,
                    "seconds": timing["seconds"],
                    "min_s": timing["min_s"],
                    "compile_s": timing["compile_s"],
                    "converged": converged,
                    "values": values,
                }
            )
            print({k: v for k, v in rows[-1].items() if k != "values"}, flush=True)
    return rows


def inventory_mdp(num_states: int, num_actions: int = 8, num_events: int = 16):
    """A lost-sales inventory on the structured layout (``MDP.from_function``): stock 0 ..
    S - 1, order 0 .. A - 1 units, demand 0 .. E - 1 units with weights that grow with the
    stock on the shelf; price 3 and cost 1 a unit, holding 1 for a full shelf, all in units
    of the largest sale's revenue, so that |V| <= 20 resolves tol 1e-3 in float32; discount
    0.95."""
    capacity = num_states - 1
    base = 1.0 + jnp.arange(num_events, dtype=jnp.float32)[::-1]

    def weights(stock):
        return base + stock / capacity * jnp.arange(num_events, dtype=jnp.float32)

    def step(state, action, event):
        available = jnp.minimum(state[0] + action[0], capacity)
        sold = jnp.minimum(event[0], available)
        cost = 1.0 * action[0] + available / capacity
        reward = (3.0 * sold - cost) / (3.0 * (num_events - 1))
        return (available - sold).astype(jnp.int32), reward.astype(jnp.float32)

    def event_prob(state, action, event):
        w = weights(state[0])
        return w[event[0]] / jnp.sum(w)

    return jaxmdp.MDP.from_function(
        jnp.arange(num_states)[:, None],
        jnp.arange(num_actions)[:, None],
        jnp.arange(num_events)[:, None],
        step,
        event_prob,
        0.95,
    )


def bench_policies(grid_sizes, inventory_states: int, rounds: int) -> list[dict]:
    """Policy evaluation, MPI and PI with the chain through ``restrict`` against the mixing
    chain, in alternating rounds: open grids (each neighbour implementation) and a
    structured inventory."""
    rows = []
    default = jaxmdp.GridTransition._neighbours
    try:
        for size in grid_sizes:
            env = envs.make(f"GridWorld-Open-{size}")
            mdp = env.to_mdp(env.default_params)
            policy = jax.jit(lambda m: jaxmdp.value_iteration(m, tol=1e-3).policy)(mdp)
            for round_index in range(rounds):
                for neighbours in NEIGHBOURS:
                    jaxmdp.GridTransition._neighbours = getattr(jaxmdp.GridTransition, neighbours)
                    fields = {"problem": f"GridWorld-Open-{size}", "neighbours": neighbours}
                    for chain in (MIXING_CHAIN, RESTRICTED_CHAIN):
                        rows += _time_policy_solvers(mdp, policy, chain, round_index, fields)
            del mdp
    finally:
        jaxmdp.GridTransition._neighbours = default
        jax.clear_caches()
    mdp = inventory_mdp(inventory_states)
    policy = jax.jit(lambda m: jaxmdp.value_iteration(m, tol=1e-3).policy)(mdp)
    fields = {"problem": "inventory (from_function, A = 8, E = 16)", "neighbours": "-"}
    for round_index in range(rounds):
        for chain in (MIXING_CHAIN, RESTRICTED_CHAIN):
            rows += _time_policy_solvers(mdp, policy, chain, round_index, fields)
    # The anchor: the mixing chain (on grids with this platform's neighbours), the solvers
    # before restrict.
    platform = NEIGHBOURS[0] if jax.devices()[0].platform == "cpu" else NEIGHBOURS[1]
    anchors = {}
    for row in rows:
        if row["chain"] == MIXING_CHAIN and row["neighbours"] in (platform, "-"):
            anchors[row["problem"], row["solver"], row["round"]] = row
    for row in rows:  # x against the anchor of the same problem, solver and round
        anchor = anchors[row["problem"], row["solver"], row["round"]]
        row["x_anchor"] = row["seconds"] / anchor["seconds"]
        first = anchors[row["problem"], row["solver"], 0]["values"]
        row["max_abs_diff_vs_anchor"] = (
            None if row["values"] is None else float(np.max(np.abs(row["values"] - first)))
        )
    for row in rows:
        del row["values"]
    return rows


# -- mdpax's De Moor perishable inventory ------------------------------------------------------
def _mdpax_solver(problem, discount, tol):
    from mdpax.solvers.value_iteration import ValueIteration

    return ValueIteration(
        problem,
        gamma=discount,
        epsilon=tol,
        convergence_test="max_diff",
        jax_double_precision=True,
        verbose=0,
    )


def bench_mdpax(lives, discount: float, tol: float, sweeps: int) -> list[dict]:
    from mdpax.problems.perishable_inventory.de_moor_single_product import (
        DeMoorSingleProductPerishable,
    )

    rows = []
    for life in lives:
        problem = DeMoorSingleProductPerishable(max_useful_life=life)
        solver = _mdpax_solver(problem, discount, tol)
        shape = {
            "states": problem.n_states,
            "actions": problem.n_actions,
            "events": problem.n_random_events,
        }

        def mdpax_sweep(solver=solver):
            values, _ = solver._iteration_step()
            return values.block_until_ready()

        start = time.perf_counter()
        mdpax_sweep()  # compiles
        compile_s = time.perf_counter() - start
        start = time.perf_counter()
        for _ in range(sweeps):
            mdpax_sweep()
        mdpax_per_sweep = (time.perf_counter() - start) / sweeps
        start = time.perf_counter()
        theirs = solver.solve(max_iterations=100_000)
        mdpax_solve = time.perf_counter() - start
        reference = np.asarray(theirs.values)
        rows.append(
            {
                "bench": "mdpax_inventory",
                "max_useful_life": life,
                **shape,
                "solver": "mdpax ValueIteration",
                "compile_s": compile_s,
                "seconds_per_sweep": mdpax_per_sweep,
                "solve_s": mdpax_solve,
                "iterations": int(theirs.info.iteration),
                "max_abs_diff_vs_mdpax": 0.0,
            }
        )
        print(rows[-1], flush=True)
        structured = jaxmdp.from_mdpax(problem, discount)
        layouts = [("jaxmdp structured", structured)]
        sparse_bytes = 12 * problem.n_states * problem.n_actions * problem.n_random_events
        if sparse_bytes <= 8 * 2**30:
            next_state, prob = jax.jit(lambda t: t.to_sparse())(structured.transition)
            sparse = jaxmdp.MDP.from_sparse(next_state, prob, structured.reward, discount)
            layouts.append(("jaxmdp sparse", sparse))
        for label, mdp in layouts:

            def run_sweeps(mdp, count):
                return jaxmdp.value_iteration(mdp, num_iterations=count).values

            def run_solve(mdp):
                solution = jaxmdp.value_iteration(mdp, tol=tol)
                return solution.values, solution.iterations

            # Per sweep: the difference of 2k and k sweeps (the greedy extraction and the
            # call overhead cancel), fastest of 3.
            short = time_compiled(functools.partial(run_sweeps, count=sweeps), mdp, repeats=3)
            long = time_compiled(functools.partial(run_sweeps, count=2 * sweeps), mdp, repeats=3)
            per_sweep = {
                "compile_s": short["compile_s"],
                "seconds": max(long["min_s"] - short["min_s"], 0.0),
            }
            solve = time_compiled(run_solve, mdp, repeats=1, warmup=1)
            values, iterations = jax.jit(run_solve)(mdp)
            rows.append(
                {
                    "bench": "mdpax_inventory",
                    "max_useful_life": life,
                    **shape,
                    "solver": f"{label}, value_iteration",
                    "compile_s": per_sweep["compile_s"],
                    "seconds_per_sweep": per_sweep["seconds"] / sweeps,
                    "solve_s": solve["seconds"],
                    "iterations": int(iterations),
                    "max_abs_diff_vs_mdpax": float(np.max(np.abs(np.asarray(values) - reference))),
                }
            )
            print(rows[-1], flush=True)
        del layouts, structured
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CPU sizes")
    parser.add_argument("--out", help="also write the JSON to this directory")
    parser.add_argument("--grid-only", action="store_true", help="skip the mdpax rows")
    parser.add_argument(
        "--neighbours", action="store_true", help="grid rows with each neighbour implementation"
    )
    parser.add_argument(
        "--policies",
        action="store_true",
        help="policy evaluation, MPI and PI on grids and a structured inventory: restrict's "
        "chain against the mixing one",
    )
    parser.add_argument(
        "--grid-sizes", type=int, nargs="*", help="grid side lengths (none: no grid rows)"
    )
    parser.add_argument("--sweeps", type=int, help="sweeps per grid row")
    parser.add_argument("--rounds", type=int, default=2, help="--policies: alternating rounds")
    args = parser.parse_args()
    if args.out:
        os.environ["OUT"] = args.out
    grid_sizes = args.grid_sizes
    if grid_sizes is None:
        grid_sizes = (300, 1000) if args.quick else (1000, 3000)
    sweeps = args.sweeps or (20 if args.quick else 200)
    if args.policies:
        rows = bench_policies(grid_sizes, 20_000 if args.quick else 1_000_000, args.rounds)
        table = markdown_table(
            ["problem", "states", "solver", "round", "neighbours", "chain", "s", "x anchor"]
            + ["max |dV|", "converged"],
            [
                [r["problem"], r["states"], r["solver"], r["round"], r["neighbours"], r["chain"]]
                + [r["seconds"], r["x_anchor"], r["max_abs_diff_vs_anchor"], r["converged"]]
                for r in rows
            ],
        )
        suffix = "-quick" if args.quick else ""
        print(table)
        print(write_result(f"layouts_policies{suffix}", rows, table))
        return
    if args.neighbours:
        rows = bench_neighbours(grid_sizes, sweeps)
        table = markdown_table(
            ["neighbours", "round", "operator", "states", "s / sweep", "x old"],
            [
                [r["neighbours"], r["round"], r["operator"], r["states"]]
                + [r["seconds_per_sweep"], r["x_old"]]
                for r in rows
            ],
        )
        suffix = "-quick" if args.quick else ""
        print(write_result(f"layouts_neighbours{suffix}", rows, table))
        return
    grid_rows = bench_grid(grid_sizes, sweeps)
    lives, discount = ((2, 3), 0.9) if args.quick else ((2, 3, 4, 5), 0.9)
    tol = 1e-7
    suite = "layouts-quick" if args.quick else "layouts"
    write_tables(suite, grid_rows, [], discount, tol)  # kept if the mdpax rows run out of time
    if args.grid_only:
        return
    try:
        import mdpax  # noqa: F401
    except ImportError as error:
        print(f"mdpax not available ({error}); skipping its rows", file=sys.stderr)
        return
    jax.config.update("jax_enable_x64", True)  # mdpax's own setting; after the grid rows
    mdpax_rows = []
    for life in lives:
        mdpax_rows += bench_mdpax([life], discount, tol, sweeps=10 if args.quick else 50)
        write_tables(suite, grid_rows, mdpax_rows, discount, tol)


def write_tables(suite: str, grid_rows, mdpax_rows, discount: float, tol: float) -> None:
    grid_table = markdown_table(
        ["operator", "states", "s / sweep", "x old", "compile s", "max |V - V_old|"],
        [
            [
                r["operator"],
                r["states"],
                r["seconds_per_sweep"],
                r["x_old"],
                r["compile_s"],
                r["max_abs_diff_vs_old"],
            ]
            for r in grid_rows
        ],
    )
    mdpax_table = markdown_table(
        [
            "solver",
            "max_useful_life",
            "S x A x E",
            "s / sweep",
            "solve s",
            "iterations",
            "max |V - V_mdpax|",
        ],
        [
            [
                r["solver"],
                r["max_useful_life"],
                f"{r['states']} x {r['actions']} x {r['events']}",
                r["seconds_per_sweep"],
                r["solve_s"],
                r["iterations"],
                r["max_abs_diff_vs_mdpax"],
            ]
            for r in mdpax_rows
        ],
    )
    markdown = (
        f"Grid value iteration on open grids (float32), {grid_rows[0]['sweeps']} sweeps + greedy "
        f"extraction per call, {device_name()}:\n\n{grid_table}\n\n"
        f"mdpax De Moor perishable inventory (float64, discount {discount}, tol {tol:g}; "
        f"mdpax stops on max_diff):\n\n{mdpax_table}\n"
    )
    path = write_result(suite, grid_rows + mdpax_rows, markdown, {"discount": discount})
    print(markdown)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
