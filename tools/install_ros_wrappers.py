"""Make `ros2 run regrasp_cell <exe>` work in a pip-installed venv.

`ros2 run` looks only in `<prefix>/lib/<package>/`, while pip puts console scripts in
`<prefix>/bin/`. For every console script of the installed distribution this writes an
executable `<prefix>/lib/regrasp_cell/<name>` that runs `<prefix>/bin/<name>`, and removes
wrappers whose script is gone.
"""

import stat
import sys
from importlib.metadata import distribution
from pathlib import Path

PACKAGE = "regrasp_cell"
MARKER = "# regrasp_cell ros2-run wrapper"


def main() -> int:
    prefix = Path(sys.prefix)
    folder = prefix / "lib" / PACKAGE
    folder.mkdir(parents=True, exist_ok=True)
    names = {ep.name for ep in distribution(PACKAGE).entry_points if ep.group == "console_scripts"}
    for name in sorted(names):
        wrapper = folder / name
        wrapper.write_text(
            f'#!/bin/sh\n{MARKER}\nexec "$(dirname "$0")/../../bin/{name}" "$@"\n'
        )
        wrapper.chmod(wrapper.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    for stale in folder.iterdir():
        if stale.name not in names and MARKER in stale.read_text(errors="ignore"):
            stale.unlink()
    print(f"ros2 run wrappers: {', '.join(sorted(names))} in {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
