"""blend: new 3D models from the parts of analysed ones (thesis chapter 5 synthesis)."""

from ..lazyapi import lazy_api

# `vizcraft --help` imports this package (for blend.cli): the names load on first use
# (benchmarks/cli_startup.py)
__getattr__, __dir__, __all__ = lazy_api(__name__, {
    "matching": ["Matching", "PartMoments", "match_shapes"],
    "plausibility": ["CHECKS", "Check", "Plausibility", "check_blend", "check_attached", "check_complete",
                     "check_interpenetration", "check_standing", "check_ends", "unmatched_parts"],
    "synthesis": ["ORDERS", "PLACEMENTS", "BlendResult", "BlendSession", "Placement", "contact_gaps", "node_contacts"],
})
