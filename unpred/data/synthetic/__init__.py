"""The embedded synthetic world (docs/method/synthetic_world.md): seeded traffic written as NGSIM
files.

``generate_world(out_dir, build(SyntheticConfig, cfg.data.generator, "data.generator"))`` writes,
per period, ``trajectories-{p}.txt`` (original NGSIM 18-column layout), ``erratic-{p}.csv`` (which
drivers are erratic and how) and ``lane_changes-{p}.csv`` (ground-truth lane changes), then
``manifest.json``. The traffic model is described in :mod:`unpred.data.synthetic.traffic`, the file
layout in :mod:`unpred.data.synthetic.ngsim_writer`.
"""

from unpred.data.synthetic.parameters import PeriodConfig, SyntheticConfig
from unpred.data.synthetic.world import MANIFEST, generate_world, read_manifest, world_is_current

__all__ = [
    "MANIFEST",
    "PeriodConfig",
    "SyntheticConfig",
    "generate_world",
    "read_manifest",
    "world_is_current",
]
