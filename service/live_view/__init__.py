"""The live view of `lodestar serve`: the fleet from the Zenoh topics to the browser, over a WebSocket.

`state` holds what the view knows and the compact snapshot of a frame,
`feed` the Zenoh subscriptions that fill it, `hub` the frame thread and the
viewers; the page and the socket are `service.routers.live`. docs/live-view.md
explains what each drawn thing means.
"""

from service.live_view.hub import LiveView

__all__ = ["LiveView"]
