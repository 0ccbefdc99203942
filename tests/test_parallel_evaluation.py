"""Parallel evaluation (`evaluate(workers=N)`) gives the serial rows bit for bit; evaluation videos."""

import logging
import math

import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from peginsert.pipelines.evaluation import ConstantPolicyFactory, InstantiatePolicyFactory, evaluate

SPIRAL = {"_target_": "peginsert.components.baselines.SpiralSearch", "_partial_": True}


class NudgedSpiral(TensorDictModuleBase):
    """Spiral search plus a small nudge from a pixel policy: outcomes and times depend on the camera
    images, so equal rows also check the renders (and the network) in the worker processes."""

    in_keys, out_keys = ["pose", "wrench", "camera_0", "camera_1"], ["action"]

    def __init__(self, pixel_policy, spiral):
        super().__init__()
        self.pixel_policy, self.spiral = pixel_policy, spiral

    def reset(self, seed=None):
        self.spiral.reset(seed=seed)
        return self

    def forward(self, tensordict):
        nudge = self.pixel_policy(tensordict.copy()).get("action")
        action = self.spiral(tensordict).get("action")
        return tensordict.set("action", (action + 0.05 * nudge).clamp(-1.0, 1.0))


class MoveUp(TensorDictModuleBase):
    """Always lifts the tool (action [0, 0, 1, 0]): never succeeds, every frame differs."""

    in_keys, out_keys = ["pose"], ["action"]

    def forward(self, tensordict):
        return tensordict.set("action", torch.tensor([0.0, 0.0, 1.0, 0.0]).expand(*tensordict.batch_size, 4))


class SameThreads:
    """Policy factory that fails in a process whose torch thread count differs from the one it was built
    in: the workers must take the parent's count (a network's float results can depend on it)."""

    def __init__(self, factory):
        self.factory, self.threads = factory, torch.get_num_threads()

    def __call__(self, env):
        if torch.get_num_threads() != self.threads:
            raise RuntimeError(f"worker runs {torch.get_num_threads()} torch threads, the parent {self.threads}")
        return self.factory(env)


def _same_rows(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float) and math.isnan(x[k]):
                assert math.isnan(y[k]), k
            else:
                assert x[k] == y[k], (k, x[k], y[k])


def _case_lines(caplog) -> list[str]:
    lines = [r.getMessage() for r in caplog.records if r.name == "peginsert.pipelines.evaluation"]
    caplog.clear()
    return lines


def test_two_workers_give_the_serial_rows(caplog):
    kwargs = dict(parts=["part1"], boards=[None], test_cases=[1, 4], trials=6, seed=3,
                  env_kwargs={"pixels": False}, method_name="spiral_search", progress=False)
    caplog.set_level(logging.INFO, logger="peginsert.pipelines.evaluation")
    serial = evaluate(InstantiatePolicyFactory(SPIRAL), **kwargs)
    serial_lines = _case_lines(caplog)
    parallel = evaluate(SameThreads(InstantiatePolicyFactory(SPIRAL)), workers=2, **kwargs)
    parallel_lines = _case_lines(caplog)
    _same_rows(serial, parallel)
    # Without the bar, one log line per finished case, with that case's successes (either path).
    for row, n in zip(serial, (1, 2), strict=True):
        expected = (f"spiral_search: part1/pcb1 TC{row['test_case']} {row['successes']}/6 successes "
                    f"({100 * row['successes'] / 6:.0f} %)")
        assert serial_lines[n - 1].startswith(expected) and serial_lines[n - 1].endswith(f"[case {n} of 2]")
    assert sorted(line.split(" [case")[0] for line in parallel_lines) == \
        sorted(line.split(" [case")[0] for line in serial_lines)
    assert [r["test_case"] for r in parallel] == [1, 4]
    # Not a vacuous comparison: some trials succeed, with varying times.
    assert any(r["successes"] for r in serial) and any(r["std_time_s"] > 0 for r in serial if r["successes"] > 1)


def test_episode_video_frames_and_serial_recording(tmp_path):
    from PIL import Image

    from peginsert.envs import make_env
    from peginsert.pipelines.evaluation import run_trial
    from peginsert.pipelines.video import EpisodeVideo

    env = make_env(part="part1", test_case=1, pixels=True, image_size=(32, 48), seed=0, max_steps=4)
    video = EpisodeVideo(env, tmp_path, "episode", height=64, video_format="gif")
    assert video.frame_shape == (64, 96 + 96 + 64, 3)
    ok, steps = run_trial(env, MoveUp(), seed=1, max_steps=4, video=video)
    assert (ok, steps) == (False, 4) and video.frames == 5
    frame = video.render()
    assert frame.dtype == torch.uint8 and tuple(frame.shape) == video.frame_shape
    assert frame[:, -64:].float().std() > 0  # the side view shows something
    assert video.close() == tmp_path / "episode.gif"
    env.close()

    kwargs = dict(parts=["part1"], boards=[None], test_cases=[1, 4], trials=2, seed=0,
                  env_kwargs={"max_steps": 5}, method_name="up", progress=False)
    plain = evaluate(ConstantPolicyFactory(MoveUp()), **kwargs)
    recorded = evaluate(ConstantPolicyFactory(MoveUp()), record_video_dir=tmp_path / "v", video_format="gif",
                        **kwargs)
    _same_rows(plain, recorded)
    assert sorted(p.name for p in (tmp_path / "v").iterdir()) == ["part1_pcb1_tc1.gif", "part1_pcb1_tc4.gif"]
    with Image.open(tmp_path / "v" / "part1_pcb1_tc4.gif") as gif:
        # 5 steps: the reset frame + one per step; camera_0 | camera_1 | side, 128 px high, 10 frames/s.
        assert gif.size == (3 * 128, 128) and gif.n_frames == 6
        durations = []
        for i in range(gif.n_frames):
            gif.seek(i)
            durations.append(gif.info["duration"])
        assert sum(durations) == 600


