"""The central-difference harness on functions with known gradients.

For a smooth L the central difference (L(h) - L(-h)) / 2h misses L'(0) by h^2 L'''(xi) / 6; it is
exact for a quadratic and, for sin(w p + phi), equals L'(0) sin(w h) / (w h). It is always the
mean slope over [-h, h]; where the slope jumps inside the interval (a kink) only the analytic
gradient averaged over the interval (grad_nodes) matches it.
"""
import math

import pytest
import torch

from ntdm.experiments.finite_diff import check_gradient, trapezoid_nodes

F64 = torch.float64


def test_a_quadratic_is_differenced_exactly_up_to_rounding():
    A = torch.tensor([[2.0, 0.5, -1.0], [0.5, 3.0, 0.2], [-1.0, 0.2, 1.5]], dtype=F64)
    b = torch.tensor([1.5, -0.7, 0.3], dtype=F64)

    def loss(p, _):
        return float(0.5 * p @ A @ p + b @ p + 4.0)

    h = 1e-3
    res = check_gradient(loss, lambda p, _: A @ p + b, 3, h, names=("x", "y", "z"), dtype=F64)
    # No truncation error (L''' = 0); rounding of L (|L| < 5, unit roundoff 1.1e-16) over 2h.
    assert torch.allclose(res.fd, b, rtol=0, atol=5 * 2.3e-16 / h)
    assert torch.equal(res.analytic, b)
    assert float(res.rel_err.max()) < 1e-9
    assert set(res.results()) == {"x", "y", "z"} and res.results()["y"]["analytic"] == pytest.approx(-0.7)


@pytest.mark.parametrize("h", [0.05, 0.1, 0.2])
def test_a_sine_has_the_second_order_truncation_error(h):
    w = torch.tensor([1.0, 3.0, 7.0], dtype=F64)
    phi = torch.tensor([0.3, -1.1, 2.0], dtype=F64)
    res = check_gradient(lambda p, _: float(torch.sin(w * p + phi).sum()), lambda p, _: w * torch.cos(w * p + phi),
                         3, h, dtype=F64)
    # fd_i = L'_i(0) sinc(w h) exactly, sinc(x) = sin(x) / x: rel err (against |fd|) = (1 - sinc) / sinc
    sinc = torch.sin(w * h) / (w * h)
    torch.testing.assert_close(res.rel_err, (1 - sinc) / sinc, rtol=1e-6, atol=1e-12)
    # and within the Taylor bound |fd - L'| <= h^2 max|L'''| / 6 = h^2 w^3 / 6
    assert torch.all((res.analytic - res.fd).abs() <= h ** 2 * w ** 3 / 6)


def test_halving_the_step_quarters_the_error_of_a_smooth_function():
    def errors(h):
        return check_gradient(lambda p, _: float(torch.exp(2 * p[0])), lambda p, _: 2 * torch.exp(2 * p),
                              1, h, dtype=F64).rel_err[0]

    # fd = L'(0) S with S = sinh(2h) / 2h = 1 + (2h)^2 / 6 + O(h^4), rel err (S - 1) / S: the ratio
    # of the errors at h and h / 2 tends to 4
    assert float(errors(0.1) / errors(0.05)) == pytest.approx(4.0, rel=0.01)


def test_the_node_average_of_a_smooth_slope_matches_the_difference_within_the_trapezoid_error():
    w, phi, h, m = 5.0, 0.4, 0.2, 9
    res = check_gradient(lambda p, _: math.sin(w * float(p[0]) + phi),
                         lambda p, _: w * torch.cos(w * p + phi), 1, h, grad_nodes=m, dtype=F64)
    # The mean slope over [-h, h] is the difference exactly; the trapezoid rule on m nodes misses it
    # by at most (2h / (m - 1))^2 max|L'''| / 12 = (2h / (m - 1))^2 w^3 / 12.
    bound = (2 * h / (m - 1)) ** 2 * w ** 3 / 12
    assert abs(float(res.analytic[0] - res.fd[0])) <= bound
    # while the slope at 0 is off by the much larger (w h)^2 / 6 relative truncation error
    at_zero = check_gradient(lambda p, _: math.sin(w * float(p[0]) + phi),
                             lambda p, _: w * torch.cos(w * p + phi), 1, h, dtype=F64)
    assert float(at_zero.rel_err[0]) > 20 * float(res.rel_err[0])


