"""Neural A* model: encoders and the planner wired as published."""

from __future__ import annotations

import pytest
import torch

from trailblazer.errors import InputError
from trailblazer.models.encoders import PlainCNN, UNetVGG16BN, build_encoder
from trailblazer.models.neural_astar import NeuralAstar, vanilla_astar


def _count(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def test_unet_vgg16bn_graph():
    net = UNetVGG16BN(2)
    # 13 VGG-16 convolutions, of which depth 4 uses 13 (64,64 | 128,128 | 256x3 | 512x3 | 512x3)
    convs = [m for m in net.stages.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [
        64,
        64,
        128,
        128,
        256,
        256,
        256,
        512,
        512,
        512,
        512,
        512,
        512,
    ]
    assert convs[0].in_channels == 2
    assert [b[0].in_channels for b in net.blocks] == [512 + 512, 256 + 256, 128 + 128, 64]
    assert [b[3].out_channels for b in net.blocks] == [256, 128, 64, 32]
    # encoder weights of VGG-16-BN features[:40] minus the 3-channel first conv: 14.71 M
    enc = _count(net.stages)
    assert abs(enc - (14_723_136 - 3 * 64 * 9 + 2 * 64 * 9)) < 10
    with torch.no_grad():
        assert net(torch.randn(1, 2, 17, 20)).shape == (1, 1, 17, 20)


def test_cnn_encoder_graph():
    net = PlainCNN(2)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32, 64, 128, 256, 1]
    assert not isinstance(list(net.model)[-1], torch.nn.ReLU)
    assert build_encoder("cnn").__class__ is PlainCNN


def _batch(B=3, S=16):
    g = torch.Generator().manual_seed(3)
    maps = (torch.rand(B, 1, S, S, generator=g) > 0.2).float()
    start = torch.zeros(B, 1, S, S)
    goal = torch.zeros(B, 1, S, S)
    for b in range(B):
        maps[b, 0, 0, 0] = maps[b, 0, -1, -1] = 1
        start[b, 0, 0, 0] = 1
        goal[b, 0, -1, -1] = 1
    return maps, start, goal


def test_neural_astar_trains_through_planner():
    torch.manual_seed(0)
    maps, start, goal = _batch()
    net = NeuralAstar("cnn", Tmax=0.25)
    cost = net.cost_maps(maps, start, goal)
    assert ((cost > 0) & (cost < 1)).all()
    out = net.train()(maps, start, goal)
    assert int(out.expansions.max()) <= int(0.25 * 16 * 16)
    target = torch.zeros_like(out.histories)
    loss = torch.nn.functional.l1_loss(out.histories, target)
    loss.backward()
    grads = [p.grad for p in net.encoder.parameters()]
    assert all(g is not None for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    out_eval = net.eval()(maps, start, goal)
    assert out_eval.histories.shape == maps.shape


def test_unet_neural_astar_forward_backward():
    torch.manual_seed(0)
    maps, start, goal = _batch(2, 16)
    net = NeuralAstar("unet", Tmax=0.25)
    out = net.train()(maps, start, goal)
    out.histories.mean().backward()
    assert net.encoder.head.weight.grad is not None


def test_vanilla_astar_is_optimal_on_open_map():
    maps = torch.ones(1, 1, 10, 10)
    start = torch.zeros_like(maps)
    goal = torch.zeros_like(maps)
    start[0, 0, 2, 1] = 1
    goal[0, 0, 8, 9] = 1
    out = vanilla_astar(maps, start, goal)
    assert int(out.paths.sum()) - 1 == max(6, 8)


def test_bf16_precision_keeps_float32_costs_and_gradients():
    torch.manual_seed(0)
    maps, start, goal = _batch(2, 16)
    for name in ("cnn", "unet"):
        ref = NeuralAstar(name, Tmax=0.25).eval()
        net = NeuralAstar(name, Tmax=0.25, precision="bf16").eval()
        net.load_state_dict(ref.state_dict())
        with torch.no_grad():
            c_ref, c = ref.cost_maps(maps, start, goal), net.cost_maps(maps, start, goal)
        assert c.dtype == torch.float32 and c.is_contiguous()
        # the last layer runs in float32: values are not on bfloat16's coarse grid
        assert not torch.equal(c, c.to(torch.bfloat16).float())
        assert float((c - c_ref).abs().max()) < 0.1  # bfloat16 body, same function
        out = net.train()(maps, start, goal)
        out.histories.mean().backward()
        grads = [p.grad for p in net.encoder.parameters()]
        assert all(g is not None and g.dtype == torch.float32 for g in grads)


def test_unknown_precision_is_refused():
    with pytest.raises(InputError, match="precision"):
        NeuralAstar("cnn", precision="fp16")
