"""A service instance on the bus: typed publish/subscribe/query, liveliness, periodic status.

Zenoh callbacks only hand samples to an inbox (never decode, block or call zenoh there); decoding,
validation and user code run on the service's own threads. A payload that fails to decode is
counted, logged at most once per key every few seconds, and dropped; the subscriber keeps running.

Copies of a large payload (codec.encode copies each array once into the payload): with
``BusSettings.shared_memory`` (the default) a payload of SHM_MIN_BYTES or more is copied once into
a buffer of the node's zenoh shared-memory pool and only a reference to it crosses the link; a
receiver on the same host copies it out once (``ZBytes.to_bytes``: zenoh-python exposes no buffer
of a payload) and decodes the arrays as views of that copy. The receiver lets go of the shared
buffer as soon as it has copied it, so a subscriber that holds decoded messages holds no pool
memory; at most one undecoded sample per latest-only subscription waits in its inbox. When the
pool cannot be created or is full, the payload goes as plain bytes (counted as ``shm_fallback``).
"""

import logging
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from trustnav_bus.settings import BusSettings
from trustnav_bus.stats import NodeStats
from trustnav_schemas import codec
from trustnav_schemas.keys import Key, check_name, health_token, status_key
from trustnav_schemas.messages import Message

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

#: A source whose stamps jump back by more than this restarted (a replay, a rebooted camera).
RESTART_GAP_NS = 5_000_000_000
#: Payloads from this size on are published from shared memory (when it is on).
SHM_MIN_BYTES = 64 * 1024
#: Where zenoh's POSIX shared-memory segments live on Linux.
SHM_DIR = "/dev/shm"


class RequestError(RuntimeError):
    """A query that got no valid reply: timeout, an error reply, or an undecodable reply."""


class RateLimitedLog:
    """Logs a warning per key at most once every ``period_s`` seconds, counting the rest."""

    def __init__(self, period_s: float = 5.0):
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, key: str, text: str) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(key, -1e9) < self.period_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return
            suppressed = self._suppressed.pop(key, 0)
            self._last[key] = now
        more = f" ({suppressed} similar suppressed)" if suppressed else ""
        log.warning("%s: %s%s", key, text, more)


class _Inbox:
    """A bounded hand-off from a zenoh callback to a consumer thread; overflow drops the oldest."""

    def __init__(self, capacity: int):
        self._items: deque[Any] = deque()
        self._capacity = capacity
        self._cond = threading.Condition()
        self.closed = False

    def push(self, item: Any) -> bool:
        """Add ``item``; returns False when an older item had to be dropped to make room."""
        with self._cond:
            overflow = len(self._items) >= self._capacity
            if overflow:
                self._items.popleft()
            self._items.append(item)
            self._cond.notify()
        return not overflow

    def pop(self, timeout: float | None) -> Any | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._items and not self.closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


def _shm_free_bytes() -> int | None:
    """Free bytes of the shared-memory filesystem (None where there is none to ask).

    A POSIX segment larger than what its tmpfs has free maps fine and then kills the process with
    SIGBUS when a page beyond the limit is written (Docker's default /dev/shm is 64 MB)."""
    try:
        stat = os.statvfs(SHM_DIR)
    except (OSError, AttributeError):
        return None
    return stat.f_bavail * stat.f_frsize


class SharedMemoryPool:
    """A node's zenoh shared-memory pool for large payloads, created on first use.

    ``wrap(payload)`` gives a ZBytes over a pool buffer holding a copy of ``payload``, or
    ``payload`` itself when it is small, the pool cannot be created, or the pool is full.
    """

    def __init__(self, node: "Node", size_bytes: int):
        self._node = node
        self._size = size_bytes
        self._provider: Any = None
        self._unavailable = False
        self._lock = threading.Lock()

    def _get_provider(self) -> Any:
        with self._lock:
            if self._provider is None and not self._unavailable:
                try:
                    free = _shm_free_bytes()
                    if free is not None and free < self._size:
                        raise OSError(
                            f"{SHM_DIR} has {free >> 20} MiB free, the pool needs "
                            f"{self._size >> 20} MiB (BusSettings.shm_pool_mib)"
                        )
                    from zenoh import shm

                    self._policy = shm.GarbageCollect(shm.JustAlloc(), shm.Defragment())
                    self._provider = shm.ShmProvider.default_backend(self._size)
                except Exception as error:  # no room, no /dev/shm, a zenoh without SHM
                    self._unavailable = True
                    self._node.stats.count("shm_unavailable")
                    self._node.stats.error(f"shared memory unavailable: {error}")
                    log.warning("shared memory unavailable, publishing bytes: %s", error)
            return self._provider

    def wrap(self, payload: bytes) -> "bytes | zenoh.ZBytes":
        if len(payload) < SHM_MIN_BYTES or not isinstance(payload, bytes | bytearray):
            return payload
        provider = self._get_provider()
        if provider is None:
            return payload
        try:
            buffer = provider.alloc(len(payload), self._policy)
        except Exception as error:  # pool full: receivers still hold its buffers
            self._node.stats.count("shm_fallback")
            self._node.errors.warning(
                "shm", f"pool full, {len(payload)} bytes sent as bytes: {error}"
            )
            return payload
        buffer[0 : len(payload)] = payload
        return zenoh.ZBytes(buffer)


