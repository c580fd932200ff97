"""The solve worker (ger_abm._solve_worker) and the engine's side of it
(ger_abm.engine.solve_pool): its results are solve_mmpc's, bit for bit; a problem posed
otherwise, one the closed forms cannot prove, a dead or foreign worker all fall back to
the engine's own solve."""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import time
from typing import Any

import numpy as np
import pytest

import ger_abm
from ger_abm._solve_worker import Frames, is_packed, pack, unpack
from ger_abm.control import MmpcProblem, MmpcResult, solve_mmpc
from ger_abm.control.exact import closed_form_solution
from ger_abm.control.mmpc import solve_closed_form
from ger_abm.engine.solve_pool import MISS, SolvePool
from tests.conftest import random_master
from tests.test_lagrange import _busy_master, _quiet_master, random_slave


def same_bits(a: MmpcResult, b: MmpcResult) -> bool:
    """Every field of two results the same to the last bit, but the wall time."""
    for f in dataclasses.fields(MmpcResult):
        if f.name == "solve_time_s":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                return False
        elif isinstance(x, float):
            if x.hex() != y.hex():
                return False
        elif x != y:
            return False
    return True


def problems() -> list[MmpcProblem]:
    """Slaves of every route (decoupled, E_min's taut string, E_max's tree) and masters."""
    out = [random_slave(s, drain=d) for s in range(6) for d in (0.0, 25.0, -25.0)]
    out += [random_master(s) for s in range(6)]
    out += [_busy_master(s) for s in range(3)] + [_quiet_master(s) for s in range(3)]
    return out


@pytest.fixture
def pool():  # type: ignore[no-untyped-def]
    p = SolvePool()
    p.start()
    assert p.wait_ready(60.0), "the worker did not say hello"
    yield p
    p.close()


def test_frames_carry_messages_whole_across_reads() -> None:
    r, w = os.pipe()
    out, inn = Frames(write_fd=w), Frames(read_fd=r)
    try:
        assert inn.read() == []
        big = ("big", b"x" * 70_000)  # more than a pipe holds at once (64 KiB)
        import threading

        t = threading.Thread(target=lambda: [out.send(m) for m in (("a", 1), big, ("b", [2]))])
        t.start()
        got: list[tuple[object, ...]] = []
        while len(got) < 3:
            got += inn.read(block=True, timeout=5.0)
        t.join()
        assert got == [("a", 1), big, ("b", [2])]
        assert inn.read(block=True, timeout=0.05) == []  # nothing more: a timeout, no error
        out.close()
        with pytest.raises(EOFError):
            inn.read(block=True, timeout=5.0)
    finally:
        inn.close()
        out.close()


def test_packed_problems_and_results_unpack_to_the_same_bits() -> None:
    """What crosses the pipe (pack, pickled, unpickled, unpack): the same class, every
    field of the same type, every array's dtype, shape and bytes (-0.0 kept), read-only."""
    import pickle

    probs = problems()
    signed = probs[0]
    ref = np.array(signed.p_ref)
    ref[0, :3] = -0.0
    probs.append(dataclasses.replace(signed, p_ref=ref, tie_break=0))  # an int field
    # Fortran order, as the engine's P_ref and given ports come (fancy indexing)
    probs.append(dataclasses.replace(probs[1], p_ref=np.asfortranarray(probs[1].p_ref),
                                     p_r_given=np.asfortranarray(probs[1].p_r_given)))  # fmt: skip
    assert probs[-1].p_ref.flags.f_contiguous and not probs[-1].p_ref.flags.c_contiguous
    for prob in probs:
        res = solve_closed_form(prob) or solve_mmpc(prob, "exact")
        for obj in (prob, res):
            packed = pack(obj)
            assert is_packed(packed) and not is_packed(obj) and not is_packed(("a", 1))
            back = unpack(pickle.loads(pickle.dumps(packed, pickle.HIGHEST_PROTOCOL)))
            assert type(back) is type(obj)
            for f in dataclasses.fields(obj):
                x, y = getattr(obj, f.name), getattr(back, f.name)
                assert type(x) is type(y), f.name
                if isinstance(x, np.ndarray):
                    assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes())
                    assert not y.flags.writeable, f.name
                    layout = ("C_CONTIGUOUS", "F_CONTIGUOUS")
                    assert [x.flags[k] for k in layout] == [y.flags[k] for k in layout], f.name
                elif isinstance(x, float):
                    assert x.hex() == y.hex(), f.name
                else:
                    assert x == y, f.name
            if isinstance(obj, MmpcProblem):
                assert obj.identical(back)
            else:
                assert same_bits(obj, back)


def test_solve_closed_form_is_solve_mmpc_where_a_closed_form_proves_the_plan() -> None:
    routes = set()
    for prob in problems():
        res = solve_closed_form(prob)
        ref = solve_mmpc(prob, "exact")
        if res is None:
            assert "closed_form" not in ref.extras
            continue
        routes.add(res.extras["closed_form"])
        assert same_bits(res, ref)
    assert routes == {"decoupled", "taut string", "branch and bound"}


def test_the_worker_s_results_are_the_engine_s_bit_for_bit(pool: SolvePool) -> None:
    probs = problems()
    pool.submit([(i, ("k", i), p) for i, p in enumerate(probs)])
    assert pool.settle(60.0)
    for i, prob in enumerate(probs):
        got = pool.take(i, ("k", i), prob)
        if closed_form_solution(prob) is None:
            assert got is MISS
            continue
        assert isinstance(got, MmpcResult)
        assert same_bits(got, solve_mmpc(prob, "exact"))
    st = pool.stats
    assert st["taken"] + st["to_qps"] == len(probs) and st["to_qps"] >= 1
    assert st["worker_cpu_s"] > 0


