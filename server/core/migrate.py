"""Alembic: the one way tables are created and changed (``migrations/``)."""
from __future__ import annotations

import logging

from server.core.assets import REPO_ROOT, alembic_ini, locate


def alembic_config(database_url: str | None = None):
    from alembic.config import Config

    ini = alembic_ini()
    script_location = locate("migrations")
    if not script_location.is_dir():
        raise SystemExit(f"lasst: the migrations directory is missing ({script_location})")
    cfg = Config(str(ini)) if ini.is_file() else Config()
    cfg.set_main_option("script_location", str(script_location))
    cfg.attributes["configure_logger"] = False
    if database_url:
        cfg.set_main_option("sqlalchemy.url", database_url.replace("%", "%%"))
    return cfg


def upgrade_database(database_url: str | None = None) -> None:
    alembic_logger = logging.getLogger("alembic")
    level = alembic_logger.level
    alembic_logger.setLevel(logging.WARNING)
    try:
        from alembic import command

        from server.core.settings import get_settings

        command.upgrade(alembic_config(database_url or get_settings().resolved_database_url), "head")
    finally:
        alembic_logger.setLevel(level)
