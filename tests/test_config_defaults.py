"""One source for every hyperparameter: the Python defaults of the factories equal the thesis presets
(configs/), so a user who calls a factory directly gets the same agent as `scripts/train.py`."""

import inspect
from pathlib import Path

import pytest
import yaml
from hydra.utils import get_method

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
# The thesis-size presets (the _cpu presets shrink them on purpose). Keys read from other groups at run
# time (interpolations) or given by the pipeline are skipped.
PRESETS = ["loss/sac.yaml", "loss/elbo.yaml", "model/sac.yaml", "model/mvdeepmdp.yaml", "fusion/gpoe.yaml"]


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
        if key.startswith("_") or isinstance(value, (dict, str)) and "${" in str(value) or isinstance(value, dict):
            continue
        assert key in params, f"{path}: {key!r} is not an argument of {cfg['_target_']}"
        default = params[key].default
        assert default is not inspect.Parameter.empty, f"{path}: {key!r} has no Python default"
        assert _normalise(default) == _normalise(value), f"{path}: {key} = {value!r} but the Python default is {default!r}"
        compared += 1
    assert compared >= 3
