"""DVC stage `synthesize` (see dvc.yaml): read params, call the library via `phygile synthesize`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["synthesize", *sys.argv[1:]]))
