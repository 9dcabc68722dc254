"""DVC stage `train_diffusion@<variant>` (see dvc.yaml): read params, call the library via `phygile train-diffusion`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["train-diffusion", *sys.argv[1:]]))
