"""The trajectory embedding and the action head, shared by every kind of decision model.

A trajectory (R_1, s_1, a_1, R_2, s_2, a_2, ...) becomes one token per element: return-to-go, state and
action each go through their own Linear, a learned timestep embedding is added to all three (it is the
only position information: DT's attention has none of its own), then LayerNorm and dropout. The action
a_t is predicted from the output at the s_t token, through a final LayerNorm, Linear and tanh.
"""
from __future__ import annotations

import torch
from torch import nn

from drwkv.models.dropout import Dropout


class TrajectoryEmbedding(nn.Module):
    def __init__(self, state_dim: int, act_dim: int, embed_dim: int, max_ep_len: int, dropout: float):
        super().__init__()
        self.max_ep_len = max_ep_len
        self.return_proj = nn.Linear(1, embed_dim)
        self.state_proj = nn.Linear(state_dim, embed_dim)
        self.action_proj = nn.Linear(act_dim, embed_dim)
        self.timestep = nn.Embedding(max_ep_len, embed_dim)
        self.norm = nn.LayerNorm(embed_dim)
        self.drop = Dropout(dropout)

    def time(self, timesteps: torch.Tensor) -> torch.Tensor:
        # Episodes may outlast the table (a robot runs as long as it runs): later steps share the last
        # row. Negative timesteps are a caller's bug and are rejected by DecisionModel before this.
        return self.timestep(timesteps.clamp(max=self.max_ep_len - 1))

    def forward(self, states, actions, returns_to_go, timesteps) -> torch.Tensor:
        """(B,K,S), (B,K,A), (B,K,1), (B,K) -> interleaved tokens (B, 3K, C)."""
        B, K = timesteps.shape
        t = self.time(timesteps)
        # One broadcast add of the timestep embedding to the three stacked projections: the same sums as
        # adding it to each, in one pass.
        tokens = torch.stack(
            [self.return_proj(returns_to_go), self.state_proj(states), self.action_proj(actions)], dim=2
        ) + t.unsqueeze(2)
        return self.drop(self.norm(tokens.reshape(B, 3 * K, -1)))

    def return_and_state(self, returns_to_go, states, timesteps) -> torch.Tensor:
        """The tokens R_t, s_t of one step: (B,1), (B,S), (B,) -> (B, 2, C)."""
        t = self.time(timesteps)
        tokens = torch.stack([self.return_proj(returns_to_go) + t, self.state_proj(states) + t], dim=1)
        return self.drop(self.norm(tokens))

    def action(self, actions, timesteps) -> torch.Tensor:
        """The token a_t: (B,A), (B,) -> (B, 1, C)."""
        return self.drop(self.norm(self.action_proj(actions) + self.time(timesteps))).unsqueeze(1)


class ActionHead(nn.Module):
    """Final LayerNorm, Linear, tanh, scaled to the action range."""

    def __init__(self, embed_dim: int, act_dim: int, max_action: float):
        super().__init__()
        self.norm = nn.LayerNorm(embed_dim)
        self.proj = nn.Linear(embed_dim, act_dim)
        self.max_action = max_action

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.proj(self.norm(x))) * self.max_action
