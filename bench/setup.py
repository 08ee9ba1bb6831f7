"""First setup of a fresh clone: how long from `git clone` to a ready venv (issue 17).

Full run: clones this checkout's HEAD into a temporary folder and runs the Makefile's setup
there step by step, timing each: the pinned wheels into a new venv (`.stamps/deps`, with the
system-package check before it), the interface package (`.stamps/interfaces`) and this package
(`setup`). Figures:
- setup_s: fresh clone to ready, against the wheels alone (a new venv and `pip install -r
  requirements.txt`, the floor of any setup from these pins);
- interface_build_s: our interface build (C and Python type supports only), against the full
  rosidl build a ROS install's `colcon build` makes of the same package (C++ type supports too),
  both into build folders of their own;
- rerun_s: `make setup` again with nothing changed (no anchor).
--quick times only the re-run, on this checkout (it must be set up already).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def timed(command: list[str], cwd: Path, env: dict[str, str] | None = None) -> float:
    """Wall seconds of one command (also printed on stderr); exits with its output tail if it
    fails."""
    started = time.monotonic()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"{' '.join(command)} failed:\n{(done.stdout + done.stderr)[-3000:]}")
    seconds = time.monotonic() - started
    print(f"{seconds:7.1f} s  {' '.join(command)[:120]}", file=sys.stderr)
    return seconds


def figure(name: str, ours: float, anchor: float | None, unit: str = "s") -> None:
    print(json.dumps({"figure": name, "ours": round(ours, 1),
                      "anchor": None if anchor is None else round(anchor, 1), "unit": unit,
                      "ratio": None if anchor is None else round(anchor / ours, 2)}))


def full_rosidl_build(clone: Path, scratch: Path) -> float:
    """The interface package built as a ROS install builds it, into a throw-away prefix."""
    venv = clone / ".venv"
    build = scratch / "full-build"
    build.mkdir()
    env = {**os.environ, "PATH": f"{venv / 'bin'}:{os.environ['PATH']}",
           "CMAKE_PREFIX_PATH": str(venv), "AMENT_PREFIX_PATH": str(venv)}
    source = clone / "interfaces" / "regrasp_cell_interfaces"
    return timed(["sh", "-c",
                  f"cmake {source} -DCMAKE_INSTALL_PREFIX={scratch / 'prefix'} "
                  f"-DPython3_EXECUTABLE={venv / 'bin' / 'python'} -DBUILD_TESTING=OFF "
                  "-DCMAKE_BUILD_TYPE=Release && cmake --build . -j 2"], build, env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    if args.quick:
        figure("rerun_s", timed(["make", "setup"], REPO), None)
        return
    with tempfile.TemporaryDirectory() as scratch_dir:
        scratch = Path(scratch_dir)
        clone = scratch / "clone"
        started = time.monotonic()
        timed(["git", "clone", "--quiet", str(REPO), str(clone)], scratch)
        deps_s = timed(["make", ".stamps/deps"], clone)
        interfaces_s = timed(["make", ".stamps/interfaces"], clone)
        timed(["make", "setup"], clone)
        setup_s = time.monotonic() - started
        rerun_s = timed(["make", "setup"], clone)
        wheels_venv = scratch / "wheels-only"
        wheels_s = timed([sys.executable, "-m", "venv", str(wheels_venv)], scratch) + timed(
            [str(wheels_venv / "bin" / "python"), "-m", "pip", "install", "--quiet",
             "-r", str(REPO / "requirements.txt")], scratch)
        full_build_s = full_rosidl_build(clone, scratch)
    print(f"clone to ready {setup_s:.0f} s: wheels {deps_s:.0f} s, interface build "
          f"{interfaces_s:.0f} s; wheels alone {wheels_s:.0f} s; full rosidl build "
          f"{full_build_s:.0f} s", file=sys.stderr)
    figure("setup_s", setup_s, wheels_s)
    figure("interface_build_s", interfaces_s, full_build_s)
    figure("rerun_s", rerun_s, None)


if __name__ == "__main__":
    main()
