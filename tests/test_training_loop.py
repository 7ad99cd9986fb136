"""Training (ntdm.training.trainer and .run) on a small rendered scene: step direction, accuracy, resume, DDP.

The scene: two categories of deformable meshes, each painted with a smooth random RGB texture
(one view bin) and rendered by the raster backend over random smooth backgrounds from random
poses; 96x96 images (12x12 feature maps). Appearance is a function of the surface point, so a
feature extractor can learn where on the surface a pixel lies.
"""
import functools
import json
import math

import pytest
import torch
import torch.nn.functional as F
from _raster_threads import one_thread  # noqa: F401  (autouse: one intra-op thread on the shared CPU)

from ntdm.camera import Camera
from ntdm.training import FAST, TrainConfig, Trainer, load_trained, train
from ntdm.training.trainer import initial_textures
from ntdm.training.views import prepare_views

SIZE, FOCAL = 96, 170.0
CATS = ("ball", "egg")


@functools.lru_cache(maxsize=None)
def scene(n_train: int = 8, n_val: int = 3, seed: int = 0):
    from ntdm.geometry import DeformableMesh
    from ntdm.renderer import make_renderer

    g = torch.Generator().manual_seed(seed)
    renderer = make_renderer("raster", SIZE, SIZE, soft=False)
    shapes, sets = {}, {"train": [], "val": []}
    for ci, c in enumerate(CATS):
        torch.manual_seed(seed + ci)
        model = DeformableMesh(2, c)
        shapes[c] = model
        coarse = torch.rand(1, 3, 6, 6, generator=g)
        tex = F.interpolate(coarse, size=(32, 32), mode="bicubic", align_corners=False).clamp(0, 1)
        tex = tex.permute(0, 2, 3, 1).contiguous()  # [1, 32, 32, 3]
        for split, n in (("train", n_train), ("val", n_val)):
            for i in range(n):
                az = float(torch.rand(1, generator=g)) * 2 * math.pi
                el = float(torch.rand(1, generator=g)) * 0.8 - 0.2
                th = float(torch.rand(1, generator=g)) * 0.4 - 0.2
                cam = Camera.from_pose(az, el, th, 5.0, SIZE, SIZE, focal=FOCAL)
                cad = 1 + int(torch.randint(0, 2, (1,), generator=g))
                with torch.no_grad():
                    out = renderer.render(model(model.one_hot(cad)), model.faces, model.template, tex, cam,
                                          background=torch.zeros(3))
                bg = F.interpolate(torch.rand(1, 3, 8, 8, generator=g), size=(SIZE, SIZE), mode="bilinear",
                                   align_corners=False)[0]
                image = (out.features + (1 - out.mask)[None] * bg).clamp(0, 1)
                sets[split].append({"image": image.float(), "category": c, "cad_index": cad, "camera": cam,
                                    "name": f"{c}_{split}_{i}"})
    return sets["train"], sets["val"], shapes


def config(**changes) -> TrainConfig:
    base = TrainConfig(**FAST).replace(texture_size=32, batch_size=4, checkpoint_every=0, epochs=1,
                                       n_positive=200, n_negative=300, n_class_negative=100)
    return base.replace(**changes)


def _run(out, cfg, n_train=8, n_val=3):
    tr, va, shapes = scene(n_train, n_val)
    return train(None, None, out, cfg, train_set=tr, val_set=va, shape_models=shapes, progress=False)


