"""docs/foxglove-layout.json, built with foxglove-sdk's layout model (foxglove.layouts):
the 3D view of the plane seen from above (every run's robot, reference point, reference
path and trail), the error, gain, torque and V0 plots of the runs one above the other on
one time line, and the decoded frames.

    python -m hil.report.foxglove_layout > docs/foxglove-layout.json

A recording of one run fills the series of its own prefix (/fuzzy or /classical); a
comparison's fills all three (/fuzzy, /classical, /oracle). A test holds the file equal to
what this writes and every topic it names to one a recording has."""
from __future__ import annotations

import json
import sys

RUNS = {"fuzzy": "#1f77b4", "classical": "#d62728", "oracle": "#2ca02c"}


def _series(field_paths, runs=RUNS):
    import foxglove.layouts as fl
    out = []
    for run, color in runs.items():
        for i, (path, label) in enumerate(field_paths):
            out.append(fl.PlotSeries(value=f"/{run}/{path}", label=f"{run} {label}",
                                     color=color if i == 0 else None, enabled=True,
                                     timestamp_method="receiveTime"))
    return out


def _plot(title, field_paths, runs=RUNS):
    import foxglove.layouts as fl
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=_series(field_paths, runs), show_legend=True, legend_display="top",
        is_synced=True, x_axis_val="timestamp"))


def layout():
    import foxglove.layouts as fl
    topics = {}
    for run in RUNS:
        topics[f"/{run}/scene"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        topics[f"/{run}/trail"] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        topics[f"/{run}/reference_path"] = fl.BaseRendererPosesTopicSettings(
            visible=False, type="line", line_width=0.005)
    three_d = fl.ThreeDeePanel(title="the plane, from above", config=fl.ThreeDeeConfig(
        follow_tf="world", follow_mode="follow-none", topics=topics,
        camera_state=fl.ThreeDeeCameraState(distance=8.0, perspective=False, phi=0.0,
                                            theta_offset=0.0, target=(0.0, 0.0, 0.0)),
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(
            show_label=False, axis_size=0.1))))
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=_plot("errors e_x, e_y [m]", [("errors.e_x", "e_x"),
                                                           ("errors.e_y", "e_y")])),
        fl.SplitItem(content=_plot("heading error e_theta [rad]",
                                   [("errors.e_theta", "e_theta")])),
        fl.SplitItem(content=_plot("gains", [("gains.k_x", "k_x"), ("gains.k_y", "k_y"),
                                             ("gains.k_theta", "k_theta"),
                                             ("gains.k_d", "k_d")])),
        fl.SplitItem(content=_plot("torques [N m]", [("torques.tau_r", "tau_r"),
                                                     ("torques.tau_l", "tau_l")])),
        fl.SplitItem(content=_plot("V0 and the firmware state",
                                   [("supervision.V0", "V0"),
                                    ("supervision.state", "state")])),
    ])
    frames = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.RawMessagesPanel(title=title, config=fl.RawMessagesConfig(
            topic_path=f"/fuzzy/can/{name}", default_expanded=True)))
        for name, title in (("TORQUE_CMD", "TORQUE_CMD decoded"),
                            ("FW_TELEM_K", "FW_TELEM_K decoded"),
                            ("FW_STATUS", "FW_STATUS decoded"), ("raw", "every frame, raw"))])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=three_d),
        fl.SplitItem(proportion=2, content=plots),
        fl.SplitItem(proportion=1, content=frames),
    ]))


def layout_json() -> str:
    """Indented, keys in a fixed order: the file diffs well and is the same every time."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


def topics_named(doc) -> set[str]:
    """Every topic (the part before the first '.') a layout's panels refer to."""
    out = set()

    def walk(x):
        if isinstance(x, dict):
            for k, v in x.items():
                if k in ("value", "topicPath") and isinstance(v, str) and v.startswith("/"):
                    out.add(v.split(".", 1)[0])
                elif k == "topics" and isinstance(v, dict):
                    out.update(t for t in v if t.startswith("/"))
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
    walk(doc)
    return out


if __name__ == "__main__":
    sys.stdout.write(layout_json())
