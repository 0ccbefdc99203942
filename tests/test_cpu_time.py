"""A run's own CPU seconds: the learner's and its actor processes', alive or already reaped."""

import subprocess
import sys
import time

from peginsert.pipelines.cpu_time import process_tree_cpu_s

BURN = 0.5  # CPU seconds the child spends before it reports
CHILD = (f"import sys, time\nt = time.process_time()\nwhile time.process_time() - t < {BURN}: pass\n"
         "print('burnt', flush=True)\nsys.stdin.read()")  # then waits, alive, until its stdin closes


def test_counts_a_live_child_and_keeps_it_once_reaped():
    before = process_tree_cpu_s()
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "burnt"
        alive = process_tree_cpu_s()
        assert alive - before >= 0.9 * BURN, (before, alive)
    finally:
        child.stdin.close()
        child.wait(timeout=30)
    reaped = process_tree_cpu_s()  # the child's time moved into this process's children_* times
    assert reaped >= alive - 0.05, (alive, reaped)


def test_counts_this_process_time_as_the_os_does():
    tree0, own0 = process_tree_cpu_s(), time.process_time()
    while time.process_time() - own0 < BURN:
        pass
    tree1, own1 = process_tree_cpu_s(), time.process_time()
    assert abs((tree1 - tree0) - (own1 - own0)) < 0.1 * BURN, (tree1 - tree0, own1 - own0)
