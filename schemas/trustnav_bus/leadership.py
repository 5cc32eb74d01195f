"""Active/standby among instances of one service in one namespace, from liveliness tokens.

Every instance holds its token trustnav/<ns>/health/<service>/<instance>; the live instance with
the smallest instance id leads. When the leader's token vanishes (crash, kill, lost link), the next
one leads without any message exchange, so two planners never both command a vehicle for longer
than the liveliness timeout.
"""

import logging
import threading

import zenoh

from trustnav_schemas import keys

log = logging.getLogger(__name__)


class Leadership:
    """Tracks the live instances of ``node.service`` in ``namespace``; ``is_leader()`` is cheap."""

    def __init__(self, node, namespace: str):
        self._node = node
        self.namespace = namespace
        self._alive: set[str] = {node.instance}
        self._lock = threading.Lock()
        self._was_leader: bool | None = None
        pattern = f"{keys.ROOT}/{namespace}/{keys.HEALTH_STREAM}/{node.service}/*"
        self._subscriber = node.session.liveliness().declare_subscriber(
            pattern, self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        parsed = keys.parse_health_token(str(sample.key_expr))
        if parsed is None:
            return
        instance = parsed[2]
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._alive.discard(instance)
            else:
                self._alive.add(instance)
            self._alive.add(self._node.instance)

    def instances(self) -> list[str]:
        with self._lock:
            return sorted(self._alive)

    def leader(self) -> str:
        with self._lock:
            return min(self._alive)

    def is_leader(self) -> bool:
        """True when this instance leads; logs and notes each change of role."""
        leading = self.leader() == self._node.instance
        if leading != self._was_leader:
            role = "active" if leading else f"standby (active: {self.leader()})"
            log.info(
                "%s/%s in %s: %s", self._node.service, self._node.instance, self.namespace, role
            )
            self._node.stats.note(f"role:{self.namespace}", "active" if leading else "standby")
            self._was_leader = leading
        return leading

    def close(self) -> None:
        self._subscriber.undeclare()
