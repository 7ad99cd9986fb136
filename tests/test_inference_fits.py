"""Adam fits of many starts at once (ntdm.inference.fit.optimize_many): batched equals
sequential, the convergence stop, the size prior, the flip start."""
import math

import pytest
import torch
from _inference_fixtures import EllipsoidShapes, make_scene, smooth_texture

from ntdm.camera import Camera, pose_rotation, rotation_error
from ntdm.inference.choice import choose_start
from ntdm.inference.config import InferenceConfig
from ntdm.inference.fit import FitProblem, Hypothesis, _Adam, _batched_loss, converged, fit_categories, optimize_many
from ntdm.inference.models import Renderers
from ntdm.inference.objective import Objective, Target, augment_texture

H, W, FOCAL = 32, 40, 180.0


@pytest.fixture(scope="module")
def shapes():
    return EllipsoidShapes("car", (0.5, 0.35, 0.3), torch.tensor([[0.2, 0.0, -0.2], [-0.1, 0.2, 0.2]]))


def _camera():
    return Camera.from_pose(1.0, 0.35, 0.15, 5.3, H, W, focal=FOCAL)


def _target(renderer, shapes, tex):
    scene = make_scene(renderer, shapes, tex, _camera(), shapes.one_hot(2))
    return Target(scene.feature_map, scene.bank, "mean")


@pytest.fixture(scope="module")
def scene(shapes):
    """(raster renderer, texture, target): the image is the mesh at the true pose over clutter."""
    r = Renderers("raster").get(H, W)
    tex = smooth_texture(16)
    return r, tex, _target(r, shapes, tex)


def test_batched_fits_equal_sequential_fits(shapes, scene):
    """One batched render gives every fit the loss and gradient it gets alone (up to float
    rounding), so Adam takes the same step; over many steps the fits follow the same path."""
    r, tex, target = scene
    tex_aug = augment_texture(tex)
    starts = [Hypothesis(torch.tensor(a), torch.tensor(0.2), torch.tensor(0.0), torch.tensor(5.0),
                         _camera().principal.clone(), shapes.one_hot(k), torch.ones(3))
              for a, k in ((0.8, 1), (1.3, 2), (2.5, 1))]
    problems = [FitProblem(r, shapes, tex_aug, target, FOCAL, s) for s in starts]
    cfg = InferenceConfig(steps=12, converge_window=0)
    together = [_Adam(p, cfg) for p in problems]
    loss = _batched_loss(together, Objective(target, "max")).total
    loss.sum().backward()
    for p, joint, value in zip(problems, together, loss.detach()):
        alone = _Adam(p, cfg)
        single = _batched_loss([alone], Objective(target, "max")).total
        single.sum().backward()
        assert abs(float(single.detach()) - float(value)) < 1e-6
        for a, b in zip(joint.params, alone.params):
            assert torch.allclose(a.grad, b.grad, rtol=1e-4, atol=1e-6)
    # Twelve steps: a batch sums in another order (and torch's threads in another order every
    # run), 1e-7 differences that Adam's normalised steps carry into the parameters, measured
    # up to 1.6e-3 rad in azimuth and 1.2e-3 in the latent on 2 threads: 1e-2 is 0.6 degrees.
    for p, joint in zip(problems, optimize_many(problems, cfg)):
        alone = optimize_many([p], cfg)[0]
        assert len(joint.losses) == len(alone.losses) == 12
        assert torch.allclose(torch.tensor(joint.losses), torch.tensor(alone.losses), rtol=0, atol=1e-3)
        for name in ("azimuth", "elevation", "theta", "distance", "z", "scale"):
            assert torch.allclose(getattr(joint.result, name), getattr(alone.result, name), atol=1e-2), name


def test_convergence_stop():
    flat = [0.5] * 20
    assert converged(flat, 10, 1e-3)
    assert not converged(flat[:19], 10, 1e-3)  # fewer than two windows: keep going
    falling = [0.5 - 0.001 * i for i in range(20)]  # 0.01 lower over one window
    assert not converged(falling, 10, 1e-3)
    assert converged(falling, 10, 0.02)
    assert not converged(flat, 0, 1.0)  # window 0 never stops


def test_a_fit_stops_at_convergence_and_records_its_steps(shapes, scene):
    r, tex, target = scene
    start = Hypothesis(torch.tensor(1.0), torch.tensor(0.35), torch.tensor(0.15), torch.tensor(5.3),
                       _camera().principal.clone(), shapes.one_hot(2), torch.ones(3))  # the true pose
    cfg = InferenceConfig(steps=200, converge_window=5, converge_tol=1e-3)
    (trace,) = optimize_many([FitProblem(r, shapes, augment_texture(tex), target, FOCAL, start)], cfg)
    assert 10 <= len(trace.losses) < 200
    assert converged(trace.losses, 5, 1e-3) and not converged(trace.losses[:-1], 5, 1e-3)


