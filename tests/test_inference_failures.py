"""Failed images: the failed result JSON, what resume makes of it, the non-finite-result check."""
import json
import math
from types import SimpleNamespace

import pytest
import torch

from ntdm.export.results import read_result, result_done, result_path, write_failure
from ntdm.inference.batch import NonFiniteResultError, check_finite
from ntdm.io import write_json


def test_a_failed_json_reads_back_and_does_not_mark_the_image_done(tmp_path):
    path = write_failure(tmp_path, "car/x", "L1", RuntimeError("Adam diverged"), "raster", 7)
    assert path == result_path(tmp_path, "L1", "car/x")
    rec = read_result(path)
    assert (rec["status"], rec["name"], rec["subset"], rec["error"], rec["error_type"], rec["backend"], rec["seed"]) == (
        "failed", "car/x", "L1", "Adam diverged", "RuntimeError", "raster", 7)
    assert not result_done(path)  # a resumed run tries it again
    # a result written before the status field existed reads as a successful one
    old = {"format_version": 1, "name": "car/y", "subset": "L1", "category": "car", "R": [[1, 0, 0]] * 3,
           "amodal_mask": "y_amodal.png"}
    write_json(tmp_path / "L1" / "car_y.json", old)
    assert read_result(tmp_path / "L1" / "car_y.json")["status"] == "ok" and result_done(tmp_path / "L1" / "car_y.json")


def test_a_failed_json_without_its_error_or_with_another_status_is_refused(tmp_path):
    p = tmp_path / "L0" / "a.json"
    write_json(p, {"format_version": 1, "status": "failed", "name": "a", "subset": "L0"})
    with pytest.raises(ValueError, match=r"a\.json: missing fields \['error'\]"):
        read_result(p)
    write_json(p, {"format_version": 1, "status": "maybe", "name": "a", "subset": "L0"})
    with pytest.raises(ValueError, match="field 'status': expected 'ok' or 'failed', got 'maybe'"):
        read_result(p)
    assert not result_done(p)


def _result(**changes):
    h = SimpleNamespace(azimuth=torch.tensor(0.1), elevation=torch.tensor(0.2), theta=torch.tensor(0.0),
                        distance=torch.tensor(5.0))
    fit = SimpleNamespace(result=h, loss=0.3, verts=torch.zeros(4, 3))
    res = SimpleNamespace(fit=fit, R=torch.eye(3), T=torch.zeros(3), category="car")
    for k, v in changes.items():
        obj, attr = (h, k) if hasattr(h, k) else (fit, k) if hasattr(fit, k) else (res, k)
        setattr(obj, attr, v)
    return res


def test_check_finite_names_every_non_finite_field():
    check_finite(_result())  # finite: nothing raised
    with pytest.raises(NonFiniteResultError, match=r"non-finite R, loss in the fit of category 'car'"):
        check_finite(_result(R=torch.full((3, 3), math.nan), loss=math.inf))
    verts = torch.zeros(4, 3)
    verts[2, 1] = math.nan
    with pytest.raises(NonFiniteResultError, match="non-finite distance, verts"):
        check_finite(_result(distance=torch.tensor(math.inf), verts=verts))
    assert issubclass(NonFiniteResultError, ValueError)


def test_an_error_without_a_message_is_named_by_its_type(tmp_path):
    """write_failure keeps a message-less error identifiable by its type."""
    rec = json.loads(write_failure(tmp_path, "a", "L0", ValueError(), "mitsuba", 0).read_text())
    assert rec["error"] == "ValueError" and rec["error_type"] == "ValueError"
