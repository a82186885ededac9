"""Foxglove integration: the live view of a run (:class:`LiveView`), playing a finished log to
Foxglove (:func:`serve_log`), and Foxglove layouts for cosim logs (:func:`foxglove_layout`).
See docs/FOXGLOVE.md."""

from .layout import foxglove_layout, layout_for_log, layout_for_scenario, layout_topics
from .playback import serve_log
from .server import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_RATE_HZ, LiveView, LiveViewError, parse_address

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "DEFAULT_RATE_HZ",
    "LiveView",
    "LiveViewError",
    "foxglove_layout",
    "layout_for_log",
    "layout_for_scenario",
    "layout_topics",
    "parse_address",
    "serve_log",
]
