"""Speculative MMPC solves on a second core: the engine's side of the solve worker.

The problems a network poses at one MMPC instant are known before the engine gets to them:
every master's and every master-less slave's at the tick, a slave's with masters as soon as
its last master's plan is sent (the plan it will solve with is in the message).  The
engine hands them to a worker process (:mod:`ger_abm._solve_worker`), which solves them by
the closed forms (:func:`ger_abm.control.mmpc.solve_closed_form`, a pure function of the
problem) in the order the engine will take them; when the engine comes to solve one, it
takes the worker's result if the problem it poses is the one handed over, to the last bit
(:meth:`MmpcProblem.identical`, or equal :func:`~ger_abm.control.source.problem_key` for a
problem handed over as its agent's source and key, which the worker builds with the
engine's own builder), else it solves it itself.  The worker's result is the engine's own,
bit for bit (but ``solve_time_s``), so a run is the same with or without the worker; what
the closed forms cannot prove goes to the engine's own QPs and solver caches, as it would
without the worker.

The engine waits only on a problem the worker has started or will start next (which it
solves together with the others of its chunk, up to
:data:`~ger_abm._solve_worker.SOLVE_CHUNK` closed forms, never more than half of what is
left of a batch), and while it waits it claims problems from the back of what is handed
over and solves them itself, by the same batched closed forms
(:func:`~ger_abm.control.mmpc.solve_closed_forms`), as long as the worker alone would
still be at them when the engine came to them (:data:`AHEAD_RATIO`): the two meet in the
middle.  A problem the worker has not reached when the engine needs it, the engine claims
and solves.  Messages to the worker are written without waiting (what a full pipe cannot
take goes with the engine's next call to the pool), so the engine never blocks on a pipe;
a worker that fails or does not answer is given up (the engine solves everything, with a
warning).

Between the ticks the worker also computes the variation's blocks ahead
(:meth:`SolvePool.dp_start`, :meth:`SolvePool.dp_block`: a pure function of the GERs'
streams, :mod:`ger_abm.variation`), into a ring in shared memory where Linux has it.
"""
from __future__ import annotations

import logging
import os
import select
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ger_abm._solve_worker import DP_AHEAD, Frames, is_packed, map_ring, pack, unpack
from ger_abm.control.mmpc import solve_closed_forms
from ger_abm.control.problem import MmpcProblem, MmpcResult
from ger_abm.control.source import ProblemKey, ProblemSource
from ger_abm.variation import DpStream

log = logging.getLogger(__name__)

#: what :meth:`SolvePool.take` returns where the engine solves the problem itself
MISS = object()
#: pipe buffer, bytes (Linux caps it at /proc/sys/fs/pipe-max-size, 1 MiB by default)
_PIPE_BYTES = 1 << 20
_F_SETPIPE_SZ = 1031
#: s: a worker that has not answered this long, with work handed over, is given up
STUCK_S = 30.0
#: s: the engine waits this long at most (beside the time it spends solving ahead) for a
#: problem the worker has started or starts next, then solves it itself (a chunk of closed
#: forms takes milliseconds)
WAIT_S = 1.0
#: problems the engine solves together from the queue's back while it waits on the worker
#: (a few milliseconds: it looks again for the result it waits on after each such chunk)
AHEAD_CHUNK = 8
#: entries behind the queue's front past which :meth:`SolvePool.submit` drops them
_TRIM = 4096
#: what the engine's taking one result costs, as a share of the worker's solving it (about
#: 70 against 300 us at 1,000 GERs): :meth:`SolvePool._worth_solving_ahead`
AHEAD_RATIO = 0.25
#: bytes: a worker that leaves this much unread is given up (it does not read its pipe)
UNREAD_BYTES = 64 << 20


#: a problem handed over by its source and key (:meth:`SolvePool.submit`)
Posed = tuple[ProblemSource, ProblemKey]


def _same(posed: MmpcProblem | ProblemKey, handed: MmpcProblem | ProblemKey) -> bool:
    """Whether the problem posed is the one handed over: the same object, two problems
    :meth:`~MmpcProblem.identical`, or equal problem keys (of the agent's one source)."""
    if posed is handed:
        return True
    if isinstance(posed, MmpcProblem):
        return isinstance(handed, MmpcProblem) and posed.identical(handed)
    return not isinstance(handed, MmpcProblem) and posed == handed


