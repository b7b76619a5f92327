"""``python -m mobi_bag.record [-o DIR] [TOPIC ...]`` — same options as ``bag record``."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main(["record", *sys.argv[1:]]))
