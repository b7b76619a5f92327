"""Publish the share/ files of editable-installed ament_python packages into the venv prefix.

``pip install -e`` skips setup.py's data_files, so the ament index would not see the packages.
This copies what their setup.py declares: the resource marker, package.xml and the config/ and
worlds/ trees. Usage: ``python sync_share.py VENV PKG_DIR...``.
"""
import pathlib
import shutil
import sys


def sync(venv: pathlib.Path, pkg_dir: pathlib.Path) -> None:
    name = pkg_dir.name
    share = venv / "share" / name
    share.mkdir(parents=True, exist_ok=True)
    index = venv / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True, exist_ok=True)
    (index / name).write_text("")
    shutil.copy2(pkg_dir / "package.xml", share / "package.xml")
    for sub in ("config", "worlds", "profiles"):
        src = pkg_dir / sub
        if src.is_dir():
            dst = share / sub
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst)


def main(argv: list[str]) -> int:
    venv = pathlib.Path(argv[1])
    for pkg in argv[2:]:
        sync(venv, pathlib.Path(pkg))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
