"""Segmentation models chosen by name (seed 1 Sec. III-B), all built from torchvision blocks.

Every model maps a normalised image batch ``(N, 3, H_in, W_in)`` float32 to logits
``(N, C, H_out, W_out)`` (no softmax). Models:

``segnet-resnet50``
    The paper's setup (seed 1 uses SegNet from the Keras Image Segmentation Library with a
    ResNet50 base model, input 360x640, output 176x320, 3 classes). Encoder: torchvision's
    ResNet50 up to ``layer3`` (stride 16, 1024 channels), as the Keras library's SegNet decoder
    starts from the fourth-level feature map. Decoder: a 1x1 reduction to 512 channels, then
    three SegNet-style learned-upsampling blocks (2x transposed convolution + 3x3 conv + batch
    norm + ReLU; 512 -> 256 -> 128 -> 64 channels), bringing the map to stride 2, and a 3x3
    classifier. **Output size:** the stride-2 decoder map is resized (bilinear,
    ``align_corners=False``) to ``output_size``; with ``output_size=None`` it is
    ``(H_in // 2, W_in // 2)``. For the paper, 360x640 in gives a 184x320 decoder map (ResNet
    rounds 45 rows up to 23 at stride 16), resized to the configured 176x320. (The Keras library
    reaches 176x320 by cropping its 352x640 network input; we keep the full image and resize.)

``lraspp-mobilenetv3``
    torchvision's LR-ASPP with a MobileNetV3-Large backbone: the fast CPU model for real-time
    use on the robot. Its own output is at the input size; it is resized to ``output_size``
    when one is given. BatchNorm momentum 0.1 instead of torchvision's 0.01 (from-scratch
    training is short here).

``tiny-unet``
    A very small two-level U-Net (16/32/64 channels, ~60k parameters) for tests and quick runs.
    Output at the input size unless ``output_size`` is given.

No weights can be downloaded in this project; everything trains from scratch
(``pretrained=False``). ``pretrained=True`` loads torchvision's ImageNet backbone weights through
its weights API (it needs network access or a populated torch hub cache).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from agrivision.classes import NUM_CROP_ROW_CLASSES
from agrivision.config import SEGMENTATION_MODELS
from agrivision.errors import ConfigError

#: Names accepted by :func:`build_model` (declared in the config, which must not import torch).
MODEL_NAMES: tuple[str, ...] = SEGMENTATION_MODELS
DEFAULT_NUM_CLASSES = NUM_CROP_ROW_CLASSES
#: Stride of the segnet-resnet50 output before the final resize (SegNet decoder output).
SEGNET_OUTPUT_STRIDE = 2
#: Channels of the segnet-resnet50 decoder blocks (after the 1x1 reduction of layer3).
SEGNET_DECODER_CHANNELS: tuple[int, ...] = (512, 256, 128, 64)
#: Channels of the three tiny-unet levels.
TINY_UNET_CHANNELS: tuple[int, int, int] = (16, 32, 64)
#: BatchNorm running-statistics momentum of lraspp-mobilenetv3 (PyTorch's default).
BATCHNORM_MOMENTUM = 0.1
#: Channels of the ResNet50 ``layer3`` output.
_RESNET50_LAYER3_CHANNELS = 1024

Size = tuple[int, int]


def _resize_logits(logits: torch.Tensor, size: Size | None) -> torch.Tensor:
    """Bilinearly resize ``(N, C, h, w)`` logits to ``size`` (no-op when already that size)."""
    if size is None or tuple(logits.shape[-2:]) == tuple(size):
        return logits
    return F.interpolate(logits, size=tuple(size), mode="bilinear", align_corners=False)


def _conv_bn_relu(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class SegNetResNet50(nn.Module):
    """ResNet50 encoder (to ``layer3``, stride 16) + SegNet-style learned-upsampling decoder.

    Args:
        num_classes: output classes ``C``.
        output_size: ``(H_out, W_out)`` of the logits; ``None``: ``(H_in // 2, W_in // 2)``.
        pretrained: load torchvision's ImageNet ResNet50 weights into the encoder.
    """

    def __init__(self, num_classes: int = DEFAULT_NUM_CLASSES, output_size: Size | None = None,
                 pretrained: bool = False) -> None:
        super().__init__()
        from torchvision.models import ResNet50_Weights, resnet50

        weights = ResNet50_Weights.IMAGENET1K_V2 if pretrained else None
        backbone = resnet50(weights=weights)
        self.encoder = nn.Sequential(backbone.conv1, backbone.bn1, backbone.relu,
                                     backbone.maxpool, backbone.layer1, backbone.layer2,
                                     backbone.layer3)
        ch = SEGNET_DECODER_CHANNELS
        self.reduce = nn.Sequential(nn.Conv2d(_RESNET50_LAYER3_CHANNELS, ch[0], 1, bias=False),
                                    nn.BatchNorm2d(ch[0]), nn.ReLU(inplace=True))
        blocks = []
        for c_in, c_out in zip(ch[:-1], ch[1:], strict=True):
            blocks.append(nn.Sequential(
                nn.ConvTranspose2d(c_in, c_out, kernel_size=2, stride=2, bias=False),
                nn.BatchNorm2d(c_out), nn.ReLU(inplace=True), _conv_bn_relu(c_out, c_out)))
        self.decoder = nn.Sequential(*blocks)
        self.classifier = nn.Conv2d(ch[-1], num_classes, 3, padding=1)
        self.output_size = None if output_size is None else (int(output_size[0]),
                                                             int(output_size[1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 3, H, W)`` -> logits ``(N, C, H_out, W_out)``."""
        size = self.output_size or (x.shape[-2] // SEGNET_OUTPUT_STRIDE,
                                    x.shape[-1] // SEGNET_OUTPUT_STRIDE)
        y = self.classifier(self.decoder(self.reduce(self.encoder(x))))
        return _resize_logits(y, size)


class LRASPPMobileNetV3(nn.Module):
    """torchvision LR-ASPP MobileNetV3-Large returning a logits tensor (not a dict).

    Args:
        num_classes: output classes ``C``.
        output_size: ``(H_out, W_out)``; ``None``: the input size.
        pretrained: load torchvision's ImageNet MobileNetV3-Large weights into the backbone
            (the COCO segmentation weights have 21 classes and do not fit ``C = 3``).
    """

    def __init__(self, num_classes: int = DEFAULT_NUM_CLASSES, output_size: Size | None = None,
                 pretrained: bool = False) -> None:
        super().__init__()
        from torchvision.models import MobileNet_V3_Large_Weights
        from torchvision.models.segmentation import lraspp_mobilenet_v3_large

        backbone_weights = MobileNet_V3_Large_Weights.IMAGENET1K_V1 if pretrained else None
        self.net = lraspp_mobilenet_v3_large(weights=None, weights_backbone=backbone_weights,
                                             num_classes=num_classes)
        # torchvision's MobileNetV3 keeps BN running statistics with momentum 0.01, tuned for
        # long ImageNet runs; from scratch on a few hundred frames (a few hundred steps) the
        # eval-mode statistics then lag the weights and validation (early stopping) sees a
        # different network. PyTorch's default 0.1 tracks them within ~20 steps.
        for module in self.net.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.momentum = BATCHNORM_MOMENTUM
        self.output_size = None if output_size is None else (int(output_size[0]),
                                                             int(output_size[1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 3, H, W)`` -> logits ``(N, C, H_out, W_out)``."""
        return _resize_logits(self.net(x)["out"], self.output_size)


class TinyUNet(nn.Module):
    """A two-level U-Net (max-pool down, transposed-conv up, skip concatenation).

    Args:
        num_classes: output classes ``C``.
        output_size: ``(H_out, W_out)``; ``None``: the input size.
        pretrained: must be False (there are no weights for this model).
    """

    def __init__(self, num_classes: int = DEFAULT_NUM_CLASSES, output_size: Size | None = None,
                 pretrained: bool = False) -> None:
        super().__init__()
        if pretrained:
            raise ConfigError("model tiny-unet: no pretrained weights exist (pretrained=False)")
        c1, c2, c3 = TINY_UNET_CHANNELS
        self.enc1 = _conv_bn_relu(3, c1)
        self.enc2 = _conv_bn_relu(c1, c2)
        self.enc3 = _conv_bn_relu(c2, c3)
        self.up2 = nn.ConvTranspose2d(c3, c2, kernel_size=2, stride=2)
        self.dec2 = _conv_bn_relu(2 * c2, c2)
        self.up1 = nn.ConvTranspose2d(c2, c1, kernel_size=2, stride=2)
        self.dec1 = _conv_bn_relu(2 * c1, c1)
        self.head = nn.Conv2d(c1, num_classes, 1)
        self.output_size = None if output_size is None else (int(output_size[0]),
                                                             int(output_size[1]))

    @staticmethod
    def _match(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """Resize ``x`` to ``ref``'s spatial size (odd input sizes lose a pixel when pooled)."""
        if x.shape[-2:] == ref.shape[-2:]:
            return x
        return F.interpolate(x, size=tuple(ref.shape[-2:]), mode="nearest")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 3, H, W)`` -> logits ``(N, C, H_out, W_out)``."""
        e1 = self.enc1(x)
        e2 = self.enc2(F.max_pool2d(e1, 2))
        e3 = self.enc3(F.max_pool2d(e2, 2))
        d2 = self.dec2(torch.cat([self._match(self.up2(e3), e2), e2], dim=1))
        d1 = self.dec1(torch.cat([self._match(self.up1(d2), e1), e1], dim=1))
        return _resize_logits(self.head(d1), self.output_size)


_BUILDERS: dict[str, Callable[..., nn.Module]] = {
    "segnet-resnet50": SegNetResNet50,
    "lraspp-mobilenetv3": LRASPPMobileNetV3,
    "tiny-unet": TinyUNet,
}


def build_model(name: str, num_classes: int = DEFAULT_NUM_CLASSES, pretrained: bool = False,
                output_size: Size | None = None) -> nn.Module:
    """Build a segmentation model by name.

    Args:
        name: one of :data:`MODEL_NAMES`.
        num_classes: output classes ``C`` (seed 1: 3, background / crop / lane).
        pretrained: load torchvision's ImageNet backbone weights (needs network access or a
            cached download; never possible in this project's tests).
        output_size: ``(H_out, W_out)`` of the logits; ``None``: the model's native size
            (``segnet-resnet50``: half the input; the others: the input size).

    Returns:
        A module mapping ``(N, 3, H_in, W_in)`` float32 to logits ``(N, C, H_out, W_out)``.

    Raises:
        ConfigError: unknown name (the message lists :data:`MODEL_NAMES`) or bad sizes.
    """
    if name not in _BUILDERS:
        raise ConfigError(f"model: unknown name {name!r}; choose one of {', '.join(MODEL_NAMES)}")
    if num_classes < 1:
        raise ConfigError(f"model {name}: num_classes must be >= 1, got {num_classes}")
    if output_size is not None and (len(output_size) != 2 or min(output_size) < 1):
        raise ConfigError(f"model {name}: output_size must be (H, W) >= 1, got {output_size}")
    return _BUILDERS[name](num_classes=num_classes, output_size=output_size,
                           pretrained=pretrained)
