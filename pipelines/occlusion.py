"""Sensor occlusion: which observations a trained policy's success rests on.

Each condition holds some observation keys fixed for the whole episode, as a sensor that stopped updating would,
at one of two readings (`Condition.source`):
* "reference": the reset observation of one fixed reference episode of the same cell (part, board, test case 1,
  sensor settings), drawn with a seed no evaluation trial uses. What the sensor showed about *this* episode (the
  hidden placement error, the grasp) is gone.
* "episode": this episode's own reset observation. What it showed at the start stays; only the feedback during
  the episode is gone.
Then the usual evaluation runs (`peginsert.pipelines.evaluation.evaluate`: same trial seeds, same rows schema).
Both readings are in the observation distribution (a real frame, a real free-air wrench), so a drop in success
measures what the live sensor contributed rather than the reaction to an input never seen (zeros would be that);
a static frame while the tool moves is still a combination training never showed, which "episode" bounds.

In the `realistic` cell the pose cannot show the board's hidden placement error: a policy that succeeds with
the cameras held at the reference reading has solved the task by force-guided search, one that fails has used
what it saw, and "episode" tells whether it needed more than the first frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import Compose, Transform

from peginsert.envs import make_env
from peginsert.envs.mdp import CAMERA_KEYS

__all__ = ["CONDITIONS", "REFERENCE_SEED", "Condition", "HeldAtReset", "HeldObservation", "OccludedPolicy",
           "OccludedPolicyFactory", "condition_label", "condition_transform", "evaluate_occluded", "held_transform", "occlusion_markdown", "plot_occlusion",
           "reference_observation", "split_method", "wilson_interval", "write_occlusion_markdown"]


@dataclass(frozen=True)
class Condition:
    keys: tuple[str, ...]       # observation keys held
    source: str = "reference"   # "reference": a reference episode's reset reading; "episode": this episode's


#: condition name -> held keys and reading ("none": the live policy)
CONDITIONS: dict[str, Condition] = {
    "none": Condition(()),
    "cameras": Condition(CAMERA_KEYS),
    "cameras_frozen": Condition(CAMERA_KEYS, "episode"),
    "wrench": Condition(("wrench",)),
    "cameras+wrench": Condition((*CAMERA_KEYS, "wrench")),
    "pose": Condition(("pose",)),
}
# evaluation trial seeds are 31-bit hashes (`trial_seed`); one fixed value for the reference episode
REFERENCE_SEED = 987_654_321


class HeldObservation(Transform):
    """Replaces `key` by a fixed `value` (broadcast over batch dims): the smallest hook, `_apply_transform`.
    The spec is unchanged: the value is a reading of the same sensor."""

    def __init__(self, key: str, value: torch.Tensor):
        super().__init__(in_keys=[key], out_keys=[key])
        self.register_buffer("value", torch.as_tensor(value).detach().clone())

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        if observation.shape[-self.value.ndim:] != self.value.shape:
            raise ValueError(f"{self.in_keys[0]}: observation shape {tuple(observation.shape)} does not end with "
                             f"the held reading's {tuple(self.value.shape)}")
        return self.value.to(observation.device, observation.dtype).expand_as(observation).clone()


class HeldAtReset(Transform):
    """Replaces `key` by its reading at the episode's first step (where the env's `InitTracker` sets
    `is_init`): a sensor that froze after the reset. Stateful: it must see an episode's steps in order. It needs
    the step's `is_init` beside the observation, so it overrides `forward` (the hook that reads the tensordict; the
    policy wrapper applies it to the env's tensordicts), not `_apply_transform`."""

    def __init__(self, key: str, init_key: str = "is_init"):
        super().__init__(in_keys=[key], out_keys=[key])
        self.init_key = init_key
        self.held: torch.Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        observation, init = tensordict.get(key), tensordict.get(self.init_key, None)
        if init is None:
            raise KeyError(f"HeldAtReset({key!r}) needs {self.init_key!r} in the tensordict (an InitTracker env)")
        batch = tensordict.batch_size
        start = init.reshape(*batch, *([1] * (observation.ndim - len(batch))))
        if self.held is None or self.held.shape != observation.shape:
            if not bool(init.all()):
                raise RuntimeError(f"HeldAtReset({key!r}): the first tensordict it sees must be a reset one")
            self.held = observation.clone()
        self.held = torch.where(start, observation, self.held)
        return tensordict.set(key, self.held.clone())


