"""The jaxmdp command: help on every command (without importing JAX), one-line errors with
exit status 2 on every path, solve output (grids, summaries, --out on env names and model
files), the progress rule, the compilation cache, the device line. The demo runs from the
wheel in test_wheel.py."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxmdp import cli

COMMANDS = ([], ["demo"], ["solve"], ["save"], ["envs"], ["bench"])


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "jaxmdp")
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([*command, "--help"])
    assert exit_info.value.code == 0
    assert "usage: jaxmdp" in capsys.readouterr().out


NO_JAX_SCRIPT = """
import contextlib, io, os, sys
from jaxmdp import cli

for command in ([], ["demo"], ["solve"], ["save"], ["envs"], ["bench"]):
    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
        cli.main([*command, "--help"])
sys.argv = ["jaxmdp", "solve", "Chain", "--discount", "1.5"]  # as the installed command
status = cli.main()
assert "jax" not in sys.modules, sorted(m for m in sys.modules if m.startswith("jax"))
print(status, os.environ["JAX_COMPILATION_CACHE_DIR"])
"""


def _run_with_cache_in(tmp_path, script):
    """``python -c script`` in ``tmp_path`` with the cache folder's defaults: XDG_CACHE_HOME
    is ``tmp_path``, no JAX_COMPILATION_CACHE_DIR nor cache switch inherited."""
    environment = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    environment.pop("JAX_COMPILATION_CACHE_DIR", None)
    environment.pop(cli.CACHE_OFF_VARIABLE, None)
    return subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path, env=environment, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_help_and_option_errors_do_not_import_jax(tmp_path):
    """Regression (issue 33): ``jaxmdp --help`` imported JAX first (seconds). The command's
    cache setting goes to JAX's environment variables when JAX is not imported yet."""
    completed = _run_with_cache_in(tmp_path, NO_JAX_SCRIPT)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.split() == ["2", str(tmp_path / "jaxmdp" / "jax")]
    assert (
        completed.stderr.strip() == "jaxmdp solve: --discount is 1.5, expected a number in [0, 1]"
    )


