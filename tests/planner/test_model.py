"""Denoiser shapes, config validation and context handling."""

import pytest
import torch

from trustnav_planner.model import ConditionalUnet1D, DenoiserConfig, count_parameters

SMALL = dict(
    horizon=16,
    down_dims=(16, 32),
    time_embed_dim=16,
    cond_embed_dim=16,
    image_token_dim=24,
    reliability_token_dim=12,
    attention_heads=2,
    n_groups=4,
)


@pytest.mark.parametrize(("use_reliability", "blocks"), [(True, 2), (False, 2), (True, 1)])
def test_forward_shapes_and_shared_context(use_reliability: bool, blocks: int) -> None:
    model = ConditionalUnet1D(
        DenoiserConfig(**SMALL, use_reliability=use_reliability, blocks_per_level=blocks)
    ).eval()
    ctx = model.encode_context(torch.randn(1, 10, 24), torch.randn(1, 7, 12))
    x = torch.randn(5, 16, 3)
    eps = model(x, torch.tensor(3), torch.randn(5, 3), torch.randn(5, 3), ctx)
    assert eps.shape == (5, 16, 3)
    assert (model.reliability_attn is not None) == use_reliability
    # A context of batch 1 is shared: same result as the context repeated per sample.
    ctx5 = model.encode_context(
        torch.randn(1, 10, 24).repeat(5, 1, 1), torch.randn(1, 7, 12).repeat(5, 1, 1)
    )
    torch.manual_seed(0)
    ti, ri = torch.randn(1, 10, 24), torch.randn(1, 7, 12)
    a = model(
        x, torch.tensor(3), torch.zeros(5, 3), torch.zeros(5, 3), model.encode_context(ti, ri)
    )
    b = model(
        x,
        torch.tensor(3),
        torch.zeros(5, 3),
        torch.zeros(5, 3),
        model.encode_context(ti.repeat(5, 1, 1), ri.repeat(5, 1, 1)),
    )
    assert torch.allclose(a, b, atol=1e-5)
    assert ctx5.image[0].shape[0] == 5


def test_conditioning_changes_output() -> None:
    torch.manual_seed(0)
    model = ConditionalUnet1D(DenoiserConfig(**SMALL)).eval()
    x = torch.randn(2, 16, 3)
    ti, ri = torch.randn(1, 10, 24), torch.randn(1, 7, 12)
    ctx = model.encode_context(ti, ri)
    base = model(x, torch.tensor(3), torch.zeros(2, 3), torch.zeros(2, 3), ctx)
    other_goal = model(x, torch.tensor(3), torch.zeros(2, 3), torch.ones(2, 3), ctx)
    other_rel = model(
        x, torch.tensor(3), torch.zeros(2, 3), torch.zeros(2, 3), model.encode_context(ti, -ri)
    )
    assert not torch.allclose(base, other_goal)
    assert not torch.allclose(base, other_rel)


def test_missing_tokens_and_bad_config_are_rejected() -> None:
    model = ConditionalUnet1D(DenoiserConfig(**SMALL))
    with pytest.raises(ValueError, match="reliability_tokens"):
        model.encode_context(torch.randn(1, 10, 24), None)
    with pytest.raises(ValueError, match=r"\(B, N, 24\)"):
        model.encode_context(torch.randn(1, 10, 5), torch.randn(1, 7, 12))
    with pytest.raises(ValueError, match="divisible"):
        DenoiserConfig(horizon=30, down_dims=(16, 32, 64))
    with pytest.raises(ValueError, match="odd"):
        DenoiserConfig(kernel_size=4)
    with pytest.raises(ValueError, match="blocks_per_level"):
        DenoiserConfig(blocks_per_level=0)


def test_fewer_blocks_per_level_make_a_smaller_net() -> None:
    two, one = (
        count_parameters(ConditionalUnet1D(DenoiserConfig(**SMALL, blocks_per_level=b)))
        for b in (2, 1)
    )
    assert one < two


def test_cards_from_before_blocks_per_level_mean_two_blocks() -> None:
    config = DenoiserConfig(**SMALL, blocks_per_level=2).to_dict()
    del config["blocks_per_level"]
    assert DenoiserConfig.from_dict(config).blocks_per_level == 2
    assert DenoiserConfig.from_dict({**config, "blocks_per_level": 1}).blocks_per_level == 1


def test_default_size_is_small() -> None:
    # The 50 ms plan budget on 2 CPU cores rules out the 5M-parameter class.
    assert count_parameters(ConditionalUnet1D(DenoiserConfig())) < 2_000_000
