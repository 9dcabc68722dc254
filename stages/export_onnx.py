"""DVC stage `export_onnx` (see dvc.yaml): read params, call the library via `phygile export-onnx`."""

import sys

from phygile.cli import main

if __name__ == "__main__":
    sys.exit(main(["export-onnx", *sys.argv[1:]]))
