"""SegFormer: the Mix Transformer (MiT) encoder and the all-MLP decoder (Xie et al., NeurIPS 2021).

Contract
- input: pixel_values (B, 3, H, W) float32, normalised by `image_to_tensor`; any H, W >= 32.
- encoder: 4 stages. Stage i embeds the previous map with an overlapping patch embedding (a conv
  with padding kernel // 2, so the grid rounds up: (h_1, w_1) = ceil((H, W) / 4), then ceil of
  half per stage) into C_i channels, then runs `depths[i]` blocks of efficient self-attention
  (keys and values spatially reduced by a conv with kernel = stride = sr_i) and Mix-FFN.
- decoder: each stage projected to `decoder_hidden_size` channels, upsampled to stage 1's grid,
  fused by a 1x1 conv + BN + ReLU, classified by a 1x1 conv.
- output: `SegmentationOutput` with logits (B, classes, h_1, w_1), `stage_hw`, and with
  `output_attentions=True` the softmax attention probabilities of every block,
  (B, heads_i, h_i * w_i, keys_i).
- state-dict names: those of the checkpoint files of transformers' SegformerForSemanticSegmentation
  (`segformer.encoder.block.0.0.attention.self.query.weight`, `decode_head.linear_c.0.proj.weight`,
  ...), so a `model.safetensors` written by its `save_pretrained` loads with `strict=True`.

Tokens are kept as (B, N, C) with N = h * w row-major. That buffer *is* the (B, C, h, w) map in
channels-last layout, so going between tokens and maps for the convolutions costs no copy; the
conv weights are stored channels-last so the convs keep that layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from skyseg_edge.models.base import SegmentationOutput, check_pixel_values, init_weights


@dataclass(frozen=True)
class SegformerConfig:
    """One SegFormer variant. Defaults are shared by B0-B5 (SegFormer paper, Table 6 / mmseg configs)."""

    hidden_sizes: tuple[int, int, int, int]
    depths: tuple[int, int, int, int]
    decoder_hidden_size: int
    num_attention_heads: tuple[int, int, int, int] = (1, 2, 5, 8)
    sr_ratios: tuple[int, int, int, int] = (8, 4, 2, 1)
    patch_sizes: tuple[int, int, int, int] = (7, 3, 3, 3)
    strides: tuple[int, int, int, int] = (4, 2, 2, 2)
    mlp_ratio: int = 4
    #: Stochastic depth, growing linearly over the blocks to this rate (training only).
    drop_path_rate: float = 0.1
    #: Dropout before the classifier (training only).
    classifier_dropout: float = 0.1


#: The variants of the SegFormer paper (Table 6), as in transformers' nvidia/mit-b0..b2 configs.
SEGFORMER_CONFIGS: dict[str, SegformerConfig] = {
    "segformer-b0": SegformerConfig(hidden_sizes=(32, 64, 160, 256), depths=(2, 2, 2, 2), decoder_hidden_size=256),
    "segformer-b1": SegformerConfig(hidden_sizes=(64, 128, 320, 512), depths=(2, 2, 2, 2), decoder_hidden_size=256),
    "segformer-b2": SegformerConfig(hidden_sizes=(64, 128, 320, 512), depths=(3, 4, 6, 3), decoder_hidden_size=768),
}


def tokens_to_map(tokens: Tensor, hw: tuple[int, int]) -> Tensor:
    """(B, h * w, C) -> (B, C, h, w), a channels-last view of the same memory."""
    return tokens.transpose(1, 2).unflatten(2, hw)


def map_to_tokens(feature_map: Tensor) -> Tensor:
    """(B, C, h, w) -> (B, h * w, C); a view when the map is channels-last."""
    return feature_map.flatten(2).transpose(1, 2)


class OverlapPatchEmbedding(nn.Module):
    """Strided conv with padding kernel // 2, then LayerNorm: (B, C_in, H, W) -> tokens (B, h*w, C), (h, w)."""

    def __init__(self, patch_size: int, stride: int, in_channels: int, hidden_size: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, hidden_size, kernel_size=patch_size, stride=stride, padding=patch_size // 2)
        self.layer_norm = nn.LayerNorm(hidden_size)

    def forward(self, feature_map: Tensor) -> tuple[Tensor, tuple[int, int]]:
        embedded = self.proj(feature_map)
        hw = (embedded.shape[2], embedded.shape[3])
        return self.layer_norm(map_to_tokens(embedded)), hw


class EfficientSelfAttention(nn.Module):
    """Multi-head attention whose keys and values come from the grid reduced by a conv (kernel = stride = sr).

    tokens (B, N, C) on grid (h, w) -> context (B, N, C), and the probabilities (B, heads, N, M)
    when asked, M = (h // sr) * (w // sr) (M = N for sr = 1).
    """

    def __init__(self, hidden_size: int, num_heads: int, sr_ratio: int) -> None:
        super().__init__()
        if hidden_size % num_heads:
            raise ValueError(f"hidden size {hidden_size} is not a multiple of {num_heads} heads")
        self.num_heads = num_heads
        self.head_dim = hidden_size // num_heads
        self.scale = self.head_dim**-0.5
        self.query = nn.Linear(hidden_size, hidden_size)
        self.key = nn.Linear(hidden_size, hidden_size)
        self.value = nn.Linear(hidden_size, hidden_size)
        self.sr_ratio = sr_ratio
        if sr_ratio > 1:
            self.sr = nn.Conv2d(hidden_size, hidden_size, kernel_size=sr_ratio, stride=sr_ratio)
            self.layer_norm = nn.LayerNorm(hidden_size)

    def split_heads(self, tokens: Tensor) -> Tensor:
        """(B, N, heads * d) -> (B, heads, N, d), a view."""
        return tokens.unflatten(2, (self.num_heads, self.head_dim)).transpose(1, 2)

    def forward(self, tokens: Tensor, hw: tuple[int, int], output_attentions: bool) -> tuple[Tensor, Tensor | None]:
        query = self.split_heads(self.query(tokens))
        reduced = tokens
        if self.sr_ratio > 1:
            reduced = self.layer_norm(map_to_tokens(self.sr(tokens_to_map(tokens, hw))))
        key = self.split_heads(self.key(reduced))
        value = self.split_heads(self.value(reduced))
        if output_attentions:
            # Eager path: the probabilities are wanted, and torch's flop counter sees these matmuls.
            probs = torch.matmul(query * self.scale, key.transpose(-2, -1)).softmax(dim=-1)
            context = torch.matmul(probs, value)
        else:
            probs = None
            context = F.scaled_dot_product_attention(query, key, value)
        return context.transpose(1, 2).flatten(2), probs


class SelfOutput(nn.Module):
    """The attention's output projection, (B, N, C) -> (B, N, C)."""

    def __init__(self, hidden_size: int) -> None:
        super().__init__()
        self.dense = nn.Linear(hidden_size, hidden_size)

    def forward(self, context: Tensor) -> Tensor:
        return self.dense(context)


class Attention(nn.Module):
    """Efficient self-attention and its output projection (nested as `self` / `output` in HF's names)."""

    def __init__(self, hidden_size: int, num_heads: int, sr_ratio: int) -> None:
        super().__init__()
        self.self = EfficientSelfAttention(hidden_size, num_heads, sr_ratio)
        self.output = SelfOutput(hidden_size)

    def forward(self, tokens: Tensor, hw: tuple[int, int], output_attentions: bool) -> tuple[Tensor, Tensor | None]:
        context, probs = self.self(tokens, hw, output_attentions)
        return self.output(context), probs


class DepthwiseConv(nn.Module):
    """3x3 depthwise conv on the token grid, (B, N, C) -> (B, N, C): Mix-FFN's positional signal."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(channels, channels, kernel_size=3, padding=1, groups=channels)

    def forward(self, tokens: Tensor, hw: tuple[int, int]) -> Tensor:
        return map_to_tokens(self.dwconv(tokens_to_map(tokens, hw)))


class MixFFN(nn.Module):
    """Linear C -> 4C, 3x3 depthwise conv, GELU, linear 4C -> C; (B, N, C) -> (B, N, C)."""

    def __init__(self, hidden_size: int, mlp_ratio: int) -> None:
        super().__init__()
        inner = hidden_size * mlp_ratio
        self.dense1 = nn.Linear(hidden_size, inner)
        self.dwconv = DepthwiseConv(inner)
        self.intermediate_act_fn = nn.GELU()
        self.dense2 = nn.Linear(inner, hidden_size)

    def forward(self, tokens: Tensor, hw: tuple[int, int]) -> Tensor:
        return self.dense2(self.intermediate_act_fn(self.dwconv(self.dense1(tokens), hw)))


class DropPath(nn.Module):
    """Stochastic depth: in training, zero a sample's residual branch with probability p (else scale by 1/(1-p))."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = p

    def forward(self, branch: Tensor) -> Tensor:
        if not self.training or self.p == 0.0:
            return branch
        keep = torch.rand((branch.shape[0],) + (1,) * (branch.ndim - 1), device=branch.device) >= self.p
        return branch * keep / (1.0 - self.p)


class Block(nn.Module):
    """Pre-norm Transformer block: x + attention(LN(x)), then x + MixFFN(LN(x)); (B, N, C) -> (B, N, C)."""

    def __init__(self, hidden_size: int, num_heads: int, sr_ratio: int, mlp_ratio: int, drop_path: float) -> None:
        super().__init__()
        self.layer_norm_1 = nn.LayerNorm(hidden_size)
        self.attention = Attention(hidden_size, num_heads, sr_ratio)
        self.drop_path = DropPath(drop_path)
        self.layer_norm_2 = nn.LayerNorm(hidden_size)
        self.mlp = MixFFN(hidden_size, mlp_ratio)

    def forward(self, tokens: Tensor, hw: tuple[int, int], output_attentions: bool) -> tuple[Tensor, Tensor | None]:
        attended, probs = self.attention(self.layer_norm_1(tokens), hw, output_attentions)
        tokens = tokens + self.drop_path(attended)
        tokens = tokens + self.drop_path(self.mlp(self.layer_norm_2(tokens), hw))
        return tokens, probs


class MixTransformerEncoder(nn.Module):
    """MiT: (B, 3, H, W) -> 4 stage maps (B, C_i, h_i, w_i) (channels-last), their grids, and the attentions."""

    def __init__(self, config: SegformerConfig) -> None:
        super().__init__()
        in_channels = (3, *config.hidden_sizes[:-1])
        self.patch_embeddings = nn.ModuleList(
            OverlapPatchEmbedding(patch, stride, cin, cout)
            for patch, stride, cin, cout in zip(config.patch_sizes, config.strides, in_channels, config.hidden_sizes)
        )
        total_blocks = sum(config.depths)
        drop_rates = iter([config.drop_path_rate * i / max(total_blocks - 1, 1) for i in range(total_blocks)])
        self.block = nn.ModuleList(
            nn.ModuleList(
                Block(size, heads, sr, config.mlp_ratio, next(drop_rates))
                for _ in range(depth)
            )
            for size, heads, sr, depth in zip(
                config.hidden_sizes, config.num_attention_heads, config.sr_ratios, config.depths
            )
        )
        self.layer_norm = nn.ModuleList(nn.LayerNorm(size) for size in config.hidden_sizes)

    def forward(
        self, pixel_values: Tensor, output_attentions: bool
    ) -> tuple[list[Tensor], tuple[tuple[int, int], ...], tuple[Tensor, ...] | None]:
        stage_maps: list[Tensor] = []
        stage_hw: list[tuple[int, int]] = []
        attentions: list[Tensor] = []
        feature_map = pixel_values
        for embedding, blocks, norm in zip(self.patch_embeddings, self.block, self.layer_norm):
            tokens, hw = embedding(feature_map)
            for block in blocks:
                tokens, probs = block(tokens, hw, output_attentions)
                if probs is not None:
                    attentions.append(probs)
            feature_map = tokens_to_map(norm(tokens), hw)
            stage_maps.append(feature_map)
            stage_hw.append(hw)
        return stage_maps, tuple(stage_hw), tuple(attentions) if output_attentions else None


class StageProjection(nn.Module):
    """The decoder's per-stage linear layer, (B, N, C_i) -> (B, N, D)."""

    def __init__(self, in_channels: int, decoder_hidden_size: int) -> None:
        super().__init__()
        self.proj = nn.Linear(in_channels, decoder_hidden_size)

    def forward(self, tokens: Tensor) -> Tensor:
        return self.proj(tokens)


class AllMlpDecoder(nn.Module):
    """4 stage maps (B, C_i, h_i, w_i) -> logits (B, classes, h_1, w_1).

    Two computations of the same function:
    - reference (`fold_projections = False`), as published: each stage projected to D channels,
      upsampled to stage 1's grid, concatenated deepest first, fused by the 1x1 conv `linear_fuse`.
    - folded (the default): the fuse conv is linear and bilinear upsampling takes convex
      combinations of pixels, so the two commute. Each stage goes straight to the fused D channels
      by the product of its projection and its slice of `linear_fuse`, at its own resolution, and
      the upsampled results are summed. Equal up to float rounding, without the 4 * D-channel
      concatenation and its full-resolution 1x1 conv (for B1 at 600x400, 7.9 of 27.8 GFLOPs).
    `count_flops` counts the reference computation.
    """

    def __init__(self, config: SegformerConfig, num_classes: int) -> None:
        super().__init__()
        width = config.decoder_hidden_size
        self.linear_c = nn.ModuleList(StageProjection(size, width) for size in config.hidden_sizes)
        self.linear_fuse = nn.Conv2d(4 * width, width, kernel_size=1, bias=False)
        self.batch_norm = nn.BatchNorm2d(width)
        self.activation = nn.ReLU()
        self.dropout = nn.Dropout(config.classifier_dropout)
        self.classifier = nn.Conv2d(width, num_classes, kernel_size=1)
        self.fold_projections = True

    def forward(self, stage_maps: list[Tensor]) -> Tensor:
        out_hw = stage_maps[0].shape[2:]
        fuse = self.fuse_folded if self.fold_projections else self.fuse_reference
        fused = fuse(stage_maps, out_hw)
        return self.classifier(self.dropout(self.activation(self.batch_norm(fused))))

    def fuse_reference(self, stage_maps: list[Tensor], out_hw: torch.Size) -> Tensor:
        """Project, upsample, concatenate deepest first, 1x1 conv: (B, D, h_1, w_1)."""
        upsampled = [
            upsample(tokens_to_map(linear(map_to_tokens(feature_map)), feature_map.shape[2:]), out_hw)
            for feature_map, linear in zip(stage_maps, self.linear_c)
        ]
        return self.linear_fuse(torch.cat(upsampled[::-1], dim=1))

    def fuse_folded(self, stage_maps: list[Tensor], out_hw: torch.Size) -> Tensor:
        """Sum over stages of upsample(x_i @ (F_i P_i)^T + F_i b_i): (B, D, h_1, w_1)."""
        width = self.batch_norm.num_features
        fuse_slices = self.linear_fuse.weight.flatten(1).split(width, dim=1)[::-1]  # F_i, (D, D) each
        fused = None
        for feature_map, linear, fuse_slice in zip(stage_maps, self.linear_c, fuse_slices):
            weight = fuse_slice @ linear.proj.weight  # (D, C_i)
            bias = fuse_slice @ linear.proj.bias  # (D,)
            stage = F.linear(map_to_tokens(feature_map), weight, bias)  # (B, h_i * w_i, D)
            stage = upsample(tokens_to_map(stage, feature_map.shape[2:]), out_hw)
            fused = stage if fused is None else fused + stage
        return fused


def upsample(feature_map: Tensor, out_hw: torch.Size) -> Tensor:
    """Bilinear (align_corners=False) to `out_hw`, (B, C, h, w) -> (B, C, *out_hw), contiguous NCHW.

    NCHW because at batch 1 torch's bilinear upsampling takes a slow strided path on
    channels-last input (measured: 19 ms against 2.4 ms for a (1, 256, 50, 75) map, 2 threads).
    """
    feature_map = feature_map.contiguous()
    if feature_map.shape[2:] == out_hw:
        return feature_map
    return F.interpolate(feature_map, size=out_hw, mode="bilinear", align_corners=False)


class SegFormer(nn.Module):
    """SegFormer for semantic segmentation; see the module docstring for the contract."""

    def __init__(self, name: str, config: SegformerConfig, num_classes: int) -> None:
        super().__init__()
        self.name = name
        self.num_classes = num_classes
        self.config = config
        # Nested as transformers' `SegformerModel.encoder`, for its state-dict names.
        self.segformer = nn.ModuleDict({"encoder": MixTransformerEncoder(config)})
        self.decode_head = AllMlpDecoder(config, num_classes)
        init_weights(self, self.decode_head.classifier)
        self.to(memory_format=torch.channels_last)

    def forward(self, pixel_values: Tensor, output_attentions: bool = False) -> SegmentationOutput:
        check_pixel_values(pixel_values, self.name)
        stage_maps, stage_hw, attentions = self.segformer["encoder"](pixel_values, output_attentions)
        return SegmentationOutput(logits=self.decode_head(stage_maps), attentions=attentions, stage_hw=stage_hw)
