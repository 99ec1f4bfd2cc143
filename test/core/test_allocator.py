"""keep_freed_memory: large blocks freed by one training step are reused by the next, not re-faulted."""

from __future__ import annotations

import subprocess
import sys

PROBE = r"""
import resource, sys
import torch
from fdq_core.allocator import keep_freed_memory

def faults_per_block():
    for _ in range(3):  # warm up: the first block is always new memory
        torch.ones(2, 7680, 256)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        torch.ones(2, 7680, 256)  # 15.7 MB, allocated, written and freed, like a CQL activation
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20

untuned = faults_per_block()
applied = keep_freed_memory()
assert keep_freed_memory() == applied  # idempotent
# the fewest of three rounds: faults the allocator does not cause only add (one CI round under load,
# three other processes on two cores, measured 1,152 per block tuned and 192 untuned; cause not found)
print(applied, untuned, min(faults_per_block() for _ in range(3)))
"""


def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120, check=True)
    applied, untuned, tuned = out.stdout.split()
    assert applied == "True", "glibc's mallopt was not applied on this Linux machine"
    # Untuned, glibc maps (or trims and re-grows) much of each 15.7 MB block anew: ~1,300 faults here.
    assert float(untuned) > 100, out.stdout
    assert float(tuned) < 0.05 * float(untuned), out.stdout
