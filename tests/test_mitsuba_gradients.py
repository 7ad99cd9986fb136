"""Vertex and pose gradients of the Mitsuba backend against central finite differences.

The machinery is ntdm.experiments.gradcheck (that of ``ntdm gradcheck``): the gradient is
averaged over independent seeds, the finite difference uses common random numbers with stratified 16x16 samples per pixel and a step
of 0.02 (object units / radians), at which its coverage noise is ~1 % and its curvature error
O(h^2) far below that. The parameters in the default run have a gradient-to-noise ratio that
makes 5 % a ~3-sigma bound; the rest run with more seeds in the slow set.
"""
import pytest

from ntdm.experiments import gradcheck as gc

OPTS = dict(spp=16, sppp=8, grad_seeds=4, fd_spp=256, fd_seeds=2, step=2e-2)
_problems = {}


def _problem(textured: bool, loss: str = "features"):
    key = (textured, loss)
    if key not in _problems:
        pr = gc.Problem(textured=textured, loss=loss)
        _problems[key] = (pr, pr.build())
    return _problems[key]


def _check(name, textured=True, loss="features", **over):
    pr, p = _problem(textured, loss)
    return gc.check_param("mitsuba", pr, p, name, **(OPTS | over))


@pytest.mark.parametrize("name", ["scale", "translate_y", "distance", "rot_x"])
def test_textured_gradient_matches_finite_differences(name):
    res = _check(name, textured=True)
    assert res["rel_err"] < 0.05, res


@pytest.mark.parametrize("name", ["scale", "azimuth"])
def test_constant_texture_gradient_matches_finite_differences(name):
    res = _check(name, textured=False)
    assert res["rel_err"] < 0.05, res


def test_similarity_loss_gradient_matches_finite_differences():
    res = _check("scale", loss="similarity", grad_seeds=6)
    assert res["rel_err"] < 0.05, res


def test_dropping_the_silhouette_term_breaks_agreement():
    with_term = _check("scale")
    without = _check("scale", sppp=0)
    assert with_term["rel_err"] < 0.05
    # The interior term alone misses the coverage change of the whole rim.
    assert without["rel_err"] > 0.3, without


# Textured translate_x: its derivative is a near cancellation of the leading and trailing rim
# terms and varies strongly inside the difference's interval: L' ~ 145 at -0.02, ~70 at 0, ~55 at
# +0.02, by the gradient (60 seeds per point) and independently by differences over 0.005-wide
# sub-intervals (spp 1024, 16 seeds). The central difference over +-0.02 (~95) is its mean over the
# interval, not L'(0); the gradient averaged over the same interval (9 trapezoid nodes) gives ~90
# and is what the difference has to match (gradcheck.check_param, grad_nodes). Its difference has a
# per-seed spread of ~19 at 256 spp (4 seeds gave 110 against 98 +- 3 over 32 seeds): here it
# takes 1024 spp and 16 seeds (94 +- 1.5).
_OVERRIDES = {("translate_x", True): dict(grad_nodes=9, fd_spp=1024, fd_seeds=16)}
_CASES = [(n, t) for t in (True, False) for n in gc.PARAMS]


@pytest.mark.slow
@pytest.mark.parametrize("name,textured", _CASES)
def test_every_parameter_matches_finite_differences(name, textured):
    # Some derivatives are small next to the Monte-Carlo noise (e.g. translate_x here: leading and
    # trailing edges nearly cancel); for those, agreement within 3 combined standard errors.
    res = _check(name, textured=textured, **(dict(grad_seeds=16, fd_seeds=4) | _OVERRIDES.get((name, textured), {})))
    noise = 3.0 * (res["grad_se"] ** 2 + res["fd_se"] ** 2) ** 0.5
    assert abs(res["grad"] - res["fd"]) <= max(0.05 * abs(res["fd"]), noise), res
