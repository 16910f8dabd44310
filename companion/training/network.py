"""The pattern-pad detector: a small anchor-free YOLOX-style network with CBAM attention (the A-YOLOX paper's §3.2).

CSP backbone (strides 2..32), CBAM after each of the three output stages (switchable, for the
Table 4 ablation), a light PAFPN neck, and YOLOX's decoupled head (classification apart from
box regression + objectness) on strides 8, 16, 32. The exported graph takes a BGR 0..255 image
and gives one [1, N, 5 + C] output in the layout of a YOLOX export (raw box offsets and log
sizes in grid cells; sigmoid objectness and class scores), so that the product's YOLOX decoder
reads it. Needs torch (the `train` extra).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

STRIDES = (8, 16, 32)
ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU}


class ConvBnAct(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1, groups: int = 1, act: str = "silu"):
        super().__init__(nn.Conv2d(c_in, c_out, k, s, k // 2, groups=groups, bias=False), nn.BatchNorm2d(c_out),
                         ACTIVATIONS[act](inplace=True))


class GhostConv(nn.Module):
    """GhostNet's module (the Ghost-YOLOv11n paper's §3.1.3, as ultralytics builds it): a primary convolution
    gives half the output channels, a cheap depthwise 5x5 convolution of those gives the other
    half ("ghost" features), concatenated. Same in/out channels and stride as the conv it replaces."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1, act: str = "silu"):
        super().__init__()
        h = c_out // 2
        self.primary = ConvBnAct(c_in, h, k, s, act=act)
        self.cheap = ConvBnAct(h, c_out - h, 5, 1, groups=h, act=act)

    def forward(self, x):
        y = self.primary(x)
        return torch.cat([y, self.cheap(y)], 1)


@dataclass(frozen=True)
class Layers:
    """Which convolution and activation the network is built of (the variants of the Ghost-YOLOv11n paper's Table 3):
    silu (standard convolutions, SiLU: the baseline), relu (the same with ReLU: the NPU-friendly
    one), ghost (GhostConv in place of every standard convolution, SiLU). Depthwise convolutions
    stay depthwise; the 1x1 prediction layers stay plain."""

    act: str = "silu"
    ghost: bool = False

    def conv(self, c_in: int, c_out: int, k: int = 1, s: int = 1, groups: int = 1) -> nn.Module:
        if self.ghost and groups == 1:
            return GhostConv(c_in, c_out, k, s, self.act)
        return ConvBnAct(c_in, c_out, k, s, groups, self.act)


VARIANTS = {"silu": Layers("silu"), "relu": Layers("relu"), "ghost": Layers("silu", ghost=True)}
STANDARD = VARIANTS["silu"]


class DepthwiseSeparable(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, k: int = 3, s: int = 1, layers: Layers = STANDARD):
        super().__init__(ConvBnAct(c_in, c_in, k, s, groups=c_in, act=layers.act), layers.conv(c_in, c_out, 1))


class Bottleneck(nn.Module):
    def __init__(self, c: int, layers: Layers = STANDARD):
        super().__init__()
        self.conv = nn.Sequential(layers.conv(c, c, 1), layers.conv(c, c, 3))

    def forward(self, x):
        return x + self.conv(x)


class CSPBlock(nn.Module):
    """Cross-stage partial block: half the channels go through the bottlenecks."""

    def __init__(self, c_in: int, c_out: int, n: int = 1, layers: Layers = STANDARD):
        super().__init__()
        h = c_out // 2
        self.a = layers.conv(c_in, h)
        self.b = layers.conv(c_in, h)
        self.m = nn.Sequential(*(Bottleneck(h, layers) for _ in range(n)))
        self.out = layers.conv(2 * h, c_out)

    def forward(self, x):
        return self.out(torch.cat([self.m(self.a(x)), self.b(x)], 1))


