"""Cost-map encoders of Neural A*: a U-Net with a VGG-16-BN backbone and a plain 4-layer CNN.

:class:`UNetVGG16BN` is the encoder of the ICML 2021 paper (there built with
segmentation-models-pytorch, ``Unet("vgg16_bn", encoder_depth=4, decoder_channels=(256,
128, 64, 32), encoder_weights=None)``), written here directly in torch with the same
graph, randomly initialised:

* encoder: the VGG-16-BN convolution stages (conv 3×3 + BN + ReLU; 64, 64 | pool, 128, 128
  | pool, 256 × 3 | pool, 512 × 3 | pool, 512 × 3), i.e. features at 1, 1/2, 1/4, 1/8 and
  1/16 of the input size;
* a centre block (two conv + BN + ReLU at 512 channels) on the 1/16 features;
* four decoder blocks, each: nearest ×2 upsampling, concatenation with the encoder
  feature of that size (512, 256, 128 channels, none for the last), two conv + BN + ReLU,
  giving 256, 128, 64, 32 channels; the full-resolution encoder stage is not used as a skip;
* a 3×3 convolution to one channel.

:class:`PlainCNN` is the repository's ``CNN`` encoder: conv 3×3 + BN + ReLU blocks with 32,
64, 128, 256 channels and a last conv + BN to one channel.

Both return raw scores (B, 1, H, W); :class:`trailblazer.models.neural_astar.NeuralAstar`
turns them into costs with a sigmoid, as published. Under a bfloat16 autocast (the
``precision="bf16"`` option of Neural A*) both run their body in bfloat16 and their last
layer in float32, so the scores that reach the planner are full float32 values rather than
bfloat16's 8-bit-mantissa steps (which would create ties the float32 search resolves
differently).
"""

from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F
from torch import nn

from trailblazer.errors import InputError

__all__ = ["UNetVGG16BN", "PlainCNN", "build_encoder", "ENCODERS"]

_VGG16_STAGES = ((64, 64), (128, 128), (256, 256, 256), (512, 512, 512), (512, 512, 512))


def _float32(x: torch.Tensor) -> torch.autocast:
    """Leave any autocast on ``x``'s device for the block inside (the last layer)."""
    return torch.autocast(x.device.type, enabled=False)


def _conv_bn_relu(cin: int, cout: int, bias: bool) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, padding=1, bias=bias),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]


class UNetVGG16BN(nn.Module):
    """U-Net with a VGG-16-BN encoder of depth 4 (see the module docstring).

    Parameters
    ----------
    in_channels : int
        Input channels (2 for Neural A*: map, start + goal).
    decoder_channels : tuple of int
        Output channels of the four decoder blocks.

    Notes
    -----
    Inputs whose sides are not multiples of 16 are zero-padded to the next multiple and the
    output is cropped back, so any (H, W) works.

    Examples
    --------
    >>> net = UNetVGG16BN(2)
    >>> net(torch.zeros(1, 2, 20, 33)).shape
    torch.Size([1, 1, 20, 33])
    """

    depth = 4

    def __init__(
        self, in_channels: int = 2, decoder_channels: tuple[int, ...] = (256, 128, 64, 32)
    ) -> None:
        super().__init__()
        if len(decoder_channels) != self.depth:
            raise InputError(f"decoder_channels needs {self.depth} entries")
        stages: list[nn.Module] = []
        cin = in_channels
        for k, widths in enumerate(_VGG16_STAGES[: self.depth + 1]):
            layers: list[nn.Module] = [nn.MaxPool2d(2, 2)] if k > 0 else []
            for w in widths:
                layers += _conv_bn_relu(cin, w, bias=True)
                cin = w
            stages.append(nn.Sequential(*layers))
        self.stages = nn.ModuleList(stages)
        enc_ch = [s[-1] for s in _VGG16_STAGES[: self.depth + 1]]  # 64, 128, 256, 512, 512
        head = enc_ch[-1]
        self.center = nn.Sequential(
            *_conv_bn_relu(head, head, False), *_conv_bn_relu(head, head, False)
        )
        skips = [*enc_ch[1:-1][::-1], 0]  # 512, 256, 128, 0
        ins = [head, *decoder_channels[:-1]]
        self.blocks = nn.ModuleList(
            nn.Sequential(*_conv_bn_relu(i + s, o, False), *_conv_bn_relu(o, o, False))
            for i, s, o in zip(ins, skips, decoder_channels, strict=True)
        )
        self.head = nn.Conv2d(decoder_channels[-1], 1, 3, padding=1)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.stages.modules():  # as torchvision's VGG
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        for m in [*self.center.modules(), *self.blocks.modules()]:  # as smp's decoder
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_uniform_(m.weight, mode="fan_in", nonlinearity="relu")
        for m in self.modules():
            if isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.xavier_uniform_(self.head.weight)
        if self.head.bias is not None:  # always: the head is built with a bias
            nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, 1, H, W) raw scores."""
        H, W = x.shape[-2:]
        m = 2**self.depth
        ph, pw = (-H) % m, (-W) % m
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        x = self.center(feats[-1])
        skips = feats[1:-1][::-1]
        for k, block in enumerate(self.blocks):
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            if k < len(skips):
                x = torch.cat([x, skips[k]], dim=1)
            x = block(x)
        with _float32(x):
            out: torch.Tensor = self.head(x.float())[..., :H, :W]
        return out


class PlainCNN(nn.Module):
    """The repository's CNN encoder: 3×3 conv + BN + ReLU blocks, last block without ReLU.

    Examples
    --------
    >>> PlainCNN(2)(torch.zeros(3, 2, 9, 7)).shape
    torch.Size([3, 1, 9, 7])
    """

    def __init__(
        self, in_channels: int = 2, channels: tuple[int, ...] = (32, 64, 128, 256)
    ) -> None:
        super().__init__()
        chans = [in_channels, *channels, 1]
        layers: list[nn.Module] = []
        for cin, cout in itertools.pairwise(chans):
            layers += [nn.Conv2d(cin, cout, 3, 1, 1), nn.BatchNorm2d(cout), nn.ReLU()]
        self.model = nn.Sequential(*layers[:-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, 1, H, W) raw scores."""
        x = self.model[:-2](x)
        with _float32(x):
            out: torch.Tensor = self.model[-2:](x.float())
        return out


ENCODERS = {"unet": UNetVGG16BN, "cnn": PlainCNN}


def build_encoder(name: str, in_channels: int = 2) -> nn.Module:
    """An encoder by name: ``"unet"`` (U-Net VGG-16-BN, the paper's) or ``"cnn"``."""
    if name not in ENCODERS:
        raise InputError(f"unknown encoder {name!r}; choose one of {sorted(ENCODERS)}")
    return ENCODERS[name](in_channels)
