"""The zenoh runtime every trustnav service shares: settings, typed publish/subscribe, status, liveliness."""

from trustnav_bus.logs import setup_logging
from trustnav_bus.node import Latest, Node, Publisher, Queryable, RequestError, Subscription
from trustnav_bus.settings import BusSettings, ServiceSettings, SettingsError

__all__ = [
    "BusSettings",
    "Latest",
    "Node",
    "Publisher",
    "Queryable",
    "RequestError",
    "ServiceSettings",
    "SettingsError",
    "Subscription",
    "setup_logging",
]
