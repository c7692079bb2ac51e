"""The work behind ``jaxmdp solve``, ``jaxmdp save``, ``jaxmdp envs`` and ``jaxmdp bench``.

``jaxmdp solve`` takes a registered env name or a model file (``.npz``, the arrays of
:mod:`jaxmdp.formats`) and treats both alike: float64 unless ``--float32``, the same
progress rule (a bar on stderr from ``PROGRESS_SIZE`` state-action pairs on; a ``.pomdp``
file's from ``POMDP_PROGRESS_SIZE`` belief-state-action-observation entries), every state
listed up to ``SHOWN_STATES`` states (a grid world of at most ``SHOWN_CELLS`` cells drawn as a
grid), a summary above, and ``--out`` writing the solution as ``.npz``, ``.json`` or
``.csv``. A ``.pomdp`` file (Cassandra's format, :mod:`jaxmdp.pomdp_file`) takes the POMDP
path (:func:`solve_pomdp`): PBVI or Perseus, the certified bounds at the start belief and
their gap, ``--out`` writing the alpha vectors. Every user error is a :class:`CommandError`
naming the argument.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

ARROWS = {"up": "^", "right": ">", "down": "v", "left": "<"}
SOLVERS = {"vi": "value_iteration", "pi": "policy_iteration", "mpi": "modified_policy_iteration"}
POMDP_SOLVERS = ("pbvi", "perseus")
POMDP_OUT_SUFFIXES = ("npz", "json", "alpha")
# Defaults of the options whose meaning differs between the MDP and the POMDP path.
MDP_TOL = 1e-6
POMDP_TOL = 1e-3
POMDP_MAX_BELIEFS = 256
POMDP_MAX_ITERATIONS = 1000
BENCH_DIR = Path(__file__).resolve().parents[1] / "bench"
OUT_SUFFIXES = ("npz", "json", "csv")
# At most this many states are listed on stdout, and grid worlds of at most this many cells
# drawn as a grid; larger solutions are summarised, and --out writes every state.
SHOWN_STATES = 100
SHOWN_CELLS = 144
# The progress bar is on by default from this many state-action pairs on (both paths).
PROGRESS_SIZE = 100_000
# A .pomdp file's bar is on by default from this many entries max_beliefs S A O on (the
# successor weights of one sweep's backups: at the default 256 beliefs Hallway has 1.6e6,
# Tiger 3072).
POMDP_PROGRESS_SIZE = 1_000_000
# Loop iterations between two progress reports: sweeps (vi, pbvi, perseus), improvement steps
# (mpi, pi).
PROGRESS_EVERY = {"vi": 10, "mpi": 1, "pi": 1, "pbvi": 10, "perseus": 10}


class CommandError(Exception):
    """A user error: printed as one line without a traceback, exit status 2."""


def _parse_value(text: str) -> float | int | bool:
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError as error:
            raise CommandError(f"--param value {text!r} is not a number or true/false") from error


def _parse_params(pairs: list[str]) -> dict[str, float | int | bool]:
    params = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise CommandError(f"--param {pair!r}: expected KEY=VALUE")
        params[key] = _parse_value(value)
    return params


def make_env(name: str, overrides: dict):
    """``envs.make`` with command-line errors: unknown names and fields list the valid ones,
    an env that needs constructor arguments (``GridWorld``'s layout) or a missing optional
    dependency says so."""
    from jaxmdp import envs

    try:
        env = envs.make(name)
    except KeyError as error:
        raise CommandError(
            f"unknown env {name!r}. Registered envs: {', '.join(envs.names())}"
        ) from error
    except ImportError as error:
        raise CommandError(f"env {name!r} is not available: {error}") from error
    except (TypeError, ValueError) as error:
        raise CommandError(f"env {name!r} cannot be built from its name alone: {error}") from error
    fields = [field.name for field in dataclasses.fields(env.default_params)]
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise CommandError(
            f"{name} has no parameter {', '.join(unknown)}. Its parameters: {', '.join(fields)}"
        )
    return env, env.default_params.replace(**overrides) if overrides else env.default_params


def exact_model(env, params):
    """``env.to_mdp(params)`` as one compiled program (building it op by op compiles dozens
    of small programs), validated; op by op for an env whose model does not trace."""
    import jax

    try:
        mdp = jax.jit(env.to_mdp)(params)
    except jax.errors.JAXTypeError:  # the model reads concrete values (a Python branch)
        return env.to_mdp(params)
    return mdp.validate()


def env_model(env, params, pairs: list[str], discount: float | None):
    """The exact model of ``env`` with ``params`` (the ``--param`` overrides ``pairs``
    applied) and the ``--discount`` override."""
    if not hasattr(env, "to_mdp"):
        raise CommandError(f"{env.name} has no exact model (to_mdp); it needs a tabular env")
    from jaxmdp import InvalidMDPError

    try:
        env.validate_params(params)
        mdp = exact_model(env, params)
    except ValueError as error:  # InvalidParamsError, InvalidMDPError
        if not pairs:
            raise  # the env's own defaults: a bug, not the user's input
        raise CommandError(f"--param {' '.join(pairs)}: {error}") from error
    if discount is None:
        return mdp
    try:
        return mdp.replace(discount=np.asarray(discount, mdp.reward.dtype)).validate()
    except InvalidMDPError as error:
        raise CommandError(f"--discount {discount:g}: {error}") from error


def is_model_file(target: str) -> bool:
    """A ``solve`` target names a model file (vs a registered env) by its suffix or existence."""
    return target.endswith(".npz") or os.path.isfile(target)


def check_discount(discount: float | None) -> None:
    if discount is not None and not 0.0 <= discount <= 1.0:  # NaN fails both
        raise CommandError(f"--discount is {discount:g}, expected a number in [0, 1]")


def is_pomdp_file(target: str) -> bool:
    """A ``solve`` target is a POMDP file (Cassandra's format) by its ``.pomdp`` suffix."""
    return target.lower().endswith(".pomdp")


def check_solve_options(args: argparse.Namespace) -> None:
    """The options' own rules, checked before JAX is imported or any model is built; fills
    in the defaults that depend on the target (``--algorithm``, ``--tol``)."""
    check_discount(args.discount)
    pomdp = is_pomdp_file(args.env)
    if args.algorithm is None:
        args.algorithm = "pbvi" if pomdp else "vi"
    if pomdp and args.algorithm not in POMDP_SOLVERS:
        raise CommandError(
            f"--algorithm {args.algorithm} solves MDPs; a .pomdp file takes "
            + " or ".join(POMDP_SOLVERS)
        )
    if not pomdp and args.algorithm in POMDP_SOLVERS:
        raise CommandError(
            f"--algorithm {args.algorithm} solves .pomdp files; {args.env} takes vi, pi or mpi"
        )
    if args.tol is None:
        args.tol = POMDP_TOL if pomdp else MDP_TOL
    if not np.isfinite(args.tol) or args.tol <= 0:
        raise CommandError(f"--tol is {args.tol:g}, expected a positive number")
    if args.max_iterations is not None and args.max_iterations < 1:
        raise CommandError(f"--max-iterations is {args.max_iterations}, expected at least 1")
    for option, value, least in (
        ("--max-beliefs", getattr(args, "max_beliefs", None), 1),
        ("--episodes", getattr(args, "episodes", None), 2),
    ):
        if value is None:
            continue
        if not pomdp:
            raise CommandError(f"{option} is an option of .pomdp files; {args.env} is an MDP")
        if value < least:
            raise CommandError(f"{option} is {value}, expected at least {least}")
    timeout = getattr(args, "timeout", None)
    if timeout is not None:
        if not pomdp:
            raise CommandError(f"--timeout is an option of .pomdp files; {args.env} is an MDP")
        if not np.isfinite(timeout) or timeout <= 0:
            raise CommandError(f"--timeout is {timeout:g}, expected a positive number of seconds")
    if args.out is not None:
        check_output_path("--out", args.out, POMDP_OUT_SUFFIXES if pomdp else OUT_SUFFIXES)
    if args.plot is not None:
        from matplotlib.backend_bases import FigureCanvasBase

        check_output_path("--plot", args.plot, FigureCanvasBase.get_supported_filetypes())


def check_output_path(option: str, path: str, suffixes) -> None:
    """``path`` ends in one of ``suffixes`` and its folder exists."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in suffixes:
        raise CommandError(
            f"{option} {path!r}: expected a file name ending in one of "
            + ", ".join(f".{name}" for name in sorted(suffixes))
        )
    folder = Path(path).parent
    if not folder.is_dir():
        raise CommandError(f"{option} {path!r}: the folder {str(folder)!r} does not exist")


@contextlib.contextmanager
def command_body(float32: bool):
    """The context of a command's work, entered once its options are checked (so option
    errors import no JAX): float64 unless ``float32``, and compile notes on
    (:func:`jaxmdp.progress.compile_notes`). Not global switches: in-process callers (tests,
    notebooks) keep their settings."""
    import jax

    from jaxmdp import progress

    with progress.compile_notes(), contextlib.nullcontext() if float32 else jax.enable_x64(True):
        yield


def solve(args: argparse.Namespace) -> int:
    """``jaxmdp solve ENV|MODEL``: the registered env's exact model or the model file, solved
    and reported the same way on both paths."""
    check_solve_options(args)
    if is_pomdp_file(args.env):
        for option, given in (("--param", args.param), ("--plot", args.plot)):
            if given:
                raise CommandError(f"{option} is not an option of .pomdp files")
        with command_body(args.float32):
            return solve_pomdp(args)
    if is_model_file(args.env):
        if args.param:
            raise CommandError("--param sets env parameters; a model file has none")
        if args.plot:
            raise CommandError("--plot draws registered grid worlds; use --out for a model file")
        with command_body(args.float32):
            return report(args, load_model(args.env, args.discount))
    with command_body(args.float32):
        env, params = make_env(args.env, _parse_params(args.param))
        if args.plot and not hasattr(env, "grid_values"):
            raise CommandError(f"--plot draws grid worlds; {args.env} is not one (use --out)")
        mdp = env_model(env, params, args.param, args.discount)
        return report(args, mdp, env, params)


def load_model(path: str, discount: float | None):
    """``formats.load`` with command-line errors (a missing, unreadable or malformed file)."""
    from jaxmdp import InvalidMDPError, formats

    if not os.path.isfile(path):
        raise CommandError(f"no model file {path!r}")
    try:
        return formats.load(path, discount=discount)
    except InvalidMDPError as error:
        raise CommandError(str(error)) from error
    except (ValueError, OSError, EOFError) as error:
        raise CommandError(f"{path}: not a readable model file ({error})") from error


def report(args: argparse.Namespace, mdp, env=None, params=None) -> int:
    """Solves ``mdp`` with the options of ``args`` and prints the result: a header line
    (sizes, iterations, residual, error bound, converged), then every state (a small grid
    world as a grid) or a summary; writes ``--out`` and ``--plot``."""
    progress = args.progress
    if progress is None:
        progress = mdp.num_states * mdp.num_actions >= PROGRESS_SIZE
    from jaxmdp import InvalidMDPError

    try:
        solution = run_solver(mdp, args.algorithm, args.tol, args.max_iterations, progress)
    except InvalidMDPError as error:  # a rule of the solver, e.g. discount 1 needs terminals
        given = args.env if args.discount is None else f"--discount {args.discount:g}"
        raise CommandError(f"{given}: {error}") from error
    print(header_line(args.env, mdp, args.algorithm, solution))
    values, policy = np.asarray(solution.values), np.asarray(solution.policy)
    if hasattr(env, "grid_values") and np.prod(env.shape) <= SHOWN_CELLS:
        print(format_grid(env, values, policy, params))
    elif mdp.num_states <= SHOWN_STATES:
        for state in range(mdp.num_states):
            action = action_label(env, policy[state])
            print(f"  state {state:4d}  value {values[state]:14.8f}  action {action}")
    else:
        print(summarise(mdp, values, policy, env))
        if args.out is None:
            print("  every state's value and action: --out FILE (.npz, .json or .csv)")
    if args.out is not None:
        try:
            write_solution(args.out, solution, args.algorithm)
        except OSError as error:
            raise CommandError(f"--out {args.out!r}: {error.strerror or error}") from error
        print(f"solution written to {args.out}")
    if args.plot is not None:
        from jaxmdp import plot

        figure = plot.grid(env, values, policy, params=params)
        try:
            figure.savefig(args.plot, dpi=120, bbox_inches="tight")
        except OSError as error:
            raise CommandError(f"--plot {args.plot!r}: {error.strerror or error}") from error
        print(f"picture saved to {args.plot}")
    return 0


def load_pomdp(path: str, discount: float | None):
    """``pomdp_file.load`` with command-line errors (a missing file, a line that breaks the
    format: the parser's message names the line); the ``--discount`` override applied."""
    from jaxmdp import pomdp_file
    from jaxmdp.pomdp import InvalidPOMDPError

    if not os.path.isfile(path):
        raise CommandError(f"no POMDP file {path!r}")
    try:
        loaded = pomdp_file.load(path)
    except InvalidPOMDPError as error:  # POMDPFileError names the line
        raise CommandError(str(error)) from error
    except (ValueError, OSError, UnicodeDecodeError) as error:
        raise CommandError(f"{path}: not a readable POMDP file ({error})") from error
    if discount is None:
        return loaded
    pomdp = loaded.pomdp
    mdp = pomdp.mdp.replace(discount=np.asarray(discount, pomdp.mdp.reward.dtype))
    changed = pomdp.replace(mdp=mdp)
    try:
        changed.validate()
    except InvalidPOMDPError as error:
        raise CommandError(f"--discount {discount:g}: {error}") from error
    return dataclasses.replace(loaded, pomdp=changed)


def solve_pomdp(args: argparse.Namespace) -> int:
    """``jaxmdp solve FILE.pomdp``: PBVI or Perseus to ``--tol`` (the gap at the start
    belief), then a header line (sizes, sweeps, backups, converged), the bounds and their
    gap, the policy's first action, the simulated value with ``--episodes``; ``--out``
    writes the alpha vectors."""
    import jax

    from jaxmdp import pomdp_solvers

    loaded = load_pomdp(args.env, args.discount)
    pomdp = loaded.pomdp
    if float(pomdp.mdp.discount) >= 1.0:
        given = args.env if args.discount is None else f"--discount {args.discount:g}"
        raise CommandError(f"{given}: the POMDP solvers need a discount below 1")
    solver = getattr(pomdp_solvers, args.algorithm)
    options = {
        "tol": args.tol,
        "max_beliefs": args.max_beliefs or POMDP_MAX_BELIEFS,
        "max_iterations": args.max_iterations or POMDP_MAX_ITERATIONS,
    }
    show_progress = args.progress
    if show_progress is None:
        entries = pomdp.num_states * pomdp.num_actions * pomdp.num_observations
        show_progress = options["max_beliefs"] * entries >= POMDP_PROGRESS_SIZE
    if show_progress:
        options["progress_every"] = PROGRESS_EVERY[args.algorithm]
    if args.timeout is not None:
        options["time_limit"] = args.timeout
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            solution = solver(pomdp, **options)
    except ValueError as error:  # a rule of the solvers (every action available, ...)
        raise CommandError(f"{args.env}: {error}") from error
    for warning in caught:  # the solver's, in the command's words
        warnings.warn(in_command_words(str(warning.message)), warning.category, stacklevel=2)
    explained = any(issubclass(warning.category, RuntimeWarning) for warning in caught)
    lower, upper = float(solution.lower), float(solution.upper)
    print(
        f"{args.env}: S={pomdp.num_states}, A={pomdp.num_actions}, O={pomdp.num_observations}, "
        f"discount={float(pomdp.mdp.discount):g}, {args.algorithm}: "
        f"{int(solution.iterations)} sweeps, {int(solution.backups)} backups, "
        f"{int(jax.numpy.sum(solution.belief_mask))} beliefs, converged "
        f"{bool(solution.converged)}"
    )
    print(f"  lower bound {lower:.6g}  (the value of the returned policy, certified)")
    print(f"  upper bound {upper:.6g}")
    print(f"  gap         {upper - lower:.3g}  (target --tol {args.tol:g})")
    controller = solution.policy
    first = int(controller.act(controller.start(pomdp.initial_belief)))
    print(f"  first action at the start belief: {loaded.actions[first]}")
    if args.episodes is not None:
        evaluation = pomdp_solvers.evaluate_policy(
            pomdp, controller, jax.random.PRNGKey(0), num_episodes=args.episodes
        )
        print(
            f"  simulated   {float(evaluation.mean):.6g}  95% interval "
            f"[{float(evaluation.low):.6g}, {float(evaluation.high):.6g}], "
            f"{args.episodes} episodes"
        )
    if not bool(solution.converged) and not explained:  # the solver's warning says why
        warnings.warn(
            f"the gap {upper - lower:.3g} is wider than --tol {args.tol:g} after "
            f"{int(solution.iterations)} sweeps (raise --max-iterations, --max-beliefs or "
            "--timeout)",
            stacklevel=2,
        )
    if args.out is not None:
        try:
            write_alpha_vectors(args.out, solution, loaded)
        except OSError as error:
            raise CommandError(f"--out {args.out!r}: {error.strerror or error}") from error
        print(f"alpha vectors written to {args.out}")
    return 0


# The point-based solvers' argument names in their warnings, and the command's options.
COMMAND_WORDS = (
    ("time_limit=", "--timeout "),
    ("raise time_limit", "raise --timeout"),
    ("max_iterations=", "--max-iterations "),
    ("raise max_iterations or max_beliefs", "raise --max-iterations or --max-beliefs"),
    ("tol=", "--tol "),
    (" or jax.config.update('jax_enable_x64', True)", " or leave out --float32"),
)


def in_command_words(message: str) -> str:
    """A point-based solver's warning with the command's option names for its arguments."""
    for name, option in COMMAND_WORDS:
        message = message.replace(name, option)
    return message


def certified_vectors(solution) -> tuple[np.ndarray, np.ndarray]:
    """The certified alpha vectors of a point-based solution: the controller's node values
    (``[N, S]``, every one the value of an actual plan, so ``max_n b . alpha[n] <= V*(b)``
    at every belief) and their first actions ``[N]``, the nodes in use only."""
    controller = solution.policy
    mask = np.asarray(controller.mask, bool)
    return (
        np.asarray(controller.node_values, float)[mask],
        np.asarray(controller.action, np.int64)[mask],
    )


def write_alpha_vectors(path: str, solution, loaded) -> None:
    """The alpha vectors of ``solution`` by the suffix of ``path``:

    - ``.alpha``: pomdp-solve's alpha file (per vector, its action's index on one line,
      the S values on the next, a blank line), the certified vectors;
    - ``.npz`` / ``.json``: ``alpha [N, S]`` and ``action [N]`` (the certified vectors),
      ``sweep_alpha [K, S]`` and ``sweep_action [K]`` (the last sweep's vectors), the
      controller's ``successor [N, O]``, ``lower``, ``upper``, ``gap``, ``converged``, and
      (``.json``) the state, action and observation names.
    """
    alpha, action = certified_vectors(solution)
    suffix = Path(path).suffix.lower()
    if suffix == ".alpha":
        with open(path, "w") as file:
            for vector, first in zip(alpha, action, strict=True):
                file.write(f"{int(first)}\n")
                file.write(" ".join(repr(float(value)) for value in vector) + "\n\n")
        return
    controller = solution.policy
    mask = np.asarray(controller.mask, bool)
    renumber = np.cumsum(mask) - 1  # node index among the nodes in use
    sweep_mask = np.asarray(solution.mask, bool)
    arrays = {
        "alpha": alpha,
        "action": action,
        "successor": renumber[np.asarray(controller.successor)[mask]].astype(np.int64),
        "sweep_alpha": np.asarray(solution.alpha, float)[sweep_mask],
        "sweep_action": np.asarray(solution.action, np.int64)[sweep_mask],
    }
    summary = {
        "lower": float(solution.lower),
        "upper": float(solution.upper),
        "gap": float(solution.gap),
        "converged": bool(solution.converged),
        "sweeps": int(solution.iterations),
    }
    if suffix == ".npz":
        with open(path, "wb") as file:
            np.savez(file, **arrays, **{k: np.asarray(v) for k, v in summary.items()})
    else:
        names = {
            "states": list(loaded.states),
            "actions": list(loaded.actions),
            "observations": list(loaded.observations),
        }
        with open(path, "w") as file:
            json.dump({**summary, **names, **{k: v.tolist() for k, v in arrays.items()}}, file)


def header_line(target: str, mdp, algorithm: str, solution) -> str:
    """``TARGET: S=.., A=.., discount=.., SOLVER: N iterations, residual .., error bound ..,
    converged ..`` (the error bound where the Solution carries one)."""
    bound = getattr(solution, "error_bound", None)
    certificate = "" if bound is None else f", error bound {float(bound):.2e}"
    return (
        f"{target}: S={mdp.num_states}, A={mdp.num_actions}, "
        f"discount={float(mdp.discount):g}, {SOLVERS[algorithm]}: "
        f"{int(solution.iterations)} iterations, residual {float(solution.residual):.2e}"
        f"{certificate}, converged {bool(solution.converged)}"
    )


def action_label(env, action: int) -> str:
    """The env's name of ``action`` (a grid world's arrow direction), else its index."""
    from jaxmdp.envs import gridworld

    names = getattr(env, "ACTION_NAMES", None) or getattr(env, "action_names", None)
    if names is None and hasattr(env, "grid_values"):
        names = gridworld.ACTION_NAMES
    return str(names[int(action)]) if names else str(int(action))


def summarise(mdp, values: np.ndarray, policy: np.ndarray, env=None) -> str:
    """Two lines for a large solution: its size (a grid world's shape), the value range, and
    the value at the start state (or the start distribution's mean value).

    Args:
      values: [S] state values.
      policy: [S] int actions.
    """
    is_grid = hasattr(env, "grid_values")
    size = f"{mdp.num_states} states"
    if is_grid:
        size += " ({} x {} grid)".format(*env.shape)
    initial = np.asarray(mdp.initial)
    starts = np.flatnonzero(initial)
    if starts.size == 1:
        start = int(starts[0])
        cell = " (row {}, col {})".format(*env.cells[start]) if is_grid else ""
        at_start = (
            f"start state {start}{cell}: value {values[start]:.8g}, "
            f"action {action_label(env, policy[start])}"
        )
    else:
        at_start = f"mean value over the start distribution {float(initial @ values):.8g}"
    return f"  {size}, values from {values.min():.8g} to {values.max():.8g}\n  {at_start}"


def run_solver(mdp, algorithm: str, tol: float, max_iterations: int | None, progress: bool):
    """Runs the named solver to ``tol``; with ``progress`` it draws a tqdm bar on stderr
    (the solvers' ``progress_every``: the same solve, reported as it runs)."""
    import jaxmdp

    options = {} if max_iterations is None else {"max_iterations": max_iterations}
    if progress:
        options["progress_every"] = PROGRESS_EVERY[algorithm]
    solver = getattr(jaxmdp, SOLVERS[algorithm])
    return solver(mdp, tol=tol, **options)


def write_solution(path: str, solution, algorithm: str) -> None:
    """``values [S]``, ``policy [S]``, ``iterations``, ``converged``, ``residual`` (and
    ``error_bound`` where the Solution has one; the ``.npz`` also ``q_values [S, A]``) as
    ``.npz``, ``.json`` or ``.csv`` (by the suffix)."""
    summary = {
        "algorithm": SOLVERS[algorithm],
        "iterations": int(solution.iterations),
        "residual": float(solution.residual),
        "converged": bool(solution.converged),
    }
    if getattr(solution, "error_bound", None) is not None:
        summary["error_bound"] = float(solution.error_bound)
    values = np.asarray(solution.values, dtype=float)
    policy = np.asarray(solution.policy, dtype=np.int64)
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        with open(path, "wb") as file:
            np.savez(
                file,
                values=values,
                policy=policy,
                q_values=np.asarray(solution.q_values),
                **{k: np.asarray(v) for k, v in summary.items()},
            )
    elif suffix == ".json":
        with open(path, "w") as file:
            json.dump({**summary, "values": values.tolist(), "policy": policy.tolist()}, file)
    elif suffix == ".csv":
        with open(path, "w") as file:
            file.write("# " + " ".join(f"{k}={v}" for k, v in summary.items()) + "\n")
            file.write("state,value,policy\n")
            for state, (value, action) in enumerate(zip(values, policy, strict=True)):
                file.write(f"{state},{float(value)!r},{int(action)}\n")
    else:
        raise CommandError(f"--out {path!r}: expected a .npz, .json or .csv file name")


def save(args: argparse.Namespace) -> int:
    """``jaxmdp save ENV model.npz``: a registered tabular env's exact model to a file, in
    float64 (``jaxmdp solve`` reads it back at its own precision)."""
    check_discount(args.discount)
    check_output_path("the model file", args.out, ("npz",))
    with command_body(float32=False):
        env, params = make_env(args.env, _parse_params(args.param))
        mdp = env_model(env, params, args.param, args.discount)
        from jaxmdp import formats

        try:
            formats.save(mdp, args.out)
        except OSError as error:
            raise CommandError(f"the model file {args.out!r}: {error.strerror or error}") from error
    print(f"{args.env}: S={mdp.num_states}, A={mdp.num_actions} written to {args.out}")
    return 0


def format_grid(env, values: np.ndarray, policy: np.ndarray, params=None) -> str:
    """Values and arrow policy of a grid world, top row first; walls ``#``; a terminal cell
    shows its reward on entering with ``*``, as Russell & Norvig's Figure 17.3 prints the
    +1 / -1 cells (its value is 0: nothing follows a terminal state). ``params`` gives the
    terminal rewards (default ``env.default_params``).

    Args:
      values: [S] state values.
      policy: [S] int actions.
    """
    from jaxmdp.envs import gridworld

    params = env.default_params if params is None else params
    rewards = np.asarray(params.terminal_rewards, dtype=float).reshape(-1)
    kind = np.asarray(env.grid_values(np.asarray(env.terminal_kind, float)))
    value_grid = np.asarray(env.grid_values(np.asarray(values)))
    action_grid = np.asarray(env.grid_values(np.asarray(policy).astype(float)))
    lines = []
    for row in range(value_grid.shape[0]):
        cells = []
        for col in range(value_grid.shape[1]):
            if np.isnan(value_grid[row, col]):
                cells.append(f"{'#':>11s}")
            elif kind[row, col] >= 0:
                cells.append(f"{rewards[int(kind[row, col])]:>+9.4g} *")
            else:
                arrow = ARROWS[gridworld.ACTION_NAMES[int(action_grid[row, col])]]
                cells.append(f"{value_grid[row, col]:9.4f} {arrow}")
        lines.append(" ".join(cells))
    return "\n".join(lines)


def device_line() -> str:
    """``device: cpu (1 device: TFRT_CPU_0)``: where JAX runs, for the commands' first line."""
    import jax

    devices = jax.devices()
    count = f"{len(devices)} device{'s' if len(devices) > 1 else ''}"
    return f"device: {devices[0].platform} ({count}: {devices[0].device_kind})"


def list_envs() -> int:
    from jaxmdp import envs

    print(device_line())

    for name in envs.names():
        probe = name.replace("{size}", "4") if "{" in name else name
        try:
            env = envs.make(probe)
        except Exception as error:  # an optional dependency (e.g. MuJoCo) may be missing
            print(f"{name:28s} (unavailable: {error})")
            continue
        params = env.default_params
        shown = ", ".join(
            f"{field.name}={_short(getattr(params, field.name))}"
            for field in dataclasses.fields(params)
        )
        print(f"{name:28s} {shown}")
    return 0


def _short(value) -> str:
    array = np.asarray(value)
    if array.ndim == 0:
        return f"{array.item():g}" if array.dtype.kind == "f" else str(array.item())
    return f"array{list(array.shape)}"


def find_bench_dir(candidates: list[Path] | None = None) -> Path:
    """The ``bench/`` folder of a source checkout: next to the installed package (an
    editable install), else ``./bench`` (a checkout used with a wheel install). The scripts
    are not part of the wheel; CommandError says so when neither holds them."""
    if candidates is None:
        candidates = [BENCH_DIR, Path.cwd() / "bench"]
    for folder in candidates:
        if (folder / "render_results.py").is_file() and any(folder.glob("bench_*.py")):
            return folder
    searched = ", ".join(str(folder) for folder in candidates)
    raise CommandError(
        "the benchmark scripts ship only with the source checkout, not with the installed "
        f"package (looked in {searched}); clone the repository and run `jaxmdp bench` from "
        "its root"
    )


def bench(suite: str | None, quick: bool) -> int:
    """Runs the bench scripts (all, or ``bench_<suite>.py``), then renders RESULTS.md.
    Returns the first non-zero exit status of a script, else 0; an unknown suite or missing
    scripts raise CommandError (exit status 2)."""
    folder = find_bench_dir()
    scripts = sorted(folder.glob("bench_*.py"))
    if suite is not None:
        scripts = [path for path in scripts if path.stem == f"bench_{suite}"]
        if not scripts:
            valid = ", ".join(
                p.stem.removeprefix("bench_") for p in sorted(folder.glob("bench_*.py"))
            )
            raise CommandError(f"unknown bench suite {suite!r}. Suites: {valid}")
    status = 0
    for script in scripts:
        print(f"== {script.name} ==", flush=True)
        command = [sys.executable, str(script)] + (["--quick"] if quick else [])
        status = status or subprocess.call(command)
    rendered = subprocess.call([sys.executable, str(folder / "render_results.py")])
    return status or rendered
