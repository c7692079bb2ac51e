"""The ``jaxmdp`` command: ``demo``, ``solve`` (an env, a model file or a ``.pomdp`` file),
``save``, ``envs`` and ``bench``.

Run ``jaxmdp COMMAND --help`` for each command's options. This module imports neither JAX
nor the commands' modules until a command runs, so ``--help`` and option errors are quick.

Errors: a user error (a bad option value, an unknown env, an unreadable model file) prints
one line naming the argument, ``jaxmdp solve: --discount is 1.5, expected a number in
[0, 1]``, and exits with status 2; a warning prints as one ``jaxmdp solve: warning: ...``
line; anything else (a bug) prints one ``internal error`` line and exits with status 1
(``JAXMDP_TRACEBACK=1`` shows its traceback instead).

The command keeps JAX's persistent compilation cache in ``$XDG_CACHE_HOME/jaxmdp/jax``
(``~/.cache/jaxmdp/jax`` without XDG_CACHE_HOME), every compiled program included, so a
second run skips the compiles of the first; ``JAXMDP_NO_COMPILATION_CACHE=1`` turns it off,
and a cache folder of one's own (``JAX_COMPILATION_CACHE_DIR``) is kept. The folder may be
deleted at any time. Only the command itself (``main()`` reading ``sys.argv``) turns the
cache on; ``main([...])`` called from Python leaves JAX's configuration as it was.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

CACHE_OFF_VARIABLE = "JAXMDP_NO_COMPILATION_CACHE"
TRACEBACK_VARIABLE = "JAXMDP_TRACEBACK"
NOT_SET = ("", "0", "false", "off", "no")


def _demo(args: argparse.Namespace) -> int:
    from jaxmdp import demo

    return demo.run(out=args.out, quick=args.quick)


def _solve(args: argparse.Namespace) -> int:
    from jaxmdp import solve_command

    return solve_command.solve(args)


def _save(args: argparse.Namespace) -> int:
    from jaxmdp import solve_command

    return solve_command.save(args)


def _envs(args: argparse.Namespace) -> int:
    from jaxmdp import solve_command

    return solve_command.list_envs()


def _bench(args: argparse.Namespace) -> int:
    from jaxmdp import solve_command

    return solve_command.bench(args.suite, quick=args.quick)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxmdp",
        description="JAX-vectorized MDP environments, solvers, learners and policy gradients.",
        epilog="Compiled programs are cached in $XDG_CACHE_HOME/jaxmdp/jax (default "
        f"~/.cache/jaxmdp/jax); {CACHE_OFF_VARIABLE}=1 turns the cache off. A user error "
        "exits with status 2 and one line naming the argument.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = commands.add_parser("demo", help="the guided tour (what `make demo` runs)")
    demo.add_argument(
        "--out", default="demo-output", help="folder for the PNGs (default %(default)s)"
    )
    demo.add_argument("--quick", action="store_true", help="smaller sizes, for tests")
    demo.set_defaults(handler=_demo)

    solve = commands.add_parser(
        "solve",
        help="solve a registered tabular environment, a model file or a .pomdp file",
        description="Solves a registered tabular env's exact model or a model file, in "
        "float64 unless --float32. Up to 100 states are listed (small grid worlds drawn as "
        "a grid); larger solutions are summarised (grid shape, value range, start state) and "
        "--out writes every state's value and action. A .pomdp file (Cassandra's format) is "
        "solved by point-based value iteration: the certified lower and upper bounds at the "
        "start belief and their gap are printed, and --out writes the alpha vectors.",
    )
    solve.add_argument(
        "env",
        help="a registered environment name (see `jaxmdp envs`), a model file (.npz with "
        "transition/reward/discount, next_state/prob/reward or P/R; see jaxmdp.formats) or a "
        "POMDP file (.pomdp)",
    )
    solve.add_argument(
        "--algorithm",
        choices=("vi", "pi", "mpi", "pbvi", "perseus"),
        default=None,
        help="vi, pi, mpi for an MDP (default vi); pbvi, perseus for a .pomdp file (default pbvi)",
    )
    solve.add_argument("--discount", type=float, default=None, help="override the discount")
    solve.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an EnvParams field (repeatable), e.g. --param success_prob=0.9",
    )
    solve.add_argument(
        "--plot", default=None, metavar="FILE", help="grid worlds: save a value/policy picture"
    )
    solve.add_argument(
        "--tol",
        type=float,
        default=None,
        help="target ||V - V*||_inf (default 1e-6); for a .pomdp file the target gap between "
        "the bounds at the start belief (default 1e-3)",
    )
    solve.add_argument(
        "--max-iterations",
        type=int,
        default=None,
        help="solver iteration cap (a .pomdp file: sweeps, default 1000)",
    )
    solve.add_argument(
        "--max-beliefs",
        type=int,
        default=None,
        help=".pomdp files: the belief set's and the alpha set's capacity (default 256)",
    )
    solve.add_argument(
        "--timeout",
        type=float,
        default=None,
        help=".pomdp files: seconds of solving (compiling not counted), then the bounds "
        "reached are certified and printed (default: no limit)",
    )
    solve.add_argument(
        "--episodes",
        type=int,
        default=None,
        help=".pomdp files: also simulate the policy this many episodes (value with a 95%% "
        "interval)",
    )
    solve.add_argument(
        "--out",
        default=None,
        metavar="FILE",
        help="write every state's value and action, iterations, converged (.npz, .json or "
        ".csv; .npz also q_values); a .pomdp file: the alpha vectors and their actions "
        "(.npz, .json, or .alpha as pomdp-solve writes them)",
    )
    solve.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the solver's progress bar on stderr (default: on when S*A >= 1e5; a .pomdp "
        "file: when max-beliefs*S*A*O >= 1e6)",
    )
    solve.add_argument("--float32", action="store_true", help="solve in float32 (default float64)")
    solve.set_defaults(handler=_solve)

    save = commands.add_parser("save", help="write a registered env's exact model to a .npz")
    save.add_argument("env", help="a registered tabular environment name")
    save.add_argument("out", help="the model file to write (.npz)")
    save.add_argument("--discount", type=float, default=None, help="override the discount")
    save.add_argument(
        "--param", action="append", default=[], metavar="KEY=VALUE", help="override a field"
    )
    save.set_defaults(handler=_save)

    envs = commands.add_parser("envs", help="list the registered environments and parameters")
    envs.set_defaults(handler=_envs)

    bench = commands.add_parser("bench", help="run the bench/ scripts and print RESULTS.md")
    bench.add_argument("--suite", default=None, help="one suite, e.g. solvers, envs, learning")
    bench.add_argument("--quick", action="store_true", help="small sizes")
    bench.set_defaults(handler=_bench)
    return parser


def is_set(variable: str) -> bool:
    """The environment variable is set to anything but empty, ``0``, ``false``, ``off``, ``no``."""
    return os.environ.get(variable, "").strip().lower() not in NOT_SET


def compilation_cache_dir() -> Path | None:
    """The folder of the command's persistent compilation cache,
    ``$XDG_CACHE_HOME/jaxmdp/jax`` (``~/.cache/jaxmdp/jax``); None when
    ``JAXMDP_NO_COMPILATION_CACHE`` is set (``1``, ``true``, ...)."""
    if is_set(CACHE_OFF_VARIABLE):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxmdp" / "jax"


def enable_compilation_cache() -> Path | None:
    """Turns JAX's persistent compilation cache on in :func:`compilation_cache_dir` for every
    compiled program (not only those that took a second), unless it is off or a folder is
    already set (``JAX_COMPILATION_CACHE_DIR``). Before JAX is imported this only sets JAX's
    environment variables, so a command that fails on its options never imports JAX.
    Returns the folder in use, None when the cache is off."""
    folder = compilation_cache_dir()
    if folder is None:
        return None
    if "jax" not in sys.modules:
        folder = Path(os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(folder)))
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
        return folder
    import jax

    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


def one_line(text: object) -> str:
    """``text`` with its line breaks and runs of spaces folded into single spaces."""
    return " ".join(str(text).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command ``argv`` (default ``sys.argv[1:]``, which also turns the compilation
    cache on); returns its exit status: 0, 2 for a user error, 1 for an internal error, 130
    when interrupted. Errors and warnings print as one line each on stderr."""
    args = build_parser().parse_args(argv)
    if argv is None and args.command != "bench":  # bench starts the scripts' own processes
        enable_compilation_cache()
    from jaxmdp.solve_command import CommandError

    prefix = f"jaxmdp {args.command}"

    def show_warning(message, category, filename, lineno, file=None, line=None):
        print(f"{prefix}: warning: {one_line(message)}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show_warning
        try:
            return int(args.handler(args) or 0)
        except CommandError as error:
            print(f"{prefix}: {one_line(error)}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{prefix}: interrupted", file=sys.stderr)
            return 130
        except Exception as error:
            if is_set(TRACEBACK_VARIABLE):
                raise
            print(
                f"{prefix}: internal error: {type(error).__name__}: {one_line(error)} (a bug "
                f"in jaxmdp: rerun with {TRACEBACK_VARIABLE}=1 for the traceback and report it)",
                file=sys.stderr,
            )
            return 1


if __name__ == "__main__":
    sys.exit(main())
