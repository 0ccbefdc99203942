"""The learner loop owns the Ape-X actors: a failing resume, a NaN loss and SIGTERM each end
`scripts/train.py` within seconds, non-zero, with no actor process left; SIGTERM saves a checkpoint
that a `resume=auto` rerun continues from.

Each run is a subprocess in its own session (process group = its pid), so "no actor left" is "the group
is empty" and a failing test kills the whole group. Events are timed from markers that a small wrapper
script (written into tmp_path: it patches, then runs scripts/train.py as __main__) prints when it fails
the resume or injects the NaN; SIGTERM is timed by the test itself. Two fast in-process tests check the
mechanism with a stand-in collector: a failing shutdown does not mask the error, the SIGTERM handler is
installed only during `run()`, and a SIGTERM while waiting on the actors saves and raises at once.
"""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from peginsert.pipelines.offpolicy import OffPolicyLoop, TrainingInterrupted

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "scripts" / "train.py"
# the async (Ape-X) collector with one actor process, tiny networks, no evaluation, no TensorBoard
TINY = ["pipeline=sac_state", "collector=apex", "collector.num_actors=1", "progress=false", "eval.trials=0",
        "report.baselines_dir=null", "logger.backends=[csv]", "model.hidden=[32,32]", "buffer.batch_size=32",
        "train.learning_starts=100", "collector.init_random_frames=100", "train.updates_per_batch=1",
        "train.log_every_env_steps=50", "train.checkpoint_every_env_steps=100", "train.total_env_steps=100000"]
START_TIMEOUT_S = 120  # start-up (imports, env build) until the event, on a possibly busy machine
# event -> process exit. Measured 5-8 s on 2 cores shared with 3 training runs, ~4 s of it the interpreter's
# own teardown (torch, torchrl); a hang, or waiting the full 10 s graceful actor shutdown, exceeds it.
EXIT_WITHIN_S = 12
GROUP_EMPTY_WITHIN_S = 5  # after the exit (the multiprocessing resource tracker leaves on its own)

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process groups from /proc")

WRAPPER = """
import os, runpy, sys, time
import torch
from peginsert.pipelines import offpolicy, sac

def mark(event):
    print(f"[lifetime-test] {event} @ {time.time():.3f}", file=sys.stderr, flush=True)

def marking_failure(function):
    def wrapped(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        except Exception:
            mark("resume failed")
            raise
    return wrapped
# the checkpoint is read twice on resume: for its episode log before the actors start, then by the loop
sac.resumed_episode_log = marking_failure(sac.resumed_episode_log)
offpolicy.OffPolicyLoop.resume = marking_failure(offpolicy.OffPolicyLoop.resume)

NAN_AT = int(os.environ.get("LIFETIME_TEST_NAN_AT_UPDATE", "0"))
_init = offpolicy.OffPolicyLoop.__init__
def __init__(self, *args, **kwargs):
    _init(self, *args, **kwargs)
    update, calls = self.updater.update, [0]
    def nan_update(batch):
        calls[0] += 1
        if calls[0] == NAN_AT:  # NaN critics: the real updater then finds loss_qvalue non-finite
            params = self.modules["loss"].qvalue_network_params
            with torch.no_grad():
                for p in params.values(include_nested=True, leaves_only=True):
                    p.fill_(float("nan"))
            mark(f"nan injected at env step {self.counters['env_steps']}")
        return update(batch)
    if NAN_AT:
        self.updater.update = nan_update
offpolicy.OffPolicyLoop.__init__ = __init__

sys.argv = [sys.argv[1], *sys.argv[2:]]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


# --- helpers ----------------------------------------------------------------------------------------
def group_members(pgid: int) -> list[int]:
    """Live (non-zombie) processes of process group `pgid`."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":  # fields: state, ppid, pgrp, ...
            members.append(int(entry.name))
    return members


def wait_group_empty(pgid: int, timeout: float) -> list[int]:
    deadline = time.time() + timeout
    while (left := group_members(pgid)) and time.time() < deadline:
        time.sleep(0.1)
    return left


class Run:
    """scripts/train.py (or the wrapper) in a new session, output into `log`."""

    def __init__(self, argv: list[str], log: Path, env: dict | None = None):
        self.log = log
        self.file = open(log, "w")
        self.proc = subprocess.Popen([sys.executable, *argv], cwd=ROOT, stdout=self.file, stderr=subprocess.STDOUT,
                                     start_new_session=True, env={**os.environ, "MUJOCO_GL": "egl", **(env or {})})
        self.pgid = self.proc.pid

    def output(self) -> str:
        return self.log.read_text()

    def wait_for(self, text: str, timeout: float = START_TIMEOUT_S) -> str:
        """The first output line containing `text`."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            for line in self.output().splitlines():
                if text in line:
                    return line
            if self.proc.poll() is not None:
                pytest.fail(f"exited with {self.proc.returncode} before printing {text!r}:\n{self.output()[-3000:]}")
            time.sleep(0.1)
        pytest.fail(f"no {text!r} within {timeout} s:\n{self.output()[-3000:]}")

    def wait_exit(self, timeout: float) -> float:
        """Exit time; fails (the group is killed afterwards) when the process is still running."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running {timeout} s after the event (group {group_members(self.pgid)}):\n"
                        f"{self.output()[-3000:]}")
        return time.time()

    def kill_group(self) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pgid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=10)
        self.file.close()


