"""Evaluate a training run: plan train and test lane changes under both rewards; Tables I-II,
figures and TensorBoard in the run folder.

    python evaluate.py run_dir=outputs/synthetic/default
"""

import hydra
from omegaconf import DictConfig

from unpred.jobs import evaluate_job
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain


@hydra.main(config_path=CONF_DIR, config_name="evaluate", version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    evaluate_job(to_plain(cfg))


if __name__ == "__main__":
    main()
