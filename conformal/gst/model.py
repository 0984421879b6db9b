"""Gumbel Social Transformer (Huang et al., 2021) for 5 -> 5 step crowd trajectory prediction.

Spatial-then-temporal encoding, as in the original: at every step each pedestrian's displacement is
embedded, a transformer layer lets it attend to the other visible pedestrians, and an LSTM carries the
result through time. Prediction is recursive: the LSTM state gives a bivariate Gaussian over the next
displacement (its mean parameterised as a correction to the previous displacement, so that constant
velocity is the starting point rather than something to learn), the mean is fed back as the next
input, and the spatial layer sees the predicted positions of everyone. The mean is what
:class:`~conformal.gst.GSTPredictor` returns.

The spatial layer attends over neighbours with keys and values built from the neighbour's embedding
and its position relative to the target. With ``edge_heads > 0`` each of those heads first selects one
neighbour by Gumbel-softmax (hard, straight-through in training, arg-max at evaluation), the edge
selection that gives GST its name; ``edge_heads = 0`` attends to every visible neighbour (the
configuration of the authors' released predictor, ``edge_head_0``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class GSTConfig:
    """Architecture; every field is stored with the weights."""

    obs_len: int = 5
    """Observed positions per pedestrian."""
    pred_len: int = 5
    """Predicted steps."""
    embedding: int = 64
    """Width of the node embedding and the transformer layer."""
    heads: int = 8
    """Attention heads of the spatial layer."""
    edge_heads: int = 0
    """Heads that pick one neighbour by Gumbel-softmax; 0 attends to all visible neighbours."""
    feedforward: int = 128
    lstm_hidden: int = 64
    dropout: float = 0.1
    position_scale: float = 5.0
    """Relative positions are divided by this (m) before embedding."""
    displacement_scale: float = 0.25
    """Displacements are divided by this (m per step) before embedding and predicted in these units."""

    def __post_init__(self) -> None:
        if self.embedding % self.heads:
            raise ValueError(f"embedding ({self.embedding}) must be divisible by heads ({self.heads})")
        if not 0 <= self.edge_heads <= self.heads:
            raise ValueError(f"edge_heads must lie in [0, heads], got {self.edge_heads}")
        if self.obs_len < 2 or self.pred_len < 1:
            raise ValueError(f"need obs_len >= 2 and pred_len >= 1, got {self.obs_len}, {self.pred_len}")

    def to_dict(self) -> dict:
        return asdict(self)


class SpatialLayer(nn.Module):
    """One transformer layer over the pedestrians of a scene at one time step."""

    def __init__(self, cfg: GSTConfig):
        super().__init__()
        d, self.heads, self.edge_heads = cfg.embedding, cfg.heads, cfg.edge_heads
        self.head_dim = d // cfg.heads
        self.norm = nn.LayerNorm(d)
        self.query = nn.Linear(d, d)
        # key and value of neighbour j for target i: linear in [h_j, p_j - p_i], split so the node part
        # is computed once per node rather than once per pair
        self.key, self.key_rel = nn.Linear(d, d), nn.Linear(2, d, bias=False)
        self.value, self.value_rel = nn.Linear(d, d), nn.Linear(2, d, bias=False)
        self.out = nn.Linear(d, d)
        self.ff = nn.Sequential(
            nn.LayerNorm(d),
            nn.Linear(d, cfg.feedforward),
            nn.ReLU(),
            nn.Dropout(cfg.dropout),
            nn.Linear(cfg.feedforward, d),
            nn.Dropout(cfg.dropout),
        )
        self.dropout = nn.Dropout(cfg.dropout)

    def forward(self, x: torch.Tensor, rel: torch.Tensor, mask: torch.Tensor, tau: float) -> torch.Tensor:
        """x (S, N, d) node embeddings, rel (S, N, N, 2) scaled positions of j relative to i, mask (S, N)."""
        S, N, d = x.shape
        H, hd = self.heads, self.head_dim
        h = self.norm(x)
        q = self.query(h).view(S, N, H, hd)
        k = self.key(h).view(S, N, H, hd)
        v = self.value(h).view(S, N, H, hd)
        # q_i . (K h_j + K_rel r_ij) = q_i . K h_j + (K_rel^T q_i) . r_ij: never build per-pair vectors
        q_rel = torch.einsum("snhc,hcr->snhr", q, self.key_rel.weight.view(H, hd, 2))
        logits = torch.einsum("sihc,sjhc->sijh", q, k) + torch.einsum("sihr,sijr->sijh", q_rel, rel)
        logits = logits / hd**0.5
        allowed = (mask[:, None, :] & mask[:, :, None])[..., None]  # j visible to i, both present
        allowed = allowed | torch.eye(N, dtype=torch.bool, device=x.device)[None, :, :, None]
        logits = logits.masked_fill(~allowed, float("-inf"))
        attn = torch.softmax(logits, dim=2)
        if self.edge_heads:
            picked = _gumbel_pick(logits[..., : self.edge_heads], tau, self.training)
            attn = torch.cat([picked, attn[..., self.edge_heads :]], dim=-1)
        mixed = torch.einsum("sijh,sjhc->sihc", attn, v)
        mixed_rel = torch.einsum("sijh,sijr->sihr", attn, rel)  # attention-weighted relative position
        mixed = mixed + torch.einsum("sihr,hcr->sihc", mixed_rel, self.value_rel.weight.view(H, hd, 2))
        x = x + self.dropout(self.out(mixed.reshape(S, N, d)))
        return x + self.ff(x)


def _gumbel_pick(logits: torch.Tensor, tau: float, training: bool) -> torch.Tensor:
    """One-hot choice of a neighbour per head over dim 2 (straight-through Gumbel-softmax in training)."""
    if training:
        return F.gumbel_softmax(logits.transpose(2, 3), tau=tau, hard=True, dim=-1).transpose(2, 3)
    return F.one_hot(logits.argmax(dim=2), logits.shape[2]).transpose(2, 3).to(logits.dtype)


class GumbelSocialTransformer(nn.Module):
    """Predicts Gaussians over the next ``pred_len`` displacements of every pedestrian of a scene."""

    def __init__(self, cfg: GSTConfig = GSTConfig()):
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Linear(3, cfg.embedding)  # displacement (2) and whether it was observed
        self.spatial = SpatialLayer(cfg)
        self.lstm = nn.LSTMCell(cfg.embedding, cfg.lstm_hidden)
        self.mean_head = nn.Linear(cfg.lstm_hidden, 2)
        # the spread (log std (2), correlation (1)) is read off the motion features without shaping
        # them: only the mean's error trains the encoder
        self.spread_head = nn.Linear(cfg.lstm_hidden, 3)
        for head in (self.mean_head, self.spread_head):
            nn.init.zeros_(head.weight)  # start from constant velocity with unit spread
            nn.init.zeros_(head.bias)

    def forward(self, obs_pos: torch.Tensor, obs_valid: torch.Tensor, tau: float = 0.5):
        """obs_pos (S, N, T, 2) m, obs_valid (S, N, T) bool.

        Returns mean (S, N, K, 2) and log std (S, N, K, 2) of the displacements in units of
        ``displacement_scale``, correlation (S, N, K), and predicted positions (S, N, K, 2) in metres.
        """
        return self._rollout(obs_pos, obs_valid, tau, spread=True)

    def predict_positions(self, obs_pos: torch.Tensor, obs_valid: torch.Tensor) -> torch.Tensor:
        """The predicted positions (S, N, K, 2) of :meth:`forward`, the same numbers, without computing the
        spread (what a planner does not use)."""
        return self._rollout(obs_pos, obs_valid, 0.5, spread=False)[-1]

    def _rollout(self, obs_pos: torch.Tensor, obs_valid: torch.Tensor, tau: float, spread: bool):
        cfg = self.cfg
        S, N, T, _ = obs_pos.shape
        disp = torch.zeros_like(obs_pos)
        disp_valid = torch.zeros_like(obs_valid)
        disp[:, :, 1:] = obs_pos[:, :, 1:] - obs_pos[:, :, :-1]
        disp_valid[:, :, 1:] = obs_valid[:, :, 1:] & obs_valid[:, :, :-1]
        disp = torch.where(disp_valid[..., None], disp, torch.zeros_like(disp)) / cfg.displacement_scale
        h = obs_pos.new_zeros(S * N, cfg.lstm_hidden)
        c = obs_pos.new_zeros(S * N, cfg.lstm_hidden)
        present = obs_valid[:, :, -1]
        pos = obs_pos[:, :, -1]
        for t in range(T):
            h, c = self._step(disp[:, :, t], disp_valid[:, :, t], obs_pos[:, :, t], obs_valid[:, :, t], h, c, tau)
        means, log_stds, corrs, positions = [], [], [], []
        last = disp[:, :, -1]
        for k in range(cfg.pred_len):
            # the network predicts a correction to the previous displacement (constant velocity is free)
            mean = last + self.mean_head(h).view(S, N, 2)
            if spread:
                out = self.spread_head(h.detach()).view(S, N, 3)
                log_stds.append(out[..., :2].clamp(-6.0, 3.0))
                corrs.append(torch.tanh(out[..., 2]) * 0.95)
            last = mean
            means.append(mean)
            pos = pos + mean * cfg.displacement_scale
            positions.append(pos)
            if k + 1 < cfg.pred_len:  # the state after the last prediction would feed nothing
                h, c = self._step(mean, present, pos, present, h, c, tau)
        if not spread:
            return None, None, None, torch.stack(positions, 2)
        return (torch.stack(means, 2), torch.stack(log_stds, 2), torch.stack(corrs, 2), torch.stack(positions, 2))

    def _step(self, disp, disp_valid, pos, valid, h, c, tau):
        S, N, _ = disp.shape
        x = self.embed(torch.cat([disp, disp_valid[..., None].to(disp.dtype)], dim=-1))
        rel = (pos[:, None, :, :] - pos[:, :, None, :]) / self.cfg.position_scale  # (S, i, j, 2): j - i
        x = self.spatial(x, rel, valid, tau)
        return self.lstm(x.reshape(S * N, -1), (h, c))


def gaussian_nll(mean: torch.Tensor, log_std: torch.Tensor, corr: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood of ``target`` (..., 2) under bivariate Gaussians (elementwise over ...)."""
    std = log_std.exp()
    z = (target - mean) / std
    one_minus = 1.0 - corr**2
    quad = (z[..., 0] ** 2 - 2 * corr * z[..., 0] * z[..., 1] + z[..., 1] ** 2) / (2 * one_minus)
    return quad + log_std.sum(-1) + 0.5 * torch.log(one_minus)
