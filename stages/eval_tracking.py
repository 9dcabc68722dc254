"""DVC stage `eval_tracking` (see dvc.yaml): read params, call the library via `phygile eval-tracking`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["eval-tracking", *sys.argv[1:]]))
