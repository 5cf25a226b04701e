"""Property-based checks of the whole API against its own /openapi.json (schemathesis).

Bounded so the run stays short: a few dozen generated requests per operation.
The checks: no 5xx, every status documented, bodies and content types as the
schema says. Accepting every schema-valid request is not among them: a valid
plan request may still name a goal outside the map (a documented 400).
"""

from __future__ import annotations

import tempfile

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from service.app import create_app
from service.settings import Settings

_DATA = tempfile.TemporaryDirectory(prefix="lodestar-schemathesis-")
app = create_app(Settings(data_dir=_DATA.name, controller=False, access_log=False, api_token=None,
                          max_cells=200_000, max_body_bytes=1_000_000, plan_threads=2))
schema = schemathesis.openapi.from_asgi("/openapi.json", app)

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_headers_conformance,
          response_schema_conformance, negative_data_rejection]


@schema.parametrize()
@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                 HealthCheck.data_too_large])
def test_api_conforms_to_its_schema(case):
    checks = CHECKS
    if case.media_type == "multipart/form-data":
        # a negated multipart field (say, an empty array for `name`) is often sent as no field at all,
        # which makes a valid request: "should have been rejected" would be schemathesis' artefact
        checks = [c for c in CHECKS if c is not negative_data_rejection]
    case.call_and_validate(checks=checks)
