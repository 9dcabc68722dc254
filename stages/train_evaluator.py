"""DVC stage `train_evaluator` (see dvc.yaml): read params, call the library via `phygile train-evaluator`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["train-evaluator", *sys.argv[1:]]))
