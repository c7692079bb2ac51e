"""Shared benchmark plumbing: device and version records, compile vs steady-state timing,
and result files under bench/results (or $OUT on the GPU machine).

Every timed call goes through :func:`time_compiled`, which lowers and compiles once (reported
separately) and then times ``repeats`` calls after a warm-up, blocking on the whole output.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib.metadata
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

RESULTS_DIR = Path(__file__).resolve().parent / "results"
PACKAGES = (
    "jax",
    "jaxlib",
    "numpy",
    "chex",
    "optax",
    "pymdptoolbox",
    "mujoco",
    "mujoco-mjx",
    "brax",
    "gymnax",
    "playground",
)


def device_name() -> str:
    """e.g. 'NVIDIA H100 80GB HBM3' or 'cpu (2 cores)'."""
    device = jax.devices()[0]
    if device.platform == "cpu":
        return f"cpu ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
    return device.device_kind


def device_slug() -> str:
    kind = jax.devices()[0].device_kind.lower()
    for card in ("h100", "h200", "a100"):
        if card in kind:
            return card
    return jax.devices()[0].platform


def versions() -> dict[str, str]:
    found = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return found


def block(tree: Any) -> Any:
    return jax.tree_util.tree_map(
        lambda leaf: leaf.block_until_ready() if hasattr(leaf, "block_until_ready") else leaf, tree
    )


def time_compiled(fn: Callable, *args, repeats: int = 5, warmup: int = 1) -> dict[str, float]:
    """Compiles ``jax.jit(fn)`` for ``args`` and times it.

    Returns {"compile_s", "seconds" (median of repeats), "min_s"}. The output is blocked on in
    full, so every returned leaf must depend on the work being timed.
    """
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    for _ in range(warmup):
        block(compiled(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        block(compiled(*args))
        times.append(time.perf_counter() - start)
    times.sort()
    return {"compile_s": compile_s, "seconds": times[len(times) // 2], "min_s": times[0]}


def kernel_profile(compiled: Callable, *args, per: int = 1, top: int = 25) -> list[dict]:
    """The device kernels of one run of ``compiled(*args)`` (a GPU trace, ``jax.profiler``),
    after one untraced run: per kernel name, its launches and device microseconds divided by
    ``per`` (an env step's share, say), longest first; [] where the trace has no GPU plane."""
    import glob
    import tempfile

    from jax.profiler import ProfileData

    block(compiled(*args))
    folder = tempfile.mkdtemp()
    with jax.profiler.trace(folder):
        block(compiled(*args))
    totals: dict[str, list[float]] = {}
    for path in glob.glob(f"{folder}/**/*.xplane.pb", recursive=True):
        for plane in ProfileData.from_file(path).planes:
            if not plane.name.startswith("/device:GPU"):
                continue
            for line in plane.lines:
                if not line.name.startswith("Stream"):
                    continue
                for event in line.events:
                    total = totals.setdefault(event.name, [0, 0.0])
                    total[0] += 1
                    total[1] += event.duration_ns
    kernels = [
        {"kernel": name, "launches": count / per, "device_us": ns / 1e3 / per}
        for name, (count, ns) in totals.items()
    ]
    kernels.sort(key=lambda k: -k["device_us"])
    return kernels[:top]


@contextlib.contextmanager
def small_kernel(enabled: bool):
    """Inside: value iteration of small dense MDPs runs its loop in one kernel on a GPU
    (``enabled``, jaxmdp's default) or in XLA's while loop (the anchor), for what is traced
    inside (``jaxmdp.solvers.SMALL_KERNEL_PLATFORMS``; a jaxmdp without it has no kernel).
    A ``jax.jit`` of a function traced before keeps that program: time a new function."""
    from jaxmdp import solvers

    saved = getattr(solvers, "SMALL_KERNEL_PLATFORMS", ())
    solvers.SMALL_KERNEL_PLATFORMS = saved if enabled else ()
    try:
        yield
    finally:
        solvers.SMALL_KERNEL_PLATFORMS = saved


def time_python(fn: Callable, *args, repeats: int = 3) -> float:
    """Median wall time of a plain Python call (the anchors: pymdptoolbox, numpy)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2]


def write_result(suite: str, rows: list[dict], markdown: str, extra: dict | None = None) -> Path:
    """Writes results/<suite>-<device>.json (and a copy under $OUT when set), replacing the
    previous run of that suite on that device: the file is the latest, git keeps the history.

    ``markdown`` is this run's table for bench/RESULTS.md (see bench/render_results.py).
    """
    now = datetime.datetime.now(datetime.timezone.utc)
    payload = {
        "suite": suite,
        "date": now.isoformat(timespec="seconds"),
        "device": device_name(),
        "platform": jax.devices()[0].platform,
        "versions": versions(),
        "rows": rows,
        "markdown": markdown,
        **(extra or {}),
    }
    name = f"{suite}-{device_slug()}.json"
    targets = [RESULTS_DIR]
    if os.environ.get("OUT"):
        targets.append(Path(os.environ["OUT"]))
    for directory in targets:
        directory.mkdir(parents=True, exist_ok=True)
        (directory / name).write_text(json.dumps(payload, indent=1, default=float) + "\n")
    return RESULTS_DIR / name


def rounds_from_command_line(description: str, rounds_help: str, default: int = 3) -> int:
    """The rounds a suite of fresh-process runs is asked for: ``--rounds N`` (``default``),
    or one with ``--quick``."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--rounds", type=int, default=default, help=rounds_help)
    parser.add_argument("--quick", action="store_true", help="one round")
    args = parser.parse_args()
    return 1 if args.quick else args.rounds


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    def cell(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
