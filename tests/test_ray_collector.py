"""`collector=ray`: Ape-X collection with TorchRL's RayCollector on a local Ray cluster (2 CPUs).

In-process tests share one local Ray cluster of two nodes, a head without CPUs and a node with 2 (the pipeline
joins it instead of starting its own; the training run joins it by `collector.address`):
the learner's weights reach the remote actors (the actor whose rollout the learner consumed gets them
before its next rollout, the others keep collecting), a short `sac_state` training run, and an actor that
dies mid-run ends the run at once with every actor released. One subprocess test runs `scripts/train.py`
with `collector=ray` (it starts its own Ray instance) and sends SIGTERM: exit 143 with a checkpoint, and
no process of the run's session left (Ray's GCS, raylet and actor workers included).
"""

import json
import os
import signal
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from test_loop_lifetime import EXIT_WITHIN_S, START_TIMEOUT_S, TRAIN, counters, running
from torchrl.collectors.distributed import RayCollector

from peginsert.pipelines.collection import make_collector, pushes_weights_itself
from peginsert.pipelines.ray_collection import ray_init_config
from peginsert.pipelines.sac import build, train

ray = pytest.importorskip("ray", reason="collector=ray needs the `ray` package: pip install -e '.[ray]'")

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = str(ROOT / "configs")
NUM_CPUS = 2
# A run that starts its own Ray instance: GCS, raylet and one process per actor, each importing torch, before the
# first rollout; on a loaded 2-core machine (make test runs two test files side by side) that takes minutes.
RAY_START_TIMEOUT_S = 3 * START_TIMEOUT_S
TINY = ["pipeline=sac_state", "collector=ray", "collector.num_actors=2", "progress=false", "eval.trials=0",
        "report.baselines_dir=null", "logger.backends=[csv]", "model.hidden=[32,32]", "buffer.batch_size=32",
        "train.learning_starts=100", "collector.init_random_frames=100", "train.updates_per_batch=1",
        "train.log_every_env_steps=50", "train.checkpoint_every_env_steps=100"]


@pytest.fixture(scope="module")
def ray_cluster():
    """Two Ray nodes on this machine, as `ray start --head --num-cpus=0` and `ray start --address=HEAD
    --num-cpus=2` on two machines would make them: the head (where the learner runs) has no CPU for actors,
    so every actor is placed on the other node's raylet, as on a cluster."""
    from ray.cluster_utils import Cluster

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("MUJOCO_GL", "egl")
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    cluster.add_node(num_cpus=NUM_CPUS)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address)
    assert sorted(node["Resources"].get("CPU", 0.0) for node in ray.nodes() if node["Alive"]) == [0.0, NUM_CPUS]
    yield cluster
    ray.shutdown()
    cluster.shutdown()


