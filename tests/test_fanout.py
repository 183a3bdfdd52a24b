"""hil.fanout: tasks in this process and on a local Ray give the same results, finished
results are kept and resumed, a failure is retried once and then reported by name."""

from __future__ import annotations

from pathlib import Path

import pytest

import hil.fanout as fanout
from hil.errors import HilError
from hil.fanout import FanoutOptions, Task, fan_out
from tests import fanout_tasks as ft


def _calls(log) -> list[int]:
    return sorted(int(v) for v in log.read_text().split()) if log.exists() else []


def _squares(log=None) -> list[Task]:
    return [Task(f"square {x}", ft.square, (x, str(log) if log else None), identity=str(x))
            for x in range(5)]


def test_results_come_in_task_order_and_a_task_gets_what_it_needs():
    tasks = [*_squares(), Task("plus", ft.plus, (100,), identity="p", needs=3)]
    seen = []
    out = fan_out(tasks, on_result=lambda i, v, resumed: seen.append((i, v, resumed)))
    assert out.values == [0, 1, 4, 9, 16, 109]
    assert not out.failures and out.resumed == 0
    assert seen[-1] == (5, 109, False)  # the task that needs another runs after it


def test_a_task_may_only_need_another_that_needs_none():
    a = Task("a", ft.square, (1,))
    with pytest.raises(ValueError, match="needs task 0"):
        fan_out([Task("self", ft.square, (1,), needs=0)])
    with pytest.raises(ValueError, match="needs task 1"):
        fan_out([a, Task("b", ft.plus, (1,), needs=0), Task("c", ft.plus, (1,), needs=1)])


def test_a_failing_task_is_retried_once_then_reported_and_the_others_finish(tmp_path):
    tasks = [Task("flaky", ft.flaky, (str(tmp_path / "marker"), 7)),
             Task("broken 3", ft.broken, (3,)), *_squares()[:2],
             Task("needs broken", ft.plus, (1,), needs=1)]
    out = fan_out(tasks)
    assert out.values == [7, None, 0, 1, None]  # flaky passed on its retry
    assert [str(f) for f in out.failures] == ["broken 3: ValueError: case 3 is broken",
                                               "needs broken: needs broken 3, which failed"]
    with pytest.raises(HilError, match=r"sweep: 2 of 5 failed: broken 3: ValueError"):
        out.raise_failures("sweep")


def test_finished_results_are_kept_and_a_second_run_resumes_without_running_them(tmp_path):
    log = tmp_path / "calls.txt"
    options = FanoutOptions(store=tmp_path / "store")
    first = fan_out(_squares(log), options)
    assert _calls(log) == [0, 1, 2, 3, 4]
    again = fan_out(_squares(log), options)
    assert again.values == first.values and again.resumed == 5
    assert _calls(log) == [0, 1, 2, 3, 4]  # nothing ran a second time
    fresh = fan_out(_squares(log), FanoutOptions(store=tmp_path / "store", fresh=True))
    assert fresh.resumed == 0 and _calls(log) == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]


def test_an_interrupted_sweep_resumes_where_it_stopped(tmp_path):
    log = tmp_path / "calls.txt"
    options = FanoutOptions(store=tmp_path / "store")

    def stop_after_two(i, value, resumed):
        if i == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fan_out(_squares(log), options, stop_after_two)
    assert _calls(log) == [0, 1]
    out = fan_out(_squares(log), options)
    assert out.resumed == 2 and out.values == [0, 1, 4, 9, 16]
    assert _calls(log) == [0, 1, 2, 3, 4]


def test_a_change_to_the_code_or_the_case_is_a_new_key(monkeypatch):
    task = _squares()[2]
    key = task.key()
    assert Task(task.label, task.fn, task.args, identity="other").key() != key
    monkeypatch.setattr(fanout, "code_fingerprint", lambda: "another build")
    assert task.key() != key


def test_a_bad_ray_address_is_one_line_naming_it():
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(HilError, match=rf"^--ray-address 127.0.0.1:{port}: no Ray cluster "
                                       r"answers there \(Connection refused\)$"):
        fan_out(_squares(), FanoutOptions(ray_address=f"127.0.0.1:{port}"))
    with pytest.raises(HilError, match="expected HOST:PORT"):
        fanout.check_address("head-node")


def test_without_ray_installed_the_error_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(HilError, match=r"pip install 'pigcnn-hil\[ray\]'"):
        fan_out(_squares(), FanoutOptions(jobs=2))
    # one worker needs no Ray
    assert fan_out(_squares(), FanoutOptions(jobs=1)).values == [0, 1, 4, 9, 16]


@pytest.mark.ray
@pytest.mark.slow
def test_a_local_ray_gives_what_this_process_gives_and_retries_and_reports_the_same(tmp_path):
    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(ft)  # the workers do not see tests/
    tasks = [*_squares(), Task("plus", ft.plus, (100,), needs=3),
             Task("flaky", ft.flaky, (str(tmp_path / "marker"), 7)),
             Task("broken 3", ft.broken, (3,)), Task("needs broken", ft.plus, (1,), needs=7)]
    here = fan_out(tasks, FanoutOptions(jobs=1))
    (tmp_path / "marker").unlink()
    on_ray = fan_out(tasks, FanoutOptions(jobs=2))
    assert on_ray.values == here.values == [0, 1, 4, 9, 16, 109, 7, None, None]
    assert [str(f) for f in on_ray.failures] == [str(f) for f in here.failures]
    assert not ray.is_initialized()  # the local Ray it started is shut down


@pytest.mark.ray
@pytest.mark.slow
def test_a_folder_named_hil_where_the_command_runs_does_not_shadow_the_package(tmp_path,
                                                                            monkeypatch):
    """Ray puts the driver's working folder on its workers' import path; `hil export --out
    hil/model/bundled` in a reader's folder makes such a hil/ there."""
    (tmp_path / "hil" / "model" / "bundled").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    tasks = [Task(f"fingerprint {k}", fanout.code_fingerprint) for k in range(2)]
    out = fan_out(tasks, FanoutOptions(jobs=2))
    assert not out.failures, out.failures
    assert out.values == [fanout.code_fingerprint()] * 2
    assert Path.cwd() == tmp_path  # the command's own folder is left as it was
