"""The off-policy learner loop shared by the training pipelines (SAC, MVDeepMDP).

    for each collector batch (10 transitions from one actor):
        store it in the prioritized buffer (frame-once)
        once the buffer holds `learning_starts` transitions: `updates_per_batch` updates, each
            sample -> updater.update(batch) -> priorities from the TD error
            (with a source buffer mixed in: part of each batch from it, the rest from this run's)
        push the new policy weights to the actors (RayCollector: to the actor that delivered the batch, by
            the collector itself when the learner asks for the next one)
        log (tqdm + TorchRL loggers), checkpoint, stop at `total_env_steps` (or at `max_episodes` episodes, or after `stop_after_successes` successes in a row)

The updater is anything with `update(batch) -> dict` that writes `td_error` into the batch and has
`state_dict`/`load_state_dict` (optimizer states and update counter) and an `optimizers` mapping (name ->
optimizer), e.g. `peginsert.components.offpolicy_update.OffPolicyUpdater`.

Lifetime: the loop owns the collector, whose actor processes start when it is built. `run()` (resume
included) shuts them down on every way out: normal end, any exception, SIGTERM and Ctrl-C; `close()`
and `with loop:` cover the time between building the loop and running it. An env that loses its
connection inside `run()` (a robot bridge whose cell went away: a ConnectionError from the collector)
saves a checkpoint and re-raises. SIGTERM / SIGINT during `run()` save a checkpoint at the next safe
point (between batches or updates; at once while waiting for the actors), shut the actors down and raise `TrainingInterrupted`. A second signal stops at once
without saving (the previous checkpoint stays intact: saves are atomic).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import signal
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
from tqdm.auto import tqdm

from peginsert.pipelines.checkpoint import load_checkpoint, save_checkpoint
from peginsert.pipelines.collection import pushes_weights_itself
from peginsert.pipelines.cpu_time import process_tree_cpu_s

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class NonFiniteActionError(FloatingPointError):
    pass


class TrainingInterrupted(BaseException):
    """SIGTERM or SIGINT (Ctrl-C) stopped `OffPolicyLoop.run()`; the actors are shut down.

    A BaseException like KeyboardInterrupt, so that `except Exception` blocks between the signal and
    the caller do not swallow it. `checkpoint`: the file to resume from (None if there is none),
    `saved`: whether it was written on this interruption, `exit_code`: 128 + signal number.
    """

    def __init__(self, signum: int, *, checkpoint: Path | None = None, saved: bool = False,
                 env_steps: int | None = None, detail: str = ""):
        self.signum, self.checkpoint, self.saved, self.env_steps = int(signum), checkpoint, saved, env_steps
        where = f" at env step {env_steps}" if env_steps is not None else ""
        if saved:
            state = f"checkpoint saved to {checkpoint}"
        elif checkpoint is not None:
            state = f"no checkpoint saved; the previous one, {checkpoint}, is intact"
        else:
            state = "no checkpoint saved"
        super().__init__(f"{self.signal_name} stopped training{where}; {state}" + (f" ({detail})" if detail else ""))

    @property
    def signal_name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _Stop(BaseException):
    """Internal: a stop signal acted on inside `run()`; `save`: the learner state is consistent."""

    def __init__(self, signum: int, save: bool):
        super().__init__(signum, save)
        self.signum, self.save = signum, save


def last_checkpoint_path(run_dir: str | Path) -> Path:
    """Where a run's learner loop keeps its latest checkpoint."""
    return Path(run_dir) / "checkpoints" / "last.pt"


def source_rows(fraction: float, batch_size: int) -> int:
    """Rows of each `batch_size` batch that :meth:`OffPolicyLoop.mix_in_buffer` takes from the source buffer."""
    n = round(float(fraction) * batch_size)
    if not 0.0 < float(fraction) < 1.0 or not 0 < n < batch_size:
        raise ValueError(f"the source buffer's share of each batch must leave both buffers at least one of the "
                         f"{batch_size} transitions, i.e. lie in (0, 1); got {fraction!r}")
    return n


