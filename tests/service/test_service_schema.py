"""A property-based run against the OpenAPI schema (schemathesis): no request, with or
without a valid token, gets a server error."""

from __future__ import annotations

import schemathesis
from conftest import bearer, make_token
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from tagorder.service import Settings, create_app


def test_no_server_error(tmp_path):
    app = create_app(Settings(db_url=f"sqlite:///{tmp_path / 'db'}", data_dir=tmp_path / "d",
                              workers=0, max_upload_bytes=1 << 16))
    with TestClient(app):  # runs the lifespan: database migrated, state set
        token = make_token(app, "admin")
        schema = schemathesis.openapi.from_asgi("/openapi.json", app)
        ran = []
        for result in schema.get_all_operations():
            op = result.ok()

            @given(op.as_strategy())
            @settings(max_examples=5, deadline=None, derandomize=True, database=None,
                      suppress_health_check=list(HealthCheck))
            def run(case):
                case.call_and_validate(checks=[not_a_server_error], headers=bearer(token))
                case.call_and_validate(checks=[not_a_server_error])

            run()
            ran.append(op.label)
    assert len(ran) >= 10, ran
