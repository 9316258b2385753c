"""Who may change the sandbox: on a network-reachable server, writes need a token.

Bound to a loopback address (the default) the sandbox trusts its clients: only this machine can
reach it. Bound to anything else, the REST API's write routes (every method but GET, HEAD and
OPTIONS) need ``Authorization: Bearer TOKEN``; reads stay open. The token is ``--token`` or a
random one printed at start. The viser scene has no authentication of its own, which is why
``hamron-viz serve`` warns loudly when it binds a non-loopback address.
"""

from __future__ import annotations

import ipaddress
import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
BEARER = HTTPBearer(auto_error=False, description="The token `hamron-viz serve` printed (writes only).")
UNAUTHORIZED = "this sandbox is reachable from the network: writes need the token it printed at start (Authorization: Bearer TOKEN)"


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps a server reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:  # a host name: it may resolve to anything
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


class WriteGuard:
    """A FastAPI dependency: with a ``token``, requests that write must carry it; without one
    (a loopback server), every request passes."""

    def __init__(self, token: str | None):
        self.token = token

    def __call__(self, request: Request, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> None:
        if self.token is None or request.method in READ_METHODS:
            return
        if cred is None or not secrets.compare_digest(cred.credentials.encode(), self.token.encode()):
            raise HTTPException(401, UNAUTHORIZED, headers={"WWW-Authenticate": "Bearer"})
