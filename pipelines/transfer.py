"""Zero-shot evaluation scenarios of thesis chapter 4 (§4.3) for trained SAC or MVDeepMDP runs.

* ``robustness`` (§4.3.1, Table 4.1): the training part (part1) on a partially assembled board
  (``pcba1``, distractor components) and on another layout (``pcb2``, laminate colour and clearance).
* ``transferability`` (§4.3.2, Table 4.2): parts 2-7 (other lead counts / arrangements / bodies) on
  their default boards.
* ``cross_domain`` (§4.3.4, Table 4.3): the 3D-printed blocks 1-6 on ``block_board``.

Every scenario runs `trials` (thesis: 100) episodes per (part, board, test case) with the
deterministic policy (test case 1 by default: the thesis tables give one number per object), through
:func:`peginsert.pipelines.evaluation.evaluate`, and writes ``<out>/<scenario>/eval.csv`` (the
evaluation schema) plus ``<out>/transfer.md``: per scenario a success-rate and a mean-time table, the
run's rows first, then the thesis' rows of the matching table for comparison (numbers copied from
the thesis text; ``THESIS_TABLES``).

A run is loaded from its directory: ``checkpoints/last.pt`` plus ``.hydra/config.yaml`` (the
checkpoint's own stored config when the run was not started by hydra); the pipeline is read from
``pipeline.entry`` (``LOADERS``).

    python scripts/transfer_eval.py outputs/train/mvdeepmdp_cpu/part1/seed0_... --trials 100
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from peginsert.pipelines.env_factory import CELL_ENV_KEYS, cell_env_kwargs
from peginsert.pipelines.evaluation import ConstantPolicyFactory, evaluate, load_rows, write_csv

__all__ = ["LOADERS", "SCENARIOS", "THESIS_TABLES", "Scenario", "eval_env_kwargs", "load_run_config",
           "load_trained_policy", "run_scenario", "run_transfer", "scenario_markdown"]


@dataclass(frozen=True)
class Scenario:
    name: str
    parts: tuple[str, ...]
    boards: tuple[str | None, ...]  # None: each part's default board
    column: str                      # "part" or "board": what the table's columns are
    thesis_table: str
    title: str


SCENARIOS: dict[str, Scenario] = {
    "robustness": Scenario("robustness", ("part1",), ("pcba1", "pcb2"), "board", "Table 4.1",
                           "Robustness to background changes (§4.3.1)"),
    "transferability": Scenario("transferability", tuple(f"part{i}" for i in range(2, 8)), (None,), "part",
                                "Table 4.2", "Transferability to unseen parts (§4.3.2)"),
    "cross_domain": Scenario("cross_domain", tuple(f"block{i}" for i in range(1, 7)), ("block_board",), "part",
                             "Table 4.3", "Cross-domain transferability (§4.3.4)"),
}

#: not a chapter-4 scenario: the run's own part and board, the control row of a probe that changes the cell
TRAINING_CELL = "training_cell"


def resolve_scenario(name: str, cfg: DictConfig) -> Scenario:
    """A chapter-4 scenario by name, or the run's training cell (`TRAINING_CELL`)."""
    if name == TRAINING_CELL:
        return Scenario(TRAINING_CELL, (str(cfg.env.part),), (cfg.env.board,), "board", "",
                        "The training cell (control)")
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose from {sorted([*SCENARIOS, TRAINING_CELL])}")
    return SCENARIOS[name]