def test_one_step_lowers_the_loss_and_moves_seen_texels_towards_the_features():
    tr, _, shapes = scene()
    # Adam's first step is lr * sign(gradient) per parameter: a descent direction, so a small lr
    # must lower the loss (a large one may overshoot on millions of parameters at once).
    cfg = config(lr=1e-5)
    views = prepare_views(tr, shapes, "raster", cfg)
    trainer = Trainer(cfg, list(CATS))
    item_cat = [CATS.index(it["category"]) for it in tr]
    initial_textures(trainer, tr, views, item_cat, list(range(len(tr))))
    idx = [0, 3, 4, 7]
    batch = ([tr[i]["image"] for i in idx], [views[i] for i in idx], [item_cat[i] for i in idx], idx)
    with torch.no_grad():
        before, update, _ = trainer.forward(*batch, step=0)
    theta0 = trainer.textures.theta.clone()
    bank0 = trainer.background.bank.clone()
    params0 = [p.detach().clone() for p in trainer.backbone.parameters()]
    trainer.step(*batch, batch_total=len(idx))
    assert any(not torch.equal(p0, p) for p0, p in zip(params0, trainer.backbone.parameters()))
    assert not torch.equal(bank0, trainer.background.bank)  # the batch's off-object features went in

    # Backbone: the same loss (same samples, same textures and bank) is lower after the step.
    theta1 = trainer.textures.theta.clone()
    trainer.textures.theta.copy_(theta0)
    trainer.background.bank.copy_(bank0)
    with torch.no_grad():
        after, _, _ = trainer.forward(*batch, step=0)
    trainer.textures.theta.copy_(theta1)
    assert float(after) < float(before)

    # Textures: every seen texel and bin is at least as close to this batch's mean surface feature
    # as before (strictly closer where there was room), unseen texels are untouched.
    seen = update.A > 0  # [K, b, q, q]
    target = F.normalize(update.S, dim=-1)
    cos0 = (theta0 * target).sum(-1)[seen]
    cos1 = (theta1 * target).sum(-1)[seen]
    assert bool((cos1 >= cos0 - 1e-6).all())
    room = cos0 < 0.999  # the E-step put some texels at their features already
    assert int(room.sum()) > 100 and float((cos1[room] > cos0[room] + 1e-7).float().mean()) > 0.9
    assert torch.equal(theta1[~seen], theta0[~seen])