class OffPolicyLoop:
    """Runs collection and learning; holds the counters a checkpoint needs to resume."""

    def __init__(self, *, collector, buffer, updater, modules: Mapping[str, torch.nn.Module], loggers,
                 run_dir: str | Path, total_env_steps: int, learning_starts: int = 400,
                 updates_per_batch: int = 1, log_every_env_steps: int = 1000,
                 checkpoint_every_env_steps: int = 5000, save_buffer: bool = False, success_window: int = 50,
                 max_episodes: int | None = None, stop_after_successes: int | None = None,
                 config: Mapping | None = None, progress: bool = True,
                 on_log: Callable[[dict], None] | None = None, shutdown_timeout_s: float = 10.0,
                 failure_shutdown_timeout_s: float = 2.0):
        if updates_per_batch < 0 or total_env_steps < 1 or (max_episodes is not None and max_episodes < 1):
            collector.shutdown()  # the loop owns the running actors: none may outlive a failed construction
            raise ValueError(f"need updates_per_batch >= 0, total_env_steps >= 1 and max_episodes None or >= 1, got "
                             f"{updates_per_batch}, {total_env_steps}, {max_episodes}")
        if stop_after_successes is not None and int(stop_after_successes) < 1:
            collector.shutdown()
            raise ValueError(f"stop_after_successes must be None or >= 1, got {stop_after_successes}")
        self.max_episodes = None if max_episodes is None else int(max_episodes)
        self.stop_after_successes = None if stop_after_successes is None else int(stop_after_successes)
        self.collector, self.buffer, self.updater = collector, buffer, updater
        self.modules = dict(modules)
        self.loggers = loggers
        self.run_dir = Path(run_dir)
        self.total_env_steps = int(total_env_steps)
        self.learning_starts = int(learning_starts)
        self.updates_per_batch = int(updates_per_batch)
        self.log_every = int(log_every_env_steps)
        self.checkpoint_every = int(checkpoint_every_env_steps)
        self.save_buffer = save_buffer
        self.config = dict(config or {})
        self.progress = progress
        self.on_log = on_log
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0, "successes": 0, "wall_time_s": 0.0,
                         "cpu_time_s": 0.0}  # cpu: this run's own CPU seconds, learner + actors (cpu_time.py)
        self._cpu_origin: float | None = None  # process-tree CPU reading at which this run's cpu_time_s was 0
        self.recent_success = collections.deque(maxlen=success_window)
        self.history: list[dict] = []
        self.episode_log: list[dict] = []  # every finished episode: episode (1-based), env_steps, success
        self.shutdown_timeout_s = float(shutdown_timeout_s)
        self.failure_shutdown_timeout_s = float(failure_shutdown_timeout_s)
        self._closed = False
        self._stop_signal: int | None = None  # set by the signal handler, acted on at the next safe point
        self._stop_handled = False
        self._interruptible = False  # waiting on the actors: a signal may interrupt at once
        self._consistent = True  # False while a resume is half done: such a state must not be saved
        self._saved_at: tuple | None = None
        self.source_buffer = None  # mix_in_buffer(): another run's transitions, a fixed share of every batch
        self._source_batch = 0

    # --- checkpoints --------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return last_checkpoint_path(self.run_dir)

    def _optimizers(self) -> dict:
        return {f"{name}_optimizer": opt for name, opt in self.updater.optimizers.items()}

    def _refresh_cpu_time(self) -> None:
        """cpu_time_s up to now; read at log rows and periodic checkpoints only (the reading lists the process
        tree), so the last log row and the returned counters agree."""
        if self._cpu_origin is not None:
            self.counters["cpu_time_s"] = process_tree_cpu_s() - self._cpu_origin

    def save(self) -> Path:
        counters = dict(self.counters, num_updates=int(getattr(self.updater, "num_updates", 0)))
        extra = {"recent_success": [float(x) for x in self.recent_success], "history": self.history,
                 "episode_log": self.episode_log}
        path = save_checkpoint(self.checkpoint_path, modules=self.modules, optimizers=self._optimizers(),
                               counters=counters, config=self.config,
                               replay_buffer=self.buffer if self.save_buffer else None, extra=extra)
        self._saved_at = (counters["env_steps"], counters["num_updates"])
        return path

    def resume(self, path: str | Path) -> None:
        self._consistent = False
        state = load_checkpoint(path, modules=self.modules, optimizers=self._optimizers(),
                                replay_buffer=self.buffer if self.save_buffer else None)
        counters = dict(state["counters"])
        self.updater.num_updates = int(counters.pop("num_updates", 0))
        self.counters.update(counters)
        self.recent_success.extend(state["extra"].get("recent_success", []))
        self.history = list(state["extra"].get("history", []))
        self.episode_log = list(state["extra"].get("episode_log", []))
        self._consistent = True
        log.info(f"resumed from {state['path']} at env step {self.counters['env_steps']}, "
                 f"update {self.updater.num_updates}")

    def initialize_from(self, path: str | Path, with_buffer: bool = False) -> None:
        """Start from another run's weights and optimizer states (fine-tuning: same hyperparameters, learning
        goes on), with this run's own counters, history and episodes starting at zero. `with_buffer`: start
        from that run's replay buffer too, so its transitions stay in the sampling mix (new ones are added
        at the buffer's highest priority, which favours them until their TD errors are known)."""
        self._consistent = False
        state = load_checkpoint(path, modules=self.modules, optimizers=self._optimizers(), restore_rng=False,
                                replay_buffer=self.buffer if with_buffer else None)
        self._consistent = True
        if not pushes_weights_itself(self.collector):  # the actors act with these weights from the first batch
            self.collector.update_policy_weights_()
        log.info(f"initialized from {state['path']} (trained {state['counters'].get('env_steps', '?')} env steps"
                 + (f"; its buffer: {len(self.buffer)} transitions)" if with_buffer else ")"))

    def mix_in_buffer(self, path: str | Path, buffer, fraction: float) -> None:
        """Beyond the thesis, RLPD's symmetric sampling (Ball et al. 2023, 50/50): `buffer` (empty, built like this
        run's) is filled with the replay buffer of checkpoint `path` and kept apart, never written to; every batch
        then takes :func:`source_rows` transitions from it and the rest from this run's own buffer, whose size alone
        counts for `learning_starts`. The source is not in this run's checkpoints: call this on a resume too."""
        batch = int(self.buffer.batch_size)
        n_source = source_rows(fraction, batch)
        load_checkpoint(path, modules={}, optimizers={}, replay_buffer=buffer, restore_rng=False)
        if len(buffer) < n_source:
            raise ValueError(f"the replay buffer of {path} holds {len(buffer)} transitions, fewer than its share of "
                             f"each batch ({n_source})")
        self.source_buffer, self._source_batch = buffer, n_source
        log.info(f"mixing {len(buffer)} transitions of {path}'s buffer in: {n_source} of every {batch} sampled")

    def _sample(self):
        if self.source_buffer is None:
            return self.buffer.sample()
        # the two buffers' frame-once sampling rebuilds each next frame from its own storage, so each samples
        # its share and the halves are concatenated (TorchRL's ReplayBufferEnsemble samples the members'
        # storages directly, without that step)
        own = int(self.buffer.batch_size) - self._source_batch
        with warnings.catch_warnings():  # each buffer keeps its full batch size; its share is asked for here
            warnings.filterwarnings("ignore", message="Got conflicting batch_sizes", category=UserWarning)
            return torch.cat([self.source_buffer.sample(self._source_batch), self.buffer.sample(own)])

    def _update_priority(self, batch) -> None:
        if self.source_buffer is None:
            self.buffer.update_tensordict_priority(batch)
            return
        self.source_buffer.update_tensordict_priority(batch[:self._source_batch])
        self.buffer.update_tensordict_priority(batch[self._source_batch:])

    # --- lifetime ------------------------------------------------------------------------------------
    def close(self, failed: bool = False) -> None:
        """Shut the collector's actors down: idempotent, bounded, never raises (a failing shutdown must
        not mask the error that got us here; leftover actors are killed). `failed`: on an error or a
        signal, allow `failure_shutdown_timeout_s` only: an actor still starting up (imports, env build)
        cannot answer the close request, and waiting for it would only delay the exit."""
        if self._closed:
            return
        self._closed = True
        timeout = min(self.shutdown_timeout_s, self.failure_shutdown_timeout_s) if failed else self.shutdown_timeout_s
        try:
            # torchrl: ask the actors to close, join, then terminate and kill within the timeout
            self.collector.shutdown(timeout=timeout)
        except Exception as err:
            warnings.warn(f"shutting down {type(self.collector).__name__} failed ({type(err).__name__}: {err}); "
                          "killing its actor processes", RuntimeWarning, stacklevel=2)
        finally:
            for proc in getattr(self.collector, "procs", None) or ():
                try:
                    if proc.is_alive():
                        proc.kill()
                        proc.join(1.0)
                except (AttributeError, OSError, ValueError):  # already closed or reaped
                    pass

    def __enter__(self) -> OffPolicyLoop:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(failed=exc_type is not None)

    def _on_stop_signal(self, signum, frame) -> None:
        if self._stop_handled:  # TrainingInterrupted is on its way out; the actors are being shut down
            return
        first = self._stop_signal is None
        self._stop_signal = signum
        if not first or self._interruptible:
            # a second signal means "now"; while waiting on the actors no learner state is half-updated
            raise _Stop(signum, save=first and self._consistent)

    @contextlib.contextmanager
    def _stop_signals_handled(self):
        """SIGTERM/SIGINT handlers for the duration of `run()`; the previous ones are restored after.
        Only in the main thread (Python's rule); an ignored signal (SIG_IGN) stays ignored."""
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                current = signal.getsignal(sig)
                if current is not None and current != signal.SIG_IGN:  # None: installed outside Python
                    previous[sig] = signal.signal(sig, self._on_stop_signal)
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _check_stop(self) -> None:
        """A safe point: act on a signal received since the last one."""
        if self._stop_signal is not None:
            raise _Stop(self._stop_signal, save=self._consistent)

    @contextlib.contextmanager
    def _waiting_on_actors(self):
        """A call into the collector, which changes no learner state: a stop signal interrupts it at once.
        It may never return otherwise: torchrl waits forever for a batch or a weight-push ack from an actor
        that is gone (e.g. Ctrl-C in a terminal reaches the whole process group, actors included)."""
        self._interruptible = True
        try:
            self._check_stop()
            yield
        finally:
            self._interruptible = False

    def _check_actors(self) -> None:
        for i, proc in enumerate(getattr(self.collector, "procs", None) or ()):
            if not proc.is_alive():
                raise RuntimeError(f"actor process {i} (pid {proc.pid}) exited with code {proc.exitcode} at env "
                                   f"step {self.counters['env_steps']}; torchrl would wait for it forever")

    def _interrupted(self, signum: int, save: bool) -> TrainingInterrupted:
        saved, detail = False, ""
        if save:
            try:
                if self._saved_at != (self.counters["env_steps"], int(getattr(self.updater, "num_updates", 0))) \
                        or not self.checkpoint_path.exists():
                    self.save()
                saved = True
            except _Stop:
                detail = "a second signal interrupted the save"
            except Exception as err:  # report, but still stop as asked
                detail = f"saving failed: {type(err).__name__}: {err}"
        self._stop_handled = True
        checkpoint = self.checkpoint_path if saved or self.checkpoint_path.exists() else None
        return TrainingInterrupted(signum, checkpoint=checkpoint, saved=saved, env_steps=self.counters["env_steps"],
                                   detail=detail)

    # --- the loop ----------------------------------------------------------------------------------
    def _record_episodes(self, data) -> None:
        done = data.get(("next", "done")).reshape(-1)
        if done.any():
            success = data.get(("next", "success")).reshape(-1)[done]
            steps = self.counters["env_steps"]
            for s in success:
                self.counters["episodes"] += 1
                self.episode_log.append({"episode": self.counters["episodes"], "env_steps": steps,
                                         "success": float(s)})
            self.counters["successes"] += int(success.sum())
            self.recent_success.extend(float(s) for s in success)

    def _episode_budget_reached(self) -> bool:
        """`max_episodes` finished, or the last `stop_after_successes` episodes all succeeded."""
        if self.max_episodes is not None and self.counters["episodes"] >= self.max_episodes:
            return True
        n = self.stop_after_successes
        return n is not None and len(self.episode_log) >= n and all(e["success"] for e in self.episode_log[-n:])

    def success_rate(self) -> float:
        return sum(self.recent_success) / len(self.recent_success) if self.recent_success else 0.0

    def run(self, resume_from: str | Path | None = None) -> dict:
        """Resume from `resume_from` (if given), collect and learn until `total_env_steps`, save a final
        checkpoint; returns the counters and the success rate. The actors are shut down on return and on
        every exception; SIGTERM/SIGINT raise `TrainingInterrupted` after saving (see the module doc)."""
        if self._closed:
            raise RuntimeError("this OffPolicyLoop is closed (its collector was shut down); build a new one")
        self._stop_signal, self._stop_handled = None, False
        failed = True
        try:
            with self._stop_signals_handled():
                try:
                    if resume_from is not None:
                        self.resume(resume_from)
                    self._train()
                except _Stop as stop:
                    raise self._interrupted(stop.signum, save=stop.save) from None
                except KeyboardInterrupt:  # SIGINT without our handler (not the main thread, or ignored by us)
                    raise self._interrupted(signal.SIGINT, save=self._consistent) from None
            failed = False
        finally:
            self.close(failed=failed)
        return dict(self.counters, success_rate=self.success_rate())

    def _train(self) -> None:
        start, last_log, last_ckpt = time.time() - self.counters["wall_time_s"], self.counters["env_steps"], \
            self.counters["env_steps"]
        self._cpu_origin = process_tree_cpu_s() - self.counters["cpu_time_s"]
        update_time, session_updates, last_log_time = 0.0, 0, time.time()
        stats = collections.defaultdict(list)  # loss terms of the updates since the last log row
        iterator = iter(self.collector)
        with tqdm(total=self.total_env_steps, initial=self.counters["env_steps"], desc="train",
                  disable=not self.progress, dynamic_ncols=True) as bar:
            while self.counters["env_steps"] < self.total_env_steps and not self._episode_budget_reached():
                try:
                    with self._waiting_on_actors():
                        data = next(iterator, None)
                except ConnectionError as err:  # a robot bridge lost its cell: keep what was learned, stop
                    err.add_note(f"state saved to {self.save()} at env step {self.counters['env_steps']}; "
                                 f"rerun with resume=auto once the cell answers again")
                    raise
                if data is None:  # the collector's total_frames are done
                    self._refresh_cpu_time()
                    break
                if not torch.isfinite(data.get("action")).all():
                    self.save()
                    raise NonFiniteActionError(f"the policy produced a non-finite action at env step "
                                               f"{self.counters['env_steps']}; state saved to {self.checkpoint_path}")
                data = data.reshape(-1)
                self.buffer.extend(data)
                self.counters["env_steps"] += data.numel()
                self._record_episodes(data)
                if len(self.buffer) >= self.learning_starts:
                    t0 = time.time()
                    for _ in range(self.updates_per_batch):
                        self._check_stop()
                        batch = self._sample()
                        try:
                            out = self.updater.update(batch)
                        except FloatingPointError as err:
                            err.add_note(f"state saved to {self.save()} (at env step {self.counters['env_steps']})")
                            raise
                        for key, value in out.items():
                            if isinstance(value, float):
                                stats[key].append(value)
                        self._update_priority(batch)
                        self.counters["updates"] += 1
                        session_updates += 1
                    update_time += time.time() - t0
                with self._waiting_on_actors():
                    self._check_actors()
                    if not pushes_weights_itself(self.collector):
                        self.collector.update_policy_weights_()
                self.counters["wall_time_s"] = time.time() - start
                bar.update(data.numel())
                steps = self.counters["env_steps"]
                last_batch = steps >= self.total_env_steps or self._episode_budget_reached()
                if steps - last_log >= self.log_every or last_batch:
                    now = time.time()
                    self._refresh_cpu_time()
                    row = {"env_steps": steps, "updates": self.counters["updates"],
                           "wall_time_s": self.counters["wall_time_s"], "cpu_time_s": self.counters["cpu_time_s"],
                           "train/success_rate": self.success_rate(), "train/episodes": self.counters["episodes"],
                           # env steps per wall-clock second; learner updates per second spent updating
                           "speed/env_steps_per_s": (steps - last_log) / max(now - last_log_time, 1e-9),
                           "speed/updates_per_s": session_updates / update_time if update_time else 0.0}
                    row.update({f"loss/{k}": sum(v) / len(v) for k, v in stats.items() if v})
                    stats.clear()
                    self.history.append(row)
                    self.loggers.log_scalars({k: v for k, v in row.items() if k != "env_steps"}, step=steps)
                    bar.set_postfix(success=f"{row['train/success_rate']:.2f}",
                                    env_sps=f"{row['speed/env_steps_per_s']:.0f}",
                                    ups=f"{row['speed/updates_per_s']:.1f}")
                    if self.on_log is not None:
                        self.on_log(row)
                    last_log, last_log_time = steps, now
                if steps - last_ckpt >= self.checkpoint_every:
                    self._refresh_cpu_time()
                    self.save()
                    last_ckpt = steps
                if last_batch:
                    break
        self.save()
        self._check_stop()  # asked to stop during the last batch: exit non-zero (the state is saved)
