"""Material memex (thesis chapter 6): automatic material assignment and ranked suggestions.

The public API (imported on first use): :func:`load_or_build_memex` builds or loads a
corpus's :class:`MaterialMemex` (per-part descriptors, materials and context graphs); a
:class:`MaterialSession` over a query model assigns a material to every part (a factor graph
solved by belief propagation) and ranks alternatives per part, re-ranked as the user fixes
parts; :func:`open_query` reads a query by name or file; :func:`evaluate` scores the memex on
held-out objects against baselines.
"""

from ..lazyapi import lazy_api

__getattr__, __dir__, __all__ = lazy_api(__name__, {
    "memex": ["MaterialMemex", "MemexSettings", "MemexError", "load_or_build_memex", "build_memex", "load_memex"],
    "session": ["MaterialSession", "Suggestion", "transfer_materials"],
    "query": ["open_query", "query_session", "QueryError"],
    "evaluate": ["evaluate", "evaluate_object"],
})
