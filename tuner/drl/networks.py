"""The Q-network of Fig. 2a: an LSTM over the last W observations, then four dense layers.

The same module is the predicting actor (the source network, trained with Adam) and, as a
copy synced every tau steps, the learner (the target network). Input ``(batch, W, F)``,
oldest observation first; output one Q-value per discrete action.

Example:
    >>> import torch
    >>> net = QNetwork(n_features=11, n_actions=7, hidden=16, dense_units=(8, 8, 8))
    >>> net(torch.zeros(5, 4, 11)).shape
    torch.Size([5, 7])
    >>> sum(isinstance(m, torch.nn.Linear) for m in net.modules())
    4
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class QNetwork(nn.Module):
    """LSTM encoder of the observation window and a four-layer dense Q-head.

    Example:
        >>> import torch
        >>> QNetwork(3, 2)(torch.zeros(1, 6, 3)).shape
        torch.Size([1, 2])
    """

    def __init__(self, n_features: int, n_actions: int, *, hidden: int = 64,
                 dense_units: Sequence[int] = (64, 64, 64), dueling: bool = False) -> None:
        super().__init__()
        if len(dense_units) != 3:
            raise ValueError(f"dense_units = {tuple(dense_units)!r}: expected three hidden widths")
        self.lstm = nn.LSTM(n_features, hidden, batch_first=True)
        layers: list[nn.Module] = []
        width = hidden
        for u in dense_units:
            layers += [nn.Linear(width, u), nn.ReLU()]
            width = u
        self.dueling = dueling
        if dueling:  # Q = V + A - mean(A) over the third dense layer (Wang et al. 2016)
            self.head = nn.Sequential(*layers)
            self.value = nn.Linear(width, 1)
            self.advantage = nn.Linear(width, n_actions)
        else:
            layers.append(nn.Linear(width, n_actions))
            self.head = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Q-values ``(batch, n_actions)`` of windows ``(batch, W, n_features)``."""
        out, _ = self.lstm(x)
        h = self.head(out[:, -1])
        if not self.dueling:
            return h
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


def masked_argmax(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Index of the largest Q-value among allowed actions, per row (ties: the lowest index).

    Example:
        >>> import torch
        >>> masked_argmax(torch.tensor([[3.0, 1.0, 2.0]]), torch.tensor([[False, True, True]]))
        tensor([2])
    """
    return torch.where(mask, q, torch.full_like(q, -torch.inf)).argmax(dim=1)


def masked_max(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Largest Q-value among allowed actions, per row.

    Example:
        >>> import torch
        >>> masked_max(torch.tensor([[3.0, 1.0, 2.0]]), torch.tensor([[False, True, True]]))
        tensor([2.])
    """
    return torch.where(mask, q, torch.full_like(q, -torch.inf)).max(dim=1).values