def test_compilation_cache_folder_honours_xdg_and_turns_off(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(cli.CACHE_OFF_VARIABLE, raising=False)
    assert cli.compilation_cache_dir() == tmp_path / "jaxmdp" / "jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cli.compilation_cache_dir() == tmp_path / "home" / ".cache" / "jaxmdp" / "jax"
    for off in ("1", "true", "YES"):
        monkeypatch.setenv(cli.CACHE_OFF_VARIABLE, off)
        assert cli.compilation_cache_dir() is None
    for on in ("", "0", "false"):
        monkeypatch.setenv(cli.CACHE_OFF_VARIABLE, on)
        assert cli.compilation_cache_dir() == tmp_path / "home" / ".cache" / "jaxmdp" / "jax"


CACHE_SCRIPT = """
import sys
from jaxmdp import cli

import jax  # imported first: the cache is set through jax.config

print(cli.enable_compilation_cache())
jax.jit(lambda x: x * 3.0 + 1.0)(2.0).block_until_ready()  # a compile of well under 1 s
"""


def test_compilation_cache_stores_every_compiled_program(tmp_path):
    completed = _run_with_cache_in(tmp_path, CACHE_SCRIPT)
    folder = tmp_path / "jaxmdp" / "jax"
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == str(folder)
    assert any(folder.iterdir()), "no compiled program was written to the cache"


# The examples: each printed a traceback on the env-name path.
USER_ERRORS = [
    (["solve", "Chain", "--discount", "1.5"], "--discount is 1.5, expected a number in [0, 1]"),
    (["solve", "GridWorld-RN4x3", "--param", "success_prob=1.5"], "--param success_prob=1.5: "),
    (["solve", "GridWorld"], "env 'GridWorld' cannot be built from its name alone"),
    (["solve", "Chain", "--plot", "x.png"], "--plot draws grid worlds; Chain is not one"),
    (["solve", "Chain", "--tol", "0"], "--tol is 0, expected a positive number"),
    (["solve", "Chain", "--max-iterations", "0"], "--max-iterations is 0, expected at least 1"),
    (["solve", "Chain", "--param", "slip_prob=abc"], "--param value 'abc' is not a number"),
    (["solve", "Chain", "--out", "no-such-folder/x.json"], "the folder 'no-such-folder'"),
    (["solve", "Chain", "--discount", "1"], "--discount 1: discount is 1 but state 0 cannot"),
    (["solve", "CartPole-MJX"], "CartPole-MJX has no exact model"),
    (["save", "Chain", "model.txt"], "the model file 'model.txt': expected a file name ending"),
    (["save", "Chain", "model.npz", "--discount", "-1"], "--discount is -1, expected"),
]


@pytest.mark.parametrize("argv, message", USER_ERRORS, ids=lambda a: " ".join(a)[:40])
def test_user_errors_print_one_line_naming_the_argument(
    argv, message, capsys, tmp_path, monkeypatch
):
    """Regression (issue 33): a user error on the env-name path is one line, exit status 2."""
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and error.startswith(f"jaxmdp {argv[0]}: "), error
    assert message in error, error


def test_warnings_print_as_one_line(capsys, monkeypatch):
    from jaxmdp import solve_command

    def warn_twice():
        warnings.warn("first line\n  second line", RuntimeWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(solve_command, "list_envs", warn_twice)
    assert cli.main(["envs"]) == 0
    assert capsys.readouterr().err == "jaxmdp envs: warning: first line second line\n"


def test_solve_shows_compile_notes_and_leaves_them_off_after(monkeypatch, tmp_path):
    from jaxmdp import progress, solve_command

    seen = []
    monkeypatch.setattr(
        solve_command, "report", lambda *args: seen.append(progress.compile_notes_shown())
    )
    assert not progress.compile_notes_shown()
    assert cli.main(["solve", "RecyclingRobot"]) == 0
    assert seen == [True] and not progress.compile_notes_shown()


def test_an_internal_error_is_one_line_unless_the_traceback_is_asked_for(capsys, monkeypatch):
    from jaxmdp import solve_command

    def broken():
        raise RuntimeError("an internal\nfailure")

    monkeypatch.setattr(solve_command, "list_envs", broken)
    monkeypatch.delenv(cli.TRACEBACK_VARIABLE, raising=False)
    assert cli.main(["envs"]) == 1
    error = capsys.readouterr().err
    assert error.count("\n") == 1
    assert "internal error: RuntimeError: an internal failure" in error
    assert cli.TRACEBACK_VARIABLE in error
    monkeypatch.setenv(cli.TRACEBACK_VARIABLE, "1")
    with pytest.raises(RuntimeError, match="an internal"):
        cli.main(["envs"])


def test_unknown_env_lists_the_registered_names_and_fails(capsys):
    assert cli.main(["solve", "NoSuchEnv"]) == 2
    error = capsys.readouterr().err
    assert "unknown env 'NoSuchEnv'" in error
    assert "GridWorld-RN4x3" in error and "RecyclingRobot" in error


def test_unknown_param_lists_the_valid_ones(capsys):
    assert cli.main(["solve", "GridWorld-RN4x3", "--param", "slipperiness=0.1"]) == 2
    error = capsys.readouterr().err
    assert "no parameter slipperiness" in error and "success_prob" in error


def test_unknown_bench_suite_lists_the_suites(capsys):
    assert cli.main(["bench", "--suite", "nope"]) == 2
    assert "solvers" in capsys.readouterr().err


def test_bench_without_the_source_checkout_says_so_and_fails(capsys, tmp_path, monkeypatch):
    """Regression (issue 14): from a wheel, bench/ is not installed; the command used to
    print "unknown bench suite 'solvers'. Suites: " and exit 0."""
    from jaxmdp import solve_command

    monkeypatch.setattr(solve_command, "BENCH_DIR", tmp_path / "site-packages" / "bench")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["bench", "--suite", "solvers"]) == 2
    assert "ship only with the source checkout" in capsys.readouterr().err
    assert cli.main(["bench"]) == 2


def test_bench_finds_a_checkout_in_the_working_directory_and_passes_failures_on(
    capsys, tmp_path, monkeypatch
):
    from jaxmdp import solve_command

    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "bench_failing.py").write_text("import sys\nprint('ran')\nsys.exit(3)\n")
    (bench / "render_results.py").write_text("print('rendered')\n")
    monkeypatch.setattr(solve_command, "BENCH_DIR", tmp_path / "site-packages" / "bench")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["bench", "--suite", "failing"]) == 3
    assert cli.main(["bench", "--suite", "solvers"]) == 2
    assert "Suites: failing" in capsys.readouterr().err


