"""`SubprotocolShim`: the Foxglove WebSocket server under its older subprotocol name too.

foxglove-sdk (0.30, the newest on PyPI) speaks the Foxglove WebSocket protocol under the
subprotocol name ``foxglove.sdk.v1`` only, and answers HTTP 400 to a client that offers only
the older name ``foxglove.websocket.v1`` (Lichtblick, older Foxglove Studio), although the
protocol is the same. The shim listens on the bridge's public address and passes every
connection on, byte for byte, to the SDK's server on a loopback port. It changes two header
lines of the WebSocket opening handshake, nothing else: a request that offers
``foxglove.websocket.v1`` and not ``foxglove.sdk.v1`` is passed on offering
``foxglove.sdk.v1``, and the server's ``101 Switching Protocols`` answer then names
``foxglove.websocket.v1``, the name the client asked for. A client that offers
``foxglove.sdk.v1`` (or neither) is passed on unchanged, so the SDK decides as before.

Two threads per connection copy the bytes (the frames are never parsed). A handshake head
larger than 64 KiB, or a connection to the server that fails, closes the client's connection.
"""
import logging
import socket
import threading

__all__ = ['NEW', 'OLD', 'SubprotocolShim', 'rewrite_request', 'rewrite_response']

log = logging.getLogger(__name__)

OLD = 'foxglove.websocket.v1'
NEW = 'foxglove.sdk.v1'
MAX_HEAD = 64 * 1024
_HEADER = b'sec-websocket-protocol'


def _split_head(data):
    end = data.find(b'\r\n\r\n')
    return (None, data) if end < 0 else (data[:end + 4], data[end + 4:])


def _offered(lines):
    names = []
    for line in lines[1:]:
        name, sep, value = line.partition(b':')
        if sep and name.strip().lower() == _HEADER:
            names += [v.strip().decode('latin-1') for v in value.split(b',') if v.strip()]
    return names


def rewrite_request(head):
    """``(head, renamed)``: the handshake request with the old subprotocol name offered as the
    new one when the client offers only the old; unchanged otherwise."""
    lines = head[:-4].split(b'\r\n')
    offered = _offered(lines)
    if NEW in offered or OLD not in offered:
        return head, False
    kept = [line for line in lines if line.partition(b':')[0].strip().lower() != _HEADER]
    kept.append(b'Sec-WebSocket-Protocol: ' + NEW.encode())
    return b'\r\n'.join(kept) + b'\r\n\r\n', True


def rewrite_response(head):
    """The server's handshake answer with its subprotocol named as the client offered it."""
    lines = head[:-4].split(b'\r\n')
    out = []
    for line in lines:
        name, sep, value = line.partition(b':')
        if sep and name.strip().lower() == _HEADER and value.strip() == NEW.encode():
            line = name + b': ' + OLD.encode()
        out.append(line)
    return b'\r\n'.join(out) + b'\r\n\r\n'


class SubprotocolShim:
    """Listen on ``host:port`` (0: any free port, see ``port``) and pass each connection on to
    ``target_host:target_port``; `OSError` when it cannot listen there."""

    def __init__(self, host, port, target_port, target_host='127.0.0.1'):
        family = socket.AF_INET6 if ':' in host else socket.AF_INET
        self._listener = socket.create_server((host, port), family=family)
        self.port = self._listener.getsockname()[1]
        self.target = (target_host, target_port)
        self.closed = False
        self._lock = threading.Lock()
        self._open = set()
        self._thread = threading.Thread(target=self._accept, name='wavebias-bridge-shim', daemon=True)
        self._thread.start()

    def _accept(self):
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return              # closed
            threading.Thread(target=self._serve, args=(conn,), name='wavebias-bridge-shim-conn',
                             daemon=True).start()

    def _track(self, *socks):
        with self._lock:
            if self.closed:
                for s in socks:
                    s.close()
                return False
            self._open.update(socks)
            return True

    def _drop(self, *socks):
        with self._lock:
            for s in socks:
                self._open.discard(s)
        for s in socks:
            try:
                s.close()
            except OSError:
                pass

    def _serve(self, client):
        try:
            upstream = socket.create_connection(self.target, timeout=5.0)
            upstream.settimeout(None)
        except OSError as exc:
            log.warning('cannot reach the Foxglove server at %s:%d: %s', *self.target, exc)
            client.close()
            return
        if not self._track(client, upstream):
            return
        try:
            head, rest = self._read_head(client)
            if head is None:
                return
            head, renamed = rewrite_request(head)
            upstream.sendall(head + rest)
            if renamed:
                answer, rest = self._read_head(upstream)
                if answer is None:
                    return
                client.sendall(rewrite_response(answer) + rest)
            back = threading.Thread(target=self._copy, args=(upstream, client), daemon=True,
                                    name='wavebias-bridge-shim-copy')
            back.start()
            self._copy(client, upstream)
            back.join()
        except OSError:
            pass
        finally:
            self._drop(client, upstream)

    @staticmethod
    def _read_head(sock):
        data = b''
        while len(data) <= MAX_HEAD:
            chunk = sock.recv(4096)
            if not chunk:
                return None, data
            data += chunk
            head, rest = _split_head(data)
            if head is not None:
                return head, rest
        return None, data

    @staticmethod
    def _copy(src, dst):
        try:
            while True:
                chunk = src.recv(65536)
                if not chunk:
                    break
                dst.sendall(chunk)
        except OSError:
            pass
        finally:
            for s in (src, dst):    # one side ended: end the other
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self):
        """Stop listening and close every connection."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            socks = list(self._open)
            self._open.clear()
        try:
            self._listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._listener.close()
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self._thread.join(2.0)
