"""The artificial zig-zag experiment (paper Fig. 1): make one neighbour weave, then re-plan.

Take one lane-change scenario, make one of its neighbours weave sideways, recompute that
neighbour's unpredictability z with the predictor on the woven tracks, plan the lane change
under every reward on the original and on the woven scenario, and compare how close each
planned ego comes to the weaving car.

Notation: one scenario of K action steps, states x_0..x_K at frames f_0..f_0 + K
(f_0 = ``start_frame``); n = t_n / dt look-back steps of z (2), H = frames of the predictor's
history (30 for 3 s at 10 Hz); A = amplitude (m), T = period (s), dt = 0.1 s.

Modules, in the order the experiment runs:
- :mod:`.weave`: the weave itself, on the tracks table and on one scenario;
- :mod:`.choice`: which scenario to weave;
- :mod:`.measures`: the distances and mean z that are compared;
- :mod:`.experiment`: the options, :func:`run_zigzag` and its result;
- :mod:`.report`: the run folder's json, markdown and figure.
"""

from unpred.experiments.zigzag.choice import pick_scenario
from unpred.experiments.zigzag.experiment import ZigzagConfig, ZigzagResult, run_zigzag
from unpred.experiments.zigzag.measures import mean_z, min_distance
from unpred.experiments.zigzag.report import (
    FIGURE_NAME,
    JSON_NAME,
    MARKDOWN_NAME,
    format_zigzag_markdown,
    write_zigzag,
    zigzag_report,
    zigzag_title,
)
from unpred.experiments.zigzag.weave import (
    weave_offset,
    weave_scene,
    weave_start_frame,
    weave_tracks,
)

__all__ = [
    "FIGURE_NAME",
    "JSON_NAME",
    "MARKDOWN_NAME",
    "ZigzagConfig",
    "ZigzagResult",
    "format_zigzag_markdown",
    "mean_z",
    "min_distance",
    "pick_scenario",
    "run_zigzag",
    "weave_offset",
    "weave_scene",
    "weave_start_frame",
    "weave_tracks",
    "write_zigzag",
    "zigzag_report",
    "zigzag_title",
]
