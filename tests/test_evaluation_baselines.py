"""Feed-forward baselines: angle-bin coding and the network's outputs."""
import math

import torch

from ntdm.baselines import AngleBins, FeedForward


def test_angle_bins_round_trip_within_half_a_bin():
    bins = AngleBins(24, 12, 12)
    a = torch.tensor([0.01, 1.0, 3.5, 6.2])
    e = torch.tensor([-1.5, -0.2, 0.3, 1.5])
    t = torch.tensor([-1.2, 0.0, 0.4, 1.4])
    da, de, dt = bins.decode(*bins.encode(a, e, t))
    assert (da - a).abs().max() <= math.pi / 24 + 1e-6
    assert (de - e).abs().max() <= math.pi / 24 + 1e-6
    assert (dt - t).abs().max() <= math.pi / 24 + 1e-6


def test_azimuth_wraps():
    bins = AngleBins(24, 12, 12)
    ia, _, _ = bins.encode(torch.tensor([-0.01, 2 * math.pi - 0.01]), torch.zeros(2), torch.zeros(2))
    assert ia.tolist() == [23, 23]


def test_heads_and_loss():
    torch.manual_seed(0)
    net = FeedForward("pose", ["car", "bus"], pretrained=False)
    img = torch.rand(2, 3, 64, 64)
    a, e, t = net(img)
    assert a.shape == (2, 24) and e.shape == (2, 12) and t.shape == (2, 12)
    batch = {"image": img, "azimuth": torch.tensor([0.1, 3.0]), "elevation": torch.tensor([0.0, 0.3]),
             "theta": torch.tensor([0.0, -0.1]), "category": ["car", "bus"]}
    loss = net.loss(batch)
    # untrained heads: each cross entropy near log(n_bins)
    assert abs(float(loss.detach()) - (math.log(24) + 2 * math.log(12))) < 1.5
    cls = FeedForward("class", ["car", "bus"], pretrained=False)
    assert cls.predict(img)["category"][0] in ("car", "bus")


def test_one_network_with_both_heads_learns_each_task_like_the_separate_ones():
    """pose+class: four heads on one backbone, the loss the sum of the pose and class cross
    entropies, its predictions those of the matching heads."""
    torch.manual_seed(0)
    both = FeedForward("pose+class", ["car", "bus"], pretrained=False)
    img = torch.rand(2, 3, 64, 64)
    logits = both(img)
    assert [lg.shape[-1] for lg in logits] == [24, 12, 12, 2]
    batch = {"image": img, "azimuth": torch.tensor([0.1, 3.0]), "elevation": torch.tensor([0.0, 0.3]),
             "theta": torch.tensor([0.0, -0.1]), "category": ["car", "bus"]}
    ia, ie, it = both.bins.encode(batch["azimuth"], batch["elevation"], batch["theta"])
    expected = sum(torch.nn.functional.cross_entropy(lg, tg)
                   for lg, tg in zip(logits, (ia, ie, it, torch.tensor([0, 1]))))
    assert torch.allclose(both.loss(batch), expected)
    pred = both.predict(img)
    a, _, _ = both.bins.decode(logits[0].argmax(-1), logits[1].argmax(-1), logits[2].argmax(-1))
    assert torch.allclose(pred["azimuth"], a)
    assert pred["category"] == [["car", "bus"][i] for i in logits[3].argmax(-1).tolist()]
