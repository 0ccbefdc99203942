"""Smoke tests of the representation learners' pipeline presets (thesis §4.3): each `pipeline=<m>_cpu` trains a
few hundred env steps through `pipelines.sac.train` (tiny sizes: 16x16 cameras, 4-channel CNN, 16-unit heads),
evaluates, checkpoints and resumes; each thesis-size preset composes to the same factory."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from peginsert.pipelines.sac import build, train

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
TINY = ["progress=false", "collector=sync", "env.image_size=16", "model.image_channels=[4,4,4,4]",
        "model.image_out=8", "model.state_out=8", "model.hidden=[16,16]", "buffer.batch_size=8",
        "train.learning_starts=100", "collector.init_random_frames=100", "train.log_every_env_steps=100",
        "report.baselines_dir=null", "logger.backends=[csv]"]
METHODS = ["drq", "svea", "pad", "deepmdp", "dbc"]
TARGETS = {"drq": "make_drq_updater", "svea": "make_svea_updater", "pad": "make_pad_updater",
           "deepmdp": "make_deepmdp_updater", "dbc": "make_dbc_updater"}
LOSS_TERM = {"drq": "loss_qvalue", "svea": "loss_qvalue", "pad": "loss_inverse_dynamics", "deepmdp": "loss_transition",
             "dbc": "loss_bisimulation"}


def config(*overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        return compose(config_name="train", overrides=[*TINY, *overrides])


@pytest.mark.parametrize("method", METHODS)
def test_thesis_and_cpu_presets_pick_the_method(method):
    for preset, model in ((method, "[32, 64, 128, 256]"), (f"{method}_cpu", "[16, 32, 32, 32]")):
        with initialize_config_dir(config_dir=CONFIGS, version_base=None):
            cfg = compose(config_name="train", overrides=[f"pipeline={preset}"])
        assert cfg.pipeline.name == preset and cfg.pipeline.entry == "peginsert.pipelines.sac.train"
        assert cfg.loss._target_.endswith(TARGETS[method]) and str(list(cfg.model.image_channels)) == model
        assert (cfg.env.l_xy_mm, cfg.env.l_psi_deg) == (5.0, 15.0)  # §4.2.1, as the MVDeepMDP presets


@pytest.mark.parametrize("method", METHODS)
def test_cpu_preset_trains_evaluates_and_resumes(tmp_path, method):
    overrides = [f"pipeline={method}_cpu", "train.total_env_steps=200", "train.updates_per_batch=1",
                 "eval.test_cases=[1]", "eval.trials=1"]
    summary = train(config(*overrides), tmp_path / "run")
    assert summary["env_steps"] == 200 and summary["updates"] == 11
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    assert any(f"loss/{LOSS_TERM[method]}" in row for row in history)
    assert (tmp_path / "run" / "eval.csv").exists()
    # the checkpoint restores every module the method trains (objectives' heads included)
    _, loop, _ = build(config(*overrides, "eval.trials=0", "seed=5"), tmp_path / "other")
    with loop:
        assert set(loop.modules) == {"loss", "encoder", *[o.name for o in loop.updater.objectives]}
        loop.resume(tmp_path / "run" / "checkpoints" / "last.pt")
        assert loop.updater.num_updates == 11
    if method == "deepmdp":  # the latent Fig. 4.6 embeds: the projection layer's tanh output, one per step
        from peginsert.pipelines.latents import collect_latents, run_label
        from peginsert.pipelines.transfer import load_run_config

        data = collect_latents(tmp_path / "run", ["part1", "part2"], episodes=1, max_steps=3)
        latent_dim = int(config(*overrides).model.latent_dim)
        assert data["latent"].shape == (6, latent_dim) and list(data["part"]) == ["part1"] * 3 + ["part2"] * 3
        assert np.abs(data["latent"]).max() <= 1.0 and np.ptp(data["latent"], axis=0).max() > 0
        assert run_label(load_run_config(tmp_path / "run")[0]) == "deepmdp_cpu"  # not the unused fusion group's
