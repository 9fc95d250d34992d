"""The live view: a small web page that shows a running loop or a recording.

The page (static files in ``magman/view/static``, no build step, nothing
fetched from the internet) draws the bowl from above with the coils coloured
by their activations, each ball's true position, measurement, estimate and
reference with short trails, traces of x, y, speed and desired force, and the
loop's health.  It receives snapshots over Server-Sent Events and sends the
controls (stop, all coils off, scenario) back with POST requests.

The server runs in its own process (:class:`ViewServer`; the loop's datagrams to
it: :mod:`magman.view.server`), so that neither the HTTP threads nor JSON encoding
ever take the control loop's interpreter lock; each client is sent only the newest
snapshot, so a slow client drops frames and a client that disconnects costs nothing.
"""

from magman.view.publisher import Controls, ViewPublisher
from magman.view.server import ViewServer

__all__ = ["Controls", "ViewPublisher", "ViewServer"]