def reference_observation(keys: Sequence[str], *, part: str, board: str | None, test_case: int = 1,
                          seed: int = REFERENCE_SEED, env_kwargs: Mapping[str, Any] | None = None) -> dict[str, torch.Tensor]:
    """The reset observation of `keys` in the reference episode (`make_env(..., seed=seed)`)."""
    env = make_env(part=part, board=board, test_case=test_case, seed=seed, **dict(env_kwargs or {}))
    try:
        td = env.reset()
        missing = [k for k in keys if k not in td.keys()]
        if missing:
            raise ValueError(f"observation key(s) {missing} are not observed in this cell; it observes "
                             f"{sorted(k for k in td.keys() if isinstance(k, str))}")
        return {k: td.get(k).clone() for k in keys}
    finally:
        env.close()


def held_transform(reference: Mapping[str, torch.Tensor]) -> Compose:
    return Compose(*(HeldObservation(k, v) for k, v in reference.items()))


class OccludedPolicy(nn.Module):
    """`policy` fed the env's tensordict with the held keys replaced (on a shallow copy: the harness keeps
    the live readings); `reset(seed=)` is passed on to policies with episode state (the baselines)."""

    def __init__(self, policy, held: Transform):
        super().__init__()
        self.policy, self.held = policy, held

    def reset(self, seed: int | None = None) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset(seed=seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.policy(self.held(tensordict.copy()))


class OccludedPolicyFactory:
    """Picklable `policy_factory(env)` for `evaluate(workers > 1)`: the inner factory's policy, occluded."""

    def __init__(self, factory, held: Transform):
        self.factory, self.held = factory, held

    def __call__(self, env):
        return OccludedPolicy(self.factory(env), self.held)


def condition_transform(name: str, *, part: str, board: str | None,
                        env_kwargs: Mapping[str, Any] | None = None) -> Transform | None:
    """The transform that holds condition `name`'s keys (None for "none"); a "reference" condition reads its
    values from test case 1's reference episode of the cell."""
    if name not in CONDITIONS:
        raise ValueError(f"unknown occlusion condition {name!r}; choose from {list(CONDITIONS)}")
    condition = CONDITIONS[name]
    if not condition.keys:
        return None
    if condition.source == "episode":
        return Compose(*(HeldAtReset(k) for k in condition.keys))
    return held_transform(reference_observation(condition.keys, part=part, board=board, env_kwargs=env_kwargs))


def evaluate_occluded(policy_factory, conditions: Sequence[str], *, part: str, board: str | None,
                      test_cases: Sequence[int], trials: int, seed: int = 0, method: str = "policy",
                      env_kwargs: Mapping[str, Any] | None = None, progress: bool = True,
                      workers: int = 1) -> list[dict[str, Any]]:
    """Evaluation rows (the `COLUMNS` schema) per condition; `method` reads "<method>, <condition> held"
    ("<method>" for "none"). Every condition's reference comes from test case 1's reference episode."""
    from peginsert.pipelines.evaluation import evaluate

    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise ValueError(f"unknown occlusion condition(s) {unknown}; choose from {list(CONDITIONS)}")
    rows: list[dict[str, Any]] = []
    for name in conditions:
        held = condition_transform(name, part=part, board=board, env_kwargs=env_kwargs)
        factory = policy_factory if held is None else OccludedPolicyFactory(policy_factory, held)
        rows += evaluate(factory, parts=[part], boards=[board], test_cases=list(test_cases), trials=int(trials),
                         seed=int(seed), env_kwargs=env_kwargs, progress=progress, workers=workers,
                         method_name=condition_label(method, name))
    return rows


# --- reporting ------------------------------------------------------------------------------------------
def condition_label(method: str, condition: str) -> str:
    """The `method` column of a condition's rows: "<method>, <condition> held", "<method>" for "none"."""
    return method if not CONDITIONS[condition].keys else f"{method}, {condition} held"


def split_method(method: str) -> tuple[str, str]:
    """("<run>", "<condition>") of a row's method ("<run>, <condition> held", or "<run>" for "none")."""
    for condition in CONDITIONS:
        suffix = f", {condition} held"
        if condition != "none" and method.endswith(suffix):
            return method[: -len(suffix)], condition
    return method, "none"


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(trials)).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _table(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str], dict]:
    cells = {(*split_method(str(r["method"])), int(r["test_case"])): r for r in rows}
    runs = list(dict.fromkeys(run for run, _, _ in cells))
    conditions = [c for c in CONDITIONS if any(c == cond for _, cond, _ in cells)]
    return runs, conditions, cells


