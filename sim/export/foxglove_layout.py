"""The Foxglove layout that opens a recorded or live run ready to watch (docs/foxglove-layout.json).

Built with the SDK's own layout types rather than written by hand, so the file stays valid for the Foxglove version
the SDK targets; tests/sim/test_run_outputs.py checks that the shipped file is this function's output and names only
topics a run records.
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

# one colour per robot, as on map.png (sim.report.ROBOT_COLOURS, here as RGB hex)
ROBOT_HEX = ["#ffdc00", "#c83cdc", "#50dc50", "#28a0ff", "#ff3c3c", "#c8c8c8"]


def layout(robot_names: list[str]) -> fl.Layout:
    """A 3D view of the arena, the maps, the poses, particles and detections; the robots' cameras; a plot of the
    pose error's ingredients and team traffic; the controller events and team messages as logs."""
    topics: dict[str, object] = {
        "/arena": fl.BaseRendererGridTopicSettings(visible=True),
        "/team/map": fl.BaseRendererGridTopicSettings(visible=False),
    }
    for i, name in enumerate(robot_names):
        colour = ROBOT_HEX[i % len(ROBOT_HEX)]
        topics[f"/{name}/map"] = fl.BaseRendererGridTopicSettings(visible=i == 0)
        topics[f"/{name}/pose/true"] = fl.BaseRendererPoseTopicSettings(visible=True, type="arrow", color="#a0a0a0")
        topics[f"/{name}/pose/estimate"] = fl.BaseRendererPoseTopicSettings(visible=True, type="arrow", color=colour)
        topics[f"/{name}/particles"] = fl.BaseRendererPointCloudTopicSettings(visible=True, point_size=3.0)
        topics[f"/{name}/detections"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    scene = fl.ThreeDeePanel(title="arena", config=fl.ThreeDeeConfig(topics=topics, follow_tf="world"))
    cameras = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.ImagePanel(title=f"{name} camera", config=fl.ImageConfig(
            image_mode=fl.ImageModeConfig(image_topic=f"/{name}/camera")))) for name in robot_names])
    series = []
    for name in robot_names:
        series += [fl.PlotSeries(value=f"/{name}/pose/true.pose.position.x", label=f"{name} true x"),
                   fl.PlotSeries(value=f"/{name}/pose/estimate.pose.position.x", label=f"{name} estimated x"),
                   fl.PlotSeries(value=f"/{name}/team.bytes", label=f"{name} team message bytes")]
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.PlotPanel(title="poses and team traffic", config=fl.PlotConfig(paths=series))),
        fl.SplitItem(content=fl.LogPanel(title="controller events", config=fl.LogConfig(topic_to_render="/events"))),
        fl.SplitItem(content=fl.LogPanel(title="team messages", config=fl.LogConfig(topic_to_render="/team/log"))),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=scene), fl.SplitItem(proportion=1, content=cameras),
        fl.SplitItem(proportion=1, content=side)]))


def layout_json(robot_names: list[str]) -> str:
    """The layout as the indented JSON file Foxglove imports (Layouts -> Import from file)."""
    return json.dumps(json.loads(layout(robot_names).to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(["Rogue", "Storm"]), end="")
