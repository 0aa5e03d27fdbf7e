"""A demonstration captured from a real camera (pipeline/io/capture.py) is a recording replay can read: against a
scripted camera, and the RealSense wrapper against a recording fake of pyrealsense2's calls."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from pipeline.errors import UserError
from pipeline.io.capture import capture
from pipeline.io.recording import Recording
from pipeline.reproduction.ur import Frame, RealSenseCamera

CAM = {"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0, "width": 64, "height": 48, "fps": 30.0,
       "T_base_cam": np.eye(4).tolist()}


class ScriptedCamera:
    """Frames whose colour encodes their index; the 4th frame comes late (a dropped frame)."""

    def __init__(self, interrupt_after: int | None = None):
        self.k, self.t, self.interrupt_after = 0, 0.0, interrupt_after

    def render(self):
        if self.interrupt_after is not None and self.k == self.interrupt_after:
            raise KeyboardInterrupt
        rgb = np.full((48, 64, 3), 10 * self.k, np.uint8)
        depth = np.full((48, 64), 0.8 + 0.01 * self.k, np.float32)
        depth[0] = 0.0  # no return
        self.k += 1
        self.t += 1 / 30 if self.k != 4 else 2 / 30
        return Frame(rgb, depth)

    def clock(self):
        return self.t

    def camera_json(self):
        return dict(CAM)


def test_a_capture_is_a_recording_with_the_frames_own_times(tmp_path):
    cam = ScriptedCamera()
    r = capture(cam, tmp_path / "demo", seconds=0.3, progress=False, clock=cam.clock)
    assert r["frames"] == 9 and r["dropped"] == 1
    rec = Recording(tmp_path / "demo")
    assert len(rec) == 9 and not (tmp_path / "demo" / "gt").exists()
    np.testing.assert_allclose(np.diff(rec.t)[2], 2 / 30, atol=1e-6)  # the late frame keeps its gap
    rgb, depth = rec.frame(5)
    assert abs(int(rgb[10, 10, 0]) - 50) <= 2  # JPEG
    np.testing.assert_allclose(depth[10, 10], 0.85, atol=1e-4)
    assert np.all(depth[0] == 0)
    js = json.loads((tmp_path / "demo" / "camera.json").read_text())
    assert js["frames"] == 9 and js["depth_scale"] == 1e-4


def test_ctrl_c_keeps_what_was_captured_and_nothing_is_half_written(tmp_path):
    cam = ScriptedCamera(interrupt_after=5)
    assert capture(cam, tmp_path / "demo", seconds=10, progress=False, clock=cam.clock)["frames"] == 5
    assert len(Recording(tmp_path / "demo")) == 5

    class Wrong(ScriptedCamera):
        def camera_json(self):
            return {**CAM, "width": 640}

    with pytest.raises(UserError, match="64x48 frames"):
        capture(Wrong(), tmp_path / "bad", seconds=1, progress=False)
    assert not (tmp_path / "bad").exists()


class FakeRS:
    """The parts of pyrealsense2 RealSenseCamera uses, recording the calls."""

    def __init__(self):
        self.calls = []
        self.stream = SimpleNamespace(depth="depth", color="color")
        self.format = SimpleNamespace(z16="z16", rgb8="rgb8")
        rs = self

        class Config:
            def enable_stream(self, *a):
                rs.calls.append(("enable_stream", *a))

            def enable_device(self, serial):
                rs.calls.append(("enable_device", serial))

        class Pipeline:
            def start(self, config):
                rs.calls.append(("start",))
                intr = SimpleNamespace(fx=61.0, fy=62.0, ppx=31.5, ppy=23.5, width=64, height=48)
                stream = SimpleNamespace(as_video_stream_profile=lambda: SimpleNamespace(get_intrinsics=lambda: intr))
                sensor = SimpleNamespace(get_depth_scale=lambda: 0.001)
                return SimpleNamespace(get_device=lambda: SimpleNamespace(first_depth_sensor=lambda: sensor),
                                       get_stream=lambda s: stream)

            def wait_for_frames(self):
                return "frames"

            def stop(self):
                rs.calls.append(("stop",))

        self.config, self.pipeline = Config, Pipeline

    def align(self, to):
        self.calls.append(("align", to))
        colour = SimpleNamespace(get_data=lambda: np.zeros((48, 64, 3), np.uint8))
        depth = SimpleNamespace(get_data=lambda: np.full((48, 64), 750, np.uint16))
        frames = SimpleNamespace(get_color_frame=lambda: colour, get_depth_frame=lambda: depth)
        return SimpleNamespace(process=lambda f: frames)


def test_the_realsense_camera_aligns_depth_to_colour_in_metres_with_the_devices_intrinsics():
    rs = FakeRS()
    cam = RealSenseCamera(CAM, rs=rs, serial="123")
    assert ("enable_stream", "depth", 64, 48, "z16", 30) in rs.calls
    assert ("enable_stream", "color", 64, 48, "rgb8", 30) in rs.calls
    assert ("enable_device", "123") in rs.calls and ("align", "color") in rs.calls
    frame = cam.render()
    np.testing.assert_allclose(frame.depth_m, 0.75)
    js = cam.camera_json()
    assert (js["fx"], js["cy"]) == (61.0, 23.5) and js["T_base_cam"] == CAM["T_base_cam"]
    cam.close()
    assert rs.calls[-1] == ("stop",)
