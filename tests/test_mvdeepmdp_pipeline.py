"""The MVDeepMDP pipeline: every fusion / ablation / state-processing choice builds and updates, one tiny
end-to-end run (train -> eval.csv/report/checkpoint), zero-shot transfer on its checkpoint, latents + t-SNE
and the Fig. 4.5-style sweep report. Tiny sizes throughout (16x16 cameras, 4-channel CNN, 8-d latent)."""

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from peginsert.pipelines import transfer
from peginsert.pipelines.evaluation import COLUMNS, load_rows
from peginsert.pipelines.mvdeepmdp import build_agent, make_state_transform
from peginsert.pipelines.mvdeepmdp_bench import synthetic_batch
from peginsert.pipelines.transfer import (
    SCENARIOS,
    THESIS_TABLES,
    parse_env_overrides,
    run_transfer,
    scenario_markdown,
)

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = str(ROOT / "configs")
THESIS = ROOT.parent / "shared" / "thesis.md"  # the specification, beside the checkout
TINY = ["progress=false", "env.image_size=16", "model.image_channels=[4,4,4,4]", "model.latent_dim=8",
        "model.embedding_dim=8", "model.transition_hidden=[16]", "model.reward_hidden=[16]",
        "model.joint_transition_hidden=[16]", "model.encoder_kwargs.state_hidden=[16]", "loss.hidden=[16,16]",
        "collector=sync", "report.baselines_dir=null", "logger.backends=[csv]"]


def config(*overrides):
    extra = [] if any(o.startswith("fusion=") and o != "fusion=gpoe" for o in overrides) else [
        "fusion.module.hidden_dim=16"]
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        return compose(config_name="train", overrides=["pipeline=mvdeepmdp_cpu", *TINY, *extra, *overrides])


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def base_env():
    from peginsert.envs import make_env

    env = make_env(pixels=True, image_size=16)
    yield env
    env.close()


CHOICES = [("fusion", f) for f in ("gpoe", "poe", "moe", "naive")] + \
          [("ablation", a) for a in ("no_reward", "no_views", "no_joint_gpoe")] + \
          [("state_processing", s) for s in ("concat", "symlog")] + [("fusion+ablation", "moe+no_joint_gpoe")]


@pytest.mark.parametrize(("group", "choice"), CHOICES, ids=[f"{g}={c}" for g, c in CHOICES])
def test_every_choice_builds_and_updates(base_env, group, choice):
    if group == "fusion+ablation":
        overrides = ["fusion=moe", "ablation=no_joint_gpoe"]
    else:
        overrides = [f"{group}={choice}"]
    cfg = config(*overrides)
    assert cfg.pipeline.entry == "peginsert.pipelines.mvdeepmdp.train"
    assert (cfg.env.l_xy_mm, cfg.env.l_psi_deg) == (5.0, 15.0)  # §4.2.1 training disturbance
    transform = make_state_transform(cfg)
    spec = base_env.observation_spec.clone()
    if transform is not None:
        spec = transform.transform_observation_spec(spec)
    model, updater = build_agent(cfg, spec, base_env.action_spec)
    expected_states = ["pose", "twist", "wrench"] if cfg.state_processing.mode == "independent" else ["state"]
    assert model.in_keys == ["camera_0", "camera_1", *expected_states]
    assert type(model.fusion).__name__ == {"gpoe": "GPoE", "poe": "PoE", "moe": "MoE", "naive": "NaiveMean"}[
        cfg.fusion.name]
    assert model.joint_transition_type == ("feedforward" if cfg.ablation.no_joint_gpoe else "fusion")
    loss = updater.objectives[0].loss
    assert (loss.no_reward, loss.no_views) == (cfg.ablation.no_reward, cfg.ablation.no_views)
    if cfg.ablation.no_reward:
        assert not any("reward" in k for k in loss.loss_keys)
    stats = updater.update(synthetic_batch(spec, base_env.action_spec, 4))
    assert np.isfinite(stats["loss_qvalue"]) and np.isfinite(stats["elbo"])


