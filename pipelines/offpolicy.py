"""The off-policy learner loop shared by the training pipelines (SAC now, MVDeepMDP later).

    for each collector batch (10 transitions from one actor):
        store it in the prioritized buffer (frame-once)
        once the buffer holds `learning_starts` transitions: `updates_per_batch` updates, each
            sample -> updater.update(batch) -> priorities from the TD error
        push the new policy weights to the actors
        log (tqdm + TorchRL loggers), checkpoint, stop at `total_env_steps`

The updater is anything with `update(batch) -> dict` that writes `td_error` into the batch and has
`state_dict`/`load_state_dict` (optimizer states and update counter), e.g. `SACUpdater`.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
from tqdm.auto import tqdm

from peginsert.pipelines.checkpoint import load_checkpoint, save_checkpoint


class NonFiniteActionError(FloatingPointError):
    pass


class OffPolicyLoop:
    """Runs collection and learning; holds the counters a checkpoint needs to resume."""

    def __init__(self, *, collector, buffer, updater, modules: Mapping[str, torch.nn.Module], loggers,
                 run_dir: str | Path, total_env_steps: int, learning_starts: int = 400,
                 updates_per_batch: int = 1, log_every_env_steps: int = 1000,
                 checkpoint_every_env_steps: int = 5000, save_buffer: bool = False, success_window: int = 50,
                 config: Mapping | None = None, progress: bool = True,
                 on_log: Callable[[dict], None] | None = None):
        if updates_per_batch < 0 or total_env_steps < 1:
            raise ValueError(f"need updates_per_batch >= 0 and total_env_steps >= 1, got {updates_per_batch}, "
                             f"{total_env_steps}")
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
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0, "successes": 0, "wall_time_s": 0.0}
        self.recent_success = collections.deque(maxlen=success_window)
        self.history: list[dict] = []

    # --- checkpoints --------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoints" / "last.pt"

    def _optimizers(self) -> dict:
        state = self.updater.state_dict()
        return {k: getattr(self.updater, k) for k, v in state.items() if k.endswith("optimizer") and v is not None}

    def save(self) -> Path:
        counters = dict(self.counters, num_updates=int(getattr(self.updater, "num_updates", 0)))
        extra = {"recent_success": [float(x) for x in self.recent_success], "history": self.history}
        return save_checkpoint(self.checkpoint_path, modules=self.modules, optimizers=self._optimizers(),
                               counters=counters, config=self.config,
                               replay_buffer=self.buffer if self.save_buffer else None, extra=extra)

    def resume(self, path: str | Path) -> None:
        state = load_checkpoint(path, modules=self.modules, optimizers=self._optimizers(),
                                replay_buffer=self.buffer if self.save_buffer else None)
        counters = dict(state["counters"])
        self.updater.num_updates = int(counters.pop("num_updates", 0))
        self.counters.update(counters)
        self.recent_success.extend(state["extra"].get("recent_success", []))
        self.history = list(state["extra"].get("history", []))

    # --- the loop ----------------------------------------------------------------------------------
    def _record_episodes(self, data) -> None:
        done = data.get(("next", "done")).reshape(-1)
        if done.any():
            success = data.get(("next", "success")).reshape(-1)[done]
            self.counters["episodes"] += int(done.sum())
            self.counters["successes"] += int(success.sum())
            self.recent_success.extend(float(s) for s in success)

    def success_rate(self) -> float:
        return sum(self.recent_success) / len(self.recent_success) if self.recent_success else 0.0

    def run(self) -> dict:
        start, last_log, last_ckpt = time.time() - self.counters["wall_time_s"], self.counters["env_steps"], \
            self.counters["env_steps"]
        bar = tqdm(total=self.total_env_steps, initial=self.counters["env_steps"], desc="train",
                   disable=not self.progress, dynamic_ncols=True)
        update_time, session_updates, last_log_time = 0.0, 0, time.time()
        stats = collections.defaultdict(list)  # loss terms of the updates since the last log row
        try:
            for data in self.collector:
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
                        batch = self.buffer.sample()
                        try:
                            out = self.updater.update(batch)
                        except FloatingPointError:
                            self.save()
                            raise
                        for key, value in out.items():
                            if isinstance(value, float):
                                stats[key].append(value)
                        self.buffer.update_tensordict_priority(batch)
                        self.counters["updates"] += 1
                        session_updates += 1
                    update_time += time.time() - t0
                self.collector.update_policy_weights_()
                self.counters["wall_time_s"] = time.time() - start
                bar.update(data.numel())
                steps = self.counters["env_steps"]
                if steps - last_log >= self.log_every or steps >= self.total_env_steps:
                    now = time.time()
                    row = {"env_steps": steps, "updates": self.counters["updates"],
                           "wall_time_s": self.counters["wall_time_s"],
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
                    self.save()
                    last_ckpt = steps
                if steps >= self.total_env_steps:
                    break
        finally:
            bar.close()
            self.collector.shutdown()
        self.save()
        return dict(self.counters, success_rate=self.success_rate())
