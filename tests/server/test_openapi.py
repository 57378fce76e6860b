"""The service's OpenAPI document keeps every path, parameter, schema and description it had
(``openapi_before.json``, generated from the app once its error contract was declared: every
route's statuses with the one error body, the ids' pattern, the links); it may only grow."""
from __future__ import annotations

import json
from pathlib import Path

BEFORE = Path(__file__).with_name("openapi_before.json")


def removals(before, after, where: str = "$") -> list[str]:
    """What ``before`` has that ``after`` lacks or changed; new keys in ``after`` are allowed."""
    if isinstance(before, dict) and isinstance(after, dict):
        out = []
        for key, value in before.items():
            if key not in after:
                out.append(f"{where}.{key}: removed")
            else:
                out.extend(removals(value, after[key], f"{where}.{key}"))
        return out
    if before != after:
        return [f"{where}: {json.dumps(before)[:120]} -> {json.dumps(after)[:120]}"]
    return []


def test_removals_sees_a_change_and_allows_an_addition():
    before = {"paths": {"/a": {"get": {"summary": "x", "parameters": [1, 2]}}}}
    grown = {"paths": {"/a": {"get": {"summary": "x", "parameters": [1, 2], "new": 1}}, "/b": {}}}
    assert removals(before, grown) == []
    changed = {"paths": {"/a": {"get": {"summary": "y", "parameters": [1]}}}}
    assert len(removals(before, changed)) == 2
    assert removals(before, {"paths": {}}) == ["$.paths./a: removed"]


def test_openapi_document_only_grows(tmp_path, monkeypatch):
    monkeypatch.setenv("LASST_DATA_DIR", str(tmp_path))
    from server.app import app

    after = json.loads(json.dumps(app.openapi()))
    problems = removals(json.loads(BEFORE.read_text()), after)
    assert not problems, "the OpenAPI document changed:\n" + "\n".join(problems)
