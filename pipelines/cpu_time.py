"""CPU time of a training run, apart from whatever else shares the machine.

A run's wall-clock time grows with the load beside it (two trainings on 2 cores each take ~1.5x their idle
time), so the issue's "under about 60 min on 2 cores" can only be read from wall time on an idle machine.
The CPU seconds the run itself spent (learner plus the collector's actor processes) depend far less on that
load: on an idle machine the run takes about cpu_time_s / k wall seconds, k between 1 and the number of cores
it keeps busy (waits on disk aside), so cpu_time_s bounds its idle wall time whatever ran beside it.
"""

from __future__ import annotations

import contextlib

import psutil


def process_tree_cpu_s() -> float:
    """User + system CPU seconds of this process, its reaped children and its live descendants."""
    me = psutil.Process()
    own = me.cpu_times()
    total = own.user + own.system + own.children_user + own.children_system
    for child in me.children(recursive=True):
        # a child may exit between the listing and the read; its time then moves into children_* of its
        # parent (counted at the next reading), so skipping it here loses nothing for good
        with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            times = child.cpu_times()
            total += times.user + times.system
    return total
