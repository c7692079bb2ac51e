"""One MDP sharded along its states over 4 forced CPU devices (jaxmdp.placement.shard) gives
the results of one device (issues 13 and 20).

The sharded solves run in one subprocess with 4 host devices
(XLA_FLAGS=--xla_force_host_platform_device_count=4 must be set before JAX starts, as in
tests/test_sweep_devices.py), on a mesh of all 4; it writes the solutions to an .npz that
this process compares to its own one-device solves. Both forms of the sparse ``expect`` run
there: one pass (GPU, small S) and the CPU's loop over blocks of states, each checked to
all-gather only the values, never the layout (in the optimised HLO that XLA dumps of the
value iteration program the solve ran). One device count: a mesh of 2 of the 4 devices ran
the same code (shard, the solvers under GSPMD) and compiled every program again.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import enable_x64, run_on_forced_cpu_devices

import jaxmdp
from jaxmdp import placement

NUM_DEVICES = 4
NUM_STATES = 48  # divisible by NUM_DEVICES


def family():
    """MDPSolver's random family (A = 5, K = 20), small."""
    rng = np.random.default_rng(11)
    next_state = rng.integers(0, NUM_STATES, (NUM_STATES, 5, 20))
    prob = rng.exponential(size=(NUM_STATES, 5, 20))
    prob /= prob.sum(-1, keepdims=True)
    return next_state, prob, rng.normal(size=(NUM_STATES, 5)), 0.9


def solve_all(mdp) -> dict[str, np.ndarray]:
    vi = jaxmdp.value_iteration(mdp, tol=1e-9)
    pi = jaxmdp.policy_iteration(mdp, method="iterative", tol=1e-9)
    return {
        "vi_values": np.asarray(vi.values),
        "vi_policy": np.asarray(vi.policy),
        "pi_values": np.asarray(pi.values),
        "pi_policy": np.asarray(pi.policy),
        "push": np.asarray(mdp.push(mdp.reward)),
    }


SCRIPT = """
import glob, os, sys
# XLA writes the optimised HLO of every value_iteration program it compiles to the dump
# folder: the all-gathers are read from the program the eager solve ran (no second compile).
os.environ["XLA_FLAGS"] += " --xla_dump_to={dump} --xla_dump_hlo_module_re=jit__value_iteration"
sys.path.insert(0, {tests!r})
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from jax.sharding import Mesh
import jaxmdp
from jaxmdp import placement
import test_sharding as case

import jaxmdp.gathers as gathers_module

devices = case.NUM_DEVICES
assert len(jax.devices()) == devices, jax.devices()
mdp = jaxmdp.MDP.from_sparse(*case.family())
one_chunk = gathers_module.CPU_SUCCESSOR_CHUNK
results = {{}}
mesh = Mesh(np.asarray(jax.devices()), ("states",))
sharded = placement.shard(mdp, mesh)
assert len(sharded.transition.prob.sharding.device_set) == devices
assert sharded.transition.prob.addressable_shards[0].data.shape[0] == case.NUM_STATES // devices


def value_iteration_programs():
    return set(glob.glob(os.path.join({dump!r}, "*jit__value_iteration*after_optimizations.txt")))


for path, chunk in [("one-pass", one_chunk), ("chunked", 7)]:
    # "chunked": the CPU expect's loop over chunks of successor columns (K = 20)
    gathers_module.CPU_SUCCESSOR_CHUNK = chunk
    jax.clear_caches()  # the solvers' jits were traced with the other form
    earlier = value_iteration_programs()
    for name, value in case.solve_all(sharded).items():
        results[f"{{path}}/{{name}}"] = value
    # Each device sums its own rows: XLA all-gathers the values [S], never the layout.
    programs = value_iteration_programs() - earlier
    assert programs, (path, os.listdir({dump!r}))
    for program in programs:
        with open(program) as text:
            gathers = [line for line in text if " all-gather(" in line]
        layout = f"[{{case.NUM_STATES}},5,20]"
        assert gathers and not any(layout in line for line in gathers), (path, gathers)
np.savez({out!r}, **results)
"""


def test_sharded_solves_on_four_devices_equal_one_device(tmp_path):
    out, dump = tmp_path / "sharded.npz", tmp_path / "hlo"
    tests = str(Path(__file__).resolve().parent)
    script = SCRIPT.format(tests=tests, out=str(out), dump=str(dump))
    run_on_forced_cpu_devices(script, NUM_DEVICES)
    sharded = np.load(out)
    with enable_x64():
        single = solve_all(jaxmdp.MDP.from_sparse(*family()))
    for path in ("one-pass", "chunked"):
        for name, value in single.items():
            key = f"{path}/{name}"
            np.testing.assert_allclose(sharded[key], value, rtol=1e-10, atol=1e-10, err_msg=key)
    assert np.abs(single["vi_values"]).max() > 1.0  # a real solve, not all zeros


def test_shard_rejects_an_unknown_axis_and_a_batch():
    import jax
    from jax.sharding import Mesh

    mdp = jaxmdp.MDP.from_sparse(*family())
    mesh = Mesh(np.asarray(jax.devices()[:1]), ("states",))
    with pytest.raises(ValueError, match="axis is 'x'"):
        placement.shard(mdp, mesh, axis="x")
    with pytest.raises(ValueError, match="not a batch"):
        placement.shard(jaxmdp.stack([mdp, mdp]), mesh)
    assert placement.shard(mdp, mesh).num_states == NUM_STATES