def test_sac_presets_ignore_the_mvdeepmdp_groups():
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        cfg = compose(config_name="train", overrides=["pipeline=sac_cpu", "fusion=moe", "state_processing=symlog"])
    assert cfg.model._target_.endswith("make_sac_modules") and cfg.loss._target_.endswith("make_sac_updater")
    assert list(cfg.model.state_keys) == ["pose", "twist", "wrench"]
    thesis = config()
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        full = compose(config_name="train", overrides=["pipeline=mvdeepmdp"])
    assert list(full.model.image_channels) == [32, 64, 128, 256] and list(full.env.image_size) == [512, 1024]
    assert full.env_transforms[0].factor == 8 and full.env_transforms[0].size == 128
    assert list(thesis.model.image_channels) == [4, 4, 4, 4] and full.fusion.module.hidden_dim == 1024


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    from peginsert.pipelines.mvdeepmdp import train

    run_dir = tmp_path_factory.mktemp("mvdeepmdp_run")
    cfg = config("state_processing=symlog", "train.total_env_steps=150", "train.updates_per_batch=1",
                 "train.learning_starts=100", "collector.init_random_frames=100", "train.log_every_env_steps=50",
                 "buffer.batch_size=8", "eval.trials=1", "eval.test_cases=[1]")
    summary = train(cfg, run_dir)
    return run_dir, summary


def test_end_to_end_training_run(trained_run):
    run_dir, summary = trained_run
    assert summary["env_steps"] == 150 and summary["updates"] > 0
    rows = load_rows(run_dir / "eval.csv")
    assert len(rows) == 1 and set(rows[0]) == set(COLUMNS) and rows[0]["method"] == "mvdeepmdp_cpu"
    for name in ("report.md", "eval.md", "history.json", "summary.json", "checkpoints/last.pt"):
        assert (run_dir / name).stat().st_size > 0, name
    payload = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    assert {"model", "sac"} <= set(payload["modules"])
    assert {"representation_optimizer", "critic_optimizer", "actor_optimizer"} <= set(payload["optimizers"])
    history = json.loads((run_dir / "history.json").read_text())
    assert any("loss/elbo" in row for row in history)


def test_transfer_eval_and_reports(trained_run, tmp_path):
    run_dir, _ = trained_run
    results = run_transfer(run_dir, scenarios=["transferability", "cross_domain", "robustness"], trials=1,
                           parts=["part2", "part3"], progress=False)
    assert list(results) == ["transferability"]  # the other scenarios hold neither part
    rows = load_rows(run_dir / "transfer" / "transferability" / "eval.csv")
    assert [(r["part"], r["board"], r["trials"]) for r in rows] == [("part2", "pcb1", 1), ("part3", "pcb1", 1)]
    md = (run_dir / "transfer" / "transfer.md").read_text()
    assert "| MVDeepMDP (thesis) | 87 | 100 |" in md and "part2 (Type 2)" in md

    from peginsert.pipelines.fusion_report import write_fusion_report

    report = write_fusion_report([run_dir], tmp_path / "report", group_by="fusion").read_text()
    assert "| gpoe | 1 |" in report and (tmp_path / "report" / "transfer.png").exists()
    assert (tmp_path / "report" / "learning_curves.png").exists()


def test_dump_latents_and_tsne(trained_run, tmp_path):
    from sklearn.metrics import silhouette_score

    run_dir, _ = trained_run
    panels = _script("dump_latents").main([str(run_dir), "--parts", "part1", "part2", "--episodes", "1",
                                           "--max-steps", "8", "--perplexity", "5", "--out", str(tmp_path)])
    data = np.load(tmp_path / "latents_gpoe.npz")
    assert data["latent"].shape[1] == 8 and len(data["part"]) == len(data["latent"]) >= 4
    assert set(data["part"]) == {"part1", "part2"} and list(panels) == ["gpoe"]
    assert (tmp_path / "tsne.png").stat().st_size > 0
    row = (tmp_path / "separation.csv").read_text().splitlines()[1].split(",")
    expected = silhouette_score(data["latent"].astype(np.float64), data["part"])
    assert row[0] == "gpoe" and float(row[-1]) == pytest.approx(expected, abs=1e-3)
    # the saved file is an input too: the same panel without a rollout
    again = _script("dump_latents").main([str(tmp_path / "latents_gpoe.npz"), "--labels", "MVDeepMDP",
                                          "--perplexity", "5", "--out", str(tmp_path / "replot")])
    np.testing.assert_allclose(again["MVDeepMDP"]["latent"], data["latent"].astype(np.float32))


