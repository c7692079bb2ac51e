"""POMDP benchmark (issue 35): PBVI on the standard problems, its certified gap at b_0, the
simulated value of its policy with a 95 % interval, compile and steady times apart, beside
the published values (the belief set grown by the solver's default, HSVI's gap-driven
trials; --expansion mdp: FSVI's trials; spread: PBVI's expansion); and the point-based
backup's throughput (beliefs x alpha vectors x A x O per second) against the contraction's
flop and memory limits measured in the same run and against a numpy implementation of the
same backup.

Problems: Tiger, Hallway, Hallway2 and Tag (SARSOP's example files, tests/data/pomdp/;
TagAvoid.pomdp is Tag, read in the sparse layout: at most 5 successors a pair) and
RockSample(4, 4), (5, 5), (7, 8) (jaxmdp.pomdp.rock_sample, the published rock layouts; its
sources are beside jaxmdp.pomdp.ROCK_SAMPLE_LAYOUTS; (4, 4) with its generator's sensor,
efficiency exp(-d), see PROBLEMS). Tiger's exact value
(jaxmdp.pomdp_solvers.exact_value_iteration, the numpy oracle) is in its row.

Published values (SARSOP, Kurniawati, Hsu & Lee 2008; HSVI2, Smith & Simmons 2005; Perseus,
Spaan & Vlassis 2005) are printed beside ours only where a source was found and read; the
searches are listed in SEARCHED and every row without one says "not found".

Throughput: one sweep of point-based backups (jaxmdp.pomdp_solvers.point_backup vmapped
over N beliefs) of a random dense POMDP; a unit is one (belief, alpha vector, action,
observation) score, 2 S flops of the contraction joints [N, A, O, S'] x alpha [K, S'].
Its limits: the float32 matmul rate at HIGHEST precision (the backup's precision) of a
large square matmul, and the streaming bandwidth of a large elementwise op, both measured
here; the roofline is min(rate / flops per unit, bandwidth / bytes per unit), where the
bytes are the contraction's operands and result read or written once.

Usage: python bench/bench_pomdp.py [--quick] [--problems Tiger Hallway ...] [--no-throughput]
[--no-exact] [--expansion gap|mdp|spread ...] [--upper-every N ...] [--descents N ...]
(--quick: fewer sweeps and episodes, without RockSample(7, 8) and the exact value, a small
throughput size; --no-exact: without Tiger's exact value, which numpy computes on the host
CPU in about a minute;
--expansion, --upper-every, --descents: a row per problem, expansion, period of pbvi's
set-wide upper sweeps and number of trials per expansion, default gap, 1 and 1).
On a GPU, Tag and RockSample(7, 8) run at GPU_SIZES (more beliefs and sweeps). The CPU rows in
bench/RESULTS.md: --problems Tiger Hallway Hallway2 "RockSample(4,4)" "RockSample(5,5)" Tag;
the GPU rows: --problems Tag "RockSample(7,8)" --no-exact --expansion gap mdp --upper-every 0
(the next GPU run: --descents 1 4 too, see RESULTS.md).
Writes bench/results/pomdp-<device>.json (pomdp-quick-... with --quick) after every row, so
a run cut short keeps the rows it finished (``complete`` false).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import markdown_table, time_compiled, write_result  # noqa: E402

from jaxmdp import MDP, pomdp_file, pomdp_solvers  # noqa: E402
from jaxmdp.pomdp import POMDP, rock_sample  # noqa: E402
from jaxmdp.pomdp_solvers import (  # noqa: E402
    AlphaVectorPolicy,
    evaluate_policy,
    exact_value_iteration,
    pbvi,
    point_backup,
)

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "pomdp"
NUMPY_BELIEFS = 256  # beliefs the numpy backup of the throughput row times

# Problems solved in float64: Tiger's rewards of 100 over 1 - gamma = 0.05 make float32's
# rounding alone about 1e-3 of its certified gap, the size of its target.
FLOAT64 = {"Tiger"}
# name: (builder, (max_beliefs, sweeps, episodes), the same in --quick (None: left out))
PROBLEMS = {
    "Tiger": (
        lambda: pomdp_file.load(DATA / "Tiger.pomdp").pomdp,
        (64, 300, 10**5),
        (32, 50, 2000),
    ),
    "Hallway": (
        lambda: pomdp_file.load(DATA / "Hallway.pomdp").pomdp,
        (256, 100, 10**4),
        (32, 10, 200),
    ),
    "Hallway2": (
        lambda: pomdp_file.load(DATA / "Hallway2.pomdp").pomdp,
        (256, 100, 10**4),
        (32, 10, 200),
    ),
    "Tag": (
        lambda: pomdp_file.load(DATA / "TagAvoid.pomdp", layout="sparse").pomdp,
        (256, 60, 10**4),
        (16, 5, 100),
    ),
    # The sensor of Smith's own generator of this instance, in zmdp, the HSVI authors' code
    # (github.com/trey0/zmdp src/pomdpModels/gen_RockSample_4_4 at 112d06d: efficiency
    # exp(-d), a half efficiency distance of ln 2); the larger instances keep 20, as in
    # SARSOP's RockSample_7_8 file and DESPOT.
    "RockSample(4,4)": (
        lambda: rock_sample(4, 4, half_efficiency_distance=math.log(2)),
        (256, 100, 10**4),
        (32, 10, 200),
    ),
    "RockSample(5,5)": (lambda: rock_sample(5, 5), (256, 60, 10**4), (16, 5, 100)),
    "RockSample(7,8)": (lambda: rock_sample(7, 8), (128, 40, 2000), None),
}

# The larger problems' (max_beliefs, sweeps, episodes) on a GPU, where sweeps are cheap
# enough for more beliefs and sweeps than the CPU's (each row records its sizes).
GPU_SIZES = {"Tag": (2048, 200, 10**4), "RockSample(7,8)": (768, 100, 2000)}

# problem: [(solver, reward, seconds, hardware, source)], a value only with the source it
# was read in (paper, table, and where it was read). None found: see SEARCHED.
PUBLISHED: dict[str, list[tuple[str, float, float | None, str, str]]] = {
    name: [] for name in PROBLEMS
}
PUBLISHED["Tiger"] = [
    (
        "SARSOP",
        19.3711,
        0.02,
        "hardware not given",
        "SARSOP's own run log, github.com/AdaCompNUS/sarsop examples/POMDPX/Tiger.log at "
        "d914110 (pomdpsol on Tiger.pomdpx, discount 0.95: bounds 19.3711 and 19.3721 at "
        "0.02 s, precision 0.000985)",
    )
]
# Not checked against the papers; the note says its timings come from different machines
# and gives no hardware or intervals.
LITERATURE_NOTE = (
    "a literature note quoting Pineau et al. 2003 and Spaan & Vlassis 2005 (secondary; "
    "the search tool's code index, file id 76829245186, repository not named)"
)
PUBLISHED["Hallway"] = [
    ("Perseus", 0.51, 35, "machines differ, not given", LITERATURE_NOTE),
    ("PBVI", 0.53, 288, "machines differ, not given", LITERATURE_NOTE),
    ("HSVI", 0.52, 10836, "machines differ, not given", LITERATURE_NOTE),
]
PUBLISHED["Hallway2"] = [
    ("Perseus", 0.35, 10, "machines differ, not given", LITERATURE_NOTE),
    ("PBVI", 0.34, 360, "machines differ, not given", LITERATURE_NOTE),
    ("HSVI", 0.35, 10010, "machines differ, not given", LITERATURE_NOTE),
]
PUBLISHED["Tag"] = [
    ("Perseus", -6.17, 1670, "hardware not given", LITERATURE_NOTE),
    ("PBVI", -9.18, None, "the note: its time garbled in the paper's table", LITERATURE_NOTE),
    ("QMDP", -16.77, None, "hardware not given", LITERATURE_NOTE),
]
PUBLISHED["RockSample(7,8)"] = [
    (
        "SARSOP",
        21.39,
        1000,
        "offline; hardware not given",
        "Silver & Veness, 'Monte-Carlo Planning in Large POMDPs', NIPS 2010, Table 1 "
        "(21.39 +- 0.01; the online planners there: HSVI-BFS 21.46, AEMS2 21.37, POMCP "
        "20.71), as quoted by github.com/ImChong/Robotics_Notebooks, wiki/entities/"
        "paper-rcl-ref-f81b18b1d9818e0e2585-monte-carlo-planning-in-large-pomdps.md at "
        "47c88c4: a secondary note, not checked against the paper",
    )
]

# What was searched for the published tables, with the search tool of the session that
# wrote this (issue 35). Pages are stored from their beginning, so a paper's result tables,
# deep in the text, were out of reach; no README or repository file quoting them was found.
SEARCHED = (
    "pages: SARSOP (RSS 2008) results tables; HSVI2 (UAI 2005) RockSample / Tag results; "
    "Perseus (JAIR 2005) Tiger / Hallway / Hallway2 / Tag results; DESPOT (JAIR 2017, "
    "arXiv 1609.03250) comparison table; Bonet & Geffner IJCAI-09 (RTDP-Bel vs point-based) "
    "tables; Shani, Pineau & Kaplow survey; slides quoting SARSOP's table. code: the "
    "AdaCompNUS/sarsop README (no values), JuliaPOMDP/NativeSARSOP.jl README (no values), "
    "trey0/zmdp (no results file), repositories naming RockSample(7,8) / RockSample_7_8 / "
    "Hallway2 / SARSOP in tables. issues: SARSOP, RockSample, Tag result threads (h2r/pomdp-py "
    "issue 83: POMCP on RockSample(11,11), not these solvers). docs: SARSOP.jl, sarsop (R), "
    "MOMDPs.jl pages (no values). /work/shared/REFERENCE.md: no POMDP entries. 2026-12-25: "
    "code and exact-string searches for the tables' strings (RockSample_7_8, 21.27, -6.09, "
    "Hallway2 with 0.35, TagAvoid, LaTeX table rows) and for repositories quoting them "
    "(SARSOP.jl, NativeSARSOP.jl, PointBasedValueIteration.jl, AI-Toolbox, pomdp-py, APPL, "
    "zmdp, despot): no paper text, only secondary notes; one names its source and gives "
    "RockSample(7,8)'s row. Later that day: exact strings of the tables' numbers and names "
    "(19.24, 10836, 59772, RockSample[5,5], Tiger-grid, 'HSVI2 &', 'Tag & 870', citation "
    "keys), LaTeX sources, JuliaPOMDP's TagPOMDPProblem.jl and AdaOPS.jl, POMCGraphSearch.jl, "
    "SARSOP's FAQ and example logs: Tiger's SARSOP log, and one literature note quoting the "
    "PBVI and Perseus tables (Hallway, Hallway2, Tag); nothing for RockSample(4,4), (5,5), "
    "HSVI2's or SARSOP's own tables."
)


def published_text(name: str) -> str:
    """The published values for ``name`` as one cell, or "not found"."""
    entries = PUBLISHED.get(name, [])
    if not entries:
        return "not found"
    return "; ".join(
        f"{solver} {reward:.2f} ({'time not given' if seconds is None else f'{seconds:g} s'}, "
        f"{hardware})"
        for solver, reward, seconds, hardware, _ in entries
    )


def numpy_backups(prob, reward, observation, terminal, discount, alpha, beliefs):
    """The point-based backup of ``alpha [K, S]`` at ``beliefs [N, S]`` in numpy, the same
    rule as jaxmdp.pomdp_solvers.point_backup (terminal states' mass dropped, their value 0),
    each contraction a BLAS matmul; arrays in their own dtype.

    Args:
      prob: [A, S, S'] dense transitions, each action's matrix contiguous (BLAS).
      reward: [S, A].
      observation: [A, S', O].
      terminal: [S] bool.
      alpha: [K, S] the alpha set (every slot in use).
      beliefs: [N, S].

    Returns:
      [N, S] the best new vector at each belief.
    """
    num_actions = prob.shape[0]
    live = np.where(terminal[None], 0.0, beliefs).astype(beliefs.dtype)
    best_values = np.full(len(beliefs), -np.inf)
    best_alpha = np.zeros_like(beliefs)
    for a in range(num_actions):
        predicted = live @ prob[a]  # [N, S']
        joint = predicted[:, None, :] * observation[a].T[None]  # [N, O, S']
        scores = (joint.reshape(-1, joint.shape[-1]) @ alpha.T).reshape(*joint.shape[:2], -1)
        chosen = alpha[np.argmax(scores, axis=-1)]  # [N, O, S']
        combined = np.einsum("to,not->nt", observation[a], chosen, optimize=True)
        alphas = reward[:, a][None] + discount * combined @ prob[a].T
        alphas = np.where(terminal[None], 0.0, alphas)
        values = np.sum(alphas * beliefs, axis=1)
        better = values > best_values
        best_values = np.where(better, values, best_values)
        best_alpha = np.where(better[:, None], alphas, best_alpha)
    return best_alpha


def numpy_arrays(pomdp: POMDP, dtype) -> tuple:
    """(prob [A, S, S'], reward, observation, terminal, discount) as numpy, in ``dtype``."""
    dense = np.asarray(pomdp.mdp.transition.to_dense(), dtype)  # [S, A, S']
    return (
        np.ascontiguousarray(np.moveaxis(dense, 1, 0)),
        np.asarray(pomdp.mdp.reward, dtype),
        np.asarray(pomdp.observation, dtype),
        np.asarray(pomdp.mdp.terminal),
        float(pomdp.mdp.discount),
    )


def solve_and_time(fn, *args, repeats: int, warmup: int):
    """(fn(*args), {"compile_s", "seconds"}): compiled once ahead of time, then ``warmup``
    untimed calls and ``repeats`` timed ones (the median); the result is the first call's."""
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    times, result = [], None
    for index in range(warmup + repeats):
        start = time.perf_counter()
        output = jax.block_until_ready(compiled(*args))
        if index >= warmup:
            times.append(time.perf_counter() - start)
        result = output if result is None else result
    times.sort()
    return result, {"compile_s": compile_s, "seconds": times[len(times) // 2]}


def row(
    name: str,
    quick: bool,
    with_exact: bool,
    expansion: str = "gap",
    upper_every: int = 1,
    descents: int = pomdp_solvers.DESCENTS,
) -> dict:
    build, full, quick_sizes = PROBLEMS[name]
    pomdp = build()
    if not quick and jax.devices()[0].platform == "gpu":
        full = GPU_SIZES.get(name, full)
    max_beliefs, sweeps, episodes = quick_sizes if quick else full
    small = pomdp.num_states <= 128
    repeats, warmup = (3, 1) if small or quick else (1, 0)
    corner_every = 1 if small else 0

    def solve(p):
        return pbvi(
            p,
            tol=1e-3,
            max_beliefs=max_beliefs,
            max_iterations=sweeps,
            expansion=expansion,
            corner_every=corner_every,
            upper_every=upper_every,
            descents=descents,
        )

    solution, timing = solve_and_time(solve, pomdp, repeats=repeats, warmup=warmup)
    key = jax.random.PRNGKey(0)
    start = time.perf_counter()
    evaluation = evaluate_policy(pomdp, solution.policy, key, num_episodes=episodes)
    jax.block_until_ready(evaluation)
    simulate_s = time.perf_counter() - start
    exact = exact_s = None
    if name == "Tiger" and with_exact:
        start = time.perf_counter()
        exact = float(exact_value_iteration(pomdp, tol=1e-4).initial)
        exact_s = time.perf_counter() - start
    # One sweep's backups at the final belief set, in JAX and in numpy (float32 both).
    beliefs = solution.beliefs[solution.belief_mask]
    policy = solution.vectors
    alpha = policy.alpha[policy.mask]
    used = AlphaVectorPolicy(alpha, policy.action[policy.mask], jnp.ones(alpha.shape[0], bool))

    def sweep(p, vectors, b):
        return jax.vmap(lambda one: point_backup(p, vectors, one)[0])(b)

    # The vectors are an argument: closed over, XLA would fold them into the program.
    sweep_timing = time_compiled(sweep, pomdp, used, beliefs, repeats=repeats, warmup=warmup)
    count = int(beliefs.shape[0])
    units = count * int(alpha.shape[0]) * pomdp.num_actions * pomdp.num_observations
    numpy_s = None
    if pomdp.num_states <= 2000:
        arrays = numpy_arrays(pomdp, np.float32)
        operands = (np.asarray(alpha, np.float32), np.asarray(beliefs, np.float32))
        numpy_backups(*arrays, *operands)  # warm-up (BLAS threads, first-touch pages)
        start = time.perf_counter()
        numpy_backups(*arrays, *operands)
        numpy_s = time.perf_counter() - start
    return {
        "problem": name,
        "states": pomdp.num_states,
        "layout": type(pomdp.mdp.transition).__name__,
        "dtype": jnp.dtype(solution.lower.dtype).name,
        "actions": pomdp.num_actions,
        "observations": pomdp.num_observations,
        "max_beliefs": max_beliefs,
        "expansion": expansion,
        "upper_every": upper_every,
        "descents": descents,
        "beliefs": count,
        "vectors": int(jnp.sum(solution.mask)),
        "controller_nodes": int(jnp.sum(solution.policy.mask)),
        "sweeps": int(solution.iterations),
        "backups": int(solution.backups),
        "lower": float(solution.lower),
        "vectors_at_start": float(solution.vectors.values(pomdp.initial_belief)),
        "upper": float(solution.upper),
        "gap": float(solution.gap),
        "relative_gap": float(solution.gap) / max(abs(float(solution.upper)), 1e-12),
        "converged": bool(solution.converged),
        "exact": exact,
        "exact_s": exact_s,
        "simulated_mean": float(evaluation.mean),
        "simulated_low": float(evaluation.low),
        "simulated_high": float(evaluation.high),
        "episodes": episodes,
        "simulate_s": simulate_s,  # compile and run
        "compile_s": timing["compile_s"],
        "solve_s": timing["seconds"],
        "solve_repeats": repeats,
        "backups_per_s": int(solution.backups) / timing["seconds"],
        "sweep_backups_per_s": count / sweep_timing["seconds"],
        "sweep_units_per_s": units / sweep_timing["seconds"],
        "numpy_backups_per_s": None if numpy_s is None else count / numpy_s,
        "numpy_units_per_s": None if numpy_s is None else units / numpy_s,
        "published": published_text(name),
    }


def random_pomdp(key, num_states: int, num_actions: int, num_observations: int) -> POMDP:
    """A dense random POMDP (Dirichlet(1) rows, uniform rewards in [0, 1), discount 0.95)."""
    keys = jax.random.split(key, 3)
    prob = jax.random.dirichlet(keys[0], jnp.ones(num_states), (num_states, num_actions))
    observation = jax.random.dirichlet(
        keys[1], jnp.ones(num_observations), (num_actions, num_states)
    )
    reward = jax.random.uniform(keys[2], (num_states, num_actions))
    return POMDP.create(MDP.from_dense(prob, reward, 0.95), observation)


def matmul_rate(size: int) -> float:
    """Measured float32 flop rate of a [size, size] x [size, size] matmul at HIGHEST."""
    a = jax.random.normal(jax.random.PRNGKey(1), (size, size), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(2), (size, size), jnp.float32)
    timing = time_compiled(
        lambda x, y: jnp.matmul(x, y, precision=jax.lax.Precision.HIGHEST), a, b, repeats=5
    )
    return 2.0 * size**3 / timing["min_s"]


def stream_bandwidth(count: int) -> float:
    """Measured bytes per second of y = 2 x + 1 over ``count`` float32 (read and write)."""
    x = jnp.arange(count, dtype=jnp.float32)
    timing = time_compiled(lambda v: 2.0 * v + 1.0, x, repeats=5)
    return 8.0 * count / timing["min_s"]


def throughput_row(quick: bool) -> dict:
    """One sweep of backups of a random dense POMDP: JAX, numpy, and the roofline."""
    if quick:
        states, actions, observations, vectors, beliefs = 64, 4, 8, 64, 256
    else:
        states, actions, observations, vectors, beliefs = 256, 8, 16, 256, 2048
    # The anchors' sizes: large enough to reach the device's rate, small enough for a CPU.
    on_cpu = jax.devices()[0].platform == "cpu"
    anchor_size = 1024 if quick else (2048 if on_cpu else 8192)
    stream_count = 2**24 if quick else (2**26 if on_cpu else 2**28)
    key = jax.random.PRNGKey(3)
    pomdp = random_pomdp(key, states, actions, observations)
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    alpha = jax.random.uniform(keys[0], (vectors, states)) * 20.0
    used = AlphaVectorPolicy(
        alpha,
        jax.random.randint(keys[1], (vectors,), 0, actions),
        jnp.ones((vectors,), bool),
    )
    points = jax.random.dirichlet(keys[2], jnp.ones(states), (beliefs,))

    def sweep(p, b):
        return jax.vmap(lambda one: point_backup(p, used, one)[0])(b)

    timing = time_compiled(sweep, pomdp, points, repeats=5)
    # numpy backs up the first NUMPY_BELIEFS beliefs (a rate: its cost is linear in N).
    arrays = numpy_arrays(pomdp, np.float32)
    numpy_count = min(beliefs, NUMPY_BELIEFS)
    operands = (np.asarray(alpha, np.float32), np.asarray(points[:numpy_count], np.float32))
    numpy_backups(*arrays, operands[0], operands[1][:8])  # warm-up
    start = time.perf_counter()
    numpy_alpha = numpy_backups(*arrays, *operands)
    numpy_s = time.perf_counter() - start
    jax_alpha = np.asarray(jax.jit(sweep)(pomdp, points))[:numpy_count]
    difference = float(np.max(np.abs(jax_alpha - numpy_alpha)))  # the same backup
    units = beliefs * vectors * actions * observations
    numpy_units = numpy_count * vectors * actions * observations
    rate = matmul_rate(anchor_size)
    bandwidth = stream_bandwidth(stream_count)
    rows = beliefs * actions * observations  # the contraction's rows: [N A O, S'] x [S', K]
    flops = 2.0 * rows * states * vectors
    moved = 4.0 * (rows * states + states * vectors + rows * vectors)
    flop_limit = units * rate / flops
    memory_limit = units * bandwidth / moved
    return {
        "problem": f"random S={states} A={actions} O={observations} K={vectors} N={beliefs}",
        "states": states,
        "actions": actions,
        "observations": observations,
        "vectors": vectors,
        "beliefs": beliefs,
        "compile_s": timing["compile_s"],
        "sweep_s": timing["min_s"],
        "units_per_s": units / timing["min_s"],
        "numpy_beliefs": numpy_count,
        "numpy_max_abs_difference": difference,
        "numpy_s": numpy_s,
        "numpy_units_per_s": numpy_units / numpy_s,
        "matmul_flops_per_s": rate,
        "stream_bytes_per_s": bandwidth,
        "flop_limit_units_per_s": flop_limit,
        "memory_limit_units_per_s": memory_limit,
        "roofline_units_per_s": min(flop_limit, memory_limit),
        "fraction_of_roofline": units / timing["min_s"] / min(flop_limit, memory_limit),
    }


def problems_table(rows: list[dict]) -> str:
    header = [
        "problem",
        "S",
        "lower (certified)",
        "simulated (95 %)",
        "vectors at b_0",
        "upper",
        "gap",
        "exact",
        "compile s",
        "solve s",
        "sweeps",
        "beliefs",
        "expansion",
        "trials",
        "upper every",
        "published",
    ]
    return markdown_table(
        header,
        [
            [
                r["problem"],
                r["states"],
                f"{r['lower']:.4f}",
                f"{r['simulated_mean']:.3f} [{r['simulated_low']:.3f}, {r['simulated_high']:.3f}]",
                f"{r['vectors_at_start']:.4f}",
                f"{r['upper']:.4f}",
                f"{r['gap']:.4f} ({100 * r['relative_gap']:.1f} %)",
                "-" if r["exact"] is None else f"{r['exact']:.5f}",
                f"{r['compile_s']:.1f}",
                f"{r['solve_s']:.2f}",
                r["sweeps"],
                r["beliefs"],
                r.get("expansion", "gap"),
                r.get("descents", 1),
                r.get("upper_every", 1),
                r["published"],
            ]
            for r in rows
        ],
    )


def backups_table(rows: list[dict]) -> str:
    header = ["problem", "K", "backups/s (JAX)", "backups/s (numpy)", "units/s (JAX)"]
    return markdown_table(
        header,
        [
            [
                r["problem"],
                r["vectors"],
                f"{r['sweep_backups_per_s']:.3g}",
                "-" if r["numpy_backups_per_s"] is None else f"{r['numpy_backups_per_s']:.3g}",
                f"{r['sweep_units_per_s']:.3g}",
            ]
            for r in rows
        ],
    )


def throughput_table(entry: dict) -> str:
    header = [
        "backup sweep",
        "units/s (JAX)",
        "units/s (numpy)",
        "flop limit",
        "memory limit",
        "JAX / roofline",
        "compile s",
    ]
    return markdown_table(
        header,
        [
            [
                entry["problem"],
                f"{entry['units_per_s']:.3g}",
                f"{entry['numpy_units_per_s']:.3g}",
                f"{entry['flop_limit_units_per_s']:.3g} ({entry['matmul_flops_per_s']:.3g} flop/s)",
                f"{entry['memory_limit_units_per_s']:.3g} ({entry['stream_bytes_per_s']:.3g} B/s)",
                f"{100 * entry['fraction_of_roofline']:.1f} %",
                f"{entry['compile_s']:.1f}",
            ]
        ],
    )


def markdown(rows: list[dict], throughput: dict | None, complete: bool) -> str:
    grown = (
        "the belief set grown as the row's `expansion` says: `gap`, HSVI's gap-driven trials; "
        "`mdp`, FSVI's trials (a hidden state followed under the MDP's actions); `spread`, "
        "PBVI's expansion"
    )
    parts = [
        f"PBVI (`jaxmdp.pomdp_solvers.pbvi`, tol 1e-3 on the gap at b_0, {grown}): `lower` is "
        "the exact value of the returned finite-state controller (certified), `simulated` its "
        "Monte Carlo value with the 95 % interval, `upper` the sawtooth bound on V*(b_0); "
        "`compile s` apart from `solve s` (steady state); float32, but "
        f"{', '.join(sorted(FLOAT64))} in float64 (its rewards over 1 - gamma make float32's "
        "rounding alone about 1e-3 of its gap). `exact`: the numpy oracle "
        "(incremental pruning). `vectors at b_0`: max_k b_0 . alpha_k of the last sweep's "
        "vectors, which certify no policy (each values a plan that continues with vectors a "
        "later sweep replaced); where it is far above `lower`, the controller built from them "
        "did not realise their plans. `trials`: the trials per expansion (`descents`).",
        "",
        problems_table(rows),
        "",
        "Published values (SARSOP, HSVI2, Perseus): "
        + (
            "; ".join(
                f"{name}: {solver} {reward:.2f} from {source}"
                for name in PROBLEMS
                for solver, reward, _, _, source in PUBLISHED[name]
            )
            or "none found with a source read"
        )
        + f". The other problems: none found; searched: {SEARCHED}",
        "",
        "One sweep of point-based backups at each problem's final belief set, float32 (a "
        "unit: one belief x alpha vector x action x observation score):",
        "",
        backups_table(rows),
    ]
    if throughput is not None:
        parts += [
            "",
            "Throughput of the backup contraction on a random dense POMDP, against the limits "
            "measured in this run (the HIGHEST-precision float32 matmul rate, the streaming "
            "bandwidth) and numpy (float32, BLAS matmuls) on this machine's CPU:",
            "",
            throughput_table(throughput),
        ]
    if not complete:
        parts += ["", "(run cut short: the rows above are those it finished)"]
    return "\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--problems", nargs="*", default=list(PROBLEMS), choices=list(PROBLEMS))
    parser.add_argument("--no-throughput", action="store_true")
    parser.add_argument(
        "--no-exact", action="store_true", help="leave out Tiger's exact value (numpy, CPU)"
    )
    parser.add_argument(
        "--expansion",
        nargs="*",
        default=["gap"],
        choices=list(pomdp_solvers.EXPANSIONS),
        help="how PBVI grows its belief set, a row each (default gap: HSVI's trials; mdp: "
        "FSVI's; spread: PBVI's)",
    )
    parser.add_argument(
        "--upper-every",
        type=int,
        nargs="*",
        default=[1],
        help="the set-wide upper sweeps' periods, a row each (pbvi's upper_every; 0: never)",
    )
    parser.add_argument(
        "--descents",
        type=int,
        nargs="*",
        default=[pomdp_solvers.DESCENTS],
        help="the trials per expansion, a row each (pbvi's descents)",
    )
    args = parser.parse_args()
    names = args.problems
    if args.quick:
        names = [name for name in names if PROBLEMS[name][2] is not None]
    suite = "pomdp-quick" if args.quick else "pomdp"
    throughput = None
    if not args.no_throughput:
        throughput = throughput_row(args.quick)
        print(throughput, flush=True)
    rows: list[dict] = []
    runs = [
        (name, expansion, every, descents)
        for name in names
        for expansion in args.expansion
        for every in args.upper_every
        for descents in args.descents
    ]
    for index, (name, expansion, every, descents) in enumerate(runs):
        with_exact = not (args.quick or args.no_exact)
        with jax.enable_x64(True) if name in FLOAT64 else contextlib.nullcontext():
            rows.append(row(name, args.quick, with_exact, expansion, every, descents))
        print(rows[-1], flush=True)
        complete = index == len(runs) - 1
        extra = {"throughput": throughput, "complete": complete, "searched": SEARCHED}
        path = write_result(suite, rows, markdown(rows, throughput, complete), extra)
    print(markdown(rows, throughput, True))
    print(path)


if __name__ == "__main__":
    main()
