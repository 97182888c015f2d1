"""torch's thread count is set for the block and restored after it."""

from __future__ import annotations

import pytest
import torch

from controllers.threads import torch_threads
from controllers.train_config import TrainConfig
from layered_atm.validation import ConfigError


def test_thread_count_is_restored_even_after_an_error():
    before = torch.get_num_threads()
    with torch_threads(None):
        assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError), torch_threads(before + 1):
        assert torch.get_num_threads() == before + 1
        raise RuntimeError("inside")
    assert torch.get_num_threads() == before


def test_update_threads_is_validated():
    with pytest.raises(ConfigError, match="update_threads"):
        TrainConfig(update_threads=0).validate()
    TrainConfig(update_threads=2).validate()
