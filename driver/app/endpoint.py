"""The app endpoint's own process: ``python -m driver.app.endpoint`` (started by driver/app/bridge.py).

It reads its settings as one JSON line on stdin (the shared block's name and shape, host, port,
token, the device's description) and inherits two descriptors: the control socket to the
daemon's bridge thread (scene requests out; status and statistics in) and the loop's wake-up
pipe. It prints ``listening PORT`` once bound (or ``error MESSAGE``), serves until the control
socket closes (the daemon stopped or died), then exits. Being a process of its own, nothing it
does (a burst of messages, a slow client, Python's garbage collector) can hold the loop's GIL.
"""

from __future__ import annotations

import asyncio
import json
import sys
from collections import OrderedDict

from driver.telemetry import newest_rows

from .shared import APPLIED, DUE, HEAD, NEVER, SEQ, Block, SlotWriter


class RingView:
    """The loop's telemetry ring as this process sees it (read only; ``head`` from the block)."""

    def __init__(self, block: Block, fields) -> None:
        self.fields = tuple((str(n), int(w)) for n, w in fields)
        self.width, self.capacity = block.width, block.capacity
        self.buf = block.ring_rows()
        self._ints = block.ints

    @property
    def head(self) -> int:
        return self._ints[HEAD]

    def newest(self, n: int = 1):
        return newest_rows(self.buf, self.head, n)


class Link:
    """What the server needs of the daemon, across the process boundary."""

    def __init__(self, block: Block, fields, device: dict, ctrl_fd: int, wake_fd: int) -> None:
        self.block = block
        self.ring = RingView(block, fields)
        self.device = device
        self.slot = SlotWriter(block)
        self.slot.seq = block.ints[SEQ]  # the newest seq so far (an earlier endpoint's): ours go on after it
        self._posted: OrderedDict[int, tuple[str, dict]] = OrderedDict()  # seq -> (kind, scene)
        self._applied: tuple[str, dict] | None = None
        self.ctrl_fd, self.wake_fd = ctrl_fd, wake_fd
        self.status: dict = {"mode": "idle", "firmware": {"encoder": None, "brake": None}}
        self.stats_text: str | None = None  # the newest stats message (JSON text)
        self.stats_count = 0
        self._pending: dict[int, asyncio.Future] = {}
        self._next_scene = 0
        self._writer: asyncio.StreamWriter | None = None
        self.closed: asyncio.Event | None = None

    # ------------------------------------------------------------------ to the loop (shared memory)
    def set_due(self, k: float | None) -> None:
        self.block.ints[DUE] = NEVER if k is None else int(k)

    def post(self, kind: str, force=(0.0, 0.0, 0.0), stale_limit: float = 0.1, scene_id: int = 0,
             scene: dict | None = None, stamp_ns: int = 0) -> int:
        seq = self.slot.post(kind, force, stale_limit, scene_id, stamp_ns)
        self._posted[seq] = (kind, scene if scene is not None else {"type": "none"})
        while len(self._posted) > 256:  # set_force comes at 1 kHz: keep the recent ones only
            self._posted.popitem(last=False)
        return seq

    def applied(self) -> tuple[str, dict] | None:
        """(kind, scene) of the intent the loop acts on now; None: the daemon's own scene."""
        seq = self.block.ints[APPLIED]
        if seq and seq in self._posted:
            self._applied = self._posted[seq]
        return self._applied

    def mode(self) -> str:
        return self.status.get("mode", "idle")

    def firmware(self) -> dict:
        return self.status["firmware"]

    # ------------------------------------------------------------------ to the bridge (control socket)
    async def start(self, on_wake) -> None:
        loop = asyncio.get_running_loop()
        self.closed = asyncio.Event()
        reader, self._writer = await asyncio.open_unix_connection(sock=_socket(self.ctrl_fd))
        loop.add_reader(self.wake_fd, self._woken, on_wake)
        asyncio.create_task(self._read_ctrl(reader))

    def _woken(self, on_wake) -> None:
        import os

        try:
            os.read(self.wake_fd, 4096)  # every wake-up byte so far: one tick serves them all
        except BlockingIOError:
            return
        on_wake()

    async def _read_ctrl(self, reader: asyncio.StreamReader) -> None:
        try:
            while line := await reader.readline():
                msg = json.loads(line)
                op = msg.get("op")
                if op == "status":
                    self.status = msg
                elif op == "stats":
                    self.stats_text, self.stats_count = msg["text"], self.stats_count + 1
                elif op in ("scene_ok", "scene_error"):
                    fut = self._pending.pop(msg["id"], None)
                    if fut is not None and not fut.done():
                        fut.set_result(msg)
        finally:
            self.closed.set()  # type: ignore[union-attr]  # the daemon is gone: so are we

    async def build_scene(self, scene: dict) -> tuple[int, dict]:
        """Ask the daemon's process to check ``scene`` and build its step: (scene id, normalised scene);
        raises ValueError with the reason."""
        self._next_scene += 1
        sid = self._next_scene
        fut = asyncio.get_running_loop().create_future()
        self._pending[sid] = fut
        self._writer.write((json.dumps({"op": "scene", "id": sid, "scene": scene}) + "\n").encode())  # type: ignore[union-attr]
        ans = await asyncio.wait_for(fut, 10.0)
        if ans["op"] == "scene_error":
            raise ValueError(ans["message"])
        return sid, ans["scene"]


def _socket(fd: int):
    import socket

    return socket.socket(fileno=fd)


async def _main(cfg: dict) -> None:
    from .server import AppServer

    block = Block.attach(cfg["shm"], cfg["capacity"], cfg["width"])
    link = Link(block, cfg["fields"], cfg["device"], cfg["ctrl_fd"], cfg["wake_fd"])
    try:
        server = AppServer(link, cfg["host"], cfg["port"], cfg.get("token"), **cfg.get("server", {}))
        await link.start(server.on_wake)
        await server.serve(lambda port: print(f"listening {port}", flush=True), link.closed)
    finally:
        block.close()  # the daemon owns (and unlinks) the block; this only unmaps it, quietly


def main() -> int:
    cfg = json.loads(sys.stdin.readline())
    try:
        asyncio.run(_main(cfg))
    except OSError as err:  # e.g. the port is taken: the daemon reports it
        print(f"error {err}", flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
