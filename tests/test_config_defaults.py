"""One source for every hyperparameter: the Python defaults of the factories equal the thesis presets
(configs/), so a user who calls a factory directly gets the same agent as `scripts/train.py`."""

import inspect
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.utils import get_method

from peginsert.components.sac import make_sac_updater

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
# The thesis-size presets (the _cpu presets shrink them on purpose). Keys read from other groups at run
# time (interpolations) or given by the pipeline are skipped.
PRESETS = ["loss/sac.yaml", "loss/elbo.yaml", "model/sac.yaml", "model/mvdeepmdp.yaml", "fusion/gpoe.yaml"]
# The representation learners' loss presets: their own keys here, the SAC keys inherited from loss/sac.yaml
# (hydra defaults list) and forwarded by the factory's **sac_kwargs to make_sac_updater.
PLUGINS = ["drq", "svea", "pad", "deepmdp", "dbc"]
PRESETS += [f"loss/{name}.yaml" for name in PLUGINS]


def _normalise(value):
    return [_normalise(v) for v in value] if isinstance(value, (list, tuple)) else value


def _preset(path):
    cfg = yaml.safe_load((CONFIGS / path).read_text())
    return cfg.get("module", cfg)


@pytest.mark.parametrize("path", PRESETS)
def test_python_defaults_equal_the_preset(path):
    cfg = _preset(path)
    target = get_method(cfg["_target_"])
    params = inspect.signature(target).parameters
    compared = 0
    for key, value in cfg.items():
        if key == "defaults":
            continue
        if key.startswith("_") or isinstance(value, (dict, str)) and "${" in str(value) or isinstance(value, dict):
            continue
        assert key in params, f"{path}: {key!r} is not an argument of {cfg['_target_']}"
        default = params[key].default
        assert default is not inspect.Parameter.empty, f"{path}: {key!r} has no Python default"
        assert _normalise(default) == _normalise(value), f"{path}: {key} = {value!r} but the Python default is {default!r}"
        compared += 1
    assert compared >= 3


def _accepts(target, key) -> bool:
    params = inspect.signature(target).parameters
    forwards = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    return key in params or forwards and key in inspect.signature(make_sac_updater).parameters


@pytest.mark.parametrize("name", PLUGINS)
def test_plugin_loss_presets_compose_to_arguments_of_the_factory(name):
    """Every key of the composed loss group (own + inherited SAC keys) is an argument of the factory or of
    make_sac_updater, and the inherited SAC values equal loss/sac.yaml."""
    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        cfg = compose(config_name="train", overrides=[f"loss={name}"]).loss
    target = get_method(cfg["_target_"])
    bad = [k for k in cfg if not k.startswith("_") and not _accepts(target, k)]
    assert not bad, f"loss/{name}.yaml: {bad} are not arguments of {cfg['_target_']} or make_sac_updater"
    sac = {k: v for k, v in _preset("loss/sac.yaml").items() if not k.startswith("_")}
    assert {k: _normalise(list(cfg[k]) if k == "alpha_betas" else cfg[k]) for k in sac} == \
        {k: _normalise(v) for k, v in sac.items()}


@pytest.mark.parametrize("name", ["sync", "apex", "ray"])
def test_collector_presets_are_arguments_of_make_collector(name):
    """configs/collector/*.yaml feed `make_collector(**cfg.collector)`; the shared keys' Python defaults equal
    the Ape-X preset, and make_ray_collector's equal collector/ray.yaml."""
    from peginsert.pipelines.collection import make_collector
    from peginsert.pipelines.ray_collection import make_ray_collector

    cfg = yaml.safe_load((CONFIGS / "collector" / f"{name}.yaml").read_text())
    params = inspect.signature(make_collector).parameters
    assert set(cfg) <= set(params), f"collector/{name}.yaml: {sorted(set(cfg) - set(params))} are not arguments"
    defaults = inspect.signature(make_ray_collector if name == "ray" else make_collector).parameters
    for key in ("frames_per_batch", "init_random_frames") + (("num_actors",) if name == "ray" else ()):
        assert defaults[key].default == cfg[key], f"collector/{name}.yaml: {key} = {cfg[key]!r}"
