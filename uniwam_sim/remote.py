"""Policies over the network, in openpi's websocket wire format.

Wire format (compatible with ``openpi-client``): binary websocket frames of msgpack, where numpy
arrays travel as ``{b"__ndarray__": True, b"data": raw bytes, b"dtype": dtype.str, b"shape": shape}``
and numpy scalars as ``{b"__npgeneric__": True, b"data": value, b"dtype": dtype.str}``. No pickle.
On connect the server sends the policy metadata; then each observation dict gets an action dict
back (``"nav"`` / ``"manip"`` chunks plus ``"server_timing"``). An error is answered with a text
frame holding the message, which openpi's client raises as ``RuntimeError``. ``GET /healthz``
answers 200. uniwam-sim adds one control message: ``{"__control__": "reset"}`` resets the
connection's policy and is answered ``{"ok": True}``. If the server cannot create the connection's
policy it sends the error text frame in place of the metadata and closes (code 1011).
"""

from __future__ import annotations

import http
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np

__all__ = ["PolicyServer", "WebsocketPolicy", "packb", "unpackb"]

log = logging.getLogger(__name__)
DEFAULT_MAX_MESSAGE_BYTES = 32 * 1024 * 1024


def _pack_default(obj):
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "VOc":
            raise TypeError(f"cannot send arrays of dtype {obj.dtype} (object/void/complex)")
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot serialize {type(obj).__name__}")


def _unpack_hook(obj):
    if b"__ndarray__" in obj:
        dtype = np.dtype(obj[b"dtype"])
        if dtype.kind in "VOc":
            raise ValueError(f"refusing array of dtype {dtype}")
        return np.frombuffer(obj[b"data"], dtype=dtype).reshape(obj[b"shape"]).copy()
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_pack_default, use_bin_type=True)


def unpackb(data: bytes) -> Any:
    return msgpack.unpackb(data, object_hook=_unpack_hook, raw=False, strict_map_key=False)


