"""Connection limits for `lidarbench serve`: a slow or idle client cannot hold a connection for ever.

uvicorn times out idle keep-alive connections only after a response; a client that opens a connection and
sends half a request line, or half a body, is waited for without end (100 such connections held 20 s were
never closed), so a few hundred of them exhaust the process's file descriptors. This protocol adds two
deadlines to uvicorn's h11 protocol: a request's headers must arrive within `header_timeout_s` of the
connection (or of the previous response), and a body may pause at most `body_timeout_s`. `limit_concurrency`
(uvicorn's own setting) caps connections at once."""

from __future__ import annotations

import asyncio
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

MAX_HEADER_BYTES = 16 * 1024  # h11's incomplete-event limit: a request line plus headers beyond it is a 400


class GuardedH11Protocol(H11Protocol):
    header_timeout_s: float = 10.0
    body_timeout_s: float = 30.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        self.read_timer: asyncio.TimerHandle | None = None
        super().connection_made(transport)
        self.watch()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self.watch(body_chunk=True)

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self.watch()

    def connection_lost(self, exc: Exception | None) -> None:
        self.stop_timer()
        super().connection_lost(exc)

    def watch(self, body_chunk: bool = False) -> None:
        """(Re)arm the deadline for what the connection waits for from the client, or stop it."""
        if self.transport.is_closing():
            self.stop_timer()
        elif self.conn.their_state is h11.SEND_BODY:
            if body_chunk or self.read_timer is None:
                self.start_timer(self.body_timeout_s)
        elif self.conn.their_state is h11.IDLE and self.conn.our_state is h11.IDLE:
            if self.read_timer is None:  # not reset by each byte: a trickle of header bytes must not keep it open
                self.start_timer(self.header_timeout_s)
        else:  # the request is complete: the application has it
            self.stop_timer()

    def start_timer(self, seconds: float) -> None:
        self.stop_timer()
        self.read_timer = self.loop.call_later(seconds, self.read_timed_out)

    def stop_timer(self) -> None:
        if self.read_timer is not None:
            self.read_timer.cancel()
            self.read_timer = None

    def read_timed_out(self) -> None:
        self.read_timer = None
        if self.transport.is_closing():
            return
        if self.conn.our_state is h11.IDLE:  # nothing sent on this request yet: a clean close
            self.timeout_keep_alive_handler()
        else:  # mid-body: the application sees a disconnect
            self.transport.close()


def protocol_class(header_timeout_s: float, body_timeout_s: float) -> type[GuardedH11Protocol]:
    """The protocol with these deadlines (uvicorn creates one instance per connection from the class)."""
    attrs: dict[str, Any] = {"header_timeout_s": header_timeout_s, "body_timeout_s": body_timeout_s}
    return type("LidarbenchH11Protocol", (GuardedH11Protocol,), attrs)