def test_mp4_when_pyav_is_installed(tmp_path):
    pytest.importorskip("av")
    from peginsert.pipelines.video import VideoFile

    video = torch.randint(0, 256, (1, 7, 3, 33, 50), dtype=torch.uint8)
    path = VideoFile(tmp_path, fps=10, video_format="mp4").log_video("clip", video)
    import av

    with av.open(str(path)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == 7 and frames[0].shape == (34, 50, 3)  # odd height padded for yuv420p


def test_bad_arguments():
    with pytest.raises(ValueError, match="workers must be an int >= 1, got 0"):
        evaluate(InstantiatePolicyFactory(SPIRAL), ["part1"], [None], [1], trials=1, seed=0, workers=0)
    with pytest.raises(ValueError, match="workers"):
        evaluate(InstantiatePolicyFactory(SPIRAL), ["part1"], [None], [1], trials=1, seed=0, workers=1.5)
    with pytest.raises(TypeError, match="picklable policy_factory.*ConstantPolicyFactory"):
        evaluate(lambda env: MoveUp(), ["part1"], [None], [1], trials=1, seed=0, workers=2, progress=False)
    with pytest.raises(TypeError, match="picklable"):
        evaluate(lambda env: MoveUp(), ["part1"], [None], [1, 2], trials=3, seed=0, workers=2, progress=False)
    with pytest.raises(ValueError, match="video_format"):
        evaluate(InstantiatePolicyFactory(SPIRAL), ["part1"], [None], [1], trials=1, seed=0,
                 record_video_dir="x", video_format="avi")
    with pytest.raises(ValueError, match="_target_"):
        InstantiatePolicyFactory({"angle_step_rad": 0.5})


@pytest.fixture
def one_thread():
    """The pipelines' `threads: 1` (the workers take the parent's count)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_sac_final_evaluation_with_workers_and_videos(tmp_path, one_thread):
    """The training pipeline's final evaluation of a pixel policy (an untrained sac_cpu network nudging
    spiral search): the TorchRL modules pickle into the workers, same rows with 2 workers, videos."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from peginsert.components.baselines import SpiralSearch
    from peginsert.components.sac import make_sac_modules
    from peginsert.envs import make_env
    from peginsert.pipelines.env_factory import EvalPolicy
    from peginsert.pipelines.evaluation import baseline_kwargs_from_env
    from peginsert.pipelines.sac import final_evaluation

    configs = str(Path(__file__).resolve().parents[1] / "configs")
    small = ["pipeline=sac_cpu", "env.image_size=16", "progress=false", "eval.trials=3", "eval.test_cases=[1,4]"]
    with initialize_config_dir(config_dir=configs, version_base=None):
        serial_cfg = compose(config_name="train", overrides=[*small, "eval.record_video=false"])
        parallel_cfg = compose(config_name="train", overrides=[*small, "eval.workers=2", "eval.record_video=true"])
    env_kwargs = {"part": "part1", "board": None, "pixels": True, "image_size": 16}
    probe = make_env(**env_kwargs)
    torch.manual_seed(0)
    modules = make_sac_modules(probe.observation_spec, probe.action_spec, image_channels=(4, 4), hidden=(16,),
                               image_out=8, state_out=8, encoder_kwargs={"strides": 2})
    policy = NudgedSpiral(EvalPolicy(modules.policy), SpiralSearch(**baseline_kwargs_from_env(probe)))
    probe.close()
    serial = final_evaluation(serial_cfg, policy, env_kwargs, tmp_path / "serial")
    parallel = final_evaluation(parallel_cfg, policy, env_kwargs, tmp_path / "parallel")
    _same_rows(serial, parallel)
    assert any(r["std_time_s"] > 0 for r in serial if r["successes"] > 1), serial  # not vacuous
    assert (tmp_path / "parallel" / "eval.csv").read_text() == (tmp_path / "serial" / "eval.csv").read_text()
    videos = sorted(p.stem for p in (tmp_path / "parallel" / "videos").iterdir())  # .mp4 with PyAV, else .gif
    assert videos == ["part1_pcb1_tc1", "part1_pcb1_tc4"] and not (tmp_path / "serial" / "videos").exists()
