"""DVC stage `ingest` (see dvc.yaml): read params, call the library via `phygile ingest`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["ingest", *sys.argv[1:]]))