def test_markdown_without_rows_of_a_column():
    rows = [dict(method="m", part="part2", board="pcb1", test_case=1, l_xy_mm=0.0, l_psi_deg=0.0, trials=2,
                 successes=1, success_rate=0.5, mean_time_s=2.0, std_time_s=0.0, seed=0)]
    md = scenario_markdown("transferability", rows)
    assert "| **m** | 50 |" in md and "| SAC (thesis) | 6 |" in md and "| **m** | 2.00 |" in md


def _thesis_table(text, caption):
    """Numeric rows {method: [values]} of the markdown tables right after `caption` in the thesis."""
    start = text.index(caption)
    rows = {}
    for line in text[start:start + 6000].splitlines()[1:]:
        if line.startswith("|"):
            cells = [re.sub(r"</?b>", "", c).strip() for c in line.strip("|").split("|")]
            if cells and all(re.fullmatch(r"[0-9.]+", c) for c in cells[1:]) and len(cells) > 1:
                rows.setdefault(cells[0], []).append([float(c) for c in cells[1:]])
        elif rows and line.startswith("#"):
            break
    return rows


@pytest.mark.skipif(not THESIS.exists(), reason="thesis text not available")
def test_thesis_numbers_match_the_thesis_text():
    text = THESIS.read_text()
    t41 = _thesis_table(text, "Table 4.1:")
    for method, values in THESIS_TABLES["robustness"]["success"].items():
        assert t41[method][0] == values + THESIS_TABLES["robustness"]["time"][method]
    t42 = _thesis_table(text, "Table 4.2:")
    for method in THESIS_TABLES["transferability"]["success"]:
        assert t42[method] == [THESIS_TABLES["transferability"]["success"][method],
                               THESIS_TABLES["transferability"]["time"][method]]
    t43 = _thesis_table(text, "Table 4.3:")
    assert t43["Success Rate [%]"][0] == THESIS_TABLES["cross_domain"]["success"]["MVDeepMDP"]
    assert t43["Mean Time [s]"][0] == THESIS_TABLES["cross_domain"]["time"]["MVDeepMDP"]
    assert set(SCENARIOS) == set(THESIS_TABLES)


def test_transfer_eval_of_a_sac_checkpoint(tmp_path, monkeypatch):
    from peginsert.pipelines.sac import train as train_sac

    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        cfg = compose(config_name="train", overrides=[
            "pipeline=sac_state", "collector=sync", "progress=false", "model.hidden=[16,16]", "eval.trials=0",
            "train.total_env_steps=120", "train.learning_starts=100", "collector.init_random_frames=100",
            "report.baselines_dir=null", "logger.backends=[csv]"])
    train_sac(cfg, tmp_path)
    results = run_transfer(tmp_path, scenarios=["robustness", "cross_domain"], trials=1, parts=["part1", "block1"],
                           out_dir=tmp_path / "zero_shot", progress=False)
    assert [(r["part"], r["board"]) for r in results["robustness"]] == [("part1", "pcba1"), ("part1", "pcb2")]
    assert [(r["part"], r["board"]) for r in results["cross_domain"]] == [("block1", "block_board")]
    md = (tmp_path / "zero_shot" / "transfer.md").read_text()
    assert "pcba1 (PCBA Layout 1)" in md and "| SVEA (thesis) | 100 | 100 |" in md and "Block 1" in md
    assert load_rows(tmp_path / "zero_shot" / "cross_domain" / "eval.csv")[0]["method"] == "sac_state"
    # a later call evaluates one more scenario; transfer.md keeps the tables evaluated before
    run_transfer(tmp_path, scenarios=["transferability"], trials=1, parts=["part2"], out_dir=tmp_path / "zero_shot",
                 progress=False)
    md = (tmp_path / "zero_shot" / "transfer.md").read_text()
    assert md.index("Robustness") < md.index("Transferability") < md.index("Cross-domain") and "part2 (Type 2)" in md
    # a probe: the same run in a cell without the hidden placement error, into its own folder
    seen = {}
    real_evaluate = transfer.evaluate

    def spy(*args, env_kwargs, **kwargs):
        seen.update(env_kwargs)
        return real_evaluate(*args, env_kwargs=env_kwargs, **kwargs)

    monkeypatch.setattr(transfer, "evaluate", spy)
    probe = run_transfer(tmp_path, scenarios=["transferability", "training_cell"], trials=1, parts=["part1", "part2"],
                         out_dir=tmp_path / "probe", progress=False,
                         env_overrides=parse_env_overrides(["target_error_mm=0", "grasp_noise_deg=0.0"]))
    assert (seen["target_error_mm"], seen["grasp_noise_deg"]) == (0, 0.0) and seen["pixels"] is False
    # the control: the run's own part and board (pcb1, part1's default board, as the training env resolved it)
    assert [(r["part"], r["board"]) for r in probe["training_cell"]] == [("part1", "pcb1")]
    md = (tmp_path / "probe" / "transfer.md").read_text()
    assert "env settings changed from training: target_error_mm=0, grasp_noise_deg=0.0" in md
    control = md[md.index("The training cell (control)"):md.index("Transferability")]
    assert "(thesis)" not in control and "thesis rows" not in control and "(thesis)" in md
    with pytest.raises(ValueError, match=r"\['part'\] cannot change.*'target_error_mm'"):
        run_transfer(tmp_path, scenarios=["transferability"], trials=1, out_dir=tmp_path / "bad",
                     env_overrides={"part": "part3"})


