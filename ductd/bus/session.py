"""A Zenoh session with typed, non-blocking publish and subscribe for asyncio.

- Every sample is handed from Zenoh's callback to the event loop with
  ``call_soon_threadsafe`` (or ``call_soon`` when the callback already runs on the loop's
  thread), into a bounded queue that drops the oldest sample. Nothing ever blocks
  Zenoh's threads or the loop.
- A message this bus's own publishers put reaches this bus's (callback) subscribers
  directly: the publisher hands the payload bytes to every matching subscription's queue
  within ``put``, as Zenoh's local delivery did, without a Zenoh sample, a callback and
  three copies per message and subscriber (the daemon's ~300 messages a second all reach
  the recorder). Those subscribers take from Zenoh only what other sessions publish
  (``Locality.REMOTE``); polled subscriptions still get everything from Zenoh.
- Payloads are decoded on the loop when read; a payload that does not decode is logged,
  counted per topic and skipped.
- The session is closed on exit, with every subscriber, queryable and token undeclared
  first (an open callback subscriber would hang the process at exit).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import threading
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import zenoh

from .codec import MessageError
from .topics import ROOT, Topic, topic_for_key

log = logging.getLogger(__name__)
T = TypeVar("T")


class BusError(Exception):
    """The bus could not be opened or used."""


def load_zenoh_config(path: Path) -> zenoh.Config:
    """Read a Zenoh config file, refusing any that leaves multicast scouting on."""
    try:
        config = zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh raises its own ZError with the parser's message
        raise BusError(f"{path}: not a valid Zenoh config: {exc}") from None
    multicast = json.loads(config.get_json("scouting/multicast/enabled"))
    if multicast is not False:
        raise BusError(
            f"{path}: scouting.multicast.enabled must be false (Zenoh's default multicasts on "
            "every interface)"
        )
    return config


def endpoint_config(endpoint: str, *, listen: bool = True) -> zenoh.Config:
    """A loopback-only peer config for one endpoint (tests, tools): no multicast."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5(
        "listen/endpoints" if listen else "connect/endpoints", json.dumps([endpoint])
    )
    if not listen:
        config.insert_json5("listen/endpoints", "[]")
    return config


@dataclass(slots=True)
class RawSample:
    key: str
    encoding: str
    payload: bytes


#: A local subscriber's delivery: (key, encoding, payload) -> None.
LocalSink = Callable[[str, str, bytes], None]


class _LocalRoutes:
    """This bus's callback subscriptions, for its own publishers to deliver to directly."""

    def __init__(self) -> None:
        self._routes: list[tuple[zenoh.KeyExpr, LocalSink]] = []
        self.version = 0  # changes whenever a route is added (publishers re-match)
        self.closed = False

    def add(self, key_expr: str, sink: LocalSink) -> None:
        self._routes.append((zenoh.KeyExpr(key_expr), sink))
        self.version += 1

    def sinks_for(self, key: str) -> tuple[LocalSink, ...]:
        """The subscriptions a put on ``key`` reaches (as Zenoh matches them)."""
        if self.closed:
            return ()
        key_expr = zenoh.KeyExpr(key)
        return tuple(sink for expr, sink in self._routes if expr.intersects(key_expr))

    def close(self) -> None:
        self._routes.clear()
        self.closed = True
        self.version += 1


class _Inbox(Generic[T]):
    """A bounded, drop-oldest queue filled from any thread, read on the loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop, depth: int) -> None:
        self._loop = loop
        self._loop_thread = threading.get_ident()
        self._items: collections.deque[T] = collections.deque(maxlen=depth)
        self._waiter: asyncio.Future[None] | None = None
        self.received = 0
        self.dropped = 0
        self.closed = False

    def push_threadsafe(self, item: T) -> None:
        if threading.get_ident() == self._loop_thread:
            self._push(item)
        else:
            with contextlib.suppress(RuntimeError):  # the loop has closed: nothing to wake
                self._loop.call_soon_threadsafe(self._push, item)

    def _push(self, item: T) -> None:
        if self.closed:
            return
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(item)
        self.received += 1
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def get(self) -> T:
        while not self._items:
            if self.closed:
                raise BusError("subscription closed")
            self._waiter = self._loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        return self._items.popleft()

    def get_nowait(self) -> T | None:
        return self._items.popleft() if self._items else None

    def close(self) -> None:
        self.closed = True
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)


class Subscription(Generic[T]):
    """Decoded messages of one topic: ``await sub.recv()`` or ``async for msg in sub``."""

    def __init__(self, topic: Topic[T], inbox: _Inbox[bytes], on_reject: Callable[[str], None]):
        self.topic = topic
        self._inbox = inbox
        self._on_reject = on_reject
        self.rejected = 0

    @property
    def dropped(self) -> int:
        return self._inbox.dropped

    async def recv(self) -> T:
        while True:
            payload = await self._inbox.get()
            message = self._decode(payload)
            if message is not None:
                return message

    def poll(self) -> T | None:
        """The oldest queued message without waiting, or None if none is queued."""
        while (payload := self._inbox.get_nowait()) is not None:
            message = self._decode(payload)
            if message is not None:
                return message
        return None

    def latest(self) -> T | None:
        """The newest queued message (older ones discarded), or None if none is queued."""
        newest: T | None = None
        while (payload := self._inbox.get_nowait()) is not None:
            newest = self._decode(payload) or newest
        return newest

    def _decode(self, payload: bytes) -> T | None:
        try:
            return self.topic.codec.decode(payload)
        except MessageError as exc:
            self.rejected += 1
            self._on_reject(f"{self.topic.name}: refused a malformed message: {exc}")
            return None

    def __aiter__(self) -> AsyncIterator[T]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[T]:
        while True:
            yield await self.recv()


class PolledSubscription(Generic[T]):
    """Decoded messages of one topic, taken from Zenoh's ring when the caller polls."""

    def __init__(self, topic: Topic[T], subscriber: Any, on_reject: Callable[[str], None]):
        self.topic = topic
        self._subscriber = subscriber
        self._on_reject = on_reject
        self.rejected = 0

    def poll(self) -> T | None:
        """The oldest message still in the ring, or None."""
        while (sample := self._subscriber.try_recv()) is not None:
            try:
                return self.topic.codec.decode(sample.payload.to_bytes())
            except MessageError as exc:
                self.rejected += 1
                self._on_reject(f"{self.topic.name}: refused a malformed message: {exc}")
        return None

    def latest(self) -> T | None:
        """The newest message in the ring (older ones discarded), or None."""
        newest: T | None = None
        while (message := self.poll()) is not None:
            newest = message
        return newest


