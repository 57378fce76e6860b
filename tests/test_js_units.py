"""The front end's unit tests (``static/**/*.test.js``, beside the modules they test), run by
Node's built-in test runner."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FRONT_END = REPO / "static"


def test_the_front_end_unit_tests_pass():
    node = shutil.which("node")
    if node is None:
        raise AssertionError("node is not installed (the front end's unit tests need Node 20 or newer)")
    files = sorted(FRONT_END.rglob("*.test.js"))
    assert {"camera_pose.test.js", "loss_chart.test.js"} <= {f.name for f in files}, files
    run = subprocess.run([node, "--test", *map(str, files)], cwd=FRONT_END,
                         capture_output=True, text=True, timeout=120)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out
    passed = re.search(r"^# pass (\d+)$", out, re.M)
    failed = re.search(r"^# fail (\d+)$", out, re.M)
    assert passed and failed and int(failed.group(1)) == 0, out
    assert int(passed.group(1)) >= len(files), out
