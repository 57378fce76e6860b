"""The API keeps the contract its OpenAPI document states, checked by Schemathesis in process.

Schemathesis's pytest integration drives the app through ASGI (no server, no network) on SQLite
with the embedded broker and on PostgreSQL with Redis, every phase (examples, coverage and
fuzzing per operation, then the stateful phase that follows the document's links from each
create to its reads, downloads and deletes), with every check it has, a fixed seed and a bounded
number of examples. Two exceptions, each stated in ``CONFIG``: strings carry no NUL (the service
refuses NUL in every string, which OpenAPI cannot say of all strings at once), and the creates
whose bodies mean more than their schema can say (an upload's file must be a mesh, a job's
categories must be in its scene, an experiment's runs and a study's comparisons name stored
scenes and settings) may answer a schema-valid body with a 422 naming why.

``test_a_removed_404_is_found`` shows the run can fail: the same document with one route's 404
taken out makes Schemathesis report the 404 it then meets as undocumented.
"""
from __future__ import annotations

import copy

import pytest
import schemathesis
from schemathesis.config import SchemathesisConfig

from lasst_server_testlib import flushed_redis, fresh_pg_schema, pg_url_for_schema

TOKEN = "contract-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
#: Creates whose body's meaning a schema cannot state: a schema-valid body may be refused (422).
SEMANTIC_CREATES = ("/scenes", "/jobs", "/experiments", "/studies", "/experiments/{experiment_id}/study")
CONFIG = f"""
seed = 20261224
headers = {{ Authorization = "Bearer {TOKEN}" }}

[generation]
allow-x00 = false
max-examples = 6

[phases.stateful]
max-steps = 8
""" + "".join(f"""
[[operations]]
include-path = "{path}"
include-method = "POST"
checks.positive_data_acceptance.expected-statuses = ["2xx", "3xx", "401", "403", "404", "409", "422", "429", "5xx"]
""" for path in SEMANTIC_CREATES)


def _app_on(monkeypatch, tmp_path, database_url: str, broker_url: str):
    from server.app import create_app
    from server.core.db import dispose_engines
    from server.core.migrate import upgrade_database
    from server.core.settings import reset_settings_cache

    for name, value in {"LASST_DATA_DIR": str(tmp_path), "LASST_DATABASE_URL": database_url,
                        "LASST_BROKER_URL": broker_url, "LASST_API_TOKEN": TOKEN,
                        "LASST_CLIP_MODEL": str(tmp_path / "no-model")}.items():
        monkeypatch.setenv(name, value)
    reset_settings_cache()
    dispose_engines()
    upgrade_database(database_url)
    return create_app()


@pytest.fixture(params=["sqlite", "postgresql"])
def contract_app(request, monkeypatch, tmp_path):
    from server.core.db import dispose_engines
    from server.core.settings import reset_settings_cache

    if request.param == "sqlite":
        app = _app_on(monkeypatch, tmp_path, f"sqlite:///{tmp_path / 'lasst.sqlite3'}",
                      f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}")
        yield app
    else:
        with fresh_pg_schema("lasst_contract") as schema, flushed_redis() as redis_url:
            yield _app_on(monkeypatch, tmp_path, pg_url_for_schema(schema), redis_url)
    dispose_engines()
    monkeypatch.undo()
    reset_settings_cache()


def run_schemathesis(schema) -> tuple[list[str], dict[str, int]]:
    """Every phase of a Schemathesis run of ``schema``: (the failures, each as one line, and the
    number of scenarios each phase finished)."""
    from schemathesis.engine import Status, events, from_schema

    failures: list[str] = []
    scenarios: dict[str, int] = {}
    for event in from_schema(schema).execute():
        if isinstance(event, (events.ScenarioFinished, events.FuzzScenarioFinished)):
            phase = str(getattr(event, "phase", "fuzzing"))
            scenarios[phase] = scenarios.get(phase, 0) + 1
            for case_id, nodes in event.recorder.checks.items():
                for node in nodes:
                    if node.status == Status.FAILURE and node.failure_info is not None:
                        failure = node.failure_info.failure
                        failures.append(f"{event.recorder.label}: {node.name}: "
                                        f"{getattr(failure, 'title', failure)}: "
                                        f"{str(getattr(failure, 'message', ''))[:300]} "
                                        f"{_answer(event.recorder, case_id)}")
        elif isinstance(event, (events.NonFatalError, events.FatalError)):
            failures.append(f"error: {getattr(event, 'label', '')}: {event.info.message}")
        elif isinstance(event, events.EngineFinished):
            failures += [f"after the run: {f.title}" for f in event.failures]
    return sorted(set(failures)), scenarios


def _answer(recorder, case_id: str) -> str:
    """The status and the start of the body the failing case was answered with."""
    interaction = getattr(recorder, "interactions", {}).get(case_id)
    response = getattr(interaction, "response", None)
    if response is None:
        return ""
    return f"[{response.status_code}] {response.content[:200]!r}"


def _config() -> SchemathesisConfig:
    return SchemathesisConfig.from_str(CONFIG)


def test_every_phase_keeps_the_contract(contract_app):
    schema = schemathesis.openapi.from_asgi("/openapi.json", contract_app, config=_config())
    failures, scenarios = run_schemathesis(schema)
    assert failures == [], "\n".join(failures)
    # Every phase ran, the stateful one (which follows the document's links) included.
    assert {"examples", "coverage", "fuzzing", "stateful"} <= {p.lower().split(".")[-1] for p in scenarios}, scenarios


@pytest.mark.parametrize("contract_app", ["sqlite"], indirect=True)
def test_a_removed_404_is_found(contract_app):
    from schemathesis.core.failures import FailureGroup

    doc = copy.deepcopy(contract_app.openapi())
    del doc["paths"]["/jobs/{job_id}"]["get"]["responses"]["404"]
    broken = schemathesis.openapi.from_dict(doc, config=_config())
    broken.app = contract_app
    case = broken["/jobs/{job_id}"]["GET"].Case(path_parameters={"job_id": "no-such-job"})
    with pytest.raises(FailureGroup) as failed:
        case.call_and_validate(headers=AUTH)
    assert "Undocumented status code" in str(failed.value) and "Received: 404" in str(failed.value)
    # The same run over the whole document finds it too.
    failures, _ = run_schemathesis(broken.include(path="/jobs/{job_id}", method="GET"))
    assert any("Undocumented status code" in f for f in failures), failures
