"""The SAC training pipeline: one smoke test per preset, determinism, exact resume, failure handling."""

import importlib.util
import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from peginsert.pipelines.checkpoint import save_checkpoint
from peginsert.pipelines.env_factory import make_env_factory, resumed_curriculum
from peginsert.pipelines.evaluation import COLUMNS, load_rows
from peginsert.pipelines.offpolicy import last_checkpoint_path
from peginsert.pipelines.sac import build, resumed_episode_log, train

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
SMALL = ["progress=false", "eval.trials=2", "eval.test_cases=[1,2]", "train.log_every_env_steps=100",
         "train.learning_starts=100", "collector.init_random_frames=100", "model.hidden=[64,64]",
         "report.baselines_dir=null"]


def config(*overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        return compose(config_name="train", overrides=[*SMALL, *overrides])


def test_sac_state_pipeline_smoke(tmp_path):
    cfg = config("pipeline=sac_state", "collector=sync", "train.total_env_steps=300",
                 "train.updates_per_batch=2")
    summary = train(cfg, tmp_path)
    assert summary["env_steps"] == 300 and summary["updates"] == 2 * 21
    rows = load_rows(tmp_path / "eval.csv")
    assert [r["test_case"] for r in rows] == [1, 2] and set(rows[0]) == set(COLUMNS)
    for name in ("report.md", "eval.md", "eval.png", "learning_curve.png", "history.json", "checkpoints/last.pt"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert list((tmp_path / "logs").rglob("*.csv")), "TorchRL CSV logs"
    assert list((tmp_path / "logs").rglob("events.out.tfevents*")), "TensorBoard logs"
    history = json.loads((tmp_path / "history.json").read_text())
    assert history[-1]["env_steps"] == 300 and "train/success_rate" in history[-1]
    episodes = (tmp_path / "episodes.csv").read_text().splitlines()
    assert episodes[0] == "episode,env_steps,success,z_init_mm" and episodes[1].endswith(",2.0")  # curriculum start


def test_sac_cpu_pipeline_with_cameras_smoke(tmp_path):
    cfg = config("pipeline=sac_cpu", "collector=sync", "env.image_size=16", "model.image_channels=[4,4,4,4]",
                 "train.total_env_steps=150", "train.updates_per_batch=1", "eval.test_cases=[1]",
                 "eval.trials=1", "buffer.batch_size=8")
    summary = train(cfg, tmp_path)
    assert summary["updates"] == 6
    assert (tmp_path / "eval.csv").exists()


def test_async_apex_collection_smoke(tmp_path):
    cfg = config("pipeline=sac_state", "collector=apex", "train.total_env_steps=250", "eval.trials=0")
    summary = train(cfg, tmp_path)
    assert summary["env_steps"] >= 250 and summary["updates"] > 0
    history = json.loads((tmp_path / "history.json").read_text())
    cpu = [row["cpu_time_s"] for row in history]
    assert cpu == sorted(cpu) and 0 < cpu[-1] == summary["cpu_time_s"]
    assert f"own CPU time {summary['cpu_time_s'] / 60:.1f} min" in (tmp_path / "report.md").read_text()


def _params(loop):
    return torch.cat([p.detach().flatten() for m in loop.modules.values() for p in m.parameters()])


def _learner(tmp_path, *overrides):
    cfg = config("pipeline=sac_state", "collector=sync", "eval.trials=0", *overrides)
    return build(cfg, Path(tmp_path))[1]


def test_same_seed_same_first_500_updates(tmp_path):
    overrides = ("train.total_env_steps=600", "train.updates_per_batch=10", "seed=3")
    a = _learner(tmp_path / "a", *overrides)
    assert a.run()["updates"] == 510
    b = _learner(tmp_path / "b", *overrides)  # built after a ran: the seed alone must fix everything
    assert b.run()["updates"] == 510
    assert torch.equal(_params(a), _params(b))
    c = _learner(tmp_path / "c", "train.total_env_steps=600", "train.updates_per_batch=10", "seed=4")
    c.run()
    assert not torch.equal(_params(a), _params(c))


def test_resume_reproduces_the_next_updates_exactly(tmp_path):
    overrides = ("train.total_env_steps=300", "train.updates_per_batch=5", "train.save_buffer=true")
    original = _learner(tmp_path / "run", *overrides)
    original.run()  # ends with a checkpoint holding models, optimizers, buffer, RNG, counters

    def next_updates(loop, n=20):
        for _ in range(n):
            batch = loop.buffer.sample()
            loop.updater.update(batch)
            loop.buffer.update_tensordict_priority(batch)
        return _params(loop)

    expected = next_updates(original)
    resumed = _learner(tmp_path / "other", *overrides, "seed=99")  # fresh objects, other seed
    resumed.resume(original.checkpoint_path)
    assert resumed.counters["env_steps"] == 300 and resumed.updater.num_updates == original.updater.num_updates - 20
    assert torch.equal(next_updates(resumed), expected)


def test_resuming_a_finished_run_collects_and_updates_nothing(tmp_path):
    """A sweep rerun on a finished seed resumes it only to evaluate: the policy it evaluates is the trained one."""
    overrides = ("train.total_env_steps=300", "train.updates_per_batch=2")
    original = _learner(tmp_path / "run", *overrides)
    done = original.run()
    resumed = _learner(tmp_path / "run", *overrides)
    again = resumed.run(resume_from=original.checkpoint_path)
    assert (again["env_steps"], again["updates"]) == (done["env_steps"], done["updates"]) == (300, 2 * 21)
    assert again["cpu_time_s"] == done["cpu_time_s"] > 0  # the checkpoint carries the CPU time spent
    assert torch.equal(_params(resumed), _params(original))


def test_non_finite_loss_stops_the_run_naming_the_term_after_saving(tmp_path):
    loop = _learner(tmp_path, "train.total_env_steps=300")
    qnet_params = loop.updater.loss.qvalue_network_params
    with torch.no_grad():
        next(iter(qnet_params.values(include_nested=True, leaves_only=True))).fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="loss_qvalue"):
        loop.run()
    assert loop.checkpoint_path.exists()


def test_bad_override_is_a_clear_error():
    with pytest.raises(ConfigCompositionException, match="prt"):
        config("env.prt=part1")
    with pytest.raises(ConfigCompositionException, match="sac_gpu"):
        config("pipeline=sac_gpu")


def test_thesis_preset_downsamples_raw_frames_in_env_and_eval(tmp_path):
    """pipeline=sac renders 512x1024 and downsamples /8 to 128x128 (§3.1); here a small analogue."""
    cfg = config("pipeline=sac", "collector=sync", "env.image_size=[32,64]", "env_transforms.0.factor=2",
                 "env_transforms.0.size=16", "model.image_channels=[4,4,4,4]", "train.total_env_steps=120",
                 "train.updates_per_batch=1", "eval.test_cases=[1]", "eval.trials=1", "buffer.batch_size=8")
    modules, loop, _ = build(cfg, tmp_path)
    sample = loop.collector.env.rollout(2)
    assert sample["camera_0"].shape[-3:] == (16, 16, 3)
    summary = train(cfg, tmp_path / "run")  # the evaluation envs are raw 32x64: EvalPolicy downsamples
    assert summary["updates"] == 3 and (tmp_path / "run" / "eval.csv").exists()


def _episodes(successes):
    return [{"episode": i + 1, "env_steps": 10 * (i + 1), "success": float(s)} for i, s in enumerate(successes)]


def test_resumed_run_continues_the_z_init_curriculum(tmp_path):
    """The curriculum lives in the actor's env, not in the checkpoint: a resumed run replays the checkpoint's
    episode log, so its first episode starts where the interrupted run's next one would have (default
    curriculum: +4 mm after every 100 consecutive successes)."""
    cfg = config("pipeline=sac_state", "collector=sync", "resume=auto")
    save_checkpoint(last_checkpoint_path(tmp_path), modules={}, optimizers={}, counters={}, config={},
                    extra={"episode_log": _episodes([True] * 130)})
    factory, kwargs = make_env_factory(cfg, episode_log=resumed_episode_log(cfg, tmp_path))
    assert kwargs["curriculum"] == {"z_init_mm": 6.0, "consecutive": 30}
    fresh, fresh_kwargs = make_env_factory(cfg, episode_log=resumed_episode_log(config("pipeline=sac_state"), tmp_path))
    assert fresh_kwargs["curriculum"] is True  # resume=null: nothing resumed, the curriculum starts at 2 mm
    heights = []
    for make in (fresh, factory):
        env = make()
        heights.append(float(env.reset()["pose"][2]))
        env.close()
    assert heights[1] - heights[0] == pytest.approx(4.0, abs=0.3)  # pose z in mm: 6 mm against 2 mm above


def test_resumed_curriculum_restarts_with_several_actors(caplog):
    with caplog.at_level("WARNING"):
        settings = resumed_curriculum({"streak": 2}, _episodes([True] * 4), num_actors=2)
    assert settings == {"streak": 2} and "restarts" in caplog.text
    assert resumed_curriculum({"streak": 2}, _episodes([True] * 4)) == {"streak": 2, "z_init_mm": 10.0,
                                                                        "consecutive": 0}


def test_curriculum_trace_script_adds_each_episodes_z_init(tmp_path, capsys):
    from omegaconf import OmegaConf

    spec = importlib.util.spec_from_file_location("curriculum_trace", SCRIPTS / "curriculum_trace.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    run = tmp_path / "run"
    run.mkdir()
    OmegaConf.save(OmegaConf.create({"env": {"curriculum": {"streak": 2, "step_mm": 4.0}}}), run / "config.yaml")
    successes = [1, 1, 0, 1, 1, 1]
    (run / "episodes.csv").write_text("episode,env_steps,success\n" + "".join(
        f"{i + 1},{10 * (i + 1)},{float(s)}\n" for i, s in enumerate(successes)))
    script.main([str(run), "--out", str(tmp_path / "out.csv")])
    z = [float(line.rsplit(",", 1)[1]) for line in (tmp_path / "out.csv").read_text().splitlines()[1:]]
    assert z == [2.0, 2.0, 6.0, 6.0, 6.0, 10.0]  # raised after episodes 2 and 5 (2 consecutive successes each)
    assert "the last started at z_init 10 mm" in capsys.readouterr().out
