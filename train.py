"""Train: data -> predictor -> unpredictability -> IRL of both rewards -> training MEE.

    python train.py                                   # the embedded synthetic world
    python train.py data=ngsim_us101 data.root=/path/to/us101
    python train.py -m features.t_p=0.5,1,2 predictor.checkpoint=PATH/TO/best.ckpt
    python train.py hparams_search=optuna predictor.checkpoint=PATH/TO/best.ckpt
    python train.py --cfg job                         # every key with its value

Returns the training MEE of the unpredictability-aware reward, so sweepers can minimise it.
The config's schema is :class:`unpred.schema.TrainConfig`.
"""

import sys

import hydra
from omegaconf import DictConfig

from unpred.jobs import train_job
from unpred.schema import check
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.hydra_app import run_app


@hydra.main(config_path=CONF_DIR, config_name="train", version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> float:
    check(cfg)
    return train_job(to_plain(cfg))


if __name__ == "__main__":
    sys.exit(run_app(main))
