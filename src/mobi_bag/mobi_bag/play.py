"""``python -m mobi_bag.play DIR [options]`` — same options as ``bag play``."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main(["play", *sys.argv[1:]]))
