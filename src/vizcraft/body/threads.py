"""How many threads torch uses while the body is fitted or posed."""

from __future__ import annotations

import torch

__all__ = ["single_thread"]


class single_thread:
    """Run torch on one thread inside the block: the fitter's many small ops are far faster
    so on a busy two-core machine (thread hand-offs dominate otherwise)."""

    def __enter__(self):
        self.n = torch.get_num_threads()
        torch.set_num_threads(1)

    def __exit__(self, *exc):
        torch.set_num_threads(self.n)
