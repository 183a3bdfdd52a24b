"""What every resource's router shares."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.routing import APIRoute


def operation_id(route: APIRoute) -> str:
    """A route's OpenAPI operationId: its handler's name (verb_noun), stable across
    versions, unlike FastAPI's default (name, path and method run together)."""
    return route.name


def resource_router(tag: str) -> APIRouter:
    """The router of one resource: its routes under one tag in /docs."""
    return APIRouter(tags=[tag], generate_unique_id_function=operation_id)
