"""``scripts/screenshots`` end to end: rerun's native viewer renders a recording, headless.

Needs Xvfb and Mesa's software Vulkan driver (``apt-get install -y xvfb mesa-vulkan-drivers``)
and takes one to three minutes (a 1-interval ``selfex demo``, a Type3 run, two viewer launches), so it runs only
when asked: ``SELFEX_VIEWER_TESTS=1 scripts/test tests/telemetry/test_screenshots.py``.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.skipif(os.environ.get("SELFEX_VIEWER_TESTS") != "1",
                       reason="renders in rerun's viewer for minutes: set SELFEX_VIEWER_TESTS=1 to run it"),
    pytest.mark.skipif(shutil.which("Xvfb") is None or not glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json"),
                       reason="needs Xvfb and Mesa's lavapipe (apt-get install -y xvfb mesa-vulkan-drivers)"),
]


def test_screenshots_of_a_selfex_and_a_pattern_run(tmp_path):
    env = {**os.environ, "SELFEX_CACHE_DIR": str(tmp_path / "cache")}
    result = subprocess.run([str(ROOT / "scripts" / "screenshots"), "1", str(tmp_path / "figures")],
                            capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr
    for name in ("telemetry-selfex.png", "telemetry-type3.png"):
        with Image.open(tmp_path / "figures" / name) as image:
            assert image.size == (1600, 1000)
            colours = image.convert("RGB").getcolors(maxcolors=1 << 20)
            assert colours is None or len(colours) > 1000  # a rendered viewer, not a blank window
