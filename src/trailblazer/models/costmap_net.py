"""The Trailblazer costmap network: a multiscale fully convolutional network.

The architecture follows the multiscale FCN of deep inverse reinforcement learning
for off-road costmaps (Wulfmeier et al. 2017) as used by Trailblazer:

* ``conv1`` (C→64, 5×5) and ``conv2`` (64→32, 3×3) extract low-level features
  shared by both branches;
* the **skip branch** applies ``conv3`` (32→32, 3×3) at full resolution and a
  CBAM-style spatial attention (a 7×7 convolution of the channel-wise mean and
  max, through a sigmoid) that re-weights every cell;
* the **pooled branch** max-pools by 2, applies the *same* ``conv3``, then
  ``conv4`` (32→32, 1×1), is upsampled ×2 and cropped to the skip's size (odd
  sizes work: pooling rounds up) and reduced by ``conv5`` (32→16, 1×1);
* the two branches are concatenated (48 channels) and ``conv6`` (48→1, 1×1)
  gives one value per cell, made strictly positive and bounded by a scaled
  sigmoid, ``min_cost + (max_cost - min_cost) σ(·)`` (or ``min_cost + softplus``).

All convolutions use replicate padding and keep the spatial size, so the network
is fully convolutional. :class:`ReleasedMSFCN` is the same graph without the
attention module and with the layer names of the original released weights
(including their unused ``ll`` linear layer), so those weights load unchanged.

Examples
--------
>>> import torch
>>> net = CostmapNet()
>>> net(torch.zeros(2, 4, 33, 20)).shape
torch.Size([2, 1, 33, 20])
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from dataclasses import fields as dataclass_fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from trailblazer.errors import ModelFileError
from trailblazer.features.normalize import NETWORK_BANDS, normalize_stack
from trailblazer.raster import Raster
from trailblazer.semantic import LETHAL_SEMANTIC, free_mask

__all__ = [
    "CostmapNetConfig",
    "CostmapNet",
    "ReleasedMSFCN",
    "SpatialAttention",
    "build_model",
    "predict_tiled",
    "network_costs",
    "mark_impassable",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CostmapNetConfig:
    """Hyper-parameters of :class:`CostmapNet` (stored in model files).

    Parameters
    ----------
    in_channels : int
        Number of input layers (4: semantic, height, slope, intensity; more for
        extra masks such as OSM roads).
    negative_slope : float
        Slope of the leaky ReLU for negative inputs.
    attention_kernel : int
        Kernel size of the spatial attention convolution (odd).
    min_cost : float
        Smallest cost the network can output (added after the softplus), so
        costs are strictly positive.
    attention : bool
        Use the spatial attention module on the skip connection.
    output : {"sigmoid", "softplus"}
        Output activation. ``"sigmoid"`` (default): ``min_cost + (max_cost -
        min_cost) * sigmoid``, bounded as in Neural A*. Training through the
        differentiable A* needs a bounded scale: the loss reaches the costs
        only through the heuristic term (``g`` is detached), so with an
        unbounded output the costs of expanded cells drift upwards, ``g``
        outgrows the heuristic and the search widens. ``"softplus"``:
        ``min_cost + softplus`` (unbounded).
    max_cost : float
        Upper bound of the sigmoid output.
    """

    in_channels: int = 4
    negative_slope: float = 0.01
    attention_kernel: int = 7
    min_cost: float = 0.01
    attention: bool = True
    output: str = "sigmoid"
    max_cost: float = 10.0

    def __post_init__(self) -> None:
        problem = _config_problem(self)
        if problem is not None:
            raise ModelFileError("<config>", problem)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for model files."""
        return {"kind": "CostmapNet", **asdict(self)}

    @classmethod
    def from_dict(cls, d: Any, *, source: object = "<config>") -> CostmapNetConfig:
        """Inverse of :meth:`to_dict`, checking every field.

        Parameters
        ----------
        d : mapping
            The dict form (``kind`` optional, every other key a field).
        source : str or path
            The file the dict came from, named in error messages.

        Raises
        ------
        ModelFileError
            If ``d`` is not a mapping, has unknown fields, or a field has the wrong
            type or is out of range.

        Examples
        --------
        >>> CostmapNetConfig.from_dict({"kind": "CostmapNet", "attention": False}).attention
        False
        >>> try:
        ...     CostmapNetConfig.from_dict({"in_channels": "4"}, source="m.pt")
        ... except ModelFileError as exc:
        ...     print(exc)  # doctest: +ELLIPSIS
        m.pt: config field 'in_channels' must be an integer from 1 to 256, got '4'; ...
        """
        if not isinstance(d, Mapping):
            raise ModelFileError(
                source,
                f"config must be a dict of CostmapNet fields, got {type(d).__name__} "
                f"{_short_repr(d)}; re-save the model with trailblazer",
            )
        if d.get("kind", "CostmapNet") != "CostmapNet":
            raise ModelFileError(source, f"config kind is {d.get('kind')!r}, expected 'CostmapNet'")
        names = {f.name for f in dataclass_fields(cls)}
        unknown = sorted(str(k) for k in d if k != "kind" and k not in names)
        if unknown:
            raise ModelFileError(
                source,
                f"config has unknown field(s) {unknown} (CostmapNet fields: {sorted(names)}); "
                "re-save the model with trailblazer",
            )
        try:
            return cls(**{str(k): v for k, v in d.items() if k != "kind"})
        except ModelFileError as exc:
            raise ModelFileError(source, exc.problem) from None


