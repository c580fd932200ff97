"""The solve worker: a process that solves MMPC problems by their closed forms ahead of the
engine (:mod:`ger_abm.engine.solve_pool` starts it and holds the protocol's other end).

Run as ``python -m ger_abm._solve_worker READ_FD WRITE_FD [DP_FD]``: it reads and writes
pickled tuples, each framed by its length (:class:`Frames`), on two pipes, and imports only
:mod:`ger_abm.control`, :mod:`ger_abm.variation` and :mod:`ger_abm.fates` (no engine, no
Mesa, no SimPy);
``DP_FD`` (-1: none) is the shared memory the variation's blocks go into.

From the engine:
    ``("batch", [(seq, problem), ...], gap_rel, gap_abs)`` problems to solve (each as
    :func:`pack` packs it, or posed by its agent's source and its problem key);
    ``("source", agent, source)`` the agent's
    :class:`~ger_abm.control.source.ProblemSource`, before any problem of it goes as
    ``("posed", agent, problem key)``, which the worker builds from the source
    (:meth:`~ger_abm.control.source.ProblemSource.problem_of`: the engine's own build);
    ``("claim", [seq, ...])`` the engine solves these itself: skip them;
    ``("dp_start", rngs, state, index, blocks, n_s, sig, gain, a, slots)`` the variation
    (:class:`~ger_abm.variation.DpStream`) from block ``index`` on: its generators, the
    AR(1) state, its parameters, and ``slots``, the slots of the ring in the shared
    memory ``DP_FD`` (0: the blocks go whole through the pipe); ``("dp_taken", b)`` the
    engine has taken every block before ``b`` (the worker computes up to
    :data:`DP_AHEAD` past it);
    ``("fates_start", links, per)`` the links' draws (:class:`~ger_abm.fates.LinkDraws`):
    each link's generator, its jitter and its scale; ``("fates_want", [i, ...], now)``
    links asking for their next ``per`` draws each (``now``: the engine waits on them,
    before the next chunk of problems; else once there is none to solve);
    ``("stop",)``: it answers ``("bye", peak_rss_mb, cpu_s)`` (its own peak, ``VmHWM``,
    and its process's CPU seconds: the solves, the variation's blocks, the links' draws
    and its own start) and ends.
To the engine:
    ``("hello", info)`` once, at the start (its ``ger_abm`` and numpy, so the engine can
    check they are its own: the results must be the same bits; its Python; its
    collector's thresholds, ``gc_threshold``, as :mod:`ger_abm._gc` set them from
    ``gc_from``, and ``gc_frozen``, the objects it froze);
    ``("start", [seq, ...])`` before it solves a chunk of problems together;
    ``("done", [(seq, result), ...], cpu_s)`` after (``result``: the
    :class:`~ger_abm.control.problem.MmpcResult` packed, None where the closed forms do not
    prove a plan and the QPs must, or the text of an exception the solve raised; ``cpu_s``
    the chunk's CPU seconds): one message a chunk, not two a problem (the engine unpickles
    each message it reads); ``("dp", b, block)`` block ``b`` of the variation, computed
    while it had no problem to solve (``block`` None: in slot ``b % slots`` of the ring);
    ``("fates", [(i, state, jitters, loss draws), ...])`` the next draws of the links that
    asked (``state``: the generator's before them);
    ``("dropped", lo, hi)`` when it is through with the batch of ``seq`` in
    ``range(lo, hi)``, and so with every ``seq < hi``; ``("batch_failed", text, n)`` when
    the batched path (:func:`_solve_chunk`) raised on a chunk of ``n`` problems, solved
    one by one then (the same results): ``text`` its exception.

Order: the oldest batch first, each from its front (the order the engine takes the results
in), in chunks of up to :data:`SOLVE_CHUNK`, skipping what the engine has claimed (it
solves those itself: from the back of all it has handed over, while it waits on the
worker, or one the worker has not reached when the engine needs it); a batch is dropped
when the worker is through with it.
"""

