"""Task and intention estimators (torch): the paper's attention-graph GNN and three baselines.

Every model takes the same window tensors and returns logits for three heads::

    hands  (B, T, 2, 7)   operator hand poses (x y z qx qy qz qw), left then right
    blocks (B, T, n, 7)   tracked block poses, n <= max_blocks (padded slots are zeros)
    mask   (B, n) bool    which block slots are real
    -> {"task": (B, n_tasks) multi-label logits, "left": (B, 9), "right": (B, 9)}

Inputs are normalised inside the model (position centre and scale, velocity scale are
buffers set from the training data by :meth:`IntentionModel.set_normalization`), so a
checkpoint's ``state_dict`` is all that is needed to run it on raw poses.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["TAPE", "IntentionModel", "GNNIntention", "NaiveCNN", "HARTransformer", "HierarchicalInEs",
           "MODELS", "build_model", "attention_adjacency"]


class TAPE(nn.Module):
    """time Absolute Position Encoding (ConvTran, Foumani et al. 2023).

    The sinusoidal encoding of Vaswani et al., with the frequencies scaled by
    ``d_model / seq_len`` so that short series in small embeddings keep distinct,
    smoothly varying position vectors: ``sin(pos * w_k * d/L)``, ``cos(pos * w_k * d/L)``.
    """

    def __init__(self, d_model: int, max_len: int = 60, scale_factor: float = 1.0):
        super().__init__()
        pos = torch.arange(max_len, dtype=torch.float32).unsqueeze(1)
        div = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32) * (-math.log(10000.0) / d_model))
        pe = torch.zeros(max_len, d_model)
        pe[:, 0::2] = torch.sin(pos * div * (d_model / max_len))
        pe[:, 1::2] = torch.cos(pos * div * (d_model / max_len))[:, : d_model // 2]
        self.register_buffer("pe", scale_factor * pe, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., T, d)
        return x + self.pe[: x.shape[-2]]


def _encoder(d: int, layers: int, heads: int = 4, ff: int | None = None, dropout: float = 0.1) -> nn.Module:
    layer = nn.TransformerEncoderLayer(d, heads, ff or 2 * d, dropout=dropout, batch_first=True)
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class _SeqEncoder(nn.Module):
    """HAR-Transformer-style encoder: linear embedding, tAPE, encoder layers, [mean, last] pooling."""

    def __init__(self, d_in: int, d: int, layers: int, max_len: int, heads: int = 4, dropout: float = 0.1,
                 patch: int = 1):
        super().__init__()
        # A strided convolution embeds ``patch`` ticks per token (ConvTran embeds with
        # convolutions too); with patch=4 a 3 s window is 15 tokens instead of 60.
        self.patch = patch
        self.embed = nn.Conv1d(d_in, d, patch, stride=patch)
        self.tape = TAPE(d, max(1, max_len // patch))
        self.enc = _encoder(d, layers, heads, 2 * d, dropout)
        self.pool = nn.Linear(2 * d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, d_in) -> (B, d)
        t = x.shape[1] - x.shape[1] % self.patch
        x = x[:, x.shape[1] - t:]  # drop the oldest ticks so the newest one ends the last patch
        h = self.enc(self.tape(self.embed(x.transpose(1, 2)).transpose(1, 2)))
        return self.pool(torch.cat([h.mean(dim=1), h[:, -1]], dim=-1))


class IntentionModel(nn.Module):
    """Shared input handling: normalisation buffers, quaternion sign, velocities."""

    arch = "base"

    def __init__(self, n_tasks: int, n_actions: int = 9, max_blocks: int = 5, window: int = 60, fps: float = 20.0):
        super().__init__()
        self.n_tasks, self.n_actions, self.max_blocks, self.window, self.fps = n_tasks, n_actions, max_blocks, window, fps
        self.register_buffer("pos_center", torch.zeros(3))
        self.register_buffer("pos_scale", torch.ones(1))
        self.register_buffer("vel_scale", torch.ones(7))

    def config(self) -> dict:
        return {"n_tasks": self.n_tasks, "n_actions": self.n_actions, "max_blocks": self.max_blocks,
                "window": self.window, "fps": self.fps}

    @torch.no_grad()
    def set_normalization(self, hands: torch.Tensor, blocks: torch.Tensor, mask: torch.Tensor) -> None:
        """Centre and scale positions, scale velocities, from (a sample of) training windows."""
        hp = hands[..., :3].reshape(-1, 3)
        bp = blocks[..., :3][mask[:, None, :].expand(blocks.shape[:3])].reshape(-1, 3)
        p = torch.cat([hp, bp])
        self.pos_center.copy_(p.mean(0))
        self.pos_scale.fill_(float((p - p.mean(0)).std().clamp_min(1e-3)))
        v = self._vel(self._canon(hands)).reshape(-1, 7)
        self.vel_scale.copy_(v.std(0).clamp_min(1e-3))

    @staticmethod
    def _canon(pose: torch.Tensor) -> torch.Tensor:
        """q and -q are the same rotation: use the one with qw >= 0."""
        sign = torch.where(pose[..., 6:7] < 0, -1.0, 1.0)
        return torch.cat([pose[..., :3], pose[..., 3:] * sign], dim=-1)

    def _vel(self, pose: torch.Tensor) -> torch.Tensor:  # (B, T, E, 7), time axis 1
        d = (pose[:, 1:] - pose[:, :-1]) * self.fps
        return torch.cat([torch.zeros_like(d[:, :1]), d], dim=1)

    def features(self, hands: torch.Tensor, blocks: torch.Tensor, mask: torch.Tensor):
        """Normalised poses and velocities: (B, T, 2+n, 14) entity features and the node mask (B, 2+n)."""
        ent = self._canon(torch.cat([hands, blocks], dim=2))
        vel = self._vel(ent) / self.vel_scale
        pos = (ent[..., :3] - self.pos_center) / self.pos_scale
        x = torch.cat([pos, ent[..., 3:], vel], dim=-1)
        node_mask = torch.cat([torch.ones_like(mask[:, :1]).expand(-1, 2), mask], dim=1)
        x = x * node_mask[:, None, :, None]
        return x, node_mask

    def _flat_features(self, hands, blocks, mask) -> torch.Tensor:
        """(B, T, (2+max_blocks)*14): every entity's features side by side, blocks padded."""
        x, _ = self.features(hands, blocks, mask)
        b, t, e, f = x.shape
        if e < 2 + self.max_blocks:
            x = torch.cat([x, x.new_zeros(b, t, 2 + self.max_blocks - e, f)], dim=2)
        return x.reshape(b, t, -1)


