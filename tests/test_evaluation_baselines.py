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


RED, BLUE = (0.8, 0.2, 0.2), (0.2, 0.2, 0.8)
SIZE = (64, 64)  # the classifier trunk pools a stride-32 map: 2x2 cells


def _colour_data(root, label_by_colour: bool, n_train: int = 8):
    """Train: ``n_train`` images per category, val: 4. With ``label_by_colour`` every car is red
    and every aeroplane blue; otherwise each category is half red, half blue (in both splits), so
    the colour says nothing about the class."""
    from _tiny_data import TinyImage, write_tiny_dataset

    def colour(cat, k):
        if label_by_colour:
            return RED if cat == "car" else BLUE
        return RED if k % 2 else BLUE

    def images(n, seed):
        return [TinyImage(cat, f"{cat[0]}{k}", rgb=colour(cat, k), noise_seed=seed + 10 * k + i)
                for i, cat in enumerate(("car", "aeroplane")) for k in range(n)]

    assert n_train <= 10  # train noise seeds 0..10 n_train + 1 stay below the val seeds (100...)
    train, val = images(n_train, 0), images(4, 100)
    write_tiny_dataset(root, "train", train, SIZE)
    return write_tiny_dataset(root, "val", val, SIZE)


def test_classifier_learns_separable_images_and_not_uninformative_labels(tmp_path):
    """Res-Class trained and scored by the demo's own functions: on images whose colour gives the
    class (red cars, blue aeroplanes) it classifies held-out images right, and the per-image
    scores carry the images' names; the control, where the colour says nothing about the class,
    is at chance on held-out images (any rule by colour scores exactly 4 of 8)."""
    from ntdm.baselines import evaluate_feedforward, train_feedforward
    from ntdm.evaluation.metrics import summarize

    acc = {}
    for informative in (True, False):
        data = _colour_data(tmp_path / f"data_{informative}", informative)
        model = train_feedforward(data, tmp_path / f"run_{informative}", "class", epochs=8, lr=3e-3,
                                  categories=["car", "aeroplane"], progress=False)
        scores = evaluate_feedforward(model, data, ("L0",), split="val")
        assert sorted(s.name for s in scores) == sorted([f"car/c{k}" for k in range(4)]
                                                        + [f"aeroplane/a{k}" for k in range(4)])
        assert all(s.pose_error is None and s.correct is not None for s in scores)  # a classifier only
        acc[informative] = summarize(scores)["cls_acc"]
    assert acc[True] == 1.0
    assert acc[False] <= 0.75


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


def test_batch_norm_recalibration_averages_the_batch_statistics_of_one_pass():
    """Known answer: after recalibrate_batch_norm over two batches, each batch norm's running
    mean is the mean of the two batch means and its running variance the mean of the two
    unbiased batch variances (momentum None: a cumulative average); the momentum and the
    train/eval mode are restored."""
    from ntdm.baselines.feedforward import recalibrate_batch_norm

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 1), torch.nn.BatchNorm2d(4, momentum=0.01))
    batches = [{"image": torch.randn(2, 3, 5, 5) + k} for k in range(2)]
    net.eval()
    recalibrate_batch_norm(net, batches)
    bn = net[1]
    with torch.no_grad():
        ys = [net[0](b["image"]) for b in batches]
    mean = torch.stack([y.mean((0, 2, 3)) for y in ys]).mean(0)
    var = torch.stack([y.transpose(0, 1).reshape(4, -1).var(1, unbiased=True) for y in ys]).mean(0)
    assert torch.allclose(bn.running_mean, mean, atol=1e-5)
    assert torch.allclose(bn.running_var, var, rtol=1e-4)
    assert bn.momentum == 0.01 and not net.training


def test_baseline_trunk_is_the_imagenet_classifier_without_its_last_layer():
    """The heads sit on the classifier's pooled 1280 channels (EfficientNet-Lite0: blocks, 1x1
    conv head), not on NTDM's stride-8 unit features; ResNet trunks keep torchvision's names."""
    from ntdm.features.backbone import make_classifier

    net = FeedForward("pose+class", ["car", "bus"], pretrained=False)
    assert net.backbone.out_dim == 1280 and all(h.in_features == 1280 for h in net.heads)
    assert not any(k.startswith(("upsample", "head")) for k in net.backbone.state_dict())
    r18 = make_classifier("resnet18", pretrained=False)
    assert r18.out_dim == 512 and "trunk.layer4.1.bn2.running_var" in r18.state_dict()
    assert r18(torch.rand(1, 3, 64, 64)).shape == (1, 512)