from __future__ import annotations

import gc
import os
import pickle
import select
import struct
import sys
import time
from collections import deque
from typing import Any, Literal, TypeGuard

_HEAD = struct.Struct("<I")
_CHUNK = 1 << 20


# --- problems and results across the pipe ------------------------------------------------
#
# A pickled MmpcProblem costs the engine ~40 us, a result's unpickling ~21 us (measured on
# a 1,000-GER run's problems): pickle reduces each array and the dataclass one by one.
# Packed, a problem or a result is its fields' values with every float64 array's bytes in
# one buffer: ``(class, values with None for the arrays, ((field, shape, order), ...),
# buffer)``.  Unpacked, the arrays are read-only views of that buffer, the same bits in the
# same memory order (C or Fortran; another layout comes back C, as pickle's), and the object is
# its class's with those fields (built without __init__, as MmpcProblem.prechecked builds
# one: the engine's problems are checked, and a result is the worker's own).

_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    names = _NAMES.get(cls)
    if names is None:
        import dataclasses

        names = _NAMES[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


def pack(obj: Any) -> tuple[Any, ...]:
    """A dataclass instance (an MmpcProblem or an MmpcResult) as plain values and one
    buffer of its float64 arrays (any other field, arrays of another type included, is
    kept as it is and pickled with the rest).  Its fields only: for a dataclass with a
    ``__dict__`` (not ``slots=True``) and no attributes besides its fields."""
    import numpy as np

    names = _field_names(type(obj))
    values: list[Any] = []
    shapes: list[tuple[int, tuple[int, ...], Literal["C", "F"]]] = []
    flat = []
    for name in names:
        v = getattr(obj, name)
        if type(v) is np.ndarray and v.dtype == np.float64:
            # its memory order kept, as pickle keeps it (a problem's P_ref is Fortran-
            # ordered, as fancy indexing leaves it, and a sum's bits follow the order)
            order: Literal["C", "F"] = (
                "F" if v.flags.f_contiguous and not v.flags.c_contiguous else "C")
            shapes.append((len(values), v.shape, order))
            flat.append(v.ravel(order=order))
            v = None
        values.append(v)
    buf = np.concatenate(flat).tobytes() if flat else b""
    return (type(obj), tuple(values), tuple(shapes), buf)


def unpack(packed: tuple[Any, ...]) -> Any:
    """The object :func:`pack` packed: the same class, fields and bits (its arrays
    read-only views of one buffer)."""
    import numpy as np

    cls, values, shapes, buf = packed
    out = list(values)
    at = 0  # bytes (each array its own view of the buffer: 6 against 16 us a result,
    nd, f8 = np.ndarray, np.float64  # against frombuffer's slices reshaped)
    for i, shape, order in shapes:
        a = nd(shape, f8, buf, at, None, order)
        out[i] = a
        at += a.nbytes
    obj = object.__new__(cls)
    obj.__dict__.update(zip(_field_names(cls), out, strict=True))
    return obj


def is_packed(x: Any) -> TypeGuard[tuple[Any, ...]]:
    """Whether ``x`` is what :func:`pack` returns."""
    return type(x) is tuple and len(x) == 4 and isinstance(x[0], type)


class Frames:
    """Length-framed pickles on a pipe: :meth:`send` writes one whole (blocking);
    :meth:`read` returns every message that has arrived, without waiting (``block``: waits
    for at least one).  One ``os.read`` takes many messages at once, and asking costs a
    system call, not a selector (``multiprocessing``'s ``poll`` builds one a call)."""

    def __init__(self, read_fd: int | None = None, write_fd: int | None = None,
                 post: bool = False) -> None:  # fmt: skip
        self.read_fd, self.write_fd = read_fd, write_fd
        self._buf = bytearray()
        self._out = bytearray()  # posted, not yet written
        if read_fd is not None:
            os.set_blocking(read_fd, False)
        if post and write_fd is not None:  # post() and flush() never wait
            os.set_blocking(write_fd, False)

    @staticmethod
    def frame(msg: tuple[Any, ...]) -> bytes:
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        return _HEAD.pack(len(data)) + data

    def send(self, msg: tuple[Any, ...]) -> None:
        self.send_bytes(self.frame(msg))

    def send_bytes(self, data: bytes) -> None:
        assert self.write_fd is not None
        view = memoryview(data)
        while view:
            view = view[os.write(self.write_fd, view):]

    def post(self, data: bytes) -> None:
        """Queue ``data`` (a :meth:`frame`) and write what the pipe takes now, never
        waiting; the rest goes with the next :meth:`flush` (for a non-blocking pipe)."""
        self._out += data
        self.flush()

    @property
    def unwritten(self) -> int:
        """Bytes posted and not yet written."""
        return len(self._out)

    def flush(self, timeout: float | None = 0.0) -> bool:
        """Write what is posted, waiting up to ``timeout`` s for room (None: as long as it
        takes); whether all of it is written."""
        out, fd = self._out, self.write_fd
        assert fd is not None
        while out:
            try:
                del out[: os.write(fd, out)]
            except BlockingIOError:
                if timeout == 0.0 or not select.select([], [fd], [], timeout)[1]:
                    return False
        return True

    def read(self, block: bool = False, timeout: float | None = None) -> list[tuple[Any, ...]]:
        """Every whole message that has arrived (EOFError: the other end has closed);
        with ``block``, waits for one (at most ``timeout`` s, then returns what it has)."""
        assert self.read_fd is not None
        fd, buf = self.read_fd, self._buf
        out = self._parse()
        while True:
            if block and not out and not select.select([fd], [], [], timeout)[0]:
                return out
            try:
                chunk = os.read(fd, _CHUNK)
            except BlockingIOError:
                if block and not out:
                    continue
                return out
            if not chunk:
                raise EOFError("the pipe's other end has closed")
            buf += chunk
            out += self._parse()
            if len(chunk) < _CHUNK and (out or not block):
                return out

    def _parse(self) -> list[tuple[Any, ...]]:
        buf, out, at = self._buf, [], 0
        while len(buf) - at >= 4:
            (size,) = _HEAD.unpack_from(buf, at)
            if len(buf) - at - 4 < size:
                break
            out.append(pickle.loads(buf[at + 4 : at + 4 + size]))
            at += 4 + size
        if at:
            del buf[:at]
        return out

    def close(self) -> None:
        for fd in (self.read_fd, self.write_fd):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.read_fd = self.write_fd = None


def map_ring(fd: int, slots: int, n_s: int, n: int) -> tuple[Any, Any]:
    """The variation's ring in the shared memory ``fd`` (sized by the engine): its mmap and
    the (slots, n_s, n) float64 array over it, as both ends map it."""
    import mmap

    import numpy as np

    shared = mmap.mmap(fd, 8 * slots * n_s * n)
    return shared, np.frombuffer(shared, dtype=np.float64).reshape(slots, n_s, n)


def serve(pipe: Frames, dp_fd: int = -1) -> None:
    """The worker's loop, until ``("stop",)`` or the engine's end of the pipe closes."""
    import numpy as np

    import ger_abm
    from ger_abm._gc import QuietCollector
    from ger_abm.control.mmpc import solve_closed_form, solve_closed_forms

    collector = QuietCollector().enter()  # its imports frozen, its passes rare
    pipe.send(("hello", {"ger_abm": ger_abm.__file__, "numpy": np.__version__,
                         "python": sys.version,
                         "gc_threshold": gc.get_threshold(), "gc_from": collector.threshold,
                         "gc_frozen": gc.get_freeze_count()}))  # fmt: skip
    batches: deque[list[Any]] = deque()  # [items, next index, gaps]
    dp: Any = None  # the variation handed over (a DpStream), and how far to compute it
    dp_limit = dp_end = dp_want = 0
    ring: Any = None  # the blocks' slots in shared memory (None: whole through the pipe)
    fates: list[Any] = []  # the links' draws handed over (LinkDraws), how many an ask
    fate_per = 0
    fate_asks: list[int] = []  # links that asked for their next draws, in order
    fate_now = False  # one of them waits on it
    claimed: set[int] = set()
    sources: dict[int, Any] = {}  # agent -> its ProblemSource

    def pose(payload: tuple[Any, ...]) -> Any:
        """A problem as handed over: packed, or ``("posed", agent, problem key)``."""
        if payload[0] == "posed":
            return sources[payload[1]].problem_of(payload[2])
        return unpack(payload)

    through = 0  # every seq below it is done with (batches are handed over and dropped in order)

    def take(messages: list[tuple[Any, ...]]) -> bool:
        nonlocal dp, dp_limit, dp_end, dp_want, ring, fate_per, fate_now
        for msg in messages:
            if msg[0] == "stop":
                pipe.send(("bye", _peak_rss_mb(), time.process_time()))
                return False
            if msg[0] == "batch":
                batches.append([msg[1], 0, msg[2], msg[3]])
            elif msg[0] == "source":
                sources[msg[1]] = msg[2]
            elif msg[0] == "claim":
                claimed.update(s for s in msg[1] if s >= through)
            elif msg[0] == "dp_start":
                from ger_abm.variation import DpStream

                _, rngs, state, index, blocks, n_s, sig, gain, a, slots = msg
                dp = DpStream(rngs, n_s, blocks, sig, gain, a, index=index, state=state)
                dp_limit, dp_end, dp_want = index + DP_AHEAD, blocks, index - 1
                if slots and dp_fd >= 0:
                    ring = map_ring(dp_fd, slots, n_s, len(rngs))[1]
            elif msg[0] == "dp_taken":
                dp_limit = max(dp_limit, msg[1] + DP_AHEAD)
            elif msg[0] == "dp_want":  # the engine waits on it: before the next chunk
                dp_want = max(dp_want, msg[1])
            elif msg[0] == "fates_want":
                fate_asks.extend(msg[1])
                fate_now = fate_now or msg[2]
            elif msg[0] == "fates_start":
                from ger_abm.fates import LinkDraws

                fates[:] = [LinkDraws(*link) for link in msg[1]]
                fate_per = msg[2]
        return True

    def dp_due() -> bool:
        """A block of the variation to compute: ahead (to the scenario's end), or one the
        engine waits on (past it too)."""
        return dp is not None and dp.index < dp_limit and (dp.index < dp_end
                                                           or dp.index <= dp_want)  # fmt: skip

    try:
        while True:
            if not take(pipe.read(block=not batches and not dp_due() and not fate_asks)):
                return
            if fate_asks and (fate_now or not batches):  # (problems first, but not before
                # the draws the engine waits on; else FATES_AT_ONCE links at a time, so that
                # problems handed over meanwhile wait for one answer at most)
                answer = fate_asks if fate_now else fate_asks[:FATES_AT_ONCE]
                pipe.send(("fates", [(i, fates[i].state(), *fates[i].take(fate_per))  # draws
                                     for i in answer]))  # fmt: skip
                del fate_asks[:len(answer)]
                fate_now = False
                continue
            if dp_due() and (not batches or dp.index <= dp_want):  # (problems first, but
                index, block = dp.index, dp.next()  # a block the engine waits on)
                if ring is None:
                    pipe.send(("dp", index, block))
                else:  # (the engine has taken the block this slot held: dp_limit)
                    ring[index % ring.shape[0]] = block
                    pipe.send(("dp", index, None))
                continue
            if not batches:
                continue
            batch = batches[0]
            items, at = batch[0], batch[1]
            while at < len(items) and items[at][0] in claimed:  # the engine solves these
                at += 1
            if at == len(items):  # through with it
                batches.popleft()
                claimed.difference_update(seq for seq, _ in items)
                through = items[-1][0] + 1
                pipe.send(("dropped", items[0][0], through))
                continue
            # A chunk: up to SOLVE_CHUNK items from there towards the end, up to the next
            # one claimed, solved together (solve_closed_forms: the same results as one by one), at
            # most half of what is left (the engine solves from the end while it waits)
            size = max(1, min(SOLVE_CHUNK, (len(items) - at + 1) // 2))
            hi = at + 1
            while hi < len(items) and hi - at < size and items[hi][0] not in claimed:
                hi += 1
            chunk = items[at:hi]
            batch[1] = hi
            pipe.send(("start", [seq for seq, _ in chunk]))
            t0 = time.process_time()
            results, failed = _solve_chunk([problem for _, problem in chunk], batch[2],
                                           batch[3], solve_closed_form, solve_closed_forms,
                                           pose)  # fmt: skip
            cpu = time.process_time() - t0
            if failed is not None:  # (the results stand: solved one by one)
                pipe.send(("batch_failed", failed, len(chunk)))
            pipe.send(("done", [(seq, result) for (seq, _), result
                                in zip(chunk, results, strict=True)], cpu))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):  # the engine has gone
        return
    finally:
        collector.restore()  # (the process ends; in a thread of a test, it goes on)


#: blocks of the variation (3 min each) the worker computes ahead of the last the engine
#: took: past the next MMPC tick, when it has problems to solve first
DP_AHEAD = 6

#: links whose next draws the worker answers at once where the engine does not wait on them
FATES_AT_ONCE = 64

#: problems the worker solves together (from where it is in a batch towards its end): each of
#: them is reported started before, and done after, the whole chunk
SOLVE_CHUNK = 16


def _solve_chunk(packed: list[Any], gap_rel: float, gap_abs: float, one: Any,
                 many: Any, pose: Any = None) -> tuple[list[Any], str | None]:  # fmt: skip
    """Each problem's result, packed (None: the QPs must solve it; a string: the
    exception its solve, or its building, raised): ``many`` (solve_closed_forms) on the
    chunk, or, where that raises, ``one`` (solve_closed_form) on each, so that one
    problem's exception is its own; and the batch's exception (None: it did not raise),
    which the worker reports (a fault of the batched path would otherwise show only as
    slowness).  ``pose`` turns what was handed over into the problem (default
    :func:`unpack`)."""
    pose = unpack if pose is None else pose
    out: list[Any] = [None] * len(packed)
    problems, at = [], []
    for i, p in enumerate(packed):  # (one that cannot be built is its own exception)
        try:
            problems.append(pose(p))
            at.append(i)
        except Exception as exc:
            out[i] = f"{type(exc).__name__}: {exc}"
    try:
        for i, r in zip(at, many(problems, gap_rel, gap_abs), strict=True):
            out[i] = None if r is None else pack(r)
        return out, None
    except Exception as exc:
        failed = f"{type(exc).__name__}: {exc}"
    for i, problem in zip(at, problems, strict=True):
        try:
            r = one(problem, gap_rel, gap_abs)
            out[i] = None if r is None else pack(r)
        except Exception as exc:  # the engine's own solve of it will meet it (or not)
            out[i] = f"{type(exc).__name__}: {exc}"
    return out, failed


def _peak_rss_mb() -> float:
    """This process's peak resident set since it started (Linux's ``VmHWM``; 0 elsewhere).
    Not ``ru_maxrss``: that keeps the parent's size from before ``exec``."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def main(argv: list[str]) -> None:
    serve(Frames(int(argv[0]), int(argv[1])), int(argv[2]) if len(argv) > 2 else -1)


if __name__ == "__main__":
    main(sys.argv[1:])