class WebsocketPolicy:
    """Client side: a remote policy behind the :class:`uniwam_sim.policies.Policy` interface.

    ``timeout_s`` bounds each reply; a timeout raises ``TimeoutError`` and a lost connection
    ``ConnectionError`` (the evaluator fails that episode and goes on; the next ``reset``
    reconnects). ``connect_timeout_s`` bounds the handshake and, separately, the metadata; any
    connect failure (unreachable, refused, no or bad metadata) raises ``ConnectionError``.
    """

    def __init__(self, uri: str, timeout_s: float = 30.0, connect_timeout_s: float = 10.0):
        self.uri, self.timeout_s, self.connect_timeout_s = uri, timeout_s, connect_timeout_s
        self._ws = None
        self.metadata: dict = {}
        self._connect()

    def _connect(self) -> None:
        """Connect and read the metadata. On any failure the socket is closed and ``_ws`` left
        ``None``: a half-open socket would later hand its late metadata frame to ``_call`` as a
        reply, and every reply after it would answer the previous request."""
        from websockets.exceptions import ConnectionClosed, InvalidHandshake
        from websockets.sync.client import connect

        try:
            try:
                # Entered as a context manager (websockets >= 17.1 wants that); closed in close().
                self._ws = connect(self.uri, compression=None, max_size=None,
                                   open_timeout=self.connect_timeout_s).__enter__()
            except (OSError, InvalidHandshake) as e:  # OSError includes TimeoutError
                raise ConnectionError(f"cannot reach policy server {self.uri}: {e}") from e
            try:
                first = self._ws.recv(timeout=self.connect_timeout_s)
            except TimeoutError as e:
                raise ConnectionError(f"policy server {self.uri} sent no metadata within "
                                      f"{self.connect_timeout_s} s") from e
            except ConnectionClosed as e:
                raise ConnectionError(f"policy server {self.uri} closed the connection before sending "
                                      f"its metadata: {e}") from e
            if isinstance(first, str):
                raise ConnectionError(f"policy server {self.uri} refused the connection:\n{first}")
            try:
                meta = unpackb(first)
            except Exception as e:
                raise ConnectionError(f"policy server {self.uri} sent an undecodable first frame "
                                      f"({len(first)} bytes): {e}") from e
            if not isinstance(meta, dict):
                raise ConnectionError(f"policy server {self.uri} sent {type(meta).__name__} {meta!r:.200} "
                                      f"as its first frame; expected the metadata dict")
        except BaseException:
            self.close()
            raise
        self.metadata = {"name": self.uri, "interface": "pose", "streams": ["nav"]} | meta

    def _call(self, msg: dict) -> dict:
        from websockets.exceptions import ConnectionClosed

        if self._ws is None:
            self._connect()
        try:
            self._ws.send(packb(msg))
            reply = self._ws.recv(timeout=self.timeout_s)
        except TimeoutError:
            self.close()  # a late reply would be read as the next one: start clean
            raise TimeoutError(f"policy server {self.uri} did not answer within {self.timeout_s} s") from None
        except ConnectionClosed as e:
            self._ws = None
            raise ConnectionError(f"policy server {self.uri} closed the connection: {e}") from e
        if isinstance(reply, str):
            raise RuntimeError(f"Error in inference server:\n{reply}")
        return unpackb(reply)

    def reset(self) -> None:
        reply = self._call({"__control__": "reset"})
        if not (isinstance(reply, dict) and set(reply) == {"ok"} and reply["ok"] is True):
            self.close()  # not the server's reset reply: the connection can no longer be trusted
            raise ConnectionError(f"policy server {self.uri} answered reset with {reply!r:.200}; "
                                  f"expected {{'ok': True}}")

    def infer(self, obs: dict) -> dict:
        action = self._call(obs)
        self.last_server_timing = action.pop("server_timing", None)
        return action

    def close(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            finally:
                self._ws = None


class PolicyServer:
    """Serves policies over websocket; every connection gets its own policy from ``factory``.

    Binds loopback by default and caps incoming messages at ``max_message_bytes``. A malformed
    frame, or a policy error or unserialisable action, is answered with an error text frame and
    the connection stays open; if ``factory`` fails, the error text is sent in place of the
    metadata and the connection closed. Other connections are unaffected (one thread per
    connection).
    """

    def __init__(self, factory: Callable[[], Any], host: str = "127.0.0.1", port: int = 8000,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES):
        self.factory, self.host, self.port = factory, host, port
        self.max_message_bytes = max_message_bytes
        self._server = None
        self._thread: threading.Thread | None = None

    @staticmethod
    def _health(connection, request):
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        return None

    def _handle(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            try:
                policy = self.factory()
                meta = packb(dict(policy.metadata))
            except Exception as e:  # tell the client why, instead of a bare 1011 close
                log.exception("cannot create a policy for %s", ws.remote_address)
                ws.send(f"{type(e).__name__}: {e}")
                ws.close(1011, "policy factory failed")
                return
            ws.send(meta)
            while True:
                frame = ws.recv()
                t0 = time.perf_counter()
                try:
                    if isinstance(frame, str):
                        raise ValueError("expected a binary msgpack frame, got text")
                    msg = unpackb(frame)
                    if not isinstance(msg, dict):
                        raise ValueError(f"expected a dict observation, got {type(msg).__name__}")
                    if msg.get("__control__") == "reset":
                        policy.reset()
                        ws.send(packb({"ok": True}))
                        continue
                    action = dict(policy.infer(msg))
                    action["server_timing"] = {"infer_ms": 1000.0 * (time.perf_counter() - t0)}
                    reply = packb(action)  # inside the try: an unserialisable action is an error reply
                except ConnectionClosed:
                    raise
                except Exception as e:  # reply with the error and keep serving
                    log.warning("bad request from %s: %s", ws.remote_address, e)
                    ws.send(f"{type(e).__name__}: {e}")
                    continue
                ws.send(reply)
        except ConnectionClosed:
            pass

    def start(self) -> PolicyServer:
        """Start serving in a background thread (returns once the socket is bound)."""
        from websockets.sync.server import serve

        self._server = serve(self._handle, self.host, self.port, max_size=self.max_message_bytes,
                             compression=None, process_request=self._health)
        self.port = self._server.socket.getsockname()[1]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self.start()
        self._thread.join()

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._thread.join(timeout=5)
            self._server = None
