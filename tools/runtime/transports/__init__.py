"""The embedded hubs that carry CAN frames between processes on one machine.

* ``etvhub``: this package's lean loopback relay and its python-can interface ``etvhub``;
* ``remote``: python-can-remote's websocket server, for tools that speak it;
* ``server``: the background-thread server both run in.

Both bind the loopback address by default.
"""

LOOPBACK_HOST = "127.0.0.1"
DEFAULT_HUB_PORT = 54701
DEFAULT_HUB_CHANNEL = f"{LOOPBACK_HOST}:{DEFAULT_HUB_PORT}"
"""Where a node looks for the embedded hub (``etv-hil hub``, interface ``etvhub``) by default."""
REMOTE_VIRTUAL_CHANNEL = "etv-hil"
"""The python-can virtual channel behind python-can-remote's server."""


def parse_hub_channel(channel: str) -> tuple[str, int]:
    """``host:port`` (or ``tcp://host:port``) of an embedded hub; the host defaults to loopback."""
    host, separator, port_text = str(channel).removeprefix("tcp://").rstrip("/").rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not separator or not 0 < port < 65536:
        raise ValueError("expected host:port with a TCP port 1..65535, e.g. 127.0.0.1:54701")
    return host or LOOPBACK_HOST, port