#: Inclusive bounds of the integer fields (larger values would build absurdly large networks).
_INT_RANGES = {"in_channels": (1, 256), "attention_kernel": (1, 31)}


def _short_repr(v: Any, limit: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def _config_problem(c: CostmapNetConfig) -> str | None:
    """What is wrong with a configuration's fields (types and ranges), or None."""
    fix = "; re-save the model with trailblazer"
    for name, (lo, hi) in _INT_RANGES.items():
        v = getattr(c, name)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            got = _short_repr(v)
            return f"config field {name!r} must be an integer from {lo} to {hi}, got {got}{fix}"
    if c.attention_kernel % 2 != 1:
        return f"config field 'attention_kernel' must be odd, got {c.attention_kernel}{fix}"
    for name in ("negative_slope", "min_cost", "max_cost"):
        v = getattr(c, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return f"config field {name!r} must be a finite number, got {_short_repr(v)}{fix}"
    if not 0 <= c.negative_slope < 1:
        return f"config field 'negative_slope' must be in [0, 1), got {c.negative_slope}{fix}"
    if not isinstance(c.attention, bool):
        return (
            f"config field 'attention' must be true or false, got {_short_repr(c.attention)}{fix}"
        )
    if c.output not in ("sigmoid", "softplus"):
        got = _short_repr(c.output)
        return f"config field 'output' must be 'sigmoid' or 'softplus', got {got}{fix}"
    if not 0 < c.min_cost < c.max_cost:
        return f"config needs 0 < min_cost < max_cost, got {c.min_cost}, {c.max_cost}{fix}"
    return None


def _conv(cin: int, cout: int, k: int) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, k, padding=k // 2, padding_mode="replicate")


class SpatialAttention(nn.Module):
    """CBAM-style spatial attention: ``x * sigmoid(conv([mean_c(x), max_c(x)]))``.

    Parameters
    ----------
    kernel_size : int
        Odd kernel size of the 2→1 convolution.
    """

    def __init__(self, kernel_size: int = 7) -> None:
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"attention kernel size must be odd, got {kernel_size}")
        self.conv = _conv(2, 1, kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Re-weight ``x`` (B, C, H, W) cell by cell; same shape out."""
        desc = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        return x * torch.sigmoid(self.conv(desc))


class _MultiscaleFCN(nn.Module):
    """The shared graph of both networks (see the module docstring)."""

    def __init__(self, in_channels: int, negative_slope: float) -> None:
        super().__init__()
        self.conv1 = _conv(in_channels, 64, 5)
        self.conv2 = _conv(64, 32, 3)
        self.conv3 = _conv(32, 32, 3)
        self.conv4 = _conv(32, 32, 1)
        self.conv5 = _conv(32, 16, 1)
        self.conv6 = _conv(48, 1, 1)
        self.negative_slope = negative_slope
        self.in_channels = in_channels

    def _act(self, x: torch.Tensor) -> torch.Tensor:
        return F.leaky_relu(x, self.negative_slope)

    def _skip(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def _raw(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"expected input (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        h, w = x.shape[-2:]
        f = self._act(self.conv2(self._act(self.conv1(x))))
        skip = self._skip(self._act(self.conv3(f)))
        # ceil-mode pooling and an exact x2 nearest upsampling keep cell (i, j) tied to
        # pooled cell (i // 2, j // 2) for any size, odd included (tiling relies on it)
        p = F.max_pool2d(f, 2, ceil_mode=True)
        p = self._act(self.conv4(self._act(self.conv3(p))))
        p = F.interpolate(p, scale_factor=2.0, mode="nearest")[..., :h, :w]
        p = self._act(self.conv5(p))
        out: torch.Tensor = self.conv6(torch.cat([skip, p], dim=1))
        return out


class CostmapNet(_MultiscaleFCN):
    """Multiscale FCN with spatial attention → strictly positive costmap.

    Parameters
    ----------
    config : CostmapNetConfig, optional
        Hyper-parameters (defaults: 4 input channels, attention on).

    Notes
    -----
    ``forward(x)`` takes ``x`` of shape (B, C, H, W) (normalised features, see
    :mod:`trailblazer.features.normalize`) and returns costs (B, 1, H, W), each
    ``> config.min_cost`` (and ``< max_cost`` with the sigmoid output).
    """

    def __init__(self, config: CostmapNetConfig | None = None) -> None:
        self.config = config or CostmapNetConfig()
        super().__init__(self.config.in_channels, self.config.negative_slope)
        self.attention = (
            SpatialAttention(self.config.attention_kernel) if self.config.attention else None
        )

    def _skip(self, x: torch.Tensor) -> torch.Tensor:
        return self.attention(x) if self.attention is not None else x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Costs (B, 1, H, W) > 0 from inputs (B, C, H, W)."""
        c = self.config
        raw = self._raw(x)
        if c.output == "softplus":
            return F.softplus(raw) + c.min_cost
        return c.min_cost + (c.max_cost - c.min_cost) * torch.sigmoid(raw)


class ReleasedMSFCN(_MultiscaleFCN):
    """The original released MSFCN graph, loading its state dict unchanged.

    Layer names ``conv1`` … ``conv6`` and the unused linear layer ``ll``
    (1120→1) match the released weights. ``forward`` returns the raw
    ``conv6`` output (B, 1, H, W); :meth:`costmap` min–max normalises it per
    sample to [0, 1] as the original code did, plus ``eps`` so it is strictly
    positive.

    The original code expects the channels intensity, mean height, slope,
    semantic code / 11, the first three min–max normalised per site: feed it
    inputs prepared that way when comparing.
    """

    def __init__(self, negative_slope: float = 0.01) -> None:
        super().__init__(4, negative_slope)
        self.ll = nn.Linear(1120, 1)  # present in the released weights, never used

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Raw network output (B, 1, H, W)."""
        return self._raw(x)

    def costmap(self, x: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
        """Per-sample min–max normalised output plus ``eps`` (B, 1, H, W), > 0."""
        y = self._raw(x)
        lo = y.amin(dim=(-2, -1), keepdim=True)
        hi = y.amax(dim=(-2, -1), keepdim=True)
        return (y - lo) / (hi - lo).clamp_min(1e-12) + eps

    @classmethod
    def from_checkpoint(
        cls, obj: Mapping[str, Any], *, source: str = "<state dict>"
    ) -> ReleasedMSFCN:
        """Build from a released checkpoint dict or a bare state dict.

        Parameters
        ----------
        obj : mapping
            Either ``{"model_state_dict": ...}`` (the released file) or the state
            dict itself.
        source : str
            Name used in error messages.

        Raises
        ------
        ModelFileError
            If layers are missing or have the wrong shapes.
        """
        sd = obj.get("model_state_dict", obj)
        if not isinstance(sd, Mapping):
            raise ModelFileError(source, "no model_state_dict in the checkpoint")
        net = cls()
        own = net.state_dict()
        missing = sorted(set(own) - set(sd))
        extra = sorted(str(k) for k in set(sd) - set(own))
        if missing or extra:
            raise ModelFileError(
                source, f"not an MSFCN state dict (missing {missing}, unexpected {extra})"
            )
        nontensor = [
            k
            for k in own
            if not isinstance(sd[k], torch.Tensor)
            or sd[k].layout != torch.strided
            or sd[k].device.type != "cpu"
        ]
        if nontensor:
            raise ModelFileError(
                source, f"not an MSFCN state dict ({nontensor[0]} is no plain tensor)"
            )
        bad = [k for k in own if tuple(sd[k].shape) != tuple(own[k].shape)]
        if bad:
            raise ModelFileError(
                source,
                "layer shapes differ from the MSFCN: "
                + ", ".join(f"{k} {tuple(sd[k].shape)} != {tuple(own[k].shape)}" for k in bad),
            )
        weights = {}
        for k in own:
            w = sd[k].to(torch.float32) if sd[k].is_floating_point() else None
            if w is None or not bool(torch.isfinite(w).all()):
                raise ModelFileError(
                    source, f"MSFCN weight {k!r} is not a finite floating-point tensor"
                )
            weights[k] = w
        net.load_state_dict(weights)
        return net


def build_model(config: Mapping[str, Any] | CostmapNetConfig | None = None) -> CostmapNet:
    """A :class:`CostmapNet` from a config object or its dict form."""
    if config is None or isinstance(config, CostmapNetConfig):
        return CostmapNet(config)
    return CostmapNet(CostmapNetConfig.from_dict(config))


def predict_tiled(
    model: nn.Module,
    inputs: Any,
    *,
    tile: int = 512,
    overlap: int = 32,
    device: str | torch.device = "cpu",
) -> Any:
    """Run a fully convolutional network over a large image tile by tile.

    Tiles of ``tile × tile`` cells overlap by ``overlap`` cells on each side; only
    each tile's interior is kept, so the result equals a single pass wherever
    the receptive field fits in the overlap (tile origins are kept even so the
    2 × 2 pooling grid is the same as in a single pass).

    Parameters
    ----------
    model : nn.Module
        Maps (1, C, h, w) to (1, 1, h, w).
    inputs : ndarray (C, H, W)
        Normalised inputs.
    tile, overlap : int
        Interior tile side and overlap, in cells.
    device : str or torch.device

    Returns
    -------
    ndarray float32 (H, W)
    """
    import numpy as np

    if tile < 2 or overlap < 0:
        raise ValueError(f"need tile >= 2 and overlap >= 0, got {tile}, {overlap}")
    tile += tile % 2
    overlap += overlap % 2
    h, w = inputs.shape[-2:]
    out = np.empty((h, w), dtype=np.float32)
    model.eval()
    with torch.no_grad():
        for r0 in range(0, h, tile):
            for c0 in range(0, w, tile):
                r1, c1 = min(r0 + tile, h), min(c0 + tile, w)
                ra, ca = max(0, r0 - overlap), max(0, c0 - overlap)
                rb, cb = min(h, r1 + overlap), min(w, c1 + overlap)
                x = torch.from_numpy(
                    np.ascontiguousarray(inputs[:, ra:rb, ca:cb], dtype=np.float32)
                )[None]
                y = model(x.to(device))[0, 0].cpu().numpy()
                out[r0:r1, c0:c1] = y[r0 - ra : r1 - ra, c0 - ca : c1 - ca]
    return out


def network_costs(
    model: nn.Module,
    norm: Any,
    stack: Any,
    *,
    bands: Sequence[str] = NETWORK_BANDS,
    tile: int = 512,
    overlap: int = 32,
    device: str | torch.device = "cpu",
) -> Any:
    """The network's cost of every cell, float32 (rows, cols), before any passability rule.

    :func:`mark_impassable` turns it into a costmap Raster.

    Parameters
    ----------
    model : CostmapNet
    norm : FeatureNormalization
        The model's feature normalisation.
    stack : Raster
        Feature stack holding ``bands``.
    bands : sequence of str
        The stack bands the network reads, in channel order (its model file's ``bands``).
    tile, overlap : int
        See :func:`predict_tiled`.
    device : str or torch.device
    """
    x = normalize_stack(stack, norm, bands)
    return predict_tiled(model, x, tile=tile, overlap=overlap, device=device)


def mark_impassable(
    cost: Any,
    stack: Any,
    *,
    lethal: Sequence[int] = LETHAL_SEMANTIC,
    max_slope_deg: float | None = None,
) -> Any:
    """The costmap Raster of ``cost`` with lethal and too-steep cells set to ``inf``.

    ``cost`` (float32, the stack's shape) is changed in place; the rule is
    :func:`trailblazer.semantic.free_mask` on the stack's semantic and slope bands.
    """
    import numpy as np

    if lethal or max_slope_deg is not None:
        sem = np.nan_to_num(np.asarray(stack.band("semantic"), dtype=np.float64), nan=0.0)
        cost[
            ~free_mask(
                sem.astype(np.int64), lethal, slope=stack.band("slope"), max_slope_deg=max_slope_deg
            )
        ] = np.inf
    return Raster(
        cost[np.newaxis], stack.grid, ("cost",), tags={"units": "relative cost per metre"}
    )
