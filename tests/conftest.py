import os

os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_configure(config):
    # One intra-op thread per test process: the tiny networks gain nothing from more, and `make test` runs one
    # pytest-xdist worker per CPU, which torch's default pool (one thread per CPU each) would oversubscribe.
    import torch

    torch.set_num_threads(1)
