"""Where an ADCP's bytes come from, and the ``adcp_driver_node`` that reads them.

Readers (standard library only), all with the same small interface:

* ``read(timeout_s) -> bytes``: what arrived (``b''`` if nothing within ``timeout_s``);
  raises `EndOfStream` at the end of a file. Lost connections are reopened inside
  ``read``, with a backoff from ``reconnect_min_s`` doubling up to ``reconnect_max_s``;
  ``breaks`` counts the times the stream was cut and reopened (the driver then flushes
  the parser, so a record cut in two is not glued to the next bytes);
* ``status() -> dict``: ``connected``, ``state``, ``endpoint``, ``reconnects``,
  ``last_error``, ``bytes``;
* ``close()``.

`SerialReader` opens the device raw (termios: 8N1, no flow control, no echo, no line
processing) non-blocking, and waits with ``select``; `UdpReader` binds a datagram socket
(each datagram is a chunk of the stream); `TcpReader` is a client that connects to the
instrument's data port and reconnects when the connection drops or cannot be made;
`FileReader` reads a recorded file in chunks (the node paces the ensembles, `Pacer`).

`AdcpDriverNode` is the `ProcessorNode` of `AdcpDriverProcessor` plus one reader thread:
read a chunk, note the receive time (the node's clock, just after the read returned: the
time of the last byte of every record the chunk completes), parse, build and publish the
messages, repeat. In file mode the replay starts once ``adcp/pings`` has a subscriber (or
after ``file_wait_for_subscriber_s``), each ensemble waits for its time (`Pacer`,
``file_rate``) and its receive time is the moment it is published. Nothing the instrument sends can
stop the thread: the parsers count bad bytes, the processor counts bad ensembles, and an
unexpected exception is logged, counted as dropped and the loop goes on.
"""
import os
import select
import socket
import sys
import threading
import time

from .adcp_driver_processor import PINGS, AdcpDriverProcessor
from .node import ProcessorNode

__all__ = ['EndOfStream', 'SerialReader', 'UdpReader', 'TcpReader', 'FileReader', 'Pacer',
           'make_reader', 'AdcpDriverNode', 'run_driver']

READ_SIZE = 65536
FILE_CHUNK = 4096


class EndOfStream(Exception):
    """The file has been read to its end."""


class _Backoff:
    """Reconnection waits: ``min_s``, doubled after each failure up to ``max_s``."""

    def __init__(self, min_s, max_s):
        self.min_s, self.max_s = float(min_s), float(max_s)
        self.next_s = self.min_s

    def failed(self):
        wait, self.next_s = self.next_s, min(self.next_s * 2.0, self.max_s)
        return wait

    def succeeded(self):
        self.next_s = self.min_s


class _Reader:
    """Shared bookkeeping: connection state, counters, backoff and a stop event."""

    kind = 'reader'

    def __init__(self, endpoint, reconnect_min_s=0.5, reconnect_max_s=10.0, stop_event=None):
        self.endpoint = endpoint
        self.backoff = _Backoff(reconnect_min_s, reconnect_max_s)
        self.stop_event = stop_event or threading.Event()
        self.connected = False
        self.state = 'starting'
        self.reconnects = 0
        self.breaks = 0
        self.bytes = 0
        self.last_error = ''
        self._ever_connected = False
        self._retry_at = 0.0

    def status(self):
        return {'type': self.kind, 'endpoint': self.endpoint, 'connected': self.connected,
                'state': self.state, 'reconnects': self.reconnects, 'last_error': self.last_error,
                'bytes': self.bytes}

    def _opened(self):
        if self._ever_connected:
            self.reconnects += 1
        self._ever_connected = True
        self.connected = True
        self.state = 'connected'
        self.backoff.succeeded()

    def _lost(self, why):
        """The connection is gone (or could not be made): wait before the next attempt."""
        if self.connected:
            self.breaks += 1
        self.connected = False
        self.last_error = why
        wait = self.backoff.failed()
        self.state = f'waiting {wait:.1f} s to reconnect'
        self._retry_at = time.monotonic() + wait

    def _may_retry(self, timeout_s):
        """True when it is time to try to (re)open; otherwise waits up to ``timeout_s``."""
        left = self._retry_at - time.monotonic()
        if left <= 0:
            return True
        self.stop_event.wait(min(left, timeout_s))
        return False

    def _count(self, data):
        self.bytes += len(data)
        return data


