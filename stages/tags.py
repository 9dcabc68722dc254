"""DVC stage `tags` (see dvc.yaml): read params, call the library via `phygile tags`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["tags", *sys.argv[1:]]))
