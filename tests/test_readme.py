"""The README's Python example runs, and its numbers are the sphere's closed form: the mask area
pi rho^2 (rho = f / sqrt(d^2 - 1), the outline radius) and the area's derivative with respect to
the scale, 2 pi rho f d^2 / (d^2 - 1)^(3/2), which only the silhouette term of the gradient carries."""
import math
import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) == 1, "the README has one Python example"
    return blocks[0]


def test_readme_example_matches_the_closed_form(capsys):
    scope: dict = {}
    exec(compile(readme_example(), str(README), "exec"), scope)
    f, d = scope["camera"].focal, 5.0
    rho = f / math.sqrt(d * d - 1)
    # The icosphere is inscribed in the unit sphere: its outline is ~0.3 % smaller in area.
    assert scope["area"].item() == pytest_approx(math.pi * rho**2, 0.02)
    # One spp-4 estimate of the silhouette term: a few percent of noise at most.
    closed = 2 * math.pi * rho * f * d * d / (d * d - 1) ** 1.5
    assert scope["scale"].grad.item() == pytest_approx(closed, 0.05)
    assert "d area/d scale" in capsys.readouterr().out
    assert scope["out"].mask.device == torch.device(scope["device"]) == scope["scale"].grad.device


def pytest_approx(value: float, rel: float):
    import pytest

    return pytest.approx(value, rel=rel)
