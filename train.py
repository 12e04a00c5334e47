"""Train: data -> predictor -> unpredictability -> IRL of both rewards -> training MEE.

    python train.py                                   # the embedded synthetic world
    python train.py data=ngsim_us101 data.root=/path/to/us101
    python train.py -m features.t_p=0.5,1,2 predictor.checkpoint=PATH/TO/best.ckpt

Returns the training MEE of the unpredictability-aware reward, so sweepers can minimise it.
"""

import hydra
from omegaconf import DictConfig

from unpred.jobs import train_job
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain


@hydra.main(config_path=CONF_DIR, config_name="train", version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> float:
    return train_job(to_plain(cfg))


if __name__ == "__main__":
    main()
