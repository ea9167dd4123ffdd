import torch


def gaussian_bins(centre_progress, std_bins: float = 1.5, num_bins: int = 50) -> torch.Tensor:
    """A discretised Gaussian value distribution per row, centred at the given progress values."""
    centre = torch.as_tensor(centre_progress, dtype=torch.float32).reshape(-1, 1) * num_bins
    idx = torch.arange(num_bins, dtype=torch.float32) + 0.5
    return torch.softmax(-0.5 * ((idx - centre) / std_bins) ** 2, -1)
