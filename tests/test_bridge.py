"""The robot bridge (issue 11): the same episodes as in-process, bit for bit; refused commands move nothing
and say why; token, single controller, loopback default; a bounded hostile-input run; scripts/evaluate.py
through scripts/serve_cell.py equals in-process; a killed server stops training with a checkpoint that
resumes against a restarted one."""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

from peginsert.envs import ENV_ID, make_env
from peginsert.envs.bridge_client import (
    BridgeBusy,
    BridgeClient,
    BridgeConnectionError,
    BridgeFault,
    BridgeRefused,
    BridgeRejected,
)
from peginsert.envs.bridge_protocol import FAULT_BAD_REQUEST, encode_array
from peginsert.envs.bridge_server import BridgeServer
from peginsert.envs.bridge_sim import SimCell
from peginsert.envs.factory import make_settings

ROOT = Path(__file__).resolve().parents[1]
# Every random path: grasp offset, disturbance, placement error, pose and wrench noise.
NOISY = dict(part="part1", l_xy_mm=5.0, l_psi_deg=7.0, target_error_mm=1.0, target_error_deg=2.0,
             pose_noise_mm=0.03, pose_noise_deg=0.02, wrench_noise_n=0.1, wrench_noise_nmm=5.0)


@contextlib.contextmanager
def served(token=None, **cell_kwargs):
    cell = SimCell(make_settings(**cell_kwargs))
    server = BridgeServer(cell, port=0, token=token)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield cell, server
    finally:
        server.shutdown()
        server.server_close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def assert_same_td(a, b, where):
    assert set(a.keys()) == set(b.keys()), where
    for key in a.keys():
        assert torch.equal(a[key], b[key]), (where, key, a[key], b[key])


def test_bridge_episodes_equal_in_process_bitwise():
    kw = dict(NOISY, pixels=True, image_size=32)
    with served(**kw) as (cell, server):
        local = make_env(seed=7, **kw)
        remote = make_env(seed=7, backend="bridge", address=server.address, **kw)
        actions = np.random.default_rng(0).uniform(-1, 1, (3, 12, 4)).astype(np.float32)
        for episode in range(3):
            if episode == 2:  # reseeded as the evaluation harness does; episodes 0-1 continue one stream
                local.set_seed(99, static_seed=True)
                remote.set_seed(99, static_seed=True)
            a, b = local.reset(), remote.reset()
            assert_same_td(a, b, (episode, "reset"))
            for t, action in enumerate(actions[episode]):
                a["action"], b["action"] = torch.from_numpy(action), torch.from_numpy(action.copy())
                a, b = local.step(a)["next"], remote.step(b)["next"]
                assert_same_td(a, b, (episode, t))
                if a["done"]:
                    break
        remote.close()
        assert cell.counts["actions"] > 20 and cell.out_of_bounds == []
    # the server closed the cell on the thread that rendered: its GL context is freed there, not later by the
    # garbage collector on this thread (where it cannot be made current: an "exception ignored" at teardown)
    assert cell.closed and cell.physics._contexts is None
    with pytest.raises(RuntimeError, match="get_observation: the simulated cell is closed"):
        cell.call("get_observation", ({},))
    unraisable = []
    hook, sys.unraisablehook = sys.unraisablehook, unraisable.append
    try:
        del cell, server
        gc.collect()
    finally:
        sys.unraisablehook = hook
    assert unraisable == []


def test_an_unstable_cell_ends_the_episode_with_the_flag_as_in_process():
    with served(part="part1", pixels=False) as (cell, server):
        env = make_env(test_case=1, pixels=False, backend="bridge", address=server.address)
        td = env.reset()
        cell.physics.data.qvel[:] = np.nan  # what a blown-up simulation looks like, on the cell's side
        td["action"] = torch.zeros(4)
        out = env.step(td)["next"]
        assert out["unstable"].item() and out["truncated"].item() and not out["success"].item()
        assert torch.isfinite(out["pose"]).all() and cell.counts["unstable"] == 1
        td = env.reset()  # the reset trajectories make the cell trustworthy again
        td["action"] = torch.zeros(4)
        assert not env.step(td)["next", "unstable"].item()
        env.close()


def test_gym_id_takes_the_bridge_keywords():
    with served(part="part1", pixels=False) as (_, server):
        local = gymnasium.make(ENV_ID, pixels=False)
        remote = gymnasium.make(ENV_ID, pixels=False, backend="bridge", address=server.address)
        (oa, _), (ob, _) = local.reset(seed=3), remote.reset(seed=3)
        for _ in range(5):
            oa, ra, *_ = local.step(np.array([0.3, -0.2, -1.0, 0.5], np.float32))
            ob, rb, *_ = remote.step(np.array([0.3, -0.2, -1.0, 0.5], np.float32))
            assert ra == rb and all(np.array_equal(oa[k], ob[k]) for k in oa)
        remote.close()
    with pytest.raises(ValueError, match="backend must be one of"):
        make_env(backend="ros")
    with pytest.raises(ValueError, match="address and token are options of backend='bridge'"):
        make_env(address="http://127.0.0.1:1")


