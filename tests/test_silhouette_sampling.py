"""The Mitsuba backend's silhouette sampler: fractional sample counts and stratification.

The silhouette pass draws ``round(H * W * sppp)`` samples (fractions of a sample per pixel
allowed) and, by default, stratifies them over the silhouette's edges. Both must leave the
estimator unbiased: the closed-form area derivative of a sphere (test_silhouette_known_answer's
scene) holds for every sampler, and the silhouette term of a textured similarity gradient has the
same mean with and without stratification, within the standard errors of 8 seeds.
"""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from _mitsuba_helpers import FOCAL, H, W, ellipsoid, smooth_texture
from _raster_threads import one_thread  # noqa: F401  (autouse fixture)
from test_silhouette_known_answer import H as SPHERE_HW
from test_silhouette_known_answer import _gradient, _known

from ntdm.camera import Camera
from ntdm.mi_integrator.integrator import silhouette_samples
from ntdm.renderer import make_renderer


def test_sample_count_rounds_the_image_share():
    assert silhouette_samples(80, 100, 0.5) == 4000
    assert silhouette_samples(80, 100, 1) == 8000
    assert silhouette_samples(3, 3, 0.25) == 2  # round(2.25)
    assert silhouette_samples(3, 3, 0.01) == 1  # a positive sppp draws at least one sample
    assert silhouette_samples(80, 100, 0) == 0


@pytest.mark.parametrize("sppp,stratify", [(0.5, True), (0.25, True), (0.5, False), (1, False)])
def test_every_sampler_gives_the_known_area_derivative(sppp, stratify):
    area, slope = _known()
    r = make_renderer("mitsuba", SPHERE_HW, SPHERE_HW, spp=16, sppp=sppp, stratify_silhouette=stratify)
    a, g = _gradient(r)
    assert a == pytest.approx(area, rel=0.005)
    assert g == pytest.approx(slope, rel=0.01)  # measured: 0.1 % low for each


def _silhouette_term(sppp: float, stratify: bool, seed: int) -> torch.Tensor:
    """d loss / d (azimuth, elevation, theta, distance) of the silhouette term alone: the gradient
    minus that of the same seed without the silhouette pass (same interior samples)."""
    template, faces, verts = ellipsoid(3)
    texture = smooth_texture(3, 16, 4)
    g = torch.Generator().manual_seed(1)
    fmap = F.normalize(torch.randn(4, H, W, generator=g), dim=0)
    beta = F.normalize(torch.randn(4, generator=g), dim=0)
    grads = []
    for s in (sppp, 0):
        r = make_renderer("mitsuba", H, W, spp=4, sppp=s, stratify_silhouette=stratify, seed=seed)
        pose = [torch.tensor(x, requires_grad=True) for x in (0.4, 0.25, 0.1, 5.0)]
        cam = Camera.from_pose(*pose, H, W, focal=FOCAL)
        loss = r.similarity(verts, faces, template, texture, cam, fmap, beta, foreground=False).loss
        grads.append(torch.stack(torch.autograd.grad(loss, pose)))
    return grads[0] - grads[1]


def test_stratification_keeps_the_silhouette_term_unbiased():
    n = 8
    strat = torch.stack([_silhouette_term(1.0, True, s) for s in range(n)])
    indep = torch.stack([_silhouette_term(1.0, False, 100 + s) for s in range(n)])
    diff = strat.mean(0) - indep.mean(0)
    sem = torch.sqrt(strat.var(0) / n + indep.var(0) / n)
    assert bool((indep.mean(0).abs() > 3 * indep.std(0) / math.sqrt(n))[[0, 1, 3]].all())  # a real signal
    assert bool((diff.abs() <= 4 * sem).all()), (diff, sem)


SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "silhouette_noise.py"


def test_the_noise_script_writes_a_row_per_sampler(tmp_path):
    out = tmp_path / "noise.json"
    p = subprocess.run([sys.executable, str(SCRIPT), "--seeds", "3", "--samplers", "stratified:0.5,independent:0.25",
                        "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    assert res["seeds"] == 3 and res["params"] == ["azimuth", "elevation", "theta", "distance"]
    assert [(r["sampler"], r["sppp"], r["samples"]) for r in res["rows"]] == [("stratified", 0.5, 4000),
                                                                          ("independent", 0.25, 2000)]
    for r in res["rows"]:
        assert all(math.isfinite(x) and x > 0 for x in r["silhouette_rel_sd"] + r["total_rel_sd"])


def test_the_noise_script_names_a_bad_sampler():
    p = subprocess.run([sys.executable, str(SCRIPT), "--samplers", "sobol:1"], capture_output=True, text=True)
    assert p.returncode == 2 and "--samplers: expected items like stratified:0.5" in p.stderr
