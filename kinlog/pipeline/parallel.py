"""A session's independent steps at the same time, each in a forked worker process.

``kinlog run --jobs N`` (``run_steps(..., jobs=N)``). Which step waits for which comes from
their files (``dependencies``): a step waits for every earlier step that writes one of its
inputs or session paths, writes the same output, or reads the output it writes; a step without
provenance of its own (the report) waits for every earlier step, since whether it is stale
depends on whether any of them ran. In the default pipeline the baselines' passthrough clean
(``clean.initial``) runs beside the main chain ``clean.pass1 -> align.pass1 -> clean -> align``;
after ``align``, ``fuse``, ``align.initial`` and the baseline fuses of ``aligned.mcap`` run N at
a time, then ``fuse.awf``, then the report. Of the ready steps, the one with the longest chain
of steps after it starts first (ties in step order).

The runner's process only decides and waits: it judges each step's freshness when the steps
before it are done (``_Walk.begin``, as the sequential walk does), imports the modules the
step's task will need (``runner.import_task_modules``: once here rather than in every worker;
those of the steps to come while fewer than N workers run, off the critical path) and checks
its input files (``kinlog.io.peek.verify_file``, which also hashes them), and forks
a child for the step (``os.fork``: the child starts with all of that and with the runner's
decoded series, ``kinlog.io.cache``). The child runs the task, which writes its files as in
the sequential walk (atomic renames), and sends back its summary, its wall and CPU time and
the series it decoded or wrote; the runner keeps the series for the steps after it (a chain
still decodes each file at most once). Every step computes on the same arrays as with
``jobs=1``, so the files are byte-identical (tests/pipeline/test_parallel.py). The runner
itself computes nothing: a process forked from one that ran OpenMP code (GNU libgomp, as
scikit-learn's wheels bring) hangs in its next parallel region; kinlog's stages run none.

What the sequential walk guarantees still holds:

- the session lock: the children inherit its descriptor (an ``flock`` belongs to the open
  file), so the session stays locked while any of them lives;
- Ctrl-C or SIGTERM of the runner: the children are sent SIGTERM (they ignore SIGINT, which a
  terminal sends to the whole process group), unwind and remove their temporaries; the runner
  removes those of a child that could not, reports finished each running step whose files
  were all renamed into place (as ``_Walk.run``), and the interruption goes on;
- the runner killed (SIGKILL): the kernel sends each child SIGTERM (``PR_SET_PDEATHSIG``,
  Linux), which unwinds it the same way;
- a failing step: no step starts after that, the running ones finish (their files are complete
  and are skipped next time), and the error of the first failing step in step order is raised
  as the task raised it (a bug carries the child's traceback as a note);
- the returned runs (``SessionRun.stages``, run.json) are in step order.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import selectors
import signal
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, NoReturn

from kinlog.errors import KinlogError
from kinlog.io.atomic import remove_stale_temporaries
from kinlog.io.cache import CACHE

if TYPE_CHECKING:
    from kinlog.pipeline.runner import StageRun, _Walk
    from kinlog.pipeline.steps import Step

log = logging.getLogger(__name__)

STOP_WAIT_S = 30.0  # how long a child sent SIGTERM may take to unwind before it is killed
_PR_SET_PDEATHSIG = 1  # linux/prctl.h

Versions = Mapping[Path, Any]  # a step's files -> their identities (``_Walk.versions``)


def default_jobs() -> int:
    """Steps at a time when none is asked for: 2 where this process may use 2 or more CPUs; 1
    inside a worker of a process pool (``kinlog batch`` runs sessions side by side already, and
    Dask's workers are such processes) and where processes cannot fork."""
    mp = sys.modules.get("multiprocessing")  # a pool's worker has it imported; a no-op re-run must not import it
    if not hasattr(os, "fork") or (mp is not None and mp.parent_process() is not None):
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS
        cpus = os.cpu_count() or 1
    return max(1, min(2, cpus))


def dependencies(steps: list[Step]) -> list[frozenset[int]]:
    """For each step, the indices of the earlier steps it waits for (see the module docstring)."""
    reads = [set(s.inputs) | {name for _, name in s.paths} for s in steps]
    return [frozenset(i for i in range(j) if not step.has_provenance or steps[i].output in reads[j]
                      or steps[i].output == step.output or step.output in reads[i])
            for j, step in enumerate(steps)]


def heights(deps: list[frozenset[int]]) -> list[int]:
    """For each step, the longest chain of steps that wait for it (0: none does)."""
    h = [0] * len(deps)
    for j in reversed(range(len(deps))):  # a step's waiters come after it: theirs are final
        for i in deps[j]:
            h[i] = max(h[i], h[j] + 1)
    return h


def run_parallel(walk: _Walk, steps: list[Step], jobs: int) -> list[StageRun]:
    """Walk ``steps`` with up to ``jobs`` of them running at once (see the module docstring).

    Returns one StageRun per step, in step order. Raises the first failing step's error (in
    step order) once the running steps are done; an interruption after stopping them.
    """
    return _Run(walk, steps, jobs).run()


@dataclass
class _Worker:
    """A child running one step: its process, the read end of its result pipe (None once
    closed), what it sent, its wait status (None until reaped)."""

    index: int
    pid: int
    fd: int | None
    before: Versions
    data: bytearray = field(default_factory=bytearray)
    status: int | None = None


class _Run:
    """One parallel walk: the steps' states, the running children, the failures."""

    def __init__(self, walk: _Walk, steps: list[Step], jobs: int) -> None:
        self.walk, self.steps, self.jobs = walk, steps, jobs
        self.deps = dependencies(steps)
        h = heights(self.deps)
        self.order = sorted(range(len(steps)), key=lambda i: (-h[i], i))
        self.results: list[StageRun | None] = [None] * len(steps)
        self.workers: dict[int, _Worker] = {}  # by step index
        self.failures: dict[int, BaseException] = {}
        self.selector = selectors.DefaultSelector()

    def run(self) -> list[StageRun]:
        try:
            while True:
                self._start_ready()
                if not self.workers:
                    break
                if len(self.workers) < self.jobs and not self.failures:  # a core to spare: the steps to come's imports
                    for i in self.order:
                        if self.results[i] is None and i not in self.workers:
                            self.walk.preload(self.steps[i])
                self._collect(self._wait())
        except BaseException as err:  # Ctrl-C, SIGTERM, or a failure of the runner itself: stop the children
            self._stop(interrupted=not isinstance(err, Exception))
            raise
        finally:
            self.selector.close()
        if self.failures:
            raise self.failures[min(self.failures)]
        return [r for r in self.results if r is not None]

    def _ready(self, i: int) -> bool:
        return (self.results[i] is None and i not in self.workers and i not in self.failures
                and all(self.results[d] is not None for d in self.deps[i]))

    def _start_ready(self) -> None:
        """Skip or start ready steps, in priority order, until ``jobs`` run or none is ready
        (none starts once a step failed)."""
        while not self.failures and len(self.workers) < self.jobs:
            i = next((i for i in self.order if self._ready(i)), None)
            if i is None:
                return
            step = self.steps[i]
            skipped = self.walk.begin(step)
            if skipped is not None:
                self.results[i] = skipped
                continue
            self.walk.preload(step)
            _verify_inputs(self.walk.sdir, step)
            before = self.walk.versions(step)
            later = any(self.results[j] is None and j not in self.workers for j in range(len(self.steps)) if j != i)
            pid, fd = _fork(lambda step=step: self.walk.invoke(step), hand_back=later)  # type: ignore[misc]
            self.workers[i] = _Worker(i, pid, fd, before)
            self.selector.register(fd, selectors.EVENT_READ, i)

    def _wait(self) -> _Worker:
        """Read the children's pipes until one closes; returns that child, reaped."""
        while True:
            for key, _ in self.selector.select():
                w = self.workers[key.data]
                assert w.fd is not None
                chunk = os.read(w.fd, 1 << 20)
                if chunk:
                    w.data += chunk
                    continue
                self._close(w)
                w.status = os.waitpid(w.pid, 0)[1]
                return w

    def _collect(self, w: _Worker) -> None:
        """Take in what a finished child sent: its step's StageRun, or its failure. The child
        stays among the running until its step is reported (an interruption meanwhile still
        finds its files, ``_stop``)."""
        step = self.steps[w.index]
        outcome = _decode(w.data)
        if outcome is None or outcome[0] == "stopped":
            remove_stale_temporaries(self.walk.sdir)
            self.failures[w.index] = KinlogError(
                f"{self.walk.sdir}: step {step.name}: its worker process (pid {w.pid}) {_ended(w.status or 0)} "
                "before it finished; nothing of it was kept")
        elif outcome[0] == "error":
            self.failures[w.index] = outcome[1]
        else:
            _, summary, seconds, cpu, added = outcome
            for (key, what), value in added:
                CACHE.put(key, what, value)
            self.results[w.index] = self.walk.finish(step, summary, seconds, cpu)
        del self.workers[w.index]

    def _close(self, w: _Worker) -> None:
        if w.fd is not None:
            self.selector.unregister(w.fd)
            os.close(w.fd)
            w.fd = None

    def _stop(self, *, interrupted: bool) -> None:
        """SIGTERM to the running children, wait for them (SIGKILL after ``STOP_WAIT_S``), remove
        their temporaries, and (``interrupted``) report finished the steps whose files they had
        renamed into place."""
        live = [w for w in self.workers.values() if w.status is None]
        for w in live:
            _signal(w.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_WAIT_S
        for w in live:
            self._close(w)  # a child still sending its result gets EPIPE and ends
            _reap(w.pid, deadline)
        remove_stale_temporaries(self.walk.sdir)
        for w in sorted(self.workers.values(), key=lambda w: w.index) if interrupted else ():
            self.walk.written_anyway(self.steps[w.index], w.before)
        self.workers.clear()


# --- the runner's side ---------------------------------------------------------------------


def _fork(task: Callable[[], Any], *, hand_back: bool) -> tuple[int, int]:
    """Fork a child that runs ``task`` and sends its outcome through a pipe (the series it
    decoded or wrote only with ``hand_back``: a step is still to come); (pid, read end)."""
    parent = os.getpid()
    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child (its coverage is not collected)
        os.close(rfd)
        _child(task, wfd, parent, hand_back)
    os.close(wfd)
    return pid, rfd


def _verify_inputs(sdir: Path, step: Step) -> None:
    """Check the step's MCAP inputs here (CRCs, and their SHA-256 on the way: ``verify_file``),
    once, instead of in each child that reads them: a child starts with what this process knows.
    A damaged input is left to the child, whose task raises its error as the sequential walk does."""
    from kinlog.io.peek import verify_file

    for name in dict.fromkeys((*step.inputs, *(n for _, n in step.paths))):
        path = sdir / name
        if name.endswith(".mcap") and path.is_file():
            try:
                verify_file(path)
            except (KinlogError, OSError):
                continue  # the task reports it, naming the file


def _decode(data: bytes | bytearray) -> tuple[Any, ...] | None:
    """A child's outcome, or None when it sent none or only part of one (it died)."""
    try:
        return pickle.loads(data) if data else None  # noqa: S301 - our own child, through our own pipe
    except (pickle.UnpicklingError, EOFError, ValueError):
        return None


def _ended(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"was killed by {signal.Signals(os.WTERMSIG(status)).name}"
    return f"exited with status {os.waitstatus_to_exitcode(status)}"


def _signal(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):  # it has ended already
        os.kill(pid, sig)


def _reap(pid: int, deadline: float) -> None:
    """Wait for a child until ``deadline`` (time.monotonic), then kill it and wait."""
    while time.monotonic() < deadline:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done:
            return
        time.sleep(0.02)
    _signal(pid, signal.SIGKILL)
    os.waitpid(pid, 0)


# --- the child's side ----------------------------------------------------------------------


class _Stopped(BaseException):
    """SIGTERM in a child: the step unwinds (its writers remove their temporaries)."""


def _on_sigterm(_signum: int, _frame: FrameType | None) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one must not cut the unwinding short
    raise _Stopped


def _child(task: Callable[[], Any], wfd: int, parent: int, hand_back: bool) -> NoReturn:  # pragma: no cover
    """Run ``task`` in the forked child, send its outcome, and end without running the
    runner's exit code (``os._exit``: its locks, its console, its atexit handlers are not ours)."""
    code = 0
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the runner's to handle
        signal.signal(signal.SIGTERM, _on_sigterm)
        _die_with(parent)
        # the runner's console may be a live display whose lock one of its threads held at the fork
        sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
        outcome = _outcome(task, hand_back)
        with os.fdopen(wfd, "wb") as fh:
            pickle.dump(outcome, fh, protocol=pickle.HIGHEST_PROTOCOL)
    except BaseException:  # noqa: BLE001 - stopped, or the runner stopped reading: nothing to send
        code = 1
    finally:
        os._exit(code)


def _die_with(parent: int) -> None:  # pragma: no cover - in the child
    """SIGTERM when the runner dies (Linux's ``PR_SET_PDEATHSIG``); stop now if it already did."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:
        raise _Stopped


def _outcome(task: Callable[[], Any], hand_back: bool) -> tuple[Any, ...]:  # pragma: no cover - in the child
    """("ok", plain summary, wall and CPU seconds, new cache entries (with ``hand_back``)),
    ("error", exception) or ("stopped", None)."""
    from kinlog.pipeline.runner import _plain

    keys = {k for k, _ in CACHE.entries()}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        summary = _plain(task())
    except Exception as err:
        return ("error", _portable(err))
    except _Stopped:
        return ("stopped", None)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    added = [(k, v) for k, v in CACHE.entries() if k not in keys] if hand_back else []
    return ("ok", summary, seconds, cpu, added)


def _portable(err: Exception) -> Exception:
    """``err`` as it can travel to the runner: itself when it survives pickling, else a
    KinlogError (or RuntimeError for a bug) with the same message. A bug's exception carries
    the child's traceback as a note (the runner's own traceback ends at the raise)."""
    if not isinstance(err, KinlogError):
        err.add_note("in the worker process that ran the step:\n" + "".join(traceback.format_exception(err)).rstrip())
    try:
        pickle.loads(pickle.dumps(err))  # noqa: S301 - our own bytes
        return err
    except Exception:  # noqa: BLE001 - any failure to pickle or rebuild the exception
        new: Exception = KinlogError(str(err)) if isinstance(err, KinlogError) else RuntimeError(
            f"{type(err).__name__}: {err}")
        for note in getattr(err, "__notes__", []):
            new.add_note(note)
        return new
