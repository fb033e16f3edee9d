"""A loopback CAN bus hub speaking the socketcand rawmode protocol: ``haptics hub [--port 29536]``.

Machines without SocketCAN cannot run the real socketcand daemon, so this hub stands in for it: any number
of processes (emulator, daemon, logger, python-can's stock ``socketcand`` client, ``python -m can.logger -i
socketcand -c vcan0 --host 127.0.0.1 --port 29536``) share one bus with vcan0 semantics: every frame a
client sends goes to every OTHER client in rawmode, in order; nothing is echoed to the sender.

It binds 127.0.0.1 only, never any other address.

Protocol (linux-can/socketcand ``doc/protocol.md``, as the real daemon and python-can 4.6 speak it):

- hub ``< hi >``; client ``< open vcan0 >``, hub ``< ok >``; client ``< rawmode >``, hub ``< ok >``;
- client ``< send 123 3 11 22 33 >`` (ID 3 hex digits = standard, 8 = extended; bytes hex, spaced);
- hub ``< frame 123 1700000000.123456 112233 >`` to the others (data ONE run-together hex string:
  python-can splits on the first three spaces; DLC 0 gives two spaces before ``>`` like the daemon).
- ``< echo >`` is answered with ``< echo >``; ``< bcmmode >`` stops forwarding to that client.

python-can reads each handshake answer with ONE ``recv(256)`` compared against the exact text, so a
frame in the same read as the final ``< ok >`` makes its constructor fail. The hub therefore holds the
frames for a joining client back until ``join_delay`` seconds after its rawmode ``< ok >`` has left the
hub, then delivers them all in order: nothing sent after the client entered rawmode is lost.

Use in-process for tests and demos: ``hub = Hub(port=0).start(); ...; hub.stop()`` (``hub.port``).
A device emulator that IS the bus uses ``bus = Hub(port).attach()`` instead: a python-can bus whose
``send`` writes straight into the other clients' sockets and whose ``recv`` serves the hub, all in
the caller's thread — no hub thread, no TCP hop and no GIL hand-off between the emulator's frame
and the host (``haptics sim --start-hub`` does this).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import logging
import selectors
import signal
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import can

log = logging.getLogger(__name__)

HOST = "127.0.0.1"  # never bind anything else
DEFAULT_PORT = 29536
DEFAULT_CHANNEL = "vcan0"
MAX_OUTBUF = 4 << 20  # bytes queued for one slow client before its frames are dropped (like a full rx queue)
CLIENT_SNDBUF: int | None = None  # SO_SNDBUF for client sockets; None keeps the kernel's autotuning


#: hex byte as python-can ("a", "ff") or others ("0A", "FF") write it -> the daemon's "%02X"
_HEX = {}
for _v in range(256):
    for _t in {f"{_v:x}", f"{_v:X}", f"{_v:02x}", f"{_v:02X}"}:
        _HEX[_t.encode()] = f"{_v:02X}".encode()


@dataclass
class HubStats:
    clients: int = 0  # connected now
    connections: int = 0  # accepted since start
    frames_in: int = 0
    frames_out: int = 0
    dropped: int = 0  # frames not delivered to a client whose queue was full
    bad_commands: int = 0


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    addr: tuple
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    opened: bool = False
    raw: bool = False
    ready_at: float = float("inf")  # monotonic time from which frames are forwarded
    ok_pending: bool = False  # the rawmode < ok > is still in outbuf
    joined: bool = False  # past the join delay: frames go straight out
    held: bytearray = field(default_factory=bytearray)  # frames for a client still joining
    writing: bool = False  # registered for EVENT_WRITE


class Hub:
    """socketcand-rawmode bus hub on 127.0.0.1; ``start()`` runs it in a daemon thread."""

    def __init__(self, port: int = DEFAULT_PORT, channel: str = DEFAULT_CHANNEL,
                 join_delay: float = 0.2) -> None:
        self.channel = channel
        self.join_delay = join_delay
        self.stats = HubStats()
        self._requested_port = port
        self._listener: socket.socket | None = None
        self._sel: selectors.BaseSelector | None = None
        self._clients: dict[socket.socket, _Client] = {}
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._stopping = False
        self._port: HubPort | None = None  # the in-thread bus of attach()
        self._closed = False
        # one receive buffer for every client (the hub's thread reads one socket at a time): recv(n)
        # would allocate n bytes per read, a 64 KiB object in flight each time
        self._rxbuf = bytearray(65536)
        self._rxview = memoryview(self._rxbuf)
        # the per-frame path reads these instead of scanning every client (a frame costs the hub
        # tens of µs of Python, and in the shared placement the hub runs on the loop's CPU)
        self._joining: set[_Client] = set()  # in rawmode, frames held until the join delay ends
        self._fanout: tuple[_Client, ...] = ()  # in rawmode and joined: frames go straight out

    # --- lifecycle ---------------------------------------------------------------------------

    @property
    def port(self) -> int:
        if self._listener is None:
            raise RuntimeError("hub is not bound yet: call start() or bind() first")
        return self._listener.getsockname()[1]

    def bind(self) -> Hub:
        """Bind and listen on 127.0.0.1 (port 0 = any free port); raises OSError naming the port."""
        lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            lsock.bind((HOST, self._requested_port))
        except OSError as e:
            lsock.close()
            raise OSError(e.errno, f"cannot listen on {HOST}:{self._requested_port}: {e.strerror}"
                          " (is another hub running?)") from None
        lsock.listen(64)
        lsock.setblocking(False)
        self._listener = lsock
        self._sel = selectors.DefaultSelector()
        self._sel.register(lsock, selectors.EVENT_READ, None)
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        return self

    def start(self) -> Hub:
        """Bind (if needed) and serve in a daemon thread; returns self."""
        if self._listener is None:
            self.bind()
        self._thread = threading.Thread(target=self.serve_forever, name=f"hub:{self.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving, close every client and the listener."""
        self._stopping = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self) -> Hub:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- loop ---------------------------------------------------------------------------------

    def serve_forever(self) -> None:
        if self._listener is None:
            self.bind()
        log.info("hub listening on %s:%d, channel %s", HOST, self.port, self.channel)
        try:
            while not self._stopping:
                self.serve_once(None)
        finally:
            self._close_all()

    def serve_once(self, timeout: float | None) -> None:
        """One round: wait up to ``timeout`` s (None: until something happens), serve what is ready."""
        sel = self._sel
        if sel is None or self._closed:
            raise can.CanOperationError("the hub is not bound or already closed")
        if self._joining:
            pending = self._next_timeout()
            if pending is not None:
                timeout = pending if timeout is None else min(timeout, pending)
        for key, events in sel.select(timeout):
            sock = key.fileobj
            if sock is self._listener:
                self._accept()
            elif sock is self._wake_r:
                with contextlib.suppress(OSError):
                    self._wake_r.recv(64)
            else:
                client = self._clients.get(sock)  # type: ignore[arg-type]
                if client is None:
                    continue
                if events & selectors.EVENT_WRITE:
                    self._flush(client)
                if events & selectors.EVENT_READ and client.sock in self._clients:
                    self._read(client)
        if self._joining:
            self._admit_joiners()

    def attach(self) -> HubPort:
        """A python-can bus ON the hub, driven by its caller's thread (no hub thread, no TCP hop).

        For a device emulator that is also the bus (``haptics sim --start-hub``): its frames go
        straight into the other clients' sockets when it sends them, and the hub serves the
        sockets whenever it receives. One thread, so no GIL hand-off delays a frame."""
        if self._thread is not None:
            raise RuntimeError("the hub already serves in its own thread; connect as a client instead")
        if self._closed:
            raise RuntimeError("the hub is closed")
        if self._listener is None:
            self.bind()
        if not isinstance(self._sel, selectors.SelectSelector):
            # select(2), not epoll: epoll rounds timeouts UP to whole ms, and an attached emulator
            # waits until 0.4 ms before each deadline (a handful of clients: select is cheap)
            old, self._sel = self._sel, selectors.SelectSelector()
            assert old is not None
            for key in old.get_map().values():
                self._sel.register(key.fileobj, key.events, key.data)
            old.close()
        if self._port is None:
            self._port = HubPort(self)
        return self._port

    def _next_timeout(self) -> float | None:
        """Wake up in time to admit the next joining client."""
        first = min((c.ready_at for c in self._joining), default=float("inf"))
        return None if first == float("inf") else max(0.0, first - time.monotonic())

    def _admit_joiners(self) -> None:
        now = time.monotonic()
        for client in [c for c in self._joining if c.ready_at <= now]:
            client.joined = True
            self._joining.discard(client)
            self._refan()
            held, client.held = client.held, bytearray()
            if held:
                self._queue(client, bytes(held))

    def _refan(self) -> None:
        self._fanout = tuple(c for c in self._clients.values() if c.raw and c.joined)

    def _accept(self) -> None:
        assert self._listener is not None and self._sel is not None
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if CLIENT_SNDBUF:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, CLIENT_SNDBUF)
            client = _Client(sock, addr)
            self._clients[sock] = client
            self.stats.clients = len(self._clients)
            self.stats.connections += 1
            self._sel.register(sock, selectors.EVENT_READ, None)
            log.info("client %s:%d connected", *addr[:2])
            self._queue(client, b"< hi >")

    def _drop(self, client: _Client, why: str) -> None:
        if self._clients.pop(client.sock, None) is None:
            return
        self._joining.discard(client)
        self._refan()
        assert self._sel is not None
        with contextlib.suppress(KeyError, ValueError, OSError):
            self._sel.unregister(client.sock)
        with contextlib.suppress(OSError):
            client.sock.close()
        self.stats.clients = len(self._clients)
        log.info("client %s:%d disconnected (%s)", client.addr[0], client.addr[1], why)

    def _close_all(self) -> None:
        if self._closed:
            return
        self._closed = True
        for client in list(self._clients.values()):
            self._drop(client, "hub stopping")
        if self._sel is not None:
            self._sel.close()
        if self._listener is not None:
            self._listener.close()
        for s in (self._wake_r, self._wake_w):
            s.close()
        log.info("hub stopped: %s", self.stats)

    # --- I/O ----------------------------------------------------------------------------------

    def _read(self, client: _Client) -> None:
        try:
            n = client.sock.recv_into(self._rxbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._drop(client, f"recv: {e}")
            return
        if not n:
            self._drop(client, "closed by peer")
            return
        with contextlib.suppress(OSError):  # ack at once (as python-can's tcp_tune does): no Nagle stalls
            client.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
        buf = client.inbuf
        buf += self._rxview[:n]
        start = 0
        while True:
            end = buf.find(b">", start)
            if end < 0:
                break
            if client.opened and buf.startswith(b"< send ", start):  # the frames: no dispatch
                self._forward(client, bytes(buf[start + 2:end]).split())
            else:
                self._command(client, bytes(buf[start:end + 1]))
            start = end + 1
            if client.sock not in self._clients:
                return
        del buf[:start]
        if len(buf) > 4096:  # garbage without '>' would otherwise grow forever
            self._drop(client, "unterminated command longer than 4 KiB")

    def _queue(self, client: _Client, data: bytes) -> bool:
        """Send now if possible, buffer the rest; False if the client's queue is full."""
        if client.outbuf:
            if len(client.outbuf) > MAX_OUTBUF:
                return False
            client.outbuf += data
            return True
        try:
            n = client.sock.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as e:
            self._drop(client, f"send: {e}")
            return True
        if n < len(data):
            client.outbuf += data[n:]
            self._want_write(client, True)
        return True

    def _flush(self, client: _Client) -> None:
        try:
            n = client.sock.send(client.outbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._drop(client, f"send: {e}")
            return
        del client.outbuf[:n]
        if not client.outbuf:
            self._want_write(client, False)
            if client.ok_pending:
                self._rawmode_acknowledged(client)

    def _want_write(self, client: _Client, on: bool) -> None:
        if client.writing == on or client.sock not in self._clients:
            return
        assert self._sel is not None
        ev = selectors.EVENT_READ | (selectors.EVENT_WRITE if on else 0)
        self._sel.modify(client.sock, ev, None)
        client.writing = on

    def _rawmode_acknowledged(self, client: _Client) -> None:
        client.ok_pending = False
        client.ready_at = time.monotonic() + self.join_delay

    # --- protocol -------------------------------------------------------------------------------

    def _command(self, client: _Client, cmd: bytes) -> None:
        lt = cmd.find(b"<")
        if lt < 0:
            self._bad(client, cmd)
            return
        parts = cmd[lt + 1:-1].split()
        if not parts:
            self._bad(client, cmd)
            return
        verb = parts[0]
        if verb == b"send":
            if client.opened:
                self._forward(client, parts)
            else:
                self._bad(client, cmd)
        elif verb == b"open":
            name = parts[1].decode("ascii", "replace") if len(parts) > 1 else ""
            if name != self.channel:
                self._queue(client, f"< error could not open bus '{name}', this hub serves "
                                    f"'{self.channel}' >".encode())
                return
            client.opened = True
            self._queue(client, b"< ok >")
        elif verb == b"rawmode":
            if not client.opened:
                self._bad(client, cmd)
                return
            client.raw = True
            if not client.joined:
                self._joining.add(client)
            client.ok_pending = True
            self._queue(client, b"< ok >")
            if not client.outbuf and client.sock in self._clients:
                self._rawmode_acknowledged(client)
        elif verb == b"bcmmode":
            client.raw = client.joined = False
            client.ready_at = float("inf")
            client.held.clear()
            self._joining.discard(client)
            self._refan()
            self._queue(client, b"< ok >")
        elif verb == b"echo":
            self._queue(client, b"< echo >")
        else:
            self._bad(client, cmd)

    def _bad(self, client: _Client, cmd: bytes) -> None:
        self.stats.bad_commands += 1
        log.warning("client %s:%d: ignored command %r", client.addr[0], client.addr[1], cmd[:80])

    def _forward(self, sender: _Client, parts: list[bytes]) -> None:
        # < send ID LEN b0 b1 ... >: trust the bytes given, check LEN against them (decimal per the
        # protocol, python-can writes hex; both agree for classical DLC 0..8)
        try:
            can_id = parts[1].upper()
            int(can_id, 16)
            n = int(parts[2], 16)
            payload = b"".join([_HEX[b] for b in parts[3:]])
        except (IndexError, ValueError, KeyError):
            self._bad(sender, b" ".join(parts))
            return
        if len(parts) - 3 != n or n > 8 or len(can_id) not in (3, 8):
            self._bad(sender, b" ".join(parts))
            return
        port = self._port
        if port is not None:
            port.deliver(can_id, payload)
        self._publish(sender, can_id, payload)

    def _publish(self, sender: _Client | None, can_id: bytes, payload: bytes) -> None:
        """One frame (ID in hex, data as one hex string) to every rawmode client but its sender."""
        self.stats.frames_in += 1
        t = time.time()
        secs = int(t)
        line = b"< frame %s %d.%06d %s >" % (can_id, secs, int((t - secs) * 1e6), payload)
        for client in self._joining:
            if client is sender:
                continue
            if len(client.held) < MAX_OUTBUF:
                client.held += line
                self.stats.frames_out += 1
            else:
                self.stats.dropped += 1
        for client in self._fanout:  # a tuple: a client dropped on the way leaves it intact
            if client is sender:
                continue
            if self._queue(client, line):
                self.stats.frames_out += 1
            else:
                self.stats.dropped += 1
                if self.stats.dropped == 1 or self.stats.dropped % 10000 == 0:
                    log.warning("client %s:%d is not reading: %d frames dropped so far",
                                client.addr[0], client.addr[1], self.stats.dropped)


class HubPort(can.BusABC):
    """The bus :meth:`Hub.attach` returns: sends publish at once, receives run the hub's loop.

    One thread only — the hub's buffers and selector are not locked (python-can's
    ``send_periodic`` or a ``Notifier`` on a second thread are not supported)."""

    def __init__(self, hub: Hub, max_queue: int = 100_000) -> None:
        self._hub = hub
        self._rx: deque[can.Message] = deque()
        self._max_queue = max_queue
        self.dropped = 0  # frames for this port lost because nobody received them
        self.channel_info = f"hub on {HOST}:{hub.port} (in-process)"
        super().__init__(channel=hub.channel)

    def deliver(self, can_id: bytes, payload: bytes) -> None:
        if len(self._rx) >= self._max_queue:
            self.dropped += 1
            return
        self._rx.append(can.Message(timestamp=time.time(), arbitration_id=int(can_id, 16),
                                    is_extended_id=len(can_id) == 8, data=bytes.fromhex(payload.decode()),
                                    is_rx=True, channel=self._hub.channel))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd or msg.dlc > 8:
            raise can.CanOperationError("the hub carries classical data frames (0..8 bytes) only")
        aid = msg.arbitration_id
        can_id = (b"%08X" % (aid & 0x1FFFFFFF)) if msg.is_extended_id else (b"%03X" % (aid & 0x7FF))
        self._hub._publish(None, can_id, bytes(msg.data[:msg.dlc]).hex().upper().encode())

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx, serve = self._rx, self._hub.serve_once
        if rx:
            return rx.popleft(), False
        end = None if timeout is None else time.perf_counter() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.perf_counter())
            serve(left)
            if rx:
                return rx.popleft(), False
            if left is not None and left <= 0.0:
                return None, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self._hub._port = None
        self._hub._close_all()


def hub_is_listening(port: int = DEFAULT_PORT, timeout: float = 0.5) -> bool:
    """True if something accepts TCP connections on 127.0.0.1:port (and greets like a hub)."""
    try:
        with socket.create_connection((HOST, port), timeout=timeout) as s:
            return s.recv(16).startswith(b"< hi >")
    except OSError:
        return False


def ensure_hub(port: int = DEFAULT_PORT) -> Hub | None:
    """Start an in-process hub on ``port`` unless one is already listening; returns it (or None)."""
    if hub_is_listening(port):
        return None
    try:
        return Hub(port=port).start()
    except OSError as e:
        if e.errno == errno.EADDRINUSE:  # lost a race with another process starting one
            return None
        raise


# --- CLI ------------------------------------------------------------------------------------------


def add_parser(sub) -> None:
    p = sub.add_parser("hub", help="run the loopback socketcand-protocol CAN hub (127.0.0.1 only)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT})")
    p.add_argument("--channel", default=DEFAULT_CHANNEL,
                   help=f"bus name clients open (default {DEFAULT_CHANNEL})")
    p.add_argument("-v", "--verbose", action="store_true", help="log connects and disconnects")
    from driver.bus.placement import add_placement_arg

    add_placement_arg(p, "hub")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s: %(message)s")
    hub = Hub(port=args.port, channel=args.channel)
    try:
        hub.bind()
    except OSError as e:
        print(f"haptics hub: {e}")
        return 1
    # SIGTERM like SIGINT: leave the loop and close every socket
    signal.signal(signal.SIGTERM, lambda *_: hub.stop())
    print(f"haptics hub: listening on {HOST}:{hub.port}, channel {hub.channel} "
          f"(python-can: interface=socketcand host={HOST} port={hub.port} channel={hub.channel})", flush=True)
    from driver.bus import placement

    try:
        placed = placement.choose(getattr(args, "placement", None) or placement.default_kind())
    except ValueError as err:
        print(f"haptics hub: --placement: {err}; running unplaced", flush=True)
        placed = placement.choose("off")
    line = placed.describe("hub")
    for w in placement.apply_to_process(placed.companion_cpus(), placed.hub_priority):
        line += f"; warning: {w}"
    print(f"haptics hub: {line}", flush=True)
    try:
        hub.serve_forever()
    except KeyboardInterrupt:
        pass
    s = hub.stats
    print(f"haptics hub: stopped; {s.connections} connections, {s.frames_in} frames in, "
          f"{s.frames_out} out, {s.dropped} dropped", flush=True)
    return 0