class SerialReader(_Reader):
    """A serial port, raw 8N1 at ``baud``, read non-blocking."""

    kind = 'serial'

    def __init__(self, device, baud=115200, **kw):
        super().__init__(f'{device} @ {baud} baud', **kw)
        self.device = device
        self.baud = int(baud)
        self.fd = None

    def _open(self):
        import termios
        fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            configure_raw(fd, self.baud)
        except (termios.error, OSError):
            os.close(fd)
            raise
        self.fd = fd
        self._opened()

    def read(self, timeout_s):
        if self.fd is None:
            if not self._may_retry(timeout_s):
                return b''
            try:
                self._open()
            except Exception as exc:  # noqa: BLE001 - no device yet, not a tty, ...
                self._lost(f'cannot open {self.device}: {exc}')
                return b''
        try:
            ready, _, _ = select.select([self.fd], [], [], timeout_s)
            if not ready:
                return b''
            data = os.read(self.fd, READ_SIZE)
        except BlockingIOError:
            return b''
        except OSError as exc:   # unplugged (EIO), closed pty, ...
            self._close_fd()
            self._lost(f'{self.device}: {exc}')
            return b''
        if not data:             # end of file on a tty: the other side hung up
            self._close_fd()
            self._lost(f'{self.device}: hung up')
        return self._count(data)

    def _close_fd(self):
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None

    def close(self):
        self._close_fd()
        self.connected = False
        self.state = 'closed'


def configure_raw(fd, baud):
    """Put the terminal ``fd`` in raw mode, 8 data bits, no parity, 1 stop bit, no flow
    control, ``baud`` in and out, reads returning what is there (VMIN = VTIME = 0)."""
    import termios
    speed = getattr(termios, f'B{int(baud)}')
    iflag, oflag, cflag, lflag, _, _, cc = termios.tcgetattr(fd)
    iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
               | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY
               | termios.INPCK)
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, 'CRTSCTS', 0))
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
    cc = list(cc)
    cc[termios.VMIN] = 0
    cc[termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])


class UdpReader(_Reader):
    """Datagrams received on ``address:port``; each one is a chunk of the byte stream."""

    kind = 'udp'

    def __init__(self, address, port, **kw):
        super().__init__(f'udp://{address}:{port}', **kw)
        self.address, self.port = address, int(port)
        self.sock = None

    def _open(self):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
            sock.bind((self.address, self.port))
        except OSError:
            sock.close()
            raise
        self.sock = sock
        self._opened()

    @property
    def bound_port(self):
        return self.sock.getsockname()[1] if self.sock is not None else None

    def read(self, timeout_s):
        if self.sock is None:
            if not self._may_retry(timeout_s):
                return b''
            try:
                self._open()
            except OSError as exc:
                self._lost(f'cannot bind {self.endpoint}: {exc}')
                return b''
        try:
            ready, _, _ = select.select([self.sock], [], [], timeout_s)
            if not ready:
                return b''
            data = self.sock.recv(READ_SIZE)
        except OSError as exc:
            self.close()
            self._lost(f'{self.endpoint}: {exc}')
            return b''
        return self._count(data)

    def close(self):
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        self.connected = False
        self.state = 'closed'


