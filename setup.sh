#!/usr/bin/env bash
# Sets up everything on a fresh machine: the package with its test tools, the shipped judges, and (where the machine has
# Debian's apt and we may use it) Chromium + ChromeDriver for the leaderboard page's browser test.
set -euo pipefail
cd "$(dirname "$0")"
pip install -c constraints.txt -e '.[dev]'
# the shipped judges (myrmb_data.judges.frozen), which label the default build: a data package of their own
pip install --no-deps ./judges
# pyiqa for the tests of `--method pyiqa:NAME`, without its own requirements: they would put
# opencv-python's cv2 over opencv-python-headless's (the content digest depends on OpenCV's arithmetic)
# and pull transformers, bitsandbytes and tensorboard, none of which its weight-free metrics import.
# Users do the same: pip install 'myrmb[pyiqa]' && pip install --no-deps pyiqa (docs/install.md).
pip install -c constraints.txt --no-deps pyiqa
# lerobot 0.4.4, for the test that loads the LeRobot export with LeRobotDataset: into .lerobot/ (read
# with PYTHONPATH), apart from the pinned set, since it requires torch<2.11 and datasets<5, which the pins
# cannot hold; its dataset code runs on them with accelerate and av beside it.
pip install -c constraints.txt --no-deps --upgrade --target .lerobot lerobot accelerate av
if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
    exit 0
fi
if command -v apt-get >/dev/null; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo -n"
    if $SUDO true 2>/dev/null; then
        $SUDO apt-get install -y --no-install-recommends chromium chromium-driver \
            || { $SUDO apt-get update && $SUDO apt-get install -y --no-install-recommends chromium chromium-driver; } \
            || echo "setup.sh: could not install chromium; the browser test will be skipped" >&2
        exit 0
    fi
fi
echo "setup.sh: no apt-get (or no root): install Chromium and ChromeDriver yourself for the browser test" >&2
