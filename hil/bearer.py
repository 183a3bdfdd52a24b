"""The bearer-token check of the HTTP endpoints that change something (the daemon's model
endpoints, the replay's fault endpoint): one rule, in one place."""

from __future__ import annotations

import hmac


def bearer_ok(authorization: str | None, token: str) -> bool:
    """True when ``authorization`` is ``Bearer <token>`` (the scheme in any case, RFC 6750),
    compared in constant time."""
    scheme, _, given = (authorization or "").strip().partition(" ")
    if scheme.lower() != "bearer" or not given.strip():
        return False
    return hmac.compare_digest(given.strip().encode(), token.encode())
