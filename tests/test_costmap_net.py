"""CostmapNet and the released-MSFCN-compatible variant."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trailblazer.errors import ModelFileError
from trailblazer.models.costmap_net import (
    CostmapNet,
    CostmapNetConfig,
    ReleasedMSFCN,
    predict_tiled,
)

RELEASED_SHAPES = {
    "conv1.weight": (64, 4, 5, 5),
    "conv1.bias": (64,),
    "conv2.weight": (32, 64, 3, 3),
    "conv2.bias": (32,),
    "conv3.weight": (32, 32, 3, 3),
    "conv3.bias": (32,),
    "conv4.weight": (32, 32, 1, 1),
    "conv4.bias": (32,),
    "conv5.weight": (16, 32, 1, 1),
    "conv5.bias": (16,),
    "conv6.weight": (1, 48, 1, 1),
    "conv6.bias": (1,),
    "ll.weight": (1, 1120),
    "ll.bias": (1,),
}


@pytest.mark.parametrize("shape", [(16, 16), (17, 23), (5, 40), (1, 9), (33, 2)])
def test_any_size_positive(shape: tuple[int, int]) -> None:
    torch.manual_seed(0)
    net = CostmapNet().eval()
    x = torch.randn(2, 4, *shape) * 3
    y = net(x)
    assert y.shape == (2, 1, *shape)
    assert bool((y > 0).all()) and bool(torch.isfinite(y).all())
    assert bool((y >= net.config.min_cost).all()) and bool((y <= net.config.max_cost).all())


def test_softplus_output_and_channels() -> None:
    net = CostmapNet(CostmapNetConfig(in_channels=6, output="softplus", min_cost=0.01)).eval()
    y = net(torch.randn(1, 6, 11, 13) * 10)
    assert y.shape == (1, 1, 11, 13) and bool((y > 0.01 - 1e-7).all())
    with pytest.raises(ValueError, match="expected input"):
        net(torch.randn(1, 4, 8, 8))


def test_attention_changes_output_and_gradients_flow() -> None:
    torch.manual_seed(1)
    a = CostmapNet(CostmapNetConfig(attention=True))
    torch.manual_seed(1)
    b = CostmapNet(CostmapNetConfig(attention=False))
    x = torch.randn(1, 4, 12, 12)
    assert not torch.allclose(a(x), b(x))
    a(x).sum().backward()
    assert all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in a.parameters())


def test_fully_convolutional_translation() -> None:
    """A shift by an even number of cells shifts the interior of the output."""
    torch.manual_seed(2)
    net = CostmapNet().eval()
    x = torch.randn(1, 4, 40, 40)
    y = net(x)
    y2 = net(x[:, :, 4:, 6:])
    assert torch.allclose(y[..., 14:30, 16:30], y2[..., 10:26, 10:24], atol=1e-5)


def test_tiled_equals_single_pass() -> None:
    torch.manual_seed(3)
    net = CostmapNet().eval()
    x = np.random.default_rng(0).normal(size=(4, 29, 23)).astype(np.float32)
    full = net(torch.from_numpy(x)[None])[0, 0].detach().numpy()
    tiled = predict_tiled(net, x, tile=12, overlap=14)
    np.testing.assert_allclose(tiled, full, atol=1e-5)


def _fake_released_state() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(4)
    return {k: torch.randn(s, generator=g) * 0.1 for k, s in RELEASED_SHAPES.items()}


def test_released_state_dict_loads() -> None:
    sd = _fake_released_state()
    net = ReleasedMSFCN.from_checkpoint({"model_state_dict": sd, "epoch": 3})
    for k, v in sd.items():
        assert torch.equal(net.state_dict()[k], v)
    x = torch.randn(2, 4, 21, 18)
    raw = net(x)
    assert raw.shape == (2, 1, 21, 18)
    with torch.no_grad():
        c = net.costmap(x)
    assert bool((c > 0).all()) and float(c.amax()) <= 1.0 + 1e-3 + 1e-6
    # the released graph has no attention: it equals our graph with attention off
    ours = CostmapNet(CostmapNetConfig(attention=False))
    ours.load_state_dict({k: v for k, v in sd.items() if not k.startswith("ll.")})
    assert torch.allclose(raw, ours._raw(x), atol=1e-6)


def test_released_state_dict_errors() -> None:
    sd = _fake_released_state()
    bad = dict(sd, **{"conv6.weight": torch.zeros(1, 32, 1, 1)})
    with pytest.raises(ModelFileError, match="conv6.weight"):
        ReleasedMSFCN.from_checkpoint(bad)
    with pytest.raises(ModelFileError, match="missing"):
        ReleasedMSFCN.from_checkpoint({k: v for k, v in sd.items() if k != "conv2.bias"})


@pytest.mark.shared_data
def test_released_file_loads(shared_data) -> None:  # type: ignore[no-untyped-def]
    from trailblazer.models.files import load_model_file, load_released_msfcn

    path = shared_data / "anchors" / "trailblazer_msfcn_model.pth"
    net = load_released_msfcn(path)
    y = net.costmap(torch.rand(1, 4, 30, 31))
    assert y.shape == (1, 1, 30, 31) and bool(torch.isfinite(y).all())
    with pytest.raises(ModelFileError, match="released MSFCN"):
        load_model_file(path)


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"in_channels": "4"}, "'in_channels' must be an integer from 1 to 256, got '4'"),
        ({"in_channels": True}, "'in_channels' must be an integer"),
        ({"in_channels": 10**9}, "'in_channels' must be an integer from 1 to 256"),
        ({"attention_kernel": 8}, "'attention_kernel' must be odd"),
        ({"attention_kernel": 10**5 + 1}, "'attention_kernel' must be an integer from 1 to 31"),
        ({"attention": "no"}, "'attention' must be true or false"),
        ({"negative_slope": "0.01"}, "'negative_slope' must be a finite number"),
        ({"min_cost": float("nan")}, "'min_cost' must be a finite number"),
        ({"min_cost": 5.0, "max_cost": 1.0}, "0 < min_cost < max_cost"),
        ({"output": ["sigmoid"]}, "'output' must be 'sigmoid' or 'softplus'"),
        ({"kind": "UNet"}, "kind is 'UNet'"),
        ({"layers": 3}, r"unknown field\(s\) \['layers'\]"),
    ],
)
def test_config_fields_are_checked(fields: dict[str, object], match: str) -> None:
    with pytest.raises(ModelFileError, match=match) as err:
        CostmapNetConfig.from_dict(fields, source="model.pt")
    assert str(err.value).startswith("model.pt: ")
    with pytest.raises(ModelFileError, match="must be a dict"):
        CostmapNetConfig.from_dict("CostmapNet", source="model.pt")


def test_released_state_dict_must_hold_finite_tensors() -> None:
    sd = _fake_released_state()
    with pytest.raises(ModelFileError, match="conv2.bias is no plain tensor"):
        ReleasedMSFCN.from_checkpoint(dict(sd, **{"conv2.bias": 3}))
    nan = dict(sd)
    nan["conv4.weight"] = torch.full((32, 32, 1, 1), float("nan"))
    with pytest.raises(ModelFileError, match="'conv4.weight' is not a finite"):
        ReleasedMSFCN.from_checkpoint(nan)
