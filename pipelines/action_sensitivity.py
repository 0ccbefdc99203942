"""Action sensitivity: how much a trained policy's action depends on each sensor, along its own episodes.

Sensor occlusion (`occlusion.py`) measures success with a sensor held, which says nothing about a policy that
fails anyway, as most representation learners do in `realistic`. This asks the question one step earlier: at
every step of the live policy's evaluation episodes, how far does its deterministic action move when one
occlusion condition's keys are replaced by their held reading (`occlusion.CONDITIONS`), against how far it
moves over the episodes?

    change(c)   = mean_t ||a(o_t) - a(held_c(o_t))||_2
    spread      = mean_t ||a(o_t) - mean_t' a(o_t')||_2
    relative(c) = change(c) / spread

relative(c) ~ 0: the policy ignores what condition c holds; ~ 1: holding it moves the action as much as
everything that varies along the episodes does. The episodes are the live policy's (the held actions are never
executed), so every condition is measured on the same states.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import Transform

from peginsert.pipelines.occlusion import CONDITIONS, condition_transform

__all__ = ["COLUMNS", "ActionSensitivity", "action_sensitivity", "load_sensitivity_rows", "sensitivity_markdown",
           "write_sensitivity_rows"]

COLUMNS = ["method", "part", "board", "test_case", "trials", "success_rate", "condition", "steps",
           "action_abs_mean", "action_change", "action_spread", "relative_change"]


class ActionSensitivity(nn.Module):
    """`policy` run live, and beside it on each held copy of the observation; the held actions only go into
    the statistics (`summary`). `reset(seed=)` is passed on, as the harness calls it per trial."""

    def __init__(self, policy: nn.Module, held: Mapping[str, Transform], action_key: str = "action"):
        super().__init__()
        if not held:
            raise ValueError("ActionSensitivity needs at least one held condition")
        self.policy, self.held, self.action_key = policy, dict(held), action_key
        self.actions: list[torch.Tensor] = []
        self.changes: dict[str, list[torch.Tensor]] = {name: [] for name in self.held}

    def reset(self, seed: int | None = None) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset(seed=seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.copy()  # before the live pass writes its own keys into the harness's tensordict
        out = self.policy(tensordict)
        live = out.get(self.action_key).detach()
        self.actions.append(live.reshape(-1, live.shape[-1]).clone())
        with torch.no_grad():
            for name, held in self.held.items():
                other = self.policy(held(observation.copy())).get(self.action_key)
                self.changes[name].append((live - other).norm(dim=-1).reshape(-1))
        return out

    def summary(self) -> list[dict[str, float]]:
        """One row per held condition: steps, action_change, action_spread and relative_change (module doc), and
        action_abs_mean, the mean |a| over steps and dimensions (near the action bound: a saturated policy)."""
        if not self.actions:
            raise RuntimeError("ActionSensitivity.summary: the policy has not been called yet")
        actions = torch.cat(self.actions)
        spread = float((actions - actions.mean(0)).norm(dim=-1).mean())
        abs_mean = float(actions.abs().mean())
        rows = []
        for name, changes in self.changes.items():
            change = float(torch.cat(changes).mean())
            rows.append({"condition": name, "steps": len(actions), "action_abs_mean": abs_mean, "action_change": change,
                         "action_spread": spread, "relative_change": change / spread if spread > 0 else float("nan")})
        return rows


def action_sensitivity(policy: nn.Module, conditions: Sequence[str], *, part: str, board: str | None,
                       test_case: int = 1, trials: int = 10, seed: int = 0, method: str = "policy",
                       env_kwargs: Mapping[str, Any] | None = None, progress: bool = False) -> list[dict[str, Any]]:
    """Rows (`COLUMNS`) of `policy`'s sensitivity to each condition, over `trials` evaluation episodes of one
    test case (the harness's trial seeds, so the episodes are those of `evaluate`)."""
    from peginsert.pipelines.evaluation import ConstantPolicyFactory, evaluate

    names = [c for c in conditions if c != "none"]
    held = {name: condition_transform(name, part=part, board=board, env_kwargs=env_kwargs) for name in names}
    probe = ActionSensitivity(policy, held)
    [row] = evaluate(ConstantPolicyFactory(probe), parts=[part], boards=[board], test_cases=[int(test_case)],
                     trials=int(trials), seed=int(seed), env_kwargs=env_kwargs, progress=progress, workers=1,
                     method_name=method)
    base = {k: row[k] for k in ("method", "part", "board", "test_case", "trials", "success_rate")}
    return [{**base, **stats} for stats in probe.summary()]


def write_sensitivity_rows(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return path


def load_sensitivity_rows(path: str | Path) -> list[dict[str, Any]]:
    numeric = {"test_case": int, "trials": int, "steps": int, "success_rate": float, "action_abs_mean": float,
               "action_change": float, "action_spread": float, "relative_change": float}
    with Path(path).open(newline="") as f:
        return [{k: numeric[k](v) if k in numeric else v for k, v in row.items()} for row in csv.DictReader(f)]


def sensitivity_markdown(rows: Sequence[Mapping[str, Any]], heading: str = "#") -> str:
    """Per run: success, action spread, and relative_change per held condition (the module doc's formula)."""
    runs = list(dict.fromkeys(str(r["method"]) for r in rows))
    conditions = [c for c in CONDITIONS if any(r["condition"] == c for r in rows)]
    cells = {(str(r["method"]), r["condition"]): r for r in rows}
    out = [f"{heading} Action sensitivity", "",
           "How far the deterministic action moves when a sensor is held at the occlusion condition's reading, "
           "relative to how far it moves over the live episodes (`peginsert.pipelines.action_sensitivity`): "
           "0 = the policy ignores the sensor; in brackets the absolute change ||a - a_held||. Mean |a| near 1 is a "
           "policy at its action bounds.", "",
           "| run | TC | episodes | success [%] | mean \\|a\\| | action spread | "
           + " | ".join(f"{c} held" for c in conditions) + " |",
           "|---" * (6 + len(conditions)) + "|"]
    for run in runs:
        first = next(r for r in rows if r["method"] == run)
        values = [f"{cells[(run, c)]['relative_change']:.2f} ({cells[(run, c)]['action_change']:.3f})"
                  if (run, c) in cells else "-" for c in conditions]
        out.append(f"| {run} | {first['test_case']} | {first['trials']} | {100 * first['success_rate']:.0f} | "
                   f"{first['action_abs_mean']:.2f} | {first['action_spread']:.3f} | " + " | ".join(values) + " |")
    return "\n".join(out) + "\n"