def _success_cell(row: Mapping[str, Any] | None) -> str:
    if row is None:
        return "-"
    low, high = wilson_interval(row["successes"], row["trials"])
    return f"{100 * row['success_rate']:.0f} [{100 * low:.0f}-{100 * high:.0f}]"


def occlusion_markdown(rows: Sequence[Mapping[str, Any]], heading: str = "#") -> str:
    """Per test case: success % [95 % Wilson interval] per run (rows) and held sensor (columns)."""
    runs, conditions, cells = _table(rows)
    out = [f"{heading} Sensor occlusion", "",
           "Success rate [%] and its 95 % Wilson interval with the named sensors held (`scripts/occlusion_eval.py`, "
           "`peginsert.pipelines.occlusion`): `none` is the live policy, `<sensor> held` a reference episode's reset "
           "reading, `cameras_frozen held` each episode's own first frame.", ""]
    for tc in sorted({tc for _, _, tc in cells}):
        trials = sorted({int(r["trials"]) for (_, _, t), r in cells.items() if t == tc})
        out += [f"{heading}# Test case {tc} ({', '.join(map(str, trials))} trials)", "",
                "| run | " + " | ".join(f"{c} held" if c != "none" else "none" for c in conditions) + " |",
                "|---" * (len(conditions) + 1) + "|"]
        for run in runs:
            out.append(f"| {run} | " + " | ".join(_success_cell(cells.get((run, c, tc))) for c in conditions) + " |")
        out.append("")
    return "\n".join(out)


def write_occlusion_markdown(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(occlusion_markdown(rows))
    return path


def plot_occlusion(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Grouped bars (run x held sensor) of the first test case's success, with Wilson intervals."""
    import matplotlib

    from peginsert.pipelines.eval_report import save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    runs, conditions, cells = _table(rows)
    tc = min(t for _, _, t in cells)
    width = 0.8 / max(1, len(conditions))
    fig, ax = plt.subplots(figsize=(3.5 + 0.45 * len(runs) * len(conditions), 3.2))
    for j, c in enumerate(conditions):
        x, y, err = [], [], [[], []]
        for i, run in enumerate(runs):
            r = cells.get((run, c, tc))
            if r is None:
                continue
            low, high = wilson_interval(r["successes"], r["trials"])
            x.append(i + (j - (len(conditions) - 1) / 2) * width)
            y.append(100 * r["success_rate"])
            err[0].append(100 * (r["success_rate"] - low))
            err[1].append(100 * (high - r["success_rate"]))
        ax.bar(x, y, width, yerr=np.array(err), capsize=2, label="none" if c == "none" else f"{c} held")
    ax.set_xticks(range(len(runs)), runs, fontsize=8)
    ax.set_ylabel(f"success, test case {tc} [%]")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save_figure(fig, path)
