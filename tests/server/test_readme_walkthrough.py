"""The README's curl walkthrough runs as written: its bash block (marked ``readme-walkthrough``)
is pasted into bash, in a directory holding a ScanNet pair named as the README names it, against
`lasst serve` (embedded worker, tiny CLIP) whose data directory is ``.lasst-data`` there; only the
port differs. The scene is stored, the job runs to the end, and ``result.obj`` is the job's mesh."""
from __future__ import annotations

import re
import subprocess

from lasst_server_testlib import REPO, cli_env
from test_serve import Serve

MARK = "<!-- readme-walkthrough:"


def walkthrough_block() -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    after = text[text.index(MARK):]
    m = re.search(r"```bash\n(.*?)```", after, re.S)
    if m is None:
        raise ValueError("the README's walkthrough block is missing")
    return m.group(1)


def test_the_readme_curl_lines_run_as_written(tiny_clip, service_metadata, tmp_path, room):
    from lasst.testing.synthetic import write_scannet_pair

    write_scannet_pair(room, tmp_path, "scene0000_00")
    serve = Serve(tmp_path / ".lasst-data", cli_env(tiny_clip, service_metadata))
    try:
        block = walkthrough_block()
        assert "127.0.0.1:8000" in block
        script = "set -euo pipefail\n" + block.replace("127.0.0.1:8000", serve.url.split("//")[1])
        proc = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, (proc.stdout, proc.stderr, "".join(serve.output[-30:]))
        jobs = serve.client.get("/jobs").json()["items"]
        assert [(j["status"], j["phase"]) for j in jobs] == [("succeeded", "done")], jobs
        served = serve.client.get(f"/jobs/{jobs[0]['id']}/result.obj").content
        assert (tmp_path / "result.obj").read_bytes() == served
        assert served.count(b"\nv ") > 100
    finally:
        serve.stop()