def tiny_cfg(*overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        return compose(config_name="train", overrides=[*TINY, *overrides])


def wait_cpus_free(timeout=15.0) -> float:
    """The cluster's free CPUs once every actor's reservation is back (or at `timeout`)."""
    deadline = time.time() + timeout
    while (free := ray.available_resources().get("CPU", 0.0)) < NUM_CPUS and time.time() < deadline:
        time.sleep(0.2)
    return free


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_ray_options_are_checked():
    assert ray_init_config() == {"address": "local", "include_dashboard": False, "log_to_driver": True}
    assert ray_init_config("auto")["address"] == "auto"
    with pytest.raises(ValueError, match=r"collector.num_cpus=2 .* collector.address='auto'"):
        ray_init_config("auto", 2)
    with pytest.raises(ValueError, match="'ray://head:10001' is a Ray Client address"):
        ray_init_config("ray://head:10001")
    with pytest.raises(ValueError, match="'address'.* options of collector mode 'ray', not of 'async'"):
        make_collector(lambda: None, None, mode="async", address="auto")
    with pytest.raises(ValueError, match=r"collector mode 'rays' is unknown; allowed: \['sync', 'async', 'ray'\]"):
        make_collector(lambda: None, None, mode="rays")


def test_more_actors_than_the_cluster_can_place_is_an_error(ray_cluster, tmp_path):
    t0 = time.time()
    with pytest.raises(ValueError, match=r"collector.num_actors=3 actors need 3 CPUs \(collector.actor_resources.num_cpus "
                                         r"each\), but the Ray cluster has 2 free"):
        build(tiny_cfg("collector.num_actors=3"), tmp_path)
    assert time.time() - t0 < 60 and wait_cpus_free() == NUM_CPUS


def test_weight_sync_timeout_lengthens_torchrl_rendezvous_and_restores_it():
    from datetime import timedelta

    from torchrl.weight_update import _ray as torchrl_ray

    from peginsert.pipelines.ray_collection import weight_sync_timeout

    default = torchrl_ray._DIST_TIMEOUT
    with weight_sync_timeout(600):
        assert torchrl_ray._DIST_TIMEOUT == timedelta(seconds=600)
    assert torchrl_ray._DIST_TIMEOUT == default
    with weight_sync_timeout(1):  # never shorter than TorchRL's own
        assert torchrl_ray._DIST_TIMEOUT == default
    with pytest.raises(RuntimeError), weight_sync_timeout(600):
        raise RuntimeError("connect failed")
    assert torchrl_ray._DIST_TIMEOUT == default
    with pytest.raises(ValueError, match="collector.weight_sync_timeout_s must be > 0, got 0"):
        make_collector(lambda: None, None, mode="ray", weight_sync_timeout_s=0)


def test_learner_weights_reach_the_remote_actors(ray_cluster, tmp_path):
    modules, loop, _ = build(tiny_cfg("train.total_env_steps=1000"), tmp_path)
    with loop:
        collector = loop.collector
        assert isinstance(collector, RayCollector) and collector.num_collectors == 2
        assert pushes_weights_itself(collector)
        assert ray.available_resources().get("CPU", 0.0) == 0  # one CPU per actor

        def learner():
            return {k: v.clone() for k, v in modules.policy.state_dict().items()}

        def remote():
            return collector.map_fn("policy.state_dict")

        initial = learner()
        assert all(same(state, initial) for state in remote()), "the initial weights were not sent"
        with torch.no_grad():  # as a learner step would, in place
            for p in modules.policy.parameters():
                p.add_(0.5)
        new = learner()
        it = iter(collector)
        first = next(it)  # from one actor; its weights go out when the learner asks for the next batch
        assert first.batch_size == torch.Size([10])
        assert all(same(state, initial) for state in remote())
        next(it)
        states = remote()
        assert sorted(same(s, new) for s in states) == [False, True], \
            "exactly the actor that delivered the consumed rollout has the new weights"
        assert any(same(s, initial) for s in states)
        for _ in range(6):
            next(it)
        assert all(same(state, new) for state in remote())
    assert collector.remote_collectors == [] and wait_cpus_free() == NUM_CPUS


def test_sac_state_trains_with_ray_actors(ray_cluster, tmp_path):
    # joined through collector.address, as the learner joins a cluster of several machines
    cfg = tiny_cfg("train.total_env_steps=300", f"collector.address='{ray_cluster.address}'")
    ray.shutdown()  # this process leaves the cluster (its nodes keep running); the run joins it by address
    try:
        summary = train(cfg, tmp_path)
        assert not ray.is_initialized(), "the run did not leave the cluster it joined"
    finally:
        ray.init(address=ray_cluster.address)
    assert summary["env_steps"] >= 300 and summary["updates"] == (summary["env_steps"] - 100) / 10 + 1
    assert summary["episodes"] >= 1
    history = json.loads((tmp_path / "history.json").read_text())
    assert [row["env_steps"] for row in history] == list(range(50, 301, 50))
    assert all(row["speed/env_steps_per_s"] > 0 for row in history) and history[-1]["updates"] > 0
    assert counters(tmp_path / "checkpoints" / "last.pt")["env_steps"] == summary["env_steps"]
    assert wait_cpus_free() == NUM_CPUS, "the remote actors outlived the run"


def test_an_actor_that_dies_ends_the_run(ray_cluster, tmp_path):
    _, loop, _ = build(tiny_cfg("train.total_env_steps=100000"), tmp_path)
    killed = []

    def kill_one_actor(row):
        if not killed:
            killed.append(time.time())
            ray.kill(loop.collector.remote_collectors[0], no_restart=True)

    loop.on_log = kill_one_actor
    with pytest.raises(ray.exceptions.RayActorError):
        loop.run()
    assert killed and time.time() - killed[0] < 20
    assert loop.counters["env_steps"] < 1000 and wait_cpus_free() == NUM_CPUS


def session_members(sid: int) -> list[int]:
    """Live processes of session `sid` (Ray's actor workers get process groups of their own)."""
    members = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":  # state, ppid, pgrp, session, ...
                members.append(int(entry.name))
    return members


def test_sigterm_with_ray_actors_saves_exits_143_and_leaves_no_process(tmp_path):
    run_dir = tmp_path / "run"
    ckpt = run_dir / "checkpoints" / "last.pt"
    with running([TRAIN, *TINY, "train.total_env_steps=100000", f"hydra.run.dir={run_dir}"],
                 tmp_path / "out.log") as run:
        deadline = time.time() + RAY_START_TIMEOUT_S
        while not (ckpt.exists() and counters(ckpt)["env_steps"] >= 200):
            assert run.proc.poll() is None, run.output()[-3000:]
            assert time.time() < deadline, f"no checkpoint past env step 200 in {RAY_START_TIMEOUT_S} s"
            time.sleep(0.2)
        names = {Path(f"/proc/{pid}/comm").read_text().strip() for pid in session_members(run.pgid)
                 if Path(f"/proc/{pid}/comm").exists()}
        assert {"raylet", "gcs_server"} <= names, names  # the run started its own Ray instance
        event = time.time()
        run.proc.send_signal(signal.SIGTERM)
        exit_time = run.wait_exit(EXIT_WITHIN_S + 5)
        out = run.output()
        assert run.proc.returncode == 143, out[-3000:]
        assert f"checkpoint saved to {ckpt}" in out, out[-3000:]
        assert exit_time - event < EXIT_WITHIN_S, f"exit took {exit_time - event:.1f} s after SIGTERM"
        deadline = time.time() + 10
        while (left := session_members(run.pgid)) and time.time() < deadline:
            time.sleep(0.2)
        assert not left, f"processes of the run left behind: {left}"
    assert counters(ckpt)["env_steps"] >= 200
