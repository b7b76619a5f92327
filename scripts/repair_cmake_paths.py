"""Rewrite the build machine's Python and numpy include paths in the ROS wheels' CMake exports.

The ``ros-jazzy-*`` wheels were built under ``/opt/python/cp311-cp311``; their exported CMake
files under ``<venv>/share/*/cmake`` name that interpreter's include directory and its numpy
include directory, which do not exist here. Usage: ``python repair_cmake_paths.py VENV``.
"""
import pathlib
import sys
import sysconfig

import numpy


def main(venv: str) -> int:
    build_root = "/opt/python/cp311-cp311"
    replacements = [
        (f"{build_root}/lib/python3.11/site-packages/numpy/_core/include", numpy.get_include()),
        (f"{build_root}/include/python3.11", sysconfig.get_paths()["include"]),
    ]
    changed = 0
    for path in pathlib.Path(venv, "share").glob("*/cmake/*.cmake"):
        text = path.read_text()
        new = text
        for old, repl in replacements:
            new = new.replace(old, repl)
        if new != text:
            path.write_text(new)
            changed += 1
    print(f"[setup] repaired {changed} CMake files", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