class TcpReader(_Reader):
    """A TCP client of the instrument's data port; reconnects with a backoff."""

    kind = 'tcp'

    def __init__(self, host, port, connect_timeout_s=2.0, **kw):
        super().__init__(f'tcp://{host}:{port}', **kw)
        self.host, self.port = host, int(port)
        self.connect_timeout_s = float(connect_timeout_s)
        self.sock = None

    def _open(self):
        sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self.sock = sock
        self._opened()

    def read(self, timeout_s):
        if self.sock is None:
            if not self._may_retry(timeout_s):
                return b''
            self.state = 'connecting'
            try:
                self._open()
            except OSError as exc:
                self._lost(f'cannot connect to {self.host}:{self.port}: {exc}')
                return b''
        try:
            ready, _, _ = select.select([self.sock], [], [], timeout_s)
            if not ready:
                return b''
            data = self.sock.recv(READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return b''
        except OSError as exc:
            self._drop(f'{self.endpoint}: {exc}')
            return b''
        if not data:
            self._drop(f'{self.endpoint}: closed by the instrument')
        return self._count(data)

    def _drop(self, why):
        self._close_sock()
        self._lost(why)

    def _close_sock(self):
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
            self.sock = None

    def close(self):
        self._close_sock()
        self.connected = False
        self.state = 'closed'


class FileReader(_Reader):
    """A recorded file, in chunks of ``chunk_bytes``."""

    kind = 'file'

    def __init__(self, path, chunk_bytes=FILE_CHUNK, **kw):
        super().__init__(str(path), **kw)
        self.path = path
        self.chunk_bytes = int(chunk_bytes)
        self.f = None
        self.size = None
        self.done = False

    def read(self, timeout_s):
        if self.done:
            raise EndOfStream(self.path)
        if self.f is None:
            if not self._may_retry(timeout_s):
                return b''
            try:
                self.f = open(self.path, 'rb')
                self.size = os.fstat(self.f.fileno()).st_size
            except OSError as exc:
                self._lost(f'cannot open {self.path}: {exc}')
                return b''
            self._opened()
        data = self.f.read(self.chunk_bytes)
        if not data:
            self.done = True
            self.close()
            self.connected = False
            self.state = 'end of file'
            raise EndOfStream(self.path)
        return self._count(data)

    def close(self):
        if self.f is not None:
            self.f.close()
            self.f = None
        if not self.done:
            self.state = 'closed'


def make_reader(params, stop_event=None):
    """The reader the driver's parameters ask for."""
    kw = {'reconnect_min_s': params['reconnect_min_s'], 'reconnect_max_s': params['reconnect_max_s'],
          'stop_event': stop_event}
    t = params['transport']
    if t == 'serial':
        return SerialReader(params['device'], params['baud'], **kw)
    if t == 'udp':
        return UdpReader(params['udp_address'], params['udp_port'], **kw)
    if t == 'tcp':
        return TcpReader(params['tcp_host'], params['tcp_port'], **kw)
    return FileReader(params['file_path'], **kw)


class Pacer:
    """Publish a file's ensembles at ``rate`` times their own pace (0: no waiting).

    The first ensemble anchors instrument time to the monotonic clock; each later one
    waits until ``anchor + (t - t0) / rate``. A time that is not finite or goes back
    re-anchors (no wait)."""

    def __init__(self, rate, stop_event=None):
        self.rate = float(rate)
        self.stop_event = stop_event or threading.Event()
        self._t0 = None
        self._wall0 = None
        self._last = None

    def wait(self, t):
        if self.rate <= 0:
            return
        if t is None or t != t or abs(t) == float('inf'):
            return
        if self._t0 is None or t < self._last:
            self._t0, self._wall0, self._last = t, time.monotonic(), t
            return
        self._last = t
        due = self._wall0 + (t - self._t0) / self.rate
        left = due - time.monotonic()
        if left > 0:
            self.stop_event.wait(left)


class AdcpDriverNode(ProcessorNode):
    """``adcp_driver_node``: the driver processor with a reader thread."""

    def __init__(self, context=None, **node_kwargs):
        super().__init__(AdcpDriverProcessor, context=context, **node_kwargs)
        self._lock = threading.RLock()   # the reader thread vs the diagnostics timer
        self._stop = threading.Event()
        self.reader = make_reader(self.processor.params, self._stop)
        self.pacer = Pacer(self.processor.params['file_rate'], self._stop)
        self.finished = threading.Event()   # file mode: everything published
        self._thread = threading.Thread(target=self._run, name='adcp-driver-reader', daemon=True)
        self._thread.start()

    # -- the reader thread
    def _run(self):
        if self.processor.params['transport'] == 'file':
            self._wait_for_subscriber(self.processor.params['file_wait_for_subscriber_s'])
        breaks = 0
        while not self._stop.is_set():
            try:
                data = self.reader.read(0.1)
            except EndOfStream:
                with self._lock:
                    held = self._guard(self.processor.flush)
                self._publish_ensembles(held or (), None)
                self.get_logger().info(f'{self.reader.endpoint}: end of file, '
                                       f'{self.processor.counts["received"]} ensembles')
                break
            except Exception as exc:  # noqa: BLE001 - never let the thread die
                self._dropped(f'read failed: {type(exc).__name__}: {exc}')
                self._stop.wait(0.1)
                continue
            receive_ns = self.now_ns()
            if self.reader.breaks != breaks:
                breaks = self.reader.breaks
                with self._lock:
                    held = self._guard(self.processor.stream_break)
                self._publish_ensembles(held or (), receive_ns)
            if data:
                with self._lock:
                    ensembles = self._guard(self.processor.feed, data, receive_ns)
                self._publish_ensembles(ensembles or (), receive_ns)
        with self._lock:
            self.processor.transport_status = self.reader.status()
        self.finished.set()

    def _wait_for_subscriber(self, timeout_s):
        """Wait until 'adcp/pings' has a subscriber, at most ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        pings = self._pubs[PINGS]
        while pings.get_subscription_count() == 0 and time.monotonic() < deadline:
            if self._stop.wait(0.02):
                return

    def _publish_ensembles(self, ensembles, receive_ns):
        file_mode = self.processor.params['transport'] == 'file'
        for ens in ensembles:
            if self._stop.is_set():
                return
            if file_mode:
                self.pacer.wait(ens.time)
                receive_ns = self.now_ns()
            with self._lock:
                out = self._guard(self.processor.messages, ens, receive_ns)
                self._guard(self._publish, out)

    def _guard(self, fn, *args):
        t0 = time.thread_time_ns()
        try:
            return fn(*args)
        except Exception as exc:  # noqa: BLE001
            self._dropped(f'{type(exc).__name__}: {exc}')
            return None
        finally:
            self.processor.cpu_ns += time.thread_time_ns() - t0

    def _dropped(self, text):
        with self._lock:
            self.processor.counts['dropped'] += 1
            self.processor.warn(text)

    # -- diagnostics and shutdown
    def _publish_diagnostics(self):
        with self._lock:
            self.processor.transport_status = self.reader.status()
            super()._publish_diagnostics()

    def stop(self, timeout=2.0):
        """Stop the reader thread and close the transport."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self.reader.close()

    def destroy_node(self):
        self.stop()
        return super().destroy_node()


def run_driver(argv=None):
    """Entry point of ``adcp_driver_node --ros-args -p transport:=tcp -p tcp_host:=...``."""
    from .node import run_node
    return run_node(AdcpDriverNode, argv)


if __name__ == '__main__':
    sys.exit(run_driver())
