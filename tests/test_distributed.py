"""Solves and sweeps over 2 and 4 local CPU processes through ``jax.distributed`` give the
results of one process (jaxmdp.distributed, issue 38).

Each case launches this file as a worker script in P processes that meet through
``jax.distributed.initialize(coordinator_address="localhost:PORT", num_processes=P,
process_id=i)`` (a free port chosen here) on JAX's CPU collectives (gloo). Every worker
builds only its own rows of a sparse and a dense MDP (:func:`jaxmdp.distributed.
from_process_rows`, the rows drawn state by state from per-state seeds so no process needs
the others'), shards a grid MDP with :func:`jaxmdp.placement.shard`, runs value iteration,
modified policy iteration and policy evaluation on the global mesh, a
:func:`jaxmdp.sweep.run` over it (its members padded to a multiple of the processes),
gathers the results and saves them; this process compares every worker's results to its
own one-process solves of the same MDPs (each solver called eagerly, as on one host).

Four processes run the sweep and sparse value iteration only: every program compiles in
every process, 4 at once on the 2-core CI machine; the 2-process run has every solver.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

NUM_STATES = 48  # sparse and dense MDPs; divisible by 2 and 4
NUM_ACTIONS = 3
NUM_SUCCESSORS = 6
DISCOUNT = 0.9
GRID_WALLS = ((1, 2), (3, 5), (4, 1), (0, 7))  # a 6 x 8 grid: 44 free cells
SWEEP_DISCOUNTS = (0.5, 0.7, 0.8, 0.9, 0.99)  # 5 members: padded on 2 and 4 devices


def state_rows(state: int, dense: bool) -> dict[str, np.ndarray]:
    """One state's rows, drawn from a seed of its own (so any block of rows can be built
    without the others)."""
    rng = np.random.default_rng([38, state, int(dense)])
    reward = rng.normal(size=NUM_ACTIONS)
    if dense:
        prob = rng.exponential(size=(NUM_ACTIONS, NUM_STATES))
        prob *= rng.random((NUM_ACTIONS, NUM_STATES)) < 0.3  # some zero entries
        prob[:, state] += 0.1
        return {"prob": prob / prob.sum(-1, keepdims=True), "reward": reward}
    prob = rng.exponential(size=(NUM_ACTIONS, NUM_SUCCESSORS))
    next_state = rng.integers(0, NUM_STATES, (NUM_ACTIONS, NUM_SUCCESSORS))
    return {
        "next_state": next_state,
        "prob": prob / prob.sum(-1, keepdims=True),
        "reward": reward,
    }


def build_rows(start: int, stop: int, dense: bool = False) -> dict[str, np.ndarray]:
    """Rows ``[start, stop)`` of the sparse (or dense) test MDP, stacked; a start
    distribution weighted towards low states, to check ``initial`` rows too."""
    per_state = [state_rows(state, dense) for state in range(start, stop)]
    rows = {key: np.stack([row[key] for row in per_state]) for key in per_state[0]}
    weights = np.arange(NUM_STATES, 0, -1, dtype=np.float64)
    rows["initial"] = (weights / weights.sum())[start:stop]
    return rows


def grid_mdp():
    import jaxmdp

    wall = np.zeros((6, 8), bool)
    for cell in GRID_WALLS:
        wall[cell] = True
    move_prob = np.array(
        [[0.8, 0.05, 0.0, 0.05, 0.1], [0.0, 0.8, 0.1, 0.0, 0.1], [0.1, 0.1, 0.1, 0.1, 0.6]]
    )
    num_cells = int((~wall).sum())
    reward = np.linspace(-1.0, 1.0, num_cells * 3).reshape(num_cells, 3)
    return jaxmdp.MDP.from_grid(wall, move_prob, reward, DISCOUNT)


def sweep_member(hyperparameters, key):
    """One member of the sweep: value iteration of a small fixed MDP at the member's
    discount, plus a draw from its key (checks the keys reach the right members)."""
    import jax
    import jax.numpy as jnp

    import jaxmdp

    rows = build_rows(0, NUM_STATES)
    mdp = jaxmdp.MDP.from_sparse(rows["next_state"], rows["prob"], rows["reward"], 0.5)
    mdp = mdp.replace(discount=jnp.asarray(hyperparameters["discount"], mdp.reward.dtype))
    values = jaxmdp.value_iteration(mdp, tol=1e-9).values
    return {"values": values, "draw": jax.random.uniform(key)}


def distributed_solve(solver, mdp, *args, **options):
    """``solver`` over the processes (:func:`jaxmdp.distributed.solve`, every process runs
    it), its result gathered on every process."""
    from jaxmdp import distributed

    return distributed.gather(distributed.solve(solver, mdp, *args, **options))


def eager_solve(solver, mdp, *args, **options):
    """``solver`` called as on one host, eagerly (its checks and the program of an eager
    call, cheaper to compile than distributed.solve's jit of it), its result on the host."""
    import jax

    return jax.device_get(solver(mdp, *args, **options))


def solve_everything(mdps, solve, everything: bool = True) -> dict[str, np.ndarray]:
    """The solves of a run on ``mdps = (sparse, dense, grid)``, each by
    ``solve(solver, mdp, *args, **options)`` (:func:`distributed_solve` or
    :func:`eager_solve`), and the sweep, gathered; with ``everything`` False only the sweep
    and sparse value iteration (the 4-process run)."""
    import jax

    import jaxmdp
    from jaxmdp import distributed

    sparse, dense, grid = mdps
    results = {}
    swept = jaxmdp.sweep.run(
        sweep_member, {"discount": np.asarray(SWEEP_DISCOUNTS)}, jax.random.key(3)
    )
    for key, value in distributed.gather(swept).items():
        results[f"sweep/{key}"] = value
    solved = (("sparse", sparse), ("dense", dense), ("grid", grid))
    for name, mdp in solved if everything else solved[:1]:
        vi = solve(jaxmdp.value_iteration, mdp, tol=1e-9)
        results[f"{name}/vi_values"], results[f"{name}/vi_policy"] = vi.values, vi.policy
    if not everything:
        return results
    mpi = solve(jaxmdp.modified_policy_iteration, sparse, tol=1e-9)
    results["sparse/mpi_values"], results["sparse/mpi_policy"] = mpi.values, mpi.policy
    # The evaluated policies: VI's greedy ones, as every process holds them after the gather.
    for name, mdp, method in (("sparse", sparse, "exact"), ("grid", grid, "iterative")):
        evaluated = solve(
            jaxmdp.policy_evaluation, mdp, results[f"{name}/vi_policy"], tol=1e-9, method=method
        )
        results[f"{name}/pe_values"] = evaluated.values
    return results


def worker(process_id: int, num_processes: int, port: int, out: str) -> None:
    """One process of a distributed run: join, build its rows, solve, save what it gathered."""
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.distributed.initialize(
        coordinator_address=f"localhost:{port}",
        num_processes=num_processes,
        process_id=process_id,
    )
    from jax.sharding import Mesh

    from jaxmdp import distributed, placement

    assert jax.process_count() == num_processes and len(jax.local_devices()) == 1
    mesh = Mesh(np.asarray(jax.devices()), ("states",))
    built = []

    def counted(dense):
        def rows(start, stop):
            built.append((start, stop))
            return build_rows(start, stop, dense)

        return rows

    sparse = distributed.from_process_rows(counted(False), NUM_STATES, mesh, discount=DISCOUNT)
    dense = distributed.from_process_rows(counted(True), NUM_STATES, mesh, discount=DISCOUNT)
    # Each process built its own block alone, and holds only that block of the layout.
    block = NUM_STATES // num_processes
    own = (process_id * block, (process_id + 1) * block)
    assert built == [own, own], built
    assert not sparse.transition.prob.is_fully_addressable
    shards = sparse.transition.prob.addressable_shards
    assert len(shards) == 1 and shards[0].data.shape == (block, NUM_ACTIONS, NUM_SUCCESSORS)
    grid = placement.shard(grid_mdp(), mesh)
    results = solve_everything((sparse, dense, grid), distributed_solve, num_processes <= 2)
    np.savez(out, **results)


def one_process_results() -> dict[str, np.ndarray]:
    """The same solves in this process on one device, each solver called eagerly (the
    reference: the MDPs from_process_rows builds for one process, solved as a one-host user
    solves them)."""
    import jax
    from conftest import enable_x64
    from jax.sharding import Mesh

    from jaxmdp import distributed

    with enable_x64():
        mesh = Mesh(np.asarray(jax.devices()[:1]), ("states",))
        sparse = distributed.from_process_rows(build_rows, NUM_STATES, mesh, discount=DISCOUNT)
        dense = distributed.from_process_rows(
            lambda start, stop: build_rows(start, stop, True), NUM_STATES, mesh, discount=DISCOUNT
        )
        return solve_everything((sparse, dense, grid_mdp()), eager_solve)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("localhost", 0))
        return probe.getsockname()[1]