def test_size_prior_adds_log_distance_and_log_scale_squares(shapes, scene):
    r, tex, target = scene
    start = Hypothesis(torch.tensor(1.0), torch.tensor(0.35), torch.tensor(0.15), torch.tensor(4.0),
                       _camera().principal.clone(), shapes.one_hot(2), torch.tensor([1.2, 0.9, 1.0]))
    fit = _Adam(FitProblem(r, shapes, augment_texture(tex), target, FOCAL, start), InferenceConfig())
    plain = _batched_loss([fit], Objective(target, "max")).total
    parts = _batched_loss([fit], Objective(target, "max", size_prior=0.5, distance=5.0))
    with_prior = parts.total
    assert torch.equal(parts.reconstruction, plain) and set(parts.terms) == {"size_prior"}
    s = torch.tensor([1.2, 0.9, 1.0]).log()
    expected = 0.5 * (torch.tensor(4.0 / 5.0).log() ** 2 + (s ** 2).mean())
    assert torch.allclose(with_prior - plain, expected.reshape(1), atol=1e-6)
    (with_prior - plain).sum().backward()
    # d/dd of w log(d/5)^2 = 2 w log(d/5) / d: negative closer than 5, so Adam moves the camera out
    assert abs(float(fit.angles[3].grad) - 2 * 0.5 * float(torch.tensor(0.8).log()) / 4.0) < 1e-5


def test_each_image_restarts_the_mitsuba_sample_sequence():
    """infer_dataset reseeds the renderers per image, so an image gets the samples it would get
    in a fresh process: a resumed or sharded run renders it alike."""
    rs = Renderers("mitsuba", seed=5)
    early = rs.get(8, 10)
    [early._next_seed() for _ in range(3)]  # another image's renders
    rs.reseed(1234)
    late = rs.get(12, 16)  # built after the reseed: starts there too
    assert [early._next_seed() for _ in range(3)] == [1234, 1235, 1236]
    assert [late._next_seed() for _ in range(2)] == [1234, 1235]


def test_the_flip_start_recovers_a_search_that_picked_the_mirror(shapes, scene):
    """The search's best hypothesis is the true pose's azimuth mirror (a + pi): a fit from it
    stays there; with flip_start the mirror of that start (the true grid pose) is fitted beside
    it and, ending at the lower loss, wins, its search loss recorded as the fit's initial one."""
    r, tex, target = scene
    a, e, t = 1.0, 0.35, 0.15  # _camera()'s pose
    poses = torch.tensor([[a + math.pi, e, t], [a, e, t], [2.5, 0.0, 0.0]])
    search = (torch.tensor([[0.0], [1.0], [2.0]]), poses, shapes.one_hot(2).reshape(1, -1))
    camera0 = Camera.from_pose(a, e, t, 5.0, H, W, focal=FOCAL)
    truth = pose_rotation(a, e, t)
    errors, fits = {}, {}
    for flip in (False, True):
        cfg = InferenceConfig(steps=30, flip_start=flip)
        fit = fit_categories(r, {"car": shapes}, {"car": tex}, target, camera0, cfg, {"car": search})["car"]
        h = fit.result
        errors[flip] = math.degrees(float(rotation_error(pose_rotation(h.azimuth, h.elevation, h.theta), truth)))
        fits[flip] = fit
    assert errors[False] > 90 and errors[True] < 5, errors
    assert fits[True].loss < fits[False].loss
    assert float(fits[True].start.azimuth) == pytest.approx(a) and fits[True].init_loss == 1.0
    # every start's outcome is recorded: the search's pick first, its flip second, the flip chosen
    first, second = fits[True].starts
    assert (first.flip, first.chosen, second.flip, second.chosen) == (False, False, True, True)
    assert first.start == pytest.approx((a + math.pi, e, t)) and second.start == pytest.approx((a, e, t))
    assert second.loss == fits[True].loss and first.loss > second.loss
    assert (fits[False].starts[0].flip, fits[False].starts[0].chosen) == (False, True) and len(fits[False].starts) == 1
    # A margin above the flip's gain keeps the search's pick (the same fits, the other choice);
    # one below it does not.
    gain = first.loss - second.loss
    for margin, flip_wins in ((gain + 1e-3, False), (gain - 1e-3, True)):
        cfg = InferenceConfig(steps=30, flip_start=True, flip_margin=margin)
        fit = fit_categories(r, {"car": shapes}, {"car": tex}, target, camera0, cfg, {"car": search})["car"]
        assert [o.chosen for o in fit.starts] == [not flip_wins, flip_wins]
        assert fit.loss == pytest.approx(fit.starts[int(flip_wins)].loss)
        assert float(fit.start.azimuth) == pytest.approx(a if flip_wins else a + math.pi)


def test_choose_start_counts_a_flip_the_margin_higher():
    assert choose_start(0.49, False, 0.50, False) and not choose_start(0.50, False, 0.50, False)  # ties keep the first
    assert choose_start(0.49, True, 0.50, False, 0.0)
    assert not choose_start(0.495, True, 0.50, False, 0.01)  # 0.505 against 0.50
    assert choose_start(0.485, True, 0.50, False, 0.01)  # 0.495 against 0.50
    assert choose_start(0.495, True, 0.50, True, 0.01)  # two flips: the margin cancels
    assert choose_start(0.505, False, 0.50, True, 0.01)  # a plain start against a flip: 0.505 < 0.51
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="flip_margin"):
            InferenceConfig(flip_margin=bad)
