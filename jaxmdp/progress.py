"""Progress bars for long jitted loops, fed by ``jax.debug.callback``.

:func:`scan` is ``jax.lax.scan`` (and :func:`while_loop` is ``jax.lax.while_loop``, the
solvers' ``progress_every=``) plus a report every ``every`` iterations (off when ``every``
is None, the default everywhere in jaxmdp); :func:`counter` reports a count a loop keeps
itself (the point-based POMDP solvers' sweeps, counted across their nested loops). Under
``jit`` the callback runs on the host while the device keeps going (unordered effects), so a
bar costs one host round trip per report, not per step.

Under ``vmap`` (or a sweep) a batch makes ONE report per reporting step for the whole batch,
and one bar, not one per member: the report is a ``custom_vmap`` whose batching rule reports
the members' LARGEST iteration count (and largest cap) once. A scan's counter is the same for
every member. A vmapped while loop runs until its last member stops, so the largest count is
the batched loop's own iteration: the batch reports at ``every``, ``2 every``, ... up to the
largest member's count, then once as ``update(done, done)`` with that count.

The host side is a :class:`Reporter`: :class:`TqdmReporter` (the default) draws a ``tqdm``
bar, any object with ``update(done, total)`` works (tests count the calls). A bar opens on the
first report of a run and closes when ``done == total``, so a jitted function called again
draws a fresh bar.

Compile notes: a first call of a jitted function sits silent while JAX traces it and XLA
compiles it. :func:`show_compile_notes` (or the :func:`compile_notes` context) prints one
line, ``compiling <function> ...``, to stderr when one function's tracing, lowering and XLA
compile have gone on for more than ``after`` seconds (1 by default), so short compiles and
cached calls print nothing. It listens to JAX's monitoring events
(``jax.monitoring.register_scalar_listener`` for the start of each stage,
``register_event_duration_secs_listener`` for its end; a JAX without scalar listeners prints
no notes). Off by default in library calls; the ``jaxmdp`` command turns it on (``solve``,
``save`` and ``demo``).
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, Protocol, TextIO

import jax
import jax.numpy as jnp
from jax import custom_batching


class Reporter(Protocol):
    """Receives ``update(done, total)`` on the host: ``done`` iterations out of ``total``."""

    def update(self, done: int, total: int) -> None: ...


class TqdmReporter:
    """A tqdm bar per run; ``tqdm_kwargs`` go to ``tqdm.tqdm`` (``desc``, ``file``, ...)."""

    def __init__(self, **tqdm_kwargs: Any):
        self.tqdm_kwargs = tqdm_kwargs
        self.bar = None

    def update(self, done: int, total: int) -> None:
        from tqdm.auto import tqdm

        if self.bar is None or done < self.bar.n:
            if self.bar is not None:
                self.bar.close()
            self.bar = tqdm(total=total, **self.tqdm_kwargs)
        if total != self.bar.total:  # a while loop's last report: it stopped early
            self.bar.total = total
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.bar.close()
            self.bar = None


def _reporting(
    report: Callable[[jax.Array, jax.Array], None],
    due: Callable[[jax.Array, jax.Array], jax.Array] | None = None,
) -> Callable[[jax.Array, jax.Array], None]:
    """``(done [] int32, total [] int32) -> None`` that calls ``report(done, total)`` on the
    host when ``due(done, total)`` (always when ``due`` is None).

    Under ``vmap`` it reports ONCE for the batch, for the members' largest ``done`` and
    ``total`` (a plain callback would report per member, and a batched ``due`` would turn
    its ``cond`` into a ``select`` that reports at every iteration).
    """

    @custom_batching.custom_vmap
    def report_when_due(done, total):
        if due is None:
            jax.debug.callback(report, done, total)
        else:
            jax.lax.cond(
                due(done, total),
                lambda: jax.debug.callback(report, done, total),
                lambda: None,
            )
        return ()

    @report_when_due.def_vmap
    def once_for_the_batch(axis_size, in_batched, done, total):
        largest = [
            jnp.max(value, axis=0) if batched else value
            for value, batched in zip((done, total), in_batched, strict=True)
        ]
        return report_when_due(*largest), ()

    def report_if_due(done: jax.Array, total: Any) -> None:
        report_when_due(done, jnp.asarray(total, jnp.int32))

    return report_if_due


def scan(
    body: Callable[[Any, Any], tuple[Any, Any]],
    init: Any,
    xs: Any = None,
    *,
    length: int | None = None,
    every: int | None = None,
    reporter: Reporter | None = None,
    desc: str | None = None,
    unroll: int = 1,
) -> tuple[Any, Any]:
    """``jax.lax.scan(body, init, xs, length)`` that reports progress every ``every`` steps.

    Args:
      body, init, xs, length, unroll: as for ``jax.lax.scan``.
      every: report after iterations every, 2 every, ..., and after the last; None: no
        reports (plain ``lax.scan``).
      reporter: host-side receiver; defaults to a :class:`TqdmReporter` with ``desc``.
      desc: the bar's label.

    Returns:
      ``(final carry, stacked outputs)`` exactly as ``lax.scan``.
    """
    if every is None:
        return jax.lax.scan(body, init, xs, length=length, unroll=unroll)
    if every < 1:
        raise ValueError(f"every is {every}, expected a positive number of iterations or None")
    if length is None:
        length = jax.tree_util.tree_leaves(xs)[0].shape[0]
    total = int(length)
    if reporter is None:
        reporter = TqdmReporter(desc=desc)

    report = _reporting(
        lambda done, _: reporter.update(int(done), total),
        lambda done, _: (done % every == 0) | (done == total),
    )

    def counted_body(carry, x):
        inner, step = carry
        inner, y = body(inner, x)
        done = step + 1
        report(done, total)
        return (inner, done), y

    start = (init, jnp.zeros((), jnp.int32))
    (final, _), ys = jax.lax.scan(counted_body, start, xs, length=length, unroll=unroll)
    return final, ys


def while_loop(
    cond_fun: Callable[[Any], Any],
    body_fun: Callable[[Any], Any],
    init_val: Any,
    *,
    every: int | None = None,
    total: Any = None,
    reporter: Reporter | None = None,
    desc: str | None = None,
) -> Any:
    """``jax.lax.while_loop(cond_fun, body_fun, init_val)`` that reports progress every
    ``every`` iterations, as ``update(done, total)`` with ``total`` the iteration cap (an int
    or a traced scalar), and once more when the loop ends, as ``update(done, done)`` (the bar
    then closes at the count it reached). ``every=None``: plain ``lax.while_loop``.

    Solvers pass their ``progress_every=`` here; a long solve shows its sweeps as they run.
    """
    if every is None:
        return jax.lax.while_loop(cond_fun, body_fun, init_val)
    report, finish = counter(every, reporter=reporter, desc=desc)
    total = jnp.asarray(0 if total is None else total, jnp.int32)

    def counted_body(carry):
        inner, count = carry
        inner = body_fun(inner)
        count = count + 1
        report(count, total)
        return inner, count

    final, count = jax.lax.while_loop(
        lambda carry: cond_fun(carry[0]), counted_body, (init_val, jnp.zeros((), jnp.int32))
    )
    finish(count, total)
    return final


def counter(
    every: int, *, reporter: Reporter | None = None, desc: str | None = None
) -> tuple[Callable[[jax.Array, Any], None], Callable[[jax.Array, Any], None]]:
    """``(report, finish)`` for a loop that keeps its own count (nested loops, a count
    carried across them): ``report(done, cap)`` in the loop's body reports ``update(done,
    cap)`` when ``done`` is a multiple of ``every`` (``cap``: the iteration cap, an int or a
    traced scalar), and ``finish(done, cap)`` after the loop reports ``update(done, done)``
    (the bar then closes at the count it reached), unless that report closed it already
    (``done`` a multiple of ``every`` and at the cap). Both report once for a vmapped batch,
    as :func:`while_loop` does, which is built on them."""
    if every < 1:
        raise ValueError(f"every is {every}, expected a positive number of iterations or None")
    if reporter is None:
        reporter = TqdmReporter(desc=desc)

    def update(done: jax.Array, cap: jax.Array) -> None:
        reporter.update(int(done), max(int(cap), int(done)))

    report = _reporting(update, lambda count, _: count % every == 0)
    finish = _reporting(
        lambda done, _: reporter.update(int(done), int(done)),
        lambda done, cap: (done % every != 0) | (done < cap),
    )
    return report, finish


def num_reports(length: int, every: int | None) -> int:
    """How many reports :func:`scan` makes over ``length`` iterations."""
    if every is None:
        return 0
    return length // every + (length % every != 0)


# -- compile notes ----------------------------------------------------------------------------
# JAX's monitoring events for the stages that turn a function into a program (tracing to a
# jaxpr, lowering to MLIR, the XLA compile or a persistent-cache read). Each stage records a
# scalar (its start time) on entry and its duration on exit, both with ``fun_name``.
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


def compiled_name(fun_name: str) -> str:
    """The function a stage belongs to: tracing reports ``_train``, lowering and compiling
    ``jit(_train)`` (``jit__train`` in older JAX); all three are ``train``."""
    name = fun_name
    if name.startswith("jit(") and name.endswith(")"):
        name = name[4:-1]
    elif name.startswith("jit_"):
        name = name[4:]
    return name.lstrip("_") or name


class CompileWatch:
    """Prints ``compiling <name> ...`` once a function's compile stages have run ``after``
    seconds without finishing.

    A compile starts when a stage starts with no stage open (the outermost function: tracing
    an inner ``jit`` happens inside its caller's trace). A later stage of the same function
    (its lowering, its XLA compile) continues the same compile; a trace, or a stage of
    another function, starts a new one (so many short compiles of one name, e.g. eager
    operations on new shapes, never add up to a note). The timer's check is on its own
    thread: if at ``after`` seconds a stage of that same compile is still open, the note is
    printed, once per compile (a function compiled again for new shapes may print again).
    """

    def __init__(self, after: float = 1.0, stream: TextIO | None = None):
        if not after >= 0:
            raise ValueError(f"after is {after!r}, expected a non-negative number of seconds")
        self.after = float(after)
        self.stream = stream
        self.open_stages = 0
        self.current: str | None = None  # the function of the latest compile
        self.noted = False  # whether its note is printed
        self.compile_id = 0
        self.timer: threading.Timer | None = None
        self.lock = threading.Lock()

    def stage_started(self, fun_name: str, tracing: bool = False) -> None:
        with self.lock:
            self.open_stages += 1
            if self.open_stages > 1:
                return  # an inner function, traced inside the outer one
            name = compiled_name(str(fun_name))
            if not tracing and name == self.current:
                if self.timer is not None or self.noted:
                    return  # the same function's next stage: its timer (or note) stands
            else:
                self.current = name
                self.noted = False
            self.compile_id += 1
            if self.timer is not None:
                self.timer.cancel()
            self.timer = threading.Timer(self.after, self.check, args=(self.compile_id,))
            self.timer.daemon = True
            self.timer.start()

    def stage_ended(self) -> None:
        with self.lock:
            self.open_stages = max(self.open_stages - 1, 0)

    def check(self, compile_id: int) -> None:
        with self.lock:
            if compile_id != self.compile_id:
                return
            self.timer = None
            if self.open_stages == 0:
                return  # compiled within ``after`` (now running, or idle)
            name = self.current
            self.noted = True
        stream = sys.stderr if self.stream is None else self.stream
        print(f"compiling {name} ...", file=stream, flush=True)

    def stop(self) -> None:
        with self.lock:
            self.compile_id += 1
            if self.timer is not None:
                self.timer.cancel()
                self.timer = None


_watch: CompileWatch | None = None
_listening = False


def _on_scalar(event: str, value: float, **kwargs: Any) -> None:
    watch = _watch
    if watch is not None and event in COMPILE_EVENTS:
        watch.stage_started(kwargs.get("fun_name", "a function"), event == COMPILE_EVENTS[0])


def _on_duration(event: str, duration: float, **kwargs: Any) -> None:
    watch = _watch
    if watch is not None and event in COMPILE_EVENTS:
        watch.stage_ended()


def _listen() -> None:
    """Registers the two listeners once per process (they do nothing while notes are off)."""
    global _listening
    if _listening:
        return
    register_start = getattr(jax.monitoring, "register_scalar_listener", None)
    if register_start is None:  # an older JAX: no start events, so no notes
        _listening = True
        return
    register_start(_on_scalar)
    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    _listening = True


def show_compile_notes(after: float = 1.0, stream: TextIO | None = None) -> None:
    """From now on, print ``compiling <function> ...`` (to ``stream``, default stderr) when a
    function's first call compiles for more than ``after`` seconds. Library calls print
    nothing unless this (or :func:`compile_notes`) is called."""
    global _watch
    watch = CompileWatch(after, stream)
    _listen()
    if _watch is not None:
        _watch.stop()
    _watch = watch


def hide_compile_notes() -> None:
    """Turns :func:`show_compile_notes` off (the default)."""
    global _watch
    if _watch is not None:
        _watch.stop()
    _watch = None


def compile_notes_shown() -> bool:
    """Whether compile notes are on."""
    return _watch is not None


@contextlib.contextmanager
def compile_notes(after: float = 1.0, stream: TextIO | None = None) -> Iterator[None]:
    """Compile notes on inside the block (:func:`show_compile_notes`); the state before is
    restored on exit, so a block inside a command that already shows them keeps them on."""
    global _watch
    previous = _watch
    show_compile_notes(after, stream)
    try:
        yield
    finally:
        if _watch is not None:
            _watch.stop()
        _watch = previous


__all__ = [
    "COMPILE_EVENTS",
    "CompileWatch",
    "Reporter",
    "TqdmReporter",
    "compile_notes",
    "compile_notes_shown",
    "hide_compile_notes",
    "num_reports",
    "scan",
    "show_compile_notes",
    "while_loop",
]
