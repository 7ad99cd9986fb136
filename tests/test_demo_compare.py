"""``ntdm demo`` with every comparison row and an OOD nuisance subset, in one miniature run (its own
file so that the test workers of `make test` run it beside tests/test_demo.py): the Table-3 rows
(ablations, the other backend, the single-bin model, both feed-forward baselines) end up in
metrics.json and in the Table-3 Markdown, each paired with NTDM; the nuisance becomes a Table-2
column for every method."""
import json
from dataclasses import replace

import pytest
from _demo_settings import TINY

from ntdm.demo import COMPARE_ROWS, run_demo

# Many more rows than the plain demo: one category and one test image per subset keep it short.
# one process: the rows are the subject here (tests/test_demo.py runs the default two workers)
TINY1 = replace(TINY, categories=("car",), test_per_level=1, infer_workers=1)
NTDM = "NTDM (mitsuba)"  # the default backend
TABLE3 = {"NTDM (raster)", NTDM, "w/o BG", "fix shape", "random latent init", "average latent init",
          "single bin (b = 1)", "Res-Pose", "Res-Class"}


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo_compare")
    run_demo(out, seed=0, settings=replace(TINY1, compare=COMPARE_ROWS, nuisances=("pose",), val_per_nuisance=1),
             progress=False)
    return out


def test_compare_adds_every_table3_row_and_the_baselines(compared):
    metrics = json.loads((compared / "metrics.json").read_text())
    assert TABLE3 <= set(metrics), sorted(metrics)
    for name in TABLE3:
        assert metrics[name]["L0"]["n"] == 1, name
        if name != NTDM:
            assert metrics[name]["L0"]["paired"]["reference"] == NTDM, name
    assert "acc_pi6" not in metrics["Res-Class"]["L0"]["paired"]  # a classifier has no pose to pair
    tables = (compared / "tables.md").read_text()
    for name in ("w/o BG", "single bin (b = 1)", "Res-Pose"):
        assert name in tables


def test_nuisance_subsets_become_table2_columns(compared):
    metrics = json.loads((compared / "metrics.json").read_text())
    for name, per_split in metrics.items():  # NTDM, every comparison row and the baselines
        assert set(per_split) == {"L0", "pose"} and per_split["pose"]["n"] == 1, name
    assert "OOD nuisances (Table 2 layout)" in (compared / "tables.md").read_text()
