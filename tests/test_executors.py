"""Executors: outcomes in any order with their index, task exceptions as outcomes, dead workers blamed on the
right task while every other task completes."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from motorbench.errors import ParameterError
from motorbench.executors import (
    InlineExecutor,
    ProcessExecutor,
    TaskError,
    available_executors,
    call_safely,
    make_executor,
)

# The task functions must be importable by the worker processes: a small module in tmp_path, put on sys.path
# (the executor hands the parent's sys.path to its workers).
TASKS_MODULE = textwrap.dedent(
    """
    import os
    import signal
    import time

    def square(x):
        time.sleep(0.01 * (x % 3))
        return x * x

    def crashy(x):
        time.sleep(0.02)
        if x == 3:
            os.kill(os.getpid(), signal.SIGSEGV)
        if x == 5:
            os._exit(7)
        if x == 6:
            raise ValueError(f"bad item {x}")
        return x * x

    def all_die(x):
        if x in (1, 2):
            time.sleep(0.2)  # both in flight together
            os._exit(3)
        return x

    def dies_while_sending(x):
        # returns a large result, but its process dies halfway through sending it
        if x == 1:
            import multiprocessing.connection
            import struct

            def half(self, buf):
                data = bytes(buf)
                os.write(self._handle, struct.pack("!i", len(data)) + data[: len(data) // 2])
                os._exit(9)

            multiprocessing.connection.Connection._send_bytes = half
        return bytes(200_000)

    class Unpicklable(Exception):
        def __init__(self, a, b):
            super().__init__(a)
            self.b = b

    def raise_unpicklable(x):
        raise Unpicklable("odd", b=x)
    """
)


@pytest.fixture
def tasks_module(tmp_path, monkeypatch):
    name = f"mb_exec_tasks_{os.getpid()}_{time.monotonic_ns()}"
    (tmp_path / f"{name}.py").write_text(TASKS_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    module = __import__(name)
    yield module
    sys.modules.pop(name, None)


def by_index(outcomes):
    return sorted(outcomes, key=lambda o: o.index)


def test_inline_runs_in_order_and_captures_exceptions(tasks_module):
    outcomes = list(InlineExecutor().map_unordered(tasks_module.crashy, [0, 1, 6]))
    assert [o.index for o in outcomes] == [0, 1, 2]
    assert [o.result for o in outcomes[:2]] == [0, 1]
    err = outcomes[2].error
    assert not outcomes[2].ok and isinstance(err, TaskError)
    assert str(err) == "ValueError: bad item 6"
    assert "Traceback" in err.details and err.kind == "exception"


def test_process_results_match_inline(tasks_module):
    items = list(range(8))
    with ProcessExecutor(2) as ex:
        outcomes = by_index(ex.map_unordered(tasks_module.square, items))
    assert [o.index for o in outcomes] == items
    assert [o.result for o in outcomes] == [x * x for x in items]
    assert all(o.item == x for o, x in zip(outcomes, items, strict=True))


def test_dead_workers_are_blamed_on_their_task_and_the_rest_complete(tasks_module):
    outcomes = by_index(
        ProcessExecutor(2).map_unordered(tasks_module.crashy, range(10), describe=lambda x: f"item{x}")
    )
    assert len(outcomes) == 10
    failed = {o.index: o.error for o in outcomes if not o.ok}
    assert set(failed) == {3, 5, 6}
    assert str(failed[3]).startswith("worker process died (exit code -11")
    assert "while running item3" in str(failed[3])
    assert failed[3].kind == "died" and failed[3].exit_code == -signal.SIGSEGV
    assert str(failed[5]) == "worker process died (exit code 7) while running item5"
    assert str(failed[6]) == "ValueError: bad item 6"
    assert [o.result for o in outcomes if o.ok] == [x * x for x in (0, 1, 2, 4, 7, 8, 9)]


def test_several_in_flight_when_the_pool_breaks_are_rerun_one_at_a_time(tasks_module):
    outcomes = by_index(ProcessExecutor(2).map_unordered(tasks_module.all_die, range(5), describe=str))
    assert [o.ok for o in outcomes] == [True, False, False, True, True]
    assert [o.error.exit_code for o in outcomes if not o.ok] == [3, 3]
    assert [o.result for o in outcomes if o.ok] == [0, 3, 4]


def test_a_worker_dying_while_sending_its_result_does_not_hang_the_pool(tasks_module):
    ex = ProcessExecutor(2)
    ex.poll_interval, ex.stall_grace = 0.05, 0.3
    t0 = time.monotonic()
    outcomes = by_index(ex.map_unordered(tasks_module.dies_while_sending, range(4), describe=str))
    assert time.monotonic() - t0 < 20
    assert [o.ok for o in outcomes] == [True, False, True, True]
    assert str(outcomes[1].error) == "worker process died (exit code 9) while running 1"
    assert all(len(o.result) == 200_000 for o in outcomes if o.ok)


# A pool whose second worker is still starting (``submit`` starts workers on demand, holding the pool's lock) when
# the first dies: Python 3.11's manager thread kills only the workers it knows, then waits for that lock and joins
# the new worker, which nobody stops. Deterministic: the second start returns only after the manager thread has
# begun killing. Run in a child process so that a hang fails this test instead of stalling the suite.
GATED_MODULE = textwrap.dedent(
    """
    import json
    import os
    import sys
    import threading
    import time
    from multiprocessing.context import ForkServerContext, ForkServerProcess

    FOLDER = os.environ["MB_GATE_FOLDER"]  # the pool's first and second worker's pids, once started
    killing = threading.Event()
    started = []

    def pid_of(n):
        with open(os.path.join(FOLDER, f"worker{n}")) as f:
            return int(f.read())

    class GatedProcess(ForkServerProcess):
        def start(self):
            super().start()
            started.append(self)
            if len(started) <= 2:
                path = os.path.join(FOLDER, f"worker{len(started)}")
                with open(path + ".tmp", "w") as f:
                    f.write(str(self.pid))
                os.replace(path + ".tmp", path)
            if len(started) == 2:  # the pool's second worker
                killing.wait(30)
                time.sleep(0.5)  # the manager thread reaches the pool's lock, which submit holds

        def terminate(self):
            killing.set()
            super().terminate()

    class GatedContext(ForkServerContext):
        Process = GatedProcess

    def first_dies(x):
        # In the pool: the first worker dies (whichever item it runs) once the second exists, while submit still
        # holds the lock; the second keeps its item until the first is gone (so that each runs one) and stays
        # alive: the one nobody stops. Run alone (the rerun of the suspects): item 0 dies.
        deadline = time.monotonic() + 30
        while not os.path.exists(os.path.join(FOLDER, "worker2")) and time.monotonic() < deadline:
            time.sleep(0.01)
        if os.getpid() == pid_of(1):
            os._exit(3)
        if os.getpid() == pid_of(2):
            while time.monotonic() < deadline:
                try:
                    os.kill(pid_of(1), 0)
                except ProcessLookupError:
                    break
                time.sleep(0.01)
        elif x == 0:
            os._exit(3)
        return x

    if __name__ == "__main__":
        from gated_pool import GatedContext, first_dies, started  # the workers unpickle these by this name

        from motorbench.executors import ProcessExecutor

        outcomes = ProcessExecutor(2, mp_context=GatedContext()).map_unordered(first_dies, [0, 1], describe=str)
        errors = {o.index: str(o.error) if o.error else o.result for o in outcomes}
        for process in started:
            process.join(timeout=10)
        print(json.dumps({"outcomes": errors, "alive": sum(p.is_alive() for p in started)}))
    """
)


@pytest.mark.skipif(sys.platform == "win32", reason="forkserver is POSIX only")
def test_a_worker_started_while_the_pool_breaks_does_not_hang(tmp_path):
    script = tmp_path / "gated_pool.py"
    script.write_text(GATED_MODULE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path]),
           "MB_GATE_FOLDER": str(tmp_path)}
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env, cwd=tmp_path, start_new_session=True)
    try:
        out, err = child.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        child.communicate()
        pytest.fail("the executor hung after a worker died while another was starting")
    assert child.returncode == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    assert report == {"outcomes": {"0": "worker process died (exit code 3) while running 0", "1": 1}, "alive": 0}


def test_unpicklable_exceptions_become_task_errors(tasks_module):
    (outcome,) = ProcessExecutor(1).map_unordered(tasks_module.raise_unpicklable, [1])
    assert str(outcome.error) == "Unpicklable: odd"


def test_task_error_pickles_and_call_safely_never_raises():
    err = TaskError.died("X@seed0", -11)
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) == "worker process died (exit code -11, SIGSEGV) while running X@seed0"
    assert again.exit_code == -11
    status, value = call_safely(int, "x")
    assert status == "error" and value.type_name == "ValueError"
    assert call_safely(int, "3") == ("ok", 3)


def test_closing_early_stops_the_pool(tasks_module):
    ex = ProcessExecutor(2)
    it = ex.map_unordered(tasks_module.square, range(50))
    first = next(it)
    it.close()
    assert first.ok


def test_make_executor():
    assert isinstance(make_executor("inline"), InlineExecutor)
    ex = make_executor("process", workers=3)
    assert isinstance(ex, ProcessExecutor) and ex.workers == 3
    assert {"process", "inline"} <= set(available_executors())
    with pytest.raises(ParameterError, match="--executor: must be one of"):
        make_executor("threads")
    if "dask" not in available_executors():
        with pytest.raises(ParameterError, match="'dask' is not available"):
            make_executor("dask")
    with pytest.raises(ParameterError, match="workers"):
        ProcessExecutor(0)


@pytest.mark.parametrize("name", ["inline", "process"])
def test_then_adds_items_that_run_on_the_same_executor(tasks_module, name):
    """Items returned by ``then`` join the queue: indices continue the input's, every item runs once."""
    seen = []

    def then(outcome):
        seen.append(outcome.index)
        return [outcome.item + 100] if outcome.item < 100 and outcome.item % 2 == 0 else []

    with make_executor(name, workers=2) as ex:
        outcomes = list(ex.map_unordered(tasks_module.square, [1, 2, 3, 4], then=then))
    items = sorted(o.item for o in outcomes)
    assert items == [1, 2, 3, 4, 102, 104]
    assert sorted(o.index for o in outcomes) == list(range(6)) and sorted(seen) == list(range(6))
    assert all(o.result == o.item ** 2 for o in outcomes)
    assert {o.index for o in outcomes if o.item > 100} == {4, 5}


def test_then_keeps_working_after_a_worker_died(tasks_module):
    def then(outcome):
        return [10] if outcome.item == 3 else []  # 3 kills its worker; its follow-up still runs

    with ProcessExecutor(2) as ex:
        outcomes = {o.item: o for o in ex.map_unordered(tasks_module.crashy, [1, 3, 4], then=then)}
    assert not outcomes[3].ok and outcomes[10].ok and outcomes[10].result == 100


WARM_UP_PROBE = textwrap.dedent(
    """
    import json, sys
    from motorbench.executors import ProcessExecutor, warm_up

    def loaded(name):
        return name in sys.modules

    if __name__ == "__main__":
        warm_up("process", figures=sys.argv[1] == "figures")
        with ProcessExecutor(1) as ex:
            (outcome,) = ex.map_unordered(loaded, ["matplotlib"])
        print(json.dumps({"worker": outcome.result, "parent": "matplotlib" in sys.modules}))
    """
)


@pytest.mark.skipif("forkserver" not in __import__("multiprocessing").get_all_start_methods(),
                    reason="no forkserver on this platform")
@pytest.mark.parametrize("mode", ["figures", "tasks"])
def test_warm_up_starts_the_forkserver_with_the_figure_modules_only_when_asked(tmp_path, mode):
    """A command that draws has matplotlib imported once in the forkserver (its workers inherit it); one that
    does not keeps it out of the workers; the parent imports it in neither case."""
    import json
    import subprocess

    (tmp_path / "probe.py").write_text(WARM_UP_PROBE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path]),
           "MB_GATE_FOLDER": str(tmp_path)}
    done = subprocess.run([sys.executable, str(tmp_path / "probe.py"), mode], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert json.loads(done.stdout.strip().splitlines()[-1]) == {"worker": mode == "figures", "parent": False}, done


def _forkserver_exit_active(_: object) -> bool:
    import motorbench.quick_exit

    return motorbench.quick_exit.armed() == 0


@pytest.mark.skipif("forkserver" not in __import__("multiprocessing").get_all_start_methods(),
                    reason="no forkserver on this platform")
def test_only_the_forkserver_skips_its_teardown():
    """The exit without teardown is armed in the forkserver (its workers inherit the flag), never in a process
    that merely imports the module (this one)."""
    import motorbench.quick_exit

    assert motorbench.quick_exit.armed() is None
    with ProcessExecutor(workers=1) as ex:
        outcomes = list(ex.map_unordered(_forkserver_exit_active, [0]))
    assert [o.result for o in outcomes] == [True]