@contextlib.contextmanager
def running(argv, log, env=None):
    run = Run([str(a) for a in argv], log, env)
    try:
        yield run
    finally:
        run.kill_group()  # a failing test leaves nothing behind


def marker_time(line: str) -> float:
    return float(line.rsplit("@", 1)[1])


def counters(path: Path) -> dict:
    return torch.load(path, weights_only=True)["counters"]


def assert_prompt_clean_exit(run: Run, event_time: float, exit_time: float) -> None:
    print(f"exit {exit_time - event_time:.2f} s after the event")  # shown with pytest -s
    assert exit_time - event_time < EXIT_WITHIN_S, f"exit took {exit_time - event_time:.1f} s after the event"
    left = wait_group_empty(run.pgid, GROUP_EMPTY_WITHIN_S)
    assert not left, f"processes left in the run's group: {left}"


@pytest.fixture
def wrapper(tmp_path):
    path = tmp_path / "train_wrapper.py"
    path.write_text(WRAPPER)
    return path


# --- in-process: the mechanism, with a stand-in collector (no env, no actor) -------------------------
class StandInCollector:
    """Records the SIGTERM handler seen while iterating; `on_iter` runs instead of collecting."""

    procs = ()

    def __init__(self, on_iter, shutdown_error=None):
        self.on_iter, self.shutdown_error, self.shutdowns, self.handler = on_iter, shutdown_error, 0, None

    def __iter__(self):
        self.handler = signal.getsignal(signal.SIGTERM)
        self.on_iter()
        yield  # pragma: no cover

    def shutdown(self, timeout=None):
        self.shutdowns += 1
        if self.shutdown_error is not None:
            raise self.shutdown_error


def stand_in_loop(tmp_path, collector):
    updater = SimpleNamespace(num_updates=0, state_dict=dict, optimizers={})
    return OffPolicyLoop(collector=collector, buffer=None, updater=updater, modules={}, loggers=None,
                         run_dir=tmp_path, total_env_steps=10, progress=False)


@pytest.fixture
def sigterm_guard():
    """Should the loop not install its handler, a SIGTERM sent by a test must not end pytest."""
    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    yield signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, previous)


def test_failing_shutdown_does_not_mask_the_error_and_handlers_are_restored(tmp_path, sigterm_guard):
    def broken():
        raise ValueError("collector broke")

    collector = StandInCollector(broken, shutdown_error=RuntimeError("shutdown broke too"))
    loop = stand_in_loop(tmp_path, collector)
    with pytest.raises(ValueError, match="collector broke"), pytest.warns(RuntimeWarning, match="shutdown broke"):
        loop.run()
    assert collector.shutdowns == 1 and collector.handler == loop._on_stop_signal
    assert signal.getsignal(signal.SIGTERM) is sigterm_guard
    loop.close()  # idempotent
    assert collector.shutdowns == 1


def test_sigterm_while_waiting_on_actors_saves_and_raises(tmp_path, sigterm_guard):
    def blocked():  # as torchrl waiting for a batch that never comes
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)

    collector = StandInCollector(blocked)
    loop = stand_in_loop(tmp_path, collector)
    t0 = time.time()
    with pytest.raises(TrainingInterrupted, match="SIGTERM stopped training at env step 0; checkpoint saved") as info:
        loop.run()
    assert time.time() - t0 < 10 and info.value.exit_code == 143 and info.value.saved
    assert info.value.checkpoint == loop.checkpoint_path and loop.checkpoint_path.exists()
    assert collector.shutdowns == 1 and signal.getsignal(signal.SIGTERM) is sigterm_guard


# --- end to end: scripts/train.py with the Ape-X collector --------------------------------------------
def test_corrupt_checkpoint_on_resume_exits_promptly_without_actors(tmp_path, wrapper):
    run_dir = tmp_path / "run"
    ckpt = run_dir / "checkpoints" / "last.pt"
    ckpt.parent.mkdir(parents=True)
    torch.save({"format": "peginsert-checkpoint", "weights": torch.randn(4096)}, ckpt)
    ckpt.write_bytes(ckpt.read_bytes()[:2000])  # truncated, as by an interrupted copy
    with running([wrapper, TRAIN, *TINY, "resume=auto", f"hydra.run.dir={run_dir}"], tmp_path / "out.log") as run:
        event = marker_time(run.wait_for("[lifetime-test] resume failed"))
        exit_time = run.wait_exit(EXIT_WITHIN_S + 5)
        out = run.output()
        assert run.proc.returncode != 0
        assert "CheckpointError" in out and str(ckpt) in out and "corrupt or truncated" in out, out[-3000:]
        assert_prompt_clean_exit(run, event, exit_time)


