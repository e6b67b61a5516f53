"""SegFormer (Xie et al. 2021) built from a config, and the :class:`Segmenter` wrapper.

The network is ``transformers``' ``SegformerForSemanticSegmentation`` built
from a :class:`~transformers.SegformerConfig` only: nothing is downloaded, so
it works with ``HF_HUB_OFFLINE=1``. Users bring their own weights (a model
directory saved by :func:`trailblazer.segmentation.files.save_segmenter`).

The network has five output channels, channel ``k`` being semantic code
``k + 1`` (1 traversable … 5 water); code 0 (unknown, e.g. FLAIR snow) is the
ignore label of the loss. A :class:`Segmenter` adds what inference needs: the
names of the image bands the network was trained on, in order, and their
per-band normalisation.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trailblazer.devices import torch_device
from trailblazer.errors import InputError
from trailblazer.features.reflectance import to_reflectance
from trailblazer.segmentation.superclasses import SUPERCLASS_NAMES, TABLE_VERSION

__all__ = [
    "on_8bit_scale",
    "MIT_PRESETS",
    "NUM_LABELS",
    "IGNORE_INDEX",
    "DEFAULT_BANDS",
    "segformer_config",
    "build_segformer",
    "Segmenter",
    "make_segmenter",
]

log = logging.getLogger(__name__)

#: Number of classes the network predicts (semantic codes 1–5).
NUM_LABELS = 5
#: Target value ignored by the loss (semantic code 0).
IGNORE_INDEX = 255
#: Bands used when none are given.
DEFAULT_BANDS: tuple[str, ...] = ("red", "green", "blue")


def _mit(
    depths: list[int], decoder_hidden_size: int = 768, hidden_sizes: list[int] | None = None
) -> dict[str, Any]:
    """One Mix Transformer size (B1 … B5 share the stage widths 64, 128, 320, 512)."""
    return {
        "hidden_sizes": [64, 128, 320, 512] if hidden_sizes is None else hidden_sizes,
        "depths": depths,
        "decoder_hidden_size": decoder_hidden_size,
    }


#: Mix Transformer encoder sizes of the SegFormer paper (B0 … B5).
MIT_PRESETS: dict[str, dict[str, Any]] = {
    "mit-b0": _mit([2, 2, 2, 2], 256, [32, 64, 160, 256]),
    "mit-b1": _mit([2, 2, 2, 2], 256),
    "mit-b2": _mit([3, 4, 6, 3]),
    "mit-b3": _mit([3, 4, 18, 3]),
    "mit-b4": _mit([3, 8, 27, 3]),
    "mit-b5": _mit([3, 6, 40, 3]),
    # Not in the paper: a very small encoder for tests and quick experiments.
    "mit-tiny": {**_mit([1, 1, 1, 1], 32, [16, 32, 64, 96]), "num_attention_heads": [1, 2, 4, 4]},
}


def segformer_config(preset: str = "mit-b0", num_bands: int = 3, **overrides: Any) -> Any:
    """A ``SegformerConfig`` for a Mix Transformer preset with five labels.

    Parameters
    ----------
    preset : str
        ``"mit-b0"`` … ``"mit-b5"`` (the SegFormer paper's encoders), or
        ``"mit-tiny"`` (a very small encoder for tests).
    num_bands : int
        Number of input bands (3 for RGB, 4 with NIR, 5 for FLAIR's full stack).
    **overrides
        Any ``SegformerConfig`` field (e.g. ``hidden_sizes``, ``depths`` for a
        tiny test network).

    Raises
    ------
    InputError
        For an unknown preset or a band count < 1.
    """
    from transformers import SegformerConfig

    if preset not in MIT_PRESETS:
        raise InputError(f"unknown SegFormer preset {preset!r}; choose from {sorted(MIT_PRESETS)}")
    if int(num_bands) < 1:
        raise InputError(f"a SegFormer needs at least one input band, got {num_bands}")
    kw: dict[str, Any] = {
        "num_attention_heads": [1, 2, 5, 8],
        "sr_ratios": [8, 4, 2, 1],
        **MIT_PRESETS[preset],
        "num_channels": int(num_bands),
        "num_labels": NUM_LABELS,
        "id2label": {i: SUPERCLASS_NAMES[i + 1] for i in range(NUM_LABELS)},
        "label2id": {SUPERCLASS_NAMES[i + 1]: i for i in range(NUM_LABELS)},
        "semantic_loss_ignore_index": IGNORE_INDEX,
    }
    kw.update(overrides)
    return SegformerConfig(**kw)


def build_segformer(config: Any, *, seed: int = 0) -> Any:
    """A randomly initialised ``SegformerForSemanticSegmentation`` from ``config``.

    Parameters
    ----------
    config : SegformerConfig
    seed : int
        Seed of the weight initialisation (the global torch RNG is restored after).
    """
    import torch
    from transformers import SegformerForSemanticSegmentation

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        model = SegformerForSemanticSegmentation(config)
    model.eval()  # type: ignore[no-untyped-call]
    return model


@dataclass(eq=False)
class Segmenter:
    """A SegFormer plus the band names and normalisation it was trained with.

    Parameters
    ----------
    model : SegformerForSemanticSegmentation
        The network (five output channels: semantic codes 1–5).
    bands : tuple of str
        Names of the image bands the network reads, in order (``red``, ``green``,
        ``blue``, ``nir``, ``elevation``…).
    mean, std : tuple of float
        Per-band normalisation in the image's own units: the network sees
        ``(value - mean) / std``.
    preset : str
        Encoder preset the config came from (for the record).
    table_version : str
        Version of the superclass table the labels follow.
    info : dict
        Free-form metadata recorded with the model (training summary...).
    """

    model: Any
    bands: tuple[str, ...]
    mean: tuple[float, ...]
    std: tuple[float, ...]
    preset: str = "mit-b0"
    table_version: str = TABLE_VERSION
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.bands = tuple(str(b) for b in self.bands)
        self.mean = tuple(float(v) for v in self.mean)
        self.std = tuple(float(v) for v in self.std)
        nb = len(self.bands)
        if len(set(self.bands)) != nb:
            raise InputError(f"model band names are not unique: {self.bands}")
        if len(self.mean) != nb or len(self.std) != nb:
            raise InputError(f"{nb} bands but {len(self.mean)} means and {len(self.std)} stds")
        if any(not (s > 0) for s in self.std):
            raise InputError(f"normalisation std must be positive, got {self.std}")
        channels = int(self.model.config.num_channels)
        if channels != nb:
            raise InputError(f"network reads {channels} bands but {nb} band names were given")

    @property
    def num_bands(self) -> int:
        """Number of input bands."""
        return len(self.bands)

    @property
    def device(self) -> Any:
        """The torch device of the weights."""
        return next(self.model.parameters()).device

    def to(self, device: Any) -> Segmenter:
        """Move the network to ``device`` (in place; checked by
        :func:`trailblazer.devices.torch_device`); returns self."""
        self.model.to(torch_device(device))
        return self

    def normalise(self, images: Any) -> Any:
        """Normalise a ``(N, bands, H, W)`` float tensor to what the network expects."""
        import torch

        mean = torch.tensor(self.mean, dtype=images.dtype, device=images.device)
        std = torch.tensor(self.std, dtype=images.dtype, device=images.device)
        return (images - mean[None, :, None, None]) / std[None, :, None, None]

    def logits(self, images: Any) -> Any:
        """Full-resolution logits of raw-unit images.

        Parameters
        ----------
        images : torch.Tensor, shape (N, bands, H, W), float32
            Pixel values in the image's own units (NaN-free).

        Returns
        -------
        torch.Tensor, shape (N, 5, H, W)
            Logits, bilinearly upsampled from the network's 1/4-resolution output.
            Inputs are edge-padded to a multiple of 32 pixels and cropped back.
        """
        import torch.nn.functional as F

        _, _, h, w = images.shape
        ph, pw = (-h) % 32, (-w) % 32
        x = self.normalise(images)
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        out = self.model(pixel_values=x).logits
        out = F.interpolate(out, size=(h + ph, w + pw), mode="bilinear", align_corners=False)
        return out[:, :, :h, :w]

    def scores(self, images: np.ndarray) -> np.ndarray:
        """Class probabilities of a batch of image windows (inference mode).

        Parameters
        ----------
        images : ndarray, shape (N, bands, H, W)
            Pixel values in the image's own units (NaN-free).

        Returns
        -------
        ndarray of float32, shape (N, 5, H, W)
            Softmax probabilities; channel ``k`` is semantic code ``k + 1``.
        """
        import torch

        self.model.eval()
        with torch.inference_mode():
            x = torch.as_tensor(np.ascontiguousarray(images, dtype=np.float32), device=self.device)
            p = torch.softmax(self.logits(x), dim=1)
        out: np.ndarray = p.cpu().numpy()
        return out


def make_segmenter(
    preset: str = "mit-b0",
    bands: Sequence[str] = DEFAULT_BANDS,
    *,
    mean: Sequence[float] | None = None,
    std: Sequence[float] | None = None,
    seed: int = 0,
    device: Any = "cpu",
    **overrides: Any,
) -> Segmenter:
    """A new, randomly initialised :class:`Segmenter`.

    Parameters
    ----------
    preset : str
        ``"mit-b0"`` … ``"mit-b5"``.
    bands : sequence of str
        Input band names, in order.
    mean, std : sequence of float, optional
        Per-band normalisation (default: 8-bit imagery, mean 127.5, std 64).
    seed : int
        Weight-initialisation seed.
    device : str or torch.device
        Where the weights live (``"cpu"``).
    **overrides
        ``SegformerConfig`` fields overriding the preset (tiny test networks).

    Examples
    --------
    >>> seg = make_segmenter("mit-tiny", ("red", "green", "blue"), decoder_hidden_size=16)
    >>> seg.scores(np.zeros((1, 3, 64, 64), np.float32)).shape
    (1, 5, 64, 64)
    """
    nb = len(tuple(bands))
    config = segformer_config(preset, nb, **overrides)
    model = build_segformer(config, seed=seed)
    seg = Segmenter(
        model,
        tuple(bands),
        tuple(mean) if mean is not None else (127.5,) * nb,
        tuple(std) if std is not None else (64.0,) * nb,
        preset=preset,
    )
    return seg.to(device)


def on_8bit_scale(pixels: np.ndarray, source: object = "image") -> np.ndarray:
    """Image pixels on the scale a segmenter reads: an 8-bit photo's (float32).

    Segmenters are trained on FLAIR's 8-bit patches and normalise by statistics in those
    units (the default: mean 127.5, std 64). An image of another data type is brought to
    that scale by the imagery rule of :mod:`trailblazer.features.reflectance` (uint16
    divided by 65535, float taken as 0-1 reflectance), times 255: a 16-bit scan was
    segmented as if 257 times brighter (all "non-traversable") and a float one as black
    (all "traversable"), while the feature stack scaled the same image right.

    Parameters
    ----------
    pixels : ndarray, any shape
        Pixel values in the image file's data type (uint8 values are kept as they are).
    source : str or path
        The image, named in errors.

    Raises
    ------
    InputFileError
        For a data type without a fixed scale (int16, for one).

    >>> on_8bit_scale(np.array([0, 257, 65535], np.uint16)).tolist()
    [0.0, 1.0, 255.0]
    """
    if pixels.dtype == np.uint8:
        return pixels.astype(np.float32)
    out: np.ndarray = to_reflectance(pixels, pixels.dtype, source=source) * np.float32(255.0)
    return out
