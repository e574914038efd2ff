"""The shared-across-aircraft attention network (D2MAV-A lineage, Brittain & Wei).

One network instance serves every aircraft (decentralised execution): each aircraft's own
block is embedded, each valid intruder slot is embedded together with the own block, and
the own embedding attends over the intruder embeddings (masked attention over the flat
list of valid slots: invalid slots get no weight and their contents are never read).
Policy logits or a state value come from a head on ``[own embedding, attention output]``.

The environment stays in physical units: input scaling lives here, from
:meth:`~uas_sep_env.layout.ObservationLayout.scale` (stored as a buffer so a checkpoint
keeps the scaling it was trained with), and the relative geometry is re-expressed in the
ownship's frame (along-track / cross-track), which makes the features invariant to the
absolute route orientation.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from uas_sep_env.layout import ObservationLayout

__all__ = ["AttentionNetwork", "ActiveRows", "Tanh", "fast_tanh", "OWN_INPUTS", "INTRUDER_INPUTS"]

OWN_INPUTS: tuple[str, ...] = ("speed", "distance_to_goal", "previous_action")
"""Own-block features fed to the network (scaled); absolute heading is left out on purpose."""

INTRUDER_INPUTS: tuple[str, ...] = (
    "along_m",
    "cross_m",
    "rel_v_along_mps",
    "rel_v_cross_mps",
    "cos_rel_heading",
    "sin_rel_heading",
    "distance_m",
    "time_to_cpa_s",
    "distance_at_cpa_m",
    "speed_mps",
)
"""Per-intruder features derived inside the network, in the ownship frame (scaled)."""

_MAX_CPA_HORIZON = 6.0  # time-to-CPA feature is clipped at this many (range / max speed) units


class _SigmoidTanh(torch.autograd.Function):
    """``tanh(x) = 2 sigmoid(2x) - 1`` forward, the exact ``1 - tanh^2`` backward."""

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, x: torch.Tensor) -> torch.Tensor:
        y = torch.sigmoid(2.0 * x).mul_(2.0).sub_(1.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors  # type: ignore[attr-defined]
        return torch.ops.aten.tanh_backward(grad, y)


def fast_tanh(x: torch.Tensor) -> torch.Tensor:
    """``tanh`` as ``2 sigmoid(2x) - 1``: the same function, within 3e-7 absolute of
    :func:`torch.tanh` in float32. The activation alone is several times cheaper on this
    project's CPUs (torch's CPU ``tanh`` kernel is ~10x slower than its ``sigmoid``); a whole
    training iteration was not measurably faster (``benchmarks/train_profile.py``,
    docs/baselines.md). The gradient is ``1 - y^2`` of the returned ``y``, as
    :func:`torch.tanh`'s."""
    return _SigmoidTanh.apply(x)


class Tanh(nn.Module):
    """:class:`torch.nn.Tanh` with an opt-in fast path (no parameters, so checkpoints are
    unaffected).

    Attributes:
        fast: ``False`` (default) runs :func:`torch.tanh` (bit-identical to ``nn.Tanh``);
            ``True`` runs :func:`fast_tanh`. The trainer turns it on for its own networks
            (:meth:`AttentionNetwork.use_fast_tanh`), and so does a sweep whose
            ``policy.tanh`` is ``"fast"`` (the paper and quick sweeps); evaluation and every
            other loaded policy keep the exact kernel.
    """

    def __init__(self) -> None:
        super().__init__()
        self.fast = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return fast_tanh(x) if self.fast else torch.tanh(x)


