"""Shared pytest fixtures.

``ros_context``: an initialised rclpy context on a fresh, isolated DDS domain
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a domain id in 1..100 unique to the test);
make nodes with ``ros_context.create_node(name)`` and executors with
``ros_context.create_executor(...)`` and they are destroyed / shut down after the test.
rclpy is imported only by tests that use the fixture, so the physics tests run without it.

``asv_down_600``: ten minutes of the asv_down scenario (seed 3) by ``wavebias simulate``, made
once for the session and read (never written) by the tests of ``wavebias report`` and of the
error budget of ``wavebias evaluate``, each of which processes it with its own parameters
(`processed_asv_down_600`).

Files made in the background: a session fixture whose files are made by ``wavebias`` commands
alone (``python -m wavebias_ros.cli ...`` in child processes, `wavebias_child`) is listed in a
``BACKGROUND`` dict, {fixture name: function(folder) -> value}, of this file or of its test
module. When the collected tests need it, the function starts in a thread at the end of the
collection (the thread only waits for its child processes), and the fixture takes its value
from `background` (it waits for the thread, and re-raises its error). Tests run one at a time
in this process, so on a machine with a core to spare the files are made while the tests before
them run (at most two commands at once); the files, the commands and what the tests assert of
them are the same as when the fixture makes them itself (as it does when its thread was not
started). The folders are removed, and child processes still running ended, at the end of the
session.
"""
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def ros_context():
    from wavebias_ros.ros.nodes import graph
    with graph.ros_context() as ctx:
        yield ctx


# ------------------------------------------------------------------ files made in the background

_jobs = {}                 # fixture name -> _Job
_children = set()          # the child processes running
_children_lock = threading.Lock()
_slots = threading.BoundedSemaphore(2)   # at most two commands at once beside the tests
_closing = threading.Event()             # the session is ending: start no more commands


def wavebias_child(argv, log):
    """Run ``python -m wavebias_ros.cli ARGV`` (``wavebias ARGV``) in a child process to its end,
    its stdout and stderr into LOG.out and LOG.err; its exit status."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get('PYTHONPATH')) if p))
    with _slots, open(f'{log}.out', 'w') as out, open(f'{log}.err', 'w') as err:
        with _children_lock:
            if _closing.is_set():
                raise RuntimeError('the test session is ending')
            child = subprocess.Popen([sys.executable, '-m', 'wavebias_ros.cli', *map(str, argv)],
                                     stdout=out, stderr=err, env=env)
            _children.add(child)
        try:
            return child.wait(timeout=900)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
            with _children_lock:
                _children.discard(child)


def checked(argv, log):
    """`wavebias_child`, and an AssertionError with the command's stderr unless it exits 0."""
    rc = wavebias_child(argv, log)
    assert rc == 0, f"wavebias {' '.join(map(str, argv))}: exit status {rc}\n{Path(f'{log}.err').read_text()}"


class _Job(threading.Thread):
    def __init__(self, name, fn):
        super().__init__(name=f'background {name}', daemon=True)
        self.fn, self.folder = fn, Path(tempfile.mkdtemp(prefix=f'wavebias-test-{name}-'))
        self.value = self.error = None

    def run(self):
        try:
            self.value = self.fn(self.folder)
        except BaseException as exc:             # re-raised in the fixture
            self.error = exc


_jobs_lock = threading.Lock()


def _start(name, fn):
    with _jobs_lock:
        if name not in _jobs:
            _jobs[name] = _Job(name, fn)
            _jobs[name].start()
        return _jobs[name]


def background(name, fn):
    """The value of ``fn(folder)`` for the session fixture ``name``: its background thread's
    (started at the end of the collection), else ``fn`` run now."""
    job = _start(name, fn)
    job.join()
    if job.error is not None:
        raise job.error
    return job.value


def pytest_collection_finish(session):
    if session.config.option.collectonly:
        return
    for item in session.items:
        needed = {**BACKGROUND, **getattr(getattr(item, 'module', None), 'BACKGROUND', {})}
        for name, fn in needed.items():
            if name in getattr(item, 'fixturenames', ()):
                _start(name, fn)


def pytest_sessionfinish(session, exitstatus):
    with _children_lock:
        _closing.set()
        for child in _children:
            child.kill()
    for job in _jobs.values():
        job.join(timeout=60)
        shutil.rmtree(job.folder, ignore_errors=True)


# ------------------------------------------------------------------ asv_down_600

def _asv_down_600(d):
    raw = d / 'run.mcap'
    checked(['simulate', '--scenario', 'asv_down', '--duration', '600', '--seed', '3', '-o', raw], d / 'simulate')
    return raw


BACKGROUND = {'asv_down_600': _asv_down_600}


@pytest.fixture(scope='session')
def asv_down_600():
    """The simulated bag (a path), read only."""
    return background('asv_down_600', _asv_down_600)


def processed_asv_down_600(d, params_text):
    """conftest's asv_down_600 bag through ``wavebias process`` with the parameters file
    ``params_text`` into D/out.mcap (for a module's ``BACKGROUND``)."""
    raw = background('asv_down_600', _asv_down_600)
    out, params = d / 'out.mcap', d / 'params.yaml'
    params.write_text(params_text)
    checked(['process', raw, '-o', out, '--params-file', params, '--quiet'], d / 'process')
    return out
