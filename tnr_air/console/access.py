"""Who may use the console: the bind address, the access token and the request rules.

- Bound to 127.0.0.1, ::1 or localhost (the default) the console needs no token unless one is given: only
  programs on this computer reach it. Any other address (0.0.0.0, a LAN address, even 127.0.0.2) requires a
  token: the one given with --console-token, else a random one made at start and printed in the URL.
- The token travels as `?token=` (page, stream, images) or the `X-Console-Token` header (buttons). A request
  without the right token gets 401 and is logged.
- Buttons take POST only, with the `X-TNR-Console` header: a form on another web site cannot send that header
  without a CORS preflight, which the console never grants. The Host header must name the bound address
  (against DNS rebinding onto a loopback console).
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
from dataclasses import dataclass
from typing import Optional

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
LOCAL_HOSTS = {"127.0.0.1", "::1", "localhost"}
TOKEN_HEADER = "X-Console-Token"
BUTTON_HEADER = "X-TNR-Console"


class ConsoleAccessError(ValueError):
    """A bad --console or --console-token value."""


@dataclass(frozen=True)
class Binding:
    host: str
    port: int
    token: Optional[str]  # None: no token needed (local binding without a given token)

    @property
    def url(self) -> str:
        """The page's address, with the token when there is one."""
        return self.address("/")

    def address(self, path: str = "/", scheme: str = "http", with_token: bool = True) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        query = f"?token={self.token}" if self.token and with_token else ""
        return f"{scheme}://{host}:{self.port}{path}{query}"


def parse_bind(spec: str | int) -> tuple[str, int]:
    """'[HOST:]PORT' (IPv6 as [::1]:PORT) -> (host, port); host defaults to 127.0.0.1."""
    text = str(spec).strip()
    host, _, port_text = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    host = host or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ConsoleAccessError(f"--console {spec!r}: the port {port_text!r} is not a number "
                                 "(expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765)") from None
    if not 0 <= port <= 65535:
        raise ConsoleAccessError(f"--console {spec!r}: port {port} is outside 0..65535")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ConsoleAccessError(f"--console {spec!r}: {host!r} is not an IP address or localhost") from None
    return host, port


def make_binding(host: str, port: int, token: Optional[str] = None) -> Binding:
    """The binding with its token: the given one, a new one when the address is not local, else none."""
    if token is not None:
        token = token.strip()
        if len(token) < 8 or not token.isprintable() or any(c in token for c in " &#?/%"):
            raise ConsoleAccessError("--console-token must be at least 8 characters, without spaces or any "
                                     "of & # ? / %")
    elif host not in LOCAL_HOSTS:
        token = secrets.token_urlsafe(18)
    return Binding(host, port, token)


def token_ok(expected: Optional[str], given: Optional[str]) -> bool:
    if expected is None:
        return True
    return given is not None and hmac.compare_digest(expected.encode(), given.encode())


def request_token(request) -> Optional[str]:
    """The token an aiohttp request carries (header first, then the query)."""
    return request.headers.get(TOKEN_HEADER) or request.query.get("token")


def host_ok(binding: Binding, host_header: Optional[str]) -> bool:
    """The Host header names the bound address (any address when bound to all, then the token guards)."""
    if binding.host in ("0.0.0.0", "::"):
        return True
    if not host_header:
        return False
    name = host_header.rsplit(":", 1)[0] if not host_header.endswith("]") else host_header
    name = name.strip("[]")
    allowed = {binding.host} | (LOCAL_HOSTS if binding.host in LOCAL_HOSTS else set())
    return name in allowed