def test_the_worker_s_collector_passes_rarely(pool: SolvePool) -> None:
    """The worker's collector as a model's run has it (``ger_abm._gc``): its imports
    frozen, the young generation's threshold raised from the one it started with (a
    fresh interpreter's)."""
    import subprocess
    import sys

    from ger_abm import _gc

    fresh = subprocess.run([sys.executable, "-c", "import gc; print(*gc.get_threshold())"],
                           capture_output=True, text=True, check=True).stdout.split()  # fmt: skip
    info = pool.worker_info
    assert list(info["gc_from"]) == [int(x) for x in fresh]
    assert tuple(info["gc_threshold"]) == (max(info["gc_from"][0], _gc.YOUNG_THRESHOLD),
                                           *info["gc_from"][1:])  # fmt: skip
    assert info["gc_frozen"] > 1_000  # numpy's, the control layer's


def test_a_result_that_does_not_unpack_is_the_engine_s_to_solve(
        pool: SolvePool, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    from ger_abm.engine import solve_pool as sp

    prob = random_slave(2)
    pool.submit([(0, "k", prob)])
    assert pool.settle(60.0)

    def broken(packed: object) -> object:
        raise ValueError("a buffer too short")

    monkeypatch.setattr(sp, "unpack", broken)
    with caplog.at_level(logging.ERROR, logger="ger_abm.engine.solve_pool"):
        assert pool.take(0, "k", prob) is MISS
    assert pool.stats["failed"] == 1 and pool.stats["taken"] == 0
    assert "does not unpack" in caplog.text


def test_a_problem_posed_otherwise_is_not_taken(pool: SolvePool) -> None:
    prob = random_slave(1)
    pool.submit([(0, "k", prob), (1, "k", prob)])
    assert pool.settle(60.0)
    other = dataclasses.replace(prob, e_init=np.nextafter(prob.e_init, 99.0))
    assert pool.take(0, "k", other) is MISS  # one ulp of E_init
    assert pool.take(1, "another solve", prob) is MISS  # another key
    assert pool.stats["mismatched"] == 2 and pool.stats["taken"] == 0
    assert pool.take(0, "k", prob) is MISS  # taken once at most


def test_identical_tells_every_bit() -> None:
    prob = random_slave(2)
    assert prob.identical(dataclasses.replace(prob))
    assert not prob.identical(dataclasses.replace(prob, e_min=prob.e_min + 1.0))
    zero = dataclasses.replace(prob, e_min=0.0)
    assert not zero.identical(dataclasses.replace(prob, e_min=-0.0))  # 0.0 == -0.0, not the bits
    bumped = prob.p_u_var.copy()
    bumped[5] = np.nextafter(bumped[5], np.inf)
    assert not prob.identical(dataclasses.replace(prob, p_u_var=bumped))
    assert not random_master(0).identical(dataclasses.replace(random_master(0), tie_break=0.0))


def test_what_the_worker_has_not_reached_the_engine_solves_itself(pool: SolvePool) -> None:
    probs = [random_slave(s, drain=-25.0) for s in range(40)]  # trees: milliseconds each
    pool.submit([(i, "k", p) for i, p in enumerate(probs)])
    last = pool.take(39, "k", probs[39])  # at once: the worker starts from the front
    assert last is MISS and pool.stats["claimed"] == 1
    assert pool.settle(60.0)
    taken = [pool.take(i, "k", p) for i, p in enumerate(probs[:39])]
    assert all(isinstance(t, MmpcResult) for t in taken) and pool.stats["taken"] == 39
    for t, p in zip(taken, probs, strict=False):
        assert isinstance(t, MmpcResult) and same_bits(t, solve_mmpc(p, "exact"))


def test_while_it_waits_the_engine_solves_from_the_back(pool: SolvePool) -> None:
    """The engine waits on the worker's next problem, and meanwhile claims problems from
    the queue's back and solves them (the worker skips them): each taken from there is
    solve_mmpc's, bit for bit, and every problem is taken from one side or the other."""
    probs = [random_slave(s, drain=-25.0) for s in range(40)]
    pool.submit([(i, "k", p) for i, p in enumerate(probs)])
    got = [pool.take(i, "k", p) for i, p in enumerate(probs)]
    assert pool.stats["ahead"] > 0 and pool.stats["taken"] > 0, pool.stats
    assert pool.stats["ahead"] + pool.stats["taken"] == 40, pool.stats
    assert pool.stats["ahead_s"] <= pool.stats["wait_s"]
    for t, p in zip(got, probs, strict=True):
        assert isinstance(t, MmpcResult) and same_bits(t, solve_mmpc(p, "exact"))
    assert not pool._own and not pool._pending
    for _ in range(60):  # the worker drops the batch: the claims behind leave nothing
        if pool._through == pool._seq:
            break
        pool._drain(block=True)
    assert pool._through == pool._seq and not pool._mine and not pool._started


def test_a_dead_worker_is_given_up_and_the_engine_solves(pool: SolvePool,
                                                         caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    assert pool._proc is not None
    pool._proc.kill()
    pool._proc.wait()
    prob = random_slave(3)
    with caplog.at_level(logging.WARNING):
        pool.submit([(0, "k", prob)])
        assert pool.take(0, "k", prob) is MISS
    assert pool.dead and "the engine solves every MMPC problem itself" in caplog.text
    pool.close()  # and closing after is fine


def test_a_worker_running_other_code_is_given_up(monkeypatch: pytest.MonkeyPatch,
                                                caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    p = SolvePool()
    p.start()
    monkeypatch.setattr(ger_abm, "__file__", "/elsewhere/ger_abm/__init__.py")
    with caplog.at_level(logging.WARNING):
        assert not p.wait_ready(60.0)
    assert p.dead and "/elsewhere/" in caplog.text
    p.close()


def test_close_ends_the_worker_and_says_its_memory(pool: SolvePool) -> None:
    proc = pool._proc
    pool.submit([(0, "k", random_slave(4))])
    pool.close()
    assert proc is not None and proc.poll() is not None
    assert pool.stats["worker_peak_rss_mb"] > 10
    # and its CPU in all (its start, importing NumPy, is more than 50 ms), not only solving
    assert pool.stats["worker_process_cpu_s"] > max(0.05, pool.stats["worker_cpu_s"])
    pool.close()


def test_the_model_takes_0_1_or_none() -> None:
    from ger_abm.engine import GridModel
    from ger_abm.errors import ConfigError
    from tests.engine_helpers import random_scenario

    sc = random_scenario(0, n=4)
    for bad in (2, -1, True, "1"):
        with pytest.raises(ConfigError, match="solve_workers"):
            GridModel(sc, solve_workers=bad)  # type: ignore[arg-type]
    assert GridModel(sc).solve_pool is None  # 4 GERs: not worth a process
    model = GridModel(sc, solve_workers=1)
    assert model.solve_pool is not None and model.solve_pool._proc is None  # until run()
    model.solve_pool.close()


def test_claims_of_what_the_worker_is_done_with_leave_nothing_behind(pool: SolvePool) -> None:
    """Results never taken, claims of a batch the worker has dropped: nothing is kept for
    them on either side (a long run's bookkeeping stays bounded)."""
    probs = [random_slave(s) for s in range(40)]
    pool.submit([(i, "k", p) for i, p in enumerate(probs)])
    assert pool.take(20, "k", probs[20]) is MISS  # claimed at once: the worker skips it
    for _ in range(60):  # until the worker has dropped the batch
        pool._drain(block=True)
        if pool._through == pool._seq:
            break
    assert pool._through == pool._seq
    for i, p in enumerate(probs):
        if i != 20:  # solved there, and posed otherwise now: claims of what it is done with
            assert pool.take(i, "another solve", p) is MISS
    assert pool.stats["claimed"] == 1 and pool.stats["mismatched"] == 39
    assert not pool._mine and not pool._results and not pool._started and not pool._pending
    assert pool._outbox is not None and pool._outbox.unwritten == 0
    pool.submit([(99, "k", probs[0])])  # and the worker goes on
    assert pool.settle(60.0) and isinstance(pool.take(99, "k", probs[0]), MmpcResult)


def test_a_solve_that_raises_in_the_worker_is_the_engine_s_to_meet(pool: SolvePool) -> None:
    good = random_slave(5)
    broken = MmpcProblem.prechecked(  # shapes no check saw: the closed form raises
        p_ref=good.p_ref, alpha=good.alpha, p_rn=good.p_rn, p_u_var=good.p_u_var[:3],
        e_init=good.e_init, e_min=good.e_min, e_max=good.e_max, p_bn=good.p_bn,
        eta_ch=good.eta_ch, eta_dis=good.eta_dis, dt_h=good.dt_h, role="slave",
        p_r_given=good.p_r_given,
    )  # fmt: skip
    with pytest.raises(ValueError):
        solve_closed_form(broken)
    pool.submit([(0, "k", broken), (1, "k", good)])
    assert pool.settle(60.0)
    assert pool.take(0, "k", broken) is MISS and pool.stats["failed"] == 1
    assert isinstance(pool.take(1, "k", good), MmpcResult) and not pool.dead


def test_a_worker_that_stops_answering(pool: SolvePool, monkeypatch: pytest.MonkeyPatch) -> None:
    """Stopped mid-solve: the engine waits WAIT_S for that problem, then solves it itself;
    silent with work handed over for STUCK_S: given up."""
    import signal
    import time

    import ger_abm.engine.solve_pool as sp

    monkeypatch.setattr(sp, "WAIT_S", 0.3)
    monkeypatch.setattr(sp, "STUCK_S", 1.0)
    probs = [random_slave(s, t=96, drain=-25.0) for s in range(30)]  # trees: slow
    pool.submit([(i, "k", p) for i, p in enumerate(probs)])
    deadline = time.perf_counter() + 30
    while not pool._started and time.perf_counter() < deadline:
        pool._drain(block=True)
    assert pool._started and pool._proc is not None
    os.kill(pool._proc.pid, signal.SIGSTOP)
    try:
        pool._drain()  # what it sent before it stopped: now _started is what it is on
        while not pool._started:  # it had just finished: let it start another
            os.kill(pool._proc.pid, signal.SIGCONT)
            pool._drain(block=True)
            os.kill(pool._proc.pid, signal.SIGSTOP)
            pool._drain()
        seq = next(iter(pool._started))
        agent = next(a for a, (q, _, _) in pool._pending.items() if q == seq)
        t0 = time.perf_counter()
        assert pool.take(agent, "k", probs[agent]) is MISS
        assert pool.stats["waited_out"] == 1 and pool.stats["claimed"] == 0
        # WAIT_S, not a read's second on top (beside solving the rest ahead meanwhile: the
        # worker is stopped, so the engine solves every other open problem)
        assert time.perf_counter() - t0 - pool.stats["ahead_s"] < 0.3 + 0.2
        assert pool.stats["ahead_s"] > 0 and pool._own
        while not pool.dead and time.perf_counter() - t0 < 30:
            pool._drain(block=True)
        assert pool.dead  # silent for STUCK_S with work handed over
    finally:
        if pool._proc is not None:
            os.kill(pool._proc.pid, signal.SIGCONT)


def test_a_checkout_reached_through_a_link_is_the_same_code(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from pathlib import Path

    real = Path(ger_abm.__file__).resolve().parents[1]
    link = tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    monkeypatch.setattr(ger_abm, "__file__", str(link / "ger_abm" / "__init__.py"))
    p = SolvePool()
    p.start()
    try:
        assert p.wait_ready(60.0) and not p.dead
    finally:
        p.close()


def test_a_worker_idle_longer_than_stuck_s_is_not_given_up(pool: SolvePool,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Silence counts only from when it was given work: a run's long stretch without an
    MMPC instant (or a paused run) is not a stuck worker."""
    import time

    import ger_abm.engine.solve_pool as sp

    monkeypatch.setattr(sp, "STUCK_S", 0.5)
    prob = random_slave(6)
    pool.submit([(0, "k", prob)])
    assert pool.settle(60.0) and isinstance(pool.take(0, "k", prob), MmpcResult)
    for _ in range(20):
        pool._drain(block=True)
        if pool._through == pool._seq:
            break
    time.sleep(0.8)  # idle, longer than STUCK_S
    pool.submit([(1, "k", prob)])
    pool._drain()  # at once: nothing from it yet, and no reason to give it up
    assert not pool.dead
    assert pool.settle(60.0) and isinstance(pool.take(1, "k", prob), MmpcResult)


def test_closing_after_the_worker_died_unseen_is_quiet(pool: SolvePool) -> None:
    proc = pool._proc
    assert proc is not None
    proc.kill()
    proc.wait()
    pool.close()  # writes its stop into a pipe nobody reads: no BrokenPipeError; fds closed
    assert pool._inbox is None and pool._outbox is None and pool._proc is None


def test_a_worker_asked_for_where_it_has_nothing_to_do_is_a_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    import dataclasses as dc

    from ger_abm.engine import GridModel
    from tests.engine_helpers import random_scenario

    sc = random_scenario(0, n=4)
    for other in (dc.replace(sc, mmpc_method="ga"),
                  dc.replace(sc, mmpc_method="exact", mmpc_options={"closed_form": False})):  # fmt: skip
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            assert GridModel(other, solve_workers=1).solve_pool is None
        assert "closed forms only" in caplog.text
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            GridModel(other)  # the default asks for nothing: no warning
        assert "solve worker" not in caplog.text


def test_a_chunk_whose_batch_raises_is_solved_one_by_one() -> None:
    """The worker's chunk: solved together, or, where that raises, one by one, each
    problem's exception its own (the others' results as they would be)."""
    from ger_abm._solve_worker import _solve_chunk, pack, unpack
    from ger_abm.control.mmpc import solve_closed_form, solve_closed_forms
    from tests.engine_helpers import captured_problems

    probs = captured_problems(3, n=8, hours=0.5)[:6]
    packed = [pack(p) for p in probs]
    together, failed = _solve_chunk(packed, 1e-4, 1e-3, solve_closed_form, solve_closed_forms)
    assert failed is None
    assert all(r is None or unpack(r).success for r in together) and any(together)

    def failing_one(problem, gap_rel, gap_abs):  # type: ignore[no-untyped-def]
        if problem.e_init == probs[2].e_init:
            raise ValueError("bad problem")
        return solve_closed_form(problem, gap_rel, gap_abs)

    def failing_many(problems, gap_rel, gap_abs):  # type: ignore[no-untyped-def]
        raise ValueError("bad problem")

    alone, failed = _solve_chunk(packed, 1e-4, 1e-3, failing_one, failing_many)
    assert failed == "ValueError: bad problem"  # the batch's, reported
    assert alone[2] == "ValueError: bad problem"
    for k in (0, 1, 3, 4, 5):
        a, b = together[k], alone[k]
        assert (a is None) == (b is None)
        if a is not None:
            assert unpack(a).p_b.tobytes() == unpack(b).p_b.tobytes()


def test_a_batch_that_raises_in_the_worker_is_reported(pool: SolvePool,
                                                       caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    """The worker says when a chunk's batched solve raised (its problems solved one by
    one): counted, the first exception kept and warned of once; the results stand."""
    with caplog.at_level(logging.WARNING, logger="ger_abm.engine.solve_pool"):
        pool._handle(("batch_failed", "ValueError: a bug in the batch", 16))
        pool._handle(("batch_failed", "ValueError: another", 3))
    assert pool.stats["batch_failed"] == 19
    assert pool.batch_failure == "ValueError: a bug in the batch"
    assert caplog.text.count("batched path raised") == 1
    assert "a bug in the batch" in caplog.text and "another" not in caplog.text
    probs = problems()
    pool.submit([(i, ("k", i), p) for i, p in enumerate(probs)])
    assert pool.settle(60.0)
    assert pool.stats["batch_failed"] == 19  # the real batches did not raise


class _Untouched:
    """A stand-in for the worker's collector where the worker runs in a thread of the test
    (the collector is this process's then: not the test's subject)."""

    threshold = (0, 0, 0)

    def enter(self) -> _Untouched:
        return self

    def restore(self) -> None:
        pass


def test_the_worker_reports_a_batch_that_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    """The worker's loop (in a thread here, its batched solve made to raise, its
    collector left alone): every problem still done, one by one, and the batch's
    exception sent to the engine."""
    import os
    import threading
    import time

    from ger_abm import _gc
    from ger_abm import _solve_worker as worker
    from ger_abm.control import mmpc

    def failing_many(problems, gap_rel, gap_abs):  # type: ignore[no-untyped-def]
        raise ValueError("a bug in the batch")

    monkeypatch.setattr(mmpc, "solve_closed_forms", failing_many)
    monkeypatch.setattr(_gc, "QuietCollector", _Untouched)
    to_worker, from_worker = os.pipe(), os.pipe()
    engine_side = worker.Frames(from_worker[0], to_worker[1])
    thread = threading.Thread(target=worker.serve, daemon=True,
                              args=(worker.Frames(to_worker[0], from_worker[1]),))  # fmt: skip
    thread.start()
    probs = problems()[:8]
    got: list[tuple[object, ...]] = []
    try:
        engine_side.send(("batch", [(seq, worker.pack(p)) for seq, p in enumerate(probs)],
                          1e-4, 1e-3))  # fmt: skip
        deadline = time.monotonic() + 60.0
        while sum(len(m[1]) for m in got if m[0] == "done") < len(probs):
            assert thread.is_alive() and time.monotonic() < deadline, got
            got += engine_side.read(block=True, timeout=1.0)
        engine_side.send(("stop",))
        thread.join(30.0)
        assert not thread.is_alive()
    finally:
        os.close(to_worker[1])  # (the worker sees its end of the pipe close, if still there)
        thread.join(30.0)
        for fd in (to_worker[0], *from_worker):
            os.close(fd)
    failed = [m for m in got if m[0] == "batch_failed"]
    assert failed and all(m[1] == "ValueError: a bug in the batch" for m in failed)
    assert sum(m[2] for m in failed) == len(probs)  # type: ignore[misc]
    for m in got:
        if m[0] == "done":
            for _seq, r in m[1]:
                assert r is None or worker.unpack(r).success  # solved one by one


def test_the_worker_answers_links_asks_a_few_at_a_time_unless_one_waits(
        monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Asks for links' draws that no link waits on are answered FATES_AT_ONCE links at a
    time (problems handed over meanwhile go first, after one answer at most), in the
    order asked; an ask a link waits on, all at once."""
    import threading
    import time

    from ger_abm import _gc
    from ger_abm import _solve_worker as worker

    monkeypatch.setattr(_gc, "QuietCollector", _Untouched)
    n = 2 * worker.FATES_AT_ONCE + 5
    rngs = [np.random.default_rng(s) for s in range(n)]
    to_worker, from_worker = os.pipe(), os.pipe()
    engine_side = worker.Frames(from_worker[0], to_worker[1])
    thread = threading.Thread(target=worker.serve, daemon=True,
                              args=(worker.Frames(to_worker[0], from_worker[1]),))  # fmt: skip
    thread.start()
    got: list[tuple[object, ...]] = []

    def answers(count: int) -> list[list[int]]:
        deadline = time.monotonic() + 60.0
        while sum(len(m[1]) for m in got if m[0] == "fates") < count:  # type: ignore[arg-type]
            assert thread.is_alive() and time.monotonic() < deadline, got
            got.extend(engine_side.read(block=True, timeout=1.0))
        return [[i for i, *_ in m[1]] for m in got if m[0] == "fates"]  # type: ignore[union-attr]

    try:
        engine_side.send(("fates_start", [(r, "exponential", 5.0) for r in rngs], 8))
        engine_side.send(("fates_want", list(range(n)), False))
        calm = answers(n)
        assert [i for a in calm for i in a] == list(range(n))
        assert len(calm) >= 3 and all(len(a) <= worker.FATES_AT_ONCE for a in calm), calm
        got.clear()
        engine_side.send(("fates_want", list(range(n)), True))  # a link waits on it
        assert answers(n) == [list(range(n))]
        engine_side.send(("stop",))
        thread.join(30.0)
        assert not thread.is_alive()
    finally:
        os.close(to_worker[1])
        thread.join(30.0)
        for fd in (to_worker[0], *from_worker):
            os.close(fd)


def test_available_reads_the_pipe_only_until_the_worker_said_hello(pool: SolvePool,
                                                                   monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A dispatch hands its problems over before the engine reads what the worker sent
    meanwhile (``ready`` reads it all): once it has said hello, ``available`` reads nothing."""
    reads = []
    drain = pool._drain
    monkeypatch.setattr(pool, "_drain", lambda *a, **k: (reads.append(1), drain(*a, **k)))
    assert pool.available and not reads
    assert pool.ready and reads
    fresh = SolvePool()
    fresh.start()
    try:
        calls = []
        fresh_drain = fresh._drain
        monkeypatch.setattr(fresh, "_drain", lambda *a, **k: (calls.append(1),
                                                               fresh_drain(*a, **k)))  # fmt: skip
        deadline = time.perf_counter() + 60.0
        while not fresh.available:  # (reads until the hello)
            assert time.perf_counter() < deadline
            time.sleep(0.01)
        assert calls
        calls.clear()
        assert fresh.available and not calls
    finally:
        fresh.close()


def _posed_items() -> tuple[list[tuple[int, str, tuple[object, object]]], list[MmpcProblem]]:
    """A 40-GER meshed network's agents: each one's (source, problem key), and its problem
    as the agent builds it (masters and slaves; a slave with its masters' plans given)."""
    from ger_abm.engine import GridModel
    from tests.scenarios.test_solve_worker import mesh

    model = GridModel(mesh(40, 0.25), solve_workers=0)
    slots = np.arange(model.scenario.horizon) + 3
    rng = np.random.default_rng(1)
    items, want = [], []
    for a in model.ger_agents:
        e = float(model.fleet.e_b[a.index])
        given = {e_: rng.normal(0.0, 10.0, slots.size) for e_, _ in model._master_ports[a.index]}
        items.append((a.index, "k", (a.source, a.problem_key(slots, e, given))))
        want.append(a.mmpc_problem(slots, e, given))
    return items, want


def test_problems_posed_by_source_and_key_are_solved_as_the_agents_own(
    pool: SolvePool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Handed over as (source, key): the worker builds each agent's problem and the results
    taken (from the worker or solved ahead) are solve_mmpc's of the agent's own problem;
    each source crosses once; a key that cannot be built is the engine's to meet."""
    items, want = _posed_items()
    source, key = items[5][2]
    bad = (key[0], float(source.e_max + 1.0).hex(), *key[2:])  # type: ignore[index]
    items[5] = (5, "k", (source, bad))
    import pickle

    sent = []
    real = Frames.post

    def post(self: Frames, data: bytes) -> None:  # (Frames is not compiled: it can be spied)
        sent.append(pickle.loads(data[4:])[0])
        real(self, data)

    monkeypatch.setattr(Frames, "post", post)
    pool.submit(items)
    got = [pool.take(i, "k", items[i][2][1]) for i in range(len(items))]
    assert sent.count("source") == len(items) and got[5] is MISS and pool.stats["failed"] == 1
    for i, (res, problem) in enumerate(zip(got, want, strict=True)):
        if i != 5:
            assert isinstance(res, MmpcResult) and same_bits(res, solve_mmpc(problem, "exact"))
    pool.submit(items[:3])  # the same sources: not sent again
    assert sent.count("source") == len(items)


def test_while_it_waits_the_engine_solves_what_it_takes_next_first(pool: SolvePool) -> None:
    """With the agents it takes next named (SolvePool.expect: a follow step's slaves, say),
    the engine solves their open problems first, from the last of them, and the queue's
    back (problems needed later, left to the worker) only when none of them is left: the
    results, taken from either side, are solve_mmpc's, bit for bit."""
    from ger_abm.engine import solve_pool as sp

    assert pool._proc is not None
    os.kill(pool._proc.pid, signal.SIGSTOP)  # (it solves nothing meanwhile)
    try:
        probs = [random_slave(s, drain=d) for s in range(20) for d in (25.0, -25.0)]
        pool.submit([(i, "k", p) for i, p in enumerate(probs)])
        agent_of = {seq: agent for seq, agent in pool._queue}
        soon = list(range(0, 40, 3))  # 14 of them, spread over the queue
        pool.expect(soon)
        assert pool._solve_ahead()
        first = sorted(agent_of[s] for s in pool._own)
        assert first == sorted(soon[-sp.AHEAD_CHUNK:]), first  # the last 8 named, not 32..39
        assert pool._solve_ahead()  # the 6 named left, then the queue's back
        second = sorted(agent_of[s] for s in pool._own if agent_of[s] not in first)
        rest = [a for a in range(39, -1, -1) if a not in soon][:sp.AHEAD_CHUNK - 6]
        assert second == sorted(soon[:6] + rest), second
        pool.expect(())
    finally:
        os.kill(pool._proc.pid, signal.SIGCONT)
    got = [pool.take(i, "k", p) for i, p in enumerate(probs)]
    assert pool.stats["ahead"] >= 2 * sp.AHEAD_CHUNK, pool.stats  # (and more, as it waits)
    assert pool.stats["ahead"] + pool.stats["taken"] == 40, pool.stats
    for t, p in zip(got, probs, strict=True):
        assert isinstance(t, MmpcResult) and same_bits(t, solve_mmpc(p, "exact"))


def test_what_it_takes_next_and_the_queue_s_back_are_not_solved_twice(
        pool: SolvePool, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """The agents named last in the queue, the back's loop passes over them: each problem of
    a chunk solved ahead once."""
    from ger_abm.engine import solve_pool as sp

    chunks: list[list[int]] = []
    solve = sp.solve_closed_forms

    def spy(problems, gap_rel, gap_abs):  # type: ignore[no-untyped-def]
        chunks.append([id(p) for p in problems])
        return solve(problems, gap_rel, gap_abs)

    monkeypatch.setattr(sp, "solve_closed_forms", spy)
    assert pool._proc is not None
    os.kill(pool._proc.pid, signal.SIGSTOP)
    try:
        probs = [random_slave(s, drain=25.0) for s in range(20)]
        pool.submit([(i, "k", p) for i, p in enumerate(probs)])
        pool.expect([18, 19])
        assert pool._solve_ahead()
        pool.expect(())
    finally:
        os.kill(pool._proc.pid, signal.SIGCONT)
    assert len(chunks) == 1 and len(set(chunks[0])) == len(chunks[0]) == sp.AHEAD_CHUNK, chunks
    got = [pool.take(i, "k", p) for i, p in enumerate(probs)]
    for t, p in zip(got, probs, strict=True):
        assert isinstance(t, MmpcResult) and same_bits(t, solve_mmpc(p, "exact"))


def test_one_of_those_named_that_the_worker_has_not_reached_is_solved_batched(
        pool: SolvePool) -> None:  # fmt: skip
    """Taking the result of a named agent (SolvePool.expect) that the worker has not
    reached, nor is about to: the engine solves it at once with the next named ones, as
    ahead, not on its own (outside expect: claimed, MISS, as before)."""
    from ger_abm.engine import solve_pool as sp

    assert pool._proc is not None
    os.kill(pool._proc.pid, signal.SIGSTOP)  # (its next stays seq 0)
    try:
        probs = [random_slave(s, drain=d) for s in range(20) for d in (25.0, -25.0)]
        pool.submit([(i, "k", p) for i, p in enumerate(probs)])
        pool.expect(list(range(40)))
        got = pool.take(20, "k", probs[20])
        assert isinstance(got, MmpcResult) and same_bits(got, solve_mmpc(probs[20], "exact"))
        assert pool.stats["claimed"] == 0 and pool.stats["ahead"] == 1, pool.stats
        assert len(pool._own) == sp.AHEAD_CHUNK - 1  # (with the last named: 39..33)
        pool.expect(())
        assert pool.take(21, "k", probs[21]) is MISS and pool.stats["claimed"] == 1
    finally:
        os.kill(pool._proc.pid, signal.SIGCONT)
    rest = [pool.take(i, "k", p) for i, p in enumerate(probs) if i not in (20, 21)]
    assert all(isinstance(t, MmpcResult) for t in rest)


def test_a_worker_that_dies_while_the_engine_solves_ahead(pool: SolvePool) -> None:
    """The claim of what it solves ahead finds the worker gone: given up, no exception; the
    engine then solves everything itself."""
    import signal

    assert pool._proc is not None
    os.kill(pool._proc.pid, signal.SIGSTOP)  # (it takes nothing of the batch)
    probs = [random_slave(s) for s in range(40)]
    pool.submit([(i, "k", p) for i, p in enumerate(probs)])
    pool._proc.kill()
    pool._proc.wait()
    assert pool._solve_ahead() is False and pool.dead
    assert all(pool.take(i, "k", p) is MISS for i, p in enumerate(probs))


def test_the_queue_stays_bounded_over_a_long_run(pool: SolvePool,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Whoever is ahead, what lies behind the queue's front is dropped as it grows."""
    import ger_abm.engine.solve_pool as sp

    monkeypatch.setattr(sp, "_TRIM", 50)
    probs = [random_slave(s) for s in range(40)]
    for _ in range(20):
        pool.submit([(i, "k", p) for i, p in enumerate(probs)])
        assert len(pool._queue) <= 2 * 50 + 40
        assert pool.settle(60.0)  # the worker ahead: the engine never waits
        assert all(isinstance(pool.take(i, "k", p), MmpcResult) for i, p in enumerate(probs))
    assert not pool._own and not pool._pending and not pool._results


def test_a_batch_larger_than_the_pipe_reaches_the_worker_while_the_engine_waits(
    pool: SolvePool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What the pipe cannot take at once is written as the worker reads, while the engine
    waits on the batch's first result (not only at the engine's next call to the pool)."""
    import pickle
    import time

    import ger_abm.engine.solve_pool as sp

    monkeypatch.setattr(sp, "AHEAD_RATIO", 1e9)  # (it waits: nothing solved ahead)
    probs = [random_slave(s % 50) for s in range(3000)]
    size = len(pickle.dumps([pack(p) for p in probs]))
    assert size > 2 * sp._PIPE_BYTES  # (more than the pipe holds)
    assert pool._proc is not None
    # The worker stopped while the batch is handed over, so that the pipe fills whatever
    # the machine's load (a busy machine let it read the whole batch as it was written)
    os.kill(pool._proc.pid, signal.SIGSTOP)
    try:
        pool.submit([(i, "k", p) for i, p in enumerate(probs)])
        assert pool._outbox is not None and pool._outbox.unwritten > 0
    finally:
        os.kill(pool._proc.pid, signal.SIGCONT)
    t0 = time.perf_counter()
    first = pool.take(0, "k", probs[0])
    assert isinstance(first, MmpcResult), pool.stats
    assert time.perf_counter() - t0 < 0.5 and pool.stats["waited_out"] == 0


def _dp_stream(n: int, seed: int = 4) -> Any:
    from ger_abm.variation import DpStream

    seeds = np.random.SeedSequence(seed).spawn(n)
    sig = np.linspace(1.0, 20.0, n)
    a = np.exp(-1.0 / np.linspace(2.0, 600.0, n))
    return DpStream([np.random.default_rng(s) for s in seeds], 180, 30, sig,
                    sig * np.sqrt(1.0 - a**2), a)  # fmt: skip


@pytest.mark.parametrize("shared", [True, False])
def test_the_worker_computes_the_variation_s_blocks_as_the_engine(
        shared: bool, monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    """Handed over after its first block, the worker's blocks (through shared memory, or
    whole through the pipe where there is none) are the engine's own, bit for bit, more
    of them than it computes ahead; the stream that took them goes on with the next."""
    if not shared:
        monkeypatch.delattr(os, "memfd_create", raising=False)
    ref, stream = _dp_stream(37), _dp_stream(37)
    want = [ref.next() for _ in range(20)]
    stream.next()
    p = SolvePool()
    p.start()
    try:
        assert p.wait_ready(60.0)
        assert (p._dp_fd >= 0) == shared
        assert p.dp_start(stream)
        for b in range(1, 15):
            got = p.dp_block(b)
            assert got is not None and got.flags.c_contiguous
            assert got.tobytes() == want[b].tobytes()
            stream.took(got)
        assert p.stats["dp_blocks"] == 14
    finally:
        p.close()
    assert p.dp_block(15) is None  # (closed: the engine computes it)
    for b in range(15, 20):
        assert stream.next().tobytes() == want[b].tobytes()


def test_a_worker_that_dies_after_the_variation_is_handed_over(pool: SolvePool) -> None:
    """dp_block finds the worker gone: None, and the stream draws past what it took and
    goes on with the engine's own values."""
    ref, stream = _dp_stream(11), _dp_stream(11)
    want = [ref.next() for _ in range(12)]
    stream.next()
    assert pool.dp_start(stream)
    for b in range(1, 4):
        got = pool.dp_block(b)
        assert got is not None
        stream.took(got)
    assert pool._proc is not None
    pool._proc.kill()
    pool._proc.wait()
    b = 4
    while (got := pool.dp_block(b)) is not None:  # (what it sent before it died)
        assert got.tobytes() == want[b].tobytes()
        stream.took(got)
        b += 1
    assert pool.dead
    for k in range(b, 12):
        assert stream.next().tobytes() == want[k].tobytes()


def test_the_ring_of_blocks_full_while_the_engine_takes_slowly(pool: SolvePool) -> None:
    """The engine takes each block only after the worker has filled every slot it may
    (DP_AHEAD ahead): no slot is written before the engine copied the block it held."""
    import time

    ref, stream = _dp_stream(23, seed=9), _dp_stream(23, seed=9)
    want = [ref.next() for _ in range(25)]
    stream.next()
    assert pool.dp_start(stream) and pool._dp_ring is not None
    for b in range(1, 25):
        time.sleep(0.03)  # (the worker is at its limit again)
        got = pool.dp_block(b)
        assert got is not None and got.tobytes() == want[b].tobytes(), b
        stream.took(got)


def test_a_block_past_the_scenario_s_end_is_computed_when_asked(pool: SolvePool) -> None:
    """The worker computes ahead up to the scenario's last block only; one past it (a run
    past its end), when the engine waits on it."""
    from ger_abm.variation import DpStream

    seeds = np.random.SeedSequence(2).spawn(5)
    sig = np.full(5, 3.0)
    a = np.full(5, 0.9)

    def stream() -> DpStream:
        return DpStream([np.random.default_rng(s) for s in seeds], 4, 6, sig,
                        sig * np.sqrt(1.0 - a**2), a)  # fmt: skip

    ref, s = stream(), stream()
    want = [ref.next() for _ in range(9)]
    s.next()
    assert pool.dp_start(s)
    for b in range(1, 9):
        got = pool.dp_block(b)
        assert got is not None and got.tobytes() == want[b].tobytes(), b
        s.took(got)
    assert not pool.dead


def _links(n: int, seed: int = 3) -> list[Any]:
    from ger_abm.engine.linkspec import LinkSpec
    from ger_abm.engine.network import Link

    specs = [LinkSpec(latency_ms=20, jitter=j, jitter_ms=5.0, loss=0.2)
             for j in ("exponential", "uniform", "normal", "none")]  # fmt: skip
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]
    return [Link(i, i + 1, specs[i % 4], rngs[i]) for i in range(n)]


def _hand_links_over(pool: SolvePool, links: list[Any]) -> None:
    draws = []
    for i, link in enumerate(links):
        rng = link.hand_over(i, pool.fates_want, pool.fates_wait)
        assert rng is not None
        draws.append((rng, link.spec.jitter, link.spec.jitter_ms))
    assert pool.fates_start(draws, 64, lambda i, st, jits, us: links[i].more(st, jits, us))


def test_the_worker_draws_the_links_draws_as_the_links(pool: SolvePool) -> None:
    """Links handed over (the model's way: ``GridModel._hand_links_over``) take the
    worker's draws as they ask for them, some waiting where it has not sent them yet: every
    message's delay and loss are those of the same links drawing their own."""
    ref, links = _links(9), _links(9)
    _hand_links_over(pool, links)
    rng = np.random.default_rng(0)
    for k, i in enumerate(rng.integers(0, 9, 3_000)):
        assert links[i].draw_fate(k) == ref[i].draw_fate(k), k
        if k % 200 == 0 and k < 1_500:  # (the engine reads the pipe now and then: at a
            pool._drain()  # variation block, a tick; then not at all: the links wait)
    assert pool.stats["fates"] >= 3_000 - 9 * 32
    assert pool.stats["fate_waits"] > 0
    assert all(link._ahead is not None for link in links)


def test_links_whose_worker_dies_draw_on_their_own(pool: SolvePool) -> None:
    """The worker killed after the links were handed over: the draws it sent are taken,
    then each link waits in vain (the worker is given up) and draws its own from where
    they leave its generator: the same delays and losses throughout."""
    ref, links = _links(5, seed=8), _links(5, seed=8)
    _hand_links_over(pool, links)
    for k in range(400):
        assert links[k % 5].draw_fate(k) == ref[k % 5].draw_fate(k)
    assert pool._proc is not None
    pool._proc.kill()
    pool._proc.wait()
    for k in range(400, 2_000):
        assert links[k % 5].draw_fate(k) == ref[k % 5].draw_fate(k), k
    assert pool.dead and all(link._ahead is None for link in links)


def test_a_worker_dead_with_a_link_s_ask_unsent_is_given_up_quietly(pool: SolvePool) -> None:
    """A link asks for more draws (sent with the next message to the worker) after the
    worker died: the next read of the pipe finds it gone and gives it up, nothing raises,
    and the link draws its own."""
    ref, links = _links(1, seed=6), _links(1, seed=6)
    _hand_links_over(pool, links)
    pool._drain(block=True, timeout=0.2)
    assert pool._proc is not None
    pool._proc.kill()
    pool._proc.wait()
    for k in range(9):  # (the link reaches its ask)
        assert links[0].draw_fate(k) == ref[0].draw_fate(k)
    assert pool._fate_asks
    assert not pool.ready and pool.dead
    for k in range(9, 300):
        assert links[0].draw_fate(k) == ref[0].draw_fate(k)