class AttentionNetwork(nn.Module):
    """Ownship embedding attending over valid intruder slots, then an output head.

    Args:
        layout: The observation layout the inputs follow (indices and scaling are read
            from it; nothing is sliced by magic numbers).
        out_features: 3 for policy logits (decelerate, hold, accelerate), 1 for a value.
        embed_dim: Embedding width E.
        num_heads: Attention heads (must divide ``embed_dim``).

    Shapes:
        ``forward(observation)``: ``(..., F)`` physical-unit rows -> ``(..., out_features)``.
    """

    def __init__(
        self, layout: ObservationLayout, out_features: int, embed_dim: int = 64, num_heads: int = 4
    ) -> None:
        super().__init__()
        if not isinstance(layout, ObservationLayout):
            raise TypeError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
        for name, value in (
            ("out_features", out_features),
            ("embed_dim", embed_dim),
            ("num_heads", num_heads),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if embed_dim % num_heads:
            raise ValueError(f"num_heads={num_heads} must divide embed_dim={embed_dim}")
        self.layout = layout
        self.out_features = out_features
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        scale = torch.as_tensor(layout.scale())
        self.register_buffer("scale", scale)
        own_scale, int_scale = layout.split(scale)
        self._own_cols = [layout.own_index(n) for n in OWN_INPUTS]
        self._i_speed = layout.own_index("speed")
        self._i_heading = layout.own_index("heading")
        self._j = {
            n: layout.intruder_index(n)
            for n in ("rel_east", "rel_north", "speed", "heading", "valid")
        }
        # Derived-feature scales come from the same layout: positions by the relative-position
        # bound, speeds by the speed bound, times by their ratio.
        self._pos_scale = float(int_scale[0, self._j["rel_east"]])
        self._speed_scale = float(own_scale[self._i_speed])
        self._time_scale = self._pos_scale / self._speed_scale
        n_own, n_int = len(OWN_INPUTS), len(INTRUDER_INPUTS)
        self.own_encoder = nn.Sequential(nn.Linear(n_own, embed_dim), Tanh())
        self.intruder_encoder = nn.Sequential(nn.Linear(n_own + n_int, embed_dim), Tanh())
        self.query = nn.Linear(embed_dim, embed_dim, bias=False)
        self.key = nn.Linear(embed_dim, embed_dim, bias=False)
        self.value = nn.Linear(embed_dim, embed_dim, bias=False)
        self.head = nn.Sequential(
            nn.Linear(2 * embed_dim + 1, embed_dim), Tanh(), nn.Linear(embed_dim, out_features)
        )

    def use_fast_tanh(self, fast: bool = True) -> AttentionNetwork:
        """Switch every activation to :func:`fast_tanh` (``True``) or back to
        :func:`torch.tanh` (``False``); returns ``self``."""
        if not isinstance(fast, bool):
            raise TypeError(f"fast must be a bool, got {fast!r}")
        for module in self.modules():
            if isinstance(module, Tanh):
                module.fast = fast
        return self

    # ------------------------------------------------------------------ features
    def features(
        self, observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Scaled network inputs over the valid intruder slots only.

        Args:
            observation: ``(R, F)`` physical-unit rows.

        Returns:
            ``own (R, len(OWN_INPUTS))``, ``pairs (V, len(OWN_INPUTS) + len(INTRUDER_INPUTS))``
            (one row per valid slot, in row-major slot order), ``owner (V,)`` long row of each
            pair and ``valid (R, K)`` bool. Invalid slots are never read, so their contents
            cannot influence anything (not even through NaN/inf arithmetic).
        """
        own_raw, intr_raw = self.layout.split(observation)
        own_scale, _ = self.layout.split(self.scale)
        own = own_raw[..., self._own_cols] / own_scale[self._own_cols]
        j = self._j
        valid = intr_raw[..., j["valid"]] > 0.5
        owner, slot = valid.nonzero(as_tuple=True)
        intr = intr_raw[owner, slot]  # (V, intruder features)
        own_heading = own_raw[:, self._i_heading]
        heading = own_heading[owner]
        speed = own_raw[owner, self._i_speed]
        # Elementwise, so taking cos/sin per row and gathering gives the same bits as per pair.
        c, s = torch.cos(own_heading)[owner], torch.sin(own_heading)[owner]
        re, rn = intr[:, j["rel_east"]], intr[:, j["rel_north"]]
        along, cross = c * re + s * rn, -s * re + c * rn
        v_int, h_int = intr[:, j["speed"]], intr[:, j["heading"]]
        dh = h_int - heading
        cos_dh, sin_dh = torch.cos(dh), torch.sin(dh)
        # Intruder velocity in the own frame minus own velocity (along-track).
        rv_along = v_int * cos_dh - speed
        rv_cross = v_int * sin_dh
        dist = torch.sqrt(along**2 + cross**2 + 1e-6)
        closing = -(along * rv_along + cross * rv_cross)
        rv2 = rv_along**2 + rv_cross**2 + 1e-3
        t_cpa = (closing / rv2).clamp(0.0, _MAX_CPA_HORIZON * self._time_scale)
        d_cpa = torch.sqrt((along + rv_along * t_cpa) ** 2 + (cross + rv_cross * t_cpa) ** 2 + 1e-6)
        p, v, t = self._pos_scale, self._speed_scale, self._time_scale
        derived = torch.stack(
            [
                along / p,
                cross / p,
                rv_along / v,
                rv_cross / v,
                cos_dh,
                sin_dh,
                dist / p,
                t_cpa / t,
                d_cpa / p,
                v_int / v,
            ],
            dim=-1,
        )
        return own, torch.cat([own[owner], derived], dim=-1), owner, valid

    # ------------------------------------------------------------------ forward
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """``(..., F)`` physical-unit observation rows -> ``(..., out_features)``.

        Attention runs over the flat list of valid (row, slot) pairs (about one slot in
        eight on the default scenario), so its cost grows with the traffic actually in range,
        not with ``K``: per head, ``softmax`` over each row's valid pairs of
        ``q_row . k_pair / sqrt(D)``; a row with no intruder gets a zero attention output.
        """
        lead = observation.shape[:-1]
        own, pairs, owner, valid = self.features(observation.reshape(-1, observation.shape[-1]))
        rows = own.shape[0]
        h, d = self.num_heads, self.embed_dim // self.num_heads
        own_emb = self.own_encoder(own)  # (R, E)
        pair_emb = self.intruder_encoder(pairs)  # (V, E)
        q = self.query(own_emb).unflatten(-1, (h, d))  # (R, H, D)
        k = self.key(pair_emb).unflatten(-1, (h, d))  # (V, H, D)
        v = self.value(pair_emb).unflatten(-1, (h, d))
        scores = (q[owner] * k).sum(-1) / math.sqrt(d)  # (V, H)
        index = owner.unsqueeze(-1).expand_as(scores)
        row_max = scores.new_full((rows, h), -math.inf).scatter_reduce(
            0, index, scores, reduce="amax", include_self=True
        )
        weights = torch.exp(scores - row_max.detach()[owner])  # the shift only stabilises
        weights = weights / scores.new_zeros(rows, h).index_add(0, owner, weights)[owner]
        attended = q.new_zeros(rows, h, d).index_add(0, owner, weights.unsqueeze(-1) * v).flatten(-2)
        count = valid.sum(-1, keepdim=True).to(own_emb.dtype) / valid.shape[-1]
        out = self.head(torch.cat([own_emb, attended, count], dim=-1))
        return out.reshape(*lead, self.out_features)


class ActiveRows(nn.Module):
    """Runs a network on the active aircraft rows only (about half of all slots are empty at
    any time); outputs of inactive rows are zeros.

    Shapes:
        ``forward(observation (..., N, F), active (..., N) or (..., N, 1) bool)`` ->
        ``(..., N, out_features)``.
    """

    def __init__(self, network: AttentionNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, observation: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        mask = active.reshape(observation.shape[:-1]).bool()
        out = observation.new_zeros(*observation.shape[:-1], self.network.out_features)
        return out.index_put((mask,), self.network(observation[mask]))
