"""Test-time adaptation (Fig. 4.3): the episode counting, which parts are adapted, and a fine-tune end to end."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from peginsert.pipelines.adaptation import (
    episodes_to_first_full,
    finetune,
    finetune_config,
    pad_adapt,
    parts_below,
    rolling_success,
    write_adaptation_report,
)
from peginsert.pipelines.checkpoint import load_checkpoint
from peginsert.pipelines.evaluation import load_rows, write_csv
from peginsert.pipelines.sac import train

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["progress=false", "eval.trials=0", "train.log_every_env_steps=100", "train.learning_starts=100",
         "collector.init_random_frames=100", "model.hidden=[64,64]", "report.baselines_dir=null",
         "pipeline=sac_state", "collector=sync", "train.total_env_steps=200"]


def test_rolling_success_and_episodes_to_first_full():
    s = [0, 1, 1, 0, 1, 1, 1]
    assert rolling_success(s, window=3) == pytest.approx([0, 0.5, 2 / 3, 2 / 3, 2 / 3, 2 / 3, 1.0])
    assert episodes_to_first_full(s, window=3) == 7
    assert episodes_to_first_full(s, window=4) is None
    assert episodes_to_first_full([1.0] * 10) == 10  # default window: 10 consecutive successes


def _row(part, rate, tc=1):
    return {"method": "m", "part": part, "board": "b", "test_case": tc, "l_xy_mm": 0.0, "l_psi_deg": 0.0,
            "trials": 10, "successes": round(10 * rate), "success_rate": rate, "mean_time_s": 1.0,
            "std_time_s": 0.0, "seed": 0}


def test_parts_below_reads_the_zero_shot_table(tmp_path):
    write_csv([_row("part2", 0.5), _row("part3", 0.9), _row("part4", 0.2, tc=2), _row("part5", 0.0)],
              tmp_path / "transfer" / "transferability" / "eval.csv")
    assert parts_below(tmp_path, 0.9) == ["part2", "part5"]  # TC1 only; 90 % is not below 90 %
    assert parts_below(tmp_path, 0.9, max_parts=1) == ["part5"]  # the worst one
    assert parts_below(tmp_path, 0.9, max_parts=5) == ["part2", "part5"]
    with pytest.raises(ValueError, match="max_parts must be None or >= 1, got 0"):
        parts_below(tmp_path, 0.9, max_parts=0)
    with pytest.raises(FileNotFoundError, match="transfer_eval.py"):
        parts_below(tmp_path / "nope", 0.9)
    with pytest.raises(ValueError, match="unknown scenario 'moon'"):
        parts_below(tmp_path, 0.9, scenarios=["moon"])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=SMALL)
    run = tmp_path_factory.mktemp("run")
    train(cfg, run)
    return cfg, run


def test_finetune_config_swaps_the_part_and_keeps_the_hyperparameters(trained):
    cfg, run = trained
    c = finetune_config(cfg, "part3", run / "checkpoints" / "last.pt", episodes=100, trials=20)
    assert (c.env.part, c.env.board, c.train.max_episodes, c.collector.init_random_frames) == ("part3", None, 100, 0)
    assert c.train.learning_starts == cfg.buffer.batch_size and list(c.eval.test_cases) == [1]
    assert c.init_from == str(run / "checkpoints" / "last.pt") and c.resume == "auto"
    assert c.train.updates_per_batch == cfg.train.updates_per_batch and c.loss == cfg.loss
    assert c.train.stop_after_successes is None
    assert finetune_config(cfg, "part3", "x", episodes=100, trials=20, stop_at_full=True).train.stop_after_successes == 10
    with pytest.raises(ValueError, match="episodes >= 1"):
        finetune_config(cfg, "part3", "x", episodes=0, trials=1)


def test_finetune_overrides_change_the_named_hyperparameters_and_refuse_unknown_keys(trained):
    cfg, run = trained
    c = finetune_config(cfg, "part3", "x", episodes=30, trials=5,
                        overrides=["train.updates_per_batch=10", "collector.init_random_frames=50"])
    assert c.train.updates_per_batch == 10 and cfg.train.updates_per_batch != 10
    assert c.collector.init_random_frames == 50  # applied after the fine-tuning's own settings
    assert (c.env.part, c.train.max_episodes, c.loss) == ("part3", 30, cfg.loss)
    with pytest.raises(ValueError, match="no key 'train.updates_per_bach'"):
        finetune_config(cfg, "part3", "x", episodes=30, trials=5, overrides=["train.updates_per_bach=10"])
    with pytest.raises(ValueError, match="not key=value"):
        finetune_config(cfg, "part3", "x", episodes=30, trials=5, overrides=["train.updates_per_batch"])


def test_finetune_starts_from_the_trained_weights_and_stops_after_its_episodes(trained, tmp_path):
    _, run = trained
    out = tmp_path / "part2"
    result = finetune(run, "part2", out, episodes=1, trials=1)
    # one episode (<= 100 steps) never fills the 128-transition first batch: no update, so the fine-tuned
    # checkpoint holds exactly the trained weights it was initialised from
    assert result["episodes"] == 1 and result["env_steps"] <= 100
    src = torch.load(run / "checkpoints" / "last.pt", weights_only=True)["modules"]
    dst = torch.load(out / "checkpoints" / "last.pt", weights_only=True)["modules"]
    assert src.keys() == dst.keys()
    for name in src:
        for key, value in src[name].items():
            torch.testing.assert_close(dst[name][key], value, rtol=0, atol=0)
    rows = load_rows(out / "eval.csv")
    assert [(r["part"], r["test_case"], r["trials"]) for r in rows] == [("part2", 1, 1)]
    assert result["final_success_tc1"] == rows[0]["success_rate"]

    main = runpy.run_path(str(ROOT / "scripts" / "adapt.py"), run_name="adapt_script")["main"]
    assert main([str(run), "--parts", "part2", "--episodes", "1", "--trials", "1", "--out", str(tmp_path),
                 "--no-progress"]) == 0  # part2 is finished: summarised, not fine-tuned again
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [p["part"] for p in summary["parts"]] == ["part2"] and summary["parts"][0]["episodes"] == 1
    assert "| part2 | - | 1 |" in (tmp_path / "adaptation.md").read_text()
    assert (tmp_path / "adaptation.png").stat().st_size > 0


def test_finetune_keeps_the_source_buffer_only_when_asked_and_only_if_it_was_saved(tmp_path, capsys):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=[*SMALL, "train.save_buffer=true"])
    run = tmp_path / "run"
    train(cfg, run)
    source = torch.load(run / "checkpoints" / "last.pt", weights_only=True)["counters"]["env_steps"]
    kept = finetune(run, "part2", tmp_path / "kept", episodes=1, trials=0, keep_source_buffer=True)
    fresh = finetune(run, "part2", tmp_path / "fresh", episodes=1, trials=0)

    def stored(out):  # transitions in the fine-tuned run's saved buffer (fine-tuning keeps the run's buffer config)
        buffer = instantiate(cfg.buffer)
        load_checkpoint(out / "checkpoints" / "last.pt", modules={}, optimizers={}, replay_buffer=buffer,
                        restore_rng=False)
        return len(buffer)

    assert stored(tmp_path / "kept") == source + kept["env_steps"]
    assert stored(tmp_path / "fresh") == fresh["env_steps"]
    # with the source's transitions the first batch is full at once: the kept run updates, the fresh one cannot
    kept_updates = json.loads((tmp_path / "kept" / "summary.json").read_text())["updates"]
    fresh_updates = json.loads((tmp_path / "fresh" / "summary.json").read_text())["updates"]
    assert kept_updates > 0 and fresh_updates == 0

    main = runpy.run_path(str(ROOT / "scripts" / "adapt.py"), run_name="adapt_script")["main"]
    no_buffer = tmp_path / "no_buffer"
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        train(compose(config_name="train", overrides=SMALL), no_buffer)
    assert main([str(no_buffer), "--parts", "part2", "--episodes", "1", "--trials", "0", "--keep-source-buffer",
                 "--out", str(tmp_path / "refused"), "--no-progress"]) == 2
    assert "was saved without a replay buffer" in capsys.readouterr().err


def test_adapt_script_stopped_by_sigterm_exits_143_and_says_how_to_resume(trained, tmp_path, monkeypatch, capsys):
    from peginsert.pipelines.offpolicy import TrainingInterrupted

    _, run = trained

    def stopped(run, part, out_dir, **kwargs):
        raise TrainingInterrupted(15, checkpoint=out_dir / "checkpoints" / "last.pt", saved=True, env_steps=42)

    main = runpy.run_path(str(ROOT / "scripts" / "adapt.py"), run_name="adapt_script")["main"]
    monkeypatch.setitem(main.__globals__, "finetune", stopped)
    assert main([str(run), "--parts", "part3", "--episodes", "1", "--trials", "1", "--out", str(tmp_path),
                 "--no-progress"]) == 143
    err = capsys.readouterr().err
    assert "SIGTERM stopped training at env step 42; checkpoint saved to" in err and "rerun the same command" in err


def test_adaptation_report_names_what_the_recipe_changed(tmp_path):
    part = {"part": "part6", "episodes": 2, "env_steps": 150, "episodes_to_first_100": None,
            "final_success_tc1": 0.5, "final_trials": 2, "successes": [0.0, 1.0]}
    write_adaptation_report(tmp_path / "plain", [part], {"part6": 0.0}, "sac_cpu")
    assert "Fine-tuning with the training hyperparameters; episodes" in (tmp_path / "plain" / "adaptation.md").read_text()
    assert json.loads((tmp_path / "plain" / "summary.json").read_text())["recipe"] == []
    recipe = ["train.updates_per_batch=10", "0.5 of every batch from the training buffer"]
    write_adaptation_report(tmp_path / "recipe", [part], {"part6": 0.0}, "sac_cpu", recipe=recipe)
    text = (tmp_path / "recipe" / "adaptation.md").read_text()
    assert ("Fine-tuning with the training hyperparameters, except: train.updates_per_batch=10; 0.5 of every batch "
            "from the training buffer; episodes") in text
    assert "| part6 | 0 | 2 | 150 | not reached | 50 | - |" in text
    assert json.loads((tmp_path / "recipe" / "summary.json").read_text())["recipe"] == recipe


def test_adapt_script_passes_the_overrides_after_double_dash_and_refuses_an_unknown_key(trained, tmp_path,
                                                                                       monkeypatch, capsys):
    from peginsert.pipelines import adaptation

    _, run = trained
    seen = []

    def recorded(run, part, out_dir, **kwargs):
        seen.append(kwargs["overrides"])
        raise ValueError("stop here")  # the script reports it and exits 2, having passed the overrides on

    main = runpy.run_path(str(ROOT / "scripts" / "adapt.py"), run_name="adapt_script")["main"]
    monkeypatch.setitem(main.__globals__, "finetune", recorded)
    args = [str(run), "--parts", "part3", "--out", str(tmp_path), "--no-progress", "--", "train.updates_per_batch=7"]
    assert main(args) == 2 and seen == [["train.updates_per_batch=7"]]
    monkeypatch.setitem(main.__globals__, "finetune", adaptation.finetune)
    assert main([*args[:-1], "train.no_such_key=1"]) == 2
    assert "the run's config has no key 'train.no_such_key'" in capsys.readouterr().err


def test_pad_adapts_its_encoder_without_reward_then_evaluates(trained, tmp_path):
    with pytest.raises(ValueError, match="needs a PAD run"):
        pad_adapt(trained[1], "part2", tmp_path / "nope", steps=1, trials=1)
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=[*SMALL, "pipeline=pad_cpu", "env.image_size=16",
                                                      "model.image_channels=[4,4,4,4]", "train.total_env_steps=150",
                                                      "train.updates_per_batch=1", "buffer.batch_size=8"])
    run = tmp_path / "pad_run"
    train(cfg, run)
    before = torch.load(run / "checkpoints" / "last.pt", weights_only=True)["modules"]["encoder"]
    summary = pad_adapt(run, "part2", tmp_path / "pad", steps=5, trials=1)
    assert summary["steps"] == 5 and summary["final_trials"] == 1
    rows = load_rows(tmp_path / "pad" / "eval.csv")
    assert [(r["part"], r["test_case"], r["method"]) for r in rows] == [("part2", 1, "pad_cpu_pad_adapted")]
    assert len((tmp_path / "pad" / "losses.csv").read_text().splitlines()) == 1 + 5
    assert json.loads((tmp_path / "pad" / "summary.json").read_text()) == summary
    # the same adaptation again is the same adaptation: its exploration and augmentation draws are seeded
    assert pad_adapt(run, "part2", tmp_path / "pad_again", steps=5, trials=1) == summary
    assert (tmp_path / "pad_again" / "losses.csv").read_text() == (tmp_path / "pad" / "losses.csv").read_text()
    # the checkpoint on disk is untouched: adaptation changes the loaded copy only
    after = torch.load(run / "checkpoints" / "last.pt", weights_only=True)["modules"]["encoder"]
    assert all(torch.equal(before[k], after[k]) for k in before)