def test_nan_loss_saves_and_exits_promptly_without_actors(tmp_path, wrapper):
    run_dir = tmp_path / "run"
    ckpt = run_dir / "checkpoints" / "last.pt"
    with running([wrapper, TRAIN, *TINY, f"hydra.run.dir={run_dir}"], tmp_path / "out.log",
                 env={"LIFETIME_TEST_NAN_AT_UPDATE": "30"}) as run:
        line = run.wait_for("[lifetime-test] nan injected")
        exit_time = run.wait_exit(EXIT_WITHIN_S + 5)
        out = run.output()
        assert run.proc.returncode != 0
        assert "loss_qvalue" in out and f"state saved to {ckpt}" in out, out[-3000:]
        nan_step = int(line.split("env step ")[1].split()[0])
        assert counters(ckpt)["env_steps"] == nan_step and counters(ckpt)["updates"] == 29
        assert_prompt_clean_exit(run, marker_time(line), exit_time)


def test_sigterm_saves_exits_143_and_resume_continues(tmp_path):
    run_dir = tmp_path / "run"
    ckpt = run_dir / "checkpoints" / "last.pt"
    args = [TRAIN, *TINY, f"hydra.run.dir={run_dir}"]
    with running(args, tmp_path / "first.log") as run:
        deadline = time.time() + START_TIMEOUT_S
        while not (ckpt.exists() and counters(ckpt)["env_steps"] >= 300):  # learning since env step 100
            assert run.proc.poll() is None, run.output()[-3000:]
            assert time.time() < deadline, f"no checkpoint past env step 300 in {START_TIMEOUT_S} s"
            time.sleep(0.2)
        seen = counters(ckpt)["env_steps"]
        assert len(group_members(run.pgid)) >= 2, "the learner and its actor process"
        event = time.time()
        run.proc.send_signal(signal.SIGTERM)  # the learner only, as a job scheduler's kill of the main pid
        exit_time = run.wait_exit(EXIT_WITHIN_S + 5)
        out = run.output()
        assert run.proc.returncode == 143, out[-3000:]
        assert f"checkpoint saved to {ckpt}" in out and "resume=auto" in out, out[-3000:]
        assert_prompt_clean_exit(run, event, exit_time)
    saved = counters(ckpt)
    assert saved["env_steps"] >= seen and saved["updates"] > 0
    history = torch.load(ckpt, weights_only=True)["extra"]["history"]

    with running([*args, "resume=auto", f"train.total_env_steps={saved['env_steps'] + 100}"],
                 tmp_path / "second.log") as run:
        run.wait_exit(START_TIMEOUT_S)
        out = run.output()
        assert run.proc.returncode == 0, out[-3000:]
        assert f"resumed from {ckpt} at env step {saved['env_steps']}, update {saved['num_updates']}" in out
        assert not group_members(run.pgid) or not wait_group_empty(run.pgid, GROUP_EMPTY_WITHIN_S)
    final = counters(ckpt)
    assert final["env_steps"] >= saved["env_steps"] + 100 and final["updates"] > saved["updates"]
    resumed_history = torch.load(ckpt, weights_only=True)["extra"]["history"]
    assert resumed_history[:len(history)] == history  # the first session's learning curve carried over


def test_stop_after_successes_ends_the_episode_budget_at_the_first_run_of_successes(tmp_path):
    from tensordict import TensorDict

    updater = SimpleNamespace(num_updates=0, state_dict=dict, optimizers={})
    loop = OffPolicyLoop(collector=StandInCollector(lambda: None), buffer=None, updater=updater, modules={},
                         loggers=None, run_dir=tmp_path, total_env_steps=10, progress=False, max_episodes=8,
                         stop_after_successes=3)

    def episodes(*success):  # one finished episode per entry, as the collector's ("next", done/success) hold them
        n = len(success)
        return TensorDict({"next": {"done": torch.ones(n, 1, dtype=torch.bool),
                                    "success": torch.tensor(success, dtype=torch.bool).reshape(n, 1)}}, [n])

    loop._record_episodes(episodes(True, True, False, True))
    assert not loop._episode_budget_reached()  # 1 success in a row
    loop._record_episodes(episodes(True))
    assert not loop._episode_budget_reached()
    loop._record_episodes(episodes(True))
    assert loop._episode_budget_reached() and loop.counters["episodes"] == 6
    plain = OffPolicyLoop(collector=StandInCollector(lambda: None), buffer=None, updater=updater, modules={},
                          loggers=None, run_dir=tmp_path, total_env_steps=10, progress=False, max_episodes=2)
    plain._record_episodes(episodes(True))
    assert not plain._episode_budget_reached()
    plain._record_episodes(episodes(False))
    assert plain._episode_budget_reached()  # max_episodes alone
    with pytest.raises(ValueError, match="stop_after_successes must be None or >= 1, got 0"):
        OffPolicyLoop(collector=StandInCollector(lambda: None), buffer=None, updater=updater, modules={},
                      loggers=None, run_dir=tmp_path, total_env_steps=10, progress=False, stop_after_successes=0)
