"""Command line: ``python -m unpred.data.synthetic --out DIR [--seed S] [--duration-s T]
[--no-planted-effect] [--periods t0 t1 t2]``."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time

from unpred.data.synthetic.parameters import SyntheticConfig
from unpred.data.synthetic.world import generate_world
from unpred.utils.errors import UnpredError

log = logging.getLogger("unpred.data.synthetic")


def main(argv: list[str] | None = None) -> int:
    defaults = SyntheticConfig()
    parser = argparse.ArgumentParser(
        prog="python -m unpred.data.synthetic",
        description="Write the synthetic NGSIM-format world.",
    )
    parser.add_argument("--out", required=True, help="folder to write the files into")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument(
        "--duration-s", type=float, default=defaults.duration_s, help="recorded seconds per period"
    )
    parser.add_argument(
        "--no-planted-effect", action="store_true", help="treat erratic drivers like any other"
    )
    parser.add_argument(
        "--periods", nargs="+", default=list(defaults.periods), help="periods to write"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = dataclasses.replace(
            defaults,
            seed=args.seed,
            duration_s=args.duration_s,
            planted_effect=not args.no_planted_effect,
        )
        config.validate()
        started = time.perf_counter()
        paths = generate_world(args.out, config, periods=args.periods)
    except UnpredError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    log.info("wrote %d files in %.1f s", len(paths), time.perf_counter() - started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
