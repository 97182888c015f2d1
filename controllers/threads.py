"""torch's intra-op thread count for a block of code (the trainer's batched updates)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """torch's intra-op thread count set to ``n`` inside the block and restored after it
    (None: unchanged). The trainer's PPO epochs and behaviour-cloning fits take it from
    ``TrainConfig.update_threads``: they run while the simulator waits, so a second
    thread has a core of its own; the rollouts keep ``torch_threads``."""
    if n is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