def test_a_kink_inside_the_interval_needs_the_node_averaged_gradient():
    # L(p) = s * max(p - a, 0): slope 0 left of a, s right of it; the kink a is inside [-h, h].
    s, a, h = 3.0, 0.31, 1.0

    def loss(p, _):
        return s * max(float(p[0]) - a, 0.0)

    def slope(p, _):
        return torch.tensor([s if float(p[0]) > a else 0.0], dtype=F64)

    at_zero = check_gradient(loss, slope, 1, h, dtype=F64)
    fd = s * (h - a) / (2 * h)  # the mean slope over [-h, h]
    assert float(at_zero.fd[0]) == pytest.approx(fd, rel=1e-12)
    assert float(at_zero.analytic[0]) == 0.0 and float(at_zero.rel_err[0]) == 1.0  # L'(0) is not the FD
    for m in (11, 101):
        res = check_gradient(loss, slope, 1, h, grad_nodes=m, dtype=F64)
        # The trapezoid rule misplaces the jump by at most half a sub-interval: |error| <= s / (2 (m - 1)).
        assert abs(float(res.analytic[0]) - fd) <= s / (2 * (m - 1)) + 1e-12
    assert float(res.rel_err[0]) < 0.015


def test_estimates_are_averaged_with_standard_errors_and_every_node_draws_its_own_sample():
    K, m, sigma = 8, 3, 0.5
    seen = []

    def gradient(p, sample):
        seen.append(sample)
        noise = torch.randn(1, generator=torch.Generator().manual_seed(sample), dtype=F64)
        return 2 * p + 1 + sigma * noise  # L = p^2 + p, plus zero-mean noise per estimate

    def loss(p, sample):  # common random numbers: the same offset on both sides cancels
        return float(p[0] ** 2 + p[0]) + 10.0 * sample

    res = check_gradient(loss, gradient, 1, 0.1, grad_nodes=m, fd_samples=4, grad_samples=K, dtype=F64)
    assert sorted(seen) == list(range(m * K))  # node j, estimate k: sample j * K + k
    assert res.analytic_samples.shape == (K, 1) and res.fd_samples.shape == (4, 1)
    assert float(res.fd[0]) == pytest.approx(1.0, abs=1e-9) and float(res.fd_se[0]) < 1e-9
    assert float(res.analytic_se[0]) == pytest.approx(float(res.analytic_samples[:, 0].std()) / math.sqrt(K))
    # the node average of 2p + 1 over a symmetric interval is 1; the noise is that of K averages
    assert abs(float(res.analytic[0]) - 1.0) < 4 * sigma / math.sqrt(K)
    one = check_gradient(loss, gradient, 1, 0.1)
    assert math.isnan(float(one.fd_se[0])) and math.isnan(float(one.analytic_se[0]))


def test_trapezoid_nodes_span_the_interval_with_weights_summing_to_one():
    ts, ws = trapezoid_nodes(0.02, 9)
    assert ts[0] == -0.02 and ts[-1] == pytest.approx(0.02) and len(ts) == 9
    assert sum(ws) == pytest.approx(1.0) and ws[0] == ws[-1] == pytest.approx(ws[1] / 2)
    assert trapezoid_nodes(0.5, 1) == ([0.0], [1.0])


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="grad_nodes"):
        trapezoid_nodes(0.1, 0)
    with pytest.raises(ValueError, match="names: expected 2"):
        check_gradient(lambda p, _: 0.0, lambda p, _: p, 2, 0.1, names=("a",))
