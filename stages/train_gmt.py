"""DVC stage `train_gmt` (see dvc.yaml): read params, call the library via `phygile train-gmt`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["train-gmt", *sys.argv[1:]]))
