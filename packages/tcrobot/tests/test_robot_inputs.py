"""Raw inputs as a robot has them: files round-trip to the same plan, bad ones say what is wrong."""

from __future__ import annotations

import json
from dataclasses import asdict

import cv2
import numpy as np
import pytest
from tcrobot import (
    InputError,
    PerceptionError,
    Prediction,
    load_camera,
    load_depth,
    make_plan,
    oracle,
)


def _export(sample, folder):
    """The sample as raw files: 16-bit PNG (mm) for the tool, .npy (m) for the parts."""
    tool, parts, camera = folder / "tool.png", folder / "parts.npy", folder / "camera.json"
    cv2.imwrite(str(tool), sample.tool_depth)
    np.save(parts, sample.parts_depth.astype(np.float32) / 1000.0)
    camera.write_text(json.dumps(asdict(sample.camera)))
    return tool, parts, camera


def test_raw_files_give_the_same_plan_as_the_sample(scenes, tmp_path):
    for k, scene in enumerate(scenes[:3]):
        s = scene.sample
        folder = tmp_path / str(k)
        folder.mkdir()
        tool, parts, camera_file = _export(s, folder)
        camera = load_camera(camera_file)
        assert camera == s.camera
        tool_depth, parts_depth = load_depth(tool, camera), load_depth(parts, camera)
        np.testing.assert_array_equal(tool_depth, s.tool_depth_m)
        np.testing.assert_array_equal(parts_depth, s.parts_depth_m)
        from_files = make_plan(oracle(s), parts_depth, camera, tool_depth).to_dict()
        from_sample = make_plan(oracle(s), s.parts_depth, s.camera, s.tool_depth).to_dict()
        assert json.dumps(from_files) == json.dumps(from_sample)


def test_depth_of_the_wrong_size(scenes, tmp_path):
    s = scenes[0].sample
    path = tmp_path / "small.png"
    cv2.imwrite(str(path), s.parts_depth[:100, :120])
    with pytest.raises(InputError, match=r"depth is 120x100 but the camera is 320x240"):
        load_depth(path, s.camera)


def test_all_zero_depth(scenes, tmp_path):
    s = scenes[0].sample
    path = tmp_path / "zero.npy"
    np.save(path, np.zeros((240, 320), np.float32))
    with pytest.raises(InputError, match="all zero"):
        load_depth(path, s.camera)


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("eight_bit.png", np.full((240, 320), 9, np.uint8), "16-bit"),
        ("millimetres.npy", np.full((240, 320), 900.0, np.float32), "in metres"),
        ("depth.jpg", None, r"\.png \(mm\) or a \.npy"),
        ("missing.png", "absent", "no such depth file"),
    ],
)
def test_depth_files_that_are_not_depth(scenes, tmp_path, name, content, message):
    path = tmp_path / name
    if isinstance(content, np.ndarray):
        if name.endswith(".npy"):
            np.save(path, content)
        else:
            cv2.imwrite(str(path), content)
    elif content is None:
        path.write_bytes(b"not an image")
    with pytest.raises(InputError, match=message):
        load_depth(path, scenes[0].sample.camera)


@pytest.mark.parametrize(
    "missing", ["width", "height", "K", "pose_world", "position", "orientation"]
)
def test_camera_file_missing_a_field(scenes, tmp_path, missing):
    camera = asdict(scenes[0].sample.camera)
    if missing in camera:
        del camera[missing]
    else:
        del camera["pose_world"][missing]
    path = tmp_path / "camera.json"
    path.write_text(json.dumps(camera))
    with pytest.raises(InputError, match=f"missing the field '{missing}'"):
        load_camera(path)


def test_camera_file_that_is_not_json(tmp_path):
    path = tmp_path / "camera.json"
    path.write_text("{width: 3")
    with pytest.raises(InputError, match="not JSON"):
        load_camera(path)


def test_no_part_where_the_box_is(scenes):
    """A box over bare table (the model saw a part that is not there) says so."""
    s = scenes[0].sample
    boxes = np.array([p.box for p in s.parts], dtype=np.float64)
    free = next(
        (x, y)
        for y in range(10, 200, 10)
        for x in range(10, 280, 10)
        if not s.parts_mask[y : y + 30, x : x + 30].any()
        and (s.parts_depth[y : y + 30, x : x + 30] > 0).all()
    )
    boxes[0] = [free[0], free[1], free[0] + 30, free[1] + 30]
    prediction = Prediction(boxes, (0, 1), 0.9, [[0, 0], [0, 0]], [[0, 0, 0, 1]] * 2)
    with pytest.raises(PerceptionError, match="no part above the table in box"):
        make_plan(prediction, s.parts_depth, s.camera)