def test_solve_prints_the_russell_norvig_grid(capsys, tmp_path):
    picture = tmp_path / "grid.png"
    assert cli.main(["solve", "GridWorld-RN4x3", "--algorithm", "pi", "--plot", str(picture)]) == 0
    out = capsys.readouterr().out
    # Russell & Norvig, Figure 17.3: U(1,3) = 0.8116 (top-left), policy Right along the top,
    # the terminal cells shown as their rewards +1 and -1 (regression: they printed as "*").
    grid = out.splitlines()[1:4]
    assert grid[0].split()[:2] == ["0.8116", ">"] and "0.9178 >" in grid[0]
    assert grid[0].split()[-2:] == ["+1", "*"] and grid[1].split()[-2:] == ["-1", "*"]
    assert "#" in grid[1]
    assert picture.stat().st_size > 5_000


def test_a_large_solution_is_summarised_and_out_writes_every_state_for_env_names(
    tmp_path, capsys, monkeypatch
):
    """Regression (issue 33): a large grid printed every cell (480 KB for GridWorld-Open-200),
    and --out was refused for env names. The summary thresholds are lowered so that R&N 4x3
    counts as large."""
    from jaxmdp import solve_command

    monkeypatch.setattr(solve_command, "SHOWN_CELLS", 4)
    monkeypatch.setattr(solve_command, "SHOWN_STATES", 4)
    result = tmp_path / "rn.json"
    assert cli.main(["solve", "GridWorld-RN4x3", "--out", str(result)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4, lines  # header, two summary lines, "solution written"
    assert "converged True" in lines[0]
    assert lines[1].startswith("  11 states (3 x 4 grid), values from 0 to 0.91")
    # The start cell is the bottom-left one: Figure 17.3's U(1,1) = 0.7053, policy Up.
    assert re.match(r"  start state 7 \(row 2, col 0\): value 0\.7053\d*, action up", lines[2])
    solution = json.loads(result.read_text())
    assert len(solution["values"]) == 11 and abs(solution["values"][7] - 0.705308) < 1e-5


def test_solve_uses_float64_on_both_paths_unless_float32(tmp_path):
    """Regression: the env-name path solved in float32 while model files got float64."""
    model = tmp_path / "rn.npz"
    assert cli.main(["save", "GridWorld-RN4x3", str(model)]) == 0
    for target in ("GridWorld-RN4x3", str(model)):
        for flags, dtype in (([], np.float64), (["--float32"], np.float32)):
            out = tmp_path / "result.npz"
            assert cli.main(["solve", target, "--algorithm", "pi", "--out", str(out), *flags]) == 0
            with np.load(out) as saved:
                assert saved["q_values"].dtype == dtype, (target, flags)


def test_header_shows_the_error_bound_when_the_solution_has_one():
    from types import SimpleNamespace

    from jaxmdp import solve_command

    mdp = SimpleNamespace(num_states=3, num_actions=2, discount=0.9)
    plain = SimpleNamespace(iterations=4, residual=1e-7, converged=True)
    line = solve_command.header_line("m.npz", mdp, "vi", plain)
    assert line == (
        "m.npz: S=3, A=2, discount=0.9, value_iteration: 4 iterations, residual 1.00e-07, "
        "converged True"
    )
    certified = SimpleNamespace(iterations=4, residual=1e-7, converged=True, error_bound=2e-6)
    assert ", error bound 2.00e-06, converged True" in solve_command.header_line(
        "m.npz", mdp, "vi", certified
    )


def test_solve_with_a_parameter_override_and_discount(capsys):
    assert cli.main(["solve", "RecyclingRobot", "--param", "alpha=0.5", "--discount", "0.8"]) == 0
    assert "discount=0.8" in capsys.readouterr().out


# ``jaxmdp demo --quick`` end to end (its pictures and the cart-pole animation) runs from the
# installed wheel in tests/test_wheel.py, once.


# -- users' own models: jaxmdp save / jaxmdp solve model.npz --------------------------------
def test_save_then_solve_the_file_gives_the_book_values(tmp_path, capsys):
    """A registered env round-trips through a model file: solving the file gives Russell &
    Norvig's Figure 17.3 (U(1,1) = 0.705, U(3,1) = 0.8116 at the top left)."""
    import json

    model = tmp_path / "rn.npz"
    assert cli.main(["save", "GridWorld-RN4x3", str(model)]) == 0
    result = tmp_path / "result.json"
    assert cli.main(["solve", str(model), "--tol", "1e-10", "--out", str(result)]) == 0
    assert "converged True" in capsys.readouterr().out
    solution = json.loads(result.read_text())
    keys = {"algorithm", "iterations", "residual", "converged", "values", "policy"}
    assert set(solution) - {"error_bound"} == keys  # error_bound where the Solution has one
    assert solution["converged"] is True and solution["iterations"] > 0
    values = np.array(solution["values"])
    assert abs(values[0] - 0.811558) < 1e-5 and abs(values.max() - 0.918) < 1e-3


def test_solve_a_pymdptoolbox_file_matches_pymdptoolbox_and_writes_csv_and_npz(tmp_path):
    import mdptoolbox.example
    import mdptoolbox.mdp

    transitions, rewards = mdptoolbox.example.forest(S=6)
    model = tmp_path / "forest.npz"
    np.savez(model, P=transitions, R=rewards)
    reference = mdptoolbox.mdp.PolicyIteration(transitions, rewards, 0.95)
    reference.run()
    table = tmp_path / "result.csv"
    arrays = tmp_path / "result.npz"
    common = ["solve", str(model), "--discount", "0.95", "--algorithm", "pi"]
    assert cli.main([*common, "--out", str(table)]) == 0
    assert cli.main([*common, "--out", str(arrays)]) == 0
    header = table.read_text().splitlines()[0]
    assert header.startswith("# algorithm=policy_iteration") and "converged=True" in header
    rows = np.loadtxt(table, delimiter=",", skiprows=2)
    np.testing.assert_allclose(rows[:, 1], reference.V, atol=1e-9)  # float64 by default
    np.testing.assert_array_equal(rows[:, 2], reference.policy)
    with np.load(arrays) as saved:
        np.testing.assert_allclose(saved["values"], reference.V, atol=1e-9)
        assert saved["q_values"].shape == (6, 2) and bool(saved["converged"])


def test_solve_progress_bar_gives_the_same_solution(tmp_path, capsys):
    """--progress draws the solver's own bar (progress_every) on stderr: the same iterations
    and values as a call without it, to rounding (on a GPU the call without a bar runs the
    small kernel, which has no progress callback: its sums round in their own order)."""
    import jaxmdp
    from jaxmdp import envs

    env = envs.make("GridWorld-RN4x3")
    model = tmp_path / "rn.npz"
    jaxmdp.save(env.to_mdp(env.default_params), model)
    out = tmp_path / "result.npz"
    assert cli.main(["solve", str(model), "--progress", "--float32", "--out", str(out)]) == 0
    assert "value_iteration" in capsys.readouterr().err
    direct = jaxmdp.value_iteration(jaxmdp.load(model))
    with np.load(out) as saved:
        assert int(saved["iterations"]) == int(direct.iterations)
        values = np.asarray(direct.values)
        np.testing.assert_allclose(
            saved["values"], values, rtol=0, atol=4 * np.finfo(values.dtype).eps
        )


@pytest.mark.parametrize("threshold, shown", [(44, True), (45, False)])
def test_the_progress_rule_is_the_same_for_env_names_and_files(
    threshold, shown, tmp_path, capsys, monkeypatch
):
    """Regression (issue 33): the bar was automatic for model files only. R&N 4x3 has
    S x A = 11 x 4 = 44 pairs."""
    from jaxmdp import solve_command

    monkeypatch.setattr(solve_command, "PROGRESS_SIZE", threshold)
    model = tmp_path / "rn.npz"
    assert cli.main(["save", "GridWorld-RN4x3", str(model)]) == 0
    capsys.readouterr()
    for target in ("GridWorld-RN4x3", str(model)):
        assert cli.main(["solve", target, "--algorithm", "pi"]) == 0
        assert ("policy_iteration" in capsys.readouterr().err) == shown, target


@pytest.mark.parametrize(
    "arrays, message",
    [
        ({"transition": np.full((2, 1, 2), 0.5)}, "needs array 'reward', which is missing"),
        ({"transition": np.full((2, 1, 2), 0.5), "reward": np.zeros((2, 1))}, "no 'discount'"),
        ({"P": np.full((1, 2, 2), 0.7), "R": np.zeros(2), "discount": 0.9}, r"sums to 1.4"),
    ],
)
def test_solve_bad_model_file_names_the_array(arrays, message, tmp_path, capsys):
    model = tmp_path / "bad.npz"
    np.savez(model, **arrays)
    assert cli.main(["solve", str(model)]) == 2
    error = capsys.readouterr().err
    assert "bad.npz" in error and re.search(message, error), error


def test_solve_missing_file_and_bad_out_suffix_are_clear(tmp_path, capsys):
    assert cli.main(["solve", str(tmp_path / "missing.npz")]) == 2
    assert "no model file" in capsys.readouterr().err
    model = tmp_path / "m.npz"
    np.savez(model, transition=np.full((2, 1, 2), 0.5), reward=np.zeros((2, 1)), discount=0.5)
    assert cli.main(["solve", str(model), "--out", str(tmp_path / "r.txt")]) == 2
    assert "expected a file name ending in one of .csv, .json, .npz" in capsys.readouterr().err


def test_envs_prints_the_device_first(capsys, monkeypatch):
    from jaxmdp import envs

    monkeypatch.setattr(envs, "names", lambda: ["Chain"])  # the listing itself is not timed here
    assert cli.main(["envs"]) == 0
    lines = capsys.readouterr().out.splitlines()
    device = jax.devices()[0]  # whichever backend runs the suite
    count = len(jax.devices())
    expected = f"device: {device.platform} ({count} device{'s' if count > 1 else ''}: "
    assert lines[0] == f"{expected}{device.device_kind})", lines[0]
    assert lines[1].startswith("Chain")


LAZY_SCRIPT = """
import sys
import jaxmdp

assert "jax" not in sys.modules, "import jaxmdp imported JAX"
from jaxmdp import pomdp, pomdp_file

assert jaxmdp.POMDP is pomdp.POMDP and jaxmdp.pomdp_file is pomdp_file
assert all(hasattr(jaxmdp, name) for name in jaxmdp.__all__)
print(len(jaxmdp.__all__))
"""


def test_import_jaxmdp_is_lazy_and_every_public_name_is_reachable(tmp_path):
    """``import jaxmdp`` (the command's first import) imports no JAX; every name of __all__,
    the POMDP API included, resolves on first use."""
    completed = subprocess.run(
        [sys.executable, "-c", LAZY_SCRIPT],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert completed.returncode == 0, completed.stderr[-3000:]
    assert int(completed.stdout) > 40


def test_the_demo_clock_counts_compilation_apart_from_running():
    """Regression (issue 33): the demo's timings included compilation (VI "834 ms" beside PI
    "1 ms" on 3 states); its clock adds up JAX's trace, lowering and compile events."""
    from jaxmdp import demo

    program = jax.jit(lambda x: jnp_sum_of_squares(x))
    with demo.wall_and_compile_clock() as first:
        program(np.arange(7.0)).block_until_ready()
    with demo.wall_and_compile_clock() as second:
        program(np.arange(7.0)).block_until_ready()
    assert 0 < first["compile_s"] <= first["wall_s"]
    assert second["compile_s"] == 0 and second["wall_s"] > 0
    assert demo.apart(second).endswith("s running, 0.0 s tracing and compiling")


def jnp_sum_of_squares(x):
    return (x * x).sum()


# Two states known after the first step (identity moves and observations), an action paying
# 1 in the state it names, discount 0.5, start uniform. By hand: the first step earns 0.5
# whichever action, then the state is seen and 1 is earned every step after, so
# V*(b_0) = 0.5 + 0.5 * 1 / (1 - 0.5) = 1.5; node vectors: alpha(go-left) = (2, 1).
TWO_STATE_POMDP = """\
discount: 0.5
values: reward
states: left right
actions: go-left go-right
observations: see-left see-right
start: uniform
T: *
identity
O: *
1 0
0 1
R: go-left : left : * : * 1
R: go-right : right : * : * 1
"""


def test_solve_a_pomdp_file_prints_the_bounds_and_writes_the_alpha_vectors(tmp_path, capsys):
    model = tmp_path / "two.pomdp"
    model.write_text(TWO_STATE_POMDP)
    alpha_file = tmp_path / "two.alpha"
    argv = ["solve", str(model), "--max-beliefs", "8", "--tol", "1e-5"]
    assert cli.main([*argv, "--out", str(alpha_file)]) == 0
    out = capsys.readouterr().out
    assert "S=2, A=2, O=2, discount=0.5, pbvi:" in out and "converged True" in out
    lower = float(re.search(r"lower bound (\S+)", out).group(1))
    upper = float(re.search(r"upper bound (\S+)", out).group(1))
    assert lower <= 1.5 + 1e-9 <= upper + 2e-9 and upper - lower <= 1e-5
    assert "first action at the start belief: go-" in out
    # pomdp-solve's alpha file: an action line, a vector line, a blank line per vector.
    blocks = [block.split("\n") for block in alpha_file.read_text().strip().split("\n\n")]
    actions = np.array([int(block[0]) for block in blocks])
    vectors = np.array([[float(x) for x in block[1].split()] for block in blocks])
    assert set(actions) <= {0, 1} and vectors.shape[1] == 2
    # The certified vectors reproduce the printed lower bound at b_0 and bound V* below:
    # V*(left) = 2 (state known: 1 per step from the start), the corner values.
    assert abs(np.max(vectors @ [0.5, 0.5]) - lower) < 1e-5
    assert np.all(vectors <= 2.0 + 1e-9) and np.max(vectors[:, 0]) > 2.0 - 1e-5
    arrays_file = tmp_path / "two.npz"
    assert cli.main([*argv, "--out", str(arrays_file)]) == 0  # the same compiled solve
    with np.load(arrays_file) as saved:
        assert saved["alpha"].shape[1] == 2 and saved["successor"].shape[1] == 2
        assert saved["successor"].max() < len(saved["alpha"])  # renumbered nodes in use
        assert float(saved["lower"]) <= 1.5 + 1e-9 <= float(saved["upper"]) + 2e-9


@pytest.mark.parametrize("threshold, shown", [(64, True), (65, False)])
def test_a_pomdp_file_s_progress_bar_follows_its_rule(
    threshold, shown, tmp_path, capsys, monkeypatch
):
    """The bar of a .pomdp file is on from POMDP_PROGRESS_SIZE entries max_beliefs S A O
    (here 8 x 2 x 2 x 2 = 64) and draws the solver's sweeps (pbvi's progress_every)."""
    from jaxmdp import solve_command

    monkeypatch.setattr(solve_command, "POMDP_PROGRESS_SIZE", threshold)
    model = tmp_path / "two.pomdp"
    model.write_text(TWO_STATE_POMDP)
    assert cli.main(["solve", str(model), "--max-beliefs", "8", "--tol", "1e-5"]) == 0
    captured = capsys.readouterr()
    assert ("pbvi" in captured.err) == shown, captured.err
    assert "converged True" in captured.out


def test_timeout_is_the_pomdp_solver_s_time_limit(tmp_path, capsys, monkeypatch):
    from jaxmdp import pomdp_solvers

    assert cli.main(["solve", "GridWorld-RN4x3", "--timeout", "5"]) == 2
    assert "--timeout is an option of .pomdp files" in capsys.readouterr().err
    given = {}

    def recording(pomdp, **options):  # records what the command passes, solves nothing
        given.update(options)
        raise ValueError("recorded")

    monkeypatch.setattr(pomdp_solvers, "pbvi", recording)
    model = tmp_path / "two.pomdp"
    model.write_text(TWO_STATE_POMDP)
    assert cli.main(["solve", str(model), "--timeout", "2.5"]) == 2
    assert given["time_limit"] == 2.5 and "recorded" in capsys.readouterr().err


def test_a_pomdp_solve_that_stops_short_warns_once_in_the_command_s_words(capsys):
    # Tiger's gap takes hundreds of sweeps to reach 1e-9 in float64; the sweeps stop once the
    # clock (milliseconds) has moved.
    tiger_file = Path(__file__).parent / "data" / "pomdp" / "Tiger.pomdp"
    argv = ["solve", str(tiger_file), "--max-beliefs", "16", "--tol", "1e-9", "--timeout", "1e-6"]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    assert "converged False" in captured.out
    warning_lines = [line for line in captured.err.splitlines() if "warning" in line]
    assert len(warning_lines) == 1, captured.err
    assert re.search(r"pbvi reached --timeout 1e-06 s after \d+ sweeps", warning_lines[0])
    assert "certifying --tol 1e-09" in warning_lines[0] and "raise --timeout" in warning_lines[0]


POMDP_USER_ERRORS = [
    (["--algorithm", "vi"], "--algorithm vi solves MDPs; a .pomdp file takes pbvi or perseus"),
    (["--out", "alpha.csv"], "expected a file name ending in one of .alpha, .json, .npz"),
    (["--max-beliefs", "0"], "--max-beliefs is 0, expected at least 1"),
    (["--episodes", "1"], "--episodes is 1, expected at least 2"),
    (["--param", "x=1"], "--param is not an option of .pomdp files"),
    (["--discount", "1"], "--discount 1: the POMDP solvers need a discount below 1"),
    (["--timeout", "0"], "--timeout is 0, expected a positive number of seconds"),
]


@pytest.mark.parametrize(
    "extra, message", POMDP_USER_ERRORS, ids=[" ".join(extra) for extra, _ in POMDP_USER_ERRORS]
)
def test_pomdp_user_errors_are_one_line(extra, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "two.pomdp").write_text(TWO_STATE_POMDP)
    assert cli.main(["solve", "two.pomdp", *extra]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and error.startswith("jaxmdp solve: "), error
    assert message in error, error


def test_a_malformed_pomdp_file_names_the_line_and_the_entry(tmp_path, capsys):
    """A row that does not sum to 1 and an unknown name: the message names the line."""
    model = tmp_path / "bad.pomdp"
    model.write_text(TWO_STATE_POMDP.replace("1 0\n0 1", "1 0\n0 0.5"))
    assert cli.main(["solve", str(model)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "bad.pomdp, line 9: O: go-left : right sums to 0.5" in error
    model.write_text(TWO_STATE_POMDP.replace("go-right : right", "go-right : middle"))
    assert cli.main(["solve", str(model)]) == 2
    error = capsys.readouterr().err
    assert "line 13" in error and "middle" in error, error
    assert cli.main(["solve", str(tmp_path / "missing.pomdp")]) == 2
    assert "no POMDP file" in capsys.readouterr().err
    assert cli.main(["solve", "Chain", "--max-beliefs", "4"]) == 2
    assert "--max-beliefs is an option of .pomdp files" in capsys.readouterr().err