def physics_state(cell):
    p = cell.physics
    return [p.data.qpos.copy(), p.data.qvel.copy(), p.controller.pose.copy(), p.controller.desired.copy()]


def test_refused_commands_move_nothing_and_say_why():
    with served(part="part1", pixels=False) as (cell, server):
        client = BridgeClient(server.address)
        with pytest.raises(BridgeRejected, match="execute_action.*needs a trajectory to the target first"):
            client.execute_action(encode_array(np.array([0, 0, 3.0, 0, 0, 0])))
        with pytest.raises(BridgeRejected, match="only at the grasp pose"):
            client.command_gripper("close")  # at the approach pose, 10 mm above the tray
        client.close()  # frees the cell for the env (which waits for the server to notice)
        env = make_env(backend="bridge", address=server.address, pixels=False)
        env.reset()
        tool = env.task._robot
        here = np.concatenate([tool.position, tool.rpy])
        refused = {"R_limit": here + [20.0, 0, 0, 0, 0, 0], "psi_limit": here + [0, 0, 0, 0, 0, 60.0],
                   "one action moves at most": here + [0, 0, -3.0, 0, 0, 0], "z = ": np.array([0, 0, 70.0, 0, 0, 0])}
        client = env.task.client
        for why, desired in refused.items():
            before = physics_state(cell)
            with pytest.raises(BridgeRejected, match=f"execute_action rejected, nothing moved: desired pose .*{why}"):
                client.execute_action(encode_array(desired))
            assert all(np.array_equal(x, y) for x, y in zip(before, physics_state(cell)))
        before = physics_state(cell)
        with pytest.raises(BridgeFault, match="must be finite") as info:
            client.execute_action(encode_array(here + [np.nan, 0, 0, 0, 0, 0]))
        assert info.value.code == FAULT_BAD_REQUEST and info.value.call == "execute_action"
        with pytest.raises(BridgeRejected, match="changing from the target frame to the grasp frame"):
            client.execute_trajectory("grasp", encode_array(np.zeros((1, 6))))
        with pytest.raises(BridgeRejected, match="outside R_limit"):
            client.execute_trajectory("target", encode_array(np.array([[30.0, 0, 5.0, 0, 0, 0]])))
        with pytest.raises(BridgeRejected, match="only at the grasp pose"):
            client.command_gripper("open")
        assert all(np.array_equal(x, y) for x, y in zip(before, physics_state(cell)))
        assert cell.counts["rejected"] == 9
        env.close()


def test_token_single_controller_and_loopback_default():
    token = "a-shared-secret-of-some-length"
    with pytest.raises(ValueError, match="give a token too"):
        BridgeServer(None, host="0.0.0.0", port=0)
    with served(token=token, part="part1", pixels=False) as (cell, server):
        assert server.server_address[0] == "127.0.0.1"
        with pytest.raises(BridgeRefused, match="get_observation: .*HTTP 403.*token") as info:
            BridgeClient(server.address, token="wrong-token").get_observation([])
        assert info.value.status == 403
        first, second = BridgeClient(server.address, token=token), BridgeClient(server.address, token=token)
        assert first.get_observation([])["state"]["gripper"] == "open"
        with pytest.raises(BridgeBusy, match="command_gripper: the cell is controlled by another client"):
            second.command_gripper("close")
        first.close()  # closing the connection frees the cell
        for _ in range(50):
            try:
                assert second.get_observation([])["state"]["holding"] is False
                break
            except BridgeBusy:  # the server notices the closed connection a moment later
                time.sleep(0.05)
        else:
            pytest.fail("the cell stayed locked after its controller closed")
        second.close()


def test_unreachable_cell_names_the_call_and_the_tries():
    client = BridgeClient(f"http://127.0.0.1:{free_port()}", retries=2, retry_delay_s=0.01)
    with pytest.raises(BridgeConnectionError, match=r"get_observation: the cell at .* is unreachable .* after 3 tries"):
        client.get_observation([])
    with pytest.raises(ValueError, match="address must look like http://HOST:PORT"):
        BridgeClient("https://user:pw@cell:1/")


def test_hostile_input_bounded_run():
    """A few hundred requests of every kind (the full >= 10,000: scripts/hostile_input.py)."""
    from peginsert.pipelines.bridge_hostile import KINDS, TOKEN, HostileRun

    with served(token=TOKEN, part="part1", pixels=False) as (cell, server):
        report = HostileRun(cell, server, seed=1).run(per_kind=25, warmup=10, time_limit_s=300)
    assert set(report["requests_per_kind"]) == set(KINDS)
    assert all(n >= 25 for n in report["requests_per_kind"].values()), report["requests_per_kind"]
    assert report["unexpected_answers_per_kind"] == {}, report["examples"]
    assert report["moved_on_refused_request"] == 0 and report["out_of_bounds_motions"] == 0
    assert report["server_alive_after"] and report["valid_actions_between"] > 5
    assert report["rss_growth_mib"] < 64, report["rss_growth_mib"]


