"""DVC stage `eval_generation` (see dvc.yaml): read params, call the library via `phygile eval-generation`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["eval-generation", *sys.argv[1:]]))
