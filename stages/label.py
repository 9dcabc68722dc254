"""DVC stage `label` (see dvc.yaml): read params, call the library via `phygile label`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["label", *sys.argv[1:]]))
