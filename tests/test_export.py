"""Exports: mask PNGs, overlay, the coloured .obj (loads in trimesh), result JSON round trip."""
import json

import numpy as np
import pytest

from ntdm.camera import Camera
from ntdm.export.mesh_obj import (
    INVISIBLE_RGB,
    OCCLUDED_RGB,
    VISIBLE_RGB,
    corner_uvs,
    surface_labels,
    write_textured_obj,
)
from ntdm.export.overlay import CONTOUR_RGB, overlay_image
from ntdm.export.results import JSON_FIELDS, read_result, result_path, safe_name
from ntdm.io import read_mask_png, write_png
from ntdm.template import icosphere


def test_mask_png_round_trip(tmp_path):
    m = np.zeros((7, 9), bool)
    m[2:5, 3:8] = True
    p = write_png(tmp_path / "m.png", m)
    assert np.array_equal(read_mask_png(p), m)
    assert not list(tmp_path.glob(".m.png*"))  # no temporary left behind
    with pytest.raises(ValueError, match="readable"):
        read_mask_png(tmp_path / "missing.png")


def test_overlay_colours_and_contour():
    img = np.zeros((20, 30, 3), np.uint8)
    amodal = np.zeros((20, 30), bool)
    amodal[5:15, 5:25] = True
    vis = amodal.copy()
    vis[:, 15:] = False
    occ = amodal & ~vis
    out = overlay_image(img, vis, occ, amodal)
    assert out[10, 10, 1] > out[10, 10, 0]  # visible: green
    assert out[10, 20, 0] > out[10, 20, 1]  # occluded: red
    assert tuple(out[5, 10]) == CONTOUR_RGB  # contour on the boundary
    assert tuple(out[0, 0]) == (0, 0, 0)  # untouched outside


def test_overlay_draws_axes_from_the_projected_origin():
    img = np.zeros((64, 64, 3), np.uint8)
    none = np.zeros((64, 64), bool)
    cam = Camera.from_pose(0.0, 0.0, 0.0, 5.0, 64, 64, focal=100.0)
    out = overlay_image(img, none, none, none, cam, axis_length=1.0)
    # x axis points right from the centre (32, 32) to col 52: red pixels there
    assert out[32, 40, 0] > 200 and out[32, 40, 2] < 50
    # z axis points up: blue pixels above the centre
    assert out[24, 32, 2] > 200


def test_corner_uvs_unwrap_the_seam():
    v, f = icosphere(2)
    uv = corner_uvs(v, f)
    assert uv.shape == (f.shape[0], 3, 2)
    away = ((uv[..., 1] > 0.15) & (uv[..., 1] < 0.85)).all(1)  # pole faces span many u legitimately
    span = uv[away, :, 0].max(1) - uv[away, :, 0].min(1)
    assert span.max() < 0.2
    assert (uv[away, :, 0] > 1.0).any()  # some faces were shifted across the seam


def test_surface_labels_and_obj_load(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    v, f = icosphere(2)
    # A fragment looking at the sphere: the left half of the image visible, the right occluded.
    H, W = 24, 24
    cam = Camera.from_pose(0.0, 0.0, 0.0, 5.0, H, W, focal=40.0)
    from ntdm.renderer import make_renderer

    gb = make_renderer("raster", H, W).gbuffer(v, f, v, cam)
    vis = gb.hit.clone()
    vis[:, W // 2:] = False
    occ = gb.hit & ~vis
    tex = surface_labels(gb.uv, gb.hit, vis, occ, size=32)
    colours = {tuple(c) for c in tex.reshape(-1, 3)}
    assert {VISIBLE_RGB, OCCLUDED_RGB, INVISIBLE_RGB} <= colours
    path = write_textured_obj(tmp_path / "m.obj", v * 0.5, f, v, tex)
    mesh = trimesh.load(path, force="mesh")
    assert len(mesh.faces) == f.shape[0]
    assert np.allclose(np.abs(mesh.vertices).max(), 0.5, atol=1e-4)
    assert (tmp_path / "m.mtl").exists() and (tmp_path / "m_texture.png").exists()


def test_result_path_is_safe(tmp_path):
    assert safe_name("car/n0001 x") == "car_n0001_x"
    assert result_path(tmp_path, "L1", "car/a").name == "car_a.json"


def test_read_result_rejects_other_versions(tmp_path):
    p = tmp_path / "r.json"
    p.write_text(json.dumps({"format_version": 99}))
    with pytest.raises(ValueError, match="format_version"):
        read_result(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match="readable"):
        read_result(p)


def test_json_fields_are_documented_in_the_inference_guide():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "docs" / "inference.md").read_text()
    for key in ("category", "azimuth", "elevation", "theta", "distance", "R", "loss", "time_s",
                "amodal_mask", "visible_mask", "occlusion_mask"):
        assert key in JSON_FIELDS
        assert f"`{key}`" in readme, key


def test_a_contact_sheet_tiles_the_images_in_rows_with_their_captions(tmp_path):
    from PIL import Image

    from ntdm.export.sheet import CAPTION_HEIGHT, contact_sheet

    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255)]
    tiles = []
    for i, rgb in enumerate(colours):
        write_png(tmp_path / f"{i}.png", np.full((10, 12, 3), rgb, np.uint8))
        tiles.append((tmp_path / f"{i}.png", f"tile {i}"))
    out = contact_sheet(tiles, tmp_path / "sheet.png", columns=2)
    sheet = np.asarray(Image.open(out).convert("RGB"))
    h = 10 + CAPTION_HEIGHT
    assert sheet.shape == (2 * h, 2 * 12, 3)  # 3 tiles in rows of 2
    for i, rgb in enumerate(colours):
        top, left = (i // 2) * h, (i % 2) * 12
        assert tuple(sheet[top + 5, left + 6]) == rgb  # each image in its cell, in order
    caption = sheet[10:h, :12]
    assert (caption < 128).any() and (caption == 255).mean() > 0.5  # dark text on white beneath the image
    assert tuple(sheet[h + 5, 12 + 6]) == (255, 255, 255)  # the empty last cell stays white
    with pytest.raises(ValueError, match="at least one tile"):
        contact_sheet([], tmp_path / "none.png")