class Publisher(Generic[M]):
    """Publishes messages of one type on one key."""

    def __init__(self, node: "Node", key: Key[M]):
        self.key = key
        self._node = node
        congestion = (
            zenoh.CongestionControl.DROP if key.topic.sensor else zenoh.CongestionControl.BLOCK
        )
        self._publisher = node.session.declare_publisher(
            key.expr,
            encoding=zenoh.Encoding(codec.ENCODING),
            congestion_control=congestion,
        )

    def put(self, message: M) -> None:
        if not isinstance(message, self.key.type):
            raise TypeError(
                f"{self.key.expr} carries {self.key.type.__name__}, not {type(message).__name__}"
            )
        payload = codec.encode(message)
        shm = self._node.shm
        self._publisher.put(shm.wrap(payload) if shm is not None else payload)
        self._node.stats.message(self.key.expr, "out")

    def put_raw(self, payload: bytes) -> None:
        """Publish already-encoded bytes (replay, fuzzing); nothing is checked."""
        shm = self._node.shm
        self._publisher.put(shm.wrap(payload) if shm is not None else payload)
        self._node.stats.message(self.key.expr, "out")

    def undeclare(self) -> None:
        self._publisher.undeclare()


class _Receiver(Generic[M]):
    """Common decode/validate/count path of subscriptions."""

    def __init__(self, node: "Node", key: Key[M], capacity: int, monotonic: bool):
        self.key = key
        self._node = node
        self._inbox = _Inbox(capacity)
        self._monotonic = monotonic
        self._last_stamp: int | None = None
        self._subscriber = node.session.declare_subscriber(key.expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if not self._inbox.push(sample.payload):
            self._node.stats.dropped(self.key.expr)

    def _next(self, timeout: float | None) -> M | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            payload = self._inbox.pop(remaining)
            if payload is None:
                return None
            message = self._node.decode(self.key, payload.to_bytes())
            if message is None:
                continue
            if (
                self._monotonic
                and self._last_stamp is not None
                and message.stamp_ns < self._last_stamp
            ):
                if self._last_stamp - message.stamp_ns < RESTART_GAP_NS:
                    self._node.stats.out_of_order(self.key.expr)
                    self._node.errors.warning(
                        self.key.expr, "older than the last message used: dropped"
                    )
                    continue
                log.info(
                    "%s: stamps jumped back %.1f s: source restarted",
                    self.key.expr,
                    (self._last_stamp - message.stamp_ns) / 1e9,
                )
            self._last_stamp = message.stamp_ns
            self._node.stats.message(self.key.expr, "in")
            return message

    def close(self) -> None:
        self._inbox.close()
        self._subscriber.undeclare()


class Latest(_Receiver[M]):
    """Latest-only subscription for sensor streams: a slow consumer sees the newest message only."""

    def __init__(self, node: "Node", key: Key[M], monotonic: bool = True):
        super().__init__(node, key, capacity=1, monotonic=monotonic)

    def get(self, timeout: float | None = None) -> M | None:
        """The newest message not yet returned, waiting up to ``timeout`` s; None on timeout."""
        return self._next(timeout)


class Subscription(_Receiver[M]):
    """FIFO subscription whose callback runs on a worker thread owned by the node."""

    def __init__(
        self,
        node: "Node",
        key: Key[M],
        callback: Callable[[M], None],
        queue_size: int,
        monotonic: bool,
    ):
        super().__init__(node, key, capacity=queue_size, monotonic=monotonic)
        self._callback = callback
        self._thread = threading.Thread(target=self._run, name=f"sub:{key.expr}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._inbox.closed:
            message = self._next(timeout=0.2)
            if message is None:
                continue
            try:
                self._callback(message)
            except Exception as error:
                self._node.stats.error(f"{self.key.expr} handler: {error}")
                log.exception("handler for %s failed", self.key.expr)


class Queryable(Generic[M, R]):
    """Answers requests of type ``key.type`` with replies of ``key.topic.reply`` on a worker thread."""

    def __init__(self, node: "Node", key: Key[M], handler: Callable[[M], R]):
        if key.topic.reply is None:
            raise ValueError(f"{key.expr} is not a queryable key (its topic has no reply type)")
        self.key = key
        self._node = node
        self._handler = handler
        self._inbox = _Inbox(64)
        self._queryable = node.session.declare_queryable(key.expr, self._on_query)
        self._thread = threading.Thread(target=self._run, name=f"query:{key.expr}", daemon=True)
        self._thread.start()

    def _on_query(self, query: zenoh.Query) -> None:
        if not self._inbox.push(query):
            self._node.stats.dropped(self.key.expr)

    def _run(self) -> None:
        while not self._inbox.closed:
            query = self._inbox.pop(timeout=0.2)
            if query is None:
                continue
            try:
                self._answer(query)
            finally:
                query.drop()

    def _answer(self, query: zenoh.Query) -> None:
        if query.payload is None:
            query.reply_err(f"{self.key.expr} needs a {self.key.type.schema_name} payload")
            return
        request = self._node.decode(self.key, query.payload.to_bytes())
        if request is None:
            query.reply_err(
                f"undecodable {self.key.type.schema_name} request: {self._node.stats.last_error}"
            )
            return
        self._node.stats.message(self.key.expr, "in")
        try:
            reply = self._handler(request)
        except Exception as error:
            self._node.stats.error(f"{self.key.expr} handler: {error}")
            log.exception("queryable %s failed", self.key.expr)
            query.reply_err(f"{type(error).__name__}: {error}")
            return
        query.reply(self.key.expr, codec.encode(reply), encoding=zenoh.Encoding(codec.ENCODING))

    def close(self) -> None:
        self._inbox.close()
        self._queryable.undeclare()


class Node:
    """One service instance: a zenoh session, its liveliness tokens and its status publisher.

    Use as a context manager; ``running`` turns False on SIGINT/SIGTERM (when created in the main
    thread) or after ``stop()``.
    """

    def __init__(
        self, service: str, settings: BusSettings | None = None, *, handle_signals: bool = True
    ):
        self.service = check_name("service", service)
        self.settings = settings or BusSettings()
        self.stats = NodeStats()
        self.errors = RateLimitedLog()
        self._stop = threading.Event()
        self._handle_signals = handle_signals
        self._previous_handlers: dict[int, Any] = {}
        self._closables: list[Any] = []
        self._tokens: list[zenoh.LivelinessToken] = []
        self._status_thread: threading.Thread | None = None
        self.session: zenoh.Session | None = None
        self.shm: SharedMemoryPool | None = (
            SharedMemoryPool(self, self.settings.shm_pool_mib << 20)
            if self.settings.shared_memory
            else None
        )

    @property
    def instance(self) -> str:
        return self.settings.instance

    @property
    def namespaces(self) -> list[str]:
        return list(self.settings.namespaces)

    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def stop(self) -> None:
        self._stop.set()

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s; returns True when the node was asked to stop."""
        return self._stop.wait(timeout)

    def __enter__(self) -> "Node":
        self.session = zenoh.open(self.settings.zenoh())
        for namespace in self.namespaces:
            self._tokens.append(
                self.session.liveliness().declare_token(
                    health_token(namespace, self.service, self.instance)
                )
            )
        self._status_publishers = [
            self.publisher(status_key(namespace, self.service, self.instance))
            for namespace in self.namespaces
        ]
        if self._handle_signals and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous_handlers[signum] = signal.signal(signum, self._on_signal)
        self._status_thread = threading.Thread(
            target=self._publish_status, name="status", daemon=True
        )
        self._status_thread.start()
        log.info("%s/%s up on %s", self.service, self.instance, ", ".join(self.namespaces))
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._status_thread is not None:
            self._status_thread.join(timeout=2.0)
        for closable in reversed(self._closables):
            try:
                closable.close() if hasattr(closable, "close") else closable.undeclare()
            except Exception:
                log.debug("closing %r failed", closable, exc_info=True)
        for token in self._tokens:
            token.undeclare()
        for signum, handler in self._previous_handlers.items():
            signal.signal(signum, handler)
        if self.session is not None:
            self.session.close()
            self.session = None

    def _on_signal(self, signum: int, frame: object) -> None:
        log.info("%s/%s: signal %d, stopping", self.service, self.instance, signum)
        self._stop.set()

    def _publish_status(self) -> None:
        period = self.settings.status_period_s
        while not self._stop.wait(period):
            status = self.stats.status(
                service=self.service,
                instance=self.instance,
                namespaces=self.namespaces,
                period_s=period,
            )
            for publisher in self._status_publishers:
                try:
                    publisher.put(status)
                except Exception:
                    log.debug("status publish failed", exc_info=True)

    def status(self):
        """The ServiceStatus this node would publish now."""
        return self.stats.status(
            service=self.service,
            instance=self.instance,
            namespaces=self.namespaces,
            period_s=self.settings.status_period_s,
        )

    # -- declarations ----------------------------------------------------------------------

    def _require_open(self) -> zenoh.Session:
        if self.session is None:
            raise RuntimeError("the node is not open: use it as a context manager")
        return self.session

    def publisher(self, key: Key[M]) -> Publisher[M]:
        self._require_open()
        publisher = Publisher(self, key)
        self._closables.append(publisher)
        return publisher

    def subscribe_latest(self, key: Key[M], *, monotonic: bool = True) -> Latest[M]:
        """Latest-only subscription; ``monotonic`` drops messages older than the last one used."""
        self._require_open()
        subscription = Latest(self, key, monotonic=monotonic)
        self._closables.append(subscription)
        return subscription

    def subscribe(
        self,
        key: Key[M],
        callback: Callable[[M], None],
        *,
        queue_size: int = 64,
        monotonic: bool = False,
    ) -> Subscription[M]:
        """FIFO subscription; ``callback(message)`` runs on a worker thread, one message at a time."""
        self._require_open()
        subscription = Subscription(self, key, callback, queue_size, monotonic)
        self._closables.append(subscription)
        return subscription

    def queryable(self, key: Key[M], handler: Callable[[M], Message]) -> Queryable:
        """Serve ``key``: ``handler(request) -> reply`` runs on a worker thread."""
        self._require_open()
        queryable = Queryable(self, key, handler)
        self._closables.append(queryable)
        return queryable

    def leadership(self, namespace: str):
        """Active/standby election among this service's live instances in ``namespace``."""
        from trustnav_bus.leadership import Leadership

        self._require_open()
        election = Leadership(self, namespace)
        self._closables.append(election)
        return election

    def request(self, key: Key[M], message: M, *, timeout: float = 2.0) -> Message:
        """Send ``message`` to the queryable on ``key`` and return its (validated) reply.

        A session opened a moment ago may not know the queryable's route yet, so a query that
        reaches nobody is retried until ``timeout``; an error reply is final."""
        session = self._require_open()
        reply_type = key.topic.reply
        if reply_type is None:
            raise ValueError(f"{key.expr} is not a queryable key")
        payload = codec.encode(message)
        deadline = time.monotonic() + timeout
        while True:
            remaining = max(0.05, deadline - time.monotonic())
            errors = []
            for reply in session.get(
                key.expr,
                payload=payload,
                encoding=zenoh.Encoding(codec.ENCODING),
                timeout=remaining,
            ):
                if reply.ok is not None:
                    try:
                        return codec.decode(reply.ok.payload.to_bytes(), reply_type)
                    except codec.DecodeError as error:
                        errors.append(f"undecodable reply: {error}")
                else:
                    errors.append(reply.err.payload.to_string())
            if errors:
                raise RequestError(f"{key.expr}: {'; '.join(errors)}")
            if time.monotonic() >= deadline or self.wait(0.05):
                raise RequestError(f"{key.expr}: no queryable answered within {timeout} s")

    # -- shared paths ----------------------------------------------------------------------

    def decode(self, key: Key[M], payload: bytes) -> M | None:
        """Decode and validate one payload of ``key``; None (counted, logged) if it is invalid."""
        try:
            return codec.decode(payload, key.type)
        except codec.DecodeError as error:
            self.stats.decode_error(key.expr, str(error))
            self.errors.warning(key.expr, f"dropped payload: {error}")
            return None

    def report_error(self, what: str, reason: str) -> None:
        """A rejected input or failed step: counted under ``rejected:<what>``, logged (rate-limited)."""
        self.stats.count(f"rejected:{what}")
        self.stats.error(f"{what}: {reason}")
        self.errors.warning(what, reason)