# Thesis chapter 4 tables (100 trials each): column key -> thesis column label; method -> values
# in column order (success rate in %, mean time to success in s).
THESIS_TABLES: dict[str, dict[str, Any]] = {
    "robustness": {  # Table 4.1
        "columns": {"pcba1": "PCBA Layout 1", "pcb2": "PCB Layout 2"},
        "success": {"SAC": [4, 11], "DrQ": [66, 5], "SVEA": [100, 100], "PAD": [99, 60],
                    "DeepMDP": [100, 73], "DBC": [100, 99], "MVDeepMDP": [100, 100]},
        "time": {"SAC": [8.94, 5.25], "DrQ": [4.98, 8.93], "SVEA": [1.77, 1.86], "PAD": [2.38, 7.89],
                 "DeepMDP": [2.07, 4.50], "DBC": [1.81, 2.61], "MVDeepMDP": [1.81, 1.77]},
    },
    "transferability": {  # Table 4.2
        "columns": {f"part{i}": f"Type {i}" for i in range(2, 8)},
        "success": {"SAC": [6, 7, 1, 15, 10, 5], "DrQ": [2, 0, 28, 18, 13, 27], "SVEA": [43, 95, 84, 12, 68, 64],
                    "PAD": [1, 32, 81, 18, 6, 52], "DeepMDP": [4, 93, 91, 81, 29, 31],
                    "DBC": [56, 97, 80, 79, 90, 21], "MVDeepMDP": [87, 100, 100, 100, 99, 85]},
        "time": {"SAC": [8.07, 8.71, 9.10, 8.23, 6.34, 8.93], "DrQ": [8.57, 9.20, 7.38, 7.96, 8.42, 7.56],
                 "SVEA": [6.43, 2.76, 3.41, 8.41, 4.99, 5.07], "PAD": [13.85, 10.94, 5.09, 11.91, 13.27, 8.17],
                 "DeepMDP": [9.02, 2.54, 2.92, 4.02, 7.43, 7.37], "DBC": [6.04, 2.91, 3.82, 4.31, 3.72, 8.11],
                 "MVDeepMDP": [3.59, 2.15, 1.83, 2.08, 2.13, 3.55]},
    },
    "cross_domain": {  # Table 4.3 (MVDeepMDP only)
        "columns": {f"block{i}": f"Block {i}" for i in range(1, 7)},
        "success": {"MVDeepMDP": [100, 100, 100, 100, 100, 100]},
        "time": {"MVDeepMDP": [1.79, 2.42, 1.68, 1.93, 1.89, 1.82]},
    },
}


# --- loading a run ------------------------------------------------------------------------------------
def load_run_config(run: str | Path) -> tuple[DictConfig, Path]:
    """(config, checkpoint path) of a run directory (or of a checkpoint file inside one)."""
    run = Path(run)
    checkpoint = run if run.is_file() else run / "checkpoints" / "last.pt"
    run_dir = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent
    if not checkpoint.exists():
        raise FileNotFoundError(f"no checkpoint at {checkpoint}")
    hydra_cfg = run_dir / ".hydra" / "config.yaml"
    if hydra_cfg.exists():
        cfg = OmegaConf.load(hydra_cfg)
    else:  # a run started without hydra (tests, notebooks): the config stored in the checkpoint
        payload = torch.load(checkpoint, map_location="cpu", weights_only=True)
        cfg = OmegaConf.create(payload["config"])
    return cfg, checkpoint


def _load_sac(cfg: DictConfig, checkpoint: Path):
    from peginsert.pipelines.sac import load_policy

    return load_policy(cfg, checkpoint)


def _load_mvdeepmdp(cfg: DictConfig, checkpoint: Path):
    from peginsert.pipelines.mvdeepmdp import load_policy

    return load_policy(cfg, checkpoint)[0]


#: pipeline module (of `pipeline.entry`) -> loader(cfg, checkpoint) -> deterministic policy on raw env tds
LOADERS: dict[str, Callable[[DictConfig, Path], Any]] = {
    "peginsert.pipelines.sac": _load_sac,
    "peginsert.pipelines.mvdeepmdp": _load_mvdeepmdp,
}


def load_trained_policy(cfg: DictConfig, checkpoint: str | Path):
    module = str(cfg.pipeline.entry).rsplit(".", 1)[0]
    if module not in LOADERS:
        raise ValueError(f"no policy loader for pipeline {cfg.pipeline.entry!r}; known: {sorted(LOADERS)}")
    return LOADERS[module](cfg, Path(checkpoint))


