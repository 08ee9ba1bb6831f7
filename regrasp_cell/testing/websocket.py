"""A minimal WebSocket client for tests of the live view (Foxglove's protocol over RFC 6455):
the package index offers no WebSocket client in the venv, and the tests need only this much."""

from __future__ import annotations

import base64
import hashlib
import os
import socket
import struct

SUBPROTOCOL = "foxglove.sdk.v1"
WEBSOCKET_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455, section 1.3
TEXT, BINARY = 0x1, 0x2
MESSAGE_DATA = 0x01
"""Foxglove's binary opcode of a message: uint32 subscription id, uint64 log time (ns), data."""
CONNECT_TIMEOUT_S = 5.0
FIN, MASKED = 0x80, 0x80
OPCODE_BITS, LENGTH_BITS = 0x0F, 0x7F
LENGTH_16, LENGTH_64 = 126, 127
"""Payload length markers: the length follows in 2 or 8 bytes."""
POLL_S = 0.01
"""Longest wait of `poll` for the first bytes (wall s)."""


class WebSocketClient:
    """Handshake with the Foxglove subprotocol, masked text frames out, unmasked frames in."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=CONNECT_TIMEOUT_S)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n".encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        status, *lines = head.decode().strip().split("\r\n")
        headers = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines)}
        accept = base64.b64encode(hashlib.sha1((key + WEBSOCKET_GUID).encode()).digest())
        if not status.startswith("HTTP/1.1 101") or (
                headers.get("sec-websocket-accept") != accept.decode()
                or headers.get("sec-websocket-protocol") != SUBPROTOCOL):
            raise ConnectionError(f"not a {SUBPROTOCOL} WebSocket: {status} {headers}")
        self.buffer = b""

    def send_text(self, text: str) -> None:
        """One masked text frame (clients must mask, RFC 6455 section 5.3)."""
        payload = text.encode()
        mask = os.urandom(4)
        size = len(payload)
        header = bytes([FIN | TEXT])
        header += (bytes([MASKED | size]) if size < LENGTH_16 else
                   bytes([MASKED | LENGTH_16]) + struct.pack("!H", size))
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(header + mask + masked)

    def _frame(self) -> tuple[int, bytes] | None:
        """One complete unmasked server frame from the buffer, or None."""
        if len(self.buffer) < 2:
            return None
        opcode, size, start = self.buffer[0] & OPCODE_BITS, self.buffer[1] & LENGTH_BITS, 2
        if size == LENGTH_16:
            if len(self.buffer) < 4:
                return None
            size, start = struct.unpack("!H", self.buffer[2:4])[0], 4
        elif size == LENGTH_64:
            if len(self.buffer) < 10:
                return None
            size, start = struct.unpack("!Q", self.buffer[2:10])[0], 10
        if len(self.buffer) < start + size:
            return None
        payload, self.buffer = self.buffer[start:start + size], self.buffer[start + size:]
        return opcode, payload

    def poll(self) -> list[tuple[int, bytes]]:
        """The (opcode, payload) frames that have arrived (waits at most POLL_S)."""
        self.sock.settimeout(POLL_S)
        try:
            while chunk := self.sock.recv(1 << 20):
                self.buffer += chunk
        except (TimeoutError, BlockingIOError):
            pass
        frames = []
        while (frame := self._frame()) is not None:
            frames.append(frame)
        return frames

    def close(self) -> None:
        self.sock.close()
