"""The service's OpenAPI spec: FastAPI's, with every error served as problem+json, tagged, and
shaped so that client generators (openapi-python-client, datamodel-code-generator) make a client
of every operation and a named type of every enum."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from service.problems import PROBLEM_MEDIA_TYPE
from service.routes.batches import BATCH_RUN_SCHEMA

TAGS = [
    {"name": "plan", "description": "Energy-optimal plans of a run."},
    {"name": "replan", "description": "The rest of a run from the train's state."},
    {"name": "simulate", "description": "Plans tracked in closed loop on the actual rail."},
    {
        "name": "batches",
        "description": "Timetables of runs planned asynchronously on the distributed engine.",
    },
    {"name": "operations", "description": "Liveness, readiness, metrics and solve times."},
]
REF = "#/components/schemas/"


def service_openapi(app: FastAPI) -> dict[str, Any]:
    """The spec of `app` (made once, then kept)."""
    if app.openapi_schema is None:
        schema = get_openapi(
            title=app.title,
            version=app.version,
            summary=app.summary,
            description=app.description,
            routes=app.routes,
            tags=TAGS,
        )
        _serve_problems(schema)
        components = schema["components"]["schemas"]
        # Read from the raw body (JSON Lines), so FastAPI does not know the model of a run.
        components["BatchRun"] = BATCH_RUN_SCHEMA
        _name_inline_enums(components)
        _describe_union_defaults(components)
        app.openapi_schema = schema
    return app.openapi_schema


def _serve_problems(schema: dict[str, Any]) -> None:
    """Every error response as `application/problem+json`."""
    for path in schema["paths"].values():
        for operation in path.values():
            for status, response in operation.get("responses", {}).items():
                content = response.get("content", {})
                if int(status) >= 400 and "application/json" in content:
                    content[PROBLEM_MEDIA_TYPE] = content.pop("application/json")


def _properties(components: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """(model, property, schema) of every property, and of each array's items."""
    for model, schema in components.items():
        for name, prop in schema.get("properties", {}).items():
            yield model, name, prop
            if isinstance(prop.get("items"), dict):
                yield model, name, prop["items"]


def _name_inline_enums(components: dict[str, Any]) -> None:
    """Each enum written inline in a property becomes a reference to a named one.

    That is the named enum whose values it extends, widened to them (`RailCondition` takes its
    input alias `wet`), else a new one named after its model and property; generators would
    otherwise name it after the property alone (`Condition`), or not at all.
    """
    named = {name: s for name, s in components.items() if "enum" in s and "properties" not in s}
    for model, name, prop in list(_properties(components)):
        values = prop.get("enum")
        if not values or len(values) < 2:
            continue
        target = next((n for n, s in named.items() if set(s["enum"]) <= set(values)), None)
        if target is None:
            target = model + "".join(part.title() for part in name.split("_"))
            components[target] = named[target] = {"title": target, "type": "string", "enum": []}
        enum = named[target]
        description = prop.get("description")
        added = [v for v in values if v not in enum["enum"]]
        if added:
            enum["enum"] = [*enum["enum"], *added]
            if description:
                enum["description"] = f"{enum.get('description', '')} {description}".strip()
        prop.clear()
        prop["$ref"] = REF + target
        if description:
            prop["description"] = description


def _describe_union_defaults(components: dict[str, Any]) -> None:
    """A property that is one of several models states its default in words: as a schema
    `default`, openapi-python-client refuses the whole model ("ModelProperty cannot have a
    default value"). The property stays optional, and the service applies the default."""
    for _, _, prop in _properties(components):
        union = prop.get("oneOf") or prop.get("anyOf") or []
        if prop.get("default") is not None and any("$ref" in member for member in union):
            default = json.dumps(prop.pop("default"), separators=(", ", ": "))
            prop["description"] = f"{prop.get('description', '')} Default: `{default}`.".strip()