def eval_env_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """The training env's observation settings (cameras, grasp noise) for the evaluation envs."""
    return cell_env_kwargs(OmegaConf.to_container(cfg.env, resolve=True))


def parse_env_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`["target_error_mm=0", ...]` -> `{"target_error_mm": 0, ...}` (values parsed as YAML, as hydra does)."""
    bad = [item for item in items if "=" not in item or not item.split("=", 1)[0]]
    if bad:
        raise ValueError(f"env overrides must be KEY=VALUE, got {bad}")
    return dict(OmegaConf.to_container(OmegaConf.from_dotlist(list(items))))


def with_env_overrides(cfg: DictConfig, overrides: Mapping[str, Any]) -> DictConfig:
    """A copy of `cfg` with `env.<key>` replaced for each key. Only the cell settings the evaluation envs take
    from the run (`CELL_ENV_KEYS` in its env config) can change; any other key is an error naming those."""
    allowed = sorted(k for k in CELL_ENV_KEYS if k in cfg.env)
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise ValueError(f"env setting(s) {unknown} cannot change in a zero-shot evaluation; the cell settings "
                         f"of this run are {allowed} (the scenario picks the parts and boards)")
    return OmegaConf.merge(cfg, {"env": dict(overrides)})


# --- running ------------------------------------------------------------------------------------------
def run_scenario(policy, cfg: DictConfig, scenario: Scenario | str, *, trials: int = 100,
                 test_cases: Sequence[int] = (1,), seed: int = 0, method: str | None = None,
                 parts: Sequence[str] | None = None, progress: bool = True, workers: int = 1) -> list[dict]:
    """Evaluation rows of one scenario (`parts` restricts the scenario's parts; `workers`: processes)."""
    scenario = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    chosen = [p for p in scenario.parts if parts is None or p in parts]
    if not chosen:
        raise ValueError(f"none of the parts {list(parts or [])} belongs to scenario {scenario.name} "
                         f"({list(scenario.parts)})")
    return evaluate(ConstantPolicyFactory(policy), parts=chosen, boards=list(scenario.boards),
                    test_cases=list(test_cases), trials=int(trials), seed=int(seed), env_kwargs=eval_env_kwargs(cfg),
                    method_name=method or str(cfg.pipeline.name), progress=progress, workers=workers)


def _cell(value: float, metric: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{100.0 * value:.0f}" if metric == "success_rate" else f"{value:.2f}"


def scenario_markdown(scenario: Scenario | str, rows: Sequence[Mapping[str, Any]], *,
                      include_thesis: bool = True) -> str:
    """Success-rate and mean-time tables of one scenario: this run's rows (one per method and test
    case), then the thesis' rows of the same table."""
    scenario = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    thesis = THESIS_TABLES.get(scenario.name, {"columns": {}, "success": {}, "time": {}})
    seen = [str(r[scenario.column]) for r in rows]
    columns = [c for c in thesis["columns"] if c in seen] + [c for c in dict.fromkeys(seen) if c not in thesis["columns"]]
    labels = [f"{c} ({thesis['columns'][c]})" if c in thesis["columns"] else c for c in columns]
    cases = sorted({int(r["test_case"]) for r in rows})
    trials = sorted({int(r["trials"]) for r in rows})
    where = f"; thesis rows: {scenario.thesis_table} (100 trials)" if scenario.name in THESIS_TABLES else ""
    out = [f"## {scenario.title}", "",
           f"{', '.join(map(str, trials))} trials per object, test case(s) {', '.join(map(str, cases))}{where}.", ""]
    for title, metric, key in (("Success rate [%]", "success_rate", "success"), ("Mean time [s]", "mean_time_s", "time")):
        out.append(f"| {title} | " + " | ".join(labels) + " |")
        out.append("|---" * (len(columns) + 1) + "|")
        methods = list(dict.fromkeys(str(r["method"]) for r in rows))
        for method in methods:
            for tc in cases:
                cells = {str(r[scenario.column]): r for r in rows if r["method"] == method and int(r["test_case"]) == tc}
                name = f"**{method}**" + (f" TC{tc}" if len(cases) > 1 else "")
                out.append(f"| {name} | " + " | ".join(
                    _cell(float(cells[c][metric]), metric) if c in cells else "-" for c in columns) + " |")
        if include_thesis:
            order = list(thesis["columns"])
            for method, values in thesis[key].items():
                cells = [values[order.index(c)] if c in order else None for c in columns]
                out.append(f"| {method} (thesis) | " + " | ".join(
                    "-" if v is None else (f"{v:.0f}" if key == "success" else f"{v:.2f}") for v in cells) + " |")
        out.append("")
    return "\n".join(out)


def run_transfer(run: str | Path, *, scenarios: Sequence[str] = tuple(SCENARIOS), trials: int = 100,
                 test_cases: Sequence[int] = (1,), seed: int = 0, out_dir: str | Path | None = None,
                 parts: Sequence[str] | None = None, method: str | None = None,
                 progress: bool = True, workers: int = 1,
                 env_overrides: Mapping[str, Any] | None = None) -> dict[str, list[dict]]:
    """Load a run, evaluate it zero-shot on `scenarios`, write `<out>/<scenario>/eval.csv` and
    `<out>/transfer.md` (default out: `<run>/transfer`); returns {scenario: rows}.
    `parts` restricts every scenario to those parts (scenarios without any of them are skipped);
    `workers` evaluation processes (same rows for any value); `env_overrides` replaces settings of the
    run's `env` config in the evaluation cells (e.g. {"target_error_mm": 0.0}: a probe, not the scenario)."""
    cfg, checkpoint = load_run_config(run)
    cfg = with_env_overrides(cfg, env_overrides or {})
    run_dir = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent
    out_dir = Path(out_dir) if out_dir is not None else run_dir / "transfer"
    chosen = {name: resolve_scenario(name, cfg) for name in scenarios}
    torch.set_num_threads(int(cfg.get("threads", 1)))
    policy = load_trained_policy(cfg, checkpoint)
    results: dict[str, list[dict]] = {}
    sections = [f"# Zero-shot evaluation of {method or cfg.pipeline.name}", "",
                f"- run: `{run_dir}`", f"- checkpoint: `{checkpoint}`",
                f"- trained on {cfg.env.part} / {cfg.env.board or 'default board'}" +
                (f", fusion {cfg.fusion.name}, ablation {cfg.ablation.name}, state processing "
                 f"{cfg.state_processing.name}" if "mvdeepmdp" in str(cfg.pipeline.entry) else ""), ""]
    if env_overrides:
        sections.insert(-1, "- evaluated with env settings changed from training: " +
                        ", ".join(f"{k}={v}" for k, v in env_overrides.items()))
    for name, scenario in chosen.items():
        if parts is not None and not any(p in parts for p in scenario.parts):
            continue
        rows = run_scenario(policy, cfg, scenario, trials=trials, test_cases=test_cases, seed=seed,
                            method=method, parts=parts, progress=progress, workers=workers)
        write_csv(rows, out_dir / name / "eval.csv")
        results[name] = rows
    # transfer.md holds every scenario evaluated into out_dir so far, so a sweep re-runs only the missing ones
    for name in (TRAINING_CELL, *SCENARIOS):
        csv_path = out_dir / name / "eval.csv"
        if name in results or csv_path.exists():
            sections += [scenario_markdown(resolve_scenario(name, cfg),
                                           results[name] if name in results else load_rows(csv_path)), ""]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "transfer.md").write_text("\n".join(sections))
    return results
