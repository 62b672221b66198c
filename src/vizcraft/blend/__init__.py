"""blend: new 3D models from the parts of analysed ones (thesis chapter 5 synthesis)."""

from .matching import Matching, PartMoments, match_shapes
from .synthesis import ORDERS, BlendResult, BlendSession, contact_gaps, node_contacts

__all__ = ["ORDERS", "BlendResult", "BlendSession", "Matching", "PartMoments", "contact_gaps", "match_shapes", "node_contacts"]