def run_processes(num_processes: int, folder: Path) -> list[Path]:
    """Runs the worker in ``num_processes`` processes; returns their result files."""
    import jax

    if "jax_cpu_collectives_implementation" not in jax.config.values:
        pytest.skip(f"JAX {jax.__version__} has no CPU collectives (jax.distributed on CPU)")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f]
    env["XLA_FLAGS"] = " ".join(flags)
    port = free_port()
    outs = [folder / f"process-{i}.npz" for i in range(num_processes)]
    logs = [open(folder / f"process-{i}.log", "w+") for i in range(num_processes)]
    workers = [
        subprocess.Popen(
            [sys.executable, __file__, str(i), str(num_processes), str(port), str(outs[i])],
            env=env,
            stdout=logs[i],
            stderr=subprocess.STDOUT,
        )
        for i in range(num_processes)
    ]
    try:
        codes = [process.wait(timeout=240) for process in workers]
    finally:
        for process in workers:
            if process.poll() is None:
                process.kill()
    texts = []
    for log in logs:
        log.seek(0)
        texts.append(log.read())
        log.close()
    if any("aren't implemented on the CPU backend" in text for text in texts):
        pytest.skip("this JAX build runs no multi-process computations on the CPU backend")
    for i, (code, text) in enumerate(zip(codes, texts, strict=True)):
        assert code == 0, f"process {i} exited with {code}:\n{text[-3000:]}"
    return outs