def test_short_training_finds_correspondences_far_above_chance(tmp_path):
    metrics = _run(tmp_path / "run", config(epochs=4), n_train=12)  # 24 images: 6 steps per epoch
    print(f"\ncorrespondence_acc {metrics['correspondence_acc']:.3f}, chance {metrics['chance_acc']:.4f}, "
          f"{metrics['heldout_pixels']} held-out pixels, {metrics['images_per_s']:.2f} images/s")
    assert metrics["chance_acc"] < 0.05
    assert metrics["correspondence_acc"] > 10 * metrics["chance_acc"]
    assert metrics["correspondence_acc"] > 0.2
    losses = [json.loads(line)["loss"] for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert len(losses) == 4 * 6 and sum(losses[-6:]) < sum(losses[:6])
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["correspondence_acc"] == metrics["correspondence_acc"] and on_disk["images_per_s"] > 0
    tm = load_trained(tmp_path / "run")
    assert tm.categories == list(CATS) and tm.textures["egg"].shape == (FAST_BINS, 32, 32, 128)


FAST_BINS = TrainConfig().n_bins


def _final_state(run):
    payload = torch.load(run / "checkpoint.pt", weights_only=False)
    return payload["backbone"], payload["textures"]["theta"], payload["background"]["bank"], payload["log"]


def test_resume_after_an_interruption_gives_the_uninterrupted_result(tmp_path, monkeypatch):
    cfg = config(epochs=2, checkpoint_every=1)
    _run(tmp_path / "straight", cfg, n_train=4)  # 8 images, batches of 4: 2 steps per epoch

    real_step = Trainer.step

    def interrupted(self, *args, **kwargs):
        if self.global_step == 3:  # after the checkpoint of step 3, mid-way through epoch 1
            raise KeyboardInterrupt
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(Trainer, "step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path / "resumed", cfg, n_train=4)
    assert torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=False)["step_in_epoch"] == 1
    monkeypatch.setattr(Trainer, "step", real_step)
    metrics = _run(tmp_path / "resumed", cfg, n_train=4)
    assert metrics["resumed"] and metrics["steps"] == 4

    a, b = _final_state(tmp_path / "straight"), _final_state(tmp_path / "resumed")
    for k in a[0]:
        assert torch.allclose(a[0][k].float(), b[0][k].float(), atol=1e-6), k
    assert torch.allclose(a[1], b[1], atol=1e-6) and torch.allclose(a[2], b[2], atol=1e-6)
    assert [e["loss"] for e in a[3]] == pytest.approx([e["loss"] for e in b[3]], rel=1e-5)


def test_resume_refuses_a_checkpoint_with_other_settings(tmp_path):
    _run(tmp_path / "run", config(epochs=1), n_train=4)
    with pytest.raises(ValueError, match="texture_size"):
        _run(tmp_path / "run", config(epochs=1, texture_size=16), n_train=4)


def _record_first_gradient(path) -> None:
    """In this process, from now on: after the first training step, rank 0 saves the backbone's
    gradient (under DDP: the all-reduced mean of the processes') to ``path``."""
    real = Trainer.step

    def step(self, *args, **kwargs):
        loss = real(self, *args, **kwargs)
        if self.global_step == 1 and self.ddp.rank == 0:
            torch.save({n: p.grad.clone() for n, p in self.backbone.named_parameters() if p.grad is not None}, path)
        return loss

    Trainer.step = step


def _ddp_worker(rank: int, world: int, init_file: str, out: str, cfg_dict: dict, grad_path: str) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    _record_first_gradient(grad_path)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        _run(out, TrainConfig(**cfg_dict), n_train=4, n_val=1)
    finally:
        dist.destroy_process_group()


def test_ddp_with_two_processes_matches_one_process(tmp_path, monkeypatch):
    """Two gloo processes, each on half of every batch of 4, against one process on the whole of
    it, both on one torch thread (the convolutions' float order depends on the thread count:
    two single-process runs on one and two threads differ as much as any two arithmetics do)."""
    import dataclasses

    import torch.multiprocessing as mp

    cfg = config(epochs=1, batch_size=4)
    with monkeypatch.context() as m:
        m.setattr(Trainer, "step", Trainer.step)  # restored after the reference run
        _record_first_gradient(tmp_path / "grad_single.pt")
        assert torch.get_num_threads() == 1  # the one_thread fixture
        single = _run(tmp_path / "single", cfg, n_train=4, n_val=1)  # 8 images: 2 steps
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "init"), str(tmp_path / "ddp"), dataclasses.asdict(cfg),
                                str(tmp_path / "grad_ddp.pt")), nprocs=2, join=True)
    ddp = json.loads((tmp_path / "ddp" / "metrics.json").read_text())
    assert ddp["processes"] == 2 and single["processes"] == 1

    # The first step's gradient is the whole batch's, up to float32 rounding of its sums (measured:
    # 3e-6 of each tensor's largest entry): the shares, the loss scaling and DDP's mean are right.
    g1, g2 = torch.load(tmp_path / "grad_single.pt"), torch.load(tmp_path / "grad_ddp.pt")
    assert g1.keys() == g2.keys()
    for k in g1:
        assert float((g1[k] - g2[k]).abs().max()) <= 1e-4 * float(g1[k].abs().max()) + 1e-12, k

    a, b = _final_state(tmp_path / "single"), _final_state(tmp_path / "ddp")
    assert [e["loss"] for e in a[3]] == pytest.approx([e["loss"] for e in b[3]], rel=1e-5)
    assert torch.allclose(a[1], b[1], atol=1e-5) and torch.allclose(a[2], b[2], atol=1e-5)
    # Adam divides by sqrt(v): a parameter whose gradient is at the rounding level takes a step of
    # up to lr in whichever direction the rounding points, so rounding alone moves a few of the
    # 5.1 M parameters by up to steps * lr (two single-process runs on one and on two threads: 487,
    # up to 3.4e-4 = 1.1 lr). A wrong gradient would move all of them: the mean stays far below lr.
    diff = torch.cat([(a[0][k].float() - b[0][k].float()).abs().reshape(-1) for k in a[0]])
    steps = len(a[3])
    assert float(diff.max()) <= steps * cfg.lr
    assert float(diff.mean()) < 1e-3 * cfg.lr
    assert ddp["correspondence_acc"] == pytest.approx(single["correspondence_acc"], abs=0.02)


