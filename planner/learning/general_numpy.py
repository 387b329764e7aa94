"""The general network's forward pass for one state in numpy: the fast path of every decision.

At batch 1 on a small network torch's fixed cost per operation dominates (0.35 ms a forward of the
shipped width-32 model, most of a decision); the same arithmetic in numpy on float64 copies of the
parameters costs a fraction of it. `NumpyGeneralNetwork` reads the sizes from the module it is given
(width, heads, layers, feature counts: whatever `GeneralConfig` says), and refuses in one line a
module it does not know how to run; tests/test_general_numpy.py checks its scores against the torch
forward on generated states, so a change of the network that this file does not follow fails there.
"""

from __future__ import annotations

import numpy as np
from torch import nn


def _versions(network: nn.Module) -> tuple[int, ...]:
    """Each parameter's in-place modification counter (torch bumps it on every optimizer step)."""
    return tuple(p._version for p in network.parameters())


def _array(tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(np.float64)


class _Linear:
    """y = x W^T + b, W^T stored contiguous."""

    def __init__(self, layer: nn.Linear):
        self.weight_t = np.ascontiguousarray(_array(layer.weight).T)
        self.bias = None if layer.bias is None else _array(layer.bias)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = x @ self.weight_t
        return y if self.bias is None else y + self.bias


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def _sequence(module: nn.Module) -> list:
    """An nn.Sequential of Linear and ReLU (or a lone Linear) as a list of numpy callables."""
    parts = list(module) if isinstance(module, nn.Sequential) else [module]
    steps = []
    for part in parts:
        if isinstance(part, nn.Linear):
            steps.append(_Linear(part))
        elif isinstance(part, nn.ReLU):
            steps.append(_relu)
        else:
            raise TypeError(f"the numpy forward has no {type(part).__name__}; teach general_numpy.py it")
    return steps


def _run(steps: list, x: np.ndarray) -> np.ndarray:
    for step in steps:
        x = step(x)
    return x


class _Standardise:
    """nn.LayerNorm without its affine part, which `_fold_affine` moves into the next linear map."""

    def __init__(self, norm: nn.LayerNorm):
        if len(norm.normalized_shape) != 1:
            raise TypeError("the numpy forward normalises the last axis only")
        self.eps = norm.eps
        self.inverse_width = 1.0 / norm.normalized_shape[0]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        centred = x - np.add.reduce(x, axis=-1, keepdims=True) * self.inverse_width
        variance = np.add.reduce(centred * centred, axis=-1, keepdims=True) * self.inverse_width
        return centred / np.sqrt(variance + self.eps)


def _fold_affine(norm: nn.LayerNorm, weight_t: np.ndarray, bias: np.ndarray | None):
    """(W^T, b) of x -> (g * x + beta) W^T + b as one map of x: W^T scaled by g, b + beta W^T."""
    g = np.ones(weight_t.shape[0]) if norm.weight is None else _array(norm.weight)
    beta = np.zeros(weight_t.shape[0]) if norm.bias is None else _array(norm.bias)
    base = np.zeros(weight_t.shape[1]) if bias is None else bias
    return np.ascontiguousarray(g[:, None] * weight_t), base + beta @ weight_t


class _Attention:
    """nn.MultiheadAttention(x, x, x) over the M nodes of one state, no padding, after `norm`."""

    def __init__(self, attention: nn.MultiheadAttention, norm: nn.LayerNorm):
        if (
            not attention._qkv_same_embed_dim
            or attention.bias_k is not None
            or attention.add_zero_attn
            or not attention.batch_first
        ):
            raise TypeError("the numpy forward runs self-attention with one packed in-projection only")
        self.heads = attention.num_heads
        self.width = attention.embed_dim
        self.standardise = _Standardise(norm)
        in_t = _array(attention.in_proj_weight).T  # (w, 3w): q, k, v
        in_bias = None if attention.in_proj_bias is None else _array(attention.in_proj_bias)
        self.in_t, self.in_bias = _fold_affine(norm, in_t, in_bias)
        scale = np.ones(3 * self.width)
        scale[: self.width] = 1.0 / np.sqrt(self.width // self.heads)  # q k^T / sqrt(d), on q
        self.in_t *= scale
        self.in_bias *= scale
        self.out = _Linear(attention.out_proj)

    def __call__(self, h: np.ndarray) -> np.ndarray:
        """h: (B, M, w), B states of M nodes each."""
        b, m, w = h.shape
        qkv = (self.standardise(h) @ self.in_t + self.in_bias).reshape(b, m, 3, self.heads, w // self.heads)
        q, k, v = qkv.transpose(2, 0, 3, 1, 4)  # each (B, heads, M, d)
        logits = q @ k.transpose(0, 1, 3, 2)  # (B, heads, M, M)
        weights = np.exp(logits - logits.max(axis=-1, keepdims=True))
        weights /= np.add.reduce(weights, axis=-1, keepdims=True)
        return self.out((weights @ v).transpose(0, 2, 1, 3).reshape(b, m, w))


class _FeedForward:
    """`norm` then an nn.Sequential of Linear and ReLU, the norm's affine part in its first Linear."""

    def __init__(self, feed: nn.Module, norm: nn.LayerNorm):
        self.standardise = _Standardise(norm)
        self.steps = _sequence(feed)
        first = self.steps[0]
        if not isinstance(first, _Linear):
            raise TypeError("the numpy forward folds a LayerNorm into a Linear that follows it only")
        first.weight_t, first.bias = _fold_affine(norm, first.weight_t, first.bias)

    def __call__(self, h: np.ndarray) -> np.ndarray:
        return _run(self.steps, self.standardise(h))


class NumpyGeneralNetwork:
    """`GeneralNetwork.forward` for one unpadded state: the same scores, (5, M + 1), in float64.

    Built from the module's parameters as they are now: `is_current` says whether the module has
    changed since (a training step, load_state_dict), and then it must be rebuilt.
    """

    def __init__(self, network: nn.Module):
        self.versions = _versions(network)
        self.node_in = _sequence(network.node_in)
        self.layers = [
            (_Attention(layer.attention, layer.norm1), _FeedForward(layer.feed, layer.norm2))
            for layer in network.layers
        ]
        self.uav_in = _sequence(network.uav_in)
        self.move_in = _sequence(network.move_in)
        self.context = _sequence(network.context)
        self.pair_node = _Linear(network.pair_node)
        self.pair_context = _Linear(network.pair_context)
        self.pair_move = _Linear(network.pair_move)
        self.pair_features = _Linear(network.pair_features)
        pair_out = _sequence(network.pair_out)
        if len(pair_out) != 2 or pair_out[0] is not _relu or not isinstance(pair_out[1], _Linear):
            raise TypeError("the numpy forward runs pair_out as ReLU then Linear only")
        self.pair_out_linear = pair_out[1]
        self.none_head = _sequence(network.none_head)

    def is_current(self, network: nn.Module) -> bool:
        """The module's parameters are the ones this was built from (none changed in place since)."""
        return _versions(network) == self.versions

    def __call__(self, nodes: np.ndarray, uav: np.ndarray, moves: np.ndarray, pairs: np.ndarray):
        """Scores of one state from `StateEncoder.encode`'s arrays (no batch axis): (5, M + 1)."""
        return self.batch(nodes[None], uav[None], moves[None], pairs[None])[0]

    def batch(self, nodes: np.ndarray, uav: np.ndarray, moves: np.ndarray, pairs: np.ndarray):
        """Scores of B states of one scenario (the same M, no padding), `encode`'s arrays stacked
        on a first axis: (B, 5, M + 1). One pass for a whole beam's slot."""
        b, m, _ = nodes.shape
        h = _run(
            self.node_in,
            np.concatenate([nodes, np.broadcast_to(uav[:, None, :], (b, m, uav.shape[1]))], axis=2),
        )
        for attention, feed in self.layers:
            h = h + attention(h)
            h = h + feed(h)
        ctx = _run(
            self.context, np.concatenate([h.mean(axis=1), h.max(axis=1), _run(self.uav_in, uav)], axis=1)
        )
        move = _run(self.move_in, moves)  # (B, 5, w)
        hidden = (
            self.pair_node(h)[:, None, :, :]
            + (self.pair_context(ctx)[:, None, :] + self.pair_move(move))[:, :, None, :]
            + self.pair_features(pairs)
        )  # (B, 5, M, w)
        active = _relu(hidden)  # pair_out's ReLU, and what the (move, nobody) head pools
        node_scores = self.pair_out_linear(active)[..., 0]  # (B, 5, M)
        # unpadded states: every node is valid, so the pools over the valid nodes are over all
        pair_mean = np.add.reduce(active, axis=2) * (1.0 / m)
        pair_peak = active.max(axis=2) if m else np.zeros_like(move)  # torch: 0 with no valid node
        none_in = np.concatenate(
            [np.broadcast_to(ctx[:, None, :], (b, move.shape[1], ctx.shape[1])), move, pair_mean, pair_peak],
            axis=2,
        )
        none_scores = _run(self.none_head, none_in)  # (B, 5, 1)
        return np.concatenate([none_scores, node_scores], axis=2)
