"""The live view: a page on 127.0.0.1 showing the running experiment, fed by server-sent events.

:mod:`~labrig.live.view` holds the server and the run-engine subscriber;
``static/`` the page (package data).
"""

from labrig.live.view import DEFAULT_PORT, LiveView, live_view

__all__ = ["LiveView", "live_view", "DEFAULT_PORT"]
