"""Property-based tests of the API against its own OpenAPI document (Schemathesis), on both databases.

Checks: no 5xx, responses conform to their documented schemas, and invalid
requests (negative generation) are rejected with a 4xx.  One test per
operation and database; examples are bounded (``MAX_EXAMPLES`` per mode) so
that the whole file stays around a minute.

Schemathesis' own pytest plugin (``from_fixture``/``parametrize``) does not
run under pytest 9, so the operations are driven with Hypothesis directly.
"""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path
from urllib.parse import quote

import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from schemathesis.generation import GenerationMode
from schemathesis.specs.openapi.checks import negative_data_rejection, response_schema_conformance

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import MediumCreate
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.stores import LocalStore, sha256_bytes
from phasecat.testing.catalogue import TOKENS, WRITE, hg_table

MAX_EXAMPLES = 8
#: a 1×1 grey PNG
PNG_1X1 = (
    "89504e470d0a1a0a0000000d4948445200000001000000010800000000"
    "3a7e9b550000000a4944415478da63680000008200816ddcc5e10000000049454e44ae426082"
)

# The operations, read from a throw-away app (building the OpenAPI touches no database).
_SPEC = create_app(CatalogueSettings(database_url="sqlite://")).openapi()
OPERATIONS = sorted(
    (method.upper(), path)
    for path, item in _SPEC["paths"].items()
    for method in item
    if method in {"get", "post", "put"}
)


@pytest.fixture
def seeded_app(db_url: str, tmp_path: Path) -> FastAPI:
    cat = Catalogue.from_url(db_url)
    # Something to find: generated requests for "milk" and its channels hit real rows.
    cat.upsert_medium("milk", MediumCreate(name="Whole milk", tags=["dairy"]))
    cat.publish("milk", [hg_table(0.8, "R", n=181), hg_table(0.75, "G", n=181)])
    cat.publish("milk", [hg_table(0.82, "R", n=181)])
    cat.move_alias("milk", Channel.R, "recommended", 1, if_match=None)
    # a preview for R v1, in a real local store, so that preview.png has something to serve
    store = LocalStore(tmp_path / "objects")
    png = bytes.fromhex(PNG_1X1)
    key = f"previews/{sha256_bytes(png)[:2]}/{sha256_bytes(png)}.png"
    store.put_bytes(key, png, content_type="image/png")
    cat.set_preview("milk", Channel.R, 1, key)
    return create_app(CatalogueSettings(database_url=db_url, api_tokens=TOKENS), catalogue=cat, store=store)


@pytest.fixture
def seeded_schema(seeded_app: FastAPI) -> schemathesis.BaseSchema:
    app = seeded_app
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    schema.config.generation.update(deterministic=True, database="none")
    return schema


@pytest.mark.parametrize(("method", "path"), OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
def test_operation_conforms_to_openapi(
    seeded_schema: schemathesis.BaseSchema, method: str, path: str
) -> None:
    operation = seeded_schema[path][method]
    item = _SPEC["paths"][path][method.lower()]
    # Operations whose inputs are all optional query parameters may offer nothing
    # to negate that stays invalid on the wire; all others must yield negative cases.
    optional_only = "requestBody" not in item and not any(
        p.get("required") for p in item.get("parameters", [])
    )
    ran = {GenerationMode.POSITIVE: 0, GenerationMode.NEGATIVE: 0}
    for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):

        @given(case=operation.as_strategy(generation_mode=mode))
        @settings(
            max_examples=MAX_EXAMPLES,
            deadline=None,
            derandomize=True,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        def run(case: schemathesis.Case) -> None:
            response = case.call(headers=WRITE)
            assert response.status_code < 500, (
                f"{case.method} {case.formatted_path} → {response.status_code}: {response.text[:500]}"
            )
            case.validate_response(response, checks=[response_schema_conformance, negative_data_rejection])
            ran[case.meta.generation.mode if case.meta else GenerationMode.POSITIVE] += 1

        try:
            run()
        except Unsatisfiable:
            if mode == GenerationMode.POSITIVE or not optional_only:
                raise
    assert ran[GenerationMode.POSITIVE] > 0
    assert optional_only or ran[GenerationMode.NEGATIVE] > 0, "no invalid request was generated"


# ---------------------------------------------------------------- hostile strings

#: characters that broke the database layer or the cursor decoder before: NUL, controls, non-ASCII digits
HOSTILE = st.text(
    alphabet=st.sampled_from(
        ["a", "-", "%", "_", "\x00", "\x01", "\x7f", "é", "٣", "\u2028", "\U0001f600", "1"]
    ),
    max_size=12,
)
FORGED_CURSORS = st.one_of(
    st.builds(
        lambda key, value: base64.urlsafe_b64encode(json.dumps({key: value}).encode()).decode().rstrip("="),
        st.sampled_from(["after", "before"]),
        st.one_of(
            st.integers(min_value=-(10**25), max_value=10**25),
            st.text(max_size=6),
            st.just("\ud800"),
            st.lists(st.integers(), max_size=2),
            st.floats(allow_nan=False),
        ),
    ),
    HOSTILE,
)
GET_OPERATIONS = [(m, p) for m, p in OPERATIONS if m == "GET"]


@pytest.mark.parametrize(("method", "path"), GET_OPERATIONS, ids=[f"{m} {p}" for m, p in GET_OPERATIONS])
def test_hostile_strings_in_every_parameter_answer_4xx_problems(
    seeded_app: FastAPI, method: str, path: str
) -> None:
    """NUL bytes, control characters and forged cursors in any path or query string: never a 5xx."""
    client = TestClient(seeded_app)
    params = _SPEC["paths"][path]["get"].get("parameters", [])
    strings = [p for p in params if p["schema"].get("type") == "string" or "anyOf" in p["schema"]]

    @given(
        values=st.fixed_dictionaries(
            {p["name"]: FORGED_CURSORS if p["name"] == "cursor" else HOSTILE for p in strings}
        )
    )
    @settings(
        max_examples=MAX_EXAMPLES * 2,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    def run(values: dict[str, str]) -> None:
        url = path
        query = {}
        for p in strings:
            if p["in"] == "path":
                url = url.replace("{" + p["name"] + "}", quote(values[p["name"]] or "x", safe=""))
            else:
                query[p["name"]] = values[p["name"]]
        url = re.sub(
            r"\{[a-z_]+\}", lambda m: {"{channel}": "R", "{version}": "1"}.get(m.group(0), "milk"), url
        )
        r = client.get(url, params=query)
        assert r.status_code < 500, f"GET {url} {query!r} → {r.status_code}: {r.text[:300]}"
        if r.status_code >= 400:
            assert r.headers["content-type"].startswith("application/problem+json"), (url, query)

    run()