# --- end to end through the scripts ------------------------------------------------------------------
@contextlib.contextmanager
def serve_cell(port: int, *options: str, log: Path):
    with open(log, "a") as out:
        proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "serve_cell.py"), "--port", str(port),
                                 *options], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, "MUJOCO_GL": "egl"}, start_new_session=True)
        try:
            deadline = time.time() + 120
            while f"127.0.0.1:{port}" not in log.read_text():
                assert proc.poll() is None and time.time() < deadline, log.read_text()[-2000:]
                time.sleep(0.2)
            yield proc
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def test_evaluate_script_through_the_bridge_equals_in_process(tmp_path):
    port = free_port()
    common = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "policy=pose_servo", "eval.trials=3",
              "eval.test_cases=[1,3,7]", "eval.record_video=false", "eval.progress=false", "uncertainty=realistic"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    cell = ["part=part1", "pixels=false", "grasp_noise_mm=0.5", "grasp_noise_deg=3.0", "target_error_mm=2.0",
            "target_error_deg=3.0", "pose_noise_mm=0.03", "pose_noise_deg=0.02", "wrench_noise_n=0.1",
            "wrench_noise_nmm=5.0", "camera_fovy_deg=30.0", "camera_tilt_deg=45.0"]
    def run(*args):
        done = subprocess.run([*common, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, (done.stdout + done.stderr)[-3000:]

    run(f"hydra.run.dir={tmp_path / 'local'}")
    with serve_cell(port, *cell, log=tmp_path / "serve.log"):
        run("+env.backend=bridge", f"+env.address=http://127.0.0.1:{port}", f"hydra.run.dir={tmp_path / 'bridge'}")
    local, bridge = (tmp_path / "local" / "eval.csv").read_bytes(), (tmp_path / "bridge" / "eval.csv").read_bytes()
    assert local.count(b"\n") == 4 and local == bridge


TINY = ["pipeline=sac_state", "collector=sync", "progress=false", "eval.trials=0", "report.baselines_dir=null",
        "logger.backends=[csv]", "model.hidden=[32,32]", "buffer.batch_size=32", "train.learning_starts=100",
        "collector.init_random_frames=100", "train.updates_per_batch=1", "train.log_every_env_steps=50",
        "train.checkpoint_every_env_steps=100", "+env.backend=bridge", "env.curriculum=false"]


def test_killed_server_stops_training_with_a_checkpoint_and_resume_works(tmp_path):
    port, run_dir = free_port(), tmp_path / "run"
    ckpt = run_dir / "checkpoints" / "last.pt"
    train = [sys.executable, str(ROOT / "scripts" / "train.py"), *TINY, f"+env.address=http://127.0.0.1:{port}",
             f"hydra.run.dir={run_dir}"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    with serve_cell(port, "part=part1", "pixels=false", log=tmp_path / "serve1.log") as server:
        with open(tmp_path / "train1.log", "w") as out:
            proc = subprocess.Popen([*train, "train.total_env_steps=100000"], cwd=ROOT, stdout=out,
                                    stderr=subprocess.STDOUT, env=env)
        try:
            deadline = time.time() + 300
            while not (ckpt.exists() and torch.load(ckpt, weights_only=True)["counters"]["env_steps"] >= 200):
                assert proc.poll() is None and time.time() < deadline, (tmp_path / "train1.log").read_text()[-3000:]
                time.sleep(0.2)
            os.killpg(server.pid, signal.SIGKILL)  # mid-episode: the env steps 10 at a time, episodes last 100
            proc.wait(60)
        finally:
            if proc.poll() is None:
                proc.kill()
    out = (tmp_path / "train1.log").read_text()
    assert proc.returncode != 0, out[-3000:]
    assert "BridgeConnectionError" in out and f"127.0.0.1:{port}" in out, out[-3000:]
    assert f"state saved to {ckpt}" in out and "resume=auto" in out, out[-3000:]
    saved = torch.load(ckpt, weights_only=True)["counters"]["env_steps"]
    assert saved >= 200

    with serve_cell(port, "part=part1", "pixels=false", log=tmp_path / "serve2.log"):
        done = subprocess.run([*train, "resume=auto", f"train.total_env_steps={saved + 50}"], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, (done.stdout + done.stderr)[-3000:]
    assert f"resumed from {ckpt} at env step {saved}" in done.stdout + done.stderr
    assert torch.load(ckpt, weights_only=True)["counters"]["env_steps"] >= saved + 50
