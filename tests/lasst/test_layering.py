"""`lasst` is a library first: its modules import without any web or queue package."""

import subprocess
import sys

WEB_OR_QUEUE = ("fastapi", "starlette", "sqlalchemy", "celery", "kombu", "alembic", "uvicorn",
                "jinja2", "server", "worker", "study_app")


def test_library_imports_no_service_package():
    code = (
        "import sys\n"
        "import lasst, lasst.scene, lasst.categories, lasst.settings, lasst.render, lasst.views,"
        " lasst.vcdn, lasst.losses, lasst.clip, lasst.pipeline, lasst.synthetic, lasst.testing,"
        " lasst.cli, lasst.bench, lasst.prompts, lasst.report, lasst.gravity,"
        " lasst.synthetic_scans, lasst.synthetic_layouts, lasst.scene.textured, lasst.scene.export,"
        " lasst.labeling, lasst.labeling.command, lasst.labeling.objects,"
        " lasst.labeling.segmenter, lasst.labeling.structure,"
        " lasst.experiments, lasst.experiments.cli, lasst.experiments.local,"
        " lasst.experiments.client, lasst.experiments.plots\n"
        f"bad = [m for m in sys.modules if m.split('.')[0] in {WEB_OR_QUEUE!r}]\n"
        "print(','.join(sorted(bad)))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "", f"lasst imported service packages: {proc.stdout}"
