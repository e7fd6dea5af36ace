"""The Foxglove app layout of the derived channels (``deploy/foxglove/palanquin-layout.json``).

Built with ``foxglove.layouts`` (the SDK's layout types), so topic names come from
:mod:`.derive`: a 3D panel looking down on the floor (robots, plans, COM reference, path, map,
plate), the camera image, plots of the formation scale and the step latency, and the log of
deadline misses and fallbacks. ``python -m palanquin.recording.layout PATH`` writes it;
tests/recording checks that the file in the repository is what this module builds.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from palanquin.recording.derive import FRAME, PREFIX

SCENE_TOPICS = ("robots", "plans", "reference", "path", "map", "plate")
LAYOUT_FILE = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "palanquin-layout.json"


def layout() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="formation", config=fl.ThreeDeeConfig(
        follow_tf=FRAME, fixed_frame=FRAME, follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=12.0, phi=0.0,
                                            target=(2.0, 0.0, 0.0)),
        topics={f"{PREFIX}/{t}": fl.BaseRendererSceneUpdateTopicSettings(visible=True)
                for t in SCENE_TOPICS},
    ))
    image = fl.ImagePanel(title="camera", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=f"{PREFIX}/camera/cam0")))
    scale = fl.PlotPanel(title="formation scale s(k)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{PREFIX}/formation.scale"),
               fl.PlotSeries(value=f"{PREFIX}/formation.scale_min_horizon")]))
    latency = fl.PlotPanel(title="step latency [ms]", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{PREFIX}/telemetry.step_latency_ms"),
               fl.PlotSeries(value=f"{PREFIX}/telemetry.solve_time_ms")]))
    logs = fl.LogPanel(title="deadline misses and fallbacks",
                       config=fl.LogConfig(topic_to_render=f"{PREFIX}/log"))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=image), fl.SplitItem(content=scale),
        fl.SplitItem(content=latency), fl.SplitItem(proportion=2, content=logs)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(content=right)]))


def layout_json() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else LAYOUT_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(layout_json())
    print(target)
