"""Test-time adaptation (thesis §4.3.2, Fig. 4.3): fine-tune a trained run on a part it fails zero-shot.

:func:`finetune` loads a run's config and checkpoint, swaps the training env's part (on its default board) and
trains on with the run's own hyperparameters for ``episodes`` episodes (``train.max_episodes``; ``init_from``:
the run's weights and optimizer states), then evaluates test case 1 with ``trials`` trials. Two choices the thesis
leaves open, as the replay buffer starts empty: no random exploration frames (the pre-trained policy acts from the
first step), and learning from the first full batch (``train.learning_starts = buffer.batch_size``).
Beyond the thesis, ``keep_source_buffer`` starts from the training run's replay buffer instead (it must have been
saved: ``train.save_buffer=true``): the training part's transitions stay in the mix while the new part's arrive,
as offline data does in RLPD (Ball et al. 2023), here weighted by the prioritized sampler instead of 50/50;
``source_fraction`` keeps that buffer apart instead, a fixed share of every batch (RLPD's symmetric sampling: 0.5).

PAD's own adaptation (:func:`pad_adapt`, reported beside the fine-tuning): no reward and no policy update, only
:func:`peginsert.components.pad.adapt_encoder` for ``steps`` env steps on the part's test-case-1 env (another
seed than the evaluation's), then the same test-case-1 evaluation with the adapted encoder, frozen.

Episodes to first 100 %: the first episode at which the last ``WINDOW`` fine-tuning episodes all succeeded (None
when that never happens within the budget); the curve is that rolling success rate per episode.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf

from peginsert.pipelines.eval_report import save_figure
from peginsert.pipelines.evaluation import load_rows
from peginsert.pipelines.offpolicy import source_rows
from peginsert.pipelines.transfer import SCENARIOS, load_run_config

__all__ = ["WINDOW", "episodes_to_first_full", "finetune", "finetune_config", "is_pad_run", "pad_adapt",
           "pad_adaptation_cell", "parts_below", "rolling_success", "write_adaptation_report"]

WINDOW = 10


def rolling_success(successes: Sequence[float], window: int = WINDOW) -> list[float]:
    """Mean success of the last `window` episodes (fewer at the start), one value per episode."""
    out = []
    for i in range(len(successes)):
        recent = successes[max(0, i + 1 - window):i + 1]
        out.append(sum(recent) / len(recent))
    return out


def episodes_to_first_full(successes: Sequence[float], window: int = WINDOW) -> int | None:
    """1-based episode at which `window` consecutive episodes have succeeded for the first time."""
    streak = 0
    for i, s in enumerate(successes):
        streak = streak + 1 if s >= 1.0 else 0
        if streak >= window:
            return i + 1
    return None


def parts_below(run_dir: str | Path, threshold: float, scenarios: Sequence[str] = ("transferability",), *,
                max_parts: int | None = None) -> list[str]:
    """Parts whose zero-shot success on test case 1 (`<run>/transfer/<scenario>/eval.csv`) is below `threshold`,
    in table order; with `max_parts`, only that many, the lowest success first (ties: table order)."""
    if max_parts is not None and max_parts < 1:
        raise ValueError(f"max_parts must be None or >= 1, got {max_parts}")
    rates: dict[str, float] = {}
    for name in scenarios:
        if name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r}; choose from {sorted(SCENARIOS)}")
        path = Path(run_dir) / "transfer" / name / "eval.csv"
        if not path.exists():
            raise FileNotFoundError(f"{path}: evaluate the run zero-shot first (scripts/transfer_eval.py "
                                    f"{run_dir} --scenarios {name})")
        for r in load_rows(path):
            if int(r["test_case"]) == 1 and r["success_rate"] < threshold:
                rates[r["part"]] = min(rates.get(r["part"], 1.0), r["success_rate"])
    parts = list(rates)
    if max_parts is not None:
        kept = set(sorted(parts, key=lambda p: (rates[p], parts.index(p)))[:max_parts])
        parts = [p for p in parts if p in kept]
    return parts


_MISSING = object()


def finetune_config(cfg: DictConfig, part: str, checkpoint: str | Path, episodes: int, trials: int,
                    stop_at_full: bool = False, overrides: Sequence[str] = (),
                    keep_source_buffer: bool = False, source_fraction: float | None = None) -> DictConfig:
    """The run's config for fine-tuning on `part` (module docstring), evaluated on test case 1; with
    `stop_at_full` it stops at the first 100 % (``WINDOW`` successes in a row) instead of after `episodes`;
    with `keep_source_buffer` it starts from the checkpoint's replay buffer; with `source_fraction` that share of
    every batch comes from the checkpoint's buffer, kept apart, the rest from the new part's.

    `overrides` (``key=value``, dotted keys of the run's config, e.g. ``train.updates_per_batch=10``) change the
    fine-tuning's hyperparameters after the settings above; a key the run's config lacks is refused."""
    if episodes < 1 or trials < 0:
        raise ValueError(f"need episodes >= 1 and trials >= 0, got {episodes}, {trials}")
    if source_fraction is not None and keep_source_buffer:
        raise ValueError(f"source_fraction is exclusive of keep_source_buffer; got {source_fraction!r} with "
                         f"keep_source_buffer={keep_source_buffer}")
    c = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    for item in overrides:
        key, sep, _ = str(item).partition("=")
        if not sep or not key:
            raise ValueError(f"fine-tuning override {item!r} is not key=value (e.g. train.updates_per_batch=10)")
        if OmegaConf.select(c, key, default=_MISSING) is _MISSING:
            raise ValueError(f"fine-tuning override {item!r}: the run's config has no key {key!r}")
    c.env.part, c.env.board = part, None
    c.init_from, c.resume, c.init_buffer = str(checkpoint), "auto", bool(keep_source_buffer)
    c.init_buffer_fraction = None if source_fraction is None else float(source_fraction)
    c.train.max_episodes = int(episodes)
    c.train.stop_after_successes = WINDOW if stop_at_full else None
    # the first full batch: with a source buffer mixed in, the new part's share of it
    batch = int(c.buffer.batch_size)
    c.train.learning_starts = batch - (0 if source_fraction is None else source_rows(source_fraction, batch))
    c.collector.init_random_frames = 0
    c.eval.test_cases, c.eval.trials, c.eval.parts, c.eval.boards = [1], int(trials), None, None
    c.eval.record_video = False
    c.report.baselines_dir = None
    return OmegaConf.merge(c, OmegaConf.from_dotlist(list(overrides))) if overrides else c


def finetune(run_dir: str | Path, part: str, out_dir: str | Path, *, episodes: int = 100, trials: int = 20,
             stop_at_full: bool = False, overrides: Sequence[str] = (), keep_source_buffer: bool = False,
             source_fraction: float | None = None, progress: bool = False) -> dict[str, Any]:
    """Fine-tune `run_dir` on `part` into `out_dir` (a run directory; resumable) and summarise it."""
    cfg, checkpoint = load_run_config(run_dir)
    c = finetune_config(cfg, part, checkpoint, episodes, trials, stop_at_full, overrides, keep_source_buffer,
                        source_fraction)
    c.progress = bool(progress)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (out_dir / "summary.json").exists():  # written last: a finished fine-tune is not repeated
        get_method(str(c.pipeline.entry))(c, out_dir)
    return summarize_finetune(out_dir, part)


def summarize_finetune(out_dir: str | Path, part: str) -> dict[str, Any]:
    out_dir = Path(out_dir)
    with (out_dir / "episodes.csv").open(newline="") as f:
        successes = [float(r["success"]) for r in csv.DictReader(f)]
    rows = load_rows(out_dir / "eval.csv") if (out_dir / "eval.csv").exists() else []
    train = json.loads((out_dir / "summary.json").read_text())
    return {"part": part, "episodes": len(successes), "env_steps": int(train["env_steps"]),
            "wall_time_s": float(train["wall_time_s"]),
            "episodes_to_first_100": episodes_to_first_full(successes),
            "final_success_tc1": rows[0]["success_rate"] if rows else None,
            "final_trials": rows[0]["trials"] if rows else 0, "successes": successes}


PAD_ADAPTATION_SEED = 10_000  # the adaptation episodes' seeds differ from the evaluation's (base seed 0)


def is_pad_run(cfg: DictConfig) -> bool:
    return str(cfg.loss.get("_target_", "")).endswith("pad.make_pad_updater")


def pad_adapt(run_dir: str | Path, part: str, out_dir: str | Path, *, steps: int = 1000, trials: int = 20,
              progress: bool = False) -> dict[str, Any]:
    """PAD's reward-free test-time adaptation of a PAD run on `part` (module docstring); writes
    `<out_dir>/eval.csv` and `losses.csv` and returns the summary."""
    import torch

    from peginsert.components.pad import InverseDynamicsLoss, adapt_encoder
    from peginsert.envs import make_env
    from peginsert.pipelines.env_factory import EvalPolicy, cell_env_kwargs, eval_transform
    from peginsert.pipelines.evaluation import ConstantPolicyFactory, evaluate, write_csv
    from peginsert.pipelines.sac import load_agent

    cfg, checkpoint = load_run_config(run_dir)
    if not is_pad_run(cfg):
        raise ValueError(f"{run_dir} is a {cfg.pipeline.name} run; PAD's adaptation needs a PAD run (pipeline=pad*)")
    if eval_transform(cfg) is not None:
        raise ValueError("pad_adapt steps the raw env: the run's env_transforms must be empty, got "
                         f"{list(cfg.env_transforms)}")
    torch.set_num_threads(int(cfg.get("threads", 1)))
    modules, updater = load_agent(cfg, checkpoint)
    loss = next(o.loss for o in updater.objectives if isinstance(o.loss, InverseDynamicsLoss))
    env_kwargs = cell_env_kwargs(OmegaConf.to_container(cfg.env, resolve=True))
    env = make_env(part=part, test_case=1, seed=PAD_ADAPTATION_SEED, **env_kwargs)
    torch.manual_seed(PAD_ADAPTATION_SEED)  # the policy's exploration and the augmentation's draws: rerun = same result
    try:
        losses = adapt_encoder(env, modules.policy, modules.encoder, loss, steps=int(steps),
                               augmentation=updater.augmentation)
    finally:
        env.close()
    policy = EvalPolicy(modules.policy, None)
    policy.eval()
    rows = evaluate(ConstantPolicyFactory(policy), parts=[part], boards=[None], test_cases=[1], trials=int(trials),
                    seed=int(cfg.eval.seed), env_kwargs=env_kwargs, method_name=f"{cfg.pipeline.name}_pad_adapted",
                    progress=progress)
    out_dir = Path(out_dir)
    write_csv(rows, out_dir / "eval.csv")
    with (out_dir / "losses.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["step", "inverse_dynamics_loss"], *enumerate(losses, 1)])
    summary = {"steps": int(steps), "final_success_tc1": rows[0]["success_rate"], "final_trials": int(trials),
               "loss_first": losses[0] if losses else None, "loss_last": losses[-1] if losses else None}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def pad_adaptation_cell(part_result: Mapping[str, Any]) -> str:
    """``"<steps>, <TC1 after %>"`` of a part's PAD reward-free adaptation (``"-"`` where it has none): one
    table cell, in this run's adaptation.md and in the chapter-4 report."""
    pad = part_result.get("pad")
    return "-" if pad is None else f"{pad['steps']}, {100 * pad['final_success_tc1']:.0f}"


def write_adaptation_report(out_dir: str | Path, results: Sequence[Mapping[str, Any]],
                            zero_shot: Mapping[str, float], method: str, recipe: Sequence[str] = ()) -> Path:
    """`summary.json`, `adaptation.md` (one row per part) and `adaptation.png` (rolling success per episode).
    `recipe`: how the fine-tuning departs from the training hyperparameters (overrides, buffer choices), if at all."""
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps({"method": method, "window": WINDOW, "recipe": list(recipe),
                                                      "zero_shot_tc1": dict(zero_shot), "parts": list(results)},
                                                     indent=2) + "\n")
    changed = f", except: {'; '.join(recipe)}" if recipe else ""
    lines = [f"# Test-time adaptation of {method} (Fig. 4.3)", "",
             f"Fine-tuning with the training hyperparameters{changed}; episodes to 100 %: first episode ending "
             f"{WINDOW} consecutive successes.", "",
             "| Part | zero-shot TC1 [%] | fine-tuning episodes | env steps | episodes to 100 % | TC1 after [%] "
             "| PAD reward-free: steps, TC1 after [%] |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        z = zero_shot.get(r["part"])
        after = "-" if r["final_success_tc1"] is None else f"{100 * r['final_success_tc1']:.0f}"
        lines.append(f"| {r['part']} | {'-' if z is None else f'{100 * z:.0f}'} | {r['episodes']} | {r['env_steps']} "
                     f"| {r['episodes_to_first_100'] or 'not reached'} | {after} | {pad_adaptation_cell(r)} |")
    if not results:
        lines.append("| (no part below the threshold: nothing to adapt) | | | | | | |")
    (out_dir / "adaptation.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for r in results:
        curve = rolling_success(r["successes"])
        ax.plot(range(1, len(curve) + 1), [100 * v for v in curve], label=r["part"])
    ax.set_xlabel("Fine-tuning episode")
    ax.set_ylabel(f"Success, last {WINDOW} episodes [%]")
    ax.set_ylim(-2, 102)
    ax.set_title(f"Test-time adaptation: {method}", fontsize=9)
    if results:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, out_dir / "adaptation.png")
    return out_dir / "adaptation.md"
