"""Two-hot pose targets: the loss on hand-made distributions, and the model's use of it."""

import math

import pytest
import torch
import torch.nn.functional as F

from entl.model import ENTL, ENTLConfig
from entl.model.model import two_hot_cross_entropy

P = torch.tensor([[0.1, 0.2, 0.3, 0.4]])


def test_two_hot_splits_the_mass_between_the_two_nearest_bins():
    logits = P.log()
    assert two_hot_cross_entropy(logits, torch.tensor([1.25])).item() == pytest.approx(
        -(0.75 * math.log(0.2) + 0.25 * math.log(0.3)))
    # past the last bin: the heading wraps to bin 0, a position stays in the last bin
    assert two_hot_cross_entropy(logits, torch.tensor([3.5]), wrap=True).item() == pytest.approx(
        -(0.5 * math.log(0.4) + 0.5 * math.log(0.1)))
    assert two_hot_cross_entropy(logits, torch.tensor([3.0])).item() == pytest.approx(-math.log(0.4))
    x = torch.randn(7, 12)
    bins = torch.randint(0, 12, (7,))
    assert torch.allclose(two_hot_cross_entropy(x, bins.float()), F.cross_entropy(x, bins))


def test_the_distribution_that_minimises_it_has_the_coordinate_as_its_expected_bin():
    logits = torch.zeros(1, 10, requires_grad=True)
    opt = torch.optim.Adam([logits], lr=0.1)
    for _ in range(2000):
        opt.zero_grad()
        two_hot_cross_entropy(logits, torch.tensor([4.3])).backward()
        opt.step()
    p = logits.softmax(-1)[0]
    assert (p * torch.arange(10)).sum().item() == pytest.approx(4.3, abs=0.01)


def _model(pose_target):
    cfg = ENTLConfig.preset("entl-tiny", image_tokens=4, vocab_size=16, window=6, pose_target=pose_target)
    torch.manual_seed(0)
    return ENTL(cfg), cfg


def test_a_two_hot_model_trains_on_pose_coords_and_says_when_they_are_missing():
    bin_model, cfg = _model("bin")
    model, _ = _model("two-hot")
    batch = ENTL.example_batch(cfg, B=2, T=6)
    logits = model(batch, compute_loss=False).logits
    # coordinates on the bin centres are the bins themselves: the same loss as the bin targets
    on_centres = {**batch, "pose_coords": batch["pose"].float()}
    assert torch.allclose(model.losses(logits, on_centres)["pose"], bin_model.losses(logits, batch)["pose"])
    shifted = {**batch, "pose_coords": batch["pose"].float() + 0.4}
    assert not torch.allclose(model.losses(logits, shifted)["pose"], bin_model.losses(logits, batch)["pose"])
    with pytest.raises(ValueError, match="pose_coords"):
        model(batch)
    with pytest.raises(ValueError, match="pose_target"):
        ENTLConfig(pose_target="gauss")