class SPPF(nn.Module):
    def __init__(self, c: int, layers: Layers = STANDARD):
        super().__init__()
        self.reduce = layers.conv(c, c // 2)
        self.pool = nn.MaxPool2d(5, 1, 2)
        self.out = layers.conv(2 * c, c)

    def forward(self, x):
        x = self.reduce(x)
        p1 = self.pool(x)
        p2 = self.pool(p1)
        return self.out(torch.cat([x, p1, p2, self.pool(p2)], 1))


class CBAM(nn.Module):
    """Channel attention (shared MLP over max- and average-pooled channels), then spatial
    attention (a 7x7 convolution over the channel-wise max and mean): the A-YOLOX paper's Eqs. 1-2."""

    def __init__(self, c: int, reduction: int = 8, kernel: int = 7):
        super().__init__()
        self.mlp = nn.Sequential(nn.Conv2d(c, max(c // reduction, 4), 1), nn.ReLU(inplace=True), nn.Conv2d(max(c // reduction, 4), c, 1))
        self.spatial = nn.Conv2d(2, 1, kernel, padding=kernel // 2)

    def forward(self, x):
        channel = torch.sigmoid(self.mlp(torch.amax(x, dim=(2, 3), keepdim=True)) + self.mlp(torch.mean(x, dim=(2, 3), keepdim=True)))
        x = x * channel
        spatial = torch.sigmoid(self.spatial(torch.cat([torch.amax(x, 1, keepdim=True), torch.mean(x, 1, keepdim=True)], 1)))
        return x * spatial


class Backbone(nn.Module):
    def __init__(self, attention: bool, widths=(16, 24, 48, 80, 112), layers: Layers = STANDARD):
        super().__init__()
        w, c = widths, layers.conv
        self.stem = c(3, w[0], 3, 2)
        self.dark2 = c(w[0], w[1], 3, 2)
        self.dark3 = nn.Sequential(c(w[1], w[2], 3, 2), CSPBlock(w[2], w[2], 1, layers))
        self.dark4 = nn.Sequential(c(w[2], w[3], 3, 2), CSPBlock(w[3], w[3], 1, layers))
        self.dark5 = nn.Sequential(c(w[3], w[4], 3, 2), SPPF(w[4], layers), CSPBlock(w[4], w[4], 1, layers))
        make = (lambda c: CBAM(c)) if attention else (lambda c: nn.Identity())
        self.att3, self.att4, self.att5 = make(w[2]), make(w[3]), make(w[4])
        self.out_channels = (w[1], w[2], w[3], w[4])  # strides 4, 8, 16, 32

    def forward(self, x):
        c2 = self.dark2(self.stem(x))
        c3 = self.att3(self.dark3(c2))
        c4 = self.att4(self.dark4(c3))
        c5 = self.att5(self.dark5(c4))
        return c2, c3, c4, c5


class PAFPN(nn.Module):
    """Top-down then bottom-up over strides 8..32. stride4_width > 0 takes the top-down path one
    level further, to the backbone's stride-4 feature, and back up before the stride-8 output: the
    head's levels stay 8/16/32 (the same export), but the stride-8 boxes are computed from features
    at twice the resolution (for the smallest patterns, whose boxes are a few cells wide)."""

    def __init__(self, c2: int, c3: int, c4: int, c5: int, width: int = 48, layers: Layers = STANDARD,
                 stride4_width: int = 0):
        super().__init__()
        c = layers.conv
        self.lat5 = c(c5, width)
        self.top4 = CSPBlock(width + c4, width, 1, layers)
        self.lat4 = c(width, width)
        self.top3 = CSPBlock(width + c3, width, 1, layers)
        self.down3 = c(width, width, 3, 2)
        self.bottom4 = CSPBlock(2 * width, width, 1, layers)
        self.down4 = c(width, width, 3, 2)
        self.bottom5 = CSPBlock(2 * width, width, 1, layers)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.stride4 = stride4_width > 0
        if self.stride4:
            self.lat3 = c(width, stride4_width)
            self.top2 = CSPBlock(stride4_width + c2, stride4_width, 1, layers)
            self.down2 = c(stride4_width, width, 3, 2)
            self.bottom3 = CSPBlock(2 * width, width, 1, layers)

    def forward(self, feats):
        c2, c3, c4, c5 = feats
        p5 = self.lat5(c5)
        p4 = self.lat4(self.top4(torch.cat([self.up(p5), c4], 1)))
        p3 = self.top3(torch.cat([self.up(p4), c3], 1))
        if self.stride4:
            p2 = self.top2(torch.cat([self.up(self.lat3(p3)), c2], 1))
            p3 = self.bottom3(torch.cat([self.down2(p2), p3], 1))
        n4 = self.bottom4(torch.cat([self.down3(p3), p4], 1))
        n5 = self.bottom5(torch.cat([self.down4(n4), p5], 1))
        return p3, n4, n5


class DecoupledHead(nn.Module):
    """YOLOX's head: per level, a 1x1 stem, then a classification branch and a regression
    branch (box + objectness)."""

    def __init__(self, classes: int, c_in: int = 48, width: int = 48, layers: Layers = STANDARD):
        super().__init__()
        self.classes = classes
        self.stems = nn.ModuleList(layers.conv(c_in, width) for _ in STRIDES)

        def branch():
            return nn.Sequential(DepthwiseSeparable(width, width, layers=layers), DepthwiseSeparable(width, width, layers=layers))

        self.cls_convs = nn.ModuleList(branch() for _ in STRIDES)
        self.reg_convs = nn.ModuleList(branch() for _ in STRIDES)
        self.cls_preds = nn.ModuleList(nn.Conv2d(width, classes, 1) for _ in STRIDES)
        self.reg_preds = nn.ModuleList(nn.Conv2d(width, 4, 1) for _ in STRIDES)
        self.obj_preds = nn.ModuleList(nn.Conv2d(width, 1, 1) for _ in STRIDES)
        prior = -4.6  # sigmoid(-4.6) = 0.01: start sure there is nothing (as YOLOX does)
        for conv in (*self.cls_preds, *self.obj_preds):
            nn.init.constant_(conv.bias, prior)

    def forward(self, feats):
        """Per level [B, H*W, 4 + 1 + C]: raw box, objectness logit, class logits."""
        out = []
        for i, x in enumerate(feats):
            x = self.stems[i](x)
            c = self.cls_preds[i](self.cls_convs[i](x))
            r = self.reg_convs[i](x)
            y = torch.cat([self.reg_preds[i](r), self.obj_preds[i](r), c], 1)
            out.append(y.flatten(2).transpose(1, 2))
        return torch.cat(out, 1)


class PatternDetector(nn.Module):
    """The detector of both tasks. Defaults: the pattern-pad model (CBAM on, standard
    convolutions, SiLU); the drone detector is narrower, without CBAM, in one of the VARIANTS."""

    def __init__(self, classes: int = 2, attention: bool = True, layers: Layers = STANDARD,
                 widths: tuple[int, ...] = (16, 24, 48, 80, 112), neck_width: int = 48, stride4_width: int = 0):
        super().__init__()
        self.backbone = Backbone(attention, widths, layers)
        self.neck = PAFPN(*self.backbone.out_channels, width=neck_width, layers=layers, stride4_width=stride4_width)
        self.head = DecoupledHead(classes, neck_width, neck_width, layers)
        self.export_mode = False

    def forward(self, bgr: torch.Tensor) -> torch.Tensor:
        """bgr: [B, 3, S, S] in 0..255. Training: raw logits; export: YOLOX-export layout."""
        y = self.head(self.neck(self.backbone(bgr / 255.0)))
        if self.export_mode:
            y = torch.cat([y[..., :4], torch.sigmoid(y[..., 4:])], -1)
        return y


Detector = PatternDetector


def grids(size: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Cell (x, y) and stride of every output row, in the head's order."""
    cells, strides = [], []
    for s in STRIDES:
        n = size // s
        yy, xx = torch.meshgrid(torch.arange(n, device=device), torch.arange(n, device=device), indexing="ij")
        cells.append(torch.stack([xx.reshape(-1), yy.reshape(-1)], 1))
        strides.append(torch.full((n * n,), float(s), device=device))
    return torch.cat(cells).float(), torch.cat(strides)


def conv_bn_pairs(model: nn.Module) -> list[tuple[nn.Conv2d, nn.BatchNorm2d]]:
    """Every convolution with the BatchNorm that follows it in a Sequential (as in ConvBnAct)."""
    pairs = []
    for seq in model.modules():
        children = list(seq.children())
        pairs += [(c, b) for c, b in zip(children, children[1:]) if isinstance(c, nn.Conv2d) and isinstance(b, nn.BatchNorm2d)]
    return pairs


@torch.no_grad()
def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every BatchNorm into the convolution before it, as the ONNX export does: the conv keeps
    the folded kernel, the BN becomes the identity plus the folded bias (mean 0, variance 1 - eps,
    scale 1). The network computes the same function in eval mode; a stage that trains it with
    frozen BN (freeze_batchnorm) then has the parameters of the exported graph, whichever file
    (a checkpoint or an ONNX export) it started from."""
    for conv, bn in conv_bn_pairs(model):
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        bias = bn.bias - bn.running_mean * scale
        if conv.bias is not None:
            bias = bias + conv.bias * scale
            conv.bias.zero_()
        conv.weight.mul_(scale.reshape(-1, 1, 1, 1))
        bn.weight.fill_(1.0)
        bn.bias.copy_(bias)
        bn.running_mean.zero_()
        bn.running_var.fill_(1.0 - bn.eps)
    return model


def freeze_batchnorm(model: nn.Module) -> nn.Module:
    """BatchNorm layers in eval mode (their statistics fixed; scale and bias still learn), for
    fine-tuning a folded network: batch statistics would undo the fold."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
    return model


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