@pytest.fixture(scope="module")
def reference():
    return one_process_results()


@pytest.mark.parametrize("num_processes", [2, 4])
def test_processes_give_the_values_and_policies_of_one_process(num_processes, reference, tmp_path):
    assert len(SWEEP_DISCOUNTS) % num_processes  # the sweep is padded
    for out in run_processes(num_processes, tmp_path):
        results = np.load(out)
        expected = len(reference) if num_processes <= 2 else 4  # the sweep, sparse VI
        assert set(results.files) <= set(reference) and len(results.files) == expected
        for key in results.files:
            value = reference[key]
            if key.endswith("policy"):
                np.testing.assert_array_equal(results[key], value, err_msg=f"{out.name} {key}")
            else:
                np.testing.assert_allclose(
                    results[key], value, rtol=1e-10, atol=1e-10, err_msg=f"{out.name} {key}"
                )
    # Real solves: not all zeros, and the sweep's members differ.
    assert np.abs(reference["sparse/vi_values"]).max() > 1.0
    assert len(np.unique(reference["sweep/draw"])) == len(SWEEP_DISCOUNTS)


if __name__ == "__main__":
    worker(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])


def one_device_mesh():
    import jax
    from jax.sharding import Mesh

    return Mesh(np.asarray(jax.devices()[:1]), ("states",))


def test_one_process_holds_every_row_and_rows_equal_the_one_host_constructor(x64):
    import jaxmdp
    from jaxmdp import distributed

    mesh = one_device_mesh()
    assert distributed.process_rows(NUM_STATES, mesh) == (0, NUM_STATES)
    rows = build_rows(0, NUM_STATES)
    built = distributed.from_process_rows(build_rows, NUM_STATES, mesh, discount=DISCOUNT)
    direct = jaxmdp.MDP.from_sparse(
        rows["next_state"], rows["prob"], rows["reward"], DISCOUNT, initial=rows["initial"]
    )
    for mine, theirs in zip(jax_leaves(built), jax_leaves(direct), strict=True):
        np.testing.assert_array_equal(np.asarray(mine), np.asarray(theirs))
        assert mine.dtype == theirs.dtype


def jax_leaves(tree):
    import jax

    return jax.tree_util.tree_leaves(tree)


def broken(key, index, value):
    """build_rows with ``rows[key][index] = value`` (a full action mask added first)."""

    def rows(start, stop):
        out = build_rows(start, stop)
        if key == "action_mask":
            out["action_mask"] = np.ones((stop - start, NUM_ACTIONS), bool)
        out[key] = np.array(out[key])
        out[key][index] = value
        return out

    return rows


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        (broken("next_state", (5, 1, 2), NUM_STATES), r"next_state\[5, 1, 2\] is 48"),
        (broken("prob", (7, 0, 0), -0.5), r"prob\[7, 0, 0\] is -0.5, expected a finite"),
        (broken("prob", (9, 2, 3), 2.0), r"prob\[9, 2, :\] sums to"),
        (broken("reward", (3, 1), np.nan), r"reward\[3, 1\] is nan"),
        (broken("action_mask", (4,), False), r"action_mask\[4, :\] masks every action"),
        (broken("initial", (0,), 0.9), r"initial\[:\] sums to"),
    ],
)
def test_a_broken_row_is_named_by_its_global_index(rows, message):
    from jaxmdp import distributed
    from jaxmdp.mdp import InvalidMDPError

    with pytest.raises(InvalidMDPError, match=message):
        distributed.from_process_rows(rows, NUM_STATES, one_device_mesh(), discount=DISCOUNT)


def test_malformed_arguments_raise_value_errors_naming_them():
    from jaxmdp import distributed

    mesh = one_device_mesh()
    with pytest.raises(ValueError, match="missing \\['reward'\\]"):
        distributed.from_process_rows(
            lambda start, stop: {"prob": np.ones((stop - start, 1, NUM_STATES)) / NUM_STATES},
            NUM_STATES,
            mesh,
            discount=DISCOUNT,
        )
    with pytest.raises(ValueError, match="unknown \\['rewards'\\]"):
        distributed.from_process_rows(
            lambda start, stop: {**build_rows(start, stop), "rewards": 0},
            NUM_STATES,
            mesh,
            discount=DISCOUNT,
        )
    with pytest.raises(ValueError, match="discount is 1.5"):
        distributed.from_process_rows(build_rows, NUM_STATES, mesh, discount=1.5)
    with pytest.raises(ValueError, match="axis is 'x'"):
        distributed.process_rows(NUM_STATES, mesh, axis="x")
    with pytest.raises(ValueError, match="num_states is 0"):
        distributed.process_rows(0, mesh)
