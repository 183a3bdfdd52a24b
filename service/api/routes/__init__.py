"""The API's routes, one module per resource, each with its own router; gathered here.

:data:`ROUTES` is every resource's routes in one flat list, which
:func:`service.api.app.create_app` gives the app as its own. (``include_router`` would do
the same in older FastAPI; newer ones keep an included router as one opaque entry of
``app.routes``, and the security tests enumerate the app's routes from that list.) The
routes hold no state: each request finds its daemon in ``request.app.state``
(:mod:`service.api.deps`), so every app shares them; ``app.dependency_overrides`` does not
reach them (a test builds an app on the daemon it wants instead).
"""

from __future__ import annotations

from fastapi.routing import BaseRoute

from service.api.routes import dashboard, health, live, metrics, models, shadow, stats

RESOURCES = (health, stats, metrics, models, shadow, live, dashboard)
ROUTES: list[BaseRoute] = [route for module in RESOURCES for route in module.router.routes]

#: The tags, in the order /docs shows them.
TAGS = [
    {"name": "health", "description": "liveness and readiness"},
    {"name": "stats", "description": "counters and latencies as JSON"},
    {"name": "metrics", "description": "the same for Prometheus"},
    {"name": "models", "description": "the running model: upload, swap, rollback (the "
     "changes need the bearer token)"},
    {"name": "shadow", "description": "a candidate beside the running model (the changes "
     "need the bearer token)"},
    {"name": "live", "description": "the newest cycle, once or as a stream"},
    {"name": "dashboard", "description": "the page and its files"},
]
