"""The paper's policy network (CrowdNav++'s ``selfAttn_merge_srnn``), with configurable widths.

    human tokens (H, F) --MLP--> human-human multi-head self-attention --Linear--> human features (H, d_h)
    robot token (9)     --Linear-------------------------------------------------> robot feature (d_r)
    robot-human attention: the robot feature queries the human features (observed ones only)
    [ReLU(Linear(robot)), ReLU(Linear(attended))] --GRU--> Linear --> actor MLP -> action mean
                                                                  \\-> critic MLP -> value

The cost critic is a second network of the same kind without the actor (``with_actor=False``).

Everything but the GRU runs on all T x B steps of a sequence at once; the GRU steps through time and
restarts from zeros where an episode starts (``starts``), so a reset inside a rollout gives the same
outputs as a fresh start.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .config import NetworkConfig


def _init(layer: nn.Linear, gain: float = math.sqrt(2.0)) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class SelfAttention(nn.Module):
    """Multi-head self-attention over the humans of each step (``nn.MultiheadAttention``'s arithmetic),
    masking keys of unobserved slots; written out so that no batch-first transposes are copied."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.in_proj = _init(nn.Linear(dim, 3 * dim), 1.0)
        self.out_proj = _init(nn.Linear(dim, dim), 1.0)

    def forward(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        N, H, E = q.shape
        w, b = self.in_proj.weight, self.in_proj.bias
        if q is k is v:
            q, k, v = torch.nn.functional.linear(q, w, b).chunk(3, dim=-1)
        else:
            wq, wk, wv = w.chunk(3)
            bq, bk, bv = b.chunk(3)
            q, k, v = (torch.nn.functional.linear(x, wx, bx) for x, wx, bx in ((q, wq, bq), (k, wk, bk), (v, wv, bv)))
        split = lambda x: x.view(N, H, self.heads, E // self.heads).transpose(1, 2)  # noqa: E731
        out = torch.nn.functional.scaled_dot_product_attention(
            split(q), split(k), split(v), attn_mask=mask[:, None, None, :]
        )
        return self.out_proj(out.transpose(1, 2).reshape(N, H, E))


class CrowdNavNet(nn.Module):
    """Attention + GRU network over human and robot tokens; an actor-critic, or a critic alone."""

    def __init__(
        self,
        human_features: int,
        robot_features: int,
        config: NetworkConfig = NetworkConfig(),
        with_actor: bool = True,
        action_dim: int = 2,
    ):
        super().__init__()
        c = self.config = config
        e1, e2 = c.human_embed
        self.human_mlp = nn.Sequential(
            _init(nn.Linear(human_features, e1)), nn.ReLU(), _init(nn.Linear(e1, e2)), nn.ReLU()
        )
        self.qkv = _init(nn.Linear(e2, 3 * e2)) if c.qkv_projection else None
        self.self_attention = SelfAttention(e2, c.attention_heads)
        self.human_out = nn.Sequential(_init(nn.Linear(e2, c.human_feature)), nn.ReLU())
        self.robot_in = nn.Sequential(_init(nn.Linear(robot_features, c.robot_feature)), nn.ReLU())
        self.query = _init(nn.Linear(c.robot_feature, c.hr_attention))
        self.key = _init(nn.Linear(c.human_feature, c.hr_attention))
        half = c.gru_input // 2
        self.robot_to_gru = nn.Sequential(_init(nn.Linear(c.robot_feature, half)), nn.ReLU())
        self.humans_to_gru = nn.Sequential(_init(nn.Linear(c.human_feature, half)), nn.ReLU())
        self.gru = nn.GRUCell(c.gru_input, c.gru_hidden)
        for name, param in self.gru.named_parameters():
            (nn.init.orthogonal_ if "weight" in name else nn.init.zeros_)(param)
        self.gru_out = nn.Sequential(_init(nn.Linear(c.gru_hidden, c.head)), nn.ReLU())

        def mlp() -> nn.Sequential:
            return nn.Sequential(
                _init(nn.Linear(c.head, c.head)), nn.Tanh(), _init(nn.Linear(c.head, c.head)), nn.Tanh()
            )

        self.critic = mlp()
        self.value = _init(nn.Linear(c.head, 1), 1.0)
        self.with_actor = with_actor
        if with_actor:
            self.actor = mlp()
            self.mean = _init(nn.Linear(c.head, action_dim), 0.01)
            self.log_std = nn.Parameter(torch.full((action_dim,), c.log_std_init), requires_grad=c.learn_std)

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.config.gru_hidden)

    def critic_head_parameters(self) -> list[nn.Parameter]:
        """The parameters only the value reads (its MLP and output layer): the trunk and the actor are not
        among them, so training these alone leaves every action as it was."""
        return [*self.critic.parameters(), *self.value.parameters()]

    def encode(self, humans: torch.Tensor, mask: torch.Tensor, robot: torch.Tensor) -> torch.Tensor:
        """GRU inputs (N, gru_input) of N steps: humans (N, H, F), mask (N, H) bool, robot (N, 9)."""
        x = self.human_mlp(humans)
        q = k = v = x
        if self.qkv is not None:
            q, k, v = self.qkv(x).chunk(3, dim=-1)
        x = self.self_attention(q, k, v, mask)
        human = self.human_out(x)
        robot_feature = self.robot_in(robot)
        logits = torch.einsum("nha,na->nh", self.key(human), self.query(robot_feature))
        logits = logits / math.sqrt(self.config.hr_attention)
        weights = torch.softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)
        attended = torch.einsum("nh,nhd->nd", weights, human)
        return torch.cat([self.robot_to_gru(robot_feature), self.humans_to_gru(attended)], dim=-1)

    def forward(
        self, humans: torch.Tensor, mask: torch.Tensor, robot: torch.Tensor, state: torch.Tensor, starts: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor]:
        """A sequence of T steps of B environments.

        humans (T, B, H, F), mask (T, B, H) bool, robot (T, B, 9), state (B, G) the GRU state before the
        first step, starts (T, B) bool: an episode starts at that step (the state is zeroed first).
        Returns the action mean (T, B, A) (None without actor), the value (T, B) and the final state.
        """
        T, B = robot.shape[:2]
        inputs = self.encode(humans.flatten(0, 1), mask.flatten(0, 1), robot.flatten(0, 1)).view(T, B, -1)
        keep = (~starts).to(inputs.dtype).unsqueeze(-1)
        outputs = []
        for x, k in zip(inputs.unbind(0), keep.unbind(0)):  # unbind: one backward node, not T slices
            state = self.gru(x, state * k)
            outputs.append(state)
        features = self.gru_out(torch.stack(outputs))
        value = self.value(self.critic(features)).squeeze(-1)
        mean = self.mean(self.actor(features)) if self.with_actor else None
        return mean, value, state

    def distribution(self, mean: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))


def observation_tensors(obs: dict[str, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The network's inputs (humans, mask as bool, robot) from a batched observation of
    :class:`rl.env.SafeCrowdVectorEnv`."""
    return (
        torch.from_numpy(obs["humans"]),
        torch.from_numpy(np.asarray(obs["human_mask"], dtype=bool)),
        torch.from_numpy(obs["robot"]),
    )
