"""DVC stage `features` (see dvc.yaml): read params, call the library via `phygile features`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["features", *sys.argv[1:]]))