def attention_adjacency(nodes: torch.Tensor, node_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's dynamic adjacency: ``Attn = softmax(F Fᵀ / sqrt(d))``, ``A = (Attn + Attnᵀ) / 2``.

    Q, K and V are the node features themselves. Padded nodes get no attention (masked
    columns) and attend to nothing (zero rows), so real rows of ``Attn`` sum to one.
    """
    d = nodes.shape[-1]
    scores = nodes @ nodes.transpose(-1, -2) / math.sqrt(d)
    scores = scores.masked_fill(~node_mask[:, None, :], float("-inf"))
    attn = torch.softmax(scores, dim=-1) * node_mask[:, :, None]
    adj = (attn + attn.transpose(-1, -2)) / 2
    return attn, adj


class GNNIntention(IntentionModel):
    """The paper's estimator (Sec. III-A).

    Each entity (left hand, right hand, every block) is a sequence of pose and velocity
    features, embedded by a shared HAR-Transformer-style encoder with tAPE (plus a
    learned entity-type embedding) into one 32-dim node feature. The adjacency is the
    symmetrised self-attention of the node features; K graph convolutions
    ``Z = A F W`` (activation after all but the last), flatten (nodes padded to
    ``2 + max_blocks``), a 32-unit ReLU layer gives ``g``. The task head reads ``g``; each
    action head reads ``g`` concatenated with a velocity embedding from a three-layer
    transformer over both hands' velocities.
    """

    arch = "gnn"

    def __init__(self, n_tasks: int, n_actions: int = 9, max_blocks: int = 5, window: int = 60, fps: float = 20.0,
                 d: int = 32, gnn_dims: tuple[int, ...] = (32, 16), entity_layers: int = 1, vel_layers: int = 3,
                 dropout: float = 0.1, patch: int = 4):
        super().__init__(n_tasks, n_actions, max_blocks, window, fps)
        self.d, self.gnn_dims, self.entity_layers, self.vel_layers, self.dropout, self.patch = \
            d, tuple(gnn_dims), entity_layers, vel_layers, dropout, patch
        self.entity = _SeqEncoder(14, d, entity_layers, window, dropout=dropout, patch=patch)
        self.type_emb = nn.Embedding(3, d)  # left hand, right hand, block
        dims = (d, *self.gnn_dims)
        self.gc = nn.ModuleList(nn.Linear(a, b, bias=False) for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.g = nn.Sequential(nn.Linear((2 + max_blocks) * dims[-1], 32), nn.ReLU())
        self.vel = _SeqEncoder(14, d, vel_layers, window, dropout=dropout, patch=patch)
        self.task_head = nn.Linear(32, n_tasks)
        self.left_head = nn.Linear(32 + d, n_actions)
        self.right_head = nn.Linear(32 + d, n_actions)

    def config(self) -> dict:
        return {**super().config(), "d": self.d, "gnn_dims": list(self.gnn_dims), "entity_layers": self.entity_layers,
                "vel_layers": self.vel_layers, "dropout": self.dropout, "patch": self.patch}

    def graph(self, hands, blocks, mask):
        """Node features (B, n+2, d), ``Attn`` and ``A`` (B, n+2, n+2), node mask."""
        x, node_mask = self.features(hands, blocks, mask)
        b, t, e, f = x.shape
        seq = x.permute(0, 2, 1, 3).reshape(b * e, t, f)
        nodes = self.entity(seq).reshape(b, e, -1)
        types = torch.tensor([0, 1] + [2] * (e - 2), device=x.device)
        nodes = (nodes + self.type_emb(types)) * node_mask[..., None]
        attn, adj = attention_adjacency(nodes, node_mask)
        return nodes, attn, adj, node_mask

    def forward(self, hands, blocks, mask, return_graph: bool = False):
        nodes, attn, adj, node_mask = self.graph(hands, blocks, mask)
        f = nodes
        for k, w in enumerate(self.gc):
            f = adj @ w(f)
            if k < len(self.gc) - 1:
                f = torch.relu(f)
        f = f * node_mask[..., None]
        b, e, dk = f.shape
        if e < 2 + self.max_blocks:
            f = torch.cat([f, f.new_zeros(b, 2 + self.max_blocks - e, dk)], dim=1)
        g = self.g(f.reshape(b, -1))
        hv = self._vel(self._canon(hands)) / self.vel_scale  # (B, T, 2, 7)
        v = self.vel(hv.reshape(hv.shape[0], hv.shape[1], 14))
        gv = torch.cat([g, v], dim=-1)
        out = {"task": self.task_head(g), "left": self.left_head(gv), "right": self.right_head(gv)}
        if return_graph:
            out.update(nodes=nodes, attn=attn, adj=adj)
        return out


class _Heads(nn.Module):
    def __init__(self, d: int, n_tasks: int, n_actions: int):
        super().__init__()
        self.task, self.left, self.right = nn.Linear(d, n_tasks), nn.Linear(d, n_actions), nn.Linear(d, n_actions)

    def forward(self, h):
        return {"task": self.task(h), "left": self.left(h), "right": self.right(h)}


class NaiveCNN(IntentionModel):
    """Baseline i): three 1-D convolutions over time on all entity features, global average pool."""

    arch = "cnn"

    def __init__(self, n_tasks: int, n_actions: int = 9, max_blocks: int = 5, window: int = 60, fps: float = 20.0,
                 channels: int = 64):
        super().__init__(n_tasks, n_actions, max_blocks, window, fps)
        self.channels = channels
        c_in = (2 + max_blocks) * 14
        self.net = nn.Sequential(
            nn.Conv1d(c_in, channels, 5, padding=2), nn.ReLU(),
            nn.Conv1d(channels, channels, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv1d(channels, channels, 5, stride=2, padding=2), nn.ReLU(),
            nn.AdaptiveAvgPool1d(1))
        self.heads = _Heads(channels, n_tasks, n_actions)

    def config(self) -> dict:
        return {**super().config(), "channels": self.channels}

    def forward(self, hands, blocks, mask):
        x = self._flat_features(hands, blocks, mask).transpose(1, 2)
        return self.heads(self.net(x).squeeze(-1))


class HARTransformer(IntentionModel):
    """Baseline iii): HAR-Transformer (Dirgová Luptáková et al. 2022) adapted to pose windows:
    per-tick vector of all entities' features, linear embedding, tAPE, three encoder layers."""

    arch = "har"

    def __init__(self, n_tasks: int, n_actions: int = 9, max_blocks: int = 5, window: int = 60, fps: float = 20.0,
                 d: int = 64, layers: int = 3, dropout: float = 0.1, patch: int = 4):
        super().__init__(n_tasks, n_actions, max_blocks, window, fps)
        self.d, self.layers, self.dropout, self.patch = d, layers, dropout, patch
        self.enc = _SeqEncoder((2 + max_blocks) * 14, d, layers, window, dropout=dropout, patch=patch)
        self.heads = _Heads(d, n_tasks, n_actions)

    def config(self) -> dict:
        return {**super().config(), "d": self.d, "layers": self.layers, "dropout": self.dropout, "patch": self.patch}

    def forward(self, hands, blocks, mask):
        return self.heads(self.enc(self._flat_features(hands, blocks, mask)))