def _widen(fd: int) -> None:
    try:
        import fcntl

        fcntl.fcntl(fd, _F_SETPIPE_SZ, _PIPE_BYTES)
    except (OSError, ImportError):  # not Linux, or over the cap: the default size
        pass


class SolvePool:
    """One solve worker and the bookkeeping of what it has been given.

    Args:
        gap_rel, gap_abs: the exact solve's proof gaps (the scenario's ``[mmpc]``).
    """

    def __init__(self, gap_rel: float = 1e-4, gap_abs: float = 1e-3) -> None:
        self.gap_rel, self.gap_abs = float(gap_rel), float(gap_abs)
        self._seq = 0
        # agent -> (seq, key, the problem or its problem key)
        self._pending: dict[int, tuple[int, Any, MmpcProblem | ProblemKey]] = {}
        self._sources: dict[int, ProblemSource] = {}  # the agents' sources the worker holds
        # (seq, agent) in the order handed over: the worker solves from the front, the
        # engine (while it waits) from the back; _front: nothing before it is open
        self._queue: list[tuple[int, int]] = []
        self._front = 0
        # agents whose results the engine takes next, the last to be taken at the right
        # (:meth:`expect`): what it solves while it waits, before the queue's back
        self._soon: deque[int] = deque()
        self._expecting = False
        # seqs the engine solved ahead: the result, None (the QPs must), or what raised
        self._own: dict[int, MmpcResult | str | None] = {}
        # (a result as the worker packed it, None: the QPs must solve it, or an exception's text)
        self._results: dict[int, tuple[Any, ...] | str | None] = {}
        self._started: set[int] = set()
        self._mine: set[int] = set()  # seqs the engine claimed (their results are dropped)
        self._through = 0  # the worker is done with every seq below this
        self._heard = 0.0  # when the worker last said something (perf_counter)
        self._proc: subprocess.Popen[bytes] | None = None
        self._inbox: Frames | None = None
        self._outbox: Frames | None = None
        self._ready = False
        self.dead = False
        # the variation's blocks the worker has sent (None: in its slot of the ring)
        self._dp: dict[int, np.ndarray | None] = {}
        self._dp_fd = -1  # the shared memory of the ring (-1: none, the blocks come whole)
        self._dp_map: Any = None  # (mmap.mmap) and the ring in it, (slots, n_s, n)
        self._dp_ring: np.ndarray | None = None
        # the links' draws made ahead (fates_start): where they go, the links that asked
        # for more since the last message to the worker, and how many times each link's
        # have come
        self._fate_sink: Callable[[int, Any, list[int], list[float]], None] | None = None
        self._fate_asks: list[int] = []
        self._fate_came: dict[int, int] = {}
        #: what the worker said of itself in its hello: the ``ger_abm`` and NumPy it runs,
        #: its Python, its collector (``gc_threshold``; ``gc_from``: before ``ger_abm._gc``
        #: raised it; ``gc_frozen``: the objects it froze)
        self.worker_info: dict[str, Any] = {}
        #: counters: problems handed over, taken from the worker, solved by the engine
        #: (claimed: neither started nor next when the engine came to them, or waited on
        #: as the next and not started in WAIT_S), mismatched (the problem posed was not
        #: the one handed over), left to the QPs, failed (an exception in the worker, or
        #: in building it ahead: the engine's own solve meets it too), waited out
        #: (started but not done in WAIT_S); the worker's CPU seconds solving
        #: (``worker_cpu_s``) and in all, said as it ends (``worker_process_cpu_s``: the
        #: variation's blocks, the links' draws and its start too); the engine's seconds
        #: waiting on a problem the worker had started or starts next; the problems of
        #: chunks whose batched solve raised in the worker (``batch_failed``: solved there
        #: one by one, the same results); the problems
        #: the engine solved ahead while it waited (``ahead``, taken from there when it
        #: came to them) and its seconds solving them (``ahead_s``, within ``wait_s``); the
        #: variation's blocks the worker computed (``dp_blocks``, :meth:`dp_block`) and the
        #: engine's seconds waiting on them (``dp_wait_s``); the links' draws the worker
        #: made ahead (``fates``: :meth:`fates_start`), the times a link had none left and
        #: waited for them (``fate_waits``) and the engine's seconds waiting
        #: (``fate_wait_s``)
        self.stats: dict[str, float] = {"submitted": 0, "taken": 0, "claimed": 0,
                                        "mismatched": 0, "to_qps": 0, "failed": 0,
                                        "waited_out": 0, "worker_cpu_s": 0.0, "wait_s": 0.0,
                                        "worker_peak_rss_mb": 0.0, "batch_failed": 0.0,
                                        "ahead": 0, "ahead_s": 0.0, "dp_blocks": 0,
                                        "dp_wait_s": 0.0, "fates": 0, "fate_waits": 0,
                                        "fate_wait_s": 0.0,
                                        "worker_process_cpu_s": 0.0}  # fmt: skip
        #: the first exception of the worker's batched closed forms (None: none raised);
        #: ``stats["batch_failed"]`` counts the problems of such batches (solved one by one)
        self.batch_failure: str | None = None

    # ------------------------------------------------------------------ the process

    def start(self) -> None:
        """Start the worker (it imports :mod:`ger_abm.control`, about a second, while the
        engine goes on; nothing is handed over before it has said hello)."""
        if self._proc is not None or self.dead:
            return
        if os.name != "posix":  # pipes handed over by number, select on them: POSIX's
            self._give_up(f"no solve worker on {os.name}")
            return
        try:
            to_r, to_w = os.pipe()
        except OSError as exc:  # out of file descriptors, say
            self._give_up(f"could not start the solve worker: {exc}")
            return
        try:
            from_r, from_w = os.pipe()
        except OSError as exc:
            os.close(to_r)
            os.close(to_w)
            self._give_up(f"could not start the solve worker: {exc}")
            return
        for fd in (to_w, from_w):
            _widen(fd)
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # the ger_abm this engine runs
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        # the variation's blocks go through shared memory where Linux has it (an anonymous
        # file both processes map; it goes when both have closed it), else the pipe
        dp_fd = -1
        if hasattr(os, "memfd_create"):
            try:
                dp_fd = os.memfd_create("ger_abm_dp")
            except OSError:
                dp_fd = -1
        fds = (to_r, from_w) if dp_fd < 0 else (to_r, from_w, dp_fd)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "ger_abm._solve_worker", str(to_r), str(from_w),
                 str(dp_fd)],
                pass_fds=fds, env=env, stdin=subprocess.DEVNULL,
                start_new_session=True,  # a Ctrl-C at the terminal is the engine's to handle
            )  # fmt: skip
        except Exception as exc:  # OSError, or a platform's refusal of pass_fds
            os.close(to_w)
            os.close(from_r)
            if dp_fd >= 0:
                os.close(dp_fd)
            self._give_up(f"could not start the solve worker: {type(exc).__name__}: {exc}")
            return
        finally:
            os.close(to_r)
            os.close(from_w)
        self._dp_fd = dp_fd
        self._inbox = Frames(read_fd=from_r)
        # Written without waiting: what the pipe cannot take yet goes at the next call.
        self._outbox = Frames(write_fd=to_w, post=True)
        self._heard = time.perf_counter()

    def close(self) -> None:
        """Stop the worker: ask it to (it says its peak memory and ends), wait two seconds
        for that, then kill it."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            if self._outbox is not None:
                self._outbox.post(Frames.frame(("stop",)))
            deadline = time.perf_counter() + 2.0
            while self._inbox is not None and not self.dead and time.perf_counter() < deadline:
                if self._outbox is not None:  # the stop, once the worker reads again
                    self._outbox.flush()
                if any(m[0] == "bye" for m in self._read_all()):  # up to its goodbye
                    break
        except (EOFError, OSError):  # it has gone (a broken pipe): nothing more to hear
            pass
        finally:
            self._end(proc)

    def _end(self, proc: subprocess.Popen[bytes] | None, kill: bool = False) -> None:
        if proc is not None:
            if kill:
                proc.kill()
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._outbox is not None:
            self._outbox.close()
            self._outbox = None
        if self._inbox is not None:
            self._inbox.close()
            self._inbox = None
        self._ready = False
        self._pending.clear()
        self._results.clear()
        self._started.clear()
        self._mine.clear()
        self._sources.clear()
        self._queue.clear()
        self._front = 0
        self._soon.clear()
        self._expecting = False
        self._own.clear()
        self._dp.clear()  # (the stream draws what it has not taken)
        self._fate_asks.clear()  # (the links draw what they have not taken: fates_wait)
        self._dp_ring = None
        if self._dp_map is not None:
            self._dp_map.close()
            self._dp_map = None
        if self._dp_fd >= 0:
            os.close(self._dp_fd)
            self._dp_fd = -1

    def _give_up(self, why: str) -> None:
        """The worker is no use (it failed, hangs, or runs other code): kill it; the
        engine solves everything from now on."""
        if not self.dead:
            log.warning("%s; the engine solves every MMPC problem itself", why)
        self.dead = True
        proc, self._proc = self._proc, None
        self._end(proc, kill=True)

    @property
    def ready(self) -> bool:
        """The worker has said hello (what it has sent so far is read)."""
        if self._proc is not None and not self.dead:
            self._drain()
        return self._ready

    @property
    def available(self) -> bool:
        """:attr:`ready`, reading the pipe only until the worker has said hello: what it
        sent since is read when a result is taken.  So problems are handed over at a
        dispatch's start before the engine reads the links' draws or the results that came
        meanwhile (the worker would wait idle while it did)."""
        if not self._ready and self._proc is not None and not self.dead:
            self._drain()
        return self._ready and not self.dead

    def _send(self, msg: tuple[Any, ...]) -> None:
        if self._outbox is not None:
            try:
                self._outbox.post(Frames.frame(msg))
            except OSError as exc:  # BrokenPipeError: it has gone
                self._give_up(f"the solve worker stopped ({type(exc).__name__})")
                return
            if self._outbox.unwritten > UNREAD_BYTES:
                self._give_up(f"the solve worker has left {self._outbox.unwritten} bytes unread")

    def _handle(self, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        self._heard = time.perf_counter()
        if kind == "done":
            started, mine, results = self._started, self._mine, self._results
            for seq, result in msg[1]:
                started.discard(seq)
                if seq in mine:
                    mine.discard(seq)
                else:
                    results[seq] = result
            self.stats["worker_cpu_s"] += msg[2]
        elif kind == "batch_failed":  # its problems were solved one by one: results stand
            self.stats["batch_failed"] += msg[2]
            if self.batch_failure is None:
                self.batch_failure = msg[1]
                log.warning("the solve worker's batched path raised (%s); it solved those "
                            "problems one by one (the same results, more slowly)",
                            msg[1])  # fmt: skip
        elif kind == "dp":  # a block of the variation (dp_start)
            self._dp[msg[1]] = msg[2]
        elif kind == "fates":  # links' draws (fates_start)
            sink, came = self._fate_sink, self._fate_came
            assert sink is not None
            for index, state, jits, us in msg[1]:
                sink(index, state, jits, us)
                came[index] = came.get(index, 0) + 1
                self.stats["fates"] += len(jits)
        elif kind == "bye":
            self.stats["worker_peak_rss_mb"] = msg[1]
            self.stats["worker_process_cpu_s"] = msg[2]
        elif kind == "dropped":  # the worker is through with that batch, and all before it
            self._through = max(self._through, msg[2])
            mine = self._mine
            if len(mine) > msg[2] - msg[1]:
                for seq in range(msg[1], msg[2]):
                    mine.discard(seq)
            else:
                self._mine = {seq for seq in mine if seq >= msg[2]}
        elif kind == "start":
            mine = self._mine
            self._started.update(seq for seq in msg[1] if seq not in mine)
        elif kind == "hello":
            import ger_abm

            info = msg[1]
            self.worker_info = dict(info)
            same = Path(info["ger_abm"]).resolve() == Path(ger_abm.__file__).resolve()
            if not same or info["numpy"] != np.__version__:
                self._give_up(f"the solve worker runs {info['ger_abm']} with numpy "
                              f"{info['numpy']}, not {ger_abm.__file__} with {np.__version__}")  # fmt: skip
            else:
                self._ready = True

    def _read_all(self) -> list[tuple[Any, ...]]:
        assert self._inbox is not None
        msgs = self._inbox.read(block=True, timeout=0.1)
        for msg in msgs:
            self._handle(msg)
        return msgs

    def _drain(self, block: bool = False, timeout: float = 1.0) -> None:
        """Read what the worker has sent (with ``block``, wait up to ``timeout`` s for it)."""
        if self._fate_asks and not self.dead:
            self._ask_fates()  # (which may find the worker gone: then nothing to read)
        inbox = self._inbox
        if inbox is None or self.dead:
            return
        try:
            outbox = self._outbox
            if outbox is not None:
                outbox.flush()
            if block and outbox is not None and outbox.unwritten:  # (what it waits on may
                msgs = inbox.read()  # lie behind that)
                if not msgs:
                    msgs = inbox.read(True, timeout=self._write_while_waiting(timeout))
            else:
                msgs = inbox.read(block, timeout=timeout)
            for msg in msgs:
                self._handle(msg)
        except (EOFError, OSError) as exc:
            self._give_up(f"the solve worker stopped ({type(exc).__name__})")
            return
        if (not msgs and self._seq > self._through and self._ready
                and time.perf_counter() - self._heard > STUCK_S):  # fmt: skip
            self._give_up(f"the solve worker has not answered for {STUCK_S:g} s")

    def _write_while_waiting(self, timeout: float) -> float:
        """Write what is posted as the pipe takes it, until the worker says something or
        ``timeout`` s pass (a batch posted behind many sources, say, is not left unwritten
        while the engine waits for an answer to it); the time left."""
        inbox, outbox = self._inbox, self._outbox
        assert inbox is not None and outbox is not None
        assert inbox.read_fd is not None and outbox.write_fd is not None
        deadline = time.perf_counter() + timeout
        while outbox.unwritten:
            left = deadline - time.perf_counter()
            if left <= 0:
                return 0.0
            readable, writable, _ = select.select([inbox.read_fd], [outbox.write_fd], [], left)
            if writable:
                outbox.flush()
            if readable:
                break
        return max(deadline - time.perf_counter(), 0.0)

    # ------------------------------------------------------------------ the variation

    def dp_start(self, stream: DpStream) -> bool:
        """Hand the variation over (:class:`~ger_abm.variation.DpStream`, where it
        :attr:`~ger_abm.variation.DpStream.can_hand_over`): the worker computes its blocks
        from a copy of its generators and state, up to
        :data:`~ger_abm._solve_worker.DP_AHEAD` blocks ahead of the last the engine took,
        while it has no problem to solve; whether it is handed over (the worker is
        ready)."""
        if self._proc is None or self.dead or not self._ready:
            return False
        if self._dp_map is not None:
            raise RuntimeError("the variation is handed over once")
        d = stream.draws
        slots = 0  # (0: the blocks come whole through the pipe)
        if self._dp_fd >= 0:
            slots = DP_AHEAD + 1  # (a slot is written again once the engine took the next)
            try:
                os.ftruncate(self._dp_fd, 8 * slots * d.n_s * len(d.rngs))
                self._dp_map, self._dp_ring = map_ring(self._dp_fd, slots, d.n_s, len(d.rngs))
            except (OSError, ValueError):  # (no room: the pipe then)
                slots = 0
        self._send(("dp_start", d.rngs, stream.state, stream.index, stream.index + d.left,
                    d.n_s, stream.sig, stream.gain, stream.a, slots))  # fmt: skip
        return not self.dead

    def dp_block(self, index: int) -> np.ndarray | None:
        """Block ``index`` of the variation handed over (:meth:`dp_start`), as the worker
        computed it (the engine's own values, bit for bit), waiting for it; None where the
        worker is gone (or has said nothing in :data:`STUCK_S`: it is given up), and the
        engine computes it (:meth:`~ger_abm.variation.DpStream.next` draws past the blocks
        it took)."""
        t0 = time.perf_counter()
        wanted = False
        if self._fate_asks:
            self._ask_fates()
        while True:
            if index in self._dp:
                got = self._dp.pop(index)
                if got is None:  # in its slot of the ring: a copy (the slot is reused)
                    assert self._dp_ring is not None
                    got = self._dp_ring[index % self._dp_ring.shape[0]].copy()
                self._send(("dp_taken", index + 1))
                self.stats["dp_blocks"] += 1
                self.stats["dp_wait_s"] += time.perf_counter() - t0
                return got
            if self._proc is None or self.dead:
                self.stats["dp_wait_s"] += time.perf_counter() - t0
                return None
            if not wanted:  # (it computes this one before its next chunk of problems)
                self._send(("dp_want", index))
                wanted = True
            self._drain(block=True, timeout=0.1)
            if (index not in self._dp and time.perf_counter() - max(t0, self._heard) > STUCK_S
                    and not self.dead):  # fmt: skip
                self._give_up(f"the solve worker has not sent the variation's block {index} "
                              f"nor anything else in {STUCK_S:g} s")  # fmt: skip

    # ------------------------------------------------------------------ the links' draws

    def fates_start(self, links: Sequence[tuple[np.random.Generator, str, float]], per: int,
                    sink: Callable[[int, Any, list[int], list[float]], None]) -> bool:  # fmt: skip
        """Hand the links' draws over (:mod:`ger_abm.fates`): link ``i`` of ``links`` is
        its generator as it is now (copied: pickled), its jitter and its jitter's scale;
        the worker draws ``per`` messages' draws of a link each time the link asks for
        them (:meth:`fates_want`, :meth:`fates_wait`), while it has no problem to solve,
        and they go to ``sink(i, state, jitters, loss draws)`` as they come (``state``:
        the generator's before them, :meth:`~ger_abm.fates.LinkDraws.take`).  Whether they are
        handed over (the worker is ready)."""
        if self._proc is None or self.dead or not self._ready:
            return False
        if self._fate_sink is not None:
            raise RuntimeError("the links' draws are handed over once")
        self._fate_sink = sink
        self._send(("fates_start", list(links), int(per)))
        return not self.dead

    def fates_want(self, index: int) -> None:
        """Link ``index`` asks for its next draws (sent with the next message to the
        worker: the engine does not wait for them)."""
        if self._fate_sink is not None and self._proc is not None and not self.dead:
            self._fate_asks.append(index)

    def _ask_fates(self, now: bool = False) -> None:
        """Send the links' asks (``now``: one waits on them, the worker answers before its
        next chunk of problems; else once it has none to solve)."""
        asks, self._fate_asks = self._fate_asks, []
        self._send(("fates_want", asks, now))

    def fates_wait(self, index: int) -> bool:
        """Link ``index`` has no draw left: wait for its next ones (the worker draws them
        before its next chunk of problems); False where none will come (the worker is
        gone, or has said nothing in :data:`STUCK_S`: it is given up; or the run is over)
        and the link draws on its own again."""
        if self._fate_sink is None or self._proc is None or self.dead:
            return False
        t0 = time.perf_counter()
        self.stats["fate_waits"] += 1
        came = self._fate_came.get(index, 0)
        self._fate_asks.append(index)
        self._ask_fates(now=True)  # (asked again, the worker answers at once: it may have an ask
        try:  # of it still to answer, which then brings draws beyond these: they are kept)
            while self._fate_came.get(index, 0) == came:
                if self._proc is None or self.dead:
                    return False
                self._drain(block=True, timeout=0.1)
                if (self._fate_came.get(index, 0) == came and not self.dead
                        and time.perf_counter() - max(t0, self._heard) > STUCK_S):  # fmt: skip
                    self._give_up(f"the solve worker has not sent link {index}'s draws nor "
                                  f"anything else in {STUCK_S:g} s")  # fmt: skip
            return True
        finally:
            self.stats["fate_wait_s"] += time.perf_counter() - t0

    # ------------------------------------------------------------------ the engine's side

    def submit(self, items: Sequence[tuple[int, Any, MmpcProblem | Posed]]) -> None:
        """Hand over ``(agent, key, problem)`` items, in the order the engine expects to
        solve them; ``key`` says which of the agent's solves it is (a later item of the
        same agent replaces an earlier one).  A problem goes packed, or as ``(source,
        problem key)`` (:mod:`ger_abm.control.source`): the worker is handed the agent's
        source once and builds the problem from its key, the engine's own build, bit for
        bit (:meth:`take` then compares keys)."""
        if self._proc is None or self.dead:
            return
        if not self.available or not items:
            return
        if self._seq == self._through:  # it had nothing to do: its silence starts now
            self._heard = time.perf_counter()
        q, i = self._queue, self._front
        while i < len(q) and not self._open(*q[i]):  # (nothing before it is open)
            i += 1
        if i > _TRIM and 2 * i > len(q):  # what lies behind, dropped
            del q[:i]
            i = 0
        self._front = i
        batch, stale = [], []
        for agent, key, problem in items:
            old = self._pending.get(agent)
            if old is not None:
                stale.append(old[0])
            seq = self._seq
            self._seq += 1
            self._queue.append((seq, agent))
            if isinstance(problem, MmpcProblem):
                self._pending[agent] = (seq, key, problem)
                batch.append((seq, pack(problem)))
            else:
                source, posed = problem
                if self._sources.get(agent) is not source:
                    self._sources[agent] = source
                    self._send(("source", agent, source))
                    if self.dead:  # (it gave up: nothing more to hand over)
                        return
                self._pending[agent] = (seq, key, posed)
                batch.append((seq, ("posed", agent, posed)))
        for seq in stale:
            self._release(seq)
        if stale:
            self._send(("claim", stale))
        self._send(("batch", batch, self.gap_rel, self.gap_abs))
        self.stats["submitted"] += len(batch)

    def _release(self, seq: int) -> None:
        """The engine will not take ``seq``'s result: drop it, or mark it to be dropped
        (unless the worker is done with it: nothing more will come of it)."""
        if self._own.pop(seq, MISS) is not MISS:  # (claimed when solved ahead)
            return
        if self._results.pop(seq, MISS) is MISS and seq >= self._through:
            self._mine.add(seq)
            self._started.discard(seq)

    def take(self, agent: int, key: Any, problem: MmpcProblem | ProblemKey) -> MmpcResult | object:
        """The worker's result for the problem ``agent`` poses now (its solve ``key``; the
        problem itself, or its problem key where it was handed over as one), or the
        engine's own, solved ahead while it waited on another, or :data:`MISS`: the engine
        solves it itself (nothing was handed over for it, it was not this problem, the
        worker had not reached it, or the QPs must solve it)."""
        spec = self._pending.pop(agent, None)
        if spec is None:
            return MISS
        seq, want, handed = spec
        if want != key or not _same(problem, handed):
            self.stats["mismatched"] += 1
            self._claim(seq)
            return MISS
        if seq in self._own:  # solved ahead, while the engine waited on another
            return self._take_own(seq)
        if seq not in self._results:  # (else nothing to read for it: no system call)
            self._drain()
        if seq not in self._results and (seq in self._started or self._next_for_worker(seq)):
            # Wait for it, solving problems from the queue's back meanwhile (the worker
            # works from its front: they meet in the middle).
            t0 = time.perf_counter()
            ahead = 0.0
            while seq not in self._results and not self.dead:
                t1 = time.perf_counter()
                if self._worth_solving_ahead() and self._solve_ahead():
                    ahead += time.perf_counter() - t1
                    self._drain()
                    continue
                left = WAIT_S - (t1 - t0 - ahead)
                if left <= 0 or not (seq in self._started or self._next_for_worker(seq)):
                    break
                self._drain(block=True, timeout=left)
            self.stats["wait_s"] += time.perf_counter() - t0
            self.stats["ahead_s"] += ahead
        if seq in self._results:
            result = self._results.pop(seq)
            if is_packed(result):
                try:
                    res = unpack(result)  # (only what is taken is unpacked)
                except Exception:  # not what the worker should send: the engine solves it
                    log.exception("the solve worker's result for GER %d does not unpack", agent)
                    res = None
                if isinstance(res, MmpcResult):
                    self.stats["taken"] += 1
                    return res
                result = "does not unpack"
            self.stats["to_qps" if result is None else "failed"] += 1
            return MISS
        if self._expecting and seq not in self._started and seq not in self._results:
            # Within what :meth:`expect` named, the worker at others first: solved here now,
            # with the next named ones (batched, as ahead), not on its own by the caller.
            if self._solve_ahead((seq, agent, handed)) and seq in self._own:
                return self._take_own(seq)
        self.stats["waited_out" if seq in self._started else "claimed"] += 1
        self._claim(seq)
        return MISS

    def _take_own(self, seq: int) -> MmpcResult | object:
        """:meth:`take` of ``seq``, which the engine solved ahead: its result, or
        :data:`MISS` where the QPs must solve it or it raised (counted)."""
        res = self._own.pop(seq)
        if isinstance(res, MmpcResult):
            self.stats["ahead"] += 1
            return res
        self.stats["to_qps" if res is None else "failed"] += 1
        return MISS

    def _open(self, seq: int, agent: int) -> bool:
        """Whether ``seq`` is handed over and waits: the engine's to take, nobody's result
        yet, not started by the worker, not claimed."""
        spec = self._pending.get(agent)
        return (spec is not None and spec[0] == seq and seq not in self._results
                and seq not in self._started and seq not in self._mine
                and seq not in self._own)  # fmt: skip

    def _next_for_worker(self, seq: int) -> bool:
        """Whether ``seq`` (just taken from the pending) is the next the worker will start:
        nothing before it in the queue is open (the worker goes through it in order)."""
        q, i = self._queue, self._front
        while i < len(q):
            s, agent = q[i]
            if s == seq:
                self._front = i
                return not self.dead
            if self._open(s, agent):
                self._front = i
                return False
            i += 1
        self._front = i
        return False

    def _worth_solving_ahead(self) -> bool:
        """Whether the worker alone would still be solving the queue's open problems when
        the engine is through taking the rest (each taken costs the engine about
        :data:`AHEAD_RATIO` of a solve): else the engine would solve problems the worker
        would have had done by the time it came to them, and the worker wait idle."""
        waiting = len(self._queue) - self._front  # from the one waited on to the back
        open_ = waiting - len(self._results) - len(self._started)
        return open_ > AHEAD_RATIO * (waiting + len(self._own))

    def expect(self, agents: Sequence[int]) -> None:
        """The engine takes the results of ``agents`` next, in this order (the masters of
        a tick, the slaves of a follow step): while it waits on one, it solves the open
        ones of them first, from the last (the worker works from the queue's front), and
        the queue's back only when none is left.  So the problems needed now are solved
        by both, and those needed later (a slave whose masters' plans are still on their
        way) are left to the worker, to solve while the engine does what it has to in
        between (a tracking round, say), rather than the engine solving them ahead and
        the worker waiting idle at the end of the dispatch.  The results are the same
        whoever solves a problem; only the time differs.  An empty ``agents`` ends it."""
        self._soon = deque(agents)
        self._expecting = bool(self._soon)

    def _solve_ahead(self, first: tuple[int, int, Any] | None = None) -> bool:
        """Claim up to :data:`AHEAD_CHUNK` open problems, of those :meth:`expect` named
        from the last, else from the queue's back, and solve them here, by the worker's
        own closed forms (the same results); whether there were any (none: the worker has
        reached the back).  ``first``: ``(seq, agent, as handed over)`` of the one the
        engine takes now (no longer pending), solved with them."""
        q = self._queue
        picked: list[tuple[int, int]] = [] if first is None else [(first[0], first[1])]
        soon, pending = self._soon, self._pending
        while soon and len(picked) < AHEAD_CHUNK:  # (one waited on is no longer pending)
            agent = soon.pop()
            spec = pending.get(agent)
            if spec is not None and self._open(spec[0], agent):
                picked.append((spec[0], agent))
        chosen = {seq for seq, _ in picked}  # (still open until claimed, below)
        # (never the entry at the front: it may be the one waited on, which is no longer
        # pending and so not open, and the worker's next)
        while q and len(picked) < AHEAD_CHUNK and len(q) > self._front + 1:
            seq, agent = q[-1]
            if seq in self._started:
                break  # the worker is there: nothing is open before it either
            q.pop()
            if self._open(seq, agent) and seq not in chosen:
                picked.append((seq, agent))
        if not picked:
            return False
        seqs = [seq for seq, _ in picked]
        handed = [first if first is not None and seq == first[0] else
                  (seq, agent, self._pending[agent][2]) for seq, agent in picked]  # fmt: skip
        self._mine.update(seqs)  # (the worker skips them; a result of its own is dropped)
        self._send(("claim", seqs))
        if self.dead:  # (the claim found the worker gone: the engine solves everything)
            return False
        problems, solved = [], []
        for seq, agent, posed in handed:
            try:
                problems.append(posed if isinstance(posed, MmpcProblem)
                                else self._sources[agent].problem_of(posed))  # fmt: skip
                solved.append(seq)
            except Exception as exc:  # (the engine's own build meets it when it poses it)
                self._own[seq] = f"{type(exc).__name__}: {exc}"
        try:
            results: list[MmpcResult | None] = solve_closed_forms(problems, self.gap_rel,
                                                                  self.gap_abs)  # fmt: skip
        except Exception as exc:  # (the engine's own solve of each will meet it, or not)
            log.debug("the closed forms raised on problems solved ahead: %s", exc)
            results = [None] * len(problems)
        for seq, res in zip(solved, results, strict=True):
            self._own[seq] = res
        return True

    def _claim(self, seq: int) -> None:
        self._release(seq)
        if not self.dead and seq >= self._through:
            self._send(("claim", [seq]))

    def settle(self, timeout: float = 30.0) -> bool:
        """Wait (up to ``timeout`` s) until the worker has answered for every problem
        handed over and not claimed; whether it has (for tests and benchmarks)."""
        deadline = time.perf_counter() + timeout
        while not self.dead and time.perf_counter() < deadline:
            self._drain()
            if all(seq in self._results or seq in self._own
                   for seq, _, _ in self._pending.values()):  # fmt: skip
                return True
            self._drain(block=True)
        return False

    def wait_ready(self, timeout: float = 30.0) -> bool:
        """Wait (up to ``timeout`` s) for the worker's hello; whether it came."""
        deadline = time.perf_counter() + timeout
        while self._proc is not None and not self.dead and not self._ready:
            if time.perf_counter() > deadline:
                break
            self._drain(block=True)
        return self._ready
