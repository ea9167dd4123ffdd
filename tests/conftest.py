import os

import pytest
import torch


def pytest_collection_modifyitems(config, items):
    """Tests marked ``full`` run only with ``BGR_FULL_SUITE=1`` (they would put CI past its time limit; what they
    exercise is covered there by lighter tests, named at each)."""
    if os.environ.get("BGR_FULL_SUITE") == "1":
        return
    skip = pytest.mark.skip(reason="a `full` test: BGR_FULL_SUITE=1 runs it")
    for item in items:
        if "full" in item.keywords:
            item.add_marker(skip)


def gaussian_bins(centre_progress, std_bins: float = 1.5, num_bins: int = 50) -> torch.Tensor:
    """A discretised Gaussian value distribution per row, centred at the given progress values."""
    centre = torch.as_tensor(centre_progress, dtype=torch.float32).reshape(-1, 1) * num_bins
    idx = torch.arange(num_bins, dtype=torch.float32) + 0.5
    return torch.softmax(-0.5 * ((idx - centre) / std_bins) ** 2, -1)