def test_env_overrides_must_be_key_value():
    assert parse_env_overrides(["a=1", "b=x", "c=0.5"]) == {"a": 1, "b": "x", "c": 0.5}
    with pytest.raises(ValueError, match=r"KEY=VALUE, got \['target_error_mm', '=3'\]"):
        parse_env_overrides(["target_error_mm", "=3", "a=1"])


def test_fusion_report_tables_mean_and_range_over_seeds(tmp_path):
    from peginsert.pipelines.evaluation import write_csv
    from peginsert.pipelines.fusion_report import write_fusion_report

    def row(part, tc, rate):
        return dict(method="m", part=part, board="pcb1", test_case=tc, l_xy_mm=0.0, l_psi_deg=0.0, trials=10,
                    successes=int(rate * 10), success_rate=rate, mean_time_s=1.0, std_time_s=0.0, seed=0)

    runs = []
    for name, fusion, rates in (("a", "poe", (0.6, 0.2)), ("b", "poe", (1.0, 0.4)), ("c", "moe", (0.0, 0.0))):
        run = tmp_path / name
        config = f"fusion:\n  name: {fusion}\npipeline:\n  name: x\n"
        if name == "b":  # a committed results folder (scripts/run_experiment.py): config.yaml, history.csv
            run.mkdir()
            (run / "config.yaml").write_text(config)
            (run / "history.csv").write_text(f"env_steps,train/success_rate,wall_time_s\n100,{rates[0]},5.0\n")
        else:  # a run directory
            (run / ".hydra").mkdir(parents=True)
            (run / ".hydra" / "config.yaml").write_text(config)
            (run / "history.json").write_text(json.dumps([{"env_steps": 100, "wall_time_s": 5.0,
                                                           "train/success_rate": rates[0]}]))
        write_csv([row("part1", 1, rates[0]), row("part1", 2, rates[1])], run / "eval.csv")
        (run / "transfer" / "transferability").mkdir(parents=True)
        write_csv([row("part10", 1, rates[0]), row("part2", 1, rates[1])],
                  run / "transfer" / "transferability" / "eval.csv")
        runs.append(run)
    report = write_fusion_report(runs, tmp_path / "report").read_text()
    # poe: TC1 (60+100)/2 = 80, TC2 (20+40)/2 = 30, mean 55; parts sorted naturally (part2 before part10)
    assert "| poe | 80 (60-100) | 30 (20-40) | 55.0 |" in report
    assert "| fusion | part2 | part10 | mean |" in report and "| poe | 30 (20-40) | 80 (60-100) | 55.0 |" in report
    assert "| moe | 0 (0-0) | 0 (0-0) | 0.0 |" in report and "| fusion | TC1 | TC2 | mean |" in report
    # table.md, one row per group: poe TC1 per seed 60, 100; mean over test cases per seed (60+20)/2 = 40 and
    # (100+40)/2 = 70; over parts likewise; rolling success at the last step 0.6 and 1.0; one run: no range
    table = (tmp_path / "report" / "table.md").read_text().splitlines()
    assert table[2].startswith("| fusion | seeds | TC1 [%] | TC1 per seed |")
    assert table[2].endswith("| transferability IQM [%] [95 % CI] |")
    # poe's 2 runs x 2 parts pooled: 0.2, 0.4, 0.6, 1.0; the IQM keeps the middle two: (0.4 + 0.6) / 2 = 50 %
    assert table[4].startswith("| poe | 2 | 80 (60-100) | 60, 100 | 55.0 (40.0-70.0) | 55.0 (40.0-70.0) | "
                               "0.80 (0.60-1.00) | 50.0 [")
    assert table[5] == "| moe | 1 | 0 | 0 | 0.0 | 0.0 | 0.00 | 0.0 [0.0, 0.0] |"  # one seed: zero-width CI
    # rliable in the report, the reference being the first group (poe): every poe run beats moe's zeros on every
    # test case and part, so P(poe > moe) = 1 in every bootstrap sample
    assert report.count("| moe | 1 | 2 | 0.0 [0.0, 0.0] | 0.0 [0.0, 0.0] | 100.0 [100.0, 100.0] | 0.0 [0.0, 0.0] | "
                        "100.0 [100.0, 100.0] |") == 2
    # seed level: one score per run, (60 + 20) / 2 = 40 and (100 + 40) / 2 = 70 (test cases; parts alike); two
    # runs resampled whole give means 40, 55, 55, 70, so the 95 % interval is their range
    assert report.count("| 55.0 [40.0, 70.0] | - |") == 2
    # test cases pooled: 0.2, 0.4, 0.6, 1.0 again (TC1 0.6 / 1.0, TC2 0.2 / 0.4)
    assert "| poe | 2 | 2 | 50.0 [" in report and "P(poe > fusion)" in report
    lo, hi = (float(v) for v in table[4].rsplit("[", 1)[1].rstrip("] |").split(","))
    assert 0.0 <= lo <= 50.0 <= hi <= 100.0 and hi > lo
    with pytest.raises(ValueError, match="reference group 'gpoe' is not among"):
        write_fusion_report(runs, tmp_path / "report2", reference="gpoe")