class HierarchicalInEs(IntentionModel):
    """Baseline ii): a two-level estimator in the spirit of Cai et al. 2024 (Hierarchical InEs).

    Adaptation (their model works on their own teleoperation features): the high level
    reads the whole 3 s window at 5 Hz (every 4th tick) with a GRU and predicts the task;
    the low level reads the last second of one hand (pose, velocity, and its position
    relative to each block) with a GRU shared by both hands, conditioned on the high-level
    embedding and task probabilities, and predicts that hand's action.
    """

    arch = "hier"

    def __init__(self, n_tasks: int, n_actions: int = 9, max_blocks: int = 5, window: int = 60, fps: float = 20.0,
                 hidden: int = 64, low_ticks: int = 20, high_step: int = 4):
        super().__init__(n_tasks, n_actions, max_blocks, window, fps)
        self.hidden, self.low_ticks, self.high_step = hidden, low_ticks, high_step
        self.high = nn.GRU((2 + max_blocks) * 14, hidden, batch_first=True)
        self.task_head = nn.Linear(hidden, n_tasks)
        self.low = nn.GRU(14 + 3 * max_blocks + 1, hidden, batch_first=True)
        self.action_head = nn.Sequential(nn.Linear(2 * hidden + n_tasks, hidden), nn.ReLU(),
                                         nn.Linear(hidden, n_actions))

    def config(self) -> dict:
        return {**super().config(), "hidden": self.hidden, "low_ticks": self.low_ticks, "high_step": self.high_step}

    def forward(self, hands, blocks, mask):
        flat = self._flat_features(hands, blocks, mask)
        _, hh = self.high(flat[:, self.high_step - 1::self.high_step])
        hh = hh[-1]
        task = self.task_head(hh)
        x, node_mask = self.features(hands, blocks, mask)
        x = x[:, -self.low_ticks:]
        b, t = x.shape[:2]
        nb = x.shape[2] - 2
        bpos = x[:, :, 2:, :3]
        out = {"task": task}
        cond = torch.cat([hh, torch.sigmoid(task)], dim=-1)
        for i, h in enumerate(("left", "right")):
            rel = (x[:, :, i:i + 1, :3] - bpos) * node_mask[:, None, 2:, None]
            if nb < self.max_blocks:
                rel = torch.cat([rel, rel.new_zeros(b, t, self.max_blocks - nb, 3)], dim=2)
            side = x.new_full((b, t, 1), float(i))
            seq = torch.cat([x[:, :, i], rel.reshape(b, t, -1), side], dim=-1)
            _, hl = self.low(seq)
            out[h] = self.action_head(torch.cat([hl[-1], cond], dim=-1))
        return out


MODELS: dict[str, type[IntentionModel]] = {"gnn": GNNIntention, "cnn": NaiveCNN, "har": HARTransformer,
                                           "hier": HierarchicalInEs}

MODEL_TITLES = {"gnn": "GNN (ours, paper)", "cnn": "Naive CNN", "har": "HAR-Transformer",
                "hier": "Hierarchical InEs (adapted)"}


def build_model(arch: str, **config) -> IntentionModel:
    if arch not in MODELS:
        from subta.errors import UserError

        raise UserError(f"unknown model '{arch}' (available: {', '.join(MODELS)})", field="model")
    return MODELS[arch](**config)
