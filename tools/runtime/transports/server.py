"""A server run in a background thread, shared by both embedded hubs."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # typing.Self is Python 3.11; annotations are not evaluated at run time
    from typing import Self


class BackgroundServer:
    """A server run in a daemon thread: ``start``/``stop`` or ``with``. Subclasses provide
    ``serve_forever`` and ``halt`` (make ``serve_forever`` return and release the socket)."""

    _thread: threading.Thread | None = None

    def serve_forever(self) -> None:
        raise NotImplementedError

    def halt(self) -> None:
        raise NotImplementedError

    def start(self) -> Self:
        self._thread = threading.Thread(target=self.serve_forever, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        self.halt()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.stop()