def test_perception_probe_reads_the_frozen_camera_encoders_of_a_run(trained_run):
    from peginsert.components.encoders import ModalityEncoder
    from peginsert.pipelines.perception_probe import (
        camera_encoders_of,
        frozen_features,
        modality_encoders_of,
        posterior_snr,
        reinitialized,
        train_frozen_probe,
    )
    from peginsert.pipelines.transfer import load_run_config

    run_dir, _ = trained_run
    encoders = camera_encoders_of(run_dir)
    assert sorted(encoders) == ["camera_0", "camera_1"] and all(isinstance(e, ModalityEncoder) for e in encoders.values())
    _, checkpoint = load_run_config(run_dir)
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
    first_conv = next(p for n, p in encoders["camera_0"].named_parameters() if p.ndim == 4)
    assert any(t.shape == first_conv.shape and torch.equal(t, first_conv) for t in _tensors(saved)), \
        "the probe's camera_0 weights are not the checkpoint's"
    rng = np.random.default_rng(0)
    data = {cam: rng.integers(0, 256, (40, 16, 16, 3), dtype=np.uint8) for cam in encoders}
    data.update(label=rng.normal(size=(40, 3)).astype(np.float32), episode=np.repeat(np.arange(10), 4))
    features = frozen_features(data, encoders)
    assert features.shape == (40, 2 * encoders["camera_0"].out_features)
    torch.testing.assert_close(features, frozen_features(data, camera_encoders_of(run_dir)))
    fresh = frozen_features(data, reinitialized(encoders))
    assert fresh.shape == features.shape and not torch.allclose(fresh, features)
    torch.testing.assert_close(features, frozen_features(data, encoders))  # the copies, not the run's, were reset
    rows = train_frozen_probe(data, encoders, "frozen: gpoe", eval_at=[2, 5])
    assert [r["updates"] for r in rows] == [2, 5] and all(np.isfinite(r["rmse_x_mm"]) for r in rows)
    spread = features.std(0)
    assert rows[0]["embedding_std"] == pytest.approx(float(spread.mean()))
    assert rows[0]["embedding_dead_fraction"] == pytest.approx(float((spread < 1e-3).float().mean()))
    width = encoders["camera_0"].out_features
    assert rows[0]["embedding_std_camera_0"] == pytest.approx(float(spread[:width].mean()))
    assert rows[0]["embedding_std_camera_1"] == pytest.approx(float(spread[width:].mean()))
    assert not any(p.grad is not None for e in encoders.values() for p in e.parameters()), "the encoders moved"
    # the posterior SNR reads the run's own camera and state encoders (symlog: one "state" key), Gaussian heads included
    with_state = modality_encoders_of(run_dir, ["camera_0", "camera_1", "state"])
    assert with_state["camera_0"] is not encoders["camera_0"] and with_state["state"].head is not None
    data["state"] = rng.normal(size=(40, with_state["state"].in_features)).astype(np.float32)
    snr = posterior_snr(data, with_state)
    assert [r["modality"] for r in snr] == ["camera_0", "camera_1", "state"]
    assert all(r["posterior_std"] > 0 and np.isfinite(r["snr"]) for r in snr)
    mu = with_state["state"](torch.from_numpy(data["state"]))[0]
    assert snr[2]["mean_spread"] == pytest.approx(float(mu.std(0).mean()), rel=1e-5)
    with pytest.raises(ValueError, match="the probe needs"):
        modality_encoders_of(run_dir, ["camera_0", "pose"])


