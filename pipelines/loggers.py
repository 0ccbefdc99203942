"""TorchRL loggers of a run (CSV and TensorBoard by default), behind one `log_scalars` call."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from torchrl.record.loggers import CSVLogger, TensorboardLogger

LOGGER_CLASSES = {"csv": CSVLogger, "tensorboard": TensorboardLogger}


class RunLoggers:
    """Fan-out to several TorchRL loggers writing under `run_dir/logs`."""

    def __init__(self, run_dir: str | Path, exp_name: str = "run", backends: Sequence[str] = ("csv", "tensorboard")):
        unknown = sorted(set(backends) - set(LOGGER_CLASSES))
        if unknown:
            raise ValueError(f"unknown logger backend(s) {unknown}; allowed: {sorted(LOGGER_CLASSES)}")
        log_dir = str(Path(run_dir) / "logs")
        self.loggers = [LOGGER_CLASSES[b](exp_name=exp_name, log_dir=log_dir) for b in backends]

    def log_scalars(self, values: Mapping[str, float], step: int) -> None:
        for logger in self.loggers:
            for name, value in values.items():
                logger.log_scalar(name, float(value), step=step)
