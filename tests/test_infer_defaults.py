"""One fast default: ``ntdm infer`` with no flags infers as the demo does (the settings of
``cpu_config``), ``--paper`` as the paper, and its worker processes follow the cores."""
import pytest
import torch

from ntdm.cli import build_parser
from ntdm.commands.infer import config_from_args
from ntdm.demo import DemoSettings
from ntdm.inference import workers
from ntdm.inference.config import InferenceConfig, cpu_config

BASE = ["infer", "--data", "D", "--model", "M", "--shapes", "S", "--out", "O"]


def config(*flags: str) -> InferenceConfig:
    return config_from_args(build_parser().parse_args(BASE + list(flags)))


def test_infer_without_flags_is_the_demos_inference():
    cfg = config()
    assert cfg == cpu_config() == DemoSettings().inference_config()
    # what makes it the fast path: the finer grid read from maps, one category fitted, 30 steps
    assert (cfg.n_azimuth, cfg.prune_top, cfg.steps, cfg.search) == (24, 1, 30, "cached")


def test_the_paper_and_every_category_stay_one_flag_away():
    assert config("--paper") == InferenceConfig()
    assert (config("--paper").n_azimuth, config("--paper").prune_top) == (12, None)
    assert config("--prune-top", "0").prune_top is None  # 0: every category, as the demo's flag
    assert config("--prune-top", "2").prune_top == 2
    assert config("--grid", "12x4x3").n_azimuth == 12


@pytest.mark.parametrize("cores,expected", [(1, 1), (2, 2), (3, 3), (16, workers.MAX_DEFAULT_WORKERS)])
def test_default_workers_follow_the_cores_up_to_the_cap_on_the_cpu(monkeypatch, cores, expected):
    monkeypatch.setattr(workers, "usable_cores", lambda: cores)
    assert workers.default_workers("cpu") == expected
    assert workers.default_workers(torch.device("cpu")) == expected


def test_default_workers_are_one_on_a_gpu(monkeypatch):
    monkeypatch.setattr(workers, "usable_cores", lambda: 16)
    assert workers.default_workers("cuda") == 1  # torch.device names it without a GPU present


def test_infer_without_workers_asks_for_the_default():
    assert build_parser().parse_args(BASE).workers is None
    assert build_parser().parse_args(BASE + ["--workers", "1"]).workers == 1