def test_occlusion_augmentation_trains_on_the_occluded_images_and_views():
    """A step with ``occlusion`` > 0 is the step without it on the images and views that
    ntdm.training.occlusion makes of them (same samples, same texture update)."""
    from ntdm.training.occlusion import occlude_training_image

    tr, _, shapes = scene()
    cfg = config(occlusion=1.0, occlusion_band=(0.3, 0.6))
    views = prepare_views(tr, shapes, "raster", cfg)
    item_cat = [CATS.index(it["category"]) for it in tr]
    idx = [0, 3, 4, 7]
    images = [tr[i]["image"] for i in idx]
    plain = Trainer(cfg.replace(occlusion=0.0), list(CATS))
    aug = Trainer(cfg, list(CATS))
    aug.load_state_dict(plain.state_dict())
    made = [occlude_training_image(im, views[i], cfg.fragment_stride, 1.0, cfg.occlusion_band, cfg.seed, 2, i)
            for im, i in zip(images, idx)]
    assert all(r > 0 for _, _, r in made)
    with torch.no_grad():
        l_aug, u_aug, bg_aug = aug.forward(images, [views[i] for i in idx], [item_cat[i] for i in idx], idx, step=2)
        l_ref, u_ref, bg_ref = plain.forward([m[0] for m in made], [m[1] for m in made], [item_cat[i] for i in idx],
                                             idx, step=2)
        l_clean, u_clean, _ = plain.forward(images, [views[i] for i in idx], [item_cat[i] for i in idx], idx, step=2)
    assert torch.equal(l_aug, l_ref) and torch.equal(u_aug.A, u_ref.A) and torch.equal(bg_aug, bg_ref)
    assert float(u_aug.A.sum()) < float(u_clean.A.sum())  # the occluded texels got no update


def test_occluder_failures_are_counted_and_stop_the_run_above_the_bound(tmp_path, monkeypatch):
    """An occluder that cannot be placed trains its image unoccluded, counted: in the step's line
    of log.jsonl and in metrics.json; after the epoch a run with more faults per sample than
    max_fault_fraction stops with TrainingFaultError, and resumes under a larger bound."""
    from ntdm.training import occlusion
    from ntdm.training.faults import TrainingFaultError

    calls = []

    def every_fourth_fails(pixels, amodal, band, rng, patch):
        calls.append(1)
        if len(calls) % 4 == 1:
            raise RuntimeError("occlude: reached 0.05 instead of the band")
        return real(pixels, amodal, band, rng, patch=patch)

    real = occlusion.occlude
    monkeypatch.setattr(occlusion, "occlude", every_fourth_fails)
    cfg = config(occlusion=1.0, occlusion_band=(0.2, 0.5), max_fault_fraction=0.2, epochs=2)
    with pytest.raises(TrainingFaultError, match=r"25\.0% of the 8 samples so far fell back \(occluder_failed 2\), "
                                                 r"more than max_fault_fraction 0\.2"):
        _run(tmp_path / "run", cfg, n_train=4)  # 8 images, batches of 4: 2 steps per epoch, 8 occlusions
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [e["faults"] for e in log] == [{"occluder_failed": 1, "no_visible_texels": 0}] * 2
    metrics = _run(tmp_path / "run", cfg.replace(max_fault_fraction=0.25), n_train=4)  # resumes after epoch 0
    assert metrics["resumed"] and metrics["epochs"] == 2
    assert metrics["faults"] == {"occluder_failed": 4, "no_visible_texels": 0, "samples": 16, "fraction": 0.25}
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["faults"] == metrics["faults"]


def test_an_image_without_visible_texels_is_counted():
    tr, _, shapes = scene()
    cfg = config()
    views = prepare_views(tr, shapes, "raster", cfg)
    empty = views[1]._replace(hit=torch.zeros_like(views[1].hit), alpha=torch.zeros_like(views[1].alpha))
    trainer = Trainer(cfg, list(CATS))
    faults = {"occluder_failed": 0, "no_visible_texels": 0}
    item_cat = [CATS.index(it["category"]) for it in tr]
    with torch.no_grad():
        trainer.forward([tr[0]["image"], tr[1]["image"]], [views[0], empty], item_cat[:2], [0, 1], 0, faults)
    assert faults == {"occluder_failed": 0, "no_visible_texels": 1}