def _tensors(tree):
    if isinstance(tree, torch.Tensor):
        yield tree
    elif isinstance(tree, dict):
        for value in tree.values():
            yield from _tensors(value)
    elif isinstance(tree, (list, tuple)):
        for value in tree:
            yield from _tensors(value)


def test_occlusion_eval_script_writes_and_resumes(trained_run, tmp_path, capsys):
    script = _script("occlusion_eval")
    run_dir, _ = trained_run
    argv = [str(run_dir), "--conditions", "none", "cameras", "--trials", "1", "--out", str(tmp_path), "--no-progress"]
    rows = script.main(argv)
    label = f"gpoe ({run_dir.name})"
    assert [r["method"] for r in rows] == [label, f"{label}, cameras held"]
    assert load_rows(tmp_path / "eval.csv") == rows and (tmp_path / "occlusion.png").stat().st_size > 0
    assert "| run | none | cameras held |" in (tmp_path / "occlusion.md").read_text()
    assert script.main(argv) == rows and "every condition already in" in capsys.readouterr().out


def test_probe_and_sensitivity_scripts_name_runs_by_experiment_and_seed(trained_run, tmp_path, capsys):
    run_dir, _ = trained_run
    name = f"gpoe: {run_dir.parent.name}/{run_dir.name}"  # two runs of one method stay apart
    summary = _script("perception_probe").main(
        ["--variants", "--frozen", str(run_dir), "--episodes", "4", "--steps", "1", "--eval-at", "1",
         "--frames", str(tmp_path / "frames.npz"), "--out", str(tmp_path / "probe"), "--no-progress"])
    assert set(summary["final"]) == {"frozen: untrained", f"frozen: {name}"}
    script = _script("action_sensitivity")
    argv = [str(run_dir), "--conditions", "cameras", "pose", "--trials", "1", "--out", str(tmp_path / "s"),
            "--no-progress"]
    rows = script.main(argv)
    assert [(r["method"], r["condition"]) for r in rows] == [(name, "cameras"), (name, "pose")]
    assert rows[0]["steps"] == rows[1]["steps"] >= 1 and rows[0]["action_spread"] == rows[1]["action_spread"]
    assert f"| {name} | 1 | 1 |" in (tmp_path / "s" / "sensitivity.md").read_text()
    assert script.main(argv) == rows and "already in" in capsys.readouterr().out
