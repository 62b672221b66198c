"""live: the live mirror - a person in front of a camera sees themselves reshaped, in real
time, on a CPU (``vizcraft live`` and the web app's Live page).

The public API (imported on first use, so that ``import vizcraft.live`` stays light):
:class:`LiveMirror` (the functional core: ``process(frame, t)``), :class:`LiveSettings`,
:class:`LatestFrame` and :class:`LiveWorker` (frames dropped, never queued),
:class:`LiveSession` and :class:`StreamServer` (the browser's stream on localhost).

Modules: ``mirror`` (shape once, pose per frame, the warp in the person's box), ``pipeline``
(the one-frame slot and the worker), ``stream`` (session, recorder, HTTP server and its page
``mirror.html``), ``inputs`` (a local camera or a video played in real time), ``cli``.
"""

from ..lazyapi import lazy_api

__getattr__, __dir__, __all__ = lazy_api(__name__, {
    "mirror": ["LiveMirror", "LiveSettings", "LiveFrame", "FrameStats"],
    "pipeline": ["LatestFrame", "LiveWorker", "RateMeter"],
    "stream": ["LiveSession", "StreamServer"],
    "inputs": ["open_input", "InputError"],
})
