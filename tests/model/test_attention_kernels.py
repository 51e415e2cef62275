"""Training attention on CPU (two matmuls) equals PyTorch's SDPA."""

import pytest
import torch
import torch.nn.functional as F

from entl.model.model import _attention_matmuls


@pytest.mark.parametrize("causal", [False, True])
def test_matmul_attention_equals_sdpa_forward_and_backward(causal):
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(3, 4, 9, 8, generator=g, requires_grad=True) for _ in range(3))
    mask = None if causal else (torch.rand(9, 9, generator=g) > 0.5) | torch.eye(9, dtype=torch.bool)
    ours = _attention_matmuls(q, k, v, mask, causal, 0.0)
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal)
    assert torch.allclose(ours, ref, atol=1e-5)
    grads = torch.autograd.grad(ours.square().sum(), (q, k, v))
    ref_grads = torch.autograd.grad(ref.square().sum(), (q, k, v))
    for a, b in zip(grads, ref_grads):
        assert torch.allclose(a, b, atol=1e-4)


def test_masked_keys_get_exactly_zero_weight():
    q, k, v = torch.randn(1, 1, 4, 8), torch.randn(1, 1, 4, 8), torch.randn(1, 1, 4, 8)
    mask = torch.ones(4, 4, dtype=torch.bool)
    mask[:, 3] = False
    out = _attention_matmuls(q, k, v, mask, False, 0.0)
    v2 = v.clone()
    v2[:, :, 3] = 1e6  # a masked key's value cannot leak, however large
    assert torch.equal(out, _attention_matmuls(q, k, v2, mask, False, 0.0))