class Publisher(Generic[T]):
    def __init__(
        self,
        topic: Topic[T],
        publisher: Any,
        local: _LocalRoutes | None = None,
        key: str = "",
    ) -> None:
        self.topic = topic
        self._publisher = publisher
        self._local = local
        self._key = key
        self._encoding = topic.codec.encoding
        self._sinks: tuple[LocalSink, ...] = ()
        self._routes_version = -1
        self.sent = 0

    def put(self, message: T) -> None:
        payload = self.topic.codec.encode(message)
        self._publisher.put(payload)  # other sessions, and this bus's polled subscribers
        local = self._local
        if local is not None:  # this bus's callback subscribers
            if self._routes_version != local.version:
                self._sinks = local.sinks_for(self._key)
                self._routes_version = local.version
            for sink in self._sinks:
                sink(self._key, self._encoding, payload)
        self.sent += 1


class Bus:
    """One Zenoh session for one robot's key space. Open it with :func:`open_bus`."""

    def __init__(self, session: zenoh.Session, robot_id: str, queue_depth: int) -> None:
        self.session = session
        self.robot_id = robot_id
        self.queue_depth = queue_depth
        self._loop = asyncio.get_running_loop()
        self._declared: list[Any] = []
        self._inboxes: list[_Inbox[Any]] = []
        self.rejected: collections.Counter[str] = collections.Counter()
        self.reject_listeners: list[Callable[[str, str], None]] = []
        self._local = _LocalRoutes()

    def key(self, topic: Topic[Any]) -> str:
        return topic.key(self.robot_id)

    # -- publish -----------------------------------------------------------------------
    def publisher(self, topic: Topic[T]) -> Publisher[T]:
        declared = self.session.declare_publisher(
            self.key(topic),
            encoding=zenoh.Encoding(topic.codec.encoding),
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._declared.append(declared)
        return Publisher(topic, declared, self._local, self.key(topic))

    # -- subscribe ---------------------------------------------------------------------
    def _inbox(self, depth: int | None) -> _Inbox[Any]:
        inbox: _Inbox[Any] = _Inbox(self._loop, depth or self.queue_depth)
        self._inboxes.append(inbox)
        return inbox

    def subscribe(
        self, topic: Topic[T], *, depth: int | None = None, robot_id: str | None = None
    ) -> Subscription[T]:
        inbox: _Inbox[bytes] = self._inbox(depth)

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.push_threadsafe(sample.payload.to_bytes())

        def local(key: str, encoding: str, payload: bytes) -> None:
            inbox.push_threadsafe(payload)

        self._declare_callback(topic.key(robot_id or self.robot_id), on_sample, local)
        return Subscription(topic, inbox, lambda why: self._reject(topic.name, why))

    def subscribe_polled(
        self, topic: Topic[T], *, depth: int | None = None, robot_id: str | None = None
    ) -> PolledSubscription[T]:
        """Messages kept by Zenoh in a ring (newest ``depth``) until the caller polls.

        No Python runs on Zenoh's threads when a sample arrives, so a remote publisher
        never makes them compete with the event loop for the interpreter: right for a
        task that looks at a topic on its own tick (the motor task and its commands).
        """
        ring: Any = zenoh.handlers.RingChannel(depth or self.queue_depth)
        subscriber = self.session.declare_subscriber(topic.key(robot_id or self.robot_id), ring)
        self._declared.append(subscriber)
        return PolledSubscription(topic, subscriber, lambda why: self._reject(topic.name, why))

    def subscribe_raw(self, key_expr: str, *, depth: int | None = None) -> _Inbox[RawSample]:
        """Undecoded samples of any key expression (tools such as ``ductctl echo``)."""
        inbox: _Inbox[RawSample] = self._inbox(depth)

        def on_sample(sample: zenoh.Sample) -> None:
            inbox.push_threadsafe(
                RawSample(str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes())
            )

        def local(key: str, encoding: str, payload: bytes) -> None:
            inbox.push_threadsafe(RawSample(key, encoding, payload))

        self._declare_callback(key_expr, on_sample, local)
        return inbox

    def _declare_callback(
        self, key_expr: str, fn: Callable[[zenoh.Sample], None], local: LocalSink
    ) -> None:
        """``fn`` for what other sessions publish, ``local`` for this bus's publishers."""
        handler = zenoh.handlers.Callback(fn, indirect=False)
        self._declared.append(
            self.session.declare_subscriber(key_expr, handler, allowed_origin=zenoh.Locality.REMOTE)
        )
        self._local.add(key_expr, local)

    def _reject(self, topic: str, why: str) -> None:
        self.rejected[topic] += 1
        if not self.reject_listeners:
            log.warning("%s", why)
        for listener in self.reject_listeners:
            listener(topic, why)

    # -- query -------------------------------------------------------------------------
    def queryable(self, topic: Topic[T], current: Callable[[], T | None]) -> None:
        """Answer queries on ``topic`` with ``current()`` (called on Zenoh's thread)."""
        key = self.key(topic)
        encoding = zenoh.Encoding(topic.codec.encoding)

        def on_query(query: zenoh.Query) -> None:
            value = current()
            if value is None:
                query.reply_err(b"not available yet")
            else:
                query.reply(key, topic.codec.encode(value), encoding=encoding)

        handler = zenoh.handlers.Callback(on_query, indirect=False)
        self._declared.append(self.session.declare_queryable(key, handler))

    async def get(
        self, topic: Topic[T], *, robot_id: str | None = None, timeout_s: float = 2.0
    ) -> T:
        """Query one value of ``topic`` from whoever serves it."""
        key = topic.key(robot_id or self.robot_id)

        def query() -> bytes:
            replies = self.session.get(key, timeout=timeout_s)
            for reply in replies:
                if reply.ok is not None:
                    return bytes(reply.ok.payload.to_bytes())
                why = reply.err.payload.to_string() if reply.err is not None else "error"
                raise BusError(f"{key}: {why}")
            raise BusError(f"{key}: no answer within {timeout_s:g} s (is ductd running?)")

        return topic.codec.decode(await asyncio.to_thread(query))

    async def wait_alive(self, *, robot_id: str | None = None, timeout_s: float = 10.0) -> None:
        """Wait until the robot's daemon is reachable (its liveliness token answers)."""
        key = f"{ROOT}/{robot_id or self.robot_id}/alive"
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s

        def alive() -> bool:
            replies = self.session.liveliness().get(key, timeout=0.5)
            return any(reply.ok is not None for reply in replies)

        while not await asyncio.to_thread(alive):
            if loop.time() > deadline:
                raise BusError(f"no daemon answers on {key} (is ductd running?)")
            await asyncio.sleep(0.05)

    def liveliness_token(self, name: str = "alive") -> None:
        self._declared.append(
            self.session.liveliness().declare_token(f"{ROOT}/{self.robot_id}/{name}")
        )

    def close(self) -> None:
        self._local.close()
        for inbox in self._inboxes:
            inbox.close()
        for declared in reversed(self._declared):
            with contextlib.suppress(Exception):
                declared.undeclare()
        self._declared.clear()


@contextlib.asynccontextmanager
async def open_bus(
    config: zenoh.Config | Path, robot_id: str, *, queue_depth: int = 64, linger_s: float = 0.2
) -> AsyncIterator[Bus]:
    """Open a session (never with Zenoh's default config) and always close it.

    Before closing, the session lingers ``linger_s`` wall seconds so that the last
    messages (a fall, the final motor state) leave the machine's queues.
    """
    zconfig = load_zenoh_config(config) if isinstance(config, Path) else config
    try:
        session = await asyncio.to_thread(zenoh.open, zconfig)
    except Exception as exc:
        raise BusError(f"cannot open the Zenoh session: {exc}") from None
    bus = Bus(session, robot_id, queue_depth)
    try:
        yield bus
    finally:
        try:
            await asyncio.sleep(linger_s)
        finally:
            bus.close()
            await asyncio.to_thread(session.close)


def decode_any(sample: RawSample) -> tuple[Topic[Any] | None, Any]:
    """Decode a raw sample by its key; returns (None, bytes) for keys of no known topic."""
    topic = topic_for_key(sample.key)
    if topic is None:
        return None, sample.payload
    return topic, topic.codec.decode(sample.payload)
