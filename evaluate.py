"""Evaluate a training run: plan train and test lane changes under every reward; Tables I-II,
figures and TensorBoard in the run folder.

    python evaluate.py run_dir=outputs/synthetic/default
    python evaluate.py run_dir=outputs/synthetic/known_answer_effectTrue evaluation=known_answer

The config's schema is :class:`unpred.schema.EvaluateConfig`.
"""

import sys

import hydra
from omegaconf import DictConfig

from unpred.jobs import evaluate_job
from unpred.schema import check
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.hydra_app import run_app


@hydra.main(config_path=CONF_DIR, config_name="evaluate", version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    check(cfg)
    evaluate_job(to_plain(cfg))


if __name__ == "__main__":
    sys.exit(run_app(main))
