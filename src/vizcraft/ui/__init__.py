"""ui: the interactive tools in the browser (a local viser web app), thin pages over the tool packages."""

from ..lazyapi import lazy_api

__getattr__, __dir__, __all__ = lazy_api(__name__, {"app": ["UiApp", "UiSources"]})
