"""Neural A*: an encoder predicts a cost map, a differentiable A* searches it.

As published (Yonetani et al., ICML 2021): the encoder sees the map and the sum of the
start and goal maps (two channels), its output goes through a sigmoid to give costs in
(0, 1), and the planner runs on those costs with the map as obstacle mask. Training
minimises the mean L1 distance between the search history and the expert path.

On raw images (the SDD experiments, ``scripts/train_sdd.py`` of the ``icml2021`` branch) the
published model differs in three settings, all options here: the encoder sees the image's
channels plus start + goal (``in_channels=3``, their ``encoder_input="rgb+"``), every cell may
be entered (``learn_obstacles=True``: the obstacle mask is all ones), and the sigmoid output
is multiplied by a learned scalar initialised to 10 (``learned_scale=True``, their
``UnetMlt``).
"""

from __future__ import annotations

import torch
from torch import nn

from trailblazer.errors import ConfigError
from trailblazer.models.encoders import build_encoder
from trailblazer.planning.differentiable import AstarOutput, DifferentiableAstar

__all__ = ["NeuralAstar", "vanilla_astar", "PRECISIONS", "check_precision"]

#: Encoder precisions of :class:`NeuralAstar`.
PRECISIONS = ("fp32", "bf16")


def check_precision(precision: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`; else :class:`ConfigError`."""
    if precision not in PRECISIONS:
        raise ConfigError(f"unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)}")
    return precision


class NeuralAstar(nn.Module):
    """Encoder + :class:`~trailblazer.planning.differentiable.DifferentiableAstar`.

    Parameters
    ----------
    encoder : {"unet", "cnn"}
        ``"unet"``: U-Net with a VGG-16-BN backbone (the paper's); ``"cnn"``: the
        repository's 4-layer CNN.
    g_ratio, Tmax, move_cost
        Passed to the planner (Tmax applies in training mode only).
    device : str or torch.device
        Where the encoder runs (the search itself always runs on the CPU).
    precision : {"fp32", "bf16"}
        ``"fp32"`` (default, as published) or ``"bf16"``: the encoder's body runs under a
        bfloat16 autocast in channels-last layout (its last layer, the sigmoid and the
        search stay float32; weights and gradients stay float32). On a CPU with AMX, one
        encoder forward + backward at 32 x 32 x batch 100 on two threads took 0.84 s instead
        of 2.4 s (CNN) and 1.8 s instead of 2.2 s (U-Net); without bfloat16 hardware it may
        be slower than float32. On the full MP benchmark (all 8 types), U-Nets trained
        both ways (one seed each) reached Hmean 50.5 vs 51.0 % (bf16 vs fp32), within the
        bootstrap intervals, training about 1.7x faster; report fp32 when comparing with
        papers.
    in_channels : int
        Channels of ``map_designs`` (1: the binary map of MP; 3: an RGB image).
    learn_obstacles : bool
        Search every cell (all-ones obstacle mask) instead of the cells where the map is 1.
    learned_scale : bool
        Multiply the sigmoid costs by a learned scalar (initially 10), as the published SDD
        encoder ``UnetMlt``.

    Examples
    --------
    >>> net = NeuralAstar("cnn", Tmax=0.25)
    >>> m = torch.ones(2, 1, 8, 8); s = torch.zeros(2, 1, 8, 8); g = torch.zeros(2, 1, 8, 8)
    >>> s[:, 0, 0, 0] = 1; g[:, 0, 7, 7] = 1
    >>> out = net.eval()(m, s, g)
    >>> out.histories.shape, bool(out.success.all())
    (torch.Size([2, 1, 8, 8]), True)
    """

    def __init__(
        self,
        encoder: str = "unet",
        g_ratio: float = 0.5,
        Tmax: float = 1.0,
        move_cost: str = "published",
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        in_channels: int = 1,
        learn_obstacles: bool = False,
        learned_scale: bool = False,
    ) -> None:
        super().__init__()
        self.encoder_name = encoder
        self.precision = check_precision(precision)
        self.encoder = build_encoder(encoder, in_channels=in_channels + 1)
        self.learn_obstacles = bool(learn_obstacles)
        self.scale = nn.Parameter(torch.full((1,), 10.0)) if learned_scale else None
        self.astar = DifferentiableAstar(g_ratio=g_ratio, Tmax=Tmax, move_cost=move_cost)
        self.to(device)
        if precision == "bf16":
            # Module.to takes memory_format at run time; torch's typed overloads omit it.
            self.encoder.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def cost_maps(
        self, map_designs: torch.Tensor, start_maps: torch.Tensor, goal_maps: torch.Tensor
    ) -> torch.Tensor:
        """Predicted costs (B, 1, H, W) in (0, 1) (times the learned scale, if any)."""
        x = torch.cat([map_designs, start_maps + goal_maps], dim=1)
        if self.precision == "fp32":
            cost = torch.sigmoid(self.encoder(x))
        else:
            x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast(x.device.type, dtype=torch.bfloat16):
                raw = self.encoder(x)  # float32 out: the encoders' last layer leaves the autocast
            cost = torch.sigmoid(raw.float()).contiguous()
        return cost if self.scale is None else cost * self.scale

    def forward(
        self, map_designs: torch.Tensor, start_maps: torch.Tensor, goal_maps: torch.Tensor
    ) -> AstarOutput:
        """Search on the predicted costs; maps (B, C, H, W), others (B, 1, H, W).

        Obstacles are the cells where the map is 0, or none with ``learn_obstacles``.
        """
        cost = self.cost_maps(map_designs, start_maps, goal_maps)
        free = torch.ones_like(start_maps) if self.learn_obstacles else map_designs
        out: AstarOutput = self.astar(cost, start_maps, goal_maps, free)
        return out


def vanilla_astar(
    map_designs: torch.Tensor,
    start_maps: torch.Tensor,
    goal_maps: torch.Tensor,
    g_ratio: float = 0.5,
) -> AstarOutput:
    """Plain A* as the published baseline: costs = the map (1 on free cells), whole map."""
    planner = DifferentiableAstar(g_ratio=g_ratio).eval()
    with torch.no_grad():
        out: AstarOutput = planner(map_designs, start_maps, goal_maps, map_designs)
    return out
